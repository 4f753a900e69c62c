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


def _odometry(t_us: int, var_m2: float) -> mavlink2.MAVLink_odometry_message:
    nan = float("nan")
    pose = [nan] * 21
    pose[0] = pose[6] = var_m2
    pose[11] = 2.0 * var_m2
    return mavlink2.MAVLink_odometry_message(t_us, 1, 8, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                             0.0, 0.0, 0.0, 0.0, 0.0, 0.0, pose, [nan] * 21)


def _moving(t_ms: int, lat_deg: float) -> mavlink2.MAVLink_global_position_int_message:
    return mavlink2.MAVLink_global_position_int_message(
        t_ms, int(lat_deg * 1e7), int(8.3 * 1e7), 450_000, 50_000, 310, -120, 40, 0)


def test_motion_is_the_states_position_and_velocity_and_never_stale():
    # A frame 0.3° west: the vehicle's local axes are rotated against the frame's, so the
    # velocity and covariance rotations are not the identity.
    frame = LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=400.0)
    reg = VehicleRegistry(RegistryConfig(), frame=frame)
    assert reg.motion(KEY) is None  # never heard
    [hb] = _msgs(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    reg.ingest(hb, 1.0)
    assert reg.motion(KEY) is None and reg.state(KEY, 1.0) is None  # no position yet
    for msg in _msgs(_moving(1000, 47.0), _odometry(1_000_000, 0.25)):
        reg.ingest(msg, 1.0)
    m = reg.motion(KEY)
    s = reg.state(KEY, 1.0)
    assert m is not None and s is not None
    np.testing.assert_array_equal(m.position_enu_m, s.position_enu_m)
    np.testing.assert_array_equal(m.velocity_enu_m_s, s.velocity_enu_m_s)
    assert m.alt_rel_m == s.alt_rel_m == 50.0
    # Bit for bit what the frame's own conversions give (the state built before the cache).
    vel, cov = frame.vec_and_cov_at_point_to_frame(
        [-1.2, 3.1, -0.4], s.cov_local_enu_m2, s.lat_deg, s.lon_deg)
    np.testing.assert_array_equal(s.velocity_enu_m_s, vel)
    np.testing.assert_array_equal(s.cov_enu_m2, cov)
    np.testing.assert_array_equal(s.position_enu_m,
                                  frame.to_enu_m(s.lat_deg, s.lon_deg, s.alt_msl_m))
    with np.testing.assert_raises(ValueError):
        m.velocity_enu_m_s[0] = 1.0  # read-only: handed out again

    # A covariance message: the same motion, a new state with the new covariance.
    [odo] = _msgs(_odometry(1_050_000, 1.0))
    reg.ingest(odo, 1.05)
    assert reg.motion(KEY) is m
    s2 = reg.state(KEY, 1.05)
    assert s2 is not s and s2.cov_local_enu_m2[0, 0] == 1.0
    np.testing.assert_array_equal(s2.velocity_enu_m_s, s.velocity_enu_m_s)

    # A new position: a new motion at once, and the state's with it.
    [pos] = _msgs(_moving(1100, 47.0001))
    reg.ingest(pos, 1.1)
    m2 = reg.motion(KEY)
    assert m2 is not m and m2.position_enu_m[1] > m.position_enu_m[1] + 10.0
    np.testing.assert_array_equal(reg.state(KEY, 1.1).position_enu_m, m2.position_enu_m)

    # A rejected position leaves it as it was; a new frame moves it at once.
    [bad] = _msgs(_moving(1200, 95.0))
    reg.ingest(bad, 1.2)
    assert reg.motion(KEY) is m2
    reg.set_frame(LocalFrame(lat_deg=47.0001, lon_deg=8.3, alt_m=400.0))
    m3 = reg.motion(KEY)
    np.testing.assert_allclose(m3.position_enu_m[:2], [0.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(reg.state(KEY, 1.2).position_enu_m, m3.position_enu_m)


def test_motion_is_none_exactly_when_the_state_is():
    reg = VehicleRegistry(RegistryConfig())  # no frame yet: no ENU position
    for msg in _msgs(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), _moving(1000, 47.0)):
        reg.ingest(msg, 1.0)
    m = reg.motion(KEY)
    assert m is not None and m.position_enu_m is None
    np.testing.assert_array_equal(m.velocity_enu_m_s, reg.state(KEY, 1.0).velocity_enu_m_s)
    # The GPS says no fix: no state, no motion; the fix back and a position: both again.
    [nofix] = _msgs(mavlink2.MAVLink_gps_raw_int_message(1_000_000, 1, 0, 0, 0, 9999, 9999, 0,
                                                         0, 0))
    reg.ingest(nofix, 1.1)
    assert reg.state(KEY, 1.1) is None and reg.motion(KEY) is None
    [fix] = _msgs(mavlink2.MAVLink_gps_raw_int_message(1_200_000, 3, int(47e7), int(8.3e7),
                                                       450_000, 80, 80, 0, 0, 12))
    reg.ingest(fix, 1.2)
    assert (reg.state(KEY, 1.2) is None) == (reg.motion(KEY) is None)
    [pos] = _msgs(_moving(1300, 47.0))
    reg.ingest(pos, 1.3)
    assert reg.state(KEY, 1.3) is not None and reg.motion(KEY) is not None
    # (0, 0): the estimator has no position.
    [zero] = _msgs(mavlink2.MAVLink_global_position_int_message(1400, 0, 0, 0, 0, 0, 0, 0, 0))
    reg.ingest(zero, 1.4)
    assert reg.state(KEY, 1.4) is None and reg.motion(KEY) is None
