"""What ArduCopter's AP_Mission stores of a mission item, and so what a download reads back.

ArduPilot packs each item into 15 bytes (command id, a 16-bit ``p1``, 12 bytes of content), so it
keeps less than it is sent. :func:`store` is ``AP_Mission::mavlink_int_to_mission_cmd`` (with
``sanity_check_params``) followed by ``AP_Mission::mission_cmd_to_mavlink_int``, for the commands
the mock accepts, as built for Copter (not Plane) at ArduPilot 64a9c7877b
(libraries/AP_Mission/AP_Mission.cpp). In short:

* NaN is refused (MAV_MISSION_INVALID_PARAMn) except in param4 of NAV_WAYPOINT, NAV_LOITER_UNLIM,
  NAV_LAND, NAV_TAKEOFF, NAV_VTOL_TAKEOFF and NAV_VTOL_LAND (and its param3); +-inf is refused
  everywhere.
* The QuadPlane's: NAV_VTOL_TAKEOFF keeps its location only, NAV_VTOL_LAND param1 (options),
  DO_VTOL_TRANSITION param1 (the target state) without a location.
* NAV_WAYPOINT keeps param1 (hold, whole seconds, 0..65535) only: param2..4 read back 0.
  NAV_TAKEOFF keeps param1 only; NAV_LAND keeps param1 and reads param4 back as -1/+1
  (1 for NaN); NAV_LOITER_UNLIM keeps |param3| (radius) and its sign; NAV_LOITER_TIME reads
  param3 back as -1/+1 and param4 as 0/1; NAV_RETURN_TO_LAUNCH keeps nothing.
* Items with a location keep lat/lon (degE7) and the altitude in whole centimetres (truncated)
  and read back in the plain frame: 0 (GLOBAL) for 0/2/5, 3 (GLOBAL_RELATIVE_ALT) for 3/6.
  Items without one read back frame 0, x = y = z = 0 whatever was sent, and their frame is never
  checked.
* ``current`` reads back 0: ``MissionItemProtocol_Waypoints::get_item`` compares the item's
  command id with the current nav index, which in practice never match.

No I/O; float32 arithmetic where the firmware uses ``float``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from .mavlink_vocab import MavCmd, MavFrame, MavMissionResult, MavMountMode

if TYPE_CHECKING:  # mission.py imports this module
    from .mission import MissionItem

#: LOCATION_ALT_MAX_M (libraries/AP_Common/Location.h).
_ALT_MAX_M = 83000.0

#: Commands whose content is a Location (``AP_Mission::stored_in_location``), of those the mock takes.
_LOCATION_COMMANDS = frozenset({
    MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LOITER_TURNS,
    MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF,
    MavCmd.DO_SET_HOME, MavCmd.DO_SET_ROI_LOCATION, MavCmd.DO_LAND_START,
    MavCmd.NAV_VTOL_TAKEOFF, MavCmd.NAV_VTOL_LAND,
})

#: ``sanity_check_params``: commands whose param4 may be NaN (none may have NaN elsewhere).
_NAN_PARAM4_OK = frozenset({
    MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LAND,
    MavCmd.NAV_TAKEOFF, MavCmd.NAV_VTOL_TAKEOFF, MavCmd.NAV_VTOL_LAND,
})
#: ... and NAV_VTOL_LAND's param3 too.
_NAN_PARAM3_OK = frozenset({MavCmd.NAV_VTOL_LAND})

_INVALID_PARAM = (MavMissionResult.INVALID_PARAM1,
                  MavMissionResult.INVALID_PARAM2,
                  MavMissionResult.INVALID_PARAM3,
                  MavMissionResult.INVALID_PARAM4)

_ABSOLUTE_FRAMES = frozenset({MavFrame.MISSION, MavFrame.GLOBAL,
                              MavFrame.GLOBAL_INT})
_RELATIVE_FRAMES = frozenset({MavFrame.GLOBAL_RELATIVE_ALT,
                              MavFrame.GLOBAL_RELATIVE_ALT_INT})


def _f32(x: float) -> float:
    return float(np.float32(x))


def _uint(x: float, bits: int) -> int:
    """C's float -> unsigned conversion as x86 does it for in-range values (truncation)."""
    if not math.isfinite(x):
        return 0
    return int(x) % (1 << bits)


def _int(x: float, bits: int) -> int:
    if not math.isfinite(x):
        return 0
    v = int(x) % (1 << bits)
    return v - (1 << bits) if v >= 1 << (bits - 1) else v


def has_location(command: int) -> bool:
    return command in _LOCATION_COMMANDS


def store(item: MissionItem, *, plane: bool = False) -> MissionItem | MavMissionResult:
    """The item as ArduCopter (or Rover) reads it back after storing it, or the
    MAV_MISSION_RESULT it refuses it with (``seq``, ``autocontinue`` kept; ``current`` 0).

    ``plane``: as ArduPlane stores it (``APM_BUILD_TYPE(APM_BUILD_ArduPlane)`` in
    ``mavlink_int_to_mission_cmd``): a NAV_WAYPOINT keeps its acceptance radius (param2) and
    pass-by distance (param3), each in a byte (at most 255 m), and not its hold time.
    """
    params = (item.param1, item.param2, item.param3, item.param4)
    cmd = item.command
    for i, p in enumerate(params):
        if math.isinf(p) or (math.isnan(p) and not (i == 3 and cmd in _NAN_PARAM4_OK)
                             and not (i == 2 and cmd in _NAN_PARAM3_OK)):
            return _INVALID_PARAM[i]
    p1, p2, p3, p4 = params
    out = [0.0, 0.0, 0.0, 0.0]
    x_int = y_int = 0
    z = 0.0
    if cmd == MavCmd.NAV_WAYPOINT and plane:
        # uint16_t acp = packet.param2; passby = packet.param3; each MIN(0xFF, ...)
        out[1] = float(min(0xFF, _uint(p2, 16)))
        out[2] = float(min(0xFF, _uint(p3, 16)))
    elif cmd == MavCmd.NAV_WAYPOINT:
        if p1 < 0 or p1 > 0xFFFF:
            return MavMissionResult.INVALID_PARAM1
        out[0] = float(int(p1))
    elif cmd == MavCmd.NAV_LOITER_UNLIM:
        radius = _uint(abs(p3), 16)
        out[2] = -float(radius) if p3 < 0 else float(radius)
    elif cmd == MavCmd.NAV_LOITER_TURNS:
        turns, fractional = p1, False
        if 0 < turns < 1:
            turns, fractional = turns * 256.0, True
        low = _uint(min(255.0, turns), 16) & 0xFF
        big = abs(p3) > 255
        high = _uint(min(255.0, abs(p3) * 0.1), 8) if big else _uint(abs(p3), 8)
        out[0] = low / 256.0 if fractional else float(low)
        r = -float(high) if p3 < 0 else float(high)
        out[2] = r * 10 if big else r
        out[3] = 1.0 if p4 > 0 else 0.0
    elif cmd == MavCmd.NAV_LOITER_TIME:
        out[0] = float(_uint(p1, 16))
        out[2] = -1.0 if p3 < 0 else 1.0
        out[3] = 1.0 if p4 > 0 else 0.0
    elif cmd in (MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.DO_LAND_START):
        pass  # RTL: nothing kept; DO_LAND_START: its location only
    elif cmd == MavCmd.NAV_LAND:
        out[0] = float(_uint(p1, 16))
        out[3] = -1.0 if (not math.isnan(p4) and p4 < 0) else 1.0
    elif cmd == MavCmd.NAV_TAKEOFF:
        out[0] = float(_uint(p1, 16))
    elif cmd == MavCmd.NAV_VTOL_TAKEOFF:
        pass  # its location only
    elif cmd == MavCmd.NAV_VTOL_LAND:
        out[0] = float(_uint(p1, 16))  # cmd.p1 = (NAV_VTOL_LAND_OPTIONS)packet.param1
    elif cmd == MavCmd.DO_VTOL_TRANSITION:
        out[0] = float(_uint(p1, 8))  # content.do_vtol_transition.target_state (uint8_t)
    elif cmd == MavCmd.NAV_DELAY:
        out = [_f32(p1), float(_int(p2, 8)), float(_int(p3, 8)), float(_int(p4, 8))]
    elif cmd == MavCmd.CONDITION_DELAY:
        out[0] = _f32(p1)
    elif cmd == MavCmd.CONDITION_YAW:
        out = [_f32(p1), _f32(p2), float(_int(p3, 8)), float(_uint(p4, 8))]
    elif cmd == MavCmd.DO_JUMP:
        out[0], out[1] = float(_uint(p1, 16)), float(_int(p2, 16))
    elif cmd == MavCmd.DO_CHANGE_SPEED:
        out[0], out[1], out[2] = float(_uint(p1, 8)), _f32(p2), _f32(p3)
    elif cmd in (MavCmd.DO_SET_HOME, MavCmd.DO_SET_ROI_LOCATION,
                 MavCmd.IMAGE_STOP_CAPTURE):
        out[0] = float(_uint(p1, 16))
    elif cmd == MavCmd.DO_SET_SERVO:
        out[0], out[1] = float(_uint(p1, 8)), float(_uint(p2, 16))
    elif cmd == MavCmd.DO_DIGICAM_CONTROL:
        out = [float(_uint(p1, 8)), float(_uint(p2, 8)), float(_int(p3, 8)), float(_uint(p4, 8))]
        x_int, y_int = _uint(item.x_int, 8), _uint(item.y_int, 8)
    elif cmd == MavCmd.DO_MOUNT_CONTROL:
        out[0], out[1], out[2] = _f32(p1), _f32(p2), _f32(p3)
        z = float(MavMountMode.MAVLINK_TARGETING)
    elif cmd == MavCmd.DO_SET_CAM_TRIGG_DIST:
        out[0], out[2] = _f32(p1), float(_uint(p3, 8))
    elif cmd == MavCmd.IMAGE_START_CAPTURE:
        out = [float(_uint(p1, 8)), _f32(p2), float(_uint(p3, 16)), float(_uint(p4, 16))]
    else:
        return MavMissionResult.UNSUPPORTED
    frame = MavFrame.GLOBAL
    if has_location(cmd):
        if not -900_000_000 <= item.x_int <= 900_000_000:
            return MavMissionResult.INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y_int <= 1_800_000_000:
            return MavMissionResult.INVALID_PARAM6_Y
        if math.isnan(item.z) or abs(item.z) >= _ALT_MAX_M:
            return MavMissionResult.INVALID_PARAM7
        if item.frame in _RELATIVE_FRAMES:
            frame = MavFrame.GLOBAL_RELATIVE_ALT
        elif item.frame not in _ABSOLUTE_FRAMES:
            # Terrain frames (10/11) are stored by a SITL build; the mock has no terrain model.
            return MavMissionResult.UNSUPPORTED_FRAME
        alt_cm = int(np.float32(item.z) * np.float32(100.0))  # int32:24 of a float: truncated
        x_int, y_int = item.x_int, item.y_int
        z = float(np.float32(alt_cm) * np.float32(0.01))
    return replace(item, frame=int(frame), current=0, param1=out[0], param2=out[1],
                   param3=out[2], param4=out[3], x_int=x_int, y_int=y_int, z=z)


def home_z_m(alt_msl_cm: int) -> float:
    """Seq 0's z as read back: the home altitude (cm, int) times 0.01f."""
    return float(np.float32(alt_msl_cm) * np.float32(0.01))


def legacy_degE7(deg: float) -> int:
    """``convert_MISSION_ITEM_to_MISSION_ITEM_INT``: ``packet.x * 1.0e7f`` in float32, truncated."""
    return int(np.float32(deg) * np.float32(1.0e7))
