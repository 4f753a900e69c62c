"""Twenty mock vehicles, clean and with 20% packet loss both ways: every one ends up holding the
mission of the logged decision, read back from the vehicle itself (issue 4, "Done means")."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import daemon_harness as harness
import numpy as np
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mission.client import MissionProtocolConfig
from gcs_alloc.supervisor.policy import StartPolicy
from sitl_mock import Fleet

pytestmark = pytest.mark.integration

N = 20


@pytest.mark.parametrize("loss", [0.0, 0.2], ids=["clean", "loss20"])
def test_twenty_vehicles_hold_the_missions_of_the_logged_decision(tmp_path: Path, loss: float):
    cfg = harness.mixed_fleet(N, loss=loss, seed=7)
    rng = np.random.default_rng(11)
    tasks = harness.tasks_at(cfg.home, [(float(x), float(y)) for x, y in rng.uniform(-120, 120, (N, 2))])
    with Fleet.start(cfg) as fleet:
        # Over loopback the spec's timeouts (1.5 s, 0.25 s per item) are all waiting: shorter
        # ones keep the lossy run fast; what is retried, and how, is the same.
        protocol = MissionProtocolConfig(timeout_s=0.5, item_timeout_s=0.15) if loss else \
            MissionProtocolConfig()
        daemon = Daemon(harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset(range(1, N + 1)),
                                             mission_protocol=protocol))

        def done() -> bool:
            return len(daemon.engine.plan) == N and harness.holds_plan(fleet, daemon, tasks)

        ok = asyncio.run(harness.run_until(daemon, done, 28.0))
        assert ok, f"plan {daemon.engine.plan}\nuploads {daemon.status()['uploads']}\n{daemon.stats}"
        held = {h.system_id: harness.task_of_mission(h.mission_items, tasks) for h in fleet}
        dropped = sum(h.counters()["uplink_dropped"] + h.counters()["downlink_dropped"] for h in fleet)
    assert held == daemon.engine.plan
    assert sorted(held.values()) == sorted(t.id for t in tasks)
    assert daemon.stats.uploads_failed == 0
    msgs = list(read_finished(daemon.log_path))
    decisions = [m.data for m in msgs if m.topic == "/alloc/decision"]
    assert decisions[-1]["assignment"] == {str(k): v for k, v in sorted(held.items())}
    verified = {m.data["sysid"] for m in msgs if m.topic == "/mission/upload" and m.data["verified"]}
    assert verified == set(held)
    if loss:
        assert dropped > 100  # the loss was real ...
        assert daemon.stats.upload_retries > 0  # ... and the protocol had to work through it
    else:
        # One decision with the whole fleet: nobody got a mission twice.
        assert daemon.stats.uploads_started == N


def test_started_missions_are_flown_and_a_vehicle_at_its_task_keeps_its_mission(tmp_path: Path):
    """With ``auto_start`` the vehicles fly (10x real time); a done task frees its vehicle in
    the plan but its mission (hold at the task) is left alone: no clear, no new upload."""
    from sitl_mock import Flavour, default_fleet

    cfg = default_fleet(4, base_port=harness.free_udp_base(4), flavour=Flavour.ARDUPILOT,
                        boot_time_s=0.5, spacing_m=20.0, speedup=10.0)
    tasks = harness.tasks_at(cfg.home, [(-10, 45), (10, 45), (-10, -45), (10, -45)])
    with Fleet.start(cfg) as fleet:
        daemon = Daemon(harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3, 4}),
                                             start=StartPolicy(auto=True), exit_when_done=True))
        asyncio.run(asyncio.wait_for(daemon.run(asyncio.Event()), 25.0))
        held = {h.system_id: harness.task_of_mission(h.mission_items, tasks) for h in fleet}
        modes = {h.truth().mode.name for h in fleet}
    assert sorted(daemon.engine.done_tasks) == ["T1", "T2", "T3", "T4"]
    assert daemon.engine.plan == {}
    assert sorted(held.values()) == ["T1", "T2", "T3", "T4"]  # still their own missions
    assert daemon.stats.uploads_started == 4 and not daemon.holds
    assert modes == {"AUTO"}
    # Done either way: the vehicle's MISSION_ITEM_REACHED ("vehicle 2 reached task T4") or its
    # position within the radius ("task T4 reached (within acceptance radius)"), whichever first
    # (ArduCopter keeps no per-item radius, so either can win).
    reached = harness.events(daemon.log_path, "task_done")
    assert sorted(re.search(r"task (\S+)", e["message"]).group(1) for e in reached) == [
        "T1", "T2", "T3", "T4"]
