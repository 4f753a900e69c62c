"""The typed records of our own topics: one frozen dataclass per record kind, and its parts.

What this is for: these types are the log's contract. The JSON Schema each channel registers is
generated from them (:mod:`gcs_alloc.mcaplog.schema`), the daemon writes through them
(``records``, ``topics``, ``gcs_alloc.mcaplog.daemon_records`` build them and call
:meth:`~gcs_alloc.mcaplog.schema.JsonRecord.to_json`), and replay reads into them
(:meth:`~gcs_alloc.mcaplog.schema.JsonRecord.from_json` validates first and names the bad
field). A field without a default is required; every field is written (``None`` as ``null``)
but those marked ``OMIT_NONE``, which are written only when set, as the daemon has always
written them. Class docstrings and ``Meta`` descriptions become the schema's descriptions. Changing or
removing a required field means bumping ``topics.LOG_SCHEMA_VERSION``; adding an optional one
does not (readers ignore fields they do not know).

Older logs. Schema 2 (the calibrated probabilities, issue 13) made the core decision's
``gamma_s``/``sigma_s`` nullable (the framework runs only where asked) and replaced the Γs
"confidence" with probabilities; a log of schema 1 still reads: the fields it lacks are optional
and read as ``None``, and the fields only it has (``confidence``, marked "Log schema 1 only") are
declared so that the schema documents them, never written, and ignored by the readers.

The Foxglove messages (``foxglove.LocationFix``, ``GeoJSON``, ``Log``, ``SceneUpdate``,
``FrameTransforms``) are not here: their schemas are Foxglove's, vendored verbatim
(``foxglove_schemas``), and ``foxglove`` builds them.

What it must not do: import the allocation core or numpy (``records`` converts), or hold
anything that is not JSON data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal

from gcs_alloc.mcaplog.schema import OMIT_NONE, JsonRecord, Meta

__all__ = [
    "AllocationInputRecord",
    "ConfidenceParamsRecord",
    "CoreDecisionRecord",
    "CoreVehicleRecord",
    "CostRecord",
    "DaemonEventRecord",
    "DecisionRecord",
    "FrameRecord",
    "HysteresisRecord",
    "ItemDifferenceRecord",
    "PolicyParamsRecord",
    "RallyPointRecord",
    "RawTelemetryRecord",
    "RouteDecisionRecord",
    "RouteTaskRecord",
    "RouteVehicleRecord",
    "SigmaRecord",
    "TaskEntry",
    "UploadItemRecord",
    "UploadResultRecord",
    "VehicleEntry",
    "VehicleStatusRecord",
]

Vec23 = Annotated[tuple[float, ...], Meta(min_items=2, max_items=3)]
"""A position or velocity in the local ENU frame: (east, north) or (east, north, up)."""

Matrix = tuple[tuple[float, ...], ...]
"""A small matrix (a covariance), row-major."""

MatrixOrNulls = Sequence[Sequence[float | None]]
"""One of the core decision's m x n matrices; ``null`` stands for a non-finite entry. Kept as the
lists it is written and read as (no per-element copy: these are the big ones)."""


# --- /telemetry/raw ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class RawTelemetryRecord(JsonRecord):
    """One MAVLink packet exactly as it arrived (SETUP_SIGNING never logged)."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.RawTelemetry"

    link: Annotated[str, Meta("Link name or connection string it came in on")]
    arrival_monotonic_s: Annotated[
        float, Meta("The daemon's monotonic clock at arrival: the now_s ingest ran with")]
    data_b64: Annotated[str, Meta("The packet's bytes, base64 (RFC 4648)")]
    sysid: Annotated[int | None, OMIT_NONE] = None
    compid: Annotated[int | None, OMIT_NONE] = None
    msgid: Annotated[int | None, OMIT_NONE] = None
    msg_name: Annotated[str | None, OMIT_NONE] = None


# --- /alloc/input --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class SigmaRecord(JsonRecord):
    """Sigma-point parameters (gcs_alloc.alloc.sigma.SigmaParams.to_dict)."""

    kind: Literal["julier", "merwe"]
    alpha: float
    beta: float
    kappa: float | None


@dataclass(frozen=True, slots=True, kw_only=True)
class ConfidenceParamsRecord(JsonRecord):
    """How the calibrated probabilities were estimated
    (gcs_alloc.alloc.confidence.ConfidenceParams.to_dict): seeded draws of the true positions."""

    samples: Annotated[int, Meta("Draws of the true positions (0: no probabilities)")]
    seed: Annotated[int, Meta("Seed of numpy.random.default_rng the draws come from")]
    cost_margin: Annotated[
        float, Meta("A cost is 'over' above (1 + cost_margin) times its expected cost")]
    # Written only for the hypercube: absent, the draws were independent (every log before it).
    sampling: Annotated[
        Literal["latin-hypercube"] | None, OMIT_NONE,
        Meta("How the draws were made: latin-hypercube, a Latin hypercube in the standard "
             "normals; absent, independent normals")] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class PolicyParamsRecord(JsonRecord):
    """The policy's configuration (gcs_alloc.alloc.policies.PolicyConfig.to_dict)."""

    sigma: SigmaRecord
    pair_sigma: SigmaRecord
    samples: int
    seed: int
    allocator: str
    # Absent from logs of schema 1, which predate both: those decisions always ran the framework
    # and had no probabilities, and are read back so (framework on, confidence samples 0).
    confidence: Annotated[
        ConfidenceParamsRecord | None,
        Meta("The calibrated probabilities' parameters; absent in log schema 1 (none computed)"),
    ] = None
    framework: Annotated[
        bool | None,
        Meta("Whether the paper's framework (Γs, Σs) ran whatever the policy; absent in log "
             "schema 1 (it always ran)"),
    ] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class CostRecord(JsonRecord):
    """The cost model, as given to gcs_alloc.alloc.make_cost."""

    type: Literal["distance", "travel_time"]
    default_speed_m_s: float | None


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameRecord(JsonRecord):
    """The origin of the local ENU frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleEntry(JsonRecord):
    """One vehicle as the core received it (id, mean, covariance, speed), plus what the daemon
    knew about it (sysid, covariance source, fix age, ...)."""

    id: str
    position_m: Vec23
    covariance_m2: Matrix
    speed_m_s: float | None
    sysid: Annotated[int | None, OMIT_NONE] = None
    compid: Annotated[int | None, OMIT_NONE] = None
    cov_source: Annotated[str | None, OMIT_NONE] = None
    fix_monotonic_s: Annotated[float | None, OMIT_NONE] = None
    age_s: Annotated[float | None, OMIT_NONE] = None
    velocity_m_s: Annotated[Vec23 | None, OMIT_NONE] = None
    #: A fixed-wing's: the heading its path starts on (ENU rad, counter-clockwise from east)
    #: and the radius it turns on, m (absent: it turns on the spot; older logs).
    heading_rad: Annotated[float | None, OMIT_NONE] = None
    turn_radius_m: Annotated[float | None, OMIT_NONE] = None

    #: Fields the core's problem owns (the rest is what the daemon knew: ``meta``).
    CORE_FIELDS: ClassVar[frozenset[str]] = frozenset(
        {"id", "position_m", "covariance_m2", "speed_m_s", "heading_rad", "turn_radius_m"})

    def meta(self) -> dict[str, Any]:
        """The daemon's facts about the vehicle that were recorded (its non-core fields)."""
        out = self.to_json()
        for name in self.CORE_FIELDS:
            out.pop(name, None)
        return out


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskEntry(JsonRecord):
    """One task as the core received it; covariance_m2 is null for an exact position."""

    id: str
    position_m: Vec23
    covariance_m2: Matrix | None


@dataclass(frozen=True, slots=True, kw_only=True)
class FenceShapeRecord(JsonRecord):
    """One fence in the decision's local frame (``gcs_alloc.geofence.FenceShape``): a polygon
    or a circle, metres East/North of the frame's origin."""

    kind: Literal["exclusion", "inclusion"]
    name: str = ""
    polygon_m: Annotated[tuple[tuple[float, float], ...], Meta(
        "The vertices (east_m, north_m), the first not repeated; empty for a circle")] = ()
    center_m: Annotated[tuple[float, float] | None, OMIT_NONE] = None
    radius_m: Annotated[float | None, OMIT_NONE] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class FencesRecord(JsonRecord):
    """The fences a decision kept its legs clear of (``gcs_alloc.geofence.FenceRules``)."""

    margin_m: Annotated[float, Meta("The distance kept from every fence, m")]
    crossing: Annotated[Literal["around", "forbid"], Meta(
        "A leg whose straight line crosses: costed (and flown) the way round, or not planned")]
    shapes: tuple[FenceShapeRecord, ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class RallyPointRecord(JsonRecord):
    """One rally point of the tasks files (``gcs_alloc.daemon.settings.RallyPoint``): where a
    mission ends with ``[mission] end_action = "rally"``. In latitude and longitude, as read, not
    in the decision's frame: the mission planner flies to it by its place, and the allocation
    core never sees it."""

    lat_deg: float
    lon_deg: float
    alt_rel_m: Annotated[float, Meta("Metres above home (0: on the ground)")]


@dataclass(frozen=True, slots=True, kw_only=True)
class HysteresisRecord(JsonRecord):
    """What the daemon's hysteresis compared the new plan with: the incumbent pairs of the
    vehicles in this problem, and the improvement it needed."""

    incumbent: Mapping[str, str]
    min_improvement: float
    switch_cost: Annotated[
        Mapping[str, float],
        Meta("Per flying vehicle of the incumbent, what turning it round costs in the cost's "
             "unit (the metres it flew toward its task), added to the candidate when it gives "
             "that vehicle another task; empty in logs written before it"),
    ] = field(default_factory=dict)


@dataclass(frozen=True, slots=True, kw_only=True)
class AllocationInputRecord(JsonRecord):
    """Everything one decision was computed from, exactly as the core received it (floats as
    Python writes them, so they read back bit for bit). Written and read by
    gcs_alloc.mcaplog.records."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.AllocationInput"

    decision_id: int
    decision_monotonic_s: float
    software_version: str
    trigger: str | None = None
    policy: str
    policy_params: PolicyParamsRecord
    seed: int | None
    cost: CostRecord
    frame: FrameRecord | None
    vehicles: tuple[VehicleEntry, ...]
    tasks: tuple[TaskEntry, ...]
    forbidden: tuple[tuple[str, str], ...]
    hysteresis: HysteresisRecord | None = None
    pinned: Annotated[
        Mapping[str, str],
        Meta("Pairs held out of the problem by the dwell time: vehicle -> task"),
    ] = field(default_factory=dict)
    fleet: Annotated[
        tuple[str, ...], Meta("Every vehicle eligible at this decision, pinned ones included")
    ] = ()
    fences: Annotated[FencesRecord | None, OMIT_NONE] = None
    rally: Annotated[
        tuple[RallyPointRecord, ...] | None, OMIT_NONE,
        Meta("The rally points the daemon had at this decision (for the missions' end, not the "
             "allocation); absent when it had none, and in logs written before them"),
    ] = None


# --- /alloc/decision -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class CoreVehicleRecord(JsonRecord):
    """One vehicle's share of the core's decision (gcs_alloc.alloc.decision.VehicleOutcome)."""

    id: str
    task: str | None = None
    expected_cost: float | None = None
    cost_std: float | None = None
    p_pair_optimal: Annotated[
        float | None,
        Meta("P(the clairvoyant optimum - the best assignment had the true positions been known "
             "- gives this vehicle this task, or none where it has none); null when not "
             "estimated"),
    ] = None
    p_cost_over: Annotated[
        float | None, Meta("P(its true cost on this task exceeds cost_threshold)")] = None
    cost_threshold: Annotated[
        float | None, Meta("(1 + cost_margin) x its expected cost on this task")] = None
    weight_share: Annotated[
        float | None,
        Meta("The paper's Γs[i, j]: the share of sigma-point weight giving it this task (not a "
             "probability); null unless the framework ran"),
    ] = None
    regret: Annotated[
        float | None,
        Meta("Its share of the plan's expected_regret, E[c_i,plan(i) - c_i,opt(i)] in the "
             "decision's regret_unit (the shares sum to it; one may be negative); null when "
             "not estimated, and in logs written before it"),
    ] = None
    confidence: Annotated[
        float | None,
        Meta("Log schema 1 only: Γs[i, j] clipped to [0, 1]; no longer written, ignored"),
        OMIT_NONE,
    ] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class CoreDecisionRecord(JsonRecord):
    """The core's Decision.to_json() for the vehicles that were free to move (null when none
    were), and how its probabilities were estimated (confidence_method); null in
    expected_cost/cost_std is +inf (a forbidden pair), in p_cost_over a forbidden pair."""

    policy: str
    assignment: Mapping[str, str | None]
    total_expected_cost: float
    p_plan_optimal: Annotated[
        float | None,
        Meta("P(the clairvoyant optimum is this whole assignment); null when not estimated "
             "(and in log schema 1)"),
    ] = None
    expected_regret: Annotated[
        float | None,
        Meta("E[true cost of this assignment - true cost of the clairvoyant optimum] over the "
             "confidence draws, in regret_unit: its expected extra cost over allocating with "
             "perfect knowledge of the positions; null when not estimated, and in logs written "
             "before it"),
    ] = None
    expected_regret_se: Annotated[
        float | None,
        Meta("The standard error of expected_regret (an upper bound for the hypercube draws)"),
    ] = None
    regret_unit: Annotated[
        str | None, Meta("The unit of the regret: m (distance cost) or s (travel time)")] = None
    vehicles: tuple[CoreVehicleRecord, ...] = ()
    params: Mapping[str, Any]
    vehicle_ids: tuple[str, ...]
    task_ids: tuple[str, ...]
    gamma0: MatrixOrNulls
    gamma_s: Annotated[
        MatrixOrNulls | None, Meta("The paper's Γs; null unless the framework ran")]
    sigma_s: Annotated[
        MatrixOrNulls | None, Meta("The paper's Σs; null unless the framework ran")]
    expected_cost: MatrixOrNulls
    cost_std: MatrixOrNulls
    p_pair_optimal: Annotated[
        MatrixOrNulls | None,
        Meta("P(the clairvoyant optimum gives vehicle i task j); null when not estimated (and "
             "in log schema 1)"),
    ] = None
    p_cost_over: Annotated[
        MatrixOrNulls | None,
        Meta("P(c_ij > (1 + cost_margin) E[c_ij]); null when not estimated (and in log "
             "schema 1)"),
    ] = None
    confidence_method: Annotated[
        str | None,
        Meta("How each draw's optimum was solved (kernel or hungarian); null when not "
             "estimated"),
    ] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class DecisionRecord(JsonRecord):
    """One allocation decision in full: the plan the fleet got, what changed, the hysteresis
    figures, the operator's table and the core's decision. Written and read by
    gcs_alloc.mcaplog.records."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.Decision"

    decision_id: int
    decision_monotonic_s: float
    reason: str
    policy: str | None
    assignment: Annotated[
        Mapping[str, str | None],
        Meta("The whole fleet's plan afterwards: vehicle id (a string) -> task id"),
    ]
    changes: Annotated[
        Mapping[str, tuple[str | None, str | None]],
        Meta("vehicle id -> [old task, new task] for the vehicles whose task changed"),
    ]
    applied: Annotated[bool, Meta("False when hysteresis kept the old plan")]
    kept_incumbent: bool
    incumbent_cost: float | None
    candidate_cost: float | None
    expected_cost: Annotated[
        float | None, Meta("Expected total cost of the free vehicles' plan as applied")] = None
    p_pair_optimal_min: Annotated[
        float | None,
        Meta("The lowest P(the clairvoyant optimum gives the vehicle this task) among the free "
             "vehicles' pairs as applied"),
    ] = None
    p_plan_optimal: Annotated[
        float | None,
        Meta("P(the clairvoyant optimum is the free vehicles' plan as applied, every pair of "
             "it)"),
    ] = None
    expected_regret: Annotated[
        float | None,
        Meta("E[true cost of the free vehicles' plan as applied - true cost of the clairvoyant "
             "optimum], in regret_unit: what committing to it now is expected to cost over "
             "allocating with perfect knowledge of the positions; null when not estimated, and "
             "in logs written before it"),
    ] = None
    expected_regret_se: Annotated[
        float | None, Meta("The standard error of expected_regret")] = None
    regret_unit: Annotated[
        str | None, Meta("The unit of the regret: m (distance cost) or s (travel time)")] = None
    vehicle_regret: Annotated[
        Mapping[str, float] | None,
        Meta("Free vehicle id -> its share of expected_regret (the shares sum to it)"),
    ] = None
    rows: Annotated[
        tuple[Mapping[str, Any], ...],
        Meta("The operator's table, one object per vehicle (the engine's PlanRow fields)"),
    ] = ()
    core: CoreDecisionRecord | None
    table: Annotated[str | None, Meta("The operator's table as text"), OMIT_NONE] = None
    commit: Annotated[
        Mapping[str, Any] | None,
        Meta("The commit gate's verdict: while a vehicle's estimator converges, who waits for "
             "the fix on its way and the figures weighed (each horizon's reveal per vehicle and "
             "value_of_waiting's verdict; sysids, seed, samples, wait costs), which replay "
             "re-derives; absent when nothing was weighed"),
        OMIT_NONE,
    ] = None
    confidence: Annotated[
        float | None,
        Meta("Log schema 1 only: the lowest clipped Γs among the free vehicles' pairs; no "
             "longer written, ignored"),
        OMIT_NONE,
    ] = None


# --- /mission/upload -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadItemRecord(JsonRecord):
    """One mission item sent (x, y in degE7 for global frames, z in metres)."""

    seq: int
    command: Annotated[int | None, OMIT_NONE] = None
    frame: Annotated[int | None, OMIT_NONE] = None
    x: Annotated[int | None, OMIT_NONE] = None
    y: Annotated[int | None, OMIT_NONE] = None
    z: Annotated[float | None, OMIT_NONE] = None
    params: Annotated[
        tuple[float | None, float | None, float | None, float | None] | None,
        Meta("param1..param4 as sent, null for NaN (the command's default); absent in logs "
             "written before they were logged"),
        OMIT_NONE,
    ] = None
    autocontinue: Annotated[bool | None, OMIT_NONE] = None
    current: Annotated[bool | None, OMIT_NONE] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class ItemDifferenceRecord(JsonRecord):
    """How the read-back differed in meaning: seq (null for the count), field, sent, received
    and, where the autopilot stores less than it is sent, expected."""

    seq: int | None
    field: str
    sent: Any
    received: Any
    expected: Annotated[Any, OMIT_NONE] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadResultRecord(JsonRecord):
    """One mission upload to one vehicle and how it ended."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.UploadResult"

    vehicle_id: str | int
    sysid: int
    compid: Annotated[int | None, OMIT_NONE] = None
    decision_id: Annotated[int | None, OMIT_NONE] = None
    task_id: str | None = None
    items: tuple[UploadItemRecord, ...]
    attempts: int
    retries: int
    result: Annotated[str, Meta("e.g. accepted, error_ack, timeout")]
    transfer: Annotated[str | None, Meta("How the transfer ended (the client's outcome)")] = None
    mav_mission_result: int | None = None
    duration_s: float
    verified: bool | None = None
    detail: str | None = None
    started_monotonic_s: Annotated[float | None, OMIT_NONE] = None
    differences: tuple[ItemDifferenceRecord, ...] = ()
    monotonic_s: float | None = None


# --- /daemon/events ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class DaemonEventRecord(JsonRecord):
    """Start, stop, config reload, errors and other things the daemon did or saw."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.DaemonEvent"

    kind: Annotated[str, Meta("e.g. start, stop, config_reload, error")]
    message: str
    monotonic_s: float | None = None
    details: Annotated[Mapping[str, Any] | None, OMIT_NONE] = None


# --- /alloc/routes --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class RouteVehicleRecord(JsonRecord):
    """A vehicle as a route decision received it (its mean and covariance brought to the
    decision's time, local ENU)."""

    sysid: int
    position_m: Vec23
    covariance_m2: Matrix
    speed_m_s: float | None
    cov_source: str


@dataclass(frozen=True, slots=True, kw_only=True)
class RouteTaskRecord(JsonRecord):
    """A task as a route decision received it (local ENU; covariance null: exact)."""

    id: str
    position_m: Vec23
    covariance_m2: Matrix | None
    service_s: Annotated[float, Meta("Time held at it, s")] = 0.0
    prize: Annotated[float | None, Meta("Optional: what leaving it out costs; null: required")] \
        = None


@dataclass(frozen=True, slots=True, kw_only=True)
class RouteDecisionRecord(JsonRecord):
    """One route decision (``[routes] enabled``): its whole input (``gcs_alloc.supervisor.
    routing.RouteInput``) and what it chose; ``gcs-alloc replay`` re-derives the routes from the
    input bit for bit. Logged between the decision's ``/alloc/input`` and ``/alloc/decision``,
    with the same ``decision_id``."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.RouteDecision"

    decision_id: int
    decision_monotonic_s: float
    trigger: str
    vehicles: tuple[RouteVehicleRecord, ...]
    tasks: tuple[RouteTaskRecord, ...]
    pinned: Annotated[Mapping[str, str], Meta("sysid -> the task it keeps first (its dwell)")]
    incumbent: Annotated[Mapping[str, tuple[str, ...]],
                         Meta("sysid -> the route it was flying (open, free tasks)")]
    forbidden: Annotated[Mapping[str, tuple[str, ...]],
                         Meta("sysid -> tasks its battery rules out")]
    cost: str
    default_speed_m_s: float | None
    horizontal: bool
    min_improvement: float
    iterations: int
    seed: int
    exact_max_tasks: int
    routes: Annotated[Mapping[str, tuple[str, ...]], Meta("sysid -> its route as applied")]
    candidate: Annotated[Mapping[str, tuple[str, ...]],
                         Meta("The solver's routes beyond the kept heads")]
    kept_incumbent: bool
    incumbent_cost: float | None
    candidate_cost: float
    costs: Annotated[Mapping[str, float], Meta("sysid -> its route's expected cost")]
    left_out: tuple[str, ...]
    solver: str
    limits: Annotated[Mapping[str, float], Meta(
        "sysid -> the longest route its battery allows, m, the way home included")] = field(
        default_factory=dict)
    homes: Annotated[Mapping[str, Vec23], Meta("sysid -> where that way home ends (ENU)")] = \
        field(default_factory=dict)
    route_m: Annotated[Mapping[str, float], Meta(
        "sysid -> its route's length with the way home, m (with limits)")] = field(
        default_factory=dict)
    visit_s: Annotated[Mapping[str, float], Meta(
        "sysid -> the seconds a task visited adds to its flight (with limits)")] = field(
        default_factory=dict)
    limit_speeds_m_s: Annotated[Mapping[str, float], Meta(
        "sysid -> the speed at which its seconds at tasks count against its limit, m/s")] = \
        field(default_factory=dict)
    objective: str = "total"
    fences: Annotated[FencesRecord | None, OMIT_NONE] = None


# --- /vehicle/<sysid>/<compid>/state -------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleStatusRecord(JsonRecord):
    """One vehicle's decoded state besides its position, logged with each of its positions: who
    flies it, its battery and fix, where its covariance comes from, and what the daemon makes of
    it. ``null``: the vehicle has not said (no HEARTBEAT, SYS_STATUS or GPS_RAW_INT yet, or a
    field it leaves unknown)."""

    SCHEMA_NAME: ClassVar[str] = "gcs_alloc.VehicleStatus"

    sysid: int
    compid: int
    monotonic_s: Annotated[float, Meta("The daemon's clock when this was logged")]
    fix_age_s: Annotated[float, Meta("How old the position fix behind it is, s")]
    mode: Annotated[str | None, Meta("Flight mode name (e.g. AUTO, POSCTL)")] = None
    mode_class: Annotated[str | None, Meta("automatic, manual or unknown")] = None
    armed: bool | None = None
    held: Annotated[tuple[str, ...], Meta("Why it is held out of the allocation, if it is")] = ()
    task: Annotated[str | None, Meta("The task the plan gives it")] = None
    mission: Annotated[str | None, Meta("Its mission job: phase and last result")] = None
    battery_remaining_pct: int | None = None
    battery_voltage_v: float | None = None
    battery_current_a: float | None = None
    gps_fix_type: Annotated[int | None, Meta("GPS_RAW_INT.fix_type (GPS_FIX_TYPE)")] = None
    gps_fix: Annotated[str | None, Meta("Its name (e.g. TYPE_3D_FIX, TYPE_RTK_FIXED)")] = None
    satellites_visible: int | None = None
    autopilot: Annotated[int | None, Meta("HEARTBEAT.autopilot (MAV_AUTOPILOT)"), OMIT_NONE] = None
    mav_type: Annotated[int | None, Meta("HEARTBEAT.type (MAV_TYPE)"), OMIT_NONE] = None
    cov_source: Annotated[str, Meta("Where its position covariance comes from")]
    horizontal_sigma_m: Annotated[
        float, Meta("Square root of the largest eigenvalue of the horizontal covariance, m")]
