#!/usr/bin/env python3
"""Probe real SITL of the vehicle types beyond multicopters, as a pymavlink GCS, and record it.

    PYTHONPATH=. .venv/bin/python scripts/sitl/probe_vehicle_types.py --vehicle arduplane --scenario missions
    ... --vehicle rover --scenario flight --shape wp-only   # vehicles: arduplane quadplane rover px4-fw px4-vtol
    ... --vehicle arduplane --scenario flight --shape loiter-unlim --retask   # (px4-quad: a control)
    ... --vehicle quadplane --scenario flight --shape gcs-alloc-hold --rtl-after-loiter 30 --release-mode QLAND

One vehicle at a time, a fresh process per scenario (tests/sitl/vehicle_types_sitl.py launches it
the way tests/sitl/ardupilot_sitl.py and px4_sitl.py do; instance --instance, default 6):

* ``missions``: boot (what HEARTBEAT says, which position/covariance messages come and when the
  first position does), then each candidate mission shape of :data:`SHAPES` uploaded
  (MISSION_COUNT / ITEM_INT / ACK), the STATUSTEXTs it caused (PX4's feasibility checks run
  after the upload), and read back; sent vs stored per item.
* ``flight``: the shape :data:`FLIGHT` names flown: the start sequence (refusals before ready,
  then the one that works, every COMMAND_ACK and STATUSTEXT), MISSION_ITEM_REACHED /
  MISSION_CURRENT, and from GLOBAL_POSITION_INT: climb-out distance, cruise ground speed, the
  radius of the turn back to the task (which is placed behind the vehicle), the time to the
  task and the radius flown around it. ``--retask`` (ArduPilot, a shape with an open end): then
  the same shape to a second task uploaded in flight and its task item made current.

Writes ``tests/data/transcripts/vehicle-types/<prefix>-<scenario>[-<shape>[-retask]].json`` in
the format of tests/conformance/record.py (its Session and thin() are used; GLOBAL_POSITION_INT
kept every 2 s in flights; the figures are computed from every message, before thinning) -- in a subfolder because tests/conformance/test_mock_vs_firmware.py replays every
``tests/data/transcripts/*.json`` against the (multicopter) mock -- and the measured summary
to ``<name>.summary.json`` beside it. ``t_s`` is seconds since process launch. PX4 keeps the
reasons of its mission checks on its console: ``--log-dir`` copies it (and ArduPilot's stdout).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import itertools
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "conformance"))
sys.path.insert(0, str(REPO / "tests" / "sitl"))

import record  # (sets MAVLINK20=1 before pymavlink is imported)
from record import Session, thin
from vehicle_types_sitl import ArduPilotVehicleSitl, Px4SihSitl

OUT_DIR = REPO / "tests" / "data" / "transcripts" / "vehicle-types"
HOME = record.HOME  # (47.397742, 8.545594, 488.0): PX4 SIH's default; ArduPilot given the same
HOME_HDG = 0.0  # ArduPilot --home heading: the aircraft points north
M_PER_DEG_LAT = 111_320.0
TASK_SOUTH_M = 350.0  # the task, behind the vehicle: a 180-degree turn after take-off
CRUISE_ALT_M = 50.0

VEHICLES = {
    # name: (file prefix, autopilot, launcher factory)
    "arduplane": ("arduplane", "ardupilot"),
    "quadplane": ("quadplane", "ardupilot"),  # the ArduPlane binary, --model quadplane
    "rover": ("rover", "ardupilot"),
    "px4-fw": ("px4-fw", "px4"),
    "px4-vtol": ("px4-vtol", "px4"),
    "px4-quad": ("px4-quad", "px4"),  # control: the SIH quad, under the same load, same probe
}

# MAV_CMD numbers (common.xml)
WAYPOINT, LOITER_UNLIM, LOITER_TIME, RTL, LAND, TAKEOFF = 16, 17, 19, 20, 21, 22
LOITER_TO_ALT, VTOL_TAKEOFF, VTOL_LAND, DO_LAND_START, DO_VTOL_TRANSITION = 31, 84, 85, 189, 3000
DO_SET_MODE, ARM, MISSION_START, SET_INTERVAL, SET_CURRENT = 176, 400, 300, 511, 224
FRAME_REL, FRAME_MISSION, FRAME_GLOBAL = 6, 2, 0
# ArduPilot custom modes
PLANE_MODES = {"MANUAL": 0, "AUTO": 10, "GUIDED": 15, "RTL": 11, "LOITER": 12, "QHOVER": 18,
               "QLOITER": 19, "QLAND": 20, "QRTL": 21}
ROVER_MODES = {"MANUAL": 0, "HOLD": 4, "AUTO": 10, "GUIDED": 15, "RTL": 11}
PX4_AUTO, PX4_MISSION, PX4_LOITER = 4, 4, 3


def offset(north_m: float, east_m: float) -> tuple[int, int]:
    """degE7 of the point north_m / east_m from HOME."""
    lat = HOME[0] + north_m / M_PER_DEG_LAT
    lon = HOME[1] + east_m / (M_PER_DEG_LAT * math.cos(math.radians(HOME[0])))
    return round(lat * 1e7), round(lon * 1e7)


TASK = offset(-TASK_SOUTH_M, 0.0)
RETASK = offset(0.0, 300.0)  # the second task of a re-tasking (--retask): 300 m east of home
HOME_E7 = offset(0.0, 0.0)


def it(cmd: int, *, p: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
       at: tuple[int, int] = (0, 0), z: float = 0.0, frame: int = FRAME_REL) -> tuple[Any, ...]:
    return (frame, cmd, *p, at[0], at[1], z)


def ap_home() -> tuple[Any, ...]:
    return it(WAYPOINT, at=HOME_E7, z=0.0, frame=FRAME_GLOBAL)


APPROACH = offset(400.0, 0.0)  # landing approach: from the north, down to home
# gcs-alloc's own PX4 fixed-wing shape (gcs_alloc/mission/planner.py, _px4_landing): the task
# ~400 m away, the approach on the line from home toward the task at alt / tan(4 deg)
TASK_FAR_M = 400.0
TASK_FAR = offset(-TASK_FAR_M, 0.0)
GCS_ALLOC_APPROACH_M = CRUISE_ALT_M / math.tan(math.radians(4.0))  # 715 m for 50 m
APPROACH_TASK_SIDE = offset(-GCS_ALLOC_APPROACH_M, 0.0)
#: Candidate shapes per vehicle (name -> items). ArduPilot: seq 0 is home.
SHAPES: dict[str, dict[str, list[tuple[Any, ...]]]] = {
    "arduplane": {
        # radius 150 m, not plane.parm's WP_LOITER_RAD 80: which item's radius is flown
        "loiter-unlim": [ap_home(), it(TAKEOFF, p=(15, 0, 0, 0), z=CRUISE_ALT_M),
                         it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                         it(LOITER_TIME, p=(30, 0, 150, 1), at=TASK, z=CRUISE_ALT_M),
                         it(LOITER_UNLIM, p=(0, 0, 150, 0), at=TASK, z=CRUISE_ALT_M)],
        "rtl-end": [ap_home(), it(TAKEOFF, p=(15, 0, 0, 0), z=CRUISE_ALT_M),
                    it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                    it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M), it(RTL)],
        "land-end": [ap_home(), it(TAKEOFF, p=(15, 0, 0, 0), z=CRUISE_ALT_M),
                     it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                     it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                     it(DO_LAND_START, frame=FRAME_MISSION), it(WAYPOINT, at=APPROACH, z=30.0),
                     it(LAND, at=HOME_E7, z=0.0)],
        "odd-params": [ap_home(), it(TAKEOFF, p=(15, 0, 0, math.nan), z=CRUISE_ALT_M),
                       it(WAYPOINT, p=(5, 20, 30, math.nan), at=TASK, z=CRUISE_ALT_M),
                       it(LOITER_TIME, p=(30, 0, -80, math.nan), at=TASK, z=CRUISE_ALT_M),
                       it(LOITER_UNLIM, p=(0, 0, -80, math.nan), at=TASK, z=CRUISE_ALT_M)],
        "no-takeoff": [ap_home(), it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                       it(LOITER_UNLIM, p=(0, 0, 80, 0), at=TASK, z=CRUISE_ALT_M)],
    },
    "rover": {
        "wp-only": [ap_home(), it(WAYPOINT, p=(5, 0, 0, 0), at=TASK, z=0.0)],
        "loiter-unlim": [ap_home(), it(WAYPOINT, p=(5, 0, 0, 0), at=TASK, z=0.0),
                         it(LOITER_UNLIM, p=(0, 0, 10, 0), at=TASK, z=0.0)],
        "rtl-end": [ap_home(), it(WAYPOINT, at=TASK, z=0.0), it(RTL)],
        "with-takeoff": [ap_home(), it(TAKEOFF, p=(15, 0, 0, 0), z=10.0),
                         it(WAYPOINT, at=TASK, z=0.0),
                         it(LOITER_UNLIM, p=(0, 0, 10, 0), at=TASK, z=0.0)],
        "loiter-time": [ap_home(), it(WAYPOINT, p=(0, 2, 0, 0), at=TASK, z=0.0),
                        it(LOITER_TIME, p=(20, 0, 10, 0), at=TASK, z=0.0)],
    },
    "px4-fw": {
        "loiter-unlim": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                         it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                         it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                         it(LOITER_UNLIM, p=(0, 0, 80, math.nan), at=TASK, z=CRUISE_ALT_M)],
        "land-end": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                     it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                     it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                     it(DO_LAND_START, frame=FRAME_MISSION),
                     it(WAYPOINT, at=APPROACH, z=30.0), it(LAND, at=HOME_E7, z=0.0)],
        "land-start-global": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                              it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                              it(DO_LAND_START, at=APPROACH, frame=FRAME_REL),
                              it(WAYPOINT, at=APPROACH, z=30.0), it(LAND, at=HOME_E7, z=0.0)],
        "land-loiter-to-alt": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                               it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                               it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                               it(DO_LAND_START, frame=FRAME_MISSION),
                               it(LOITER_TO_ALT, p=(1, 80, 0, 0), at=APPROACH, z=30.0),
                               it(LAND, at=HOME_E7, z=0.0)],
        "rtl-end": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                    it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                    it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                    it(RTL, frame=FRAME_MISSION)],
        "rtl-end-global-frame": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                                 it(WAYPOINT, at=TASK, z=CRUISE_ALT_M), it(RTL)],
        "takeoff-no-position": [it(TAKEOFF, p=(15, 0, 0, math.nan), z=CRUISE_ALT_M),
                                it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                                it(DO_LAND_START, frame=FRAME_MISSION),
                                it(WAYPOINT, at=APPROACH, z=30.0), it(LAND, at=HOME_E7, z=0.0)],
        "steep-land": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=CRUISE_ALT_M),
                       it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                       it(DO_LAND_START, frame=FRAME_MISSION),
                       it(WAYPOINT, at=offset(100, 0), z=30.0), it(LAND, at=HOME_E7, z=0.0)],
        "vtol-items": [it(VTOL_TAKEOFF, at=offset(200, 0), z=CRUISE_ALT_M),
                       it(WAYPOINT, at=TASK, z=CRUISE_ALT_M), it(VTOL_LAND, at=HOME_E7, z=0.0)],
        # what gcs-alloc plans now: take-off at the start position (param1 0), the task, an
        # open-ended loiter there (radius 0 = NAV_LOITER_RAD), the landing from the task's side
        "gcs-alloc": [it(TAKEOFF, p=(0, 0, 0, math.nan), at=HOME_E7, z=CRUISE_ALT_M),
                      it(WAYPOINT, at=TASK_FAR, z=CRUISE_ALT_M),
                      it(LOITER_UNLIM, p=(0, 0, 0, math.nan), at=TASK_FAR, z=CRUISE_ALT_M),
                      it(DO_LAND_START, frame=FRAME_MISSION),
                      it(WAYPOINT, p=(0, 0, 0, math.nan), at=APPROACH_TASK_SIDE, z=CRUISE_ALT_M),
                      it(LAND, p=(0, 0, 0, math.nan), at=HOME_E7, z=0.0)],
        "takeoff-too-low": [it(TAKEOFF, p=(15, 0, 0, math.nan), at=offset(200, 0), z=-5.0),
                            it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                            it(DO_LAND_START, frame=FRAME_MISSION),
                            it(WAYPOINT, at=APPROACH, z=30.0), it(LAND, at=HOME_E7, z=0.0)],
    },
    "px4-vtol": {
        "vtol-land": [it(VTOL_TAKEOFF, p=(0, 0, 0, math.nan), at=offset(-100, 0), z=CRUISE_ALT_M),
                      it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                      it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                      it(VTOL_LAND, p=(0, 0, 0, math.nan), at=HOME_E7, z=0.0)],
        "loiter-unlim": [it(VTOL_TAKEOFF, p=(0, 0, 0, math.nan), at=offset(-100, 0), z=CRUISE_ALT_M),
                         it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                         it(LOITER_UNLIM, p=(0, 0, 80, math.nan), at=TASK, z=CRUISE_ALT_M)],
        "mc-takeoff-transition": [it(TAKEOFF, p=(0, 0, 0, math.nan), z=CRUISE_ALT_M),
                                  it(DO_VTOL_TRANSITION, p=(4, 0, 0, 0), frame=FRAME_MISSION),
                                  it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                                  it(LOITER_TIME, p=(30, 0, 80, 1), at=TASK, z=CRUISE_ALT_M),
                                  it(DO_VTOL_TRANSITION, p=(3, 0, 0, 0), frame=FRAME_MISSION),
                                  it(LAND, at=HOME_E7, z=0.0)],
        "no-takeoff": [it(WAYPOINT, at=TASK, z=CRUISE_ALT_M), it(VTOL_LAND, at=HOME_E7, z=0.0)],
        # what gcs-alloc plans for a VTOL: VTOL take-off at the start position, task, open loiter,
        # VTOL_LAND at home
        "gcs-alloc": [it(VTOL_TAKEOFF, p=(0, 0, 0, math.nan), at=HOME_E7, z=CRUISE_ALT_M),
                      it(WAYPOINT, at=TASK_FAR, z=CRUISE_ALT_M),
                      it(LOITER_UNLIM, p=(0, 0, 0, math.nan), at=TASK_FAR, z=CRUISE_ALT_M),
                      it(VTOL_LAND, p=(0, 0, 0, math.nan), at=HOME_E7, z=0.0)],
    },
    "px4-quad": {
        "wp-rtl": [it(TAKEOFF, p=(0, 0, 0, math.nan), at=HOME_E7, z=CRUISE_ALT_M),
                   it(WAYPOINT, at=TASK, z=CRUISE_ALT_M),
                   it(LOITER_TIME, p=(10, 0, 0, math.nan), at=TASK, z=CRUISE_ALT_M),
                   it(RTL, frame=FRAME_MISSION)],
    },
}


def gcs_alloc_vtol(end_action: str, loiter_time_s: float = 60.0,
                   route: tuple[tuple[int, int], ...] = (TASK,)) -> list[tuple[Any, ...]]:
    """What gcs_alloc's planner uploads to an ArduPilot VTOL (home, take-off at home, each task
    of ``route`` (default TASK) with its hold for ``loiter_time_s``, ``end_action``), as probe
    items (the planner of the checkout this runs from)."""
    sys.path.insert(0, str(REPO))
    from gcs_alloc.mission.planner import EndAction, GeoPoint, MissionTemplate, plan_route_mission
    from gcs_alloc.vehicle_types import VehicleType

    at = GeoPoint(lat_deg=HOME[0], lon_deg=HOME[1])
    plan = plan_route_mission(
        route=[(f"T{k + 1}", GeoPoint(lat_deg=t[0] * 1e-7, lon_deg=t[1] * 1e-7,
                                      alt_rel_m=CRUISE_ALT_M)) for k, t in enumerate(route)],
        start=at, home=at, home_alt_amsl_m=HOME[2], autopilot=3, vehicle_type=VehicleType.VTOL,
        template=MissionTemplate(takeoff_alt_rel_m=CRUISE_ALT_M, loiter_time_s=loiter_time_s,
                                 end_action=EndAction(end_action)))
    return [(int(i.frame), int(i.command), i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z)
            for i in plan.items]


def _hover_at(task: tuple[int, int]) -> list[tuple[Any, ...]]:
    """A QuadPlane's way to hover 30 s at ``task``: home, a VTOL take-off, the task's waypoint,
    DO_VTOL_TRANSITION to VTOL flight (MC, 3), NAV_LOITER_TIME."""
    return [ap_home(), it(VTOL_TAKEOFF, p=(0, 0, 0, math.nan), z=CRUISE_ALT_M),
            it(WAYPOINT, p=(0, 2, 0, math.nan), at=task, z=CRUISE_ALT_M),
            it(DO_VTOL_TRANSITION, p=(3, 0, 0, 0), frame=FRAME_MISSION),
            it(LOITER_TIME, p=(30, 0, 0, 0), at=task, z=CRUISE_ALT_M)]


# the QuadPlane (ArduPlane --model quadplane): gcs-alloc's own VTOL shapes, from its planner, and
# the candidates for hovering at the task (ArduPlane flies a NAV_LOITER_* in VTOL only when
# auto_state.vtol_mode is set by a DO_VTOL_TRANSITION(MC), or with Q_GUIDED_MODE 1:
# QuadPlane::in_vtol_auto, Plane::update_loiter_update_nav)
SHAPES["quadplane"] = {
    # (recorded with the planner of 0055369, before the QuadPlane's hover: LOITER_TIME circling)
    "gcs-alloc-land": gcs_alloc_vtol("land"),
    # the planner since: DO_VTOL_TRANSITION to VTOL flight after the task's waypoint, the hold
    # hovering, back to forward flight before the next leg
    "gcs-alloc-hold": gcs_alloc_vtol("hold"),
    "gcs-alloc-route": gcs_alloc_vtol("hold", 30.0, (TASK, RETASK)),
    "hover-land": [*_hover_at(TASK), it(VTOL_LAND, p=(0, 0, 0, math.nan), at=TASK, z=0.0)],
    "hover-hold": [*_hover_at(TASK),
                   it(LOITER_UNLIM, p=(0, 0, 0, math.nan), at=TASK, z=CRUISE_ALT_M)],
    # slowing down before the task: forward flight to an approach point 200 m short of it (on
    # the line home -> task), VTOL flight from there (DO_VTOL_TRANSITION MC), the hold at the task
    "approach-hover": [ap_home(), it(VTOL_TAKEOFF, p=(0, 0, 0, math.nan), z=CRUISE_ALT_M),
                       it(WAYPOINT, p=(0, 2, 0, math.nan), at=offset(-TASK_SOUTH_M + 200.0, 0.0),
                          z=CRUISE_ALT_M),
                       it(DO_VTOL_TRANSITION, p=(3, 0, 0, 0), frame=FRAME_MISSION),
                       it(LOITER_TIME, p=(30, 0, 0, 0), at=TASK, z=CRUISE_ALT_M),
                       it(VTOL_LAND, p=(0, 0, 0, math.nan), at=TASK, z=0.0)],
    # a route: hover at the first task, back to forward flight (DO_VTOL_TRANSITION FW) to the next
    "hover-route": [*_hover_at(TASK),
                    it(DO_VTOL_TRANSITION, p=(4, 0, 0, 0), frame=FRAME_MISSION),
                    it(WAYPOINT, p=(0, 2, 0, math.nan), at=RETASK, z=CRUISE_ALT_M),
                    it(VTOL_LAND, p=(0, 0, 0, math.nan), at=RETASK, z=0.0)],
}

#: Shapes whose task is not TASK (350 m south): the task position the figures are measured from.
SHAPE_TASK = {"gcs-alloc": TASK_FAR}

#: The shape each flight flies, and the seq of its task waypoint.
FLIGHT = {"arduplane": ("land-end", 2), "quadplane": ("gcs-alloc-land", 2), "rover": ("with-takeoff", 2),
          "px4-fw": ("land-end", 1), "px4-vtol": ("vtol-land", 1), "px4-quad": ("wp-rtl", 1)}
#: Telemetry kept in a transcript (seconds between samples): a flight's track at 2 s (5 s in a
#: missions run), the rest sparser than record.py's 5 s, so that a file stays under 200 kB.
FLIGHT_PERIODS_S = {"GLOBAL_POSITION_INT": 2.0, "ODOMETRY": 20.0, "ESTIMATOR_STATUS": 10.0,
                    "SYS_STATUS": 10.0, "HOME_POSITION": 30.0, "GPS_RAW_INT": 10.0,
                    "EXTENDED_SYS_STATE": 10.0, "MISSION_CURRENT": 10.0}
FLIGHT_LONG_LOITER_S = 60.0  # the LOITER_TIME of a flight (enough laps to measure a radius)


# ----------------------------------------------------------------------------- helpers

def encode(s: Session, items: list[tuple[Any, ...]]) -> list[Any]:
    out = []
    for seq, (frame, cmd, p1, p2, p3, p4, x, y, z) in enumerate(items):
        out.append(s.conn.mav.mission_item_int_encode(
            s.sysid, 1, seq, frame, cmd, 1 if seq == 0 else 0, 1, p1, p2, p3, p4, x, y, z, 0))
    return out


def _f(v: Any) -> Any:
    return "NaN" if isinstance(v, float) and math.isnan(v) else v


def compare(sent: list[Any], got: list[Any]) -> list[dict[str, Any]]:
    """Per item: the fields whose stored value differs from the sent one (x/y: by > 1 degE7)."""
    rows = []
    for k in range(max(len(sent), len(got))):
        a = sent[k] if k < len(sent) else None
        b = got[k] if k < len(got) else None
        row: dict[str, Any] = {"seq": k, "command": getattr(a or b, "command", None)}
        if a is None or b is None:
            row["missing"] = "stored" if b is None else "sent"
            rows.append(row)
            continue
        diffs = {}
        for name in ("frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z",
                     "autocontinue"):
            va, vb = getattr(a, name), getattr(b, name)
            same = (va == vb or (isinstance(va, float) and isinstance(vb, float)
                                 and (math.isnan(va) and math.isnan(vb) or abs(va - vb) < 1e-3)))
            if name in ("x", "y") and abs(int(va) - int(vb)) <= 1:
                same = True
            if not same:
                diffs[name] = {"sent": _f(va), "stored": _f(vb)}
        row["changed"] = diffs
        rows.append(row)
    return rows


def texts_since(s: Session, t0: float) -> list[str]:
    out = []
    for m in s.messages:
        if m["from"] == "vehicle" and m["type"] == "STATUSTEXT" and m["t_s"] >= t0:
            out.append(f'{m["t_s"]:.1f} s sev {m["fields"]["severity"]}: {m["fields"]["text"].rstrip()}')
    return out


def shell_text_since(s: Session, t0: float) -> str:
    """PX4 MAVLink shell output (SERIAL_CONTROL replies) received since t0."""
    out = bytearray()
    for m in s.messages:
        if m["from"] == "vehicle" and m["type"] == "SERIAL_CONTROL" and m["t_s"] >= t0:
            f = m["fields"]
            out += bytes(f["data"][: f["count"]])
    return out.decode("utf-8", "replace")


def px4_mission_valid(s: Session) -> dict[str, Any]:
    """navigator's verdict on the stored mission: ``listener mission_result`` in the shell."""
    t0 = s.t()
    s.shell("listener mission_result", wait_s=2.0)
    text = shell_text_since(s, t0)
    fields = {}
    for line in text.splitlines():
        line = line.strip()
        for key in ("valid", "warning", "seq_total", "finished", "failure"):
            if line.startswith(key + ":"):
                fields[key] = line.split(":", 1)[1].strip()
    return fields


def request_streams(s: Session, autopilot: str, hz: float = 4.0) -> dict[int, int | None]:
    """SET_MESSAGE_INTERVAL for the position/covariance messages; the ACK result of each."""
    results: dict[int, int | None] = {}
    rates = {33: hz, 24: 1, 1: 1, 42: 2, 62: 1, 230: 1, 331: 1, 63: 1, 193: 1, 245: 1, 242: 0.2}
    for msg_id, rate in rates.items():
        if autopilot == "px4" and msg_id in (33, 1):
            continue  # sent already at a high rate on the onboard link
        ack = s.command(SET_INTERVAL, msg_id, 1e6 / rate, wait_s=1.0)
        results[msg_id] = None if ack is None else int(ack.result)
    return results


def boot_facts(s: Session, t_launch_first_hb: float | None) -> dict[str, Any]:
    """What came in: HEARTBEATs, the kinds and the first time of each, first position."""
    kinds: dict[str, float] = {}
    first_pos = None
    hb: dict[str, Any] = {}
    modes: list[int] = []
    for m in s.messages:
        if m["from"] != "vehicle":
            continue
        kinds.setdefault(m["type"], m["t_s"])
        f = m["fields"]
        if m["type"] == "HEARTBEAT":
            hb = {"type": f["type"], "autopilot": f["autopilot"]}
            if f["custom_mode"] not in modes:
                modes.append(f["custom_mode"])
        if m["type"] == "GLOBAL_POSITION_INT" and first_pos is None and (f["lat"] or f["lon"]):
            first_pos = m["t_s"]
    gps = [m["fields"] for m in s.messages if m["type"] == "GPS_RAW_INT" and m["fields"]["fix_type"] >= 3]
    est = [m["fields"] for m in s.messages if m["type"] == "ESTIMATOR_STATUS"]
    odo = [m["fields"] for m in s.messages if m["type"] == "ODOMETRY"]
    return {
        "heartbeat": hb, "custom_modes_seen": modes,
        "first_seen_s": dict(sorted(kinds.items(), key=lambda kv: kv[1])),
        "first_position_s": first_pos,
        "gps_raw_int_last": ({k: gps[-1][k] for k in ("fix_type", "eph", "epv", "h_acc", "v_acc")}
                             if gps else None),
        "estimator_status_last_pos_horiz_accuracy_m": est[-1]["pos_horiz_accuracy"] if est else None,
        "odometry_last_pose_cov_diag": ([odo[-1]["pose_covariance"][i] for i in (0, 6, 11)]
                                        if odo else None),
    }


def wait_ready(s: Session, autopilot: str, timeout_s: float = 120.0) -> float | None:
    ok = s.wait_ready(autopilot, timeout_s)
    return round(s.t(), 1) if ok else None


def set_mode(s: Session, vehicle: str, mode: str) -> Any:
    if vehicle.startswith("px4-"):
        sub = {"MISSION": PX4_MISSION, "LOITER": PX4_LOITER}[mode]
        return s.command(DO_SET_MODE, 1, PX4_AUTO, sub)
    modes = ROVER_MODES if vehicle == "rover" else PLANE_MODES
    return s.command(DO_SET_MODE, 1, modes[mode])


def ack_of(s: Session, name: str, ack: Any, t0: float, log: list[dict[str, Any]]) -> int | None:
    result = None if ack is None else int(ack.result)
    s.pump(1.0)
    log.append({"t_s": round(t0, 1), "step": name, "result": result, "texts": texts_since(s, t0)})
    return result


def command_logged(s: Session, log: list[dict[str, Any]], name: str, cmd: int, *params: float) -> int | None:
    t0 = s.t()
    return ack_of(s, name, s.command(cmd, *params), t0, log)


# ----------------------------------------------------------------------------- geometry

def _ne(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """metres north/east of HOME."""
    n = (lat_e7 * 1e-7 - HOME[0]) * M_PER_DEG_LAT
    e = (lon_e7 * 1e-7 - HOME[1]) * M_PER_DEG_LAT * math.cos(math.radians(HOME[0]))
    return n, e


def fit_circle(pts: list[tuple[float, float]]) -> tuple[float, float, float] | None:
    """Least-squares (Kasa) circle (centre n, centre e, radius) through points; None if < 8."""
    if len(pts) < 8:
        return None
    import numpy as np

    a = np.array([[2 * n, 2 * e, 1.0] for n, e in pts])
    b = np.array([n * n + e * e for n, e in pts])
    (cn, ce, c), *_ = np.linalg.lstsq(a, b, rcond=None)
    r2 = c + cn * cn + ce * ce
    return (float(cn), float(ce), float(math.sqrt(r2))) if r2 > 0 else None


def flight_figures(s: Session, t_start: float, task_seq: int, takeoff_alt_m: float,
                   task: tuple[int, int] = TASK) -> dict[str, Any]:
    pos = [(m["t_s"], m["fields"]) for m in s.messages
           if m["type"] == "GLOBAL_POSITION_INT" and m["t_s"] >= t_start and m["fields"]["lat"]]
    reached: dict[int, float] = {}
    for m in s.messages:
        if m["type"] == "MISSION_ITEM_REACHED" and m["t_s"] >= t_start:
            reached.setdefault(m["fields"]["seq"], m["t_s"])
    current: list[tuple[float, int]] = []
    for m in s.messages:
        if (m["type"] == "MISSION_CURRENT" and m["t_s"] >= t_start
                and (not current or current[-1][1] != m["fields"]["seq"])):
            current.append((m["t_s"], m["fields"]["seq"]))
    out: dict[str, Any] = {"start_t_s": round(t_start, 1),
                           "item_reached_s_after_start": {k: round(v - t_start, 1) for k, v in sorted(reached.items())},
                           "mission_current_changes": [(round(t - t_start, 1), q) for t, q in current]}
    if not pos:
        return out
    track = [(t, *_ne(f["lat"], f["lon"]), f["relative_alt"] / 1000.0,
              math.hypot(f["vx"], f["vy"]) / 100.0) for t, f in pos]
    # movement starts
    moving = next((p for p in track if p[4] > 1.0), None)
    out["first_moving_s_after_start"] = round(moving[0] - t_start, 1) if moving else None
    climbed = next((p for p in track if p[3] >= 0.9 * takeoff_alt_m), None) if takeoff_alt_m > 0 else None
    if climbed is not None:
        out["reached_90pct_takeoff_alt"] = {"s_after_start": round(climbed[0] - t_start, 1),
                                            "ground_distance_from_home_m": round(math.hypot(climbed[1], climbed[2]), 1),
                                            "north_m": round(climbed[1], 1), "east_m": round(climbed[2], 1)}
    tn, te = _ne(*task)
    dist_task = [(p[0], math.hypot(p[1] - tn, p[2] - te)) for p in track]
    close = next((t for t, d in dist_task if d < 100.0), None)
    out["within_100m_of_task_s_after_start"] = round(close - t_start, 1) if close else None
    out["closest_to_task_m"] = round(min(d for _, d in dist_task), 1)
    out["max_alt_rel_m"] = round(max(p[3] for p in track), 1)
    # cruise speed: between 90 % takeoff altitude (or moving) and 100 m from the task
    t_a = climbed[0] if climbed else (moving[0] if moving else t_start)
    t_b = close or track[-1][0]
    speeds = sorted(p[4] for p in track if t_a <= p[0] <= t_b)
    if speeds:
        out["ground_speed_m_s_to_task"] = {"median": round(speeds[len(speeds) // 2], 1),
                                           "max": round(speeds[-1], 1)}
    # the turn back: points between take-off and the task where the course is 30..150 deg off north
    turn = []
    for (t, n, e, _alt, v), f in zip(track, (f for _, f in pos)):
        if t_a <= t <= t_b and v > 0.5:
            course = math.degrees(math.atan2(f["vy"], f["vx"])) % 360.0
            off = min(abs(course - 0.0), 360.0 - abs(course - 0.0))
            if 30.0 <= off <= 150.0:
                turn.append((n, e))
    c = fit_circle(turn)
    out["turn_back"] = ({"points": len(turn), "fitted_radius_m": round(c[2], 1),
                         "centre_north_m": round(c[0], 1), "centre_east_m": round(c[1], 1)}
                        if c else {"points": len(turn)})
    # around the task: from reaching it until the next item after the loiter starts
    loiter_seq = task_seq + 1
    t_l0 = reached.get(task_seq)
    t_l1 = reached.get(loiter_seq) or next((t for t, q in current if q > loiter_seq), None) or track[-1][0]
    if t_l0:
        pts = [(n, e) for t, n, e, _a, _v in track if t_l0 + 5.0 <= t <= t_l1]
        c = fit_circle(pts)
        dists = sorted(math.hypot(n - tn, e - te) for n, e in pts)
        out["around_task"] = {
            "from_s_after_start": round(t_l0 + 5.0 - t_start, 1), "to_s_after_start": round(t_l1 - t_start, 1),
            "points": len(pts),
            "distance_to_task_m": ({"median": round(dists[len(dists) // 2], 1), "min": round(dists[0], 1),
                                    "max": round(dists[-1], 1)} if dists else None),
            "fitted_circle": ({"radius_m": round(c[2], 1), "centre_offset_from_task_m":
                               round(math.hypot(c[0] - tn, c[1] - te), 1)} if c else None),
        }
    # every MISSION_CURRENT segment of 20 s or more from the task on: the circle flown in it
    segs = []
    bounds = current + [(track[-1][0], -1)]
    for (ta, q), (tb, _q) in itertools.pairwise(bounds):
        if q < task_seq or tb - ta < 20.0:
            continue
        pts = [(n, e) for t, n, e, _a, _v in track if ta + 5.0 <= t <= tb]
        c = fit_circle(pts)
        dists = sorted(math.hypot(n - tn, e - te) for n, e in pts)
        segs.append({"seq": q, "from_s_after_start": round(ta - t_start, 1), "to_s_after_start": round(tb - t_start, 1),
                     "median_distance_to_task_m": round(dists[len(dists) // 2], 1) if dists else None,
                     "fitted_radius_m": round(c[2], 1) if c else None,
                     "centre_offset_from_task_m": round(math.hypot(c[0] - tn, c[1] - te), 1) if c else None})
    out["segments_from_task"] = segs
    land = [p for p in track if p[0] > (t_l1 or 0)]
    if land:
        out["last_position"] = {"s_after_start": round(land[-1][0] - t_start, 1), "north_m": round(land[-1][1], 1),
                                "east_m": round(land[-1][2], 1), "alt_rel_m": round(land[-1][3], 1),
                                "ground_speed_m_s": round(land[-1][4], 1)}
    return out


# ----------------------------------------------------------------------------- scenarios

def scenario_missions(s: Session, vehicle: str, autopilot: str,
                      shape: str | None = None) -> tuple[str, dict[str, Any]]:
    """Every shape of SHAPES[vehicle] (``shape`` is unused: all are tried)."""
    s.wait_heartbeat()
    s.pump(1.0)
    intervals = request_streams(s, autopilot)
    ready = wait_ready(s, autopilot)
    s.pump(90.0, lambda m: m.get_type() == "HOME_POSITION")
    s.pump(5.0)
    if autopilot == "px4":
        t0 = s.t()
        s.shell("param show MIS_TKO_LAND_REQ", wait_s=1.5)
        s.shell("param show MIS_TAKEOFF_ALT", wait_s=1.5)
        s.shell("param show FW_LND_ANG", wait_s=1.5)
        s.shell("param show NAV_LOITER_RAD", wait_s=1.5)
        params_text = shell_text_since(s, t0)
    else:
        params_text = None
    summary: dict[str, Any] = {"set_message_interval_results": intervals, "ready_s": ready,
                               "px4_params_shell": params_text,
                               "boot": boot_facts(s, None), "shapes": {}}
    for name, items in SHAPES[vehicle].items():
        t0 = s.t()
        sent = encode(s, items)
        result = s.upload(sent)
        s.pump(4.0)  # PX4 checks a new mission asynchronously; its verdict comes as STATUSTEXT
        mc = s.last.get("MISSION_CURRENT")
        verdict = px4_mission_valid(s) if autopilot == "px4" else None
        got = s.download()
        summary["shapes"][name] = {
            "t_s": round(t0, 1), "mission_ack": result, "texts": texts_since(s, t0),
            "px4_mission_result": verdict,
            "mission_current_after": (None if mc is None else {k: getattr(mc, k, None) for k in (
                "seq", "total", "mission_state", "mission_mode")}),
            "stored_count": len(got), "sent_count": len(sent), "items": compare(sent, got)}
        print(f"  {name}: ACK {result}, {len(got)} stored, verdict {verdict}; texts {texts_since(s, t0)}", flush=True)
    return (f"{vehicle}: boot, streams requested, ready, then each candidate shape "
            f"({', '.join(SHAPES[vehicle])}) uploaded and read back (task {TASK_SOUTH_M:.0f} m south of home)."), summary


def retask(s: Session, vehicle: str, items: list[tuple[Any, ...]], task_seq: int,
           log: list[dict[str, Any]]) -> dict[str, Any]:
    """In flight at the open end: the same shape to RETASK uploaded, then the task item made
    current (MAV_CMD_DO_SET_MISSION_CURRENT, what gcs_alloc's start does for an armed ArduPilot
    in AUTO); the time to reach the new task and the circle flown there."""
    moved = [(fr, c, p1, p2, p3, p4, *(RETASK if (x, y) == TASK else (x, y)), z)
             for fr, c, p1, p2, p3, p4, x, y, z in items]
    t0 = s.t()
    result = s.upload(encode(s, moved))
    s.pump(1.0)
    log.append({"t_s": round(t0, 1), "step": "re-task upload (in flight)", "result": result,
                "texts": texts_since(s, t0)})
    mc = s.last.get("MISSION_CURRENT")
    log[-1]["mission_current_after_upload"] = None if mc is None else int(mc.seq)
    t1 = s.t()
    command_logged(s, log, f"DO_SET_MISSION_CURRENT {task_seq}", SET_CURRENT, task_seq)
    s.pump(150.0, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == task_seq
           and s.t() > t1 + 1.0)
    s.pump(30.0 if vehicle == "rover" else 90.0)
    return flight_figures(s, t1, task_seq, 0.0, task=RETASK)


def scenario_flight(s: Session, vehicle: str, autopilot: str, shape: str | None = None,
                    do_retask: bool = False, rtl_after_s: float | None = None,
                    release_mode: str | None = None,
                    release_seq: int | None = None) -> tuple[str, dict[str, Any]]:
    default_shape, task_seq = FLIGHT[vehicle]
    shape = shape or default_shape
    items = list(SHAPES[vehicle][shape])
    items = [(fr, c, FLIGHT_LONG_LOITER_S if c == LOITER_TIME else p1, p2, p3, p4, x, y, z)
             for fr, c, p1, p2, p3, p4, x, y, z in items]
    log: list[dict[str, Any]] = []
    s.wait_heartbeat()
    s.pump(1.0)
    request_streams(s, autopilot)
    sent = encode(s, items)
    t_up = s.t()
    up = s.upload(sent)
    log.append({"t_s": round(t_up, 1), "step": f"upload {shape}", "result": up, "texts": texts_since(s, t_up)})
    # refusals before ready
    s.pump(3.0)
    if autopilot == "ardupilot":
        command_logged(s, log, "arm (boot mode, early)", ARM, 1)
        set_mode(s, vehicle, "AUTO")
        command_logged(s, log, "arm in AUTO (early)", ARM, 1)
    else:
        command_logged(s, log, "MISSION_START (early)", MISSION_START, 0, 0)
    ready = wait_ready(s, autopilot)
    s.pump(90.0, lambda m: m.get_type() == "HOME_POSITION")
    s.pump(3.0)
    # re-upload once home is known (ArduPilot's seq 0) and read back
    t_up = s.t()
    up = s.upload(encode(s, items))
    s.pump(4.0)
    got = s.download()
    log.append({"t_s": round(t_up, 1), "step": f"upload {shape} (ready)", "result": up,
                "texts": texts_since(s, t_up), "stored": compare(sent, got)})
    t_start = None
    if autopilot == "ardupilot":
        # the daemon's sequence (gcs_alloc/mission/start.py): GUIDED, arm, MISSION_START
        command_logged(s, log, "set mode GUIDED", DO_SET_MODE, 1,
                       (ROVER_MODES if vehicle == "rover" else PLANE_MODES)["GUIDED"])
        for _ in range(15):
            s.pump(1.5)
            t0 = s.t()
            r = command_logged(s, log, "arm in GUIDED", ARM, 1)
            if r == 0:
                t_start = t0
                break
            if any("RTL_AUTOLAND" in text for text in log[-1]["texts"]) and vehicle == "arduplane":
                # ArduPlane refuses to arm with a DO_LAND_START while RTL_AUTOLAND is 0
                # (AP_Arming_Plane::mission_checks); 2 = RTL goes straight to the landing sequence
                t1 = s.t()
                echo = s.set_param("RTL_AUTOLAND", 2, int32=False)
                log.append({"t_s": round(t1, 1), "step": "PARAM_SET RTL_AUTOLAND 2",
                            "result": None if echo is None else echo.param_value, "texts": texts_since(s, t1)})
        if t_start is not None:
            command_logged(s, log, "MISSION_START", MISSION_START, 0, 0)
    else:
        for _ in range(15):
            t0 = s.t()
            r = command_logged(s, log, "MISSION_START (disarmed)", MISSION_START, 0, 0)
            if r == 0:
                t_start = t0
                break
            s.pump(2.0)
    summary: dict[str, Any] = {"shape": shape, "ready_s": ready, "start_log": log}
    if t_start is None:
        summary["flight"] = "not started"
        return f"{vehicle}: {shape} uploaded; the start was refused (see start_log).", summary
    last_seq = len(items) - 1
    ends_landed = items[-1][1] in (LAND, VTOL_LAND, RTL)
    budget = FLIGHT_LONG_LOITER_S + (420.0 if vehicle == "rover" else 300.0)

    at_last: list[float] = []

    def done(m: Any) -> bool:
        if m.get_type() == "HEARTBEAT" and ends_landed and s.t() - t_start > 60:
            return not m.base_mode & 128  # disarmed after landing
        if m.get_type() == "MISSION_CURRENT" and not ends_landed and m.seq == last_seq:
            at_last.append(s.t())  # the open end (LOITER_UNLIM, last waypoint): 90 s of it
            return at_last[-1] - at_last[0] > 90.0
        return False

    if rtl_after_s is not None:
        # an open-ended loiter at the task (seq task_seq + 1): rtl_after_s of it, then
        # MAV_CMD_NAV_RETURN_TO_LAUNCH, then wait for the landing (disarm)
        # (the open end's loiter: the last NAV_LOITER_UNLIM, else the item after the task's)
        loiter_seq = release_seq if release_seq is not None else max(
            (k for k, i in enumerate(items) if i[1] == LOITER_UNLIM), default=task_seq + 1)
        in_loiter: list[float] = []

        def loitered(m: Any) -> bool:
            if m.get_type() == "MISSION_CURRENT" and m.seq == loiter_seq:
                in_loiter.append(s.t())
                return in_loiter[-1] - in_loiter[0] >= rtl_after_s
            return m.get_type() == "HEARTBEAT" and not (m.base_mode & 128) and s.t() - t_start > 60

        s.pump(budget, loitered)
        summary["loiter_seen_s"] = (round(in_loiter[0] - t_start, 1), round(in_loiter[-1] - t_start, 1)) if in_loiter else None
        t_rtl = s.t()
        if release_mode is None:
            rtl = command_logged(s, log, "NAV_RETURN_TO_LAUNCH", RTL, 0)
        else:  # the daemon's release of an ArduPilot vehicle: DO_SET_MODE to the mode's number
            rtl = command_logged(s, log, f"set mode {release_mode}", DO_SET_MODE, 1,
                                 PLANE_MODES[release_mode])
        summary["rtl"] = {"t_s_after_start": round(t_rtl - t_start, 1), "ack": rtl}
        s.pump(420.0, lambda m: m.get_type() == "HEARTBEAT" and not (m.base_mode & 128))
        summary["rtl"]["texts"] = texts_since(s, t_rtl)
        disarm = next((m["t_s"] for m in s.messages if m["type"] == "HEARTBEAT" and m["t_s"] > t_rtl
                       and not (m["fields"]["base_mode"] & 128)), None)
        summary["rtl"]["disarmed_s_after_rtl"] = round(disarm - t_rtl, 1) if disarm else None
        summary["rtl"]["modes_after"] = sorted({m["fields"]["custom_mode"] for m in s.messages
                                                if m["type"] == "HEARTBEAT" and m["t_s"] > t_rtl})
    else:
        s.pump(budget, done)
    s.pump(3.0)
    if do_retask and not ends_landed and autopilot == "ardupilot":
        summary["retask"] = retask(s, vehicle, items, task_seq, log)
    hb = s.last.get("HEARTBEAT")
    summary["end_heartbeat"] = None if hb is None else {"custom_mode": hb.custom_mode, "armed": bool(hb.base_mode & 128),
                                                         "system_status": hb.system_status}
    takeoff_alt = next((z for fr, c, *_r, z in items if c in (TAKEOFF, VTOL_TAKEOFF)), 0.0)
    summary["figures"] = flight_figures(s, t_start, task_seq, takeoff_alt if vehicle != "rover" else 0.0,
                                        SHAPE_TASK.get(shape, TASK))
    summary["all_statustext"] = texts_since(s, 0.0)
    summary["all_command_ack"] = [{"t_s": m["t_s"], **m["fields"]} for m in s.messages
                                  if m["from"] == "vehicle" and m["type"] == "COMMAND_ACK"]
    summary["last_seq"] = last_seq
    summary["boot"] = boot_facts(s, None)
    task_m = -_ne(*SHAPE_TASK.get(shape, TASK))[0]
    release = "MAV_CMD_NAV_RETURN_TO_LAUNCH" if release_mode is None else f"DO_SET_MODE {release_mode}"
    end = (f"after {rtl_after_s:.0f} s in the loiter {release}, flown until disarmed"
           if rtl_after_s is not None else "flown to the end")
    return (f"{vehicle}: shape {shape} (task {task_m:.0f} m south of home, the vehicle facing north; "
            f"LOITER_TIME {FLIGHT_LONG_LOITER_S:.0f} s) uploaded at the first HEARTBEAT, start refusals "
            "probed before ready, uploaded again once home is set, started with the daemon's sequence, "
            f"{end}."), summary


# ----------------------------------------------------------------------------- main

def launcher(vehicle: str, instance: int, workdir: Path, sih_fw_fix: bool = False) -> Any:
    if vehicle in ("arduplane", "quadplane", "rover"):
        kind = {"arduplane": "plane", "quadplane": "quadplane", "rover": "rover"}[vehicle]
        return ArduPilotVehicleSitl(kind, instance,
                                    home=(*HOME, HOME_HDG), workdir=workdir,
                                    params={"LOG_BACKEND_TYPE": 0})
    airframe = {"px4-fw": "airplane", "px4-vtol": "xvert", "px4-quad": "quadx"}[vehicle]
    return Px4SihSitl(airframe, instance, home=HOME, workdir=workdir, sih_fw_fix=sih_fw_fix)


def firmware_of(vehicle: str, v: Any) -> str:
    if vehicle in ("arduplane", "quadplane", "rover"):
        src = Path(v.command[0]).resolve().parents[3]
        sub = "Rover" if vehicle == "rover" else "ArduPlane"
        ver = next((line.split('"')[1] for line in (src / sub / "version.h").read_text().splitlines()
                    if line.startswith("#define THISFIRMWARE")), "?")
        commit = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True,
                                text=True, check=False).stdout.strip()
        return f"{ver} SITL --model {v.model}, commit {commit}"
    if getattr(v, "sih_fw_fix", False):
        src = Path(v._build).parents[1]
        ver = subprocess.run(["git", "-C", str(src), "describe", "--tags", "--dirty"], check=False,
                             capture_output=True, text=True).stdout.strip()
        commit = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], check=False,
                                capture_output=True, text=True).stdout.strip()
        return (f"PX4 {ver} + scripts/sitl/px4-sih-fw-fix.patch (PR #24034's SIH fix) SIH {v.sim_model} "
                f"(airframe {v.autostart}), commit {commit}")
    env = record.REPO / ".sitl" / "px4.env"
    kv = dict(line.split("=", 1) for line in env.read_text().splitlines() if "=" in line and not line.startswith("#"))
    return f"PX4 {kv.get('PX4_VERSION', '?')} SIH {v.sim_model} (airframe {v.autostart}), commit {kv.get('PX4_COMMIT', '?')}"


def run(vehicle: str, scenario: str, instance: int, out_dir: Path, log_dir: Path | None = None,
        shape: str | None = None, do_retask: bool = False, sih_fw_fix: bool = False,
        rtl_after_s: float | None = None, release_mode: str | None = None,
        release_seq: int | None = None) -> Path:
    prefix, autopilot = VEHICLES[vehicle]
    if sih_fw_fix:
        prefix += "-fixed"
    name = f"{scenario}-{shape or FLIGHT[vehicle][0]}" if scenario == "flight" else scenario
    if scenario == "flight" and do_retask:
        name += "-retask"
    if scenario == "flight" and rtl_after_s is not None:
        name += "-rtl" if release_mode is None else f"-{release_mode.lower()}"
    if scenario not in ("missions", "flight"):
        raise ValueError(f"unknown scenario {scenario!r}")
    with tempfile.TemporaryDirectory(prefix="probe-types-") as tmp:
        v = launcher(vehicle, instance, Path(tmp), sih_fw_fix)
        from pymavlink import mavutil
        if autopilot == "px4":
            conn = mavutil.mavlink_connection(v.endpoint, source_system=record.GCS_SYSID,
                                              source_component=record.GCS_COMPID)
            t0 = time.monotonic()
            v.start()
        else:
            t0 = time.monotonic()
            v.start()
            conn = mavutil.mavlink_connection(v.endpoint, source_system=record.GCS_SYSID,
                                              source_component=record.GCS_COMPID)
        try:
            s = Session(conn, t0, v.sysid)
            if scenario == "flight":
                notes, summary = scenario_flight(s, vehicle, autopilot, shape, do_retask,
                                                rtl_after_s, release_mode, release_seq)
                if do_retask:
                    notes += (" Then, at the open end, the same shape to a task 300 m east of home "
                              "uploaded in flight and its task item made current "
                              "(DO_SET_MISSION_CURRENT).")
            else:
                notes, summary = scenario_missions(s, vehicle, autopilot)
            firmware = firmware_of(vehicle, v)
        finally:
            conn.close()
            v.stop()
            if log_dir is not None:  # the autopilot's console (PX4's PX4_WARN lines, ArduPilot's stdout)
                log_dir.mkdir(parents=True, exist_ok=True)
                shutil.copy(v.log_path, log_dir / f"{prefix}-{name}.log")
    periods = FLIGHT_PERIODS_S if scenario == "flight" else {**FLIGHT_PERIODS_S, "GLOBAL_POSITION_INT": 5.0}
    doc = {"firmware": firmware, "autopilot": autopilot,
           "recorded_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "scenario": f"{prefix}-{name}", "home": list(HOME), "gcs": [record.GCS_SYSID, record.GCS_COMPID],
           "notes": notes, "messages": thin(s.messages, periods)}
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{prefix}-{name}.json"
    path.write_text(json.dumps(doc, indent=0, separators=(",", ":")) + "\n")
    task = SHAPE_TASK.get(shape or FLIGHT[vehicle][0], TASK) if scenario == "flight" else TASK
    summary.update(firmware=firmware, transcript=path.name, task_north_m=round(_ne(*task)[0], 1))
    (out_dir / f"{prefix}-{name}.summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", choices=sorted(VEHICLES), action="append", required=True)
    p.add_argument("--scenario", choices=("missions", "flight"), action="append")
    p.add_argument("--instance", type=int, default=6)
    p.add_argument("--out", type=Path, default=OUT_DIR)
    p.add_argument("--log-dir", type=Path, help="copy the autopilot's console log here")
    p.add_argument("--shape", help="the flight's mission shape (a key of SHAPES[vehicle]; default FLIGHT[vehicle])")
    p.add_argument("--retask", action="store_true",
                   help="ArduPilot flight with an open end: re-task it in flight to a second task")
    p.add_argument("--sih-fw-fix", action="store_true",
                   help="PX4: the build with PR #24034's SIH fix (PX4_FW_BUILD); files named <prefix>-fixed-*")
    p.add_argument("--rtl-after-loiter", type=float, metavar="S",
                   help="flight: after S s in the loiter after the task, MAV_CMD_NAV_RETURN_TO_LAUNCH, "
                        "then wait for the landing")
    p.add_argument("--release-mode", choices=sorted(PLANE_MODES),
                   help="with --rtl-after-loiter: DO_SET_MODE to this ArduPlane mode instead "
                        "(the daemon's release; QLAND for a QuadPlane)")
    p.add_argument("--release-seq", type=int, metavar="SEQ",
                   help="with --rtl-after-loiter: count its seconds from MISSION_CURRENT SEQ "
                        "(default: the open end's NAV_LOITER_UNLIM)")
    args = p.parse_args(argv)
    for vehicle in args.vehicle:
        for scenario in args.scenario or ("missions", "flight"):
            print(f"== {vehicle} {scenario}", flush=True)
            path = run(vehicle, scenario, args.instance, args.out, args.log_dir, args.shape,
                       args.retask, args.sih_fw_fix, args.rtl_after_loiter, args.release_mode,
                       args.release_seq)
            print(f"{path} ({path.stat().st_size // 1024} KiB)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
