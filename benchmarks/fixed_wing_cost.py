"""Fixed-wing travel cost (issue 24): does planning with the turn-limited (Dubins) flight time
instead of the straight-line time change the assignment, and by how much flight time?

Seeded scenes of fixed-wing fleets: 3-10 aircraft at random positions and headings in a square
of side 300 m, 1 km or 3 km, turning radius r 40, 95 or 150 m (the whole fleet; a 15-25 m/s
cruise speed each), as many to twice as many tasks as aircraft, uniform in the square. For each
scene the optimal assignment (scipy's linear_sum_assignment, every aircraft one task) under

- the straight-line time (``TravelTimeCost``, what the daemon plans with today),
- the turn-penalty approximation (``TurningTimeCost(method="turn_penalty")``),
- the exact shortest turn-limited path (``TurningTimeCost``),

and each plan's *true* (exact Dubins) total flight time against the exact plan's. Then the
approximation's error per pair, a third-party check of the exact length against Andrew Walker's
Dubins library (fixed final heading, minimised over a dense set of headings) when it can be
loaded, and the CPU cost of one evaluation on a Monte Carlo batch.

    python benchmarks/fixed_wing_cost.py                 # 300 scenes per cell (about a minute)
    python benchmarks/fixed_wing_cost.py --quick         # 30 per cell, fewer checks (< 20 s)
    python benchmarks/fixed_wing_cost.py --dubins-lib /tmp/libdubins.so   # the C library by ctypes

``pip install dubins`` (1.0.1) does not build on Python 3.11 (its shipped Cython output includes
``longintrepr.h``); its C core (``dubins/src/dubins.c`` in the sdist) compiles on its own:
``gcc -O2 -shared -fPIC -Idubins/include dubins/src/dubins.c -o libdubins.so -lm``.

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import ctypes
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from gcs_alloc.alloc import Problem, Task, Vehicle, solve
from gcs_alloc.alloc.costs import CostModel, TravelTimeCost
from gcs_alloc.alloc.expected import expected_cost_monte_carlo, expected_cost_sigma
from gcs_alloc.alloc.policies import POLICIES
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.alloc.turning import TurningTimeCost, turn_penalty_length_m, turning_path_length_m

SIDES_M = (300.0, 1000.0, 3000.0)
RADII_M = (40.0, 95.0, 150.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class Scene:
    vehicles_m: FloatArray  # (m, 2)
    tasks_m: FloatArray  # (n, 2)
    heading_rad: FloatArray
    radius_m: FloatArray
    speed_m_s: FloatArray


def scene(rng: np.random.Generator, side_m: float, radius_m: float) -> Scene:
    m = int(rng.integers(3, 11))
    n = int(rng.integers(m, 2 * m + 1))
    return Scene(vehicles_m=rng.uniform(0.0, side_m, (m, 2)),
                 tasks_m=rng.uniform(0.0, side_m, (n, 2)),
                 heading_rad=rng.uniform(-np.pi, np.pi, m),
                 radius_m=np.full(m, radius_m),
                 speed_m_s=rng.uniform(15.0, 25.0, m))


@dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    differs: bool  # the straight-line plan is not the exact plan
    excess_pct: float  # true total time of the straight-line plan over the exact plan's, %
    excess_s: float
    underestimate_pct: float  # the straight-line plan's own estimate below its true time, %
    penalty_differs: bool
    penalty_excess_pct: float


def _plan(cost: FloatArray) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = linear_sum_assignment(cost)
    return rows, cols


def evaluate(s: Scene) -> Outcome:
    exact = TurningTimeCost(s.heading_rad, s.radius_m, s.speed_m_s)
    penalty = TurningTimeCost(s.heading_rad, s.radius_m, s.speed_m_s, method="turn_penalty")
    straight = TravelTimeCost(s.speed_m_s)
    c_true = exact(s.vehicles_m, s.tasks_m)
    c_line = straight(s.vehicles_m, s.tasks_m)
    c_pen = penalty(s.vehicles_m, s.tasks_m)
    best = _plan(c_true)
    line = _plan(c_line)
    pen = _plan(c_pen)
    t_best = float(c_true[best].sum())
    t_line = float(c_true[line].sum())
    t_pen = float(c_true[pen].sum())
    return Outcome(differs=not np.array_equal(line[1], best[1]),
                   excess_pct=100.0 * (t_line - t_best) / t_best,
                   excess_s=t_line - t_best,
                   underestimate_pct=100.0 * (t_line - float(c_line[line].sum())) / t_line,
                   penalty_differs=not np.array_equal(pen[1], best[1]),
                   penalty_excess_pct=100.0 * (t_pen - t_best) / t_best)


def plans_table(per_cell: int, seed: int) -> None:
    print(f"## Plans: straight-line time vs exact turn-limited time ({per_cell} scenes per cell; "
          "3-10 aircraft, m to 2m tasks)")
    print("excess = the plan's true (exact) total flight time over the exact plan's; "
          "under = the straight-line plan's own estimate below its true time")
    print()
    print(f"| {'side m':>6} | {'r m':>4} | {'differs':>7} | {'excess mean':>11} | {'p95':>6} | "
          f"{'worst':>6} | {'mean s':>6} | {'under':>6} | {'penalty differs':>15} | "
          f"{'penalty excess mean':>19} | {'worst':>6} |")
    print("|" + "|".join("-" * (w + 2) for w in (6, 4, 7, 11, 6, 6, 6, 6, 15, 19, 6)) + "|")
    for i, side in enumerate(SIDES_M):
        for j, radius in enumerate(RADII_M):
            rng = np.random.default_rng([seed, i, j])
            out = [evaluate(scene(rng, side, radius)) for _ in range(per_cell)]
            ex = np.array([o.excess_pct for o in out])
            pex = np.array([o.penalty_excess_pct for o in out])
            print(f"| {side:6.0f} | {radius:4.0f} | {np.mean([o.differs for o in out]):7.0%} | "
                  f"{ex.mean():10.2f}% | {np.percentile(ex, 95):5.1f}% | {ex.max():5.1f}% | "
                  f"{np.mean([o.excess_s for o in out]):6.1f} | "
                  f"{np.mean([o.underestimate_pct for o in out]):5.1f}% | "
                  f"{np.mean([o.penalty_differs for o in out]):15.0%} | "
                  f"{pex.mean():18.2f}% | {pex.max():5.1f}% |")
    print()


def approximation_table(pairs: int, seed: int) -> None:
    print(f"## The turn-penalty approximation D + r(α − sin α) against the exact length "
          f"({pairs} random pairs per row; r 40-150 m, aircraft and point uniform in the square)")
    print()
    print(f"| {'side m':>6} | {'mean rel err':>12} | {'p95':>6} | {'max':>7} | {'max abs m':>9} | "
          f"{'pairs inside a circle':>21} | {'approx > exact':>14} |")
    print("|" + "|".join("-" * (w + 2) for w in (6, 12, 6, 7, 9, 21, 14)) + "|")
    rng = np.random.default_rng([seed, 99])
    for side in SIDES_M:
        p = rng.uniform(0.0, side, (2, pairs))
        q = rng.uniform(0.0, side, (2, pairs))
        psi = rng.uniform(-np.pi, np.pi, pairs)
        r = rng.uniform(40.0, 150.0, pairs)
        de, dn = q[0] - p[0], q[1] - p[1]
        exact = turning_path_length_m(de, dn, psi, r)
        approx = turn_penalty_length_m(de, dn, psi, r)
        keep = exact > 0
        rel = (exact - approx)[keep] / exact[keep]
        left = np.hypot(de + r * np.sin(psi), dn - r * np.cos(psi))
        right = np.hypot(de - r * np.sin(psi), dn + r * np.cos(psi))
        inside = np.mean(np.minimum(left, right) < r)
        print(f"| {side:6.0f} | {100 * rel.mean():11.2f}% | {100 * np.percentile(rel, 95):5.1f}% | "
              f"{100 * rel.max():6.1f}% | {np.max(exact - approx):9.1f} | {inside:21.1%} | "
              f"{int(np.sum(approx > exact + 1e-9)):14d} |")
    print("(rel err = (exact − approx) / exact; 'approx > exact' counts pairs where the "
          "approximation is longer by more than 1e-9 m)")
    print()


class _Path(ctypes.Structure):
    _fields_ = [("qi", ctypes.c_double * 3), ("param", ctypes.c_double * 3),
                ("rho", ctypes.c_double), ("type", ctypes.c_int)]


def _walker(lib_path: str | None) -> tuple[str, Callable[[float, float, float, float, float], float]] | None:
    """A full-Dubins length function (x, y, psi0, r, psi1) from the dubins package or its C
    library; None when neither loads."""
    try:
        import dubins  # type: ignore[import-not-found]

        def by_package(x: float, y: float, psi0: float, r: float, psi1: float) -> float:
            return float(dubins.shortest_path((0.0, 0.0, psi0), (x, y, psi1), r).path_length())
        return "the dubins package", by_package
    except ImportError:
        pass
    if lib_path is None:
        return None
    lib = ctypes.CDLL(lib_path)
    lib.dubins_path_length.restype = ctypes.c_double
    d3 = ctypes.c_double * 3
    path = _Path()

    def by_lib(x: float, y: float, psi0: float, r: float, psi1: float) -> float:
        rc = lib.dubins_shortest_path(ctypes.byref(path), d3(0.0, 0.0, psi0), d3(x, y, psi1),
                                      ctypes.c_double(r))
        return float(lib.dubins_path_length(ctypes.byref(path))) if rc == 0 else float("inf")
    return f"Walker's C library ({lib_path})", by_lib


def third_party_check(checks: int, headings: int, seed: int, lib_path: str | None) -> None:
    print("## Third-party check: min over the arrival heading of a full-Dubins library")
    found = _walker(lib_path)
    if found is None:
        print("skipped: neither `import dubins` nor --dubins-lib loads (see the module docstring)")
        print()
        return
    name, full = found
    rng = np.random.default_rng([seed, 7])
    grid = np.linspace(0.0, 2.0 * np.pi, headings, endpoint=False)
    g = (np.sqrt(5.0) - 1.0) / 2.0
    diffs = []
    for _ in range(checks):
        r = float(rng.uniform(20.0, 150.0))
        psi = float(rng.uniform(-np.pi, np.pi))
        spread = float(rng.choice([0.5, 1.0, 2.0, 4.0, 10.0])) * r
        x, y = (float(v) for v in rng.uniform(-spread, spread, 2))
        vals = [full(x, y, psi, r, h) for h in grid]
        k = int(np.argmin(vals))
        lo, hi = grid[k] - 2 * np.pi / headings, grid[k] + 2 * np.pi / headings
        ref = vals[k]
        for _ in range(50):  # golden section about the best heading of the grid
            c, d = hi - g * (hi - lo), lo + g * (hi - lo)
            fc, fd = full(x, y, psi, r, c), full(x, y, psi, r, d)
            ref = min(ref, fc, fd)
            hi, lo = (d, lo) if fc < fd else (hi, c)
        diffs.append(float(turning_path_length_m(x, y, psi, r)) - ref)
    dd = np.array(diffs)
    print(f"{name}: {checks} random poses (r 20-150 m, points within 0.5-10 r, "
          f"{headings} headings + golden section): ours − theirs max {dd.max():.3g} m, "
          f"min {dd.min():.3g} m, max |.| {np.abs(dd).max():.3g} m")
    print()


def uncertainty_table(per_row: int, samples: int, seed: int) -> None:
    """E[c_ij] by the pair sigma points (the ``expected`` policy's) against Monte Carlo, for
    the turn-limited and the straight model, and the plan each gives: the exact cost is
    discontinuous on the front of the turning circles, which sigma points may straddle."""
    print(f"## Under position uncertainty: E[c] by sigma points vs Monte Carlo ({samples} draws), "
          f"{per_row} scenes per row (1 km square, 3-10 aircraft, m to 2m tasks)")
    print("pairs 'near': the task within 2r of the aircraft; err = |sigma − MC| / MC; "
          "plan excess = MC-expected time of the sigma-point plan over the MC-expected optimum")
    print()
    print(f"| {'r m':>4} | {'σ m':>6} | {'model':<8} | {'err far mean':>12} | {'err near mean':>13} | "
          f"{'near max':>8} | {'plans differ':>12} | {'excess mean':>11} | {'worst':>6} |")
    print("|" + "|".join("-" * (w + 2) for w in (4, 6, 8, 12, 13, 8, 12, 11, 6)) + "|")
    for i, (radius, sigma) in enumerate(((40.0, 5.0), (95.0, 5.0), (95.0, 20.0), (150.0, 20.0))):
        rows: dict[str, list[tuple[FloatArray, FloatArray, bool, float]]] = {"turning": [],
                                                                               "straight": []}
        near_all = []
        for k in range(per_row):
            rng = np.random.default_rng([seed, 11, i, k])
            sc = scene(rng, 1000.0, radius)
            sig = sigma * np.asarray(rng.uniform(0.5, 1.0, sc.vehicles_m.shape[0]), dtype=np.float64)
            problem = Problem.build(
                [Vehicle(id=f"v{j}", position_m=p, covariance_m2=np.eye(2) * sg**2,
                         speed_m_s=float(sp))
                 for j, (p, sg, sp) in enumerate(zip(sc.vehicles_m, sig, sc.speed_m_s))],
                [Task(id=f"t{j}", position_m=p) for j, p in enumerate(sc.tasks_m)])
            d = np.linalg.norm(sc.vehicles_m[:, None, :] - sc.tasks_m[None, :, :], axis=-1)
            near_all.append(d < 2.0 * radius)
            models: dict[str, CostModel] = {
                "turning": TurningTimeCost(sc.heading_rad, sc.radius_m, sc.speed_m_s),
                "straight": TravelTimeCost(sc.speed_m_s)}
            for name, model in models.items():
                ut = expected_cost_sigma(problem, model).mean
                mc = expected_cost_monte_carlo(problem, model, samples,
                                               np.random.default_rng([seed, 12, i, k])).mean
                p_ut, p_mc = _plan(ut), _plan(mc)
                excess = 100.0 * (mc[p_ut].sum() - mc[p_mc].sum()) / mc[p_mc].sum()
                rows[name].append((ut, mc, not np.array_equal(p_ut[1], p_mc[1]), float(excess)))
        near = np.concatenate([a.ravel() for a in near_all])
        for name, got in rows.items():
            err = np.concatenate([(np.abs(ut - mc) / mc).ravel() for ut, mc, _, _ in got])
            ex = np.array([e for *_, e in got])
            e_near = err[near]
            near_mean = f"{100 * e_near.mean():12.2f}%" if e_near.size else f"{'-':>13}"
            near_max = f"{100 * e_near.max():7.1f}%" if e_near.size else f"{'-':>8}"
            print(f"| {radius:4.0f} | {sigma:6.0f} | {name:<8} | {100 * err[~near].mean():11.3f}% | "
                  f"{near_mean} | {near_max} | "
                  f"{np.mean([dd for _, _, dd, _ in got]):12.0%} | {ex.mean():10.3f}% | "
                  f"{ex.max():5.2f}% |")
    print("(σ: each aircraft's 1-sigma position error is drawn in [σ/2, σ], isotropic; the heading "
          "is taken as known)")
    print()


def core_smoke(seed: int) -> None:
    """Every policy of the core runs with the model (shapes and the unit the core expects)."""
    rng = np.random.default_rng([seed, 13])
    sc = scene(rng, 1000.0, 95.0)
    problem = Problem.build(
        [Vehicle(id=f"v{j}", position_m=np.append(p, 100.0), covariance_m2=np.eye(3) * 25.0)
         for j, p in enumerate(sc.vehicles_m)],
        [Task(id=f"t{j}", position_m=np.append(p, 50.0), covariance_m2=np.eye(3) * 4.0)
         for j, p in enumerate(sc.tasks_m)])
    cost = TurningTimeCost(sc.heading_rad, sc.radius_m, sc.speed_m_s)
    done = []
    for policy in POLICIES:
        decision = solve(problem, policy, cost=cost)
        done.append(f"{policy} ({sum(1 for a in decision.assignment.values() if a)} assigned)")
    print(f"## The core's policies with TurningTimeCost on a 3-D problem with uncertain tasks "
          f"({problem.m} aircraft, {problem.n} tasks): " + ", ".join(done))
    print()


def cpu_table(draws: int, m: int, n: int, repeats: int, seed: int) -> None:
    print(f"## CPU: one evaluation on {draws} draws × {m} vehicles × {n} tasks "
          f"(median of {repeats}, this machine)")
    print()
    print(f"| {'model':<34} | {'d':>1} | {'min ms':>7} | {'median ms':>9} | "
          f"{'× travel_time (min)':>19} |")
    print("|" + "|".join("-" * (w + 2) for w in (34, 1, 7, 9, 19)) + "|")
    rng = np.random.default_rng([seed, 3])
    heading = rng.uniform(-np.pi, np.pi, m)
    radius = rng.uniform(40.0, 150.0, m)
    speed = rng.uniform(15.0, 25.0, m)
    models: list[tuple[str, CostModel]] = [
        ("TravelTimeCost", TravelTimeCost(speed)),
        ("TurningTimeCost exact", TurningTimeCost(heading, radius, speed)),
        ("TurningTimeCost turn_penalty",
         TurningTimeCost(heading, radius, speed, method="turn_penalty"))]
    for d in (2, 3):
        v = rng.uniform(0.0, 1000.0, (draws, m, d))
        t = rng.uniform(0.0, 1000.0, (n, d))
        times: list[list[float]] = [[] for _ in models]
        for _ in range(repeats):  # interleaved: the other jobs on the machine hit all alike
            for k, (_, model) in enumerate(models):
                t0 = time.perf_counter()
                model(v, t)
                times[k].append(time.perf_counter() - t0)
        base = min(times[0])
        for (label, _), ts in zip(models, times):
            print(f"| {label:<34} | {d} | {1e3 * min(ts):7.3f} | {1e3 * float(np.median(ts)):9.3f} | "
                  f"{min(ts) / base:19.1f} |")
    print()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a smoke run (< 20 s)")
    ap.add_argument("--seeds", type=int, default=None,
                    help="scenes per (side, r) cell (default 300, quick 30); a tenth of it "
                         "per row of the uncertainty table")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--pairs", type=int, default=None,
                    help="random pairs per row of the approximation table (default 200000)")
    ap.add_argument("--dubins-lib", default=None,
                    help="a compiled libdubins.so for the third-party check, when the dubins "
                         "package is not importable")
    ap.add_argument("--checks", type=int, default=None,
                    help="poses of the third-party check (default 300, quick 40)")
    ap.add_argument("--repeats", type=int, default=None, help="timing repeats (default 50)")
    args = ap.parse_args(argv)
    per_cell = args.seeds or (30 if args.quick else 300)
    pairs = args.pairs or (20_000 if args.quick else 200_000)
    checks = args.checks or (40 if args.quick else 300)
    repeats = args.repeats or (10 if args.quick else 50)
    per_unc = max(1, per_cell // 10)
    plans_table(per_cell, args.seed)
    approximation_table(pairs, args.seed)
    third_party_check(checks, 360 if args.quick else 720, args.seed, args.dubins_lib)
    uncertainty_table(per_unc, 500 if args.quick else 4000, args.seed)
    core_smoke(args.seed)
    cpu_table(256, 10, 20, repeats, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
