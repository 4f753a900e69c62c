"""The plan a log holds at one moment: the last decision at or before it, its routes, the tasks,
where each vehicle was, and the mission each vehicle was last uploaded.

What this is for: the one reading of a log that the three formats of ``gcs-alloc export`` share.
Times are seconds after the log's start (its first message's ``log_time``), as a Foxglove
timeline counts them. From the log, in order of trust:

* the plan: the last ``/alloc/decision`` at or before the moment; its routes from the
  ``/alloc/routes`` record of the same ``decision_id`` (else one task per vehicle, its
  ``assignment``);
* the tasks: the last ``/tasks`` map (id, name, place, done, ``alt_rel_m``, ``service_s``,
  ``vehicle_types``); a task is done too if a ``task_done`` event said so before the moment; an
  ``alt_rel_m`` the map lacks (older logs) is its waypoint's altitude in an upload;
* the fences: those of the decision's ``/alloc/input`` (kept in its local frame, whose origin the
  same record gives), turned back into latitude and longitude; its rally points, as logged (in
  latitude and longitude);
* each vehicle: its last ``/vehicle/<sysid>/<compid>/location``; its autopilot from its state
  records (``autopilot``), else its last HEARTBEAT in ``/telemetry/raw``, else ArduPilot when its
  mission has ArduPilot's home item;
* each vehicle's mission: its last upload the vehicle accepted (``UploadSucceeded``, or verified
  by read-back) at or before the moment, the items exactly as logged; a clear after it means it
  holds none. Their param1..param4 are the logged ``params``; a log written before those were
  logged has none, and they are made again with the daemon's planner (:mod:`.rebuild`) from the
  given ``[mission]`` template and hold times (:attr:`ParamsSource.REBUILT`).

What it must not do: no file I/O (the messages are handed in), no clock.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Final

from gcs_alloc.daemon.settings import Fence, RallyPoint
from gcs_alloc.errors import InputError
from gcs_alloc.export.rebuild import rebuild_params
from gcs_alloc.geo import LocalFrame
from gcs_alloc.geofence import FenceRules
from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavFrame, MavMissionResult
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import LoggedMessage
from gcs_alloc.mission.items import MissionItem
from gcs_alloc.mission.planner import MissionTemplate

__all__ = [
    "ExportError",
    "ParamsSource",
    "PlanSnapshot",
    "TaskAt",
    "UploadedMission",
    "VehicleAt",
    "fence_ring",
    "snapshot_at",
]

_NS: Final = 1_000_000_000
_ACCEPTED: Final = frozenset({"UploadSucceeded", "ClearSucceeded"})
_TASK_IN_MESSAGE: Final = re.compile(r"\btask (\S+?)(?: |$)")
_MAV_AUTOPILOT_INVALID: Final = 8  # HEARTBEAT of a component that is no flight controller


class ExportError(InputError):
    """The log holds no plan to export at that moment (no decision, a moment before the first),
    or a mission whose params cannot be made again; the message says which."""


class ParamsSource(Enum):
    """Where a mission's param1..param4 come from."""

    LOGGED = "logged"
    """The upload record's ``params``: the items as sent."""
    REBUILT = "rebuilt"
    """Made again by the daemon's planner from the template (the log predates ``params``)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskAt:
    """A task at the moment: its place, whether it is done, and who the plan gives it."""

    id: str
    name: str
    lat_deg: float
    lon_deg: float
    alt_rel_m: float | None
    """Altitude above home, m (None: the log does not say)."""
    done: bool
    sysid: int | None
    """The vehicle whose route holds it (None: unassigned)."""
    order: int | None
    """Its place in that vehicle's route, from 1."""
    service_s: float | None = None
    """Its own hold time, s (None: the log does not say, or the [mission] default)."""
    vehicle_types: tuple[str, ...] = ()
    """The kinds of vehicle that may do it (``copter``, ``plane``, ...; empty: any)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadedMission:
    """A mission as a vehicle was last uploaded it (and accepted it)."""

    sysid: int
    items: tuple[MissionItem, ...]
    """Seq from 0, as sent (ArduPilot's home item at seq 0 included)."""
    t_s: float
    """When the upload ended, seconds after the log's start."""
    params: ParamsSource
    route: tuple[str, ...]
    """The tasks whose waypoints it holds, in order (matched by place)."""
    verified: bool | None
    """Read back and found the same (None: the log does not say)."""

    def ways(self) -> dict[str, tuple[tuple[float, float], ...]]:
        """The pass-through waypoints before each task's waypoint (the ways round the fences),
        (lat_deg, lon_deg), by task id: the route's ``#<seq>`` waypoints just before it."""
        waypoints = [it for it in self.items
                     if it.command == MavCmd.NAV_WAYPOINT and it.frame != MavFrame.GLOBAL_INT]
        out: dict[str, tuple[tuple[float, float], ...]] = {}
        pending: list[tuple[float, float]] = []
        for tid, it in zip(self.route, waypoints, strict=True):
            if tid.startswith("#"):
                pending.append((it.x / 1e7, it.y / 1e7))
            else:
                out[tid], pending = tuple(pending), []
        return out

    @property
    def home_item(self) -> MissionItem | None:
        """ArduPilot's home item (seq 0, GLOBAL_INT), which the planner puts first for it."""
        first = self.items[0] if self.items else None
        return first if first is not None and first.frame == MavFrame.GLOBAL_INT else None


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleAt:
    """A vehicle at the moment: where it was, its route in the plan, its mission."""

    sysid: int
    lat_deg: float | None
    lon_deg: float | None
    alt_msl_m: float | None
    position_t_s: float | None
    """When that position was logged (None: no position at or before the moment)."""
    autopilot: int | None
    """HEARTBEAT.autopilot (MAV_AUTOPILOT; None: unknown)."""
    mav_type: int | None
    speed_m_s: float | None
    """Its speed as the decision used it (None: the log has none)."""
    route: tuple[str, ...]
    """The tasks the plan gives it, in order."""
    mission: UploadedMission | None
    mission_note: str | None = None
    """Why it has no mission, or what to know about it (a later upload that failed)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanSnapshot:
    """The plan at ``at_s``: the decision it comes from, the tasks and the vehicles."""

    at_s: float
    decision_id: int
    decision_t_s: float
    home_alt_amsl_m: float | None
    """The local frame's origin altitude (the daemon's home altitude; None: not logged)."""
    tasks: tuple[TaskAt, ...]
    vehicles: tuple[VehicleAt, ...]
    notes: tuple[str, ...] = ()
    fences: tuple[Fence, ...] = ()
    """The fences the decision kept clear of (none: none configured, or an older log)."""
    rally: tuple[RallyPoint, ...] = ()
    """The rally points the daemon had at the decision (none: none, or an older log)."""
    origin: tuple[float, float, float] | None = None
    """The local frame's origin, (lat_deg, lon_deg, alt_msl_m): the daemon's home (None: not
    logged)."""

    def vehicle(self, sysid: int) -> VehicleAt:
        return next(v for v in self.vehicles if v.sysid == sysid)

    def task(self, task_id: str) -> TaskAt:
        return next(t for t in self.tasks if t.id == task_id)

    def path_of(self, vehicle: VehicleAt) -> list[tuple[float, float]]:
        """Where ``vehicle`` flies, (lon_deg, lat_deg): from its position (if known) through
        its route's tasks in order, by the pass-through waypoints its mission holds before each
        (the ways round the fences) where the mission is that route's."""
        places = {t.id: (t.lon_deg, t.lat_deg) for t in self.tasks}
        ways = vehicle.mission.ways() if vehicle.mission is not None else {}
        line = [] if vehicle.lon_deg is None or vehicle.lat_deg is None \
            else [(vehicle.lon_deg, vehicle.lat_deg)]
        for tid in vehicle.route:
            if tid in places:
                line.extend((lon, lat) for lat, lon in ways.get(tid, ()))
                line.append(places[tid])
        return line


#: Sides of the polygon a circular fence is written as where a format has no circle (GeoJSON,
#: KML): drawn round the circle, so an exclusion zone read back is no smaller.
CIRCLE_SIDES: Final = 72


def fence_ring(fence: Fence) -> list[tuple[float, float]]:
    """The fence's boundary as an open ring of (lat_deg, lon_deg): its polygon, or for a circle
    a regular :data:`CIRCLE_SIDES`-gon whose edges touch the circle from outside."""
    if fence.polygon:
        return list(fence.polygon)
    assert fence.center is not None and fence.radius_m is not None
    local = LocalFrame(lat_deg=fence.center[0], lon_deg=fence.center[1], alt_m=0.0)
    r = fence.radius_m / math.cos(math.pi / CIRCLE_SIDES)
    ring = []
    for k in range(CIRCLE_SIDES):
        a = 2.0 * math.pi * k / CIRCLE_SIDES
        lat, lon = local.to_geodetic((r * math.sin(a), r * math.cos(a), 0.0))[:2]
        ring.append((float(lat), float(lon)))
    return ring


# --- reading the records ---------------------------------------------------------------------


def _sysid_of(key: Any) -> int | None:
    """A decision's vehicle id as a system id (the daemon's ids are sysids as strings)."""
    s = str(key)
    return int(s) if s.isdigit() and 0 < int(s) < 256 else None


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def _item(raw: Mapping[str, Any]) -> MissionItem:
    """A logged item as the daemon's :class:`MissionItem` (params NaN until known)."""
    params = raw.get("params")
    p = [math.nan] * 4
    if isinstance(params, list | tuple) and len(params) == 4:
        p = [math.nan if v is None else float(v) for v in params]
    return MissionItem(seq=int(raw["seq"]), command=int(raw.get("command", 0)),
                       frame=int(raw.get("frame", 0)), x=int(raw.get("x", 0)),
                       y=int(raw.get("y", 0)), z=float(raw.get("z", 0.0)),
                       param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                       autocontinue=bool(raw.get("autocontinue", True)),
                       current=bool(raw.get("current", False)))


def _route_in(items: Sequence[MissionItem], places: Mapping[str, tuple[float, float]]
              ) -> tuple[str, ...]:
    """The task at each NAV_WAYPOINT's place (within 1e-7 degree), ``#<seq>`` where none is."""
    by_place = {(round(lat * 1e7), round(lon * 1e7)): tid for tid, (lat, lon) in places.items()}
    out = []
    for it in items:
        if it.command != MavCmd.NAV_WAYPOINT or it.frame == MavFrame.GLOBAL_INT:
            continue
        hit = next((tid for (x, y), tid in by_place.items()
                    if abs(x - it.x) <= 1 and abs(y - it.y) <= 1), None)
        out.append(hit if hit is not None else f"#{it.seq}")
    return tuple(out)


def _heartbeat_autopilot(data_b64: Any) -> tuple[int, int] | None:
    """(autopilot, type) of a logged raw HEARTBEAT packet (None: not one, or not decodable)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # only for logs without

    try:
        packet = base64.b64decode(str(data_b64), validate=True)
        msgs = mavlink2.MAVLink(None).parse_buffer(packet) or []
    except (binascii.Error, ValueError, mavlink2.MAVError):
        return None
    for msg in msgs:
        if msg.get_type() == "HEARTBEAT" and msg.autopilot != _MAV_AUTOPILOT_INVALID:
            return int(msg.autopilot), int(msg.type)
    return None


@dataclass(slots=True)
class _Log:
    """The records that matter, each list in log order, times in ns."""

    start_ns: int
    end_ns: int
    decisions: list[tuple[int, Mapping[str, Any]]]
    routes: dict[int, Mapping[str, Any]]
    route_records: list[tuple[int, Mapping[str, Any]]]
    inputs: dict[int, Mapping[str, Any]]
    tasks: list[tuple[int, Mapping[str, Any]]]
    uploads: list[tuple[int, Mapping[str, Any]]]
    events: list[tuple[int, Mapping[str, Any]]]
    fixes: dict[int, list[tuple[int, Mapping[str, Any]]]]
    states: dict[int, list[tuple[int, Mapping[str, Any]]]]
    heartbeats: dict[int, list[tuple[int, Any]]]


def _read(messages: Iterable[LoggedMessage]) -> _Log:
    log = _Log(start_ns=0, end_ns=0, decisions=[], routes={}, route_records=[], inputs={},
               tasks=[], uploads=[], events=[], fixes={}, states={}, heartbeats={})
    times = []
    for m in sorted(messages, key=lambda m: m.log_time_ns):
        times.append(m.log_time_ns)
        t, data = m.log_time_ns, m.data
        if not isinstance(data, Mapping):
            continue
        if m.topic == topics.DECISION.name:
            log.decisions.append((t, data))
        elif m.topic == topics.ROUTES.name:
            log.route_records.append((t, data))
            if isinstance(data.get("decision_id"), int):
                log.routes[data["decision_id"]] = data
        elif m.topic == topics.ALLOCATION_INPUT.name:
            if isinstance(data.get("decision_id"), int):
                log.inputs[data["decision_id"]] = data
        elif m.topic == topics.TASKS_GEOJSON.name:
            log.tasks.append((t, data))
        elif m.topic == topics.UPLOAD_RESULT.name:
            log.uploads.append((t, data))
        elif m.topic == topics.DAEMON_EVENTS.name:
            log.events.append((t, data))
        elif m.topic == topics.RAW_TELEMETRY.name:
            if data.get("msg_name") == "HEARTBEAT" and isinstance(data.get("sysid"), int):
                log.heartbeats.setdefault(data["sysid"], []).append((t, data.get("data_b64")))
        elif (parsed := topics.parse_vehicle_location_topic(m.topic)) is not None:
            log.fixes.setdefault(parsed[0], []).append((t, data))
        elif m.topic.startswith("/vehicle/") and m.topic.endswith("/state"):
            sysid = data.get("sysid")
            if isinstance(sysid, int):
                log.states.setdefault(sysid, []).append((t, data))
    if times:
        log.start_ns, log.end_ns = times[0], times[-1]
    return log


def _last(records: Sequence[tuple[int, Any]], at_ns: int) -> tuple[int, Any] | None:
    before = [r for r in records if r[0] <= at_ns]
    return before[-1] if before else None


# --- the snapshot ------------------------------------------------------------------------------


def _task_map(log: _Log, at_ns: int) -> list[dict[str, Any]]:
    """The features of the last ``/tasks`` map at or before ``at_ns`` (task points only)."""
    last = _last(log.tasks, at_ns)
    if last is None:
        return []
    try:
        doc = json.loads(str(last[1].get("geojson", "")))
    except ValueError:
        return []
    out = []
    for f in doc.get("features", []) if isinstance(doc, dict) else []:
        props = f.get("properties") or {}
        geom = f.get("geometry") or {}
        coords = geom.get("coordinates")
        if geom.get("type") != "Point" or not isinstance(coords, list) or len(coords) < 2 \
                or "id" not in props or props.get("kind", "task") != "task":
            continue
        out.append({"id": str(props["id"]), "name": str(props.get("name") or props["id"]),
                    "lon_deg": float(coords[0]), "lat_deg": float(coords[1]),
                    "done": bool(props.get("done", False)),
                    "alt_rel_m": _number(props.get("alt_rel_m")),
                    "service_s": _number(props.get("service_s")),
                    "vehicle_types": _kinds(props.get("vehicle_types"))})
    return out


def _kinds(value: object) -> tuple[str, ...]:
    """A task's ``vehicle_types`` as the log has them (a list of names; anything else: none)."""
    if not isinstance(value, list):
        return ()
    return tuple(str(k) for k in value if isinstance(k, str))


def _fences(inp: Mapping[str, Any] | None) -> tuple[tuple[Fence, ...], str | None]:
    """The fences of a decision's input record in latitude and longitude, and a note when the
    record has fences that cannot be read."""
    rec, frame = (inp or {}).get("fences"), (inp or {}).get("frame")
    if not rec:
        return (), None
    if not isinstance(frame, Mapping):
        return (), "the decision has fences but no frame origin: none exported"
    try:
        rules = FenceRules.from_json(rec)
        local = LocalFrame(lat_deg=float(frame["lat_deg"]), lon_deg=float(frame["lon_deg"]),
                           alt_m=float(frame["alt_m"]))
    except (InputError, KeyError, TypeError, ValueError) as exc:
        return (), f"the decision's fences cannot be read ({exc}): none exported"

    def geo(e: float, n: float) -> tuple[float, float]:
        lat, lon = local.to_geodetic((e, n, 0.0))[:2]
        return float(lat), float(lon)

    out = []
    for k, s in enumerate(rules.fences.shapes):
        source = f"log: /alloc/input fences[{k}]"
        if s.polygon:
            out.append(Fence(kind=s.kind, polygon=tuple(geo(e, n) for e, n in s.polygon),
                             name=s.name, source=source))
        else:
            assert s.center is not None
            out.append(Fence(kind=s.kind, center=geo(*s.center), radius_m=s.radius_m,
                             name=s.name, source=source))
    return tuple(out), None


def _rally(inp: Mapping[str, Any] | None) -> tuple[tuple[RallyPoint, ...], str | None]:
    """The rally points of a decision's input record, and a note when they cannot be read."""
    rec = (inp or {}).get("rally")
    if not rec:
        return (), None
    try:
        return tuple(RallyPoint(lat_deg=float(p["lat_deg"]), lon_deg=float(p["lon_deg"]),
                                alt_rel_m=float(p["alt_rel_m"])) for p in rec), None
    except (InputError, KeyError, TypeError, ValueError) as exc:
        return (), f"the decision's rally points cannot be read ({exc}): none exported"


def _done_by_events(log: _Log, at_ns: int) -> set[str]:
    done = set()
    for t, ev in log.events:
        if t > at_ns or ev.get("kind") != "task_done":
            continue
        details = ev.get("details")
        if isinstance(details, Mapping) and details.get("task_id"):
            done.add(str(details["task_id"]))
        elif (m := _TASK_IN_MESSAGE.search(str(ev.get("message", "")))) is not None:
            done.add(m.group(1))
    return done


def _routes_of(decision: Mapping[str, Any], routes: Mapping[str, Any] | None
               ) -> dict[int, tuple[str, ...]]:
    out: dict[int, tuple[str, ...]] = {}
    for key, task in (decision.get("assignment") or {}).items():
        sysid = _sysid_of(key)
        if sysid is not None:
            out[sysid] = () if task is None else (str(task),)
    if routes is not None:
        for key, route in (routes.get("routes") or {}).items():
            sysid = _sysid_of(key)
            if sysid is not None and isinstance(route, list):
                out[sysid] = tuple(str(t) for t in route)
    return out


def _speeds(inp: Mapping[str, Any] | None, routes: Mapping[str, Any] | None
            ) -> dict[int, float]:
    """Each vehicle's speed in the decision (its own, else the decision's default)."""
    out: dict[int, float] = {}
    for rec, default in ((inp, None if inp is None else (inp.get("cost") or {}).get(
            "default_speed_m_s")), (routes, None if routes is None else
                                     routes.get("default_speed_m_s"))):
        if rec is None:
            continue
        for v in rec.get("vehicles") or []:
            sysid = v.get("sysid") if isinstance(v.get("sysid"), int) else _sysid_of(v.get("id"))
            speed = _number(v.get("speed_m_s"))
            speed = speed if speed is not None else _number(default)
            if sysid is not None and speed is not None and speed > 0:
                out[sysid] = speed
    return out


def _autopilot(log: _Log, sysid: int, at_ns: int) -> tuple[int | None, int | None]:
    for t, state in reversed(log.states.get(sysid, [])):
        if t <= at_ns and isinstance(state.get("autopilot"), int):
            mav_type = state.get("mav_type")
            return state["autopilot"], mav_type if isinstance(mav_type, int) else None
    for t, packet in reversed(log.heartbeats.get(sysid, [])):
        if t <= at_ns and (decoded := _heartbeat_autopilot(packet)) is not None:
            return decoded
    return None, None


def _holds(log: _Log, upload_ns: int, configured: Mapping[str, float]) -> dict[str, float]:
    """Each task's hold time when a mission was planned: the route decision's ``service_s``
    (what the daemon held at each task), over the configured ones."""
    holds = dict(configured)
    last = _last(log.route_records, upload_ns)
    if last is not None:
        for t in last[1].get("tasks") or []:
            service = _number(t.get("service_s"))
            if "id" in t and service is not None:
                holds[str(t["id"])] = service
    return holds


def _outcome(rec: Mapping[str, Any]) -> str:
    """How an upload ended, in words (MAV_MISSION_RESULT by name where it has one)."""
    code = rec.get("mav_mission_result")
    if isinstance(code, int) and not isinstance(code, bool):
        try:
            return f"MAV_MISSION_{MavMissionResult(code).name}"
        except ValueError:
            return f"MAV_MISSION_RESULT {code}"
    return str(rec.get("result") or rec.get("transfer") or "failed")


def _mission(log: _Log, sysid: int, at_ns: int, places: Mapping[str, tuple[float, float]],
             template: MissionTemplate | None, hold_s: Mapping[str, float]
             ) -> tuple[UploadedMission | None, str | None]:
    """The mission ``sysid`` was last uploaded at or before ``at_ns``, and a note."""
    held: tuple[int, Mapping[str, Any]] | None = None
    failed_after: tuple[int, Mapping[str, Any]] | None = None
    for t, rec in log.uploads:
        if t > at_ns or rec.get("sysid") != sysid:
            continue
        if rec.get("transfer") in _ACCEPTED or rec.get("verified") is True:
            held, failed_after = (t, rec), None
        else:
            failed_after = (t, rec)
    note = None
    if held is not None and held[1].get("verified") is False and held[1].get("items"):
        note = (f"its upload at {(held[0] - log.start_ns) / _NS:.1f} s was acknowledged but not "
                f"verified ({held[1].get('detail') or 'no read-back'}): it may hold something "
                "else")
    if failed_after is not None:
        note = (f"an upload at {(failed_after[0] - log.start_ns) / _NS:.1f} s failed "
                f"({_outcome(failed_after[1])}): the vehicle may hold part of it")
    if held is None:
        return None, note or "no upload it accepted"
    t, rec = held
    raw_items = rec.get("items") or []
    if not raw_items:
        return None, f"its mission was cleared at {(t - log.start_ns) / _NS:.1f} s"
    try:
        items = tuple(_item(it) for it in raw_items)
    except (KeyError, TypeError, ValueError) as exc:
        raise ExportError(f"vehicle {sysid}'s upload at {(t - log.start_ns) / _NS:.1f} s has "
                          f"an item that is no mission item: {exc}") from exc
    route = _route_in(items, places)
    source = ParamsSource.LOGGED
    if not all(isinstance(it.get("params"), list) for it in raw_items):
        source = ParamsSource.REBUILT
        try:
            items = rebuild_params(items, route=route, template=template or MissionTemplate(),
                                   hold_s=_holds(log, t, hold_s))
        except InputError as exc:
            raise ExportError(f"vehicle {sysid}'s mission (uploaded at "
                              f"{(t - log.start_ns) / _NS:.1f} s) has no params in the log and "
                              f"the planner does not make it again: {exc}") from exc
    verified = rec.get("verified")
    return UploadedMission(sysid=sysid, items=items, t_s=(t - log.start_ns) / _NS, params=source,
                           route=route, verified=verified if isinstance(verified, bool)
                           else None), note


def snapshot_at(messages: Iterable[LoggedMessage], *, at_s: float | None = None,
                template: MissionTemplate | None = None,
                hold_s: Mapping[str, float] | None = None) -> PlanSnapshot:
    """The plan the log holds at ``at_s``.

    Parameters
    ----------
    messages : iterable of LoggedMessage
        The log's messages (``gcs_alloc.mcaplog.reader.read_stream``), any order.
    at_s : float, optional
        Seconds after the log's start (its first message); None: its end.
    template : MissionTemplate, optional
        The daemon's ``[mission]`` template, for a log whose uploads have no ``params`` (default:
        the template's defaults).
    hold_s : mapping of task id to seconds, optional
        Configured hold times, for such a log without route decisions (which hold them).

    Raises
    ------
    ExportError
        The log has no decision, or none at or before ``at_s``; or a mission without params that
        the planner does not make again.
    """
    log = _read(messages)
    if not log.decisions:
        raise ExportError("the log has no decision (/alloc/decision): nothing was planned")
    if at_s is not None and not math.isfinite(at_s):
        raise ExportError(f"--at must be a finite number of seconds, got {at_s}")
    at_ns = log.end_ns if at_s is None else log.start_ns + round(at_s * _NS)
    last = _last(log.decisions, at_ns)
    if last is None:
        first_s = (log.decisions[0][0] - log.start_ns) / _NS
        raise ExportError(f"--at {at_s:g} s is before the log's first decision (at "
                          f"{first_s:.3f} s after its start)")
    decision_ns, decision = last
    decision_id = decision.get("decision_id")
    routes_rec = log.routes.get(decision_id) if isinstance(decision_id, int) else None
    inp = log.inputs.get(decision_id) if isinstance(decision_id, int) else None
    routes = _routes_of(decision, routes_rec)
    task_map = _task_map(log, at_ns)
    places = {t["id"]: (t["lat_deg"], t["lon_deg"]) for t in task_map}
    notes = [] if task_map else ["the log has no task map (/tasks) at or before that moment"]

    sysids = set(routes) | {s for s, fixes in log.fixes.items() if fixes[0][0] <= at_ns} \
        | {int(r["sysid"]) for t, r in log.uploads if t <= at_ns and isinstance(r.get("sysid"), int)}
    speeds = _speeds(inp, routes_rec)
    vehicles = []
    for sysid in sorted(sysids):
        mission, note = _mission(log, sysid, at_ns, places, template, hold_s or {})
        fix = _last(log.fixes.get(sysid, []), at_ns)
        autopilot, mav_type = _autopilot(log, sysid, at_ns)
        if autopilot is None and mission is not None and mission.home_item is not None:
            autopilot = MavAutopilot.ARDUPILOTMEGA  # the planner adds the home item for it only
        vehicles.append(VehicleAt(
            sysid=sysid,
            lat_deg=None if fix is None else _number(fix[1].get("latitude")),
            lon_deg=None if fix is None else _number(fix[1].get("longitude")),
            alt_msl_m=None if fix is None else _number(fix[1].get("altitude")),
            position_t_s=None if fix is None else (fix[0] - log.start_ns) / _NS,
            autopilot=None if autopilot is None else int(autopilot), mav_type=mav_type,
            speed_m_s=speeds.get(sysid), route=routes.get(sysid, ()), mission=mission,
            mission_note=note))
    if any(v.mission is not None and v.mission.params is ParamsSource.REBUILT for v in vehicles):
        notes.append("the log has no item params (written before they were logged): param1-4 "
                     "made again with the daemon's planner from the [mission] template"
                     + ("" if template is not None else " defaults (no --config given)"))

    waypoint_alt = {tid: it.z for v in vehicles if v.mission is not None
                    for tid, it in zip(v.mission.route,
                                       (i for i in v.mission.items
                                        if i.command == MavCmd.NAV_WAYPOINT
                                        and i.frame != MavFrame.GLOBAL_INT), strict=True)}
    done = _done_by_events(log, at_ns)
    given = {tid: (sysid, k) for sysid, route in routes.items()
             for k, tid in enumerate(route, start=1)}
    tasks = tuple(TaskAt(
        id=t["id"], name=t["name"], lat_deg=t["lat_deg"], lon_deg=t["lon_deg"],
        alt_rel_m=t["alt_rel_m"] if t["alt_rel_m"] is not None else waypoint_alt.get(t["id"]),
        done=t["done"] or t["id"] in done,
        sysid=given[t["id"]][0] if t["id"] in given else None,
        order=given[t["id"]][1] if t["id"] in given else None,
        service_s=t["service_s"], vehicle_types=t["vehicle_types"]) for t in task_map)
    missing = sorted(set(given) - {t.id for t in tasks})
    if missing and task_map:
        notes.append(f"routed tasks not on the task map: {', '.join(missing)}")
    if at_ns > log.end_ns:
        notes.append(f"the log ends at {(log.end_ns - log.start_ns) / _NS:.1f} s, before that "
                     "moment: this is the plan at its end")
    frame = (inp or {}).get("frame") or {}
    fences, fence_note = _fences(inp)
    rally, rally_note = _rally(inp)
    notes.extend(n for n in (fence_note, rally_note) if n is not None)
    origin = tuple(_number(frame.get(k)) for k in ("lat_deg", "lon_deg", "alt_m"))
    return PlanSnapshot(
        at_s=(at_ns - log.start_ns) / _NS, decision_id=int(decision_id or 0),
        decision_t_s=(decision_ns - log.start_ns) / _NS,
        home_alt_amsl_m=_number(frame.get("alt_m")), tasks=tasks, vehicles=tuple(vehicles),
        notes=tuple(notes), fences=fences, rally=rally,
        origin=None if None in origin else origin)  # type: ignore[arg-type]
