"""Routes: one task at a time against routes planned whole; PyVRP against OR-Tools against the
exact optimum (issue 21). Seeded families of vehicles and tasks at constant density (tasks
uniform in a square of side 60·√n m, vehicles inside it, σ 2-5 m per vehicle, a third of the
tasks uncertain by 2 m), open routes (a vehicle ends at its last task) as the daemon flies them,
distance cost.

1. Yardstick (≤ 3 vehicles × 8 tasks): each solver's gap to the exact optimum (Held-Karp +
   the best split; tests/unit/test_routes.py checks it against brute force), and one-at-a-time's.
2. Scale (2-100 vehicles × 5-1000 tasks): the whole re-plan — leg costs (E[c] of every leg from
   the uncertain positions) plus the solver at a fixed budget — and each plan's total against the
   best either solver finds in a long run, and one-at-a-time's.
3. The daemon's budget: PyVRP for a fixed number of iterations (what ``[routes] iterations``
   sets: a count replays bit for bit, a time does not) against a 5 s search.

    python benchmarks/routes.py                 # everything (about 6 minutes on 2 cores)
    python benchmarks/routes.py --quick         # fewer seeds, no 100 × 1000
    python benchmarks/routes.py --iterations    # only part 3

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gcs_alloc.routes import (
    Objective,
    RouteTask,
    RouteVehicle,
    chain_one_at_a_time,
    leg_costs,
    solve_exact,
    solve_ortools,
    solve_pyvrp,
)


def instance(m: int, n: int, seed: int) -> tuple[list[RouteVehicle], list[RouteTask]]:
    rng = np.random.default_rng(seed)
    side = 60.0 * np.sqrt(n)
    vs = [RouteVehicle(id=f"v{i}", position_m=rng.uniform(0, side, 2),
                       covariance_m2=np.eye(2) * rng.uniform(2, 5) ** 2) for i in range(m)]
    ts = [RouteTask(id=f"t{j}", position_m=rng.uniform(0, side, 2),
                    covariance_m2=np.eye(2) * 4.0 if j % 3 == 0 else None) for j in range(n)]
    return vs, ts


def yardstick(seeds: int, budget_s: float) -> None:
    print(f"\n## Yardstick: gap to the exact optimum ({seeds} seeds, solvers {budget_s:g} s)\n")
    print("| vehicles × tasks | objective | pyvrp mean / max | ortools mean / max | "
          "one-at-a-time mean / max | exact s |")
    print("|---|---|---|---|---|---|")
    for m, n in ((2, 5), (3, 6), (3, 8)):
        for objective in (Objective.TOTAL, Objective.MAKESPAN):
            gaps: dict[str, list[float]] = {"pyvrp": [], "ortools": [], "chain": []}
            exact_s = []
            for seed in range(seeds):
                legs = leg_costs(*instance(m, n, seed))
                t0 = time.perf_counter()
                best = solve_exact(legs, objective)
                exact_s.append(time.perf_counter() - t0)
                ref = best.total_cost if objective is Objective.TOTAL else best.makespan

                def gap(plan, ref=ref, objective=objective):
                    got = plan.total_cost if objective is Objective.TOTAL else plan.makespan
                    return 100.0 * (got / ref - 1.0)
                if objective is Objective.TOTAL:
                    gaps["pyvrp"].append(gap(solve_pyvrp(legs, stop_s=budget_s, seed=seed)))
                gaps["ortools"].append(gap(solve_ortools(legs, objective, stop_s=budget_s)))
                gaps["chain"].append(gap(chain_one_at_a_time(legs)))

            def cell(v: list[float]) -> str:
                return f"{np.mean(v):.2f} % / {np.max(v):.2f} %" if v else "-"
            print(f"| {m} × {n} | {objective.value} | {cell(gaps['pyvrp'])} | "
                  f"{cell(gaps['ortools'])} | {cell(gaps['chain'])} | {np.mean(exact_s):.2f} |")


def scale(sizes: list[tuple[int, int, float]], seeds: int, reference_s: float) -> None:
    print(f"\n## Scale: the whole re-plan (legs + solver at its budget), {seeds} seeds; "
          f"ratio to the best of both solvers at {reference_s:g} s\n")
    print("| vehicles × tasks | budget s | legs s | pyvrp ratio / re-plan s | "
          "ortools ratio / re-plan s | one-at-a-time ratio |")
    print("|---|---|---|---|---|---|")
    for m, n, budget in sizes:
        rows: dict[str, list[float]] = {k: [] for k in
                                        ("legs", "pyvrp", "pyvrp_s", "ortools", "ortools_s",
                                         "chain")}
        for seed in range(seeds):
            vs, ts = instance(m, n, seed)
            t0 = time.perf_counter()
            legs = leg_costs(vs, ts)
            legs_s = time.perf_counter() - t0
            p = solve_pyvrp(legs, stop_s=budget, seed=seed)
            o = solve_ortools(legs, stop_s=budget)
            ref = min(solve_pyvrp(legs, stop_s=reference_s, seed=seed + 1000).total_cost,
                      solve_ortools(legs, stop_s=reference_s).total_cost, p.total_cost,
                      o.total_cost)
            rows["legs"].append(legs_s)
            rows["pyvrp"].append(p.total_cost / ref)
            rows["pyvrp_s"].append(legs_s + p.solve_s)
            rows["ortools"].append(o.total_cost / ref)
            rows["ortools_s"].append(legs_s + o.solve_s)
            rows["chain"].append(chain_one_at_a_time(legs).total_cost / ref
                                 if n <= 300 else np.nan)
        mean = {k: float(np.nanmean(v)) if not np.all(np.isnan(v)) else np.nan
                for k, v in rows.items()}
        chain = "-" if np.isnan(mean["chain"]) else f"{mean['chain']:.3f}"
        print(f"| {m} × {n} | {budget:g} | {mean['legs']:.3f} | {mean['pyvrp']:.4f} / "
              f"{mean['pyvrp_s']:.3f} | {mean['ortools']:.4f} / {mean['ortools_s']:.3f} | "
              f"{chain} |")


def iterations(sizes: list[tuple[int, int]], counts: list[int], seeds: int) -> None:
    print(f"\n## The daemon's budget: PyVRP iterations ({seeds} seeds; ratio to a 5 s search)\n")
    print("| vehicles × tasks | " + " | ".join(f"{c} it: ratio mean / max, s" for c in counts)
          + " |")
    print("|---|" + "---|" * len(counts))
    for m, n in sizes:
        got: dict[int, list[tuple[float, float]]] = {c: [] for c in counts}
        for seed in range(seeds):
            legs = leg_costs(*instance(m, n, seed))
            ref = solve_pyvrp(legs, stop_s=5.0, seed=seed).total_cost
            for c in counts:
                p = solve_pyvrp(legs, iterations=c, seed=0)
                got[c].append((p.total_cost / ref, p.solve_s))
        cells = []
        for c in counts:
            a = np.array(got[c])
            cells.append(f"{a[:, 0].mean():.4f} / {a[:, 0].max():.4f}, {a[:, 1].mean():.3f}")
        print(f"| {m} × {n} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--iterations", action="store_true", help="only the daemon's budget")
    args = ap.parse_args()
    budget = [(3, 12), (5, 40), (20, 100)]
    if args.iterations:
        iterations(budget, [100, 300, 1000], 5)
        return
    seeds = 5 if args.quick else 20
    yardstick(seeds, 0.1)
    sizes = [(2, 5, 0.05), (5, 20, 0.1), (10, 50, 0.1), (20, 100, 0.08), (20, 100, 0.15),
             (20, 200, 0.3)]
    if not args.quick:
        sizes += [(100, 1000, 1.0), (100, 1000, 1.5)]
    scale(sizes, 3 if args.quick else 5, 3.0)
    iterations(budget, [100, 300, 1000], 3 if args.quick else 5)


if __name__ == "__main__":
    main()
