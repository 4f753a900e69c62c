"""The mock's parameter protocol and SYS_STATUS bits, as each firmware answers a GCS (manual clock)."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import DEFAULT_HOME, VehicleConfig, VehicleCore
from sitl_mock.config import BootProfile
from sitl_mock.constants import Flavour, FlightMode
from sitl_mock.mavlink_vocab import MavCmd, MavParamType, MavSysStatusSensor, MsgId
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS, decode_value, encode_value
from sitl_mock.sys_status import SensorState, sys_status_bits
from sitl_mock.testing import CoreDriver

S = MavSysStatusSensor
SYSID = 3


def vehicle(flavour: Flavour, **kw: Any) -> CoreDriver:
    kw.setdefault("boot_time_s", 0.0)
    cfg = VehicleConfig(system_id=SYSID, flavour=flavour, **kw)
    return CoreDriver(VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(1)))


def param_values(out: list[Any]) -> list[Any]:
    return [m for m in out if m.get_type() == "PARAM_VALUE"]


def texts(out: list[Any]) -> list[str]:
    return [m.text for m in out if m.get_type() == "STATUSTEXT"]


def as_int32(wire: float) -> int:
    """What a GCS that knows PX4's bytewise encoding reads from ``param_value``."""
    return int(struct.unpack("<i", struct.pack("<f", wire))[0])


def request_list(d: CoreDriver, target: int = SYSID) -> list[Any]:
    return param_values(d.send(mavlink2.MAVLink_param_request_list_message(target, 1)))


def read(d: CoreDriver, name: str = "", index: int = -1) -> list[Any]:
    return param_values(d.send(mavlink2.MAVLink_param_request_read_message(
        SYSID, 1, name.encode(), index)))


def param_set(d: CoreDriver, name: str, wire: float, type_: MavParamType) -> list[Any]:
    return d.send(mavlink2.MAVLink_param_set_message(SYSID, 1, name.encode(), wire, int(type_)))


# --- parameter protocol ------------------------------------------------------------------------

def test_ardupilot_lists_its_parameters_c_cast_with_index_and_count():
    d = vehicle(Flavour.ARDUPILOT)
    got = request_list(d)
    assert [m.param_id for m in got] == [p.name for p in ARDUPILOT_PARAMS]
    assert [m.param_index for m in got] == list(range(len(ARDUPILOT_PARAMS)))
    assert {m.param_count for m in got} == {len(ARDUPILOT_PARAMS)}
    by_name = {m.param_id: m for m in got}
    # Integers are cast to float, with their MAV_PARAM_TYPE: a GCS reads them as numbers.
    assert (by_name["SYSID_THISMAV"].param_value, by_name["SYSID_THISMAV"].param_type) == \
        (SYSID, MavParamType.INT16)
    assert (by_name["RTL_ALT"].param_value, by_name["RTL_ALT"].param_type) == \
        (1500, MavParamType.INT32)
    assert (by_name["FENCE_ENABLE"].param_value, by_name["FENCE_ENABLE"].param_type) == \
        (0, MavParamType.INT8)
    assert (by_name["WPNAV_SPEED"].param_value, by_name["WPNAV_SPEED"].param_type) == \
        (1000.0, MavParamType.REAL32)


def test_px4_lists_a_hash_first_then_its_parameters_bytewise_in_name_order():
    d = vehicle(Flavour.PX4)
    got = request_list(d)
    first, rest = got[0], got[1:]
    assert (first.param_id, first.param_index, first.param_type) == \
        ("_HASH_CHECK", 0xFFFF, MavParamType.UINT32)
    names = [m.param_id for m in rest]
    assert names == sorted(names) == [p.name for p in PX4_PARAMS]
    assert [m.param_index for m in rest] == list(range(len(PX4_PARAMS)))
    assert {m.param_count for m in got} == {len(PX4_PARAMS)}
    by_name = {m.param_id: m for m in rest}
    sysid = by_name["MAV_SYS_ID"]
    # An INT32's bytes, not its value: 3 reads as a denormal float unless decoded bytewise.
    assert sysid.param_type == MavParamType.INT32 and sysid.param_value < 1e-40
    assert as_int32(sysid.param_value) == SYSID
    assert as_int32(by_name["GF_ACTION"].param_value) == 2
    assert by_name["MPC_XY_CRUISE"].param_value == 5.0
    # The hash changes with a value (a GCS reloads instead of using its cache).
    param_set(d, "MPC_XY_CRUISE", 7.5, MavParamType.REAL32)
    assert request_list(d)[0].param_value != first.param_value


@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4])
def test_read_by_name_and_by_index(flavour):
    d = vehicle(flavour)
    name = "RTL_ALT" if flavour is Flavour.ARDUPILOT else "RTL_RETURN_ALT"
    specs = ARDUPILOT_PARAMS if flavour is Flavour.ARDUPILOT else PX4_PARAMS
    index = [p.name for p in specs].index(name)
    (by_name,) = read(d, name)
    (by_index,) = read(d, index=index)
    assert by_name.param_id == by_index.param_id == name
    assert by_index.param_index == index
    # ArduPilot echoes the request's index (-1) for a read by name; PX4 sends the parameter's.
    assert by_name.param_index == (0xFFFF if flavour is Flavour.ARDUPILOT else index)


def test_unknown_parameters_are_not_answered_and_px4_says_so_for_an_index_or_a_set():
    ap, px4 = vehicle(Flavour.ARDUPILOT), vehicle(Flavour.PX4)
    assert read(ap, "NO_SUCH") == [] and read(ap, index=99) == []
    assert param_set(ap, "NO_SUCH", 1.0, MavParamType.REAL32) == []
    assert read(px4, "NO_SUCH") == []
    assert texts(px4.send(mavlink2.MAVLink_param_request_read_message(SYSID, 1, b"", 99))) == \
        ["[pm] unknown param ID: 99"]
    assert texts(param_set(px4, "NO_SUCH", 1.0, MavParamType.REAL32)) == \
        ["[pm] unknown param: NO_SUCH"]
    # PX4's "stop sending the list" is no parameter, and no unknown one either.
    assert param_set(px4, "_HASH_CHECK", 0.0, MavParamType.UINT32) == []
    (hash_value,) = read(px4, "_HASH_CHECK")
    assert hash_value.param_index == 0xFFFF and hash_value.param_type == MavParamType.UINT32


def test_ardupilot_set_rounds_to_the_integer_type_and_echoes_the_value():
    d = vehicle(Flavour.ARDUPILOT)
    out = param_values(param_set(d, "RTL_ALT", 2499.996, MavParamType.REAL32))  # type not checked
    assert [(m.param_id, m.param_value, m.param_index) for m in out] == [("RTL_ALT", 2500, 0xFFFF)]
    param_set(d, "FENCE_ENABLE", 300.0, MavParamType.INT8)  # clamped to the int8 range
    (fence,) = read(d, "FENCE_ENABLE")
    assert fence.param_value == 127
    (speed,) = param_values(param_set(d, "WPNAV_SPEED", 512.25, MavParamType.REAL32))
    assert speed.param_value == 512.25


def test_px4_set_copies_bytes_checks_the_type_and_echoes_with_its_index():
    d = vehicle(Flavour.PX4)
    wire = struct.unpack("<f", struct.pack("<i", 5))[0]
    out = param_set(d, "GF_ACTION", wire, MavParamType.INT32)
    (echo,) = param_values(out)
    assert echo.param_id == "GF_ACTION" and as_int32(echo.param_value) == 5
    assert echo.param_index == [p.name for p in PX4_PARAMS].index("GF_ACTION")
    # A float for an INT32 parameter: refused, said, unchanged.
    out = param_set(d, "GF_ACTION", 3.0, MavParamType.REAL32)
    assert param_values(out) == [] and texts(out) == ["[pm] param types mismatch param: GF_ACTION"]
    (now,) = read(d, "GF_ACTION")
    assert as_int32(now.param_value) == 5


def test_parameter_requests_for_another_system_are_ignored():
    ap, px4 = vehicle(Flavour.ARDUPILOT), vehicle(Flavour.PX4)
    assert request_list(ap, target=SYSID + 1) == [] and request_list(px4, target=SYSID + 1) == []
    # Broadcast: ArduPilot's routing takes it, PX4's parameter manager wants its own id.
    assert len(request_list(ap, target=0)) == len(ARDUPILOT_PARAMS)
    assert request_list(px4, target=0) == []


@pytest.mark.parametrize(("flavour", "type_", "value"), [
    (Flavour.ARDUPILOT, MavParamType.INT32, 1500), (Flavour.ARDUPILOT, MavParamType.INT8, -3),
    (Flavour.PX4, MavParamType.INT32, 7), (Flavour.PX4, MavParamType.INT32, 123456789),
    (Flavour.PX4, MavParamType.REAL32, 2.5), (Flavour.ARDUPILOT, MavParamType.REAL32, 0.1),
])
def test_values_survive_the_encoding_round_trip(flavour, type_, value):
    got = decode_value(flavour, type_, encode_value(flavour, type_, value))
    assert math.isclose(got, value, rel_tol=1e-7)


# --- SYS_STATUS ---------------------------------------------------------------------------------

def sys_status(d: CoreDriver) -> tuple[int, int, int]:
    """(present, enabled, health) of a SYS_STATUS asked for now (MAV_CMD_REQUEST_MESSAGE)."""
    out = d.send(mavlink2.MAVLink_command_long_message(
        SYSID, 1, MavCmd.REQUEST_MESSAGE, 0, MsgId.SYS_STATUS, 0, 0, 0, 0, 0, 0))
    (msg,) = [m for m in out if m.get_type() == "SYS_STATUS"]
    return (msg.onboard_control_sensors_present, msg.onboard_control_sensors_enabled,
            msg.onboard_control_sensors_health)


def test_ardupilot_sys_status_is_the_firmwares_once_booted():
    d = vehicle(Flavour.ARDUPILOT)
    d.advance(1.0)
    # tests/data/transcripts/ardupilot-start at 24 s (STABILIZE, pre-arm checks passed).
    assert sys_status(d) == (0x5371FC2F, 0x52619C2F, 0x57719C2F)
    present, enabled, health = sys_status(d)
    # MAVProxy's fence module: present, not enabled (FENCE_ENABLE 0), healthy -> no "breach".
    assert present & S.GEOFENCE and not enabled & S.GEOFENCE and health & S.GEOFENCE
    d.core.operator_set_mode(FlightMode.GUIDED, d.now_s)
    _, enabled, health = sys_status(d)
    control = S.SENSOR_Z_ALTITUDE_CONTROL | S.SENSOR_XY_POSITION_CONTROL
    assert enabled & control == control and health & control == control


def test_ardupilot_fence_enable_sets_the_geofence_enabled_bit():
    d = vehicle(Flavour.ARDUPILOT)
    param_set(d, "FENCE_ENABLE", 1.0, MavParamType.INT8)
    present, enabled, health = sys_status(d)
    assert present & enabled & health & S.GEOFENCE


def test_ardupilot_boot_phases_show_in_gps_ahrs_and_prearm_bits():
    d = vehicle(Flavour.ARDUPILOT, boot=BootProfile.firmware_like(Flavour.ARDUPILOT))
    d.advance(3.0)  # ardupilot-boot at 3 s: no GPS yet, EKF without origin
    assert sys_status(d) == (0x5371FC0F, 0x52419C0F, 0x47519C0F)
    d.run_until(11.0)  # GPS detected with a fix
    assert sys_status(d) == (0x5371FC2F, 0x52419C2F, 0x47519C2F)
    d.run_until(21.0)  # EKF origin: AHRS enabled and healthy
    _, enabled, health = sys_status(d)
    assert enabled & health & S.AHRS and not health & S.PREARM_CHECK
    d.run_until(25.0)
    assert sys_status(d)[2] & S.PREARM_CHECK


def test_ardupilot_logs_for_15_s_after_a_refused_arm():
    d = vehicle(Flavour.ARDUPILOT)
    d.advance(1.0)
    assert not sys_status(d)[1] & S.LOGGING
    d.core.operator_set_mode(FlightMode.AUTO, d.now_s)
    d.send(mavlink2.MAVLink_command_long_message(  # refused: AUTO is not armable
        SYSID, 1, MavCmd.COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert sys_status(d)[1] & S.LOGGING
    d.advance(15.5)
    assert not sys_status(d)[1] & S.LOGGING


def test_px4_sys_status_is_the_firmwares_through_its_boot():
    d = vehicle(Flavour.PX4, boot=BootProfile.firmware_like(Flavour.PX4))
    d.advance(1.0)  # px4-boot at 0.95 s: before the first health report
    assert sys_status(d) == (0, 0, 0x2221803F)
    d.run_until(4.0)  # 3.4 s: sensors reported, no GPS in use, RC unhealthy (none in SITL)
    assert sys_status(d) == (0x220000D, 0x221000D, 0x2220803F)
    d.run_until(38.0)  # 37.5 s: the estimator uses the GPS, pre-arm checks pass
    assert sys_status(d) == (0x220002D, 0x221002D, 0x3220803F)
    # px4-arming 38.5 s: AUTO.MISSION without a mission cannot arm, so the pre-arm bit drops.
    d.core.operator_set_mode(FlightMode.AUTO, d.now_s)
    assert not sys_status(d)[2] & S.PREARM_CHECK


def test_px4_reports_no_geofence_bit_at_all():
    # As the firmware: MAVProxy's fence module then says "fence breach" once for a PX4 too.
    for state in (SensorState(), SensorState(sensors_reported=False)):
        present, enabled, health = sys_status_bits(Flavour.PX4, state)
        assert not (present | enabled | health) & S.GEOFENCE
