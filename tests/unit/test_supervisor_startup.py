"""The fleet supervisor from a vehicle's first HEARTBEAT to its first decision, with the clock in
the test's hands: the telemetry it asks for, the startup read (inventory), when the first
decision may be taken, a join decided at once, a restart that costs no upload.

The loopback tests cover the same ground end to end (test_daemon_start, test_daemon_restart,
test_daemon_latency, test_daemon_reconnect); the timing they can only bound, these pin down.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import (
    ARDUPILOT,
    COPTER_AUTO,
    PX4,
    FakeVehicle,
    Shell,
    downloaded,
    geo_task,
    settings,
    task_of_items,
)

from gcs_alloc.mission.items import MissionItem
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import DEFAULT_MESSAGE_RATES_HZ, StartPolicy, StartupPolicy

TASKS = (geo_task("T1", -10, -25), geo_task("T2", 10, -25))
ALL_RATES = list(DEFAULT_MESSAGE_RATES_HZ)
ARDUPILOT_REFUSES = ("GLOBAL_POSITION_INT_COV", "ODOMETRY", "ESTIMATOR_STATUS")


def three(autopilot: int = PX4) -> list[FakeVehicle]:
    """(-10,-10), (10,-10), (-10,10): T1 and T2 just south of vehicles 1 and 2; 3 spare."""
    return [FakeVehicle(1, (-10, -10, 0), autopilot=autopilot),
            FakeVehicle(2, (10, -10, 0), autopilot=autopilot),
            FakeVehicle(3, (-10, 10, 0), autopilot=autopilot)]


def refuse(*names: str):
    """A vehicle's answer to SET_MESSAGE_INTERVAL: DENIED for ``names`` (as ArduPilot for what
    it never sends), ACCEPTED otherwise."""
    ids = {getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in names}

    def answer(cmd) -> int:
        if cmd.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and int(cmd.param1) in ids:
            return mavlink2.MAV_RESULT_DENIED
        return mavlink2.MAV_RESULT_ACCEPTED
    return answer


# --- telemetry requests ------------------------------------------------------------------------

def test_streams_are_asked_on_the_first_heartbeat_one_interval_exchange_at_a_time():
    sh = Shell(settings(TASKS), [FakeVehicle(1)])
    sh.receive(sh.vehicles[1].heartbeat())
    [rds] = sh.sent("REQUEST_DATA_STREAM")
    m = rds.message
    assert (rds.sysid, m.target_system, m.req_stream_id, m.req_message_rate, m.start_stop) == \
        (1, 1, 0, 4, 1)
    # One SET_MESSAGE_INTERVAL at a time: the next only once the previous has its ACK.
    v = sh.vehicles[1]
    asked = []
    while (running := sh.open_jobs(act.Exchange, 1, "SET_MESSAGE_INTERVAL")):
        assert len(running) == 1
        [job] = running
        name = job.what.removeprefix("SET_MESSAGE_INTERVAL ")
        sh.drive(job)
        cmd = v.commands[-1]
        assert (cmd.command, cmd.param1) == (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                             getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"))
        assert cmd.param2 == pytest.approx(1e6 / DEFAULT_MESSAGE_RATES_HZ[name])
        asked.append(name)
    assert asked == ALL_RATES
    # Heard again: nothing is asked again (it is no new vehicle).
    mark = sh.mark()
    sh.receive(sh.vehicles[1].heartbeat())
    assert sh.sent("REQUEST_DATA_STREAM", mark) == [] and sh.interval_requests(1, mark) == []


def test_a_refused_interval_is_logged_once_and_not_asked_again_while_no_position_comes():
    v = FakeVehicle(1, autopilot=ARDUPILOT, command_answer=refuse(*ARDUPILOT_REFUSES))
    sh = Shell(settings(TASKS), [v])
    sh.telemetry(position=False)  # ArduPilot before its fix: HEARTBEATs only
    sh.settle()
    refused = [e["details"] for e in sh.events("interval_refused")]
    assert sorted(d["message"] for d in refused) == sorted(ARDUPILOT_REFUSES)
    assert all(d["result"] == mavlink2.MAV_RESULT_DENIED for d in refused)
    assert sh.sup.status()["intervals_refused"] == {"1": {n: "DENIED" for n in ARDUPILOT_REFUSES}}
    # Still no position: asked again every rerequest_s (3 s) — without what it refused.
    mark = sh.mark()
    sh.advance(3.0)
    sh.telemetry(position=False)
    sh.settle()
    assert sh.sent("REQUEST_DATA_STREAM", mark) == []  # not before the period is over
    sh.advance(0.5)
    sh.telemetry(position=False)
    sh.settle()
    assert len(sh.sent("REQUEST_DATA_STREAM", mark, sysid=1)) == 1
    assert sh.interval_requests(1, mark) == [n for n in ALL_RATES if n not in ARDUPILOT_REFUSES]
    assert sh.events("interval_refused", mark) == []
    # With a position it is not asked again.
    mark = sh.mark()
    sh.telemetry()
    sh.run(10.0, 1.0)
    assert sh.sent("REQUEST_DATA_STREAM", mark) == []


def test_a_reboot_asks_for_every_stream_again_refused_ones_included():
    v = FakeVehicle(1, autopilot=ARDUPILOT, command_answer=refuse(*ARDUPILOT_REFUSES))
    sh = Shell(settings(TASKS), [v])
    sh.telemetry()
    sh.settle()
    sh.run(2.0, 1.0)
    assert sh.sup.intervals_refused[1]
    mark = sh.mark()
    v.booted_at_s = sh.now  # time_boot_ms steps back: the autopilot restarted
    v.command_answer = None  # new firmware: it now sends them all
    sh.advance(0.5)
    sh.telemetry()
    assert sh.kinds(mark)[:1] == ["vehicle_rebooted"]
    assert len(sh.sent("REQUEST_DATA_STREAM", mark, sysid=1)) == 1
    sh.settle()
    assert sh.interval_requests(1, mark) == ALL_RATES
    assert sh.sup.status()["intervals_refused"] == {}


def test_a_reconnected_link_asks_its_vehicles_again_and_only_them():
    vehicles = three()
    vehicles[2].link = 1
    sh = Shell(settings(TASKS), vehicles)
    sh.telemetry()
    sh.settle()
    mark = sh.mark()
    assert sh.sup.link_reconnected(0, sh.now) == [1, 2]
    sh.collect()
    assert sorted(a.sysid for a in sh.sent("REQUEST_DATA_STREAM", mark)) == [1, 2]
    sh.settle()
    assert sh.interval_requests(1, mark) == ALL_RATES == sh.interval_requests(2, mark)
    assert sh.interval_requests(3, mark) == []


def test_a_vehicle_without_a_3d_fix_takes_no_part_until_it_has_one():
    vehicles = three()
    v2 = vehicles[1]
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3}), startup=StartupPolicy(max_wait_s=1.0)),
               vehicles)
    sh.receive(v2.gps(sh.now, fix_type=1))  # GPS_FIX_TYPE_NO_FIX: its position means nothing
    sh.telemetry()
    sh.settle()
    assert sh.sup.status()["no_position"] == {"2": "no 3-D fix (GPS_RAW_INT fix_type 1)"}
    sh.run(1.0, 0.5)
    assert sh.sup.engine.plan == {1: "T1", 3: "T2"}  # the first decision went on without it
    sh.receive(v2.gps(sh.now, fix_type=3))
    mark = sh.mark()
    sh.receive(v2.position(sh.now))
    assert sh.sup.next_deadline() == -math.inf
    sh.settle()
    assert sh.sup.status()["no_position"] == {}
    assert sh.sup.last_decision.reason == "vehicle(s) joined: [2]"
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert [u.sysid for u in sh.uploads(since=mark)] == [2]
    assert [c.sysid for c in sh.actions(act.Clear, mark)] == [3]


# --- the startup read and the first decision --------------------------------------------------

def test_each_vehicle_is_read_before_its_first_decision():
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3})), three())
    sh.telemetry()
    assert sorted(j.sysid for j in sh.open_jobs(act.Download)) == [1, 2, 3]
    sh.tick()
    sh.advance(1.0)
    sh.telemetry()
    sh.tick()
    assert sh.sup.last_decision is None and sh.uploads() == []
    assert sh.sup.status()["vehicles_ready"] == []
    for job in sh.open_jobs(act.Download):
        sh.finish(job, downloaded(()))
    sh.tick()
    assert sh.sup.last_decision is not None
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}
    assert sorted(u.sysid for u in sh.uploads()) == [1, 2]


def test_with_a_fleet_the_first_decision_waits_for_every_member_read_and_positioned():
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3}), startup=StartupPolicy(max_wait_s=5.0)),
               three())
    sh.telemetry(1, 3)
    sh.settle()
    assert sh.sup.last_decision is None
    assert sh.sup.next_deadline() == 5.0  # the startup deadline: the latest it waits
    sh.advance(2.0)
    sh.telemetry(1, 3)
    sh.receive(sh.vehicles[2].heartbeat())  # 2 appears, no position yet
    [read] = sh.open_jobs(act.Download, 2)
    sh.tick()
    assert sh.sup.next_deadline() == 5.0
    sh.finish(read)
    assert sh.sup.next_deadline() == -math.inf  # a read done: tick at once
    sh.tick()
    assert sh.sup.last_decision is None  # 2 has no position yet
    assert sh.sup.next_deadline() == 5.0
    sh.advance(1.0)
    sh.receive(sh.vehicles[2].position(sh.now))
    assert sh.sup.next_deadline() == -math.inf  # its first position: it may be eligible now
    sh.tick()
    assert sh.sup.last_decision is not None and sh.sup.last_decision.now_s == 3.0
    assert {v.sysid for v in sh.sup.last_decision.solved_vehicles} == {1, 2, 3}


def test_with_a_fleet_the_first_decision_waits_at_most_max_wait_s():
    sh = Shell(settings(TASKS, fleet=frozenset({1, 2, 3}), startup=StartupPolicy(max_wait_s=5.0)),
               three())
    sh.telemetry(1, 3)
    sh.settle()
    sh.run(4.5, 0.5, 1, 3)  # vehicle 2 never comes
    assert sh.sup.last_decision is None and sh.now == 4.5
    sh.advance(0.5)
    sh.telemetry(1, 3)
    sh.tick()
    assert sh.sup.last_decision is not None and sh.sup.last_decision.now_s == 5.0
    assert sh.sup.engine.plan == {1: "T1", 3: "T2"}


def test_discovering_the_first_decision_waits_settle_s_and_for_the_reads_of_those_heard():
    sh = Shell(settings(TASKS, startup=StartupPolicy(settle_s=1.0, max_wait_s=5.0)), three())
    sh.telemetry(1)
    sh.settle()
    assert sh.sup.last_decision is None
    assert sh.sup.next_deadline() == 1.0  # the settle time after the first vehicle was heard
    sh.advance(0.5)
    sh.telemetry(1)
    sh.telemetry(2)  # heard within the settle time: its read is waited for
    [read] = sh.open_jobs(act.Download, 2)
    sh.answer(act.Exchange)
    sh.advance(0.5)
    sh.telemetry(1, 2)
    sh.tick()
    assert sh.sup.last_decision is None
    sh.finish(read)
    assert sh.sup.next_deadline() == -math.inf
    sh.tick()
    assert sh.sup.last_decision is not None and sh.sup.engine.plan == {1: "T1", 2: "T2"}


def test_a_joining_vehicle_is_decided_on_at_the_tick_after_its_position():
    """test_daemon_latency's property: the join costs no tick period. A read finishing, or the
    first position of a vehicle that is read but not yet eligible, makes the deadline -inf,
    and that very tick decides and uploads."""
    tasks = (geo_task("T1", -10, 30), geo_task("T2", 10, 30), geo_task("T3", 0, -30))
    vehicles = [FakeVehicle(1, (-10, 0, 0)), FakeVehicle(2, (10, 0, 0)),
                FakeVehicle(3, (0, -20, 0))]
    sh = Shell(settings(tasks, startup=StartupPolicy(settle_s=0.5, max_wait_s=1.0)), vehicles)
    sh.telemetry(1, 2)
    sh.settle()
    sh.advance(0.5)
    sh.telemetry(1, 2)
    sh.settle()
    assert sh.sup.last_decision.now_s == 0.5 and sh.sup.engine.plan == {1: "T1", 2: "T2"}
    sh.run(2.0, 0.5, 1, 2)
    assert sh.sup.next_deadline() is None  # nothing pending: the shell's own period rules
    sh.telemetry(1, 2)
    assert sh.sup.next_deadline() is None  # positions of vehicles already in: no wake-up
    # The joiner: HEARTBEAT first, its read, then (a real autopilot: later) its position.
    sh.receive(vehicles[2].heartbeat())
    sh.answer()
    assert sh.sup.next_deadline() == -math.inf
    sh.tick()
    assert sh.sup.engine.plan == {1: "T1", 2: "T2"}  # no position yet
    t_join = sh.now
    mark = sh.mark()
    sh.receive(vehicles[2].position(sh.now))
    assert sh.sup.next_deadline() == -math.inf
    sh.tick()  # at the same instant: no time passed between the position and the decision
    assert sh.sup.last_decision.now_s == t_join
    assert sh.sup.last_decision.reason == "vehicle(s) joined: [3]"
    assert sh.sup.engine.plan == {1: "T1", 2: "T2", 3: "T3"}
    [up] = sh.uploads(since=mark)
    assert up.sysid == 3 and task_of_items(up.items, tasks) == "T3"


def test_joins_within_min_interval_of_a_decision_are_decided_together_when_it_has_passed():
    """``[replan] min_interval_s`` (1 s by default): two vehicles joining 0.2 and 0.6 s after a
    decision cause one decision, at 1 s, for both, not one each (at 200 vehicles a decision for
    each event left the daemon no time to read)."""
    tasks = (geo_task("T1", -10, 30), geo_task("T2", 10, 30), geo_task("T3", 0, -30),
             geo_task("T4", 30, 0))
    vehicles = [FakeVehicle(1, (-10, 0, 0)), FakeVehicle(2, (10, 0, 0)),
                FakeVehicle(3, (0, -20, 0)), FakeVehicle(4, (25, 0, 0))]
    sh = Shell(settings(tasks, startup=StartupPolicy(settle_s=0.5, max_wait_s=1.0),
                        engine=EngineConfig(replan_period_s=5.0, min_dwell_s=0.0,
                                            min_improvement=0.05)), vehicles)
    assert sh.sup.settings.engine.min_interval_s == 1.0
    sh.telemetry(1, 2)
    sh.settle()
    sh.advance(0.5)
    sh.telemetry(1, 2)
    sh.settle()
    decided = sh.sup.last_decision.now_s
    count = sh.sup.stats.decisions
    for sysid, at in ((3, 0.2), (4, 0.6)):
        sh.advance(decided + at - sh.now)
        sh.receive(vehicles[sysid - 1].heartbeat())
        sh.answer()
        sh.receive(vehicles[sysid - 1].position(sh.now))
        sh.telemetry(1, 2)
        sh.tick()
        assert sh.sup.stats.decisions == count  # asked, not yet decided
    sh.advance(decided + 1.0 - sh.now)
    sh.telemetry(1, 2, 3, 4)
    sh.tick()
    assert sh.sup.stats.decisions == count + 1
    assert sh.sup.last_decision.now_s == decided + 1.0
    assert sh.sup.last_decision.reason == "vehicle(s) joined: [3, 4]"
    assert sh.sup.engine.plan == {1: "T1", 2: "T2", 3: "T3", 4: "T4"}


# --- restart: what the vehicles already hold ----------------------------------------------------

def allocated(vehicles, **kw) -> Shell:
    sh = Shell(settings(TASKS, fleet=frozenset(v.sysid for v in vehicles), **kw), vehicles)
    sh.telemetry()
    sh.settle()
    return sh


@pytest.mark.parametrize("autopilot", [PX4, ARDUPILOT])
def test_a_restart_keeps_the_missions_the_vehicles_already_hold(autopilot):
    vehicles = three(autopilot)
    first = allocated(vehicles)
    assert first.sup.engine.plan == {1: "T1", 2: "T2"}
    if autopilot == ARDUPILOT:  # it reads back its own home at seq 0, not ours
        for v in vehicles[:2]:
            home = v.mission[0]
            v.mission = (home.replace(x=home.x + 5000, z=home.z + 3.0), *v.mission[1:])
    second = allocated(vehicles)
    assert second.uploads() == [] and second.actions(act.Clear) == []
    assert second.sup.engine.plan == first.sup.engine.plan
    assert second.sup.stats.missions_already_held == 2
    assert {k: (u["task"], u["result"], u["phase"]) for k, u in
            second.sup.status()["uploads"].items()} == {
        "1": ("T1", "already held", "held"), "2": ("T2", "already held", "held")}
    found = [e["message"] for e in second.events("mission_found")]
    assert sorted(found) == [f"vehicle {s} already holds the mission of task {t}: kept, not "
                             "uploaded" for s, t in ((1, "T1"), (2, "T2"))]
    assert second.decisions()[-1]["changes"] == {}


def test_after_a_restart_only_the_vehicles_without_their_mission_get_one():
    vehicles = three(ARDUPILOT) + [FakeVehicle(4, (10, 10, 0), autopilot=ARDUPILOT)]
    tasks = (*TASKS, geo_task("T3", -10, 25), geo_task("T4", 10, 25))
    first = Shell(settings(tasks, fleet=frozenset({1, 2, 3, 4})), vehicles)
    first.telemetry()
    first.settle()
    assert first.sup.engine.plan == {1: "T1", 2: "T2", 3: "T3", 4: "T4"}
    v3, v4 = vehicles[2:]
    v3.mission = v3.mission[:2]  # cut short (ArduPilot writes items as they come)
    v4.mission = (v4.mission[0], MissionItem(  # another GCS's survey point 60 m east
        seq=1, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command=mavlink2.MAV_CMD_NAV_WAYPOINT,
        x=round(47.397742 * 1e7), y=round(8.546394 * 1e7), z=30.0))
    second = Shell(settings(tasks, fleet=frozenset({1, 2, 3, 4})), vehicles)
    second.telemetry()
    second.settle()
    assert sorted(u.sysid for u in second.uploads()) == [3, 4]
    assert second.sup.stats.missions_already_held == 2
    assert second.sup.engine.plan == first.sup.engine.plan
    assert [second.task_of(s) for s in (1, 2, 3, 4)] == ["T1", "T2", "T3", "T4"]
    foreign = [e["message"] for e in second.events("mission_found")
               if "none of our" in e["message"]]
    assert foreign == [f"vehicle {s} holds a mission of 2 items that is none of our tasks"
                       for s in (3, 4)]


def test_with_auto_start_a_kept_mission_not_flown_is_started_and_one_flown_is_not():
    vehicles = three(ARDUPILOT)
    allocated(vehicles)
    v1, v2, _ = vehicles
    v2.armed, v2.custom_mode = True, COPTER_AUTO  # flying its mission already
    second = allocated(vehicles, start=StartPolicy(auto=True))
    assert second.uploads() == []
    [start] = second.open_jobs(act.Exchange, what="mission start")
    assert start.sysid == 1
    second.drive(start)
    [started] = second.events("mission_started")
    assert started["message"].startswith("vehicle 1 flies task T1 (kept mission; set mode GUIDED, "
                                         "arm, start mission;")
    uploads = second.sup.status()["uploads"]
    assert (uploads["1"]["start"], uploads["2"]["start"]) == ("started", None)
    assert v1.armed and v1.custom_mode == COPTER_AUTO


def test_asked_again_while_an_interval_exchange_runs_the_round_is_not_doubled():
    sh = Shell(settings(TASKS), [FakeVehicle(1)])
    sh.receive(sh.vehicles[1].heartbeat())
    [running] = sh.open_jobs(act.Exchange, 1)
    mark = sh.mark()
    sh.sup.link_reconnected(0, sh.now)
    sh.collect()
    assert len(sh.sent("REQUEST_DATA_STREAM", mark, sysid=1)) == 1
    assert sh.open_jobs(act.Exchange, 1) == [running]
    sh.settle()
    assert sh.interval_requests(1) == ALL_RATES  # each asked once
