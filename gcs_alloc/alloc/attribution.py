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

from gcs_alloc.alloc.costs import CostModel, DetourCost, DistanceCost, TravelTimeCost
from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.errors import InputError

__all__ = ["own_regret"]


def _row_costs(cost_model: CostModel, points: FloatArray,
               task_m: FloatArray) -> FloatArray | None:
    """(m, K, n) costs of each vehicle i at each of its ``points`` (m, K, d) to every task;
    None for a model this does not know."""
    if isinstance(cost_model, DetourCost):
        base = _row_costs(cost_model.base, points, task_m)
        return None if base is None else base + cost_model.extra[:, None, :]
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
        dist /= np.asarray(cost_model.speed_m_s, dtype=np.float64)[:, None, None]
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
    >>> p = Problem.build([Vehicle(id="a", position_m=[0.0, 0.0], covariance_m2=np.eye(2) * 1e-6),
    ...                    Vehicle(id="b", position_m=[0.0, 1.0], covariance_m2=np.eye(2) * 25.0)],
    ...                   [Task(id="t1", position_m=[0.0, 10.0]), Task(id="t2", position_m=[0.0, -10.0])])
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
    # x_ik = μ_i + S_i z_k for every vehicle at once: (m, K, d).
    points = problem.vehicle_mean_m[:, None, :] + np.einsum(
        "kd,med->mke", z, np.asarray(problem.vehicle_sqrt_m))
    c = _row_costs(cost_model, points, problem.task_mean_m)
    if c is None:
        return None
    rows = np.zeros((m, draws, size))
    rows[:, :, :n] = c
    out = np.empty((m * draws, m), dtype=np.intp)
    index = np.arange(m * draws, dtype=np.int64).reshape(m, draws)
    RowRepair(square, u, v, col4row).rows(np.arange(m, dtype=np.int64), rows, index, out, m, n)
    # The optimum of each draw against σ, over the real rows: the other rows at E[c], row i at
    # its draw (-1: a dummy column, no task, costs nothing).
    plan = np.asarray(col4row[:m], dtype=np.intp)
    e_pad = np.concatenate([e, np.zeros((m, 1))], axis=1)  # column n: "no task"
    plan_pad = np.where(plan < n, plan, n)
    base = e_pad[np.arange(m), plan_pad]  # (m,) E[c] of each vehicle's pair in σ
    cols = np.where(out >= 0, out, n).reshape(m, draws, m)  # (i, k, r)
    others = e_pad[np.arange(m)[None, None, :], cols]  # row r at E[c] on its new column
    vehicle = np.arange(m)
    others[vehicle, :, vehicle] = 0.0
    mine = np.take_along_axis(rows[:, :, :n], np.minimum(cols[vehicle, :, vehicle], n - 1)[..., None],
                              axis=2)[..., 0]
    mine = np.where(cols[vehicle, :, vehicle] < n, mine, 0.0)  # (m, K): row i on its draw
    optimum_less_base = others.sum(axis=2) + mine - (base.sum() - base)[:, None]
    at_plan = np.where(plan < n, rows[vehicle, :, np.minimum(plan, n - 1)].T, 0.0).T  # (m, K)
    regret = (at_plan - optimum_less_base).mean(axis=1)
    result: FloatArray = np.maximum(regret, 0.0)  # >= 0 up to rounding
    return result
