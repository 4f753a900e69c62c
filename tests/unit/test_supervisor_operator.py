"""The fleet supervisor beside an operator and a changing fleet: holds (a pilot at the sticks, a
mission someone else changed, a refusal) and their end; vehicles that go silent and come back;
tasks done by the vehicle's word or its position; the daemon's own end (``exit_when_done``);
a task set reloaded.

End to end: test_daemon_operator, test_daemon_faults (the silent vehicle), test_daemon_scale
(tasks done), test_cli_run (reload, the demo's exit).
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    COPTER_GUIDED,
    COPTER_STABILIZE,
    PX4,
    PX4_AUTO_LOITER,
    PX4_POSCTL,
    PX4_STABILIZED,
    FakeVehicle,
    Shell,
    geo_task,
    settings,
    verified,
    waypoint_seq,
)

from gcs_alloc.mission.items import MissionItem
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.policy import HoldPolicy
from gcs_alloc.supervisor.supervisor import HoldReason
from gcs_alloc.telemetry.propagate import PropagationConfig

TASKS = (geo_task("T1", -10, -25), geo_task("T2", 10, -25))
MANUAL = {PX4: (PX4_STABILIZED, "STABILIZED"), ARDUPILOT: (COPTER_STABILIZE, "STABILIZE")}
AUTO = {PX4: (PX4_AUTO_LOITER, "AUTO.LOITER"), ARDUPILOT: (COPTER_GUIDED, "GUIDED")}


def three(autopilot: int = PX4) -> list[FakeVehicle]:
    """(-10,-10), (10,-10), (-10,10): T1 and T2 just south of vehicles 1 and 2; 3 spare."""
    return [FakeVehicle(1, (-10, -10, 0), autopilot=autopilot),
            FakeVehicle(2, (10, -10, 0), autopilot=autopilot),
            FakeVehicle(3, (-10, 10, 0), autopilot=autopilot)]


def allocated(vehicles, tasks=TASKS, **kw) -> Shell:
    """Heard, read, decided on, every planned vehicle holding its mission."""
    sh = Shell(settings(tasks, fleet=frozenset(v.sysid for v in vehicles), **kw), vehicles)
    sh.telemetry()
    sh.settle()
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    return sh


def foreign_mission(count: int) -> tuple[MissionItem, ...]:
    """Another GCS's survey, 60 m east of home, ``count`` waypoints."""
    return tuple(MissionItem(seq=k, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             command=mavlink2.MAV_CMD_NAV_WAYPOINT, x=473977420 + 100 * k,
                             y=85463940, z=30.0, current=k == 0) for k in range(count))


def told(sh: Shell, since: int = 0) -> list[str]:
    return [t.text for t in sh.actions(act.Tell, since)]


# --- a pilot at the sticks --------------------------------------------------------------------

@pytest.mark.parametrize("autopilot", [PX4, ARDUPILOT])
def test_a_piloted_vehicle_is_held_after_the_debounce_until_back_in_an_automatic_mode(autopilot):
    vehicles = three(autopilot)
    v1 = vehicles[0]
    v1.upload_answer = lambda job: None  # its mission is on its way when the pilot takes over
    sh = allocated(vehicles, holds=HoldPolicy(manual_debounce_s=1.5))
    [running] = sh.open_jobs(act.Upload, 1)
    manual, name = MANUAL[autopilot]
    v1.armed, v1.custom_mode = True, manual
    sh.telemetry()
    piloted_at = sh.now
    sh.run(1.0, 0.5)  # shorter than the debounce
    assert not sh.sup.holds and sh.open_jobs(act.Upload, 1) == [running]
    mark = sh.mark()
    sh.run(0.5, 0.5)
    assert sh.now == piloted_at + 1.5
    held = sh.sup.status()["held"]["1"]["manual_mode"]
    assert held["detail"] == f"{name} armed" and held["since_monotonic_s"] == sh.now
    assert sh.sup.status()["modes"]["1"] == {"mode": name, "class": "manual", "armed": True}
    assert running.job in sh.cancelled  # hands off: its upload stops
    assert [e["message"] for e in sh.events("vehicle_held", mark)] == [
        f"vehicle 1: manual_mode: {name} armed"]
    assert f"gcs-alloc: veh 1 held (manual mode): {name} armed" in told(sh, mark)
    assert sh.sup.status()["uploads"]["1"]["result"] == "cancelled: vehicle held"
    # Out of the allocation: T1 goes to the spare vehicle; vehicle 1 is left alone.
    assert sh.sup.engine.plan == {2: "T2", 3: "T1"}
    sh.run(5.0, 1.0)
    assert sh.uploads(1, mark) == [] and sh.actions(act.Clear, mark) == []
    # Back in an automatic mode: the hold ends and it rejoins the allocation.
    v1.upload_answer = None
    v1.custom_mode = AUTO[autopilot][0]
    mark = sh.mark()
    sh.run(0.5, 0.5)
    assert [e["message"] for e in sh.events("hold_ended", mark)] == [
        f"vehicle 1: manual_mode: in {AUTO[autopilot][1]}"]
    assert not sh.sup.holds and sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert [u.sysid for u in sh.uploads(since=mark)] == [1]


def test_a_manual_mode_shorter_than_the_debounce_holds_nothing():
    vehicles = three()
    sh = allocated(vehicles, holds=HoldPolicy(manual_debounce_s=1.5))
    vehicles[0].armed, vehicles[0].custom_mode = True, PX4_STABILIZED
    sh.run(1.0, 0.5)
    vehicles[0].custom_mode = PX4_AUTO_LOITER  # a mode switch that passed through one
    sh.run(5.0, 0.5)
    assert sh.events("vehicle_held") == [] and not sh.sup.holds
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}


@pytest.mark.parametrize("when_disarmed", [False, True])
def test_a_disarmed_vehicle_in_a_manual_mode_is_held_only_with_manual_when_disarmed(when_disarmed):
    vehicles = three(ARDUPILOT)
    sh = allocated(vehicles, holds=HoldPolicy(manual_debounce_s=1.5,
                                              manual_when_disarmed=when_disarmed))
    vehicles[0].custom_mode = COPTER_STABILIZE  # disarmed, as it sits on the ground
    sh.run(3.0, 0.5)
    assert (HoldReason.MANUAL_MODE in sh.sup.holds.get(1, {})) is when_disarmed
    if when_disarmed:
        assert sh.sup.status()["held"]["1"]["manual_mode"]["detail"] == "STABILIZE"


def test_manual_holds_can_be_switched_off():
    vehicles = three()
    sh = allocated(vehicles, holds=HoldPolicy(manual_modes=False))
    vehicles[0].armed, vehicles[0].custom_mode = True, PX4_STABILIZED
    sh.run(5.0, 0.5)
    assert not sh.sup.holds and 1 in sh.sup.engine.plan


def test_a_released_vehicle_is_not_held_again_by_the_manual_mode_it_is_in():
    vehicles = three()
    sh = allocated(vehicles, holds=HoldPolicy(manual_debounce_s=1.0))
    vehicles[0].armed, vehicles[0].custom_mode = True, PX4_STABILIZED
    sh.run(1.5, 0.5)
    assert HoldReason.MANUAL_MODE in sh.sup.holds[1]
    mark = sh.mark()
    assert sh.sup.release(1, sh.now)
    sh.collect()
    assert [e["kind"] for e in sh.events(since=mark)] == ["hold_released"]
    assert "gcs-alloc: veh 1 released by the operator" in told(sh, mark)
    sh.run(5.0, 0.5)
    assert not sh.sup.holds and sh.sup.engine.plan.get(1) == "T1"
    # A new manual mode holds it again.
    vehicles[0].custom_mode = PX4_POSCTL
    sh.run(1.5, 0.5)
    assert HoldReason.MANUAL_MODE in sh.sup.holds[1]


# --- a mission someone else changed ----------------------------------------------------------

def test_a_changed_mission_total_is_checked_and_holds_the_vehicle_until_released():
    vehicles = three()
    v1 = vehicles[0]
    sh = allocated(vehicles, holds=HoldPolicy(mission_check_period_s=None))
    ours = len(v1.mission)  # PX4: no home item, so MISSION_CURRENT.total counts them all
    sh.advance(1.0)
    sh.receive(v1.mission_current(0, ours))
    sh.tick()
    assert sh.open_jobs(act.Download) == []  # our count: nothing to check
    v1.mission = foreign_mission(2)  # another GCS uploads its survey
    sh.advance(1.0)
    mark = sh.mark()
    sh.receive(v1.mission_current(0, 2))
    sh.tick()
    [check] = sh.open_jobs(act.Download, 1)
    sh.finish(check)
    [held] = sh.events("vehicle_held", mark)
    assert held["message"].startswith("vehicle 1: mission_changed: not ours "
                                      f"(MISSION_CURRENT.total 2, ours {ours}; ")
    assert sh.sup.stats.missions_changed == 1
    assert sh.sup.status()["uploads"]["1"]["result"] == "changed by someone else"
    assert any(t.startswith("gcs-alloc: veh 1 held (mission changed): not ours") for t in told(sh, mark))
    # Out of the allocation; its mission left alone — and it stays so: only a release ends it.
    sh.run(10.0, 1.0)
    assert sh.sup.engine.plan == {2: "T2", 3: "T1"} and sh.task_of(3) == "T1"
    assert sh.uploads(1, mark) == [] and sh.actions(act.Clear, mark) == []
    assert v1.mission == foreign_mission(2)
    assert HoldReason.MISSION_CHANGED in sh.sup.holds[1]
    mark = sh.mark()
    assert sh.sup.release(1, sh.now) is True
    assert sh.sup.release(1, sh.now) is False
    sh.collect()
    assert len(sh.events("hold_released", mark)) == 1
    sh.run(1.0, 0.5)
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"} and sh.task_of(1) == "T1"


def test_the_total_is_not_believed_within_the_grace_after_an_upload():
    vehicles = three()
    v1 = vehicles[0]
    sh = allocated(vehicles, holds=HoldPolicy(mission_check_period_s=None, total_grace_s=0.5))
    sh.advance(0.25)
    sh.receive(v1.mission_current(0, 7))  # still the count from before our upload
    sh.tick()
    assert sh.open_jobs(act.Download) == []
    sh.advance(0.25)
    sh.receive(v1.mission_current(0, 7))
    sh.tick()
    assert [j.sysid for j in sh.open_jobs(act.Download)] == [1]


def test_a_zero_total_is_believed_only_from_a_vehicle_that_has_shown_our_count():
    vehicles = three()
    v1, v2 = vehicles[:2]
    sh = allocated(vehicles, holds=HoldPolicy(mission_check_period_s=None))
    sh.advance(1.0)
    sh.receive(v1.mission_current(0, 0))  # a vehicle that does not fill the field in
    sh.receive(v2.mission_current(0, len(v2.mission)))
    sh.tick()
    assert sh.open_jobs(act.Download) == []
    sh.advance(1.0)
    sh.receive(v2.mission_current(0, 0))  # it did before: now its mission is gone
    sh.tick()
    assert [j.sysid for j in sh.open_jobs(act.Download)] == [2]


def test_our_mission_is_read_back_every_check_period():
    vehicles = three()
    v1 = vehicles[0]
    sh = allocated(vehicles, holds=HoldPolicy(mission_check_period_s=30.0))
    held_at = sh.now
    checks = []
    for _ in range(61):
        sh.advance(1.0)
        mark = sh.mark()
        sh.telemetry()
        sh.settle()
        checks += [(sh.now - held_at, a.sysid) for a in sh.actions(act.Download, mark)]
    assert checks == [(30.0, 1), (30.0, 2), (60.0, 1), (60.0, 2)]
    assert not sh.sup.holds
    # Same count, different mission: only the read-back can tell.
    v1.mission = foreign_mission(len(v1.mission))
    mark = sh.mark()
    sh.run(30.0, 1.0)
    [held] = sh.events("vehicle_held", mark)
    assert "(periodic check; " in held["message"]
    assert HoldReason.MISSION_CHANGED in sh.sup.holds[1]


def test_release_of_a_vehicle_not_held_says_so_and_tells_nobody():
    sh = allocated(three())
    mark = sh.mark()
    assert sh.sup.release(2, sh.now) is False
    assert sh.sup.release(42, sh.now) is False
    sh.collect()
    assert sh.log[mark:] == []


def test_a_release_that_finds_nothing_held_does_not_exempt_a_piloted_vehicle():
    """Released ('was not held') inside the debounce, it is still held once the debounce is
    over: a release changes nothing for a vehicle that is not held."""
    vehicles = three()
    sh = allocated(vehicles, holds=HoldPolicy(manual_debounce_s=1.5))
    vehicles[0].armed, vehicles[0].custom_mode = True, PX4_STABILIZED
    sh.run(0.5, 0.5)
    assert sh.sup.release(1, sh.now) is False
    sh.run(2.0, 0.5)
    assert HoldReason.MANUAL_MODE in sh.sup.holds.get(1, {})


# --- vehicles that go silent and come back -----------------------------------------------------

def test_a_silent_vehicle_leaves_the_plan_its_task_goes_to_another_and_it_rejoins():
    vehicles = three()
    sh = allocated(vehicles, propagation=PropagationConfig(staleness_timeout_s=1.0))
    last_heard = sh.now
    mark = sh.mark()
    sh.run(1.0, 0.5, 2, 3)  # vehicle 1 is silent; a fix 1.0 s old is not stale yet
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    sh.run(0.5, 0.5, 2, 3)
    assert sh.sup.last_decision.reason == "vehicle(s) left: [1]"
    assert sh.sup.last_decision.now_s == last_heard + 1.5
    assert sh.sup.engine.plan == {2: "T2", 3: "T1"} and sh.task_of(3) == "T1"
    assert sh.actions(act.Clear, mark) == []  # the silent vehicle is left alone
    # Back: its first position wakes the shell, and the same tick takes it back in.
    sh.advance(2.0)
    sh.receive(vehicles[0].heartbeat())
    assert sh.sup.next_deadline() is None
    sh.receive(vehicles[0].position(sh.now))
    assert sh.sup.next_deadline() == -math.inf
    mark = sh.mark()
    sh.telemetry(2, 3)
    sh.settle()
    assert sh.sup.last_decision.reason == "vehicle(s) joined: [1]"
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert [u.sysid for u in sh.uploads(since=mark)] == []  # it still holds T1's mission
    assert [c.sysid for c in sh.actions(act.Clear, mark)] == [3]
    assert len(sh.uploads(2)) == 1  # T2 never moved


# --- tasks done --------------------------------------------------------------------------------

def test_mission_item_reached_for_the_task_waypoint_marks_the_task_done_once():
    vehicles = three()
    v1 = vehicles[0]
    sh = allocated(vehicles)
    seq = waypoint_seq(v1.mission, TASKS[0])
    sh.receive(v1.item_reached(seq - 1))  # the takeoff: not the task
    sh.tick()
    assert sh.sup.engine.done_tasks == {} and sh.events("task_done") == []
    mark = sh.mark()
    sh.receive(v1.item_reached(seq))
    assert [(e["kind"], e["message"]) for e in sh.events(since=mark)] == [
        ("task_done", "vehicle 1 reached task T1"),
        ("task_item_reached", f"vehicle 1 reached task T1 (MISSION_ITEM_REACHED seq {seq})")]
    assert sh.events("task_item_reached")[0]["details"] == {"sysid": 1, "task_id": "T1",
                                                            "seq": seq}
    sh.receive(v1.item_reached(seq))  # it says so again: nothing new
    sh.run(2.0, 0.5)
    assert len(sh.events("task_done")) == len(sh.events("task_item_reached")) == 1
    assert sh.sup.status()["tasks_done"] == ["T1"] and sh.sup.stats.tasks_done == 1
    # The vehicle is free in the plan but keeps its mission (it holds at the task).
    assert 1 not in sh.sup.engine.plan and sh.task_of(1) == "T1"
    assert len(sh.uploads(1)) == 1 and sh.actions(act.Clear) == []


def test_a_vehicle_within_the_acceptance_radius_marks_its_task_done():
    vehicles = three()
    v1 = vehicles[0]
    sh = allocated(vehicles)  # acceptance radius 2 m (EngineConfig's default)
    v1.enu_m = (-10.0, -22.9, 10.0)  # 2.1 m short, at the task's altitude
    sh.run(1.0, 0.5)
    assert sh.sup.engine.done_tasks == {}
    v1.enu_m = (-10.0, -23.5, 10.0)
    mark = sh.mark()
    sh.run(0.5, 0.5)
    assert [e["message"] for e in sh.events("task_done", mark)] == [
        "task T1 reached (within acceptance radius)"]
    assert sorted(sh.sup.engine.done_tasks) == ["T1"]
    # The vehicle's own word after the position's: said once, the task not done twice.
    sh.receive(v1.item_reached(waypoint_seq(v1.mission, TASKS[0])))
    assert len(sh.events("task_item_reached")) == 1 and len(sh.events("task_done")) == 1


def test_exit_when_done_stops_once_every_task_is_done_and_no_upload_runs():
    v1 = FakeVehicle(1, (0, 0, 0), upload_answer=lambda job: None)
    sh = Shell(settings((geo_task("T1", 0, 20),), fleet=frozenset({1}), exit_when_done=True),
               [v1])
    sh.telemetry()
    sh.settle()
    [running] = sh.open_jobs(act.Upload, 1)
    v1.enu_m = (0.0, 20.0, 10.0)  # there already (flying its old mission, say)
    sh.run(1.0, 0.5)
    assert sorted(sh.sup.engine.done_tasks) == ["T1"]
    assert sh.actions(act.Stop) == []  # the upload still runs
    sh.finish(running, verified(running.items))
    sh.run(2.0, 0.5)
    assert sh.actions(act.Stop) == [act.Stop("every task is done")]
    assert sh.kinds().count("done") == 1


# --- the task set reloaded ----------------------------------------------------------------------

def test_a_reloaded_task_set_replans_and_clears_the_vehicle_of_a_removed_task():
    vehicles = three()
    sh = allocated(vehicles)
    mark = sh.mark()
    assert sh.sup.reload((TASKS[0],), sh.now) == ["T2"]
    sh.collect()
    assert [e["kind"] for e in sh.events(since=mark)] == ["config_reload"]
    sh.settle()
    assert sh.sup.status()["tasks_open"] == ["T1"] and sh.sup.engine.plan == {1: "T1"}
    assert [c.sysid for c in sh.actions(act.Clear, mark)] == [2]
    assert sh.vehicles[2].mission == () and sh.uploads(since=mark) == []


def test_a_reloaded_task_that_moved_is_uploaded_again():
    """Same id, new place: the vehicle planned for it gets the new place's mission (the plan
    compares ids, the vehicle flies coordinates)."""
    vehicles = three()
    sh = allocated(vehicles)
    moved = geo_task("T1", -10, -40)
    assert sh.sup.reload((moved, TASKS[1]), sh.now) == ["T1"]
    mark = sh.mark()
    sh.settle()
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert [u.sysid for u in sh.uploads(since=mark)] == [1]
    assert sh.task_of(1) == "T1"  # its waypoint is where T1 is now
    assert sh.sup.status()["uploads"]["1"]["verified"] and sh.phase(1) == "held"
