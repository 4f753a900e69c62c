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
from gcs_alloc.alloc.sigma import SigmaParams, stacked_sigma_points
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


def propagate_allocation(
    problem: Problem,
    cost_model: CostModel,
    params: SigmaParams,
    allocator: Allocator = hungarian,
    *,
    chunk: int = 64,
) -> FrameworkResult:
    """Run the allocator at every sigma point of the stacked state and summarise (Γs, Σs)."""
    pts = stacked_sigma_points(problem, params)
    k_total = pts.wm.shape[0]
    m, n = problem.m, problem.n
    assignments = np.empty((k_total, m), dtype=np.intp)
    for start in range(0, k_total, chunk):
        stop = min(k_total, start + chunk)
        costs = cost_at(cost_model, problem, pts.vehicle_pos_m[start:stop], pts.task_pos_m[start:stop])
        if not np.all(np.isfinite(costs) | np.isinf(costs)):
            raise InputError("cost model returned NaN at a sigma point")
        for k in range(stop - start):
            assignments[start + k] = allocator(costs[k])
    # Γ_k is binary, so Σ wc (Γ_k − Γs)² = A − 2 Γs A + Γs² Σwc with A = Σ wc Γ_k.
    gamma_s = np.zeros((m, n))
    a_c = np.zeros((m, n))
    rows = np.arange(m)
    for k in range(k_total):
        sel = assignments[k] >= 0
        gamma_s[rows[sel], assignments[k][sel]] += pts.wm[k]
        a_c[rows[sel], assignments[k][sel]] += pts.wc[k]
    sigma_s = a_c - 2.0 * gamma_s * a_c + gamma_s**2 * float(pts.wc.sum())
    return FrameworkResult(
        gamma_s=gamma_s, sigma_s=sigma_s, point_assignments=assignments, wm=pts.wm, wc=pts.wc
    )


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
