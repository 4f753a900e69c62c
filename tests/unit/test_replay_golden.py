"""The golden log: written by the daemon against the mock fleet (`gcs-alloc demo`), replayed here.

tests/data/golden-demo.mcap is a real run of `make demo`'s loop (paper scenario 2, four mock
vehicles of both flavours). Regenerate it with `gcs-alloc demo` and copy the log it names, when a
deliberate change of the log or of the decisions makes these tests fail (last: log schema 2, the
calibrated probabilities). The one it replaced, of log schema 1, is kept as
tests/data/legacy/golden-demo-v1.mcap (test_replay_legacy).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_finished, read_stream
from gcs_alloc.mcaplog.schema import schema_errors

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden-demo.mcap"
GCS_ALLOC = str(Path(sys.executable).with_name("gcs-alloc"))


def replay(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([GCS_ALLOC, "replay", *args], capture_output=True, text=True, timeout=120)


def test_golden_log_replays_bit_for_bit():
    proc = replay(str(GOLDEN), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout)
    assert out["decisions"] >= 1
    assert out["differing"] == 0


def test_golden_log_replays_from_its_raw_telemetry():
    proc = replay(str(GOLDEN), "--from-telemetry")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "pipeline settings logged" in proc.stdout


def test_golden_log_what_if_names_both_plans():
    proc = replay(str(GOLDEN), "--policy", "mean")
    assert proc.returncode == 0
    assert "total" in proc.stdout and "what-if" in proc.stdout


def test_a_changed_decision_in_the_golden_log_is_caught(tmp_path: Path):
    from gcs_alloc.mcaplog.writer import McapLogWriter

    msgs = list(read_finished(GOLDEN))
    out = tmp_path / "tampered.mcap"
    w = McapLogWriter(out, software_version="0.1.0")
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    tampered = False
    for m in msgs:
        data = m.data
        if m.topic == "/alloc/decision" and not tampered and data["core"] is not None:
            a = data["core"]["assignment"]
            keys = [k for k, v in a.items() if v is not None]
            if len(keys) >= 2:
                a[keys[0]], a[keys[1]] = a[keys[1]], a[keys[0]]
                tampered = True
        if m.topic.startswith("/vehicle/"):
            continue
        w.write(m.topic, data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns, now_s=0.0)
    w.finish(now_s=0.0)
    assert tampered
    proc = replay(str(out))
    assert proc.returncode == 1
    assert "assignment" in proc.stdout


def test_cut_copies_of_the_golden_log_replay_as_far_as_they_go(tmp_path: Path):
    data = GOLDEN.read_bytes()
    full = json.loads(replay(str(GOLDEN), "--json").stdout)["decisions"]
    counts = []
    for fraction in (0.3, 0.8, 0.97):
        cut = tmp_path / f"cut-{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        proc = replay(str(cut))
        assert proc.returncode == 0, proc.stdout + proc.stderr  # what is there replays
        assert "CUT SHORT" in proc.stdout and "cut short" in proc.stderr
        counts.append(int(proc.stdout.splitlines()[1].split()[0]))
    assert counts == sorted(counts) and counts[-1] <= full and counts[-1] >= 1


def test_every_message_of_the_golden_log_validates_against_its_schema():
    msgs, summary = read_stream(GOLDEN)
    assert summary.end.value == "complete"
    by_name = {t.schema_name: t.schema for t in topics.STATIC_TOPICS}
    by_name["foxglove.LocationFix"] = topics.vehicle_location_topic(1, 1).schema
    by_name["gcs_alloc.VehicleStatus"] = topics.vehicle_state_topic(1, 1).schema
    seen = set()
    for m in msgs:
        errors = schema_errors(m.data, by_name[m.schema_name])
        assert not errors, (m.topic, errors)
        seen.add(m.schema_name)
    assert {"foxglove.LocationFix", "foxglove.GeoJSON", "gcs_alloc.AllocationInput",
            "gcs_alloc.Decision", "gcs_alloc.UploadResult", "gcs_alloc.DaemonEvent",
            "gcs_alloc.RawTelemetry", "gcs_alloc.VehicleStatus", "foxglove.SceneUpdate",
            "foxglove.FrameTransforms", "foxglove.Log"} <= seen


def test_the_golden_log_carries_the_calibrated_probabilities():
    # Written with log schema 2: its solved decisions have P(optimal pair), P(cost over) and
    # P(optimal plan), the policy's (expected) framework did not run, and replay re-derives them
    # (test_golden_log_replays_bit_for_bit compares them).
    msgs, summary = read_stream(GOLDEN, topics=["/alloc/input", "/alloc/decision"])
    assert summary.metadata["gcs_alloc"]["log_schema_version"] == str(topics.LOG_SCHEMA_VERSION)
    solved = [m.data for m in msgs if m.topic == "/alloc/decision" and m.data["core"]]
    assert solved
    for d in solved:
        core = d["core"]
        assert core["policy"] == "expected" and core["gamma_s"] is None
        assert core["p_pair_optimal"] is not None and core["p_cost_over"] is not None
        assert 0.0 <= d["p_pair_optimal_min"] <= 1.0 and 0.0 <= d["p_plan_optimal"] <= 1.0
        assert all(0.0 <= r["p_pair_optimal"] <= 1.0 for r in d["rows"] if r["task_id"])
    inputs = [m.data for m in msgs if m.topic == "/alloc/input"]
    assert all(i["policy_params"]["confidence"]["samples"] > 0 for i in inputs)
