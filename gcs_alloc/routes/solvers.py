"""Route solvers behind one narrow interface: leg costs in, a :class:`RoutePlan` out.

What this is for: choosing every vehicle's ordered route at once — minimum expected total cost
(the paper's objective summed over legs), or the latest route's cost (makespan) — with optional
tasks left out at their prize. The solvers never see our types beyond :class:`LegCosts`, and the
core never sees theirs:

* :func:`solve_pyvrp` — PyVRP (hybrid genetic search, state of the art on VRP benchmarks): one
  start depot per vehicle, its own end depot (its home, or a free end for an open route), one
  routing profile per speed, prizes for optional tasks. Integer costs: centimetres or centi-
  seconds. Makespan (PyVRP has no min-max objective) by bisection on a cap on every route.
* :func:`solve_ortools` — OR-Tools' routing library (guided local search): the same model, and
  makespan through its global span cost.
* :func:`solve_exact` — Held-Karp over subsets per vehicle, then the best split of the tasks
  between vehicles: the optimum, for the yardstick (at most :data:`EXACT_MAX_TASKS` tasks).
* :func:`chain_one_at_a_time` — what gcs-alloc did before routes: each free vehicle is given one
  task (Hungarian on the legs from where it is), the next when it gets there.

What they must not do: no I/O; randomness only through ``seed``; time only as the ``stop_s``
budget the solvers themselves keep.
"""

from __future__ import annotations

import math
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Final

import numpy as np

from gcs_alloc.errors import InputError
from gcs_alloc.routes.legs import LegCosts, plan_cost, route_cost

__all__ = ["EXACT_MAX_TASKS", "MAKESPAN_STEPS", "Objective", "RoutePlan", "chain_one_at_a_time", "solve_exact",
           "solve_ortools", "solve_pyvrp"]

#: Held-Karp is m · 2^n · n² and the split 3^n: 12 tasks take ~1 s in numpy.
EXACT_MAX_TASKS: Final = 12
_SCALE: Final = 100.0  # integer solvers: centimetres (or centiseconds)
_LIMITLESS: Final = (1 << 63) - 1  # PyVRP's own default for "no max_distance"
_MISSING: Final = 1 << 40  # an edge no route may take (PyVRP's own missing value is 2^44)


class Objective(StrEnum):
    TOTAL = "total"
    """Minimum expected total cost over every route (plus the prizes of tasks left out)."""
    MAKESPAN = "makespan"
    """Minimum expected cost of the costliest route (the latest vehicle's finish)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class RoutePlan:
    """Each vehicle's route (task ids in order), the tasks left out, and the figures of the plan
    as :func:`gcs_alloc.routes.legs.plan_cost` evaluates it (the same for every solver)."""

    routes: Mapping[str, tuple[str, ...]]
    left_out: tuple[str, ...]
    total_cost: float
    makespan: float
    prizes_left: float
    solver: str
    solve_s: float

    @property
    def objective_total(self) -> float:
        return self.total_cost + self.prizes_left


def _plan(legs: LegCosts, routes: Mapping[int, Sequence[int]], solver: str,
          t0: float) -> RoutePlan:
    full = {i: list(routes.get(i, ())) for i in range(legs.m)}
    seen = [j for r in full.values() for j in r]
    if len(seen) != len(set(seen)):
        raise AssertionError(f"{solver}: a task is in two routes")
    left = tuple(legs.task_ids[j] for j in range(legs.n) if j not in set(seen))
    required_left = [t for t in left if math.isinf(legs.prize[legs.task_ids.index(t)])]
    if required_left:
        raise InputError(f"{solver}: required task(s) {required_left} could not be planned")
    total, makespan, prizes = plan_cost(legs, full)
    return RoutePlan(routes={legs.vehicle_ids[i]: tuple(legs.task_ids[j] for j in r)
                             for i, r in full.items()},
                     left_out=left, total_cost=total, makespan=makespan, prizes_left=prizes,
                     solver=solver, solve_s=time.perf_counter() - t0)


def _first(legs: LegCosts) -> np.ndarray:
    """The first legs with the service time of the task they arrive at (m, n)."""
    return legs.first + legs.service[None, :]


def _between(legs: LegCosts, vehicle: int) -> np.ndarray:
    """Vehicle ``vehicle``'s task-to-task legs with the service time of the task they arrive at:
    every visit has exactly one leg in, so the sum is exact."""
    return legs.between_for(vehicle) + legs.service[None, :]


def _speed_groups(legs: LegCosts) -> dict[float, list[int]]:
    """Vehicles that share a task-to-task matrix (one speed), by scale."""
    groups: dict[float, list[int]] = {}
    for i in range(legs.m):
        groups.setdefault(float(legs.scale[i]), []).append(i)
    return groups


# --- the exact optimum ---------------------------------------------------------------------------

Limit = tuple[LegCosts, Sequence[float]]
"""Legs of another measure (the metres a battery flies, the home leg included) and each
vehicle's most of it on its route: a constraint beside the objective's legs."""


def _within(limit: Limit | None, vehicle: int, order: Sequence[int]) -> bool:
    if limit is None:
        return True
    legs, most = limit
    return route_cost(legs, vehicle, order) <= most[vehicle]


def solve_exact(legs: LegCosts, objective: Objective = Objective.TOTAL,
                max_cost: Sequence[float] | None = None,
                forbidden: Collection[tuple[int, int]] = (),
                limit: Limit | None = None) -> RoutePlan:
    """The optimal routes (Held-Karp per vehicle, then the best split of the task set);
    ``max_cost[i]``: the costliest route vehicle i may fly (its energy limit; None: any);
    ``forbidden``: (vehicle, task) index pairs no route may have; ``limit``: each vehicle's
    cheapest order of a task set must also keep within it (else that set is not its to fly: a
    safe simplification, as another order of the set might).

    Raises InputError for more than :data:`EXACT_MAX_TASKS` tasks."""
    t0 = time.perf_counter()
    m, n = legs.m, legs.n
    if n > EXACT_MAX_TASKS:
        raise InputError(f"solve_exact: {n} tasks, at most {EXACT_MAX_TASKS}")
    first = _first(legs).copy()
    between = np.stack([_between(legs, i) for i in range(m)])
    for i, j in forbidden:
        first[i, j] = np.inf
        between[i, :, j] = np.inf
    full = 1 << n
    # best[i, S]: the cheapest route of vehicle i over exactly the tasks of S, home leg included;
    # prev[i][S, j]: the task before j on the best path over S ending at j (-1: j is first), and
    # last[i, S] the task that path ends at: the orders are read back from them.
    best = np.full((m, full), np.inf)
    prevs: list[np.ndarray] = []
    last = np.zeros((m, full), dtype=np.int64)
    for i in range(m):
        path = np.full((full, n), np.inf)  # path[S, j]: over S, ending at j
        prev = np.full((full, n), -1, dtype=np.int64)
        for j in range(n):
            path[1 << j, j] = first[i, j]
        for s in range(1, full):
            row = path[s]
            if not np.isfinite(row).any():
                continue
            for k in range(n):
                if not s & (1 << k):
                    t = s | (1 << k)
                    cand = row + between[i, :, k]
                    a = int(np.argmin(cand))
                    if cand[a] < path[t, k]:
                        path[t, k], prev[t, k] = cand[a], a
        ends = path + legs.home[i][None, :]
        last[i] = np.argmin(ends, axis=1)
        best[i] = ends[np.arange(full), last[i]]
        best[i, 0] = 0.0
        prevs.append(prev)
        if max_cost is not None:
            best[i, best[i] > max_cost[i]] = np.inf
        if limit is not None:
            for sub in range(1, full):
                if np.isfinite(best[i, sub]) and not _within(
                        limit, i, _order(prev, int(last[i, sub]), sub)):
                    best[i, sub] = np.inf
    # f[S]: vehicles 0..i covering exactly S, their costs summed (total) or the largest (makespan).
    combine = _add if objective is Objective.TOTAL else _max
    f = best[0].copy()
    choice: list[np.ndarray] = [np.arange(full)]
    for i in range(1, m):
        g = np.full(full, np.inf)
        arg = np.zeros(full, dtype=np.int64)
        for s in range(full):
            sub = s
            while True:  # every subset of s, for vehicle i
                v = combine(f[s ^ sub], best[i, sub])
                if v < g[s]:
                    g[s], arg[s] = v, sub
                if sub == 0:
                    break
                sub = (sub - 1) & s
        f = g
        choice.append(arg)
    # The tasks S leaves out cost their prizes (a required one: inf).
    prizes = np.array([sum(legs.prize[j] for j in range(n) if not s & (1 << j))
                       for s in range(full)])
    scores = f + prizes
    s = int(np.argmin(scores))
    if not np.isfinite(scores[s]):
        raise InputError("solve_exact: no plan covers every required task")
    routes: dict[int, list[int]] = {}
    for i in range(m - 1, -1, -1):
        sub = int(choice[i][s]) if i > 0 else s
        routes[i] = _order(prevs[i], int(last[i, sub]), sub)
        s ^= sub
    return _plan(legs, routes, "exact", t0)


def _order(prev: np.ndarray, end: int, sub: int) -> list[int]:
    """The order of task set ``sub`` ending at ``end``, from Held-Karp's back-links."""
    order: list[int] = []
    k, t = end, sub
    while t:
        order.append(k)
        k, t = int(prev[t, k]), t ^ (1 << k)
    return order[::-1]


def _add(a: float, b: float) -> float:
    return a + b


def _max(a: float, b: float) -> float:
    return max(a, b)


# --- one task at a time (what the daemon did before routes) --------------------------------------

def chain_one_at_a_time(legs: LegCosts) -> RoutePlan:
    """Each free vehicle gets one task by a Hungarian solve over the legs from where it is; the
    vehicle that arrives first (in cost) is free again there. No task is left out."""
    # SciPy is not loaded for a scripted `gcs-alloc solve` that does not need it (issue 13).
    from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

    t0 = time.perf_counter()
    m, n = legs.m, legs.n
    first = _first(legs)
    between = [_between(legs, i) for i in range(m)]
    at: list[int | None] = [None] * m  # the task a vehicle is at (None: its start)
    busy_until = np.zeros(m)
    going: dict[int, int] = {}
    open_tasks = set(range(n))
    routes: dict[int, list[int]] = {i: [] for i in range(m)}
    while open_tasks or going:
        free = [i for i in range(m) if i not in going]
        if free and open_tasks:
            cols = sorted(open_tasks)
            cost = np.array([first[i, cols] if at[i] is None else between[i][at[i], cols]
                             for i in free])
            rows, picked = linear_sum_assignment(cost)
            for r, c in zip(rows, picked, strict=True):
                i, j = free[r], cols[c]
                going[i] = j
                busy_until[i] += cost[r, c]
                open_tasks.discard(j)
        if not going:
            break
        i = min(going, key=lambda k: busy_until[k])
        j = going.pop(i)
        routes[i].append(j)
        at[i] = j
    return _plan(legs, routes, "one-at-a-time", t0)


# --- PyVRP ---------------------------------------------------------------------------------------

def _int(x: float) -> int:
    """One cost in the integer solvers' unit."""
    return int(_ints(np.array([x]))[0])


def _ints(a: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.rint(np.minimum(a, 1e12) * _SCALE).astype(np.int64)
    return out


#: Bisection steps of :func:`solve_pyvrp`'s makespan (each one PyVRP run under a cap on every
#: route): measured in benchmarks/routes.py.
MAKESPAN_STEPS: Final = 6


def solve_pyvrp(legs: LegCosts, objective: Objective = Objective.TOTAL, *, stop_s: float = 1.0,
                seed: int = 0, max_cost: Sequence[float] | None = None,
                iterations: int | None = None,
                forbidden: Collection[tuple[int, int]] = (),
                limit: Limit | None = None, steps: int = MAKESPAN_STEPS) -> RoutePlan:
    """PyVRP's iterated local search for ``stop_s`` seconds, or for ``iterations`` iterations:
    then the same legs and seed give the same plan on any machine (what a replay needs).
    ``max_cost`` and ``forbidden`` as for :func:`solve_exact` (PyVRP's max_distance: the
    matrices carry the cost; a vehicle with forbidden tasks gets a routing profile of its own in
    which they cannot be reached). ``limit``: its legs are PyVRP's distances (max_distance each
    vehicle's most), the objective's legs its durations.

    Makespan (PyVRP has no min-max objective): bisection on a cap on every route's cost (PyVRP's
    shift_duration over the objective's legs). The total-cost plan gives the first upper bound,
    the dearest task's cheapest round trip the lower; each of ``steps`` further runs minimises
    the total under the cap halfway (an optional task's prize raised above any detour: under
    the cap it costs the makespan nothing), warm-started from the best plan so far: a plan
    better in makespan plus prizes left out lowers the upper bound to its makespan, any other
    raises the lower to the cap (:func:`_bisect_makespan`). ``stop_s`` is shared evenly by the 1 + ``steps`` runs;
    ``iterations`` is each run's."""
    import pyvrp
    from pyvrp.stop import MaxIterations, MaxRuntime

    t0 = time.perf_counter()
    m, n = legs.m, legs.n
    if n == 0:
        return _plan(legs, {}, "pyvrp", t0)
    makespan = objective is Objective.MAKESPAN
    runs = 1 + max(0, steps) if makespan else 1
    # Locations: each vehicle's start, each vehicle's end, then the tasks; one depot at each of
    # the first 2m. Matrices straight from numpy (one per speed: a routing profile); an edge no
    # route may take (another vehicle's depot) costs _MISSING.
    size = 2 * m + n
    profile_of = [0] * m
    banned: dict[int, set[int]] = {}
    for i, j in forbidden:
        banned.setdefault(i, set()).add(j)
    groups: dict[tuple[float, frozenset[int]], list[int]] = {}
    for i in range(m):
        groups.setdefault((float(legs.scale[i]), frozenset(banned.get(i, ()))), []).append(i)
    def matrices(costs: LegCosts) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        f, h = _ints(_first(costs)), _ints(costs.home)
        for (_, banned_here), members in groups.items():
            mat = np.full((size, size), _MISSING, dtype=np.int64)
            mat[2 * m:, 2 * m:] = _ints(_between(costs, members[0]))
            mat[:, [2 * m + j for j in sorted(banned_here)]] = _MISSING
            for i in members:
                profile_of[i] = len(out)
            out.append(mat)
        for i in range(m):
            mat = out[profile_of[i]]
            row = f[i].copy()
            row[sorted(banned.get(i, ()))] = _MISSING
            mat[i, 2 * m:] = row
            mat[2 * m:, m + i] = h[i]
            mat[i, m + i] = 0
        for mat in out:
            np.fill_diagonal(mat, 0)
        return out

    mats = matrices(legs)
    # With a limit, PyVRP's distances are the limit's legs and its durations the objective's;
    # for the makespan the durations are the objective's legs too (the cap is on them).
    if limit is None:
        distances = mats
        durations = mats if makespan else [np.zeros_like(mat) for mat in mats]
    else:
        distances, durations = matrices(limit[0]), mats
    locations = [pyvrp.Location(0.0, 0.0) for _ in range(size)]
    depots = [pyvrp.Depot(k) for k in range(2 * m)]
    clients = [pyvrp.Client(2 * m + j, required=bool(math.isinf(legs.prize[j])),
                            prize=0 if math.isinf(legs.prize[j])
                            else _int(legs.prize[j]), name=legs.task_ids[j])
               for j in range(n)]
    most = max_cost if limit is None else limit[1]
    caps = [_LIMITLESS if most is None or math.isinf(most[i]) else _int(most[i])
            for i in range(m)]
    per_distance, per_duration = (1, 0) if limit is None else (0, 1)

    def vehicle_types(cap: int) -> list[Any]:
        return [pyvrp.VehicleType(1, start_depot=i, end_depot=m + i, profile=profile_of[i],
                                  max_distance=caps[i], shift_duration=cap,
                                  unit_distance_cost=per_distance,
                                  unit_duration_cost=per_duration, name=legs.vehicle_ids[i])
                for i in range(m)]

    data = pyvrp.ProblemData(locations, clients, depots, vehicle_types(_LIMITLESS),
                             list[Any](distances), list[Any](durations))

    def run(data: Any, warm: dict[int, list[int]] | None) -> dict[int, list[int]] | None:
        stop = MaxRuntime(stop_s / runs) if iterations is None else MaxIterations(iterations)
        init = None if warm is None else pyvrp.Solution(
            data, [pyvrp.Route(data, r, i) for i, r in warm.items() if r])
        result = pyvrp.solve(data, stop, seed=seed, collect_stats=False, display=False,
                             initial_solution=init)
        if not result.best.is_feasible():
            return None
        got: dict[int, list[int]] = {}
        for route in result.best.routes():  # its activities: start depot, clients, end depot
            got[route.vehicle_type()] = [a.idx for a in route if a.is_client()]
        return got

    routes = run(data, None)
    if routes is None:
        raise InputError("pyvrp: no plan found that keeps every vehicle within its limit and "
                         "plans every required task (make some tasks optional with a prize)")
    if makespan:
        # Under a cap an optional task costs the makespan nothing: its prize is raised above any
        # detour (the uncapped plan's cost), so each capped run plans what fits, dearest first.
        dear = _int(sum(route_cost(legs, i, r) for i, r in routes.items())) + 1
        capped_clients = [c if c.required else pyvrp.Client(
            2 * m + j, required=False, prize=c.prize + dear, name=c.name)
            for j, c in enumerate(clients)]
        routes = _bisect_makespan(legs, routes, steps, lambda cap, warm: run(
            data.replace(clients=capped_clients, vehicle_types=vehicle_types(cap)), warm))
    # A forbidden edge is dear, not impossible, to PyVRP: a plan that needs one is no plan.
    taken = [(i, legs.task_ids[j]) for i, r in routes.items() for j in r if j in banned.get(i, ())]
    if taken:
        raise InputError(f"pyvrp: every plan needs a forbidden (vehicle, task) pair, e.g. "
                         f"{legs.vehicle_ids[taken[0][0]]} with {taken[0][1]}")
    return _plan(legs, routes, "pyvrp", t0)


def _bisect_makespan(legs: LegCosts, routes: dict[int, list[int]], steps: int,
                     capped: Any) -> dict[int, list[int]]:
    """The makespan bisection of :func:`solve_pyvrp` from the total-cost ``routes``;
    ``capped(cap, warm)``: PyVRP's routes with every route's cost at most ``cap`` (integer
    units), warm-started from ``warm``, or None when it found none. A plan's score is its
    makespan plus the prizes it leaves out; a capped plan that scores better than the best so
    far lowers the upper bound to its makespan, any other (or none) raises the lower bound to
    the cap. No plan beats the dearest required task's cheapest way there and home, and none
    whose makespan is above the total plan's score beats that plan."""
    def score(r: Mapping[int, Sequence[int]]) -> int:
        _, span, prizes = plan_cost(legs, r)
        return _int(span + prizes)

    best, best_score = routes, score(routes)
    upper = best_score
    required = [j for j in range(legs.n) if math.isinf(legs.prize[j])]
    lower = 0 if not required else _int(float(np.max(np.min(
        (_first(legs) + legs.home)[:, required], axis=0))))
    for _ in range(max(0, steps)):
        if upper - lower <= 1:
            break
        cap = (lower + upper) // 2
        got = capped(cap, best)
        if got is not None and score(got) < best_score:
            best, best_score = got, score(got)
            upper = min(cap, _int(plan_cost(legs, got)[1]))
        else:
            lower = cap
    return best


# --- OR-Tools ------------------------------------------------------------------------------------

def solve_ortools(legs: LegCosts, objective: Objective = Objective.TOTAL, *, stop_s: float = 1.0,
                  seed: int = 0, max_cost: Sequence[float] | None = None,
                  first_solution: str | None = None) -> RoutePlan:
    """OR-Tools routing, guided local search for ``stop_s`` seconds (``seed`` unused: its search
    is deterministic); ``max_cost`` as for :func:`solve_exact` (a dimension's capacities)."""
    from ortools.constraint_solver import (  # type: ignore[import-untyped]
        pywrapcp,
        routing_enums_pb2,
    )

    t0 = time.perf_counter()
    m, n = legs.m, legs.n
    if n == 0:
        return _plan(legs, {}, "ortools", t0)
    f, h = _ints(_first(legs)), _ints(legs.home)
    starts = list(range(n, n + m))
    ends = list(range(n + m, n + 2 * m))
    manager = pywrapcp.RoutingIndexManager(n + 2 * m, m, starts, ends)
    routing = pywrapcp.RoutingModel(manager)
    # One transit matrix per speed: each vehicle reads only its own start row and end column.
    evaluators = [0] * m
    for members in _speed_groups(legs).values():
        mat = np.full((n + 2 * m, n + 2 * m), _MISSING, dtype=np.int64)
        mat[:n, :n] = _ints(_between(legs, members[0]))
        for i in members:
            mat[n + i, :n] = f[i]
            mat[:n, n + m + i] = h[i]
            mat[n + i, n + m + i] = 0
        np.fill_diagonal(mat, 0)
        callback = routing.RegisterTransitMatrix(mat.tolist())
        for i in members:
            evaluators[i] = callback
            routing.SetArcCostEvaluatorOfVehicle(callback, i)
    big = int(_MISSING)
    if max_cost is not None:
        caps = [int(_MISSING) if math.isinf(c) else _int(c) for c in max_cost]
        routing.AddDimensionWithVehicleTransitAndCapacity(evaluators, 0, caps, True, "limit")
    if objective is Objective.MAKESPAN:
        routing.AddDimensionWithVehicleTransits(evaluators, 0, big, True, "cost")
        routing.GetDimensionOrDie("cost").SetGlobalSpanCostCoefficient(1000)
    for j in range(n):
        if not math.isinf(legs.prize[j]):
            routing.AddDisjunction([manager.NodeToIndex(j)], _int(legs.prize[j]))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy,
                                             first_solution or "PATH_CHEAPEST_ARC")
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
    params.time_limit.FromMilliseconds(max(1, int(stop_s * 1000)))
    solution = routing.SolveWithParameters(params)
    if solution is None:
        raise InputError("ortools: no solution found")
    routes: dict[int, list[int]] = {}
    for i in range(m):
        index = routing.Start(i)
        route = []
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if node < n:
                route.append(node)
            index = solution.Value(routing.NextVar(index))
        routes[i] = route
    return _plan(legs, routes, "ortools", t0)
