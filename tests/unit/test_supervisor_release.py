"""A vehicle that loses a task it may be flying (issue 21, "re-tasking a flying vehicle safely").

The invariant: no task is given to a second vehicle while the first may still be flying it. The
fake vehicles follow the firmware: an ArduCopter armed in AUTO refuses MISSION_CLEAR_ALL
(``AP_Mission::clear``), so a flying vehicle left with no task gets the release action by a mode
change, confirmed by its own HEARTBEAT; until then nobody else is sent there. A vehicle that
cannot be stopped keeps its task and the plan is made around it, long enough not to swing back.

End to end on the mock fleet: test_daemon_release; on real firmware: tests/sitl.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    COPTER_AUTO,
    PX4,
    PX4_AUTO_MISSION,
    FakeVehicle,
    Shell,
    geo_task,
    px4_mode,
    settings,
    task_of_items,
)

from gcs_alloc.mission.release import ReleaseAction
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import ReleasePolicy, StartPolicy
from gcs_alloc.telemetry.propagate import PropagationConfig

T1 = geo_task("T1", -10, -25)
T2 = geo_task("T2", -10, -12)
COPTER_BRAKE, COPTER_RTL, COPTER_LAND = 17, 6, 9
MODES = {  # (autopilot, action) -> the HEARTBEAT custom_mode the release must reach
    (ARDUPILOT, "hold"): COPTER_BRAKE, (ARDUPILOT, "rtl"): COPTER_RTL,
    (ARDUPILOT, "land"): COPTER_LAND, (PX4, "hold"): px4_mode(4, 3),
    (PX4, "rtl"): px4_mode(4, 5), (PX4, "land"): px4_mode(4, 6)}
AUTO = {ARDUPILOT: COPTER_AUTO, PX4: PX4_AUTO_MISSION}


def flying(autopilot: int, tasks=(T1,), extra: list[FakeVehicle] | None = None,
           **kw) -> Shell:
    """Vehicle 1 at (-10, -10) given T1, uploaded and started: armed in its mission's mode.
    ``extra`` vehicles join later (not heard yet)."""
    v1 = FakeVehicle(1, (-10, -10, 0), autopilot=autopilot)
    kw.setdefault("start", StartPolicy(auto=True))
    kw.setdefault("engine", EngineConfig(replan_period_s=5.0, min_dwell_s=0.0,
                                         min_improvement=0.05, min_interval_s=0.0))
    fleet = frozenset({1} | {v.sysid for v in extra or ()})
    sh = Shell(settings(tasks, fleet=None if extra else fleet, **kw), [v1, *(extra or ())])
    sh.telemetry(1)
    sh.answer(act.Download)
    sh.answer(act.Exchange)
    sh.advance(6.0)  # past the startup wait for a fleet that is not configured
    sh.telemetry(1)
    sh.tick()
    sh.answer(act.Upload)
    [start] = sh.open_jobs(act.Exchange, what="mission start")
    sh.drive(start)
    assert v1.armed and v1.custom_mode == AUTO[autopilot], sh.kinds()
    assert sh.sup.claims.claimant("T1") == 1
    return sh


def newcomer(sh: Shell, sysid: int, enu_m: tuple[float, float, float]) -> FakeVehicle:
    """A vehicle that appears, is read (no mission) and has a position."""
    v = sh.vehicles[sysid]
    v.enu_m = enu_m
    sh.telemetry(sysid)
    sh.answer(act.Download)
    sh.answer(act.Exchange)
    sh.telemetry()
    return v


def release_job(sh: Shell, sysid: int) -> act.Exchange:
    [job] = sh.open_jobs(act.Exchange, sysid=sysid, what="release")
    return job


# --- a flying vehicle left with no task ----------------------------------------------------------

@pytest.mark.parametrize("action", ["hold", "rtl", "land"])
@pytest.mark.parametrize("autopilot", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_a_flying_vehicle_whose_task_is_removed_gets_its_release_action_before_any_clear(
        autopilot, action):
    sh = flying(autopilot, release=ReleasePolicy(action=ReleaseAction(action)))
    v1 = sh.vehicles[1]
    mark = sh.mark()
    sh.sup.reload([], sh.now)  # the operator removes T1 while vehicle 1 flies to it
    sh.telemetry()
    sh.tick()
    assert sh.actions(act.Clear, mark) == []  # ArduCopter would refuse it: MISSION_ERROR
    job = release_job(sh, 1)
    sh.drive(job)
    assert v1.custom_mode == MODES[(autopilot, action)]
    command = [c for c in v1.commands if c.command == mavlink2.MAV_CMD_DO_SET_MODE][-1]
    assert command.param1 == mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    [released] = sh.events("vehicle_released", mark)
    assert released["details"]["tasks"] == ["T1"] and released["details"]["elapsed_s"] <= 2.0
    assert sh.sup.claims.all() == {}
    assert any(f"gcs-alloc: veh 1 {action}:" in t.text for t in sh.actions(act.Tell, mark))
    # Out of AUTO its mission is stopped, and the clear that follows is accepted.
    sh.telemetry()
    sh.settle()
    [clear] = sh.actions(act.Clear, mark)
    assert clear.sysid == 1 and v1.mission == () and sh.phase(1) == "held"


def test_the_release_action_is_per_vehicle_where_the_config_says_so():
    sh = flying(ARDUPILOT, release=ReleasePolicy(
        action=ReleaseAction.HOLD, vehicle_actions={1: ReleaseAction.RTL}))
    sh.sup.reload([], sh.now)
    sh.telemetry()
    sh.tick()
    sh.drive(release_job(sh, 1))
    assert sh.vehicles[1].custom_mode == COPTER_RTL


def test_exit_when_done_waits_for_a_vehicle_that_flies_a_removed_task():
    # The operator removes T1 while vehicle 1 flies to it; vehicle 2 then reaches T2, the last
    # task: every task is done, but vehicle 1 is still on its way to T1's place.
    v2 = FakeVehicle(2, autopilot=ARDUPILOT)
    sh = flying(ARDUPILOT, tasks=(T1, geo_task("T3", -10, 25)), extra=[v2], exit_when_done=True)
    newcomer(sh, 2, (-10, 10, 0))
    sh.settle()
    sh.drive(sh.open_jobs(act.Exchange, sysid=2, what="mission start")[0])
    sh.sup.reload([geo_task("T3", -10, 25)], sh.now)
    sh.telemetry()
    sh.tick()
    v2.enu_m = (-10, 24.5, 10)  # at T3
    sh.telemetry()
    sh.tick()
    assert sh.sup.engine.open_tasks() == [] and sh.actions(act.Stop) == []
    sh.drive(release_job(sh, 1))
    sh.telemetry()
    sh.settle()
    assert [s.reason for s in sh.actions(act.Stop)] == ["every task is done"]


@pytest.mark.parametrize("autopilot", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_a_vehicle_left_holding_in_the_air_does_the_end_action_once_every_task_is_done(
        autopilot):
    """Released to hold (its task removed) and given nothing since, a vehicle would hover until
    its battery ran out: PX4 SITL's vehicle 3 did, in AUTO.LOITER, after its route moved to
    another. Once every task is done it does what the missions end with (here RTL); with
    end_action hold it keeps holding."""
    from gcs_alloc.mission.planner import EndAction, MissionTemplate

    for end, mode in ((EndAction.RTL, MODES[(autopilot, "rtl")]),
                      (EndAction.HOLD, MODES[(autopilot, "hold")])):
        sh = flying(autopilot, template=MissionTemplate(end_action=end))
        v1 = sh.vehicles[1]
        sh.sup.reload([], sh.now)
        sh.telemetry()
        sh.tick()
        sh.drive(release_job(sh, 1))
        assert v1.custom_mode == MODES[(autopilot, "hold")]
        mark = sh.mark()
        sh.advance(6.0)  # the next decision: nothing is open
        sh.telemetry()
        sh.settle()
        for job in sh.open_jobs(act.Exchange, sysid=1, what="release"):
            sh.drive(job)
        assert v1.custom_mode == mode, end
        done = sh.events("work_done", mark)
        assert len(done) == (1 if end is EndAction.RTL else 0)
        sh.advance(6.0)  # once only
        sh.telemetry()
        sh.settle()
        assert len(sh.events("work_done", mark)) == len(done)


# --- a task given to another vehicle -------------------------------------------------------------

@pytest.mark.parametrize("autopilot", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_a_task_moved_to_another_vehicle_is_uploaded_only_once_the_first_is_stopped(autopilot):
    v2 = FakeVehicle(2, autopilot=autopilot)
    sh = flying(autopilot, extra=[v2])
    mark = sh.mark()
    newcomer(sh, 2, (-10, -24, 0))  # 1 m from T1: the plan gives T1 to it
    sh.tick()
    assert sh.sup.engine.plan == {2: "T1"}
    assert sh.uploads(2, mark) == [] and sh.sup.claims.claimant("T1") == 1
    [waits] = sh.events("upload_waits", mark)
    assert waits["details"] == {"sysid": 2, "task_id": "T1", "claimant": 1}
    status = sh.sup.status()
    assert status["waiting"] == {"2": {"task": "T1", "for_vehicle": 1}}
    assert status["claims"]["T1"]["sysid"] == 1
    assert status["claims"]["T1"]["releasing_since_monotonic_s"] == sh.now
    for _ in range(3):  # ticks and telemetry do not let it through
        sh.advance(0.5)
        sh.telemetry()
        sh.tick()
        assert sh.uploads(2, mark) == []
    sh.drive(release_job(sh, 1))
    released_at = sh.mark()
    sh.telemetry()
    sh.tick()
    [upload] = sh.uploads(2, mark)
    assert sh.log.index(upload) >= released_at
    assert sh.sup.claims.claimant("T1") == 2


def test_a_vehicle_re_tasked_in_flight_gets_its_new_mission_at_once_and_frees_the_old_task_when_it_flies_it():
    # ArduCopter flies on to the old waypoint after an upload during AUTO until the current item
    # is set: the old task is free only once the new mission's start is confirmed.
    v2 = FakeVehicle(2, autopilot=ARDUPILOT)
    sh = flying(ARDUPILOT, extra=[v2])
    mark = sh.mark()
    sh.sup.reload([T1, T2], sh.now)  # T2 next to vehicle 1 ...
    newcomer(sh, 2, (-10, -24, 0))  # ... and vehicle 2 next to T1
    sh.tick()
    assert sh.sup.engine.plan == {1: "T2", 2: "T1"}
    assert sh.open_jobs(act.Exchange, what="release") == []  # no stop: it is re-tasked
    [upload] = sh.uploads(1, mark)
    assert sh.uploads(2, mark) == []
    sh.finish(upload)
    [start] = sh.open_jobs(act.Exchange, sysid=1, what="mission start")
    assert sh.uploads(2, mark) == [] and sh.sup.claims.claimant("T1") == 1
    sh.drive(start)
    steps = [c.command for c in sh.vehicles[1].commands][-1:]
    assert steps == [mavlink2.MAV_CMD_DO_SET_MISSION_CURRENT]
    assert sh.sup.claims.claimant("T1") is None
    sh.telemetry()
    sh.tick()
    assert len(sh.uploads(2, mark)) == 1
    assert sh.sup.claims.claimant("T1") == 2 and sh.sup.claims.claimant("T2") == 1


@pytest.mark.parametrize("autopilot", [ARDUPILOT, PX4])
def test_a_task_replaced_within_min_interval_re_tasks_its_flying_vehicle_not_stops_it(autopilot):
    """``[replan] min_interval_s``: the reload that replaces T1 by T2 comes 0.2 s after a
    decision, so its decision waits for the interval; meanwhile the plan, which no longer has
    T1, is known to be stale, and the vehicle flying to T1 is not stopped for it: the decision
    gives it T2, and it is re-tasked (found on PX4 SITL: it was held in AUTO.LOITER first;
    then, not stopped, its mission was still cleared, and PX4 loitered by itself)."""
    sh = flying(autopilot, engine=EngineConfig(replan_period_s=5.0, min_dwell_s=0.0,
                                               min_improvement=0.05, min_interval_s=1.0))
    decided = sh.sup.last_decision.now_s
    sh.advance(decided + 0.2 - sh.now)
    mark = sh.mark()
    sh.sup.reload([T2], sh.now)
    sh.telemetry()
    sh.tick()
    assert sh.sup.last_decision.now_s == decided  # deferred
    assert sh.open_jobs(act.Exchange, what="release") == []
    assert not sh.events("release_due", mark)
    # Nor is its mission cleared (PX4 SITL: "No valid mission available, loitering").
    assert sh.uploads(1, mark) == [] and [c.sysid for c in sh.actions(act.Clear, mark)] == []
    sh.advance(decided + 1.0 - sh.now)
    sh.telemetry()
    sh.tick()
    assert sh.sup.last_decision.now_s == decided + 1.0
    assert sh.sup.engine.plan == {1: "T2"}
    assert sh.open_jobs(act.Exchange, what="release") == []  # re-tasked, not stopped
    [upload] = sh.uploads(1, mark)
    assert task_of_items(upload.items, (T2,)) == "T2"


def test_a_re_task_whose_new_task_another_may_be_flying_to_stops_first():
    # Vehicles 1 and 2 swap tasks: each new task is claimed by the other, so both hold first
    # (a direct swap would wait on each other for ever).
    v2 = FakeVehicle(2, (-10, 10, 0), autopilot=ARDUPILOT)
    sh = flying(ARDUPILOT, tasks=(T1, geo_task("T3", -10, 25)), extra=[v2])
    newcomer(sh, 2, (-10, 10, 0))
    sh.settle()
    [start] = sh.open_jobs(act.Exchange, sysid=2, what="mission start")
    sh.drive(start)
    assert sh.sup.engine.plan == {1: "T1", 2: "T3"}
    sh.vehicles[1].enu_m, v2.enu_m = (-10, 20, 10), (-10, -20, 10)  # each nearer the other's
    sh.advance(5.0)
    mark = sh.mark()
    sh.telemetry()
    sh.tick()
    assert sh.sup.engine.plan == {1: "T3", 2: "T1"}
    assert sh.uploads(since=mark) == []
    sh.drive(release_job(sh, 1))
    sh.drive(release_job(sh, 2))
    sh.telemetry()
    sh.tick()
    assert sorted(u.sysid for u in sh.uploads(since=mark)) == [1, 2]


# --- a vehicle that cannot be stopped ------------------------------------------------------------

def test_a_vehicle_that_cannot_be_stopped_keeps_its_task_and_it_does_not_swing_back_and_forth():
    v2 = FakeVehicle(2, autopilot=ARDUPILOT)
    sh = flying(ARDUPILOT, extra=[v2], release=ReleasePolicy(keep_s=30.0))
    v1 = sh.vehicles[1]
    v1.command_answer = lambda msg: (mavlink2.MAV_RESULT_DENIED if msg.command ==
                                     mavlink2.MAV_CMD_DO_SET_MODE else mavlink2.MAV_RESULT_ACCEPTED)
    mark = sh.mark()
    newcomer(sh, 2, (-10, -24, 0))
    sh.tick()
    sh.drive(release_job(sh, 1))
    [failed] = sh.events("release_failed", mark)
    assert failed["details"]["task_id"] == "T1" and failed["details"]["losers"] == [2]
    assert "COMMAND_ACK DENIED" in failed["details"]["detail"]
    assert any("veh 1 not stopped, keeps T1" in t.text for t in sh.actions(act.Tell, mark))
    sh.telemetry()
    sh.tick()
    assert sh.sup.engine.plan.get(1) == "T1" and sh.sup.engine.plan.get(2) is None
    assert v1.custom_mode == COPTER_AUTO
    # For keep_s the plan is made around it: T1 is not taken from it again, vehicle 2 gets no
    # mission of T1, and no second release is tried.
    sh.run(28.0, 0.5)
    assert sh.uploads(2, mark) == []
    assert len(sh.events("release_started", mark)) == 1
    assert sh.sup.engine.plan.get(1) == "T1"


def test_a_flying_vehicle_that_goes_silent_keeps_its_task_blocked_until_presumed_lost():
    v2 = FakeVehicle(2, autopilot=ARDUPILOT)
    sh = flying(ARDUPILOT, extra=[v2], release=ReleasePolicy(silent_s=20.0),
                propagation=PropagationConfig(staleness_timeout_s=2.0))
    newcomer(sh, 2, (-10, 0, 0))
    sh.settle()
    mark = sh.mark()
    sh.run(10.0, 0.5, 2)  # vehicle 1's last word: armed in AUTO, flying to T1
    assert 1 not in sh.sup.engine.plan and sh.sup.engine.plan.get(2) is None
    assert sh.uploads(2, mark) == []  # T1 is blocked: vehicle 1 may still be flying there
    sh.run(12.0, 0.5, 2)
    assert sh.sup.engine.plan.get(2) == "T1"
    assert len(sh.uploads(2, mark)) == 1
    [lost] = [e for e in sh.events("claim_ended", mark) if "presumed lost" in e["message"]]
    assert lost["details"]["sysid"] == 1
    assert any("veh 1 silent" in t.text for t in sh.actions(act.Tell, mark))


def test_a_vehicle_seen_on_the_ground_is_released_at_once():
    # Upload only (no start): a vehicle that is disarmed flies nothing.
    v1 = FakeVehicle(1, (-10, -10, 0), autopilot=ARDUPILOT)
    v2 = FakeVehicle(2, autopilot=ARDUPILOT)
    sh = Shell(settings((T1,), fleet=None), [v1, v2])
    sh.telemetry(1)
    sh.answer(act.Download)
    sh.advance(6.0)
    sh.telemetry(1)
    sh.settle()
    assert sh.sup.claims.claimant("T1") == 1 and not v1.armed
    mark = sh.mark()
    newcomer(sh, 2, (-10, -24, 0))
    sh.settle()
    assert [u.sysid for u in sh.uploads(since=mark)] == [2]
    assert sh.open_jobs(act.Exchange, what="release") == []
