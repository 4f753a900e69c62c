"""Forecasts of a vehicle's position sigma, scored: which model should say what sigma to expect in dt.

Candidates, each fed one vehicle's covariance samples (and its GPS_RAW_INT) as the registry would:

* ``persistence``: sigma stays as last reported (what the daemon assumes today).
* ``trend log``: a Theil-Sen line through log sigma over the last ``--window-s`` seconds (at least
  the last 3 samples kept: one of a burst closer than 0.1 s) of the current *segment* (a new one starts where sigma changed by more than
  x3 between consecutive samples: a reset or a collapse), extrapolated; a fall stops at the
  vehicle's settled level (the median of the last flat stretch, |slope| <= 0.01/s over >= 3 s),
  or at 0.05 m if it has none, and never below the last sample when that is under it.
* ``trend lin``: the same on sigma itself (a straight line in metres). ``slow rises kept``: a
  rise by more than x3 starts a segment only if the two samples were at most 2 s apart (a
  reset), not across a longer gap (fast growth in a thinned stream); ``falls damped``: a fall
  goes on at the slower of the window's rate and its newest half's. The ``receiver`` rows use
  both unless they say otherwise.
* ``receiver, fused ...``: a trend, except while the source is an estimator's (ODOMETRY,
  ESTIMATOR_STATUS, GLOBAL_POSITION_INT_COV) and a fresh (<= 10 s) GPS_RAW_INT has a 3-D fix
  whose accuracy is more than 3x below the estimator's sigma (*the evidence*): then the estimator
  is expected to converge to its settled level (or, without one, to the receiver's accuracy;
  ``h_acc target``: always the latter). If its sigma is already falling, the trend takes it
  there. If not (it is still dead-reckoning), it converges once it fuses the fix, and when it does
  is a prior on the wait counted from when the evidence began: ``at once``; memoryless
  (``Exp``); or uniform, with one range at boot and another once the vehicle had settled before
  (a recovery), and memoryless with mean half the range's width past its end. The forecast is
  the converged level once P(fused by then) >= 1/2 (the median of the two outcomes), the trend
  before; ``mean of log`` mixes the two logs by that probability instead.
  Why a wait: PX4's EKF2 fuses GNSS only after its checks have passed for ``EKF2_REQ_GPS_H``
  (10 s by default; the drift checks at rest are low-pass filtered over 10 s), in flight after
  half of it; PX4 SITL fused 34 s after its first 3-D fix in all three transcripts, ArduCopter's
  EKF3 31 s after its ("EKF3 IMU0 is using GPS").

Scored on:

* PX4 v1.15.2 SIH SITL boots (``tests/data/transcripts/px4-{boot,arming,start}.json``): its
  ODOMETRY sigma grows from 0.5 m to ~130 m while GPS_RAW_INT says h_acc 0.9 m, then collapses
  to 0.3 m at ~35 s. The truth is every later message's own sigma (ODOMETRY, ESTIMATOR_STATUS),
  so a forecast issued at a message is scored at the later messages lying within +-20 % of the
  nominal dt (the transcripts are thinned to one message per ~5 s per kind: 1 s has few pairs).
* ArduCopter SITL boots (``ardupilot-{boot,arming,start}.json``): GPS_RAW_INT h_acc 0.3 m from
  its first fix (the source the registry uses), truth the same way.
* Synthetic histories (1 Hz samples with 2 % noise, scored against the noise-free sigma at
  t + dt), ``--seeds`` of each: ``boot`` (estimator dead-reckons, sigma 0.3-1 m growing as
  t^1.3-1.8 to 30-200 m at 30 s, fuses the fix after 5-45 s: a step to 1.5-4x its settled level,
  0.2-0.5 h_acc, then settles with a 1-4 s time constant; receiver good throughout), ``reset``
  (settled, a jump x3-30, re-settling in 1-6 s), ``outage`` (settled, GPS lost for 5-30 s:
  no 3-D fix while sigma grows 2-30 m per first 10 s; fix back, fused 0-8 s later), ``steady``
  (settled, receiver 1-5x above it) and ``gps drift`` (the source is GPS_RAW_INT h_acc itself,
  rising x2-10 over 10-30 s, holding, recovering).

Columns per dt: mean |log(sigma forecast / sigma true)| (natural log; 0.69 = a factor 2) and the
share of forecasts *on the wrong side of persistence* (forecast and truth both move more than
10 % from the last sample, in opposite directions). ``this module`` is
``gcs_alloc.telemetry.forecast.CovarianceForecaster`` with its defaults, fed the same way; then
the share of true sigma inside its ``horizontal_band_m``, and its vertical forecast on the PX4
boots against persistence.

    python benchmarks/forecast.py [--seeds 20] [--window-s 10]

Prints markdown tables; asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "unit"))

import covariance_transcripts as ct

from gcs_alloc.telemetry.forecast import CovarianceForecaster
from gcs_alloc.telemetry.state import CovarianceSource, VehicleKey

DTS_S = (1.0, 2.0, 5.0, 10.0)
ESTIMATOR_SOURCES = frozenset({CovarianceSource.ODOMETRY, CovarianceSource.ESTIMATOR_STATUS,
                               CovarianceSource.GLOBAL_POSITION_INT_COV})
JUMP = math.log(3.0)
FLAT_PER_S = 0.01
MIN_SIGMA_M = 0.05
MAX_SIGMA_M = 10_000.0
EVIDENCE_RATIO = 3.0
RECEIVER_FRESH_S = 10.0
SIDE_DEADBAND = math.log(1.1)
BURST_S = 0.1  # a sample this close to the last one appended replaces it (bounds the fit's cost)

Feed = ct.CovarianceFeed | ct.ReceiverFeed


# --- prototype forecasters (horizontal sigma; the chosen one is gcs_alloc.telemetry.forecast) ---

@dataclass(frozen=True)
class Wait:
    """When a waiting estimator will fuse the fix, counted from when the evidence began: uniform
    on [lo, hi] s at boot, on [lo_r, hi_r] s once it had settled before (a recovery); past hi,
    memoryless with mean (hi - lo) / 2. ``hi == 0``: at once; ``lo < 0``: memoryless, mean hi."""

    lo: float
    hi: float
    lo_r: float
    hi_r: float
    label: str

    def p_fused(self, elapsed_s: float, horizon_s: float, recovering: bool) -> float:
        lo, hi = (self.lo_r, self.hi_r) if recovering else (self.lo, self.hi)
        if hi == 0.0:
            return 1.0
        if lo < 0.0:
            return 1.0 - math.exp(-horizon_s / hi)
        if elapsed_s >= hi:
            return 1.0 - math.exp(-horizon_s / max((hi - lo) / 2.0, 1.0))
        start = max(lo, elapsed_s)
        return min(max((elapsed_s + horizon_s - start) / (hi - start), 0.0), 1.0)


IMMEDIATE = Wait(0, 0, 0, 0, "at once")


@dataclass
class History:
    """One vehicle's samples since its source last changed: times, log sigma, segment starts,
    the Theil-Sen slopes of the current window (log sigma and sigma per second, None: too few),
    the settled level (log sigma), the latest GPS_RAW_INT and when the evidence began."""

    window_s: float
    rise_gap_s: float = math.inf
    appended: float = -math.inf
    source: CovarianceSource | None = None
    t: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    seg: int = 0
    slope_log: float | None = None
    slope_lin: float | None = None
    slope_lin_recent: float | None = None
    settled: float | None = None
    rx: ct.ReceiverFeed | None = None
    evidence_since: float | None = None

    def add(self, f: Feed) -> None:
        if isinstance(f, ct.ReceiverFeed):
            self.rx = f
        else:
            self._add_sample(f)
        acc = self.receiver_sigma(f.time_s)
        if acc is None or not self.y or self.y[-1] <= math.log(EVIDENCE_RATIO * acc):
            self.evidence_since = None
        elif self.evidence_since is None:
            self.evidence_since = f.time_s

    def receiver_sigma(self, now_s: float) -> float | None:
        rx = self.rx
        if (self.source not in ESTIMATOR_SOURCES or rx is None or rx.fix_type < 3
                or rx.h_acc_m is None or now_s - rx.time_s > RECEIVER_FRESH_S):
            return None
        return rx.h_acc_m

    def _add_sample(self, f: ct.CovarianceFeed) -> None:
        c = f.cov_enu_m2
        y = 0.5 * math.log((c[0, 0] + c[1, 1]) / 2.0)
        if f.source != self.source:
            self.source, self.t, self.y, self.seg, self.settled = f.source, [], [], 0, None
            self.evidence_since = None
        if self.t and f.time_s < self.t[-1]:
            return
        if self.t and (self.y[-1] - y > JUMP or (
                y - self.y[-1] > JUMP and f.time_s - self.t[-1] <= self.rise_gap_s)):
            self.seg = len(self.t)
        if self.t and len(self.t) > self.seg and f.time_s - self.appended < BURST_S:
            self.t[-1], self.y[-1] = f.time_s, y  # a burst: its newest sample stands for it
        else:
            self.t.append(f.time_s)
            self.y.append(y)
            self.appended = f.time_s
        last = len(self.t) - 1
        first = last
        while first > self.seg and (self.t[last] - self.t[first - 1] <= self.window_s
                                    or last - first < 2):
            first -= 1
        idx = range(first, last + 1)
        self.slope_log = self.slope_lin = self.slope_lin_recent = None
        if len(idx) >= 3 and self.t[last] - self.t[first] >= 1.0:
            pairs = [(i, j) for a, i in enumerate(idx) for j in idx[a + 1:]
                     if self.t[j] > self.t[i]]
            ys = np.array(self.y)
            ts = np.array(self.t)
            i, j = np.array(pairs).T
            self.slope_log = float(np.median((ys[j] - ys[i]) / (ts[j] - ts[i])))
            self.slope_lin = float(np.median((np.exp(ys[j]) - np.exp(ys[i])) / (ts[j] - ts[i])))
            recent = [(i, j) for i, j in pairs if i >= first + (last - first + 1) // 2]
            if recent:
                i, j = np.array(recent).T
                self.slope_lin_recent = float(np.median((np.exp(ys[j]) - np.exp(ys[i]))
                                                        / (ts[j] - ts[i])))
            if abs(self.slope_log) <= FLAT_PER_S and self.t[last] - self.t[first] >= 3.0:
                self.settled = float(np.median(ys[first:last + 1]))


class Forecaster:
    name = ""

    def __init__(self, window_s: float, rise_gap_s: float = math.inf) -> None:
        self.h = History(window_s, rise_gap_s)

    def feed(self, f: Feed) -> None:
        self.h.add(f)

    def forecast(self, now_s: float, dt_s: float) -> float:
        raise NotImplementedError


class Persistence(Forecaster):
    name = "persistence"

    def forecast(self, now_s: float, dt_s: float) -> float:
        return math.exp(self.h.y[-1])


@dataclass(frozen=True)
class Segments:
    """How the trend is fitted: ``rise_gap_s`` (a rise by more than x3 starts a segment only
    across at most this gap; a fall always does), ``damp`` (a fall goes on at the slower of the
    window's rate and its newest half's)."""

    rise_gap_s: float
    damp: bool
    label: str


ANY_JUMP = Segments(math.inf, False, "")
NEW = Segments(2.0, True, ", slow rises kept, falls damped")


class Trend(Forecaster):
    def __init__(self, window_s: float, linear: bool, seg: Segments = ANY_JUMP) -> None:
        super().__init__(window_s, seg.rise_gap_s)
        self.linear, self.damp = linear, seg.damp
        self.name = ("trend lin" if linear else "trend log") + seg.label

    def floor(self, target: float | None = None) -> float:
        if self.h.settled is not None:
            f = self.h.settled
        elif target is not None:
            f = target
        else:
            f = math.log(MIN_SIGMA_M)
        return min(f, self.h.y[-1])

    def slope(self) -> float | None:
        b = self.h.slope_lin if self.linear else self.h.slope_log
        r = self.h.slope_lin_recent
        if self.damp and self.linear and b is not None and b < 0 and r is not None:
            return max(b, min(r, 0.0))
        return b

    def trend(self, horizon_s: float, target: float | None = None) -> float:
        """log sigma extrapolated by horizon_s."""
        y0 = self.h.y[-1]
        b = self.slope()
        if b is None:
            return y0
        if self.linear:
            y = math.log(max(math.exp(y0) + b * horizon_s, 1e-9))
        else:
            y = y0 + b * horizon_s
        return min(max(y, self.floor(target)), math.log(MAX_SIGMA_M))

    def forecast(self, now_s: float, dt_s: float) -> float:
        return math.exp(self.trend(now_s + dt_s - self.h.t[-1]))


class Receiver(Trend):
    def __init__(self, window_s: float, linear: bool, wait: Wait, mode: str = "median",
                 use_settled: bool = True, seg: Segments = NEW) -> None:
        super().__init__(window_s, linear, seg)
        self.wait, self.mode, self.use_settled = wait, mode, use_settled
        extra = "" if use_settled else ", h_acc target"
        extra += "" if mode == "median" else f", {mode}"
        extra += "" if seg is NEW else seg.label or ", any x3 jump splits, falls undamped"
        self.name = f"receiver, fused {wait.label} ({'lin' if linear else 'log'}{extra})"

    def forecast(self, now_s: float, dt_s: float) -> float:
        h = self.h
        horizon = now_s + dt_s - h.t[-1]
        acc = h.receiver_sigma(now_s)
        if acc is None or h.evidence_since is None:
            return math.exp(self.trend(horizon))
        t = h.settled if self.use_settled and h.settled is not None else math.log(acc)
        b = self.slope()
        if b is not None and b < 0 and h.slope_log is not None and h.slope_log < -FLAT_PER_S:
            return math.exp(self.trend(horizon, t))
        p = self.wait.p_fused(now_s - h.evidence_since, now_s + dt_s - now_s,
                              recovering=h.settled is not None)
        y_tr = self.trend(horizon, t)
        if self.mode == "median":
            return math.exp(t if p >= 0.5 else y_tr)
        return math.exp(p * t + (1.0 - p) * y_tr)


def candidates(window_s: float) -> list[Callable[[], Forecaster]]:
    w = window_s
    boot = Wait(10, 40, 0, 10, "U(10,40) s, after settling U(0,10) s")
    return [
        lambda: Persistence(w),
        lambda: Trend(w, linear=False),
        lambda: Trend(w, linear=True),
        lambda: Trend(w, linear=True, seg=Segments(2.0, False, ", slow rises kept")),
        lambda: Trend(w, linear=True, seg=NEW),
        lambda: Receiver(w, True, IMMEDIATE),
        lambda: Receiver(w, True, Wait(-1, 30, -1, 30, "Exp(mean 30 s)")),
        lambda: Receiver(w, True, Wait(-1, 10, -1, 10, "Exp(mean 10 s)")),
        lambda: Receiver(w, True, boot, seg=ANY_JUMP),
        lambda: Receiver(w, True, boot),
        lambda: Receiver(w, False, boot),
        lambda: Receiver(w, True, boot, use_settled=False),
        lambda: Receiver(w, True, boot, mode="mean of log"),
        lambda: Receiver(w, True, Wait(5, 60, 0, 20, "U(5,60) s, after settling U(0,20) s")),
    ]


# --- cases: a feed and where to score it --------------------------------------------------------

@dataclass(frozen=True)
class Case:
    """One vehicle's feed; ``checks`` = (issue time, dt, true sigma_h) to forecast and score."""

    group: str
    feed: list[Feed]
    checks: list[tuple[float, float, float]]
    last_sample_s: Callable[[float], float] = field(default=lambda t: t)


def transcript_case(group: str, name: str, kinds: frozenset[str], vertical: bool = False
                    ) -> Case:
    truth = [s for s in ct.sigma_samples(name)
             if s.kind in kinds and (s.sigma_v_m is not None or not vertical)]
    checks: list[tuple[float, float, float]] = []
    for i, s in enumerate(truth):
        later = truth[i + 1:]
        for dt in DTS_S:
            best = min(later, key=lambda u: abs(u.time_s - s.time_s - dt), default=None)
            if best is not None and abs(best.time_s - s.time_s - dt) <= 0.2 * dt:
                true = best.sigma_v_m if vertical else best.sigma_h_m
                assert true is not None
                checks.append((s.time_s, best.time_s - s.time_s, true))
    return Case(group, ct.feed(name), checks)


def _diag(sigma_h: float) -> np.ndarray:
    return np.diag([sigma_h**2, sigma_h**2, (1.5 * sigma_h) ** 2])


def synthetic_case(group: str, sigma: Callable[[float], float],
                   h_acc: Callable[[float], float | None], t_end: float,
                   rng: np.random.Generator, source: CovarianceSource) -> Case:
    """1 Hz samples of ``sigma`` (2 % noise) and 1 Hz GPS_RAW_INT (3 %), 0.15 s after them."""
    feed: list[Feed] = []
    t = 0.5
    while t < t_end:
        ts = t + float(rng.uniform(-0.05, 0.05))
        acc = h_acc(ts + 0.15)
        noisy = None if acc is None else acc * math.exp(rng.normal(0.0, 0.03))
        s = sigma(ts) * math.exp(rng.normal(0.0, 0.02))
        if source is CovarianceSource.GPS_RAW_INT_ACCURACY:
            if noisy is not None:
                feed.append(ct.CovarianceFeed(time_s=ts, cov_enu_m2=_diag(noisy), source=source))
        else:
            feed.append(ct.CovarianceFeed(time_s=ts, cov_enu_m2=_diag(s), source=source))
        feed.append(ct.ReceiverFeed(time_s=ts + 0.15, fix_type=1 if acc is None else 3,
                                    h_acc_m=noisy, v_acc_m=None if noisy is None else 1.5 * noisy))
        t += 1.0
    true = sigma if source is not CovarianceSource.GPS_RAW_INT_ACCURACY else h_acc
    checks = [(f.time_s, dt, float(true(f.time_s + dt)))  # type: ignore[arg-type]
              for f in feed if isinstance(f, ct.CovarianceFeed)
              for dt in DTS_S if f.time_s + dt <= t_end]
    return Case(group, feed, checks)


def _settle(s0: float, s_ss: float, t0: float, tau: float) -> Callable[[float], float]:
    return lambda t: math.exp(math.log(s_ss) + math.log(s0 / s_ss) * math.exp(-(t - t0) / tau))


def _growth(s0: float, c: float, p: float, t0: float) -> Callable[[float], float]:
    return lambda t: math.sqrt(s0**2 + (c * max(t - t0, 0.0) ** p) ** 2)


def boot(rng: np.random.Generator) -> Case:
    acc = float(rng.uniform(0.5, 2.0))
    wait = float(rng.uniform(5.0, 45.0))
    p = float(rng.uniform(1.3, 1.8))
    grow = _growth(float(rng.uniform(0.3, 1.0)), float(rng.uniform(30, 200)) / 30.0**p, p, 0.0)
    s_ss = acc * float(rng.uniform(0.2, 0.5))
    settle = _settle(s_ss * float(rng.uniform(1.5, 4.0)), s_ss, wait, float(rng.uniform(1, 4)))
    return synthetic_case("synthetic boot", lambda t: grow(t) if t < wait else settle(t),
                          lambda t: acc, 70.0, rng, CovarianceSource.ODOMETRY)


def reset(rng: np.random.Generator) -> Case:
    s_ss = float(rng.uniform(0.15, 0.5))
    acc = s_ss * float(rng.uniform(2.0, 5.0))
    at = float(rng.uniform(15.0, 35.0))
    settle = _settle(s_ss * float(rng.uniform(3.0, 30.0)), s_ss, at, float(rng.uniform(1, 6)))
    return synthetic_case("synthetic reset", lambda t: s_ss if t < at else settle(t),
                          lambda t: acc, 60.0, rng, CovarianceSource.ODOMETRY)


def outage(rng: np.random.Generator) -> Case:
    s_ss = float(rng.uniform(0.15, 0.5))
    acc = s_ss * float(rng.uniform(2.0, 5.0))
    lost = float(rng.uniform(15.0, 25.0))
    back = lost + float(rng.uniform(5.0, 30.0))
    fused = back + float(rng.uniform(0.0, 8.0))
    p = float(rng.uniform(1.3, 1.8))
    grow = _growth(s_ss, float(rng.uniform(2.0, 30.0)) / 10.0**p, p, lost)
    settle = _settle(acc * float(rng.uniform(0.5, 1.5)), s_ss, fused, float(rng.uniform(1, 4)))

    def sigma(t: float) -> float:
        return s_ss if t < lost else grow(t) if t < fused else settle(t)

    return synthetic_case("synthetic outage", sigma,
                          lambda t: None if lost <= t < back else acc, 80.0, rng,
                          CovarianceSource.ODOMETRY)


def steady(rng: np.random.Generator) -> Case:
    s_ss = float(rng.uniform(0.15, 2.0))
    acc = s_ss * float(rng.uniform(1.0, 5.0))
    return synthetic_case("synthetic steady", lambda t: s_ss, lambda t: acc, 60.0, rng,
                          CovarianceSource.ODOMETRY)


def gps_drift(rng: np.random.Generator) -> Case:
    h0 = float(rng.uniform(0.3, 2.0))
    up = float(rng.uniform(10.0, 30.0))
    rise = float(rng.uniform(10.0, 30.0))
    hold = float(rng.uniform(5.0, 15.0))
    fall = float(rng.uniform(5.0, 20.0))
    k = math.log(float(rng.uniform(2.0, 10.0)))

    def acc(t: float) -> float:
        x = 0.0 if t < up else min((t - up) / rise, 1.0)
        if t > up + rise + hold:
            x = max(1.0 - (t - up - rise - hold) / fall, 0.0)
        return h0 * math.exp(k * x)

    return synthetic_case("synthetic gps drift", acc, acc, 80.0, rng,
                          CovarianceSource.GPS_RAW_INT_ACCURACY)


def cases(seeds: int) -> list[Case]:
    out = [transcript_case("PX4 SITL boots", n, frozenset({"ODOMETRY", "ESTIMATOR_STATUS"}))
           for n in ("px4-boot", "px4-arming", "px4-start")]
    out += [transcript_case("ArduCopter SITL boots", n, frozenset({"GPS_RAW_INT"}))
            for n in ("ardupilot-boot", "ardupilot-arming", "ardupilot-start")]
    for make in (boot, reset, outage, steady, gps_drift):
        out += [make(np.random.default_rng(1000 * i + 7)) for i in range(seeds)]
    return out


# --- scoring -------------------------------------------------------------------------------------

@dataclass
class Score:
    err: list[float] = field(default_factory=list)
    wrong: int = 0
    banded: int = 0
    inside: int = 0

    def add(self, last: float, forecast: float, true: float,
            band: tuple[float, float] | None = None) -> None:
        self.err.append(abs(math.log(forecast / true)))
        df, dy = math.log(forecast / last), math.log(true / last)
        if abs(df) > SIDE_DEADBAND and abs(dy) > SIDE_DEADBAND and df * dy < 0:
            self.wrong += 1
        if band is not None:
            self.banded += 1
            self.inside += int(band[0] <= true <= band[1])

    def cell(self) -> str:
        if not self.err:
            return "-"
        return f"{np.mean(self.err):.2f} / {100.0 * self.wrong / len(self.err):.0f} %"

    def coverage(self) -> str:
        return "-" if not self.banded else f"{100.0 * self.inside / self.banded:.0f} %"


class Adapter:
    """Seam for a forecaster defined elsewhere: the module's."""

    name = ""
    band: tuple[float, float] | None = None

    def feed(self, f: Feed) -> None:
        raise NotImplementedError

    def forecast(self, now_s: float, dt_s: float) -> float:
        raise NotImplementedError

    def last_sigma(self) -> float | None:
        raise NotImplementedError


class Module(Adapter):
    """:class:`gcs_alloc.telemetry.forecast.CovarianceForecaster` with its defaults."""

    def __init__(self, vertical: bool = False) -> None:
        self.fc = CovarianceForecaster()
        self.key = VehicleKey(1, 1)
        self.vertical = vertical
        self.last: float | None = None
        self.name = "this module" + (" (vertical)" if vertical else "")

    def feed(self, f: Feed) -> None:
        if isinstance(f, ct.ReceiverFeed):
            self.fc.observe_receiver(self.key, time_s=f.time_s, fix_type=f.fix_type,
                                     h_acc_m=f.h_acc_m, v_acc_m=f.v_acc_m)
            return
        self.fc.observe(self.key, time_s=f.time_s, cov_enu_m2=f.cov_enu_m2, source=f.source)
        c = f.cov_enu_m2
        self.last = math.sqrt(c[2, 2] if self.vertical else (c[0, 0] + c[1, 1]) / 2.0)

    def forecast(self, now_s: float, dt_s: float) -> float:
        out = self.fc.forecast(self.key, now_s, dt_s)
        assert out is not None
        self.band = None if self.vertical else out.horizontal_band_m
        return out.vertical_sigma_m if self.vertical else out.horizontal_sigma_m

    def last_sigma(self) -> float | None:
        return self.last


class VerticalPersistence(Module):
    def __init__(self) -> None:
        super().__init__(vertical=True)
        self.name = "persistence (vertical)"

    def forecast(self, now_s: float, dt_s: float) -> float:
        assert self.last is not None
        return self.last


Make = Callable[[], "Forecaster | Adapter"]


def run_case(case: Case, make: Make) -> dict[float, Score]:
    fc = make()
    scores = {dt: Score() for dt in DTS_S}
    feed = sorted(case.feed, key=lambda f: f.time_s)
    checks = sorted(case.checks)
    k = 0
    last_sigma: float | None = None
    for t, dt, true in checks:
        while k < len(feed) and feed[k].time_s <= t + 1e-9:
            fc.feed(feed[k])
            k += 1
        if isinstance(fc, Adapter):
            last_sigma = fc.last_sigma()
        elif fc.h.y:
            last_sigma = math.exp(fc.h.y[-1])
        if last_sigma is None:
            continue
        nominal = min(DTS_S, key=lambda d: abs(d - dt))
        sigma = fc.forecast(t, dt)
        scores[nominal].add(last_sigma, sigma, true,
                            fc.band if isinstance(fc, Adapter) else None)
    return scores


def table(title: str, rows: Sequence[tuple[str, dict[float, Score]]]) -> str:
    n = {dt: len(rows[0][1][dt].err) for dt in DTS_S}
    head = " | ".join(f"dt {dt:g} s (n {n[dt]})" for dt in DTS_S)
    lines = [f"### {title}", "", f"| forecaster | {head} |",
             "|---" * (len(DTS_S) + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(s[dt].cell() for dt in DTS_S) + " |"
              for name, s in rows]
    return "\n".join(lines)


def merge(parts: Iterable[dict[float, Score]]) -> dict[float, Score]:
    out = {dt: Score() for dt in DTS_S}
    for p in parts:
        for dt in DTS_S:
            out[dt].err += p[dt].err
            out[dt].wrong += p[dt].wrong
            out[dt].banded += p[dt].banded
            out[dt].inside += p[dt].inside
    return out


def report(all_cases: list[Case], makes: Sequence[Make]) -> str:
    groups = list(dict.fromkeys(c.group for c in all_cases))
    results: dict[str, list[tuple[str, dict[float, Score]]]] = {g: [] for g in groups}
    synthetic: list[tuple[str, dict[float, Score]]] = []
    for make in makes:
        name = make().name
        per_group = {g: merge(run_case(c, make) for c in all_cases if c.group == g)
                     for g in groups}
        for g in groups:
            results[g].append((name, per_group[g]))
        synthetic.append((name, merge(v for g, v in per_group.items()
                                      if g.startswith("synthetic"))))
    out = [table(g, results[g]) for g in groups]
    if len(groups) > 1:
        out.append(table("all synthetic histories", synthetic))
    banded = [(g, dict(rows)) for g, rows in [*results.items(), ("all synthetic", synthetic)]]
    for name in (n for n, _ in synthetic):
        if not any(s[dt].banded for _, rows in banded for s in [rows[name]] for dt in DTS_S):
            continue
        lines = [f"### {name}: share of true sigma inside horizontal_band_m", "",
                 "| histories | " + " | ".join(f"dt {dt:g} s" for dt in DTS_S) + " |",
                 "|---" * (len(DTS_S) + 1) + "|"]
        lines += [f"| {g} | " + " | ".join(rows[name][dt].coverage() for dt in DTS_S) + " |"
                  for g, rows in banded]
        out.append("\n".join(lines))
    return "\n\n".join(out)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="histories of each synthetic kind")
    ap.add_argument("--window-s", type=float, default=10.0, help="trend fit window")
    args = ap.parse_args(argv)
    print("Mean |ln(sigma forecast / sigma true)| / share on the wrong side of persistence; "
          "horizontal sigma per axis.\n")
    makes: list[Make] = [*candidates(args.window_s), Module]
    print(report(cases(args.seeds), makes))
    print()
    vertical = [transcript_case("PX4 SITL boots, vertical sigma", n,
                                frozenset({"ODOMETRY", "ESTIMATOR_STATUS"}), vertical=True)
                for n in ("px4-boot", "px4-arming", "px4-start")]
    print(report(vertical, [VerticalPersistence, lambda: Module(vertical=True)]))


if __name__ == "__main__":
    main()
