"""One mock vehicle on a manual clock: telemetry, honest noise, requests, commands, flight."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import DEFAULT_HOME, LocalFrame, VehicleConfig, VehicleCore, VehicleFaults
from sitl_mock.constants import Flavour, FlightMode, Px4AutoSubMode, Px4MainMode, px4_custom_mode
from sitl_mock.mavlink_vocab import (
    CopterMode,
    MavCmd,
    MavMissionResult,
    MavResult,
    MissionState,
    MsgId,
)
from sitl_mock.testing import CoreDriver

FRAME = LocalFrame(DEFAULT_HOME)


def vehicle(flavour: Flavour = Flavour.PX4, seed: int = 1, speedup: float = 1.0,
            **kw: Any) -> CoreDriver:
    kw.setdefault("boot_time_s", 0.0)
    cfg = VehicleConfig(system_id=3, flavour=flavour, **kw)
    return CoreDriver(VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(seed),
                                  speedup=speedup))


def command(d: CoreDriver, cmd: int, *params: float) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    out = d.send(mavlink2.MAVLink_command_long_message(3, 1, cmd, 0, *p))
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == cmd
    return acks[0]


def enu_of(msg: Any) -> np.ndarray:
    """ENU (m) of a GLOBAL_POSITION_INT."""
    return np.array(FRAME.to_enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))


# ----------------------------------------------------------------------------- telemetry

def test_px4_streams_heartbeat_1hz_and_position_5hz_from_the_start():
    d = vehicle(Flavour.PX4)
    d.run_until(10.0)
    hb = d.of_type("HEARTBEAT")
    assert 10 <= len(hb) <= 11
    assert (hb[0].type, hb[0].autopilot) == (2, 12)  # QUADROTOR, PX4
    assert 50 <= len(d.of_type("GLOBAL_POSITION_INT")) <= 51
    for kind in ("GPS_RAW_INT", "SYS_STATUS", "ODOMETRY", "ESTIMATOR_STATUS", "MISSION_CURRENT"):
        assert d.of_type(kind), kind
    assert not d.of_type("EKF_STATUS_REPORT")
    assert {m.get_srcSystem() for _, m in d.sent} == {3}
    assert {m.get_srcComponent() for _, m in d.sent} == {1}


def test_ardupilot_sends_only_heartbeat_until_asked_then_the_requested_streams():
    d = vehicle(Flavour.ARDUPILOT)
    d.run_until(5.0)
    assert {m.get_type() for _, m in d.sent} == {"HEARTBEAT"}
    assert d.of_type("HEARTBEAT")[0].autopilot == 3  # ARDUPILOTMEGA
    d.send(mavlink2.MAVLink_request_data_stream_message(3, 1, 6, 4, 1))  # POSITION at 4 Hz
    d.send(mavlink2.MAVLink_request_data_stream_message(3, 1, 2, 1, 1))  # EXTENDED_STATUS 1 Hz
    d.send(mavlink2.MAVLink_request_data_stream_message(3, 1, 12, 1, 1))  # EXTRA3 1 Hz
    d.run_until(15.0)
    assert 39 <= len(d.of_type("GLOBAL_POSITION_INT", since_s=5.0)) <= 41
    for kind in ("GPS_RAW_INT", "SYS_STATUS", "EKF_STATUS_REPORT", "MISSION_CURRENT"):
        assert len(d.of_type(kind, since_s=5.0)) >= 9, kind
    assert not d.of_type("ODOMETRY") and not d.of_type("ESTIMATOR_STATUS")
    d.send(mavlink2.MAVLink_request_data_stream_message(3, 1, 6, 0, 0))  # stop POSITION
    d.run_until(20.0)
    assert not d.of_type("GLOBAL_POSITION_INT", since_s=15.5)


def test_set_message_interval_changes_rates_and_disables():
    d = vehicle(Flavour.ARDUPILOT)
    ack = command(d, MavCmd.SET_MESSAGE_INTERVAL, MsgId.GLOBAL_POSITION_INT, 100_000)
    assert ack.result == MavResult.ACCEPTED
    d.run_until(2.0)
    assert 19 <= len(d.of_type("GLOBAL_POSITION_INT")) <= 21
    command(d, MavCmd.SET_MESSAGE_INTERVAL, MsgId.GLOBAL_POSITION_INT, -1)
    d.run_until(4.0)
    assert not d.of_type("GLOBAL_POSITION_INT", since_s=2.01)


@pytest.mark.parametrize("msg_id", [MsgId.ODOMETRY, MsgId.ESTIMATOR_STATUS,
                                    MsgId.GLOBAL_POSITION_INT_COV])
def test_ardupilot_denies_messages_it_does_not_send(msg_id):
    d = vehicle(Flavour.ARDUPILOT)
    assert command(d, MavCmd.SET_MESSAGE_INTERVAL, msg_id, 200_000).result == \
        MavResult.DENIED
    assert command(d, MavCmd.REQUEST_MESSAGE, msg_id).result == MavResult.DENIED


@pytest.mark.parametrize("flavour", list(Flavour))
def test_request_message_answers_autopilot_version_and_home_position(flavour):
    d = vehicle(flavour)
    assert command(d, MavCmd.REQUEST_MESSAGE, MsgId.AUTOPILOT_VERSION).result == 0
    (av,) = d.of_type("AUTOPILOT_VERSION")
    assert av.capabilities & 4 and av.capabilities & 8192  # MISSION_INT, MAVLINK2
    command(d, MavCmd.REQUEST_MESSAGE, MsgId.HOME_POSITION)
    (home,) = d.of_type("HOME_POSITION")
    assert home.latitude == round(DEFAULT_HOME.lat_deg * 1e7)
    assert home.altitude == round(DEFAULT_HOME.alt_msl_m * 1000)


def test_gps_raw_int_and_estimator_report_the_configured_accuracy_in_their_units():
    cov = ((2.25, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, 0.0, 9.0))  # sigmas 1.5, 0.5, 3 m
    d = vehicle(Flavour.PX4, cov_enu_m2=cov)
    d.run_until(1.5)
    gps = d.of_type("GPS_RAW_INT")[0]
    assert gps.h_acc == round(math.sqrt((2.25 + 0.25) / 2) * 1000)  # mm, RMS of E/N sigma
    assert gps.v_acc == 3000
    # HDOP x 100, not metres: HDOP·UERE = sqrt(var_E + var_N), with the mock's UERE of 1.5 m.
    assert gps.eph == round(math.sqrt(2.5) / 1.5 * 100)
    est = d.of_type("ESTIMATOR_STATUS")[0]
    assert est.pos_horiz_accuracy == pytest.approx(math.sqrt(2.5), rel=1e-6)  # PX4 eph: DRMS
    assert est.pos_vert_accuracy == pytest.approx(3.0)
    odo = d.of_type("ODOMETRY")[0]
    iu = np.triu_indices(6)
    pose = np.zeros((6, 6))
    pose[iu] = odo.pose_covariance
    assert (odo.frame_id, odo.child_frame_id) == (1, 12)  # LOCAL_NED, BODY_FRD
    assert pose[0, 0] == pytest.approx(0.25) and pose[1, 1] == pytest.approx(2.25)  # N, E
    assert pose[2, 2] == pytest.approx(9.0)


def _empirical_cov(samples: np.ndarray) -> np.ndarray:
    return np.cov(samples.T)


@pytest.mark.parametrize("flavour", list(Flavour))
def test_reported_position_noise_has_the_reported_covariance(flavour):
    cov = np.array([[2.0, 0.6, 0.0], [0.6, 1.0, 0.0], [0.0, 0.0, 4.0]])
    d = vehicle(flavour, cov_enu_m2=tuple(map(tuple, cov)), send_global_position_int_cov=True,
                rates_hz={"GLOBAL_POSITION_INT": 50.0, "GLOBAL_POSITION_INT_COV": 0.1})
    d.run_until(80.0)
    pos = np.array([enu_of(m) for m in d.of_type("GLOBAL_POSITION_INT")])
    assert len(pos) >= 4000
    truth = np.array(d.core.truth().enu_m)
    assert np.allclose(pos.mean(axis=0), truth, atol=0.1)
    n = len(pos)
    emp = _empirical_cov(pos)
    # Each sample-covariance entry has std sqrt((S_ii S_jj + S_ij^2) / n): allow 4 of them.
    tol = 4 * np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov ** 2) / n)
    assert np.all(np.abs(emp - cov) < tol), (emp, tol)
    # Normalised estimation error squared: mean 3 (3 dof), std sqrt(6 / n) of the mean.
    err = pos - truth
    nees = np.einsum("ij,jk,ik->i", err, np.linalg.inv(cov), err)
    assert abs(nees.mean() - 3.0) < 4 * math.sqrt(6 / n)
    # The covariance it reports in GLOBAL_POSITION_INT_COV (north, east, up order) is that one.
    rep = np.array(d.of_type("GLOBAL_POSITION_INT_COV")[0].covariance).reshape(6, 6)[:3, :3]
    perm = [1, 0, 2]
    assert np.allclose(rep, cov[np.ix_(perm, perm)], atol=1e-6)


def test_error_scale_makes_a_vehicle_overconfident():
    d = vehicle(Flavour.PX4, cov_enu_m2=((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)), error_scale=2.0,
                rates_hz={"GLOBAL_POSITION_INT": 50.0})
    d.run_until(40.0)
    pos = np.array([enu_of(m) for m in d.of_type("GLOBAL_POSITION_INT")])
    var = pos.var(axis=0)
    assert np.allclose(var, 4.0, rtol=0.15), var
    assert d.of_type("GPS_RAW_INT")[0].h_acc == 1000  # still reports 1 m


def test_correlated_noise_keeps_its_variance_but_is_correlated_in_time():
    d = vehicle(Flavour.PX4, noise_correlation_time_s=2.0, rates_hz={"GLOBAL_POSITION_INT": 10.0})
    d.run_until(400.0)
    e = np.array([enu_of(m)[0] for m in d.of_type("GLOBAL_POSITION_INT")])
    assert e.var() == pytest.approx(1.0, rel=0.25)
    lag1 = np.corrcoef(e[:-1], e[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-0.1 / 2.0), abs=0.05)


def test_same_seed_replays_identically_and_another_seed_differs():
    def run(seed: int) -> list[bytes]:
        d = vehicle(Flavour.PX4, seed=seed)
        d.run_until(3.0)
        return [m.get_msgbuf() for _, m in d.sent]

    assert run(5) == run(5)
    assert run(5) != run(6)


# ----------------------------------------------------------------------------- commands

def test_unknown_command_is_unsupported():
    d = vehicle()
    assert command(d, 31010).result == MavResult.UNSUPPORTED  # MAV_CMD_USER_1


def test_ardupilot_set_mode_uses_copter_mode_numbers():
    d = vehicle(Flavour.ARDUPILOT)
    for mode in (CopterMode.GUIDED, CopterMode.AUTO, CopterMode.LOITER, CopterMode.RTL):
        assert command(d, MavCmd.DO_SET_MODE, 1, mode).result == 0
        d.advance(1.0)
        assert d.of_type("HEARTBEAT")[-1].custom_mode == mode
    assert command(d, MavCmd.DO_SET_MODE, 1, 99).result == MavResult.DENIED


def test_px4_set_mode_uses_main_and_sub_mode():
    d = vehicle(Flavour.PX4)
    cases = [(Px4MainMode.AUTO, Px4AutoSubMode.MISSION, FlightMode.AUTO),
             (Px4MainMode.AUTO, Px4AutoSubMode.LOITER, FlightMode.LOITER),
             (Px4MainMode.AUTO, Px4AutoSubMode.RTL, FlightMode.RTL),
             (Px4MainMode.OFFBOARD, 0, FlightMode.GUIDED)]
    for main, sub, mode in cases:
        assert command(d, MavCmd.DO_SET_MODE, 1, main, sub).result == 0
        assert d.core.truth().mode is mode
        d.advance(1.0)
        assert d.of_type("HEARTBEAT")[-1].custom_mode == px4_custom_mode(main, sub)


def test_arm_takeoff_and_land_in_guided():
    d = vehicle(Flavour.ARDUPILOT)
    assert command(d, MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == \
        MavResult.FAILED  # not armed
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1).result == 0
    d.advance(1.0)
    assert d.of_type("HEARTBEAT")[-1].base_mode & 128  # SAFETY_ARMED
    assert command(d, MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == 0
    d.advance(6.0)  # 10 m at 2.5 m/s
    assert d.core.truth().alt_rel_m == pytest.approx(10.0, abs=0.2)
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 0).result == \
        MavResult.FAILED  # flying
    assert command(d, MavCmd.NAV_LAND).result == 0
    d.advance(8.0)  # 10 m at 1.5 m/s
    t = d.core.truth()
    assert t.landed and not t.armed


def test_ardupilot_refuses_to_arm_in_auto_and_while_booting():
    d = vehicle(Flavour.ARDUPILOT)
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.AUTO)
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1).result == MavResult.FAILED
    b = vehicle(Flavour.PX4, boot_time_s=3.0)
    assert command(b, MavCmd.COMPONENT_ARM_DISARM, 1).result == \
        MavResult.TEMPORARILY_REJECTED
    b.advance(3.0)
    assert command(b, MavCmd.COMPONENT_ARM_DISARM, 1).result == 0


def test_global_position_int_units():
    d = vehicle(Flavour.PX4, cov_enu_m2=((1e-6, 0, 0), (0, 1e-6, 0), (0, 0, 1e-6)),
                vel_sigma_m_s=1e-6)
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    command(d, MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, DEFAULT_HOME.alt_msl_m + 20)
    d.advance(2.0)
    assert d.of_type("GLOBAL_POSITION_INT")[-1].vz == -250  # climbing at 2.5 m/s: NED, cm/s
    d.advance(8.0)  # 20 m reached after 8 s: holding
    m = d.of_type("GLOBAL_POSITION_INT")[-1]
    t = d.core.truth()
    assert t.alt_rel_m == pytest.approx(20.0)
    # Noise is 1 mm (1-sigma) here.
    assert m.lat == pytest.approx(t.position.lat_deg * 1e7, abs=1.5)  # degE7
    assert m.relative_alt == pytest.approx(20000, abs=5)  # mm above home
    assert m.alt == pytest.approx((DEFAULT_HOME.alt_msl_m + 20.0) * 1000, abs=5)  # mm MSL
    assert m.vz == 0


def test_command_int_and_set_current_are_answered():
    d = vehicle(Flavour.PX4)
    out = d.send(mavlink2.MAVLink_command_int_message(
        3, 1, 0, MavCmd.DO_SET_MODE, 0, 0, 1, Px4MainMode.AUTO, Px4AutoSubMode.LOITER,
        0, 0, 0, 0.0))
    assert [(m.get_type(), m.result) for m in out] == [("COMMAND_ACK", 0)]
    _upload(d, [(16, 3, 0, 0, 0, 5.0)] * 3)
    out = d.send(mavlink2.MAVLink_mission_set_current_message(3, 1, 2))
    assert [(m.get_type(), m.seq, m.total) for m in out] == [("MISSION_CURRENT", 2, 3)]
    assert command(d, MavCmd.DO_SET_MISSION_CURRENT, 1).result == 0
    assert d.of_type("MISSION_CURRENT")[-1].seq == 1
    assert command(d, MavCmd.DO_SET_MISSION_CURRENT, 7).result == MavResult.DENIED


def test_messages_for_another_system_are_ignored():
    d = vehicle(Flavour.PX4)
    out = d.send(mavlink2.MAVLink_command_long_message(4, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert out == [] and not d.core.truth().armed


def test_timesync_is_answered():
    d = vehicle()
    out = d.send(mavlink2.MAVLink_timesync_message(0, 123456))
    (ts,) = [m for m in out if m.get_type() == "TIMESYNC"]
    assert ts.ts1 == 123456  # echoed, so the GCS can match it to its request


# ----------------------------------------------------------------------------- flight

def _upload(d: CoreDriver, items: list[tuple[int, int, float, float, float, float]]) -> None:
    """items: (command, frame, p1, east_m, north_m, z)."""
    out = d.send(mavlink2.MAVLink_mission_count_message(3, 1, len(items), 0))
    for seq, (cmd, frame, p1, east, north, z) in enumerate(items):
        geo = FRAME.to_geo(east, north, 0.0)
        out = d.send(mavlink2.MAVLink_mission_item_int_message(
            3, 1, seq, frame, cmd, int(seq == 0), 1, p1, 0.0, 0.0, 0.0,
            round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), z, 0))
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert acks and acks[-1].type == MavMissionResult.ACCEPTED


@pytest.mark.parametrize("flavour", list(Flavour))
def test_auto_flies_the_items_in_order_and_reports_progress(flavour):
    d = vehicle(flavour, speedup=10.0)
    items = [(16, 0, 0, 0.0, 0.0, 488.0)] if flavour is Flavour.ARDUPILOT else []  # AP: home
    items += [
        (MavCmd.NAV_TAKEOFF, 3, 0, 0.0, 0.0, 10.0),
        (MavCmd.NAV_WAYPOINT, 3, 0, 50.0, 0.0, 10.0),
        (MavCmd.NAV_LOITER_TIME, 3, 5.0, 50.0, 50.0, 20.0),
        (MavCmd.NAV_RETURN_TO_LAUNCH, 2, 0, 0.0, 0.0, 0.0),
    ]
    _upload(d, items)
    first = 1 if flavour is Flavour.ARDUPILOT else 0
    if flavour is Flavour.ARDUPILOT:
        command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1).result == 0
    assert command(d, MavCmd.MISSION_START, 0, 0).result == 0
    seen: list[tuple[float, float, float]] = []
    for _ in range(3000):
        d.advance(0.05)
        seen.append(d.core.truth().enu_m)
        if d.core.truth().landed and not d.core.truth().armed:
            break
    t = d.core.truth()
    assert t.landed and not t.armed
    assert t.mission_state is MissionState.COMPLETE
    reached = [m.seq for m in d.of_type("MISSION_ITEM_REACHED")]
    assert reached == [first, first + 1, first + 2, first + 3]
    currents = [m.seq for m in d.of_type("MISSION_CURRENT")]
    assert currents == sorted(currents) and set(range(first, first + 4)) <= set(currents)
    total = d.of_type("MISSION_CURRENT")[-1].total
    assert total == 4  # MISSION_CURRENT.total excludes home on ardupilot
    # It went through the waypoint (within its acceptance radius) and the loiter point.
    pts = np.array(seen)
    assert np.min(np.linalg.norm(pts - [50, 0, 10], axis=1)) < 3.0
    assert np.min(np.linalg.norm(pts - [50, 50, 20], axis=1)) < 3.0
    # Speedup: ~50 + 50 + 50*1.41 m at 5 m/s + climbs + 5 s loiter + 20 m descent: ~60 sim-s,
    # i.e. a few wall seconds at 10x.
    assert d.now_s < 15.0


def test_loiter_time_holds_for_its_time():
    d = vehicle(Flavour.PX4)
    _upload(d, [(MavCmd.NAV_TAKEOFF, 3, 0, 0, 0, 5.0),
                (MavCmd.NAV_LOITER_TIME, 3, 10.0, 0, 0, 5.0),
                (MavCmd.NAV_WAYPOINT, 3, 0, 20, 0, 5.0)])
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    command(d, MavCmd.MISSION_START)
    d.advance(2.5)  # climbed 5 m at 2.5 m/s: at the loiter point at t = 2 s
    d.advance(9.0)  # t = 11.5
    assert np.allclose(d.core.truth().enu_m, (0, 0, 5.0), atol=1e-6)  # still loitering
    d.advance(2.0)  # t = 13.5: 1.5 s towards the next waypoint at 5 m/s
    assert d.core.truth().enu_m[0] == pytest.approx(7.5, abs=0.01)
    assert [m.seq for m in d.of_type("MISSION_ITEM_REACHED")][:2] == [0, 1]


def test_px4_goes_to_hold_after_the_last_item():
    d = vehicle(Flavour.PX4)
    _upload(d, [(MavCmd.NAV_TAKEOFF, 3, 0, 0, 0, 5.0)])
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    command(d, MavCmd.MISSION_START)
    d.advance(5.0)
    t = d.core.truth()
    assert t.mode is FlightMode.LOITER and t.mission_state is MissionState.COMPLETE


def test_mission_start_without_a_mission_fails():
    # PX4 Commander (VEHICLE_CMD_MISSION_START): DENIED when the mission is missing.
    d = vehicle(Flavour.PX4)
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    assert command(d, MavCmd.MISSION_START).result == MavResult.DENIED


def test_rtl_command_returns_home_and_lands():
    d = vehicle(Flavour.PX4, start_enu_m=(10.0, 0.0, 0.0))
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    command(d, MavCmd.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, DEFAULT_HOME.alt_msl_m + 5)
    d.advance(3.0)
    d.core.autopilot.pos_enu_m[0] = 60.0  # as if it had flown away
    assert command(d, MavCmd.NAV_RETURN_TO_LAUNCH).result == 0
    d.advance(40.0)
    t = d.core.truth()
    assert t.landed and not t.armed
    assert np.allclose(t.enu_m, (10.0, 0.0, 0.0), atol=0.01)


# ----------------------------------------------------------------------------- vehicle faults

def test_slow_responder_answers_late():
    d = vehicle(Flavour.PX4, faults=VehicleFaults(response_delay_s=0.8))
    out = d.send(mavlink2.MAVLink_mission_count_message(3, 1, 1, 0))
    assert not [m for m in out if m.get_type() == "MISSION_REQUEST"]
    t0 = d.now_s
    d.advance(1.0)
    (req,) = d.of_type("MISSION_REQUEST")  # PX4 starts in float mode
    got_at = next(t for t, m in d.sent if m is req)
    assert got_at == pytest.approx(t0 + 0.8)


def test_mission_reject_fault_on_a_vehicle():
    d = vehicle(Flavour.ARDUPILOT, faults=VehicleFaults(mission_reject=MavMissionResult.ERROR))
    out = d.send(mavlink2.MAVLink_mission_count_message(3, 1, 3, 0))
    assert [(m.get_type(), m.type) for m in out] == [("MISSION_ACK", MavMissionResult.ERROR)]


def test_ardupilot_boot_time_no_space_then_accepts():
    d = vehicle(Flavour.ARDUPILOT, boot_time_s=3.0)
    d.advance(0.5)
    assert d.of_type("HEARTBEAT")[-1].system_status == 1  # MAV_STATE_BOOT
    out = d.send(mavlink2.MAVLink_mission_count_message(3, 1, 2, 0))
    # ArduPilot also says "Only 0 items are supported" in a STATUSTEXT.
    assert [(m.get_type(), m.type) for m in out if m.get_type() != "STATUSTEXT"] == \
        [("MISSION_ACK", MavMissionResult.NO_SPACE)]
    d.advance(3.0)
    assert d.of_type("HEARTBEAT")[-1].system_status == 3  # STANDBY
    out = d.send(mavlink2.MAVLink_mission_count_message(3, 1, 2, 0))
    assert [m.get_type() for m in out] == ["MISSION_REQUEST"]
