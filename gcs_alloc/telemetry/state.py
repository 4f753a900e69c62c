"""Per-vehicle state values and the choice of a position covariance from what a vehicle sends.

What this is for: the value types the registry hands out (:class:`VehicleState`, the
:class:`VehicleKey`, the :class:`CovarianceSource` actually used), the :class:`RegistryConfig`, and
the pure rule :func:`select_covariance` that turns the latest sample of every source into one 3x3
ENU covariance in m^2.

What it must not do: keep mutable state (``registry`` does), read clocks, or decode wire integers.

Source order (best first), each used only if *fresh*, i.e. it arrived within
``RegistryConfig.freshness_s`` of the position fix it is paired with (so a vehicle that stops
sending GLOBAL_POSITION_INT_COV falls back to the next source while its positions keep coming):

1. GLOBAL_POSITION_INT_COV position block (m^2, lat/lon/alt = north/east/up axes: an assumption,
   see ``codec``); a NaN first element means "not sent".
2. ODOMETRY pose covariance, position block, when ``frame_id`` is MAV_FRAME_LOCAL_NED (or
   LOCAL_ENU); other frames (FRD/FLU follow the vehicle's heading) are not used. PX4 (EKF2, frame
   LOCAL_NED) sends the variances and NaN for every covariance: the codec reads those as 0
   (unknown correlations), so PX4's estimator variances are used, not its GPS accuracy.
3. GPS_RAW_INT ``h_acc``/``v_acc``, 1 sigma: variance h_acc^2 on east *and* on north (the
   receiver's horizontal figure taken per axis: conservative, since receivers do not say whether
   it is per axis or radial), v_acc^2 up.
4. ESTIMATOR_STATUS ``pos_horiz_accuracy``/``pos_vert_accuracy``, 1 sigma. PX4's EKF2 computes
   the horizontal one as sqrt(P_nn + P_ee) (a radial RMS), so east and north get half its square
   each; the vertical one squared is the up variance.
5. GPS_RAW_INT HDOP/VDOP times ``user_range_error_m`` (UERE). By definition HDOP^2 UERE^2 is the
   *sum* of the east and north variances, so each gets half; VDOP^2 UERE^2 is the up variance.
6. ``default_horizontal_sigma_m``/``default_vertical_sigma_m``.

A source that gives a horizontal but no vertical figure takes the default vertical sigma.
EKF_STATUS_REPORT "variances" are innovation test ratios (unitless) and are never a source.
Horizontal-only sources are taken as isotropic per axis (no cross terms): conservative and what the
numbers mean in practice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import Any, Final, Generic, NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.errors import InputError
from gcs_alloc.geo import cov_ned_to_enu, cov_neu_to_enu
from gcs_alloc.mavlink_vocab import MavFrame
from gcs_alloc.telemetry.codec import (
    EstimatorStatus,
    GlobalPositionCov,
    GpsRaw,
    Heartbeat,
    MissionCurrent,
    Odometry,
)

__all__ = [
    "COVARIANCE_SOURCE_ORDER",
    "ConflictKind",
    "CovarianceSource",
    "RegistryConfig",
    "Sample",
    "SourceSamples",
    "SysidConflict",
    "VehicleKey",
    "VehicleState",
    "select_covariance",
]


_T = TypeVar("_T")


class VehicleKey(NamedTuple):
    """A vehicle is one (system id, component id) pair."""

    sysid: int
    compid: int

    def __str__(self) -> str:
        return f"{self.sysid}/{self.compid}"


class CovarianceSource(StrEnum):
    """Where a vehicle's position covariance came from. Values appear in logs: keep them stable."""

    GLOBAL_POSITION_INT_COV = "global_position_int_cov"
    ODOMETRY = "odometry"
    GPS_RAW_INT_ACCURACY = "gps_raw_int_accuracy"
    ESTIMATOR_STATUS = "estimator_status"
    GPS_RAW_INT_DOP = "gps_raw_int_dop"
    DEFAULT = "default"


COVARIANCE_SOURCE_ORDER: Final = tuple(CovarianceSource)
"""Best first; :func:`select_covariance` takes the first fresh one."""


class ConflictKind(StrEnum):
    """Evidence that two vehicles use one system id."""

    HEARTBEAT_IDENTITY = "heartbeat_identity"
    POSITION_JUMPS = "position_jumps"


@dataclass(frozen=True, slots=True, kw_only=True)
class SysidConflict:
    """Two vehicles appear to share ``sysid``; active while evidence keeps arriving."""

    sysid: int
    kind: ConflictKind
    detail: str
    first_evidence_s: float
    last_evidence_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class RegistryConfig:
    """Settings of the vehicle registry; every field has units in its name.

    Parameters
    ----------
    freshness_s
        A covariance sample counts as sent only if it arrived within this many seconds of the
        position fix it is paired with.
    user_range_error_m
        GPS user-range error (1 sigma) multiplied by HDOP/VDOP for the DOP source.
    default_horizontal_sigma_m, default_vertical_sigma_m
        1-sigma uncertainty used when nothing better is sent (and vertical when a source is
        horizontal only).
    max_speed_m_s
        A position implying more speed than this from the last accepted one is a jump ...
    jump_min_distance_m
        ... if it is also at least this far away.
    jump_count_for_conflict, conflict_window_s
        This many jumps within the window flag a shared system id; a conflict clears after a
        window without new evidence (also for contradicting HEARTBEATs).
    reboot_backstep_ms
        GLOBAL_POSITION_INT.time_boot_ms going back by more than this means the vehicle rebooted.
    """

    freshness_s: float = 3.0
    user_range_error_m: float = 5.0
    default_horizontal_sigma_m: float = 10.0
    default_vertical_sigma_m: float = 15.0
    max_speed_m_s: float = 150.0
    jump_min_distance_m: float = 1000.0
    jump_count_for_conflict: int = 3
    conflict_window_s: float = 30.0
    reboot_backstep_ms: int = 2000

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"RegistryConfig.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise InputError(
                    f"RegistryConfig.{f.name}: expected a finite number > 0, got {value!r}"
                )


@dataclass(frozen=True, slots=True, kw_only=True)
class Sample(Generic[_T]):
    """A decoded message and its arrival time (monotonic seconds)."""

    value: _T
    time_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class SourceSamples:
    """The latest usable sample of each covariance source (``None`` = never sent)."""

    global_position_cov: Sample[GlobalPositionCov] | None = None
    odometry: Sample[Odometry] | None = None
    gps_raw: Sample[GpsRaw] | None = None
    estimator_status: Sample[EstimatorStatus] | None = None


def _diag(horizontal_sigma_m: float, vertical_sigma_m: float) -> NDArray[np.float64]:
    h2 = horizontal_sigma_m * horizontal_sigma_m
    return np.diag([h2, h2, vertical_sigma_m * vertical_sigma_m])


def _fresh(sample: Sample[Any] | None, ref_time_s: float, freshness_s: float) -> bool:
    return sample is not None and abs(ref_time_s - sample.time_s) <= freshness_s


def select_covariance(
    samples: SourceSamples, *, ref_time_s: float, config: RegistryConfig
) -> tuple[NDArray[np.float64], CovarianceSource, float]:
    """Choose the best fresh covariance source for a position fix at ``ref_time_s``.

    Parameters
    ----------
    samples
        The latest sample of each source.
    ref_time_s
        Arrival time (monotonic s) of the position fix the covariance is paired with.
    config
        Freshness, UERE and defaults.

    Returns
    -------
    cov_enu_m2 : numpy.ndarray, shape (3, 3)
        Covariance in m^2 on the ENU axes at the vehicle.
    source : CovarianceSource
        The source used.
    source_time_s : float
        Arrival time of the sample used (``ref_time_s`` for the default).
    """
    fresh_s = config.freshness_s
    default_v = config.default_vertical_sigma_m

    s_cov = samples.global_position_cov
    if s_cov is not None and _fresh(s_cov, ref_time_s, fresh_s):
        c_neu = s_cov.value.pos_cov_neu_m2
        if c_neu is not None:
            return cov_neu_to_enu(c_neu), CovarianceSource.GLOBAL_POSITION_INT_COV, s_cov.time_s

    s_odo = samples.odometry
    if s_odo is not None and _fresh(s_odo, ref_time_s, fresh_s):
        c = s_odo.value.pos_cov_m2
        if c is not None and s_odo.value.frame_id == MavFrame.LOCAL_NED:
            return cov_ned_to_enu(c), CovarianceSource.ODOMETRY, s_odo.time_s
        if c is not None and s_odo.value.frame_id == MavFrame.LOCAL_ENU:
            return np.array(c, dtype=np.float64), CovarianceSource.ODOMETRY, s_odo.time_s

    s_gps = samples.gps_raw
    gps_fresh = s_gps is not None and _fresh(s_gps, ref_time_s, fresh_s)
    if s_gps is not None and gps_fresh and s_gps.value.h_acc_m is not None:
        v = s_gps.value.v_acc_m if s_gps.value.v_acc_m is not None else default_v
        return _diag(s_gps.value.h_acc_m, v), CovarianceSource.GPS_RAW_INT_ACCURACY, s_gps.time_s

    s_est = samples.estimator_status
    if s_est is not None and _fresh(s_est, ref_time_s, fresh_s):
        h_drms = s_est.value.pos_horiz_accuracy_m
        if h_drms is not None:
            vv = s_est.value.pos_vert_accuracy_m
            v = vv if vv is not None else default_v
            h = h_drms / math.sqrt(2.0)
            return _diag(h, v), CovarianceSource.ESTIMATOR_STATUS, s_est.time_s

    if s_gps is not None and gps_fresh and s_gps.value.hdop is not None:
        uere = config.user_range_error_m
        h = s_gps.value.hdop * uere / math.sqrt(2.0)
        v = s_gps.value.vdop * uere if s_gps.value.vdop is not None else default_v
        return _diag(h, v), CovarianceSource.GPS_RAW_INT_DOP, s_gps.time_s

    return (
        _diag(config.default_horizontal_sigma_m, default_v),
        CovarianceSource.DEFAULT,
        ref_time_s,
    )


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class VehicleState:
    """The latest accepted state of one vehicle, as of its last position fix.

    Arrays are read-only copies (so the value is immutable; ``eq=False`` because arrays do not
    compare to one bool). ``time_s`` is the *arrival* time of the GLOBAL_POSITION_INT behind it
    (monotonic seconds, the registry's clock); the vehicle's ``time_boot_ms`` is kept for logs.

    Attributes
    ----------
    position_enu_m : numpy.ndarray (3,) or None
        East, north, up in the registry's local frame, metres (``None`` until a frame is set).
    velocity_enu_m_s : numpy.ndarray (3,)
        On the frame's ENU axes (on the ENU axes at the vehicle while there is no frame).
    cov_enu_m2 : numpy.ndarray (3, 3)
        Position covariance on the same axes, m^2, from ``cov_source``.
    cov_local_enu_m2 : numpy.ndarray (3, 3)
        The same covariance on the ENU axes of the tangent plane at the vehicle's own position:
        what ``foxglove.LocationFix.position_covariance`` wants.
    """

    key: VehicleKey
    time_s: float
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    heading_deg: float | None
    position_enu_m: NDArray[np.float64] | None
    velocity_enu_m_s: NDArray[np.float64]
    cov_enu_m2: NDArray[np.float64]
    cov_local_enu_m2: NDArray[np.float64]
    cov_source: CovarianceSource
    cov_time_s: float
    heartbeat: Heartbeat | None
    heartbeat_time_s: float | None
    mission_current: MissionCurrent | None
    last_reached_seq: int | None
    sysid_conflict: SysidConflict | None

    def __post_init__(self) -> None:
        if self.position_enu_m is not None:
            object.__setattr__(self, "position_enu_m", _readonly(self.position_enu_m))
        object.__setattr__(self, "velocity_enu_m_s", _readonly(self.velocity_enu_m_s))
        object.__setattr__(self, "cov_enu_m2", _readonly(self.cov_enu_m2))
        object.__setattr__(self, "cov_local_enu_m2", _readonly(self.cov_local_enu_m2))

    @property
    def sysid(self) -> int:
        """MAVLink system id."""
        return self.key.sysid

    @property
    def compid(self) -> int:
        """MAVLink component id."""
        return self.key.compid
