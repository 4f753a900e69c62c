"""Route scenarios of ``gcs-alloc solve``: a scenario with a ``routes`` object is planned whole.

The same vehicles and tasks as a single-task scenario (``gcs_alloc.alloc.scenario``), plus, for a
route: a vehicle's ``home_m`` (its route ends there; absent: at its last task), a task's
``service_s`` (time spent there, counted by the travel-time cost) and ``prize`` (present: the
task is optional and leaving it out costs this much, in the cost's unit; absent: required). And::

    "routes": {"solver": "pyvrp" | "ortools" | "exact", "objective": "total" | "makespan",
               "budget_s": 0.2, "seed": 0}

Every field is checked and named by its path when refused. No file I/O here; the solvers are
imported only when a route scenario is solved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

from gcs_alloc.alloc.scenario import _ident, _is_number, _list, _matrix, _object, _require, _vector
from gcs_alloc.errors import InputError
from gcs_alloc.routes.legs import COSTS, RouteTask, RouteVehicle, leg_costs, route_cost
from gcs_alloc.routes.solvers import (
    Objective,
    RoutePlan,
    solve_exact,
    solve_ortools,
    solve_pyvrp,
)

__all__ = ["SOLVERS", "RouteScenario", "is_route_scenario", "parse_route_scenario",
           "solve_route_scenario"]

#: The default is PyVRP: on benchmarks/routes.py it is within 2.5 % of the best known plan at
#: 20 × 200 in 0.3 s where OR-Tools is 30 % above it, and both find the optimum of small problems.
SOLVERS: Final = ("pyvrp", "ortools", "exact")
_KEYS = {"id", "vehicles", "tasks", "cost", "routes"}
_VEHICLE_KEYS = {"id", "position_m", "covariance_m2", "speed_m_s", "home_m"}
_TASK_KEYS = {"id", "position_m", "covariance_m2", "service_s", "prize"}
_ROUTE_KEYS = {"solver", "objective", "budget_s", "seed"}


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class RouteScenario:
    id: str | None
    vehicles: tuple[RouteVehicle, ...]
    tasks: tuple[RouteTask, ...]
    cost: str
    default_speed_m_s: float | None
    solver: str
    objective: Objective
    budget_s: float
    seed: int


def is_route_scenario(raw: Any) -> bool:
    return isinstance(raw, dict) and "routes" in raw


def _number(obj: dict[str, Any], key: str, path: str, default: float | None) -> float | None:
    value = obj.get(key, default)
    if value is None:
        return None
    if not _is_number(value):
        raise InputError(f"{path}.{key}: expected a number, got {value!r}")
    return float(value)


def parse_route_scenario(raw: Any) -> RouteScenario:
    """Check and convert one decoded route scenario (InputError names the field)."""
    sc = _object(raw, "scenario", _KEYS)
    vehicles = []
    for i, v in enumerate(_list(_require(sc, "vehicles", "scenario"), "vehicles")):
        path = f"vehicles[{i}]"
        obj = _object(v, path, _VEHICLE_KEYS)
        home = obj.get("home_m")
        vehicles.append(RouteVehicle(
            id=_ident(_require(obj, "id", path), f"{path}.id"),
            position_m=_vector(_require(obj, "position_m", path), f"{path}.position_m"),
            covariance_m2=_matrix(_require(obj, "covariance_m2", path), f"{path}.covariance_m2"),
            speed_m_s=_number(obj, "speed_m_s", path, None),
            home_m=None if home is None else _vector(home, f"{path}.home_m")))
    tasks = []
    for j, t in enumerate(_list(_require(sc, "tasks", "scenario"), "tasks")):
        path = f"tasks[{j}]"
        obj = _object(t, path, _TASK_KEYS)
        cov = obj.get("covariance_m2")
        service = _number(obj, "service_s", path, 0.0)
        tasks.append(RouteTask(
            id=_ident(_require(obj, "id", path), f"{path}.id"),
            position_m=_vector(_require(obj, "position_m", path), f"{path}.position_m"),
            covariance_m2=None if cov is None else _matrix(cov, f"{path}.covariance_m2"),
            service_s=0.0 if service is None else service,
            prize=_number(obj, "prize", path, None)))
    cost_raw = sc.get("cost", "distance")
    default_speed = None
    if isinstance(cost_raw, dict):
        c = _object(cost_raw, "cost", {"type", "default_speed_m_s"})
        cost_raw = c.get("type", "distance")
        default_speed = _number(c, "default_speed_m_s", "cost", None)
    if cost_raw not in COSTS:
        raise InputError(f"cost: expected one of {COSTS}, got {cost_raw!r}")
    r = _object(sc["routes"], "routes", _ROUTE_KEYS)
    solver = r.get("solver", "pyvrp")
    if solver not in SOLVERS:
        raise InputError(f"routes.solver: expected one of {SOLVERS}, got {solver!r}")
    try:
        objective = Objective(r.get("objective", "total"))
    except ValueError:
        raise InputError(f"routes.objective: expected one of {[o.value for o in Objective]}, "
                         f"got {r.get('objective')!r}") from None
    budget = _number(r, "budget_s", "routes", 0.2)
    if budget is None or not budget > 0:
        raise InputError(f"routes.budget_s: expected a number > 0, got {budget!r}")
    seed = r.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"routes.seed: expected an integer >= 0, got {seed!r}")
    sid = sc.get("id")
    return RouteScenario(id=None if sid is None else _ident(sid, "id"), vehicles=tuple(vehicles),
                         tasks=tuple(tasks), cost=str(cost_raw), default_speed_m_s=default_speed,
                         solver=solver, objective=objective, budget_s=budget, seed=seed)


def solve_route_scenario(sc: RouteScenario) -> dict[str, Any]:
    """The plan as one JSON-ready record: each vehicle's route, its expected cost, the tasks left
    out, the totals and what chose them."""
    legs = leg_costs(sc.vehicles, sc.tasks, cost=sc.cost, default_speed_m_s=sc.default_speed_m_s)
    plan: RoutePlan
    if sc.solver == "exact":
        plan = solve_exact(legs, sc.objective)
    elif sc.solver == "ortools":
        plan = solve_ortools(legs, sc.objective, stop_s=sc.budget_s, seed=sc.seed)
    else:
        plan = solve_pyvrp(legs, sc.objective, stop_s=sc.budget_s, seed=sc.seed)
    index = {t: j for j, t in enumerate(legs.task_ids)}
    record: dict[str, Any] = {} if sc.id is None else {"id": sc.id}
    record.update({
        "solver": plan.solver, "objective": sc.objective.value, "unit": legs.unit,
        "routes": {v: list(r) for v, r in plan.routes.items()},
        "route_costs": {v: route_cost(legs, i, [index[t] for t in plan.routes[v]])
                        for i, v in enumerate(legs.vehicle_ids)},
        "left_out": list(plan.left_out), "total_cost": plan.total_cost,
        "makespan": plan.makespan, "prizes_left": plan.prizes_left,
        "solve_s": plan.solve_s})
    return record
