"""A forecast of each vehicle's position covariance: how it is changing, and what to expect in dt.

What this is for: the registry feeds every vehicle's covariance samples (and its GPS receiver's
own accuracy) to one :class:`CovarianceForecaster`; it answers, for a vehicle and a horizon
``dt_s >= 0``, the covariance expected at ``now_s + dt_s`` with the regime it is in (settled,
converging, awaiting fusion, growing, just reset) and a band of plausible sigma
(:meth:`~CovarianceForecaster.forecast`), and when the vehicle is expected to settle, for the
operator (:meth:`~CovarianceForecaster.settle`: "sigma 158 m -> 3.0 m in ~4 s", "sigma 130 m ->
0.90 m once the estimator fuses its GPS fix: in ~12 s (0-27 s)").

What it must not do: read clocks (every time is passed in, monotonic seconds, the registry's),
look at MAVLink messages (the registry decodes them), or decide anything about allocation.

Theory of operation
-------------------
Each vehicle has one history, of one covariance source: a sample of another source (the registry
switched from ODOMETRY to GPS_RAW_INT accuracy) starts it afresh. Horizontal sigma (per axis,
sqrt of the mean of the east and north variances) and vertical sigma are tracked apart, in log.

* Segments. A fall by more than ``jump_ratio`` between consecutive samples (the collapse when an
  estimator starts fusing GPS, a reset) starts a new segment: what came before says nothing about
  the trend now. So does such a rise if the two samples were at most ``jump_gap_s`` apart (a
  reset); over a longer gap it is taken for fast growth (a thinned stream of a dead-reckoning
  estimator) and stays in the trend. A jump across at most ``jump_gap_s`` is labelled
  ``Regime.JUST_RESET`` for ``reset_hold_s``.
* Trend. Theil-Sen slopes (the median of the pairwise slopes, robust to outliers) over the last
  ``window_s`` of the segment, and at least its last ``min_samples``: of sigma in metres per
  second (the forecast: a straight line in metres, which the benchmark preferred to one in log:
  dead reckoning grows about as t^1.5, not exponentially) and of log sigma (the regime and its
  spread). A fall goes on at the slower of the window's rate and that of its newest half (a
  settling estimator decelerates). Fewer than ``min_samples``, or over less than
  ``min_span_s``: no trend, sigma persists.
* Settled level. Whenever the log slope is within ``flat_per_s`` over at least ``settle_span_s``,
  the median of the window is the vehicle's settled level (kept until the source changes). A
  falling trend stops there (at ``min_sigma_m`` while there is none), or at the last sample if
  that is already lower.
* The receiver's evidence. While the source is an estimator's (ODOMETRY, ESTIMATOR_STATUS,
  GLOBAL_POSITION_INT_COV) and the latest GPS_RAW_INT (at most ``receiver_freshness_s`` old) has
  a 3-D fix whose accuracy is ``evidence_ratio`` times below the estimator's sigma, the estimator
  is expected to converge: to its settled level if it has one, else to the receiver's accuracy
  (conservative: PX4 SITL settles at 0.21 m per axis with h_acc 0.9 m). If sigma is already
  falling (``Regime.CONVERGING``), the trend takes it there. If it is not (the estimator is
  dead-reckoning, not yet fusing: ``Regime.AWAITING_FUSION``), it will fall once it fuses the
  fix, and when is uncertain: the wait, counted from when the evidence began, is taken as
  uniform on ``boot_wait_s`` (no settled level yet) or
  ``recovery_wait_s`` (it had settled: a GPS outage or reset), memoryless with a mean of half the
  range's width once past its end. The forecast is the converged level once P(fused by
  ``now_s + dt_s``) >= 1/2 (the median of the two outcomes), the trend before; the probability is
  in :attr:`CovarianceForecast.p_converged`. Why a wait and those ranges: PX4's EKF2 fuses GNSS
  only after its checks have passed for ``EKF2_REQ_GPS_H`` (10 s by default; at rest its drift
  checks are low-pass filtered over 10 s), in flight after half of that; PX4 v1.15.2 SIH SITL
  fused 34 s after its first 3-D fix in all three recorded boots (``tests/data/transcripts/
  px4-{boot,arming,start}.json``: ODOMETRY sigma grows 0.5 -> 130 m while GPS_RAW_INT says
  h_acc 0.9 m, then 0.3 m), ArduCopter's EKF3 31 s after its ("EKF3 IMU0 is using GPS").
  Forecasting convergence at once instead is *worse than persistence* on those boots (below).
* The forecast covariance is the last sample's, scaled per axis group (``S C S``, ``S`` =
  diag(kh, kh, kv)): correlations and the east/north shape are kept. Sigma never exceeds
  ``codec.MAX_POSITION_SIGMA_M``.
* The band (:attr:`CovarianceForecast.horizontal_band_m`) spans the outcomes considered (the
  trend, the trend stopping now, the converged level while waiting, and a fifth of the
  receiver's accuracy while that is the target: PX4 SITL settles at 0.23 x h_acc), widened by
  twice the robust scatter of the window about its log trend plus twice the spread of its log
  slopes times the horizon (a factor 2 each way with no trend yet). Its coverage is measured in
  the benchmark below.

How it is meant to be fed (by ``VehicleRegistry``; not wired in yet)
--------------------------------------------------------------------
* After every accepted GLOBAL_POSITION_INT_COV, ODOMETRY, GPS_RAW_INT or ESTIMATOR_STATUS:
  ``cov, source, source_time_s = select_covariance(samples, ref_time_s=now_s, config=...)``
  and :meth:`~CovarianceForecaster.observe` ``(key, time_s=source_time_s, cov_enu_m2=cov,
  source=source)``. ``cov`` is the local ENU covariance (``cov_local_enu_m2``), m^2. The same
  sample fed again (same time and covariance, e.g. after a GPS_RAW_INT while ODOMETRY stays the
  source) is ignored; an older time is ignored as out of order. Feeding the ``DEFAULT`` source
  is harmless (it is constant).
* After every accepted GPS_RAW_INT also :meth:`~CovarianceForecaster.observe_receiver` ``(key,
  time_s=now_s, fix_type=gps.fix_type, h_acc_m=gps.h_acc_m, v_acc_m=gps.v_acc_m)`` (the codec's
  values: ``None`` without a 3-D fix or when the receiver gives none).
* On ``RegistryEventKind.VEHICLE_REBOOTED`` (and when a vehicle is dropped):
  :meth:`~CovarianceForecaster.forget` ``(key)``.
* Ask :meth:`~CovarianceForecaster.forecast` ``(key, now_s, dt_s)`` at decision time (``dt_s``
  e.g. the time until a vehicle would reach its task) and :meth:`~CovarianceForecaster.settle`
  for a status line.

Measured (``python benchmarks/forecast.py``, 20 seeds of each synthetic kind): mean
|ln(sigma forecast / sigma true)| / share of forecasts on the wrong side of persistence
(forecast and truth both move > 10 % from the last sample, in opposite directions); horizontal
sigma; ``this module`` is :class:`CovarianceForecaster` with its defaults.

    | histories | forecaster | dt 1 s | dt 2 s | dt 5 s | dt 10 s |
    |---|---|---|---|---|---|
    | PX4 SITL (3 boots) | persistence | 0.91 / 0 % | 1.18 / 0 % | 1.41 / 0 % | 2.42 / 0 % |
    |  | trend | 0.91 / 0 % | 1.11 / 7 % | 1.30 / 8 % | 2.33 / 16 % |
    |  | fused at once | 0.91 / 0 % | 2.08 / 34 % | 2.51 / 42 % | 2.83 / 35 % |
    |  | this module | 0.91 / 0 % | 1.11 / 7 % | 1.30 / 8 % | 1.48 / 0 % |
    | synthetic boot | persistence | 0.15 / 0 % | 0.28 / 0 % | 0.65 / 0 % | 1.18 / 0 % |
    |  | trend | 0.12 / 0 % | 0.23 / 2 % | 0.58 / 8 % | 1.17 / 15 % |
    |  | fused at once | 1.23 / 17 % | 1.26 / 29 % | 1.36 / 29 % | 1.43 / 25 % |
    |  | this module | 0.12 / 0 % | 0.22 / 2 % | 0.46 / 5 % | 0.92 / 11 % |
    | synthetic reset | persistence | 0.08 / 0 % | 0.14 / 0 % | 0.24 / 0 % | 0.31 / 0 % |
    |  | trend | 0.09 / 0 % | 0.15 / 0 % | 0.21 / 0 % | 0.25 / 0 % |
    |  | fused at once | 0.10 / 0 % | 0.15 / 0 % | 0.19 / 0 % | 0.22 / 0 % |
    |  | this module | 0.09 / 0 % | 0.15 / 0 % | 0.19 / 0 % | 0.22 / 0 % |
    | synthetic outage | persistence | 0.13 / 0 % | 0.26 / 0 % | 0.63 / 0 % | 1.23 / 0 % |
    |  | trend | 0.11 / 0 % | 0.23 / 3 % | 0.57 / 7 % | 1.22 / 13 % |
    |  | fused at once | 0.19 / 1 % | 0.22 / 2 % | 0.44 / 4 % | 1.01 / 10 % |
    |  | this module | 0.11 / 0 % | 0.22 / 3 % | 0.44 / 4 % | 1.01 / 10 % |
    | synthetic gps drift | persistence | 0.05 / 0 % | 0.09 / 0 % | 0.22 / 0 % | 0.46 / 0 % |
    |  | trend | 0.04 / 0 % | 0.08 / 0 % | 0.20 / 2 % | 0.43 / 9 % |
    |  | fused at once | 0.04 / 0 % | 0.08 / 0 % | 0.20 / 2 % | 0.43 / 9 % |
    |  | this module | 0.04 / 0 % | 0.08 / 0 % | 0.20 / 2 % | 0.43 / 9 % |
    | all synthetic | persistence | 0.09 / 0 % | 0.16 / 0 % | 0.37 / 0 % | 0.69 / 0 % |
    |  | trend | 0.08 / 0 % | 0.14 / 1 % | 0.33 / 4 % | 0.66 / 8 % |
    |  | fused at once | 0.32 / 4 % | 0.35 / 6 % | 0.45 / 7 % | 0.66 / 9 % |
    |  | this module | 0.08 / 0 % | 0.14 / 1 % | 0.27 / 2 % | 0.56 / 7 % |
    | ArduCopter SITL (3) | every one | - | - | 0.00 / 0 % | 0.00 / 0 % |
    | synthetic steady | every one | 0.02 / 0 % | 0.02 / 0 % | 0.02 / 0 % | 0.02 / 0 % |

``trend``: the linear Theil-Sen trend alone (slow rises kept, falls damped); ``fused at once``:
the same with the receiver's evidence taken as convergence now. Forecasts scored on PX4 per dt:
15, 44, 72, 69 (the transcripts are thinned to a message per ~5 s per kind); synthetic: 6900,
6800, 6500, 6000. More rows (a trend in log sigma, memoryless waits of 10 and 30 s, the
ablations of the settled target and of the median) are in the command's output; none beats this
module's choice on the PX4 boots or pooled. The wait prior is where the gain is, and it is a
prior, drawn from two SITL firmwares: a vaguer one (U(5,60) s at boot, U(0,20) s after) scores
0.33 / 0.61 pooled at dt 5 / 10 s (this module: 0.27 / 0.56) and, on the PX4 boots, never
expects the fusion within 10 s (2.33 at dt 10 s, the trend's figure).

Share of true sigma inside ``horizontal_band_m`` (the band is too narrow at long horizons, and on
the thinned PX4 stream before it has three samples to fit, where the truth grows x3-x60):

    | histories | dt 1 s | dt 2 s | dt 5 s | dt 10 s |
    |---|---|---|---|---|
    | PX4 SITL boots | 60 % | 57 % | 65 % | 62 % |
    | synthetic boot | 95 % | 95 % | 95 % | 94 % |
    | synthetic reset | 94 % | 94 % | 88 % | 82 % |
    | synthetic outage | 93 % | 93 % | 86 % | 74 % |
    | synthetic gps drift | 92 % | 86 % | 78 % | 68 % |
    | all synthetic | 94 % | 93 % | 89 % | 82 % |

The vertical sigma, forecast the same way with ``v_acc`` (evidence only during PX4's first
second, while its vertical sigma is 10 m, before the height reset; then it is below 1.78 m), does
not beat persistence on the PX4 boots:

    | PX4 SITL, vertical | dt 1 s | dt 2 s | dt 5 s | dt 10 s |
    |---|---|---|---|---|
    | persistence (vertical) | 2.35 / 0 % | 1.05 / 0 % | 0.81 / 0 % | 1.10 / 0 % |
    | this module (vertical) | 2.35 / 0 % | 1.05 / 0 % | 0.83 / 0 % | 1.14 / 0 % |
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_alloc.errors import InputError
from gcs_alloc.mavlink_vocab import GpsFixType
from gcs_alloc.telemetry.codec import MAX_POSITION_SIGMA_M, MAX_POSITION_VARIANCE_M2
from gcs_alloc.telemetry.state import CovarianceSource, VehicleKey

__all__ = [
    "ESTIMATOR_SOURCES",
    "CovarianceForecast",
    "CovarianceForecaster",
    "ForecastBasis",
    "ForecastConfig",
    "ObserveStatus",
    "Regime",
    "SettleEstimate",
]

ESTIMATOR_SOURCES: Final = frozenset({
    CovarianceSource.GLOBAL_POSITION_INT_COV,
    CovarianceSource.ODOMETRY,
    CovarianceSource.ESTIMATOR_STATUS,
})
"""Sources that are an estimator's own covariance: the ones a receiver's fix can be evidence on."""

_MAX_FIT_POINTS: Final = 24  # Theil-Sen over at most this many samples (evenly strided)
_MIN_STORED_SPACING_S: Final = 0.1  # a sample this close to the last appended one replaces it
#: A track is fitted again at most this often as samples come (and always before a query): the
#: registry feeds every covariance message, 30-50 a second per PX4 vehicle. Fitting at each one
#: cost 2.4 ms per message (tested on one ODOMETRY stream at 33 Hz); a fit a second, the settled
#: level kept up to date within it.
_FIT_PERIOD_S: Final = 1.0
_TIME_TOLERANCE_S: Final = 1e-9
_LOG_MAX_SIGMA: Final = math.log(MAX_POSITION_SIGMA_M)
_NO_TREND_SPREAD: Final = math.log(2.0)
# An estimator fusing the fix (with the IMU, the barometer) settles below the receiver's own
# figure: PX4 v1.15.2 SITL at 0.23 x h_acc. The band reaches this far below it.
_BELOW_RECEIVER: Final = 5.0


class Regime(StrEnum):
    """What a vehicle's sigma is doing. Values appear in logs and status lines: keep them stable."""

    UNKNOWN = "unknown"  # too few samples since the source began or the last jump
    SETTLED = "settled"  # flat within ForecastConfig.flat_per_s
    CONVERGING = "converging"  # falling (toward the receiver's level, with its evidence)
    AWAITING_FUSION = "awaiting_fusion"  # not falling, but a good fix far below: it will, later
    GROWING = "growing"  # rising, with no evidence that it will stop
    JUST_RESET = "just_reset"  # jumped by more than jump_ratio within reset_hold_s


class ForecastBasis(StrEnum):
    """What a forecast rests on."""

    PERSISTENCE = "persistence"  # no trend yet: sigma as last reported
    TREND = "trend"  # the vehicle's own recent trend
    RECEIVER = "receiver"  # the level the receiver's fix says the estimator will converge to


class ObserveStatus(StrEnum):
    """What :meth:`CovarianceForecaster.observe` / ``observe_receiver`` did with a sample."""

    ACCEPTED = "accepted"
    RESTARTED = "restarted"  # another source than the history's: the history starts with it
    DUPLICATE = "duplicate"  # the same time and values as the last one: ignored
    OUT_OF_ORDER = "out_of_order"  # older than the last one: ignored


def _check_number(owner: str, name: str, value: object, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{owner}: {name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (v <= 0.0 if positive else v < 0.0):
        raise InputError(f"{owner}: {name} must be finite and {'>' if positive else '>='} 0, "
                         f"got {value!r}")
    return v


def _check_time(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{owner}: {name} must be a finite number of seconds, got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True, kw_only=True)
class ForecastConfig:
    """Settings of the forecaster; the defaults are the benchmark's choice (module docstring).

    Parameters
    ----------
    window_s, min_samples, min_span_s
        The trend is fitted over the last ``window_s`` of the segment, at least its last
        ``min_samples``; fewer samples, or spanning less than ``min_span_s``, give no trend.
    jump_ratio, jump_gap_s, reset_hold_s
        A fall by more than ``jump_ratio`` between consecutive samples starts a segment, and so
        does such a rise if they were at most ``jump_gap_s`` apart; either is a reset (labelled
        so for ``reset_hold_s``) if they were that close.
    flat_per_s, settle_span_s
        A log-sigma slope within +-``flat_per_s`` (per second) over at least ``settle_span_s``
        is settled.
    min_sigma_m
        How far a falling trend may go while the vehicle has no settled level.
    evidence_ratio, receiver_freshness_s
        A GPS_RAW_INT at most ``receiver_freshness_s`` old with a 3-D fix and an accuracy
        ``evidence_ratio`` times below an estimator's sigma says the estimator will converge.
    boot_wait_s, recovery_wait_s
        (earliest, latest) seconds, from when that evidence began, until the estimator fuses
        the fix: before it ever settled, and after (0, 0: at once).
    """

    window_s: float = 10.0
    min_samples: int = 3
    min_span_s: float = 1.0
    jump_ratio: float = 3.0
    jump_gap_s: float = 2.0
    reset_hold_s: float = 5.0
    flat_per_s: float = 0.01
    settle_span_s: float = 3.0
    min_sigma_m: float = 0.05
    evidence_ratio: float = 3.0
    receiver_freshness_s: float = 10.0
    boot_wait_s: tuple[float, float] = (10.0, 40.0)
    recovery_wait_s: tuple[float, float] = (0.0, 10.0)

    def __post_init__(self) -> None:
        owner = "ForecastConfig"
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("wait_s"):
                if not isinstance(value, tuple) or len(value) != 2:
                    raise InputError(f"{owner}: {f.name} must be (earliest_s, latest_s), "
                                     f"got {value!r}")
                lo = _check_number(owner, f"{f.name}[0]", value[0], positive=False)
                hi = _check_number(owner, f"{f.name}[1]", value[1], positive=False)
                if hi < lo:
                    raise InputError(f"{owner}: {f.name} must have earliest <= latest, "
                                     f"got {value!r}")
            elif f.name == "min_samples":
                if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                    raise InputError(f"{owner}: min_samples must be an int >= 2, got {value!r}")
            else:
                _check_number(owner, f.name, value)
        if self.jump_ratio <= 1.0 or self.evidence_ratio <= 1.0:
            raise InputError(f"{owner}: jump_ratio and evidence_ratio must be > 1, got "
                             f"{self.jump_ratio!r}, {self.evidence_ratio!r}")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class CovarianceForecast:
    """The covariance expected for one vehicle at ``time_s`` (array read-only).

    Attributes
    ----------
    time_s
        ``now_s + dt_s``: when the forecast is for.
    sample_time_s
        The time of the last sample it extrapolates from.
    cov_enu_m2 : numpy.ndarray (3, 3)
        The covariance expected at ``time_s``, m^2, on the axes of the samples fed.
    horizontal_sigma_m, vertical_sigma_m
        Its 1-sigma per axis: sqrt of the mean of the east and north variances; sqrt(up).
    horizontal_band_m
        (low, high) horizontal sigma the forecast holds plausible (coverage: module docstring).
    regime, vertical_regime
        What the horizontal (vertical) sigma is doing now.
    basis
        What the horizontal forecast rests on.
    converged_sigma_m
        The horizontal sigma the receiver's fix says the estimator will converge to (``None``
        without that evidence).
    p_converged
        While the estimator is not yet fusing that fix: P(it has by ``time_s``) under the wait
        prior; 1.0 while it already converges, ``None`` without the evidence.
    """

    key: VehicleKey
    source: CovarianceSource
    time_s: float
    sample_time_s: float
    cov_enu_m2: NDArray[np.float64]
    horizontal_sigma_m: float
    vertical_sigma_m: float
    horizontal_band_m: tuple[float, float]
    regime: Regime
    vertical_regime: Regime
    basis: ForecastBasis
    converged_sigma_m: float | None
    p_converged: float | None

    def __post_init__(self) -> None:
        arr = np.array(self.cov_enu_m2, dtype=np.float64, copy=True)
        arr.setflags(write=False)
        object.__setattr__(self, "cov_enu_m2", arr)


@dataclass(frozen=True, slots=True, kw_only=True)
class SettleEstimate:
    """When a vehicle's horizontal sigma is expected to reach ``target_sigma_m``.

    ``eta_s``: seconds from the query's ``now_s`` (0: already there; ``None``: not expected, e.g.
    growing with no evidence that it will stop, or a target below the level it converges to).
    ``eta_range_s``: (earliest, latest) while the estimator waits to fuse its fix (the wait
    prior's remaining range), else ``None``. :meth:`describe` is a line for the operator.
    """

    key: VehicleKey
    source: CovarianceSource
    sigma_now_m: float
    target_sigma_m: float | None
    eta_s: float | None
    eta_range_s: tuple[float, float] | None
    regime: Regime
    basis: ForecastBasis

    def describe(self) -> str:
        """E.g. ``"sigma 130 m -> 0.9 m once the estimator fuses its GPS fix: in ~12 s (0-27
        s)"``, ``"sigma 4.2 m -> 0.3 m in ~3 s"``, ``"sigma 0.21 m: settled"``."""
        now = f"sigma {_m(self.sigma_now_m)}"
        target = self.target_sigma_m
        if self.eta_s == 0.0:
            if self.regime is Regime.SETTLED or target is None:
                return f"{now}: settled"
            return f"{now}: at or below {_m(target)}"
        if target is None or self.eta_s is None:
            why = {Regime.GROWING: "growing, no sign it will stop",
                   Regime.JUST_RESET: "just reset, no trend yet",
                   Regime.UNKNOWN: "too few samples to tell"}.get(self.regime)
            if why is None:
                why = "no level known" if target is None else f"not expected to reach {_m(target)}"
            return f"{now}: {why}"
        to = f"{now} -> {_m(target)}"
        if self.eta_range_s is not None:
            lo, hi = self.eta_range_s
            return (f"{to} once the estimator fuses its GPS fix: in ~{self.eta_s:.0f} s "
                    f"({lo:.0f}-{hi:.0f} s)")
        return f"{to} in ~{self.eta_s:.0f} s"


def _m(sigma_m: float) -> str:
    if sigma_m >= 10.0:
        return f"{sigma_m:.0f} m"
    return f"{sigma_m:.1f} m" if sigma_m >= 1.0 else f"{sigma_m:.2f} m"


@functools.cache
def _pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    i, j = np.triu_indices(n, k=1)
    return i, j


@functools.cache
def _strided(n: int) -> NDArray[np.intp]:
    """``_MAX_FIT_POINTS`` indices of ``n`` samples, evenly strided, the newest always in."""
    return np.unique(np.round(np.linspace(0, n - 1, _MAX_FIT_POINTS)).astype(int))


def _median(x: NDArray[np.float64]) -> float:
    """``np.median(x)`` of a non-empty 1-D array, bit for bit (the middle of one sort, or the
    mean of the middle two), without its overhead (~50 us a call, three calls a fit)."""
    s = np.sort(x)
    n = len(s)
    if math.isnan(s[-1]):  # np.sort puts NaN last; np.median of anything with NaN is NaN
        return math.nan
    h = n // 2
    return float(s[h]) if n % 2 else float((s[h - 1] + s[h]) / 2)


def _quantiles(s: NDArray[np.float64]) -> tuple[float, float, float]:
    """The 25th, 50th and 75th percentiles of ``s`` (numpy's linear interpolation), from one
    sort: ``np.percentile`` costs ~0.3 ms a call in overhead on these few hundred slopes."""
    s = np.sort(s)
    last = len(s) - 1

    def at(q: float) -> float:
        x = q * last
        lo = math.floor(x)
        hi = min(lo + 1, last)
        return float(s[lo] + (s[hi] - s[lo]) * (x - lo))

    return at(0.25), at(0.5), at(0.75)


def _theil_sen(t: NDArray[np.float64], y: NDArray[np.float64]
               ) -> tuple[float, float] | None:
    """(median pairwise slope, its spread: IQR / 1.349) over pairs with distinct times."""
    i, j = _pairs(len(t))
    dt = t[j] - t[i]
    keep = dt > _TIME_TOLERANCE_S
    if not keep.any():
        return None
    if keep.all():  # the usual case: every pair has distinct times (the same slopes, unmasked)
        s = (y[j] - y[i]) / dt
    else:
        s = (y[j][keep] - y[i][keep]) / dt[keep]
    q1, med, q3 = _quantiles(s)
    return med, (q3 - q1) / 1.349


@dataclass(slots=True)
class _Track:
    """One axis group (horizontal or vertical) of one vehicle's history (private, mutable).

    ``t``/``y``: the current segment's kept samples (time s, log sigma), the newest last; only
    what the window needs is kept. Slopes are per second, of sigma (``slope_m_s``) and of log
    sigma (``slope_log``); ``None`` while there is no trend.
    """

    t: deque[float] = field(default_factory=deque)
    y: deque[float] = field(default_factory=deque)
    last_t: float = -math.inf
    last_y: float = 0.0
    appended_s: float = -math.inf  # when the newest kept sample was appended (not replaced)
    reset_at_s: float | None = None
    slope_m_s: float | None = None
    slope_recent_m_s: float | None = None
    slope_log: float | None = None
    slope_log_spread: float = 0.0
    scatter_log: float = 0.0
    settled: float | None = None  # log sigma
    evidence_since_s: float | None = None
    fitted_at_s: float = -math.inf
    dirty: bool = False

    def add(self, time_s: float, y: float, cfg: ForecastConfig) -> None:
        jump = math.log(cfg.jump_ratio)
        quick = time_s - self.last_t <= cfg.jump_gap_s
        segment = False
        if self.t and (self.last_y - y > jump or (y - self.last_y > jump and quick)):
            self.reset_at_s = time_s if quick else None
            self.t.clear()
            self.y.clear()
            segment = True
        if self.t and time_s - self.appended_s < _MIN_STORED_SPACING_S:
            self.t[-1], self.y[-1] = time_s, y  # a burst: its newest sample stands for it
        else:
            self.t.append(time_s)
            self.y.append(y)
            self.appended_s = time_s
        self.last_t, self.last_y = time_s, y
        while len(self.t) > cfg.min_samples and time_s - self.t[0] > cfg.window_s:
            self.t.popleft()
            self.y.popleft()
        self.dirty = True
        if segment or time_s - self.fitted_at_s >= _FIT_PERIOD_S:
            self._fit(cfg)

    def fitted(self, cfg: ForecastConfig) -> _Track:
        """This track with its fit up to its newest sample (for a query)."""
        if self.dirty:
            self._fit(cfg)
        return self

    def _fit(self, cfg: ForecastConfig) -> None:
        self.dirty = False
        self.fitted_at_s = self.last_t
        self.slope_m_s = self.slope_recent_m_s = self.slope_log = None
        n = len(self.t)
        span = self.t[-1] - self.t[0] if n else 0.0
        if n < cfg.min_samples or span < cfg.min_span_s:
            return
        t = np.fromiter(self.t, dtype=np.float64, count=n)
        y = np.fromiter(self.y, dtype=np.float64, count=n)
        if n > _MAX_FIT_POINTS:  # evenly strided, the newest always in
            pick = _strided(n)
            t, y = t[pick], y[pick]
        fit_log = _theil_sen(t, y)
        fit_m = _theil_sen(t, np.exp(y))
        if fit_log is None or fit_m is None:
            return
        self.slope_log, self.slope_log_spread = fit_log
        self.slope_m_s = fit_m[0]
        half = len(t) // 2
        fit_recent = _theil_sen(t[half:], np.exp(y[half:]))
        self.slope_recent_m_s = None if fit_recent is None else fit_recent[0]
        resid = y - self.slope_log * t
        resid -= _median(resid)
        self.scatter_log = float(1.4826 * _median(np.abs(resid)))
        if abs(self.slope_log) <= cfg.flat_per_s and span >= cfg.settle_span_s:
            self.settled = _median(y)

    def regime(self, now_s: float, evidence: bool, cfg: ForecastConfig) -> Regime:
        if self.reset_at_s is not None and now_s - self.reset_at_s <= cfg.reset_hold_s:
            return Regime.JUST_RESET
        if evidence:
            return Regime.CONVERGING if self.falling(cfg) else Regime.AWAITING_FUSION
        if self.slope_log is None:
            return Regime.UNKNOWN
        if self.slope_log > cfg.flat_per_s:
            return Regime.GROWING
        if self.slope_log < -cfg.flat_per_s:
            return Regime.CONVERGING
        return Regime.SETTLED

    def floor(self, target: float | None, cfg: ForecastConfig) -> float:
        """Where a falling trend stops (log sigma)."""
        if self.settled is not None:
            f = self.settled
        elif target is not None:
            f = target
        else:
            f = math.log(cfg.min_sigma_m)
        return min(f, self.last_y)

    def rate_m_s(self) -> float | None:
        """The trend's slope, m/s; a fall goes on at the slower of the window's rate and its
        newest half's (a settling estimator decelerates; a straight line would overshoot)."""
        b, r = self.slope_m_s, self.slope_recent_m_s
        if b is not None and b < 0.0 and r is not None:
            return max(b, min(r, 0.0))
        return b

    def trend(self, horizon_s: float, target: float | None, cfg: ForecastConfig) -> float:
        """Log sigma after ``horizon_s`` along the trend (the last sample without one)."""
        rate = self.rate_m_s()
        if rate is None:
            return self.last_y
        s = math.exp(self.last_y) + rate * horizon_s
        y = math.log(s) if s > 0.0 else -math.inf
        return min(max(y, self.floor(target, cfg)), _LOG_MAX_SIGMA)

    def falling(self, cfg: ForecastConfig) -> bool:
        rate = self.rate_m_s()
        return (rate is not None and rate < 0.0
                and self.slope_log is not None and self.slope_log < -cfg.flat_per_s)


@dataclass(frozen=True, slots=True)
class _Receiver:
    time_s: float
    fix_type: int
    h_acc_m: float | None
    v_acc_m: float | None


@dataclass(slots=True)
class _Vehicle:
    source: CovarianceSource
    last_time_s: float
    last_cov: NDArray[np.float64]
    h: _Track = field(default_factory=_Track)
    v: _Track = field(default_factory=_Track)


@dataclass(frozen=True, slots=True)
class _Outlook:
    """One axis group's forecast in log sigma, and what it rests on."""

    y: float
    basis: ForecastBasis
    regime: Regime
    target: float | None
    p_converged: float | None
    band: tuple[float, float]


class CovarianceForecaster:
    """Per-vehicle forecasts of the position covariance, fed sample by sample (see the module
    docstring for the model and for what to feed it).

    Parameters
    ----------
    config
        Trend window, jump and settle thresholds, the receiver evidence and the wait priors.

    Examples
    --------
    >>> import numpy as np
    >>> fc = CovarianceForecaster()
    >>> key = VehicleKey(1, 1)
    >>> for k in range(6):  # an estimator dead-reckoning: sigma grows 5 m/s
    ...     s = 100.0 + 5.0 * k
    ...     _ = fc.observe(key, time_s=float(k), cov_enu_m2=np.diag([s * s, s * s, 4.0]),
    ...                    source=CovarianceSource.ODOMETRY)
    >>> f = fc.forecast(key, now_s=5.0, dt_s=2.0)
    >>> round(f.horizontal_sigma_m), f.regime.value
    (135, 'growing')
    >>> _ = fc.observe_receiver(key, time_s=5.0, fix_type=3, h_acc_m=0.9, v_acc_m=1.8)
    >>> f = fc.forecast(key, now_s=5.0, dt_s=30.0)  # a good fix: it will converge, later
    >>> f.horizontal_sigma_m, f.regime.value, f.basis.value
    (0.9, 'awaiting_fusion', 'receiver')
    >>> fc.settle(key, now_s=5.0).describe()
    'sigma 125 m -> 0.90 m once the estimator fuses its GPS fix: in ~25 s (10-40 s)'
    """

    def __init__(self, config: ForecastConfig | None = None) -> None:
        self._config = config if config is not None else ForecastConfig()
        self._vehicles: dict[VehicleKey, _Vehicle] = {}
        self._receivers: dict[VehicleKey, _Receiver] = {}

    @property
    def config(self) -> ForecastConfig:
        """The forecaster's settings."""
        return self._config

    def keys(self) -> list[VehicleKey]:
        """Vehicles with a covariance history, sorted."""
        return sorted(self._vehicles)

    def forget(self, key: VehicleKey) -> None:
        """Drop everything known of ``key`` (it rebooted, or is gone)."""
        self._vehicles.pop(key, None)
        self._receivers.pop(key, None)

    # --- input -----------------------------------------------------------------------------------

    def observe(self, key: VehicleKey, *, time_s: float, cov_enu_m2: ArrayLike,
                source: CovarianceSource) -> ObserveStatus:
        """Take one covariance sample of ``key``.

        Parameters
        ----------
        time_s
            When the sample arrived (monotonic s; ``select_covariance``'s ``source_time_s``).
        cov_enu_m2 : array_like, shape (3, 3)
            Position covariance, m^2, east/north/up axes: symmetric, positive semi-definite,
            with positive variances.
        source
            Where it came from; another source than the history's starts it afresh.

        Raises
        ------
        InputError
            A non-finite time, a covariance that is not a finite symmetric PSD 3x3 with positive
            variances (NaN, inf, negative), or ``source`` not a :class:`CovarianceSource`.
        """
        owner = f"CovarianceForecaster.observe({key})"
        t = _check_time(owner, "time_s", time_s)
        if not isinstance(source, CovarianceSource):
            raise InputError(f"{owner}: source must be a CovarianceSource, got {source!r}")
        cov = _check_cov(owner, cov_enu_m2)
        veh = self._vehicles.get(key)
        status = ObserveStatus.ACCEPTED
        if veh is not None and veh.source is not source:
            status = ObserveStatus.RESTARTED
            veh = None
        if veh is None:
            veh = _Vehicle(source=source, last_time_s=t, last_cov=cov)
            self._vehicles[key] = veh
        elif t < veh.last_time_s - _TIME_TOLERANCE_S:
            return ObserveStatus.OUT_OF_ORDER
        elif abs(t - veh.last_time_s) <= _TIME_TOLERANCE_S and np.array_equal(cov, veh.last_cov):
            return ObserveStatus.DUPLICATE
        veh.last_time_s, veh.last_cov = max(t, veh.last_time_s), cov
        cfg = self._config
        veh.h.add(t, 0.5 * math.log(0.5 * (cov[0, 0] + cov[1, 1])), cfg)
        veh.v.add(t, 0.5 * math.log(cov[2, 2]), cfg)
        self._update_evidence(key, veh, t)
        return status

    def observe_receiver(self, key: VehicleKey, *, time_s: float, fix_type: int,
                         h_acc_m: float | None, v_acc_m: float | None) -> ObserveStatus:
        """Take one GPS_RAW_INT of ``key``: its fix type and 1-sigma accuracies (m, ``None``:
        not given), as the codec decodes them.

        Raises
        ------
        InputError
            A non-finite time, a fix type that is not an int >= 0, an accuracy that is not
            ``None`` or a finite number > 0.
        """
        owner = f"CovarianceForecaster.observe_receiver({key})"
        t = _check_time(owner, "time_s", time_s)
        if isinstance(fix_type, bool) or not isinstance(fix_type, int) or fix_type < 0:
            raise InputError(f"{owner}: fix_type must be an int >= 0, got {fix_type!r}")
        h = None if h_acc_m is None else _check_number(owner, "h_acc_m", h_acc_m)
        v = None if v_acc_m is None else _check_number(owner, "v_acc_m", v_acc_m)
        rx = _Receiver(time_s=t, fix_type=int(fix_type), h_acc_m=h, v_acc_m=v)
        held = self._receivers.get(key)
        if held is not None:
            if t < held.time_s - _TIME_TOLERANCE_S:
                return ObserveStatus.OUT_OF_ORDER
            if held == rx:
                return ObserveStatus.DUPLICATE
        self._receivers[key] = rx
        veh = self._vehicles.get(key)
        if veh is not None:
            self._update_evidence(key, veh, t)
        return ObserveStatus.ACCEPTED

    def _receiver_sigmas(self, key: VehicleKey, veh: _Vehicle, now_s: float
                         ) -> tuple[float | None, float | None]:
        """The receiver's (horizontal, vertical) accuracy if it can be evidence now."""
        rx = self._receivers.get(key)
        if (veh.source not in ESTIMATOR_SOURCES or rx is None
                or rx.fix_type < GpsFixType.TYPE_3D_FIX
                or now_s - rx.time_s > self._config.receiver_freshness_s):
            return None, None
        return rx.h_acc_m, rx.v_acc_m

    def _update_evidence(self, key: VehicleKey, veh: _Vehicle, now_s: float) -> None:
        ratio = math.log(self._config.evidence_ratio)
        for track, acc in zip((veh.h, veh.v), self._receiver_sigmas(key, veh, now_s),
                              strict=True):
            if acc is None or track.last_y <= math.log(acc) + ratio:
                track.evidence_since_s = None
            elif track.evidence_since_s is None:
                track.evidence_since_s = now_s

    # --- queries ---------------------------------------------------------------------------------

    def _check_query(self, owner: str, key: VehicleKey, now_s: float) -> _Vehicle | None:
        now = _check_time(owner, "now_s", now_s)
        veh = self._vehicles.get(key)
        if veh is not None and now < veh.last_time_s - 1e-6:
            raise InputError(f"{owner}: now_s {now_s!r} is before the last sample "
                             f"{veh.last_time_s!r} (use the registry's monotonic clock)")
        if veh is not None:
            veh.h.fitted(self._config)
            veh.v.fitted(self._config)
        return veh

    def _wait(self, track: _Track) -> tuple[float, float]:
        cfg = self._config
        return cfg.recovery_wait_s if track.settled is not None else cfg.boot_wait_s

    def _p_fused(self, track: _Track, now_s: float, dt_s: float) -> float:
        """P(the estimator fuses the fix by ``now_s + dt_s``), having not by ``now_s``."""
        lo, hi = self._wait(track)
        since = track.evidence_since_s
        elapsed = 0.0 if since is None else max(now_s - since, 0.0)
        if hi == 0.0:
            return 1.0
        if elapsed >= hi:
            return 1.0 - math.exp(-dt_s / max((hi - lo) / 2.0, 1.0))
        start = max(lo, elapsed)
        return min(max((elapsed + dt_s - start) / (hi - start), 0.0), 1.0)

    def _remaining_wait(self, track: _Track, now_s: float) -> tuple[float, float, float]:
        """(earliest, median, latest) seconds from ``now_s`` until the fix is fused."""
        lo, hi = self._wait(track)
        since = track.evidence_since_s
        elapsed = 0.0 if since is None else max(now_s - since, 0.0)
        if hi == 0.0:
            return 0.0, 0.0, 0.0
        if elapsed >= hi:  # past the prior's end: memoryless; "latest" is its 95 % point
            mean = max((hi - lo) / 2.0, 1.0)
            return 0.0, mean * math.log(2.0), 3.0 * mean
        start = max(lo, elapsed)
        return start - elapsed, 0.5 * (start + hi) - elapsed, hi - elapsed

    def _outlook(self, track: _Track, acc: float | None, now_s: float, dt_s: float
                 ) -> _Outlook:
        cfg = self._config
        horizon = max(now_s + dt_s - track.last_t, 0.0)
        evidence = acc is not None and track.evidence_since_s is not None
        target = None
        if evidence:
            assert acc is not None
            target = track.settled if track.settled is not None else math.log(acc)
        y_trend = track.trend(horizon, target, cfg)
        p: float | None = None
        if evidence and track.falling(cfg):
            y, basis, p = y_trend, ForecastBasis.TREND, 1.0
        elif evidence:
            p = self._p_fused(track, now_s, dt_s)
            assert target is not None
            y, basis = (target, ForecastBasis.RECEIVER) if p >= 0.5 else (y_trend,
                                                                          ForecastBasis.TREND)
        else:
            y = y_trend
            basis = ForecastBasis.PERSISTENCE if track.slope_m_s is None else ForecastBasis.TREND
        outcomes = [y, y_trend, track.last_y]  # the trend may also stop
        if target is not None and p is not None and p < 1.0:
            outcomes.append(target)
        if target is not None and track.settled is None:
            outcomes.append(target - math.log(_BELOW_RECEIVER))
        if track.slope_log is None:
            widen = _NO_TREND_SPREAD
        else:
            widen = 2.0 * (track.scatter_log + track.slope_log_spread * horizon)
        band = (max(min(outcomes) - widen, -_LOG_MAX_SIGMA),
                min(max(outcomes) + widen, _LOG_MAX_SIGMA))
        regime = track.regime(now_s, evidence, cfg)
        return _Outlook(y=y, basis=basis, regime=regime, target=target, p_converged=p, band=band)

    def forecast(self, key: VehicleKey, now_s: float, dt_s: float) -> CovarianceForecast | None:
        """The covariance of ``key`` expected at ``now_s + dt_s``; ``None`` if never observed.

        Raises
        ------
        InputError
            ``now_s`` not finite or before the last sample fed, ``dt_s`` not finite or < 0.
        """
        owner = f"CovarianceForecaster.forecast({key})"
        veh = self._check_query(owner, key, now_s)
        dt = _check_number(owner, "dt_s", dt_s, positive=False)
        if veh is None:
            return None
        acc_h, acc_v = self._receiver_sigmas(key, veh, now_s)
        h = self._outlook(veh.h, acc_h, now_s, dt)
        v = self._outlook(veh.v, acc_v, now_s, dt)
        kh = math.exp(h.y - veh.h.last_y)
        kv = math.exp(v.y - veh.v.last_y)
        scale = np.array([kh, kh, kv])
        cov = veh.last_cov * np.outer(scale, scale)
        return CovarianceForecast(
            key=key,
            source=veh.source,
            time_s=now_s + dt,
            sample_time_s=veh.last_time_s,
            cov_enu_m2=cov,
            horizontal_sigma_m=math.exp(h.y),
            vertical_sigma_m=math.exp(v.y),
            horizontal_band_m=(math.exp(h.band[0]), math.exp(h.band[1])),
            regime=h.regime,
            vertical_regime=v.regime,
            basis=h.basis,
            converged_sigma_m=None if h.target is None else math.exp(h.target),
            p_converged=h.p_converged,
        )

    def settle(self, key: VehicleKey, now_s: float, *, sigma_m: float | None = None
               ) -> SettleEstimate | None:
        """When the horizontal sigma of ``key`` is expected to be at most ``sigma_m`` (default:
        the level it converges or has settled to); ``None`` if never observed.

        Raises
        ------
        InputError
            ``now_s`` as for :meth:`forecast`, ``sigma_m`` not ``None`` or a finite number > 0.
        """
        owner = f"CovarianceForecaster.settle({key})"
        veh = self._check_query(owner, key, now_s)
        want = None if sigma_m is None else _check_number(owner, "sigma_m", sigma_m)
        if veh is None:
            return None
        cfg = self._config
        track = veh.h
        acc, _ = self._receiver_sigmas(key, veh, now_s)
        o = self._outlook(track, acc, now_s, 0.0)
        sigma_now = math.exp(track.last_y)

        def estimate(target: float | None, eta: float | None,
                     eta_range: tuple[float, float] | None = None) -> SettleEstimate:
            return SettleEstimate(key=key, source=veh.source, sigma_now_m=sigma_now,
                                  target_sigma_m=target, eta_s=eta, eta_range_s=eta_range,
                                  regime=o.regime, basis=o.basis)

        if want is None and o.regime is Regime.SETTLED:
            return estimate(sigma_now, 0.0)
        level = o.target if o.target is not None else track.settled
        target = want if want is not None else None if level is None else math.exp(level)
        if target is None:
            return estimate(None, None)
        if sigma_now <= target * (1.0 + 1e-9):
            return estimate(target, 0.0)
        floor = math.exp(track.floor(o.target, cfg))
        if target < floor * (1.0 - 1e-9):
            return estimate(target, None)  # below where it is expected to stop
        rate = track.rate_m_s()
        if track.falling(cfg) and rate is not None:
            reach = track.last_t + (target - sigma_now) / rate
            return estimate(target, max(reach - now_s, 0.0))
        if o.target is not None and math.exp(o.target) <= target * (1.0 + 1e-9):
            lo, med, hi = self._remaining_wait(track, now_s)
            return estimate(target, med, (lo, hi))
        return estimate(target, None)


def _diagonal_ok(rows: list[list[float]]) -> bool:
    """A diagonal covariance that :func:`_check_cov` accepts (finite variances in
    (0, MAX_POSITION_VARIANCE_M2]; it is then symmetric, and PSD): told in plain floats, for
    the registry's feed (each vehicle twice a second, mostly diagonal)."""
    (a, ab, ac), (ba, b, bc), (ca, cb, cc) = rows
    return (ab == ac == ba == bc == ca == cb == 0.0
            and 0.0 < a <= MAX_POSITION_VARIANCE_M2 and 0.0 < b <= MAX_POSITION_VARIANCE_M2
            and 0.0 < cc <= MAX_POSITION_VARIANCE_M2)


def _check_cov(owner: str, cov_enu_m2: ArrayLike) -> NDArray[np.float64]:
    try:
        c = np.array(cov_enu_m2, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{owner}: cov_enu_m2 is not a 3x3 array of numbers ({exc})") from exc
    if c.shape != (3, 3):
        raise InputError(f"{owner}: cov_enu_m2 must have shape (3, 3), got {c.shape}")
    if _diagonal_ok(c.tolist()):
        return 0.5 * (c + c.T)  # as below, without the checks a diagonal passes by itself
    if not np.all(np.isfinite(c)):
        bad = c[~np.isfinite(c)].tolist()
        raise InputError(f"{owner}: cov_enu_m2 has non-finite entries {bad}")
    d = np.diag(c)
    if np.any(d <= 0.0):
        raise InputError(f"{owner}: cov_enu_m2 variances must be > 0, got {d.tolist()}")
    if np.any(d > MAX_POSITION_VARIANCE_M2):
        raise InputError(f"{owner}: cov_enu_m2 variances must be <= {MAX_POSITION_VARIANCE_M2:g} "
                         f"m^2, got {d.tolist()}")
    scale = float(np.max(d))
    if np.max(np.abs(c - c.T)) > 1e-6 * scale:
        raise InputError(f"{owner}: cov_enu_m2 is not symmetric")
    if float(np.linalg.eigvalsh(0.5 * (c + c.T))[0]) < -1e-9 * scale:
        raise InputError(f"{owner}: cov_enu_m2 is not positive semi-definite")
    c = 0.5 * (c + c.T)
    return c
