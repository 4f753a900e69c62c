"""The registry hands out one state per change of a vehicle's record, and never a stale one."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.geo import LocalFrame
from gcs_alloc.telemetry.registry import VehicleRegistry
from gcs_alloc.telemetry.state import RegistryConfig, VehicleKey

KEY = VehicleKey(7, 1)


def _msgs(*built):
    tx = mavlink2.MAVLink(None, srcSystem=KEY.sysid, srcComponent=KEY.compid)
    rx = mavlink2.MAVLink(None)
    out = []
    for m in built:
        out += rx.parse_buffer(m.pack(tx))
    return out


def _position(t_ms: int, lat_deg: float) -> mavlink2.MAVLink_global_position_int_message:
    return mavlink2.MAVLink_global_position_int_message(
        t_ms, int(lat_deg * 1e7), int(8.0 * 1e7), 450_000, 50_000, 0, 0, 0, 0)


def test_state_is_built_once_per_change_and_rebuilt_after_each():
    reg = VehicleRegistry(RegistryConfig(), frame=LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=400.0))
    for msg in _msgs(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), _position(1000, 47.0)):
        reg.ingest(msg, 1.0)
    first = reg.state(KEY, 1.0)
    assert reg.state(KEY, 1.5) is first  # nothing new: the same object, not a copy

    [msg] = _msgs(_position(1100, 47.0001))
    reg.ingest(msg, 1.1)
    moved = reg.state(KEY, 1.2)
    assert moved is not first
    assert moved.position_enu_m[1] > first.position_enu_m[1] + 10.0  # 0.0001° north ≈ 11 m

    # A covariance source arriving changes the state's covariance.
    [gps] = _msgs(mavlink2.MAVLink_gps_raw_int_message(1_100_000, 3, int(47.0001e7), int(8e7),
                                                       450_000, 300, 300, 0, 0, 10))
    reg.ingest(gps, 1.15)
    with_cov = reg.state(KEY, 1.2)
    assert with_cov is not moved and with_cov.cov_source != moved.cov_source

    # A new frame: positions are in the new frame at once.
    reg.set_frame(LocalFrame(lat_deg=47.0001, lon_deg=8.0, alt_m=400.0))
    reframed = reg.state(KEY, 1.2)
    np.testing.assert_allclose(reframed.position_enu_m[:2], [0.0, 0.0], atol=1e-6)


def test_a_rejected_position_keeps_the_cached_state():
    reg = VehicleRegistry(RegistryConfig(), frame=LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=400.0))
    for msg in _msgs(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), _position(1000, 47.0)):
        reg.ingest(msg, 1.0)
    before = reg.state(KEY, 1.0)
    [bad] = _msgs(_position(1100, 95.0))  # latitude beyond ±90°
    assert reg.ingest(bad, 1.1).status.value == "rejected"
    assert reg.state(KEY, 1.2) is before
