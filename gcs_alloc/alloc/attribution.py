"""Whose uncertainty drives the regret: each vehicle's *own* expected regret, the value of
knowing where it is.

For vehicle i of a decided problem, draw its position from its own distribution and leave every
other vehicle at its expected costs; the expected-cost optimum σ (the risk-neutral plan) then
costs, in expectation, more than the best assignment for each draw by

    R_i = E[ c′_iσ(i) + Σ_{r≠i} E[c_rσ(r)] − C*(c′_i, E[c_−i]) ]  ≥ 0

(Jensen: the mean of the minima is at most the minimum of the means). R_i is 0 when no draw of
vehicle i changes the optimum, and is what perfect knowledge of vehicle i alone would save. The
R_i of a fleet add up to about the plan's expected regret (measured: 19.7 against 20.6 m on 200
vehicles of 0.3-3 m 1-sigma), but, unlike the plan's regret *shares* (``confidence``: each
vehicle's cost difference in the clairvoyant optimum, which moves long chains of vehicles whose
positions are well known when one uncertain vehicle moves), they name the vehicles whose own
uncertainty costs something: 0.3 m vehicles had a median R_i of 0 m (p90 0.006 m) and shares
from -14 to +31 m.

How: one optimal assignment of the (square, padded) expected-cost matrix with its duals
(:func:`~gcs_alloc.alloc.fast.lsap_with_duals`), then every draw of every vehicle is solved
exactly by :class:`~gcs_alloc.alloc.fast.RowRepair` (one shortest-path tree per vehicle): the
paper framework's one-row repair, on ``draws`` seeded normal draws per vehicle. Straight-line
costs (distance, travel time, with fixed detours); a problem with forbidden pairs, or another cost
model, gives None.

What it must not do: no clock, no I/O; randomness only from ``seed``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc.costs import CostModel, DetourCost, DistanceCost, TravelTimeCost
from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.errors import InputError

__all__ = ["own_regret"]

#: Entries of the (vehicles, draws, columns) cost block worked on at a time (memory: 8 bytes
#: each, and as many again for the draws' assignments): at 1000 vehicles × 32 draws the whole
#: would be 256 MB.
_BLOCK_ENTRIES = 2_000_000


def _row_costs(cost_model: CostModel, vehicle: NDArray[np.intp], points: FloatArray,
               task_m: FloatArray) -> FloatArray | None:
    """(b, K, n) costs of each vehicle of ``vehicle`` (b,) at each of its ``points`` (b, K, d)
    to every task; None for a model this does not know."""
    if isinstance(cost_model, DetourCost):
        base = _row_costs(cost_model.base, vehicle, points, task_m)
        return None if base is None else base + cost_model.extra[vehicle][:, None, :]
    if type(cost_model) is not DistanceCost and type(cost_model) is not TravelTimeCost:
        return None
    acc: FloatArray | None = None
    for k in range(points.shape[-1]):  # one coordinate at a time: no (m, K, n, d) temporary
        t = points[:, :, None, k] - task_m[None, None, :, k]
        t *= t
        acc = t if acc is None else np.add(acc, t, out=acc)
    assert acc is not None
    dist: FloatArray = np.sqrt(acc, out=acc)
    if isinstance(cost_model, TravelTimeCost):
        dist /= np.asarray(cost_model.speed_m_s, dtype=np.float64)[vehicle][:, None, None]
    return dist


def own_regret(problem: Problem, cost_model: CostModel, expected_cost: FloatArray, *,
               draws: int = 32, seed: int = 0) -> FloatArray | None:
    """Each vehicle's own expected regret R_i (see the module docstring), shape (m,), in the
    cost's unit; None where it is not computed (forbidden pairs, a non-finite expected cost, a
    cost model other than the straight-line ones).

    Parameters
    ----------
    problem : Problem
        The decided problem (its vehicles' means and covariances, its tasks' means).
    cost_model : CostModel
        The cost the decision used.
    expected_cost : (m, n) array
        E[c_ij], as the decision has it (``Decision.expected_cost``).
    draws : int
        Draws of each vehicle's position (the same standard normals for every vehicle).
    seed : int
        Seed of the draws: the same problem and seed give the same figures.

    Examples
    --------
    >>> from gcs_alloc.alloc.problem import Task, Vehicle
    >>> known = Vehicle(id="a", position_m=[0.0, 0.0], covariance_m2=np.eye(2) * 1e-6)
    >>> unsure = Vehicle(id="b", position_m=[0.0, 1.0], covariance_m2=np.eye(2) * 25.0)
    >>> p = Problem.build([known, unsure], [Task(id="t1", position_m=[0.0, 10.0]),
    ...                                     Task(id="t2", position_m=[0.0, -10.0])])
    >>> from gcs_alloc.alloc.costs import DistanceCost
    >>> e = DistanceCost()(p.vehicle_mean_m, p.task_mean_m)
    >>> r = own_regret(p, DistanceCost(), e)
    >>> bool(r[0] < 1e-9 < r[1])
    True
    """
    from gcs_alloc.alloc.fast import RowRepair, lsap_with_duals

    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise InputError(f"own_regret: draws must be an integer >= 1, got {draws!r}")
    e = np.asarray(expected_cost, dtype=np.float64)
    m, n = problem.m, problem.n
    if e.shape != (m, n):
        raise InputError(f"own_regret: expected_cost must be (m, n) = {(m, n)}, got {e.shape}")
    if m == 0 or n == 0 or problem.forbidden.any() or not np.isfinite(e).all():
        return None
    size = max(m, n)
    square = np.zeros((size, size))
    square[:m, :n] = e  # dummy rows (no vehicle) and columns (no task) cost nothing
    col4row, u, v = lsap_with_duals(square)
    d = problem.vehicle_mean_m.shape[1]
    z = np.random.default_rng(seed).standard_normal((draws, d))
    repair = RowRepair(square, u, v, col4row)
    plan = np.asarray(col4row[:m], dtype=np.intp)
    e_pad = np.concatenate([e, np.zeros((m, 1))], axis=1)  # column n: "no task"
    base = e_pad[np.arange(m), np.where(plan < n, plan, n)]  # (m,) E[c] of each pair in σ
    others_base = base.sum() - base  # (m,) Σ_{r≠i} E[c_rσ(r)]
    result = np.empty(m)
    block = max(1, _BLOCK_ENTRIES // (draws * size))  # (block, K, size) costs at a time
    for lo in range(0, m, block):
        hi = min(m, lo + block)
        vehicle = np.arange(lo, hi)
        # x_ik = μ_i + S_i z_k for the block's vehicles at once: (b, K, d).
        points = problem.vehicle_mean_m[lo:hi, None, :] + np.einsum(
            "kd,med->mke", z, np.asarray(problem.vehicle_sqrt_m[lo:hi]))
        c = _row_costs(cost_model, vehicle, points, problem.task_mean_m)
        if c is None:
            return None
        rows = np.zeros((hi - lo, draws, size))
        rows[:, :, :n] = c
        out = np.empty(((hi - lo) * draws, m), dtype=np.intp)
        index = np.arange((hi - lo) * draws, dtype=np.int64).reshape(hi - lo, draws)
        repair.rows(vehicle.astype(np.int64), rows, index, out, m, n)
        # Each draw's optimum, over the real rows: the other rows at E[c] on their columns
        # now, row i at its draw (-1: a dummy column, no task, costs nothing).
        cols = np.where(out >= 0, out, n).reshape(hi - lo, draws, m)  # (i, k, r)
        others = e_pad[np.arange(m)[None, None, :], cols]
        local = np.arange(hi - lo)
        others[local, :, vehicle] = 0.0
        own_col = cols[local, :, vehicle]  # (b, K): vehicle i's column in each of its draws
        mine = np.take_along_axis(rows[:, :, :n], np.minimum(own_col, n - 1)[..., None],
                                  axis=2)[..., 0]
        mine = np.where(own_col < n, mine, 0.0)
        optimum = others.sum(axis=2) + mine  # (b, K): C* of each draw
        mine_col = np.minimum(plan[lo:hi], n - 1)
        at_plan = np.take_along_axis(rows[:, :, :n], np.broadcast_to(
            mine_col[:, None, None], (hi - lo, draws, 1)), axis=2)[..., 0]
        at_plan = np.where((plan[lo:hi] < n)[:, None], at_plan, 0.0)  # c′_iσ(i) per draw
        result[lo:hi] = (at_plan + others_base[lo:hi, None] - optimum).mean(axis=1)
    regret: FloatArray = np.maximum(result, 0.0)  # >= 0 up to rounding
    return regret
