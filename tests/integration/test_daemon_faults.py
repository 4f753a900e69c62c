"""Faults one vehicle brings, and how the daemon keeps the rest of the fleet going (issue 4,
"Done means"): a vehicle that goes silent has its task re-allocated and is re-admitted when it
returns; a vehicle that refuses missions is reported and held out while a slow one delays no
other."""

from __future__ import annotations

import asyncio
import dataclasses
import json
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import UploadPolicy
from gcs_alloc.telemetry.propagate import PropagationConfig
from sitl_mock import Fleet, MavMissionResult, VehicleFaults, default_fleet

pytestmark = pytest.mark.integration


def test_a_silent_vehicle_loses_its_task_to_another_and_is_readmitted_when_back(tmp_path: Path):
    # Vehicles at (-10,-10), (10,-10), (-10,10); T1 and T2 just south of vehicles 1 and 2.
    cfg = default_fleet(3, base_port=harness.free_udp_base(3), spacing_m=20.0, boot_time_s=0.0)
    tasks = harness.tasks_at(cfg.home, [(-10, -25), (10, -25)])
    settings = harness.settings_for(
        cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3}),
        propagation=PropagationConfig(staleness_timeout_s=1.0),
        engine=EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05))

    async def scenario(fleet: Fleet, daemon: Daemon) -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: harness.holds_plan(fleet, daemon, tasks), 15.0)
            assert daemon.engine.plan == {1: "T1", 2: "T2"}
            fleet.vehicle(1).silence(duration_s=3.0)
            # Vehicle 3, the idle one, takes T1 over: planned, uploaded, read back.
            assert await run.until(lambda: daemon.engine.plan.get(3) == "T1"
                                   and harness.holds_plan(fleet, daemon, tasks, {3}), 10.0), \
                daemon.status()
            assert 1 not in daemon.engine.plan
            # Back: re-admitted (it is in a decision again) and T1 is one vehicle's only.
            assert await run.until(lambda: 1 in daemon.last_decision.plan or any(
                r.sysid == 1 for r in daemon.last_decision.rows), 15.0)
            assert await run.until(lambda: harness.holds_plan(fleet, daemon, tasks) and all(
                harness.task_of_mission(h.mission_items, tasks) == daemon.engine.plan.get(h.system_id)
                for h in fleet), 15.0), daemon.status()

    with Fleet.start(cfg) as fleet:
        daemon = Daemon(settings)
        asyncio.run(scenario(fleet, daemon))
        assert fleet.vehicle(2).counters()["mission_uploads_accepted"] == 1  # T2 never moved
    reasons = [d.reason for d in daemon.decisions]
    assert "vehicle(s) left: [1]" in reasons and "vehicle(s) joined: [1]" in reasons
    msgs = list(read_finished(daemon.log_path))
    left = next(m.data for m in msgs if m.topic == "/alloc/decision"
                and m.data["reason"] == "vehicle(s) left: [1]")
    assert left["assignment"].get("3") == "T1" and "1" not in left["assignment"]


def test_a_refusing_vehicle_is_reported_and_a_slow_one_delays_no_other(tmp_path: Path):
    # 6 vehicles on a 20 m grid: (-20,-20) (0,-20) (20,-20) / (-20,0) (0,0) (20,0).
    # Tasks just beyond vehicles 1..4; 5 and 6 start idle.
    cfg = default_fleet(6, base_port=harness.free_udp_base(6), spacing_m=20.0, boot_time_s=0.0)
    faults = {1: VehicleFaults(mission_reject=MavMissionResult.DENIED),
              2: VehicleFaults(response_delay_s=0.35)}
    cfg = dataclasses.replace(cfg, vehicles=tuple(
        dataclasses.replace(v, faults=faults.get(v.system_id, v.faults)) for v in cfg.vehicles))
    tasks = harness.tasks_at(cfg.home, [(-20, -35), (0, -35), (20, -35), (-35, 0)])
    settings = harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset(range(1, 7)),
                                    uploads=UploadPolicy(refusal_hold_s=600.0))

    async def scenario(fleet: Fleet, daemon: Daemon) -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(
                lambda: 1 in daemon.holds and harness.holds_plan(fleet, daemon, tasks)
                and daemon.status()["uploads"].get("2", {}).get("verified"), 25.0), daemon.status()

    with Fleet.start(cfg) as fleet:
        daemon = Daemon(settings)
        asyncio.run(scenario(fleet, daemon))
        assert fleet.vehicle(1).mission_items == ()
    plan = daemon.engine.plan
    assert 1 not in plan and sorted(plan.values()) == ["T1", "T2", "T3", "T4"]
    assert plan[2] == "T2"
    # Reported: an event, the status file, the counters, and the operator was told.
    failed = harness.events(daemon.log_path, "upload_failed")
    assert [e["message"].split(":")[0] for e in failed] == ["vehicle 1"]
    assert "MAV_MISSION_DENIED" in failed[0]["message"] or "DENIED" in failed[0]["message"]
    status = json.loads((tmp_path / "status.json").read_text())
    assert "upload_failed" in status["held"]["1"]
    assert status["uploads"]["1"]["final"] and not status["uploads"]["1"]["verified"]
    assert daemon.stats.uploads_failed == 1
    assert any(t.startswith("gcs-alloc: veh 1 upload failed") for t in daemon.told)
    # The slow vehicle delayed no other: every other planned vehicle held its verified mission
    # before the slow one did (an order of logged events, not a duration: each upload being a
    # job of its own, started together and ended on its own answer, is pinned with a
    # hand-advanced clock in tests/unit/test_supervisor_uploads.py::
    # test_a_slow_vehicle_delays_no_other).
    uploads = [m.data for m in read_finished(daemon.log_path) if m.topic == "/mission/upload"
               and m.data["verified"]]
    done_at = {u["sysid"]: u["monotonic_s"] for u in uploads}
    took = {u["sysid"]: u["duration_s"] for u in uploads}
    others = [v for v in plan if v != 2]
    assert all(done_at[v] < done_at[2] for v in others if v in done_at), (done_at, took)


def test_a_log_that_cannot_be_written_is_said_and_counted_and_the_fleet_still_flies(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch):
    from gcs_alloc.errors import GcsAllocError
    from gcs_alloc.mcaplog.rotating import RotatingLogWriter

    cfg = default_fleet(2, base_port=harness.free_udp_base(2), spacing_m=20.0, boot_time_s=0.0)
    tasks = harness.tasks_at(cfg.home, [(-10, -25), (10, -25)])
    daemon = Daemon(harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2})))

    def disk_full(*args: object, **kwargs: object) -> None:
        raise GcsAllocError("no space left on device")

    monkeypatch.setattr(RotatingLogWriter, "write_raw_telemetry", disk_full)

    async def scenario(fleet: Fleet) -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: harness.holds_plan(fleet, daemon, tasks)
                                   and daemon.stats.messages > 20, 15.0)

    with caplog.at_level("ERROR", logger="gcs_alloc.daemon.runner"), Fleet.start(cfg) as fleet:
        asyncio.run(scenario(fleet))
    assert daemon.stats.log_write_errors > 10
    said = [r.getMessage() for r in caplog.records if "MCAP log" in r.getMessage()]
    assert said and "no space left on device" in said[0] and "raw telemetry" in said[0]
    assert len(said) <= 3  # at most every 10 s, not once per message
