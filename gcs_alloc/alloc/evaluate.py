"""Monte Carlo evaluation of assignments: what a decision costs once the true positions are drawn.

Used by the paper reproduction and the policy benchmark, never by a policy: it answers "how good
was that choice" with seeded samples of the true positions, including the clairvoyant oracle that
re-solves the allocation for every sample (a lower bound no real policy can reach).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from gcs_alloc.alloc.allocators import IntArray, hungarian
from gcs_alloc.alloc.costs import CostModel
from gcs_alloc.alloc.expected import sample_positions
from gcs_alloc.alloc.framework import cost_at
from gcs_alloc.alloc.problem import Problem

ORACLE = "oracle"


@dataclass(frozen=True, slots=True, kw_only=True)
class CostEstimate:
    """Mean total cost over the samples and its standard error."""

    mean: float
    std_error: float
    samples: int


def evaluate_assignments(
    problem: Problem,
    cost_model: CostModel,
    assignments: Mapping[str, IntArray],
    samples: int,
    rng: np.random.Generator,
    *,
    oracle: bool = True,
    chunk: int = 4096,
) -> dict[str, CostEstimate]:
    """Total cost of each named assignment over the same ``samples`` draws of the true positions.

    All assignments see the same draws (common random numbers), so their differences are measured
    far more precisely than their levels. With ``oracle`` the result also holds ``"oracle"``: the
    cost of re-solving with the true positions for each draw.
    """
    names = list(assignments)
    sums = {k: 0.0 for k in names}
    sq = {k: 0.0 for k in names}
    if oracle:
        sums[ORACLE] = 0.0
        sq[ORACLE] = 0.0
    done = 0
    while done < samples:
        count = min(chunk, samples - done)
        veh, task = sample_positions(problem, rng, count)
        c = cost_at(cost_model, problem, veh, task)
        for name in names:
            a = assignments[name]
            rows = np.flatnonzero(a >= 0)
            tot = c[:, rows, a[rows]].sum(axis=1)
            sums[name] += float(tot.sum())
            sq[name] += float((tot * tot).sum())
        if oracle:
            tot = np.empty(count)
            for s in range(count):
                a = hungarian(c[s])
                rows = np.flatnonzero(a >= 0)
                tot[s] = c[s, rows, a[rows]].sum()
            sums[ORACLE] += float(tot.sum())
            sq[ORACLE] += float((tot * tot).sum())
        done += count
    out = {}
    for name, total in sums.items():
        mean = total / samples
        var = max(0.0, sq[name] / samples - mean * mean)
        out[name] = CostEstimate(mean=mean, std_error=float(np.sqrt(var / samples)), samples=samples)
    return out
