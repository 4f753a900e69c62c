"""Sigma points and weights, from filterpy, for the stacked state of a problem.

The paper stacks the states of all vehicles (and of uncertain tasks) into one vector of length
L = d·(m + n_uncertain) with a block-diagonal covariance, and draws its 2L+1 sigma points. filterpy's
``MerweScaledSigmaPoints`` / ``JulierSigmaPoints`` give the points and weights; we hand them a matrix
square root that works block by block with an eigen-decomposition, because the Cholesky factor they
use by default fails on a singular covariance (a coordinate known exactly), which is valid input.

filterpy is imported only where its points are drawn (:func:`make_points`): its package imports
``scipy.stats`` (0.9 s), and the weights alone (:func:`sigma_weights`, filterpy's formulas,
equal to its ``Wm`` and ``Wc`` to the bit) are all that a decision without the framework needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs_alloc.alloc.problem import FloatArray, Problem, psd_sqrt
from gcs_alloc.errors import InputError

if TYPE_CHECKING:
    from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints


class SigmaKind(Enum):
    """Which sigma-point family: van der Merwe's scaled set or Julier's original."""

    MERWE = "merwe"
    JULIER = "julier"


@dataclass(frozen=True, slots=True, kw_only=True)
class SigmaParams:
    """Parameters of a sigma-point set.

    ``kappa=None`` means Julier's heuristic κ = 3 − L, which puts the points √3 standard
    deviations out on each axis whatever the dimension (and makes W0 negative for L > 3). For the
    Merwe family, λ = α²(L + κ) − L; for Julier, λ = κ (α and β unused).
    """

    kind: SigmaKind = SigmaKind.JULIER
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float | None = None

    def kappa_for(self, dim: int) -> float:
        return 3.0 - dim if self.kappa is None else self.kappa

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "alpha": self.alpha, "beta": self.beta, "kappa": self.kappa}

    @classmethod
    def from_dict(cls, raw: dict[str, Any], where: str = "sigma") -> SigmaParams:
        unknown = set(raw) - {"kind", "alpha", "beta", "kappa"}
        if unknown:
            raise InputError(f"{where}: unknown key(s) {sorted(unknown)}")
        try:
            kind = SigmaKind(raw.get("kind", "julier"))
        except ValueError:
            raise InputError(f"{where}.kind: expected 'merwe' or 'julier'") from None
        out: dict[str, Any] = {"kind": kind}
        for key in ("alpha", "beta", "kappa"):
            if key in raw and raw[key] is not None:
                val = raw[key]
                if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
                    raise InputError(f"{where}.{key}: expected a finite number, got {val!r}")
                out[key] = float(val)
        if "alpha" in out and out["alpha"] <= 0:
            raise InputError(f"{where}.alpha: must be > 0")
        return cls(**out)


def _check(params: SigmaParams, dim: int) -> float:
    """κ for ``dim``, once the set is known to be defined (L + λ > 0)."""
    kappa = params.kappa_for(dim)
    if params.kind is SigmaKind.MERWE:
        lam = params.alpha**2 * (dim + kappa) - dim
        if dim + lam <= 0:
            raise InputError(f"sigma: alpha²(L+kappa) must be > 0 (L={dim}, kappa={kappa})")
    elif dim + kappa <= 0:
        raise InputError(f"sigma: L + kappa must be > 0 (L={dim}, kappa={kappa})")
    return kappa


def make_points(params: SigmaParams, dim: int) -> MerweScaledSigmaPoints | JulierSigmaPoints:
    """The filterpy sigma-point object for a ``dim``-dimensional state (weights in Wm, Wc)."""
    from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints

    kappa = _check(params, dim)
    if params.kind is SigmaKind.MERWE:
        return MerweScaledSigmaPoints(
            dim, alpha=params.alpha, beta=params.beta, kappa=kappa, sqrt_method=psd_sqrt
        )
    return JulierSigmaPoints(dim, kappa=kappa, sqrt_method=psd_sqrt)


def sigma_weights(params: SigmaParams, dim: int) -> tuple[FloatArray, FloatArray]:
    """The mean and covariance weights (Wm, Wc), each (2·dim + 1,), without importing filterpy.

    filterpy's ``_compute_weights`` for each family, the same operations in the same order, so
    the weights equal :func:`make_points`' ``Wm`` and ``Wc`` exactly
    (tests/unit/test_alloc_sigma_weights.py holds them to it). Julier: W0 = κ/(L+κ), Wk = 1/(2(L+κ)), Wc = Wm. Merwe:
    λ = α²(L+κ) − L, Wk = 1/(2(L+λ)), Wm0 = λ/(L+λ), Wc0 = Wm0 + 1 − α² + β.
    """
    kappa = _check(params, dim)
    n = dim
    if params.kind is SigmaKind.MERWE:
        alpha = params.alpha
        lambda_ = alpha**2 * (n + kappa) - n
        c = .5 / (n + lambda_)
        wc = np.full(2 * n + 1, c)
        wm = np.full(2 * n + 1, c)
        wc[0] = lambda_ / (n + lambda_) + (1 - alpha**2 + params.beta)
        wm[0] = lambda_ / (n + lambda_)
        return wm, wc
    wm = np.full(2 * n + 1, .5 / (n + kappa))
    wm[0] = kappa / (n + kappa)
    return wm, wm.copy()


def sigma_spread(params: SigmaParams, dim: int) -> float:
    """√(L + λ): how many standard deviations out the points sit (filterpy's scaling)."""
    kappa = params.kappa_for(dim)
    if params.kind is SigmaKind.MERWE:
        return float(np.sqrt(params.alpha**2 * (dim + kappa)))
    return float(np.sqrt(dim + kappa))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class StackedSigmaPoints:
    """The 2L+1 sigma points of a problem's stacked state, split back into positions.

    ``vehicle_pos_m`` is (K, m, d) and ``task_pos_m`` (K, n, d) with K = 2L+1; ``wm`` and ``wc`` are
    the mean and covariance weights (K,). Point 0 is the mean.
    """

    vehicle_pos_m: FloatArray
    task_pos_m: FloatArray
    wm: FloatArray
    wc: FloatArray
    state_dim: int


def stacked_sigma_points(problem: Problem, params: SigmaParams) -> StackedSigmaPoints:
    """Sigma points of all vehicles (and uncertain tasks) jointly, as the paper draws them."""
    m, d = problem.m, problem.dim
    uncertain = np.flatnonzero(problem.task_uncertain)
    blocks = [problem.vehicle_cov_m2[i] for i in range(m)]
    blocks += [problem.task_cov_m2[j] for j in uncertain]
    mean = np.concatenate(
        [problem.vehicle_mean_m.ravel(), problem.task_mean_m[uncertain].ravel()]
    )
    big_l = mean.shape[0]
    nblocks = len(blocks)

    joint = problem.joint_cov_m2
    md = m * d

    def block_sqrt(scaled: FloatArray) -> FloatArray:
        # The stacked covariance is block-diagonal (vehicles jointly when correlated); its
        # symmetric root is the block-wise root.
        out = np.zeros_like(scaled)
        start_b = 0
        if joint is not None:
            out[:md, :md] = psd_sqrt(scaled[:md, :md])
            start_b = m
        for b in range(start_b, nblocks):
            s = slice(b * d, (b + 1) * d)
            out[s, s] = psd_sqrt(scaled[s, s])
        return out

    cov = np.zeros((big_l, big_l))
    for b, blk in enumerate(blocks):
        s = slice(b * d, (b + 1) * d)
        cov[s, s] = blk
    if joint is not None:
        cov[:md, :md] = joint
    pts = make_points(params, big_l)
    pts.sqrt = block_sqrt
    sig = pts.sigma_points(mean, cov)
    k = sig.shape[0]
    vehicle_pos = sig[:, : m * d].reshape(k, m, d)
    task_pos = np.broadcast_to(problem.task_mean_m, (k, problem.n, d)).copy()
    if uncertain.size:
        task_pos[:, uncertain, :] = sig[:, m * d :].reshape(k, uncertain.size, d)
    return StackedSigmaPoints(
        vehicle_pos_m=vehicle_pos,
        task_pos_m=task_pos,
        wm=np.asarray(pts.Wm, dtype=np.float64),
        wc=np.asarray(pts.Wc, dtype=np.float64),
        state_dim=big_l,
    )
