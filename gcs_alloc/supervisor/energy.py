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

What it must not do: no I/O, no clock (``now_s`` comes in), no MAVLink decoding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs_alloc.energy import EnergyModel, EnergyPrior

__all__ = ["BatteryView", "EnergyBook"]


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
    anchor_pct: float | None = None  # the reading at the last change (None: none yet)
    distance_m: float = 0.0  # since the last change
    airborne_s: float = 0.0
    last_s: float | None = None
    airborne: bool = False
    speed_m_s: float = 0.0


class EnergyBook:
    """Per-vehicle battery state and consumption model."""

    def __init__(self, prior: EnergyPrior, *, max_gap_s: float = 10.0) -> None:
        self.prior = prior
        self.max_gap_s = max_gap_s
        self._tracks: dict[int, _Track] = {}

    def view(self, sysid: int) -> BatteryView | None:
        """None until the vehicle has reported its remaining charge."""
        track = self._tracks.get(sysid)
        if track is None or track.remaining_pct is None:
            return None
        return BatteryView(remaining_pct=track.remaining_pct, model=track.model,
                           learned_from=track.model.observations)

    def motion(self, sysid: int, *, speed_m_s: float, airborne: bool, now_s: float) -> None:
        """The vehicle's ground speed and whether it is airborne, as of ``now_s``."""
        track = self._track(sysid)
        self._advance(track, now_s)
        track.speed_m_s = speed_m_s if math.isfinite(speed_m_s) and speed_m_s >= 0 else 0.0
        track.airborne = airborne

    def battery(self, sysid: int, *, remaining_pct: float, now_s: float) -> None:
        """A reading of the remaining charge (0-100 %)."""
        track = self._track(sysid)
        self._advance(track, now_s)
        if track.remaining_pct is not None and remaining_pct != track.remaining_pct:
            # The reading changed: an increment closes (the first change only opens one: how
            # far into its percent the first reading was is unknown).
            if track.anchor_pct is not None:
                used = track.anchor_pct - remaining_pct
                if used > 0 and track.airborne_s > 0:
                    track.model = track.model.updated(track.distance_m, track.airborne_s, used)
            # A rise (a battery swap, a reboot's new estimate) only restarts the counting.
            track.anchor_pct = remaining_pct
            track.distance_m = track.airborne_s = 0.0
        track.remaining_pct = remaining_pct

    def _track(self, sysid: int) -> _Track:
        if sysid not in self._tracks:
            self._tracks[sysid] = _Track(model=self.prior.model())
        return self._tracks[sysid]

    def _advance(self, track: _Track, now_s: float) -> None:
        if track.last_s is not None:
            dt = now_s - track.last_s
            if dt > self.max_gap_s:  # silent: what it used meanwhile is not this flight's
                track.anchor_pct = None
                track.distance_m = track.airborne_s = 0.0
            elif dt > 0 and track.airborne:
                track.distance_m += track.speed_m_s * dt
                track.airborne_s += dt
        track.last_s = now_s
