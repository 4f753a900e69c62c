"""How sure a vehicle's estimator is of its position over time, as each firmware reports it: sans-I/O.

Theory of operation
-------------------
A vehicle is configured with the covariance its estimator converges to, ``C`` (3x3, ENU, m^2).
What it reports at time ``t`` is that plus an *excess* that the estimator's phase decides::

    cov(t) = C + diag(dh(t)**2, dh(t)**2, dv(t)**2)        (dh per horizontal axis, dv up; m)

so a vehicle without excess reports ``C`` exactly, as the mock always did. The phases
(:class:`EstimatorPhase`) and what moves them:

* UNAIDED -- the estimator has started (at boot, or after an estimator reset) and fuses no GPS
  yet: PX4 dead-reckons, its horizontal sigma grows from 0.3 m to ~150 m in 35-40 s while the
  barometer pulls the vertical one from 10 m to ~0.35 m (:attr:`EstimatorProfile.boot_h`,
  :attr:`~EstimatorProfile.boot_v`). GPS is fused when the boot milestone says (PX4
  ``position_s``, ArduPilot ``ekf_gps_s``) or ``reset_fusion_delay_s`` after a reset.
* AIDED -- fusing GPS. Entering it from UNAIDED, or after a long outage, the horizontal position
  is *reset* onto the GPS: the excess restarts from the receiver's accuracy (``gps_ratio_h``
  times the converged sigma) and converges back (:attr:`~EstimatorProfile.aided_h`): PX4's
  ODOMETRY sigma drops from ~150 m to 0.9 m within one message and is back at 0.21 m within ~5 s.
* DEAD_RECKONING -- the GPS was lost while aided (a GPS outage): the horizontal excess grows from
  where it was (:attr:`~EstimatorProfile.dead_reckoning_h`), the vertical one drifts to what the
  barometer alone gives. The position is still given for ``position_timeout_s`` (PX4 then stops
  GLOBAL_POSITION_INT) and counted as aided for ``aiding_timeout_s`` (then the estimator status
  flags drop the horizontal position). GPS is fused again ``refusion_delay_s`` after it is back.
* HELD -- ArduPilot only: ``hold_after_s`` into an outage EKF3 "stopped aiding" and holds a
  constant position; its estimate stays where it was and its excess stops growing.

Every number is a fit to transcripts of the real SITL binaries (tests/data/transcripts/:
``px4-boot``, ``px4-gps-outage``, ``px4-estimator-reset``, ``ardupilot-boot``,
``ardupilot-gps-outage``), given with each preset below. The laws are :class:`Growth` and
:class:`Convergence`; times are the caller's (wall) seconds, like the boot milestones.

What it must not do: no clock, no randomness, no MAVLink. It says what the estimator reports;
:mod:`sitl_mock.estimator` draws errors from it and :mod:`sitl_mock.vehicle` puts it on the wire.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

from .constants import Flavour
from .errors import ConfigError

__all__ = ["FIRMWARE_ESTIMATOR", "SITL_SIGMA_ENU_M", "Convergence", "EstimatorEvent",
           "EstimatorPhase", "EstimatorProfile", "EstimatorState", "EstimatorTimeline", "Growth"]


def _check(name: str, value: float, *, positive: bool = False) -> None:
    ok = math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        raise ConfigError(f"{name} must be a finite number {'>' if positive else '>='} 0, "
                          f"got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class Growth:
    """An excess sigma that grows from its value ``d0`` at the phase start:
    ``d(tau) = d0 + rate_m * (tau / 1 s) ** exponent`` (dead reckoning)."""

    rate_m: float
    exponent: float

    def __post_init__(self) -> None:
        _check("growth rate_m", self.rate_m)
        _check("growth exponent", self.exponent, positive=True)

    def at(self, d0_m: float, tau_s: float) -> float:
        return d0_m + self.rate_m * float(max(0.0, tau_s) ** self.exponent)


@dataclass(frozen=True, slots=True, kw_only=True)
class Convergence:
    """An excess sigma that relaxes from ``d0`` towards ``end_m``:
    ``d(tau) = end_m + (d0 - end_m) * (1 + tau / time_constant_s) ** -exponent``."""

    end_m: float = 0.0
    time_constant_s: float
    exponent: float

    def __post_init__(self) -> None:
        _check("convergence end_m", self.end_m)
        _check("convergence time_constant_s", self.time_constant_s, positive=True)
        _check("convergence exponent", self.exponent, positive=True)

    def at(self, d0_m: float, tau_s: float) -> float:
        shape = float((1.0 + max(0.0, tau_s) / self.time_constant_s) ** -self.exponent)
        return self.end_m + (d0_m - self.end_m) * shape


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorProfile:
    """How one firmware's estimator reports its position's uncertainty (see the module docstring).

    Attributes
    ----------
    boot_start_h_m, boot_start_v_m : excess sigma when the estimator (re)starts.
    boot_h, boot_v : the excess while UNAIDED (None: none, the vehicle reports its converged
        covariance, as ArduPilot does before EKF3 uses the GPS: its position is the GPS's then).
    aided_h, aided_v : convergence while fusing GPS.
    dead_reckoning_h, dead_reckoning_v : the excess in an outage (None: it stays as it was).
    gps_ratio_h, gps_ratio_v : the receiver's accuracy (GPS_RAW_INT h_acc, v_acc, and what a
        reset onto the GPS restarts from) over the converged sigma; 1: the same.
    reset_vertical_on_refusion : a reset after an outage also resets the height onto the GPS
        (PX4: yes; at boot its barometer height is kept).
    refusion_delay_s : GPS back -> fused again (and the position reset if the outage lasted
        longer than ``aiding_timeout_s``; a shorter one is just converged from).
    reset_fusion_delay_s : an estimator reset -> GPS fused (as long as at boot).
    position_timeout_s : into an outage, the estimator stops giving a position (PX4:
        GLOBAL_POSITION_INT stops); None: it never does (ArduPilot).
    aiding_timeout_s : into an outage, its status flags drop the horizontal position.
    hold_after_s : into an outage, the estimate is held constant (ArduPilot's constant-position
        mode); None: never.
    """

    boot_start_h_m: float = 0.0
    boot_start_v_m: float = 0.0
    boot_h: Growth | None = None
    boot_v: Convergence | None = None
    aided_h: Convergence
    aided_v: Convergence
    dead_reckoning_h: Growth | None = None
    dead_reckoning_v: Convergence | None = None
    gps_ratio_h: float = 1.0
    gps_ratio_v: float = 1.0
    reset_vertical_on_refusion: bool = False
    refusion_delay_s: float = 0.4
    reset_fusion_delay_s: float = 0.0
    position_timeout_s: float | None = None
    aiding_timeout_s: float = 8.0
    hold_after_s: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) or isinstance(value, int) and not isinstance(value, bool):
                _check(f"estimator.{f.name}", float(value))
        for name in ("gps_ratio_h", "gps_ratio_v"):
            if getattr(self, name) < 1.0:
                raise ConfigError(f"estimator.{name} must be >= 1 (the receiver is never better "
                                  f"than the estimate it feeds), got {getattr(self, name)!r}")

    @classmethod
    def firmware_like(cls, flavour: Flavour) -> EstimatorProfile:
        """The firmware's estimator, as its SITL binary reports it (:data:`FIRMWARE_ESTIMATOR`)."""
        return FIRMWARE_ESTIMATOR[flavour]


#: The converged 1-sigma (East, North, Up; m) of the SITL binaries the presets were fitted to:
#: configure a vehicle with it to report what the SITL reports. PX4 v1.15.2 SIH: ESTIMATOR_STATUS
#: pos_horiz_accuracy 0.2955 m = sqrt(2) * 0.209, pos_vert_accuracy 0.28 m (px4-* transcripts, 20 s
#: after GPS fusion). ArduCopter 4.8.0-dev SITL: GPS_RAW_INT h_acc = v_acc = 300 mm, the only
#: figure it sends (ardupilot-boot).
SITL_SIGMA_ENU_M: dict[Flavour, tuple[float, float, float]] = {
    Flavour.PX4: (0.209, 0.209, 0.28),
    Flavour.ARDUPILOT: (0.3, 0.3, 0.3),
}

#: Estimator profiles fitted to the SITL transcripts (excess sigmas on top of SITL_SIGMA_ENU_M;
#: the fit's worst error in sigma is given with each law).
#:
#: PX4 v1.15.2 SIH, four starts of EKF2 (the boots of px4-boot, px4-gps-outage and
#: px4-estimator-reset, and its ``ekf2 start`` from the shell) and one 40 s outage
#: (px4-gps-outage: SIM_GPS_USED 0):
#:
#: * UNAIDED: horizontal 0.38 + 0.497 t^1.598 (within 24 % from 5 s on; the first seconds differ
#:   by up to 50 % between boots; 0.5-0.75 m at start, 146-171 m per axis at fusion, 34-40 s
#:   after the estimator started); vertical from 10 m (ODOMETRY sz 10.0 at ``ekf2 start``),
#:   (1 + t/0.012)^-0.489 (within 14 % after the first 1.5 s).
#: * GPS fused (GLOBAL_POSITION_INT starts, ODOMETRY reset_counter jumps): the horizontal
#:   position reset to the receiver's eph, 0.9 m = 4.31 x 0.209, then (1 + t/0.574)^-1.205
#:   (within 5 %); the vertical kept, then (1 + t/0.278)^-0.875, as after an outage where it is
#:   reset to the receiver's epv, 1.78 m = 6.36 x 0.28 (both within 16 %).
#: * the GPS lost (GPS_RAW_INT fix_type 0): horizontal + 0.0768 t^1.653 (37 m per axis after
#:   40 s; within 24 %, the worst when EKF2 enters constant-position mode); vertical to
#:   0.411 m excess (0.5 m: barometer only), (1 + t/11.57)^-4.61; GLOBAL_POSITION_INT stops
#:   within 5.2-7.2 s, ESTIMATOR_STATUS flags 895 -> 229 within 7.8-8.8 s. The GPS back: fused
#:   and GLOBAL_POSITION_INT again 0.4 s later.
#: * a reset (``ekf2 stop``, ``ekf2 start``) is a boot of the estimator: GPS fused 40.4 s after
#:   (34.2, 36.4 and 38.5 s after the start in the three boots): 38 s.
#:
#: ArduCopter 4.8.0-dev SITL (ardupilot-boot, ardupilot-gps-outage: SIM_GPS1_ENABLE 0 for 40 s):
#: it reports no estimator covariance, only the receiver's h_acc/v_acc, which stay 300 mm with
#: fix_type 1 and 3 satellites through the outage. Its estimate (GLOBAL_POSITION_INT) is the GPS
#: position before EKF3 uses the GPS, drifts in an outage -- 0.0099 t^2.04 m per axis, fitted to
#: the one recorded drift taken as 1 sigma (3.1 m per axis after 15 s) -- and is held where it was
#: once EKF3 "stopped aiding" (15.3 s; EKF_STATUS_REPORT 831 -> 39 "EKF variance: position lost"
#: at 8.0 s -> 167), back on the GPS 0.4 s after the GPS returns ("EKF3 IMU0 is using GPS") and
#: within 2 s at the GPS position. Not recorded (no MAVLink way to restart EKF3 alone; a reboot is
#: a boot): after a reset it is taken to use the GPS as long after as at boot (EKF3 initialised
#: at 4.5 s, using GPS at 41.5 s: 37 s).
FIRMWARE_ESTIMATOR: dict[Flavour, EstimatorProfile] = {
    Flavour.PX4: EstimatorProfile(
        boot_start_h_m=0.38, boot_start_v_m=10.0,
        boot_h=Growth(rate_m=0.497, exponent=1.598),
        boot_v=Convergence(end_m=0.0, time_constant_s=0.012, exponent=0.489),
        aided_h=Convergence(time_constant_s=0.574, exponent=1.205),
        aided_v=Convergence(time_constant_s=0.278, exponent=0.875),
        dead_reckoning_h=Growth(rate_m=0.0768, exponent=1.653),
        dead_reckoning_v=Convergence(end_m=0.411, time_constant_s=11.57, exponent=4.61),
        gps_ratio_h=4.31, gps_ratio_v=6.36, reset_vertical_on_refusion=True,
        refusion_delay_s=0.4, reset_fusion_delay_s=38.0, position_timeout_s=6.0,
        aiding_timeout_s=8.3),
    Flavour.ARDUPILOT: EstimatorProfile(
        aided_h=Convergence(time_constant_s=0.3, exponent=2.0),
        aided_v=Convergence(time_constant_s=0.3, exponent=2.0),
        dead_reckoning_h=Growth(rate_m=0.0099, exponent=2.04),
        refusion_delay_s=0.4, reset_fusion_delay_s=37.0, aiding_timeout_s=8.0,
        hold_after_s=15.3),
}


class EstimatorPhase(enum.Enum):
    UNAIDED = "unaided"
    AIDED = "aided"
    DEAD_RECKONING = "dead_reckoning"
    HELD = "held"


class EstimatorEvent(enum.Enum):
    """What happens to the estimator, at one time (:meth:`EstimatorTimeline.events_between`)."""

    RESET = "reset"                  # the estimator restarted (an estimator reset fault)
    FUSED = "fused"                  # it fuses GPS (again)
    DEAD_RECKONING = "dead_reckoning"  # it lost the GPS while aided
    POSITION_LOST = "position_lost"  # position_timeout_s into an outage
    AIDING_LOST = "aiding_lost"      # aiding_timeout_s into an outage
    HELD = "held"                    # hold_after_s into an outage
    FIX_LOST = "fix_lost"            # the receiver lost its fix (an outage began)
    FIX_BACK = "fix_back"            # the receiver has its fix again


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorState:
    """The estimator at one time.

    segment : which phase interval of the timeline this is (0 at boot, +1 at every change):
        the estimator's error drift keeps one direction within a segment.
    reset_counter : resets of the position so far (PX4's ODOMETRY reset_counter).
    position_valid : it gives a position (PX4: GLOBAL_POSITION_INT is sent).
    horizontally_aided : its status counts the horizontal position as aided (flags, SYS_STATUS,
        ArduPilot's "Need Position Estimate").
    """

    phase: EstimatorPhase
    since_s: float
    excess_h_m: float
    excess_v_m: float
    segment: int
    reset_counter: int
    position_valid: bool
    horizontally_aided: bool


@dataclass(frozen=True, slots=True)
class _Segment:
    start_s: float
    phase: EstimatorPhase
    dh0_m: float
    dv0_m: float
    resets: int
    converged: bool = False  # UNAIDED at boot without an estimator profile: no excess at all


_INF = math.inf


class EstimatorTimeline:
    """The phases of one vehicle's estimator from its start, for given faults (pure).

    Parameters
    ----------
    profile : the firmware's estimator.
    sigma_h_m, sigma_v_m : the converged sigma per horizontal axis and up (what resets restart
        from are ``gps_ratio`` times these).
    start_s : the vehicle's start; ``gps_fix_s`` and ``fusion_s`` are absolute times of the
        receiver's first fix and of the estimator fusing GPS at boot.
    converged_at_boot : the boot reports no excess (the mock's fixed-covariance default): only
        faults (outages, resets) bring one.
    outages : GPS outage windows ``(start_s, end_s or None for good)``, absolute seconds.
    resets_s : times of estimator resets.
    """

    def __init__(self, *, profile: EstimatorProfile, sigma_h_m: float, sigma_v_m: float,
                 start_s: float, gps_fix_s: float, fusion_s: float, converged_at_boot: bool,
                 outages: Sequence[tuple[float, float | None]] = (),
                 resets_s: Sequence[float] = ()) -> None:
        self.profile = profile
        self.outages = tuple((float(s), None if e is None else float(e)) for s, e in outages)
        self.resets_s = tuple(float(r) for r in resets_s)
        self._start_s = start_s
        self._gps_fix_s = gps_fix_s
        self._reset_h_m = sigma_h_m * math.sqrt(profile.gps_ratio_h ** 2 - 1.0)
        self._reset_v_m = sigma_v_m * math.sqrt(profile.gps_ratio_v ** 2 - 1.0)
        self._outages = _merged(outages)
        self._segments = self._build(fusion_s, converged_at_boot,
                                     sorted(r for r in resets_s if r > start_s))
        self._starts = [s.start_s for s in self._segments]
        self._events = self._list_events()

    # ------------------------------------------------------------------ queries

    def state_at(self, t_s: float) -> EstimatorState:
        i = max(0, bisect.bisect_right(self._starts, t_s) - 1)
        seg = self._segments[i]
        tau = max(0.0, t_s - seg.start_s)
        dh, dv = self._excess(seg, tau)
        p = self.profile
        dr = seg.phase is EstimatorPhase.DEAD_RECKONING
        valid = (seg.phase in (EstimatorPhase.AIDED, EstimatorPhase.HELD)
                 or dr and (p.position_timeout_s is None or tau < p.position_timeout_s))
        aided = seg.phase is EstimatorPhase.AIDED or dr and tau < p.aiding_timeout_s
        return EstimatorState(phase=seg.phase, since_s=tau, excess_h_m=dh, excess_v_m=dv,
                              segment=i, reset_counter=seg.resets, position_valid=valid,
                              horizontally_aided=aided)

    def gps_fix(self, t_s: float) -> bool:
        """The receiver has a 3D fix at ``t_s`` (its first fix reached, no outage)."""
        return t_s >= self._gps_fix_s and self._outage_at(t_s) is None

    def in_outage(self, t_s: float) -> bool:
        return self._outage_at(t_s) is not None

    def events_between(self, after_s: float, until_s: float) -> list[tuple[float, EstimatorEvent]]:
        """The events in ``(after_s, until_s]``, in time order."""
        return [(t, e) for t, e in self._events if after_s < t <= until_s]

    def next_event_after(self, t_s: float) -> float | None:
        for t, _ in self._events:
            if t > t_s:
                return t
        return None

    @property
    def segments(self) -> int:
        return len(self._segments)

    # ------------------------------------------------------------------ construction

    def _excess(self, seg: _Segment, tau: float) -> tuple[float, float]:
        p = self.profile
        if seg.phase is EstimatorPhase.UNAIDED:
            if seg.converged:
                return 0.0, 0.0
            return (p.boot_h.at(seg.dh0_m, tau) if p.boot_h else 0.0,
                    p.boot_v.at(seg.dv0_m, tau) if p.boot_v else 0.0)
        if seg.phase is EstimatorPhase.AIDED:
            return p.aided_h.at(seg.dh0_m, tau), p.aided_v.at(seg.dv0_m, tau)
        if seg.phase is EstimatorPhase.DEAD_RECKONING:
            return (p.dead_reckoning_h.at(seg.dh0_m, tau) if p.dead_reckoning_h else seg.dh0_m,
                    p.dead_reckoning_v.at(seg.dv0_m, tau) if p.dead_reckoning_v else seg.dv0_m)
        return seg.dh0_m, seg.dv0_m  # HELD

    def _outage_at(self, t_s: float) -> tuple[float, float] | None:
        for start, end in self._outages:
            if start <= t_s < end:
                return start, end
        return None

    def _fusion_time(self, not_before_s: float) -> float | None:
        """The first time from ``not_before_s`` the GPS has been back for ``refusion_delay_s``."""
        t, d = not_before_s, self.profile.refusion_delay_s
        for start, end in self._outages:
            if end <= t - d:
                continue
            if start > t:
                break
            if end == _INF:
                return None
            t = end + d
        return t

    def _next_loss(self, after_s: float) -> float | None:
        for start, _ in self._outages:
            if start >= after_s:
                return start
        return None

    def _build(self, fusion_s: float, converged: bool, resets: list[float]) -> list[_Segment]:
        p = self.profile
        segs = [_Segment(self._start_s, EstimatorPhase.UNAIDED, p.boot_start_h_m,
                         p.boot_start_v_m, 0, converged)]
        fuse_not_before = fusion_s
        for _ in range(10_000):  # a bound, not a limit: a few segments per fault
            cur = segs[-1]
            nxt: tuple[float, EstimatorPhase] | None = None
            if cur.phase is EstimatorPhase.AIDED:
                loss = self._next_loss(cur.start_s)
                nxt = None if loss is None else (loss, EstimatorPhase.DEAD_RECKONING)
            else:
                fuse = self._fusion_time(fuse_not_before if cur.phase is EstimatorPhase.UNAIDED
                                         else cur.start_s)
                nxt = None if fuse is None else (fuse, EstimatorPhase.AIDED)
                if (cur.phase is EstimatorPhase.DEAD_RECKONING and p.hold_after_s is not None
                        and (fuse is None or cur.start_s + p.hold_after_s < fuse)):
                    nxt = (cur.start_s + p.hold_after_s, EstimatorPhase.HELD)
            reset = next((r for r in resets if r > cur.start_s), None)
            if reset is not None and (nxt is None or reset <= nxt[0]):
                segs.append(_Segment(reset, EstimatorPhase.UNAIDED, p.boot_start_h_m,
                                     p.boot_start_v_m, cur.resets + 1))
                fuse_not_before = reset + p.reset_fusion_delay_s
                continue
            if nxt is None:
                return segs
            t, phase = nxt
            dh, dv = self._excess(cur, t - cur.start_s)
            if phase is EstimatorPhase.AIDED:
                if cur.phase is EstimatorPhase.UNAIDED:
                    # Onto the GPS horizontally; the barometer's height is kept.
                    onto_gps = not cur.converged
                    dh0, dv0 = (self._reset_h_m, dv) if onto_gps else (0.0, 0.0)
                else:
                    # After an outage: reset only if it outlasted the aiding timeout (a held
                    # estimate always has).
                    onto_gps = (cur.phase is EstimatorPhase.HELD
                                or t - cur.start_s - p.refusion_delay_s >= p.aiding_timeout_s)
                    dh0 = self._reset_h_m if onto_gps else dh
                    dv0 = self._reset_v_m if onto_gps and p.reset_vertical_on_refusion else dv
                segs.append(_Segment(t, phase, dh0, dv0, cur.resets + int(onto_gps)))
            else:
                segs.append(_Segment(t, phase, dh, dv, cur.resets))
        raise AssertionError("estimator timeline did not settle")  # pragma: no cover

    def _list_events(self) -> list[tuple[float, EstimatorEvent]]:
        p = self.profile
        entry = {EstimatorPhase.AIDED: EstimatorEvent.FUSED,
                 EstimatorPhase.DEAD_RECKONING: EstimatorEvent.DEAD_RECKONING,
                 EstimatorPhase.HELD: EstimatorEvent.HELD,
                 EstimatorPhase.UNAIDED: EstimatorEvent.RESET}
        events: list[tuple[float, EstimatorEvent]] = []
        # The receiver's events first: at one time, the fix goes before the estimator reacts.
        for start, end in self._outages:
            if end > self._gps_fix_s:
                events.append((max(start, self._gps_fix_s), EstimatorEvent.FIX_LOST))
                if end != _INF:
                    events.append((end, EstimatorEvent.FIX_BACK))
        for i, seg in enumerate(self._segments):
            end = self._starts[i + 1] if i + 1 < len(self._segments) else _INF
            if i > 0:
                events.append((seg.start_s, entry[seg.phase]))
            if seg.phase is EstimatorPhase.DEAD_RECKONING:
                for dt, ev in ((p.position_timeout_s, EstimatorEvent.POSITION_LOST),
                               (p.aiding_timeout_s, EstimatorEvent.AIDING_LOST)):
                    if dt is not None and seg.start_s + dt < end:
                        events.append((seg.start_s + dt, ev))
        return sorted(events, key=lambda e: e[0])  # stable


def _merged(windows: Sequence[tuple[float, float | None]]) -> list[tuple[float, float]]:
    """Outage windows sorted and merged, ``None`` ends as infinity."""
    out: list[tuple[float, float]] = []
    for start, end in sorted((float(s), _INF if e is None else float(e)) for s, e in windows):
        if end <= start:
            continue
        if out and start <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], end))
        else:
            out.append((start, end))
    return out
