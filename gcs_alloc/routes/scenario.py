"""Route scenarios of ``gcs-alloc solve``: a scenario with a ``routes`` object is planned whole.

The same vehicles and tasks as a single-task scenario (``gcs_alloc.alloc.scenario``), plus, for a
route: a vehicle's ``home_m`` (its route ends there; absent: at its last task), a task's
``service_s`` (time spent there, counted by the travel-time cost) and ``prize`` (present: the
task is optional and leaving it out costs this much, in the cost's unit; absent: required). And::

    "routes": {"solver": "pyvrp" | "ortools" | "exact", "objective": "total" | "makespan",
               "budget_s": 0.2, "seed": 0}

A vehicle with ``"energy": {"remaining_pct", "reserve_pct"?, "prior"?: {per_m_pct, per_m_sd_pct,
per_s_pct, per_s_sd_pct, process_pct2_per_s}, "history"?: [[distance_m, time_s, used_pct], ...]}``
(and a ``home_m`` and a speed) flies only routes it comes home from with its reserve with
probability at least 1 − ``energy.epsilon`` (scenario level, default 0.01; ``energy.extra_s``:
seconds of takeoff and landing, default 20); the record then gives each such vehicle's
``p_return_with_reserve`` and predicted ``end_pct`` (``gcs_alloc.energy``).

Every field is checked and named by its path when refused. No file I/O here; the solvers are
imported only when a route scenario is solved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from gcs_alloc.alloc.scenario import _ident, _is_number, _list, _matrix, _object, _require, _vector
from gcs_alloc.energy import EnergyModel, EnergyPrior, max_route_distance_m, route_energy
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

#: The default is PyVRP: on benchmarks/routes.py it is 1.5 % above the best known plan at
#: 20 × 200 in 0.3 s where OR-Tools is 21 % above it, and both find the optimum of small problems.
SOLVERS: Final = ("pyvrp", "ortools", "exact")
_KEYS = {"id", "vehicles", "tasks", "cost", "routes", "energy"}
_VEHICLE_KEYS = {"id", "position_m", "covariance_m2", "speed_m_s", "home_m", "energy"}
_ENERGY_KEYS = {"remaining_pct", "reserve_pct", "prior", "history"}
_PRIOR_KEYS = {"per_m_pct", "per_m_sd_pct", "per_s_pct", "per_s_sd_pct", "process_pct2_per_s"}
_TASK_KEYS = {"id", "position_m", "covariance_m2", "service_s", "prize"}
_ROUTE_KEYS = {"solver", "objective", "budget_s", "seed"}


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class VehicleEnergy:
    """A vehicle's battery as the scenario gives it: what is left, the reserve it must land
    with, and its consumption model (the prior, updated by its ``history``)."""

    remaining_pct: float
    reserve_pct: float
    model: EnergyModel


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
    energy: dict[str, VehicleEnergy]
    epsilon: float = 0.01
    extra_s: float = 20.0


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
    energy: dict[str, VehicleEnergy] = {}
    for i, v in enumerate(_list(_require(sc, "vehicles", "scenario"), "vehicles")):
        path = f"vehicles[{i}]"
        obj = _object(v, path, _VEHICLE_KEYS)
        home = obj.get("home_m")
        if "energy" in obj:
            if home is None:
                raise InputError(f"{path}.energy: needs {path}.home_m (the chance of coming "
                                 "home is of a route that ends there)")
            energy[_ident(_require(obj, "id", path), f"{path}.id")] = _energy(
                obj["energy"], f"{path}.energy")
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
    e = _object(sc.get("energy", {}), "energy", {"epsilon", "extra_s"})
    epsilon = _number(e, "epsilon", "energy", 0.01)
    if epsilon is None or not 0 < epsilon < 1:
        raise InputError(f"energy.epsilon: expected a number in (0, 1), got {epsilon!r}")
    extra = _number(e, "extra_s", "energy", 20.0)
    if extra is None or extra < 0:
        raise InputError(f"energy.extra_s: expected a number >= 0, got {extra!r}")
    for k, v in enumerate(vehicles):
        if v.id in energy and (v.speed_m_s or default_speed) is None:
            raise InputError(f"vehicles[{k}].energy: needs a speed (speed_m_s, or "
                             "cost.default_speed_m_s): the time airborne costs energy")
    sid = sc.get("id")
    return RouteScenario(id=None if sid is None else _ident(sid, "id"), vehicles=tuple(vehicles),
                         tasks=tuple(tasks), cost=str(cost_raw), default_speed_m_s=default_speed,
                         solver=solver, objective=objective, budget_s=budget, seed=seed,
                         energy=energy, epsilon=epsilon, extra_s=extra)


def _energy(raw: Any, path: str) -> VehicleEnergy:
    obj = _object(raw, path, _ENERGY_KEYS)
    remaining = _number(obj, "remaining_pct", path, None)
    if remaining is None or not 0 <= remaining <= 100:
        raise InputError(f"{path}.remaining_pct: expected a number in [0, 100], got "
                         f"{obj.get('remaining_pct')!r}")
    prior_raw = _object(obj.get("prior", {}), f"{path}.prior", _PRIOR_KEYS)
    try:
        prior = EnergyPrior(**{k: float(v) if _is_number(v) else v for k, v in prior_raw.items()})
    except InputError as exc:
        raise InputError(f"{path}.prior: {exc}") from None
    reserve = _number(obj, "reserve_pct", path, prior.reserve_pct)
    if reserve is None or not 0 <= reserve <= 100:
        raise InputError(f"{path}.reserve_pct: expected a number in [0, 100]")
    model = prior.model()
    for k, row in enumerate(_list(obj.get("history", []), f"{path}.history")):
        if not (isinstance(row, list) and len(row) == 3 and all(_is_number(x) for x in row)):
            raise InputError(f"{path}.history[{k}]: expected [distance_m, time_s, used_pct]")
        try:
            model = model.updated(float(row[0]), float(row[1]), float(row[2]))
        except InputError as exc:
            raise InputError(f"{path}.history[{k}]: {exc}") from None
    return VehicleEnergy(remaining_pct=remaining, reserve_pct=reserve, model=model)


def _speed(sc: RouteScenario, v: RouteVehicle) -> float:
    speed = v.speed_m_s if v.speed_m_s is not None else sc.default_speed_m_s
    assert speed is not None  # parse_route_scenario checked it for vehicles with energy
    return speed


def solve_route_scenario(sc: RouteScenario) -> dict[str, Any]:
    """The plan as one JSON-ready record: each vehicle's route, its expected cost, the tasks left
    out, the totals and what chose them; with batteries, each vehicle's predicted energy at the
    end of its route and ``p_return_with_reserve``, every route kept to P ≥ 1 − epsilon."""
    legs = leg_costs(sc.vehicles, sc.tasks, cost=sc.cost, default_speed_m_s=sc.default_speed_m_s)
    # A vehicle's energy limit as the longest route it may fly (home leg included), in the
    # cost's unit (metres, or seconds at its speed); the service time counts in the reported
    # chance, not in the limit.
    limits: list[float] | None = None
    if sc.energy:
        limits = []
        for i, v in enumerate(sc.vehicles):
            e = sc.energy.get(v.id)
            if e is None:
                limits.append(float("inf"))
                continue
            d = max_route_distance_m(e.model, remaining_pct=e.remaining_pct,
                                     speed_m_s=_speed(sc, v), reserve_pct=e.reserve_pct,
                                     epsilon=sc.epsilon, extra_s=sc.extra_s,
                                     distance_var_m2=float(np.max(legs.first_std[i] ** 2,
                                                                  initial=0.0)))
            limits.append(d * float(legs.scale[i]) if sc.cost == "travel_time" else d)
    plan: RoutePlan
    if sc.solver == "exact":
        plan = solve_exact(legs, sc.objective, max_cost=limits)
    elif sc.solver == "ortools":
        plan = solve_ortools(legs, sc.objective, stop_s=sc.budget_s, seed=sc.seed,
                             max_cost=limits)
    else:
        plan = solve_pyvrp(legs, sc.objective, stop_s=sc.budget_s, seed=sc.seed,
                           max_cost=limits)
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
    if sc.energy:
        metres = legs.in_metres()
        service = {t.id: t.service_s for t in sc.tasks}
        out = {}
        for i, v in enumerate(sc.vehicles):
            e = sc.energy.get(v.id)
            if e is None:
                continue
            route = [index[t] for t in plan.routes[v.id]]
            distance = route_cost(metres, i, route)
            var = float(metres.first_std[i, route[0]] ** 2) if route else 0.0
            extra = (sc.extra_s + sum(service[t] for t in plan.routes[v.id])) if route else 0.0
            r = route_energy(e.model, remaining_pct=e.remaining_pct, distance_m=distance,
                             distance_var_m2=var, speed_m_s=_speed(sc, v), extra_s=extra,
                             reserve_pct=e.reserve_pct)
            out[v.id] = {"p_return_with_reserve": r.p_return_with_reserve,
                         "end_pct": r.end_pct, "used_pct": r.used_pct,
                         "used_sd_pct": r.used_sd_pct, "reserve_pct": r.reserve_pct,
                         "limit": None if limits is None or np.isinf(limits[i]) else limits[i]}
        record["energy"] = out
    return record
