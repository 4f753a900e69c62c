"""The paper's framework and the calibrated decision at fleet scale; `gcs-alloc solve` end to end.

For m vehicles and m tasks (2-D and 3-D, random positions at constant density, random full 2×2 /
3×3 covariances), times the 2L+1-point framework both ways, checks they agree, and reports peak
memory (tracemalloc, which sees numpy's buffers), the `expected` policy's E[c] and assignment, and
the whole calibrated decision (``policies.solve`` at its defaults: E[c], the plan and its
confidence from 128 Latin-hypercube draws; no framework). The naive loop runs in full only where it takes under a
minute; above that its time is extrapolated from a sample of sigma points and marked "est.".

Then ``gcs-alloc solve`` as a script runs it, one process per run (``python -m
gcs_alloc.cli.main``), on the paper's scenario 2 (m = 4) and on 2-D fleets of the sizes given,
with and without ``--matrices``: the process's CPU time (user + sys) and wall time, its peak RSS
(both from /usr/bin/time), and the bytes it printed; first run and best of the rest.

    python benchmarks/scale.py             # m = 10, 100, 300, 1000, 2000; processes at 4, 100, 1000
    python benchmarks/scale.py --sizes 10 100 --process-sizes 4 100

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from gcs_alloc.alloc import Problem, Task, Vehicle, solve
from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.expected import expected_cost_sigma
from gcs_alloc.alloc.framework import cost_at, propagate_allocation
from gcs_alloc.alloc.policies import FRAMEWORK_SIGMA, PAPER_SIGMA
from gcs_alloc.alloc.sigma import stacked_sigma_points

ROOT = Path(__file__).resolve().parent.parent
#: GNU time, for a child's CPU time and peak RSS.
TIME = "/usr/bin/time"


def fleet_scenario(m: int, d: int, seed: int) -> dict[str, list[dict[str, object]]]:
    """m vehicles and m tasks as ``gcs-alloc solve`` reads them (JSON-ready)."""
    rng = np.random.default_rng(seed)
    side = 30.0 * np.sqrt(m)  # about one vehicle per 900 m²
    vs = []
    for i in range(m):
        a = rng.normal(size=(d, d)) * rng.uniform(1, 8)
        vs.append({"id": f"v{i}", "position_m": (rng.uniform(0, side, d) * ([1, 1, 0.05][:d])).tolist(),
                   "covariance_m2": (a @ a.T).tolist()})
    ts = [{"id": f"t{j}", "position_m": (rng.uniform(0, side, d) * ([1, 1, 0.05][:d])).tolist()}
          for j in range(m)]
    return {"vehicles": vs, "tasks": ts}


def fleet(m: int, d: int, seed: int) -> Problem:
    sc = fleet_scenario(m, d, seed)
    return Problem.build(
        [Vehicle(id=str(v["id"]), position_m=v["position_m"], covariance_m2=v["covariance_m2"])
         for v in sc["vehicles"]],
        [Task(id=str(t["id"]), position_m=t["position_m"]) for t in sc["tasks"]])


#: The paper's scenario 2 (four drones, four tasks), the m = 4 of the process table.
PAPER_SCENARIO_2 = {
    "vehicles": [{"id": f"D{i + 1}", "position_m": p, "covariance_m2": [[1.25, 0.0], [0.0, 1.25]]}
                 for i, p in enumerate([[1, 5], [2, 2], [9, 9], [8, 4]])],
    "tasks": [{"id": f"T{j + 1}", "position_m": p}
              for j, p in enumerate([[5, 5], [2.5, 10], [10, 5], [5, 3]])],
}


def solve_process(scenario: Path, matrices: bool, out_dir: Path) -> tuple[float, float, float, int]:
    """One ``gcs-alloc solve`` process: (user + sys s, wall s, peak RSS MB, bytes printed).

    Measured by /usr/bin/time: a child forked from this process (which has SciPy and numba
    loaded) would report this process's RSS as its own peak, since ru_maxrss survives exec.
    """
    cmd = [sys.executable, "-m", "gcs_alloc.cli.main", "solve", "--input", str(scenario)]
    if matrices:
        cmd.append("--matrices")
    out_path, err_path, usage_path = out_dir / "out.jsonl", out_dir / "err.txt", out_dir / "time"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with out_path.open("wb") as out, err_path.open("wb") as err:
        t0 = time.perf_counter()
        proc = subprocess.run([TIME, "-f", "%U %S %M", "-o", str(usage_path), *cmd], cwd=ROOT,
                              stdout=out, stderr=err, env=env)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: "
                           f"{err_path.read_text(errors='replace')[-500:]}")
    user_s, sys_s, max_rss_kib = usage_path.read_text().split()[-3:]
    return (float(user_s) + float(sys_s), wall, float(max_rss_kib) / 1024,
            out_path.stat().st_size)


def process_table(sizes: list[int], runs: int) -> None:
    print()
    if not Path(TIME).exists():
        print(f"(no {TIME}: the process table is skipped)")
        return
    print(f"`gcs-alloc solve` as a process (python -m gcs_alloc.cli.main), first run / best of "
          f"{runs}; m = 4 is the paper's scenario 2, the others 2-D fleets as above")
    print(f"| {'m':>5} | {'--matrices':>10} | {'CPU s (user+sys)':>16} | {'wall s':>13} | "
          f"{'peak RSS MB':>13} | {'printed':>10} |")
    print(f"|{'-' * 7}|{'-' * 12}|{'-' * 18}|{'-' * 15}|{'-' * 15}|{'-' * 12}|")
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = Path(tmp)
        for m in sizes:
            scenario = tmp_dir / f"fleet-{m}.json"
            doc = PAPER_SCENARIO_2 if m == 4 else fleet_scenario(m, 2, seed=m * 10 + 2)
            scenario.write_text(json.dumps(doc))
            for matrices in (False, True):
                figures = [solve_process(scenario, matrices, tmp_dir) for _ in range(runs)]
                first, rest = figures[0], figures[1:] or figures
                cpu = min(f[0] for f in rest)
                wall = min(f[1] for f in rest)
                rss = min(f[2] for f in rest)
                size = figures[0][3]
                printed = f"{size / 1e6:.1f} MB" if size >= 1e6 else f"{size / 1e3:.1f} kB"
                print(f"| {m:>5} | {'yes' if matrices else 'no':>10} | "
                      f"{first[0]:>6.2f} / {cpu:<7.2f} | {first[1]:>5.2f} / {wall:<5.2f} | "
                      f"{first[2]:>5.0f} / {rss:<5.0f} | {printed:>10} |", flush=True)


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
    ap.add_argument("--process-sizes", type=int, nargs="*", default=[4, 100, 1000],
                    help="m of the `gcs-alloc solve` processes (none: skip them)")
    ap.add_argument("--process-runs", type=int, default=3)
    args = ap.parse_args(argv)
    cost = DistanceCost()
    # Compile the kernels once, outside the timings (the confidence kernel from m > 24).
    propagate_allocation(fleet(4, 2, 0), cost, FRAMEWORK_SIGMA, method="fast")
    solve(fleet(30, 2, 0))

    print(f"machine: {os.cpu_count()} cores; framework sigma points {FRAMEWORK_SIGMA.to_dict()}")
    print("fast s: default sigma points (Julier κ=1, spread √(L+1)); κ=3−L s: the paper's (spread √3)")
    print("expected s: E[c] by pairwise sigma points and its assignment; decision s: policies.solve "
          "at its defaults (E[c], the plan, its calibrated confidence; no framework)")
    print("dec/fast: the decision in units of the framework's time in the same run, less tied "
          "to how fast the machine is at the moment (issue 13's budgets: 20 ms / 3.6 ms = 5.6× "
          "at m = 100, 1 s / 0.69 s = 1.45× at m = 1000)")
    print(f"| {'m':>5} | {'d':>1} | {'2L+1':>6} | {'naive s':>10} | {'fast s':>8} | {'speed-up':>9} | "
          f"{'fast peak MB':>12} | {'same':>5} | {'κ=3−L s':>8} | {'expected s':>10} | "
          f"{'decision s':>10} | {'dec/fast':>8} |")
    print(f"|{'-' * 7}|{'-' * 3}|{'-' * 8}|{'-' * 12}|{'-' * 10}|{'-' * 11}|{'-' * 14}|{'-' * 7}|"
          f"{'-' * 10}|{'-' * 12}|{'-' * 12}|{'-' * 10}|")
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
            # Best of 3 at m = 300-1000 as well: one run there varied by ±20% on a shared VM.
            t_dec, _ = timed(lambda: solve(prob), repeat if m <= 100 else 3 if m <= 1000 else 1)
            print(f"| {m:>5} | {d} | {k_total:>6} | {naive_txt:>10} | {t_fast:8.4f} | "
                  f"{t_naive / t_fast:8.0f}× | {mem:12.1f} | {same:>5} | {t_paper:8.4f} | {t_exp:10.4f} | "
                  f"{t_dec:10.4f} | {t_dec / t_fast:7.2f}× |", flush=True)
    if args.process_sizes:
        process_table(args.process_sizes, max(1, args.process_runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
