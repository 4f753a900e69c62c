"""Which mission items are tasks, and what their frame makes of their altitude.

Shared by the QGroundControl ``.plan`` reader and the ``QGC WPL 110`` reader, which hold the same
MISSION_ITEMs in two syntaxes. A task is a place to fly to and perhaps stay at:

- ``MAV_CMD_NAV_WAYPOINT`` (16) and ``MAV_CMD_NAV_SPLINE_WAYPOINT`` (82): param1, the hold time
  in seconds, is the task's ``service_s`` when it is > 0 (else the mission's default);
- ``MAV_CMD_NAV_LOITER_TIME`` (19): param1, the loiter time in seconds, is ``service_s``;
- ``MAV_CMD_NAV_LOITER_UNLIM`` (17) and ``MAV_CMD_NAV_LOITER_TURNS`` (18): a task with the
  mission's default ``service_s`` (an unlimited loiter has no end; turns take a time the file does
  not say).

Every other command is not a task and is listed in ``skipped`` with why: takeoff, landing and
return-to-launch are the vehicle's own flight (the daemon's missions add their own), DO_ and
CONDITION_ commands are actions, not places.

The altitude (param7 / z) is made an altitude above home by its frame: MAV_FRAME_GLOBAL_RELATIVE_ALT
(3, and its _INT twin 6) is above home already; MAV_FRAME_GLOBAL (0, and 5) is above mean sea
level, and the home's AMSL altitude is subtracted. Terrain frames (10, 11) and non-global frames
are refused with the reason: the daemon plans altitudes above home and has no terrain model.
"""

from __future__ import annotations

import math

from gcs_alloc.mavlink_vocab import MavCmd, MavFrame
from gcs_alloc.sources._build import Problem

__all__ = ["TASK_COMMANDS", "alt_above_home", "at_the_vehicle", "check_position", "command_label",
           "service_s",
           "skip_reason"]

#: The commands read as tasks.
TASK_COMMANDS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_SPLINE_WAYPOINT,
                           MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LOITER_UNLIM,
                           MavCmd.NAV_LOITER_TURNS})
_HOLD_S = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_SPLINE_WAYPOINT})
_FLIGHT = {
    MavCmd.NAV_TAKEOFF: "a takeoff",
    MavCmd.NAV_TAKEOFF_LOCAL: "a takeoff",
    MavCmd.NAV_VTOL_TAKEOFF: "a takeoff",
    MavCmd.NAV_LAND: "a landing",
    MavCmd.NAV_LAND_LOCAL: "a landing",
    MavCmd.NAV_VTOL_LAND: "a landing",
    MavCmd.NAV_RETURN_TO_LAUNCH: "a return to launch",
}
_RELATIVE = frozenset({MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT})
_AMSL = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT})
_TERRAIN = frozenset({MavFrame.GLOBAL_TERRAIN_ALT, MavFrame.GLOBAL_TERRAIN_ALT_INT})


def command_label(command: int) -> str:
    """``MAV_CMD_NAV_WAYPOINT (16)``, or ``command 31337`` for one MAVLink does not name."""
    try:
        return f"MAV_CMD_{MavCmd(command).name} ({command})"
    except ValueError:
        return f"command {command}"


def _frame_label(frame: int) -> str:
    try:
        return f"MAV_FRAME_{MavFrame(frame).name} ({frame})"
    except ValueError:
        return f"frame {frame}"


def skip_reason(command: int) -> str:
    """Why a command that is not in :data:`TASK_COMMANDS` is no task, in a few words."""
    what = command_label(command)
    if command in _FLIGHT:
        return f"{what}: {_FLIGHT[MavCmd(command)]}, part of the vehicle's own flight, not a task"
    if what.startswith("MAV_CMD_NAV_"):
        return (f"{what}: not a waypoint or a loiter (tasks are NAV_WAYPOINT, "
                "NAV_SPLINE_WAYPOINT and NAV_LOITER_UNLIM/TURNS/TIME)")
    return f"{what}: a command, not a place to fly to"


def service_s(command: int, param1: float | None) -> float | None:
    """The task's hold time from param1 (see the module notes); None: the mission's default."""
    if param1 is None or not math.isfinite(param1):
        return None
    if command in _HOLD_S:
        return param1 if param1 > 0 else None
    if command == MavCmd.NAV_LOITER_TIME:
        if param1 < 0:
            raise Problem(f"{command_label(command)}: loiter time {param1:g} s is negative")
        return param1
    return None


def at_the_vehicle(command: int, lat_deg: float | None, lon_deg: float | None) -> str | None:
    """Why a task command at latitude and longitude 0 is not a task (None: it is not at 0, 0).
    ArduPilot reads 0, 0 as "where the vehicle is" (ArduCopter ``ModeAuto::loc_from_cmd``: a
    loiter or a waypoint in place), as PX4 does for its loiters: part of the vehicle's own
    flight, not a place to send one to."""
    if lat_deg == 0 and lon_deg == 0:
        return (f"{command_label(command)} at latitude and longitude 0: \"where the vehicle "
                "is\", not a place")
    return None


def check_position(command: int, lat_deg: float | None,
                   lon_deg: float | None) -> tuple[float, float]:
    """A task command's latitude and longitude, which must be given (0, 0 is
    :func:`at_the_vehicle`'s, asked first)."""
    if lat_deg is None or lon_deg is None or not (math.isfinite(lat_deg)
                                                  and math.isfinite(lon_deg)):
        raise Problem(f"{command_label(command)} has no position (its latitude and longitude "
                      "are not given)")
    return (lat_deg, lon_deg)


def alt_above_home(frame: int, alt_m: float, home_alt_amsl_m: float | None,
                   home_name: str, command: int | None = None) -> float:
    """The item's altitude above home, by its frame, or the Problem saying why it cannot be
    (naming ``command``, if given). ``home_name`` says where the home altitude comes from."""
    try:
        return _alt_above_home(frame, alt_m, home_alt_amsl_m, home_name)
    except Problem as exc:
        if command is None:
            raise
        raise Problem(f"{command_label(command)}: {exc}") from None


def _alt_above_home(frame: int, alt_m: float, home_alt_amsl_m: float | None,
                    home_name: str) -> float:
    if frame in _RELATIVE:
        return alt_m
    if frame in _AMSL:
        if home_alt_amsl_m is None:
            raise Problem(f"altitude {alt_m:g} m is AMSL ({_frame_label(frame)}) and "
                          f"{home_name} gives no AMSL altitude to make it relative to home")
        return alt_m - home_alt_amsl_m
    if frame in _TERRAIN:
        raise Problem(f"altitude above terrain ({_frame_label(frame)}): the daemon plans "
                      "altitudes above home; give the item a relative or AMSL altitude")
    raise Problem(f"{_frame_label(frame)} is not a global position frame (expected 3, "
                  "relative to home, or 0, AMSL)")
