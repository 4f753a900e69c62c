"""Policies by name: how a decision is made from a problem.

* ``mean``: f_TA on the cost of the mean positions (the paper's Γ0; ignores uncertainty).
* ``paper``: the paper's framework (sigma points of the stacked state through f_TA) and its
  interpretation policy Γf = Hungarian(Σs ⊘ Γs).
* ``expected``: f_TA on E[c_ij] from the sigma points of each pair's own distribution: the
  minimum expected total cost (risk-neutral optimum) up to the sigma-point estimate.
* ``monte-carlo``: f_TA on E[c_ij] from seeded samples; the slow reference.

Whatever the policy, the decision also carries Γ0, the expected cost of every pair and the
calibrated confidence of the plan (:mod:`gcs_alloc.alloc.confidence`); the framework's Γs and Σs
where it was run (the ``paper`` policy, or ``framework=True``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_alloc import __version__
from gcs_alloc.alloc.allocators import ALLOCATORS, Allocator, assignment_matrix, hungarian
from gcs_alloc.alloc.confidence import ConfidenceParams, optimum_with_duals, plan_confidence
from gcs_alloc.alloc.costs import CostModel, DistanceCost
from gcs_alloc.alloc.decision import Decision
from gcs_alloc.alloc.expected import (
    PAIR_SIGMA,
    expected_cost_monte_carlo,
    expected_cost_sigma,
)
from gcs_alloc.alloc.framework import cost_at, interpret, propagate_allocation
from gcs_alloc.alloc.problem import Problem
from gcs_alloc.alloc.sigma import SigmaKind, SigmaParams
from gcs_alloc.errors import InputError

POLICIES = ("mean", "paper", "expected", "monte-carlo")
#: Not a policy of the core: the what-if of a route decision (``gcs-alloc replay --policy``), one
#: task at a time chained over the same legs (``gcs_alloc.supervisor.route_log``).
ONE_AT_A_TIME = "one-at-a-time"
#: The default policy of ``solve`` and of the daemon; benchmarks/policies.py is the evidence.
DEFAULT_POLICY = "expected"
#: Default sigma points for the paper's framework (Γs, Σs, the ``paper`` policy and every
#: decision's confidence): Julier with κ = 1, so W0 = 1/(L+1) > 0 and every weight is positive.
#: Γs is then a true vote share in [0, 1] (doubly stochastic) and Q = 1 − Γs is defined wherever
#: there is support. benchmarks/policies.py measured it the least costly of the sets tried for the
#: ``paper`` policy (the paper's own κ = 3 − L, see :data:`PAPER_SIGMA`, costs ten times more).
FRAMEWORK_SIGMA = SigmaParams(kind=SigmaKind.JULIER, kappa=1.0)
#: The sigma points the paper appears to use: Julier's κ = 3 − L (points √3 σ out, W0 = 1 − L/3).
#: Its printed Γs for scenario 2 moves in steps of 1/6 = 1/(2(L+κ)), as this set's weights do.
PAPER_SIGMA = SigmaParams(kind=SigmaKind.JULIER, kappa=None)


@dataclass(frozen=True, slots=True, kw_only=True)
class PolicyConfig:
    """Parameters shared by the policies.

    ``sigma`` drives the framework (Γs, Σs, and the ``paper`` policy); ``pair_sigma`` the pairwise
    E[c] of ``expected``; ``samples`` and ``seed`` the ``monte-carlo`` policy; ``allocator`` is
    f_TA by name ("hungarian" or "greedy"); ``confidence`` the calibrated probabilities of every
    decision. ``framework``: run the paper's framework (Γs, Σs) whatever the policy; the ``paper``
    policy always runs it (it decides from it), the others only when asked (it costs more than
    the rest of a decision: 0.69 s at m = 1000).
    """

    sigma: SigmaParams = field(default_factory=lambda: FRAMEWORK_SIGMA)
    pair_sigma: SigmaParams = field(default_factory=lambda: PAIR_SIGMA)
    samples: int = 20_000
    seed: int = 0
    allocator: str = "hungarian"
    confidence: ConfidenceParams = field(default_factory=ConfidenceParams)
    framework: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "sigma": self.sigma.to_dict(),
            "pair_sigma": self.pair_sigma.to_dict(),
            "samples": self.samples,
            "seed": self.seed,
            "allocator": self.allocator,
            "confidence": self.confidence.to_dict(),
            "framework": self.framework,
        }


def solve(problem: Problem, policy: str = DEFAULT_POLICY, cost: CostModel | None = None,
          config: PolicyConfig | None = None, allocator: Allocator | None = None) -> Decision:
    """Decide who takes which task under ``policy``.

    Parameters
    ----------
    problem : Problem
    policy : one of :data:`POLICIES`
    cost : the cost model, default straight-line distance
    config : PolicyConfig, default parameters when None
    allocator : any f_TA callable ``(m, n) cost -> (m,) task index or -1``; overrides
        ``config.allocator`` (recorded in the decision's params as "custom")

    Returns
    -------
    Decision

    Examples
    --------
    >>> import numpy as np
    >>> from gcs_alloc.alloc.problem import Problem, Task, Vehicle
    >>> p = Problem.build(
    ...     [Vehicle(id="a", position_m=[0, 0], covariance_m2=np.eye(2)),
    ...      Vehicle(id="b", position_m=[10, 0], covariance_m2=np.eye(2))],
    ...     [Task(id="t1", position_m=[9, 1]), Task(id="t2", position_m=[1, 1])])
    >>> solve(p, "expected").assignment
    {'a': 't2', 'b': 't1'}
    """
    if policy not in POLICIES:
        raise InputError(f"policy: unknown policy {policy!r} (expected one of {', '.join(POLICIES)})")
    cfg = config or PolicyConfig()
    if allocator is None and cfg.allocator not in ALLOCATORS:
        raise InputError(f"allocator: unknown allocator {cfg.allocator!r} "
                         f"(expected one of {', '.join(ALLOCATORS)})")
    if cfg.samples < 1:
        raise InputError("samples: must be at least 1")
    f_ta = allocator if allocator is not None else ALLOCATORS[cfg.allocator]
    cost_model = cost or DistanceCost()

    mean_cost = cost_at(cost_model, problem, problem.vehicle_mean_m, problem.task_mean_m)
    gamma0_idx = f_ta(mean_cost)
    framework = None
    if cfg.framework or policy == "paper":
        framework = propagate_allocation(problem, cost_model, cfg.sigma, f_ta)

    if policy == "monte-carlo":
        moments = expected_cost_monte_carlo(problem, cost_model, cfg.samples,
                                            np.random.default_rng(cfg.seed))
    else:
        moments = expected_cost_sigma(problem, cost_model, cfg.pair_sigma)

    duals = None
    if policy == "mean":
        chosen = gamma0_idx
    elif policy == "paper":
        assert framework is not None
        chosen = interpret(framework, problem.forbidden, hungarian)
    else:
        if f_ta is hungarian and cfg.confidence.samples > 0:
            duals = optimum_with_duals(cost_model, moments.mean)
        chosen = duals[0].astype(np.intp) if duals is not None else f_ta(moments.mean)
    confidence = plan_confidence(problem, cost_model, chosen, moments.mean, cfg.confidence,
                                 duals=duals)

    params: dict[str, Any] = {"cost": cost_model.name, **cfg.to_dict(), "version": __version__}
    if allocator is not None:
        params["allocator"] = "custom"
    return Decision(
        policy=policy,
        params=params,
        vehicle_ids=problem.vehicle_ids,
        task_ids=problem.task_ids,
        task_of_vehicle=chosen,
        gamma0=assignment_matrix(gamma0_idx, problem.n),
        gamma_s=None if framework is None else framework.gamma_s,
        sigma_s=None if framework is None else framework.sigma_s,
        expected_cost=moments.mean,
        cost_std=moments.std,
        confidence=confidence,
    )
