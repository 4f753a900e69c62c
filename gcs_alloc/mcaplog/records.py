"""Core objects <-> the ``/alloc/input`` and ``/alloc/decision`` records: the one place for both.

What this is for: the daemon writes, and replay reads, exactly these records, so a change of one
side cannot silently break the other. :func:`allocation_input_record` turns the problem the core
was given (a :class:`~gcs_alloc.alloc.Problem`, cost, policy and its config) into the
``gcs_alloc.AllocationInput`` message; :func:`read_allocation_input` / :func:`problem_from_record`
turn it back into objects the core solves to the *same bits*. :func:`decision_record` does the
same for the engine's outcome (``gcs_alloc.supervisor.engine.EngineDecision``'s fields) and
:func:`read_decision_record` reads it back, the core's :class:`~gcs_alloc.alloc.Decision`
included.

Exactness. Every float goes through ``float.__repr__`` (JSON), which round-trips exactly; numpy
arrays are written with ``tolist()`` (float64 -> Python float, no rounding). The covariances
written are the ones the :class:`Problem` holds (already symmetrised and clipped by
``Problem.build``); on reading, the problem is validated with ``Problem.build`` and then given
those exact arrays back, so a second symmetrise/clip pass cannot move a bit. ``+inf`` (a forbidden
pair's cost) is JSON ``null`` in the decision's matrices and reads back as ``+inf``.

What it must not do: write files (``writer`` does), solve anything, or import the daemon (it
accepts any object with the engine's attribute names).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, TypeVar

import numpy as np
from numpy.typing import NDArray

from gcs_alloc import __version__
from gcs_alloc.alloc.costs import CostModel, make_cost
from gcs_alloc.alloc.decision import Decision
from gcs_alloc.alloc.policies import POLICIES, PolicyConfig
from gcs_alloc.alloc.problem import FloatArray, Problem, Task, Vehicle, psd_sqrt
from gcs_alloc.alloc.sigma import SigmaParams
from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog.errors import McapLogError
from gcs_alloc.mcaplog.topics import ALLOCATION_INPUT_SCHEMA, DECISION_SCHEMA
from gcs_alloc.mcaplog.validate import schema_errors
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig

__all__ = [
    "PIPELINE_DETAILS_KEY",
    "AllocationInput",
    "LoggedDecision",
    "PipelineSettings",
    "RecordError",
    "allocation_input_record",
    "decision_record",
    "decision_record_from",
    "pipeline_details",
    "problem_from_record",
    "read_allocation_input",
    "read_decision_record",
    "read_pipeline_details",
]

#: Fields of a vehicle entry that the core's problem owns; ``vehicle_meta`` may not override them.
_CORE_VEHICLE_FIELDS: Final = frozenset({"id", "position_m", "covariance_m2", "speed_m_s"})


class RecordError(McapLogError, ValueError):
    """A logged record does not have the shape its schema says, or cannot be rebuilt.

    Attributes
    ----------
    topic : str
        ``"/alloc/input"`` or ``"/alloc/decision"``.
    decision_id : int | None
        The record's decision id, when it could be read.
    """

    def __init__(self, topic: str, decision_id: int | None, message: str) -> None:
        self.topic = topic
        self.decision_id = decision_id
        which = "" if decision_id is None else f" decision {decision_id}"
        super().__init__(f"{topic}{which}: {message}")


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


def _frame_dict(frame: LocalFrame | Mapping[str, Any] | None) -> dict[str, float] | None:
    if frame is None:
        return None
    if isinstance(frame, LocalFrame):
        return {"lat_deg": frame.lat_deg, "lon_deg": frame.lon_deg, "alt_m": frame.alt_m}
    try:
        return {k: float(frame[k]) for k in ("lat_deg", "lon_deg", "alt_m")}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"frame: expected lat_deg, lon_deg and alt_m ({exc})") from None


def _check(topic: str, rec: Any, schema: Mapping[str, Any]) -> int | None:
    if not isinstance(rec, Mapping):
        raise RecordError(topic, None, f"expected a JSON object, got {type(rec).__name__}")
    raw_id = rec.get("decision_id")
    decision_id = raw_id if isinstance(raw_id, int) and not isinstance(raw_id, bool) else None
    errors = schema_errors(dict(rec), schema)
    if errors:
        more = "" if len(errors) == 1 else f" (and {len(errors) - 1} more)"
        raise RecordError(topic, decision_id, f"{errors[0]}{more}")
    return decision_id


_ScalarT = TypeVar("_ScalarT", bound=np.generic)


def _frozen(a: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
    a.setflags(write=False)
    return a


# --- /alloc/input --------------------------------------------------------------------------------


def allocation_input_record(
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
) -> dict[str, Any]:
    """The ``gcs_alloc.AllocationInput`` message for one decision.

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
        Per vehicle id (the problem's id, or the sysid): extra JSON-able facts merged into the
        vehicle's entry, e.g. ``sysid``, ``compid``, ``cov_source``, ``fix_monotonic_s``,
        ``age_s``, ``velocity_m_s``. They may not override the core's fields.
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

    Raises
    ------
    InputError
        An unknown policy or cost, non-finite numbers, a ``vehicle_meta`` entry for an unknown
        vehicle or one that overrides a core field.
    """
    if isinstance(decision_id, bool) or not isinstance(decision_id, int | np.integer):
        raise InputError(f"decision_id must be an int, got {decision_id!r}")
    if policy not in POLICIES:
        raise InputError(
            f"policy: unknown policy {policy!r} (expected one of {', '.join(POLICIES)})")
    if cost_name not in ("distance", "travel_time"):
        raise InputError(f"cost: unknown cost {cost_name!r} (expected 'distance' or 'travel_time')")
    speed = _opt_float(default_speed_m_s, "default_speed_m_s")
    meta = {str(k): v for k, v in (vehicle_meta or {}).items()}
    vehicles: list[dict[str, Any]] = []
    tasks: list[dict[str, Any]] = []
    forbidden: list[list[str]] = []
    if problem is not None:
        make_cost(cost_name, problem, speed)  # refuses what the core would refuse
        unknown = sorted(set(meta) - set(problem.vehicle_ids))
        if unknown:
            raise InputError(f"vehicle_meta: unknown vehicle id(s) {unknown}")
        for i, vid in enumerate(problem.vehicle_ids):
            entry: dict[str, Any] = {
                "id": vid,
                "position_m": problem.vehicle_mean_m[i].tolist(),
                "covariance_m2": problem.vehicle_cov_m2[i].tolist(),
                "speed_m_s": _opt_float(float(problem.speed_m_s[i]), f"vehicle {vid!r} speed_m_s"),
            }
            extra = meta.get(vid, {})
            clash = sorted(set(extra) & _CORE_VEHICLE_FIELDS)
            if clash:
                raise InputError(f"vehicle_meta[{vid!r}]: may not override {clash}")
            entry.update(_plain(dict(extra), f"vehicle_meta[{vid!r}]"))
            vehicles.append(entry)
        for j, tid in enumerate(problem.task_ids):
            tasks.append({
                "id": tid,
                "position_m": problem.task_mean_m[j].tolist(),
                "covariance_m2": (
                    problem.task_cov_m2[j].tolist() if bool(problem.task_uncertain[j]) else None
                ),
            })
        for i, j in zip(*np.nonzero(problem.forbidden)):
            forbidden.append([problem.vehicle_ids[int(i)], problem.task_ids[int(j)]])
    hysteresis: dict[str, Any] | None = None
    if min_improvement is not None:
        if previous_plan is None:
            raise InputError("previous_plan is needed with min_improvement: the engine's plan "
                             "just before this decision ({} when there was none)")
        mi = _opt_float(min_improvement, "min_improvement")
        incumbent: dict[str, str] = {}
        if problem is not None and previous_plan:
            prev = {str(k): v for k, v in previous_plan.items()}
            open_tasks = set(problem.task_ids)
            incumbent = {
                vid: str(prev[vid])
                for vid in problem.vehicle_ids
                if prev.get(vid) is not None and prev[vid] in open_tasks
            }
        hysteresis = {"incumbent": incumbent, "min_improvement": mi}
    return {
        "decision_id": int(decision_id),
        "decision_monotonic_s": float(now_s),
        "software_version": software_version,
        "trigger": str(trigger),
        "policy": policy,
        "policy_params": policy_config.to_dict(),
        "seed": int(policy_config.seed),
        "cost": {"type": cost_name, "default_speed_m_s": speed},
        "frame": _frame_dict(frame),
        "vehicles": vehicles,
        "tasks": tasks,
        "forbidden": forbidden,
        "hysteresis": hysteresis,
        "pinned": {str(k): str(v) for k, v in (pinned or {}).items()},
        "fleet": [str(v) for v in (fleet or ())],
    }


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class AllocationInput:
    """An ``/alloc/input`` record read back.

    ``problem`` and ``cost`` are ``None`` when the record holds no vehicles or no tasks (nothing
    was solved). ``incumbent`` and ``min_improvement`` are ``None`` when the daemon did not
    record its hysteresis.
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
    pinned: Mapping[str, str] = dataclasses.field(default_factory=dict)
    fleet: tuple[str, ...] = ()


def _policy_config(params: Mapping[str, Any]) -> PolicyConfig:
    return PolicyConfig(
        sigma=SigmaParams.from_dict(dict(params["sigma"]), "policy_params.sigma"),
        pair_sigma=SigmaParams.from_dict(dict(params["pair_sigma"]), "policy_params.pair_sigma"),
        samples=int(params["samples"]),
        seed=int(params["seed"]),
        allocator=str(params["allocator"]),
    )


def _exact_problem(rec: Mapping[str, Any]) -> Problem:
    vehicles = [
        Vehicle(id=v["id"], position_m=v["position_m"], covariance_m2=v["covariance_m2"],
                speed_m_s=v["speed_m_s"])
        for v in rec["vehicles"]
    ]
    tasks = [
        Task(id=t["id"], position_m=t["position_m"], covariance_m2=t["covariance_m2"])
        for t in rec["tasks"]
    ]
    built = Problem.build(vehicles, tasks, [(p[0], p[1]) for p in rec["forbidden"]])
    # Put back the arrays exactly as logged: they are the ones the core used (already
    # symmetrised/clipped), and a second pass of that repair could move their last bits.
    d = built.dim
    v_cov = np.array([v["covariance_m2"] for v in rec["vehicles"]], dtype=np.float64)
    t_cov = np.zeros((built.n, d, d))
    for j, t in enumerate(rec["tasks"]):
        if t["covariance_m2"] is not None:
            t_cov[j] = np.array(t["covariance_m2"], dtype=np.float64)
    return dataclasses.replace(
        built,
        vehicle_cov_m2=_frozen(v_cov),
        task_cov_m2=_frozen(t_cov),
        task_uncertain=_frozen(np.any(t_cov != 0.0, axis=(1, 2))),
        vehicle_sqrt_m=_frozen(np.stack([psd_sqrt(c) for c in v_cov])),
        task_sqrt_m=_frozen(np.stack([psd_sqrt(c) for c in t_cov])),
    )


def read_allocation_input(rec: Any) -> AllocationInput:
    """Check an ``/alloc/input`` message against its schema and rebuild the core's objects.

    Raises
    ------
    RecordError
        The record breaks its schema (the message names the field's path), or its contents are
        refused by the core (a covariance that is not PSD, an unknown policy, ...).
    """
    topic = "/alloc/input"
    decision_id = _check(topic, rec, ALLOCATION_INPUT_SCHEMA)
    assert decision_id is not None  # required integer, checked by the schema
    try:
        policy = str(rec["policy"])
        if policy not in POLICIES:
            raise InputError(f"policy: unknown policy {policy!r}")
        config = _policy_config(rec["policy_params"])
        cost_name = str(rec["cost"]["type"])
        speed = rec["cost"]["default_speed_m_s"]
        speed = None if speed is None else float(speed)
        frame_raw = rec["frame"]
        frame = None if frame_raw is None else LocalFrame(
            lat_deg=float(frame_raw["lat_deg"]), lon_deg=float(frame_raw["lon_deg"]),
            alt_m=float(frame_raw["alt_m"]))
        problem: Problem | None = None
        cost: CostModel | None = None
        if rec["vehicles"] and rec["tasks"]:
            problem = _exact_problem(rec)
            cost = make_cost(cost_name, problem, speed)
        hyst = rec.get("hysteresis")
        incumbent = None if hyst is None else {str(k): str(v) for k, v in hyst["incumbent"].items()}
        min_improvement = None if hyst is None else float(hyst["min_improvement"])
    except InputError as exc:
        raise RecordError(topic, decision_id, str(exc)) from exc
    meta = {
        str(v["id"]): {k: x for k, x in v.items() if k not in _CORE_VEHICLE_FIELDS}
        for v in rec["vehicles"]
    }
    trigger = rec.get("trigger")
    return AllocationInput(
        decision_id=decision_id,
        now_s=float(rec["decision_monotonic_s"]),
        software_version=str(rec["software_version"]),
        trigger=None if trigger is None else str(trigger),
        policy=policy,
        policy_config=config,
        cost_name=cost_name,
        default_speed_m_s=speed,
        frame=frame,
        problem=problem,
        cost=cost,
        vehicle_meta=meta,
        incumbent=incumbent,
        min_improvement=min_improvement,
        pinned={str(k): str(v) for k, v in rec.get("pinned", {}).items()},
        fleet=tuple(str(v) for v in rec.get("fleet", ())),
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
        raise RecordError("/alloc/input", inp.decision_id, "the record holds no problem "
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


def _applied_confidence(decision: Decision, plan: Mapping[str, str | None]) -> float | None:
    ti = {tid: j for j, tid in enumerate(decision.task_ids)}
    values = []
    for i, vid in enumerate(decision.vehicle_ids):
        tid = plan.get(vid)
        if tid is not None and tid in ti:
            values.append(min(1.0, max(0.0, float(decision.gamma_s[i, ti[tid]]))))
    return min(values) if values else None


def decision_record(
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
) -> dict[str, Any]:
    """The ``gcs_alloc.Decision`` message for one replan (the engine's ``EngineDecision``).

    Parameters
    ----------
    decision
        The core's decision for the free vehicles (``None`` when nothing was solved).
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
    incumbent's when kept, else the candidate's); ``confidence`` is the lowest clipped Γs among
    the free vehicles' planned pairs (the weakest link).
    """
    if isinstance(decision_id, bool) or not isinstance(decision_id, int | np.integer):
        raise InputError(f"decision_id must be an int, got {decision_id!r}")
    plan_s = {str(k): (None if v is None else str(v)) for k, v in plan.items()}
    changes_s: dict[str, list[str | None]] = {}
    for k, pair in changes.items():
        old, new = pair
        changes_s[str(k)] = [None if old is None else str(old), None if new is None else str(new)]
    inc = _opt_float(incumbent_cost, "incumbent_cost")
    cand = _opt_float(candidate_cost, "candidate_cost")
    out: dict[str, Any] = {
        "decision_id": int(decision_id),
        "decision_monotonic_s": float(now_s),
        "reason": str(reason),
        "policy": None if decision is None else decision.policy,
        "assignment": plan_s,
        "changes": changes_s,
        "applied": not kept_incumbent,
        "kept_incumbent": bool(kept_incumbent),
        "incumbent_cost": inc,
        "candidate_cost": cand,
        "expected_cost": inc if kept_incumbent else cand,
        "confidence": None if decision is None else _applied_confidence(decision, plan_s),
        "rows": [_row_dict(r, f"rows[{i}]") for i, r in enumerate(rows)],
        "core": None if decision is None else _plain(decision.to_json(), "decision"),
    }
    if table is not None:
        out["table"] = str(table)
    return out


def decision_record_from(decision_id: int, engine_decision: Any) -> dict[str, Any]:
    """:func:`decision_record` of an ``EngineDecision`` (any object with its attributes)."""
    ed = engine_decision
    table = ed.table() if callable(getattr(ed, "table", None)) else None
    return decision_record(
        decision_id=decision_id, now_s=ed.now_s, decision=ed.decision, plan=ed.plan,
        changes=ed.changes, kept_incumbent=ed.kept_incumbent, incumbent_cost=ed.incumbent_cost,
        candidate_cost=ed.candidate_cost, reason=ed.reason, rows=getattr(ed, "rows", ()),
        table=table,
    )


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class LoggedDecision:
    """A ``/alloc/decision`` record read back; ``decision`` is the core's, rebuilt exactly."""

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
    confidence: float | None
    rows: tuple[Mapping[str, Any], ...]
    table: str | None
    decision: Decision | None


def _matrix(raw: Any, shape: tuple[int, int], null: float, where: str) -> FloatArray:
    a = np.array([[null if x is None else x for x in row] for row in raw], dtype=np.float64)
    if a.shape != shape:
        raise InputError(f"{where}: shape {a.shape}, expected {shape}")
    return a


def _core_decision(core: Mapping[str, Any]) -> Decision:
    vids = tuple(str(v) for v in core["vehicle_ids"])
    tids = tuple(str(t) for t in core["task_ids"])
    shape = (len(vids), len(tids))
    ti = {t: j for j, t in enumerate(tids)}
    assignment = core["assignment"]
    if set(assignment) != set(vids):
        raise InputError("core.assignment: its vehicles are not core.vehicle_ids")
    chosen = np.full(len(vids), -1, dtype=np.intp)
    for i, vid in enumerate(vids):
        tid = assignment[vid]
        if tid is not None:
            if tid not in ti:
                raise InputError(f"core.assignment[{vid!r}]: unknown task {tid!r}")
            chosen[i] = ti[tid]
    return Decision(
        policy=str(core["policy"]),
        params=dict(core["params"]),
        vehicle_ids=vids,
        task_ids=tids,
        task_of_vehicle=chosen,
        gamma0=_matrix(core["gamma0"], shape, math.nan, "core.gamma0"),
        gamma_s=_matrix(core["gamma_s"], shape, math.nan, "core.gamma_s"),
        sigma_s=_matrix(core["sigma_s"], shape, math.nan, "core.sigma_s"),
        expected_cost=_matrix(core["expected_cost"], shape, math.inf, "core.expected_cost"),
        cost_std=_matrix(core["cost_std"], shape, math.inf, "core.cost_std"),
    )


def read_decision_record(rec: Any) -> LoggedDecision:
    """Check a ``/alloc/decision`` message against its schema and read it back.

    Raises
    ------
    RecordError
        The record breaks its schema or its core decision is inconsistent (names the field).
    """
    topic = "/alloc/decision"
    decision_id = _check(topic, rec, DECISION_SCHEMA)
    assert decision_id is not None
    try:
        core = rec["core"]
        decision = None if core is None else _core_decision(core)
    except InputError as exc:
        raise RecordError(topic, decision_id, str(exc)) from exc
    changes = {str(k): (v[0], v[1]) for k, v in rec["changes"].items()}
    table = rec.get("table")

    def opt(key: str) -> float | None:
        v = rec.get(key)
        return None if v is None else float(v)

    return LoggedDecision(
        decision_id=decision_id,
        now_s=float(rec["decision_monotonic_s"]),
        reason=str(rec["reason"]),
        policy=rec["policy"],
        plan={str(k): v for k, v in rec["assignment"].items()},
        changes=changes,
        kept_incumbent=bool(rec["kept_incumbent"]),
        incumbent_cost=opt("incumbent_cost"),
        candidate_cost=opt("candidate_cost"),
        expected_cost=opt("expected_cost"),
        confidence=opt("confidence"),
        rows=tuple(dict(r) for r in rec.get("rows", ())),
        table=None if table is None else str(table),
        decision=decision,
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
