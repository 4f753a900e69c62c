"""The load benchmarks run end to end at a tiny size, so they cannot rot unnoticed.

(So does the calibration benchmark, with ``--quick``: its tables are printed, its figures in
range, its reliability diagram written.)

Each script runs as `make bench` runs it (a subprocess of the venv's python) with a handful of
vehicles for a second or two; the test checks the exit status, that the table was printed, and
the figures that do not depend on timing: nothing the fleet sent was lost by the daemon, every
joining vehicle was measured, every upload succeeded. No assertion on any time.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *args: str, timeout_s: float = 90.0) -> str:
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args],
                          capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    assert proc.returncode == 0, f"{script} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def _table_rows(out: str, *header_start: str) -> list[list[str]]:
    """The rows (split on blanks) of the table whose header begins with ``header_start``."""
    lines = out.splitlines()
    at = next(i for i, line in enumerate(lines) if tuple(line.split()[:len(header_start)])
              == header_start)
    rows = []
    for line in lines[at + 1:]:
        if not line.strip():
            break
        rows.append(line.split())
    return rows


def test_daemon_load_prints_its_tables_with_no_message_lost() -> None:
    out = _run("daemon_load.py", "--vehicles", "5", "--joiners", "2", "--duration-s", "1",
               "--join-interval-s", "0.3", "--tick-s", "0.1")
    assert "replan latency per joining vehicle" in out
    assert "where the daemon's time goes" in out
    msgs = _table_rows(out, "tick_s", "fleet", "sent")
    assert len(msgs) == 1
    tick, sent, read, decoded, to_daemon, lost = msgs[0][:6]
    assert tick == "0.10"
    assert int(sent) > 100  # 5 vehicles streaming for seconds
    assert int(sent) == int(read) == int(decoded) == int(to_daemon) and lost == "0"
    lat = _table_rows(out, "tick_s", "m", "n")
    assert len(lat) == 1
    assert lat[0][1] == "6-7" and lat[0][2] == "2"  # m, and both joiners measured
    assert all(v != "-" for v in lat[0][3:9])


def test_uploads_prints_its_table_and_every_upload_succeeds() -> None:
    out = _run("uploads.py", "--vehicles", "5", "--singles", "2", "--seeds", "0",
               "--telemetry", "heartbeat", "--loss", "0.02", "--items", "4")
    rows = _table_rows(out, "telemetry", "waits", "seed")
    assert [r[:3] for r in rows] == [["heartbeat", "adaptive", "0"], ["heartbeat", "spec", "0"]]
    for row in rows:
        total_s, ratio = float(row[5]), float(row[6])
        assert total_s > 0 and ratio > 0
        failed, accepted = int(row[13]), int(row[14])
        assert failed == 0
        assert accepted >= 5 + 2  # every concurrent job and both single ones reached the vehicles



def _markdown_table(out: str, title: str) -> list[dict[str, str]]:
    """The rows of the markdown table printed under the line ``title``, keyed by header."""
    lines = out.splitlines()
    at = lines.index(title)
    head = [c.strip() for c in lines[at + 1].strip("|").split("|")]
    rows = []
    for line in lines[at + 3:]:
        if not line.startswith("|"):
            break
        rows.append(dict(zip(head, (c.strip() for c in line.strip("|").split("|")), strict=True)))
    return rows


def test_calibration_prints_its_tables_and_writes_the_diagram(tmp_path: Path) -> None:
    png = tmp_path / "reliability.png"
    out = _run("calibration.py", "--quick", "--out", str(png), timeout_s=120.0)
    for event in ("pair", "cost over", "plan"):
        rows = _markdown_table(out, f"{event} events, all families pooled:")
        labels = [r["estimator"] for r in rows]
        assert "**LHS 128**" in labels and "MC 256" in labels and "LHS 64" in labels
        for r in rows:  # figures in range; nothing can beat the oracle floor
            ece, brier, floor = float(r["ECE"]), float(r["Brier"]), float(r["floor"])
            assert 0.0 <= ece <= 1.0
            assert 0.0 <= floor <= brier + 1e-9 <= 1.0 + 1e-9
            assert int(r["events"]) > 0
    assert "Γs κ=1 (old)" in [r["estimator"] for r in
                              _markdown_table(out, "pair events, all families pooled:")]
    # the incumbent's figures (another plan, from the same draws) are scored too
    other = _markdown_table(out, "pair (other plan) events, all families pooled:")
    assert "**LHS 128**" in [r["estimator"] for r in other]
    families = _markdown_table(out, "pair events by family (ECE · rms error · Brier/base):")
    assert {"uniform", "fleet 50-80", "3-D", "forbidden"} <= {r["family"] for r in families}
    assert png.stat().st_size > 10_000
    assert f"reliability diagram: {png}" in out


#: The churn benchmark's metrics, as its tables head them (each cell "mean / worst").
CHURN_METRICS = ("retasked", "stopped", "abandoned m", "flown m", "done s", "regret m",
                 "uploads", "σ max m")


def test_churn_quick_prints_every_metric_and_does_every_task() -> None:
    # Two runs of today's daemon against the mock fleet (the late PX4 vehicle, and the
    # steady control), ~30 s. Sane figures only: nothing about time, nor about which way the
    # late vehicle's first decision went (a race: see the benchmark's docstring).
    out = _run("churn.py", "--quick", "--policy", "today", timeout_s=120.0)
    for scenario in ("late-px4", "steady"):
        [today] = [r for r in _markdown_table(out, f"{scenario}, 1 seed(s):")
                   if r["policy"] == "today"]
        assert today["runs"] == today["all done"] == "1", today
        for metric in CHURN_METRICS:
            mean, worst = (float(x) for x in today[f"{metric} mean / worst"].split(" / "))
            assert math.isfinite(mean) and 0.0 <= mean <= worst, (metric, today)
        assert float(today["flown m mean / worst"].split(" / ")[0]) > 100.0  # they flew
        assert float(today["uploads mean / worst"].split(" / ")[0]) >= 3  # one per task at least
        assert float(today["σ max m mean / worst"].split(" / ")[0]) > 0.0
    runs = _markdown_table(out, "Every run:")
    assert [(r["scenario"], r["all done"]) for r in runs] == [("late-px4", "yes"),
                                                               ("steady", "yes")]
