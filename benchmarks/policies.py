"""Which policy should decide? Excess expected cost of every policy on a seeded scenario suite.

For each scenario the ground truth E[c_ij] comes from a large Monte Carlo; the E[C]-optimal
assignment is Hungarian on it. A policy's excess is E[C](its assignment) − E[C](optimal), in % of
the optimum (both under the ground truth). The clairvoyant oracle (re-solving with the true
positions of each sample) shows how much any uncertainty-aware choice could still gain.

    python benchmarks/policies.py            # the full suite (minutes)
    python benchmarks/policies.py --quick    # a smoke run (seconds)

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs_alloc.alloc import PolicyConfig, Problem, SigmaKind, SigmaParams, Task, Vehicle, solve
from gcs_alloc.alloc.allocators import hungarian
from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.evaluate import evaluate_assignments
from gcs_alloc.alloc.expected import expected_cost_monte_carlo
from gcs_alloc.paper import scenario_2


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _cov2(rng: np.random.Generator, lo: float, hi: float, aniso: float) -> np.ndarray:
    sx = rng.uniform(lo, hi)
    sy = sx / rng.uniform(1.0, aniso)
    r = _rot(rng.uniform(0, np.pi))
    return r @ np.diag([sx**2, sy**2]) @ r.T


def _build(vpos: np.ndarray, vcov: list[np.ndarray], tpos: np.ndarray,
           tcov: list[np.ndarray | None] | None = None) -> Problem:
    tc = tcov or [None] * len(tpos)
    return Problem.build(
        [Vehicle(id=f"v{i}", position_m=p, covariance_m2=c) for i, (p, c) in enumerate(zip(vpos, vcov))],
        [Task(id=f"t{j}", position_m=p, covariance_m2=c) for j, (p, c) in enumerate(zip(tpos, tc))],
    )


def heterogeneous(rng: np.random.Generator) -> Problem:
    m = int(rng.integers(4, 8))
    return _build(rng.uniform(0, 30, (m, 2)), [np.eye(2) * rng.uniform(0.2, 16) for _ in range(m)],
                  rng.uniform(0, 30, (m, 2)))


def anisotropic(rng: np.random.Generator) -> Problem:
    m = int(rng.integers(4, 8))
    return _build(rng.uniform(0, 25, (m, 2)), [_cov2(rng, 1, 6, 8) for _ in range(m)],
                  rng.uniform(0, 25, (m, 2)))


def clustered(rng: np.random.Generator) -> Problem:
    m = int(rng.integers(4, 8))
    centres = rng.uniform(0, 30, (2, 2))
    vpos = centres[rng.integers(0, 2, m)] + rng.normal(0, 2.5, (m, 2))
    tpos = centres[rng.integers(0, 2, m)] + rng.normal(0, 2.5, (m, 2))
    return _build(vpos, [_cov2(rng, 0.5, 3, 3) for _ in range(m)], tpos)


def rectangular(rng: np.random.Generator) -> Problem:
    m = int(rng.integers(3, 7))
    n = m + int(rng.choice([-2, -1, 1, 2, 3]))
    n = max(2, n)
    return _build(rng.uniform(0, 25, (m, 2)), [_cov2(rng, 0.5, 5, 4) for _ in range(m)],
                  rng.uniform(0, 25, (n, 2)))


def three_d(rng: np.random.Generator) -> Problem:
    m = int(rng.integers(4, 7))
    covs = []
    for _ in range(m):
        a = rng.normal(size=(3, 3)) * rng.uniform(0.5, 3)
        covs.append(a @ a.T + 0.05 * np.eye(3))
    return _build(rng.uniform(0, 20, (m, 3)) * [1, 1, 0.3], covs, rng.uniform(0, 20, (m, 3)) * [1, 1, 0.3])


def uncertain_tasks(rng: np.random.Generator) -> Problem:
    m = int(rng.integers(4, 7))
    return _build(rng.uniform(0, 20, (m, 2)), [_cov2(rng, 0.5, 4, 3) for _ in range(m)],
                  rng.uniform(0, 20, (m, 2)), [_cov2(rng, 0.5, 4, 3) for _ in range(m)])


def paper_like(rng: np.random.Generator) -> Problem:
    # The paper's scenario-2 geometry, jittered: close, overlapping, 1.25 m² each.
    base = scenario_2()
    return _build(base.vehicle_mean_m + rng.normal(0, 1.0, (4, 2)), [np.eye(2) * 1.25] * 4,
                  base.task_mean_m + rng.normal(0, 1.0, (4, 2)))


def fleet(rng: np.random.Generator) -> Problem:
    # A larger fleet at the density of the others: where L = d·m is large enough for the
    # sigma points' spread √(L+κ) to matter.
    m = int(rng.integers(15, 26))
    side = 12.0 * np.sqrt(m)
    return _build(rng.uniform(0, side, (m, 2)), [_cov2(rng, 0.5, 5, 4) for _ in range(m)],
                  rng.uniform(0, side, (m, 2)))


FAMILIES: dict[str, Callable[[np.random.Generator], Problem]] = {
    "heterogeneous": heterogeneous, "anisotropic": anisotropic, "clustered": clustered,
    "rectangular": rectangular, "3-D": three_d, "uncertain tasks": uncertain_tasks,
    "paper-like": paper_like, "fleet 15-25": fleet,
}


@dataclass(frozen=True)
class Candidate:
    label: str
    policy: str
    config: PolicyConfig


def candidates(quick: bool) -> list[Candidate]:
    out = [
        Candidate("mean (Γ0)", "mean", PolicyConfig()),
        Candidate("paper, julier κ=3−L", "paper", PolicyConfig(sigma=SigmaParams())),
        Candidate("paper, julier κ=1", "paper",
                  PolicyConfig(sigma=SigmaParams(kind=SigmaKind.JULIER, kappa=1.0))),
        Candidate("paper, merwe α=1 β=2 κ=0", "paper",
                  PolicyConfig(sigma=SigmaParams(kind=SigmaKind.MERWE, alpha=1.0, beta=2.0, kappa=0.0))),
        Candidate("paper, merwe α=0.5 β=2 κ=0", "paper",
                  PolicyConfig(sigma=SigmaParams(kind=SigmaKind.MERWE, alpha=0.5, beta=2.0, kappa=0.0))),
        Candidate("expected, julier κ=3−p", "expected", PolicyConfig()),
        Candidate("expected, merwe α=1e-3", "expected",
                  PolicyConfig(pair_sigma=SigmaParams(kind=SigmaKind.MERWE, alpha=1e-3, beta=2.0, kappa=0.0))),
        Candidate("monte-carlo N=1000", "monte-carlo", PolicyConfig(samples=1000, seed=7)),
    ]
    if not quick:
        out.append(Candidate("monte-carlo N=20000", "monte-carlo", PolicyConfig(samples=20_000, seed=7)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small smoke run")
    ap.add_argument("--per-family", type=int, default=None)
    ap.add_argument("--truth-samples", type=int, default=None)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)
    per_family = args.per_family or (1 if args.quick else 10)
    truth_n = args.truth_samples or (5_000 if args.quick else 400_000)
    oracle_n = 500 if args.quick else 20_000
    rng = np.random.default_rng(args.seed)
    cands = candidates(args.quick)
    cost = DistanceCost()

    # Compile the numba kernels and warm the caches outside the timings.
    for c in cands:
        solve(paper_like(np.random.default_rng(0)), c.policy, config=c.config)

    excess: dict[str, list[float]] = {c.label: [] for c in cands}
    times: dict[str, list[float]] = {c.label: [] for c in cands}
    oracle_gap: list[float] = []
    by_family: dict[str, dict[str, list[float]]] = {}
    count = 0
    for fam, make in FAMILIES.items():
        for _ in range(per_family):
            prob = make(rng)
            truth = expected_cost_monte_carlo(prob, cost, truth_n, np.random.default_rng(rng.integers(2**32)))
            opt = hungarian(truth.mean)
            rows = np.flatnonzero(opt >= 0)
            opt_cost = float(truth.mean[rows, opt[rows]].sum())
            for c in cands:
                t0 = time.perf_counter()
                d = solve(prob, c.policy, config=c.config)
                times[c.label].append(time.perf_counter() - t0)
                a = d.task_of_vehicle
                r = np.flatnonzero(a >= 0)
                val = 100.0 * (float(truth.mean[r, a[r]].sum()) - opt_cost) / opt_cost
                excess[c.label].append(val)
                by_family.setdefault(fam, {}).setdefault(c.label, []).append(val)
            ev = evaluate_assignments(prob, cost, {"opt": opt}, oracle_n,
                                      np.random.default_rng(rng.integers(2**32)))
            oracle_gap.append(100.0 * (ev["opt"].mean - ev["oracle"].mean) / ev["opt"].mean)
            count += 1

    print(f"{count} scenarios ({per_family} per family: {', '.join(FAMILIES)}); "
          f"ground truth E[c] from {truth_n} samples; seed {args.seed}")
    print("excess expected cost over the E[C]-optimal assignment, % of optimum:")
    print(f"| {'policy':<28} | {'mean':>7} | {'p95':>7} | {'worst':>7} | {'optimal in':>10} | {'ms/solve':>8} |")
    print(f"|{'-' * 30}|{'-' * 9}|{'-' * 9}|{'-' * 9}|{'-' * 12}|{'-' * 10}|")
    for c in cands:
        e = np.array(excess[c.label])
        hit = 100.0 * float(np.mean(e < 1e-9))
        print(f"| {c.label:<28} | {e.mean():7.3f} | {np.percentile(e, 95):7.3f} | {e.max():7.3f} | "
              f"{hit:9.0f}% | {1000 * np.mean(times[c.label]):8.2f} |")
    g = np.array(oracle_gap)
    print(f"clairvoyant oracle below the E[C]-optimum: mean {g.mean():.2f}%, "
          f"p95 {np.percentile(g, 95):.2f}%, max {g.max():.2f}% ({oracle_n} samples each)")
    print("mean excess by family (%):")
    labels = [c.label for c in cands]
    print("| " + " | ".join([f"{'family':<15}"] + [f"{lab[:14]:>14}" for lab in labels]) + " |")
    for fam, rows_ in by_family.items():
        print("| " + " | ".join([f"{fam:<15}"] + [f"{np.mean(rows_[lab]):14.3f}" for lab in labels]) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
