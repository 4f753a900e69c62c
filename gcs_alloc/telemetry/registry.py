"""The vehicle registry: every (sysid, compid)'s latest good state, built from parsed MAVLink.

What this is for: the daemon feeds each parsed message with :meth:`VehicleRegistry.ingest` and asks
:meth:`VehicleRegistry.state` at decision time. The registry decodes through ``codec``, keeps the
last good value of each message kind, refuses absurd telemetry while keeping the last good state
(and counts refusals per vehicle and reason), chooses the covariance source (``state``), converts to
the local ENU frame (``geo``), and flags a system id that two vehicles seem to share.

What it must not do: read clocks (every method takes ``now_s``, monotonic seconds), touch sockets,
propagate states in time (``propagate``) or decide anything about allocation.

Theory of operation:

* Positions and velocities come from GLOBAL_POSITION_INT only; the other messages feed the
  covariance choice, identity and mission progress. SYS_STATUS (the battery) is only kept for
  the log and the operator (:meth:`VehicleRegistry.sys_status`): it changes nothing else.
* No fix, no position. GLOBAL_POSITION_INT at lat = lon = 0 (ArduPilot before its EKF has an
  origin) is refused with ``NO_POSITION`` and is never a position, nor the reference of the jump
  filter. While the latest GPS_RAW_INT says ``fix_type`` < GPS_FIX_TYPE_3D_FIX, or the latest
  position report was (0, 0), or the position held arrived while there was no 3-D fix,
  :meth:`VehicleRegistry.state` is ``None`` (the daemon then asks for the streams again) and
  :meth:`VehicleRegistry.fix_problem` says why. The latest GPS_RAW_INT counts however old it is:
  a vehicle that said "no fix" has not said otherwise. A vehicle that never sends GPS_RAW_INT is
  judged on GLOBAL_POSITION_INT alone. The first position after a fix (or after (0, 0)) starts
  afresh: it is not compared with the one before for a jump.
* The first position of a run (the first usable one after none, no 3-D fix, (0, 0) or a reboot;
  and an estimator reset, a jump two fixes confirmed) dates the estimator's covariances: those
  that arrived before it are the estimator's from before it had this position, and are not
  paired with it (the receiver's GPS_RAW_INT accuracy is, until the estimator speaks again).
  PX4 sends no GLOBAL_POSITION_INT until EKF2 fuses GPS, and its ODOMETRY just before says
  sigma ~130 m, just after 0.3 m (``tests/data/transcripts/px4-boot.json``: ODOMETRY sigma 136 m
  at 31.0 s, the first position at 35.0 s, ODOMETRY 0.31 m at 36.0 s, its reset_counter 3 -> 7);
  paired, the fused position looked 136 m unsure until the next ODOMETRY.
* Messages from a component whose HEARTBEAT says it is not a flight controller (GCS, camera,
  companion computer, ...) are ignored.
* A position far from the last accepted one (more than ``jump_min_distance_m`` and faster than
  ``max_speed_m_s``) is held back as a *pending jump* and rejected with ``POSITION_JUMP``; if the
  next fix agrees with it the vehicle really moved (an estimator reset) and it is accepted. Two
  vehicles on one sysid alternate, so their fixes never agree twice in a row: the state stays with
  one of them, and ``jump_count_for_conflict`` jumps within ``conflict_window_s`` flag a conflict.
* One (sysid, compid) sending HEARTBEATs with two (MAV_TYPE, autopilot) identities within
  ``conflict_window_s`` is also flagged. A conflict clears after a window without new evidence.
* ``time_boot_ms`` stepping back by more than ``reboot_backstep_ms`` is reported as a reboot (the
  daemon must ask for its streams again). Stepping back by less is a reordered (or late
  duplicated) packet: an older fix than the one held, rejected with ``OUT_OF_ORDER`` so that a
  radio that reorders cannot move the vehicle back along its track. The covariance sources are
  treated alike on their ``time_usec`` (same threshold, in microseconds). Equal times are
  accepted: some senders never fill them in.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame, rotate_cov, rotate_vec, vec_ned_to_enu
from gcs_alloc.telemetry.codec import (
    BatteryStatus,
    Decoded,
    EkfStatusReport,
    EstimatorStatus,
    GlobalPosition,
    GlobalPositionCov,
    GpsRaw,
    Heartbeat,
    MissionCurrent,
    MissionItemReached,
    Odometry,
    RejectReason,
    SysStatus,
    TelemetryRejected,
    decode,
)
from gcs_alloc.telemetry.forecast import CovarianceForecast, CovarianceForecaster, SettleEstimate
from gcs_alloc.telemetry.state import (
    ConflictKind,
    RegistryConfig,
    Sample,
    SourceSamples,
    SysidConflict,
    VehicleKey,
    VehicleState,
    select_covariance,
)

__all__ = [
    "IngestOutcome",
    "IngestStatus",
    "Motion",
    "RegistryEvent",
    "RegistryEventKind",
    "VehicleRegistry",
]

_EARTH_RADIUS_M: Final = 6_371_008.8
_SOURCE_SLOTS: Final[dict[type, str]] = {
    GlobalPositionCov: "global_position_cov",
    Odometry: "odometry",
    GpsRaw: "gps_raw",
    EstimatorStatus: "estimator_status",
}
_TIME_TOLERANCE_S: Final = 1e-9


class IngestStatus(StrEnum):
    """What :meth:`VehicleRegistry.ingest` did with a message."""

    ACCEPTED = "accepted"
    IGNORED = "ignored"  # a message type we do not use, or from a non-vehicle component
    REJECTED = "rejected"


@dataclass(frozen=True, slots=True, kw_only=True)
class IngestOutcome:
    """The result of ingesting one message; ``reason``/``detail`` are set when rejected."""

    key: VehicleKey
    status: IngestStatus
    message_name: str
    decoded: Decoded | None = None
    reason: RejectReason | None = None
    detail: str = ""


class RegistryEventKind(StrEnum):
    """Things the daemon should react to or log."""

    VEHICLE_APPEARED = "vehicle_appeared"
    VEHICLE_REBOOTED = "vehicle_rebooted"
    SYSID_CONFLICT = "sysid_conflict"


@dataclass(frozen=True, slots=True, kw_only=True)
class RegistryEvent:
    """One event, stamped with the ``now_s`` of the message that caused it."""

    kind: RegistryEventKind
    key: VehicleKey
    time_s: float
    detail: str


def _ground_distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance (haversine, spherical earth): plenty for jump detection."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp = p2 - p1
    dl = math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * _EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(a)))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Motion:
    """Where a vehicle is and how it moves, as of its last position fix (the parts of its
    :class:`VehicleState` that only its GLOBAL_POSITION_INT and the frame decide).

    ``position_enu_m``: in the local frame, ``None`` while there is no frame; ``velocity_enu_m_s``
    on the frame's axes (on the vehicle's own local ENU axes while there is none). Read-only
    arrays: the registry hands the same object out until the next accepted position.
    """

    position_enu_m: NDArray[np.float64] | None
    velocity_enu_m_s: NDArray[np.float64]
    alt_rel_m: float
    # Private: the position it was built from, and the rotation of its point onto the frame.
    _sample: Sample[GlobalPosition]
    _rotation: NDArray[np.float64] | None

    @property
    def time_s(self) -> float:
        """Arrival time of its fix (monotonic s): the state's ``VehicleState.time_s``."""
        return self._sample.time_s


def _frozen(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(slots=True)
class _Record:
    """Mutable per-vehicle bookkeeping (private; values handed out are frozen)."""

    position: Sample[GlobalPosition] | None = None
    # The held position arrived while the latest GPS_RAW_INT (if any) said 3-D fix.
    position_had_fix: bool = False
    # Arrival time of a (0, 0) GLOBAL_POSITION_INT newer than the position held, if it is the last.
    no_position_s: float | None = None
    # Arrival time of the first position of the current run: since the vehicle last had no usable
    # position (none yet, no 3-D fix, (0, 0), a reboot) or its estimator reset (a jump accepted).
    position_since_s: float | None = None
    # A GPS_RAW_INT without a 3-D fix came since the position held: the next one starts a run.
    fix_lost: bool = False
    pending_jump: Sample[GlobalPosition] | None = None
    global_position_cov: Sample[GlobalPositionCov] | None = None
    odometry: Sample[Odometry] | None = None
    gps_raw: Sample[GpsRaw] | None = None
    estimator_status: Sample[EstimatorStatus] | None = None
    ekf_status: Sample[EkfStatusReport] | None = None
    heartbeat: Sample[Heartbeat] | None = None
    mission_current: Sample[MissionCurrent] | None = None
    sys_status: Sample[SysStatus] | None = None
    battery_status: Sample[BatteryStatus] | None = None
    last_reached_seq: int | None = None
    identities_seen_s: dict[tuple[int, int], float] = field(default_factory=dict)
    last_seen_s: float = 0.0
    rejections: Counter[RejectReason] = field(default_factory=Counter)


#: The forecaster is fed a vehicle's covariance at most this often (s): PX4 sends 30-50 covariance
#: messages a second, and each sample costs the forecaster ~0.4 ms (its checks, its fit); two a
#: second keep its trend (it was scored on SITL transcripts thinned to one per 5 s).
FORECAST_FEED_PERIOD_S = 0.5


def _samples(rec: _Record) -> SourceSamples:
    """The covariance sources the vehicle's position may be paired with: the estimator's own
    (GLOBAL_POSITION_INT_COV, ODOMETRY, ESTIMATOR_STATUS) only from the current run of positions
    on, the receiver's (GPS_RAW_INT) whenever it came."""
    since = rec.position_since_s

    def own(sample: Sample[Any] | None) -> Sample[Any] | None:
        return None if sample is None or (since is not None and sample.time_s < since) \
            else sample

    return SourceSamples(global_position_cov=own(rec.global_position_cov),
                         odometry=own(rec.odometry), gps_raw=rec.gps_raw,
                         estimator_status=own(rec.estimator_status))


class VehicleRegistry:
    """The latest state of every vehicle heard, keyed by (sysid, compid).

    Parameters
    ----------
    config
        Freshness, defaults and detection thresholds.
    frame
        The local ENU frame for ``VehicleState.position_enu_m``; may be set later with
        :meth:`set_frame` (e.g. the first vehicle's home), states have no ENU position until then.

    Examples
    --------
    >>> from pymavlink.dialects.v20 import ardupilotmega as mavlink2
    >>> tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    >>> rx = mavlink2.MAVLink(None)
    >>> reg = VehicleRegistry(RegistryConfig(), LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=500.0))
    >>> pos = mavlink2.MAVLink_global_position_int_message(0, 470000000, 80000000, 510000, 10000,
    ...                                                   0, 0, 0, 65535)
    >>> [msg] = rx.parse_buffer(pos.pack(tx))
    >>> reg.ingest(msg, now_s=10.0).status.value
    'accepted'
    >>> state = reg.state(VehicleKey(1, 1), now_s=10.0)
    >>> state.cov_source.value, [round(float(x), 3) for x in state.position_enu_m]
    ('default', [0.0, 0.0, 10.0])
    """

    def __init__(self, config: RegistryConfig, frame: LocalFrame | None = None) -> None:
        self._config = config
        self._frame = frame
        self._records: dict[VehicleKey, _Record] = {}
        # state() per key, built once per change of its record (its arrays are read-only).
        self._states: dict[VehicleKey, VehicleState] = {}
        # motion() per key, built once per accepted position (and frame): the part of state()
        # that the covariance messages in between leave as it is.
        self._motions: dict[VehicleKey, Motion] = {}
        self._ignored_keys: set[VehicleKey] = set()
        self._conflicts: dict[int, SysidConflict] = {}
        self._jump_times: dict[int, deque[float]] = {}
        self._events: list[RegistryEvent] = []
        self._rejections_total: Counter[RejectReason] = Counter()
        self._last_now_s: float = -math.inf
        #: Each vehicle's covariance as it changes, fed by every covariance message (even before
        #: a position: PX4 sends none until it fuses), for what it will be in a few seconds.
        self.forecaster = CovarianceForecaster()
        self._fed_s: dict[VehicleKey, float] = {}

    # --- configuration ---------------------------------------------------------------------------

    @property
    def config(self) -> RegistryConfig:
        """The registry's settings."""
        return self._config

    @property
    def frame(self) -> LocalFrame | None:
        """The local ENU frame, if set."""
        return self._frame

    def set_frame(self, frame: LocalFrame) -> None:
        """Set (or replace) the local frame; states computed afterwards use it."""
        self._frame = frame
        self._states.clear()
        self._motions.clear()

    # --- input -----------------------------------------------------------------------------------

    def _check_time(self, now_s: float) -> None:
        if not math.isfinite(now_s):
            raise InputError(f"now_s must be finite, got {now_s!r}")
        if now_s < self._last_now_s - _TIME_TOLERANCE_S:
            raise InputError(
                f"now_s went backwards: {now_s!r} after {self._last_now_s!r} "
                "(use a monotonic clock)"
            )
        self._last_now_s = max(self._last_now_s, now_s)

    def ingest(self, msg: Any, now_s: float) -> IngestOutcome:
        """Take one message parsed by pymavlink's generated codec, received at ``now_s``.

        Returns
        -------
        IngestOutcome
            ``REJECTED`` (with the reason, also counted) leaves the vehicle's last good state as
            it was; ``IGNORED`` for messages the registry does not use.
        """
        self._check_time(now_s)
        key = VehicleKey(int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        name = str(msg.get_type())
        try:
            decoded = decode(msg)
        except TelemetryRejected as exc:
            if exc.reason is RejectReason.NO_POSITION and name == "GLOBAL_POSITION_INT":
                self._note_no_position(key, msg, now_s)
            return self._reject(key, name, exc.reason, str(exc), now_s)
        if decoded is None:
            return IngestOutcome(key=key, status=IngestStatus.IGNORED, message_name=name)
        if isinstance(decoded, SysStatus | BatteryStatus):
            return self._apply_sys_status(key, name, decoded, now_s)
        if isinstance(decoded, Heartbeat) and not decoded.is_vehicle:
            self._ignored_keys.add(key)
            return IngestOutcome(
                key=key, status=IngestStatus.IGNORED, message_name=name, decoded=decoded
            )
        if key in self._ignored_keys and not isinstance(decoded, Heartbeat):
            return IngestOutcome(
                key=key, status=IngestStatus.IGNORED, message_name=name, decoded=decoded
            )
        self._ignored_keys.discard(key)
        return self._apply(key, name, decoded, now_s)

    def _record(self, key: VehicleKey, now_s: float) -> _Record:
        rec = self._records.get(key)
        if rec is None:
            rec = _Record()
            self._records[key] = rec
            self._events.append(
                RegistryEvent(
                    kind=RegistryEventKind.VEHICLE_APPEARED, key=key, time_s=now_s, detail=""
                )
            )
        rec.last_seen_s = now_s
        return rec

    def _reject(
        self, key: VehicleKey, name: str, reason: RejectReason, detail: str, now_s: float
    ) -> IngestOutcome:
        self._rejections_total[reason] += 1
        rec = self._records.get(key)
        if rec is not None:
            rec.rejections[reason] += 1
        return IngestOutcome(
            key=key, status=IngestStatus.REJECTED, message_name=name, reason=reason, detail=detail
        )

    def _note_no_position(self, key: VehicleKey, msg: Any, now_s: float) -> None:
        """A (0, 0) GLOBAL_POSITION_INT: the vehicle says it has no position now."""
        rec = self._records.get(key)
        if rec is None or key in self._ignored_keys:
            return
        held = rec.position
        t_ms = int(getattr(msg, "time_boot_ms", 0))
        if held is not None and self._older(t_ms, held.value.time_boot_ms, 1):
            return  # a late packet from before the fix held: it says nothing about now
        rec.no_position_s = now_s
        self._states.pop(key, None)

    @staticmethod
    def _has_no_fix(rec: _Record) -> bool:
        """The latest GPS_RAW_INT says less than a 3-D fix (no GPS_RAW_INT: no evidence)."""
        return rec.gps_raw is not None and not rec.gps_raw.value.has_3d_fix

    def _apply(self, key: VehicleKey, name: str, decoded: Decoded, now_s: float) -> IngestOutcome:
        self._states.pop(key, None)
        rec = self._record(key, now_s)
        ok = IngestOutcome(
            key=key, status=IngestStatus.ACCEPTED, message_name=name, decoded=decoded
        )
        if isinstance(decoded, GlobalPosition):
            return self._apply_position(key, rec, name, decoded, now_s, ok)
        if isinstance(decoded, Heartbeat):
            self._apply_heartbeat(key, rec, decoded, now_s)
        elif isinstance(decoded, GlobalPositionCov | Odometry | GpsRaw | EstimatorStatus):
            slot = _SOURCE_SLOTS[type(decoded)]
            held: Sample[Any] | None = getattr(rec, slot)
            if held is not None and self._older(decoded.time_usec, held.value.time_usec, 1000):
                return self._out_of_order(key, name, "time_usec", decoded.time_usec,
                                          held.value.time_usec, now_s)
            setattr(rec, slot, Sample(value=decoded, time_s=now_s))
            if isinstance(decoded, GpsRaw) and not decoded.has_3d_fix:
                rec.fix_lost = True
            self._feed_forecast(key, rec, decoded, now_s)
        elif isinstance(decoded, EkfStatusReport):
            rec.ekf_status = Sample(value=decoded, time_s=now_s)  # kept for logs, never a cov
        elif isinstance(decoded, MissionCurrent):
            rec.mission_current = Sample(value=decoded, time_s=now_s)
        elif isinstance(decoded, MissionItemReached):
            rec.last_reached_seq = decoded.seq
        return ok

    def _feed_forecast(self, key: VehicleKey, rec: _Record, decoded: Decoded,
                       now_s: float) -> None:
        """The covariance the vehicle's state would use now, and its receiver's figures, to the
        forecaster (:mod:`gcs_alloc.telemetry.forecast`, "How it is meant to be fed")."""
        f = self.forecaster
        try:
            if isinstance(decoded, GpsRaw):
                f.observe_receiver(key, time_s=now_s, fix_type=int(decoded.fix_type),
                                   h_acc_m=decoded.h_acc_m, v_acc_m=decoded.v_acc_m)
            if now_s - self._fed_s.get(key, -math.inf) < FORECAST_FEED_PERIOD_S:
                return
            self._fed_s[key] = now_s
            cov, source, cov_time_s = select_covariance(_samples(rec), ref_time_s=now_s,
                                                        config=self._config)
            f.observe(key, time_s=cov_time_s, cov_enu_m2=cov, source=source)
        except InputError:
            pass  # a figure the forecaster cannot use (the state's own checks are the codec's)

    def forecast(self, key: VehicleKey, now_s: float, dt_s: float) -> CovarianceForecast | None:
        """What ``key``'s covariance is expected to be ``dt_s`` from ``now_s`` (None: no history
        yet); :meth:`CovarianceForecaster.forecast`."""
        try:
            return self.forecaster.forecast(key, now_s, dt_s)
        except InputError:
            return None

    def settle(self, key: VehicleKey, now_s: float) -> SettleEstimate | None:
        """When ``key``'s estimate is expected to settle, and where
        (:meth:`CovarianceForecaster.settle`); None: no history, or nothing to settle."""
        try:
            return self.forecaster.settle(key, now_s)
        except InputError:
            return None

    def _apply_sys_status(self, key: VehicleKey, name: str, status: SysStatus | BatteryStatus,
                          now_s: float) -> IngestOutcome:
        """Kept for the log and the operator, apart from the rest: it never makes a vehicle
        known (no record, no ``vehicle_appeared``), counts as no sign of life and leaves the
        cached state alone, so that what the allocation sees is as it was without it."""
        rec = self._records.get(key)
        if rec is None or key in self._ignored_keys:
            return IngestOutcome(key=key, status=IngestStatus.IGNORED, message_name=name,
                                 decoded=status)
        if isinstance(status, BatteryStatus):
            if status.battery_id == 0 or rec.battery_status is None \
                    or rec.battery_status.value.battery_id == status.battery_id:
                rec.battery_status = Sample(value=status, time_s=now_s)  # the first battery
        else:
            rec.sys_status = Sample(value=status, time_s=now_s)
        return IngestOutcome(key=key, status=IngestStatus.ACCEPTED, message_name=name,
                             decoded=status)

    def _apply_heartbeat(self, key: VehicleKey, rec: _Record, hb: Heartbeat, now_s: float) -> None:
        rec.heartbeat = Sample(value=hb, time_s=now_s)
        identity = (int(hb.mav_type), int(hb.autopilot))
        rec.identities_seen_s[identity] = now_s
        window = self._config.conflict_window_s
        recent = sorted(i for i, t in rec.identities_seen_s.items() if now_s - t <= window)
        for i in [i for i, t in rec.identities_seen_s.items() if now_s - t > window]:
            del rec.identities_seen_s[i]
        if len(recent) > 1:
            detail = (
                f"HEARTBEATs from {key} within {window:g} s name (MAV_TYPE, autopilot) "
                f"{', '.join(str(i) for i in recent)}"
            )
            self._flag_conflict(key, ConflictKind.HEARTBEAT_IDENTITY, detail, now_s)

    def _apply_position(
        self,
        key: VehicleKey,
        rec: _Record,
        name: str,
        pos: GlobalPosition,
        now_s: float,
        ok: IngestOutcome,
    ) -> IngestOutcome:
        cfg = self._config
        last = rec.position
        with_fix = not self._has_no_fix(rec)
        # A position that starts a run (the state had none usable) dates the estimator's own
        # covariances: those that arrived before it are not this position's (``_samples``).
        new_run = last is None or rec.fix_lost or self._unusable(rec)
        # Only fixes with a 3-D fix, with no (0, 0) between them, are compared for a jump: the
        # first position after a fix is where the vehicle is, whatever its estimator said before.
        compare = with_fix and rec.position_had_fix and rec.no_position_s is None
        if last is not None:
            if self._older(pos.time_boot_ms, last.value.time_boot_ms, 1):
                return self._out_of_order(key, name, "time_boot_ms", pos.time_boot_ms,
                                          last.value.time_boot_ms, now_s)
            if pos.time_boot_ms + cfg.reboot_backstep_ms < last.value.time_boot_ms:
                new_run = True
                self.forecaster.forget(key)
                self._fed_s.pop(key, None)
                self._events.append(
                    RegistryEvent(
                        kind=RegistryEventKind.VEHICLE_REBOOTED,
                        key=key,
                        time_s=now_s,
                        detail=(
                            f"time_boot_ms stepped back from {last.value.time_boot_ms} "
                            f"to {pos.time_boot_ms}"
                        ),
                    )
                )
            if compare and self._is_jump(last, pos, now_s):
                pending = rec.pending_jump
                if pending is not None and not self._is_jump(pending, pos, now_s):
                    # Two fixes in a row agree on the new place: the vehicle really is there
                    # (its estimator reset: what it said of itself before is not said now).
                    self._hold_position(rec, pos, now_s, with_fix, new_run=True)
                    return ok
                rec.pending_jump = Sample(value=pos, time_s=now_s)
                dist = _ground_distance_m(
                    last.value.lat_deg, last.value.lon_deg, pos.lat_deg, pos.lon_deg
                )
                self._note_jump(key, dist, now_s)
                return self._reject(
                    key,
                    name,
                    RejectReason.POSITION_JUMP,
                    f"{name}: fix {dist:.0f} m from the last accepted one "
                    f"{now_s - last.time_s:.3f} s earlier",
                    now_s,
                )
        self._hold_position(rec, pos, now_s, with_fix, new_run=new_run)
        return ok

    @staticmethod
    def _hold_position(rec: _Record, pos: GlobalPosition, now_s: float, with_fix: bool, *,
                       new_run: bool) -> None:
        if new_run:
            rec.position_since_s = now_s
        rec.fix_lost = False
        rec.pending_jump = None
        rec.position = Sample(value=pos, time_s=now_s)
        rec.position_had_fix = with_fix
        rec.no_position_s = None

    def _older(self, new_time: int, held_time: int, units_per_ms: int) -> bool:
        """``new_time`` is before ``held_time``, but not by enough to be a reboot."""
        back = held_time - new_time
        return 0 < back <= self._config.reboot_backstep_ms * units_per_ms

    def _out_of_order(
        self, key: VehicleKey, name: str, field: str, got: int, held: int, now_s: float
    ) -> IngestOutcome:
        return self._reject(
            key,
            name,
            RejectReason.OUT_OF_ORDER,
            f"{name}.{field} {got} is older than the {held} already accepted",
            now_s,
        )

    def _is_jump(self, ref: Sample[GlobalPosition], pos: GlobalPosition, now_s: float) -> bool:
        cfg = self._config
        dist = _ground_distance_m(ref.value.lat_deg, ref.value.lon_deg, pos.lat_deg, pos.lon_deg)
        dt = max(0.0, now_s - ref.time_s)
        return dist > max(cfg.jump_min_distance_m, cfg.max_speed_m_s * dt)

    def _note_jump(self, key: VehicleKey, dist_m: float, now_s: float) -> None:
        cfg = self._config
        times = self._jump_times.setdefault(key.sysid, deque())
        times.append(now_s)
        while times and now_s - times[0] > cfg.conflict_window_s:
            times.popleft()
        if len(times) >= cfg.jump_count_for_conflict:
            detail = (
                f"{len(times)} position jumps (last {dist_m:.0f} m) from {key} "
                f"within {cfg.conflict_window_s:g} s"
            )
            self._flag_conflict(key, ConflictKind.POSITION_JUMPS, detail, now_s)

    def _flag_conflict(
        self, key: VehicleKey, kind: ConflictKind, detail: str, now_s: float
    ) -> None:
        existing = self.conflict(key.sysid, now_s)
        first = existing.first_evidence_s if existing is not None else now_s
        self._conflicts[key.sysid] = SysidConflict(
            sysid=key.sysid,
            kind=kind,
            detail=detail,
            first_evidence_s=first,
            last_evidence_s=now_s,
        )
        if existing is None:
            self._events.append(
                RegistryEvent(
                    kind=RegistryEventKind.SYSID_CONFLICT, key=key, time_s=now_s, detail=detail
                )
            )

    # --- queries ---------------------------------------------------------------------------------

    def keys(self) -> list[VehicleKey]:
        """Every vehicle heard from (sorted), with or without a position yet."""
        return sorted(self._records)

    def last_seen_s(self, key: VehicleKey) -> float | None:
        """Arrival time of the last decodable message from ``key`` (a held-back jump counts)."""
        rec = self._records.get(key)
        return None if rec is None else rec.last_seen_s

    def battery_status(self, key: VehicleKey) -> BatteryStatus | None:
        """``key``'s latest BATTERY_STATUS of its first battery (id 0), or None."""
        rec = self._records.get(key)
        return None if rec is None or rec.battery_status is None else rec.battery_status.value

    def sys_status(self, key: VehicleKey) -> SysStatus | None:
        """``key``'s latest SYS_STATUS (battery, sensor bits), or None."""
        rec = self._records.get(key)
        return None if rec is None or rec.sys_status is None else rec.sys_status.value

    def gps_raw(self, key: VehicleKey) -> GpsRaw | None:
        """``key``'s latest GPS_RAW_INT (fix type, satellites, accuracies), or None."""
        rec = self._records.get(key)
        return None if rec is None or rec.gps_raw is None else rec.gps_raw.value

    def heartbeat(self, key: VehicleKey) -> Heartbeat | None:
        """The last HEARTBEAT of ``key``."""
        rec = self._records.get(key)
        return None if rec is None or rec.heartbeat is None else rec.heartbeat.value

    def conflict(self, sysid: int, now_s: float) -> SysidConflict | None:
        """The active shared-sysid conflict of ``sysid``, if evidence is recent enough."""
        c = self._conflicts.get(sysid)
        if c is None:
            return None
        if now_s - c.last_evidence_s > self._config.conflict_window_s:
            del self._conflicts[sysid]
            return None
        return c

    def rejection_counts(self, key: VehicleKey | None = None) -> Mapping[RejectReason, int]:
        """Rejections per reason: of one vehicle, or in total (including unknown senders)."""
        if key is None:
            return dict(self._rejections_total)
        rec = self._records.get(key)
        return {} if rec is None else dict(rec.rejections)

    def drain_events(self) -> list[RegistryEvent]:
        """Events since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def fix_problem(self, key: VehicleKey) -> str | None:
        """Why ``key`` has no usable position now, for a status line; ``None`` if it has one.

        For a vehicle heard, this is ``None`` exactly when :meth:`state` is not ``None``; e.g.
        ``"no 3-D fix (GPS_RAW_INT fix_type 1)"``, ``"position (0, 0): estimator has no origin
        yet"``, ``"no GLOBAL_POSITION_INT yet"``. ``None`` for a vehicle never heard.
        """
        rec = self._records.get(key)
        return None if rec is None else self._fix_problem(rec)

    @staticmethod
    def _unusable(rec: _Record) -> bool:
        """``_fix_problem(rec) is not None``, without building the words (asked for every
        vehicle at every tick and for every position)."""
        gps = rec.gps_raw
        return ((gps is not None and not gps.value.has_3d_fix) or rec.no_position_s is not None
                or rec.position is None or not rec.position_had_fix)

    def _fix_problem(self, rec: _Record) -> str | None:
        problems = []
        gps = rec.gps_raw
        if gps is not None and not gps.value.has_3d_fix:
            problems.append(f"no 3-D fix (GPS_RAW_INT fix_type {int(gps.value.fix_type)})")
        if rec.no_position_s is not None:
            problems.append("position (0, 0): estimator has no origin yet")
        elif rec.position is None:
            problems.append("no GLOBAL_POSITION_INT yet")
        elif not rec.position_had_fix and not problems:
            problems.append("no GLOBAL_POSITION_INT since the 3-D fix yet")
        return "; ".join(problems) or None

    def state(self, key: VehicleKey, now_s: float) -> VehicleState | None:
        """The latest state of ``key``; ``None`` while it has no usable position.

        That is: before its first accepted position, and whenever :meth:`fix_problem` says why
        (no 3-D fix in the latest GPS_RAW_INT, the latest GLOBAL_POSITION_INT at (0, 0), or no
        position since the fix came).

        ``now_s`` only decides whether a shared-sysid conflict is still active: the state is as of
        its own fix time ``VehicleState.time_s``; use ``propagate`` to bring it to ``now_s``.
        """
        rec = self._records.get(key)
        if rec is None or rec.position is None or self._unusable(rec):
            return None
        conflict = self.conflict(key.sysid, now_s)
        cached = self._states.get(key)
        if cached is not None and cached.sysid_conflict is conflict:
            return cached
        pos = rec.position.value
        t = rec.position.time_s
        cov_local, source, cov_time_s = select_covariance(
            _samples(rec), ref_time_s=t, config=self._config
        )
        motion = self._motion(key, rec.position)
        position_enu = motion.position_enu_m
        vel = motion.velocity_enu_m_s
        cov = cov_local if motion._rotation is None else rotate_cov(motion._rotation, cov_local)
        hb = rec.heartbeat
        mc = rec.mission_current
        state = VehicleState(
            key=key,
            time_s=t,
            time_boot_ms=pos.time_boot_ms,
            lat_deg=pos.lat_deg,
            lon_deg=pos.lon_deg,
            alt_msl_m=pos.alt_msl_m,
            alt_rel_m=pos.alt_rel_m,
            heading_deg=pos.heading_deg,
            position_enu_m=position_enu,
            velocity_enu_m_s=np.asarray(vel, dtype=np.float64),
            cov_enu_m2=cov,
            cov_local_enu_m2=cov_local,
            cov_source=source,
            cov_time_s=cov_time_s,
            heartbeat=None if hb is None else hb.value,
            heartbeat_time_s=None if hb is None else hb.time_s,
            mission_current=None if mc is None else mc.value,
            last_reached_seq=rec.last_reached_seq,
            sysid_conflict=conflict,
        )
        self._states[key] = state
        return state

    def motion(self, key: VehicleKey) -> Motion | None:
        """``key``'s position in the frame and velocity as :meth:`state` has them, without its
        covariance; ``None`` exactly when :meth:`state` is ``None``. Built once per accepted
        position (a reader of every GLOBAL_POSITION_INT need not build the whole state)."""
        rec = self._records.get(key)
        if rec is None or rec.position is None or self._unusable(rec):
            return None
        return self._motion(key, rec.position)

    def _motion(self, key: VehicleKey, position: Sample[GlobalPosition]) -> Motion:
        cached = self._motions.get(key)
        if cached is not None and cached._sample is position:
            return cached
        pos = position.value
        vel_local = vec_ned_to_enu(pos.vel_ned_m_s)
        frame = self._frame
        if frame is None:
            motion = Motion(position_enu_m=None, velocity_enu_m_s=_frozen(vel_local),
                            alt_rel_m=pos.alt_rel_m, _sample=position, _rotation=None)
        else:
            # As LocalFrame.vec_and_cov_at_point_to_frame, with the rotation kept for the
            # covariance (each covariance message changes it, not the rotation).
            position_enu = frame.to_enu_m(pos.lat_deg, pos.lon_deg, pos.alt_msl_m)
            rotation = frame.point_to_frame_rotation(pos.lat_deg, pos.lon_deg)
            motion = Motion(position_enu_m=_frozen(position_enu),
                            velocity_enu_m_s=_frozen(rotate_vec(rotation, vel_local)),
                            alt_rel_m=pos.alt_rel_m, _sample=position, _rotation=rotation)
        self._motions[key] = motion
        return motion

    def states(self, now_s: float) -> dict[VehicleKey, VehicleState]:
        """:meth:`state` of every vehicle that has a usable position, by key (sorted)."""
        out: dict[VehicleKey, VehicleState] = {}
        for key in sorted(self._records):
            s = self.state(key, now_s)
            if s is not None:
                out[key] = s
        return out
