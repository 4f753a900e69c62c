"""Each vehicle's battery as the supervisor knows it: what is left, and its consumption learned
from its own telemetry (``gcs_alloc.energy``). A sans-I/O part: told facts, answers questions.

What it learns from: the battery's remaining percentage (SYS_STATUS ``battery_remaining``, an
integer) and, between two readings, how far the vehicle flew (its ground speed × time, from
GLOBAL_POSITION_INT's velocity: integrating noisy positions would add their noise as distance)
and how long it was airborne (armed and off the ground). An increment is closed each time the
reading *changes*: between two changes of an integer reading the vehicle used the difference
between them, whatever the rounding (it changed at the same place in each percent), so the
quantisation does not bias the fit. An increment longer than ``max_gap_s`` without a reading
(the link was lost) is dropped rather than learned from.

Each decision asks it to :meth:`EnergyBook.assess` the eligible vehicles against the open
tasks: the (vehicle, task) pairs whose flight there and home (where it was last seen on the
ground) would land it below its reserve with probability more than epsilon — the decision's
forbidden pairs — and each vehicle's figures for the status and the log.

What it must not do: no I/O, no clock (``now_s`` comes in), no MAVLink decoding.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.energy import EnergyModel, EnergyPrior, max_route_distance_m, route_energy
from gcs_alloc.geofence import FenceRules

__all__ = ["Assessment", "BatteryView", "EnergyBook", "Flier"]

_NORMAL = NormalDist()


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Flier:
    """A vehicle as a decision sees it: where it is (mean, covariance; local ENU m), its speed."""

    sysid: int
    mean_enu_m: FloatArray
    cov_enu_m2: FloatArray
    speed_m_s: float
    #: Seconds airborne beyond the legs for this vehicle (None: the call's ``extra_s``).
    extra_s: float | None = None
    #: Seconds each task visited adds beyond its leg at cruise (slowing down to reach it,
    #: speeding up after), and how unsure that is (one sigma, each visit apart).
    visit_s: float = 0.0
    visit_sd_s: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Assessment:
    """What batteries make of one decision: the forbidden (vehicle, task) pairs and, per vehicle,
    its figures (``figures``: JSON-ready; ``for_plan`` adds those of its planned task)."""

    forbidden: tuple[tuple[int, str], ...]
    figures: dict[int, dict[str, Any]]
    #: Per vehicle, the margin left above the reserve and its sd for every task of ``_index``.
    _margins: dict[int, tuple[FloatArray, FloatArray]] = field(default_factory=dict)
    _index: dict[str, int] = field(default_factory=dict)

    def for_plan(self, plan: Mapping[int, str | None]) -> dict[int, dict[str, Any]]:
        """``figures`` with, for each vehicle's planned task, ``task``, ``p_return_with_reserve``
        and the predicted ``end_pct`` at home (the per-task figures are not kept: at 200 tasks
        they would fill the status file)."""
        out = {}
        for sysid, fig in self.figures.items():
            fig = dict(fig)
            task = plan.get(sysid)
            j = self._index.get(task) if task is not None else None
            if j is not None and sysid in self._margins:
                margin, sd = (float(a[j]) for a in self._margins[sysid])
                fig["task"] = task
                fig["p_return_with_reserve"] = (1.0 if margin >= 0 else 0.0) if sd == 0 \
                    else _NORMAL.cdf(margin / sd)
                fig["end_pct"] = margin + fig["reserve_pct"]
            out[sysid] = fig
        return out


@dataclass(frozen=True, slots=True, kw_only=True)
class BatteryView:
    """What the book knows of one vehicle's battery now."""

    remaining_pct: float
    model: EnergyModel
    learned_from: int


@dataclass(slots=True)
class _Track:
    model: EnergyModel
    remaining_pct: float | None = None  # the latest reading
    anchor_pct: float | None = None  # the reading at the last new low (None: none yet)
    low_pct: float | None = None  # the lowest reading since the counting (re)started
    distance_m: float = 0.0  # since the last change
    airborne_s: float = 0.0
    last_s: float | None = None
    airborne: bool = False
    speed_m_s: float = 0.0
    climbing: bool = False
    climb_s: float = 0.0  # of airborne_s, climbing or descending (what extra_s pays for)
    cruise_m_s: float | None = None  # its level-flight ground speed when moving, smoothed
    moving_since_s: float | None = None  # when it first moved in level flight


def _beyond_s(flier: Flier, extra_s: float) -> float:
    """Its seconds airborne beyond the legs: its own, else the call's."""
    return extra_s if flier.extra_s is None else flier.extra_s


def _position_var(flier: Flier) -> float:
    """The variance of its distance to anywhere, from its position's covariance (m²)."""
    d = int(np.asarray(flier.mean_enu_m).shape[0])
    return float(np.trace(np.asarray(flier.cov_enu_m2)[:d, :d])) / d


class EnergyBook:
    """Per-vehicle battery state and consumption model."""

    def __init__(self, prior: EnergyPrior, *, max_gap_s: float = 10.0,
                 max_climb_share: float = 0.25,
                 vehicle_priors: Mapping[int, EnergyPrior] | None = None) -> None:
        self.prior = prior
        self.vehicle_priors = dict(vehicle_priors or {})
        self.max_gap_s = max_gap_s
        self.max_climb_share = max_climb_share
        self.max_rise_pct = 3.0  # a rise up to this is the estimate wavering, not a new battery
        self.moving_m_s = 2.0  # slower is a hover or a turn, not cruise
        # Cruise is the speed a vehicle holds between tasks (slowing down at each is visit_s):
        # a faster sample pulls the estimate up quickly, a slower one (accelerating, braking)
        # barely down; none is trusted before this many seconds of level flight while moving.
        self.cruise_gain_up = 0.3
        self.cruise_gain_down = 0.01
        self.cruise_after_s = 2.0
        self._tracks: dict[int, _Track] = {}
        self._homes: dict[int, FloatArray] = {}

    def prior_of(self, sysid: int) -> EnergyPrior:
        """Vehicle ``sysid``'s prior and reserve: its own, else the fleet's."""
        return self.vehicle_priors.get(sysid, self.prior)

    def ground(self, sysid: int, enu_m: FloatArray) -> None:
        """The vehicle is on the ground, disarmed, at ``enu_m``: its home for the way back."""
        self._homes[sysid] = np.array(enu_m, dtype=float)

    def home_of(self, sysid: int) -> FloatArray | None:
        """Where ``sysid`` last stood disarmed (ENU), or None."""
        return self._homes.get(sysid)

    def assess(self, fliers: Sequence[Flier], tasks: Sequence[tuple[str, FloatArray]], *,
               epsilon: float, extra_s: float,
               service_s: Sequence[float] | None = None,
               fences: FenceRules | None = None) -> Assessment:
        """The pairs a battery rules out — P(fly to the task, come home, land with the reserve)
        < 1 − ``epsilon``, i.e. the margin left is under z(1 − epsilon) standard deviations of
        the predicted use (``gcs_alloc.energy``; one numpy pass per vehicle) — and the figures
        of each vehicle with a battery reading. ``tasks``: (id, place) on the fliers' axes;
        ``service_s``: the seconds spent at each (none: 0); ``fences``: the way there and the
        way home go round them (``around``: their extra metres count)."""
        if not tasks:
            return Assessment(forbidden=(), figures={})
        ids = [tid for tid, _ in tasks]
        where = np.array([np.asarray(p, dtype=float) for _, p in tasks])
        service = np.zeros(len(ids)) if service_s is None else np.asarray(service_s, dtype=float)
        d = where.shape[1]
        z = _NORMAL.inv_cdf(1.0 - epsilon)
        forbidden: list[tuple[int, str]] = []
        figures: dict[int, dict[str, Any]] = {}
        margins: dict[int, tuple[FloatArray, FloatArray]] = {}
        for v in fliers:
            view = self.view(v.sysid)
            if view is None:
                continue
            reserve = self.prior_of(v.sysid).reserve_pct
            mean = np.asarray(v.mean_enu_m, dtype=float)[:d]
            home = self._homes.get(v.sysid, mean)[:d]
            dist = np.linalg.norm(where - mean, axis=1) + np.linalg.norm(home - where, axis=1)
            if fences is not None and fences.crossing == "around":
                there, _ = fences.legs_m(mean[None, :2], where[:, :2])
                back, _ = fences.legs_m(home[None, :2], where[:, :2])
                dist = dist + there[0] + back[0]
            time_s = dist / v.speed_m_s + _beyond_s(v, extra_s) + v.visit_s + service
            model = view.model
            used, var = model.predict_many(dist, time_s, _position_var(v), 1.0 / v.speed_m_s,
                                           v.visit_sd_s**2)
            sd = np.sqrt(np.maximum(var, 0.0))
            margin = view.remaining_pct - reserve - used
            ruled_out = margin < z * sd
            forbidden += [(v.sysid, t) for t, no in zip(ids, ruled_out, strict=True) if no]
            margins[v.sysid] = (margin, sd)
            figures[v.sysid] = {
                "remaining_pct": view.remaining_pct, "learned_from": view.learned_from,
                "per_m_pct": float(model.mean[0]), "per_s_pct": float(model.mean[1]),
                "reserve_pct": reserve, "tasks_ruled_out": int(ruled_out.sum()),
                "best_p_return_with_reserve": float(_NORMAL.cdf(float(np.max(
                    margin / np.maximum(sd, 1e-12)))))}
        return Assessment(forbidden=tuple(forbidden), figures=figures, _margins=margins,
                          _index={t: j for j, t in enumerate(ids)})

    def limits(self, fliers: Sequence[Flier], *, epsilon: float, extra_s: float
               ) -> tuple[dict[int, float], dict[int, tuple[float, ...]]]:
        """For routes: each flier's longest route (m, the way home included) whose
        P(return with reserve) is at least 1 − ``epsilon`` (``max_route_distance_m``, its
        position's spread in it), and where that way home ends (where it took off, else where
        it is). Fliers without a battery reading have no limit."""
        most: dict[int, float] = {}
        homes: dict[int, tuple[float, ...]] = {}
        for v in fliers:
            view = self.view(v.sysid)
            if view is None:
                continue
            mean = np.asarray(v.mean_enu_m, dtype=float)
            most[v.sysid] = max_route_distance_m(
                view.model, remaining_pct=view.remaining_pct, speed_m_s=v.speed_m_s,
                reserve_pct=self.prior_of(v.sysid).reserve_pct, epsilon=epsilon,
                distance_var_m2=_position_var(v), extra_s=_beyond_s(v, extra_s))
            homes[v.sysid] = tuple(float(x) for x in self._homes.get(v.sysid, mean)[:mean.size])
        return most, homes

    def route_figures(self, flier: Flier, route_m: float, *, extra_s: float, visits: int = 0,
                      service_s: float = 0.0) -> dict[str, Any]:
        """What flying ``route_m`` (the way home included) through ``visits`` tasks, with
        ``service_s`` seconds at them, leaves: ``p_return_with_reserve`` and the predicted
        ``end_pct`` (empty without a battery reading)."""
        view = self.view(flier.sysid)
        if view is None:
            return {}
        e = route_energy(view.model, remaining_pct=view.remaining_pct, distance_m=route_m,
                         distance_var_m2=_position_var(flier), speed_m_s=flier.speed_m_s,
                         extra_s=_beyond_s(flier, extra_s) + visits * flier.visit_s + service_s,
                         extra_var_s2=visits * flier.visit_sd_s**2,
                         reserve_pct=self.prior_of(flier.sysid).reserve_pct)
        return {"route_m": route_m, "p_return_with_reserve": e.p_return_with_reserve,
                "end_pct": e.end_pct, "end_sd_pct": e.used_sd_pct}

    def view(self, sysid: int) -> BatteryView | None:
        """None until the vehicle has reported its remaining charge. The charge is the lowest
        reading since the counting began (a wavering estimate's upper percent is not trusted)."""
        track = self._tracks.get(sysid)
        if track is None or track.remaining_pct is None:
            return None
        low = track.remaining_pct if track.low_pct is None else track.low_pct
        return BatteryView(remaining_pct=min(track.remaining_pct, low), model=track.model,
                           learned_from=track.model.observations)

    def motion(self, sysid: int, *, speed_m_s: float, airborne: bool, now_s: float,
               climbing: bool = False) -> None:
        """The vehicle's ground speed, whether it is airborne and whether it climbs or descends
        (a takeoff, a landing: what ``extra_s`` pays for, not the legs), as of ``now_s``."""
        track = self._track(sysid)
        self._advance(track, now_s)
        track.speed_m_s = speed_m_s if math.isfinite(speed_m_s) and speed_m_s >= 0 else 0.0
        track.airborne = airborne
        track.climbing = climbing
        if airborne and not climbing and track.speed_m_s >= self.moving_m_s:
            if track.moving_since_s is None:
                track.moving_since_s = now_s
            old = track.cruise_m_s
            gain = self.cruise_gain_up if old is None or track.speed_m_s > old \
                else self.cruise_gain_down
            track.cruise_m_s = track.speed_m_s if old is None else \
                old + gain * (track.speed_m_s - old)

    def cruise_m_s(self, sysid: int) -> float | None:
        """The vehicle's own cruise speed, from its level flight while moving (None: not seen
        yet): how long its legs take (ArduCopter SITL flies 10 m/s where a config might guess
        5)."""
        track = self._tracks.get(sysid)
        if track is None or track.moving_since_s is None or track.last_s is None \
                or track.last_s - track.moving_since_s < self.cruise_after_s:
            return None
        return track.cruise_m_s

    def battery(self, sysid: int, *, remaining_pct: float, now_s: float,
                reading_sd_pct: float = 0.0) -> None:
        """A reading of the remaining charge (0-100 %).

        The charge only falls in flight; an estimate that wavers by a percent (PX4's, from the
        voltage under a changing load: 98, 99, 98, 97, 98, ...) would, counted as it comes, make
        each return to the lower percent look like a percent used in two seconds. So an
        increment closes only at a new low, over the time since the last new low; a rise of up
        to ``max_rise_pct`` is the estimate wavering and is not counted; a larger one (a
        battery swap, a reboot's new estimate) restarts the counting. ``reading_sd_pct``: how
        far the reading may be from the truth where it changes (an estimate from the voltage
        alone), which each increment's weight allows for."""
        track = self._track(sysid)
        self._advance(track, now_s)
        low = track.low_pct
        if track.remaining_pct is not None and low is not None and remaining_pct != low \
                and not 0 < remaining_pct - low <= self.max_rise_pct:
            # A new low: an increment closes (the first change only opens one: how far into its
            # percent the first reading was is unknown).
            if track.anchor_pct is not None and remaining_pct < low:
                used = track.anchor_pct - remaining_pct
                # The model is of level flight: an increment mostly climbing or descending (a
                # takeoff draws ~1.5x a hover's current on ArduCopter SITL) teaches it nothing.
                level = track.climb_s <= self.max_climb_share * track.airborne_s
                if used > 0 and track.airborne_s > 0 and level:
                    track.model = track.model.updated(track.distance_m, track.airborne_s, used,
                                                      reading_sd_pct**2)
            track.anchor_pct = remaining_pct if remaining_pct < low else None
            track.low_pct = remaining_pct
            track.distance_m = track.airborne_s = track.climb_s = 0.0
        if track.low_pct is None:
            track.low_pct = remaining_pct
        track.remaining_pct = remaining_pct

    def _track(self, sysid: int) -> _Track:
        if sysid not in self._tracks:
            self._tracks[sysid] = _Track(model=self.prior_of(sysid).model())
        return self._tracks[sysid]

    def _advance(self, track: _Track, now_s: float) -> None:
        if track.last_s is not None:
            dt = now_s - track.last_s
            if dt > self.max_gap_s:  # silent: what it used meanwhile is not this flight's
                track.anchor_pct = None
                track.distance_m = track.airborne_s = track.climb_s = 0.0
            elif dt > 0 and track.airborne:
                track.distance_m += track.speed_m_s * dt
                track.airborne_s += dt
                if track.climbing:
                    track.climb_s += dt
        track.last_s = now_s
