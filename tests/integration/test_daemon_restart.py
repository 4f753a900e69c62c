"""A restarted daemon reads every vehicle's mission before deciding and does not upload a mission
that is already there (issue 7, "Faults survived"; the SIGKILL variant belongs to the chaos work).

The first tests drive the engine alone (no sockets): a seeded pair is kept, and a vehicle that
joins does not make the rest of the plan change for a marginal gain.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import daemon_harness as harness
import numpy as np
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.supervisor.engine import AllocationEngine, EngineConfig, TaskSpec, VehicleInput
from sitl_mock import Flavour, Fleet, default_fleet

TASKS_ENU = [(-10, 25), (10, 25), (-10, -25), (10, -25)]


def run_daemon(fleet, cfg, tasks, log_dir: Path, *, settle_s: float) -> Daemon:
    """Run a daemon until every vehicle holds the plan's mission, then ``settle_s`` more."""
    daemon = Daemon(harness.settings_for(cfg, tasks, log_dir, fleet=frozenset({1, 2, 3, 4})))

    async def go() -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: len(daemon.engine.plan) == 4
                                   and harness.holds_plan(fleet, daemon, tasks), 20.0), daemon.status()
            await asyncio.sleep(settle_s)

    asyncio.run(go())
    return daemon


def uploads_seen_by_vehicles(fleet) -> dict[int, int]:
    return {h.system_id: h.counters()["mission_uploads_started"] for h in fleet}


def _veh(sysid: int, x: float, y: float = 0.0) -> VehicleInput:
    return VehicleInput(sysid=sysid, mean_enu_m=np.array([x, y, 0.0]), cov_enu_m2=np.eye(3),
                        covariance_source="default")


def _engine() -> AllocationEngine:
    return AllocationEngine(
        EngineConfig(min_dwell_s=0.0, min_improvement=0.1),
        [TaskSpec(id="A", name="A", enu_m=np.array([0.0, 10.0, 0.0])),
         TaskSpec(id="B", name="B", enu_m=np.array([50.0, 10.0, 0.0]))])


def test_a_seeded_pair_is_kept_unless_a_change_is_worth_it():
    e = _engine()
    # Vehicle 1 holds A's mission (read back); B would be 7% cheaper for it: not worth a change.
    assert e.seed(1, "A", now_s=0.0)
    assert not e.seed(2, "A", now_s=0.0)  # one vehicle per task
    assert not e.seed(2, "C", now_s=0.0)  # no such task
    out = e.decide(1.0, [_veh(1, 26.0)], "first decision")
    assert out.plan == {1: "A"} and out.changes == {} and out.kept_incumbent


def test_a_joining_vehicle_does_not_reshuffle_the_plan_for_a_marginal_gain():
    e = _engine()
    e.decide(0.0, [_veh(1, 0.0)], "first decision")
    assert e.plan == {1: "A"}
    # 1 drifted to x=26, 2 joins at x=24: swapping would save 6.7% (< 10%): 1 keeps A.
    out = e.decide(1.0, [_veh(1, 26.0), _veh(2, 24.0)], "vehicle(s) joined: [2]")
    assert out.plan == {1: "A", 2: "B"} and out.changes == {2: (None, "B")}
    assert out.kept_incumbent and out.candidate_cost < out.incumbent_cost
    # Far enough that the change is worth it: taken.
    out = e.decide(2.0, [_veh(1, 50.0), _veh(2, 0.0)], "period")
    assert out.plan == {1: "B", 2: "A"}


@pytest.mark.integration
@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_a_restarted_daemon_keeps_the_missions_the_vehicles_already_hold(tmp_path: Path, flavour):
    cfg = default_fleet(4, base_port=harness.free_udp_base(4), flavour=flavour, boot_time_s=0.5,
                        spacing_m=20.0)
    tasks = harness.tasks_at(cfg.home, TASKS_ENU)
    with Fleet.start(cfg) as fleet:
        first = run_daemon(fleet, cfg, tasks, tmp_path / "first", settle_s=0.0)
        before = uploads_seen_by_vehicles(fleet)
        assert sum(before.values()) >= 4
        second = run_daemon(fleet, cfg, tasks, tmp_path / "second", settle_s=2.0)
        after = uploads_seen_by_vehicles(fleet)
    assert after == before  # not one MISSION_COUNT reached a vehicle
    assert second.stats.uploads_started == 0 and second.stats.missions_already_held == 4
    assert second.engine.plan == first.engine.plan
    assert all(u["result"] == "already held" for u in second.status()["uploads"].values())
    found = harness.events(second.log_path, "mission_found")
    assert len(found) == 4 and all("already holds" in e["message"] for e in found)
    # Both logs are whole, and the second one's decision is the first one's.
    logs = [list(read_finished(d.log_path)) for d in (first, second)]
    assert first.log_path != second.log_path
    last = [[m.data for m in msgs if m.topic == "/alloc/decision"][-1] for msgs in logs]
    assert last[0]["assignment"] == last[1]["assignment"]
    assert last[1]["changes"] == {}


@pytest.mark.integration
def test_after_a_restart_only_the_vehicles_without_their_mission_get_one(tmp_path: Path):
    """As after a crash mid-upload: vehicle 3 holds a truncated mission (ArduPilot writes items
    as they come), vehicle 4 none; 1 and 2 hold theirs."""
    cfg = default_fleet(4, base_port=harness.free_udp_base(4), flavour=Flavour.ARDUPILOT,
                        boot_time_s=0.5, spacing_m=20.0)
    tasks = harness.tasks_at(cfg.home, TASKS_ENU)
    with Fleet.start(cfg) as fleet:
        first = run_daemon(fleet, cfg, tasks, tmp_path / "first", settle_s=0.0)
        v3, v4 = fleet.vehicle(3), fleet.vehicle(4)
        v3.load_mission(v3.mission_items[:2])
        v4.load_mission([])
        before = uploads_seen_by_vehicles(fleet)
        second = run_daemon(fleet, cfg, tasks, tmp_path / "second", settle_s=1.0)
        after = uploads_seen_by_vehicles(fleet)
    assert {k: after[k] - before[k] for k in after} == {1: 0, 2: 0, 3: 1, 4: 1}
    assert second.stats.missions_already_held == 2 and second.stats.uploads_started == 2
    assert second.engine.plan == first.engine.plan
