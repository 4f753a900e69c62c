"""The paper's framework at fleet scale: the naive loop and the fast path side by side.

For m vehicles and m tasks (2-D and 3-D, random positions at constant density, random full 2×2 /
3×3 covariances), times the 2L+1-point framework both ways, checks they agree, and reports peak
memory (tracemalloc, which sees numpy's buffers) and the `expected` policy's time. The naive loop
runs in full only where it takes under a minute; above that its time is extrapolated from a sample
of sigma points and marked "est.".

    python benchmarks/scale.py             # m = 10, 100, 300, 1000, 2000
    python benchmarks/scale.py --sizes 10 100

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
import tracemalloc

import numpy as np
from scipy.optimize import linear_sum_assignment

from gcs_alloc.alloc import Problem, Task, Vehicle
from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.expected import expected_cost_sigma
from gcs_alloc.alloc.framework import cost_at, propagate_allocation
from gcs_alloc.alloc.policies import FRAMEWORK_SIGMA, PAPER_SIGMA
from gcs_alloc.alloc.sigma import stacked_sigma_points


def fleet(m: int, d: int, seed: int) -> Problem:
    rng = np.random.default_rng(seed)
    side = 30.0 * np.sqrt(m)  # about one vehicle per 900 m²
    vs = []
    for i in range(m):
        a = rng.normal(size=(d, d)) * rng.uniform(1, 8)
        vs.append(Vehicle(id=f"v{i}", position_m=rng.uniform(0, side, d) * ([1, 1, 0.05][:d]),
                          covariance_m2=a @ a.T))
    ts = [Task(id=f"t{j}", position_m=rng.uniform(0, side, d) * ([1, 1, 0.05][:d])) for j in range(m)]
    return Problem.build(vs, ts)


def timed(fn, repeat: int = 1):
    best = np.inf
    out = None
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def peak_mb(fn) -> float:
    gc.collect()
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def naive_estimate(prob: Problem, sample: int = 40) -> float:
    """Seconds for the naive loop, from timing ``sample`` of its 2L+1 solves (plus the points)."""
    cost = DistanceCost()
    t0 = time.perf_counter()
    pts = stacked_sigma_points(prob, FRAMEWORK_SIGMA)
    t_points = time.perf_counter() - t0
    k_total = len(pts.wm)
    idx = np.random.default_rng(0).choice(k_total, size=min(sample, k_total), replace=False)
    t0 = time.perf_counter()
    for k in idx:
        c = cost_at(cost, prob, pts.vehicle_pos_m[k], pts.task_pos_m[k])
        linear_sum_assignment(c)
    per = (time.perf_counter() - t0) / len(idx)
    return t_points + per * k_total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 300, 1000, 2000])
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--naive-limit-s", type=float, default=60.0)
    args = ap.parse_args(argv)
    cost = DistanceCost()
    # Compile the kernels once, outside the timings.
    propagate_allocation(fleet(4, 2, 0), cost, FRAMEWORK_SIGMA, method="fast")

    print(f"machine: {os.cpu_count()} cores; framework sigma points {FRAMEWORK_SIGMA.to_dict()}")
    print("fast s: default sigma points (Julier κ=1, spread √(L+1)); κ=3−L s: the paper's (spread √3)")
    print(f"| {'m':>5} | {'d':>1} | {'2L+1':>6} | {'naive s':>10} | {'fast s':>8} | {'speed-up':>9} | "
          f"{'fast peak MB':>12} | {'same':>5} | {'κ=3−L s':>8} | {'expected s':>10} |")
    print(f"|{'-' * 7}|{'-' * 3}|{'-' * 8}|{'-' * 12}|{'-' * 10}|{'-' * 11}|{'-' * 14}|{'-' * 7}|{'-' * 10}|{'-' * 12}|")
    for d in args.dims:
        for m in args.sizes:
            prob = fleet(m, d, seed=m * 10 + d)
            k_total = 2 * d * m + 1
            est = naive_estimate(prob)
            repeat = 5 if m <= 100 else 1
            t_fast, fast = timed(lambda: propagate_allocation(prob, cost, FRAMEWORK_SIGMA, method="fast"),
                                 repeat)
            mem = peak_mb(lambda: propagate_allocation(prob, cost, FRAMEWORK_SIGMA, method="fast"))
            if est <= args.naive_limit_s:
                t_naive, naive = timed(lambda: propagate_allocation(
                    prob, cost, FRAMEWORK_SIGMA, method="naive"), 3 if m <= 100 else 1)
                same = "yes" if np.array_equal(naive.point_assignments, fast.point_assignments) else "NO"
                naive_txt = f"{t_naive:10.3f}"
            else:
                t_naive, same = est, "-"
                naive_txt = f"{est:6.0f} est."
            t_paper, _ = timed(lambda: propagate_allocation(prob, cost, PAPER_SIGMA, method="fast"),
                               repeat)
            t_exp, _ = timed(lambda: linear_sum_assignment(expected_cost_sigma(prob, cost).mean),
                             3 if m <= 1000 else 1)
            print(f"| {m:>5} | {d} | {k_total:>6} | {naive_txt:>10} | {t_fast:8.4f} | "
                  f"{t_naive / t_fast:8.0f}× | {mem:12.1f} | {same:>5} | {t_paper:8.4f} | {t_exp:10.4f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
