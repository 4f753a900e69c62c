"""The supervisor's battery concern, one part of it: readings in, what a decision may plan out.

What this is for: :class:`FleetBatteries` keeps each vehicle's charge and learned consumption
(``EnergyBook``) from its telemetry — BATTERY_STATUS once a vehicle sends one, SYS_STATUS
otherwise; ground speed and whether it is airborne from its position and HEARTBEAT — and answers
the decision's questions: which (vehicle, task) pairs a battery rules out (``assess``), with
routes each vehicle's longest safe route (``limits``), and the figures of the plan as decided
(``decided``: per vehicle its charge, learned consumption and P(return with reserve) for its
task or whole route) that the status file and the log's ``energy`` events show.

What it must not do: no I/O, no clock, no actions; the supervisor logs, tells and sends home.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs_alloc.mavlink_vocab import MavAutopilot
from gcs_alloc.supervisor.energy import Assessment, EnergyBook, Flier
from gcs_alloc.supervisor.policy import EnergyPolicy
from gcs_alloc.supervisor.routing import BatteryLimits
from gcs_alloc.telemetry.registry import VehicleRegistry
from gcs_alloc.telemetry.state import VehicleKey

if TYPE_CHECKING:  # annotations only: the engine's types
    from gcs_alloc.geofence import FenceRules
    from gcs_alloc.supervisor.engine import EngineDecision, TaskSpec, VehicleInput

__all__ = ["CLIMBING_M_S", "FleetBatteries"]

#: Faster than this up or down is a takeoff or a landing, not level flight, m/s.
CLIMBING_M_S = 0.5


class FleetBatteries:
    """Batteries of the fleet (see the module docstring)."""

    def __init__(self, policy: EnergyPolicy, registry: VehicleRegistry, *, horizontal: bool,
                 default_speed_m_s: float | None) -> None:
        self.policy = policy
        self.book = EnergyBook(policy.prior, vehicle_priors=policy.vehicle_priors)
        self._registry = registry
        self._dim = 2 if horizontal else 3
        self._speed = default_speed_m_s or policy.speed_m_s
        self._from_battery_status: set[int] = set()
        #: The last decision's figures, per vehicle (JSON-ready).
        self.figures: dict[int, dict[str, Any]] = {}

    # --- readings -------------------------------------------------------------------------------

    def observe(self, sysid: int, kind: str, now_s: float, *, armed: bool) -> None:
        """A SYS_STATUS, BATTERY_STATUS or GLOBAL_POSITION_INT of ``sysid`` was ingested."""
        if not self.policy.enabled:
            return
        key = VehicleKey(sysid, 1)
        if kind == "BATTERY_STATUS":  # the battery's own message: preferred once it says
            battery = self._registry.battery_status(key)
            if battery is not None and battery.remaining_pct is not None:
                self._from_battery_status.add(sysid)
                self.book.battery(sysid, remaining_pct=float(battery.remaining_pct), now_s=now_s,
                                  reading_sd_pct=self._reading_sd(battery.current_a))
            return
        if kind == "SYS_STATUS":
            status = self._registry.sys_status(key)
            if status is not None and status.battery_remaining_pct is not None \
                    and sysid not in self._from_battery_status:
                self.book.battery(sysid, remaining_pct=float(status.battery_remaining_pct),
                                  now_s=now_s,
                                  reading_sd_pct=self._reading_sd(status.battery_current_a))
            return
        motion = self._registry.motion(key)  # not the whole state: no covariance needed here
        if motion is None or motion.position_enu_m is None:
            return
        low = motion.alt_rel_m < self.policy.airborne_alt_m
        if not armed and low:
            self.book.ground(sysid, motion.position_enu_m)  # where it took off: its way back
        v = motion.velocity_enu_m_s
        self.book.motion(sysid, speed_m_s=float(math.hypot(v[0], v[1])),
                         airborne=armed and not low, now_s=now_s,
                         climbing=abs(float(v[2])) > CLIMBING_M_S)

    def _reading_sd(self, current_a: float | None) -> float:
        """How unsure a charge reading is where it changes: exact when counted from a measured
        current; else (PX4 SIH says -1 A, flying or not) the autopilot's estimate from the
        voltage, which wavers under load (``voltage_reading_sd_pct``)."""
        return 0.0 if (current_a or 0.0) > 0.0 else self.policy.voltage_reading_sd_pct

    def readings(self, sysid: int) -> dict[str, Any]:
        """What the vehicle's BATTERY_STATUS says beside the percentage (for the operator)."""
        b = self._registry.battery_status(VehicleKey(sysid, 1))
        cruise = {"cruise_m_s": self.book.cruise_m_s(sysid)}
        if b is None:
            return {"battery_source": "SYS_STATUS", **cruise}
        return {"battery_source": "BATTERY_STATUS", **cruise, "voltage_v": b.voltage_v,
                "current_a": b.current_a, "consumed_mah": b.consumed_mah,
                "consumed_wh": b.consumed_wh, "time_remaining_s": b.time_remaining_s}

    def status(self) -> dict[str, Any]:
        """The status file's ``energy``: the last decision's figures and the latest readings."""
        return {str(k): {**e, **self.readings(k)} for k, e in sorted(self.figures.items())}

    # --- a decision -----------------------------------------------------------------------------

    def fliers(self, vehicles: Sequence[VehicleInput]) -> list[Flier]:
        """The decision's vehicles as the energy model sees them (speed, time beyond the legs
        by autopilot: its RTL's climb and landing)."""
        d = self._dim
        return [Flier(sysid=v.sysid, mean_enu_m=np.asarray(v.mean_enu_m)[:d],
                      cov_enu_m2=np.asarray(v.cov_enu_m2)[:d, :d],
                      speed_m_s=v.speed_m_s or self.book.cruise_m_s(v.sysid) or self._speed,
                      extra_s=self.extra_s(v.sysid), visit_s=self.visit_s(v.sysid),
                      visit_sd_s=self.policy.visit_sd_s)
                for v in vehicles]

    def _by_autopilot(self, sysid: int, px4: float, ardupilot: float, other: float) -> float:
        hb = self._registry.heartbeat(VehicleKey(sysid, 1))
        autopilot = None if hb is None else int(hb.autopilot)
        if autopilot == MavAutopilot.PX4:
            return px4
        return ardupilot if autopilot == MavAutopilot.ARDUPILOTMEGA else other

    def extra_s(self, sysid: int) -> float:
        """Seconds airborne beyond the legs for ``sysid``, by its autopilot (EnergyPolicy)."""
        p = self.policy
        return self._by_autopilot(sysid, p.px4_extra_s, p.ardupilot_extra_s, p.extra_s)

    def visit_s(self, sysid: int) -> float:
        """Seconds each task visited adds for ``sysid``, by its autopilot (EnergyPolicy)."""
        p = self.policy
        return self._by_autopilot(sysid, p.px4_visit_s, p.ardupilot_visit_s, p.visit_s)

    def assess(self, fliers: Sequence[Flier], tasks: Sequence[TaskSpec],
               blocked: Collection[str], fences: FenceRules | None = None) -> Assessment:
        """The pairs batteries rule out and each vehicle's figures (EnergyBook.assess);
        ``fliers``: the decision's vehicles (:meth:`fliers`); ``fences``: the ways round them
        count."""
        if not self.policy.enabled:
            return Assessment(forbidden=(), figures={})
        d = self._dim
        open_tasks = [t for t in tasks if t.id not in blocked]
        return self.book.assess(fliers,
                                [(t.id, np.asarray(t.enu_m, dtype=float)[:d]) for t in open_tasks],
                                epsilon=self.policy.epsilon, extra_s=self.policy.extra_s,
                                service_s=[t.service_s for t in open_tasks], fences=fences)

    def limits(self, fliers: Sequence[Flier], routing: bool) -> BatteryLimits:
        """With routes: each vehicle's longest safe route and its way home (EnergyBook.limits),
        the seconds a visit adds and its speed (a visit's and a service's time as distance)."""
        if not self.policy.enabled or not routing:
            return BatteryLimits()
        most, homes = self.book.limits(fliers, epsilon=self.policy.epsilon,
                                       extra_s=self.policy.extra_s)
        return BatteryLimits(most_m=most, homes=homes,
                             visit_s={f.sysid: f.visit_s for f in fliers if f.sysid in most},
                             speeds_m_s={f.sysid: f.speed_m_s for f in fliers if f.sysid in most})

    def decided(self, fliers: Sequence[Flier], assessment: Assessment,
                out: EngineDecision) -> None:
        """The figures of the plan as decided: for each vehicle's task, or (routes) its route."""
        self.figures = assessment.for_plan(out.plan)
        verdict = out.route_verdict
        if verdict is None or not verdict.route_m or out.route_input is None:
            return
        service = {t.id: t.service_s for t in out.route_input.tasks}
        for f in fliers:
            route_m = verdict.route_m.get(f.sysid)
            fig = self.figures.get(f.sysid)
            if route_m is None or fig is None:
                continue
            fig = {k: v for k, v in fig.items() if k != "task"}
            route = list(out.routes.get(f.sysid, ()))
            fig.update(self.book.route_figures(
                f, route_m, extra_s=self.policy.extra_s, visits=len(route),
                service_s=sum(service.get(t, 0.0) for t in route)))
            fig["route"] = route
            self.figures[f.sysid] = fig
