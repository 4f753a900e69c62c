"""What ``gcs-alloc report`` shows, read from one log: decisions, uploads, events, vehicle tracks.

What this is for: :func:`collect` reads a log (finished or cut short) into :class:`ReportData`,
the page's whole content as plain values. The decision log is read as it is, and what a person
needs to read it is derived here, once, for every figure and table alike:

* one clock: every time is seconds since the log's first record, on the daemon's monotonic
  clock (``*_monotonic_s``); records that carry only a wall time (``foxglove.LocationFix``) are
  put on it by the log's own offset between the two (:class:`TimeScale` says how to print it:
  s, min or h, by the log's length);
* each upload classified from what its record holds (``transfer``, ``result``, ``verified``,
  ``mav_mission_result``, ``detail``): verified, accepted but not verified, failed and why,
  cleared (:class:`UploadOutcome`), and linked to the decision that gave the vehicle that task
  (the record's ``decision_id`` when it has one, else the last decision before the upload
  started that gave the vehicle that task);
* each event as a sentence with its vehicle (``vehicle_appeared 1/1:`` becomes "vehicle 1
  appeared (component 1)"; "task T3 reached" names the vehicle the plan had on T3);
* each vehicle's track: its logged positions, when it was held (``vehicle_held``,
  ``hold_ended``, ``hold_released``) and when it was stale (its position records stop while
  the other vehicles' go on; a gap of all of them at once is the daemon's, kept apart);
* with routes (``/alloc/routes``), each route decision's routes per vehicle as its record holds
  them (:class:`RouteDecisionView`: order, expected cost, the head kept by the dwell, length
  and battery limit, the tasks left out and why, in the words the daemon uses for them);
* with batteries (``energy`` events), each decision's figures per vehicle
  (:class:`EnergyFigures`: charge, learned consumption, P(return with reserve), predicted end
  ± sd), and each vehicle's charge over time from its ``/vehicle/<sysid>/<compid>/state``
  records (:class:`BatterySeries`).

What it must not do: change the log, draw, or import matplotlib (:mod:`.figure` draws).
"""

from __future__ import annotations

import math
import re
from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from itertools import pairwise
from pathlib import Path
from typing import IO, Any, Final

import numpy as np

from gcs_alloc.alloc.costs import COST_UNITS
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mavlink_vocab import MavMissionResult
from gcs_alloc.mcaplog.messages import RouteDecisionRecord
from gcs_alloc.mcaplog.reader import EndState, StreamLogReader
from gcs_alloc.mcaplog.records import (
    AllocationInput,
    LoggedDecision,
    RecordError,
    read_allocation_input,
    read_decision_record,
)
from gcs_alloc.mcaplog.topics import (
    ALLOCATION_INPUT,
    DAEMON_EVENTS,
    DECISION,
    LOG_SCHEMA_VERSION,
    ROUTES,
    TASKS_GEOJSON,
    UPLOAD_RESULT,
    parse_vehicle_location_topic,
)

__all__ = [
    "COST_UNITS",
    "BatterySeries",
    "DecisionView",
    "EnergyFigures",
    "EventView",
    "HoldSpan",
    "LeftOut",
    "ReportData",
    "RouteDecisionView",
    "RouteOfVehicle",
    "TaskPoint",
    "TimeScale",
    "UploadOutcome",
    "UploadView",
    "VehicleTrack",
    "classify_upload",
    "collect",
]

_NS: Final = 1e9

#: A vehicle is stale once its position records stop for this many of its usual periods ...
_STALE_PERIODS: Final = 3.0
#: ... and never sooner than this (a daemon that logged positions very often).
_STALE_MIN_S: Final = 1.0


# --- time ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class TimeScale:
    """How to show times of a log ``span_s`` long: in s, min or h (never a degenerate axis).

    ``unit`` and ``factor`` (seconds per unit) are for axes; :meth:`text` prints a time for
    tables ("3.2 s" in a short log, "12:03" or "1:02:03" in a long one).
    """

    span_s: float
    unit: str
    factor: float

    @classmethod
    def for_span(cls, span_s: float) -> TimeScale:
        span = max(float(span_s), 1.0) if math.isfinite(span_s) else 1.0
        if span <= 180.0:
            return cls(span_s=span, unit="s", factor=1.0)
        if span <= 3 * 3600.0:
            return cls(span_s=span, unit="min", factor=60.0)
        return cls(span_s=span, unit="h", factor=3600.0)

    def axis(self, t_s: float) -> float:
        """``t_s`` in this scale's unit."""
        return t_s / self.factor

    def limits(self) -> tuple[float, float]:
        """The x range of a timeline of the whole log, in the unit, with a margin."""
        pad = 0.02 * self.span_s
        return self.axis(-pad), self.axis(self.span_s + pad)

    @property
    def label(self) -> str:
        return f"time since the log's start ({self.unit})"

    def text(self, t_s: float) -> str:
        if self.unit == "s":
            return f"{t_s:.1f} s"
        whole = round(t_s)
        sign = "-" if whole < 0 else ""
        h, rest = divmod(abs(whole), 3600)
        m, s = divmod(rest, 60)
        return f"{sign}{h}:{m:02d}:{s:02d}" if self.unit == "h" else f"{sign}{h * 60 + m}:{s:02d}"


# --- uploads -------------------------------------------------------------------------------------


class UploadOutcome(StrEnum):
    """What became of one upload (or clear), as its record says."""

    VERIFIED = "verified"
    """Accepted by the vehicle, and its ``verified`` flag set (read back as sent, when the
    daemon verifies uploads)."""
    ACCEPTED = "accepted, not verified"
    """The vehicle acknowledged it, but reading it back failed or showed another mission."""
    FAILED = "failed"
    """The vehicle refused it, did not answer, or the job ended without a result."""
    CLEARED = "cleared"
    """A clear (no task) the vehicle acknowledged."""
    CLEAR_FAILED = "clear failed"

    @property
    def ok(self) -> bool:
        return self in (UploadOutcome.VERIFIED, UploadOutcome.CLEARED)


_SUCCESS_TRANSFERS: Final = frozenset({"UploadSucceeded", "ClearSucceeded"})
#: ``FailureReason`` values the daemon writes as ``result`` when there was no MISSION_ACK.
_FAILURE_REASONS: Final[Mapping[str, str]] = {
    "timeout": "no answer (timeout)",
    "error_ack": "refused by the vehicle",
    "protocol_violation": "the vehicle broke the mission protocol",
    "cancelled": "cancelled by gcs-alloc",
}
#: Results of logs written before ``transfer`` existed, or by hand (the synthetic test logs).
_LEGACY_OK: Final = frozenset({"accepted", "ok", "success"})


def _transfer(u: Mapping[str, Any]) -> str:
    """The record's ``transfer`` (the result's type name); inferred for older records."""
    transfer = u.get("transfer")
    if isinstance(transfer, str) and transfer:
        return transfer
    result = str(u.get("result", ""))
    if result in _SUCCESS_TRANSFERS or result == "VerifiedUpload":
        return result
    if result.lower() in _LEGACY_OK:
        return "UploadSucceeded"
    if (u.get("mav_mission_result") is not None or result in _FAILURE_REASONS
            or result.endswith("; verified by read-back")):
        return "TransferFailed"
    return result or "unknown"


def _mission_result_name(value: Any) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int):
        return None
    try:
        return f"MAV_MISSION_{MavMissionResult(value).name}"
    except ValueError:
        return f"MAV_MISSION_RESULT {value}"


def classify_upload(u: Mapping[str, Any]) -> tuple[UploadOutcome, str | None]:
    """(outcome, why) of one ``/mission/upload`` record; ``why`` is None when it succeeded.

    >>> classify_upload({"task_id": "T1", "result": "UploadSucceeded",
    ...                  "transfer": "UploadSucceeded", "verified": True})
    (<UploadOutcome.VERIFIED: 'verified'>, None)
    >>> classify_upload({"task_id": "T1", "result": "NO_SPACE", "transfer": "TransferFailed",
    ...                  "mav_mission_result": 4, "verified": False, "detail": "not verified"})
    (<UploadOutcome.FAILED: 'failed'>, 'refused by the vehicle: MAV_MISSION_NO_SPACE')
    """
    transfer = _transfer(u)
    verified = u.get("verified") is True
    detail = str(u.get("detail") or "").strip()
    result = str(u.get("result", ""))
    if _task_of(u) is None:  # a clear
        if verified or transfer == "ClearSucceeded":
            return UploadOutcome.CLEARED, None
        return UploadOutcome.CLEAR_FAILED, _failure_text(u, transfer, result, detail)
    if verified:
        return UploadOutcome.VERIFIED, None
    if transfer == "UploadSucceeded":
        why = {"": "not verified", "not verified": "not verified",
               "read-back failed": "reading it back failed"}.get(detail, f"read back: {detail}")
        return UploadOutcome.ACCEPTED, why
    return UploadOutcome.FAILED, _failure_text(u, transfer, result, detail)


def _failure_text(u: Mapping[str, Any], transfer: str, result: str, detail: str) -> str:
    # The daemon writes detail "not verified" also for an upload the vehicle refused outright
    # (nothing was read back): that is not why it failed.
    extra = "" if detail in ("", "not verified") else detail
    code = u.get("mav_mission_result")
    name = _mission_result_name(code)
    if name is not None and code != MavMissionResult.ACCEPTED:
        why = f"refused by the vehicle: {name}"
    elif result in _FAILURE_REASONS:
        why = _FAILURE_REASONS[result]
    elif transfer == "TransferFailed":
        why = result or "transfer failed"
    elif extra:
        why, extra = extra, ""
    else:
        why = result or transfer
    return f"{why} ({extra})" if extra and extra not in why else why


def _task_of(u: Mapping[str, Any]) -> str | None:
    task = u.get("task_id")
    if task is None:
        items = u.get("items") or []
        task = next((i.get("task") for i in items if isinstance(i, Mapping) and i.get("task")),
                    None)
    return None if task is None else str(task)


def _sysid_of(u: Mapping[str, Any]) -> int | None:
    for key in ("sysid", "vehicle_id"):
        v = u.get(key)
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        if isinstance(v, str) and v.isdigit():
            return int(v)
    return None


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class UploadView:
    """One ``/mission/upload`` record, classified and linked.

    ``t_start_s``/``t_end_s`` are on the report's clock. ``decision_id`` is the record's own,
    or (``decision_inferred``) the last decision before the upload started that gave this
    vehicle this task (for a clear: that left it without one). ``retried_ok`` is set on a
    failed attempt that a later upload of the same vehicle and task made good.
    """

    index: int
    sysid: int | None
    task_id: str | None
    outcome: UploadOutcome
    why: str | None
    attempts: int | None
    retries: int | None
    duration_s: float | None
    t_start_s: float
    t_end_s: float
    decision_id: int | None
    decision_inferred: bool
    retried_ok: int | None
    record: Mapping[str, Any]


# --- events --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class EventView:
    """One daemon event as a sentence; ``sysid`` the vehicle it is about, ``task_id`` the task
    it is about (a ``task_done``'s), if any."""

    t_s: float
    kind: str
    sysid: int | None
    text: str
    record: Mapping[str, Any]
    task_id: str | None = None


_KEY_RE: Final = re.compile(r"^(\d+)/(\d+):\s*(.*)$", re.DOTALL)
_VEHICLE_RE: Final = re.compile(r"\bvehicle (\d+)\b")
_HOLD_RE: Final = re.compile(r"^vehicle (\d+): (\w+): (.*)$", re.DOTALL)
_TASK_REACHED_RE: Final = re.compile(r"^task (\S+) reached(.*)$", re.DOTALL)


# --- vehicles and tasks --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class HoldSpan:
    """A vehicle held from ``start_s`` to ``end_s`` (None: still held when the log ends)."""

    start_s: float
    end_s: float | None
    reasons: tuple[str, ...]

    def covers(self, t_s: float) -> bool:
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class VehicleTrack:
    """A vehicle's logged positions (``t_s`` ascending; ``enu_m`` (n, 3) and ``cov_enu_m2``
    (n, 3, 3) in the decisions' local frame, empty without one), its holds and stale spans."""

    sysid: int
    t_s: np.ndarray
    enu_m: np.ndarray
    cov_enu_m2: np.ndarray
    holds: tuple[HoldSpan, ...]
    stale: tuple[tuple[float, float], ...]
    period_s: float | None

    def hold_at(self, t_s: float) -> HoldSpan | None:
        return next((h for h in self.holds if h.covers(t_s)), None)

    def last_fix(self, t_s: float) -> int | None:
        """Index of the last position logged at or before ``t_s``."""
        k = bisect_right(self.t_s.tolist(), t_s + 1e-9) - 1
        return None if k < 0 else k

    def stale_at(self, t_s: float) -> bool:
        return any(a <= t_s < b for a, b in self.stale)


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskPoint:
    """A task from the ``/tasks`` map: where it is in the local frame, and done or not."""

    id: str
    name: str
    east_m: float
    north_m: float
    done: bool


# --- routes and batteries --------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class RouteOfVehicle:
    """One vehicle's route in one route decision, as its ``/alloc/routes`` record holds it.

    ``tasks`` in the order it flies them; ``pinned`` the head it kept for the dwell time (its
    first task, not re-planned), None when the whole route was planned; ``cost`` its expected
    cost (the head's leg included) in the decision's cost unit; ``route_m`` its length with the
    way home and ``limit_m`` the longest its battery allows (both None without batteries);
    ``start_m`` where it was (east, north; m) as the decision received it; ``forbidden`` the
    tasks its battery ruled out."""

    sysid: int
    tasks: tuple[str, ...]
    pinned: str | None
    cost: float | None
    route_m: float | None
    limit_m: float | None
    start_m: tuple[float, float] | None
    forbidden: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True, kw_only=True)
class LeftOut:
    """A task a route decision left out, and why (what the record says of it)."""

    task_id: str
    why: str


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class RouteDecisionView:
    """One ``/alloc/routes`` record: the routes applied per vehicle (a vehicle with none is
    absent), what the solver proposed, whether the hysteresis kept the routes being flown, the
    tasks left out; ``task_m`` each routed task's place (east, north; m)."""

    decision_id: int
    routes: Mapping[int, RouteOfVehicle]
    left_out: tuple[LeftOut, ...]
    kept_incumbent: bool
    incumbent_cost: float | None
    candidate_cost: float
    candidate: Mapping[int, tuple[str, ...]]
    incumbent: Mapping[int, tuple[str, ...]]
    min_improvement: float
    solver: str
    cost: str
    task_m: Mapping[str, tuple[float, float]]
    record: RouteDecisionRecord

    @property
    def total_cost(self) -> float:
        """The expected cost of the routes as applied, summed over the vehicles."""
        return float(sum(r.cost or 0.0 for r in self.routes.values()))


@dataclass(frozen=True, slots=True, kw_only=True)
class EnergyFigures:
    """One vehicle's battery figures of one decision (its ``energy`` event's, as logged).

    ``remaining_pct`` the charge the decision used; ``learned_from`` how many increments its
    learned ``per_m_pct`` / ``per_s_pct`` come from; ``reserve_pct`` the reserve to land with.
    For its planned task (``task``) or, with routes, its whole route (``route``, ``route_m``):
    ``p_return_with_reserve`` and the predicted ``end_pct`` at home, ``end_sd_pct`` its sd
    (route figures only; None where the event has no such figure)."""

    sysid: int
    remaining_pct: float | None
    learned_from: int | None
    per_m_pct: float | None
    per_s_pct: float | None
    reserve_pct: float | None
    tasks_ruled_out: int | None
    best_p_return_with_reserve: float | None
    task: str | None
    route: tuple[str, ...] | None
    route_m: float | None
    p_return_with_reserve: float | None
    end_pct: float | None
    end_sd_pct: float | None


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class BatterySeries:
    """A vehicle's charge over time, from its ``/vehicle/<sysid>/<compid>/state`` records'
    ``battery_remaining_pct`` (its SYS_STATUS): ``t_s`` ascending, ``pct`` beside it (records
    that say nothing are left out)."""

    sysid: int
    t_s: np.ndarray
    pct: np.ndarray


# --- decisions and the whole -----------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class DecisionView:
    """One decision with its input (either may be missing in a log cut short).

    ``tasks`` is the ``/tasks`` map written with it (every task, done ones flagged), when the
    log has one; ``done_before`` the tasks a ``task_done`` event said were reached before it;
    ``routes`` its route decision (with routes); ``energy`` its vehicles' battery figures (its
    ``energy`` event, with batteries).
    """

    decision_id: int
    t_s: float
    inp: AllocationInput | None
    dec: LoggedDecision | None
    tasks: tuple[TaskPoint, ...] = ()
    done_before: frozenset[str] = frozenset()
    routes: RouteDecisionView | None = None
    energy: Mapping[int, EnergyFigures] = field(default_factory=dict)

    @property
    def cost_unit(self) -> str | None:
        return None if self.inp is None else COST_UNITS.get(self.inp.cost_name)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ReportData:
    """Everything the page shows, read from one log (times: s since the log's start)."""

    path: str
    software_version: str | None
    log_schema_version: int | None
    end: EndState
    good_bytes: int
    decisions: tuple[DecisionView, ...]
    uploads: tuple[UploadView, ...]
    events: tuple[EventView, ...]
    vehicles: Mapping[int, VehicleTrack]
    time: TimeScale
    errors: tuple[str, ...] = field(default=())
    t0_monotonic_s: float = 0.0
    decision_ids_inferred: bool = False
    quiet: tuple[tuple[float, float], ...] = ()
    """Spans with no vehicle position logged at all (the daemon logged nothing then)."""
    batteries: Mapping[int, BatterySeries] = field(default_factory=dict)
    """Each vehicle's charge over time (its state records), by system id."""
    done_by: Mapping[str, tuple[int | None, float]] = field(default_factory=dict)
    """Each task done: (the vehicle that did it, when), from ``task_done`` and
    ``task_item_reached`` (the first that says it; the vehicle: the event's, else the one the
    plan had on it)."""

    @property
    def sysids(self) -> list[int]:
        """Every vehicle the log names, ascending."""
        ids = set(self.vehicles)
        ids |= {u.sysid for u in self.uploads if u.sysid is not None}
        ids |= {e.sysid for e in self.events if e.sysid is not None}
        for v in self.decisions:
            if v.dec is not None:
                ids |= {int(k) for k in v.dec.plan if k.isdigit()}
        return sorted(ids)

    def decision(self, decision_id: int) -> DecisionView | None:
        return next((v for v in self.decisions if v.decision_id == decision_id), None)

    def uploads_of(self, decision_id: int) -> list[UploadView]:
        return [u for u in self.uploads if u.decision_id == decision_id]

    @property
    def routed(self) -> bool:
        """Whether the log has route decisions (``[routes] enabled``)."""
        return any(v.routes is not None for v in self.decisions)

    @property
    def with_energy(self) -> bool:
        """Whether any decision has battery figures (``[energy]`` on and a charge reported)."""
        return any(v.energy for v in self.decisions)

    def routes_at(self, t_s: float) -> RouteDecisionView | None:
        """The route decision in force at ``t_s``: the last one at or before it."""
        last = None
        for v in self.decisions:
            if v.t_s > t_s + 1e-9:
                break
            if v.routes is not None:
                last = v.routes
        return last


def _location_topics() -> frozenset[str]:
    # The reader filters by exact name; a vehicle's topic is /vehicle/<sysid>/<compid>/location.
    names = frozenset(f"/vehicle/{s}/{c}/location" for s in range(256) for c in range(256))
    assert parse_vehicle_location_topic("/vehicle/1/1/location") == (1, 1)
    return names


def _state_topics() -> frozenset[str]:
    # Its decoded state (gcs_alloc.VehicleStatus): /vehicle/<sysid>/<compid>/state.
    return frozenset(f"/vehicle/{s}/{c}/state" for s in range(256) for c in range(256))


def collect(source: Path | str | IO[bytes]) -> ReportData:
    """Read a log (finished or cut short) into :class:`ReportData`.

    Malformed records are listed in ``errors`` rather than failing the report.

    Raises
    ------
    LogReadError
        The file cannot be read at all (see :mod:`gcs_alloc.mcaplog.reader`).
    """
    name = str(source) if isinstance(source, Path | str) else "<stream>"
    states = _state_topics()
    reader = StreamLogReader(source, topics=(ALLOCATION_INPUT.name, DECISION.name,
                                             UPLOAD_RESULT.name, DAEMON_EVENTS.name,
                                             TASKS_GEOJSON.name, ROUTES.name)
                             + tuple(_location_topics()) + tuple(states))
    inputs: dict[int, AllocationInput] = {}
    decisions: dict[int, LoggedDecision] = {}
    route_records: dict[int, RouteDecisionRecord] = {}
    state_records: list[Mapping[str, Any]] = []
    uploads: list[tuple[float, dict[str, Any]]] = []
    events: list[tuple[float, dict[str, Any]]] = []
    tasks_maps: dict[int, Any] = {}  # by the decision written just before it
    fixes: dict[int, list[tuple[float, Mapping[str, Any]]]] = {}
    errors: list[str] = []
    last_decision = 0
    for m in reader:
        log_s = m.log_time_ns / _NS
        if m.topic == ALLOCATION_INPUT.name:
            try:
                inp = read_allocation_input(m.data)
                inputs[inp.decision_id] = inp
            except RecordError as exc:
                errors.append(str(exc))
        elif m.topic == DECISION.name:
            try:
                dec = read_decision_record(m.data)
                decisions[dec.decision_id] = dec
                last_decision = dec.decision_id
            except RecordError as exc:
                errors.append(str(exc))
        elif m.topic == ROUTES.name:
            try:
                rec = RouteDecisionRecord.from_json(m.data, topic=ROUTES.name)
                route_records[rec.decision_id] = rec
            except RecordError as exc:
                errors.append(str(exc))
        elif not isinstance(m.data, dict):
            errors.append(f"{m.topic}: a record that is not a JSON object")
        elif m.topic == UPLOAD_RESULT.name:
            uploads.append((log_s, m.data))
        elif m.topic == DAEMON_EVENTS.name:
            events.append((log_s, m.data))
        elif m.topic == TASKS_GEOJSON.name:
            tasks_maps[last_decision] = m.data.get("geojson")
        elif m.topic in states:
            state_records.append(m.data)
        else:
            ids = parse_vehicle_location_topic(m.topic)
            if ids is not None:
                fixes.setdefault(ids[0], []).append((log_s, m.data))
    summary = reader.summary
    if summary.log_schema_version != LOG_SCHEMA_VERSION:
        errors.append(f"log schema version {summary.log_schema_version}: this report reads "
                      f"version {LOG_SCHEMA_VERSION}; records may be misread")

    # One clock: the daemon's monotonic one. The offset to the log's wall time comes from the
    # records that carry both and are written at once (events, uploads).
    offsets = [log_s - float(r["monotonic_s"]) for log_s, r in events + uploads
               if isinstance(r.get("monotonic_s"), int | float)]
    if not offsets:
        offsets = [0.0]
    offset = float(np.median(offsets))

    def mono(log_s: float, r: Mapping[str, Any]) -> float:
        v = r.get("monotonic_s")
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) \
            else log_s - offset

    times = [x.now_s for x in inputs.values()] + [x.now_s for x in decisions.values()]
    times += [mono(s, r) for s, r in events + uploads]
    times += [s - offset for track in fixes.values() for s, _ in track]
    t0 = min(times) if times else 0.0
    t_end = max(times) if times else 0.0
    scale = TimeScale.for_span(t_end - t0)

    frame = next((i.frame for _, i in sorted(inputs.items()) if i.frame is not None), None)
    task_points = {did: _task_points(g, frame) for did, g in tasks_maps.items()}

    raw_events = sorted(((mono(s, r) - t0, r) for s, r in events), key=lambda x: x[0])
    done_at: list[tuple[float, str]] = []
    for t, r in raw_events:
        if r.get("kind") == "task_done":
            tid = _done_task(r)
            if tid is not None:
                done_at.append((t, tid))

    energy = _energy_figures(raw_events)
    views = []
    for did in sorted(set(inputs) | set(decisions) | set(route_records)):
        view_inp, view_dec = inputs.get(did), decisions.get(did)
        route_rec = route_records.get(did)
        now = (view_inp.now_s if view_inp is not None
               else view_dec.now_s if view_dec is not None
               else route_rec.decision_monotonic_s if route_rec is not None else t0)
        t = now - t0
        maps = [tp for d, tp in sorted(task_points.items()) if d <= did]
        views.append(DecisionView(
            decision_id=did, t_s=t, inp=view_inp, dec=view_dec,
            tasks=tuple(maps[-1]) if maps else (),
            done_before=frozenset(tid for td, tid in done_at if td <= t),
            routes=None if route_rec is None else _route_view(route_rec),
            energy=energy.get(did, {})))

    upload_views, inferred = _uploads(uploads, views, mono, t0)
    quiet = _quiet([np.sort(np.array([s - offset - t0 for s, _ in fx])) for fx in fixes.values()])
    tracks = {sysid: _track(sysid, [(s - offset - t0, r) for s, r in fx], raw_events, frame,
                            t_end - t0, quiet)
              for sysid, fx in sorted(fixes.items())}
    for sysid in {_hold_sysid(r) for _, r in raw_events} - set(tracks) - {None}:
        assert sysid is not None
        tracks[sysid] = _track(sysid, [], raw_events, frame, t_end - t0, quiet)
    event_views = tuple(_event_view(t, r, views) for t, r in raw_events)
    done_by: dict[str, tuple[int | None, float]] = {}
    for ev in event_views:
        if ev.kind in ("task_done", "task_item_reached") and ev.task_id is not None:
            done_by.setdefault(ev.task_id, (ev.sysid, ev.t_s))
    return ReportData(
        path=name, software_version=summary.software_version,
        log_schema_version=summary.log_schema_version, end=summary.end,
        good_bytes=summary.good_bytes, decisions=tuple(views), uploads=tuple(upload_views),
        events=event_views,
        vehicles=dict(sorted(tracks.items())), time=scale, errors=tuple(errors),
        t0_monotonic_s=t0, decision_ids_inferred=inferred, quiet=quiet,
        batteries=_batteries(state_records, t0), done_by=done_by)


def _number(x: Any) -> float | None:
    """``x`` as a finite float, None for anything else (a missing figure, a bool, NaN)."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        return None
    return float(x)


def _route_view(rec: RouteDecisionRecord) -> RouteDecisionView:
    """The record's routes per vehicle and its left-out tasks with why, as it says."""
    starts = {v.sysid: (float(v.position_m[0]), float(v.position_m[1])) for v in rec.vehicles}
    routes = {}
    for key, tasks in rec.routes.items():
        if not key.isdigit():
            continue
        sysid = int(key)
        head = rec.pinned.get(key)
        routes[sysid] = RouteOfVehicle(
            sysid=sysid, tasks=tuple(tasks),
            pinned=head if head is not None and tasks and tasks[0] == head else None,
            cost=_number(rec.costs.get(key)), route_m=_number(rec.route_m.get(key)),
            limit_m=_number(rec.limits.get(key)), start_m=starts.get(sysid),
            forbidden=tuple(rec.forbidden.get(key, ())))
    return RouteDecisionView(
        decision_id=rec.decision_id, routes=dict(sorted(routes.items())),
        left_out=tuple(LeftOut(task_id=t, why=_left_out_why(rec, t)) for t in rec.left_out),
        kept_incumbent=rec.kept_incumbent, incumbent_cost=_number(rec.incumbent_cost),
        candidate_cost=float(rec.candidate_cost),
        candidate={int(k): tuple(v) for k, v in sorted(rec.candidate.items()) if k.isdigit()},
        incumbent={int(k): tuple(v) for k, v in sorted(rec.incumbent.items()) if k.isdigit()},
        min_improvement=float(rec.min_improvement), solver=rec.solver, cost=rec.cost,
        task_m={t.id: (float(t.position_m[0]), float(t.position_m[1])) for t in rec.tasks},
        record=rec)


def _left_out_why(rec: RouteDecisionRecord, task_id: str) -> str:
    """Why a route decision left ``task_id`` out, from what its record holds — the way
    ``gcs_alloc.supervisor.routing.decide_routes`` leaves a task out: every vehicle's battery
    rules it out (``forbidden``); a required task fits no vehicle's battery limit (``limits``);
    an optional one (with a ``prize``) costs more than its priority."""
    vehicles = {str(v.sysid) for v in rec.vehicles}
    barred = {k for k, ts in rec.forbidden.items() if task_id in ts}
    task = next((t for t in rec.tasks if t.id == task_id), None)
    if vehicles and vehicles <= barred:
        return ("no vehicle can fly it and come home with its reserve (every vehicle's "
                "battery rules it out)")
    if task is not None and task.prize is not None:
        return f"optional: it costs more than its priority ({task.prize:g})"
    if rec.limits:
        return ("no vehicle can fly it and come home with its reserve (it fits no vehicle's "
                "battery limit)")
    return "not planned (the record says no more)"


def _energy_figures(events: Sequence[tuple[float, Mapping[str, Any]]]
                    ) -> dict[int, dict[int, EnergyFigures]]:
    """Each decision's battery figures per vehicle, from its ``energy`` event."""
    out: dict[int, dict[int, EnergyFigures]] = {}
    for _, r in events:
        if r.get("kind") != "energy":
            continue
        details = _details(r)
        did, vehicles = details.get("decision_id"), details.get("vehicles")
        if isinstance(did, bool) or not isinstance(did, int) or not isinstance(vehicles, Mapping):
            continue
        figures = {}
        for key, fig in vehicles.items():
            if not str(key).isdigit() or not isinstance(fig, Mapping):
                continue
            route = fig.get("route")
            learned = fig.get("learned_from")
            ruled = fig.get("tasks_ruled_out")
            figures[int(key)] = EnergyFigures(
                sysid=int(key), remaining_pct=_number(fig.get("remaining_pct")),
                learned_from=learned if isinstance(learned, int) else None,
                per_m_pct=_number(fig.get("per_m_pct")), per_s_pct=_number(fig.get("per_s_pct")),
                reserve_pct=_number(fig.get("reserve_pct")),
                tasks_ruled_out=ruled if isinstance(ruled, int) else None,
                best_p_return_with_reserve=_number(fig.get("best_p_return_with_reserve")),
                task=None if fig.get("task") is None else str(fig["task"]),
                route=tuple(str(t) for t in route) if isinstance(route, list) else None,
                route_m=_number(fig.get("route_m")),
                p_return_with_reserve=_number(fig.get("p_return_with_reserve")),
                end_pct=_number(fig.get("end_pct")), end_sd_pct=_number(fig.get("end_sd_pct")))
        out[did] = dict(sorted(figures.items()))
    return out


def _batteries(states: Sequence[Mapping[str, Any]], t0: float) -> dict[int, BatterySeries]:
    """Each vehicle's ``battery_remaining_pct`` over time from its state records."""
    points: dict[int, list[tuple[float, float]]] = {}
    for r in states:
        sysid, t, pct = r.get("sysid"), _number(r.get("monotonic_s")), \
            _number(r.get("battery_remaining_pct"))
        if isinstance(sysid, int) and not isinstance(sysid, bool) and t is not None \
                and pct is not None and pct >= 0:  # -1: the vehicle does not say
            points.setdefault(sysid, []).append((t - t0, pct))
    out = {}
    for sysid, pts in sorted(points.items()):
        pts.sort()
        out[sysid] = BatterySeries(sysid=sysid, t_s=np.array([t for t, _ in pts]),
                                   pct=np.array([p for _, p in pts]))
    return out


def _task_points(geojson: Any, frame: LocalFrame | None) -> list[TaskPoint]:
    import json

    if frame is None or not isinstance(geojson, str):
        return []
    try:
        features = json.loads(geojson).get("features", [])
    except (ValueError, AttributeError):
        return []
    out = []
    for f in features:
        try:
            geom, props = f["geometry"], f.get("properties", {})
            if geom.get("type") != "Point":
                continue  # assignment lines, ellipses: drawn from the decision itself
            if str(props.get("kind", "task")) != "task" or "sysid" in props:
                continue  # a vehicle's point, should the map carry them
            lon, lat = float(geom["coordinates"][0]), float(geom["coordinates"][1])
            e, n, _ = frame.to_enu_m(lat, lon, frame.alt_m)
            tid = str(props.get("id", props.get("name", "?")))
            out.append(TaskPoint(id=tid, name=str(props.get("name", tid)), east_m=float(e),
                                 north_m=float(n), done=bool(props.get("done", False))))
        except (KeyError, TypeError, ValueError, IndexError):
            continue
    return out


def _done_task(r: Mapping[str, Any]) -> str | None:
    details = r.get("details")
    if isinstance(details, Mapping) and details.get("task_id"):
        return str(details["task_id"])
    msg = str(r.get("message", ""))
    m = re.search(r"\btask (\S+?)(?: |$)", msg)
    return None if m is None else m.group(1)


def _uploads(raw: Sequence[tuple[float, Mapping[str, Any]]], views: Sequence[DecisionView],
             mono: Any, t0: float) -> tuple[list[UploadView], bool]:
    """Classify and link the upload records. Returns them and whether any link was inferred."""
    out: list[UploadView] = []
    inferred_any = False
    for index, (log_s, rec) in enumerate(raw):
        sysid, task = _sysid_of(rec), _task_of(rec)
        outcome, why = classify_upload(rec)
        dur = rec.get("duration_s")
        duration = float(dur) if isinstance(dur, int | float) and not isinstance(dur, bool) \
            else None
        t_end = mono(log_s, rec) - t0
        started = rec.get("started_monotonic_s")
        if isinstance(started, int | float) and not isinstance(started, bool):
            t_start = float(started) - t0
        else:
            t_start = t_end - (duration or 0.0)
        did = rec.get("decision_id")
        inferred = False
        if not (isinstance(did, int) and not isinstance(did, bool)):
            did = None if sysid is None else _deciding(views, str(sysid), task, t_start)
            inferred = did is not None
        inferred_any |= inferred
        attempts, retries = rec.get("attempts"), rec.get("retries")
        out.append(UploadView(
            index=index, sysid=sysid, task_id=task, outcome=outcome, why=why,
            attempts=attempts if isinstance(attempts, int) else None,
            retries=retries if isinstance(retries, int) else None, duration_s=duration,
            t_start_s=t_start, t_end_s=t_end, decision_id=did, decision_inferred=inferred,
            retried_ok=None, record=rec))
    # A failed attempt made good later (same vehicle, same task, nothing else in between).
    for k, u in enumerate(out):
        if u.outcome.ok or u.sysid is None:
            continue
        for later in out[k + 1:]:
            if later.sysid != u.sysid:
                continue
            if later.task_id == u.task_id and later.outcome.ok:
                out[k] = _with_retried(u, later.index)
            break
    return out, inferred_any


def _with_retried(u: UploadView, index: int) -> UploadView:
    return UploadView(**{**{f: getattr(u, f) for f in UploadView.__dataclass_fields__},
                         "retried_ok": index})


def _deciding(views: Sequence[DecisionView], vid: str, task: str | None,
              t_start_s: float) -> int | None:
    """The decision an upload carries out: the last one at or before it that gave ``vid``
    ``task`` (a change to it, or else a plan with it); for a clear, the last that left ``vid``
    without a task."""
    before = [v for v in views if v.dec is not None and v.t_s <= t_start_s + 1e-6]
    if task is None:
        for v in reversed(before):
            assert v.dec is not None
            if v.dec.plan.get(vid) is None:
                return v.decision_id
        return None
    for v in reversed(before):
        assert v.dec is not None
        change = v.dec.changes.get(vid)
        if change is not None and change[1] == task:
            return v.decision_id
    for v in reversed(before):
        assert v.dec is not None
        if v.dec.plan.get(vid) == task:
            return v.decision_id
    return None


def _hold_sysid(r: Mapping[str, Any]) -> int | None:
    if r.get("kind") not in ("vehicle_held", "hold_ended", "hold_released"):
        return None
    details = r.get("details")
    if isinstance(details, Mapping) and isinstance(details.get("sysid"), int):
        return int(details["sysid"])
    m = _VEHICLE_RE.search(str(r.get("message", "")))
    return None if m is None else int(m.group(1))


def _period(times: np.ndarray) -> float | None:
    gaps = np.diff(times)
    return float(np.median(gaps)) if gaps.size else None


def _quiet(tracks: Sequence[np.ndarray]) -> tuple[tuple[float, float], ...]:
    """Spans in which no vehicle's position was logged at all (between the first and the
    last, of ``tracks``: each vehicle's sorted times): the daemon logged nothing then (busy,
    or every vehicle silent at once), which says nothing about any one vehicle."""
    periods = [p for p in map(_period, tracks) if p is not None]
    if not periods:
        return ()
    times = np.sort(np.concatenate(tracks))
    period = float(np.median(periods))
    limit = max(_STALE_PERIODS * period, _STALE_MIN_S)
    return tuple((a + period, b) for a, b in pairwise(times.tolist()) if b - a > limit)


def _minus(span: tuple[float, float], cuts: Sequence[tuple[float, float]],
           shortest: float) -> list[tuple[float, float]]:
    """``span`` less the ``cuts`` (sorted, disjoint), pieces shorter than ``shortest`` left out."""
    out, (a, b) = [], span
    for c, d in cuts:
        if d <= a or c >= b:
            continue
        if c > a:
            out.append((a, c))
        a = max(a, d)
    if b > a:
        out.append((a, b))
    return [(x, y) for x, y in out if y - x >= shortest]


def _track(sysid: int, fixes: Sequence[tuple[float, Mapping[str, Any]]],
           events: Sequence[tuple[float, Mapping[str, Any]]], frame: LocalFrame | None,
           end_s: float, quiet: Sequence[tuple[float, float]]) -> VehicleTrack:
    """A vehicle's track. A gap in its position records is stale except where no vehicle's
    were logged (``quiet``, see :func:`_quiet`): that gap was the daemon's."""
    t, enu, cov = [], [], []
    for ts, r in sorted(fixes, key=lambda x: x[0]):
        t.append(ts)
        if frame is None:
            continue
        try:
            enu.append(frame.to_enu_m(float(r["latitude"]), float(r["longitude"]),
                                      float(r["altitude"])))
            c = np.asarray(r["position_covariance"], dtype=np.float64).reshape(3, 3)
            cov.append(c if np.all(np.isfinite(c)) else np.full((3, 3), np.nan))
        except (KeyError, TypeError, ValueError):
            enu.append(np.full(3, np.nan))
            cov.append(np.full((3, 3), np.nan))
    times = np.asarray(t, dtype=np.float64)
    period = _period(times)
    stale: list[tuple[float, float]] = []
    if period is not None:
        limit = max(_STALE_PERIODS * period, _STALE_MIN_S)
        gaps = [(a, b) for a, b in pairwise([*times.tolist(), end_s]) if b - a > limit]
        for a, b in gaps:
            stale += _minus((a + period, b), quiet, limit - period)
    return VehicleTrack(
        sysid=sysid, t_s=times,
        enu_m=np.asarray(enu, dtype=np.float64).reshape(-1, 3),
        cov_enu_m2=np.asarray(cov, dtype=np.float64).reshape(-1, 3, 3),
        holds=_holds(sysid, events), stale=tuple(stale), period_s=period)


def _holds(sysid: int, events: Iterable[tuple[float, Mapping[str, Any]]]) -> tuple[HoldSpan, ...]:
    """The spans ``sysid`` was held, from its hold events (a reason each; a release ends all)."""
    spans: list[HoldSpan] = []
    reasons: dict[str, None] = {}
    since: float | None = None
    for t, r in events:
        kind = r.get("kind")
        if kind not in ("vehicle_held", "hold_ended", "hold_released") or \
                _hold_sysid(r) != sysid:
            continue
        details = _details(r)
        m = _HOLD_RE.match(str(r.get("message", "")))
        reason = str(details.get("reason") or (m.group(2) if m else "held"))
        if kind == "vehicle_held":
            if since is None:
                since = t
            reasons[reason] = None
            continue
        if kind == "hold_ended":
            reasons.pop(reason, None)
        else:
            reasons.clear()
        if not reasons and since is not None:
            spans.append(HoldSpan(start_s=since, end_s=t, reasons=tuple(_seen(events, sysid,
                                                                               since, t))))
            since = None
    if since is not None:
        spans.append(HoldSpan(start_s=since, end_s=None,
                              reasons=tuple(_seen(events, sysid, since, math.inf))))
    return tuple(spans)


def _seen(events: Iterable[tuple[float, Mapping[str, Any]]], sysid: int, a: float,
          b: float) -> list[str]:
    out: dict[str, None] = {}
    for t, r in events:
        if r.get("kind") == "vehicle_held" and a <= t <= b and _hold_sysid(r) == sysid:
            m = _HOLD_RE.match(str(r.get("message", "")))
            out[m.group(2) if m else "held"] = None
    return list(out)


def _details(r: Mapping[str, Any]) -> Mapping[str, Any]:
    d = r.get("details")
    return d if isinstance(d, Mapping) else {}


def _event_view(t: float, r: Mapping[str, Any], views: Sequence[DecisionView]) -> EventView:
    kind = str(r.get("kind", "?"))
    message = str(r.get("message", "")).strip()
    details = _details(r)
    sysid: int | None = details.get("sysid") if isinstance(details.get("sysid"), int) else None
    text = message
    key = _KEY_RE.match(message)
    if kind in ("vehicle_appeared", "vehicle_rebooted", "sysid_conflict") and key:
        sysid, compid, rest = int(key.group(1)), int(key.group(2)), key.group(3).strip()
        text = {"vehicle_appeared": f"vehicle {sysid} appeared (component {compid})",
                "vehicle_rebooted": f"vehicle {sysid} rebooted (component {compid})",
                "sysid_conflict": f"two vehicles send as system id {sysid} "
                                  f"(component {compid})"}[kind]
        if rest:
            text += f": {rest}"
    elif kind == "task_done" and (reached := _TASK_REACHED_RE.match(message)):
        tid, rest = reached.group(1), reached.group(2)
        planned = _planned_vehicle(views, tid, t)
        if planned is not None:
            sysid = planned
            text = f"vehicle {planned} reached task {tid}{rest}"
    if sysid is None:
        m = _VEHICLE_RE.search(message)
        sysid = int(m.group(1)) if m else None
    if not text and details:
        text = ", ".join(f"{k}: {v}" for k, v in details.items())
    task = _done_task(r) if kind in ("task_done", "task_item_reached") else None
    return EventView(t_s=t, kind=kind, sysid=sysid, text=text or kind.replace("_", " "),
                     record=r, task_id=task)


def _planned_vehicle(views: Sequence[DecisionView], tid: str, t_s: float) -> int | None:
    """The vehicle the plan last had on task ``tid`` before ``t_s``."""
    for v in reversed(views):
        if v.dec is None or v.t_s > t_s + 1e-6:
            continue
        for vid, task in v.dec.plan.items():
            if task == tid and vid.isdigit():
                return int(vid)
    return None
