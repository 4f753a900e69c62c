"""The paper's framework: propagate the joint uncertainty through the allocation itself.

Sun & Escamilla, Section IV: draw the 2L+1 sigma points of the stacked state, solve the allocation
f_TA at each, and take the weighted mean Γs = Σ wm_k Γ_k of the binary assignment matrices and the
diagonal of their covariance, Σs[i, j] = Σ wc_k (Γ_k[i, j] − Γs[i, j])². The interpretation policy
then solves Γf = f_TA(Q) with Q = Σs ⊘ Γs.

Nothing here forms the (mn × mn) covariance PΓ unless asked (:func:`assignment_covariance`, for
small problems): Σs is accumulated from the per-point assignments directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_alloc.alloc.allocators import Allocator, IntArray, hungarian
from gcs_alloc.alloc.costs import CostModel
from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.alloc.sigma import SigmaParams, sigma_spread, sigma_weights, stacked_sigma_points
from gcs_alloc.errors import InputError

#: Γs entries at or below this are "no net sigma-point support" for the interpretation policy.
SUPPORT_EPS = 1e-9
#: Largest m·n for which :func:`assignment_covariance` will build the full PΓ.
FULL_COVARIANCE_MAX_ENTRIES = 400


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class FrameworkResult:
    """What the sigma points of the allocation give.

    Attributes
    ----------
    gamma_s : (m, n) Γs, the weighted mean of the per-point assignment matrices
    sigma_s : (m, n) Σs, the diagonal of PΓ laid out like Γs (may hold small negative values when a
        weight is negative; they are kept as computed)
    point_assignments : (K, m) task index per vehicle at each sigma point (-1 none); point 0 is Γ0
    wm, wc : (K,) weights
    """

    gamma_s: FloatArray
    sigma_s: FloatArray
    point_assignments: IntArray
    wm: FloatArray
    wc: FloatArray


def cost_at(cost_model: CostModel, problem: Problem, vehicle_pos_m: FloatArray,
            task_pos_m: FloatArray) -> FloatArray:
    """Cost matrices for a batch of positions, with forbidden pairs set to +inf."""
    c = np.array(cost_model(vehicle_pos_m, task_pos_m), dtype=np.float64)
    if problem.forbidden.any():
        c[..., problem.forbidden] = np.inf
    return c


def _accumulate(problem: Problem, assignments: IntArray, wm: FloatArray,
                wc: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Γs and Σs from per-point assignments (K, m), without forming any m×n matrix per point.

    Most points leave most rows on their centre assignment, so Γs = (Σ w) Γ_0 + Σ_k w_k (Γ_k − Γ_0)
    is summed over the changed rows only.
    """
    m, n = problem.m, problem.n
    base = assignments[0]
    rows0 = np.flatnonzero(base >= 0)
    # The changed (point, row) pairs, found once for both weightings.
    kk, rr = np.nonzero(assignments != base[None, :])
    new = assignments[kk, rr]
    old = base[rr]
    keep_new = new >= 0
    keep_old = old >= 0
    cell_new, k_new = rr[keep_new] * n + new[keep_new], kk[keep_new]
    cell_old, k_old = rr[keep_old] * n + old[keep_old], kk[keep_old]

    def weighted(w: FloatArray) -> FloatArray:
        g = np.zeros(m * n)
        g[rows0 * n + base[rows0]] = float(w.sum())
        g += np.bincount(cell_new, weights=w[k_new], minlength=m * n)
        g -= np.bincount(cell_old, weights=w[k_old], minlength=m * n)
        return g.reshape(m, n)

    gamma_s = weighted(wm)
    a_c = weighted(wc)
    # Γ_k is binary, so Σ wc (Γ_k − Γs)² = A − 2 Γs A + Γs² Σwc with A = Σ wc Γ_k.
    sigma_s = a_c - 2.0 * gamma_s * a_c + gamma_s**2 * float(wc.sum())
    return gamma_s, sigma_s


def _propagate_naive(problem: Problem, cost_model: CostModel, params: SigmaParams,
                     allocator: Allocator) -> FrameworkResult:
    """One allocator call per sigma point of the stacked state, exactly as the paper does it."""
    pts = stacked_sigma_points(problem, params)
    k_total = pts.wm.shape[0]
    m, n = problem.m, problem.n
    chunk = max(1, min(64, 4_000_000 // max(1, m * n)))
    assignments = np.empty((k_total, m), dtype=np.intp)
    for start in range(0, k_total, chunk):
        stop = min(k_total, start + chunk)
        costs = cost_at(cost_model, problem, pts.vehicle_pos_m[start:stop], pts.task_pos_m[start:stop])
        if np.any(np.isnan(costs)):
            raise InputError("cost model returned NaN at a sigma point")
        for k in range(stop - start):
            assignments[start + k] = allocator(costs[k])
    gamma_s, sigma_s = _accumulate(problem, assignments, pts.wm, pts.wc)
    return FrameworkResult(
        gamma_s=gamma_s, sigma_s=sigma_s, point_assignments=assignments, wm=pts.wm, wc=pts.wc
    )


#: Vehicles whose sigma-point cost rows are built and repaired together on the fast path.
_ROW_CHUNK = 256


def _propagate_fast(problem: Problem, cost_model: CostModel, params: SigmaParams) -> FrameworkResult:
    """The same result as the naive loop with Hungarian, by repairing the mean solution.

    See :mod:`gcs_alloc.alloc.fast`. Needs finite costs (no forbidden pairs).
    """
    from gcs_alloc.alloc.fast import RowRepair, lsap_with_duals

    m, n, d = problem.m, problem.n, problem.dim
    size = max(m, n)
    unc = np.flatnonzero(problem.task_uncertain)
    big_l = d * (m + unc.size)
    wm, wc = sigma_weights(params, big_l)
    spread = sigma_spread(params, big_l)

    mean_cost = np.asarray(cost_model(problem.vehicle_mean_m, problem.task_mean_m), dtype=np.float64)
    if not np.all(np.isfinite(mean_cost)):
        raise InputError("cost model returned NaN or inf at the mean positions")
    square = np.zeros((size, size))
    square[:m, :n] = mean_cost
    col4row, u, v = lsap_with_duals(square)

    assignments = np.empty((2 * big_l + 1, m), dtype=np.intp)
    centre = col4row[:m].copy()
    centre[centre >= n] = -1
    assignments[0] = centre

    # Vehicle i's points: mean ± spread · (row k of its symmetric root), k = 0..d-1.
    off = spread * problem.vehicle_sqrt_m.transpose(1, 0, 2)  # (d, m, d)
    veh_pts = np.concatenate([problem.vehicle_mean_m[None] + off, problem.vehicle_mean_m[None] - off])
    # Filterpy's order: point 1 + b·d + k is +offset k of block b, point 1 + L + b·d + k its −.
    block = np.arange(m)[:, None] * d + np.arange(d)[None, :]  # (m, d) state index
    index = np.concatenate([1 + block, 1 + big_l + block], axis=1)  # (m, 2d)
    # A few hundred vehicles at a time: their rows stay in cache between the cost model and the
    # kernel, and memory stays O(chunk · n) instead of O(m · n) for the rows.
    by_row = RowRepair(square, u, v, col4row)
    for lo in range(0, m, _ROW_CHUNK):
        hi = min(m, lo + _ROW_CHUNK)
        rows = np.asarray(cost_model(veh_pts[:, lo:hi], problem.task_mean_m), dtype=np.float64)
        if not np.all(np.isfinite(rows)):  # (2d, hi − lo, n)
            raise InputError("cost model returned NaN or inf at a sigma point")
        new_rows = np.zeros((hi - lo, 2 * d, size))
        new_rows[:, :, :n] = rows.transpose(1, 0, 2)
        by_row.rows(np.arange(lo, hi), new_rows, index[lo:hi], assignments, m, n)

    if unc.size:
        # A task's point changes one column: the same repair on the transposed problem.
        row4col = np.empty(size, np.int64)
        row4col[col4row] = np.arange(size)
        off_t = spread * problem.task_sqrt_m[unc].transpose(1, 0, 2)  # (d, q, d)
        t_mean = problem.task_mean_m[unc]
        task_pts = np.concatenate([t_mean[None] + off_t, t_mean[None] - off_t])
        cols = np.asarray(cost_model(problem.vehicle_mean_m, task_pts), dtype=np.float64)  # (2d, m, q)
        if not np.all(np.isfinite(cols)):
            raise InputError("cost model returned NaN or inf at a sigma point")
        new_cols = np.zeros((unc.size, 2 * d, size))
        new_cols[:, :, :m] = cols.transpose(2, 0, 1)
        q = unc.size
        # Row t of the transposed problem is task t; its "column" is the (padded) vehicle.
        task_out = np.empty((2 * d * q, size), dtype=np.intp)
        local = np.arange(2 * d * q).reshape(q, 2 * d)
        RowRepair(square.T, v, u, row4col).rows(unc, new_cols, local, task_out, size, size)
        inv = np.empty_like(task_out)
        np.put_along_axis(inv, task_out, np.broadcast_to(np.arange(size), task_out.shape), axis=1)
        task_assign = inv[:, :m]
        task_assign[task_assign >= n] = -1
        tblock = (m + np.arange(q))[:, None] * d + np.arange(d)[None, :]
        tindex = np.concatenate([1 + tblock, 1 + big_l + tblock], axis=1)  # (q, 2d)
        assignments[tindex.ravel()] = task_assign

    gamma_s, sigma_s = _accumulate(problem, assignments, wm, wc)
    return FrameworkResult(gamma_s=gamma_s, sigma_s=sigma_s, point_assignments=assignments,
                           wm=wm, wc=wc)


def propagate_allocation(
    problem: Problem,
    cost_model: CostModel,
    params: SigmaParams,
    allocator: Allocator = hungarian,
    *,
    method: str = "auto",
) -> FrameworkResult:
    """Run the allocator at every sigma point of the stacked state and summarise (Γs, Σs).

    ``method``: ``"naive"`` calls the allocator at each of the 2L+1 points; ``"fast"`` repairs the
    mean solution per point (Hungarian only, no forbidden pairs; same optimal assignments);
    ``"auto"`` (default) takes the fast path wherever it applies.
    """
    fast_ok = allocator is hungarian and not problem.forbidden.any() and not problem.correlated
    if method == "fast" and not fast_ok:
        raise InputError("method 'fast' needs the hungarian allocator, no forbidden pairs and "
                         "independent vehicles")
    if method not in ("auto", "fast", "naive"):
        raise InputError(f"method: expected 'auto', 'fast' or 'naive', got {method!r}")
    if method == "naive" or not fast_ok:
        return _propagate_naive(problem, cost_model, params, allocator)
    return _propagate_fast(problem, cost_model, params)


def assignment_covariance(result: FrameworkResult) -> FloatArray:
    """The full PΓ (mn × mn) over vec(Γ) stacked column by column, as the paper indexes it.

    Entry ``[j*m + i, l*m + k]`` is the covariance of Γ[i, j] and Γ[k, l]; its diagonal, reshaped
    column-major, is Σs. Only for small problems (m·n ≤ 400).
    """
    k_total, m = result.point_assignments.shape
    n = result.gamma_s.shape[1]
    if m * n > FULL_COVARIANCE_MAX_ENTRIES:
        raise InputError(
            f"full PΓ is {m * n}² entries; only problems with m·n ≤ "
            f"{FULL_COVARIANCE_MAX_ENTRIES} get it (Σs is its diagonal)"
        )
    vec_mean = result.gamma_s.ravel(order="F")
    p = np.zeros((m * n, m * n))
    for k in range(k_total):
        g = np.zeros((m, n))
        sel = result.point_assignments[k] >= 0
        g[np.flatnonzero(sel), result.point_assignments[k][sel]] = 1.0
        dev = g.ravel(order="F") - vec_mean
        p += result.wc[k] * np.outer(dev, dev)
    return p


def interpretation_matrix(gamma_s: FloatArray, sigma_s: FloatArray,
                          forbidden: np.ndarray | None = None) -> FloatArray:
    """The paper's weighted inverse assignment matrix Q = Σs ⊘ Γs, made total.

    The paper defines Q only where Γs > 0. With the usual sigma-point weights the centre weight
    W0 is negative, so Γs has entries ≤ 0 (the paper's own Γs has four), and dividing by them would
    turn "no support" into the most attractive pair. Our rule:

    * Σs < 0 (only possible through a negative weight) is taken as 0: a variance is never negative.
    * Γs > SUPPORT_EPS: Q = Σs / Γs, as in the paper.
    * Γs ≤ SUPPORT_EPS (no net sigma-point weight for the pair): Q = M, a penalty larger than the sum
      of all finite Q in any assignment. Such pairs are used only when no assignment avoids them,
      and then as few of them as possible, so the policy stays defined for every input.
    * Forbidden pairs stay +inf.

    Applied to the paper's printed Γs and Σs of scenario 2, this rule gives the paper's printed Γf
    (see the tests).
    """
    g = np.asarray(gamma_s, dtype=np.float64)
    s = np.clip(np.asarray(sigma_s, dtype=np.float64), 0.0, None)
    supported = g > SUPPORT_EPS
    q = np.zeros_like(g)
    q[supported] = s[supported] / g[supported]
    finite_max = float(q[supported].max()) if supported.any() else 0.0
    big = (finite_max + 1.0) * (min(g.shape) + 1)
    q[~supported] = big
    if forbidden is not None:
        q[np.asarray(forbidden, dtype=bool)] = np.inf
    return q


def interpret(result: FrameworkResult, forbidden: np.ndarray | None = None,
              allocator: Allocator = hungarian) -> IntArray:
    """Γf = f_TA(Q): the executable assignment of the paper's interpretation policy."""
    return allocator(interpretation_matrix(result.gamma_s, result.sigma_s, forbidden))
