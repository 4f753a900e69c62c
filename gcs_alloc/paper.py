"""The paper's two scenarios and the measurements that reproduce (or refute) its results.

Sun & Escamilla, Section V: four drones with var_x = var_y = 1.25 m², uncorrelated, and four known
task locations. Scenario 1 is unambiguous; on scenario 2 the paper prints Γ0, Γs, Σs and Γf and
claims a 30% lower overall cost for Γf than for Γ0 by Monte Carlo. :func:`reproduce` computes the
same matrices with our framework, and measures every policy (and the paper's printed Γf) on common
seeded samples of the true positions. Pure computation: printing and plotting live in the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_alloc.alloc.allocators import IntArray, hungarian
from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.decision import Decision
from gcs_alloc.alloc.evaluate import CostEstimate, evaluate_assignments
from gcs_alloc.alloc.framework import interpretation_matrix
from gcs_alloc.alloc.policies import PAPER_SIGMA, POLICIES, PolicyConfig, solve
from gcs_alloc.alloc.problem import Problem, Task, Vehicle

PAPER_VARIANCE_M2 = 1.25

SCENARIO_1_TASKS = [(9.0, 14.0), (1.0, 1.0), (0.0, 38.0), (18.0, 3.0)]
SCENARIO_1_DRONES = [(10.0, 15.0), (2.0, 2.0), (0.0, 40.0), (20.0, 4.0)]
SCENARIO_2_TASKS = [(5.0, 5.0), (2.5, 10.0), (10.0, 5.0), (5.0, 3.0)]
SCENARIO_2_DRONES = [(1.0, 5.0), (2.0, 2.0), (9.0, 9.0), (8.0, 4.0)]

#: What the paper prints for scenario 2 (rows D1..D4, columns T1..T4).
PRINTED_GAMMA0 = np.array([[0, 1, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0], [1, 0, 0, 0]], dtype=float)
PRINTED_GAMMA_S = np.array([[1, -0.2, 0, 0.2], [0.7, 0, 0, 0.3], [0.2, 1.2, -0.3, 0],
                            [-0.8, 0, 1.3, 0.5]])
PRINTED_SIGMA_S = np.array([[0.8, 1.0, 0, 0.1], [0.4, 0, 0, 0.4], [0.1, 1.0, 1.1, 0],
                            [1.4, 0, 1.1, 0.3]])
PRINTED_GAMMA_F = np.array([[0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], dtype=float)


def scenario(tasks: list[tuple[float, float]], drones: list[tuple[float, float]]) -> Problem:
    cov = np.eye(2) * PAPER_VARIANCE_M2
    return Problem.build(
        [Vehicle(id=f"D{i + 1}", position_m=np.array(p), covariance_m2=cov)
         for i, p in enumerate(drones)],
        [Task(id=f"T{j + 1}", position_m=np.array(p)) for j, p in enumerate(tasks)],
    )


def scenario_1() -> Problem:
    return scenario(SCENARIO_1_TASKS, SCENARIO_1_DRONES)


def scenario_2() -> Problem:
    return scenario(SCENARIO_2_TASKS, SCENARIO_2_DRONES)


def _index(matrix: np.ndarray) -> IntArray:
    out: IntArray = np.argmax(matrix, axis=1).astype(np.intp)
    return out


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ScenarioReport:
    """Decisions of every policy on one scenario and their Monte Carlo costs.

    ``decisions`` and ``costs`` are keyed by policy name, plus :data:`PAPER_AS_PUBLISHED` (the
    paper policy with the paper's sigma points); ``costs`` also has ``"paper as printed"`` (the paper's Γf, scenario 2 only)
    and ``"oracle"`` (re-solved with the true positions of each sample).
    """

    name: str
    problem: Problem
    decisions: dict[str, Decision]
    costs: dict[str, CostEstimate]


#: Label of the paper policy run with the paper's own sigma points (κ = 3 − L).
PAPER_AS_PUBLISHED = "paper (κ=3−L)"


def reproduce_scenario(name: str, problem: Problem, samples: int, seed: int,
                       printed_gamma_f: np.ndarray | None = None) -> ScenarioReport:
    cfg = PolicyConfig(seed=seed)
    decisions = {p: solve(problem, p, config=cfg) for p in POLICIES}
    decisions[PAPER_AS_PUBLISHED] = solve(problem, "paper",
                                          config=PolicyConfig(seed=seed, sigma=PAPER_SIGMA))
    assignments = {p: d.task_of_vehicle for p, d in decisions.items()}
    if printed_gamma_f is not None:
        assignments["paper as printed"] = _index(printed_gamma_f)
    costs = evaluate_assignments(problem, DistanceCost(), assignments, samples,
                                 np.random.default_rng(seed + 1))
    return ScenarioReport(name=name, problem=problem, decisions=decisions, costs=costs)


def printed_matrices_interpreted() -> IntArray:
    """Our interpretation rule applied to the paper's printed Γs and Σs."""
    return hungarian(interpretation_matrix(PRINTED_GAMMA_S, PRINTED_SIGMA_S))


def reproduce(samples: int = 100_000, seed: int = 0) -> list[ScenarioReport]:
    """Both scenarios, every policy, ``samples`` common Monte Carlo draws each."""
    return [
        reproduce_scenario("scenario 1", scenario_1(), samples, seed),
        reproduce_scenario("scenario 2", scenario_2(), samples, seed, PRINTED_GAMMA_F),
    ]
