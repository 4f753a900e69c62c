"""Cost models f_C: from vehicle and task positions to the cost matrix c_ij.

A cost model is evaluated on batches: vehicle positions ``(..., m, d)`` and task positions
``(..., n, d)`` (leading axes broadcast) give costs ``(..., m, n)``. Every policy evaluates the same
model at sigma points or samples, so a model must be a plain vectorised function of positions.
Forbidden pairs are applied by the caller, not here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final, Protocol

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc.problem import FloatArray, Problem
from gcs_alloc.alloc.turning import TurningTimeCost
from gcs_alloc.errors import InputError

if TYPE_CHECKING:
    from gcs_alloc.geofence import FenceRules

#: The unit of each named cost model's figures (the names :func:`make_cost` takes).
COST_UNITS: Final[Mapping[str, str]] = {"distance": "m", "travel_time": "s"}


class CostModel(Protocol):
    """Vectorised cost: ``(..., m, d)`` vehicles and ``(..., n, d)`` tasks to ``(..., m, n)``."""

    @property
    def name(self) -> str: ...

    def __call__(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray: ...


def _distance(vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
    # One coordinate at a time: no (..., m, n, d) temporary, and every element is computed the
    # same way whatever the batch shape, so a sigma point's costs do not depend on how it was
    # batched (the fast and naive framework paths must see identical numbers).
    acc: FloatArray | None = None
    for k in range(vehicle_pos_m.shape[-1]):
        t = vehicle_pos_m[..., :, None, k] - task_pos_m[..., None, :, k]
        t *= t
        acc = t if acc is None else np.add(acc, t, out=acc if acc.shape == t.shape else None)
    assert acc is not None
    return np.sqrt(acc)


@dataclass(frozen=True, slots=True)
class DistanceCost:
    """Straight-line distance in metres between vehicle and task."""

    @property
    def name(self) -> str:
        return "distance"

    def __call__(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
        return _distance(vehicle_pos_m, task_pos_m)


@dataclass(frozen=True, slots=True, eq=False)
class TravelTimeCost:
    """Straight-line travel time in seconds at each vehicle's cruise speed ``speed_m_s`` (m,)."""

    speed_m_s: FloatArray

    @property
    def name(self) -> str:
        return "travel_time"

    def __call__(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
        return _distance(vehicle_pos_m, task_pos_m) / self.speed_m_s[:, None]


@dataclass(frozen=True, slots=True, eq=False)
class DetourCost:
    """A cost model plus a fixed extra per (vehicle, task) pair, in the model's unit: the way
    round a fence beyond the straight line, taken at the mean positions (``gcs_alloc.geofence``).

    E[c + k] = E[c] + k, so the expected cost of a pair is its straight expected cost plus its
    detour at the means; the detour's own dependence on where the vehicle really is is ignored
    (docs/method-routes.md, "Fences"). ``extra`` has shape (m, n) for the whole problem: a call
    on a subset of the problem's vehicles or tasks (the paper framework's chunks of more than a
    few hundred vehicles, its uncertain-task columns) is refused, not guessed; the columns one
    asks for are :func:`columns_of`'s.
    """

    base: CostModel
    extra: FloatArray

    @property
    def name(self) -> str:
        return self.base.name

    def __call__(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
        c = self.base(vehicle_pos_m, task_pos_m)
        if c.shape[-2:] != self.extra.shape:
            raise InputError(f"detour costs are for the whole (m, n) = {self.extra.shape} "
                             f"problem, not a part {c.shape[-2:]}")
        out: FloatArray = c + self.extra
        return out


def columns_of(cost: CostModel, cols: NDArray[np.bool_]) -> CostModel:
    """``cost`` for the tasks ``cols`` only (a boolean mask over the problem's tasks):
    a :class:`DetourCost` keeps those columns of its extra, the others cost any positions."""
    if isinstance(cost, DetourCost):
        return DetourCost(cost.base, cost.extra[:, cols])
    return cost


def with_detours(cost: CostModel, problem: Problem, extra_m: FloatArray) -> CostModel:
    """``cost`` plus ``extra_m`` (m, n) metres per pair (a fence's way round beyond the
    straight line, ``FenceRules.legs_m`` at the means), in the cost's unit: metres, or seconds
    at each vehicle's speed for travel time. ``cost`` itself where nothing is extra."""
    extra = np.asarray(extra_m, dtype=np.float64)
    if extra.shape != (problem.m, problem.n):
        raise InputError(f"detours: expected shape {(problem.m, problem.n)}, got {extra.shape}")
    if not extra.any():
        return cost
    if isinstance(cost, TravelTimeCost | TurningTimeCost):
        extra = extra / cost.speed_m_s[:, None]
    return DetourCost(cost, extra)


def fenced_cost(cost: CostModel, problem: Problem, fences: FenceRules | None) -> CostModel:
    """The single-task cost with the fences' detours (``crossing = "around"``): each pair's
    straight expected cost plus its way round beyond the straight line at the means (a pair
    with no way is a forbidden pair, the caller's). Shared with replay."""
    if fences is None or fences.crossing != "around":
        return cost
    extra, _ = fences.legs_m(problem.vehicle_mean_m[:, :2], problem.task_mean_m[:, :2])
    return with_detours(cost, problem, extra)


@dataclass(frozen=True, slots=True, eq=False)
class TurningDistanceCost:
    """The length in metres of each vehicle's shortest path to the task as it can turn
    (:class:`~gcs_alloc.alloc.turning.TurningTimeCost` at 1 m/s): the straight distance for a
    vehicle with radius 0."""

    turning: TurningTimeCost

    @property
    def name(self) -> str:
        return "distance"

    def __call__(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
        return self.turning.length_m(vehicle_pos_m, task_pos_m)


def make_cost(name: str, problem: Problem, default_speed_m_s: float | None = None) -> CostModel:
    """The cost model called ``name`` ("distance" or "travel_time") for ``problem``.

    Travel time needs every vehicle's ``speed_m_s`` or a ``default_speed_m_s``. A problem whose
    vehicles have turning radii (fixed-wing aircraft) gets the turning model of
    :mod:`gcs_alloc.alloc.turning`, in metres or seconds; the others' rows are unchanged.
    """
    def turning(speeds_m_s: FloatArray) -> TurningTimeCost | None:
        if problem.turn_radius_m is None or problem.heading_rad is None:  # set together
            return None
        heading = np.nan_to_num(problem.heading_rad, nan=0.0)  # its radius is 0 where NaN
        return TurningTimeCost(heading, problem.turn_radius_m, speeds_m_s)

    if name == "distance":
        unit = turning(np.ones(problem.m))
        return DistanceCost() if unit is None else TurningDistanceCost(unit)
    if name == "travel_time":
        speeds = np.array(problem.speed_m_s, dtype=np.float64)
        missing = np.isnan(speeds)
        if np.any(missing):
            if default_speed_m_s is None:
                vid = problem.vehicle_ids[int(np.flatnonzero(missing)[0])]
                raise InputError(
                    f"cost travel_time: vehicle {vid!r} has no speed_m_s and no default_speed_m_s"
                )
            if not (np.isfinite(default_speed_m_s) and default_speed_m_s > 0):
                raise InputError("cost travel_time: default_speed_m_s must be a positive number")
            speeds[missing] = default_speed_m_s
        timed = turning(speeds)
        return TravelTimeCost(speeds) if timed is None else timed
    raise InputError(f"cost: unknown cost {name!r} (expected 'distance' or 'travel_time')")
