"""The one place where MAVLink wire integers become values with units.

What this is for: :func:`decode` takes a message parsed by pymavlink's generated codec and returns
a small frozen value (``lat_deg``, ``alt_msl_m``, ``h_acc_m`` ...) or ``None`` for a message the
telemetry layer does not use. Absurd content (a latitude beyond +-90, a NaN / negative / enormous /
non-positive-semidefinite covariance) raises :class:`TelemetryRejected` naming the message, the
field and a :class:`RejectReason`; callers count those and keep their last good state.

What it must not do: choose between covariance sources, rotate frames, keep state, read clocks, or
open sockets. Nothing else in gcs-alloc scales by 1e7.

Unit and meaning notes (common.xml, checked against pymavlink 2.4.50):

* GLOBAL_POSITION_INT (#33): lat/lon degE7; ``alt`` (MSL) and ``relative_alt`` mm; vx/vy/vz cm/s on
  north/east/down axes; ``hdg`` cdeg, UINT16_MAX = unknown.
* GLOBAL_POSITION_INT_COV (#63): ``covariance`` float[36], row-major 6x6 over (lat, lon, alt, vx,
  vy, vz); NaN in the first element = unknown. The spec gives no units and calls the position frame
  "GPS-frame (right-handed, Z-up)". **Assumption**: the position block is in m^2 on local
  (north, east, up) axes, i.e. the lat/lon/alt order, which is what senders put there in practice.
  Only that 3x3 block is kept (:attr:`GlobalPositionCov.pos_cov_neu_m2`).
* GPS_RAW_INT (#24): ``eph``/``epv`` are HDOP/VDOP x 100, unitless, UINT16_MAX = unknown (not
  metres!). The MAVLink 2 extensions ``h_acc``/``v_acc`` are 1-sigma in mm, 0 = unknown. Without a
  3D fix the accuracy fields are meaningless and decode as ``None``.
* ODOMETRY (#331): ``pose_covariance`` float[21] = upper triangle, row-major, of the 6x6 over
  (x, y, z, roll, pitch, yaw) in ``frame_id``'s axes (m^2); NaN first = unknown. Only the 3x3
  position block is kept: indices 0, 6, 11 are the x, y, z variances, 1, 2, 7 the xy, xz, yz
  covariances. PX4 v1.15.2 (``src/modules/mavlink/streams/ODOMETRY.hpp``) fills every element with
  NaN, then writes only the six variances EKF2 publishes (0, 6, 11 position; 15, 18, 20 attitude),
  with ``frame_id`` MAV_FRAME_LOCAL_NED (EKF2's ``PublishOdometry`` always sets pose frame NED; the
  stream would say LOCAL_FRD for an FRD pose frame, which EKF2 never uses). So: a NaN *covariance*
  (1, 2, 7) means "correlation unknown" and is read as 0 (the variances alone, axes taken as
  independent); a NaN *variance* (0, 6 or 11) means the block is unknown (``None``). +-inf anywhere
  in the block, a negative variance, or a block that is not positive semi-definite once the
  unknowns are 0, is refused (the detail says which elements were NaN).
* ESTIMATOR_STATUS (#230): ``pos_horiz_accuracy``/``pos_vert_accuracy`` in m, 1 sigma (PX4: the
  horizontal one is sqrt(P_nn + P_ee)); 0, NaN or +inf (PX4 without a global origin) is read as
  "not given". The ``*_ratio`` fields are innovation test ratios, unitless.
* EKF_STATUS_REPORT (#193, ArduPilot): its "variances" are innovation test ratios, unitless; they
  decode to ``*_test_ratio`` fields so nobody mistakes them for m^2.
* SYS_STATUS (#1): ``voltage_battery`` mV (UINT16_MAX = unknown), ``current_battery`` cA (-1 =
  unknown), ``battery_remaining`` % (-1 = unknown); the sensor bitmasks as sent. Decoded for the
  log and the operator only: nothing about the allocation depends on it.
* BATTERY_STATUS (#147): ``voltages`` mV per cell (UINT16_MAX = no cell; ArduPilot and PX4 SITL
  put the pack's voltage in the first and leave the rest UINT16_MAX: the pack is the sum of the
  cells given), ``current_battery`` cA (-1 = not measured; PX4 SIH sends -100, i.e. -1 A: read
  as not measured too), ``current_consumed`` mAh and ``energy_consumed`` hJ (-1 = unknown),
  ``battery_remaining`` % (-1 = unknown), ``time_remaining`` s (0 = unknown). Its percentage is
  what the energy model learns from when a vehicle sends it (SYS_STATUS's otherwise).
* An all-zero covariance block is read as "not given" (senders zero-fill what they do not know), not
  as perfect knowledge.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Final, TypeAlias

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.errors import GcsAllocError
from gcs_alloc.mavlink_vocab import GpsFixType, MavAutopilot, MavModeFlag, MavType, MissionState

__all__ = [
    "DECODED_MESSAGE_NAMES",
    "MAX_ABS_ALTITUDE_M",
    "MAX_POSITION_SIGMA_M",
    "MAX_POSITION_VARIANCE_M2",
    "UINT16_MAX",
    "Decoded",
    "EkfStatusReport",
    "EstimatorStatus",
    "GlobalPosition",
    "GlobalPositionCov",
    "GpsRaw",
    "Heartbeat",
    "Mat3",
    "MissionCurrent",
    "MissionItemReached",
    "Odometry",
    "RejectReason",
    "SysStatus",
    "TelemetryRejected",
    "Vec3",
    "check_position_covariance",
    "decode",
]

Vec3: TypeAlias = tuple[float, float, float]
Mat3: TypeAlias = tuple[Vec3, Vec3, Vec3]

UINT16_MAX: Final = 0xFFFF

MAX_ABS_ALTITUDE_M: Final = 50_000.0
"""An altitude beyond +-50 km is not a drone's."""

MAX_POSITION_SIGMA_M: Final = 10_000.0
"""A 1-sigma position uncertainty beyond 10 km carries no information for allocation."""

MAX_POSITION_VARIANCE_M2: Final = MAX_POSITION_SIGMA_M**2

_SYM_REL_TOL: Final = 1e-5  # float32 on the wire: ~7 significant digits
_PSD_REL_TOL: Final = 1e-6

# MAV_TYPE values that are never a vehicle taking part in allocation.
_NON_VEHICLE_TYPES: Final = frozenset(
    {
        MavType.ANTENNA_TRACKER,
        MavType.GCS,
        MavType.ONBOARD_CONTROLLER,
        MavType.GIMBAL,
        MavType.ADSB,
        MavType.CAMERA,
        MavType.CHARGING_STATION,
        MavType.FLARM,
        MavType.SERVO,
        MavType.ODID,
        MavType.BATTERY,
        MavType.PARACHUTE,
        MavType.LOG,
        MavType.OSD,
        MavType.IMU,
        MavType.GPS,
        MavType.WINCH,
        MavType.ILLUMINATOR,
        MavType.GRIPPER,
    }
)


class RejectReason(StrEnum):
    """Why a message's content was refused. Values are stable: they appear in logs and counters."""

    BAD_DATA = "bad_data"
    LATITUDE_OUT_OF_RANGE = "latitude_out_of_range"
    LONGITUDE_OUT_OF_RANGE = "longitude_out_of_range"
    ALTITUDE_OUT_OF_RANGE = "altitude_out_of_range"
    NO_POSITION = "no_position"
    HEADING_OUT_OF_RANGE = "heading_out_of_range"
    VALUE_NOT_FINITE = "value_not_finite"
    COVARIANCE_NOT_FINITE = "covariance_not_finite"
    COVARIANCE_NEGATIVE_VARIANCE = "covariance_negative_variance"
    COVARIANCE_TOO_LARGE = "covariance_too_large"
    COVARIANCE_NOT_SYMMETRIC = "covariance_not_symmetric"
    COVARIANCE_NOT_PSD = "covariance_not_psd"
    ACCURACY_NEGATIVE = "accuracy_negative"
    ACCURACY_TOO_LARGE = "accuracy_too_large"
    POSITION_JUMP = "position_jump"
    OUT_OF_ORDER = "out_of_order"
    """Older than the last accepted sample of its kind (a reordered or late duplicate packet)."""


class TelemetryRejected(GcsAllocError, ValueError):
    """A vehicle sent content we refuse (the remote's fault, not ours).

    Attributes
    ----------
    reason : RejectReason
        The machine-readable reason, for counters.
    message_name : str
        The MAVLink message name, e.g. ``"GLOBAL_POSITION_INT"``.
    field : str
        The offending field (wire name).
    """

    def __init__(self, reason: RejectReason, message_name: str, field: str, detail: str) -> None:
        self.reason = reason
        self.message_name = message_name
        self.field = field
        super().__init__(f"{message_name}.{field}: {reason.value}: {detail}")


# --- decoded values ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Heartbeat:
    """HEARTBEAT (#0). ``mav_type``/``autopilot``/``system_status`` stay ``int`` when unknown."""

    mav_type: MavType | int
    autopilot: MavAutopilot | int
    base_mode: MavModeFlag
    custom_mode: int
    system_status: int
    mavlink_version: int

    @property
    def is_vehicle(self) -> bool:
        """True for a flight controller (not a GCS, camera, gimbal, companion computer ...)."""
        return self.autopilot != MavAutopilot.INVALID and self.mav_type not in _NON_VEHICLE_TYPES

    @property
    def is_ardupilot(self) -> bool:
        """True when the autopilot is ArduPilot (it keeps home at mission seq 0)."""
        return self.autopilot == MavAutopilot.ARDUPILOTMEGA

    @property
    def armed(self) -> bool:
        """MAV_MODE_FLAG_SAFETY_ARMED."""
        return bool(self.base_mode & MavModeFlag.SAFETY_ARMED)


@dataclass(frozen=True, slots=True, kw_only=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT (#33): the fused position estimate."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    vel_ned_m_s: Vec3
    heading_deg: float | None


@dataclass(frozen=True, slots=True, kw_only=True)
class GlobalPositionCov:
    """GLOBAL_POSITION_INT_COV (#63). ``pos_cov_neu_m2`` is ``None`` when the sender says unknown.

    ``vel_m_s`` is the sender's (vx, vy, vz) as sent; its vertical sign convention is not pinned
    down by the spec, so the registry takes velocity from GLOBAL_POSITION_INT instead.
    """

    time_usec: int
    estimator_type: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    vel_m_s: Vec3
    pos_cov_neu_m2: Mat3 | None


@dataclass(frozen=True, slots=True, kw_only=True)
class GpsRaw:
    """GPS_RAW_INT (#24). Accuracy fields are ``None`` when unknown or without a 3D fix."""

    time_usec: int
    fix_type: GpsFixType | int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    hdop: float | None
    vdop: float | None
    h_acc_m: float | None
    v_acc_m: float | None
    satellites_visible: int | None

    @property
    def has_3d_fix(self) -> bool:
        """fix_type >= GPS_FIX_TYPE_3D_FIX."""
        return int(self.fix_type) >= GpsFixType.TYPE_3D_FIX


@dataclass(frozen=True, slots=True, kw_only=True)
class Odometry:
    """ODOMETRY (#331). ``pos_cov_m2`` is on ``frame_id``'s axes, ``None`` when unknown.

    A NaN covariance between two axes (PX4 sends only the variances) is 0 in ``pos_cov_m2``.
    """

    time_usec: int
    frame_id: int
    child_frame_id: int
    position_m: Vec3
    vel_m_s: Vec3
    pos_cov_m2: Mat3 | None


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorStatus:
    """ESTIMATOR_STATUS (#230): accuracies 1 sigma in m (``None`` = not given); ratios unitless."""

    time_usec: int
    flags: int
    pos_horiz_accuracy_m: float | None
    pos_vert_accuracy_m: float | None
    vel_test_ratio: float
    pos_horiz_test_ratio: float
    pos_vert_test_ratio: float


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfStatusReport:
    """EKF_STATUS_REPORT (#193, ArduPilot). Innovation test ratios, unitless: NOT variances."""

    flags: int
    velocity_test_ratio: float
    pos_horiz_test_ratio: float
    pos_vert_test_ratio: float
    compass_test_ratio: float
    terrain_alt_test_ratio: float


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionCurrent:
    """MISSION_CURRENT (#42). ``total`` excludes home; ``None`` when the vehicle does not say."""

    seq: int
    total: int | None
    no_mission: bool
    mission_state: int | None
    mission_mode: int | None


@dataclass(frozen=True, slots=True, kw_only=True)
class SysStatus:
    """SYS_STATUS (#1): the battery (``None`` = the vehicle does not say) and the sensor bits."""

    battery_voltage_v: float | None
    battery_current_a: float | None
    battery_remaining_pct: int | None
    sensors_present: int
    sensors_enabled: int
    sensors_health: int


@dataclass(frozen=True, slots=True, kw_only=True)
class BatteryStatus:
    """BATTERY_STATUS (#147), in units (``None`` = the vehicle does not say)."""

    battery_id: int
    remaining_pct: int | None
    voltage_v: float | None
    current_a: float | None
    consumed_mah: float | None
    consumed_wh: float | None
    time_remaining_s: float | None


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItemReached:
    """MISSION_ITEM_REACHED (#46)."""

    seq: int


Decoded: TypeAlias = (
    Heartbeat
    | GlobalPosition
    | GlobalPositionCov
    | GpsRaw
    | Odometry
    | EstimatorStatus
    | EkfStatusReport
    | MissionCurrent
    | MissionItemReached
    | SysStatus
    | BatteryStatus
)


# --- checks --------------------------------------------------------------------------------------


def _enum_or_int(enum_type: Any, value: int) -> Any:
    try:
        return enum_type(value)
    except ValueError:
        return int(value)


def _check_lat_lon(name: str, lat_e7: int, lon_e7: int) -> tuple[float, float]:
    lat_deg = lat_e7 / 1e7
    lon_deg = lon_e7 / 1e7
    if not -90.0 <= lat_deg <= 90.0:
        raise TelemetryRejected(
            RejectReason.LATITUDE_OUT_OF_RANGE, name, "lat", f"{lat_deg!r} deg is beyond +-90"
        )
    if not -180.0 <= lon_deg <= 180.0:
        raise TelemetryRejected(
            RejectReason.LONGITUDE_OUT_OF_RANGE, name, "lon", f"{lon_deg!r} deg is beyond +-180"
        )
    return lat_deg, lon_deg


def _check_alt(name: str, field: str, alt_mm: int) -> float:
    alt_m = alt_mm / 1000.0
    if abs(alt_m) > MAX_ABS_ALTITUDE_M:
        raise TelemetryRejected(
            RejectReason.ALTITUDE_OUT_OF_RANGE,
            name,
            field,
            f"{alt_m!r} m is beyond +-{MAX_ABS_ALTITUDE_M:g} m",
        )
    return alt_m


def _check_finite(name: str, field: str, value: float) -> float:
    if not math.isfinite(value):
        raise TelemetryRejected(RejectReason.VALUE_NOT_FINITE, name, field, f"got {value!r}")
    return float(value)


def _mat3(c: NDArray[np.float64]) -> Mat3:
    rows = [tuple(float(x) for x in row) for row in c]
    return (
        (rows[0][0], rows[0][1], rows[0][2]),
        (rows[1][0], rows[1][1], rows[1][2]),
        (rows[2][0], rows[2][1], rows[2][2]),
    )


def _diagonal_accepted(rows: list[list[float]]) -> Mat3 | None:
    """What :func:`_check_position_covariance` returns for a diagonal covariance it accepts,
    in plain floats (PX4's ODOMETRY: its correlations are NaN, read as 0, at 30-50 Hz); ``None``
    for any other (numpy decides it, and says why it refuses). A diagonal matrix is symmetric,
    and its eigenvalues are its variances, checked >= 0 here: the same verdict; the values are
    ``0.5 * (c + c.T)`` as there, element by element."""
    (a, ab, ac), (ba, b, bc), (ca, cb, cc) = rows
    if not (ab == ac == ba == bc == ca == cb == 0.0):  # False for NaN too
        return None
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(cc)):
        return None
    if not (a or b or cc):
        return None  # all zeros: no covariance, said by the general path
    if not (0.0 <= a <= MAX_POSITION_VARIANCE_M2 and 0.0 <= b <= MAX_POSITION_VARIANCE_M2
            and 0.0 <= cc <= MAX_POSITION_VARIANCE_M2):
        return None
    return (
        (0.5 * (a + a), 0.5 * (ab + ba), 0.5 * (ac + ca)),
        (0.5 * (ba + ab), 0.5 * (b + b), 0.5 * (bc + cb)),
        (0.5 * (ca + ac), 0.5 * (cb + bc), 0.5 * (cc + cc)),
    )


def check_position_covariance(
    cov_m2: NDArray[np.float64] | Sequence[Sequence[float]], *, message_name: str, field: str
) -> Mat3 | None:
    """Validate a 3x3 position covariance (m^2) from the wire; ``None`` if it is all zeros.

    Raises
    ------
    TelemetryRejected
        NaN/inf entries, a negative variance, a variance beyond ``MAX_POSITION_VARIANCE_M2``,
        asymmetry beyond float32 rounding, or a negative eigenvalue beyond rounding (not PSD).
    """
    return _check_position_covariance(cov_m2, message_name=message_name, field=field, note="")


def _check_position_covariance(
    cov_m2: NDArray[np.float64] | Sequence[Sequence[float]],
    *,
    message_name: str,
    field: str,
    note: str,
) -> Mat3 | None:
    """:func:`check_position_covariance`, with ``note`` added to every refusal's detail."""
    c = np.asarray(cov_m2, dtype=np.float64)
    if c.shape != (3, 3):
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NOT_FINITE,
            message_name,
            field,
            f"shape {c.shape} != (3, 3){note}",
        )
    accepted = _diagonal_accepted(c.tolist())
    if accepted is not None:
        return accepted
    if not np.all(np.isfinite(c)):
        bad = c[~np.isfinite(c)].tolist()
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NOT_FINITE,
            message_name,
            field,
            f"non-finite {bad} in position block{note}",
        )
    if not np.any(c):
        return None
    diag = np.diag(c)
    if np.any(diag < 0.0):
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NEGATIVE_VARIANCE,
            message_name,
            field,
            f"variances {diag.tolist()} include a negative one{note}",
        )
    if np.any(diag > MAX_POSITION_VARIANCE_M2):
        raise TelemetryRejected(
            RejectReason.COVARIANCE_TOO_LARGE,
            message_name,
            field,
            f"variances {diag.tolist()} exceed {MAX_POSITION_VARIANCE_M2:g} m^2{note}",
        )
    scale = float(np.max(diag))
    if np.max(np.abs(c - c.T)) > _SYM_REL_TOL * scale + 1e-12:
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NOT_SYMMETRIC, message_name, field, f"{c.tolist()}{note}"
        )
    sym = 0.5 * (c + c.T)
    min_eig = float(np.min(np.linalg.eigvalsh(sym)))
    if min_eig < -_PSD_REL_TOL * scale - 1e-12:
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NOT_PSD,
            message_name,
            field,
            f"smallest eigenvalue {min_eig:g} m^2 < 0{note}",
        )
    return _mat3(sym)


def _accuracy_m(name: str, field: str, value_m: float) -> float | None:
    """A 1-sigma accuracy in m: ``None`` for 0/NaN/+inf (not given); negative/enormous refused."""
    if math.isnan(value_m) or value_m == 0.0 or value_m == math.inf:
        return None
    if value_m < 0.0:
        raise TelemetryRejected(RejectReason.ACCURACY_NEGATIVE, name, field, f"{value_m!r} m")
    if value_m > MAX_POSITION_SIGMA_M:
        raise TelemetryRejected(
            RejectReason.ACCURACY_TOO_LARGE,
            name,
            field,
            f"{value_m!r} m exceeds {MAX_POSITION_SIGMA_M:g} m",
        )
    return float(value_m)


# --- per message ---------------------------------------------------------------------------------


def _heartbeat(msg: Any) -> Heartbeat:
    return Heartbeat(
        mav_type=_enum_or_int(MavType, msg.type),
        autopilot=_enum_or_int(MavAutopilot, msg.autopilot),
        base_mode=MavModeFlag(msg.base_mode),
        custom_mode=int(msg.custom_mode),
        system_status=int(msg.system_status),
        mavlink_version=int(msg.mavlink_version),
    )


def _global_position_int(msg: Any) -> GlobalPosition:
    name = "GLOBAL_POSITION_INT"
    lat_deg, lon_deg = _check_lat_lon(name, msg.lat, msg.lon)
    if msg.lat == 0 and msg.lon == 0:
        # ArduPilot sends 0/0 until its EKF has an origin; "Null Island" is not a flight area.
        raise TelemetryRejected(RejectReason.NO_POSITION, name, "lat", "lat and lon are both 0")
    hdg = int(msg.hdg)
    heading_deg: float | None
    if hdg == UINT16_MAX:
        heading_deg = None
    elif hdg > 36000:
        raise TelemetryRejected(
            RejectReason.HEADING_OUT_OF_RANGE, name, "hdg", f"{hdg} cdeg is beyond 360 deg"
        )
    else:
        heading_deg = hdg / 100.0
    return GlobalPosition(
        time_boot_ms=int(msg.time_boot_ms),
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        alt_msl_m=_check_alt(name, "alt", msg.alt),
        alt_rel_m=_check_alt(name, "relative_alt", msg.relative_alt),
        vel_ned_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
        heading_deg=heading_deg,
    )


def _global_position_int_cov(msg: Any) -> GlobalPositionCov:
    name = "GLOBAL_POSITION_INT_COV"
    lat_deg, lon_deg = _check_lat_lon(name, msg.lat, msg.lon)
    if msg.lat == 0 and msg.lon == 0:
        raise TelemetryRejected(RejectReason.NO_POSITION, name, "lat", "lat and lon are both 0")
    raw = [float(x) for x in msg.covariance]
    pos_cov: Mat3 | None
    if len(raw) != 36:
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NOT_FINITE, name, "covariance", f"{len(raw)} floats, not 36"
        )
    if math.isnan(raw[0]):
        pos_cov = None  # the spec's "unknown"
    else:
        full = np.array(raw, dtype=np.float64).reshape(6, 6)
        pos_cov = check_position_covariance(full[:3, :3], message_name=name, field="covariance")
    return GlobalPositionCov(
        time_usec=int(msg.time_usec),
        estimator_type=int(msg.estimator_type),
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        alt_msl_m=_check_alt(name, "alt", msg.alt),
        alt_rel_m=_check_alt(name, "relative_alt", msg.relative_alt),
        vel_m_s=(
            _check_finite(name, "vx", msg.vx),
            _check_finite(name, "vy", msg.vy),
            _check_finite(name, "vz", msg.vz),
        ),
        pos_cov_neu_m2=pos_cov,
    )


def _gps_raw_int(msg: Any) -> GpsRaw:
    name = "GPS_RAW_INT"
    fix_type = _enum_or_int(GpsFixType, msg.fix_type)
    lat_deg, lon_deg = _check_lat_lon(name, msg.lat, msg.lon)
    alt_msl_m = _check_alt(name, "alt", msg.alt)
    has_3d = int(fix_type) >= GpsFixType.TYPE_3D_FIX
    # 0 is no DOP a receiver can have: read it, like UINT16_MAX, as "not given".
    hdop = None if msg.eph in (0, UINT16_MAX) or not has_3d else msg.eph / 100.0
    vdop = None if msg.epv in (0, UINT16_MAX) or not has_3d else msg.epv / 100.0
    # h_acc/v_acc are MAVLink 2 extensions: a MAVLink 1 sender leaves them 0 (= unknown).
    h_acc_mm = int(getattr(msg, "h_acc", 0))
    v_acc_mm = int(getattr(msg, "v_acc", 0))
    h_acc_m = _accuracy_m(name, "h_acc", h_acc_mm / 1000.0) if has_3d else None
    v_acc_m = _accuracy_m(name, "v_acc", v_acc_mm / 1000.0) if has_3d else None
    sats = int(msg.satellites_visible)
    return GpsRaw(
        time_usec=int(msg.time_usec),
        fix_type=fix_type,
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        alt_msl_m=alt_msl_m,
        hdop=hdop,
        vdop=vdop,
        h_acc_m=h_acc_m,
        v_acc_m=v_acc_m,
        satellites_visible=None if sats == 0xFF else sats,
    )


# ODOMETRY.pose_covariance: where the position block sits in the row-major upper triangle of the
# 6x6 (row 0 is 0..5, row 1 is 6..10, row 2 is 11..14): variances and covariances (row, col).
_POSE_POS_VARIANCES: Final = ((0, 0, 0), (6, 1, 1), (11, 2, 2))
_POSE_POS_COVARIANCES: Final = ((1, 0, 1), (2, 0, 2), (7, 1, 2))


def _pose_position_block(raw: Sequence[float], name: str) -> Mat3 | None:
    """The position block of ODOMETRY.pose_covariance, NaN read as the module docstring says."""
    if any(math.isnan(raw[i]) for i, _, _ in _POSE_POS_VARIANCES):
        return None  # [0] NaN is the spec's "unknown"; a variance unknown on any axis is too
    block = np.zeros((3, 3), dtype=np.float64)
    for i, r, _ in _POSE_POS_VARIANCES:
        block[r, r] = raw[i]
    unknown = []
    for i, r, c in _POSE_POS_COVARIANCES:
        if math.isnan(raw[i]):
            unknown.append(i)  # unknown correlation (PX4 sends NaN): independent axes
        else:
            block[r, c] = block[c, r] = raw[i]
    note = f" (pose_covariance{unknown} NaN, read as 0)" if unknown else ""
    return _check_position_covariance(
        block, message_name=name, field="pose_covariance", note=note
    )


def _odometry(msg: Any) -> Odometry:
    name = "ODOMETRY"
    raw = [float(x) for x in msg.pose_covariance]
    if len(raw) != 21:
        raise TelemetryRejected(
            RejectReason.COVARIANCE_NOT_FINITE, name, "pose_covariance", f"{len(raw)} floats"
        )
    pos_cov = _pose_position_block(raw, name)
    return Odometry(
        time_usec=int(msg.time_usec),
        frame_id=int(msg.frame_id),
        child_frame_id=int(msg.child_frame_id),
        position_m=(
            _check_finite(name, "x", msg.x),
            _check_finite(name, "y", msg.y),
            _check_finite(name, "z", msg.z),
        ),
        vel_m_s=(float(msg.vx), float(msg.vy), float(msg.vz)),
        pos_cov_m2=pos_cov,
    )


def _estimator_status(msg: Any) -> EstimatorStatus:
    name = "ESTIMATOR_STATUS"
    return EstimatorStatus(
        time_usec=int(msg.time_usec),
        flags=int(msg.flags),
        pos_horiz_accuracy_m=_accuracy_m(name, "pos_horiz_accuracy", float(msg.pos_horiz_accuracy)),
        pos_vert_accuracy_m=_accuracy_m(name, "pos_vert_accuracy", float(msg.pos_vert_accuracy)),
        vel_test_ratio=float(msg.vel_ratio),
        pos_horiz_test_ratio=float(msg.pos_horiz_ratio),
        pos_vert_test_ratio=float(msg.pos_vert_ratio),
    )


def _ekf_status_report(msg: Any) -> EkfStatusReport:
    return EkfStatusReport(
        flags=int(msg.flags),
        velocity_test_ratio=float(msg.velocity_variance),
        pos_horiz_test_ratio=float(msg.pos_horiz_variance),
        pos_vert_test_ratio=float(msg.pos_vert_variance),
        compass_test_ratio=float(msg.compass_variance),
        terrain_alt_test_ratio=float(msg.terrain_alt_variance),
    )


def _mission_current(msg: Any) -> MissionCurrent:
    total = int(getattr(msg, "total", 0))
    state = int(getattr(msg, "mission_state", 0))
    mode = int(getattr(msg, "mission_mode", 0))
    return MissionCurrent(
        seq=int(msg.seq),
        total=None if total in (0, UINT16_MAX) else total,
        no_mission=total == UINT16_MAX,
        mission_state=None if state == MissionState.UNKNOWN else state,
        mission_mode=None if mode == 0 else mode,
    )


def _sys_status(msg: Any) -> SysStatus:
    voltage_mv = int(msg.voltage_battery)
    current_ca = int(msg.current_battery)
    remaining = int(msg.battery_remaining)
    return SysStatus(
        battery_voltage_v=None if voltage_mv == UINT16_MAX else voltage_mv / 1000.0,
        battery_current_a=None if current_ca < 0 else current_ca / 100.0,
        battery_remaining_pct=None if not 0 <= remaining <= 100 else remaining,
        sensors_present=int(msg.onboard_control_sensors_present),
        sensors_enabled=int(msg.onboard_control_sensors_enabled),
        sensors_health=int(msg.onboard_control_sensors_health),
    )


def _battery_status(msg: Any) -> BatteryStatus:
    cells = [int(v) for v in msg.voltages if int(v) != UINT16_MAX]
    current = int(msg.current_battery)
    consumed = int(msg.current_consumed)
    energy = int(msg.energy_consumed)
    remaining = int(msg.battery_remaining)
    left = int(msg.time_remaining)
    return BatteryStatus(
        battery_id=int(msg.id),
        remaining_pct=None if not 0 <= remaining <= 100 else remaining,
        voltage_v=sum(cells) / 1000.0 if cells else None,
        current_a=None if current < 0 else current / 100.0,
        consumed_mah=None if consumed < 0 else float(consumed),
        consumed_wh=None if energy < 0 else energy / 36.0,
        time_remaining_s=None if left <= 0 else float(left),
    )


def _mission_item_reached(msg: Any) -> MissionItemReached:
    return MissionItemReached(seq=int(msg.seq))


_DECODERS: Final[dict[str, Callable[[Any], Decoded]]] = {
    "HEARTBEAT": _heartbeat,
    "GLOBAL_POSITION_INT": _global_position_int,
    "GLOBAL_POSITION_INT_COV": _global_position_int_cov,
    "GPS_RAW_INT": _gps_raw_int,
    "ODOMETRY": _odometry,
    "ESTIMATOR_STATUS": _estimator_status,
    "EKF_STATUS_REPORT": _ekf_status_report,
    "MISSION_CURRENT": _mission_current,
    "MISSION_ITEM_REACHED": _mission_item_reached,
    "SYS_STATUS": _sys_status,
    "BATTERY_STATUS": _battery_status,
}

DECODED_MESSAGE_NAMES: Final = frozenset(_DECODERS)
"""The MAVLink message names :func:`decode` turns into values."""


def decode(msg: Any) -> Decoded | None:
    """Decode one parsed pymavlink message into a value with units, or ``None`` if unused.

    Parameters
    ----------
    msg : pymavlink MAVLink_message
        As returned by ``mavlink2.MAVLink.parse_buffer``/``parse_char``.

    Returns
    -------
    Decoded or None
        ``None`` for message types the telemetry layer does not use.

    Raises
    ------
    TelemetryRejected
        The content is absurd or corrupt (``RejectReason.BAD_DATA`` for pymavlink's bad-data
        placeholder).
    """
    msg_type = msg.get_type()
    if msg_type == "BAD_DATA":
        raise TelemetryRejected(RejectReason.BAD_DATA, "BAD_DATA", "-", "unparseable bytes")
    decoder = _DECODERS.get(msg_type)
    if decoder is None:
        return None
    result: Decoded = decoder(msg)
    return result
