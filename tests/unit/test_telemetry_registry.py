"""gcs_alloc.telemetry.registry/state: covariance source order, freshness, rejection, conflicts.

Every message is packed by a "vehicle" codec and parsed by a "GCS" codec; time is advanced by
hand (``now_s``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.telemetry.codec import RejectReason
from gcs_alloc.telemetry.registry import (
    IngestStatus,
    RegistryEventKind,
    VehicleRegistry,
)
from gcs_alloc.telemetry.state import (
    COVARIANCE_SOURCE_ORDER,
    ConflictKind,
    CovarianceSource,
    RegistryConfig,
    VehicleKey,
)

NAN = math.nan
HOME = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
LAT_E7, LON_E7 = 473977420, 85455940
V1 = VehicleKey(1, 1)


class Vehicle:
    """One simulated sender: packs messages as (sysid, compid) and has them parsed by a GCS."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink2.MAVLink(None)

    def __call__(self, msg: Any) -> Any:
        [parsed] = self.rx.parse_buffer(msg.pack(self.tx))
        return parsed

    def gpi(
        self,
        *,
        t_ms: int = 1000,
        lat: int = LAT_E7,
        lon: int = LON_E7,
        alt: int = 498_000,
        vx: int = 0,
        vy: int = 0,
        vz: int = 0,
    ) -> Any:
        return self(
            mavlink2.MAVLink_global_position_int_message(
                t_ms, lat, lon, alt, alt - 488_000, vx, vy, vz, 65535
            )
        )

    def cov(self, block: list[list[float]] | None) -> Any:
        flat = [NAN] + [0.0] * 35 if block is None else [0.0] * 36
        if block is not None:
            for i in range(3):
                for j in range(3):
                    flat[6 * i + j] = block[i][j]
        return self(
            mavlink2.MAVLink_global_position_int_cov_message(
                1, 2, LAT_E7, LON_E7, 498_000, 10_000, 0.0, 0.0, 0.0, flat
            )
        )

    def odometry(self, block: list[list[float]] | None, frame_id: int = 1) -> Any:
        tri = [NAN] + [0.0] * 20
        if block is not None:
            tri = [0.0] * 21
            tri[0], tri[1], tri[2] = block[0]
            tri[6], tri[7] = block[1][1], block[1][2]
            tri[11] = block[2][2]
        return self(
            mavlink2.MAVLink_odometry_message(
                1, frame_id, 12, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, tri, [NAN] * 21
            )
        )

    def gps(
        self,
        *,
        eph: int = 120,
        epv: int = 200,
        h_acc: int = 1500,
        v_acc: int = 2500,
        fix_type: int = 3,
        t_us: int = 1,
        lat: int = LAT_E7,
        lon: int = LON_E7,
    ) -> Any:
        return self(
            mavlink2.MAVLink_gps_raw_int_message(
                t_us, fix_type, lat, lon, 498_000, eph, epv, 0, 0, 10, 0, h_acc, v_acc
            )
        )

    def px4_odometry(self, var_x: float, var_y: float, var_z: float, t_us: int = 1) -> Any:
        """As PX4 v1.15.2 sends it (streams/ODOMETRY.hpp): LOCAL_NED, variances, NaN elsewhere."""
        tri = [NAN] * 21
        tri[0], tri[6], tri[11] = var_x, var_y, var_z
        tri[15], tri[18], tri[20] = 1e-4, 1e-4, 4e-3
        return self(
            mavlink2.MAVLink_odometry_message(
                t_us, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED, 0, 0, -10,
                [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, tri, list(tri), 0,
                mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0,
            )
        )

    def estimator(self, h: float, v: float) -> Any:
        return self(
            mavlink2.MAVLink_estimator_status_message(1, 0x1F, 0.1, 0.2, 0.3, 0, 0, 0, h, v)
        )

    def heartbeat(
        self,
        mav_type: int = mavlink2.MAV_TYPE_QUADROTOR,
        autopilot: int = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    ) -> Any:
        return self(mavlink2.MAVLink_heartbeat_message(mav_type, autopilot, 0x51, 4, 4, 3))


def registry(**cfg: Any) -> VehicleRegistry:
    return VehicleRegistry(RegistryConfig(**cfg), HOME)


def test_position_velocity_and_default_covariance() -> None:
    reg, v = registry(), Vehicle()
    out = reg.ingest(v.gpi(lat=LAT_E7 + 9000, vx=100, vy=-200, vz=50), now_s=1.0)
    assert out.status is IngestStatus.ACCEPTED
    s = reg.state(V1, now_s=1.0)
    assert s is not None
    assert s.position_enu_m is not None
    assert s.position_enu_m[0] == pytest.approx(0.0, abs=1e-6)
    assert s.position_enu_m[1] == pytest.approx(100.1, abs=0.1)  # 0.0009 deg of latitude
    assert s.position_enu_m[2] == pytest.approx(10.0, abs=0.01)
    # NED (north 1, east -2, down 0.5) m/s -> ENU (-2, 1, -0.5)
    # (the tangent plane 100 m north is tilted by 100 m / R = 1.6e-5 rad against the frame)
    assert np.allclose(s.velocity_enu_m_s, [-2.0, 1.0, -0.5], atol=1e-4)
    assert s.cov_source is CovarianceSource.DEFAULT
    assert np.allclose(s.cov_enu_m2, np.diag([100.0, 100.0, 225.0]), rtol=1e-6, atol=1e-2)
    # at the vehicle's own tangent plane (for foxglove.LocationFix) it is exactly the default
    assert np.array_equal(s.cov_local_enu_m2, np.diag([100.0, 100.0, 225.0]))
    assert s.time_s == 1.0 and s.time_boot_ms == 1000
    with pytest.raises(ValueError):
        s.cov_enu_m2[0, 0] = 0.0  # read-only


def feed_all_sources(reg: VehicleRegistry, v: Vehicle, now_s: float) -> None:
    reg.ingest(v.cov([[4.0, 1.0, 0.5], [1.0, 9.0, 0.25], [0.5, 0.25, 16.0]]), now_s)
    reg.ingest(v.odometry([[1.0, 0.2, 0.3], [0.2, 2.0, 0.1], [0.3, 0.1, 3.0]]), now_s)
    reg.ingest(v.gps(), now_s)
    reg.ingest(v.estimator(0.8, 1.2), now_s)


def test_source_order_falls_back_as_better_sources_go_quiet() -> None:
    """Stop each source in turn (positions keep coming): the next one in the order takes over."""
    reg, v = registry(freshness_s=1.0), Vehicle()
    t = 0.0
    feed_all_sources(reg, v, t)
    reg.ingest(v.gpi(), t)
    expected: dict[CovarianceSource, Any] = {
        CovarianceSource.GLOBAL_POSITION_INT_COV: [
            [9.0, 1.0, 0.25],
            [1.0, 4.0, 0.5],
            [0.25, 0.5, 16.0],
        ],
        CovarianceSource.ODOMETRY: [[2.0, 0.2, -0.1], [0.2, 1.0, -0.3], [-0.1, -0.3, 3.0]],
        CovarianceSource.GPS_RAW_INT_ACCURACY: np.diag([2.25, 2.25, 6.25]),
        # PX4's horizontal accuracy is sqrt(var_E + var_N): 0.8^2 / 2 per axis.
        CovarianceSource.ESTIMATOR_STATUS: np.diag([0.32, 0.32, 1.44]),
        # HDOP 1.2 * UERE 5 m = 6 m horizontal RMS -> 18 m^2 per axis; VDOP 2 * 5 = 10 m.
        CovarianceSource.GPS_RAW_INT_DOP: np.diag([18.0, 18.0, 100.0]),
        CovarianceSource.DEFAULT: np.diag([100.0, 100.0, 225.0]),
    }
    seen = []
    for source in COVARIANCE_SOURCE_ORDER:
        s = reg.state(V1, now_s=t)
        assert s is not None
        seen.append(s.cov_source)
        assert s.cov_source is source
        assert np.allclose(s.cov_enu_m2, expected[source], rtol=1e-5, atol=1e-9), source
        # Two seconds later the current best source stops; everything it outranks goes on.
        t += 2.0
        if source is CovarianceSource.GLOBAL_POSITION_INT_COV:
            reg.ingest(v.odometry([[1.0, 0.2, 0.3], [0.2, 2.0, 0.1], [0.3, 0.1, 3.0]]), t)
            reg.ingest(v.gps(), t)
            reg.ingest(v.estimator(0.8, 1.2), t)
        elif source is CovarianceSource.ODOMETRY:
            reg.ingest(v.gps(), t)
            reg.ingest(v.estimator(0.8, 1.2), t)
        elif source is CovarianceSource.GPS_RAW_INT_ACCURACY:
            reg.ingest(v.gps(h_acc=0, v_acc=0), t)  # the receiver stops giving accuracy
            reg.ingest(v.estimator(0.8, 1.2), t)
        elif source is CovarianceSource.ESTIMATOR_STATUS:
            reg.ingest(v.gps(h_acc=0, v_acc=0), t)
        reg.ingest(v.gpi(t_ms=int(1000 + t * 1000)), t)
    assert seen == list(COVARIANCE_SOURCE_ORDER)


def test_nan_first_cov_is_not_sent_and_next_source_is_used() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.cov(None), 0.0)
    reg.ingest(v.odometry(None), 0.0)
    reg.ingest(v.gps(), 0.0)
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.cov_source is CovarianceSource.GPS_RAW_INT_ACCURACY


def test_odometry_in_a_heading_frame_is_not_used() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.odometry([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]], frame_id=20), 0.0)  # FRD
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.cov_source is CovarianceSource.DEFAULT


def test_missing_vertical_takes_the_default_vertical() -> None:
    reg, v = registry(default_vertical_sigma_m=7.0), Vehicle()
    reg.ingest(v.gps(h_acc=2000, v_acc=0), 0.0)
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None
    assert np.allclose(np.diag(s.cov_enu_m2), [4.0, 4.0, 49.0], rtol=1e-6)


def test_ekf_status_report_never_becomes_a_covariance() -> None:
    reg, v = registry(), Vehicle()
    out = reg.ingest(
        v(mavlink2.MAVLink_ekf_status_report_message(0x1FF, 0.5, 0.01, 0.02, 0.1, 0)), 0.0
    )
    assert out.status is IngestStatus.ACCEPTED
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.cov_source is CovarianceSource.DEFAULT


def test_absurd_position_is_rejected_counted_and_last_good_state_kept() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(), 0.0)
    before = reg.state(V1, 0.0)
    out = reg.ingest(v.gpi(lat=950_000_000), 0.5)
    assert out.status is IngestStatus.REJECTED
    assert out.reason is RejectReason.LATITUDE_OUT_OF_RANGE
    reg.ingest(v.gpi(lat=-950_000_000), 0.7)
    after = reg.state(V1, 0.7)
    assert before is not None and after is not None
    assert after.lat_deg == before.lat_deg and after.time_s == 0.0
    assert reg.rejection_counts(V1) == {RejectReason.LATITUDE_OUT_OF_RANGE: 2}
    assert reg.rejection_counts()[RejectReason.LATITUDE_OUT_OF_RANGE] == 2


def test_absurd_covariance_is_rejected_and_previous_sample_kept() -> None:
    reg, v = registry(), Vehicle()
    good = [[4.0, 0.0, 0.0], [0.0, 9.0, 0.0], [0.0, 0.0, 16.0]]
    reg.ingest(v.gpi(), 0.0)
    reg.ingest(v.cov(good), 0.1)
    out = reg.ingest(v.cov([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), 0.2)
    assert out.reason is RejectReason.COVARIANCE_NOT_PSD
    s = reg.state(V1, 0.2)
    assert s is not None and s.cov_source is CovarianceSource.GLOBAL_POSITION_INT_COV
    assert np.allclose(np.diag(s.cov_enu_m2), [9.0, 4.0, 16.0], rtol=1e-6)
    assert reg.rejection_counts(V1) == {RejectReason.COVARIANCE_NOT_PSD: 1}


def test_non_vehicle_components_are_ignored() -> None:
    reg = registry()
    gcs = Vehicle(sysid=255, compid=190)
    out = reg.ingest(gcs.heartbeat(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID), 0.0)
    assert out.status is IngestStatus.IGNORED
    assert reg.ingest(gcs.gpi(), 0.1).status is IngestStatus.IGNORED
    assert reg.keys() == [] and reg.state(VehicleKey(255, 190), 0.1) is None


def test_unused_messages_are_ignored() -> None:
    reg, v = registry(), Vehicle()
    out = reg.ingest(v(mavlink2.MAVLink_attitude_message(0, 0.1, 0.2, 0.3, 0, 0, 0)), 0.0)
    assert out.status is IngestStatus.IGNORED


def test_two_heartbeat_identities_on_one_sysid_are_flagged_then_clear() -> None:
    reg = registry(conflict_window_s=10.0)
    copter = Vehicle(sysid=7)
    plane = Vehicle(sysid=7)
    reg.ingest(copter.heartbeat(), 0.0)
    reg.ingest(copter.gpi(), 0.0)
    assert reg.conflict(7, 0.5) is None
    reg.ingest(plane.heartbeat(mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_PX4), 1.0)
    c = reg.conflict(7, 1.0)
    assert c is not None and c.kind is ConflictKind.HEARTBEAT_IDENTITY and c.sysid == 7
    s = reg.state(VehicleKey(7, 1), 1.0)
    assert s is not None and s.sysid_conflict is not None
    kinds = [e.kind for e in reg.drain_events()]
    assert kinds.count(RegistryEventKind.SYSID_CONFLICT) == 1
    # Only the copter from now on: the conflict expires one window after the last evidence.
    for t in np.arange(2.0, 25.0, 1.0):
        reg.ingest(copter.heartbeat(), float(t))
    assert reg.conflict(7, 24.0) is None


def test_positions_jumping_back_and_forth_flag_a_shared_sysid() -> None:
    reg = registry(jump_count_for_conflict=3)
    a, b = Vehicle(sysid=3), Vehicle(sysid=3)
    reg.ingest(a.gpi(), 0.0)
    far = LAT_E7 + 450_000  # ~5 km north
    outcomes = []
    for k in range(1, 7):
        t = 0.1 * k
        src, lat = (b, far) if k % 2 else (a, LAT_E7)
        outcomes.append(reg.ingest(src.gpi(t_ms=1000 + 100 * k, lat=lat), t))
    assert [o.status for o in outcomes[::2]] == [IngestStatus.REJECTED] * 3
    assert all(o.reason is RejectReason.POSITION_JUMP for o in outcomes[::2])
    s = reg.state(VehicleKey(3, 1), 0.6)
    assert s is not None and s.lat_deg == pytest.approx(47.397742)  # stayed with the first
    c = reg.conflict(3, 0.6)
    assert c is not None and c.kind is ConflictKind.POSITION_JUMPS
    assert reg.rejection_counts(VehicleKey(3, 1))[RejectReason.POSITION_JUMP] == 3


def test_a_real_relocation_is_accepted_on_the_second_agreeing_fix() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(), 0.0)
    far = LAT_E7 + 450_000
    first = reg.ingest(v.gpi(t_ms=1100, lat=far), 0.1)
    second = reg.ingest(v.gpi(t_ms=1200, lat=far + 10), 0.2)
    assert first.status is IngestStatus.REJECTED and second.status is IngestStatus.ACCEPTED
    s = reg.state(V1, 0.2)
    assert s is not None and s.lat_deg == pytest.approx(far / 1e7)
    assert reg.conflict(1, 0.2) is None


def test_fast_but_plausible_motion_is_not_a_jump() -> None:
    reg, v = registry(max_speed_m_s=150.0), Vehicle()
    reg.ingest(v.gpi(), 0.0)
    # 1.2 km in 10 s = 120 m/s: a fast plane, not a jump.
    out = reg.ingest(v.gpi(t_ms=11_000, lat=LAT_E7 + 108_000), 10.0)
    assert out.status is IngestStatus.ACCEPTED


def test_reboot_and_appearance_events() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(t_ms=600_000), 0.0)
    reg.ingest(v.gpi(t_ms=601_000), 1.0)
    reg.ingest(v.gpi(t_ms=500), 2.0)
    events = reg.drain_events()
    assert [e.kind for e in events] == [
        RegistryEventKind.VEHICLE_APPEARED,
        RegistryEventKind.VEHICLE_REBOOTED,
    ]
    assert events[1].time_s == 2.0 and "601000" in events[1].detail
    assert reg.drain_events() == []


def test_mission_progress_and_heartbeat_surface_in_state() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.heartbeat(), 0.0)
    reg.ingest(v(mavlink2.MAVLink_mission_current_message(seq=2, total=4)), 0.0)
    reg.ingest(v(mavlink2.MAVLink_mission_item_reached_message(seq=1)), 0.0)
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.heartbeat is not None and s.heartbeat.is_ardupilot
    assert s.mission_current is not None and s.mission_current.seq == 2
    assert s.last_reached_seq == 1


def test_without_a_frame_there_is_no_enu_position_until_one_is_set() -> None:
    reg, v = VehicleRegistry(RegistryConfig()), Vehicle()
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.position_enu_m is None
    reg.set_frame(HOME)
    s = reg.state(V1, 0.0)
    assert s is not None and s.position_enu_m is not None
    assert np.allclose(s.position_enu_m, [0.0, 0.0, 10.0], atol=1e-3)


def test_time_must_not_go_backwards() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(), 5.0)
    with pytest.raises(InputError, match="backwards"):
        reg.ingest(v.gpi(), 4.0)


@pytest.mark.parametrize(
    "bad", [{"freshness_s": 0.0}, {"user_range_error_m": -1.0}, {"max_speed_m_s": math.inf}]
)
def test_config_is_validated(bad: dict[str, Any]) -> None:
    with pytest.raises(InputError, match=f"RegistryConfig.{next(iter(bad))}"):
        RegistryConfig(**bad)


def test_many_vehicles_are_kept_apart() -> None:
    reg = registry()
    for sysid in range(1, 21):
        veh = Vehicle(sysid=sysid)
        reg.ingest(veh.gpi(lat=LAT_E7 + 100 * sysid), 0.0)
        if sysid % 2:
            reg.ingest(veh.gps(), 0.0)
    states = reg.states(0.0)
    assert list(states) == [VehicleKey(s, 1) for s in range(1, 21)]
    for key, s in states.items():
        expected = (
            CovarianceSource.GPS_RAW_INT_ACCURACY if key.sysid % 2 else CovarianceSource.DEFAULT
        )
        assert s.cov_source is expected
        assert s.lat_deg == pytest.approx((LAT_E7 + 100 * key.sysid) / 1e7)


def test_two_jumps_that_disagree_are_both_held_back() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(), 0.0)
    north = reg.ingest(v.gpi(t_ms=1100, lat=LAT_E7 + 450_000), 0.1)  # 5 km north
    south = reg.ingest(v.gpi(t_ms=1200, lat=LAT_E7 - 450_000), 0.2)  # 10 km from that one
    assert north.status is IngestStatus.REJECTED and south.status is IngestStatus.REJECTED
    s = reg.state(V1, 0.2)
    assert s is not None and s.lat_deg == pytest.approx(LAT_E7 / 1e7) and s.time_s == 0.0


# --- PX4's ODOMETRY covariance -----------------------------------------------------------------


def test_px4_odometry_variances_with_nan_correlations_outrank_gps_accuracy() -> None:
    """PX4 SITL: ODOMETRY variances 0.041 m^2 (NaN elsewhere), GPS_RAW_INT h_acc 0.9 m."""
    reg, v = registry(), Vehicle()
    px4 = mavlink2.MAV_AUTOPILOT_PX4
    assert reg.ingest(v.heartbeat(autopilot=px4), 0.0).status is IngestStatus.ACCEPTED
    assert reg.ingest(v.gps(h_acc=900, v_acc=1400), 0.0).status is IngestStatus.ACCEPTED
    assert reg.ingest(v.px4_odometry(0.041, 0.041, 0.09), 0.0).status is IngestStatus.ACCEPTED
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.cov_source is CovarianceSource.ODOMETRY
    # NED variances (0.041, 0.041, 0.09) on ENU axes: east/north swap, no correlations.
    np.testing.assert_allclose(
        s.cov_local_enu_m2, np.diag([0.041, 0.041, 0.09]), rtol=1e-6, atol=1e-12
    )
    np.testing.assert_allclose(s.cov_enu_m2, np.diag([0.041, 0.041, 0.09]), rtol=1e-5, atol=1e-7)
    assert reg.rejection_counts(V1) == {}


def test_px4_odometry_with_a_nan_variance_gives_way_to_gps_accuracy() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gps(h_acc=900, v_acc=1400), 0.0)
    assert reg.ingest(v.px4_odometry(0.041, NAN, 0.09), 0.0).status is IngestStatus.ACCEPTED
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.cov_source is CovarianceSource.GPS_RAW_INT_ACCURACY
    assert np.allclose(np.diag(s.cov_local_enu_m2), [0.81, 0.81, 1.96])


# --- no fix, no allocation -----------------------------------------------------------------------


def test_ardupilot_before_gps_lock_has_no_state_and_says_why() -> None:
    """ArduCopter boot: GPS_RAW_INT fix_type 1 at (0, 0), GLOBAL_POSITION_INT at (0, 0); then a
    fix, still (0, 0) until the EKF has its origin; then the real place, accepted at once."""
    reg, v = registry(), Vehicle()
    reg.ingest(v.heartbeat(), 0.0)
    assert reg.fix_problem(V1) == "no GLOBAL_POSITION_INT yet"
    reg.ingest(v.gps(fix_type=1, lat=0, lon=0, h_acc=0, v_acc=0), 0.1)
    out = reg.ingest(v.gpi(t_ms=5_000, lat=0, lon=0), 0.2)
    assert out.status is IngestStatus.REJECTED and out.reason is RejectReason.NO_POSITION
    assert reg.state(V1, 0.2) is None and reg.states(0.2) == {}
    assert reg.fix_problem(V1) == (
        "no 3-D fix (GPS_RAW_INT fix_type 1); position (0, 0): estimator has no origin yet"
    )
    reg.ingest(v.gps(t_us=20_000_000, fix_type=3), 20.0)
    reg.ingest(v.gpi(t_ms=20_100, lat=0, lon=0), 20.1)
    assert reg.state(V1, 20.1) is None
    assert reg.fix_problem(V1) == "position (0, 0): estimator has no origin yet"
    reg.ingest(v.gps(t_us=24_900_000, fix_type=3), 24.9)
    out = reg.ingest(v.gpi(t_ms=25_000), 25.0)
    assert out.status is IngestStatus.ACCEPTED
    s = reg.state(V1, 25.0)
    assert s is not None and s.position_enu_m is not None and reg.fix_problem(V1) is None
    assert np.allclose(s.position_enu_m, [0.0, 0.0, 10.0], atol=1e-3)
    assert s.cov_source is CovarianceSource.GPS_RAW_INT_ACCURACY
    assert reg.rejection_counts(V1) == {RejectReason.NO_POSITION: 2}  # and no POSITION_JUMP


@pytest.mark.parametrize("fix_type", [0, 1, 2])
def test_without_a_3d_fix_positions_are_held_but_not_handed_out(fix_type: int) -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gps(fix_type=fix_type), 0.0)
    assert reg.ingest(v.gpi(), 0.0).status is IngestStatus.ACCEPTED
    assert reg.state(V1, 0.0) is None and reg.states(0.0) == {}
    assert reg.fix_problem(V1) == f"no 3-D fix (GPS_RAW_INT fix_type {fix_type})"


def test_fix_type_1_to_3_the_first_position_after_the_fix_is_accepted_not_a_jump() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gps(t_us=1_000_000, fix_type=1), 1.0)
    # Without a fix the estimator's idea of the place is 5 km off: held, never handed out.
    assert reg.ingest(v.gpi(t_ms=1_000, lat=LAT_E7 + 450_000), 1.0).status is IngestStatus.ACCEPTED
    assert reg.state(V1, 1.0) is None
    reg.ingest(v.gps(t_us=2_000_000, fix_type=3), 2.0)
    # The fix came, but the position held is from before it.
    assert reg.state(V1, 2.0) is None
    assert reg.fix_problem(V1) == "no GLOBAL_POSITION_INT since the 3-D fix yet"
    out = reg.ingest(v.gpi(t_ms=2_100), 2.1)
    assert out.status is IngestStatus.ACCEPTED  # not a POSITION_JUMP from the pre-fix place
    s = reg.state(V1, 2.1)
    assert s is not None and s.lat_deg == pytest.approx(LAT_E7 / 1e7) and s.time_s == 2.1
    assert reg.fix_problem(V1) is None and reg.rejection_counts(V1) == {}
    # From now on jumps are caught again.
    jump = reg.ingest(v.gpi(t_ms=2_200, lat=LAT_E7 + 450_000), 2.2)
    assert jump.reason is RejectReason.POSITION_JUMP


def test_losing_the_fix_withdraws_the_state_until_the_fix_and_a_position_return() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gps(t_us=1_000_000), 1.0)
    reg.ingest(v.gpi(t_ms=1_000), 1.0)
    assert reg.state(V1, 1.0) is not None
    reg.ingest(v.gps(t_us=2_000_000, fix_type=1), 2.0)
    assert reg.state(V1, 2.0) is None
    assert reg.fix_problem(V1) == "no 3-D fix (GPS_RAW_INT fix_type 1)"
    reg.ingest(v.gps(t_us=3_000_000, fix_type=6), 3.0)  # RTK fixed counts as a 3-D fix
    assert reg.state(V1, 3.0) is not None  # the position held was taken with a fix


def test_a_vehicle_without_gps_raw_int_works_on_global_position_int_alone() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.heartbeat(), 0.0)
    reg.ingest(v.gpi(), 0.0)
    s = reg.state(V1, 0.0)
    assert s is not None and s.position_enu_m is not None
    assert reg.fix_problem(V1) is None
    assert reg.fix_problem(VehicleKey(9, 1)) is None  # never heard


def test_position_0_0_after_a_fix_withdraws_the_state_and_a_late_one_does_not() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.heartbeat(), 0.0)
    reg.ingest(v.gpi(t_ms=600_000), 0.0)
    assert reg.state(V1, 0.0) is not None  # now cached
    late = reg.ingest(v.gpi(t_ms=599_500, lat=0, lon=0), 0.1)  # reordered, from before the fix
    assert late.reason is RejectReason.NO_POSITION
    assert reg.state(V1, 0.1) is not None and reg.fix_problem(V1) is None
    # After a reboot the estimator has no origin again: no position until it has one.
    reg.ingest(v.gpi(t_ms=3_000, lat=0, lon=0), 1.0)
    assert reg.state(V1, 1.0) is None
    assert reg.fix_problem(V1) == "position (0, 0): estimator has no origin yet"
    # The first real position is accepted wherever it is (here 5 km away), not held as a jump.
    out = reg.ingest(v.gpi(t_ms=30_000, lat=LAT_E7 + 450_000), 30.0)
    assert out.status is IngestStatus.ACCEPTED
    s = reg.state(V1, 30.0)
    assert s is not None and s.lat_deg == pytest.approx((LAT_E7 + 450_000) / 1e7)
    assert reg.rejection_counts(V1) == {RejectReason.NO_POSITION: 2}


# --- a covariance belongs to the run of positions it came in ------------------------------------


def test_px4_fusing_its_gps_is_not_paired_with_the_odometry_from_before() -> None:
    """PX4 v1.15.2 SITL boot (``tests/data/transcripts/px4-boot.json``): ODOMETRY says 136 m
    while EKF2 waits to fuse, the first GLOBAL_POSITION_INT comes once it has, and the next
    ODOMETRY says 0.31 m. Until then the position is the receiver's (h_acc 0.9 m), not 136 m."""
    reg, v = registry(freshness_s=5.0), Vehicle()
    reg.ingest(v.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4), 0.0)
    reg.ingest(v.gps(h_acc=900, v_acc=1780, t_us=30_000_000), 30.9)
    reg.ingest(v.px4_odometry(18438.8, 18438.8, 2000.0, t_us=31_000_000), 31.0)
    reg.ingest(v.gpi(t_ms=34_328), 34.977)
    s = reg.state(V1, 34.977)
    assert s is not None and s.cov_source is CovarianceSource.GPS_RAW_INT_ACCURACY
    assert np.allclose(np.diag(s.cov_local_enu_m2)[:2], [0.81, 0.81])
    reg.ingest(v.px4_odometry(0.0961, 0.0961, 0.2, t_us=36_000_000), 36.035)
    s = reg.state(V1, 36.035)
    assert s is not None and s.cov_source is CovarianceSource.ODOMETRY
    assert np.allclose(np.diag(s.cov_local_enu_m2)[:2], [0.0961, 0.0961])


def test_an_odometry_during_the_run_is_paired_however_the_positions_interleave() -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(t_ms=1000), 0.0)
    reg.ingest(v.px4_odometry(0.04, 0.04, 0.09, t_us=1_050_000), 0.05)
    reg.ingest(v.gpi(t_ms=1100), 0.1)
    s = reg.state(V1, 0.1)
    assert s is not None and s.cov_source is CovarianceSource.ODOMETRY


@pytest.mark.parametrize("restart", ["reboot", "no fix", "estimator reset"])
def test_a_new_run_of_positions_drops_the_estimators_covariance_from_before(restart: str) -> None:
    reg, v = registry(), Vehicle()
    reg.ingest(v.gpi(t_ms=600_000), 0.0)
    reg.ingest(v.px4_odometry(0.04, 0.04, 0.09, t_us=600_000_000), 0.1)
    assert reg.state(V1, 0.1).cov_source is CovarianceSource.ODOMETRY  # type: ignore[union-attr]
    if restart == "reboot":
        reg.ingest(v.gpi(t_ms=500), 0.5)
    elif restart == "no fix":
        reg.ingest(v.gps(fix_type=1, t_us=600_300_000), 0.3)
        assert reg.state(V1, 0.3) is None
        reg.ingest(v.gps(t_us=600_400_000), 0.4)
        reg.ingest(v.gpi(t_ms=600_500), 0.5)
    else:
        far = LAT_E7 + 450_000
        reg.ingest(v.gpi(t_ms=600_400, lat=far), 0.4)
        reg.ingest(v.gpi(t_ms=600_500, lat=far + 10), 0.5)
    s = reg.state(V1, 0.5)
    assert s is not None and s.cov_source is not CovarianceSource.ODOMETRY
