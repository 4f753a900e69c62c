"""A log of schema 1 (before the calibrated probabilities) still reads and replays.

tests/data/legacy/golden-demo-v1.mcap is the golden demo log as gcs-alloc 0.1.0 wrote it with log
schema 1 (a real `gcs-alloc demo` run, the golden log until schema 2): the Γs "confidence" fields,
Γs always computed, no probabilities.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gcs_alloc.mcaplog import records as R
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.messages import DecisionRecord
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.mcaplog.schema import schema_errors
from gcs_alloc.replay import Status, replay_log
from gcs_alloc.replay.compare import replay_decision

LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy" / "golden-demo-v1.mcap"


def by_topic(topic: str) -> dict[int, dict[str, Any]]:
    msgs, summary = read_stream(LEGACY, topics=[topic])
    assert summary.log_schema_version == 1
    return {m.data["decision_id"]: m.data for m in msgs}


def test_the_legacy_records_are_what_schema_1_wrote() -> None:
    decisions = by_topic(T.DECISION.name)
    solved = [d for d in decisions.values() if d["core"] is not None]
    assert solved
    assert all("confidence" in d and "p_pair_optimal_min" not in d for d in decisions.values())
    assert all("confidence" in v for d in solved for v in d["core"]["vehicles"])
    inputs = by_topic(T.ALLOCATION_INPUT.name).values()
    assert all("confidence" not in i["policy_params"] for i in inputs)


def test_a_schema_1_decision_reads_with_none_for_the_probabilities() -> None:
    for data in by_topic(T.DECISION.name).values():
        assert schema_errors(data, T.DECISION_SCHEMA) == []
        logged = R.read_decision_record(data)
        assert logged.p_pair_optimal_min is None and logged.p_plan_optimal is None
        # The legacy Γs confidence is accepted and documented, not carried into the new fields.
        assert DecisionRecord.from_json(data).confidence == data["confidence"]
        if logged.decision is None:
            continue
        d = logged.decision
        assert d.confidence is None and d.p_plan_optimal is None
        assert d.gamma_s is not None and d.sigma_s is not None  # the framework always ran
        for o, raw in zip(d.vehicles, data["core"]["vehicles"], strict=True):
            assert o.p_pair_optimal is None and o.p_cost_over is None and o.cost_threshold is None
            assert o.weight_share == raw["weight_share"]  # Γs, as it was


def test_a_schema_1_input_reads_as_that_version_decided() -> None:
    for data in by_topic(T.ALLOCATION_INPUT.name).values():
        assert schema_errors(data, T.ALLOCATION_INPUT_SCHEMA) == []
        inp = R.read_allocation_input(data)
        # Schema 1: the framework always ran and no probabilities were estimated.
        assert inp.policy_config.framework is True
        assert inp.policy_config.confidence.samples == 0


def test_schema_1_decisions_replay_identically() -> None:
    inputs, decisions = by_topic(T.ALLOCATION_INPUT.name), by_topic(T.DECISION.name)
    assert set(inputs) == set(decisions)
    solved = 0
    for did in sorted(inputs):
        inp = R.read_allocation_input(inputs[did])
        logged = R.read_decision_record(decisions[did])
        result = replay_decision(inp, logged)
        assert result.status is Status.IDENTICAL, [str(d) for d in result.differences]
        assert result.max_deviation == 0.0
        if logged.decision is not None:
            solved += 1
            # Said, not hidden: the log predates these parameters.
            assert any("params.confidence is not in the log" in n for n in result.notes)
    assert solved >= 1


def test_a_schema_1_log_file_replays_also_from_its_telemetry() -> None:
    for from_telemetry in (False, True):
        report = replay_log(LEGACY, from_telemetry=from_telemetry)
        assert report.log_schema_version == 1 and report.software_version == "0.1.0"
        assert report.exit_code == 0, [str(d) for r in report.decisions for d in r.differences]
        assert len(report.decisions) == len(by_topic(T.DECISION.name))
