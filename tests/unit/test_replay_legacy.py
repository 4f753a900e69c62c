"""A log of schema 1 (before the calibrated probabilities) still reads and replays.

tests/data/legacy/golden-demo-v1-decisions.jsonl holds every ``/alloc/input`` and
``/alloc/decision`` of the golden demo log as it was written by gcs-alloc 0.1.0 with log schema 1
(the Γs "confidence" fields, Γs always computed, no probabilities), one message per line:
``{"topic", "log_time_ns", "publish_time_ns", "data"}``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from gcs_alloc.mcaplog import records as R
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog import writer as writer_module
from gcs_alloc.mcaplog.messages import DecisionRecord
from gcs_alloc.mcaplog.schema import schema_errors
from gcs_alloc.mcaplog.writer import McapLogWriter
from gcs_alloc.replay import Status, replay_log
from gcs_alloc.replay.compare import replay_decision

LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy" / "golden-demo-v1-decisions.jsonl"


def legacy_messages() -> list[dict[str, Any]]:
    return [json.loads(line) for line in LEGACY.read_text().splitlines()]


def by_topic(topic: str) -> dict[int, dict[str, Any]]:
    return {m["data"]["decision_id"]: m["data"] for m in legacy_messages() if m["topic"] == topic}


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
        if logged.decision is None:
            continue
        d = logged.decision
        assert d.confidence is None and d.p_plan_optimal is None
        assert d.gamma_s is not None and d.sigma_s is not None  # the framework always ran
        for o, raw in zip(d.vehicles, data["core"]["vehicles"], strict=True):
            assert o.p_pair_optimal is None and o.p_cost_over is None and o.cost_threshold is None
            assert o.weight_share == raw["weight_share"]  # Γs, as it was
        # The legacy Γs confidence is accepted and documented, not carried into the new fields.
        record = DecisionRecord.from_json(data)
        assert record.confidence == data["confidence"]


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
            assert any("params.confidence is not in the log" in n for n in result.notes)
    assert solved >= 1


def test_a_schema_1_log_file_replays(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(writer_module, "LOG_SCHEMA_VERSION", 1)
    path = tmp_path / "v1.mcap"
    w = McapLogWriter(path, software_version="0.1.0")
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    for m in legacy_messages():
        w.write(m["topic"], m["data"], log_time_ns=m["log_time_ns"],
                publish_time_ns=m["publish_time_ns"], now_s=0.0)
    w.finish(now_s=0.0)
    monkeypatch.undo()
    report = replay_log(path)
    assert report.log_schema_version == 1 and report.software_version == "0.1.0"
    assert report.exit_code == 0 and len(report.decisions) == len(by_topic(T.DECISION.name))
