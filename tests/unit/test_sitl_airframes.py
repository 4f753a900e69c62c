"""The mock's airframes on a manual clock: a fixed-wing that cannot stop or turn on the spot, a
rover that never leaves the ground; each with its ArduPilot firmware's mode numbers, arming
rules and mission storage."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import DEFAULT_HOME, LocalFrame, VehicleConfig, VehicleCore
from sitl_mock.constants import Airframe, Flavour, FlightMode
from sitl_mock.mavlink_vocab import MavCmd, MavMissionResult, MavResult, PlaneMode, RoverMode
from sitl_mock.testing import CoreDriver

FRAME = LocalFrame(DEFAULT_HOME)
PLANE = {"airframe": Airframe.PLANE, "cruise_speed_m_s": 20.0, "turn_radius_m": 50.0,
         "loiter_radius_m": 60.0, "climb_rate_m_s": 5.0}


def vehicle(flavour: Flavour = Flavour.ARDUPILOT, **kw: Any) -> CoreDriver:
    kw.setdefault("boot_time_s", 0.0)
    cfg = VehicleConfig(system_id=3, flavour=flavour, **kw)
    return CoreDriver(VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(1)))


def command(d: CoreDriver, cmd: int, *params: float) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    out = d.send(mavlink2.MAVLink_command_long_message(3, 1, cmd, 0, *p))
    return next(m for m in out if m.get_type() == "COMMAND_ACK")


def upload(d: CoreDriver, items: list[tuple[int, tuple[float, float, float, float], float, float,
                                            float]]) -> list[Any]:
    """items: (command, (param1..4), east_m, north_m, alt_rel_m); ArduPilot's home first."""
    rows = [(MavCmd.NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 488.0)] + items
    d.send(mavlink2.MAVLink_mission_count_message(3, 1, len(rows), 0))
    out: list[Any] = []
    for seq, (cmd, p, east, north, z) in enumerate(rows):
        geo = FRAME.to_geo(east, north, 0.0)
        out = d.send(mavlink2.MAVLink_mission_item_int_message(
            3, 1, seq, 0 if seq == 0 else 3, cmd, 0, 1, *p,
            round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), z, 0))
    ack = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert ack and ack[-1].type == MavMissionResult.ACCEPTED
    return rows


def fly(d: CoreDriver, seconds: float, dt: float = 0.1) -> np.ndarray:
    track = []
    for _ in range(round(seconds / dt)):
        d.advance(dt)
        t = d.core.truth()
        track.append((*t.enu_m, *t.vel_enu_m_s))
    return np.array(track)


def test_heartbeat_says_what_it_is_and_uses_its_firmwares_mode_numbers() -> None:
    for airframe, mav_type in ((Airframe.PLANE, 1), (Airframe.ROVER, 10), (Airframe.COPTER, 2)):
        d = vehicle(airframe=airframe)
        d.run_until(1.5)
        assert d.of_type("HEARTBEAT")[-1].type == mav_type
    plane = vehicle(**PLANE)
    assert command(plane, MavCmd.DO_SET_MODE, 1, PlaneMode.LOITER).result == MavResult.ACCEPTED
    plane.run_until(1.5)
    assert plane.of_type("HEARTBEAT")[-1].custom_mode == PlaneMode.LOITER == 12
    # 17 is a copter's BRAKE and no plane mode the mock has: refused
    assert command(plane, MavCmd.DO_SET_MODE, 1, 17).result == MavResult.DENIED
    rover = vehicle(airframe=Airframe.ROVER)
    assert command(rover, MavCmd.DO_SET_MODE, 1, RoverMode.HOLD).result == MavResult.ACCEPTED
    assert rover.core.truth().mode is FlightMode.HOLD


def test_arduplane_stores_a_waypoints_radius_not_its_hold() -> None:
    d = vehicle(**PLANE)
    upload(d, [(MavCmd.NAV_WAYPOINT, (7.0, 30.0, 12.0, 0.0), 300.0, 0.0, 50.0)])
    wp = d.core.mission.items[1]
    assert (wp.param1, wp.param2, wp.param3) == (0.0, 30.0, 12.0)
    copter = vehicle()
    upload(copter, [(MavCmd.NAV_WAYPOINT, (7.0, 30.0, 12.0, 0.0), 300.0, 0.0, 50.0)])
    wp = copter.core.mission.items[1]
    assert (wp.param1, wp.param2, wp.param3) == (7.0, 0.0, 0.0)


def test_a_plane_arms_in_auto_climbs_out_and_never_turns_tighter_than_it_can() -> None:
    d = vehicle(**PLANE)
    # A task behind it: it took off heading north (0 deg), the task is 300 m south.
    upload(d, [(MavCmd.NAV_TAKEOFF, (15.0, 0.0, 0.0, 0.0), 0.0, 0.0, 40.0),
               (MavCmd.NAV_WAYPOINT, (0.0, 2.0, 0.0, 0.0), 0.0, -300.0, 40.0),
               (MavCmd.NAV_LOITER_UNLIM, (0.0, 0.0, 0.0, 0.0), 0.0, -300.0, 40.0)])
    assert command(d, MavCmd.DO_SET_MODE, 1, PlaneMode.AUTO).result == MavResult.ACCEPTED
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1).result == MavResult.ACCEPTED
    track = fly(d, 120.0)
    speed = np.hypot(track[:, 3], track[:, 4])
    airborne = track[:, 2] > 0.5
    assert np.allclose(speed[airborne], 20.0)  # it never slows, let alone stops
    climb_out = track[track[:, 2] < 39.5]
    assert np.all(np.abs(climb_out[:, 0]) < 1e-6) and climb_out[-1, 1] > 100.0  # straight on
    # Curvature: heading change per metre flown is never more than 1 / turn radius.
    heading = np.unwrap(np.arctan2(track[:, 3], track[:, 4]))
    rate = np.abs(np.diff(heading)) / (20.0 * 0.1)
    assert rate.max() <= 1.0 / 50.0 + 1e-9
    reached = [m.seq for m in d.of_type("MISSION_ITEM_REACHED")]
    assert reached[:2] == [1, 2]
    # It circles the hold at its loiter radius, clockwise, and stays in AUTO.
    last = track[-300:]  # the last 30 s
    r = np.hypot(last[:, 0], last[:, 1] + 300.0)
    assert np.all(np.abs(r - 60.0) < 6.0), (r.min(), r.max())
    cross = last[:, 0] * last[:, 4] - (last[:, 1] + 300.0) * last[:, 3]  # z of r x v
    assert np.all(cross < 0)  # clockwise seen from above
    assert d.core.truth().mode is FlightMode.AUTO and d.core.truth().armed


def test_a_plane_circles_its_loiter_time_then_goes_on_and_rtl_circles_home() -> None:
    d = vehicle(**PLANE, rtl_alt_m=50.0)
    upload(d, [(MavCmd.NAV_TAKEOFF, (15.0, 0.0, 0.0, 0.0), 0.0, 0.0, 30.0),
               (MavCmd.NAV_WAYPOINT, (0.0, 2.0, 0.0, 0.0), 0.0, 400.0, 30.0),
               (MavCmd.NAV_LOITER_TIME, (30.0, 0.0, 1.0, 0.0), 0.0, 400.0, 30.0),
               (MavCmd.NAV_RETURN_TO_LAUNCH, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0)])
    command(d, MavCmd.DO_SET_MODE, 1, PlaneMode.AUTO)
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    fly(d, 200.0)
    times = {m.seq: t for t, m in d.sent if m.get_type() == "MISSION_ITEM_REACHED"}
    assert times[3] - times[2] >= 30.0  # the hold: 30 s circling, then on
    track = fly(d, 60.0)
    r = np.hypot(track[:, 0], track[:, 1])
    assert np.all(np.abs(r[-100:] - 60.0) < 6.0)  # circling home, never landing
    assert np.all(track[:, 2] > 25.0) and d.core.truth().armed


def test_a_plane_refuses_to_arm_in_rtl_and_a_copter_in_auto() -> None:
    plane = vehicle(**PLANE)
    command(plane, MavCmd.DO_SET_MODE, 1, PlaneMode.RTL)
    assert command(plane, MavCmd.COMPONENT_ARM_DISARM, 1).result == MavResult.FAILED
    copter = vehicle()
    command(copter, MavCmd.DO_SET_MODE, 1, 3)  # AUTO
    assert command(copter, MavCmd.COMPONENT_ARM_DISARM, 1).result == MavResult.FAILED


def test_a_rover_drives_on_the_ground_waits_at_a_task_and_stops_where_it_holds() -> None:
    d = vehicle(airframe=Airframe.ROVER, cruise_speed_m_s=4.0)
    upload(d, [(MavCmd.NAV_WAYPOINT, (5.0, 0.0, 0.0, 0.0), 40.0, 0.0, 0.0),
               (MavCmd.NAV_LOITER_UNLIM, (0.0, 0.0, 0.0, 0.0), 40.0, 30.0, 25.0)])
    command(d, MavCmd.DO_SET_MODE, 1, RoverMode.GUIDED)
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1).result == MavResult.ACCEPTED
    assert command(d, MavCmd.MISSION_START).result == MavResult.ACCEPTED  # no takeoff needed
    track = fly(d, 40.0)
    assert np.all(track[:, 2] == 0.0)  # an altitude in an item does not lift it
    times = {m.seq: t for t, m in d.sent if m.get_type() == "MISSION_ITEM_REACHED"}
    assert times[1] == pytest.approx(15.0, abs=0.3)  # 40 m at 4 m/s, then its 5 s hold
    assert 2 not in times  # an unlimited loiter is never done
    end = track[-1]
    assert math.hypot(end[0] - 40.0, end[1] - 30.0) < 0.1 and math.hypot(end[3], end[4]) == 0.0
    assert d.core.truth().armed  # it does not disarm itself on the ground: it is at work


def test_px4_refuses_to_start_a_plane_mission_without_a_landing() -> None:
    """rc.fw_defaults sets MIS_TKO_LAND_REQ 2: a fixed-wing mission needs a landing."""
    d = vehicle(Flavour.PX4, **PLANE)
    d.run_until(2.0)

    def px4_upload(items: list[tuple[int, float, float]]) -> None:
        d.send(mavlink2.MAVLink_mission_count_message(3, 1, len(items), 0))
        for seq, (cmd, north, z) in enumerate(items):
            geo = FRAME.to_geo(0.0, north, 0.0)
            frame = 2 if cmd == MavCmd.DO_LAND_START else 6
            d.send(mavlink2.MAVLink_mission_item_int_message(
                3, 1, seq, frame, cmd, int(seq == 0), 1, 15.0 if seq == 0 else 0.0, 0.0, 0.0,
                0.0, round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), z, 0))
        d.run_until(d.now_s + 2.0)

    px4_upload([(MavCmd.NAV_TAKEOFF, 0.0, 30.0), (MavCmd.NAV_WAYPOINT, 300.0, 30.0),
                (MavCmd.NAV_LOITER_UNLIM, 300.0, 30.0)])
    assert command(d, MavCmd.MISSION_START).result == MavResult.DENIED
    assert d.core.mission.items[0].param1 == 0.0  # PX4 keeps no takeoff pitch
    px4_upload([(MavCmd.NAV_TAKEOFF, 0.0, 30.0), (MavCmd.NAV_WAYPOINT, 300.0, 30.0),
                (MavCmd.NAV_LOITER_UNLIM, 300.0, 30.0), (MavCmd.DO_LAND_START, 0.0, 0.0),
                (MavCmd.NAV_WAYPOINT, 430.0, 30.0), (MavCmd.NAV_LAND, 0.0, 0.0)])
    assert command(d, MavCmd.MISSION_START).result == MavResult.ACCEPTED


VTOL = {"airframe": Airframe.VTOL, "cruise_speed_m_s": 25.0, "turn_radius_m": 46.0,
        "loiter_radius_m": 70.0, "climb_rate_m_s": 2.5, "descent_rate_m_s": 1.4,
        "vtol_speed_m_s": 4.0, "transition_s": 7.5}
TRANSITION = MavCmd.DO_VTOL_TRANSITION


def _quadplane_flight(d: CoreDriver, items: list[Any]) -> np.ndarray:
    upload(d, items)
    assert command(d, MavCmd.DO_SET_MODE, 1, PlaneMode.GUIDED).result == MavResult.ACCEPTED
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1).result == MavResult.ACCEPTED
    assert command(d, MavCmd.MISSION_START).result == MavResult.ACCEPTED
    return fly(d, 200.0)


def test_a_quadplane_says_fixed_wing_and_its_q_enable_says_vtol() -> None:
    d = vehicle(**VTOL)
    d.run_until(1.5)
    assert d.of_type("HEARTBEAT")[-1].type == mavlink2.MAV_TYPE_FIXED_WING  # as ArduPlane SITL
    out = d.send(mavlink2.MAVLink_param_request_read_message(3, 1, b"Q_ENABLE", -1))
    [value] = [m for m in out if m.get_type() == "PARAM_VALUE"]
    assert value.param_id == "Q_ENABLE" and value.param_value == 1.0
    plane = vehicle(**PLANE)
    out = plane.send(mavlink2.MAVLink_param_request_read_message(3, 1, b"Q_ENABLE", -1))
    assert [m.param_value for m in out if m.get_type() == "PARAM_VALUE"] == [0.0]
    assert command(d, MavCmd.DO_SET_MODE, 1, PlaneMode.QLAND).result == MavResult.ACCEPTED
    assert command(plane, MavCmd.DO_SET_MODE, 1, PlaneMode.QLAND).result == MavResult.DENIED


def test_a_quadplane_climbs_straight_up_flies_as_a_plane_hovers_at_its_task_and_lands_there() -> None:
    d = vehicle(**VTOL)
    track = _quadplane_flight(d, [
        (MavCmd.NAV_VTOL_TAKEOFF, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 50.0),
        (MavCmd.NAV_WAYPOINT, (0.0, 2.0, 0.0, 0.0), 0.0, -350.0, 50.0),
        (TRANSITION, (3.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0),
        (MavCmd.NAV_LOITER_TIME, (60.0, 0.0, 0.0, 0.0), 0.0, -350.0, 50.0),
        (MavCmd.NAV_VTOL_LAND, (0.0, 0.0, 0.0, 0.0), 0.0, -350.0, 0.0)])
    climb = track[track[:, 2] < 49.0]
    climb = climb[: np.argmax(climb[:, 2])]
    assert np.all(np.hypot(climb[:, 0], climb[:, 1]) < 1e-6)  # straight up, on the spot
    up_s = np.argmax(track[:, 2] >= 49.9) * 0.1
    assert up_s == pytest.approx(50.0 / 2.5, abs=0.5)
    speed = np.hypot(track[:, 3], track[:, 4])
    assert speed.max() == pytest.approx(25.0, abs=0.01)  # forward flight at cruise
    ramp = speed[round(up_s / 0.1) + 5]
    assert 5.0 < ramp < 25.0  # the transition: it speeds up, it does not jump
    # ArduPlane says the transition after the waypoint was reached (seq 3), never the waypoint
    reached = [m.seq for m in d.of_type("MISSION_ITEM_REACHED")]
    assert reached == [1, 3, 4], reached
    # the hold: it brakes on its course past the task, comes back and hovers on it (no
    # circle); the 60 s count from its start, as ArduPlane's do (SITL: back within 10 m 34 s
    # into its 60 s), then straight down there
    t_reached = {m.seq: t for t, m in d.sent if m.get_type() == "MISSION_ITEM_REACHED"}
    assert t_reached[4] - t_reached[3] == pytest.approx(60.0, abs=0.2)
    task = np.hypot(track[:, 0], track[:, 1] + 350.0)
    t = np.arange(len(track)) * 0.1
    hold = (t > t_reached[3] - d.sent[0][0]) & (t < t_reached[4] - d.sent[0][0])
    assert 90.0 < task[hold].max() < 160.0  # the overshoot (SITL: 127 m)
    back = hold & (t > t[hold][np.argmax(task[hold])])
    hovering = back & (task < 0.01)
    assert 15.0 < hovering.sum() * 0.1 < 50.0  # (SITL: ~20 s of its 60)
    assert np.all(speed[hovering][1:] < 1e-6)
    truth = d.core.truth()
    assert truth.landed and not truth.armed and math.hypot(truth.enu_m[0], truth.enu_m[1] + 350.0) < 1.0
    # the last 6 m at Q_LAND_SPEED (0.5 m/s): 12 s
    final = track[(track[:, 2] < 6.0) & (track[:, 2] > 0.0) & (track[:, 5] < 0)]
    assert np.allclose(final[:, 5], -0.5) and len(final) * 0.1 == pytest.approx(12.0, abs=0.3)


def test_a_quadplane_in_forward_flight_circles_its_loiter_and_qland_brakes_then_lands() -> None:
    d = vehicle(**VTOL)
    track = _quadplane_flight(d, [
        (MavCmd.NAV_VTOL_TAKEOFF, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 50.0),
        (MavCmd.NAV_WAYPOINT, (0.0, 2.0, 0.0, 0.0), 0.0, -350.0, 50.0),
        (MavCmd.NAV_LOITER_UNLIM, (0.0, 0.0, 0.0, 0.0), 0.0, -350.0, 50.0)])
    last = track[-300:]
    r = np.hypot(last[:, 0], last[:, 1] + 350.0)
    assert np.all(np.abs(r - 70.0) < 7.0), (r.min(), r.max())  # WP_LOITER_RAD, as a plane
    here, vel = d.core.truth().enu_m, d.core.truth().vel_enu_m_s
    assert command(d, MavCmd.DO_SET_MODE, 1, PlaneMode.QLAND).result == MavResult.ACCEPTED
    fly(d, 70.0)
    truth = d.core.truth()
    assert truth.landed and not truth.armed
    # it brakes on its course first (SITL: QLAND at 25.6 m/s, landed 84 m on), then goes down
    run = np.array(truth.enu_m[:2]) - np.array(here[:2])
    ahead = float(run @ np.array(vel[:2])) / math.hypot(*vel[:2])
    assert 70.0 < ahead < 95.0 and math.hypot(*run) == pytest.approx(ahead, rel=0.05)
