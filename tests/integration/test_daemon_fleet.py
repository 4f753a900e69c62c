"""The daemon against the mock fleet over loopback UDP: missions of the logged decision arrive."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mcaplog.reader import read_finished
from sitl_mock import Flavour, Fleet, default_fleet

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_four_vehicles_get_the_missions_of_the_logged_decision(tmp_path: Path, flavour):
    base = harness.free_udp_base(4)
    cfg = default_fleet(4, base_port=base, flavour=flavour, boot_time_s=0.5, spacing_m=20.0)
    tasks = harness.tasks_at(cfg.home, [(-10, 25), (10, 25), (-10, -25), (10, -25)])
    with Fleet.start(cfg) as fleet:
        daemon = Daemon(harness.settings_for(cfg, tasks, tmp_path))
        ok = asyncio.run(harness.run_until(
            daemon, lambda: harness.holds_plan(fleet, daemon, tasks), 30.0))
        assert ok, f"plan {daemon.engine.plan}, stats {daemon.stats}"
        got = {h.system_id: harness.task_of_mission(h.mission_items, tasks) for h in fleet}
    assert got == daemon.engine.plan
    assert sorted(got.values()) == ["T1", "T2", "T3", "T4"]
    # Nearest tasks: the grid's corners go to the tasks beyond them.
    assert daemon.stats.uploads_succeeded >= 4
    log = daemon.log_path
    assert log is not None and log.exists()
    msgs = list(read_finished(log))
    topics_seen = {m.topic for m in msgs}
    assert {"/alloc/input", "/alloc/decision", "/mission/upload", "/daemon/events",
            "/telemetry/raw"} <= topics_seen
    decisions = [m for m in msgs if m.topic == "/alloc/decision"]
    assert decisions[-1].data["assignment"] == {str(k): v for k, v in sorted(got.items())}
    assert any(t.startswith("/vehicle/") for t in topics_seen)
    status = (tmp_path / "status.json").read_text()
    assert '"plan"' in status


def test_log_rotates_into_parts_that_each_replay(tmp_path: Path):
    import subprocess
    import time as _time

    base = harness.free_udp_base(4)
    cfg = default_fleet(4, base_port=base, boot_time_s=0.5, spacing_m=20.0)
    tasks = harness.tasks_at(cfg.home, [(-10, 25), (10, 25), (-10, -25), (10, -25)])
    with Fleet.start(cfg):
        settings = harness.settings_for(cfg, tasks, tmp_path, log_max_age_s=1.0)
        daemon = Daemon(settings)
        t_end = _time.monotonic() + 4.0
        asyncio.run(harness.run_until(daemon, lambda: _time.monotonic() > t_end, 20.0))
    parts = sorted(tmp_path.glob("*.mcap"))
    assert len(parts) >= 3
    total_decisions = 0
    for p in parts:
        msgs = list(read_finished(p))  # every part is finished
        total_decisions += sum(m.topic == "/alloc/decision" for m in msgs)
        proc = subprocess.run([str(Path(sys.executable).with_name("gcs-alloc")), "replay", str(p)],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert total_decisions == daemon.stats.decisions
