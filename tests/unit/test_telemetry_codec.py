"""gcs_alloc.telemetry.codec: wire integers to units, and refusal of absurd content.

Messages are built with pymavlink's generated MAVLink 2 codec and go through pack/parse, as they
would on a link.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc import mavlink_vocab as enums
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.telemetry.codec import (
    MAX_POSITION_VARIANCE_M2,
    EkfStatusReport,
    GlobalPosition,
    GpsRaw,
    Heartbeat,
    RejectReason,
    TelemetryRejected,
    check_position_covariance,
    decode,
)

NAN = math.nan
LAT_E7, LON_E7 = 473977420, 85455940


def wire(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    """Pack with a sender's codec and parse with a receiver's, as on a real link."""
    tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    rx = mavlink2.MAVLink(None)
    parsed = rx.parse_buffer(msg.pack(tx))
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


def gpi(**kw: int) -> Any:
    args: dict[str, Any] = {
        "time_boot_ms": 1000,
        "lat": LAT_E7,
        "lon": LON_E7,
        "alt": 488_000,
        "relative_alt": 10_000,
        "vx": 100,
        "vy": -200,
        "vz": 50,
        "hdg": 9000,
    }
    args.update(kw)
    return wire(mavlink2.MAVLink_global_position_int_message(**args))


def cov_msg(cov: list[float], **kw: Any) -> Any:
    args: dict[str, Any] = {
        "time_usec": 1,
        "estimator_type": 2,
        "lat": LAT_E7,
        "lon": LON_E7,
        "alt": 488_000,
        "relative_alt": 10_000,
        "vx": 1.0,
        "vy": 2.0,
        "vz": 3.0,
        "covariance": cov,
    }
    args.update(kw)
    return wire(mavlink2.MAVLink_global_position_int_cov_message(**args))


def cov36(block: list[list[float]]) -> list[float]:
    full = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(3):
            full[i][j] = block[i][j]
    for i in range(3, 6):
        full[i][i] = 0.25
    return [x for row in full for x in row]


def gps(**kw: int) -> Any:
    args: dict[str, Any] = {
        "time_usec": 5,
        "fix_type": 3,
        "lat": LAT_E7,
        "lon": LON_E7,
        "alt": 488_000,
        "eph": 120,
        "epv": 200,
        "vel": 0,
        "cog": 0,
        "satellites_visible": 10,
        "alt_ellipsoid": 0,
        "h_acc": 1500,
        "v_acc": 2500,
    }
    args.update(kw)
    return wire(mavlink2.MAVLink_gps_raw_int_message(**args))


def rejected(msg: Any) -> TelemetryRejected:
    with pytest.raises(TelemetryRejected) as exc:
        decode(msg)
    return exc.value


# --- GLOBAL_POSITION_INT ---------------------------------------------------------------------


def test_global_position_int_units() -> None:
    d = decode(gpi())
    assert d == GlobalPosition(
        time_boot_ms=1000,
        lat_deg=47.397742,
        lon_deg=8.545594,
        alt_msl_m=488.0,
        alt_rel_m=10.0,
        vel_ned_m_s=(1.0, -2.0, 0.5),
        heading_deg=90.0,
    )


def test_global_position_int_unknown_heading_is_none() -> None:
    d = decode(gpi(hdg=65535))
    assert isinstance(d, GlobalPosition) and d.heading_deg is None


@pytest.mark.parametrize(
    ("fields", "reason", "field"),
    [
        ({"lat": 910_000_000}, RejectReason.LATITUDE_OUT_OF_RANGE, "lat"),
        ({"lat": -900_000_001}, RejectReason.LATITUDE_OUT_OF_RANGE, "lat"),
        ({"lon": 1_800_000_001}, RejectReason.LONGITUDE_OUT_OF_RANGE, "lon"),
        ({"alt": 60_000_000}, RejectReason.ALTITUDE_OUT_OF_RANGE, "alt"),
        ({"relative_alt": -51_000_000}, RejectReason.ALTITUDE_OUT_OF_RANGE, "relative_alt"),
        ({"lat": 0, "lon": 0}, RejectReason.NO_POSITION, "lat"),
        ({"hdg": 36001}, RejectReason.HEADING_OUT_OF_RANGE, "hdg"),
    ],
)
def test_global_position_int_absurd_values_are_refused(
    fields: dict[str, int], reason: RejectReason, field: str
) -> None:
    err = rejected(gpi(**fields))
    assert err.reason is reason
    assert err.message_name == "GLOBAL_POSITION_INT"
    assert err.field == field
    assert f"GLOBAL_POSITION_INT.{field}" in str(err)
    assert isinstance(err, GcsAllocError) and isinstance(err, ValueError)


# --- GLOBAL_POSITION_INT_COV -----------------------------------------------------------------


def test_cov_position_block_is_kept_in_lat_lon_alt_order() -> None:
    block = [[4.0, 1.0, 0.5], [1.0, 9.0, 0.25], [0.5, 0.25, 16.0]]
    d = decode(cov_msg(cov36(block)))
    assert d is not None and d.pos_cov_neu_m2 == tuple(tuple(r) for r in block)  # type: ignore[union-attr]
    assert d.vel_m_s == (1.0, 2.0, 3.0)  # type: ignore[union-attr]


def test_cov_nan_first_element_means_unknown() -> None:
    d = decode(cov_msg([NAN] + [0.0] * 35))
    assert d is not None and d.pos_cov_neu_m2 is None  # type: ignore[union-attr]


def test_cov_all_zero_block_means_not_given() -> None:
    d = decode(cov_msg([0.0] * 36))
    assert d is not None and d.pos_cov_neu_m2 is None  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("block", "reason"),
    [
        ([[4.0, 0, 0], [0, NAN, 0], [0, 0, 1.0]], RejectReason.COVARIANCE_NOT_FINITE),
        ([[4.0, 0, 0], [0, math.inf, 0], [0, 0, 1.0]], RejectReason.COVARIANCE_NOT_FINITE),
        ([[4.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]], RejectReason.COVARIANCE_NEGATIVE_VARIANCE),
        ([[4.0, 0, 0], [0, 2e8, 0], [0, 0, 1.0]], RejectReason.COVARIANCE_TOO_LARGE),
        ([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1.0]], RejectReason.COVARIANCE_NOT_PSD),
        ([[1.0, 0.5, 0], [0.1, 1.0, 0], [0, 0, 1.0]], RejectReason.COVARIANCE_NOT_SYMMETRIC),
    ],
)
def test_cov_absurd_blocks_are_refused(block: list[list[float]], reason: RejectReason) -> None:
    err = rejected(cov_msg(cov36(block)))
    assert err.reason is reason
    assert err.field == "covariance"


def test_cov_float32_rounding_is_not_asymmetry() -> None:
    # 0.1 is not exact in float32 either way: an honest sender's matrix must pass.
    block = [[2.3, 0.1, 0.7], [0.1, 3.3, 0.2], [0.7, 0.2, 5.1]]
    d = decode(cov_msg(cov36(block)))
    assert d is not None and d.pos_cov_neu_m2 is not None  # type: ignore[union-attr]


def test_cov_refuses_impossible_position() -> None:
    err = rejected(cov_msg(cov36([[1, 0, 0], [0, 1, 0], [0, 0, 1]]), lat=950_000_000))
    assert err.reason is RejectReason.LATITUDE_OUT_OF_RANGE


# --- GPS_RAW_INT -----------------------------------------------------------------------------


def test_gps_raw_int_dop_is_unitless_and_accuracy_is_metres() -> None:
    d = decode(gps())
    assert isinstance(d, GpsRaw)
    assert d.hdop == pytest.approx(1.2) and d.vdop == pytest.approx(2.0)
    assert d.h_acc_m == pytest.approx(1.5) and d.v_acc_m == pytest.approx(2.5)
    assert d.alt_msl_m == 488.0 and d.satellites_visible == 10 and d.has_3d_fix


def test_gps_raw_int_unknowns() -> None:
    d = decode(gps(eph=65535, epv=65535, h_acc=0, v_acc=0, satellites_visible=255))
    assert isinstance(d, GpsRaw)
    assert (d.hdop, d.vdop, d.h_acc_m, d.v_acc_m, d.satellites_visible) == (
        None,
        None,
        None,
        None,
        None,
    )


def test_gps_raw_int_without_3d_fix_has_no_accuracy() -> None:
    # u-blox reports ~4000 km hAcc without a fix: meaningless, not absurd.
    d = decode(gps(fix_type=1, lat=0, lon=0, h_acc=4_294_967_295, v_acc=4_000_000_000))
    assert isinstance(d, GpsRaw) and not d.has_3d_fix
    assert d.h_acc_m is None and d.v_acc_m is None and d.hdop is None


def test_gps_raw_int_enormous_accuracy_with_a_fix_is_refused() -> None:
    err = rejected(gps(h_acc=20_000_000))
    assert err.reason is RejectReason.ACCURACY_TOO_LARGE and err.field == "h_acc"


# --- ODOMETRY --------------------------------------------------------------------------------


def odometry(pose_cov: list[float], frame_id: int = 1) -> Any:
    return wire(
        mavlink2.MAVLink_odometry_message(
            time_usec=7,
            frame_id=frame_id,
            child_frame_id=12,
            x=1.0,
            y=2.0,
            z=-3.0,
            q=[1, 0, 0, 0],
            vx=0.5,
            vy=0.0,
            vz=0.0,
            rollspeed=0,
            pitchspeed=0,
            yawspeed=0,
            pose_covariance=pose_cov,
            velocity_covariance=[NAN] * 21,
        )
    )


def test_odometry_upper_triangle_becomes_a_symmetric_position_block() -> None:
    # Row-major upper triangle of a 6x6: row 0 is indices 0..5, row 1 is 6..10, row 2 is 11..14.
    tri = [0.0] * 21
    tri[0], tri[1], tri[2] = 4.0, 1.0, 0.5
    tri[6], tri[7] = 9.0, 0.25
    tri[11] = 16.0
    tri[15], tri[18], tri[20] = 0.01, 0.01, 0.01  # attitude variances
    d = decode(odometry(tri))
    assert d is not None
    assert d.pos_cov_m2 == ((4.0, 1.0, 0.5), (1.0, 9.0, 0.25), (0.5, 0.25, 16.0))  # type: ignore[union-attr]
    assert d.frame_id == enums.MavFrame.LOCAL_NED  # type: ignore[union-attr]
    assert d.position_m == (1.0, 2.0, -3.0)  # type: ignore[union-attr]


def test_odometry_nan_first_means_unknown_and_bad_block_is_refused() -> None:
    d = decode(odometry([NAN] * 21))
    assert d is not None and d.pos_cov_m2 is None  # type: ignore[union-attr]
    tri = [0.0] * 21
    tri[0], tri[6], tri[11] = 1.0, -4.0, 1.0
    assert rejected(odometry(tri)).reason is RejectReason.COVARIANCE_NEGATIVE_VARIANCE


def px4_pose_covariance(var_x: float, var_y: float, var_z: float) -> list[float]:
    """What PX4 v1.15.2 sends (src/modules/mavlink/streams/ODOMETRY.hpp): all NaN, then EKF2's
    variances at 0, 6, 11 (x, y, z, local NED) and 15, 18, 20 (roll, pitch, yaw)."""
    tri = [NAN] * 21
    tri[0], tri[6], tri[11] = var_x, var_y, var_z
    tri[15], tri[18], tri[20] = 1e-4, 1e-4, 4e-3
    return tri


def px4_odometry(pose_cov: list[float]) -> Any:
    # PX4: frame_id and child_frame_id MAV_FRAME_LOCAL_NED (EKF2 pose and velocity frames NED).
    return wire(
        mavlink2.MAVLink_odometry_message(
            time_usec=35_000_000,
            frame_id=mavlink2.MAV_FRAME_LOCAL_NED,
            child_frame_id=mavlink2.MAV_FRAME_LOCAL_NED,
            x=1.0,
            y=2.0,
            z=-3.0,
            q=[1, 0, 0, 0],
            vx=0.0,
            vy=0.0,
            vz=0.0,
            rollspeed=0,
            pitchspeed=0,
            yawspeed=0,
            pose_covariance=pose_cov,
            velocity_covariance=px4_pose_covariance(0.01, 0.01, 0.02),
            reset_counter=0,
            estimator_type=mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT,
            quality=0,
        )
    )


def test_odometry_px4_diagonal_with_nan_correlations_is_used_with_zero_correlations() -> None:
    """PX4's pattern: the variances given, every covariance NaN (unknown) -> read as 0."""
    d = decode(px4_odometry(px4_pose_covariance(0.041, 0.041, 0.09)))
    assert d is not None and d.frame_id == enums.MavFrame.LOCAL_NED  # type: ignore[union-attr]
    np.testing.assert_allclose(
        d.pos_cov_m2, np.diag([0.041, 0.041, 0.09]), rtol=1e-6, atol=0.0  # type: ignore[union-attr]
    )


def test_odometry_some_correlations_given_and_others_nan() -> None:
    tri = px4_pose_covariance(4.0, 9.0, 16.0)
    tri[1] = 1.0  # xy given; xz, yz unknown
    d = decode(odometry(tri))
    assert d is not None
    assert d.pos_cov_m2 == ((4.0, 1.0, 0.0), (1.0, 9.0, 0.0), (0.0, 0.0, 16.0))  # type: ignore[union-attr]


@pytest.mark.parametrize("axis_index", [0, 6, 11])
def test_odometry_nan_variance_on_any_axis_means_unknown(axis_index: int) -> None:
    tri = px4_pose_covariance(0.041, 0.041, 0.09)
    tri[axis_index] = NAN
    d = decode(px4_odometry(tri))
    assert d is not None and d.pos_cov_m2 is None  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({6: -0.041}, RejectReason.COVARIANCE_NEGATIVE_VARIANCE),
        ({11: math.inf}, RejectReason.COVARIANCE_NOT_FINITE),
        ({1: math.inf}, RejectReason.COVARIANCE_NOT_FINITE),  # inf is not "unknown"
        ({0: 2e8}, RejectReason.COVARIANCE_TOO_LARGE),
        # xy and yz correlated at 0.9, xz unknown: with xz read as 0 the block is not PSD.
        ({0: 1.0, 6: 1.0, 11: 1.0, 1: 0.9, 7: 0.9}, RejectReason.COVARIANCE_NOT_PSD),
    ],
)
def test_odometry_with_nan_correlations_still_refuses_bad_variances(
    changes: dict[int, float], reason: RejectReason
) -> None:
    tri = px4_pose_covariance(0.041, 0.041, 0.09)
    for i, v in changes.items():
        tri[i] = v
    err = rejected(px4_odometry(tri))
    assert err.reason is reason and err.field == "pose_covariance"
    assert str(err).startswith(f"ODOMETRY.pose_covariance: {reason.value}: ")
    assert "NaN, read as 0" in str(err)  # the reader knows the unknowns were taken as 0


# --- ESTIMATOR_STATUS, EKF_STATUS_REPORT -----------------------------------------------------


def estimator(h: float, v: float) -> Any:
    return wire(
        mavlink2.MAVLink_estimator_status_message(
            time_usec=9,
            flags=0x1F,
            vel_ratio=0.1,
            pos_horiz_ratio=0.2,
            pos_vert_ratio=0.3,
            mag_ratio=0.0,
            hagl_ratio=0.0,
            tas_ratio=0.0,
            pos_horiz_accuracy=h,
            pos_vert_accuracy=v,
        )
    )


def test_estimator_status_accuracies() -> None:
    d = decode(estimator(0.75, 1.25))
    assert d is not None
    assert d.pos_horiz_accuracy_m == 0.75 and d.pos_vert_accuracy_m == 1.25  # type: ignore[union-attr]
    assert d.pos_horiz_test_ratio == pytest.approx(0.2)  # type: ignore[union-attr]
    d0 = decode(estimator(0.0, NAN))
    assert d0.pos_horiz_accuracy_m is None and d0.pos_vert_accuracy_m is None  # type: ignore[union-attr]
    # PX4 reports +inf without a global origin: unknown, not an error
    dinf = decode(estimator(math.inf, math.inf))
    assert dinf.pos_horiz_accuracy_m is None  # type: ignore[union-attr]
    err = rejected(estimator(-1.0, 1.0))
    assert err.reason is RejectReason.ACCURACY_NEGATIVE and err.field == "pos_horiz_accuracy"


def test_ekf_status_report_variances_are_test_ratios() -> None:
    d = decode(
        wire(
            mavlink2.MAVLink_ekf_status_report_message(
                flags=0x1FF,
                velocity_variance=0.5,
                pos_horiz_variance=0.7,
                pos_vert_variance=0.9,
                compass_variance=0.1,
                terrain_alt_variance=0.0,
            )
        )
    )
    assert isinstance(d, EkfStatusReport)
    assert d.pos_horiz_test_ratio == pytest.approx(0.7)
    assert not any("variance" in f for f in d.__dataclass_fields__)


# --- HEARTBEAT, mission progress, misc -------------------------------------------------------


def heartbeat(mav_type: int, autopilot: int, base_mode: int = 0x51) -> Any:
    return wire(mavlink2.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, 4, 4, 3))


def test_heartbeat_fields_and_what_is_a_vehicle() -> None:
    d = decode(heartbeat(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0xD1))
    assert isinstance(d, Heartbeat)
    assert d.mav_type is enums.MavType.QUADROTOR
    assert d.autopilot is enums.MavAutopilot.ARDUPILOTMEGA
    assert d.custom_mode == 4 and d.system_status == enums.MavState.ACTIVE
    assert d.is_vehicle and d.is_ardupilot and d.armed
    gcs = decode(heartbeat(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID))
    companion = decode(heartbeat(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_PX4))
    assert isinstance(gcs, Heartbeat) and not gcs.is_vehicle
    assert isinstance(companion, Heartbeat) and not companion.is_vehicle


def test_heartbeat_keeps_unknown_enum_values_as_int() -> None:
    d = decode(heartbeat(200, 99))
    assert isinstance(d, Heartbeat) and d.mav_type == 200 and d.autopilot == 99


def test_mission_current_and_item_reached() -> None:
    d = decode(wire(mavlink2.MAVLink_mission_current_message(seq=3, total=5)))
    assert d is not None and (d.seq, d.total, d.no_mission) == (3, 5, False)  # type: ignore[union-attr]
    d = decode(wire(mavlink2.MAVLink_mission_current_message(seq=0, total=65535)))
    assert d is not None and (d.total, d.no_mission) == (None, True)  # type: ignore[union-attr]
    d = decode(wire(mavlink2.MAVLink_mission_current_message(seq=0, total=0)))
    assert d is not None and (d.total, d.no_mission) == (None, False)  # type: ignore[union-attr]
    r = decode(wire(mavlink2.MAVLink_mission_item_reached_message(seq=4)))
    assert r is not None and r.seq == 4  # type: ignore[union-attr]


def test_unused_message_decodes_to_none_and_bad_data_is_refused() -> None:
    att = wire(mavlink2.MAVLink_attitude_message(0, 0.1, 0.2, 0.3, 0, 0, 0))
    assert decode(att) is None
    err = rejected(mavlink2.MAVLink_bad_data(b"\x00\x01", "invalid MAVLink prefix"))
    assert err.reason is RejectReason.BAD_DATA


# --- properties of the covariance check ------------------------------------------------------

finite = st.floats(min_value=-30.0, max_value=30.0, allow_nan=False)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(finite, min_size=9, max_size=9))
def test_any_gram_matrix_is_accepted_as_is(values: list[float]) -> None:
    a = np.array(values).reshape(3, 3)
    cov = a @ a.T  # PSD by construction, variances <= 2700 m^2
    got = check_position_covariance(cov, message_name="T", field="f")
    if not np.any(cov):
        assert got is None
    else:
        assert got is not None and np.allclose(np.array(got), cov)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(finite, min_size=9, max_size=9), st.floats(min_value=0.01, max_value=10.0))
def test_a_matrix_with_a_negative_eigenvalue_is_refused(values: list[float], dip: float) -> None:
    a = np.array(values).reshape(3, 3)
    cov = a @ a.T
    w, v = np.linalg.eigh(cov)
    w[0] = -dip * max(1.0, float(w[-1]))  # push the smallest eigenvalue clearly below zero
    bad = v @ np.diag(w) @ v.T
    with pytest.raises(TelemetryRejected) as exc:
        check_position_covariance(bad, message_name="T", field="f")
    assert exc.value.reason in (
        RejectReason.COVARIANCE_NOT_PSD,
        RejectReason.COVARIANCE_NEGATIVE_VARIANCE,
    )


_VARIANCE_EDGES = [0.0, -0.0, 1e-300, 0.041, 1.0, 2.5e7, MAX_POSITION_VARIANCE_M2,
                   MAX_POSITION_VARIANCE_M2 * (1 + 1e-15), MAX_POSITION_VARIANCE_M2 * 2,
                   -1e-300, -0.5, math.nan, math.inf, -math.inf]


def _verdict(cov: np.ndarray) -> Any:
    try:
        got = check_position_covariance(cov, message_name="T", field="f")
    except TelemetryRejected as exc:
        return (exc.reason, str(exc))
    return None if got is None else np.array(got).tobytes()


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(st.sampled_from(_VARIANCE_EDGES) | st.floats(allow_nan=True), min_size=3,
                max_size=3),
       st.lists(st.sampled_from([0.0, -0.0, 0.0, 0.0, 1e-300, 0.5, math.nan]), min_size=3,
                max_size=3))
def test_the_diagonal_shortcut_gives_the_general_checks_verdict(
        variances: list[float], off: list[float]) -> None:
    """Diagonal covariances (PX4's ODOMETRY, at 30-50 Hz) are judged in plain floats: the same
    verdict, the same values bit for bit (signed zeros too), the same refusal, as numpy's."""
    from gcs_alloc.telemetry import codec

    cov = np.diag(variances)
    cov[0, 1], cov[1, 0] = off[0], off[0]
    cov[0, 2], cov[2, 0] = off[1], off[1]
    cov[1, 2], cov[2, 1] = off[2], -off[2] if off[2] == 0.0 else off[2]
    fast = _verdict(cov)
    shortcut = codec._diagonal_accepted
    codec._diagonal_accepted = lambda rows: None
    try:
        slow = _verdict(cov)
    finally:
        codec._diagonal_accepted = shortcut
    assert fast == slow
