"""Typed records: schemas generated from the types, JSON both ways, jsonschema validation.

The generator's rules are checked on a small record of every supported field type; then, for
every topic of ours, the generated schema must accept the records the real builders write (and
the golden log's old ones) and refuse a broken one, naming the field.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import jsonschema
import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.alloc import PolicyConfig, Problem, Task, Vehicle, solve
from gcs_alloc.errors import InputError
from gcs_alloc.mcaplog import daemon_records
from gcs_alloc.mcaplog import messages as M
from gcs_alloc.mcaplog import records as R
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.errors import RecordError
from gcs_alloc.mcaplog.reader import read_finished, read_stream
from gcs_alloc.mcaplog.schema import OMIT_NONE, JsonRecord, Meta, json_schema, schema_errors
from gcs_alloc.mcaplog.writer import McapLogWriter, encode_json
from gcs_alloc.mission.client import FailureReason, Fault, Operation, TransferFailed
from gcs_alloc.mission.items import ItemDifference, MavMissionResult, MissionItem
from gcs_alloc.supervisor import route_log
from gcs_alloc.supervisor.engine import TaskSpec, VehicleInput
from gcs_alloc.supervisor.routing import RouteInput, RoutePolicy, decide_routes

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden-demo.mcap"

# --- the generator on one record of every supported field type -------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Leaf(JsonRecord):
    """A leaf.

    Only the first paragraph goes into the schema."""

    n: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Toy(JsonRecord):
    """A toy record."""

    SCHEMA_NAME: ClassVar[str] = "test.Toy"

    i: int
    x: float
    s: Annotated[str, Meta("a string")]
    b: bool
    opt: float | None = None
    hidden: Annotated[int | None, OMIT_NONE] = None
    nullable: str | None
    kind: Literal["a", "b"]
    vec: Annotated[tuple[float, ...], Meta(min_items=2, max_items=3)]
    pair: tuple[str, str]
    names: Mapping[str, str | None]
    anything: Mapping[str, Any] = field(default_factory=dict)
    leaf: Leaf | None
    leaves: tuple[Leaf, ...] = ()
    matrix: Sequence[Sequence[float | None]] = ()
    raw: Any = None
    either: str | int = 0


def toy(**changes: Any) -> Toy:
    args: dict[str, Any] = {
        "i": 1, "x": 2.5, "s": "s", "b": True, "nullable": None, "kind": "a", "vec": (1.0, 2.0),
        "pair": ("p", "q"), "names": {"1": None}, "leaf": Leaf(n=3),
        "leaves": (Leaf(n=4), Leaf(n=5)), "matrix": [[1.0, None]],
    }
    args.update(changes)
    return Toy(**args)


def test_the_schema_follows_the_annotations() -> None:
    leaf = {"type": "object", "description": "A leaf.", "properties": {"n": {"type": "integer"}},
            "required": ["n"]}
    assert json_schema(Toy) == {
        "title": "test.Toy",
        "type": "object",
        "description": "A toy record.",
        "properties": {
            "i": {"type": "integer"},
            "x": {"type": "number"},
            "s": {"type": "string", "description": "a string"},
            "b": {"type": "boolean"},
            "opt": {"type": ["number", "null"]},
            "hidden": {"type": ["integer", "null"]},
            "nullable": {"type": ["string", "null"]},
            "kind": {"type": "string", "enum": ["a", "b"]},
            "vec": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 3},
            "pair": {"type": "array", "items": {"type": "string"}, "minItems": 2, "maxItems": 2},
            "names": {"type": "object", "additionalProperties": {"type": ["string", "null"]}},
            "anything": {"type": "object"},
            "leaf": {**leaf, "type": ["object", "null"]},
            "leaves": {"type": "array", "items": leaf},
            "matrix": {"type": "array",
                       "items": {"type": "array", "items": {"type": ["number", "null"]}}},
            "raw": {},
            "either": {"type": ["string", "integer"]},
        },
        "required": ["i", "x", "s", "b", "nullable", "kind", "vec", "pair", "names", "leaf"],
    }
    jsonschema.Draft202012Validator.check_schema(json_schema(Toy))
    assert json_schema(Toy) is not json_schema(Toy)  # a copy: the caller may change it


def test_types_with_no_json_form_are_refused() -> None:
    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadSet(JsonRecord):
        x: set[int]

    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadTuple(JsonRecord):
        x: tuple[int, str]

    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadKeys(JsonRecord):
        x: Mapping[int, str]

    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadUnion(JsonRecord):
        x: Leaf | str

    @dataclass(frozen=True, slots=True, kw_only=True)
    class OmittedButRequired(JsonRecord):
        x: Annotated[int | None, OMIT_NONE]

    for bad in (BadSet, BadTuple, BadKeys):
        with pytest.raises(TypeError):
            json_schema(bad)
    with pytest.raises(TypeError, match="not all scalars"):
        BadUnion(x="s").to_json()
    with pytest.raises(TypeError, match="OMIT_NONE needs a default"):
        OmittedButRequired(x=1).to_json()
    with pytest.raises(TypeError, match="not a JsonRecord"):
        json_schema(Vehicle)


def test_to_json_writes_every_field_but_unset_omit_none_ones() -> None:
    out = toy().to_json()
    assert out == {"i": 1, "x": 2.5, "s": "s", "b": True, "opt": None, "nullable": None,
                   "kind": "a", "vec": [1.0, 2.0], "pair": ["p", "q"], "names": {"1": None},
                   "anything": {}, "leaf": {"n": 3}, "leaves": [{"n": 4}, {"n": 5}],
                   "matrix": [[1.0, None]], "raw": None, "either": 0}
    assert list(out) == [f for f in Toy.__dataclass_fields__ if f in out]  # declaration order
    assert "hidden" not in out  # OMIT_NONE and None: not written
    assert toy(hidden=2).to_json()["hidden"] == 2
    assert schema_errors(out, json_schema(Toy)) == []
    assert json.loads(encode_json(out)) == out


def test_from_json_builds_the_type_back() -> None:
    record = toy(opt=0.5, raw={"k": [1]}, either="e")
    assert Toy.from_json(json.loads(json.dumps(record.to_json()))) == record
    data = record.to_json()
    data["x"] = 2  # a JSON number without a fraction: still a float field
    data["i"] = 1.0  # and this is a JSON Schema integer: still an int field
    data["future_field"] = "ignored"  # written by a newer version
    back = Toy.from_json(data)
    assert back.x == 2.0 and type(back.x) is float
    assert back.i == 1 and type(back.i) is int
    assert back.vec == (1.0, 2.0) and isinstance(back.leaves[0], Leaf)
    assert back.matrix == [[1.0, None]]  # Sequence fields stay the lists they are


def test_a_broken_record_is_refused_naming_the_field() -> None:
    data = toy().to_json()
    data["leaves"][1]["n"] = "five"
    with pytest.raises(RecordError, match=r"^test\.Toy: \$\.leaves\[1\]\.n: expected integer, "
                                          r"got str 'five'$"):
        Toy.from_json(data)
    data = toy().to_json()
    del data["kind"]
    data["vec"] = [1.0]
    with pytest.raises(RecordError, match=r"\$\.vec: \[1\.0\] is too short \(and 1 more\)"):
        Toy.from_json(data, topic="/toy")
    with pytest.raises(RecordError, match="^/toy: expected a JSON object, got list$"):
        Toy.from_json([1], topic="/toy")
    data = toy().to_json()
    del data["i"]
    with pytest.raises(RecordError, match="missing field 'i'"):
        Toy.from_json(data, validate=False)


# --- our topics: what the daemon writes, and what the golden log holds ------------------------


def _solved() -> tuple[Problem, Any]:
    cov = np.array([[4.0, 0.5, 0.1], [0.5, 9.0, 0.2], [0.1, 0.2, 16.0]])
    problem = Problem.build(
        [Vehicle(id="1", position_m=np.array([1.0, 2.0, 3.0]), covariance_m2=cov),
         Vehicle(id="2", position_m=np.array([30.0, 2.0, 3.0]), covariance_m2=np.eye(3))],
        [Task(id="t1", position_m=np.array([10.0, 0.0, 0.0])),
         Task(id="t2", position_m=np.array([25.0, 5.0, 0.0]), covariance_m2=np.eye(3))],
        forbidden=[("2", "t1")],
    )
    return problem, solve(problem, "expected")


def _routed() -> M.RouteDecisionRecord:
    inp = RouteInput(
        vehicles=(VehicleInput(sysid=1, mean_enu_m=np.array([1.0, 2.0, 3.0]),
                               cov_enu_m2=np.eye(3) * 4.0, covariance_source="GPS_RAW_INT"),
                  VehicleInput(sysid=2, mean_enu_m=np.array([30.0, 2.0, 3.0]),
                               cov_enu_m2=np.eye(3), covariance_source="default")),
        tasks=(TaskSpec(id="t1", name="t1", enu_m=np.array([10.0, 0.0, 10.0])),
               TaskSpec(id="t2", name="t2", enu_m=np.array([25.0, 5.0, 10.0]),
                        cov_enu_m2=np.eye(3)),
               TaskSpec(id="t3", name="t3", enu_m=np.array([40.0, 5.0, 10.0]))),
        pinned={1: "t1"}, incumbent={1: ("t1", "t2")}, forbidden=((2, "t1"),),
        policy=RoutePolicy(enabled=True))
    return M.RouteDecisionRecord.from_json(route_log.route_record(
        decision_id=1, now_s=100.0, trigger="period", inp=inp, verdict=decide_routes(inp)))


def written_records() -> dict[str, JsonRecord]:
    """One record per topic of ours, built by the code the daemon writes them with."""
    problem, decision = _solved()
    heartbeat = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(
        mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    raw = T.raw_telemetry_record(data=heartbeat, link="udpin:127.0.0.1:14540",
                                 arrival_monotonic_s=12.5, msg_name="HEARTBEAT")
    assert raw is not None
    failed = TransferFailed(operation=Operation.UPLOAD, reason=FailureReason.ERROR_ACK,
                            fault=Fault.REMOTE, result=MavMissionResult.NO_SPACE,
                            detail="no space", attempts=1, retries=2, duration_s=0.4)
    return {
        T.RAW_TELEMETRY.name: raw,
        T.ALLOCATION_INPUT.name: R.build_allocation_input(
            decision_id=1, now_s=100.0, problem=problem, cost_name="distance",
            default_speed_m_s=None, policy="expected", policy_config=PolicyConfig(seed=7),
            frame={"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 488.0}, trigger="first decision",
            vehicle_meta={"1": {"sysid": 1, "compid": 1, "cov_source": "default",
                                "age_s": np.float64(0.2), "velocity_m_s": np.zeros(3)}},
            previous_plan={}, min_improvement=0.05, pinned={"3": "t9"}, fleet=[1, 2, 3]),
        T.DECISION.name: R.build_decision(
            decision_id=1, now_s=100.0, decision=decision, plan={1: "t1", 2: "t2"},
            changes={1: (None, "t1"), 2: (None, "t2")}, kept_incumbent=False,
            incumbent_cost=None, candidate_cost=decision.total_expected_cost,
            reason="first decision", rows=[{"sysid": 1, "task_id": "t1"}], table="vehicle task"),
        T.UPLOAD_RESULT.name: daemon_records.upload_record(
            sysid=2, task_id="t2", items=[MissionItem(seq=0), MissionItem(seq=1, x=473977420,
                                                                          y=85455940, z=20.0)],
            result=failed, attempt=1, duration_s=0.4, verified=False, detail="no space",
            now_s=101.0, differences=[ItemDifference(seq=1, field="param2", sent=2.0,
                                                     received=0.0, expected=0.0).as_record(),
                                      ItemDifference(seq=None, field="count", sent=2,
                                                     received=1).as_record()]),
        T.DAEMON_EVENTS.name: M.DaemonEventRecord(kind="start", message="gcs-alloc 0.1.0",
                                                  monotonic_s=0.0, details={"pipeline": {}}),
        T.ROUTES.name: _routed(),
    }


#: Per topic: a field of the written record to break, and the path the error must name.
BREAKS: dict[str, tuple[Any, str]] = {
    T.RAW_TELEMETRY.name: (lambda d: d.update(arrival_monotonic_s="soon"),
                           r"\$\.arrival_monotonic_s: expected number"),
    T.ALLOCATION_INPUT.name: (lambda d: d["vehicles"][1].update(position_m="north"),
                              r"\$\.vehicles\[1\]\.position_m: expected array"),
    T.DECISION.name: (lambda d: d["core"]["p_pair_optimal"][1].__setitem__(0, "x"),
                      r"\$\.core\.p_pair_optimal\[1\]\[0\]: expected number or null"),
    T.UPLOAD_RESULT.name: (lambda d: d["differences"][0].pop("received"),
                           r"\$\.differences\[0\]: 'received' is a required property"),
    T.DAEMON_EVENTS.name: (lambda d: d.update(kind=3), r"\$\.kind: expected string"),
    T.ROUTES.name: (lambda d: d["routes"].update({"1": "t1"}),
                    r"\$\.routes\.1: expected array"),
}


def our_topics() -> list[T.Topic]:
    return [t for t in T.STATIC_TOPICS if t.record is not None]


def test_every_topic_of_ours_registers_the_schema_generated_from_its_type() -> None:
    assert {t.name for t in our_topics()} == set(written_records()) == set(BREAKS)
    for topic in our_topics():
        assert topic.record is not None
        assert topic.schema == topic.record.json_schema()
        assert topic.schema_name == topic.record.SCHEMA_NAME == topic.schema["title"]
        jsonschema.Draft202012Validator.check_schema(topic.schema)
        assert json.loads(topic.schema_bytes()) == topic.schema


@pytest.mark.parametrize("name", [t.name for t in our_topics()])
def test_the_schema_accepts_what_is_written_and_refuses_it_broken(name: str) -> None:
    topic = T.topic_for(name)
    assert topic is not None and topic.record is not None
    record = written_records()[name]
    assert isinstance(record, topic.record)
    data = json.loads(encode_json(record.to_json()))  # what lands in the file
    assert schema_errors(data, topic.schema) == []
    assert jsonschema.Draft202012Validator(topic.schema).is_valid(data)
    assert topic.record.from_json(data) == record
    for required in topic.schema["required"]:
        broken = json.loads(json.dumps(data))
        del broken[required]
        with pytest.raises(RecordError, match=f"'{required}' is a required property"):
            topic.record.from_json(broken, topic=name)
    breaking, path = BREAKS[name]
    broken = json.loads(json.dumps(data))
    breaking(broken)
    with pytest.raises(RecordError, match=f"^{name}( decision 1)?: {path}"):
        topic.record.from_json(broken, topic=name)
    assert not jsonschema.Draft202012Validator(topic.schema).is_valid(broken)


def test_vehicle_meta_is_what_a_vehicle_entry_records() -> None:
    problem, _ = _solved()
    args: dict[str, Any] = {
        "decision_id": 1, "now_s": 1.0, "problem": problem, "cost_name": "distance",
        "default_speed_m_s": None, "policy": "expected", "policy_config": PolicyConfig(),
        "frame": None, "trigger": "t",
    }
    with pytest.raises(InputError, match=r"vehicle_meta\['1'\]: no field \['colour'\]"):
        R.build_allocation_input(**args, vehicle_meta={"1": {"colour": "red"}})
    rec = R.build_allocation_input(**args, vehicle_meta={"2": {"sysid": 2, "age_s": 1}})
    assert rec.vehicles[1].meta() == {"sysid": 2, "age_s": 1.0}
    assert rec.vehicles[0].meta() == {}


def test_the_writer_takes_a_record_of_the_topic_and_refuses_another() -> None:
    records = written_records()
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="test")
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    w.write(T.DECISION, records[T.DECISION.name], log_time_ns=1, publish_time_ns=1, now_s=0.0)
    with pytest.raises(InputError, match="carries DecisionRecord, not DaemonEventRecord"):
        w.write(T.DECISION, records[T.DAEMON_EVENTS.name], log_time_ns=1, publish_time_ns=1,
                now_s=0.0)
    w.finish(now_s=0.0)
    buf.seek(0)
    (m,) = read_finished(buf)
    assert m.data == records[T.DECISION.name].to_json()


def _without_added(again: Any, original: Any) -> Any:
    """``again`` without the fields ``original`` lacks that hold only a default (None, [], {}):
    the optional fields added since ``original`` was written, at any depth."""
    if isinstance(again, dict) and isinstance(original, dict):
        return {k: _without_added(v, original[k]) for k, v in again.items()
                if k in original or v not in (None, [], {})}
    if isinstance(again, list) and isinstance(original, list) and len(again) == len(original):
        return [_without_added(a, o) for a, o in zip(again, original, strict=True)]
    return again


def _reread(msgs: list[Any]) -> Iterator[tuple[Any, Any, Any, Any]]:
    """For each message of a topic with a record type: (message, type, record, its JSON again)."""
    for m in msgs:
        topic = T.topic_for(m.topic)
        if topic is None or topic.record is None:
            continue
        record = topic.record.from_json(m.data, topic=m.topic)
        yield m, topic.record, record, record.to_json()


def test_the_golden_log_reads_into_the_types() -> None:
    # Each record parses, and writing it back gives the same data, plus the fields added since
    # it was written at their defaults.
    msgs, summary = read_stream(GOLDEN)
    assert summary.end.value == "complete"
    seen = set()
    for m, kind, record, again in _reread(msgs):
        assert kind.from_json(again) == record
        assert _without_added(again, m.data) == m.data
        seen.add(m.topic)
    vehicle_states = {t for t in seen if t.startswith("/vehicle/") and t.endswith("/state")}
    # The golden demo plans one task per vehicle: no route decisions (/alloc/routes).
    assert vehicle_states and seen - vehicle_states == {t.name for t in our_topics()} - {
        T.ROUTES.name}


def test_records_of_log_schema_1_read_into_the_types() -> None:
    # Real records of gcs-alloc 0.1.0 (log schema 1, before the calibrated probabilities), with
    # the legacy Γs confidence: they parse and write back as they were, plus the newer optional
    # fields at their defaults (the legacy ones are kept, never written by the daemon itself).
    msgs, summary = read_stream(GOLDEN.parent / "legacy" / "golden-demo-v1.mcap")
    assert summary.log_schema_version == 1
    seen = set()
    for m, _kind, _record, again in _reread(msgs):
        # Schema 1 wrote its confidence as null when nothing was solved; the legacy field is
        # OMIT_NONE now, so a null one is not written back.
        data = {k: v for k, v in m.data.items() if k in again or v is not None}
        assert set(m.data) - set(data) <= {"confidence"}
        assert _without_added(again, data) == data
        seen.add(m.topic)
    assert seen == {t.name for t in our_topics()} - {T.ROUTES.name}  # routes came later
