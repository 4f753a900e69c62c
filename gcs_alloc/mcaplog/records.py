"""Core objects <-> the ``/alloc/input`` and ``/alloc/decision`` records: the one place for both.

What this is for: the daemon writes, and replay reads, exactly these records, so a change of one
side cannot silently break the other. :func:`build_allocation_input` turns the problem the core
was given (a :class:`~gcs_alloc.alloc.Problem`, cost, policy and its config) into the typed
:class:`~gcs_alloc.mcaplog.messages.AllocationInputRecord` (``gcs_alloc.AllocationInput``);
:func:`read_allocation_input` / :func:`problem_from_record` parse a logged one (checked against
the schema generated from that type) back into objects the core solves to the *same bits*.
:func:`build_decision` does the same for the engine's outcome
(``gcs_alloc.supervisor.engine.EngineDecision``'s fields, as a
:class:`~gcs_alloc.mcaplog.messages.DecisionRecord`) and :func:`read_decision_record` reads it
back, the core's :class:`~gcs_alloc.alloc.Decision` included. :func:`allocation_input_record`,
:func:`decision_record` and :func:`decision_record_from` give the JSON-ready dicts the writer
takes.

Exactness. Every float goes through ``float.__repr__`` (JSON), which round-trips exactly; numpy
arrays are written with ``tolist()`` (float64 -> Python float, no rounding). The covariances
written are the ones the :class:`Problem` holds (already symmetrised and clipped by
``Problem.build``); on reading, the problem is validated with ``Problem.build`` and then given
those exact arrays back, so a second symmetrise/clip pass cannot move a bit. ``+inf`` (a forbidden
pair's cost) is JSON ``null`` in the decision's matrices and reads back as ``+inf``.

Probabilities. The core decision's calibrated probabilities (``p_pair_optimal``, ``p_cost_over``,
``p_plan_optimal``) and its expected regret (``expected_regret`` with its standard error and unit,
each vehicle's ``regret``) are logged as they were computed, and their parameters (samples, seed,
cost margin) are in the input's ``policy_params.confidence``: the draws depend only on the seed
and the problem, so a re-solve of the logged input re-derives them bit for bit. The draws
themselves are not logged; a decision read back has ``confidence.draw_optima`` (and
``draw_costs``) None. A log of schema 1 predates them: its policy parameters read back as
"framework on, no probabilities", what that version did. A log written before the regret has
none (``expected_regret`` None where the probabilities are there).

Records are not validated against their schema when written (they are built through their types,
and checking a decision at 200 x 200 costs tens of milliseconds the daemon's decision path does
not need to spend); they are when read, and the tests check every kind written.

What it must not do: write files (``writer`` does), solve anything, or import the daemon (it
accepts any object with the engine's attribute names).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal, ParamSpec, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from gcs_alloc import __version__
from gcs_alloc.alloc.confidence import ConfidenceParams, PlanConfidence, Regret
from gcs_alloc.alloc.costs import CostModel, fenced_cost, make_cost
from gcs_alloc.alloc.decision import Decision
from gcs_alloc.alloc.policies import POLICIES, PolicyConfig
from gcs_alloc.alloc.problem import FloatArray, Problem, Task, Vehicle, psd_sqrt
from gcs_alloc.alloc.sigma import SigmaParams
from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.geofence import FenceRules
from gcs_alloc.mcaplog.errors import RecordError
from gcs_alloc.mcaplog.messages import (
    AllocationInputRecord,
    CoreDecisionRecord,
    CostRecord,
    DecisionRecord,
    FencesRecord,
    FrameRecord,
    HysteresisRecord,
    PolicyParamsRecord,
    RallyPointRecord,
    TaskEntry,
    VehicleEntry,
)
from gcs_alloc.mcaplog.schema import JsonRecord
from gcs_alloc.mcaplog.topics import ALLOCATION_INPUT, DECISION
from gcs_alloc.mission.planner import GeoPoint
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig

__all__ = [
    "PIPELINE_DETAILS_KEY",
    "AllocationInput",
    "LoggedDecision",
    "PipelineSettings",
    "RecordError",
    "allocation_input_record",
    "applied_confidence",
    "applied_regret",
    "build_allocation_input",
    "build_decision",
    "decision_record",
    "decision_record_from",
    "pipeline_details",
    "problem_from_record",
    "read_allocation_input",
    "read_decision_record",
    "read_pipeline_details",
]

_COSTS: Final[Mapping[str, Literal["distance", "travel_time"]]] = {
    "distance": "distance", "travel_time": "travel_time"}

#: What ``vehicle_meta`` may record about a vehicle: the entry's fields the core does not own.
_VEHICLE_META_FIELDS: Final = frozenset(
    f.name for f in dataclasses.fields(VehicleEntry)) - VehicleEntry.CORE_FIELDS


# --- helpers -------------------------------------------------------------------------------------


def _plain(value: Any, where: str) -> Any:
    """``value`` as plain JSON data: numpy arrays and scalars converted losslessly."""
    if isinstance(value, np.ndarray):
        # One vectorised check instead of a recursive call per element: a decision at m = 200
        # carries several (m, n) matrices, and this is on the daemon's decision path.
        if value.dtype.kind == "f":
            if not np.all(np.isfinite(value)):
                raise InputError(f"{where}: holds a value that is not a finite number")
            return value.tolist()
        if value.dtype.kind in "iub":
            return value.tolist()
        return _plain(value.tolist(), where)
    if isinstance(value, np.generic):
        return _plain(value.item(), where)
    if isinstance(value, bool) or value is None or isinstance(value, int | str):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InputError(f"{where}: {value!r} is not a finite number")
        return value
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        # Fast path for the rows of a matrix: plain finite numbers need no per-element call.
        if (all(type(v) is float or type(v) is int for v in value)
                and all(math.isfinite(v) for v in value)):
            return list(value)
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if hasattr(value, "value") and isinstance(value.value, str | int):  # an Enum
        return value.value
    raise InputError(f"{where}: {type(value).__name__} is not JSON data")


def _opt_float(value: float | None, where: str) -> float | None:
    if value is None:
        return None
    v = float(value)
    if math.isnan(v):
        return None
    if not math.isfinite(v):
        raise InputError(f"{where}: {value!r} is not a finite number")
    return v


def _finite(value: float, where: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{where}: {value!r} is not a finite number")
    return v


def _frame_record(frame: LocalFrame | Mapping[str, Any] | None) -> FrameRecord | None:
    if frame is None:
        return None
    if isinstance(frame, LocalFrame):
        return FrameRecord(lat_deg=frame.lat_deg, lon_deg=frame.lon_deg, alt_m=frame.alt_m)
    try:
        return FrameRecord(lat_deg=float(frame["lat_deg"]), lon_deg=float(frame["lon_deg"]),
                           alt_m=float(frame["alt_m"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"frame: expected lat_deg, lon_deg and alt_m ({exc})") from None


def _vehicle_entry(problem: Problem, i: int, extra: Mapping[str, Any]) -> VehicleEntry:
    vid = problem.vehicle_ids[i]
    clash = sorted(set(extra) & VehicleEntry.CORE_FIELDS)
    if clash:
        raise InputError(f"vehicle_meta[{vid!r}]: may not override {clash}")
    unknown = sorted(set(extra) - _VEHICLE_META_FIELDS)
    if unknown:
        raise InputError(f"vehicle_meta[{vid!r}]: no field {unknown} in a vehicle entry "
                         f"(it records {', '.join(sorted(_VEHICLE_META_FIELDS))})")
    entry = {
        "id": vid,
        "position_m": problem.vehicle_mean_m[i].tolist(),
        "covariance_m2": problem.vehicle_cov_m2[i].tolist(),
        "speed_m_s": _opt_float(float(problem.speed_m_s[i]), f"vehicle {vid!r} speed_m_s"),
        **_plain(dict(extra), f"vehicle_meta[{vid!r}]"),
    }
    if problem.turn_radius_m is not None and problem.turn_radius_m[i] > 0:
        assert problem.heading_rad is not None
        entry["heading_rad"] = float(problem.heading_rad[i])
        entry["turn_radius_m"] = float(problem.turn_radius_m[i])
    return VehicleEntry.from_json(entry, validate=False)  # lists to tuples, as read back


_ScalarT = TypeVar("_ScalarT", bound=np.generic)
_P = ParamSpec("_P")


def _as_json(build: Callable[_P, JsonRecord], name: str) -> Callable[_P, dict[str, Any]]:
    """``build`` followed by ``to_json()``, with ``build``'s (typed) signature."""

    @functools.wraps(build)
    def as_json(*args: _P.args, **kwargs: _P.kwargs) -> dict[str, Any]:
        return build(*args, **kwargs).to_json()

    as_json.__name__ = as_json.__qualname__ = name
    as_json.__doc__ = f"``{build.__name__}(...).to_json()``: the dict the writer takes."
    return as_json


def _frozen(a: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
    a.setflags(write=False)
    return a


# --- /alloc/input --------------------------------------------------------------------------------


class Place(Protocol):
    """A place with an altitude above home (a ``RallyPoint`` of the settings, a ``GeoPoint``)."""

    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def alt_rel_m(self) -> float: ...


def build_allocation_input(
    *,
    decision_id: int,
    now_s: float,
    problem: Problem | None,
    cost_name: str,
    default_speed_m_s: float | None,
    policy: str,
    policy_config: PolicyConfig,
    frame: LocalFrame | Mapping[str, Any] | None,
    trigger: str,
    vehicle_meta: Mapping[Any, Mapping[str, Any]] | None = None,
    previous_plan: Mapping[Any, str | None] | None = None,
    min_improvement: float | None = None,
    pinned: Mapping[Any, str] | None = None,
    fleet: Sequence[Any] | None = None,
    software_version: str = __version__,
    fences: FenceRules | None = None,
    switch_cost: Mapping[str, float] | None = None,
    rally: Sequence[Place] | None = None,
) -> AllocationInputRecord:
    """The ``gcs_alloc.AllocationInput`` record for one decision.

    Parameters
    ----------
    decision_id
        Increasing per run; pairs this record with its ``/alloc/decision``.
    now_s
        The daemon's monotonic decision time (the ``now_s`` the engine decided at).
    problem
        Exactly the :class:`Problem` the core was given (only the vehicles and tasks free to
        move); ``None`` when nothing was solved (no free vehicle or task).
    cost_name, default_speed_m_s
        As given to :func:`~gcs_alloc.alloc.make_cost`.
    policy, policy_config
        As given to :func:`~gcs_alloc.alloc.solve`.
    frame
        The local ENU frame's origin (a :class:`LocalFrame` or a mapping with ``lat_deg``,
        ``lon_deg``, ``alt_m``), ``None`` if not known yet.
    trigger
        Why the replan happened (the engine's ``reason``).
    vehicle_meta
        Per vehicle id (the problem's id, or the sysid): what the daemon knew about it, by the
        names of :class:`~gcs_alloc.mcaplog.messages.VehicleEntry`'s fields (``sysid``,
        ``compid``, ``cov_source``, ``fix_monotonic_s``, ``age_s``, ``velocity_m_s``); numpy
        values are converted. They may not override the core's fields.
    previous_plan
        The engine's plan just before this decision (vehicle id or sysid -> task id). With
        ``min_improvement`` it records the hysteresis' incumbent (the previous pairs of this
        problem's vehicles whose task is still in the problem), so replay can re-derive
        ``kept_incumbent`` and both costs.
    min_improvement
        The engine's hysteresis fraction.
    pinned
        Pairs held out of the problem by the dwell time (vehicle -> task).
    fleet
        Every vehicle eligible at this decision (pinned ones included).
    software_version
        Recorded so that replay can say which version decided.
    fences
        The fences the legs kept clear of (their detours are in the cost; none: not written,
        as in every log before fences).
    rally
        The rally points the daemon had (``[mission] end_action = "rally"`` ends missions at
        them; the allocation does not use them): written in latitude and longitude so that
        ``gcs-alloc export`` gives them back; none or empty: not written, as before them.

    Raises
    ------
    InputError
        An unknown policy or cost, non-finite numbers, a ``vehicle_meta`` entry for an unknown
        vehicle, one that overrides a core field, or one with a field a vehicle entry lacks.
    """
    if isinstance(decision_id, bool) or not isinstance(decision_id, int | np.integer):
        raise InputError(f"decision_id must be an int, got {decision_id!r}")
    if policy not in POLICIES:
        raise InputError(
            f"policy: unknown policy {policy!r} (expected one of {', '.join(POLICIES)})")
    cost_type = _COSTS.get(cost_name)
    if cost_type is None:
        raise InputError(f"cost: unknown cost {cost_name!r} (expected 'distance' or 'travel_time')")
    speed = _opt_float(default_speed_m_s, "default_speed_m_s")
    meta = {str(k): v for k, v in (vehicle_meta or {}).items()}
    vehicles: list[VehicleEntry] = []
    tasks: list[TaskEntry] = []
    forbidden: list[tuple[str, str]] = []
    if problem is not None:
        make_cost(cost_name, problem, speed)  # refuses what the core would refuse
        unknown = sorted(set(meta) - set(problem.vehicle_ids))
        if unknown:
            raise InputError(f"vehicle_meta: unknown vehicle id(s) {unknown}")
        for i, vid in enumerate(problem.vehicle_ids):
            vehicles.append(_vehicle_entry(problem, i, meta.get(vid, {})))
        for j, tid in enumerate(problem.task_ids):
            cov = problem.task_cov_m2[j] if bool(problem.task_uncertain[j]) else None
            tasks.append(TaskEntry(
                id=tid,
                position_m=tuple(problem.task_mean_m[j].tolist()),
                covariance_m2=None if cov is None else tuple(tuple(r) for r in cov.tolist()),
            ))
        for i, j in zip(*np.nonzero(problem.forbidden)):
            forbidden.append((problem.vehicle_ids[int(i)], problem.task_ids[int(j)]))
    hysteresis: HysteresisRecord | None = None
    if min_improvement is not None:
        if previous_plan is None:
            raise InputError("previous_plan is needed with min_improvement: the engine's plan "
                             "just before this decision ({} when there was none)")
        incumbent: dict[str, str] = {}
        if problem is not None and previous_plan:
            prev = {str(k): v for k, v in previous_plan.items()}
            open_tasks = set(problem.task_ids)
            banned = set(forbidden)  # the engine drops a forbidden pair from the incumbent too
            incumbent = {
                vid: str(prev[vid])
                for vid in problem.vehicle_ids
                if prev.get(vid) is not None and prev[vid] in open_tasks
                and (vid, str(prev[vid])) not in banned
            }
        hysteresis = HysteresisRecord(
            incumbent=incumbent, min_improvement=_finite(min_improvement, "min_improvement"),
            switch_cost={str(k): _finite(v, f"switch_cost[{k}]")
                         for k, v in (switch_cost or {}).items()})
    return AllocationInputRecord(
        decision_id=int(decision_id),
        decision_monotonic_s=float(now_s),
        software_version=software_version,
        trigger=str(trigger),
        policy=policy,
        policy_params=PolicyParamsRecord.from_json(policy_config.to_dict(), validate=False),
        seed=int(policy_config.seed),
        cost=CostRecord(type=cost_type, default_speed_m_s=speed),
        frame=_frame_record(frame),
        vehicles=tuple(vehicles),
        tasks=tuple(tasks),
        forbidden=tuple(forbidden),
        hysteresis=hysteresis,
        pinned={str(k): str(v) for k, v in (pinned or {}).items()},
        fleet=tuple(str(v) for v in (fleet or ())),
        fences=None if fences is None else FencesRecord.from_json(fences.to_json(),
                                                                    validate=False),
        rally=tuple(RallyPointRecord(lat_deg=_finite(r.lat_deg, "rally.lat_deg"),
                                     lon_deg=_finite(r.lon_deg, "rally.lon_deg"),
                                     alt_rel_m=_finite(r.alt_rel_m, "rally.alt_rel_m"))
                    for r in rally) if rally else None,
    )


allocation_input_record: Final = _as_json(build_allocation_input, "allocation_input_record")
"""``allocation_input_record(**same keywords)``: :func:`build_allocation_input` as the JSON-ready
dict the writer takes."""


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class AllocationInput:
    """An ``/alloc/input`` record read back.

    ``problem`` and ``cost`` are ``None`` when the record holds no vehicles or no tasks (nothing
    was solved). ``incumbent`` and ``min_improvement`` are ``None`` when the daemon did not
    record its hysteresis. ``vehicle_meta`` holds, per vehicle id, the non-core fields of its
    entry that were recorded (:meth:`~gcs_alloc.mcaplog.messages.VehicleEntry.meta`).
    """

    decision_id: int
    now_s: float
    software_version: str
    trigger: str | None
    policy: str
    policy_config: PolicyConfig
    cost_name: str
    default_speed_m_s: float | None
    frame: LocalFrame | None
    problem: Problem | None
    cost: CostModel | None
    vehicle_meta: Mapping[str, Mapping[str, Any]]
    incumbent: Mapping[str, str] | None
    min_improvement: float | None
    switch_cost: Mapping[str, float] = field(default_factory=dict)
    pinned: Mapping[str, str] = dataclasses.field(default_factory=dict)
    fleet: tuple[str, ...] = ()
    fences: FenceRules | None = None
    rally: tuple[GeoPoint, ...] = ()
    """The rally points the daemon had (none: none, or a log written before them)."""


#: What a log of schema 1 (no ``confidence``/``framework`` in its policy parameters) was decided
#: with: the framework always ran, and no probabilities were estimated.
_LEGACY_CONFIDENCE: Final = ConfidenceParams(samples=0)
_LEGACY_FRAMEWORK: Final = True


def _policy_config(params: PolicyParamsRecord) -> PolicyConfig:
    conf = params.confidence
    return PolicyConfig(
        sigma=SigmaParams.from_dict(params.sigma.to_json(), "policy_params.sigma"),
        pair_sigma=SigmaParams.from_dict(params.pair_sigma.to_json(), "policy_params.pair_sigma"),
        samples=params.samples,
        seed=params.seed,
        allocator=params.allocator,
        confidence=_LEGACY_CONFIDENCE if conf is None else ConfidenceParams(
            samples=conf.samples, seed=conf.seed, cost_margin=conf.cost_margin,
            sampling=conf.sampling or "independent"),
        framework=_LEGACY_FRAMEWORK if params.framework is None else params.framework,
    )


def _exact_problem(rec: AllocationInputRecord) -> Problem:
    vehicles = [
        Vehicle(id=v.id, position_m=np.asarray(v.position_m, dtype=np.float64),
                covariance_m2=np.asarray(v.covariance_m2, dtype=np.float64),
                speed_m_s=v.speed_m_s, heading_rad=v.heading_rad,
                turn_radius_m=v.turn_radius_m or 0.0)
        for v in rec.vehicles
    ]
    tasks = [
        Task(id=t.id, position_m=np.asarray(t.position_m, dtype=np.float64),
             covariance_m2=None if t.covariance_m2 is None
             else np.asarray(t.covariance_m2, dtype=np.float64))
        for t in rec.tasks
    ]
    built = Problem.build(vehicles, tasks, list(rec.forbidden))
    # Put back the arrays exactly as logged: they are the ones the core used (already
    # symmetrised/clipped), and a second pass of that repair could move their last bits.
    d = built.dim
    v_cov = np.array([v.covariance_m2 for v in rec.vehicles], dtype=np.float64)
    t_cov = np.zeros((built.n, d, d))
    for j, t in enumerate(rec.tasks):
        if t.covariance_m2 is not None:
            t_cov[j] = np.array(t.covariance_m2, dtype=np.float64)
    return dataclasses.replace(
        built,
        vehicle_cov_m2=_frozen(v_cov),
        task_cov_m2=_frozen(t_cov),
        task_uncertain=_frozen(np.any(t_cov != 0.0, axis=(1, 2))),
        vehicle_sqrt_m=_frozen(np.stack([psd_sqrt(c) for c in v_cov])),
        task_sqrt_m=_frozen(np.stack([psd_sqrt(c) for c in t_cov])),
    )


def read_allocation_input(rec: Any) -> AllocationInput:
    """Parse an ``/alloc/input`` message (checked against its schema) into the core's objects.

    Raises
    ------
    RecordError
        The record breaks its schema (the message names the field's path), or its contents are
        refused by the core (a covariance that is not PSD, an unknown policy, ...).
    """
    topic = ALLOCATION_INPUT.name
    r = AllocationInputRecord.from_json(rec, topic=topic)
    try:
        if r.policy not in POLICIES:
            raise InputError(f"policy: unknown policy {r.policy!r}")
        config = _policy_config(r.policy_params)
        frame = None if r.frame is None else LocalFrame(
            lat_deg=r.frame.lat_deg, lon_deg=r.frame.lon_deg, alt_m=r.frame.alt_m)
        problem: Problem | None = None
        cost: CostModel | None = None
        fences = None if r.fences is None else FenceRules.from_json(r.fences.to_json())
        rally = tuple(GeoPoint(lat_deg=p.lat_deg, lon_deg=p.lon_deg, alt_rel_m=p.alt_rel_m)
                      for p in r.rally or ())
        if r.vehicles and r.tasks:
            problem = _exact_problem(r)
            cost = fenced_cost(make_cost(r.cost.type, problem, r.cost.default_speed_m_s),
                               problem, fences)
    except InputError as exc:
        raise RecordError(topic, r.decision_id, str(exc)) from exc
    hyst = r.hysteresis
    return AllocationInput(
        decision_id=r.decision_id,
        now_s=r.decision_monotonic_s,
        software_version=r.software_version,
        trigger=r.trigger,
        policy=r.policy,
        policy_config=config,
        cost_name=r.cost.type,
        default_speed_m_s=r.cost.default_speed_m_s,
        frame=frame,
        problem=problem,
        cost=cost,
        vehicle_meta={v.id: v.meta() for v in r.vehicles},
        incumbent=None if hyst is None else dict(hyst.incumbent),
        min_improvement=None if hyst is None else hyst.min_improvement,
        switch_cost={} if hyst is None else dict(hyst.switch_cost),
        pinned=dict(r.pinned),
        fleet=r.fleet,
        fences=fences,
        rally=rally,
    )


def problem_from_record(rec: Any) -> tuple[Problem, CostModel, str, PolicyConfig]:
    """``(problem, cost model, policy, policy config)`` of an ``/alloc/input`` record.

    ``solve(problem, policy, cost=cost, config=config)`` then repeats the logged decision.

    Raises
    ------
    RecordError
        As :func:`read_allocation_input`, and when the record holds nothing to solve.
    """
    inp = read_allocation_input(rec)
    if inp.problem is None or inp.cost is None:
        raise RecordError(ALLOCATION_INPUT.name, inp.decision_id, "the record holds no problem "
                          "(no vehicle or no task was free to move)")
    return inp.problem, inp.cost, inp.policy, inp.policy_config


# --- /alloc/decision -----------------------------------------------------------------------------


def _row_dict(row: Any, where: str) -> dict[str, Any]:
    if isinstance(row, Mapping):
        raw = dict(row)
    elif dataclasses.is_dataclass(row) and not isinstance(row, type):
        raw = {f.name: getattr(row, f.name) for f in dataclasses.fields(row)}
    else:
        raise InputError(f"{where}: expected a mapping or a dataclass, got {type(row).__name__}")
    return dict(_plain(raw, where))


def applied_confidence(decision: Decision, plan: Mapping[str, str | None]
                       ) -> tuple[float | None, float | None]:
    """``(p_pair_optimal_min, p_plan_optimal)`` of the free vehicles' plan as applied.

    ``plan`` maps vehicle ids (the decision's, as strings) to task ids; it is the decision's own
    assignment, or the incumbent the hysteresis kept. ``p_pair_optimal_min`` is the lowest
    P(the clairvoyant optimum gives the vehicle its planned task) among the decision's vehicles
    that have a task in ``plan``; ``p_plan_optimal`` is P(the clairvoyant optimum is ``plan`` on
    the decision's vehicles, every pair of it, a vehicle without a task included), from the
    decision's own draws: known for the decision's own assignment, and for another plan only
    while the draws are kept (a live decision, or one re-derived by replay; not one read back
    from a log). Both None when the decision has no probabilities; the second also None for a
    plan it cannot say (another plan without the draws, or a task outside the problem).
    """
    conf = decision.confidence
    if conf is None:
        return None, None
    index, outside = decision.plan_index(plan)
    rows = np.flatnonzero(index >= 0)
    p_min = float(conf.pair_optimal[rows, index[rows]].min()) if rows.size else None
    known = not outside.any()
    if known and np.array_equal(index, decision.task_of_vehicle):
        return p_min, conf.p_plan_optimal
    if known and conf.draw_optima is not None:
        return p_min, conf.plan_probability(index)
    return p_min, None


def applied_regret(decision: Decision, plan: Mapping[str, str | None]) -> Regret | None:
    """The expected regret of the free vehicles' plan as applied (``plan`` as in
    :func:`applied_confidence`): the decision's own, or another plan's from its draws while they
    are kept. None when the decision has no figures, for another plan without the draws, and
    for a plan with a task outside the problem."""
    if decision.confidence is None:
        return None
    index, outside = decision.plan_index(plan)
    return None if outside.any() else decision.regret_of(index)


def _regret_fields(decision: Decision | None, plan: Mapping[str, str | None]
                   ) -> tuple[float | None, float | None, str | None, dict[str, float] | None]:
    """``(expected_regret, its standard error, unit, per vehicle)`` of the plan as applied, as
    logged (a non-finite figure, a plan with a forbidden pair, as null)."""
    regret = None if decision is None else applied_regret(decision, plan)
    if regret is None or not math.isfinite(regret.total):
        return None, None, None, None
    assert decision is not None
    shares = {vid: float(x) for vid, x in zip(decision.vehicle_ids, regret.per_vehicle.tolist(),
                                               strict=True)}
    return regret.total, regret.standard_error, regret.unit, shares


def build_decision(
    *,
    decision_id: int,
    now_s: float,
    decision: Decision | None,
    plan: Mapping[Any, str | None],
    changes: Mapping[Any, tuple[str | None, str | None]],
    kept_incumbent: bool,
    incumbent_cost: float | None,
    candidate_cost: float | None,
    reason: str,
    rows: Sequence[Any] = (),
    table: str | None = None,
    commit: Mapping[str, Any] | None = None,
) -> DecisionRecord:
    """The ``gcs_alloc.Decision`` record for one replan (the engine's ``EngineDecision``).

    Parameters
    ----------
    decision
        The core's decision for the free vehicles (``None`` when nothing was solved); recorded
        as its ``Decision.to_json()``.
    plan
        The whole fleet's plan afterwards, vehicle id or sysid -> task id.
    changes
        Vehicle -> (old task, new task) for the vehicles whose task changed.
    kept_incumbent, incumbent_cost, candidate_cost
        The hysteresis' verdict and the two expected costs it compared.
    reason
        Why the replan happened.
    rows
        The operator's table rows (``PlanRow`` dataclasses or mappings).
    table
        The operator's table as text (``EngineDecision.table()``).

    Notes
    -----
    ``expected_cost`` is the expected total cost of the free vehicles' plan as applied (the
    incumbent's when kept, else the candidate's); ``p_pair_optimal_min`` and ``p_plan_optimal``
    are the probabilities of that same plan (:func:`applied_confidence`): the weakest pair, and
    the whole plan; ``expected_regret``, ``expected_regret_se``, ``regret_unit`` and
    ``vehicle_regret`` its expected regret (:func:`applied_regret`). The core record is
    ``decision.to_json()`` plus ``confidence_method``.
    """
    if isinstance(decision_id, bool) or not isinstance(decision_id, int | np.integer):
        raise InputError(f"decision_id must be an int, got {decision_id!r}")
    plan_s = {str(k): (None if v is None else str(v)) for k, v in plan.items()}
    changes_s: dict[str, tuple[str | None, str | None]] = {}
    for k, pair in changes.items():
        old, new = pair
        changes_s[str(k)] = (None if old is None else str(old), None if new is None else str(new))
    inc = _opt_float(incumbent_cost, "incumbent_cost")
    cand = _opt_float(candidate_cost, "candidate_cost")
    core = None
    p_min = p_plan = None
    if decision is not None:
        # The core's own JSON form, numpy-free and checked finite; trusted, so not validated.
        core_json = _plain(decision.to_json(), "decision")
        core_json["confidence_method"] = (None if decision.confidence is None
                                          else decision.confidence.method)
        core = CoreDecisionRecord.from_json(core_json, validate=False)
        p_min, p_plan = applied_confidence(decision, plan_s)
    regret, regret_se, regret_unit, shares = _regret_fields(decision, plan_s)
    return DecisionRecord(
        decision_id=int(decision_id),
        decision_monotonic_s=float(now_s),
        reason=str(reason),
        policy=None if decision is None else decision.policy,
        assignment=plan_s,
        changes=changes_s,
        applied=not kept_incumbent,
        kept_incumbent=bool(kept_incumbent),
        incumbent_cost=inc,
        candidate_cost=cand,
        expected_cost=inc if kept_incumbent else cand,
        p_pair_optimal_min=p_min,
        p_plan_optimal=p_plan,
        expected_regret=regret,
        expected_regret_se=regret_se,
        regret_unit=regret_unit,
        vehicle_regret=shares,
        rows=tuple(_row_dict(r, f"rows[{i}]") for i, r in enumerate(rows)),
        table=None if table is None else str(table),
        core=core,
        commit=None if commit is None else _plain(dict(commit), "commit"),
    )


decision_record: Final = _as_json(build_decision, "decision_record")
"""``decision_record(**same keywords)``: :func:`build_decision` as the JSON-ready dict the writer
takes."""


def decision_record_from(decision_id: int, engine_decision: Any) -> dict[str, Any]:
    """:func:`decision_record` of an ``EngineDecision`` (any object with its attributes)."""
    ed = engine_decision
    table = ed.table() if callable(getattr(ed, "table", None)) else None
    return decision_record(
        decision_id=decision_id, now_s=ed.now_s, decision=ed.decision, plan=ed.plan,
        changes=ed.changes, kept_incumbent=ed.kept_incumbent, incumbent_cost=ed.incumbent_cost,
        candidate_cost=ed.candidate_cost, reason=ed.reason, rows=getattr(ed, "rows", ()),
        table=table, commit=getattr(ed, "commit", None),
    )


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class LoggedDecision:
    """A ``/alloc/decision`` record read back; ``decision`` is the core's, rebuilt exactly (its
    ``confidence`` without the draws: ``draw_optima`` is None).

    ``p_pair_optimal_min`` and ``p_plan_optimal`` are those of the plan as applied
    (:func:`applied_confidence`); None when not estimated, and in a log of schema 1.
    ``expected_regret`` (``expected_regret_se``, in ``regret_unit``) and ``vehicle_regret`` are
    its expected regret (:func:`applied_regret`); None also in a log written before it.
    """

    decision_id: int
    now_s: float
    reason: str
    policy: str | None
    plan: Mapping[str, str | None]
    changes: Mapping[str, tuple[str | None, str | None]]
    kept_incumbent: bool
    incumbent_cost: float | None
    candidate_cost: float | None
    expected_cost: float | None
    p_pair_optimal_min: float | None
    p_plan_optimal: float | None
    rows: tuple[Mapping[str, Any], ...]
    table: str | None
    decision: Decision | None
    expected_regret: float | None = None
    expected_regret_se: float | None = None
    regret_unit: str | None = None
    vehicle_regret: Mapping[str, float] | None = None
    commit: Mapping[str, Any] | None = None
    """The commit gate's verdict as logged (``gcs_alloc.supervisor.commit``); None: none."""


def _matrix(raw: Sequence[Sequence[float | None]], shape: tuple[int, int], null: float,
            where: str) -> FloatArray:
    a = np.array([[null if x is None else x for x in row] for row in raw], dtype=np.float64)
    if a.shape != shape:
        raise InputError(f"{where}: shape {a.shape}, expected {shape}")
    return a


def _core_decision(core: CoreDecisionRecord) -> Decision:
    vids, tids = core.vehicle_ids, core.task_ids
    shape = (len(vids), len(tids))
    ti = {t: j for j, t in enumerate(tids)}
    if set(core.assignment) != set(vids):
        raise InputError("core.assignment: its vehicles are not core.vehicle_ids")
    chosen = np.full(len(vids), -1, dtype=np.intp)
    for i, vid in enumerate(vids):
        tid = core.assignment[vid]
        if tid is not None:
            if tid not in ti:
                raise InputError(f"core.assignment[{vid!r}]: unknown task {tid!r}")
            chosen[i] = ti[tid]
    return Decision(
        policy=core.policy,
        params=dict(core.params),
        vehicle_ids=vids,
        task_ids=tids,
        task_of_vehicle=chosen,
        gamma0=_matrix(core.gamma0, shape, math.nan, "core.gamma0"),
        gamma_s=None if core.gamma_s is None
        else _matrix(core.gamma_s, shape, math.nan, "core.gamma_s"),
        sigma_s=None if core.sigma_s is None
        else _matrix(core.sigma_s, shape, math.nan, "core.sigma_s"),
        expected_cost=_matrix(core.expected_cost, shape, math.inf, "core.expected_cost"),
        cost_std=_matrix(core.cost_std, shape, math.inf, "core.cost_std"),
        confidence=_plan_confidence(core, shape),
    )


def _plan_confidence(core: CoreDecisionRecord, shape: tuple[int, int]) -> PlanConfidence | None:
    """The decision's probabilities from its matrices and ``params.confidence``; no draws."""
    if core.p_pair_optimal is None and core.p_cost_over is None:
        return None  # not estimated (or a log of schema 1)
    if core.p_pair_optimal is None or core.p_cost_over is None or core.p_plan_optimal is None:
        raise InputError("core: p_pair_optimal, p_cost_over and p_plan_optimal go together")
    raw = core.params.get("confidence")
    where = "core.params.confidence"
    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: expected samples, seed and cost_margin with the "
                         f"probabilities, got {type(raw).__name__}")
    samples, seed, margin = raw.get("samples"), raw.get("seed"), raw.get("cost_margin")
    if (not isinstance(samples, int) or not isinstance(seed, int)
            or isinstance(samples, bool) or isinstance(seed, bool)):
        raise InputError(f"{where}: samples and seed must be integers")
    if isinstance(margin, bool) or not isinstance(margin, int | float):
        raise InputError(f"{where}: cost_margin must be a number")
    params = ConfidenceParams(samples=samples, seed=seed, cost_margin=float(margin))
    shares = None
    if core.expected_regret is not None:  # a log written before the regret has none
        by_id = {v.id: v.regret for v in core.vehicles}
        got = [by_id.get(vid) for vid in core.vehicle_ids]
        if any(x is None for x in got):
            raise InputError("core.vehicles: every vehicle's regret goes with expected_regret")
        shares = np.array(got, dtype=np.float64)
    return PlanConfidence(
        pair_optimal=_matrix(core.p_pair_optimal, shape, math.nan, "core.p_pair_optimal"),
        cost_over=_matrix(core.p_cost_over, shape, math.nan, "core.p_cost_over"),
        p_plan_optimal=core.p_plan_optimal,
        samples=params.samples,
        seed=params.seed,
        cost_margin=params.cost_margin,
        method=core.confidence_method or "unknown",
        regret=core.expected_regret,
        regret_se=core.expected_regret_se,
        vehicle_regret=shares,
        cost_unit=core.regret_unit,
    )


def read_decision_record(rec: Any) -> LoggedDecision:
    """Parse an ``/alloc/decision`` message (checked against its schema).

    Raises
    ------
    RecordError
        The record breaks its schema or its core decision is inconsistent (names the field).
    """
    topic = DECISION.name
    r = DecisionRecord.from_json(rec, topic=topic)
    try:
        decision = None if r.core is None else _core_decision(r.core)
    except InputError as exc:
        raise RecordError(topic, r.decision_id, str(exc)) from exc
    return LoggedDecision(
        decision_id=r.decision_id,
        now_s=r.decision_monotonic_s,
        reason=r.reason,
        policy=r.policy,
        plan=dict(r.assignment),
        changes=dict(r.changes),
        kept_incumbent=r.kept_incumbent,
        incumbent_cost=r.incumbent_cost,
        candidate_cost=r.candidate_cost,
        expected_cost=r.expected_cost,
        p_pair_optimal_min=r.p_pair_optimal_min,
        p_plan_optimal=r.p_plan_optimal,
        rows=tuple(dict(x) for x in r.rows),
        table=r.table,
        decision=decision,
        expected_regret=r.expected_regret,
        expected_regret_se=r.expected_regret_se,
        regret_unit=r.regret_unit,
        vehicle_regret=None if r.vehicle_regret is None else dict(r.vehicle_regret),
        commit=None if r.commit is None else dict(r.commit),
    )


# --- the pipeline's settings (for replay --from-telemetry) --------------------------------------

PIPELINE_DETAILS_KEY: Final = "pipeline"
"""Key, in the ``details`` of the daemon's ``start`` event, of :func:`pipeline_details`."""


@dataclass(frozen=True, slots=True, kw_only=True)
class PipelineSettings:
    """What the ingest pipeline ran with: enough to re-run it from ``/telemetry/raw``.

    ``fleet`` ``None`` admits every system id; ``horizontal`` says the core got 2-D problems
    (east, north); ``speeds_m_s`` are the configured cruise speeds by system id.
    """

    registry: RegistryConfig
    propagation: PropagationConfig
    fleet: frozenset[int] | None
    horizontal: bool
    speeds_m_s: Mapping[int, float]


def pipeline_details(*, registry: RegistryConfig, propagation: PropagationConfig,
                     fleet: Iterable[int] | None, horizontal: bool,
                     speeds_m_s: Mapping[int, float] | None = None) -> dict[str, Any]:
    """The pipeline's settings as JSON, for ``details["pipeline"]`` of the ``start`` event."""
    return {
        "registry": {f.name: getattr(registry, f.name) for f in dataclasses.fields(registry)},
        "propagation": {f.name: getattr(propagation, f.name)
                        for f in dataclasses.fields(propagation)},
        "fleet": None if fleet is None else sorted(int(s) for s in fleet),
        "horizontal": bool(horizontal),
        "speeds_m_s": {str(int(k)): float(v) for k, v in (speeds_m_s or {}).items()},
    }


def read_pipeline_details(raw: Any) -> PipelineSettings:
    """:class:`PipelineSettings` from :func:`pipeline_details`' JSON.

    Raises
    ------
    RecordError
        A missing or ill-typed field (unknown fields of the configs are refused by them).
    """
    topic = "/daemon/events"
    try:
        if not isinstance(raw, Mapping):
            raise InputError("pipeline: expected an object")
        fleet = raw.get("fleet")
        return PipelineSettings(
            registry=RegistryConfig(**dict(raw["registry"])),
            propagation=PropagationConfig(**dict(raw["propagation"])),
            fleet=None if fleet is None else frozenset(int(s) for s in fleet),
            horizontal=bool(raw["horizontal"]),
            speeds_m_s={int(k): float(v) for k, v in dict(raw.get("speeds_m_s", {})).items()},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordError(topic, None, f"pipeline settings: {exc}") from exc
