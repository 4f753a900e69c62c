"""A mixed mock fleet in one allocation: an ArduCopter, an ArduPlane, an ArduPilot Rover and a PX4
fixed-wing (and, in the last test, an ArduPlane QuadPlane), each found out from its HEARTBEAT (the
QuadPlane, which says FIXED_WING, from its Q_ENABLE), each given the mission shape and start sequence its
firmware wants, and only the tasks its kind may do (a pad for copters, a ground task for the rover).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mission.planner import EndAction, MissionTemplate
from gcs_alloc.replay.log import replay_log
from gcs_alloc.supervisor.policy import StartPolicy, StartupPolicy
from gcs_alloc.vehicle_types import VehicleType
from sitl_mock import Fleet
from sitl_mock.config import BootProfile, MockFleetConfig, VehicleConfig
from sitl_mock.constants import Airframe, Flavour, FlightMode
from sitl_mock.mavlink_vocab import MavCmd

pytestmark = pytest.mark.integration

PLANE = {"airframe": Airframe.PLANE, "cruise_speed_m_s": 16.0, "turn_radius_m": 35.0,
         "loiter_radius_m": 45.0, "climb_rate_m_s": 4.0}


def mixed_fleet(base_port: int) -> MockFleetConfig:
    boot = BootProfile.short(0.5)
    return MockFleetConfig(vehicles=(
        VehicleConfig(system_id=1, flavour=Flavour.ARDUPILOT, start_enu_m=(0.0, 0.0, 0.0),
                      boot=boot, cruise_speed_m_s=8.0),
        VehicleConfig(system_id=2, flavour=Flavour.ARDUPILOT, start_enu_m=(10.0, 0.0, 0.0),
                      boot=boot, **PLANE),
        VehicleConfig(system_id=3, flavour=Flavour.ARDUPILOT, start_enu_m=(-10.0, 0.0, 0.0),
                      boot=boot, airframe=Airframe.ROVER, cruise_speed_m_s=6.0),
        VehicleConfig(system_id=4, flavour=Flavour.PX4, start_enu_m=(0.0, -10.0, 0.0),
                      boot=boot, **PLANE),
    ), base_port=base_port, speedup=4.0, seed=5)


def test_a_mixed_fleet_flies_each_kind_its_own_way(tmp_path: Path) -> None:
    cfg = mixed_fleet(harness.free_udp_base(4))
    # T1: a landing pad, copters only; T2: a ground task, the rover only; T3, T4: anyone (the
    # copter and the rover are nearer to both, but each has its own task to do).
    points = [(-30.0, 40.0), (-40.0, -30.0), (160.0, 120.0), (-140.0, 150.0)]
    tasks = harness.tasks_at(cfg.home, points, alt_rel_m=30.0)
    tasks = (replace(tasks[0], vehicle_types=(VehicleType.COPTER,)),
             replace(tasks[1], vehicle_types=(VehicleType.ROVER,)), tasks[2], tasks[3])
    with Fleet.start(cfg) as fleet:
        daemon = Daemon(harness.settings_for(
            cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3, 4}),
            start=StartPolicy(auto=True), startup=StartupPolicy(max_wait_s=10.0),
            template=MissionTemplate(takeoff_alt_rel_m=20.0, loiter_radius_m=45.0)))

        async def go() -> None:
            async with harness.Running(daemon) as run:
                assert await run.until(lambda: len(daemon.engine.done_tasks) == 4, 60.0), \
                    daemon.status()
                await asyncio.sleep(1.0)  # the planes circle on

        asyncio.run(go())
        truths = {h.system_id: h.truth() for h in fleet}
        missions = {h.system_id: h.mission_items for h in fleet}
    status = daemon.status()
    started = harness.events(daemon.log_path, "mission_started")
    flown_by = {e["details"]["task_id"]: e["details"]["sysid"] for e in started}
    assert flown_by["T1"] == 1 and flown_by["T2"] == 3, flown_by
    assert {flown_by["T3"], flown_by["T4"]} == {2, 4}, flown_by
    assert sorted(daemon.engine.done_tasks) == ["T1", "T2", "T3", "T4"]
    assert all(u["verified"] and u["start"] == "started" for u in status["uploads"].values()), \
        status["uploads"]
    assert not harness.events(daemon.log_path, "start_failed")
    steps = {e["details"]["sysid"]: e["message"] for e in started}
    for k in (1, 2, 3):  # ArduCopter, ArduPlane, Rover: each in its own GUIDED number
        assert "set mode GUIDED, arm, start mission" in steps[k], steps
    assert "start mission" in steps[4] and "arm" not in steps[4], steps  # PX4: one command
    # Each kind was read from its HEARTBEAT and given its own shape.
    assert {k: status["vehicle_types"][str(k)] for k in (1, 2, 3, 4)} == {
        1: "copter", 2: "plane", 3: "rover", 4: "plane"}
    plane = [it for it in missions[2] if it.command == MavCmd.NAV_TAKEOFF]
    assert len(plane) == 1 and plane[0].param1 == 15.0  # ArduPlane kept the climb pitch
    px4 = [it.command for it in missions[4]]  # PX4 wants a landing in a plane's mission
    assert px4[-3:] == [MavCmd.DO_LAND_START, MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND], px4
    rover = missions[3]
    assert not any(it.command == MavCmd.NAV_TAKEOFF for it in rover)
    assert all(it.z == 0.0 for it in rover[1:])
    # The planes never stop: they circle their last task in AUTO, at their speed.
    for k in (2, 4):
        t = truths[k]
        assert t.armed and t.mode is FlightMode.AUTO and not t.landed
        assert math.hypot(t.vel_enu_m_s[0], t.vel_enu_m_s[1]) == pytest.approx(16.0, rel=0.05)
    assert truths[3].alt_rel_m == 0.0 and truths[1].alt_rel_m > 25.0
    # The planes' costs were their turning paths, and replay re-derives every decision.
    inputs = harness.messages(daemon.log_path, "/alloc/input")
    planes = [v for rec in inputs for v in rec["vehicles"] if v.get("sysid") in (2, 4)]
    assert planes and all(v["turn_radius_m"] == 50.0 and "heading_rad" in v for v in planes)
    assert not any("turn_radius_m" in v for rec in inputs for v in rec["vehicles"]
                   if v.get("sysid") in (1, 3))
    report = replay_log(daemon.log_path)
    assert report.failures == 0, [d.differences for d in report.decisions if d.differences]


def test_routes_give_each_kind_only_the_tasks_it_may_do(tmp_path: Path) -> None:
    from gcs_alloc.supervisor.engine import EngineConfig
    from gcs_alloc.supervisor.routing import RoutePolicy

    cfg = mixed_fleet(harness.free_udp_base(4))
    points = [(-30.0, 40.0), (30.0, 40.0), (-40.0, -30.0), (-60.0, -60.0), (160.0, 120.0),
              (-140.0, 150.0), (200.0, -100.0)]
    tasks = harness.tasks_at(cfg.home, points, alt_rel_m=30.0)
    kinds = {"T1": (VehicleType.COPTER,), "T2": (VehicleType.COPTER,),
             "T3": (VehicleType.ROVER,), "T4": (VehicleType.ROVER,)}
    tasks = tuple(replace(t, vehicle_types=kinds.get(t.id, ())) for t in tasks)
    engine = EngineConfig(replan_period_s=2.0, min_dwell_s=5.0, routes=RoutePolicy(enabled=True))
    with Fleet.start(cfg):
        daemon = Daemon(harness.settings_for(
            cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3, 4}), engine=engine,
            start=StartPolicy(auto=True), startup=StartupPolicy(max_wait_s=10.0),
            template=MissionTemplate(takeoff_alt_rel_m=20.0, loiter_radius_m=45.0)))

        async def go() -> None:
            async with harness.Running(daemon) as run:
                assert await run.until(lambda: len(daemon.engine.done_tasks) == 7, 90.0), \
                    daemon.status()

        asyncio.run(go())
    reached = {e["details"]["task_id"]: int(e["message"].split()[1])
               for e in harness.events(daemon.log_path, "task_item_reached")}
    assert reached["T1"] == reached["T2"] == 1, reached  # the copter's pads
    assert reached["T3"] == reached["T4"] == 3, reached  # the rover's ground tasks
    assert sorted(reached) == [f"T{k}" for k in range(1, 8)], reached
    report = replay_log(daemon.log_path)
    assert report.failures == 0, [d.differences for d in report.decisions if d.differences]


QUADPLANE = {"airframe": Airframe.VTOL, "cruise_speed_m_s": 16.0, "turn_radius_m": 35.0,
             "loiter_radius_m": 45.0, "climb_rate_m_s": 4.0, "descent_rate_m_s": 2.0,
             "vtol_speed_m_s": 4.0, "transition_s": 4.0}


def test_a_quadplane_is_found_out_hovers_at_its_pad_and_lands_on_it(tmp_path: Path) -> None:
    """A mock QuadPlane says FIXED_WING, as ArduPlane's does: the daemon asks its Q_ENABLE,
    flies it as a VTOL (vertical take-off, forward flight, DO_VTOL_TRANSITION to hover its hold,
    NAV_VTOL_LAND on the pad), and a pad only a VTOL may take is its; a plane beside it (Q_ENABLE
    0) stays a plane."""
    boot = BootProfile.short(0.5)
    cfg = MockFleetConfig(vehicles=(
        VehicleConfig(system_id=1, flavour=Flavour.ARDUPILOT, start_enu_m=(0.0, 0.0, 0.0),
                      boot=boot, cruise_speed_m_s=8.0),
        VehicleConfig(system_id=2, flavour=Flavour.ARDUPILOT, start_enu_m=(10.0, 0.0, 0.0),
                      boot=boot, **QUADPLANE),
        VehicleConfig(system_id=3, flavour=Flavour.ARDUPILOT, start_enu_m=(-10.0, 0.0, 0.0),
                      boot=boot, **PLANE),
    ), base_port=harness.free_udp_base(3), speedup=4.0, seed=7)
    points = [(-30.0, 40.0), (20.0, -250.0), (160.0, 220.0)]
    tasks = harness.tasks_at(cfg.home, points, alt_rel_m=30.0)
    tasks = (replace(tasks[0], vehicle_types=(VehicleType.COPTER,)),
             replace(tasks[1], vehicle_types=(VehicleType.VTOL,)),
             replace(tasks[2], vehicle_types=(VehicleType.PLANE,)))
    with Fleet.start(cfg) as fleet:
        daemon = Daemon(harness.settings_for(
            cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3}),
            start=StartPolicy(auto=True), startup=StartupPolicy(max_wait_s=10.0),
            template=MissionTemplate(takeoff_alt_rel_m=20.0, loiter_time_s=15.0,
                                     end_action=EndAction.LAND, loiter_radius_m=45.0)))
        by_id = {h.system_id: h for h in fleet}

        async def go() -> None:
            async with harness.Running(daemon) as run:
                assert await run.until(lambda: len(daemon.engine.done_tasks) == 3, 60.0), \
                    daemon.status()
                assert await run.until(lambda: not by_id[2].truth().armed, 60.0), \
                    by_id[2].truth()

        asyncio.run(go())
        truths = {h.system_id: h.truth() for h in fleet}
        missions = {h.system_id: h.mission_items for h in fleet}
    status = daemon.status()
    assert {k: status["vehicle_types"][str(k)] for k in (1, 2, 3)} == {
        1: "copter", 2: "vtol", 3: "plane"}
    found = {e["details"]["sysid"]: e["details"]["vehicle_type"]
             for e in harness.events(daemon.log_path, "vehicle_type")}
    assert found == {2: "vtol", 3: "plane"}, found
    started = harness.events(daemon.log_path, "mission_started")
    assert {e["details"]["task_id"]: e["details"]["sysid"] for e in started} == {
        "T1": 1, "T2": 2, "T3": 3}
    assert all(u["verified"] and u["start"] == "started" for u in status["uploads"].values()), \
        status["uploads"]
    commands = [it.command for it in missions[2]]
    assert commands[1:] == [MavCmd.NAV_VTOL_TAKEOFF, MavCmd.NAV_WAYPOINT,
                            MavCmd.DO_VTOL_TRANSITION, MavCmd.NAV_LOITER_TIME,
                            MavCmd.NAV_VTOL_LAND], commands
    # Its task was reached by the transition's MISSION_ITEM_REACHED (ArduPlane's one per loop).
    reached = {e["details"]["task_id"]: e["details"]["seq"]
               for e in harness.events(daemon.log_path, "task_item_reached")}
    assert reached["T2"] == commands.index(MavCmd.DO_VTOL_TRANSITION), reached
    # It came down on its pad and disarmed; the plane circles on (its end is RTL).
    t = truths[2]
    assert t.landed and not t.armed
    assert math.hypot(t.enu_m[0] - points[1][0], t.enu_m[1] - points[1][1]) < 2.0, t.enu_m
    assert truths[3].armed and not truths[3].landed
