"""Expected cost matrices E[c_ij] and their spread, by sigma points or by Monte Carlo.

The assignment is chosen before the true positions are known, so by linearity of expectation the
risk-neutral optimum is the assignment minimising Σ E[c_iσ(i)]. E[c_ij] depends only on vehicle i's
and task j's own distributions, so the sigma points of that small joint distribution (dimension d,
or 2d when the task is uncertain: 2d+1 or 4d+1 points) estimate it, instead of the 2L+1 points of
the whole fleet's state. Monte Carlo gives the slow, seeded reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_alloc.alloc.costs import CostModel
from gcs_alloc.alloc.framework import cost_at
from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.alloc.sigma import SigmaParams, sigma_spread, sigma_weights

#: Sigma points for the pairwise estimate: Julier's κ = 3 − p puts them √3 σ out on each axis,
#: matching the fourth moment of a Gaussian along each axis.
PAIR_SIGMA = SigmaParams()


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class CostMoments:
    """E[c_ij] (``mean``) and its standard deviation (``std``), both (m, n); +inf where forbidden."""

    mean: FloatArray
    std: FloatArray


def _unit_spread(params: SigmaParams, dim: int) -> tuple[float, FloatArray, FloatArray]:
    """Distance of the sigma points from the mean in σ units, and filterpy's weights."""
    wm, wc = sigma_weights(params, dim)
    return sigma_spread(params, dim), wm, wc


def expected_cost_sigma(problem: Problem, cost_model: CostModel,
                        params: SigmaParams = PAIR_SIGMA) -> CostMoments:
    """E[c_ij] and std from the sigma points of each (vehicle i, task j) pair's joint state.

    The joint covariance of a pair is block-diagonal, so its points are the centre, the vehicle's
    points with the task at its mean, and (for an uncertain task) the task's points with the vehicle
    at its mean; all pairs are evaluated at once.
    """
    m, n, d = problem.m, problem.n, problem.dim
    centre = cost_at(cost_model, problem, problem.vehicle_mean_m, problem.task_mean_m)
    mean = np.empty((m, n))
    var = np.empty((m, n))
    groups = [(d, ~problem.task_uncertain), (2 * d, problem.task_uncertain)]
    for dim, cols in groups:
        if not cols.any():
            continue
        every = bool(cols.all())
        spread, wm, wc = _unit_spread(params, dim)
        vmean = problem.vehicle_mean_m
        tmean = problem.task_mean_m if every else problem.task_mean_m[cols]
        off_v = spread * problem.vehicle_sqrt_m  # (m, d, d): off_v[i, k] is the k-th offset
        off_t = spread * (problem.task_sqrt_m if every else problem.task_sqrt_m[cols])
        # Points in filterpy's order: centre, +vehicle offsets, (+task offsets), −vehicle, (−task).
        # One (m, n_cols) matrix per point, summed as it comes: no stacked copy.
        costs = [centre.copy() if every else centre[:, cols]]
        for sign in (1.0, -1.0):
            for k in range(d):
                costs.append(np.asarray(cost_model(vmean + sign * off_v[:, k, :], tmean), dtype=np.float64))
            if dim == 2 * d:
                for k in range(d):
                    costs.append(np.asarray(cost_model(vmean, tmean + sign * off_t[:, k, :]),
                                            dtype=np.float64))
        with np.errstate(invalid="ignore"):
            mu = np.zeros_like(costs[0])
            for w, c in zip(wm, costs):
                mu += w * c
            # With κ = 3 − p < 0 (p = 4 or 6: an uncertain task) the centre weight is negative
            # and the weighted variance can come out negative where the cost bends sharply (a
            # task close to the vehicle): 6 of 257 planned pairs of benchmarks/calibration.py's
            # uncertain-task family had std 0 where Monte Carlo gave 6 m. There the outer points
            # alone give it, Σ_{k≥1} w_k (c_k − μ)² / Σ_{k≥1} w_k, never negative. On six such
            # pairs it came within 0.6-0.8 of Monte Carlo's std, where the spread about the
            # centre point (Julier's modified form) overstated it 1.5-2 times.
            outer = np.zeros_like(mu)
            for w, c in zip(wc[1:], costs[1:]):
                outer += w * (c - mu) ** 2
            outer /= float(np.sum(wc[1:]))
            v = np.zeros_like(mu)
            for w, c in zip(wc, costs):
                c -= mu
                c *= c
                v += w * c
            v = np.where(v < 0.0, outer, v)
        mean[:, cols] = mu
        var[:, cols] = v
    forbidden = problem.forbidden
    std = np.sqrt(np.clip(np.where(forbidden, 0.0, var), 0.0, None))
    mean[forbidden] = np.inf
    std[forbidden] = np.inf
    return CostMoments(mean=mean, std=std)


def sample_positions(problem: Problem, rng: np.random.Generator,
                     count: int) -> tuple[FloatArray, FloatArray]:
    """``count`` draws of all true positions: vehicles (count, m, d) and tasks (count, n, d)."""
    m, n, d = problem.m, problem.n, problem.dim
    zv = rng.standard_normal((count, m, d))
    if problem.joint_sqrt_m is not None:
        veh = problem.vehicle_mean_m[None] + (zv.reshape(count, m * d) @ problem.joint_sqrt_m.T).reshape(count, m, d)
    else:
        # x_si = μ_i + S_i z_si as one (m, count, d) @ (m, d, d) product: 2.5 times faster than
        # the einsum at m = 100 and 5 times at m = 1000 (256 draws); rounding differs by ~1e-14 m.
        veh = problem.vehicle_mean_m[None] + np.matmul(
            zv.transpose(1, 0, 2), problem.vehicle_sqrt_m.transpose(0, 2, 1)).transpose(1, 0, 2)
    task = np.broadcast_to(problem.task_mean_m, (count, n, d)).copy()
    unc = np.flatnonzero(problem.task_uncertain)
    if unc.size:
        zt = rng.standard_normal((count, unc.size, d))
        task[:, unc] += np.matmul(zt.transpose(1, 0, 2),
                                  problem.task_sqrt_m[unc].transpose(0, 2, 1)).transpose(1, 0, 2)
    return veh, task


def expected_cost_monte_carlo(problem: Problem, cost_model: CostModel, samples: int,
                              rng: np.random.Generator) -> CostMoments:
    """E[c_ij] and std from ``samples`` seeded draws of the true positions."""
    m, n = problem.m, problem.n
    chunk = max(1, min(samples, 2_000_000 // max(1, m * n)))
    total = np.zeros((m, n))
    total_sq = np.zeros((m, n))
    done = 0
    while done < samples:
        count = min(chunk, samples - done)
        veh, task = sample_positions(problem, rng, count)
        c = cost_at(cost_model, problem, veh, task)
        with np.errstate(invalid="ignore"):
            total += c.sum(axis=0)
            total_sq += (c * c).sum(axis=0)
        done += count
    with np.errstate(invalid="ignore"):
        mean = total / samples
        var = np.clip(total_sq / samples - mean**2, 0.0, None)
    mean[problem.forbidden] = np.inf
    std = np.sqrt(var)
    std[problem.forbidden] = np.inf
    return CostMoments(mean=mean, std=std)
