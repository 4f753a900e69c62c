"""The load benchmarks run end to end at a tiny size, so they cannot rot unnoticed.

Each script runs as `make bench` runs it (a subprocess of the venv's python) with a handful of
vehicles for a second or two; the test checks the exit status, that the table was printed, and
the figures that do not depend on timing: nothing the fleet sent was lost by the daemon, every
joining vehicle was measured, every upload succeeded. No assertion on any time.
"""

from __future__ import annotations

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
               "--telemetry", "heartbeat")
    rows = _table_rows(out, "telemetry", "waits", "seed")
    assert [r[:3] for r in rows] == [["heartbeat", "adaptive", "0"], ["heartbeat", "spec", "0"]]
    for row in rows:
        total_s, ratio = float(row[5]), float(row[6])
        assert total_s > 0 and ratio > 0
        failed, accepted = int(row[13]), int(row[14])
        assert failed == 0
        assert accepted >= 5 + 2  # every concurrent job and both single ones reached the vehicles
