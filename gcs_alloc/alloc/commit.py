"""Commit now, or wait for information that is on its way: the value of waiting for a decision.

What this is for: a vehicle whose estimator is converging (PX4 at boot: sigma 158 m, then 0.2 m
a few seconds later; after a GPS outage, an estimator reset) makes the plan uncertain now, and
that uncertainty is about to go away by itself. Committing the vehicles whose tasks depend on it
now, and turning them round in the air once the fix settles, costs more than letting them wait
a few seconds on the ground. This module prices both sides for one decision:

* the **value of waiting** ``dt``: the expected regret that the information arriving by then
  removes. Where a vehicle's covariance is expected to shrink from S to S' by then (the
  forecast: :mod:`gcs_alloc.telemetry.forecast`), what the wait reveals is, in a Gaussian
  model, where its mean moves: the preposterior mean is ``mu + rho (x - mu)`` for a true position
  ``x`` drawn from today's distribution, with ``rho = sqrt(1 - tr S' / tr S)`` (0: nothing
  learnt; 1: the position known). For each of the same draws the confidence figures make
  (:func:`gcs_alloc.alloc.expected.sample_positions`, same seed), the plan made then is the
  minimum-cost assignment of the costs at the revealed places (the vehicles that learn nothing
  keep their expected-cost rows), and the value of waiting is the mean over the draws of the
  true cost of today's plan minus that of the plan made then. That is the expected regret of
  committing now that waiting would remove (exact for rho = 1, where it is the value of
  perfect information about those vehicles; for 0 < rho < 1 the residual uncertainty is left
  out of the later plan's costs, which makes the value a little high);
* the **cost of waiting**: ``dt`` times the cost of a second of each waiting vehicle's time (in
  the plan's unit: metres for the distance cost, the vehicle's speed times the configured
  seconds; seconds for travel time), for the waiting vehicles today's plan gives a task: one it
  gives none idles whether it waits or not (on the mock fleet, counting it left the issue's
  rotation in place in one seed of two: value 18.4 m against 20.0 m, four vehicles counted);
* who waits: only the **contested** vehicles, those the plan made then gives another task (or
  none) in at least ``contested_share`` of the draws; every other vehicle is committed now.

The verdict is to wait when the value exceeds the cost and the wait stays within the bound the
caller gives; otherwise everyone is committed. Pure numpy and scipy; no clock, no I/O; the same
inputs give the same figures bit for bit (replay re-derives them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

# SciPy ships no type information and the project does not depend on scipy-stubs.
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from gcs_alloc.alloc.allocators import IntArray
from gcs_alloc.alloc.costs import CostModel
from gcs_alloc.alloc.expected import SAMPLINGS, sample_positions
from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.errors import InputError

__all__ = ["WaitVerdict", "reveal_fraction", "value_of_waiting"]

#: A forecast that shrinks sigma by less than this share of its variance reveals nothing worth a
#: wait (a steady fix's noise).
MIN_REVEAL = 0.3
#: Where no assignment may go (a forbidden pair) in the per-draw solves.
_BIG = 1e12


def reveal_fraction(cov_now_m2: FloatArray, cov_then_m2: FloatArray) -> float:
    """``rho``: the share of a vehicle's deviation from its mean that a covariance shrinking from
    ``cov_now_m2`` to ``cov_then_m2`` reveals, ``sqrt(1 - tr then / tr now)`` in [0, 1] (0 when
    it does not shrink)."""
    now = float(np.trace(np.asarray(cov_now_m2, dtype=float)))
    then = float(np.trace(np.asarray(cov_then_m2, dtype=float)))
    if not (math.isfinite(now) and math.isfinite(then)) or now <= 0.0 or then >= now:
        return 0.0
    return math.sqrt(max(0.0, 1.0 - max(then, 0.0) / now))


@dataclass(frozen=True, slots=True, kw_only=True)
class WaitVerdict:
    """The figures of one commit-or-wait verdict (indices are the problem's vehicle rows)."""

    wait: bool
    """Wait ``horizon_s`` for the contested vehicles; False: commit every vehicle now."""
    horizon_s: float
    value: float
    """The expected regret that waiting ``horizon_s`` removes, in the plan's unit."""
    value_se: float | None
    """Its sampling error (one standard error), None with a single draw."""
    cost: float
    """What the contested vehicles' wait costs, in the plan's unit."""
    contested: tuple[int, ...]
    """The vehicles the plan made then gives another task in at least ``contested_share`` of
    the draws: who waits."""
    switch_share: tuple[float, ...]
    """Per vehicle, the share of draws in which the plan made then differs for it."""

    def to_json(self) -> dict[str, Any]:
        """Plain JSON (a figure that is not finite as null)."""
        def num(x: float | None) -> float | None:
            return x if x is not None and math.isfinite(x) else None
        return {"wait": self.wait, "horizon_s": self.horizon_s, "value": num(self.value),
                "value_se": num(self.value_se), "cost": num(self.cost),
                "contested": list(self.contested), "switch_share": list(self.switch_share)}


def _revealed_costs(problem: Problem, cost_model: CostModel, veh: FloatArray, task: FloatArray,
                    reveal: FloatArray, expected_cost: FloatArray) -> FloatArray:
    """(S, m, n): the costs the plan would be made from once the wait is over, in each draw:
    the cost at the revealed place for a vehicle that learns (rho > 0), its expected-cost row for
    one that does not."""
    mean = problem.vehicle_mean_m[None]
    revealed = mean + reveal[None, :, None] * (veh - mean)
    tasks = np.broadcast_to(problem.task_mean_m, task.shape)  # tasks at their means, as planned
    costs = np.asarray(cost_model(revealed, tasks), dtype=float)
    learns = reveal > 0.0
    costs[:, ~learns, :] = expected_cost[None, ~learns, :]
    if problem.forbidden.any():
        costs[:, problem.forbidden] = _BIG
    return costs


def value_of_waiting(problem: Problem, cost_model: CostModel, plan: IntArray,
                     expected_cost: FloatArray, reveal: FloatArray, *, horizon_s: float,
                     wait_cost_per_s: FloatArray, samples: int, seed: int,
                     sampling: str = "latin-hypercube", contested_share: float = 0.1,
                     may_wait: NDArray[np.bool_] | None = None) -> WaitVerdict:
    """The value and cost of waiting ``horizon_s`` before committing ``plan``.

    Parameters
    ----------
    problem, cost_model
        The decision's problem and its cost model.
    plan : (m,) int
        Each vehicle's task index in ``problem`` (-1: none): the plan that would be committed.
    expected_cost : (m, n)
        The decision's expected costs (what a vehicle that learns nothing is planned from).
    reveal : (m,)
        Each vehicle's ``rho`` at ``horizon_s`` (:func:`reveal_fraction`); values under
        :data:`MIN_REVEAL` count as 0.
    wait_cost_per_s : (m,)
        What a second of each vehicle's wait costs, in the plan's unit.
    samples, seed, sampling
        The draws (those of the decision's confidence figures: the same seed gives the same).
    contested_share
        A vehicle whose task differs in at least this share of the draws is contested.
    may_wait : (m,) bool, optional
        Which vehicles may wait this long (one that has waited its longest may not: it is not
        counted contested, and so not in the cost); all of them by default.
    """
    m, n = problem.m, problem.n
    idx = np.asarray(plan, dtype=np.intp)
    rho = np.asarray(reveal, dtype=float)
    cost_s = np.asarray(wait_cost_per_s, dtype=float)
    if idx.shape != (m,) or rho.shape != (m,) or cost_s.shape != (m,):
        raise InputError(f"value_of_waiting: plan, reveal and wait_cost_per_s must be ({m},), "
                         f"got {idx.shape}, {rho.shape}, {cost_s.shape}")
    if not (math.isfinite(horizon_s) and horizon_s >= 0.0) or sampling not in SAMPLINGS:
        raise InputError(f"value_of_waiting: horizon_s {horizon_s!r} must be >= 0 and sampling "
                         f"one of {SAMPLINGS}")
    if np.any(~np.isfinite(rho)) or np.any((rho < 0) | (rho > 1)) or np.any(cost_s < 0):
        raise InputError("value_of_waiting: reveal must be in [0, 1] and wait costs >= 0")
    rho = np.where(rho >= MIN_REVEAL, rho, 0.0)
    nothing = WaitVerdict(wait=False, horizon_s=horizon_s, value=0.0, value_se=None, cost=0.0,
                          contested=(), switch_share=(0.0,) * m)
    if not rho.any() or m == 0 or n == 0 or samples < 1:
        return nothing
    rng = np.random.default_rng(seed)
    veh, task = sample_positions(problem, rng, samples, sampling=sampling)
    true = np.asarray(cost_model(veh, task), dtype=float)  # (S, m, n)
    then = _revealed_costs(problem, cost_model, veh, task, rho, np.asarray(expected_cost))
    rows = np.arange(m)
    has = idx >= 0
    now_total = true[:, rows[has], idx[has]].sum(axis=1)
    gains = np.empty(samples)
    switched = np.zeros(m)
    for s in range(samples):
        r, c = linear_sum_assignment(then[s])
        later = np.full(m, -1, dtype=np.intp)
        later[r] = c
        keep = later >= 0
        gains[s] = now_total[s] - true[s, rows[keep], later[keep]].sum()
        switched += later != idx
    value = float(gains.mean())
    se = float(gains.std(ddof=1) / math.sqrt(max(samples - 1, 1))) if samples > 1 else None
    share = switched / samples
    allowed = np.ones(m, dtype=bool) if may_wait is None else np.asarray(may_wait, dtype=bool)
    contested = tuple(int(i) for i in np.flatnonzero((share >= contested_share) & allowed))
    working = [i for i in contested if idx[i] >= 0]  # an idle vehicle's wait costs nothing
    cost = float(horizon_s * cost_s[working].sum()) if working else 0.0
    return WaitVerdict(wait=bool(contested) and value > cost, horizon_s=horizon_s, value=value,
                       value_se=se, cost=cost, contested=contested,
                       switch_share=tuple(float(x) for x in share))


def verdict_from_json(data: Mapping[str, Any]) -> WaitVerdict:
    """:meth:`WaitVerdict.to_json` read back (raises InputError naming what is wrong)."""
    try:
        return WaitVerdict(wait=bool(data["wait"]), horizon_s=float(data["horizon_s"]),
                           value=math.inf if data["value"] is None else float(data["value"]),
                           value_se=None if data.get("value_se") is None
                           else float(data["value_se"]),
                           cost=math.inf if data["cost"] is None else float(data["cost"]),
                           contested=tuple(int(i) for i in data["contested"]),
                           switch_share=tuple(float(x) for x in data["switch_share"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"commit verdict: {exc}") from None
