"""An ArduPlane QuadPlane says FIXED_WING in its HEARTBEAT (ArduPlane V4.8.0-dev SITL ``--model
quadplane``: type 1; ``QuadPlane::get_mav_type``): the supervisor asks its ``Q_ENABLE`` and flies
it as a VTOL when it says 1, as a plane when it says 0 or nothing, and allocates it only once
it knows (hand-advanced clock, no sockets)."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import ARDUPILOT, FakeVehicle, Shell, geo_task, settings

from gcs_alloc.mavlink_vocab import MavCmd
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.quadplane import ANSWER_WAIT_S, RESEND_S
from gcs_alloc.vehicle_types import VehicleType

PLANE_MANUAL = 0
TASKS = (geo_task("T1", 0.0, 300.0, 40.0),)


def _shell(mav_type: int = mavlink2.MAV_TYPE_FIXED_WING, **kw: object) -> Shell:
    return Shell(settings(TASKS, fleet=frozenset({1}), **kw),
                 [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=ARDUPILOT, custom_mode=PLANE_MANUAL,
                              mav_type=mav_type)])


def _reads(sh: Shell, since: int = 0) -> list[act.Send]:
    return [a for a in sh.actions(act.Send, since) if a.message.get_type() == "PARAM_REQUEST_READ"]


def _uploaded_commands(sh: Shell) -> list[int]:
    [up] = sh.actions(act.Upload)
    return [int(i.command) for i in up.items]


def test_an_arduplane_is_asked_q_enable_and_not_allocated_until_it_answers() -> None:
    sh = _shell()
    sh.through_startup()
    [read] = _reads(sh)
    assert read.sysid == 1 and read.message.param_id == "Q_ENABLE" and read.message.param_index == -1
    assert read.message.target_system == 1 and read.message.target_component == 1
    sh.run(2.0)
    assert sh.actions(act.Upload) == []  # plane or VTOL: not known yet, so no mission
    sh.receive(sh.vehicles[1].param_value("Q_ENABLE", 1.0))
    sh.run(1.0)
    assert sh.sup._vehicle_type(1) is VehicleType.VTOL
    assert sh.sup.status()["vehicle_types"] == {"1": "vtol"}
    [event] = sh.events("vehicle_type")
    assert event["details"] == {"sysid": 1, "vehicle_type": "vtol"}
    commands = _uploaded_commands(sh)
    assert MavCmd.NAV_VTOL_TAKEOFF in commands and MavCmd.NAV_TAKEOFF not in commands


def test_q_enable_0_is_a_plane() -> None:
    sh = _shell()
    sh.through_startup()
    sh.receive(sh.vehicles[1].param_value("Q_ENABLE", 0.0))
    sh.run(1.0)
    assert sh.sup._vehicle_type(1) is VehicleType.PLANE
    assert MavCmd.NAV_TAKEOFF in _uploaded_commands(sh)


def test_no_answer_is_asked_again_then_taken_for_a_plane() -> None:
    sh = _shell()
    sh.through_startup()
    sh.run(ANSWER_WAIT_S - 1.0)
    reads = _reads(sh)
    assert len(reads) >= (ANSWER_WAIT_S - 1.0) / RESEND_S - 1  # lost reads are sent again
    assert sh.actions(act.Upload) == []
    sh.run(2.0)
    assert sh.sup._vehicle_type(1) is VehicleType.PLANE
    assert MavCmd.NAV_TAKEOFF in _uploaded_commands(sh)
    mark = sh.mark()
    sh.run(3.0)
    assert _reads(sh, mark) == []  # given up: not asked again


def test_neither_a_copter_nor_a_configured_vehicle_is_asked() -> None:
    copter = _shell(mavlink2.MAV_TYPE_QUADROTOR, )
    copter.vehicles[1].custom_mode = 4
    copter.through_startup()
    assert _reads(copter) == [] and copter.actions(act.Upload)
    told = _shell(vehicle_types={1: VehicleType.VTOL})
    told.through_startup()
    assert _reads(told) == []
    assert MavCmd.NAV_VTOL_TAKEOFF in _uploaded_commands(told)


def test_the_transition_after_its_waypoint_says_a_quadplane_reached_its_task() -> None:
    """ArduPlane sends one MISSION_ITEM_REACHED per loop: of the DO_VTOL_TRANSITION that
    completes with the task's waypoint (SITL: "reached 3", never 2). That one marks it done."""
    from gcs_alloc.mission.planner import MissionTemplate
    sh = _shell(template=MissionTemplate(loiter_time_s=20.0))
    sh.through_startup()
    sh.receive(sh.vehicles[1].param_value("Q_ENABLE", 1.0))
    sh.run(1.0)
    [up] = sh.actions(act.Upload)
    seqs = {int(i.command): i.seq for i in up.items if i.seq > 0}
    wp, transition = seqs[MavCmd.NAV_WAYPOINT], seqs[MavCmd.DO_VTOL_TRANSITION]
    assert transition == wp + 1
    sh.receive(sh.vehicles[1].item_reached(transition))
    sh.tick()
    [done] = sh.events("task_done")
    assert "T1" in done["message"]
    [reached] = sh.events("task_item_reached")
    assert reached["details"] == {"sysid": 1, "task_id": "T1", "seq": transition}


def test_a_restarted_daemon_keeps_the_mission_a_quadplane_already_holds() -> None:
    """The startup read waits for the answer: compared with a plane's mission, the QuadPlane's
    own would not be recognised, and would be uploaded again."""
    first = _shell()
    first.through_startup()
    first.receive(first.vehicles[1].param_value("Q_ENABLE", 1.0))
    first.run(1.0)
    assert len(first.actions(act.Upload)) == 1
    vehicle = first.vehicles[1]
    assert any(i.command == MavCmd.NAV_VTOL_TAKEOFF for i in vehicle.mission)
    second = Shell(settings(TASKS, fleet=frozenset({1})), [vehicle])
    second.telemetry()
    second.settle()
    assert second.actions(act.Download) == []  # not read before its kind is known
    second.receive(vehicle.param_value("Q_ENABLE", 1.0))
    second.settle()
    second.run(1.0)
    assert second.actions(act.Download) and second.actions(act.Upload) == []
    [found] = second.events("mission_found")
    assert "already holds the mission of task T1" in found["message"], found
