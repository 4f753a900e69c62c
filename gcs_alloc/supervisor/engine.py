"""The daemon's decision logic: when to replan, what to keep, when a task is done. No I/O.

The shell (``runner``) feeds it the fleet as it stands (each eligible vehicle's propagated mean and
covariance in the local ENU frame) and the time; it answers with a plan — vehicle → task — and
what changed. Everything that makes a daemon livable beside an operator is here, testable with a
hand-advanced clock:

* **Replanning** on a period and on events: a vehicle joins or leaves, a task is done, the task set
  changes.
* **Hysteresis.** A vehicle keeps its task for at least ``min_dwell_s`` after it got it (it and its
  task are taken out of the problem), and the rest of the plan changes only when the new plan
  lowers the expected total cost of the vehicles concerned by more than ``min_improvement``
  (a fraction) — unless the current plan leaves a vehicle idle that could work, or gives a vehicle
  a task that no longer exists, in which case the new plan is taken as it is.
  A plan that is not complete (a vehicle joined, a task appeared) is compared with the incumbent
  *extended*: its pairs kept, the rest assigned at least expected cost; so a joining vehicle does
  not reshuffle everyone else for a marginal gain.
* **Task completion**: MISSION_ITEM_REACHED for the task item, or the vehicle's mean within the
  acceptance radius. A done task leaves the task set and frees its vehicle.
* **Seeding** (a restart): a vehicle found holding the mission of a task enters the plan with
  that pair (:meth:`AllocationEngine.seed`), so it is kept unless a better plan is worth a change.
* **Who is at the controls**: :func:`classify_flight_mode` reads a HEARTBEAT's mode per autopilot
  (ArduCopter ``custom_mode`` numbers; PX4's main/sub mode packing; ``base_mode`` flags for
  others) into manual / automatic, so the shell can hold a piloted vehicle out of the allocation.

It must not read clocks, touch sockets or MAVLink: times come in as ``now_s`` (monotonic seconds).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np

# SciPy ships no type information and the project does not depend on scipy-stubs.
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from gcs_alloc.alloc import (
    Decision,
    PolicyConfig,
    Problem,
    Task,
    Vehicle,
    VehicleOutcome,
    make_cost,
    solve,
)
from gcs_alloc.alloc.costs import CostModel, fenced_cost
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.errors import InputError
from gcs_alloc.geofence import FenceRules
from gcs_alloc.mavlink_vocab import CopterMode, MavAutopilot, MavModeFlag, PlaneMode, RoverMode
from gcs_alloc.supervisor.routing import (
    BatteryLimits,
    RouteInput,
    RoutePolicy,
    RouteVerdict,
    decide_routes,
)
from gcs_alloc.vehicle_types import VehicleType


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class VehicleInput:
    """One eligible vehicle at decision time (already propagated to ``now_s``)."""

    sysid: int
    mean_enu_m: FloatArray
    cov_enu_m2: FloatArray
    covariance_source: str
    speed_m_s: float | None = None
    #: Direction of travel, ENU radians counter-clockwise from east (None: not known).
    heading_rad: float | None = None
    #: The radius it turns on (a fixed-wing's), m; 0: it turns on the spot.
    turn_radius_m: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class TaskSpec:
    """A task in the local ENU frame; ``cov_enu_m2`` None when its position is exact."""

    id: str
    name: str
    enu_m: FloatArray
    cov_enu_m2: FloatArray | None = None
    #: Time held at the task, s (a route's travel-time cost counts it).
    service_s: float = 0.0
    #: None: required; a number: optional, what leaving it out costs (routes only).
    prize: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class EngineConfig:
    """Deciding parameters (see the module docstring)."""

    policy: str = "expected"
    policy_config: PolicyConfig = field(default_factory=PolicyConfig)
    cost: str = "distance"
    default_speed_m_s: float | None = None
    replan_period_s: float = 10.0
    #: No decision sooner than this after the last, s, whatever asks for it (a vehicle joining
    #: or leaving, a task done, a wait over): the events of that time are decided together. A
    #: large fleet's events come several a second, and a decision for each left the daemon no
    #: time to read its telemetry (docs/benchmarks.md#200-vehicles). The first decision waits
    #: for none of it.
    min_interval_s: float = 1.0
    min_improvement: float = 0.05
    min_dwell_s: float = 20.0
    acceptance_radius_m: float = 2.0
    #: Allocate on the horizontal (east, north) plane only: the mission sets every altitude, so a
    #: vehicle's height now says nothing about its cost to reach a task.
    horizontal: bool = True
    #: Routes of many tasks per vehicle (``gcs_alloc.supervisor.routing``); off: one task each.
    routes: RoutePolicy = field(default_factory=RoutePolicy)
    #: Count what a flying vehicle flew toward its task against a plan that turns it round
    #: (:func:`hysteresis`' ``switch_cost``).
    switch_cost: bool = True
    #: A fixed-wing's (and a VTOL's in forward flight) turning radius, m: its cost is the
    #: shortest path it can fly from its heading (gcs_alloc.alloc.turning); 0: straight lines.
    turn_radius_m: float = 50.0

    def __post_init__(self) -> None:
        if not (isinstance(self.turn_radius_m, int | float) and math.isfinite(self.turn_radius_m)
                and self.turn_radius_m >= 0):
            raise InputError(f"turn_radius_m must be a number >= 0, got {self.turn_radius_m!r}")
        if self.replan_period_s <= 0:
            raise InputError("replan_period_s must be > 0")
        if not (isinstance(self.min_interval_s, int | float) and math.isfinite(self.min_interval_s)
                and 0 <= self.min_interval_s <= self.replan_period_s):
            raise InputError(f"min_interval_s must be a number in [0, replan_period_s "
                             f"({self.replan_period_s:g})], got {self.min_interval_s!r}")
        if not 0.0 <= self.min_improvement < 1.0:
            raise InputError("min_improvement must be a fraction in [0, 1)")
        if self.min_dwell_s < 0 or self.acceptance_radius_m <= 0:
            raise InputError("min_dwell_s must be >= 0 and acceptance_radius_m > 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanRow:
    """One line of the operator's table."""

    sysid: int
    task_id: str | None
    expected_cost: float | None
    cost_std: float | None
    #: P(the clairvoyant optimum gives this vehicle this task): calibrated, see alloc.confidence.
    p_pair_optimal: float | None
    #: P(its true cost exceeds ``cost_threshold``).
    p_cost_over: float | None
    #: (1 + cost_margin) × E[cost]: the threshold of ``p_cost_over``, in the cost's unit.
    cost_threshold: float | None
    covariance_source: str
    pinned: bool
    #: Its share of the plan's expected regret, E[its cost − its cost in the clairvoyant
    #: optimum], in the cost's unit (see alloc.confidence); None where not estimated.
    regret: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class EngineDecision:
    """The outcome of one replan.

    ``decision`` is the core's decision for the vehicles that were free to move (None when none
    were), computed from exactly ``solved_vehicles`` and ``solved_tasks``; ``pinned`` are the
    pairs held by the dwell time; ``plan`` is the whole fleet's assignment afterwards; ``changes``
    lists the vehicles whose task changed (old, new); ``kept_incumbent`` says the hysteresis kept
    the previous plan.
    """

    now_s: float
    reason: str
    decision: Decision | None
    plan: Mapping[int, str | None]
    changes: Mapping[int, tuple[str | None, str | None]]
    kept_incumbent: bool
    incumbent_cost: float | None
    candidate_cost: float | None
    rows: tuple[PlanRow, ...]
    solved_vehicles: tuple[VehicleInput, ...] = ()
    solved_tasks: tuple[TaskSpec, ...] = ()
    pinned: Mapping[int, str] = field(default_factory=dict)
    #: The Problem the core solved (None when nothing was free): what the log records for replay.
    problem: Problem | None = None
    #: True for a copy from :meth:`summary`: ``decision``, ``problem`` and the solved inputs were
    #: dropped (None / empty), not "nothing was free".
    summarised: bool = False
    #: The margin of the rows' P(cost over) (``ConfidenceParams.cost_margin``); None when the
    #: probabilities are off or nothing was solved.
    cost_margin: float | None = None
    #: With routes: every vehicle's route afterwards (``plan`` holds each one's first task), and
    #: the route decision's input and verdict (what the log keeps for replay).
    routes: Mapping[int, tuple[str, ...]] = field(default_factory=dict)
    route_input: RouteInput | None = None
    route_verdict: RouteVerdict | None = None
    #: What turning each flying vehicle of the incumbent round was counted to cost in the
    #: hysteresis (vehicle id → the plan's unit); empty: none flying, or none counted.
    switch_cost: Mapping[str, float] = field(default_factory=dict)
    #: The commit gate's verdict (``gcs_alloc.supervisor.commit``: who waits for a fix on its
    #: way, and the figures it weighed), as the log keeps it; None when nothing was weighed.
    commit: Mapping[str, Any] | None = None

    def summary(self) -> EngineDecision:
        """This decision without the core's matrices, the Problem and the solved inputs: what a
        history of many decisions keeps (the MCAP log has them in full). In full a decision
        grows with vehicles × tasks (~107 KiB at 48 × 40, ~1.6 MB at 200 × 200); the summary
        keeps the plan, the changes, the costs and the table (~9 KiB at 48 × 40)."""
        return replace(self, decision=None, problem=None, solved_vehicles=(), solved_tasks=(),
                       route_input=None, summarised=True)

    def table(self) -> str:
        """The compact table an operator reads: vehicle → task, cost, P(optimal pair), P(cost
        over its threshold), its share of the expected regret, source."""
        lines = [(f"{'vehicle':>7}  {'task':<12} {'E[cost]':>9} {'± std':>7} {'P(opt)':>6} "
                  f"{'P(over)':>7} {'regret':>7}  source")]
        for r in self.rows:
            cost = "-" if r.expected_cost is None else f"{r.expected_cost:9.2f}"
            std = "-" if r.cost_std is None else f"{r.cost_std:7.2f}"
            conf = "-" if r.p_pair_optimal is None else f"{r.p_pair_optimal:6.2f}"
            over = "-" if r.p_cost_over is None else f"{r.p_cost_over:7.2f}"
            regret = "-" if r.regret is None else f"{r.regret:7.2f}"
            pin = " (dwell)" if r.pinned else ""
            lines.append(f"{r.sysid:>7}  {r.task_id or '-'!s:<12} {cost:>9} {std:>7} {conf:>6} "
                         f"{over:>7} {regret:>7}  {r.covariance_source}{pin}")
        for sysid, route in sorted(self.routes.items()):
            lines.append(f"route {sysid}: {' > '.join(route)}")
        if self.cost_margin is not None:
            lines.append(f"P(opt): P(the best assignment for the true positions gives it this "
                         f"task); P(over): P(its cost > {1.0 + self.cost_margin:.4g} × E[cost]); "
                         f"regret: its share of E[cost of this plan − cost of that best "
                         f"assignment], in the cost's unit")
        return "\n".join(lines)


# --- who is at the controls ----------------------------------------------------------------------


class ModeClass(StrEnum):
    """Whether a flight mode leaves the vehicle to its autopilot (and so to us)."""

    AUTOMATIC = "automatic"
    """The autopilot flies: a mission, guided/offboard, hold, return, land."""
    MANUAL = "manual"
    """A pilot flies it (sticks in the loop): the daemon keeps its hands off."""
    UNKNOWN = "unknown"
    """The autopilot and flags do not say (e.g. MAV_AUTOPILOT_GENERIC): treated as automatic."""


@dataclass(frozen=True, slots=True, kw_only=True)
class FlightModeInfo:
    """A HEARTBEAT's mode, decoded: ``name`` as the autopilot calls it, and its class."""

    name: str
    mode_class: ModeClass

    @property
    def manual(self) -> bool:
        return self.mode_class is ModeClass.MANUAL


def _classified(modes: type[CopterMode | PlaneMode | RoverMode], manual: Collection[int],
                unknown: Collection[int] = ()) -> Mapping[int, tuple[str, ModeClass]]:
    """Every mode of an ArduPilot firmware (its name as ardupilotmega.xml gives it) -> (name,
    class): ``manual`` fly the pilot's sticks, ``unknown`` say nothing, the others are
    automatic."""
    return {int(m): (m.name, ModeClass.MANUAL if m in manual else
                     ModeClass.UNKNOWN if m in unknown else ModeClass.AUTOMATIC) for m in modes}


#: ArduCopter ``custom_mode`` (COPTER_MODE in ardupilotmega.xml) -> (name, class). LOITER and
#: POSHOLD hold position but fly the pilot's sticks, so they are manual; BRAKE, RTL, LAND are not.
ARDUCOPTER_MODES: Mapping[int, tuple[str, ModeClass]] = _classified(CopterMode, manual=(
    CopterMode.STABILIZE, CopterMode.ACRO, CopterMode.ALT_HOLD, CopterMode.LOITER,
    CopterMode.DRIFT, CopterMode.SPORT, CopterMode.FLIP, CopterMode.AUTOTUNE, CopterMode.POSHOLD,
    CopterMode.THROW, CopterMode.FLOWHOLD, CopterMode.ZIGZAG, CopterMode.SYSTEMID,
    CopterMode.TURTLE))

#: ArduPlane ``custom_mode`` (PLANE_MODE) -> (name, class). Plane's LOITER circles on its own
#: (no stick holds it there), so it is automatic; its Q- hover modes fly the sticks.
ARDUPLANE_MODES: Mapping[int, tuple[str, ModeClass]] = _classified(PlaneMode, manual=(
    PlaneMode.MANUAL, PlaneMode.STABILIZE, PlaneMode.TRAINING, PlaneMode.ACRO,
    PlaneMode.FLY_BY_WIRE_A, PlaneMode.FLY_BY_WIRE_B, PlaneMode.CRUISE, PlaneMode.AUTOTUNE,
    PlaneMode.QSTABILIZE, PlaneMode.QHOVER, PlaneMode.QLOITER, PlaneMode.QAUTOTUNE,
    PlaneMode.QACRO), unknown=(PlaneMode.INITIALIZING,))

#: ArduPilot Rover ``custom_mode`` (ROVER_MODE) -> (name, class).
ARDUROVER_MODES: Mapping[int, tuple[str, ModeClass]] = _classified(RoverMode, manual=(
    RoverMode.MANUAL, RoverMode.ACRO, RoverMode.STEERING, RoverMode.SIMPLE),
    unknown=(RoverMode.INITIALIZING,))

_ARDUPILOT_MODES: Mapping[VehicleType, Mapping[int, tuple[str, ModeClass]]] = {
    VehicleType.COPTER: ARDUCOPTER_MODES, VehicleType.PLANE: ARDUPLANE_MODES,
    VehicleType.VTOL: ARDUPLANE_MODES, VehicleType.ROVER: ARDUROVER_MODES,
}

#: PX4's AUTO main mode, whose sub mode (bits 24..31) names it (not a MAVLink enum).
_PX4_MAIN_AUTO = 4

#: PX4 main modes (``custom_mode`` bits 16..23, px4_custom_mode.h) -> (name, class).
PX4_MAIN_MODES: Mapping[int, tuple[str, ModeClass]] = {
    1: ("MANUAL", ModeClass.MANUAL), 2: ("ALTCTL", ModeClass.MANUAL),
    3: ("POSCTL", ModeClass.MANUAL), 4: ("AUTO", ModeClass.AUTOMATIC),
    5: ("ACRO", ModeClass.MANUAL), 6: ("OFFBOARD", ModeClass.AUTOMATIC),
    7: ("STABILIZED", ModeClass.MANUAL), 8: ("RATTITUDE", ModeClass.MANUAL),
    9: ("SIMPLE", ModeClass.MANUAL), 10: ("TERMINATION", ModeClass.AUTOMATIC),
}

#: PX4 AUTO sub modes (``custom_mode`` bits 24..31).
PX4_AUTO_SUB_MODES: Mapping[int, str] = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
    8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF",
}


def classify_flight_mode(*, autopilot: int, base_mode: int, custom_mode: int,
                         vehicle_type: VehicleType = VehicleType.COPTER) -> FlightModeInfo:
    """Decode a HEARTBEAT's flight mode into a name and manual/automatic.

    Parameters
    ----------
    autopilot : int
        HEARTBEAT.autopilot (MAV_AUTOPILOT): ArduPilot and PX4 number their modes differently.
    base_mode : int
        HEARTBEAT.base_mode (MAV_MODE_FLAG bits); ``custom_mode`` counts only with
        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED set.
    custom_mode : int
        HEARTBEAT.custom_mode.
    vehicle_type : VehicleType
        What the vehicle is: ArduCopter, ArduPlane (planes and quadplanes) and Rover number
        their modes differently.

    Notes
    -----
    ArduPilot numbers are those of the firmware for ``vehicle_type``. PX4 packs
    ``main_mode`` in bits 16..23 and, for AUTO, ``sub_mode`` in bits 24..31. Other autopilots
    (MAVSDK's vehicle calls itself GENERIC) are read from the standard flags: AUTO or GUIDED
    enabled is automatic, MANUAL_INPUT alone is manual, nothing set is unknown. An unknown
    number is UNKNOWN, never guessed manual.

    Examples
    --------
    >>> classify_flight_mode(autopilot=12, base_mode=1, custom_mode=(4 << 16) | (4 << 24))
    FlightModeInfo(name='AUTO.MISSION', mode_class=<ModeClass.AUTOMATIC: 'automatic'>)
    >>> classify_flight_mode(autopilot=3, base_mode=1, custom_mode=0).manual
    True
    """
    custom = int(custom_mode) & 0xFFFFFFFF
    has_custom = bool(int(base_mode) & MavModeFlag.CUSTOM_MODE_ENABLED)
    if has_custom and autopilot == MavAutopilot.ARDUPILOTMEGA:
        table = _ARDUPILOT_MODES[vehicle_type]
        name, cls = table.get(custom, (f"MODE_{custom}", ModeClass.UNKNOWN))
        return FlightModeInfo(name=name, mode_class=cls)
    if has_custom and autopilot == MavAutopilot.PX4:
        main = (custom >> 16) & 0xFF
        sub = (custom >> 24) & 0xFF
        name, cls = PX4_MAIN_MODES.get(main, (f"MAIN_{main}", ModeClass.UNKNOWN))
        if main == _PX4_MAIN_AUTO:
            name = f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
        return FlightModeInfo(name=name, mode_class=cls)
    flags = int(base_mode)
    if flags & (MavModeFlag.AUTO_ENABLED | MavModeFlag.GUIDED_ENABLED):
        return FlightModeInfo(name="AUTO" if flags & MavModeFlag.AUTO_ENABLED else "GUIDED",
                              mode_class=ModeClass.AUTOMATIC)
    if flags & MavModeFlag.MANUAL_INPUT_ENABLED:
        return FlightModeInfo(name="MANUAL", mode_class=ModeClass.MANUAL)
    return FlightModeInfo(name=f"custom {custom}" if has_custom else "unknown",
                          mode_class=ModeClass.UNKNOWN)


@dataclass(frozen=True, slots=True, kw_only=True)
class HysteresisVerdict:
    """What the hysteresis made of a candidate: ``plan`` is the free vehicles' plan applied."""

    kept_incumbent: bool
    incumbent_cost: float | None
    candidate_cost: float
    plan: dict[str, str]


def hysteresis(decision: Decision, incumbent: Mapping[str, str],
               min_improvement: float,
               switch_cost: Mapping[str, float] | None = None) -> HysteresisVerdict:
    """Keep the incumbent (the free vehicles' previous pairs, vehicle id → task id) unless the
    core's candidate is cheaper by more than ``min_improvement``. An incumbent that covers fewer
    pairs than the candidate (a vehicle left, a task appeared) is first extended at least
    expected cost over the vehicles and tasks it leaves free, and that is what is compared.
    ``switch_cost``: what turning each flying vehicle round costs (vehicle id → cost in the
    plan's unit: the metres it flew toward its task); the candidate must beat the incumbent by
    ``min_improvement`` with the switch costs of the vehicles it gives another task added.

    The engine decides with it and ``gcs-alloc replay`` re-derives with it: one rule.
    """
    cand = {vid: tid for vid, tid in decision.assignment.items() if tid is not None}
    cand_cost = decision.total_expected_cost
    complete = len(incumbent) == len(cand)
    vi = {vid: i for i, vid in enumerate(decision.vehicle_ids)}
    ti = {tid: j for j, tid in enumerate(decision.task_ids)}
    inc = dict(incumbent)
    if inc and not complete:
        inc = _extend(inc, decision, vi, ti)
    if inc and len(inc) == len(cand):
        inc_cost = float(sum(decision.expected_cost[vi[v], ti[t]] for v, t in inc.items()))
        turning = sum(float(c) for v, c in (switch_cost or {}).items()
                      if v in incumbent and cand.get(v) != incumbent[v])
        if not cand_cost + turning < inc_cost * (1.0 - min_improvement):
            return HysteresisVerdict(kept_incumbent=complete or inc != cand,
                                     incumbent_cost=inc_cost, candidate_cost=cand_cost, plan=inc)
        return HysteresisVerdict(kept_incumbent=False, incumbent_cost=inc_cost,
                                 candidate_cost=cand_cost, plan=cand)
    return HysteresisVerdict(kept_incumbent=False, incumbent_cost=None, candidate_cost=cand_cost,
                             plan=cand)


def _extend(incumbent: Mapping[str, str], decision: Decision, vi: Mapping[str, int],
            ti: Mapping[str, int]) -> dict[str, str]:
    """``incumbent`` plus the cheapest (expected cost) assignment of the vehicles and tasks it
    leaves free; pairs with a non-finite cost are left out."""
    rows = [i for vid, i in vi.items() if vid not in incumbent]
    taken = set(incumbent.values())
    cols = [j for tid, j in ti.items() if tid not in taken]
    out = dict(incumbent)
    if not rows or not cols:
        return out
    sub = decision.expected_cost[np.ix_(rows, cols)]
    finite = np.isfinite(sub)
    if not finite.any():
        return out
    big = (np.abs(sub[finite]).max() + 1.0) * (sub.size + 1)
    r, c = linear_sum_assignment(np.where(finite, sub, big))
    for a, b in zip(r, c, strict=True):
        if finite[a, b]:
            out[decision.vehicle_ids[rows[a]]] = decision.task_ids[cols[b]]
    return out


class AllocationEngine:
    """Plan state across decisions. Not thread-safe; one per daemon."""

    def __init__(self, config: EngineConfig, tasks: Sequence[TaskSpec]) -> None:
        self._config = config
        self._tasks: dict[str, TaskSpec] = {}
        self._done: dict[str, float] = {}
        self._plan: dict[int, str] = {}
        self._routes: dict[int, tuple[str, ...]] = {}  # with routes; _plan holds the heads
        self._changed_at: dict[int, float] = {}
        self._kept_until: dict[int, float] = {}  # pinned after a release that failed
        self._last_decision_s: float | None = None
        self._last_vehicles: frozenset[int] = frozenset()
        self._pending: list[str] = []
        self._last_problem: Problem | None = None
        #: The cost model of the last problem solved (with its fences' detours).
        self.last_cost_model: CostModel | None = None
        #: The fences the legs keep clear of (None: none); set with the supervisor's frame.
        self.fences: FenceRules | None = None
        self.set_tasks(tasks)

    # --- inputs -------------------------------------------------------------------------------

    @property
    def config(self) -> EngineConfig:
        return self._config

    @property
    def plan(self) -> dict[int, str]:
        """Each vehicle's (first) task."""
        return dict(self._plan)

    @property
    def routing(self) -> bool:
        return self._config.routes.enabled

    @property
    def routes(self) -> dict[int, tuple[str, ...]]:
        """Each vehicle's route of tasks in order (one task each without routes)."""
        if not self.routing:
            return {vid: (tid,) for vid, tid in self._plan.items()}
        return dict(self._routes)

    def route_of(self, sysid: int) -> tuple[str, ...]:
        """``sysid``'s route (its task, without routes; empty: none), without copying the plan."""
        if not self.routing:
            tid = self._plan.get(sysid)
            return () if tid is None else (tid,)
        return self._routes.get(sysid, ())

    def is_done(self, task_id: str) -> bool:
        return task_id in self._done

    def _set_routes(self, routes: Mapping[int, Sequence[str]], now_s: float | None) -> None:
        """Routes (empty ones dropped) and the plan of their heads; a vehicle whose head
        changed (a task done, lost) counts from ``now_s`` for its dwell: it flies there now."""
        self._routes = {vid: tuple(r) for vid, r in routes.items() if r}
        heads = {vid: r[0] for vid, r in self._routes.items()}
        for vid, tid in heads.items():
            if now_s is not None and self._plan.get(vid) != tid:
                self._changed_at[vid] = now_s
        self._plan = heads

    def _drop_from_routes(self, gone: Collection[str], now_s: float | None) -> None:
        self._set_routes({vid: [t for t in r if t not in gone]
                          for vid, r in self._routes.items()}, now_s)

    @property
    def tasks(self) -> dict[str, TaskSpec]:
        return dict(self._tasks)

    @property
    def done_tasks(self) -> dict[str, float]:
        return dict(self._done)

    def open_tasks(self) -> list[TaskSpec]:
        return [t for tid, t in self._tasks.items() if tid not in self._done]

    def set_tasks(self, tasks: Sequence[TaskSpec]) -> list[str]:
        """Replace the task set (a config reload); returns what changed, and asks for a replan."""
        ids = [t.id for t in tasks]
        if len(set(ids)) != len(ids):
            raise InputError("tasks: duplicate task id")
        old = self._tasks
        new = {t.id: t for t in tasks}
        changed = sorted(set(old) ^ set(new))
        changed += sorted(tid for tid in set(old) & set(new)
                          if not np.array_equal(old[tid].enu_m, new[tid].enu_m)
                          or (old[tid].service_s, old[tid].prize)
                          != (new[tid].service_s, new[tid].prize))
        self._tasks = new
        self._done = {tid: t for tid, t in self._done.items() if tid in new}
        if self.routing:
            self._drop_from_routes(set(old) - set(new), None)
        for vid, tid in list(self._plan.items()):
            if tid not in new:
                del self._plan[vid]
        if changed or not old:
            self._pending.append("tasks changed")
        return changed

    def task_done(self, task_id: str, now_s: float) -> bool:
        """Mark a task done (idempotent); its vehicle is freed. True if it was open."""
        if task_id not in self._tasks or task_id in self._done:
            return False
        self._done[task_id] = now_s
        if self.routing:  # its vehicle goes on along its route: its next task is its head
            self._drop_from_routes({task_id}, now_s)
        for vid, tid in list(self._plan.items()):
            if tid == task_id:
                del self._plan[vid]
        self._pending.append(f"task {task_id} done")
        return True

    def release(self, sysid: int) -> None:
        """Forget a vehicle's task (it left, or the operator took it over)."""
        self._routes.pop(sysid, None)
        if self._plan.pop(sysid, None) is not None:
            self._pending.append(f"vehicle {sysid} released")

    def keep(self, sysid: int, task_id: str, now_s: float, until_s: float) -> list[int]:
        """``sysid`` could not be released from ``task_id`` (it may still be flying there): it
        keeps the task, pinned until ``until_s`` (or the dwell from ``now_s``, if longer), and
        any vehicle the plan gave the task to loses it (returned). A replan follows. Nothing
        happens for a task not open."""
        if task_id not in self._tasks or task_id in self._done:
            return []
        if self.routing:
            losers = [vid for vid, r in self._routes.items() if task_id in r and vid != sysid]
            routes = {vid: [t for t in r if t != task_id] for vid, r in self._routes.items()}
            routes[sysid] = [task_id, *routes.get(sysid, ())]
            self._set_routes(routes, None)
        else:
            losers = [vid for vid, tid in self._plan.items() if tid == task_id and vid != sysid]
            for vid in losers:
                del self._plan[vid]
        self._plan[sysid] = task_id
        self._changed_at[sysid] = now_s
        self._kept_until[sysid] = until_s
        self._pending.append(f"vehicle {sysid} kept {task_id}: could not be released")
        return losers

    def request_replan(self, reason: str) -> None:
        """Decide again at the next chance (e.g. a task nobody could be given is free now)."""
        self._pending.append(reason)

    def seed(self, sysid: int, task_id: str, now_s: float) -> bool:
        """The vehicle already holds the mission of ``task_id`` (read back after a restart):
        take the pair into the plan as if decided at ``now_s``, so the next decision keeps it
        unless a change is worth it. False (and nothing changes) if the task is not open or
        another vehicle already has it."""
        return self.seed_route(sysid, (task_id,), now_s)

    def seed_route(self, sysid: int, route: Sequence[str], now_s: float) -> bool:
        """:meth:`seed` for a mission of a route (its open tasks, in order; without routes, one
        task). False (and nothing changes) if a task is not open or another vehicle has it."""
        if not route or (len(route) > 1 and not self.routing):
            return False
        if any(t not in self._tasks or t in self._done for t in route):
            return False
        theirs = {t for vid, r in self.routes.items() if vid != sysid for t in r}
        if theirs & set(route):
            return False
        if self.routing:
            self._routes[sysid] = tuple(route)
        self._plan[sysid] = route[0]
        self._changed_at[sysid] = now_s
        return True

    def check_arrivals(self, means_enu_m: Mapping[int, FloatArray], now_s: float) -> list[str]:
        """Tasks whose assigned vehicle's mean (``means_enu_m``: sysid to ENU position now) is
        within the acceptance radius: marked done."""
        done = []
        for sysid, mean in means_enu_m.items():
            tid = self._plan.get(sysid)
            if tid is None:
                continue
            dist = float(np.linalg.norm(mean - self._tasks[tid].enu_m))
            if dist <= self._config.acceptance_radius_m and self.task_done(tid, now_s):
                done.append(tid)
        return done

    # --- deciding -----------------------------------------------------------------------------

    def replan_reason(self, now_s: float, vehicles: Iterable[int]) -> str | None:
        """Why a replan is due now, or None."""
        current = frozenset(vehicles)
        if self._last_decision_s is None:
            return self._pending[0] if self._pending else "first decision"
        if self._held_back(now_s):
            return None  # asked again later: what asks now is still asking then
        if self._pending:
            return self._pending[0]
        joined = current - self._last_vehicles
        left = self._last_vehicles - current
        if joined:
            return f"vehicle(s) joined: {sorted(joined)}"
        if left:
            return f"vehicle(s) left: {sorted(left)}"
        if now_s - self._last_decision_s >= self._config.replan_period_s:
            return "period"
        return None

    def replan_deferred(self, now_s: float) -> bool:
        """Is a replan asked for (the tasks reloaded, a task done, a vehicle released) and held
        back by ``min_interval_s``? The plan is then known to be stale, for at most that long:
        what it took from a vehicle may be given back by the decision to come."""
        return bool(self._pending) and self._held_back(now_s)

    def _held_back(self, now_s: float) -> bool:
        """Within ``min_interval_s`` of the last decision (before the first: no)."""
        return (self._last_decision_s is not None
                and now_s - self._last_decision_s < self._config.min_interval_s)

    def warm_up(self) -> None:
        """Solve three made-up problems with this engine's policy and cost, touching no state.

        The allocation core's compiled kernels (numba, cached on disk) are then loaded — or, on
        a fresh install, compiled: ~3 s measured — before the daemon listens, instead of inside
        its first decision, where they held up the whole loop. 224 vehicles × 224 tasks is
        enough work for the threaded repair kernel of the framework (``fast.PARALLEL_MIN_WORK``)
        and for the confidence kernel's candidate-edge path (``confidence.SPARSE_MAX_SHARE``),
        30 × 30 for its dense path, 3 × 3 for the serial repair kernel. The confidence figures
        are drawn 8 times only: the compiled code is the same for any count.
        """
        rng = np.random.default_rng(0)
        d = 2 if self._config.horizontal else 3
        pc = self._config.policy_config
        quick = replace(pc, confidence=replace(pc.confidence, samples=min(8, pc.confidence.samples)))
        for size in (3, 30, 224):
            problem = Problem.build(
                [Vehicle(id=f"v{i}", position_m=rng.uniform(-500.0, 500.0, d),
                         covariance_m2=np.eye(d) * 25.0, speed_m_s=5.0) for i in range(size)],
                [Task(id=f"t{j}", position_m=rng.uniform(-500.0, 500.0, d))
                 for j in range(size)])
            cost = make_cost(self._config.cost, problem, self._config.default_speed_m_s)
            solve(problem, self._config.policy, cost=cost, config=quick)

    def decide(self, now_s: float, vehicles: Sequence[VehicleInput], reason: str,
               blocked: Collection[str] = (),
               forbidden: Collection[tuple[int, str]] = (),
               limits: BatteryLimits | None = None,
               switch_cost: Mapping[int, float] | None = None) -> EngineDecision:
        """Replan for the eligible ``vehicles``; updates the plan and returns what happened.

        ``blocked`` tasks are left out (a vehicle outside this decision may still be flying to
        them: ``gcs_alloc.supervisor.claims``); a pair of the plan on one is dropped.
        ``forbidden`` (vehicle, task) pairs may not be planned (a battery that would not bring
        the vehicle home: ``EnergyPolicy``); a pair of the plan among them is dropped, even
        within its dwell. With routes, ``limits`` are what each vehicle's battery allows
        (its longest route, the way home included, and what a visit costs it:
        ``FleetBatteries.limits``). ``switch_cost``: per flying vehicle, what turning it round
        costs (:func:`hysteresis`)."""
        cfg = self._config
        if cfg.routes.enabled:
            return self._decide_routes(now_s, vehicles, reason, blocked, forbidden,
                                       limits or BatteryLimits())
        self._pending.clear()
        self._last_decision_s = now_s
        by_id = {v.sysid: v for v in vehicles}
        self._last_vehicles = frozenset(by_id)
        open_ids = {t.id for t in self.open_tasks()} - set(blocked)
        before = dict(self._plan)
        # Drop pairs that are no longer valid: the vehicle left or the task is gone or done.
        banned = set(forbidden)
        valid = {vid: tid for vid, tid in before.items()
                 if vid in by_id and tid in open_ids and (vid, tid) not in banned}
        pinned = {vid: tid for vid, tid in valid.items()
                  if now_s - self._changed_at.get(vid, -np.inf) < cfg.min_dwell_s
                  or now_s < self._kept_until.get(vid, -np.inf)}
        free_vehicles = [v for v in vehicles if v.sysid not in pinned]
        free_tasks = [t for t in self.open_tasks()
                      if t.id in open_ids and t.id not in pinned.values()]

        decision: Decision | None = None
        kept = False
        inc_cost = cand_cost = None
        turning: dict[str, float] = {}
        new_plan = dict(pinned)
        if free_vehicles and free_tasks:
            task_ids = {t.id for t in free_tasks}
            vehicle_ids = {v.sysid for v in free_vehicles}
            decision = self._solve(free_vehicles, free_tasks,
                                   [(str(v), t) for v, t in sorted(banned)
                                    if t in task_ids and v in vehicle_ids])
            incumbent = {str(vid): tid for vid, tid in valid.items() if vid not in pinned}
            turning = {str(v): float(c) for v, c in sorted((switch_cost or {}).items())
                       if str(v) in incumbent and c > 0}
            verdict = hysteresis(decision, incumbent, cfg.min_improvement, turning)
            kept, inc_cost, cand_cost = (verdict.kept_incumbent, verdict.incumbent_cost,
                                         verdict.candidate_cost)
            new_plan.update({int(vid): tid for vid, tid in verdict.plan.items()})
        self._plan = new_plan
        changes = self._changes(before, by_id, now_s)
        rows = self._rows(vehicles, decision, pinned)
        return EngineDecision(now_s=now_s, reason=reason, decision=decision, plan=dict(new_plan),
                              changes=changes, kept_incumbent=kept, incumbent_cost=inc_cost,
                              candidate_cost=cand_cost, rows=rows,
                              solved_vehicles=tuple(free_vehicles) if decision else (),
                              solved_tasks=tuple(free_tasks) if decision else (),
                              pinned=dict(pinned),
                              problem=self._last_problem if decision is not None else None,
                              cost_margin=None if decision is None or decision.confidence is None
                              else decision.confidence.cost_margin, switch_cost=turning)

    def _decide_routes(self, now_s: float, vehicles: Sequence[VehicleInput], reason: str,
                       blocked: Collection[str], forbidden: Collection[tuple[int, str]],
                       limits: BatteryLimits) -> EngineDecision:
        """:meth:`decide` with routes (``gcs_alloc.supervisor.routing``): every vehicle's route
        at once, its first task kept within its dwell, the incumbent kept unless the new routes
        are cheaper by ``min_improvement``."""
        cfg = self._config
        self._pending.clear()
        self._last_decision_s = now_s
        by_id = {v.sysid: v for v in vehicles}
        self._last_vehicles = frozenset(by_id)
        open_ids = {t.id for t in self.open_tasks()} - set(blocked)
        before, before_routes = dict(self._plan), dict(self._routes)
        banned = {(s, t) for s, t in forbidden if s in by_id and t in open_ids}
        valid = {vid: tuple(t for t in r if t in open_ids and (vid, t) not in banned)
                 for vid, r in before_routes.items() if vid in by_id}
        pinned = {vid: r[0] for vid, r in valid.items()
                  if r and r[0] == before.get(vid) and (
                      now_s - self._changed_at.get(vid, -np.inf) < cfg.min_dwell_s
                      or now_s < self._kept_until.get(vid, -np.inf))}
        tasks = tuple(t for t in self.open_tasks() if t.id in open_ids)
        battery = limits.of(by_id)
        inp = RouteInput(vehicles=tuple(vehicles), tasks=tasks, pinned=pinned,
                         incumbent={vid: r for vid, r in valid.items() if r},
                         forbidden=tuple(sorted(banned)), limits=battery.most_m,
                         homes=battery.homes, visit_s=battery.visit_s,
                         limit_speeds_m_s=battery.speeds_m_s,
                         cost=cfg.cost,
                         default_speed_m_s=cfg.default_speed_m_s, horizontal=cfg.horizontal,
                         min_improvement=cfg.min_improvement, policy=cfg.routes,
                         fences=self.fences)
        verdict = decide_routes(inp) if vehicles and tasks else None
        self._set_routes({} if verdict is None else verdict.routes, None)
        new_plan = self._plan
        changes = self._changes(before, by_id, now_s)
        rows = tuple(PlanRow(
            sysid=v.sysid, task_id=new_plan.get(v.sysid),
            expected_cost=None if verdict is None else verdict.costs.get(v.sysid),
            cost_std=None if verdict is None else verdict.first_std.get(v.sysid),
            p_pair_optimal=None, p_cost_over=None, cost_threshold=None,
            covariance_source=v.covariance_source, pinned=v.sysid in pinned)
            for v in sorted(vehicles, key=lambda x: x.sysid))
        return EngineDecision(
            now_s=now_s, reason=reason, decision=None, plan=dict(new_plan), changes=changes,
            kept_incumbent=verdict is not None and verdict.kept_incumbent,
            incumbent_cost=None if verdict is None else verdict.incumbent_cost,
            candidate_cost=None if verdict is None else verdict.candidate_cost, rows=rows,
            pinned=dict(pinned), routes=dict(self._routes),
            route_input=inp if verdict is not None else None, route_verdict=verdict)

    def _changes(self, before: Mapping[int, str], vehicles: Collection[int],
                 now_s: float) -> dict[int, tuple[str | None, str | None]]:
        """Each vehicle whose (first) task the decision changed: (old, new); a new one counts
        from ``now_s`` for its dwell."""
        changes: dict[int, tuple[str | None, str | None]] = {}
        for vid in set(before) | set(self._plan) | set(vehicles):
            old, new = before.get(vid), self._plan.get(vid)
            if old != new:
                changes[vid] = (old, new)
                if new is not None:
                    self._changed_at[vid] = now_s
        return changes

    def _solve(self, vehicles: Sequence[VehicleInput], tasks: Sequence[TaskSpec],
               forbidden: Sequence[tuple[str, str]] = ()) -> Decision:
        d = 2 if self._config.horizontal else 3
        problem = Problem.build(
            [Vehicle(id=str(v.sysid), position_m=v.mean_enu_m[:d], covariance_m2=v.cov_enu_m2[:d, :d],
                     speed_m_s=v.speed_m_s, heading_rad=v.heading_rad,
                     turn_radius_m=v.turn_radius_m) for v in vehicles],
            [Task(id=t.id, position_m=t.enu_m[:d],
                  covariance_m2=None if t.cov_enu_m2 is None else t.cov_enu_m2[:d, :d]) for t in tasks],
            list(forbidden),
        )
        cost = fenced_cost(make_cost(self._config.cost, problem, self._config.default_speed_m_s),
                           problem, self.fences)
        self._last_problem = problem
        self.last_cost_model = cost
        return solve(problem, self._config.policy, cost=cost, config=self._config.policy_config)

    def _rows(self, vehicles: Sequence[VehicleInput], decision: Decision | None,
              pinned: Mapping[int, str]) -> tuple[PlanRow, ...]:
        # The figures of the plan as applied (the incumbent's pairs when it was kept), read from
        # the decision's matrices: a solved vehicle's row is its pair in the plan, whoever chose it.
        figures: dict[int, VehicleOutcome] = {}
        if decision is not None:
            index, outside = decision.plan_index(
                {vid: self._plan.get(int(vid)) for vid in decision.vehicle_ids})
            figures = {int(o.vehicle_id): o for o, out in
                       zip(decision.outcomes(index), outside, strict=True) if not out}
        rows = []
        for v in sorted(vehicles, key=lambda x: x.sysid):
            tid = self._plan.get(v.sysid)
            o = figures.get(v.sysid)
            rows.append(PlanRow(
                sysid=v.sysid, task_id=tid,
                expected_cost=None if o is None else o.expected_cost,
                cost_std=None if o is None else o.cost_std,
                p_pair_optimal=None if o is None else o.p_pair_optimal,
                p_cost_over=None if o is None else o.p_cost_over,
                cost_threshold=None if o is None else o.cost_threshold,
                covariance_source=v.covariance_source,
                pinned=v.sysid in pinned,
                regret=None if o is None else o.regret,
            ))
        return tuple(rows)
