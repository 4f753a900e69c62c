"""Is the confidence the operator sees a probability? Calibration against a Monte Carlo truth.

Every decision reports, per vehicle, P(the clairvoyant optimum gives it its planned task) and
P(its true cost exceeds its threshold, (1 + margin) × expected cost), and per decision P(the
clairvoyant optimum is the whole plan). This benchmark scores the estimators of those figures
against a ground truth: for each seeded scenario, 1,000 independent draws of the true positions
(its own sampler and seeds, not the estimator's), each draw's optimum solved exactly by scipy's
``linear_sum_assignment`` (``hungarian`` where pairs are forbidden); the truth q of an event is
its frequency over the draws. The plan scored is the default policy's (``expected``); where the
``mean`` policy's plan (Γ0) differs from it, that plan's events are scored too, from the same
estimator runs and truth draws ("(other plan)": the daemon prints them for the incumbent its
hysteresis keeps).

Metrics, per estimator and event kind, per family and pooled over every event:

* ECE: 10 equal-width bins of the reported p, Σ_b (n_b / N) |mean p_b − mean q_b|;
* rms error: √(mean (p − q)² − mean q(1 − q)/(N − 1)), N the truth's draws: how far one reported
  figure typically is from the true probability, the truth's own sampling noise taken out; worst:
  the largest |p − q| (that noise included);
* Brier: the mean squared error against the truth's draws as outcomes, mean of (p − q)² + q(1 − q);
* base: the Brier of reporting the mean truth q̄ for every event, q̄(1 − q̄); Brier/base;
* floor: the Brier of reporting q itself, mean q(1 − q): no estimator can score below it, so
  floor/base is the best Brier/base these scenarios allow (— where base < 0.001: every event
  near-certain, a ratio to it means nothing).

Scenario families (positions in metres; s = 20 m, the mean vehicle spacing: a square of side
s·√max(m, n); σ is a standard deviation; log-U a log-uniform draw; aspect the ratio of the major to
the minor axis of a covariance, rotated at random):

* uniform: m = n in 3..12, one isotropic σ for the whole fleet, log-U [0.05, 0.7] s;
* heterogeneous: m = n in 3..12, each vehicle's isotropic σ log-U [0.05, 1] s;
* anisotropic: m = n in 3..12, full covariances, major σ log-U [0.1, 0.8] s, aspect 3..10;
* clustered: m = n in 6..14 in 2-3 clumps 4-8 s apart (vehicles and tasks N(centre, (0.7 s)²)),
  major σ log-U [0.05, 0.6] s, aspect 1..3;
* rectangular: m in 3..12, n = m ± 1..4 (n ≥ 2), so some vehicles have no task (m > n) or some
  tasks no vehicle (m < n); isotropic σ log-U [0.05, 0.8] s per vehicle;
* 3-D: m = n in 3..10, altitude in [0, 2 s], full 3×3 covariances, major σ log-U [0.1, 0.8] s,
  the other axes log-U [1/5, 1] of it;
* uncertain tasks: m = n in 3..10, vehicle σ as anisotropic but log-U [0.05, 0.6] s and aspect
  1..3, every task uncertain with σ log-U [0.05, 0.6] s, aspect 1..3;
* fleet 50-80: m in 50..80, n = m + (-5..5), major σ log-U [0.02, 0.5] s, aspect 1..3 (the kernel
  path of the estimator);
* travel time: m = n in 3..40, cost in seconds, speeds U [3, 15] m/s, isotropic σ log-U
  [0.05, 0.8] s;
* forbidden: m = n in 4..32, each pair forbidden with probability 0.2, isotropic σ log-U
  [0.05, 0.8] s (where no full assignment exists, "no task" is an event like any other);
* GNSS-grade: m = n in 5..60, major σ log-U [0.015, 0.15] s (0.3-3 m, a healthy receiver's
  h_acc), aspect 1..2: the daemon's usual operating point, most pairs near-certain;
* mixed: m = n in 5..30, each vehicle GNSS-grade (as above, aspect 1..3) or, with probability
  0.2, degraded (major σ log-U [0.3, 1] s): a few contested pairs among near-certain ones.

The first ten are stress families: 79-95% of their pair events are contested (truth between 0.05
and 0.95), because in a random matching at this density a few metres decide between neighbours;
even GNSS-grade has about half.

Estimators, side by side: the paper's Γs of the planned pair (clipped to [0, 1]; for a vehicle the
plan leaves without a task, 1 − its row sum), with the framework's sigma points (Julier κ = 1: the
figure decisions showed before issue 13) and with the paper's (κ = 3 − L); for the plan, the
sigma-point weight of the points whose assignment is the plan; for the cost, the normal tail of the
sigma-point E[c] and std, P = Q(margin · E[c] / std). Then :func:`plan_confidence` (seed 0, as the
daemon runs it) from independent draws ("MC": 128, and 256, the default before the hypercube)
and from a Latin hypercube ("LHS", the default sampling: 64, 128 (the default), 256, and 1,024 for
the trend), and LHS 128 with a fresh seed per decision (does sharing one seed across decisions
bias anything?).

    python benchmarks/calibration.py                 # 40 scenarios per family (a few minutes)
    python benchmarks/calibration.py --quick         # 2 per family, truth 500 draws: smoke test
    python benchmarks/calibration.py --timing        # per draw: hungarian vs kernel, by size
    python benchmarks/calibration.py --regret        # the expected regret: error and added time

``--regret`` scores each decision's expected regret, E[C(plan) − C(clairvoyant optimum)], the
same way: its truth is the mean of C(plan) − C* over 1,000 independent draws of the truth's own
sampler (each draw's optimum by ``linear_sum_assignment``), its error is reported against that
(the truth's own noise taken out, as for the probabilities), with how often the reported standard
error covers it; then what the regret adds to the confidence figures' time (and to the whole
decision) at m = 8, 24, 100, on both solve paths.

Writes the reliability diagram (``--out``, default logs/calibration-reliability.png) and prints
markdown tables. Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment
from scipy.special import ndtr

from gcs_alloc.alloc import PolicyConfig, Problem, Task, Vehicle, solve
from gcs_alloc.alloc.allocators import hungarian
from gcs_alloc.alloc.confidence import (
    KERNEL_MIN_SIZE,
    ConfidenceParams,
    draw_regret,
    plan_confidence,
)
from gcs_alloc.alloc.costs import CostModel, DistanceCost, TravelTimeCost
from gcs_alloc.alloc.expected import sample_positions
from gcs_alloc.alloc.framework import propagate_allocation
from gcs_alloc.alloc.policies import FRAMEWORK_SIGMA, PAPER_SIGMA
from gcs_alloc.alloc.sigma import SigmaParams

SPACING_M = 20.0
MARGIN = 0.2
BINS = 10
#: Below this base-rate Brier (every event near-certain) a ratio to it means nothing: shown as —.
MIN_BASE = 1e-3
EVENTS = ("pair", "cost over", "plan")
#: The same events for another plan than the decision's: the daemon also prints them for the
#: incumbent its hysteresis keeps (``plan_probability`` and friends, from the same draws).
OTHER = " (other plan)"
OTHER_EVENTS = tuple(e + OTHER for e in EVENTS)
#: The estimator the daemon runs (ConfidenceParams' default), marked in the tables.
CHOSEN = "LHS 128"

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


# --- scenario families -------------------------------------------------------------------------

@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    family: str
    problem: Problem
    cost: CostModel
    speed_m_s: FloatArray | None = None  # travel time only


def _log_u(rng: np.random.Generator, lo: float, hi: float, size: int | None = None) -> FloatArray:
    return np.exp(rng.uniform(np.log(lo), np.log(hi), size))


def _rotation(rng: np.random.Generator, d: int) -> FloatArray:
    q, r = np.linalg.qr(rng.normal(size=(d, d)))
    return q * np.sign(np.diag(r))


def _cov(rng: np.random.Generator, d: int, major_m: float, aspect_lo: float,
         aspect_hi: float) -> FloatArray:
    """A random full covariance: major axis σ ``major_m``, the others major / aspect."""
    sig = np.full(d, major_m)
    sig[1:] = major_m / rng.uniform(aspect_lo, aspect_hi, d - 1)
    r = _rotation(rng, d)
    out: FloatArray = (r * sig**2) @ r.T
    return out


def _iso(d: int, sigma_m: float) -> FloatArray:
    return np.eye(d) * sigma_m**2


def _square(rng: np.random.Generator, k: int, side_m: float, d: int = 2) -> FloatArray:
    pos = rng.uniform(0.0, side_m, (k, d))
    if d == 3:
        pos[:, 2] = rng.uniform(0.0, 2.0 * SPACING_M, k)
    return pos


def _scenario(family: str, vpos: FloatArray, vcov: list[FloatArray], tpos: FloatArray,
              tcov: list[FloatArray] | None = None, speeds: FloatArray | None = None,
              forbidden: NDArray[np.bool_] | None = None) -> Scenario:
    vehicles = [Vehicle(id=f"v{i}", position_m=p, covariance_m2=c,
                        speed_m_s=None if speeds is None else float(speeds[i]))
                for i, (p, c) in enumerate(zip(vpos, vcov, strict=True))]
    tc: list[FloatArray | None] = list(tcov) if tcov is not None else [None] * len(tpos)
    tasks = [Task(id=f"t{j}", position_m=p, covariance_m2=c)
             for j, (p, c) in enumerate(zip(tpos, tc, strict=True))]
    pairs = [] if forbidden is None else [(f"v{i}", f"t{j}") for i, j in zip(*np.nonzero(forbidden))]
    prob = Problem.build(vehicles, tasks, forbidden=pairs)
    if speeds is None:
        return Scenario(family=family, problem=prob, cost=DistanceCost())
    return Scenario(family=family, problem=prob, cost=TravelTimeCost(speeds), speed_m_s=speeds)


def uniform(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 13))
    side = SPACING_M * np.sqrt(m)
    sigma = float(_log_u(rng, 0.05, 0.7)) * SPACING_M
    return _scenario("uniform", _square(rng, m, side), [_iso(2, sigma)] * m, _square(rng, m, side))


def heterogeneous(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 13))
    side = SPACING_M * np.sqrt(m)
    sig = _log_u(rng, 0.05, 1.0, m) * SPACING_M
    return _scenario("heterogeneous", _square(rng, m, side), [_iso(2, s) for s in sig],
                     _square(rng, m, side))


def anisotropic(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 13))
    side = SPACING_M * np.sqrt(m)
    covs = [_cov(rng, 2, float(_log_u(rng, 0.1, 0.8)) * SPACING_M, 3.0, 10.0) for _ in range(m)]
    return _scenario("anisotropic", _square(rng, m, side), covs, _square(rng, m, side))


def _unit(rng: np.random.Generator, k: int) -> FloatArray:
    a = rng.uniform(0.0, 2.0 * np.pi, k)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def clustered(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(6, 15))
    k = int(rng.integers(2, 4))
    centres = np.cumsum(rng.uniform(4.0, 8.0, (k, 1)) * SPACING_M * _unit(rng, k), axis=0)
    vpos = centres[rng.integers(0, k, m)] + rng.normal(0.0, 0.7 * SPACING_M, (m, 2))
    tpos = centres[rng.integers(0, k, m)] + rng.normal(0.0, 0.7 * SPACING_M, (m, 2))
    covs = [_cov(rng, 2, float(_log_u(rng, 0.05, 0.6)) * SPACING_M, 1.0, 3.0) for _ in range(m)]
    return _scenario("clustered", vpos, covs, tpos)


def rectangular(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 13))
    n = max(2, m + int(rng.choice([-4, -3, -2, -1, 1, 2, 3, 4])))
    side = SPACING_M * np.sqrt(max(m, n))
    sig = _log_u(rng, 0.05, 0.8, m) * SPACING_M
    return _scenario("rectangular", _square(rng, m, side), [_iso(2, s) for s in sig],
                     _square(rng, n, side))


def three_d(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 11))
    side = SPACING_M * np.sqrt(m)
    covs = [_cov(rng, 3, float(_log_u(rng, 0.1, 0.8)) * SPACING_M, 1.0, 5.0) for _ in range(m)]
    return _scenario("3-D", _square(rng, m, side, 3), covs, _square(rng, m, side, 3))


def uncertain_tasks(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 11))
    side = SPACING_M * np.sqrt(m)
    vcov = [_cov(rng, 2, float(_log_u(rng, 0.05, 0.6)) * SPACING_M, 1.0, 3.0) for _ in range(m)]
    tcov = [_cov(rng, 2, float(_log_u(rng, 0.05, 0.6)) * SPACING_M, 1.0, 3.0) for _ in range(m)]
    return _scenario("uncertain tasks", _square(rng, m, side), vcov, _square(rng, m, side), tcov)


def fleet(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(50, 81))
    n = m + int(rng.integers(-5, 6))
    side = SPACING_M * np.sqrt(max(m, n))
    covs = [_cov(rng, 2, float(_log_u(rng, 0.02, 0.5)) * SPACING_M, 1.0, 3.0) for _ in range(m)]
    return _scenario("fleet 50-80", _square(rng, m, side), covs, _square(rng, n, side))


def travel_time(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(3, 41))
    side = SPACING_M * np.sqrt(m)
    sig = _log_u(rng, 0.05, 0.8, m) * SPACING_M
    speeds = rng.uniform(3.0, 15.0, m)
    return _scenario("travel time", _square(rng, m, side), [_iso(2, s) for s in sig],
                     _square(rng, m, side), speeds=speeds)


def forbidden(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(4, 33))
    side = SPACING_M * np.sqrt(m)
    sig = _log_u(rng, 0.05, 0.8, m) * SPACING_M
    mask = rng.uniform(size=(m, m)) < 0.2
    return _scenario("forbidden", _square(rng, m, side), [_iso(2, s) for s in sig],
                     _square(rng, m, side), forbidden=mask)


def gnss(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(5, 61))
    side = SPACING_M * np.sqrt(m)
    covs = [_cov(rng, 2, float(_log_u(rng, 0.015, 0.15)) * SPACING_M, 1.0, 2.0) for _ in range(m)]
    return _scenario("GNSS-grade", _square(rng, m, side), covs, _square(rng, m, side))


def mixed(rng: np.random.Generator) -> Scenario:
    m = int(rng.integers(5, 31))
    side = SPACING_M * np.sqrt(m)
    degraded = rng.uniform(size=m) < 0.2
    major = np.where(degraded, _log_u(rng, 0.3, 1.0, m), _log_u(rng, 0.015, 0.15, m))
    covs = [_cov(rng, 2, float(s) * SPACING_M, 1.0, 3.0) for s in major]
    return _scenario("mixed", _square(rng, m, side), covs, _square(rng, m, side))


FAMILIES: dict[str, Callable[[np.random.Generator], Scenario]] = {
    "uniform": uniform, "heterogeneous": heterogeneous, "anisotropic": anisotropic,
    "clustered": clustered, "rectangular": rectangular, "3-D": three_d,
    "uncertain tasks": uncertain_tasks, "fleet 50-80": fleet, "travel time": travel_time,
    "forbidden": forbidden, "GNSS-grade": gnss, "mixed": mixed,
}


# --- the ground truth --------------------------------------------------------------------------

@dataclass(frozen=True, slots=True, kw_only=True)
class Events:
    """One scenario's reported events: (m,) pair, (m,) cost over (NaN: no task), the plan; and
    the same for the case's other plan, where the estimator gives them."""

    pair: FloatArray | None
    over: FloatArray | None
    plan: float | None
    other: Events | None = None


def _sqrt(cov: FloatArray) -> FloatArray:
    w, v = np.linalg.eigh(cov)
    out: FloatArray = (v * np.sqrt(np.clip(w, 0.0, None))[..., None, :]) @ np.swapaxes(v, -1, -2)
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class Truth:
    """The frequencies of one scenario's events: (m,) pair, (m,) cost over (NaN: no task), plan."""

    pair: FloatArray
    over: FloatArray
    plan: float


def ground_truth(sc: Scenario, plans: list[IntArray], thresholds: list[FloatArray], draws: int,
                 rng: np.random.Generator) -> list[Truth]:
    """Event frequencies of each plan over ``draws`` independent draws, each draw's optimum
    solved exactly (``thresholds[k]``: plan k's cost thresholds, inf where it has no task).

    Its own sampler (not :func:`gcs_alloc.alloc.expected.sample_positions`) and its own costs: a
    bug the estimator and the truth shared would cancel out.
    """
    prob = sc.problem
    m, n, d = prob.m, prob.n, prob.dim
    veh_sqrt = _sqrt(np.asarray(prob.vehicle_cov_m2))
    task_sqrt = _sqrt(np.asarray(prob.task_cov_m2))
    scale = np.ones(m) if sc.speed_m_s is None else 1.0 / sc.speed_m_s
    optima = np.empty((draws, m), dtype=np.intp)
    over = np.zeros((len(plans), m))
    has_forbidden = bool(prob.forbidden.any())
    batch = max(1, 500_000 // (m * n))
    for lo in range(0, draws, batch):
        k = min(batch, draws - lo)
        veh = prob.vehicle_mean_m + np.einsum("ide,kie->kid", veh_sqrt, rng.normal(size=(k, m, d)))
        task = prob.task_mean_m + np.einsum("jde,kje->kjd", task_sqrt, rng.normal(size=(k, n, d)))
        cost = np.linalg.norm(veh[:, :, None, :] - task[:, None, :, :], axis=-1) * scale[:, None]
        cost[:, prob.forbidden] = np.inf
        for s in range(k):
            if has_forbidden:
                optima[lo + s] = hungarian(cost[s])
            else:
                r, c = linear_sum_assignment(cost[s])
                optima[lo + s] = -1
                optima[lo + s, r] = c
        for p, (plan, threshold) in enumerate(zip(plans, thresholds, strict=True)):
            rows = np.flatnonzero(plan >= 0)
            over[p, rows] += (cost[:, rows, plan[rows]] > threshold[rows]).sum(axis=0)
    out = []
    for p, plan in enumerate(plans):
        rows = np.flatnonzero(plan >= 0)
        over_q = np.full(m, np.nan)
        over_q[rows] = over[p, rows] / draws
        out.append(Truth(pair=(optima == plan[None, :]).mean(axis=0), over=over_q,
                         plan=float((optima == plan[None, :]).all(axis=1).mean())))
    return out


# --- the estimators ----------------------------------------------------------------------------

@dataclass(frozen=True, slots=True, kw_only=True)
class Case:
    """What every estimator sees: the scenario and the decision it scores."""

    scenario: Scenario
    plan: IntArray
    expected: FloatArray
    std: FloatArray
    index: int  # the scenario's number, for a fresh seed per decision
    #: Another plan whose events are scored too: the `mean` policy's (Γ0), where it differs from
    #: ``plan``; it stands for an incumbent the hysteresis keeps, optimal for stale positions.
    other: IntArray | None = None


@dataclass(frozen=True, slots=True)
class Estimator:
    label: str
    run: Callable[[Case], Events]


def _sigma_share(params: SigmaParams) -> Callable[[Case], Events]:
    """Γs of the planned pair and the sigma-point weight of the whole plan."""
    def run(case: Case) -> Events:
        prob = case.scenario.problem
        fw = propagate_allocation(prob, case.scenario.cost, params)
        g = np.clip(fw.gamma_s, 0.0, 1.0)
        rows = np.flatnonzero(case.plan >= 0)
        pair = np.clip(1.0 - fw.gamma_s.sum(axis=1), 0.0, 1.0)
        pair[rows] = g[rows, case.plan[rows]]
        agree = (fw.point_assignments == case.plan[None, :]).all(axis=1)
        plan = float(np.clip(fw.wm[agree].sum(), 0.0, 1.0))
        return Events(pair=pair, over=None, plan=plan)
    return run


def _normal_tail(case: Case) -> Events:
    """P(c > (1 + margin) E[c]) if c were normal with the sigma-point E[c] and std."""
    m = case.plan.shape[0]
    rows = np.flatnonzero(case.plan >= 0)
    e = case.expected[rows, case.plan[rows]]
    s = case.std[rows, case.plan[rows]]
    over = np.full(m, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        over[rows] = np.where(s > 0, ndtr(-MARGIN * e / s), 0.0)
    return Events(pair=None, over=over, plan=None)


def _monte_carlo(samples: int, sampling: str, fresh_seed: bool = False
                 ) -> Callable[[Case], Events]:
    def run(case: Case) -> Events:
        seed = 1_000_003 + case.index if fresh_seed else 0
        conf = plan_confidence(case.scenario.problem, case.scenario.cost, case.plan, case.expected,
                               ConfidenceParams(samples=samples, seed=seed, cost_margin=MARGIN,
                                                sampling=sampling))
        assert conf is not None
        other = None
        if case.other is not None:
            other = Events(pair=conf.pair_probability(case.other),
                           over=conf.cost_over_probability(case.other),
                           plan=conf.plan_probability(case.other))
        return Events(pair=conf.pair_probability(case.plan),
                      over=conf.cost_over_probability(case.plan), plan=conf.p_plan_optimal,
                      other=other)
    return run


def estimators() -> list[Estimator]:
    iid, lhs = "independent", "latin-hypercube"
    return [
        Estimator("Γs κ=1 (old)", _sigma_share(FRAMEWORK_SIGMA)),
        Estimator("Γs κ=3−L", _sigma_share(PAPER_SIGMA)),
        Estimator("normal tail", _normal_tail),
        Estimator("MC 128", _monte_carlo(128, iid)),
        Estimator("MC 256", _monte_carlo(256, iid)),
        Estimator("LHS 64", _monte_carlo(64, lhs)),
        Estimator(CHOSEN, _monte_carlo(128, lhs)),
        Estimator("LHS 256", _monte_carlo(256, lhs)),
        Estimator("LHS 1024", _monte_carlo(1024, lhs)),
        Estimator("LHS 128 fresh seed", _monte_carlo(128, lhs, fresh_seed=True)),
    ]


# --- metrics -----------------------------------------------------------------------------------

@dataclass(slots=True)
class Pool:
    """Reported p and truth q of one estimator's events of one kind."""

    p: list[float] = field(default_factory=list)
    q: list[float] = field(default_factory=list)

    def add(self, p: FloatArray | float, q: FloatArray | float) -> None:
        pa, qa = np.atleast_1d(np.asarray(p, dtype=float)), np.atleast_1d(np.asarray(q, dtype=float))
        # NaN p: not estimated (a cost-over event off the kernel's candidate edges).
        keep = np.isfinite(qa) & np.isfinite(pa)
        self.p.extend(pa[keep].tolist())
        self.q.extend(qa[keep].tolist())


@dataclass(frozen=True, slots=True, kw_only=True)
class Metrics:
    events: int
    mean_p: float
    mean_q: float
    ece: float
    brier: float
    base: float
    floor: float
    contested: float  # share of events with 0.05 <= q <= 0.95
    rms_error: float  # of p against the true probability (the truth's own noise taken out)
    worst: float  # the largest |p - q| (the truth's noise included)

    @property
    def ratio(self) -> float:
        return self.brier / self.base if self.base >= MIN_BASE else float("nan")

    @property
    def floor_ratio(self) -> float:
        return self.floor / self.base if self.base >= MIN_BASE else float("nan")


def _bin(p: FloatArray) -> IntArray:
    out: IntArray = np.minimum((p * BINS).astype(np.intp), BINS - 1)
    return out


def metrics(pool: Pool, truth_draws: int) -> Metrics:
    """The figures of one pool; ``truth_draws`` (the draws behind each q) for the rms error."""
    p, q = np.asarray(pool.p), np.asarray(pool.q)
    b = _bin(p)
    ece = 0.0
    for k in range(BINS):
        sel = b == k
        if sel.any():
            ece += sel.mean() * abs(p[sel].mean() - q[sel].mean())
    qbar = float(q.mean())
    return Metrics(events=p.size, mean_p=float(p.mean()), mean_q=qbar, ece=ece,
                   brier=float(np.mean((p - q) ** 2 + q * (1 - q))), base=qbar * (1 - qbar),
                   floor=float(np.mean(q * (1 - q))),
                   contested=float(np.mean((q >= 0.05) & (q <= 0.95))),
                   # E[(p - q)²] = (p - π)² + Var(q), and q(1 - q)/(N - 1) is unbiased for Var(q).
                   rms_error=float(np.sqrt(max(0.0, np.mean(
                       (p - q) ** 2 - q * (1 - q) / (truth_draws - 1))))),
                   worst=float(np.abs(p - q).max()))


def reliability(pool: Pool) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per non-empty bin: mean reported, mean observed, count."""
    p, q = np.asarray(pool.p), np.asarray(pool.q)
    b = _bin(p)
    xs, ys, ns = [], [], []
    for k in range(BINS):
        sel = b == k
        if sel.any():
            xs.append(p[sel].mean())
            ys.append(q[sel].mean())
            ns.append(int(sel.sum()))
    return np.array(xs), np.array(ys), np.array(ns)


# --- the run -----------------------------------------------------------------------------------

@dataclass(slots=True)
class Results:
    truth_draws: int
    pools: dict[tuple[str, str, str], Pool] = field(default_factory=dict)  # (est, event, family)
    times_ms: dict[tuple[str, str], list[float]] = field(default_factory=dict)  # (est, family)
    decide_ms: dict[str, list[float]] = field(default_factory=dict)  # family
    sizes: dict[str, list[tuple[int, int]]] = field(default_factory=dict)

    def pool(self, est: str, event: str, family: str) -> Pool:
        return self.pools.setdefault((est, event, family), Pool())

    def merged(self, est: str, event: str, families: list[str]) -> Pool:
        out = Pool()
        for fam in families:
            got = self.pools.get((est, event, fam))
            if got is not None:
                out.p.extend(got.p)
                out.q.extend(got.q)
        return out


def _warm_up(ests: list[Estimator]) -> None:
    """Load numba and the kernels (both paths) outside the timings."""
    rng = np.random.default_rng(12345)
    for make in (uniform, fleet, forbidden):
        sc = make(rng)
        case = _case(sc, 0)
        for est in ests:
            est.run(case)


def _case(sc: Scenario, index: int) -> Case:
    d = solve(sc.problem, "expected", sc.cost,
              PolicyConfig(confidence=ConfidenceParams(samples=0)))
    plan = d.task_of_vehicle
    # The `mean` policy's plan is the decision's Γ0 (the allocator on the mean positions).
    other = np.where(d.gamma0.any(axis=1), d.gamma0.argmax(axis=1), -1)
    return Case(scenario=sc, plan=plan, expected=d.expected_cost, std=d.cost_std, index=index,
                other=None if np.array_equal(other, plan) else other)


def _threshold(case: Case, plan: IntArray) -> FloatArray:
    rows = np.flatnonzero(plan >= 0)
    threshold = np.full(plan.shape[0], np.inf)
    threshold[rows] = (1.0 + MARGIN) * case.expected[rows, plan[rows]]
    return threshold


def run(per_family: int, truth_draws: int, seed: int, ests: list[Estimator],
        log: Callable[[str], None]) -> Results:
    res = Results(truth_draws=truth_draws)
    index = 0
    for f, (fam, make) in enumerate(FAMILIES.items()):
        gen = np.random.default_rng([seed, f])
        t_fam = time.perf_counter()
        for k in range(per_family):
            sc = make(gen)
            t0 = time.perf_counter()
            case = _case(sc, index)
            res.decide_ms.setdefault(fam, []).append(1e3 * (time.perf_counter() - t0))
            res.sizes.setdefault(fam, []).append((sc.problem.m, sc.problem.n))
            plans = [case.plan] + ([] if case.other is None else [case.other])
            truths = ground_truth(sc, plans, [_threshold(case, p) for p in plans], truth_draws,
                                  np.random.default_rng([seed, f, k, 7]))
            for est in ests:
                t0 = time.perf_counter()
                got = est.run(case)
                res.times_ms.setdefault((est.label, fam), []).append(
                    1e3 * (time.perf_counter() - t0))
                scored = [(got, truths[0], case.plan, "")]
                if got.other is not None:
                    scored.append((got.other, truths[1], plans[1], OTHER))
                for ev, truth, plan, kind in scored:
                    rows = np.flatnonzero(plan >= 0)
                    if ev.pair is not None:
                        res.pool(est.label, "pair" + kind, fam).add(ev.pair, truth.pair)
                    if ev.over is not None:
                        res.pool(est.label, "cost over" + kind, fam).add(ev.over[rows],
                                                                        truth.over[rows])
                    if ev.plan is not None:
                        res.pool(est.label, "plan" + kind, fam).add(ev.plan, truth.plan)
            index += 1
        log(f"  {fam}: {per_family} scenarios in {time.perf_counter() - t_fam:.1f} s")
    return res


# --- output ------------------------------------------------------------------------------------

def _f(x: float, digits: int = 3) -> str:
    return "—" if not np.isfinite(x) else f"{x:.{digits}f}"


def _label(est: str) -> str:
    return f"**{est}**" if est == CHOSEN else est


def overall_table(res: Results, ests: list[Estimator], event: str) -> list[str]:
    fams = list(FAMILIES)
    lines = [f"{event} events, all families pooled:",
             ("| estimator | events | mean p | mean q | ECE | rms error | worst | Brier | base "
              "| Brier/base | floor | floor/base | ms/decision |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for est in ests:
        pool = res.merged(est.label, event, fams)
        if not pool.p:
            continue
        mt = metrics(pool, res.truth_draws)
        ms = np.median([t for fam in fams for t in res.times_ms[(est.label, fam)]])
        lines.append(f"| {_label(est.label)} | {mt.events} | {_f(mt.mean_p)} | {_f(mt.mean_q)} | "
                     f"{_f(mt.ece)} | {_f(mt.rms_error)} | {_f(mt.worst)} | {_f(mt.brier)} | {_f(mt.base)} | {_f(mt.ratio, 2)} | "
                     f"{_f(mt.floor)} | {_f(mt.floor_ratio, 2)} | {ms:.2f} |")
    return lines


def family_table(res: Results, ests: list[Estimator], event: str) -> list[str]:
    have = [e.label for e in ests if res.merged(e.label, event, list(FAMILIES)).p]
    head = "| family | events | contested | base | floor/base | " + " | ".join(
        f"{_label(e)}" for e in have) + " |"
    lines = [f"{event} events by family (ECE · rms error · Brier/base):", head,
             "|" + "---|" * (5 + len(have))]
    for fam in FAMILIES:
        ref = metrics(res.pool(have[0], event, fam), res.truth_draws)
        cells = []
        for e in have:
            mt = metrics(res.pool(e, event, fam), res.truth_draws)
            cells.append(f"{_f(mt.ece)} · {_f(mt.rms_error)} · {_f(mt.ratio, 2)}")
        lines.append(f"| {fam} | {ref.events} | {100 * ref.contested:.0f}% | {_f(ref.base)} | "
                     f"{_f(ref.floor_ratio, 2)} | " + " | ".join(cells) + " |")
    return lines


def timing_table(res: Results, ests: list[Estimator]) -> list[str]:
    lines = [("median ms per decision (the estimator alone; decide: the `expected` decision "
              "without confidence):"),
             "| family | m | n | decide | " + " | ".join(_label(e.label) for e in ests) + " |",
             "|" + "---|" * (4 + len(ests))]
    for fam in FAMILIES:
        ms = np.array(res.sizes[fam])
        mr = f"{ms[:, 0].min()}-{ms[:, 0].max()}"
        nr = f"{ms[:, 1].min()}-{ms[:, 1].max()}"
        cells = [f"{np.median(res.times_ms[(e.label, fam)]):.2f}" for e in ests]
        lines.append(f"| {fam} | {mr} | {nr} | {np.median(res.decide_ms[fam]):.2f} | "
                     + " | ".join(cells) + " |")
    return lines


def plot(res: Results, ests: list[Estimator], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = list(FAMILIES)
    fig, axes = plt.subplots(2, 3, figsize=(16, 9), gridspec_kw={"height_ratios": [3, 1]},
                             sharex="col")
    colours = plt.get_cmap("tab10")
    for col, event in enumerate(EVENTS):
        ax, ax_n = axes[0, col], axes[1, col]
        ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfect")
        for e, est in enumerate(ests):
            pool = res.merged(est.label, event, fams)
            if not pool.p:
                continue
            xs, ys, ns = reliability(pool)
            mt = metrics(pool, res.truth_draws)
            bold = est.label == CHOSEN
            ax.plot(xs, ys, marker="o", ms=4, lw=2.5 if bold else 1.2, color=colours(e),
                    label=f"{est.label}: ECE {mt.ece:.3f}, Brier/base {mt.ratio:.2f}")
            if bold or est.label.startswith("Γs κ=1"):
                for x, y, n in zip(xs, ys, ns, strict=True):
                    ax.annotate(str(n), (x, y), textcoords="offset points", xytext=(4, -10),
                                fontsize=7, color=colours(e))
            edges = np.arange(BINS + 1) / BINS
            counts = np.histogram(np.asarray(pool.p), bins=edges)[0]
            ax_n.stairs(counts, edges, color=colours(e), lw=2.0 if bold else 0.8)
        # P(c > 1.2 E[c]) < 1/1.2 (Markov) and is far lower in practice: zoom to the data.
        top = max(0.5, float(np.ceil(10 * max(max(res.merged(e.label, event, fams).p, default=0)
                                               for e in ests)) / 10))
        ax.set_title(f"{event} events")
        ax.set_ylabel("observed (truth frequency, mean per bin)")
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right" if event != "cost over" else "upper left")
        ax_n.set_yscale("log")
        ax_n.set_xlabel("reported probability (10 equal-width bins)")
        ax_n.set_ylabel("events per bin")
        ax_n.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def kernel_timing(sizes: list[int], draws: int) -> list[str]:
    """µs per draw of the two paths of :func:`plan_confidence`, and the kernel's one-off load."""
    t0 = time.perf_counter()
    sc = fleet(np.random.default_rng(0))
    case = _case(sc, 0)
    plan_confidence(sc.problem, sc.cost, case.plan, case.expected,
                    ConfidenceParams(samples=8), method="kernel")
    load_s = time.perf_counter() - t0
    lines = [(f"numba and kernel load (first call): {load_s:.2f} s; "
              f"auto uses the kernel above max(m, n) = {KERNEL_MIN_SIZE}"),
             "| m = n | hungarian µs/draw | kernel µs/draw | same optima |",
             "|---|---|---|---|"]
    for m in sizes:
        rng = np.random.default_rng(m)
        side = SPACING_M * np.sqrt(m)
        covs = [_cov(rng, 2, float(_log_u(rng, 0.05, 0.6)) * SPACING_M, 1.0, 3.0) for _ in range(m)]
        sc = _scenario("timing", _square(rng, m, side), covs, _square(rng, m, side))
        case = _case(sc, 0)
        params = ConfidenceParams(samples=draws)
        out = {}
        per = {}
        for method in ("hungarian", "kernel"):
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                out[method] = plan_confidence(sc.problem, sc.cost, case.plan, case.expected,
                                              params, method=method)
                best = min(best, time.perf_counter() - t0)
            per[method] = 1e6 * best / draws
        a, b = out["hungarian"], out["kernel"]
        assert a is not None and b is not None
        same = a.draw_optima is not None and b.draw_optima is not None and bool(
            np.array_equal(a.draw_optima, b.draw_optima))
        lines.append(f"| {m} | {per['hungarian']:.1f} | {per['kernel']:.1f} | "
                     f"{'yes' if same else 'NO'} |")
    return lines


# --- the expected regret -----------------------------------------------------------------------

def regret_truth(sc: Scenario, plan: IntArray, draws: int,
                 rng: np.random.Generator) -> tuple[float, float]:
    """E[C(plan) − C*] over ``draws`` independent draws (its own sampler, as
    :func:`ground_truth`), and its standard error."""
    prob = sc.problem
    m, n, d = prob.m, prob.n, prob.dim
    veh_sqrt = _sqrt(np.asarray(prob.vehicle_cov_m2))
    task_sqrt = _sqrt(np.asarray(prob.task_cov_m2))
    scale = np.ones(m) if sc.speed_m_s is None else 1.0 / sc.speed_m_s
    rows = np.flatnonzero(plan >= 0)
    has_forbidden = bool(prob.forbidden.any())
    out = np.empty(draws)
    batch = max(1, 500_000 // (m * n))
    for lo in range(0, draws, batch):
        k = min(batch, draws - lo)
        veh = prob.vehicle_mean_m + np.einsum("ide,kie->kid", veh_sqrt, rng.normal(size=(k, m, d)))
        task = prob.task_mean_m + np.einsum("jde,kje->kjd", task_sqrt, rng.normal(size=(k, n, d)))
        cost = np.linalg.norm(veh[:, :, None, :] - task[:, None, :, :], axis=-1) * scale[:, None]
        cost[:, prob.forbidden] = np.inf
        for s in range(k):
            if has_forbidden:
                opt = hungarian(cost[s])
                r = np.flatnonzero(opt >= 0)
                best = float(cost[s][r, opt[r]].sum())
            else:
                r, c = linear_sum_assignment(cost[s])
                best = float(cost[s][r, c].sum())
            out[lo + s] = float(cost[s][rows, plan[rows]].sum()) - best
    return float(out.mean()), float(out.std(ddof=1) / np.sqrt(draws))


@dataclass(slots=True)
class RegretPool:
    """One estimator's regret figures against their truths, scenario by scenario."""

    est: list[float] = field(default_factory=list)
    se: list[float] = field(default_factory=list)
    truth: list[float] = field(default_factory=list)
    truth_se: list[float] = field(default_factory=list)

    def row(self, label: str) -> str:
        e, s = np.array(self.est), np.array(self.se)
        t, ts = np.array(self.truth), np.array(self.truth_se)
        err = e - t
        raw = float(np.sqrt(np.mean(err**2)))
        noise = float(np.sqrt(np.mean(ts**2)))
        rms = float(np.sqrt(max(0.0, raw**2 - noise**2)))
        cover = float(np.mean(np.abs(err) <= 2.0 * np.hypot(s, ts)))
        return (f"| {label} | {len(e)} | {t.mean():.3f} | {raw:.3f} | {noise:.3f} | {rms:.3f} | "
                f"{rms / max(t.mean(), 1e-12):.1%} | {np.abs(err).max():.3f} | "
                f"{float(np.sqrt(np.mean(s**2))):.3f} | {cover:.0%} |")


REGRET_ESTIMATORS = (("LHS 128 (default)", 128, "latin-hypercube"),
                     ("MC 128", 128, "independent"), ("LHS 256", 256, "latin-hypercube"))
#: rms error: of the estimate against the truth, raw and with the truth's own noise (its rms
#: standard error) taken out; worst: the largest |error| (noise included); reported se: the
#: rms of the standard errors the estimate reports; within 2 se: how often |error| ≤ 2 √(se² +
#: the truth's se²).
REGRET_HEAD = [("| family | scenarios | mean truth | rms error (raw) | truth's se | rms error | "
                "/ mean truth | worst | reported se | within 2 se |"),
               "|---|---|---|---|---|---|---|---|---|---|"]


def regret_accuracy(per_family: int, truth_draws: int, seed: int,
                    log: Callable[[str], None]) -> list[str]:
    """Tables of the regret's error against the truth, per family and pooled, per estimator."""
    pools: dict[tuple[str, str], RegretPool] = {}
    for f, (fam, make) in enumerate(FAMILIES.items()):
        gen = np.random.default_rng([seed, f])
        t_fam = time.perf_counter()
        for k in range(per_family):
            sc = make(gen)
            case = _case(sc, k)
            truth, truth_se = regret_truth(sc, case.plan, truth_draws,
                                           np.random.default_rng([seed, f, k, 11]))
            for label, samples, sampling in REGRET_ESTIMATORS:
                conf = plan_confidence(sc.problem, sc.cost, case.plan, case.expected,
                                       ConfidenceParams(samples=samples, sampling=sampling))
                assert conf is not None and conf.regret is not None
                assert conf.regret_se is not None
                for key in ((label, fam), (label, "all")):
                    pool = pools.setdefault(key, RegretPool())
                    pool.est.append(conf.regret)
                    pool.se.append(conf.regret_se)
                    pool.truth.append(truth)
                    pool.truth_se.append(truth_se)
        log(f"  {fam}: {per_family} scenarios in {time.perf_counter() - t_fam:.1f} s")
    lines = []
    for label, _, _ in REGRET_ESTIMATORS:
        title = (f"**{label}**: expected regret against the truth (cost units: m; s for "
                 "travel time)")
        lines += ["", title, "", *REGRET_HEAD]
        lines += [pools[(label, fam)].row(fam) for fam in FAMILIES]
        lines.append(pools[(label, "all")].row("**all**"))
    return lines


def _best_ms(fn: Callable[[], object], repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def regret_timing(sizes: list[int], repeat: int) -> list[str]:
    """Milliseconds of the confidence figures without and with the regret, per solve path, at
    the daemon's defaults (128 hypercube draws), and of the whole decision (``solve``). "without"
    is the whole call less the regret's own step (``draw_regret``, which the call runs once),
    timed alone on the same draws: the costs of each draw's optimum and of the plan's pairs, and
    their means."""
    cfg = ConfidenceParams()
    lines = [("| m = n | path | confidence without regret ms | with regret ms | "
              "regret's step ms | added | whole decision ms |"), "|---|---|---|---|---|---|---|"]
    for m in sizes:
        rng = np.random.default_rng(m)
        side = SPACING_M * np.sqrt(m)
        covs = [_cov(rng, 2, float(_log_u(rng, 0.05, 0.6)) * SPACING_M, 1.0, 3.0)
                for _ in range(m)]
        sc = _scenario("timing", _square(rng, m, side), covs, _square(rng, m, side))
        case = _case(sc, 0)
        prob, cost = sc.problem, sc.cost
        decide_ms = _best_ms(partial(solve, prob, "expected", cost), repeat)
        veh, task = sample_positions(prob, np.random.default_rng(cfg.seed), cfg.samples,
                                     sampling=cfg.sampling)
        for method in ("hungarian", "kernel"):
            conf = plan_confidence(prob, cost, case.plan, case.expected, cfg, method=method)
            assert conf is not None and conf.draw_optima is not None
            with_ms = _best_ms(partial(plan_confidence, prob, cost, case.plan, case.expected,
                                       cfg, method=method), repeat)
            step_ms = _best_ms(partial(draw_regret, prob, cost, veh, task, conf.draw_optima,
                                       case.plan, cfg.sampling), repeat)
            lines.append(f"| {m} | {method} | {with_ms - step_ms:.2f} | {with_ms:.2f} | "
                         f"{step_ms:.3f} | {step_ms / (with_ms - step_ms):.1%} | "
                         f"{decide_ms:.2f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 scenarios per family (smoke test)")
    ap.add_argument("--scenarios", type=int, default=None, help="scenarios per family (40)")
    ap.add_argument("--truth-draws", type=int, default=None, help="per scenario (1000; quick 500)")
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--out", type=Path, default=Path("logs/calibration-reliability.png"))
    ap.add_argument("--timing", action="store_true",
                    help="only time plan_confidence's hungarian and kernel paths by size")
    ap.add_argument("--regret", action="store_true",
                    help="only the expected regret: its error against the truth (10 scenarios "
                         "per family; quick 2) and its added time at m = 8, 24, 100")
    args = ap.parse_args(argv)
    if args.timing:
        print("\n".join(kernel_timing([8, 16, 24, 32, 48, 64, 128, 256], 256)))
        return 0
    if args.regret:
        per_family = args.scenarios or (2 if args.quick else 10)
        truth_draws = args.truth_draws or (500 if args.quick else 1000)
        _warm_up([Estimator(CHOSEN, _monte_carlo(128, "latin-hypercube"))])
        t0 = time.perf_counter()
        print(f"regret: {per_family} scenarios per family × {len(FAMILIES)} families, truth "
              f"{truth_draws} independent draws each, seed {args.seed}")
        lines = regret_accuracy(per_family, truth_draws, args.seed, print)
        print(f"run: {time.perf_counter() - t0:.0f} s")
        print("\n".join(lines))
        print()
        print("\n".join(regret_timing([8, 24, 100], 5 if args.quick else 20)))
        return 0
    per_family = args.scenarios or (2 if args.quick else 40)
    truth_draws = args.truth_draws or (500 if args.quick else 1000)
    ests = estimators()
    t0 = time.perf_counter()
    _warm_up(ests)
    print(f"calibration: {per_family} scenarios per family × {len(FAMILIES)} families, "
          f"truth {truth_draws} draws each, seed {args.seed}, cost margin {MARGIN:.0%}")
    res = run(per_family, truth_draws, args.seed, ests, print)
    total_s = time.perf_counter() - t0
    print(f"run: {total_s:.0f} s")
    for event in EVENTS + OTHER_EVENTS:
        print()
        print("\n".join(overall_table(res, ests, event)))
    for event in EVENTS:
        print()
        print("\n".join(family_table(res, ests, event)))
    print()
    print("\n".join(timing_table(res, ests)))
    plot(res, ests, args.out, f"Reliability: {per_family} scenarios × {len(FAMILIES)} families, "
         f"truth {truth_draws} draws each (seed {args.seed}); numbers: events per bin")
    print()
    print(f"reliability diagram: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
