"""The mock's flavours do what the firmware does (each case names the firmware source it follows)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import DEFAULT_HOME, VehicleConfig, VehicleCore, parse_scenario
from sitl_mock.config import BootProfile
from sitl_mock.constants import Flavour, FlightMode
from sitl_mock.mavlink_vocab import CopterMode, MavCmd, MavMissionResult, MavResult
from sitl_mock.testing import CoreDriver

NAN = math.nan


def vehicle(flavour: Flavour, boot: BootProfile | None = None, **kw: Any) -> CoreDriver:
    kw.setdefault("boot_time_s", 0.0)
    cfg = VehicleConfig(system_id=1, flavour=flavour, boot=boot, **kw)
    return CoreDriver(VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(1)))


def command(d: CoreDriver, cmd: int, *params: float) -> tuple[int, list[str]]:
    p = list(params) + [0.0] * (7 - len(params))
    out = d.send(mavlink2.MAVLink_command_long_message(1, 1, cmd, 0, *p))
    (ack,) = [m for m in out if m.get_type() == "COMMAND_ACK"]
    return ack.result, [m.text for m in out if m.get_type() == "STATUSTEXT"]


def upload(d: CoreDriver, items: list[tuple[int, int, float, float, float, float, float]]) -> int:
    """(frame, command, p1..p4, z) at home's lat/lon + i*1e-4; returns the MISSION_ACK type."""
    d.send(mavlink2.MAVLink_mission_count_message(1, 1, len(items), 0))
    lat, lon = round(DEFAULT_HOME.lat_deg * 1e7), round(DEFAULT_HOME.lon_deg * 1e7)
    for seq, (frame, cmd, p1, p2, p3, p4, z) in enumerate(items):
        out = d.send(mavlink2.MAVLink_mission_item_int_message(
            1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, lat + 1000 * seq, lon, z, 0))
        acks = [m for m in out if m.get_type() == "MISSION_ACK"]
        if acks:
            return int(acks[0].type)
    raise AssertionError("no MISSION_ACK")


def download(d: CoreDriver) -> list[Any]:
    (cnt,) = [m for m in d.send(mavlink2.MAVLink_mission_request_list_message(1, 1, 0))
              if m.get_type() == "MISSION_COUNT"]
    items = []
    for seq in range(cnt.count):
        out = d.send(mavlink2.MAVLink_mission_request_int_message(1, 1, seq, 0))
        items += [m for m in out if m.get_type() == "MISSION_ITEM_INT"]
    return items


PLANNER_ARDUPILOT = [  # what gcs_alloc's planner sends an ArduPilot vehicle (HOLD, then LAND/RTL)
    (5, 16, 0, 0, 0, 0, 488.0),
    (6, 22, 0, 0, 0, NAN, 10.0),
    (6, 16, 2.7, 2.0, 0.0, NAN, 12.345),
    (6, 17, 0, 0, 0, NAN, 12.345),
    (6, 21, 0, 0, 0, NAN, 0.0),
    (2, 20, 0, 0, 0, 0, 0.0),
]


def test_ardupilot_reads_back_what_ap_mission_stores():
    # AP_Mission::mavlink_int_to_mission_cmd + mission_cmd_to_mavlink_int (Copter build).
    d = vehicle(Flavour.ARDUPILOT)
    assert upload(d, PLANNER_ARDUPILOT) == MavMissionResult.ACCEPTED
    got = [(m.frame, m.command, m.param1, m.param2, m.param3, m.param4, round(m.z, 4), m.current)
           for m in download(d)[1:]]
    assert got == [
        (3, 22, 0.0, 0.0, 0.0, 0.0, 10.0, 0),      # takeoff: NaN yaw reads 0
        (3, 16, 2.0, 0.0, 0.0, 0.0, 12.34, 0),     # waypoint: whole seconds, param2..4 lost, cm
        (3, 17, 0.0, 0.0, 0.0, 0.0, 12.34, 0),     # loiter unlim: |param3| radius only
        (3, 21, 0.0, 0.0, 0.0, 1.0, 0.0, 0),       # land: param4 reads +1
        (0, 20, 0.0, 0.0, 0.0, 0.0, 0.0, 0),       # RTL: no location, frame 0
    ]


@pytest.mark.parametrize("item, result", [
    ((6, 16, 0, NAN, 0, 0, 10.0), MavMissionResult.INVALID_PARAM2),
    ((6, 19, 5, 0, 0, NAN, 10.0), MavMissionResult.INVALID_PARAM4),
    ((6, 16, -1, 0, 0, 0, 10.0), MavMissionResult.INVALID_PARAM1),
    ((6, 16, 0, 0, 0, 0, NAN), MavMissionResult.INVALID_PARAM7),
])
def test_ardupilot_refuses_nan_where_sanity_check_params_does(item, result):
    d = vehicle(Flavour.ARDUPILOT)
    assert upload(d, [PLANNER_ARDUPILOT[0], item]) == result


def test_ardupilot_home_item_is_zero_until_home_is_set():
    boot = BootProfile(mission_storage_s=0, imu_ok_s=0, gps_fix_s=0, position_s=0, home_s=5,
                       prearm_ok_s=6)
    d = vehicle(Flavour.ARDUPILOT, boot)
    upload(d, PLANNER_ARDUPILOT[:3])
    home = download(d)[0]
    assert (home.frame, home.x, home.y, home.z) == (0, 0, 0, 0.0)
    d.advance(5.0)
    home = download(d)[0]
    assert (home.frame, home.x) == (0, round(DEFAULT_HOME.lat_deg * 1e7))
    assert home.z == pytest.approx(DEFAULT_HOME.alt_msl_m, abs=0.01)


def test_ardupilot_arming_refusals_and_the_working_start():
    d = vehicle(Flavour.ARDUPILOT, BootProfile.firmware_like(Flavour.ARDUPILOT))
    d.advance(2.0)
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    result, texts = command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    assert result == MavResult.FAILED
    assert "Arm: EKF attitude is bad" in texts and "Arm: AHRS: waiting for home" in texts
    d.send(mavlink2.MAVLink_request_data_stream_message(1, 1, 2, 1, 1))  # SYS_STATUS
    d.advance(1.5)
    assert not d.of_type("SYS_STATUS")[-1].onboard_control_sensors_health & 0x10000000
    # The end of init reads the mode switch: the GUIDED set while booting is undone.
    assert d.core.truth().mode is FlightMode.STABILIZE
    d.run_until(d.core.boot.prearm_ok_s + 1.5)
    assert d.of_type("SYS_STATUS")[-1].onboard_control_sensors_health & 0x10000000  # STABILIZE
    # The bit is for the mode it is in: in GUIDED not before the EKF uses GPS, and no arming
    # either (transcript ardupilot-start: healthy in STABILIZE at 24 s, in GUIDED at 42 s).
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    d.advance(1.5)
    assert not d.of_type("SYS_STATUS")[-1].onboard_control_sensors_health & 0x10000000
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1) == (
        MavResult.FAILED, ["Arm: Need Position Estimate"])
    d.run_until(d.core.boot.ekf_gps_s + 1.5)
    assert d.of_type("SYS_STATUS")[-1].onboard_control_sensors_health & 0x10000000  # GUIDED
    assert upload(d, PLANNER_ARDUPILOT[:4]) == 0
    # MISSION_START disarmed: to AUTO, accepted; then it cannot arm.
    assert command(d, MavCmd.MISSION_START)[0] == MavResult.ACCEPTED
    assert d.core.truth().mode is FlightMode.AUTO and not d.core.truth().armed
    result, texts = command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    assert (result, texts) == (MavResult.FAILED, ["Arm: Auto mode not armable"])
    assert command(d, MavCmd.MISSION_START, 1)[0] == MavResult.DENIED
    # GUIDED -> arm -> MISSION_START flies.
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    assert command(d, MavCmd.COMPONENT_ARM_DISARM, 1) == (0, ["Arming motors"])
    assert command(d, MavCmd.MISSION_START)[0] == MavResult.ACCEPTED
    d.advance(30.0)
    assert [m.seq for m in d.of_type("MISSION_ITEM_REACHED")][:2] == [1, 2]


def test_ardupilot_mission_start_armed_on_the_ground_needs_a_takeoff_first():
    d = vehicle(Flavour.ARDUPILOT)
    upload(d, [PLANNER_ARDUPILOT[0], PLANNER_ARDUPILOT[2]])
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    result, texts = command(d, MavCmd.MISSION_START)
    assert result == MavResult.FAILED and "Auto: Missing Takeoff Cmd" in texts


def test_disarms_on_the_ground_after_the_disarm_delay():
    d = vehicle(Flavour.ARDUPILOT)
    command(d, MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    d.advance(9.0)
    assert d.core.truth().armed
    d.advance(2.0)
    assert not d.core.truth().armed
    assert "Disarming motors" in [m.text for m in d.of_type("STATUSTEXT")]


@pytest.mark.parametrize("flavour, msg_id, result", [
    (Flavour.ARDUPILOT, 63, MavResult.DENIED),
    (Flavour.ARDUPILOT, 331, MavResult.DENIED),
    (Flavour.PX4, 63, MavResult.FAILED),  # MavlinkReceiver::set_message_interval
    (Flavour.PX4, 0, MavResult.FAILED),
])
def test_set_message_interval_refusals(flavour, msg_id, result):
    d = vehicle(flavour)
    got, texts = command(d, MavCmd.SET_MESSAGE_INTERVAL, msg_id, 200_000)
    assert got == result
    if flavour is Flavour.ARDUPILOT:
        assert texts == [f"No ap_message for mavlink id ({msg_id})"]


def test_px4_mission_start_arms_and_refuses_without_a_mission():
    d = vehicle(Flavour.PX4, BootProfile(mission_check_s=0.2))
    result, texts = command(d, MavCmd.MISSION_START)
    assert result == MavResult.DENIED
    assert texts == ["Mission start denied! No valid mission"]
    assert upload(d, [(6, 22, 0, 0, 0, NAN, 5.0), (6, 16, 0, 0, 0, NAN, 5.0)]) == 0
    # Right after the upload PX4 has not checked the mission yet (transcript px4-start).
    assert command(d, MavCmd.MISSION_START)[0] == MavResult.DENIED
    d.advance(0.5)
    result, texts = command(d, MavCmd.MISSION_START)
    assert result == MavResult.ACCEPTED and "Armed by mission start" in texts
    t = d.core.truth()
    assert t.armed and t.mode is FlightMode.AUTO


def test_px4_refuses_to_arm_before_ready_with_temporarily_rejected():
    d = vehicle(Flavour.PX4, BootProfile.firmware_like(Flavour.PX4))
    result, texts = command(d, MavCmd.COMPONENT_ARM_DISARM, 1)
    assert result == MavResult.TEMPORARILY_REJECTED
    assert texts and texts[0].startswith("Arming denied")


def test_boot_position_telemetry_per_flavour():
    ap = vehicle(Flavour.ARDUPILOT, BootProfile.firmware_like(Flavour.ARDUPILOT))
    ap.send(mavlink2.MAVLink_request_data_stream_message(1, 1, 0, 1, 1))
    ap.advance(5.0)
    gpi, gps = ap.of_type("GLOBAL_POSITION_INT")[-1], ap.of_type("GPS_RAW_INT")[-1]
    assert (gpi.lat, gpi.lon) == (0, 0) and gps.fix_type < 3
    ap.run_until(ap.core.boot.position_s + 1.5)
    assert ap.of_type("GLOBAL_POSITION_INT")[-1].lat != 0
    px4 = vehicle(Flavour.PX4, BootProfile.firmware_like(Flavour.PX4))
    px4.advance(10.0)
    # (the short default boot has a position from the start, as the mock always had)
    assert not px4.of_type("GLOBAL_POSITION_INT") and px4.of_type("ODOMETRY")
    px4.run_until(px4.core.boot.position_s + 1.0)
    assert px4.of_type("GLOBAL_POSITION_INT")


def test_px4_odometry_covariance_is_diagonal_with_nan_elsewhere():
    d = vehicle(Flavour.PX4)
    d.advance(1.0)
    cov = d.of_type("ODOMETRY")[-1].pose_covariance
    diag = {0, 6, 11, 15, 18, 20}  # upper-triangle indices of the diagonal
    assert all(not math.isnan(cov[i]) for i in diag)
    assert all(math.isnan(cov[i]) for i in range(21) if i not in diag)


def test_px4_switches_request_kind_when_the_gcs_acks_unsupported():
    d = vehicle(Flavour.PX4)
    d.send(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0))
    out = d.send(mavlink2.MAVLink_mission_ack_message(1, 1, MavMissionResult.UNSUPPORTED, 0))
    assert [(m.get_type(), m.seq) for m in out] == [("MISSION_REQUEST_INT", 0)]


def test_px4_requests_in_float_mode_until_the_gcs_uses_int():
    d = vehicle(Flavour.PX4)
    out = d.send(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0))
    assert [m.get_type() for m in out] == ["MISSION_REQUEST"]
    out = d.send(mavlink2.MAVLink_mission_item_int_message(
        1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 473977420, 85455940, 10.0, 0))
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_INT"]


def test_boot_preset_from_a_scenario():
    cfg = parse_scenario({"defaults": {"flavour": "ardupilot", "boot": "firmware"},
                          "vehicles": [{"system_id": 1}, {"system_id": 2, "boot": "short"},
                                       {"system_id": 3, "boot": {"prearm_ok_s": 4.0}}]})
    assert cfg.vehicles[0].boot_profile == BootProfile.firmware_like(Flavour.ARDUPILOT)
    assert cfg.vehicles[1].boot is None
    assert cfg.vehicles[2].boot_profile.prearm_ok_s == 4.0
