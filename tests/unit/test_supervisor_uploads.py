"""The fleet supervisor's missions: an upload per planned vehicle, each a job of its own, retried
at a deadline (not after a sleep), given up, refused and held out, cleared when the task goes;
mission starts; what happens to job results that come late, fail, or never come.

End to end: test_daemon_fleet, test_daemon_faults, test_daemon_scale, test_chaos; here the
timing of each retry is exact and the fleet's answers are chosen.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    GENERIC,
    MAV_STATE_BOOT,
    MAV_STATE_STANDBY,
    PX4,
    PX4_AUTO_MISSION,
    FakeVehicle,
    Shell,
    downloaded,
    failed_upload,
    geo_task,
    settings,
    task_of_items,
    upload_refused,
    upload_succeeded,
    upload_timed_out,
    verified,
)

from gcs_alloc.links.driver import VerifiedUpload
from gcs_alloc.mcaplog import topics
from gcs_alloc.mission.items import HomePolicy, ItemDifference
from gcs_alloc.mission.start import StartConfig
from gcs_alloc.mission.stored import StorageModel
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.policy import StartPolicy, UploadPolicy
from gcs_alloc.supervisor.supervisor import HoldReason, Phase
from gcs_alloc.telemetry.propagate import PropagationConfig

TASKS = (geo_task("T1", -10, -25), geo_task("T2", 10, -25))


def three(autopilot: int = PX4) -> list[FakeVehicle]:
    """(-10,-10), (10,-10), (-10,10): T1 and T2 just south of vehicles 1 and 2; 3 spare."""
    return [FakeVehicle(1, (-10, -10, 0), autopilot=autopilot),
            FakeVehicle(2, (10, -10, 0), autopilot=autopilot),
            FakeVehicle(3, (-10, 10, 0), autopilot=autopilot)]


def fleet(vehicles, tasks=TASKS, **kw) -> Shell:
    """Heard, read and decided on; the uploads not answered yet."""
    sh = Shell(settings(tasks, fleet=frozenset(v.sysid for v in vehicles), **kw), vehicles)
    sh.telemetry()
    sh.answer(act.Download)
    sh.answer(act.Exchange)
    sh.tick()
    assert sh.sup.last_decision is not None
    return sh


def upload_records(sh: Shell, sysid: int) -> list[dict]:
    return [dict(a.message) for a in sh.actions(act.Record) if a.topic.name ==
            topics.UPLOAD_RESULT.name and a.message["sysid"] == sysid]


def answers(*results):
    """A vehicle's answers to its uploads, in turn (a callable: called with the job); then
    accepted as sent."""
    queue = list(results)

    def answer(job: act.Upload):
        if not queue:
            return verified(job.items)
        result = queue.pop(0)
        return result(job) if callable(result) else result
    return answer


@pytest.mark.parametrize(("autopilot", "home", "storage"), [
    (PX4, HomePolicy.COMPARE, StorageModel.EXACT),
    (ARDUPILOT, HomePolicy.VEHICLE_REPORTS, StorageModel.ARDUPILOT),
    (GENERIC, HomePolicy.COMPARE, StorageModel.EXACT)], ids=["px4", "ardupilot", "mavsdk"])
def test_each_planned_vehicle_gets_the_mission_of_its_task(autopilot, home, storage):
    sh = fleet(three(autopilot))
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert sh.decisions()[-1]["assignment"] == {"1": "T1", "2": "T2"}
    ups = {u.sysid: u for u in sh.uploads()}
    assert sorted(ups) == [1, 2]  # the spare vehicle gets nothing (it holds nothing either)
    assert sh.actions(act.Clear) == []
    for sysid, task in ((1, "T1"), (2, "T2")):
        up = ups[sysid]
        assert task_of_items(up.items, TASKS) == task
        assert (up.verify, up.home, up.storage) == (True, home, storage)
        assert sum(it.current for it in up.items) == 1  # MAVSDK's vehicle refuses otherwise
        assert (up.items[0].command == mavlink2.MAV_CMD_NAV_WAYPOINT) is (autopilot == ARDUPILOT)
        assert sh.phase(sysid) == "sending"
    sh.answer(act.Upload)
    status = sh.sup.status()["uploads"]
    assert {k: (u["task"], u["verified"], u["phase"], u["result"]) for k, u in status.items()} == \
        {"1": ("T1", True, "held", "verified"), "2": ("T2", True, "held", "verified")}
    [rec] = upload_records(sh, 1)
    assert rec["verified"] and rec["task_id"] == "T1" and rec["attempts"] == 1
    assert all(a.flush for a in sh.actions(act.Record) if a.topic.name == topics.UPLOAD_RESULT.name)
    # Held: nothing more is sent while nothing changes.
    mark = sh.mark()
    sh.run(4.0, 1.0)
    assert sh.uploads(since=mark) == [] and sh.actions(act.Clear, mark) == []


def test_a_slow_vehicle_delays_no_other():
    """test_daemon_faults' slow vehicle: every upload is its own job, all started in the tick
    that decided, and each ends on its own answer."""
    vehicles = three()
    vehicles[1].upload_answer = lambda job: None  # vehicle 2 takes its time
    sh = fleet(vehicles)
    assert sorted(u.sysid for u in sh.uploads()) == [1, 2]  # both at once
    sh.answer(act.Upload)
    assert (sh.phase(1), sh.phase(2)) == ("held", "sending")
    [slow] = sh.open_jobs(act.Upload, 2)
    sh.advance(3.0)
    sh.telemetry()
    sh.tick()
    assert sh.open_jobs(act.Upload, 2) == [slow]  # not restarted, not cancelled
    sh.finish(slow, verified(slow.items))
    assert sh.phase(2) == "held"


def test_a_whole_fleet_is_decided_once_and_nobody_gets_a_mission_twice():
    """test_daemon_scale's clean run: 20 vehicles, heard in any order over two seconds; the
    first decision has them all, so each gets one upload."""
    rng = np.random.default_rng(11)
    places = rng.uniform(-120, 120, (40, 2))
    vehicles = [FakeVehicle(k + 1, (float(e), float(n), 0.0), autopilot=(ARDUPILOT, PX4)[k % 2])
                for k, (e, n) in enumerate(places[:20])]
    tasks = tuple(geo_task(f"T{k + 1}", float(e), float(n)) for k, (e, n) in enumerate(places[20:]))
    sh = Shell(settings(tasks, fleet=frozenset(range(1, 21))), vehicles)
    for sysid in rng.permutation(20) + 1:
        sh.advance(0.1)
        sh.telemetry(int(sysid))
        sh.settle()
    sh.run(3.0, 0.5)
    assert len(sh.decisions()) == 1 and sh.decisions()[0]["assignment"] == {
        str(k): v for k, v in sorted(sh.sup.engine.plan.items())}
    assert len(sh.sup.engine.plan) == 20
    assert sorted(u.sysid for u in sh.uploads()) == list(range(1, 21))
    assert all(sh.task_of(s) == t for s, t in sh.sup.engine.plan.items())
    assert sh.sup.stats.uploads_started == 20 and sh.sup.stats.uploads_failed == 0


def test_no_upload_while_the_vehicle_says_it_is_booting():
    vehicles = three()
    vehicles[0].system_status = MAV_STATE_BOOT  # ArduPilot refuses uploads (NO_SPACE)
    sh = fleet(vehicles)
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert [u.sysid for u in sh.uploads()] == [2]
    sh.run(2.0, 1.0)
    assert sh.uploads(1) == []
    vehicles[0].system_status = MAV_STATE_STANDBY
    sh.telemetry()
    sh.tick()
    assert [u.sysid for u in sh.uploads()] == [2, 1]


def test_a_vehicle_that_loses_its_task_is_cleared():
    sh = fleet(three())
    sh.answer(act.Upload)
    mark = sh.mark()
    assert sh.sup.reload([TASKS[1]], sh.now) == ["T1"]  # T1 is gone from the config
    sh.tick()
    assert sh.sup.engine.plan == {2: "T2"}
    [clear] = sh.actions(act.Clear, mark)
    assert clear.sysid == 1 and sh.uploads(since=mark) == []
    sh.answer(act.Clear)
    assert sh.vehicles[1].mission == ()
    assert sh.sup.status()["uploads"]["1"]["task"] is None and sh.phase(1) == "held"


def test_a_timed_out_upload_is_retried_at_its_deadline_and_not_before():
    vehicles = three()
    vehicles[0].upload_answer = answers(failed_upload(upload_timed_out()))
    sh = fleet(vehicles, uploads=UploadPolicy(retry_s=2.0, attempts=3))
    sh.advance(0.25)
    [first] = sh.open_jobs(act.Upload, 1)
    sh.finish(first)
    failed_at = sh.now
    mission = sh.sup.missions[1]
    assert mission.phase is Phase.RETRY_WAIT and mission.last_result == "timeout"
    assert sh.sup.next_deadline() == failed_at + 2.0
    sh.advance(1.75)  # 0.25 s before the deadline
    sh.telemetry()
    sh.tick()
    assert sh.open_jobs(act.Upload, 1) == [] and mission.phase is Phase.RETRY_WAIT
    sh.advance(0.25)
    sh.telemetry()
    sh.tick()
    [second] = sh.open_jobs(act.Upload, 1)
    assert second.items == first.items and mission.phase is Phase.SENDING
    sh.finish(second)
    assert sh.sup.status()["uploads"]["1"] == {
        "task": "T1", "route": ["T1"], "result": "verified", "attempts": 2, "verified": True,
        "final": False, "phase": "held", "differences": [], "start": None}
    assert sh.events("upload_failed") == [] and not sh.sup.holds
    assert sh.sup.next_deadline() is None


def test_an_upload_that_fails_every_attempt_gives_up_and_is_tried_again_after_retry_s():
    vehicles = three()
    vehicles[0].upload_answer = answers(*[failed_upload(upload_timed_out())] * 2)
    sh = fleet(vehicles, uploads=UploadPolicy(retry_s=2.0, attempts=2))
    sh.answer(act.Upload)
    sh.advance(2.0)
    sh.telemetry()
    sh.tick()
    sh.answer(act.Upload)
    gave_up_at = sh.now
    assert sh.phase(1) == "gave_up"
    [failed] = sh.events("upload_failed")
    assert failed["message"] == "vehicle 1: task T1: timeout after 2 attempt(s)"
    assert "gcs-alloc: veh 1 upload failed: timeout" in [t.text for t in sh.actions(act.Tell)]
    assert sh.sup.stats.uploads_failed == 1 and not sh.sup.holds  # no answer is no refusal
    assert 1 in sh.sup.engine.plan
    # Reconcile tries again, retry_s after the last attempt ended.
    sh.advance(1.5)
    sh.telemetry()
    sh.tick()
    assert sh.open_jobs(act.Upload, 1) == []
    sh.advance(0.5)
    sh.telemetry()
    sh.tick()
    assert len(sh.open_jobs(act.Upload, 1)) == 1 and sh.now == gave_up_at + 2.0
    sh.answer(act.Upload)
    assert sh.sup.status()["uploads"]["1"]["attempts"] == 1 and sh.phase(1) == "held"


def test_a_refusal_holds_the_vehicle_out_gives_its_task_to_another_then_retries_it():
    vehicles = three()
    refusal = failed_upload(upload_refused(mavlink2.MAV_MISSION_DENIED))
    vehicles[0].upload_answer = lambda job: refusal
    sh = fleet(vehicles, uploads=UploadPolicy(refusal_hold_s=60.0))
    refused_at = sh.now
    sh.settle()
    status = sh.sup.status()
    assert status["uploads"]["1"]["final"] and not status["uploads"]["1"]["verified"]
    assert status["uploads"]["1"]["phase"] == "refused"
    assert status["held"]["1"]["upload_failed"]["until_monotonic_s"] == refused_at + 60.0
    [failed] = sh.events("upload_failed")
    assert failed["message"] == "vehicle 1: task T1: DENIED after 1 attempt(s)"
    assert "gcs-alloc: veh 1 upload failed: DENIED" in [t.text for t in sh.actions(act.Tell)]
    assert sh.sup.stats.uploads_failed == 1
    # Its task went to the spare vehicle, which holds it now.
    assert sh.sup.engine.plan == {2: "T2", 3: "T1"} and sh.task_of(3) == "T1"
    assert sh.sup.last_decision.reason == "vehicle(s) left: [1]"
    # Not retried during the hold.
    sh.run(59.0, 1.0)
    assert len(sh.uploads(1)) == 1 and sh.vehicles[1].mission == ()
    assert sh.sup.holds[1][HoldReason.UPLOAD_FAILED].until_s == refused_at + 60.0
    # The hold is over: back in the allocation, tried again; this time it takes it.
    vehicles[0].upload_answer = None
    mark = sh.mark()
    sh.run(1.0, 1.0)
    assert sh.now == refused_at + 60.0
    [ended] = sh.events("hold_ended", mark)
    assert ended["message"] == "vehicle 1: upload_failed: hold time over, trying again"
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert [u.sysid for u in sh.uploads(since=mark)] == [1]
    assert [c.sysid for c in sh.actions(act.Clear, mark)] == [3]
    assert sh.task_of(1) == "T1" and sh.phase(1) == "held"


def test_a_generic_mission_error_is_tried_again_not_held_as_a_refusal():
    # MAV_MISSION_ERROR may answer a stray copy of an earlier item (test_chaos): the vehicle
    # keeps its task, is tried again retry_s later, and takes it; DENIED (above) holds it out.
    vehicles = three()
    vehicles[0].upload_answer = answers(failed_upload(upload_refused(mavlink2.MAV_MISSION_ERROR)))
    sh = fleet(vehicles, uploads=UploadPolicy(refusal_hold_s=60.0, retry_s=2.0))
    sh.answer(act.Upload)
    up = sh.sup.status()["uploads"]["1"]
    assert up["phase"] == "retry_wait" and up["result"] == "ERROR" and not up["final"]
    assert not sh.sup.holds and sh.sup.engine.plan.get(1) == "T1"
    sh.run(2.0, 1.0)
    up = sh.sup.status()["uploads"]["1"]
    assert sh.phase(1) == "held" and (up["task"], up["verified"], up["attempts"]) == ("T1", True, 2)
    assert sh.sup.stats.uploads_failed == 0


def test_without_a_refusal_hold_a_refused_task_is_not_stuck():
    vehicles = three()
    refusal = failed_upload(upload_refused(mavlink2.MAV_MISSION_DENIED))
    vehicles[0].upload_answer = lambda job: refusal
    sh = fleet(vehicles, uploads=UploadPolicy(refusal_hold_s=0.0))
    sh.settle()
    # Never held out: the refusal is tried again like any failure, retry_s later.
    assert sh.phase(1) == "gave_up" and not sh.sup.holds
    assert sh.sup.status()["uploads"]["1"]["result"] == "DENIED"
    sh.run(60.0, 1.0)
    assert len(sh.uploads(1)) > 1 or sh.task_of(3) == "T1", (sh.sup.engine.plan, sh.phase(1))


def test_a_readback_that_differs_is_retried_with_the_differences_in_the_status():
    diff = ItemDifference(seq=1, field="param2", sent=2.0, received=5.0)

    def differs(job: act.Upload) -> VerifiedUpload:
        return VerifiedUpload(upload=upload_succeeded(job.items), download=downloaded(job.items),
                              differences=(diff,), verified=False)

    vehicles = three()
    vehicles[0].upload_answer = answers(differs)
    sh = fleet(vehicles, uploads=UploadPolicy(retry_s=2.0))
    sh.answer(act.Upload)
    up = sh.sup.status()["uploads"]["1"]
    assert up["phase"] == "retry_wait" and not up["verified"]
    assert up["differences"] == [{"seq": 1, "field": "param2", "sent": 2.0, "received": 5.0}]
    assert up["result"].startswith("1 difference: seq 1 param2: sent 2")
    [rec] = upload_records(sh, 1)
    assert not rec["verified"] and rec["differences"] == up["differences"]
    assert sh.sup.next_deadline() == sh.now + 2.0
    sh.advance(2.0)
    sh.telemetry()
    sh.tick()
    sh.answer(act.Upload)
    up = sh.sup.status()["uploads"]["1"]
    assert (up["phase"], up["verified"], up["attempts"], up["differences"]) == \
        ("held", True, 2, [])


# --- job results that come late, fail, or never come ----------------------------------------

def test_the_result_of_a_cancelled_or_unknown_job_is_ignored():
    vehicles = three()
    vehicles[0].upload_answer = lambda job: None  # still running when T1 goes
    sh = fleet(vehicles)
    sh.answer(act.Upload)
    [late] = sh.open_jobs(act.Upload, 1)
    sh.sup.reload([TASKS[1]], sh.now)
    sh.tick()
    assert late.job in sh.cancelled
    sh.answer(act.Clear)
    before = sh.sup.status()
    mark = sh.mark()
    sh.sup.job_done(late.job, verified(late.items), sh.now)  # the upload's result, too late
    sh.sup.job_done(9999, verified(late.items), sh.now)  # no such job
    sh.collect()
    assert sh.log[mark:] == []
    assert sh.sup.status() == before
    assert sh.sup.status()["uploads"]["1"]["task"] is None


def test_a_failed_upload_job_is_said_and_retried_like_a_timeout():
    sh = fleet(three(), uploads=UploadPolicy(retry_s=2.0))
    [job] = sh.open_jobs(act.Upload, 1)
    sh.fail(job, "OSError: [Errno 101] Network is unreachable")
    [said] = sh.events("job_failed")
    assert said["message"] == "vehicle 1: mission job: OSError: [Errno 101] Network is unreachable"
    mission = sh.sup.missions[1]
    assert mission.phase is Phase.RETRY_WAIT and mission.retry_at_s == sh.now + 2.0
    assert "Network is unreachable" in mission.last_result
    sh.advance(2.0)
    sh.telemetry()
    sh.tick()
    assert len(sh.open_jobs(act.Upload, 1)) == 1


def test_a_retry_is_not_sent_to_a_vehicle_that_left_and_lost_its_task():
    vehicles = three()
    vehicles[0].upload_answer = answers(failed_upload(upload_timed_out()))
    sh = fleet(vehicles, uploads=UploadPolicy(retry_s=3.0),
               propagation=PropagationConfig(staleness_timeout_s=1.0))
    sh.settle()
    assert sh.phase(1) == "retry_wait" and sh.sup.next_deadline() == sh.now + 3.0
    sh.run(2.0, 0.5, 2, 3)  # vehicle 1 falls silent
    assert sh.sup.engine.plan == {2: "T2", 3: "T1"}
    mark = sh.mark()
    sh.run(1.0, 0.5, 2, 3)  # the retry's deadline
    assert [(u.sysid, task_of_items(u.items, TASKS)) for u in sh.uploads(since=mark)] == []


# --- starting missions ------------------------------------------------------------------------

@pytest.mark.parametrize("autopilot", [PX4, ARDUPILOT])
def test_with_auto_start_a_verified_upload_is_flown(autopilot):
    vehicles = three(autopilot)
    sh = fleet(vehicles, start=StartPolicy(auto=True))
    assert sh.open_jobs(act.Exchange, what="mission start") == []  # not before it holds it
    sh.answer(act.Upload)
    starts = sh.open_jobs(act.Exchange, what="mission start")
    assert sorted(s.sysid for s in starts) == [1, 2]
    assert sh.sup.status()["uploads"]["1"]["start"] == "starting"
    for s in starts:
        sh.drive(s)
    steps = "start mission" if autopilot == PX4 else "set mode GUIDED, arm, start mission"
    started = sh.events("mission_started")
    assert [e["details"]["sysid"] for e in started] == [1, 2]
    assert all(f"(uploaded; {steps};" in e["message"] for e in started)
    assert [sh.sup.status()["uploads"][k]["start"] for k in "12"] == ["started", "started"]
    assert vehicles[0].armed and (autopilot == ARDUPILOT or vehicles[0].custom_mode ==
                                  PX4_AUTO_MISSION)


def test_a_transient_refusal_is_retried_and_a_vehicle_that_never_can_arm_is_reported():
    vehicles = three(ARDUPILOT)
    v1, v2 = vehicles[:2]
    rejected = []

    def once(cmd) -> int:  # the first arm: "PreArm: ..." (MAV_RESULT_FAILED), then fine
        if cmd.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and not rejected:
            rejected.append(cmd)
            return mavlink2.MAV_RESULT_FAILED
        return mavlink2.MAV_RESULT_ACCEPTED

    v1.command_answer = once
    v2.prearm_ok = False  # its pre-arm checks never pass
    sh = fleet(vehicles, start=StartPolicy(auto=True, exchange=StartConfig(give_up_s=20.0)))
    sh.answer(act.Upload)
    for start in sh.open_jobs(act.Exchange, what="mission start"):
        sh.drive(start)
    [refused] = sh.events("start_refused")
    assert refused["details"]["sysid"] == 1 and refused["details"]["step"] == "arm"
    assert [e["details"]["sysid"] for e in sh.events("mission_started")] == [1]
    [failed] = sh.events("start_failed")
    assert failed["details"]["sysid"] == 2
    assert "not started after 20 s" in failed["message"] and "pre-arm" in failed["message"]
    [said] = [t for t in sh.actions(act.Tell) if "not started" in t.text]
    assert said.text.startswith("gcs-alloc: veh 2 not started: not started after 20 s")
    assert said.severity == mavlink2.MAV_SEVERITY_WARNING
    assert not v2.armed  # never sent an arm it would refuse
    status = sh.sup.status()["uploads"]
    assert status["1"]["start"] == "started" and status["2"]["start"].startswith("failed: ")


def test_stop_jobs_cancels_every_job_and_a_running_start_says_cancelled():
    sh = fleet(three(), start=StartPolicy(auto=True))
    sh.finish(sh.open_jobs(act.Upload, 1)[0])  # 1 starts; 2 still uploads; intervals run
    assert sh.sup.status()["uploads"]["1"]["start"] == "starting"
    running = set(sh.jobs)
    assert len(running) >= 3
    mark = sh.mark()
    sh.sup.stop_jobs()
    sh.collect()
    assert {a.job for a in sh.actions(act.CancelJob, mark)} == running
    assert sh.sup.running_jobs() == []
    assert sh.sup.status()["uploads"]["1"]["start"] == "cancelled"


def test_a_start_job_that_fails_does_not_stay_starting():
    sh = fleet(three(), start=StartPolicy(auto=True))
    sh.finish(sh.open_jobs(act.Upload, 1)[0])
    [start] = sh.open_jobs(act.Exchange, 1, "mission start")
    sh.fail(start, "DaemonError: no link to vehicle 1")
    assert start.job not in sh.sup.running_jobs()
    assert sh.sup.status()["uploads"]["1"]["start"] != "starting"

