"""What a route costs: the expected cost of every leg a route can have, from uncertain positions.

What this is for: a vehicle's plan is an ordered route of tasks. Its expected cost is the sum of
its legs' expected costs (linearity of expectation, whatever the legs' correlation): the first leg
from the vehicle's uncertain position, then task to task, then (where a home is given) back home,
plus each task's service time for a time cost. Each leg's expectation comes from the same
sigma-point machinery as the single-task allocation (``alloc.expected.expected_cost_sigma``: the
vehicle's covariance and, for an uncertain task, the task's).

What it must not do: no I/O, no clock, no solver. Plain numpy over documented shapes; the
solvers (``routes.solvers``) only read a :class:`LegCosts`.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.expected import expected_cost_sigma
from gcs_alloc.alloc.problem import FloatArray, Problem, Task, Vehicle
from gcs_alloc.errors import InputError

__all__ = ["COSTS", "LegCosts", "RouteTask", "RouteVehicle", "leg_costs", "route_cost"]

COSTS = ("distance", "travel_time")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class RouteVehicle:
    """A vehicle: where it is (mean, covariance; local ENU metres), its cruise speed (travel
    time), and its home (None: the route ends at its last task)."""

    id: str
    position_m: FloatArray
    covariance_m2: FloatArray
    speed_m_s: float | None = None
    home_m: FloatArray | None = None


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class RouteTask:
    """A task: its place (exact, or a mean and covariance), the time spent there, and its
    ``prize`` (None: required — it must be planned or reported unplannable; a number: what
    leaving it out costs, in the cost's unit)."""

    id: str
    position_m: FloatArray
    covariance_m2: FloatArray | None = None
    service_s: float = 0.0
    prize: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class LegCosts:
    """Every leg's expected cost, in ``unit`` (m for distance, s for travel time).

    ``first[i, j]``: vehicle i to task j (``first_std``: its spread, from the vehicle's and the
    task's covariance); ``between[j, k] * scale[i]``: task j to task k for
    vehicle i (``between`` in metres, the diagonal 0; ``scale`` 1 for distance, 1 / speed for
    travel time: one (n, n) matrix for the whole fleet); ``home[i, j]``: task j back to vehicle
    i's home (0 with no home); ``service[j]``: the time spent at task j in ``unit`` (0 for
    distance). ``prize[j]``: inf for a required task.
    """

    vehicle_ids: tuple[str, ...]
    task_ids: tuple[str, ...]
    first: FloatArray
    first_std: FloatArray
    between: FloatArray
    scale: FloatArray
    home: FloatArray
    service: FloatArray
    prize: FloatArray
    unit: str

    def in_metres(self) -> LegCosts:
        """The same legs as distances (no service time): what a battery flies."""
        if self.unit == "m":
            return self
        per = self.scale[:, None]
        return replace(self, first=self.first / per, first_std=self.first_std / per,
                       home=self.home / per, service=np.zeros_like(self.service),
                       scale=np.ones_like(self.scale), unit="m")

    def between_for(self, vehicle: int) -> FloatArray:
        """Vehicle ``vehicle``'s task-to-task legs (n, n), in ``unit``."""
        out: FloatArray = self.between * float(self.scale[vehicle])
        return out

    @property
    def m(self) -> int:
        return len(self.vehicle_ids)

    @property
    def n(self) -> int:
        return len(self.task_ids)


def _array(value: object, name: str, shape: tuple[int, ...] | None = None) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if shape is not None and a.shape != shape:
        raise InputError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: not finite")
    return a


def leg_costs(vehicles: Sequence[RouteVehicle], tasks: Sequence[RouteTask], *,
              cost: str = "distance", default_speed_m_s: float | None = None,
              dim: int = 2) -> LegCosts:
    """Expected leg costs of ``vehicles`` and ``tasks`` on the first ``dim`` axes (2: the
    horizontal plane, as the daemon allocates).

    Raises InputError naming what is wrong: an unknown cost, a travel time without a speed, a
    shape, a NaN, a duplicate id, a negative service time or prize.
    """
    if cost not in COSTS:
        raise InputError(f"cost: expected one of {COSTS}, got {cost!r}")
    for kind, ids in (("vehicle", [v.id for v in vehicles]), ("task", [t.id for t in tasks])):
        if len(set(ids)) != len(ids):
            raise InputError(f"{kind} ids must be unique")
    m, n = len(vehicles), len(tasks)
    if m == 0:
        raise InputError("no vehicles")
    speeds = np.ones(m)
    if cost == "travel_time":
        for i, v in enumerate(vehicles):
            speed = v.speed_m_s if v.speed_m_s is not None else default_speed_m_s
            if speed is None or not speed > 0:
                raise InputError(f"vehicle {v.id}: travel_time needs a speed > 0")
            speeds[i] = speed
    for t in tasks:
        if not (t.service_s >= 0 and np.isfinite(t.service_s)):
            raise InputError(f"task {t.id}: service_s must be >= 0, got {t.service_s!r}")
        if t.prize is not None and not (t.prize >= 0 and np.isfinite(t.prize)):
            raise InputError(f"task {t.id}: prize must be >= 0 (or none), got {t.prize!r}")
    prize = np.array([np.inf if t.prize is None else float(t.prize) for t in tasks])
    if n == 0:
        empty = np.zeros((m, 0))
        return LegCosts(vehicle_ids=tuple(v.id for v in vehicles), task_ids=(), first=empty,
                        first_std=empty, between=np.zeros((0, 0)), scale=1.0 / speeds, home=empty,
                        service=np.zeros(0), prize=prize, unit="m" if cost == "distance" else "s")
    d = dim
    vs = [Vehicle(id=v.id, position_m=_array(v.position_m, f"vehicle {v.id}.position_m")[:d],
                  covariance_m2=_array(v.covariance_m2, f"vehicle {v.id}.covariance_m2")[:d, :d])
          for v in vehicles]
    ts = [Task(id=t.id, position_m=_array(t.position_m, f"task {t.id}.position_m")[:d],
               covariance_m2=None if t.covariance_m2 is None else
               _array(t.covariance_m2, f"task {t.id}.covariance_m2")[:d, :d]) for t in tasks]
    distance = DistanceCost()
    moments = expected_cost_sigma(Problem.build(vs, ts), distance)
    first = moments.mean
    # Task to task: the "vehicle" is the task it leaves (its covariance, or exact).
    zero = np.zeros((d, d))
    as_vehicles = [Vehicle(id=t.id, position_m=t.position_m,
                           covariance_m2=zero if t.covariance_m2 is None else t.covariance_m2)
                   for t in ts]
    between = expected_cost_sigma(Problem.build(as_vehicles, ts), distance).mean.copy()
    np.fill_diagonal(between, 0.0)
    home = np.zeros((m, n))
    for i, v in enumerate(vehicles):
        if v.home_m is not None:
            h = _array(v.home_m, f"vehicle {v.id}.home_m")[:d]
            home[i] = expected_cost_sigma(
                Problem.build(as_vehicles, [Task(id="home", position_m=h)]), distance).mean[:, 0]
    scale = 1.0 / speeds
    service = np.zeros(n) if cost == "distance" else np.array([t.service_s for t in tasks])
    return LegCosts(vehicle_ids=tuple(v.id for v in vehicles), task_ids=tuple(t.id for t in tasks),
                    first=first * scale[:, None], first_std=moments.std * scale[:, None],
                    between=between, scale=scale,
                    home=home * scale[:, None], service=service, prize=prize,
                    unit="m" if cost == "distance" else "s")


def route_cost(legs: LegCosts, vehicle: int, route: Sequence[int]) -> float:
    """The expected cost of vehicle ``vehicle`` flying tasks ``route`` (indices) in order: first
    leg, the legs between, service, and home (0 for an empty route: it stays)."""
    if not route:
        return 0.0
    scale = float(legs.scale[vehicle])
    total = float(legs.first[vehicle, route[0]]) + float(legs.service[route[0]])
    for a, b in itertools.pairwise(route):
        total += float(legs.between[a, b]) * scale + float(legs.service[b])
    return total + float(legs.home[vehicle, route[-1]])


def plan_cost(legs: LegCosts, routes: Mapping[int, Sequence[int]]) -> tuple[float, float, float]:
    """(total route cost, makespan: the costliest route, prizes of the tasks left out)."""
    costs = [route_cost(legs, i, r) for i, r in routes.items()]
    visited = {j for r in routes.values() for j in r}
    left = float(sum(legs.prize[j] for j in range(legs.n) if j not in visited))
    return float(sum(costs)), max(costs, default=0.0), left
