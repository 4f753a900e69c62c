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
