"""Mission planner: a vehicle's route of tasks -> the mission items to upload.

What this is for: turning "vehicle V flies tasks T1, T2, ... in order" into one MAVLink mission
from the configured template: (home,) takeoff, each task's waypoint with its acceptance radius
and loiter (hold) time, then hold at the last, return to launch, or land there. A route of one
task is the single-task mission of :func:`plan_task_mission`, item for item. ArduPilot vehicles (known from
HEARTBEAT.autopilot) get their home item at seq 0, which ArduPilot overwrites with its own home;
exactly one item is marked current, because MAVSDK's vehicle side refuses an upload without one.

What it must not do: no I/O, no clock, no protocol state. It returns values; the client uploads.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavFrame, MavVtolState
from gcs_alloc.mission.items import MissionItem
from gcs_alloc.vehicle_types import VehicleType

__all__ = [
    "EndAction",
    "GeoPoint",
    "MissionTemplate",
    "PlannedMission",
    "plan_route_mission",
    "plan_task_mission",
]


class EndAction(Enum):
    """What the vehicle does after the task."""

    HOLD = "hold"
    """Loiter at the task without time limit (MAV_CMD_NAV_LOITER_UNLIM)."""
    RTL = "rtl"
    """Return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH)."""
    LAND = "land"
    """Land at the task (MAV_CMD_NAV_LAND)."""
    RALLY = "rally"
    """Fly to the rally point nearest the last task (the way round the fences) and land there
    (MAV_CMD_NAV_WAYPOINT, then MAV_CMD_NAV_LAND at it): the safe places the operator's plan
    names, in place of home."""


def _check_finite(owner: str, name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{owner}.{name} must be a finite number, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoPoint:
    """A position: latitude/longitude in degrees (WGS84) and altitude relative to home in m."""

    lat_deg: float
    lon_deg: float
    alt_rel_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_rel_m"):
            _check_finite("GeoPoint", name, getattr(self, name))
        if not -90.0 <= self.lat_deg <= 90.0:
            raise InputError(f"GeoPoint.lat_deg={self.lat_deg} is outside [-90, 90]")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise InputError(f"GeoPoint.lon_deg={self.lon_deg} is outside [-180, 180]")

    @property
    def lat_degE7(self) -> int:
        """Latitude as the MAVLink int32 (degE7)."""
        return round(self.lat_deg * 1e7)

    @property
    def lon_degE7(self) -> int:
        """Longitude as the MAVLink int32 (degE7)."""
        return round(self.lon_deg * 1e7)


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionTemplate:
    """The shape of every task mission (the config's ``[mission]`` table).

    Parameters
    ----------
    takeoff_alt_rel_m : float
        Takeoff altitude above home, m (> 0).
    acceptance_radius_m : float
        Radius around the task within which it counts as reached, m (>= 0).
    loiter_time_s : float
        Time to hold at the task before the end action, s (>= 0).
    end_action : EndAction
        Hold at the task, return to launch, land at the task, or fly to the rally point
        nearest the last task (the tasks files' rally points) and land there.
    include_takeoff : bool
        Start with a takeoff item (turn off for vehicles that are always airborne).
    takeoff_pitch_deg : float
        A fixed-wing takeoff's minimum climb pitch, degrees (NAV_TAKEOFF param 1, sent to
        ArduPlane; PX4 keeps no param 1 of a takeoff; 0..45).
    loiter_radius_m : float
        The circle a fixed-wing (or a VTOL in forward flight) flies where a copter would
        hold (NAV_LOITER_TIME / NAV_LOITER_UNLIM param 3), m; 0: the firmware's own
        (ArduPlane WP_LOITER_RAD, PX4 NAV_LOITER_RAD).
    plane_end_action : EndAction
        What a fixed-wing does after its last task when ``end_action`` is ``land`` or
        ``rally``: it cannot land at a point without an approach, so it holds (circles) or
        returns to launch (``hold`` or ``rtl``).
    """

    takeoff_alt_rel_m: float = 10.0
    acceptance_radius_m: float = 2.0
    loiter_time_s: float = 0.0
    end_action: EndAction = EndAction.HOLD
    include_takeoff: bool = True
    takeoff_pitch_deg: float = 15.0
    loiter_radius_m: float = 0.0
    plane_end_action: EndAction = EndAction.RTL

    def __post_init__(self) -> None:
        if not 0.0 <= self.takeoff_pitch_deg <= 45.0:
            raise InputError(
                f"MissionTemplate.takeoff_pitch_deg={self.takeoff_pitch_deg} is outside [0, 45]")
        if not (math.isfinite(self.loiter_radius_m) and self.loiter_radius_m >= 0.0):
            raise InputError(
                f"MissionTemplate.loiter_radius_m={self.loiter_radius_m} must be >= 0")
        if self.plane_end_action not in (EndAction.HOLD, EndAction.RTL):
            raise InputError(
                f"MissionTemplate.plane_end_action must be 'hold' or 'rtl' (a fixed-wing cannot "
                f"land at a point), got {getattr(self.plane_end_action, 'value', self.plane_end_action)!r}")
        for name in ("takeoff_alt_rel_m", "acceptance_radius_m", "loiter_time_s"):
            _check_finite("MissionTemplate", name, getattr(self, name))
        if self.takeoff_alt_rel_m <= 0.0:
            raise InputError(
                f"MissionTemplate.takeoff_alt_rel_m={self.takeoff_alt_rel_m} must be > 0"
            )
        if self.acceptance_radius_m < 0.0:
            raise InputError(
                f"MissionTemplate.acceptance_radius_m={self.acceptance_radius_m} must be >= 0"
            )
        if self.loiter_time_s < 0.0:
            raise InputError(f"MissionTemplate.loiter_time_s={self.loiter_time_s} must be >= 0")
        if not isinstance(self.end_action, EndAction):
            raise InputError(
                f"MissionTemplate.end_action must be one of "
                f"{[e.value for e in EndAction]}, got {self.end_action!r}"
            )


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannedMission:
    """The items to upload and where each task is among them.

    ``task_seq`` is the seq of the first task, whose MISSION_ITEM_REACHED means "the task is
    reached"; ``task_seqs`` each task's seq, in route order; ``resume_seq`` the item a flying
    vehicle goes on from: the first task's, or the first pass-through waypoint of the way round
    a fence before it (None: ``task_seq``). A pass-through waypoint is no task's: its
    MISSION_ITEM_REACHED marks nothing done. ``reached_as`` (task id, seq): items whose
    MISSION_ITEM_REACHED stands for a task's, because the firmware says only theirs -- an
    ArduPilot DO_ item right after a task's waypoint completes in the same loop, and ArduPilot
    sends one MISSION_ITEM_REACHED per loop, of the last item done
    (``GCS::send_mission_item_reached_message`` keeps one index per channel: measured on
    ArduPlane SITL, the waypoint seq 2 followed by a DO_VTOL_TRANSITION said "reached 3" only).
    """

    items: tuple[MissionItem, ...]
    task_seq: int
    has_home_item: bool
    task_seqs: tuple[tuple[str, int], ...] = ()
    resume_seq: int | None = None
    reached_as: tuple[tuple[str, int], ...] = ()

    @property
    def start_seq(self) -> int:
        """The item a flying vehicle goes on from (``resume_seq``, else ``task_seq``)."""
        return self.task_seq if self.resume_seq is None else self.resume_seq

    def task_at(self, seq: int) -> str | None:
        """The task item ``seq``'s MISSION_ITEM_REACHED says is reached: the task whose waypoint
        it is, or whose ``reached_as`` it is (None: no task's)."""
        return next((tid for tid, s in (*self.task_seqs, *self.reached_as) if s == seq), None)


def plan_task_mission(
    *,
    task: GeoPoint,
    start: GeoPoint,
    template: MissionTemplate,
    autopilot: int,
    home_alt_amsl_m: float = 0.0,
    home: GeoPoint | None = None,
    rally: GeoPoint | None = None,
    vehicle_type: VehicleType = VehicleType.COPTER,
) -> PlannedMission:
    """Plan the mission that takes one vehicle to one task (a route of one task: see
    :func:`plan_route_mission` for the parameters).

    Examples
    --------
    >>> plan = plan_task_mission(task=GeoPoint(lat_deg=47.3978, lon_deg=8.5456, alt_rel_m=20),
    ...                          start=GeoPoint(lat_deg=47.3977, lon_deg=8.5455),
    ...                          template=MissionTemplate(), autopilot=MavAutopilot.PX4)
    >>> [item.command.name for item in plan.items]
    ['NAV_TAKEOFF', 'NAV_WAYPOINT', 'NAV_LOITER_UNLIM']
    """
    return plan_route_mission(route=(("", task),), start=start, template=template,
                              autopilot=autopilot, home_alt_amsl_m=home_alt_amsl_m, home=home,
                              rally=rally, vehicle_type=vehicle_type)


def plan_route_mission(
    *,
    route: Sequence[tuple[str, GeoPoint]],
    start: GeoPoint,
    template: MissionTemplate,
    autopilot: int,
    home_alt_amsl_m: float = 0.0,
    home: GeoPoint | None = None,
    from_first_task: bool = False,
    hold_s: Mapping[str, float] | None = None,
    via: Mapping[str, Sequence[tuple[float, float]]] | None = None,
    home_via: Sequence[tuple[float, float]] = (),
    rally: GeoPoint | None = None,
    vehicle_type: VehicleType = VehicleType.COPTER,
) -> PlannedMission:
    """Plan the mission that takes one vehicle through its route of tasks, in order.

    Parameters
    ----------
    route : sequence of (task id, GeoPoint)
        The tasks in the order flown (at least one); each ``alt_rel_m`` is the altitude above
        home at the task (> 0 unless the mission ends by landing at the last).
    start : GeoPoint
        The vehicle's current position; the takeoff item is placed there (PX4 uses its
        lat/lon, ArduPilot takes off where it stands).
    template : MissionTemplate
        Takeoff altitude, acceptance radius, loiter time (at every task) and end action (after
        the last).
    autopilot : int
        HEARTBEAT.autopilot of the vehicle; :attr:`MavAutopilot.ARDUPILOTMEGA` adds the home
        item at seq 0.
    home_alt_amsl_m : float
        Home altitude above mean sea level, m, for the ArduPilot home item (ArduPilot replaces
        the item with its own home; the value only has to be plausible).
    home : GeoPoint | None
        Home position for the home item; ``start`` when None.
    from_first_task : bool
        Mark the first task's waypoint current instead of the takeoff: for a vehicle already
        flying, which PX4 then flies on from there (ArduPilot ignores the flag; its start sets
        the current item).
    hold_s : mapping of task id to seconds, optional
        Each task's hold time at its waypoint (a task not in it: ``template.loiter_time_s``).
    via : mapping of task id to (lat_deg, lon_deg) points, optional
        The way round a fence on the leg to that task: pass-through NAV_WAYPOINTs (no hold,
        the task's altitude) flown just before its waypoint.
    home_via : (lat_deg, lon_deg) points
        The way round on the leg home, flown before NAV_RETURN_TO_LAUNCH (at the last task's
        altitude), or with ``EndAction.RALLY`` on the leg to the rally point; only with those.
    rally : GeoPoint | None
        With ``EndAction.RALLY`` (and only then; required): the rally point to land at. Its
        ``alt_rel_m`` is the altitude it is flown to (0 or less: the last task's).
    vehicle_type : VehicleType
        The mission's shape (docs/vehicle-types-firmware.md): a copter's as above; a
        fixed-wing takes off with ``takeoff_pitch_deg``, flies through each task and circles
        it (NAV_LOITER_TIME, ``loiter_radius_m``) for its hold, holds by circling
        (NAV_LOITER_UNLIM) and, told to land, does ``plane_end_action`` instead; a VTOL takes
        off and lands vertically (NAV_VTOL_TAKEOFF / NAV_VTOL_LAND) and flies between tasks
        as a fixed-wing; on ArduPilot (a QuadPlane) it hovers at a task for its hold and at
        the last for ``hold`` (DO_VTOL_TRANSITION to VTOL flight, then NAV_LOITER_TIME /
        NAV_LOITER_UNLIM: ArduPlane flies a loiter on its lift motors only in VTOL flight,
        ``QuadPlane::in_vtol_auto``) and goes back to forward flight (DO_VTOL_TRANSITION)
        before the next leg; on PX4 it circles like a fixed-wing; a rover has no takeoff, its
        items are at altitude 0, it waits at a task for its hold and "lands" by holding where
        it is. A PX4 fixed-wing or VTOL mission
        must hold a landing, so it ends with one at ``home`` (else ``start``): after the hold,
        or as the return (DO_LAND_START, an approach on a 4 degree glide from the last
        task's side, NAV_LAND; a VTOL: NAV_VTOL_LAND).

    Returns
    -------
    PlannedMission
        Items with seq from 0, one marked current (the first real item, or the first task's).

    Examples
    --------
    >>> plan = plan_route_mission(
    ...     route=[("A", GeoPoint(lat_deg=47.3978, lon_deg=8.5456, alt_rel_m=20)),
    ...            ("B", GeoPoint(lat_deg=47.3980, lon_deg=8.5460, alt_rel_m=20))],
    ...     start=GeoPoint(lat_deg=47.3977, lon_deg=8.5455), template=MissionTemplate(),
    ...     autopilot=MavAutopilot.ARDUPILOTMEGA)
    >>> [item.command.name for item in plan.items], plan.task_seqs
    (['NAV_WAYPOINT', 'NAV_TAKEOFF', 'NAV_WAYPOINT', 'NAV_WAYPOINT', 'NAV_LOITER_UNLIM'], (('A', 2), ('B', 3)))
    """
    _check_finite("plan_route_mission", "home_alt_amsl_m", home_alt_amsl_m)
    if not route:
        raise InputError("plan_route_mission: the route has no task")
    ids = [tid for tid, _ in route]
    if len(set(ids)) != len(ids):
        raise InputError(f"plan_route_mission: a task twice in the route {ids}")
    end_action = template.end_action
    if vehicle_type is VehicleType.PLANE and end_action in (EndAction.LAND, EndAction.RALLY):
        end_action = template.plane_end_action
    airborne = vehicle_type.airborne
    for k, (tid, point) in enumerate(route):
        last = k == len(route) - 1
        if airborne and point.alt_rel_m <= 0.0 and not (last and end_action is EndAction.LAND):
            name = "task" if tid == "" else f"task {tid}"
            raise InputError(f"{name}.alt_rel_m={point.alt_rel_m} must be > 0 (above home)")
    if (rally is not None) != (template.end_action is EndAction.RALLY):
        raise InputError("plan_route_mission: a rally point goes with end_action rally, and "
                         "only with it")
    task = route[-1][1]
    rel = MavFrame.GLOBAL_RELATIVE_ALT_INT
    nan = math.nan
    has_home = autopilot == MavAutopilot.ARDUPILOTMEGA
    # A QuadPlane hovers where a copter would wait; a plane (and PX4's VTOL, never flown here)
    # cannot wait in place and circles.
    hovers = vehicle_type is VehicleType.VTOL and has_home
    circles = vehicle_type in (VehicleType.PLANE, VehicleType.VTOL) and not hovers
    radius = float(template.loiter_radius_m)

    def alt(alt_rel_m: float) -> float:
        return float(alt_rel_m) if airborne else 0.0  # a rover's items are on the ground

    # Built without seq/current; both are assigned below so that they cannot disagree.
    bodies: list[dict[str, object]] = []
    if has_home:
        where = home if home is not None else start
        bodies.append(
            {
                "frame": MavFrame.GLOBAL_INT,
                "command": MavCmd.NAV_WAYPOINT,
                "x": where.lat_degE7,
                "y": where.lon_degE7,
                "z": float(home_alt_amsl_m),
            }
        )
    if template.include_takeoff and airborne:
        takeoff: dict[str, object] = {
            "frame": rel,
            "command": MavCmd.NAV_TAKEOFF,
            "param4": nan,  # yaw: keep current heading
            "x": start.lat_degE7,
            "y": start.lon_degE7,
            "z": float(template.takeoff_alt_rel_m),
        }
        if vehicle_type is VehicleType.PLANE and has_home:  # ArduPlane's minimum climb pitch
            # (PX4's parse_mavlink_mission_item keeps no param 1 of a takeoff: it reads back 0)
            takeoff["param1"] = float(template.takeoff_pitch_deg)
        elif vehicle_type is VehicleType.VTOL:
            takeoff["command"] = MavCmd.NAV_VTOL_TAKEOFF  # up as a copter, then transition
        bodies.append(takeoff)
    task_seqs: list[tuple[str, int]] = []
    holds = dict(hold_s or {})
    for tid, hold in holds.items():
        _check_finite("plan_route_mission", f"hold_s[{tid!r}]", hold)
        if hold < 0:
            raise InputError(f"plan_route_mission: hold_s[{tid!r}]={hold} must be >= 0")
    ways = dict(via or {})
    resume: int | None = None
    reached_as: list[tuple[str, int]] = []
    in_vtol = False  # a QuadPlane after a DO_VTOL_TRANSITION to VTOL flight, until one back

    def transition(state: MavVtolState) -> dict[str, object]:
        return {"frame": MavFrame.MISSION, "command": MavCmd.DO_VTOL_TRANSITION,
                "param1": float(state)}

    def to_vtol(after_task: str | None) -> None:
        """Into VTOL flight (a QuadPlane's hover) here; right after ``after_task``'s waypoint
        its MISSION_ITEM_REACHED is this item's (PlannedMission.reached_as)."""
        nonlocal in_vtol
        if hovers and not in_vtol:
            if after_task is not None:
                reached_as.append((after_task, len(bodies)))
            bodies.append(transition(MavVtolState.MC))
            in_vtol = True

    def to_forward() -> None:
        """Back to forward flight before a leg (AUTO keeps VTOL flight until told)."""
        nonlocal in_vtol
        if in_vtol:
            bodies.append(transition(MavVtolState.FW))
            in_vtol = False

    def passing(lat_deg: float, lon_deg: float, alt_rel_m: float) -> dict[str, object]:
        p = GeoPoint(lat_deg=lat_deg, lon_deg=lon_deg, alt_rel_m=alt_rel_m)
        return {"frame": rel, "command": MavCmd.NAV_WAYPOINT, "param1": 0.0,
                "param2": float(template.acceptance_radius_m), "param3": 0.0, "param4": nan,
                "x": p.lat_degE7, "y": p.lon_degE7, "z": alt(alt_rel_m)}

    def circle(command: MavCmd, point: GeoPoint, **params: float) -> dict[str, object]:
        return {"frame": rel, "command": command, "param3": radius, "param4": nan, **params,
                "x": point.lat_degE7, "y": point.lon_degE7, "z": alt(point.alt_rel_m)}

    if hovers and from_first_task:
        # A flying QuadPlane re-tasked may be hovering (in VTOL flight since its last task):
        # it goes on from a transition to forward flight (DO_SET_MISSION_CURRENT to a DO_ item
        # runs it, then the next NAV item: AP_Mission::set_current_cmd).
        resume = len(bodies)
        in_vtol = True
        to_forward()
    for tid, point in route:
        to_forward()
        for lat, lon in ways.get(tid, ()):
            if resume is None and not task_seqs:
                resume = len(bodies)
            bodies.append(passing(lat, lon, point.alt_rel_m))
        task_seqs.append((tid, len(bodies)))
        hold = float(holds.get(tid, template.loiter_time_s))
        bodies.append(
            {
                "frame": rel,
                "command": MavCmd.NAV_WAYPOINT,
                # hold time, s: a copter or rover waits at the waypoint; an aircraft that
                # circles flies a NAV_LOITER_TIME there instead (below)
                "param1": 0.0 if circles or hovers else hold,
                "param2": float(template.acceptance_radius_m),
                "param3": 0.0,  # pass through the waypoint centre
                "param4": nan,  # yaw: unchanged
                "x": point.lat_degE7,
                "y": point.lon_degE7,
                "z": alt(point.alt_rel_m),
            }
        )
        if (circles or hovers) and hold > 0.0:
            # param 4 (xtrack) 0: from the centre; ArduPilot refuses a NaN in any of its params
            # (AP_Mission::sanity_check_params). A QuadPlane hovers there (its loiter timer
            # starts on arrival, before the overshoot of its slow-down: measured).
            to_vtol(tid)
            bodies.append(circle(MavCmd.NAV_LOITER_TIME, point, param1=hold, param2=0.0,
                                 param4=0.0))
    # PX4 refuses a fixed-wing or VTOL mission without a landing (MIS_TKO_LAND_REQ 2 in
    # rc.fw_defaults and rc.vtol_defaults; FeasibilityChecker::checkTakeoffLandAvailable): its
    # missions end with one at home, after the hold (never reached) or as the return.
    px4_lands = autopilot == MavAutopilot.PX4 and circles
    back = home if home is not None else start
    last_id = route[-1][0]
    if end_action is EndAction.HOLD or (end_action is EndAction.LAND and not airborne):
        to_vtol(last_id)  # a QuadPlane hovers on at the last task (once in VTOL flight)
        hold_item = circle(MavCmd.NAV_LOITER_UNLIM, task)
        if not circles:
            hold_item["param3"] = 0.0
        bodies.append(hold_item)
        if px4_lands:
            bodies.extend(_px4_landing(vehicle_type, rel, back, task))
    elif end_action is EndAction.RTL:
        to_forward()
        for lat, lon in home_via:
            bodies.append(passing(lat, lon, task.alt_rel_m))
        if px4_lands:
            bodies.extend(_px4_landing(vehicle_type, rel, back, task))
        else:
            bodies.append({"frame": MavFrame.MISSION, "command": MavCmd.NAV_RETURN_TO_LAUNCH})
    elif end_action is EndAction.RALLY:
        assert rally is not None
        rally_alt = rally.alt_rel_m if rally.alt_rel_m > 0.0 else task.alt_rel_m
        to_forward()
        for lat, lon in home_via:
            bodies.append(passing(lat, lon, rally_alt))
        bodies.append(passing(rally.lat_deg, rally.lon_deg, rally_alt))
        bodies.append(_landing(vehicle_type, rel, rally))
    else:  # land (a plane's was replaced by plane_end_action above)
        bodies.append(_landing(vehicle_type, rel, task))
    first = task_seqs[0][1] if resume is None else resume
    current = first if from_first_task else (1 if has_home else 0)
    items = tuple(
        MissionItem(seq=seq, current=seq == current, **body)  # type: ignore[arg-type]
        for seq, body in enumerate(bodies)
    )
    return PlannedMission(items=items, task_seq=task_seqs[0][1], has_home_item=has_home,
                          task_seqs=tuple(task_seqs), resume_seq=resume,
                          reached_as=tuple(reached_as))


#: The glide slope of a PX4 fixed-wing's approach, degrees: shallower than FW_LND_ANG (5 by
#: default), which FeasibilityChecker::checkFixedWindLandApproach refuses to exceed.
_FW_GLIDE_DEG = 4.0


def _px4_landing(vehicle_type: VehicleType, frame_of_items: int, home: GeoPoint,
                 last: GeoPoint) -> list[dict[str, object]]:
    """Land at ``home`` as PX4 wants it: a VTOL comes down vertically there (NAV_VTOL_LAND); a
    fixed-wing flies DO_LAND_START (frame MISSION: PX4 refuses it in a global frame), an
    approach waypoint on the line from home toward ``last`` (the last task) at the glide
    slope's distance for ``last``'s altitude, and NAV_LAND at home."""
    if vehicle_type is VehicleType.VTOL:
        return [_landing(vehicle_type, frame_of_items, home)]
    alt = max(last.alt_rel_m, 1.0)
    reach_m = alt / math.tan(math.radians(_FW_GLIDE_DEG))
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=0.0)
    east, north, _ = frame.to_enu_m(last.lat_deg, last.lon_deg, 0.0)
    span = math.hypot(east, north)
    ux, uy = (east / span, north / span) if span > 1.0 else (0.0, 1.0)
    lat, lon, _ = frame.to_geodetic((ux * reach_m, uy * reach_m, 0.0))
    approach = GeoPoint(lat_deg=lat, lon_deg=lon, alt_rel_m=alt)
    return [
        {"frame": MavFrame.MISSION, "command": MavCmd.DO_LAND_START},
        {"frame": frame_of_items, "command": MavCmd.NAV_WAYPOINT, "param4": math.nan,
         "x": approach.lat_degE7, "y": approach.lon_degE7, "z": float(alt)},
        {"frame": frame_of_items, "command": MavCmd.NAV_LAND, "param4": math.nan,
         "x": home.lat_degE7, "y": home.lon_degE7, "z": 0.0},
    ]


def _landing(vehicle_type: VehicleType, frame: int, where: GeoPoint) -> dict[str, object]:
    """Land at ``where``: NAV_LAND for a copter, NAV_VTOL_LAND for a VTOL (transition back,
    then down); a rover has nothing to land and holds there."""
    if not vehicle_type.airborne:
        return {"frame": frame, "command": MavCmd.NAV_LOITER_UNLIM, "param4": math.nan,
                "x": where.lat_degE7, "y": where.lon_degE7, "z": 0.0}
    command = MavCmd.NAV_VTOL_LAND if vehicle_type is VehicleType.VTOL else MavCmd.NAV_LAND
    return {"frame": frame, "command": command, "param4": math.nan,
            "x": where.lat_degE7, "y": where.lon_degE7, "z": 0.0}
