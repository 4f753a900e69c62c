"""Calibrated confidence: how likely it is that the plan is what perfect knowledge would choose.

The events, for a plan σ (vehicle i → task σ(i), or none):

* **pair** (per vehicle): if the true positions were known, the minimum-cost assignment of the
  true costs (the *clairvoyant optimum*) would give vehicle i the same task σ(i) (or, where the
  plan gives it none, none);
* **cost over** (per assigned vehicle): vehicle i's true cost to reach σ(i) exceeds its threshold,
  ``(1 + cost_margin) × E[c_iσ(i)]``;
* **plan** (per decision): the clairvoyant optimum is σ, every pair of it.

All three are estimated from the same ``samples`` seeded draws of every true position (vehicles
and uncertain tasks, from the problem's own distributions, correlated vehicles included), with the
clairvoyant optimum of each draw solved exactly. The draws are a Latin hypercube in the standard
normals (:data:`gcs_alloc.alloc.expected.SAMPLINGS`): every coordinate of every vehicle takes one
draw from each of ``samples`` equally likely strata. The frequency over them is an unbiased
estimate of the probability, so it is calibrated up to its sampling noise, which is at most that
of ``samples − 1`` independent draws (standard error ≤ 0.5/√(samples − 1): 0.044 at the default
128) and, measured, as small at 128 as independent draws' at 256 (rms error 0.025 for a pair's
probability, 0.014 for a cost-over one: ``benchmarks/calibration.py``, against an independent
1,000-draw ground truth). Three to a few dozen sigma points (the paper's Γs) cannot estimate the
probability of a combinatorial event, and measured ECE 0.25 (issue 13).

The draws come from ``numpy.random.default_rng(seed)`` alone, so every decision of a run uses the
same standard-normal draws transformed by its own covariances: the same problem and seed give the
same figures bit for bit (replay re-derives them), and a figure moves between decisions because the
fleet moved, not because of fresh noise. (Logs written before the hypercube, which record no
``sampling``, were decided from 256 independent draws, and replay re-derives them so.)

Each draw's optimum is one assignment problem. For the straight-line costs of
:mod:`gcs_alloc.alloc.costs` (distance, travel time) a numba kernel solves them all from the
optimum of the expected-cost problem: with its column potentials v kept, each row's potential is
its own minimum reduced cost in the draw, every row whose planned column is still its minimum keeps
it, and only the rows that lost theirs are re-assigned, first by Jonker and Volgenant's augmenting
row reduction, then by shortest augmenting paths (as in :mod:`gcs_alloc.alloc.fast`). Large
problems work on each row's cheapest candidate columns, certified against the rest per draw
(:mod:`gcs_alloc.alloc.confidence_kernel`). The draws' costs are computed inside the kernel from
the positions, never stored as m × n matrices. Small problems (where loading the kernel would cost
more than the solves) and other cost models solve each draw with :func:`hungarian`.

**Expected regret** (per decision, and each vehicle's share): from the same draws, the mean of
C(σ) − C*, the true cost of the plan minus that of the draw's clairvoyant optimum, in the cost
model's unit (metres for distance, seconds for travel time: :data:`~gcs_alloc.alloc.costs.
COST_UNITS`). It is what committing to σ now is expected to cost over allocating with perfect
knowledge of where everyone is: ≥ 0 in every draw, up to the last bits of rounding, for a plan
of as many pairs as the forbidden pairs allow (every policy's with the Hungarian allocator, and
the daemon's incumbent, which its hysteresis extends to as many), since the optimum is the
cheapest of those; 0 when the optimum is σ in every draw. Vehicle i's share is the mean of c_iσ(i) − c_i,opt(i); the shares sum to the total, and one
can be negative (a vehicle the optimum would send farther to free a nearer task for another). As
the allocation does, it counts the pairs only: a vehicle without a task, or a task without a
vehicle, costs nothing in the plan or the optimum (the single-task problem has no prizes; route
decisions, which have them, carry no confidence figures). Both solve paths give the same optima,
and the costs of both assignments are computed the same way from the draws (:class:`DrawCosts`),
so the figure does not depend on the path. Its standard error is the draws' standard deviation of
C(σ) − C* over √(samples − 1) for the hypercube (an upper bound: Owen 1997), over √samples for
independent draws.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc.allocators import IntArray, hungarian
from gcs_alloc.alloc.costs import COST_UNITS, CostModel, DetourCost, DistanceCost, TravelTimeCost
from gcs_alloc.alloc.expected import SAMPLINGS, sample_positions
from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.errors import InputError

#: Up to this many vehicles or tasks each draw is solved with :func:`hungarian`, unless the kernel
#: is loaded already (the daemon loads it in its warm-up); above it, by the warm-started numba
#: kernel. The kernel is 5-12 times faster per draw (benchmarks/calibration.py
#: --timing: 5.4 against 27.4 µs at m = 8, 10.8 against 69 at m = 24), but loading numba and the
#: kernel costs ~0.6 s once per process: more than a one-shot ``gcs-alloc solve`` of a small
#: fleet takes in all.
KERNEL_MIN_SIZE = 24
#: The kernel works on candidate edges when they are at most this share of a row (k ≤ size / 6),
#: else every draw is dense. Side by side (benchmarks/scale.py's fleets, σ ≈ spacing/3, kernel
#: only, 256 draws, 2 lanes): m = 50 dense 4 ms, 16 candidates 8 ms; m = 100 (3-D) 20 and 19 ms;
#: m = 300 200 ms and 158 ms (32 candidates); m = 1000 with σ ≈ spacing/12 1368 ms and 410 ms (16).
SPARSE_MAX_SHARE = 1.0 / 6.0
#: Draws per batch of dense cost matrices on the Hungarian path (memory: batch × m × n doubles).
_BATCH_ENTRIES = 2_000_000


@dataclass(frozen=True, slots=True, kw_only=True)
class ConfidenceParams:
    """How the confidence figures are estimated.

    ``samples`` draws of the true positions from ``seed``, made as ``sampling`` says (one of
    :data:`~gcs_alloc.alloc.expected.SAMPLINGS`); a vehicle's cost is "over" when it exceeds
    ``(1 + cost_margin)`` times its expected cost. ``samples = 0`` turns the estimate off (every
    figure is then None).
    """

    samples: int = 128
    seed: int = 0
    cost_margin: float = 0.2
    sampling: str = "latin-hypercube"

    def __post_init__(self) -> None:
        if isinstance(self.samples, bool) or self.samples < 0:
            raise InputError("confidence.samples: must be an integer >= 0")
        if not (np.isfinite(self.cost_margin) and self.cost_margin >= 0.0):
            raise InputError("confidence.cost_margin: must be a number >= 0")
        if self.sampling not in SAMPLINGS:
            raise InputError(f"confidence.sampling: expected one of {', '.join(SAMPLINGS)}, "
                             f"got {self.sampling!r}")

    def to_dict(self) -> dict[str, Any]:
        """As logged: ``sampling`` only when it is not "independent", the draws of every log
        written before it (so that those replay to the same parameters)."""
        out: dict[str, Any] = {"samples": self.samples, "seed": self.seed,
                               "cost_margin": self.cost_margin}
        if self.sampling != "independent":
            out["sampling"] = self.sampling
        return out


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Regret:
    """The expected regret of committing to a plan now: its expected extra cost over the
    allocation perfect knowledge of the true positions would make (see the module docstring).

    Attributes
    ----------
    total : E[C(plan) − C(clairvoyant optimum)] over the draws, in ``unit``; ≥ 0 (to rounding)
        for a plan of as many pairs as the optimum; +inf when the plan holds a forbidden pair.
    standard_error : its sampling error (one standard error: the draws' standard deviation of
        C(plan) − C* over √(samples − 1) for the hypercube, an upper bound, over √samples for
        independent draws); None with a single draw or an infinite total.
    per_vehicle : (m,) each vehicle's share, E[c_i,plan(i) − c_i,opt(i)] (0 for a vehicle
        without a task in both); they sum to ``total``; one may be negative.
    unit : the cost model's unit, "m" (distance) or "s" (travel time); None for a model of
        unknown unit.
    """

    total: float
    standard_error: float | None
    per_vehicle: FloatArray
    unit: str | None


def _pair_costs(cost_model: CostModel, problem: Problem, veh: FloatArray, task: FloatArray,
                cols: NDArray[np.intp]) -> FloatArray:
    """(..., S, m) cost of vehicle i to task ``cols[..., s, i]`` (≥ 0) at draw s's positions:
    ``veh`` (S, m, d), ``task`` (S, n, d) or, the same in every draw, (n, d). The same
    operations, so the same bits, as the model's (S, m, n) matrices hold there; for the
    straight-line models without forming them, a coordinate at a time over (..., m, S): the
    layout sample_positions makes the vehicles in, and a gather of one coordinate of the tasks
    (measured 3-6 times faster than gathering (S, m, d) points with take_along_axis at
    m = 8-1000 with the tasks known, 1.4-3 times with them uncertain)."""
    if type(cost_model) is DistanceCost or type(cost_model) is TravelTimeCost:
        count, d = veh.shape[0], veh.shape[2]
        vt = veh.transpose(1, 0, 2)  # (m, S, d): contiguous for sample_positions' draws
        ct = np.swapaxes(cols, -1, -2)  # (..., m, S)
        if task.ndim == 2:
            coords = [np.ascontiguousarray(task[:, k]) for k in range(d)]
            flat = None
        else:
            n = task.shape[1]
            flat = np.ascontiguousarray(task).reshape(-1)
            at = ct * d
            at += np.arange(count) * (n * d)
        acc: FloatArray | None = None
        for k in range(d):  # as costs._distance: one coordinate at a time, squared, summed
            tk = coords[k].take(ct) if flat is None else flat.take(at + k)
            t = vt[..., k] - tk
            t *= t
            acc = t if acc is None else np.add(acc, t, out=acc)
        assert acc is not None
        dist: FloatArray = np.sqrt(acc, out=acc)
        if type(cost_model) is TravelTimeCost:
            dist /= np.asarray(cost_model.speed_m_s)[:, None]
        out: FloatArray = np.ascontiguousarray(np.swapaxes(dist, -1, -2))
        return out
    if isinstance(cost_model, DetourCost):
        base = _pair_costs(cost_model.base, problem, veh, task, cols)
        detour: FloatArray = base + cost_model.extra[np.arange(problem.m), cols]
        return detour
    # Any other model: its (b, m, n) matrices a batch of draws at a time, the pairs read off.
    count = veh.shape[0]
    every = np.broadcast_to(task, (count, *task.shape[-2:]))
    lead = cols.reshape(-1, count, problem.m)
    got = np.empty(lead.shape)
    batch = max(1, _BATCH_ENTRIES // max(1, problem.m * problem.n))
    for lo in range(0, count, batch):
        hi = min(count, lo + batch)
        c = np.asarray(cost_model(veh[lo:hi], every[lo:hi]), dtype=np.float64)
        for q in range(lead.shape[0]):
            got[q, lo:hi] = np.take_along_axis(c, lead[q, lo:hi, :, None], axis=2)[..., 0]
    return got.reshape(cols.shape)


def draw_pair_cost(problem: Problem, cost_model: CostModel, veh: FloatArray, task: FloatArray,
                   plans: IntArray) -> FloatArray:
    """(..., samples, m) true cost of each vehicle's pair in each draw, at the vehicles'
    positions ``veh`` (samples, m, d) and the tasks' ``task`` (samples, n, d), or (n, d) when
    every draw has them the same: for one plan (m,), one per draw (samples, m), or several of
    those (..., samples, m). Task index, -1 none (cost 0); +inf for a forbidden pair."""
    m = problem.m
    idx = np.asarray(plans, dtype=np.intp)
    if idx.ndim == 1:
        idx = np.broadcast_to(idx, (veh.shape[0], m))
    none = idx < 0
    cols = np.maximum(idx, 0)
    out = _pair_costs(cost_model, problem, veh, task, cols)
    if none.any():
        out[none] = 0.0
    if problem.forbidden.any():
        out[~none & problem.forbidden[np.arange(m), cols]] = np.inf
    return out


def _regret(plan_cost: FloatArray, plan_total: FloatArray, optimum_cost: FloatArray,
            optimum_total: FloatArray, sampling: str, unit: str | None) -> Regret:
    """The :class:`Regret` from each draw's costs of the plan and of the optimum, per vehicle
    (samples, m) and in all (samples,)."""
    diff = plan_total - optimum_total
    count = diff.shape[0]
    total = float(diff.mean())
    se = None
    if count > 1 and math.isfinite(total):
        dev = diff - total
        var = float(dev @ dev) / (count - 1)  # the draws' variance of C(plan) − C*
        se = math.sqrt(var / (count - 1 if sampling == "latin-hypercube" else count))
    per_vehicle: FloatArray = (plan_cost - optimum_cost).mean(axis=0)
    return Regret(total=total, standard_error=se, per_vehicle=per_vehicle, unit=unit)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class DrawCosts:
    """What the regret of a plan needs from a decision's draws: the true positions of every
    draw, ``vehicle_m`` (samples, m, d) and ``task_m`` (samples, n, d), or (n, d) when no task is
    uncertain, the cost model, and each draw's clairvoyant optimum's cost per vehicle,
    ``optimum_cost`` (samples, m) (0 where it gives the vehicle no task) and in all,
    ``optimum_total`` (samples,). O(samples × (m + n)) numbers; no m × n matrix is kept."""

    problem: Problem
    cost_model: CostModel
    vehicle_m: FloatArray = field(repr=False)
    task_m: FloatArray = field(repr=False)
    optimum_cost: FloatArray = field(repr=False)
    optimum_total: FloatArray = field(repr=False)
    sampling: str

    def pair_cost(self, plans: IntArray) -> FloatArray:
        """:func:`draw_pair_cost` at these draws."""
        return draw_pair_cost(self.problem, self.cost_model, self.vehicle_m, self.task_m, plans)

    def regret(self, plan: IntArray) -> Regret:
        """The :class:`Regret` of ``plan`` (m,)."""
        cost = self.pair_cost(plan)
        return _regret(cost, cost.sum(axis=1), self.optimum_cost, self.optimum_total,
                       self.sampling, COST_UNITS.get(self.cost_model.name))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PlanConfidence:
    """The confidence figures of one decision, over (m,) vehicles and (n,) tasks in the problem's
    order.

    Attributes
    ----------
    pair_optimal : (m, n) P(the clairvoyant optimum gives vehicle i task j): the calibrated
        counterpart of the paper's Γs. A row sums to P(the optimum gives vehicle i a task).
    cost_over : (m, n) P(c_ij > (1 + cost_margin) E[c_ij]); NaN for a forbidden pair, and on
        the kernel path for a pair that is not among its row's candidates (far from optimal in
        the expected-cost problem; never a pair of the plan).
    p_plan_optimal : P(the clairvoyant optimum is the decided plan, every pair of it).
    regret : the decided plan's expected regret, E[C(plan) − C(clairvoyant optimum)], in
        ``cost_unit`` (see the module docstring); None in a decision logged before it.
    regret_se : its standard error (:class:`Regret`); None with one draw, and where ``regret``
        is None.
    vehicle_regret : (m,) each vehicle's share of ``regret`` (they sum to it); None with it.
    cost_unit : "m" (distance) or "s" (travel time): the unit of the regret; None for a cost
        model of unknown unit (and in a decision logged before the regret).
    draw_optima : (samples, m) each draw's optimum (-1: no task), for :meth:`plan_probability`
        of another plan (the incumbent the daemon keeps); not logged (None when read back from a
        log), re-derived on replay.
    draw_plan_cost, draw_optimum_cost : (samples,) each draw's true cost of the decided plan and
        of its clairvoyant optimum (their mean difference is ``regret``); ``draw_costs`` what
        :meth:`plan_regret` of another plan needs. Not logged, as ``draw_optima``.
    """

    pair_optimal: FloatArray
    cost_over: FloatArray
    p_plan_optimal: float
    samples: int
    seed: int
    cost_margin: float
    method: str
    regret: float | None = None
    regret_se: float | None = None
    vehicle_regret: FloatArray | None = None
    cost_unit: str | None = None
    draw_optima: NDArray[np.intp] | None = field(default=None, repr=False)
    draw_plan_cost: FloatArray | None = field(default=None, repr=False)
    draw_optimum_cost: FloatArray | None = field(default=None, repr=False)
    draw_costs: DrawCosts | None = field(default=None, repr=False)

    @property
    def regret_estimate(self) -> Regret | None:
        """The decided plan's :class:`Regret`; None where ``regret`` is (a log before it)."""
        if self.regret is None or self.vehicle_regret is None:
            return None
        return Regret(total=self.regret, standard_error=self.regret_se,
                      per_vehicle=self.vehicle_regret, unit=self.cost_unit)

    def pair_probability(self, plan: IntArray) -> FloatArray:
        """(m,) P(the optimum gives vehicle i ``plan[i]``; for -1, no task)."""
        plan = np.asarray(plan, dtype=np.intp)
        rows = np.flatnonzero(plan >= 0)
        out = 1.0 - self.pair_optimal.sum(axis=1)
        out[rows] = self.pair_optimal[rows, plan[rows]]
        clipped: FloatArray = np.clip(out, 0.0, 1.0)
        return clipped

    def cost_over_probability(self, plan: IntArray) -> FloatArray:
        """(m,) P(vehicle i's cost on ``plan[i]`` runs over its threshold); NaN for -1."""
        plan = np.asarray(plan, dtype=np.intp)
        rows = np.flatnonzero(plan >= 0)
        out = np.full(plan.shape[0], np.nan)
        out[rows] = self.cost_over[rows, plan[rows]]
        return out

    def plan_probability(self, plan: IntArray) -> float:
        """P(the clairvoyant optimum is ``plan``), from the same draws."""
        if self.draw_optima is None:
            raise InputError("plan_probability: the draws are not kept in a logged decision")
        plan = np.asarray(plan, dtype=np.intp)
        return float((self.draw_optima == plan[None, :]).all(axis=1).mean())

    def plan_regret(self, plan: IntArray) -> Regret:
        """The expected regret of committing to ``plan`` (m,) instead (the incumbent the daemon
        keeps), from the same draws."""
        if self.draw_costs is None:
            raise InputError("plan_regret: the draws are not kept in a logged decision")
        return self.draw_costs.regret(_checked_plan(plan, self.pair_optimal.shape))


def _checked_plan(plan: IntArray, shape: tuple[int, int]) -> IntArray:
    m, n = shape
    out = np.asarray(plan, dtype=np.intp)
    if out.shape != (m,):
        raise InputError(f"plan: expected shape ({m},), got {out.shape}")
    if ((out < -1) | (out >= n)).any():
        raise InputError(f"plan: task indices must be -1 (no task) or in [0, {n})")
    return out


def _square(cost: FloatArray, big: float) -> FloatArray:
    """(m, n) costs as a square matrix: zero-cost padding, ``big`` for forbidden pairs."""
    m, n = cost.shape
    size = max(m, n)
    sq = np.zeros((size, size))
    sq[:m, :n] = np.where(np.isinf(cost), big, cost)
    return sq


def _euclidean_scale(cost_model: CostModel, m: int) -> FloatArray | None:
    """Per-vehicle factor s_i with c_ij = s_i ‖x_i − t_j‖, when the model is one of ours."""
    if type(cost_model) is DistanceCost:
        return np.ones(m)
    if type(cost_model) is TravelTimeCost:
        speed = np.asarray(cost_model.speed_m_s, dtype=np.float64)
        if speed.shape == (m,):
            return 1.0 / speed
    return None


def _optima_hungarian(problem: Problem, cost_model: CostModel, veh: FloatArray, task: FloatArray,
                      threshold: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
    """Each draw's optimum by :func:`hungarian`, and how many draws run over each threshold."""
    from gcs_alloc.alloc.framework import cost_at

    count = veh.shape[0]
    m, n = problem.m, problem.n
    out = np.empty((count, m), dtype=np.intp)
    over = np.zeros((m, n))
    batch = max(1, _BATCH_ENTRIES // max(1, m * n))
    for lo in range(0, count, batch):
        hi = min(count, lo + batch)
        costs = cost_at(cost_model, problem, veh[lo:hi], task[lo:hi])
        if np.any(np.isnan(costs)):
            raise InputError("cost model returned NaN at a sampled position")
        for k in range(hi - lo):
            out[lo + k] = hungarian(costs[k])
        over += (costs > threshold[None]).sum(axis=0)
    return out, over


#: Fewest candidate columns per row on the kernel path (the k cheapest by reduced cost in the
#: expected-cost problem); more where the fleet's uncertainty reaches further (see
#: :func:`_candidate_count`).
CANDIDATES = 16


_POOL: ThreadPoolExecutor | None = None


def _on_lanes(kernel: Callable[..., Any], args: tuple[Any, ...], lanes: int) -> None:
    """Run ``kernel(*args, lane, lanes)`` for every lane: lane 0 on this thread, the others on a
    pool kept for the process (the kernels release the GIL)."""
    global _POOL
    if lanes > 1:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=lanes - 1,
                                       thread_name_prefix="gcs-alloc-confidence")
        others = [_POOL.submit(kernel, *args, lane, lanes) for lane in range(1, lanes)]
        kernel(*args, 0, lanes)
        for f in others:
            f.result()
    else:
        kernel(*args, 0, 1)


def _candidate_count(problem: Problem, scale: FloatArray, reduced: FloatArray, least: int) -> int:
    """How many candidate columns per row: enough that 99% of the rows hold every column whose
    reduced cost is within the vehicle's 1σ radius (plus the widest task's), rounded up to a
    multiple of 8, at least ``least``. Fewer, and draws need rows made wide or the dense kernel;
    more, and each augmenting step relaxes more edges. Side by side on benchmarks/scale.py's
    fleets (σ ≈ spacing/3, and σ four times smaller), kernel only, k = 16..64: m = 1000 2-D best
    at 48 (835 ms; this rule's 32: 918), 3-D at 32 (751 ms), m = 300 at 32 (158 ms, dense 200);
    σ ≈ spacing/12: m = 1000 at 16 (410 ms, 32: 458), m = 300 at 16 (75 ms; the rule's 24: 89)."""
    m = problem.m
    size = reduced.shape[0]
    radius = np.sqrt(np.trace(problem.vehicle_cov_m2, axis1=1, axis2=2))
    task_radius = float(np.sqrt(np.trace(problem.task_cov_m2, axis1=1, axis2=2).max()))
    reach = np.zeros(size)
    reach[:m] = scale * (radius + task_radius)
    within = (reduced < reach[:, None]).sum(axis=1)
    need = int(np.ceil(np.quantile(within, 0.99))) + 1
    k = max(least, 8 * -(-need // 8))
    return int(min(k, size))


#: An optimal assignment of the (square) expected-cost problem with its dual potentials:
#: ``col4row``, ``u``, ``v``, as :func:`gcs_alloc.alloc.fast.lsap_with_duals` returns them.
Duals = tuple[NDArray[np.int64], FloatArray, FloatArray]


def optimum_with_duals(cost_model: CostModel, expected_cost: FloatArray) -> Duals | None:
    """The expected-cost optimum and its duals from one solve, for the plan and the kernel's warm
    start both, where the kernel will run on E[c] itself: m = n, nothing forbidden, more than
    :data:`KERNEL_MIN_SIZE` a side, straight-line costs. Else None (the plan is then the
    allocator's, and the kernel solves for its duals itself).

    The assignment is :func:`hungarian`'s: the same algorithm as SciPy's, whose choice among tied
    optima it shares (tests). At m = 1000 this saves one of two 0.1 s solves.
    """
    m, n = expected_cost.shape
    if (m != n or m <= KERNEL_MIN_SIZE or _euclidean_scale(cost_model, m) is None
            or not np.isfinite(expected_cost).all()):
        return None
    from gcs_alloc.alloc.fast import lsap_with_duals

    col4row, u, v = lsap_with_duals(expected_cost)
    return np.ascontiguousarray(col4row, dtype=np.int64), u, v


def _optima_kernel(problem: Problem, scale: FloatArray, expected: FloatArray, veh: FloatArray,
                   task: FloatArray, threshold: FloatArray, plan: IntArray | None = None,
                   candidates: int | None = CANDIDATES, adapt: bool = True,
                   duals: Duals | None = None
                   ) -> tuple[NDArray[np.intp], FloatArray, NDArray[np.intp]]:
    """Each draw's optimum by the warm-started kernel (see the module docstring); also how many
    draws were solved on their candidate edges, with rows made wide, and by the dense kernel
    (3,). ``candidates=None``: every draw dense; ``adapt``: more candidates where the
    uncertainty reaches further (else exactly ``candidates``); ``duals``:
    :func:`optimum_with_duals` of this problem, if the caller has it."""
    import numba

    from gcs_alloc.alloc import confidence_kernel as ck
    from gcs_alloc.alloc.fast import lsap_with_duals

    m, n = problem.m, problem.n
    size = max(m, n)
    finite = expected[np.isfinite(expected)]
    # Above any sum of real costs in any draw: forbidden pairs are taken only when unavoidable
    # (then reported as no task), as hungarian() does with its dummy columns.
    reach = float(np.abs(finite).max()) if finite.size else 1.0
    spread = 10.0 * float(np.sqrt(max(np.trace(problem.vehicle_cov_m2, axis1=1, axis2=2).max(),
                                      np.trace(problem.task_cov_m2, axis1=1, axis2=2).max())))
    big = 4.0 * (size + 1) * (reach + float(scale.max()) * spread + 1.0)
    square = _square(expected, big)
    col4row, u, v = duals if duals is not None else lsap_with_duals(square)
    col4row = np.ascontiguousarray(col4row, dtype=np.int64)
    draws = veh.shape[0]
    lanes = max(1, min(draws, numba.get_num_threads()))
    out = np.empty((draws, m), dtype=np.int64)
    over = np.zeros((lanes, m, n), dtype=np.int64)
    thr = np.ascontiguousarray(np.where(np.isfinite(threshold), threshold, np.inf))
    forb = np.ascontiguousarray(problem.forbidden)
    # The kernels take the vehicles as (m, draws, d): sample_positions' draws are a transposed
    # view of such an array, so this copies nothing.
    veh = np.ascontiguousarray(veh.transpose(1, 0, 2))
    task = np.ascontiguousarray(task)
    # (draws, d, n) for the dense fill: the same rows for every draw when no task is uncertain.
    mean_t = problem.task_mean_m.T
    task_t = (np.ascontiguousarray(task.transpose(0, 2, 1)) if problem.task_uncertain.any()
              else np.ascontiguousarray(np.broadcast_to(mean_t, (draws, *mean_t.shape))))
    scale = np.ascontiguousarray(scale)
    v = np.ascontiguousarray(v)
    reduced = square - u[:, None] - v[None, :]
    k = size
    if candidates is not None:
        k = _candidate_count(problem, scale, reduced, int(candidates)) if adapt else int(candidates)
    if k > SPARSE_MAX_SHARE * size:
        # The solver's potentials are an extreme point of the optimal duals: besides the assigned
        # pairs, m − 1 more are tight (98 at m = 100), so a draw that moves the fleet by centimetres
        # still frees a third of the rows. Those of the transposed problem are the opposite extreme;
        # their mean is optimal too, with about a third as many tight pairs (32), and the rows it
        # frees fall with them: Dijkstra steps per draw 192 → 53 at σ ≈ 1 cm, 307 → 200 at σ ≈ 2.5 m
        # (scale.py's fleet, m = 100). Not on the candidate path, where it measured
        # slower (m = 1000: 1.7 s against 1.3 s with σ ≈ spacing/12).
        _rt, u_t, v_t = lsap_with_duals(np.ascontiguousarray(square.T))
        u = 0.5 * (u + v_t)
        v = 0.5 * (v + u_t)
        _on_lanes(ck.sample_optima, (veh, task_t, scale, forb, big, v, col4row, thr, out, over),
                  lanes)
        return (out.astype(np.intp, copy=False), over.sum(axis=0).astype(np.float64),
                np.array([0, 0, draws], dtype=np.intp))

    # The expected-cost optimum's column and the plan's are always candidates (the plan's pair
    # gets its cost-over figure whatever the policy).
    reduced[np.arange(size), col4row] = -np.inf
    if plan is not None:
        rows = np.flatnonzero(plan >= 0)
        reduced[rows, plan[rows]] = -np.inf
    k = min(size, max(k, 2))
    cand = np.argpartition(reduced, k - 1, axis=1)[:, :k]
    cand.sort(axis=1)
    chosen = np.zeros((size, size), dtype=bool)
    chosen[np.arange(size)[:, None], cand] = True
    # c0: the costs at the mean positions; padding 0 and forbidden ``big`` never move.
    real = np.zeros((size, size), dtype=bool)
    real[:m, :n] = ~problem.forbidden
    c0 = np.zeros((size, size))
    diff = problem.vehicle_mean_m[:, None, :] - problem.task_mean_m[None, :, :]
    c0[:m, :n] = scale[:, None] * np.sqrt((diff * diff).sum(axis=-1))
    c0[:m, :n][problem.forbidden] = big
    a0 = c0 - v[None, :]
    r_move = np.where(real & ~chosen, a0, np.inf).min(axis=1)
    r_fixed = np.where(~real & ~chosen, a0, np.inf).min(axis=1)
    ptr = np.arange(0, size * k + 1, k, dtype=np.int64)
    how = np.zeros(draws, dtype=np.int64)
    _on_lanes(ck.sparse_optima, (veh, task, task_t, np.ascontiguousarray(problem.vehicle_mean_m),
                     np.ascontiguousarray(problem.task_mean_m),
                     np.ascontiguousarray(problem.task_uncertain), scale, forb, big, v, col4row,
                     ptr, np.ascontiguousarray(cand.ravel(), dtype=np.int64), r_move, r_fixed,
                     thr, out, over, how), lanes)
    counts = over.sum(axis=0).astype(np.float64)
    # The cost-over events are counted on the candidate edges only: elsewhere "not estimated".
    counts[~chosen[:m, :n]] = np.nan
    return out.astype(np.intp, copy=False), counts, np.bincount(how, minlength=3)


def draw_regret(problem: Problem, cost_model: CostModel, veh: FloatArray, task: FloatArray,
                optima: NDArray[np.intp], plan: IntArray, sampling: str
                ) -> tuple[DrawCosts, Regret, FloatArray]:
    """The regret step of :func:`plan_confidence`, once each draw's optimum ``optima``
    (samples, m) is known: the draws' costs, the :class:`Regret` of ``plan`` and each draw's
    plan cost (samples,). Both assignments are costed the same way from the draws (``veh``,
    ``task`` as :func:`~gcs_alloc.alloc.expected.sample_positions` made them), whichever path
    solved them."""
    # The tasks' draws are their means, every one, when no task is uncertain: kept once.
    task_at = task if problem.task_uncertain.any() else problem.task_mean_m
    both = np.empty((2, *optima.shape), dtype=np.intp)
    both[0] = optima
    both[1] = plan
    opt_cost, plan_rows = draw_pair_cost(problem, cost_model, veh, task_at, both)
    draws = DrawCosts(problem=problem, cost_model=cost_model, vehicle_m=veh, task_m=task_at,
                      optimum_cost=opt_cost, optimum_total=opt_cost.sum(axis=1),
                      sampling=sampling)
    plan_total = plan_rows.sum(axis=1)
    regret = _regret(plan_rows, plan_total, opt_cost, draws.optimum_total, sampling,
                     COST_UNITS.get(cost_model.name))
    return draws, regret, plan_total


def plan_confidence(problem: Problem, cost_model: CostModel, plan: IntArray,
                    expected_cost: FloatArray, params: ConfidenceParams | None = None,
                    *, method: str = "auto", duals: Duals | None = None) -> PlanConfidence | None:
    """The confidence figures of a decision whose plan is ``plan`` (m,) (task index, -1 none).

    ``expected_cost`` is the (m, n) E[c] of the decision (+inf forbidden): the thresholds of
    "cost over" and the warm start of the kernel. ``method``: "hungarian" (one solve per draw),
    "kernel" (straight-line costs only), or "auto". ``duals``: :func:`optimum_with_duals` of
    ``expected_cost``, when the caller solved it so. Returns None when ``params.samples`` is 0.

    Examples
    --------
    >>> import numpy as np
    >>> from gcs_alloc.alloc.costs import DistanceCost
    >>> from gcs_alloc.alloc.problem import Problem, Task, Vehicle
    >>> p = Problem.build(
    ...     [Vehicle(id="a", position_m=[0, 0], covariance_m2=np.eye(2)),
    ...      Vehicle(id="b", position_m=[10, 0], covariance_m2=np.eye(2))],
    ...     [Task(id="t1", position_m=[9, 1]), Task(id="t2", position_m=[1, 1])])
    >>> c = plan_confidence(p, DistanceCost(), np.array([1, 0]), np.array([[9., 1.], [1., 9.]]))
    >>> c.p_plan_optimal
    1.0
    """
    cfg = params or ConfidenceParams()
    if cfg.samples == 0:
        return None
    m, n = problem.m, problem.n
    plan = _checked_plan(plan, (m, n))
    expected = np.asarray(expected_cost, dtype=np.float64)
    if expected.shape != (m, n):
        raise InputError(f"expected_cost: expected shape ({m}, {n}), got {expected.shape}")
    if method not in ("auto", "hungarian", "kernel"):
        raise InputError(f"method: expected 'auto', 'hungarian' or 'kernel', got {method!r}")
    scale = _euclidean_scale(cost_model, m)
    if method == "kernel" and scale is None:
        raise InputError("method 'kernel' needs the distance or travel_time cost")
    use_kernel = method == "kernel" or (
        method == "auto" and scale is not None
        and (max(m, n) > KERNEL_MIN_SIZE or f"{__package__}.confidence_kernel" in sys.modules))
    threshold = (1.0 + cfg.cost_margin) * expected
    veh, task = sample_positions(problem, np.random.default_rng(cfg.seed), cfg.samples,
                                 sampling=cfg.sampling)
    if use_kernel:
        assert scale is not None
        optima, over, _how = _optima_kernel(problem, scale, expected, veh, task, threshold,
                                            plan, duals=duals)
    else:
        optima, over = _optima_hungarian(problem, cost_model, veh, task, threshold)
    rows = np.broadcast_to(np.arange(m), optima.shape)
    got = optima >= 0
    counts = np.bincount(rows[got] * n + optima[got], minlength=m * n).astype(np.float64)
    cost_over = over / cfg.samples
    cost_over[problem.forbidden] = np.nan
    draws, regret, plan_cost = draw_regret(problem, cost_model, veh, task, optima, plan,
                                           cfg.sampling)
    return PlanConfidence(
        pair_optimal=counts.reshape(m, n) / cfg.samples,
        cost_over=cost_over,
        p_plan_optimal=float((optima == plan[None, :]).all(axis=1).mean()),
        samples=cfg.samples,
        seed=cfg.seed,
        cost_margin=cfg.cost_margin,
        method="kernel" if use_kernel else "hungarian",
        regret=regret.total,
        regret_se=regret.standard_error,
        vehicle_regret=regret.per_vehicle,
        cost_unit=regret.unit,
        draw_optima=optima,
        draw_plan_cost=plan_cost,
        draw_optimum_cost=draws.optimum_total,
        draw_costs=draws,
    )
