"""Routes: one task at a time against routes planned whole; PyVRP against OR-Tools against the
exact optimum, for both objectives (minimum total cost, and makespan: the latest vehicle's
expected finish); and the daemon's PyVRP iteration budget (issue 21). Seeded families of vehicles
and tasks at constant density (tasks uniform in a square of side 60·√n m, vehicles inside it,
σ 2-5 m per vehicle, a third of the tasks uncertain by 2 m), open routes (a vehicle ends at its
last task) as the daemon flies them, distance cost.

1. Yardstick (≤ 3 vehicles × 8 tasks): each solver's gap to the exact optimum of each objective
   (Held-Karp + the best split; tests/unit/test_routes.py checks it against brute force), and
   one-at-a-time's.
2. The daemon's budget: PyVRP for a fixed number of iterations (a count replays bit for bit, a
   time does not) on every family, the whole re-plan timed (leg costs + the solver), against the
   best plan known; then the budget the daemon derives from the instance's size
   (``gcs_alloc.supervisor.routing.pyvrp_iterations``), timed through ``decide_routes`` itself.
3. Both objectives at scale (2-100 vehicles × 5-1000 tasks): for each family, one task at a
   time, PyVRP at the daemon's budget (its makespan by bisection on a cap on every route) and
   OR-Tools given the same time (its makespan through the global span cost); each plan's total
   and makespan against the best known of that objective (the exact optimum up to 8 tasks; beyond,
   the best of every run here and a long run of each solver).

    python benchmarks/routes.py                 # everything (about 15 minutes on 2 cores)
    python benchmarks/routes.py --quick         # fewer seeds, no 50 × 500 or 100 × 1000
    python benchmarks/routes.py --part budget   # only part 2 (also: yardstick, objectives)

Times are medians over the seeds (and repeats, ``--repeats``). Prints figures; asserts nothing
about time.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gcs_alloc.routes import (
    LegCosts,
    Objective,
    RoutePlan,
    RouteTask,
    RouteVehicle,
    chain_one_at_a_time,
    leg_costs,
    solve_exact,
    solve_ortools,
    solve_pyvrp,
)
from gcs_alloc.supervisor.engine import TaskSpec, VehicleInput
from gcs_alloc.supervisor.routing import RouteInput, decide_routes, pyvrp_iterations

FAMILIES = [(2, 5), (3, 12), (5, 20), (5, 40), (10, 50), (20, 100), (20, 200), (50, 500),
            (100, 1000)]
QUICK = [(2, 5), (3, 12), (5, 40), (20, 100), (20, 200)]
#: The issue's re-plan budgets on 2 cores, s.
BUDGETS = {(20, 100): 0.2, (100, 1000): 2.0}


def instance(m: int, n: int, seed: int) -> tuple[list[RouteVehicle], list[RouteTask]]:
    rng = np.random.default_rng(seed)
    side = 60.0 * np.sqrt(n)
    vs = [RouteVehicle(id=f"v{i}", position_m=rng.uniform(0, side, 2),
                       covariance_m2=np.eye(2) * rng.uniform(2, 5) ** 2) for i in range(m)]
    ts = [RouteTask(id=f"t{j}", position_m=rng.uniform(0, side, 2),
                    covariance_m2=np.eye(2) * 4.0 if j % 3 == 0 else None) for j in range(n)]
    return vs, ts


def route_input(m: int, n: int, seed: int) -> RouteInput:
    """The same instance as the daemon's decision receives it (3-D ENU, horizontal cost)."""
    vs, ts = instance(m, n, seed)
    z = np.zeros(1)
    return RouteInput(
        vehicles=tuple(VehicleInput(sysid=i + 1, mean_enu_m=np.concatenate([v.position_m, z]),
                                    cov_enu_m2=np.pad(v.covariance_m2, (0, 1)),
                                    covariance_source="bench") for i, v in enumerate(vs)),
        tasks=tuple(TaskSpec(id=t.id, name=t.id, enu_m=np.concatenate([t.position_m, z]),
                             cov_enu_m2=None if t.covariance_m2 is None
                             else np.pad(t.covariance_m2, (0, 1))) for t in ts))


def first(objective: Objective) -> str:
    """OR-Tools' first solution strategy: its default (the cheapest arc) for the total; for the
    makespan the best of five tried at 20 × 100 (cheapest arc, savings, Christofides, parallel
    and local cheapest insertion, 0.5 and 2 s, 2 seeds: the cheapest arc left the makespan 13-19×
    PyVRP's bisection, savings the same, Christofides found no plan, parallel cheapest insertion
    3×, local cheapest insertion 2×)."""
    return "PATH_CHEAPEST_ARC" if objective is Objective.TOTAL else "LOCAL_CHEAPEST_INSERTION"


def _ortools(legs: LegCosts, objective: Objective, stop_s: float) -> RoutePlan | None:
    """OR-Tools' plan, or None when it found none in its time (its makespan's first solution
    at 100 × 1000)."""
    from gcs_alloc.errors import InputError

    try:
        return solve_ortools(legs, objective, stop_s=stop_s, first_solution=first(objective))
    except InputError:
        return None


def value(plan: RoutePlan, objective: Objective) -> float:
    return plan.total_cost if objective is Objective.TOTAL else plan.makespan


def timed(f: Callable[[], Any], repeats: int) -> tuple[Any, float, float]:
    """The result, and the median wall and CPU time of ``repeats`` calls (the result of the
    last). CPU time (this process's) is what the call would take on an idle core: the machine
    is shared, and its wall time is longer when others run."""
    wall, cpu, got = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        got = f()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return got, float(np.median(wall)), float(np.median(cpu))


def _seeds(n: int, seeds: int) -> int:
    """Fewer seeds for the largest families (500 tasks and more: 3)."""
    return min(seeds, 3) if n >= 500 else seeds


def pct(v: Sequence[float]) -> str:
    return f"{100 * np.mean(v):.2f} % / {100 * np.max(v):.2f} %" if len(v) else "-"


# --- 1. the yardstick ---------------------------------------------------------------------------

def yardstick(seeds: int, budget_s: float) -> None:
    print(f"\n## 1. Yardstick: gap to the exact optimum ({seeds} seeds; PyVRP at the daemon's "
          f"budget, OR-Tools {budget_s:g} s)\n")
    print("| vehicles × tasks | objective | PyVRP mean / max | OR-Tools mean / max | "
          "one at a time mean / max | exact s |")
    print("|---|---|---|---|---|---|")
    for m, n in ((2, 5), (3, 6), (3, 8)):
        its = pyvrp_iterations(m, n)
        for objective in (Objective.TOTAL, Objective.MAKESPAN):
            gaps: dict[str, list[float]] = {"pyvrp": [], "ortools": [], "chain": []}
            exact_s = []
            for seed in range(seeds):
                legs = leg_costs(*instance(m, n, seed))
                best, s, _ = timed(lambda legs=legs, o=objective: solve_exact(legs, o), 1)
                exact_s.append(s)
                ref = value(best, objective)
                for name, plan in (
                        ("pyvrp", solve_pyvrp(legs, objective, iterations=its, seed=0)),
                        ("ortools", solve_ortools(legs, objective, stop_s=budget_s,
                                                  first_solution=first(objective))),
                        ("chain", chain_one_at_a_time(legs))):
                    gaps[name].append(value(plan, objective) / ref - 1.0)
            print(f"| {m} × {n} | {objective.value} | {pct(gaps['pyvrp'])} | "
                  f"{pct(gaps['ortools'])} | {pct(gaps['chain'])} | {np.median(exact_s):.3f} |")


# --- 2. the daemon's iteration budget -----------------------------------------------------------

_KNOWN: dict[tuple[int, int, int, Objective], float] = {}


def long_s(n: int) -> float:
    """The long run of each solver for the best known: n / 50 s, 1 to 5 s."""
    return float(np.clip(n / 50, 1.0, 5.0))


def best_known(legs: LegCosts, objective: Objective, seed: int) -> float:
    """The exact optimum (≤ 8 tasks), or the best of a long run of each solver (kept: parts 2
    and 3 share it)."""
    key = (legs.m, legs.n, seed, objective)
    if key not in _KNOWN:
        if legs.n <= 8:
            _KNOWN[key] = value(solve_exact(legs, objective), objective)
        else:
            s = long_s(legs.n)
            o = _ortools(legs, objective, s)
            _KNOWN[key] = min(
                value(solve_pyvrp(legs, objective, stop_s=s, seed=seed + 1000), objective),
                np.inf if o is None else value(o, objective))
    return _KNOWN[key]


def budget(families: list[tuple[int, int]], counts: list[int], seeds: int, repeats: int) -> None:
    print(f"\n## 2. The daemon's budget: PyVRP iterations, total cost ({seeds} seeds, 3 from 500 "
          f"tasks)\n\nThe plan's total against the best known, mean / max:\n")
    print("| vehicles × tasks | " + " | ".join(f"{c} it" for c in counts) + " |")
    print("|---|" + "---|" * len(counts))
    times, derived = [], []
    for m, n in families:
        ratio: dict[int, list[float]] = {c: [] for c in counts}
        cpu: dict[int, list[float]] = {c: [] for c in counts}
        wall: dict[int, list[float]] = {c: [] for c in counts}
        auto = pyvrp_iterations(m, n)
        legs_cpu, auto_r, decide_cpu, decide_wall = [], [], [], []
        for seed in range(_seeds(n, seeds)):
            vs, ts = instance(m, n, seed)
            legs, lw, lc = timed(lambda vs=vs, ts=ts: leg_costs(vs, ts), repeats)
            legs_cpu.append(lc)
            plans = {}
            for c in sorted({*counts, auto}):
                plans[c], w, u = timed(
                    lambda legs=legs, c=c: solve_pyvrp(legs, iterations=c, seed=0), repeats)
                if c in counts:
                    wall[c].append(lw + w)
                    cpu[c].append(lc + u)
            ref = min(best_known(legs, Objective.TOTAL, seed),
                      *(p.total_cost for p in plans.values()))
            for c in counts:
                ratio[c].append(plans[c].total_cost / ref)
            auto_r.append(plans[auto].total_cost / ref)
            inp = route_input(m, n, seed)
            _, w, u = timed(lambda inp=inp: decide_routes(inp), repeats)
            decide_wall.append(w)
            decide_cpu.append(u)
        print(f"| {m} × {n} | " + " | ".join(
            f"{np.mean(ratio[c]):.4f} / {np.max(ratio[c]):.4f}" for c in counts) + " |",
            flush=True)
        times.append(f"| {m} × {n} | {np.median(legs_cpu):.3f} | " + " | ".join(
            f"{np.median(cpu[c]):.3f} ({np.median(wall[c]):.3f})" for c in counts) + " |")
        limit = BUDGETS.get((m, n))
        derived.append(f"| {m} × {n} | {auto} | {np.mean(auto_r):.4f} / {np.max(auto_r):.4f} | "
                       f"{np.median(decide_cpu):.3f} ({np.median(decide_wall):.3f}) | "
                       f"{'-' if limit is None else f'{limit:g}'} |")
    print(f"\nThe re-plan (leg costs + PyVRP), median over seeds × {repeats} repeats: CPU s "
          f"(wall s):\n")
    print("| vehicles × tasks | legs CPU s | " + " | ".join(f"{c} it" for c in counts) + " |")
    print("|---|---|" + "---|" * len(counts))
    print("\n".join(times))
    print("\nThe daemon's derived budget (``pyvrp_iterations``), the whole ``decide_routes`` "
          "timed (no incumbent), CPU s (wall s):\n")
    print("| vehicles × tasks | iterations | ratio mean / max | decide_routes s | "
          "issue's budget s |")
    print("|---|---|---|---|---|")
    print("\n".join(derived), flush=True)


# --- 3. both objectives at scale ----------------------------------------------------------------

def objectives(families: list[tuple[int, int]], seeds: int) -> None:
    print(f"\n## 3. Both objectives ({seeds} seeds): each plan's total and makespan against the "
          f"best known of each (exact up to 8 tasks), mean; the solver's time, median s (PyVRP: "
          f"CPU). PyVRP at the daemon's iteration budget (makespan: 1 + 6 bisection runs of "
          f"it), OR-Tools given PyVRP's wall time (makespan: global span cost, local cheapest "
          f"insertion first)\n")
    print("| vehicles × tasks | objective | PyVRP total, makespan, s | "
          "OR-Tools total, makespan, s | one at a time total, makespan |")
    print("|---|---|---|---|---|")
    for m, n in families:
        its = pyvrp_iterations(m, n)
        for objective in (Objective.TOTAL, Objective.MAKESPAN):
            rows: dict[str, list[tuple[float, float, float]]] = {
                "pyvrp": [], "ortools": [], "chain": []}
            for seed in range(_seeds(n, seeds)):
                legs = leg_costs(*instance(m, n, seed))
                p, wall, cpu = timed(lambda legs=legs, o=objective: solve_pyvrp(
                    legs, o, iterations=its, seed=0), 1)
                o = _ortools(legs, objective, max(wall, 0.01))
                c = chain_one_at_a_time(legs) if n <= 200 else None
                ref_total = min(best_known(legs, Objective.TOTAL, seed), p.total_cost,
                                np.inf if o is None else o.total_cost)
                ref_span = min(best_known(legs, Objective.MAKESPAN, seed), p.makespan,
                               np.inf if o is None else o.makespan)
                for name, plan, s in (("pyvrp", p, cpu),
                                      ("ortools", o, 0.0 if o is None else o.solve_s),
                                      ("chain", c, 0.0)):
                    if plan is not None:
                        rows[name].append((plan.total_cost / ref_total,
                                           plan.makespan / ref_span, s))

            def cell(name: str, with_s: bool = True) -> str:
                if not rows[name]:
                    return "-"
                a = np.array(rows[name])
                return (f"{a[:, 0].mean():.3f}, {a[:, 1].mean():.3f}"
                        + (f", {np.median(a[:, 2]):.3f}" if with_s else ""))
            print(f"| {m} × {n} | {objective.value} | {cell('pyvrp')} | {cell('ortools')} | "
                  f"{cell('chain', with_s=False)} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--part", choices=["yardstick", "budget", "objectives"], action="append")
    ap.add_argument("--repeats", type=int, default=3, help="timing repeats (part 2)")
    ap.add_argument("--families", help="e.g. 20x100,100x1000 (parts 2 and 3)")
    args = ap.parse_args()
    parts = args.part or ["yardstick", "budget", "objectives"]
    families = QUICK if args.quick else FAMILIES
    if args.families:
        families = [tuple(int(x) for x in f.split("x")) for f in args.families.split(",")]
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, check=False, cwd=Path(__file__).parent).stdout.strip()
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M")
    print(f"benchmarks/routes.py {' '.join(f'--part {p}' for p in parts)} "
          f"{'--quick ' if args.quick else ''}({stamp} UTC, commit {rev or '?'})")
    seeds = 5 if args.quick else 10
    if "yardstick" in parts:
        yardstick(seeds if args.quick else 20, 0.1)
    if "budget" in parts:
        budget(families, [50, 100, 200, 300, 1000], 3 if args.quick else 5, args.repeats)
    if "objectives" in parts:
        objectives(families, 3 if args.quick else 5)


if __name__ == "__main__":
    main()
