"""SYS_STATUS: the battery decoded with units, kept by the registry apart from everything else."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.geo import LocalFrame
from gcs_alloc.telemetry.codec import SysStatus, decode
from gcs_alloc.telemetry.registry import IngestStatus, VehicleRegistry
from gcs_alloc.telemetry.state import RegistryConfig, VehicleKey

_RX = mavlink2.MAVLink(None)


def wire(msg: Any, sysid: int = 1) -> Any:
    [parsed] = _RX.parse_buffer(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)))
    return parsed


def sys_status(voltage_mv: int = 12600, current_ca: int = 1530, remaining: int = 87) -> Any:
    return wire(mavlink2.MAVLink_sys_status_message(
        0x20, 0x20, 0x00, 0, voltage_mv, current_ca, remaining, 0, 0, 0, 0, 0, 0))


def test_battery_in_volts_amperes_and_percent() -> None:
    got = decode(sys_status())
    assert got == SysStatus(battery_voltage_v=12.6, battery_current_a=15.3,
                            battery_remaining_pct=87, sensors_present=0x20,
                            sensors_enabled=0x20, sensors_health=0)


def test_what_the_vehicle_does_not_know_is_none() -> None:
    got = decode(sys_status(voltage_mv=65535, current_ca=-1, remaining=-1))
    assert isinstance(got, SysStatus)
    assert (got.battery_voltage_v, got.battery_current_a, got.battery_remaining_pct) == (
        None, None, None)


def test_the_registry_keeps_it_for_a_known_vehicle_only_and_changes_nothing_else() -> None:
    reg = VehicleRegistry(RegistryConfig(), LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=500.0))
    key = VehicleKey(1, 1)
    # Never heard otherwise: SYS_STATUS alone makes no vehicle known.
    assert reg.ingest(sys_status(), now_s=1.0).status is IngestStatus.IGNORED
    assert reg.keys() == [] and reg.drain_events() == []
    pos = wire(mavlink2.MAVLink_global_position_int_message(
        0, 470000000, 80000000, 510000, 10000, 0, 0, 0, 65535))
    reg.ingest(pos, now_s=2.0)
    reg.drain_events()
    before = reg.state(key, now_s=2.0)
    assert reg.ingest(sys_status(), now_s=3.0).status is IngestStatus.ACCEPTED
    status = reg.sys_status(key)
    assert status is not None and status.battery_remaining_pct == 87
    assert reg.state(key, now_s=3.0) is before  # the cached state is untouched
    assert reg.last_seen_s(key) == 2.0
    assert reg.drain_events() == []


def battery_status(*, voltages: list[int], current_ca: int, mah: int, hj: int, remaining: int,
                   fn: int = 0, kind: int = 0, time_remaining: int = 0, battery_id: int = 0) -> Any:
    cells = voltages + [65535] * (10 - len(voltages))
    return wire(mavlink2.MAVLink_battery_status_message(
        battery_id, fn, kind, 32767, cells, current_ca, mah, hj, remaining, time_remaining, 1,
        [0, 0, 0, 0], 0, 0))


def test_battery_status_as_ardupilot_and_px4_sitl_send_it() -> None:
    """Field values recorded from ArduCopter 4.8.0-dev and PX4 1.15.2 SITL (issue 21): ArduPilot
    measures current and counts mAh and hJ; PX4 SIH says -1 A (as -100 cA) and no energy."""
    from gcs_alloc.telemetry.codec import BatteryStatus

    ardupilot = decode(battery_status(voltages=[12600], current_ca=2912, mah=153, hj=69,
                                      remaining=95))
    assert ardupilot == BatteryStatus(battery_id=0, remaining_pct=95, voltage_v=12.6,
                                      current_a=29.12, consumed_mah=153.0,
                                      consumed_wh=69 / 36.0, time_remaining_s=None)
    px4 = decode(battery_status(voltages=[16156], current_ca=-100, mah=0, hj=-1, remaining=98,
                                fn=1, kind=1))
    assert px4 == BatteryStatus(battery_id=0, remaining_pct=98, voltage_v=16.156,
                                current_a=None, consumed_mah=0.0, consumed_wh=None,
                                time_remaining_s=None)
    cells = decode(battery_status(voltages=[4100, 4050, 4000], current_ca=-1, mah=-1, hj=-1,
                                  remaining=-1, time_remaining=600))
    assert isinstance(cells, BatteryStatus)
    assert cells.voltage_v == 12.15 and cells.remaining_pct is None
    assert cells.time_remaining_s == 600.0


def test_the_registry_keeps_the_first_battery_apart_from_the_rest() -> None:
    reg = VehicleRegistry(RegistryConfig())
    reg.set_frame(LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=500.0))
    key = VehicleKey(1, 1)
    reg.ingest(wire(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)), 0.0)
    first = battery_status(voltages=[12600], current_ca=100, mah=1, hj=1, remaining=90)
    second = battery_status(voltages=[24000], current_ca=100, mah=1, hj=1, remaining=40,
                            battery_id=1)
    assert reg.ingest(first, 1.0).status is IngestStatus.ACCEPTED
    reg.ingest(second, 1.1)
    got = reg.battery_status(key)
    assert got is not None and got.remaining_pct == 90 and got.battery_id == 0
