"""``gcs-alloc replay`` on small synthetic logs written by the real engine, writer and records.

Covers: an identical replay passes; a deliberately changed decision is caught and named; the
what-if reports a cost difference; truncated copies at many offsets replay as far as they go; a
log of another schema version, a missing file and a non-MCAP file are refused with exit 2.
"""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_alloc.alloc import solve
from gcs_alloc.cli import replay as cli
from gcs_alloc.mcaplog import records as R
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog import writer as writer_module
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mcaplog.writer import McapLogWriter
from gcs_alloc.replay import Status, replay_log
from gcs_alloc.replay.testing import write_synthetic_log

#: A seed whose fleet makes the `mean` policy choose differently from `expected` (found by scan).
WHAT_IF_SEED = 15
WHAT_IF_OPTS: dict[str, Any] = {"sigma_range_m": (5.0, 40.0), "spread_m": 40.0}


def run_cli(*argv: str) -> tuple[int, str, str]:
    parser = argparse.ArgumentParser(prog="gcs-alloc")
    cli.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["replay", *argv])
    out, err = io.StringIO(), io.StringIO()
    code = args.run(args, out=out, err=err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def log_bytes() -> bytes:
    buf = io.BytesIO()
    info = write_synthetic_log(buf, steps=6)
    # The log must exercise the interesting paths: solved, nothing-to-solve, kept incumbents.
    assert 0 < info.solved < len(info.decisions)
    assert any(ed.kept_incumbent for ed in info.decisions)
    return buf.getvalue()


@pytest.fixture()
def log_path(tmp_path: Path, log_bytes: bytes) -> Path:
    path = tmp_path / "run.mcap"
    path.write_bytes(log_bytes)
    return path


def rewrite(src: bytes, dest: Path, edit: Any) -> None:
    """Copy a finished log message by message, letting ``edit(topic, data)`` change messages."""
    w = McapLogWriter(dest, software_version="synthetic")
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    for m in read_finished(io.BytesIO(src)):
        data = edit(m.topic, json.loads(json.dumps(m.data)))
        if data is not None:
            w.write(m.topic, data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns,
                    now_s=0.0)
    w.finish(now_s=0.0)


def test_an_unchanged_log_replays_identically_bit_for_bit(log_path: Path) -> None:
    code, out, err = run_cli(str(log_path))
    assert code == 0, out + err
    assert "6 decisions" in out and "6 identical, 0 differing" in out
    assert "0 (bit for bit)" in out and "complete" in out and "OK" in out
    report = replay_log(log_path)
    assert report.exit_code == 0 and all(d.max_deviation == 0.0 for d in report.decisions)
    assert [d.t_s for d in report.decisions] == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]


@pytest.fixture(scope="module")
def uncertain_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Vehicles close together and very uncertain: pairs in doubt, probabilities not 0 or 1."""
    path = tmp_path_factory.mktemp("uncertain") / "uncertain.mcap"
    write_synthetic_log(path, steps=3, seed=WHAT_IF_SEED, **WHAT_IF_OPTS)
    return path


def test_the_probabilities_are_rederived_bit_for_bit(uncertain_log: Path) -> None:
    # Replay compares them; here the re-solve of every logged input is held against the logged
    # probabilities directly, so "identical" cannot mean "not compared".
    report = replay_log(uncertain_log)
    assert report.exit_code == 0 and all(d.max_deviation == 0.0 for d in report.decisions)
    inputs = {m.data["decision_id"]: R.read_allocation_input(m.data)
              for m in read_finished(uncertain_log) if m.topic == T.ALLOCATION_INPUT.name}
    checked = uncertain = 0
    for m in read_finished(uncertain_log):
        if m.topic != T.DECISION.name or m.data["core"] is None:
            continue
        logged = R.read_decision_record(m.data)
        inp = inputs[logged.decision_id]
        assert inp.problem is not None and logged.decision is not None
        assert inp.policy_config.confidence.seed == 0  # the log's, not a default by chance
        assert inp.policy_config.confidence.sampling == "latin-hypercube"
        conf = logged.decision.confidence
        assert conf is not None and conf.draw_optima is None  # no draws in the log
        again = solve(inp.problem, inp.policy, cost=inp.cost, config=inp.policy_config)
        assert again.confidence is not None
        assert np.array_equal(conf.pair_optimal, again.confidence.pair_optimal)
        assert np.array_equal(conf.cost_over, again.confidence.cost_over, equal_nan=True)
        assert conf.p_plan_optimal == again.confidence.p_plan_optimal
        p_min, p_plan = R.applied_confidence(again, logged.plan)
        assert (p_min, p_plan) == (logged.p_pair_optimal_min, logged.p_plan_optimal)
        assert p_plan is not None
        checked += 1
        uncertain += int(((conf.pair_optimal > 0.0) & (conf.pair_optimal < 1.0)).sum())
    assert checked >= 2
    assert uncertain > 0  # some pairs are in doubt: the figures are not all 0 or 1


def test_a_changed_confidence_seed_makes_the_probabilities_differ(uncertain_log: Path,
                                                                   tmp_path: Path) -> None:
    # The decisions' figures are re-derived from the logged seed: under another seed the same
    # inputs give other draws, and replay must name the probability matrices (it would not if
    # it compared the logged figures with themselves or ignored them).
    def reseed(topic: str, data: Any) -> Any:
        if topic == T.ALLOCATION_INPUT.name:
            data["policy_params"]["confidence"]["seed"] += 1
        return data

    path = tmp_path / "reseeded.mcap"
    rewrite(uncertain_log.read_bytes(), path, reseed)
    report = replay_log(path)
    assert report.exit_code == 1
    solved = [d for d in report.decisions if "nothing to solve" not in d.notes]
    assert solved and all(d.status is Status.DIFFERENT for d in solved)
    fields = {d.field.split("[")[0] for r in solved for d in r.differences}
    assert {"params.confidence", "p_pair_optimal", "p_cost_over"} <= fields
    # Nothing else moved: the assignment and the costs do not depend on these draws.
    assert not any(f.startswith(("assignment", "expected_cost", "gamma0")) for f in fields)


def test_a_log_without_sampling_is_replayed_with_independent_draws(uncertain_log: Path,
                                                                   tmp_path: Path) -> None:
    # Logs from before the hypercube record no "sampling": their inputs are re-solved with
    # independent draws, so stripping it from a hypercube log must change the figures (it would
    # not if the reader fell back to the current default).
    def strip(topic: str, data: Any) -> Any:
        if topic == T.ALLOCATION_INPUT.name:
            del data["policy_params"]["confidence"]["sampling"]
        return data

    path = tmp_path / "no-sampling.mcap"
    rewrite(uncertain_log.read_bytes(), path, strip)
    inputs = [R.read_allocation_input(m.data) for m in read_finished(path)
              if m.topic == T.ALLOCATION_INPUT.name]
    assert inputs and all(i.policy_config.confidence.sampling == "independent" for i in inputs)
    report = replay_log(path)
    solved = [d for d in report.decisions if "nothing to solve" not in d.notes]
    fields = {d.field.split("[")[0] for r in solved for d in r.differences}
    assert report.exit_code == 1 and {"params.confidence", "p_pair_optimal"} <= fields


def test_a_changed_assignment_is_caught_and_named(log_bytes: bytes, tmp_path: Path) -> None:
    def swap(topic: str, data: Any) -> Any:
        if topic == T.DECISION.name and data["decision_id"] == 1:
            core = data["core"]
            a, b = core["vehicle_ids"][:2]
            core["assignment"][a], core["assignment"][b] = (core["assignment"][b],
                                                            core["assignment"][a])
        return data

    path = tmp_path / "changed.mcap"
    rewrite(log_bytes, path, swap)
    code, out, _ = run_cli(str(path))
    assert code == 1
    assert "5 identical, 1 differing" in out and "decision 1 (t=0.0 s" in out
    assert "assignment['1']" in out and "assignment['2']" in out and "FAIL" in out
    code, out, _ = run_cli(str(path), "--json")
    doc = json.loads(out)
    assert code == 1 and doc["differing"] == 1 and doc["exit_code"] == 1
    bad = [r for r in doc["results"] if r["status"] == "different"]
    assert [r["decision_id"] for r in bad] == [1]
    assert {d["field"] for d in bad[0]["differences"]} >= {"assignment['1']", "assignment['2']"}


@pytest.mark.parametrize("policy, matrix", [("expected", "p_cost_over"), ("paper", "gamma_s")])
def test_a_changed_figure_beyond_the_tolerance_is_caught(log_bytes: bytes, tmp_path: Path,
                                                         policy: str, matrix: str) -> None:
    # A probability of every decision, and Γs where the framework ran (the paper policy).
    if policy != "expected":
        buf = io.BytesIO()
        write_synthetic_log(buf, steps=6, policy=policy)
        log_bytes = buf.getvalue()

    def nudge(topic: str, data: Any) -> Any:
        if topic == T.DECISION.name and data["decision_id"] == 3:
            row = data["core"][matrix][0]
            row[0] = row[0] + 1e-6 if row[0] < 0.5 else row[0] - 1e-6
        return data

    path = tmp_path / "nudged.mcap"
    rewrite(log_bytes, path, nudge)
    code, out, _ = run_cli(str(path))
    assert code == 1 and f"{matrix}['1', 'T1']" in out and "decision 3" in out
    code, out, _ = run_cli(str(path), "--tolerance", "1e-5")
    assert code == 0, out


def test_a_changed_hysteresis_verdict_is_caught(log_bytes: bytes, tmp_path: Path) -> None:
    def flip(topic: str, data: Any) -> Any:
        if topic == T.DECISION.name and data["kept_incumbent"]:
            data["kept_incumbent"] = False
            data["applied"] = True
        return data

    path = tmp_path / "flipped.mcap"
    rewrite(log_bytes, path, flip)
    report = replay_log(path)
    assert report.exit_code == 1
    fields = {d.field for r in report.decisions for d in r.differences}
    assert "kept_incumbent" in fields


def test_what_if_reports_the_cost_of_both_plans_and_where_they_part(tmp_path: Path) -> None:
    path = tmp_path / "whatif.mcap"
    write_synthetic_log(path, steps=4, seed=WHAT_IF_SEED, **WHAT_IF_OPTS)
    code, out, _ = run_cli(str(path), "--policy", "mean")
    assert code == 0, out  # the logged decisions still replay
    assert "what-if: policy 'mean' against the logged 'expected'" in out
    code, out, _ = run_cli(str(path), "--policy", "mean", "--json")
    doc = json.loads(out)
    totals = doc["what_if"]
    assert totals["decisions_parting"] >= 1
    # `expected` minimises the expected cost on this very matrix: `mean` can only cost more.
    assert totals["what_if_cost"] > totals["logged_cost"] and totals["delta"] > 0
    parting = [r["what_if"] for r in doc["results"] if r["what_if"] and r["what_if"]["parts"]]
    assert parting and all(w["delta"] > 0 for w in parting)
    part = parting[0]["parts"][0]
    assert part["logged_task"] != part["what_if_task"]
    per = sum(r["what_if"]["what_if_cost"] for r in doc["results"] if r["what_if"])
    assert per == pytest.approx(totals["what_if_cost"])


def test_the_window_keeps_only_the_decisions_inside_it(log_path: Path) -> None:
    report = replay_log(log_path, start_s=15.0, end_s=40.0)
    assert [d.decision_id for d in report.decisions] == [3, 4, 5]
    assert report.outside_window == 3
    code, out, _ = run_cli(str(log_path), "--start", "15", "--end", "40")
    assert code == 0 and "3 decisions in [15.0, 40.0] s (3 outside)" in out
    code, _, err = run_cli(str(log_path), "--start", "40", "--end", "15")
    assert code == 2 and "--start" in err


def cut_offsets(size: int) -> list[int]:
    return sorted({size // 5, size // 3, size // 2, 2 * size // 3, 4 * size // 5, size - 300,
                   size - 40, size - 1})


def test_truncated_copies_replay_as_far_as_they_go(tmp_path: Path) -> None:
    # An unfinished log (no summary), flushed after every step, as a SIGKILL leaves it.
    buf = io.BytesIO()
    write_synthetic_log(buf, steps=6, finish=False)
    whole = buf.getvalue()
    full = replay_log(io.BytesIO(whole))
    assert full.truncated and full.exit_code == 0 and len(full.decisions) == 6
    seen = []
    for offset in cut_offsets(len(whole)):
        path = tmp_path / f"cut-{offset}.mcap"
        path.write_bytes(whole[:offset])
        code, out, err = run_cli(str(path), "--json")
        doc = json.loads(out)
        assert code == 0, (offset, doc)
        assert doc["truncated"] and doc["differing"] == 0 and doc["unreplayable"] == 0
        assert doc["identical"] + doc["cut"] == doc["decisions"] <= 6
        seen.append(doc["identical"])
        code, out, err = run_cli(str(path))
        assert "CUT SHORT" in out and "cut short" in err
    # The further the cut, the more decisions replay; a cut in the last record loses at most
    # the last decision.
    assert seen == sorted(seen) and seen[0] < seen[-1] and seen[-1] >= 5
    # Cut inside the header's metadata, the log cannot even say what it is.
    path = tmp_path / "cut-header.mcap"
    path.write_bytes(whole[:100])
    code, _, err = run_cli(str(path))
    assert code == 2 and "cut short before its metadata" in err


def test_a_log_cut_between_an_input_and_its_decision_says_so(log_bytes: bytes,
                                                               tmp_path: Path) -> None:
    msgs = list(read_finished(io.BytesIO(log_bytes)))
    w = McapLogWriter(tmp_path / "cut.mcap", software_version="synthetic")
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    for m in msgs:
        w.write(m.topic, m.data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns,
                now_s=0.0)
        w.flush(now_s=0.0)
        if m.topic == T.ALLOCATION_INPUT.name and m.data["decision_id"] == 4:
            break  # killed right after logging decision 4's input
    w.close_unfinished()
    report = replay_log(tmp_path / "cut.mcap")
    assert report.truncated and report.exit_code == 0
    assert [d.status for d in report.decisions] == [Status.IDENTICAL] * 3 + [Status.CUT]


def test_a_decision_without_its_input_in_a_complete_log_fails(log_bytes: bytes,
                                                              tmp_path: Path) -> None:
    path = tmp_path / "noinput.mcap"
    rewrite(log_bytes, path, lambda topic, data: None if (
        topic == T.ALLOCATION_INPUT.name and data["decision_id"] == 2) else data)
    code, out, _ = run_cli(str(path))
    assert code == 1 and "unreplayable" in out and "without its allocation input" in out


def test_a_malformed_record_fails_that_decision_and_names_the_field(log_bytes: bytes,
                                                                    tmp_path: Path) -> None:
    def spoil(topic: str, data: Any) -> Any:
        if topic == T.ALLOCATION_INPUT.name and data["decision_id"] == 5:
            data["vehicles"][0]["covariance_m2"] = "big"
        return data

    path = tmp_path / "spoilt.mcap"
    rewrite(log_bytes, path, spoil)
    code, out, _ = run_cli(str(path))
    assert code == 1 and "decision 5" in out and "$.vehicles[0].covariance_m2" in out


def test_another_log_schema_version_is_refused_clearly(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(writer_module, "LOG_SCHEMA_VERSION", 99)
    path = tmp_path / "future.mcap"
    write_synthetic_log(path, steps=2)
    monkeypatch.undo()
    code, out, err = run_cli(str(path))
    assert code == 2 and out == ""
    assert "log schema version 99" in err and "reads versions 1 and 2 only" in err
    assert "gcs-alloc synthetic" in err


def test_unreadable_files_exit_2(tmp_path: Path) -> None:
    code, _, err = run_cli(str(tmp_path / "missing.mcap"))
    assert code == 2 and "cannot open" in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an MCAP file at all, just text" * 10)
    code, _, err = run_cli(str(junk))
    assert code == 2 and "not an MCAP log" in err
    code, _, err = run_cli(str(tmp_path))  # a directory
    assert code == 2


def test_a_log_without_gcs_alloc_metadata_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        w.finish()
    code, _, err = run_cli(str(path))
    assert code == 2 and "no log_schema_version" in err


def test_a_malformed_record_is_reported_once(log_bytes: bytes, tmp_path: Path) -> None:
    def spoil(topic: str, data: Any) -> Any:
        if topic == T.ALLOCATION_INPUT.name and data["decision_id"] == 5:
            data["policy"] = 12
        return data

    path = tmp_path / "spoilt.mcap"
    rewrite(log_bytes, path, spoil)
    report = replay_log(path)
    bad = [d for d in report.decisions if d.status is not Status.IDENTICAL]
    assert [(d.decision_id, d.status) for d in bad] == [(5, Status.UNREPLAYABLE)]
    assert len(report.decisions) == 6


def test_progress_is_reported_in_bytes_for_files(log_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    replay_log(log_path, progress=lambda done, total: calls.append((done, total)))
    size = log_path.stat().st_size
    assert calls and calls[-1] == (size, size) and all(0 <= d <= t == size for d, t in calls)
