"""Where the plain-Python LSAP (gcs_alloc.alloc.lsap) stops paying for itself against SciPy.

A decision at max(m, n) ≤ 24 solves about 258 assignment problems of its size (Γ0, E[c] and one
per confidence draw); above that the confidence draws go to the numba kernel and two remain.
SciPy solves each 10-30× faster but costs ~0.7 s to import once per process. This prints, per
size: the time of one solve both ways; of one whole decision (policies.solve, default config)
in a child process that never imports SciPy (hungarian() takes our solver up to
allocators.SMALL_LSAP_SIZE; the child lifts the SMALL_LSAP_WORK budget so that it keeps to it) and
in this one, which has SciPy loaded (so it takes SciPy's); and the import of scipy.optimize in a
fresh process. SMALL_LSAP_SIZE is where our solves for one decision still cost well under the
import; SMALL_LSAP_WORK (in rows × columns + 16 per solve) about the import's worth of them.

    python benchmarks/lsap.py
    python benchmarks/lsap.py --sizes 4 8 16

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gcs_alloc.alloc import Problem, Task, Vehicle, allocators, lsap, solve

ROOT = Path(__file__).resolve().parent.parent


def best_of(fn: Callable[[], object], repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def fleet(m: int, seed: int) -> Problem:
    rng = np.random.default_rng(seed)
    side = 30.0 * np.sqrt(m)
    vs = []
    for i in range(m):
        a = rng.normal(size=(2, 2)) * rng.uniform(1, 8)
        vs.append(Vehicle(id=f"v{i}", position_m=rng.uniform(0, side, 2), covariance_m2=a @ a.T))
    ts = [Task(id=f"t{j}", position_m=rng.uniform(0, side, 2)) for j in range(m)]
    return Problem.build(vs, ts)


def scipy_import_s() -> float:
    code = ("import time, numpy; t0 = time.perf_counter(); import scipy.optimize; "
            "print(time.perf_counter() - t0)")
    runs = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 check=True).stdout) for _ in range(3)]
    return min(runs)


def decision_times(sizes: list[int]) -> dict[int, float]:
    """Seconds per decision at each size, best of 3 (after one warm-up), in this process."""
    out = {}
    for n in sizes:
        prob = fleet(n, seed=n)
        solve(prob)
        out[n] = best_of(lambda: solve(prob), 3)
    return out


def decision_times_without_scipy(sizes: list[int]) -> dict[int, float]:
    small = [n for n in sizes if n <= allocators.SMALL_LSAP_SIZE]
    large = [n for n in sizes if n > allocators.SMALL_LSAP_SIZE]
    code = ("import json, sys; sys.path.insert(0, 'benchmarks'); import lsap as b; "
            "b.allocators.SMALL_LSAP_WORK = 10**15; "
            f"t = b.decision_times({small!r}); "
            "assert 'scipy.optimize' not in sys.modules, 'a small decision imported SciPy'; "
            f"t.update(b.decision_times({large!r})); "
            "print(json.dumps(t))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          check=True)
    return {int(k): v for k, v in json.loads(proc.stdout).items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 4, 8, 12, 16, 24, 32, 48])
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    t_import = scipy_import_s()
    ours_decision = decision_times_without_scipy(args.sizes)
    from scipy.optimize import linear_sum_assignment as scipy_lsap

    scipy_decision = decision_times(args.sizes)
    print(f"import scipy.optimize (fresh process, numpy loaded): {t_import:.3f} s; "
          f"SMALL_LSAP_SIZE = {allocators.SMALL_LSAP_SIZE}, "
          f"SMALL_LSAP_WORK = {allocators.SMALL_LSAP_WORK:.0e} entries")
    print("| n | one solve, ours µs | ours µs per entry (n² + 16) | one solve, scipy µs | ratio | "
          "decision without scipy ms | decision with scipy ms |")
    print("|---|---|---|---|---|---|---|")
    for n in args.sizes:
        mats = [rng.random((n, n)) * 100.0 for _ in range(max(20, 2000 // n))]
        t_ours = best_of(lambda: [lsap.linear_sum_assignment(c) for c in mats], 3) / len(mats)
        t_scipy = best_of(lambda: [scipy_lsap(c) for c in mats], 3) / len(mats)
        print(f"| {n} | {t_ours * 1e6:.1f} | {t_ours * 1e6 / (n * n + 16):.2f} | "
              f"{t_scipy * 1e6:.1f} | {t_ours / t_scipy:.0f}× | "
              f"{ours_decision[n] * 1e3:.1f} | {scipy_decision[n] * 1e3:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
