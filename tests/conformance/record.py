"""Record what a real autopilot (or, for development, the mock) answers a GCS: transcripts.

    python tests/conformance/record.py --autopilot ardupilot [--scenario boot ...] [--out DIR]
    python tests/conformance/record.py --autopilot px4 --scenario mission
    python tests/conformance/record.py --autopilot px4 --from-mock   # *-DEV-from-mock.json

Each scenario starts a fresh instance (instance 0: sysid 1; ArduCopter tcp:127.0.0.1:5760, PX4
udpin:127.0.0.1:14540; the launchers in tests/sitl/), talks to it as a pymavlink GCS (MAVLink 2,
system 250, component 190), and writes ``tests/data/transcripts/<autopilot>-<scenario>.json``:
every message the GCS sent, the vehicle's protocol replies (COMMAND_ACK, mission protocol,
STATUSTEXT, MISSION_ITEM_REACHED, ...) and a sample of its telemetry (:func:`thin`: the first few
of each kind, every change of what matters in it, and one per 5 s). ``t_s`` is seconds since the process was launched. NaN is written "NaN".

``--from-mock`` records the same scenarios against ``sitl_mock`` (firmware-like boot) over UDP and
names the files ``*-DEV-from-mock.json``: for developing the conformance test only, never as if
they were the firmware's.

Scenarios: boot, intervals, mission, arming, start, gps-outage, estimator-reset (see each
function's docstring; ``gps-outage`` is ``scenario_gps_outage``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import struct
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 extensions
from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "sitl"))  # the launchers import sitl_process flat

OUT_DIR = REPO / "tests" / "data" / "transcripts"
HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home; ArduCopter is given the same
GCS_SYSID, GCS_COMPID = 250, 190
SCENARIOS = ("boot", "intervals", "mission", "arming", "start", "gps-outage", "estimator-reset")

#: Telemetry kept as a sample (first SAMPLE_FIRST, then one per SAMPLE_PERIOD_S per type).
SAMPLED = frozenset({"GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "HEARTBEAT",
                     "EKF_STATUS_REPORT", "HOME_POSITION", "MISSION_CURRENT", "ODOMETRY",
                     "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE", "GPS_GLOBAL_ORIGIN"})
#: Replies always kept.
KEPT = frozenset({"SERIAL_CONTROL", "COMMAND_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                  "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ITEM_REACHED",
                  "STATUSTEXT", "AUTOPILOT_VERSION"})
SAMPLE_FIRST = 3
SAMPLE_PERIOD_S = 5.0
#: Scenarios that follow the estimate's uncertainty over time keep what carries it more often
#: (seconds between samples, per message kind; ESTIMATOR_STATUS comes at 1 Hz anyway).
FINE_PERIODS_S: dict[str, dict[str, float]] = {
    "gps-outage": {"ESTIMATOR_STATUS": 1.0, "EKF_STATUS_REPORT": 1.0, "GPS_RAW_INT": 2.0,
                   "GLOBAL_POSITION_INT": 2.0, "ODOMETRY": 3.0},
    "estimator-reset": {"ESTIMATOR_STATUS": 1.0, "GPS_RAW_INT": 2.0, "GLOBAL_POSITION_INT": 2.0,
                        "ODOMETRY": 3.0},
}

#: What of a telemetry message matters for the comparison: a sample is also kept whenever it
#: changes (fix, lat = 0, health bits, EKF flags, mode and state, mission item).
_SIGNATURE = {
    "GPS_RAW_INT": lambda f: (f["fix_type"], f["lat"] == 0, f["satellites_visible"]),
    "GLOBAL_POSITION_INT": lambda f: (f["lat"] == 0 and f["lon"] == 0,),
    "SYS_STATUS": lambda f: (f["onboard_control_sensors_present"],
                             f["onboard_control_sensors_health"]),
    "EKF_STATUS_REPORT": lambda f: (f["flags"],),
    "HEARTBEAT": lambda f: (f["base_mode"], f["custom_mode"], f["system_status"]),
    "MISSION_CURRENT": lambda f: (f["seq"], f.get("mission_state")),
    "EXTENDED_SYS_STATE": lambda f: (f["landed_state"],),
    "HOME_POSITION": lambda f: (f["latitude"], f["longitude"]),
    "ESTIMATOR_STATUS": lambda f: (f["flags"],),
    "ODOMETRY": lambda f: (f["reset_counter"],),
}


def thin(messages: list[dict[str, Any]],
         periods_s: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Keep every GCS message and reply; of telemetry the first SAMPLE_FIRST of each kind, every
    change of its signature, and one per SAMPLE_PERIOD_S (or ``periods_s[kind]``)."""
    periods_s = periods_s or {}
    out = []
    state: dict[str, tuple[int, float, Any]] = {}
    for m in messages:
        kind = m["type"]
        if m["from"] == "gcs" or kind not in SAMPLED:
            out.append(m)
            continue
        sig = _SIGNATURE.get(kind, lambda f: None)(m["fields"])
        n, last_t, last_sig = state.get(kind, (0, -1e9, object()))
        period = periods_s.get(kind, SAMPLE_PERIOD_S)
        if n < SAMPLE_FIRST or sig != last_sig or m["t_s"] - last_t >= period:
            out.append(m)
            state[kind] = (n + 1, m["t_s"], sig)
    return out

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
COPTER_GUIDED, COPTER_AUTO, COPTER_STABILIZE = 4, 3, 0
PX4_MAIN_AUTO, PX4_SUB_LOITER, PX4_SUB_MISSION = 4, 3, 4


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return "NaN" if math.isnan(v) else v
    if isinstance(v, (bytes, bytearray)):
        return v.decode("utf-8", "replace").rstrip("\x00")
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def fields_of(msg: Any) -> dict[str, Any]:
    d = msg.to_dict()
    d.pop("mavpackettype", None)
    return {k: _jsonable(v) for k, v in d.items()}


class Session:
    """A GCS talking to one vehicle, recording the exchange."""

    def __init__(self, conn: Any, t0: float, sysid: int) -> None:
        self.conn = conn
        self.t0 = t0
        self.sysid = sysid
        self.messages: list[dict[str, Any]] = []
        self._next_hb = 0.0
        self.last: dict[str, Any] = {}
        self.watched_params: set[str] = set()  # PARAM_VALUEs of these are kept

    def t(self) -> float:
        return time.monotonic() - self.t0

    def send(self, msg: Any) -> None:
        self.conn.mav.send(msg)
        self.messages.append({"t_s": round(self.t(), 3), "from": "gcs", "type": msg.get_type(),
                              "fields": fields_of(msg)})

    def _keep(self, msg: Any, t: float) -> bool:
        kind = msg.get_type()
        if kind in KEPT:
            return True
        if kind == "PARAM_VALUE":
            return str(msg.param_id).rstrip("\x00") in self.watched_params
        return kind in SAMPLED  # sampled by thin() when written

    def pump(self, duration_s: float, until: Callable[[Any], bool] | None = None) -> Any:
        """Receive for ``duration_s`` (GCS HEARTBEAT at 1 Hz); stop early when ``until(msg)``."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            if self.t() >= self._next_hb:
                self._next_hb = self.t() + 1.0
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, INVALID autopilot, ACTIVE
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != 1:
                continue
            t = self.t()
            self.last[msg.get_type()] = msg
            if self._keep(msg, t):
                self.messages.append({"t_s": round(t, 3), "from": "vehicle",
                                      "type": msg.get_type(), "fields": fields_of(msg)})
            if until is not None and until(msg):
                return msg
        return None

    # -- helpers -------------------------------------------------------------------------
    def command(self, cmd: int, *params: float, wait_s: float = 3.0) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.conn.mav.command_long_encode(self.sysid, 1, cmd, 0, *p))
        return self.pump(wait_s, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)

    def set_mode(self, autopilot: str, mode: str) -> Any:
        if autopilot == "ardupilot":
            number = {"GUIDED": COPTER_GUIDED, "AUTO": COPTER_AUTO, "STABILIZE": COPTER_STABILIZE}[mode]
            return self.command(MAV_CMD_DO_SET_MODE, 1, number)
        sub = {"LOITER": PX4_SUB_LOITER, "MISSION": PX4_SUB_MISSION}[mode]
        return self.command(MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_AUTO, sub)

    def set_param(self, name: str, value: float, *, int32: bool, wait_s: float = 3.0) -> Any:
        """PARAM_SET (an INT32 encoded bytewise, as PX4 wants it); returns the PARAM_VALUE echo."""
        self.watched_params.add(name)
        if int32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = mavutil.mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, ptype = float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        self.send(self.conn.mav.param_set_encode(self.sysid, 1, name.encode(), wire, ptype))
        return self.pump(wait_s, lambda m: m.get_type() == "PARAM_VALUE"
                         and str(m.param_id).rstrip("\x00") == name)

    def shell(self, line: str, wait_s: float = 2.0) -> None:
        """One line to PX4's MAVLink shell (SERIAL_CONTROL, device SHELL, RESPOND); its output
        comes back as SERIAL_CONTROL replies (kept)."""
        data = (line + "\n").encode()
        assert len(data) <= 70, line
        self.send(self.conn.mav.serial_control_encode(
            mavutil.mavlink.SERIAL_CONTROL_DEV_SHELL,
            mavutil.mavlink.SERIAL_CONTROL_FLAG_RESPOND | mavutil.mavlink.SERIAL_CONTROL_FLAG_EXCLUSIVE,
            0, 0, len(data), list(data) + [0] * (70 - len(data))))  # no target: broadcast
        self.pump(wait_s)

    def wait_heartbeat(self, timeout_s: float = 60.0) -> Any:
        return self.pump(timeout_s, lambda m: m.get_type() == "HEARTBEAT")

    def request_streams(self, autopilot: str) -> None:
        if autopilot == "ardupilot":
            for msg_id, hz in ((33, 2), (24, 1), (1, 1), (193, 1), (42, 1)):
                self.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, wait_s=1.0)

    def upload(self, items: list[Any], attempts: int = 10) -> int | None:
        """Upload; returns the final MISSION_ACK type (retries a NO_SPACE while booting)."""
        for _ in range(attempts):
            self.send(self.conn.mav.mission_count_encode(self.sysid, 1, len(items), 0))
            while True:
                m = self.pump(3.0, lambda m: m.get_type() in (
                    "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"))
                if m is None:
                    return None
                if m.get_type() == "MISSION_ACK":
                    break
                self.send(items[m.seq])
            if m.type != 4:  # NO_SPACE: storage not up yet
                return int(m.type)
            self.pump(2.0)
        return 4

    def download(self, use_int: bool = True) -> list[Any]:
        self.send(self.conn.mav.mission_request_list_encode(self.sysid, 1, 0))
        m = self.pump(3.0, lambda m: m.get_type() in ("MISSION_COUNT", "MISSION_ACK"))
        if m is None or m.get_type() != "MISSION_COUNT":
            return []
        got = []
        for seq in range(m.count):
            req = (self.conn.mav.mission_request_int_encode if use_int
                   else self.conn.mav.mission_request_encode)(self.sysid, 1, seq, 0)
            self.send(req)
            kind = "MISSION_ITEM_INT" if use_int else "MISSION_ITEM"
            item = self.pump(3.0, lambda x: x.get_type() in (kind, "MISSION_ACK"))
            if item is not None:
                got.append(item)
        self.send(self.conn.mav.mission_ack_encode(self.sysid, 1, 0, 0))
        return got

    def wait_ready(self, autopilot: str, timeout_s: float = 90.0) -> bool:
        """Until pre-arm checks pass (ArduPilot SYS_STATUS bit) / a global position (PX4)."""
        if autopilot == "ardupilot":
            return self.pump(timeout_s, lambda m: m.get_type() == "SYS_STATUS"
                             and m.onboard_control_sensors_health & 0x10000000) is not None
        got = self.pump(timeout_s, lambda m: m.get_type() == "GLOBAL_POSITION_INT")
        self.pump(3.0)
        return got is not None


def planner_items(conn: Any, autopilot: str, sysid: int, variant: str = "planner") -> list[Any]:
    """The mission gcs_alloc's planner makes for a task ~40 m north (``variant`` adds items)."""
    from gcs_alloc.mission.planner import EndAction, GeoPoint, MissionTemplate, plan_task_mission

    ap_code = 3 if autopilot == "ardupilot" else 12
    start = GeoPoint(lat_deg=HOME[0], lon_deg=HOME[1])
    task = GeoPoint(lat_deg=HOME[0] + 40 / 111_320, lon_deg=HOME[1], alt_rel_m=12.345)
    end = {"planner": EndAction.HOLD, "land": EndAction.LAND, "rtl": EndAction.RTL}[variant]
    plan = plan_task_mission(task=task, start=start, autopilot=ap_code, home_alt_amsl_m=HOME[2],
                             template=MissionTemplate(acceptance_radius_m=2.0, loiter_time_s=2.7,
                                                      end_action=end, takeoff_alt_rel_m=10.0))
    out = []
    for it in plan.items:
        out.append(conn.mav.mission_item_int_encode(
            sysid, 1, it.seq, int(it.frame), int(it.command), int(it.current), 1,
            it.param1, it.param2, it.param3, it.param4, int(it.x), int(it.y), float(it.z), 0))
    return out


def extra_items(conn: Any, autopilot: str, sysid: int) -> list[Any]:
    """Commands beyond the planner's: DO_CHANGE_SPEED, LOITER_TIME (NaN param4 is refused)."""
    items = planner_items(conn, autopilot, sysid, "rtl")
    last = items[-1]
    lat, lon = round(HOME[0] * 1e7), round(HOME[1] * 1e7)
    extra = [
        (0, 178, 1.0, 3.0, -1.0, 0.0, 0, 0, 0.0),  # DO_CHANGE_SPEED ground 3 m/s, frame 0
        (6, 19, 5.0, 0.0, 0.0, 0.0, lat, lon, 8.0),  # LOITER_TIME 5 s
    ]
    seq0 = last.seq
    out = items[:-1]
    for k, (frame, cmd, p1, p2, p3, p4, x, y, z) in enumerate(extra):
        out.append(conn.mav.mission_item_int_encode(sysid, 1, seq0 + k, frame, cmd, 0, 1,
                                                    p1, p2, p3, p4, x, y, z, 0))
    out.append(conn.mav.mission_item_int_encode(
        sysid, 1, seq0 + len(extra), last.frame, last.command, 0, 1, last.param1, last.param2,
        last.param3, last.param4, last.x, last.y, last.z, 0))
    return out


# ----------------------------------------------------------------------------- scenarios

def scenario_boot(s: Session, autopilot: str) -> str:
    """First 60 s from process start: position (0,0) before the EKF origin, home, readiness."""
    s.wait_heartbeat()
    s.request_streams(autopilot)
    if autopilot == "ardupilot":
        s.set_mode(autopilot, "GUIDED")  # pre-arm checks (and the SYS_STATUS bit) of GUIDED
    s.pump(max(0.0, 60.0 - s.t()))
    return "GCS streams requested at the first HEARTBEAT; ArduCopter put in GUIDED; 60 s of telemetry."


def scenario_intervals(s: Session, autopilot: str) -> str:
    """SET_MESSAGE_INTERVAL for 33, 24, 63, 331, 230 (200 ms) and their ACKs."""
    s.wait_heartbeat()
    s.pump(2.0)
    for msg_id in (33, 24, 63, 331, 230):
        s.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 200_000, wait_s=2.0)
    s.pump(3.0)
    return "SET_MESSAGE_INTERVAL 200000 us for 33, 24, 63, 331, 230, right after boot."


def scenario_mission(s: Session, autopilot: str) -> str:
    """Upload the planner's mission, download before and after home is set; NaN refusal."""
    s.wait_heartbeat()
    s.request_streams(autopilot)
    s.download()
    items = planner_items(s.conn, autopilot, s.sysid)
    s.upload(items)
    s.download()
    s.download(use_int=False)
    s.pump(90.0, lambda m: m.get_type() == "HOME_POSITION")
    s.pump(2.0)
    s.download()
    s.upload(extra_items(s.conn, autopilot, s.sysid))
    s.download()
    nan_item = extra_items(s.conn, autopilot, s.sysid)
    for i, it in enumerate(nan_item):
        if it.command == 19:
            it.param4 = math.nan
    s.upload(nan_item)
    s.download()
    return ("planner mission (HOLD end) uploaded as soon as storage allows, downloaded (INT and "
            "legacy) before home, again after HOME_POSITION; then planner RTL mission with "
            "DO_CHANGE_SPEED and LOITER_TIME; then the same with LOITER_TIME param4 NaN.")


def scenario_arming(s: Session, autopilot: str) -> str:
    """Arm refused while booting (with reasons), refused in AUTO, accepted in GUIDED/ready."""
    s.wait_heartbeat()
    s.request_streams(autopilot)
    s.pump(3.0)
    if autopilot == "ardupilot":
        s.set_mode(autopilot, "GUIDED")
    s.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)
    s.pump(10.0)
    s.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)
    s.wait_ready(autopilot)
    if autopilot == "ardupilot":
        s.set_mode(autopilot, "AUTO")
        s.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)
        s.set_mode(autopilot, "GUIDED")
    else:
        s.set_mode(autopilot, "MISSION")
    ack = s.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)
    s.pump(2.0)
    if ack is not None and ack.result == 0:
        s.command(MAV_CMD_COMPONENT_ARM_DISARM, 0)
    s.pump(2.0)
    return ("arm at ~3 s and ~13 s (GUIDED on ArduCopter), then when ready: ArduCopter in AUTO "
            "(refused) and GUIDED; PX4 in AUTO.MISSION; disarmed again.")


def scenario_start(s: Session, autopilot: str) -> str:
    """MISSION_START in each mode, then the working start flown to the first waypoint reached."""
    s.wait_heartbeat()
    s.request_streams(autopilot)
    if autopilot == "ardupilot":
        s.set_mode(autopilot, "GUIDED")  # the SYS_STATUS pre-arm bit is that of the mode
    s.wait_ready(autopilot)
    if autopilot == "ardupilot":
        s.set_mode(autopilot, "STABILIZE")
    s.command(MAV_CMD_MISSION_START, 0, 0)  # no mission yet
    s.upload(planner_items(s.conn, autopilot, s.sysid))
    if autopilot == "ardupilot":
        s.command(MAV_CMD_MISSION_START, 1, 0)  # first item given: DENIED
        s.command(MAV_CMD_MISSION_START, 0, 0)  # disarmed (GUIDED? STABILIZE): -> AUTO
        s.pump(2.0)
        s.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)  # in AUTO: not armable
        s.set_mode(autopilot, "GUIDED")
        for _ in range(20):  # the pre-arm checks may still flap: retry as a GCS would
            ack = s.command(MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack is not None and ack.result == 0:
                break
            s.pump(2.0)
        s.command(MAV_CMD_MISSION_START, 0, 0)  # armed in GUIDED on the ground: flies
    else:
        s.set_mode(autopilot, "LOITER")
        s.command(MAV_CMD_MISSION_START, 0, 0)  # right after the upload: not yet checked
        s.pump(3.0)  # PX4's navigator checks a new mission asynchronously
        s.command(MAV_CMD_MISSION_START, 0, 0)  # disarmed: arms and flies
    task_seq = 2 if autopilot == "ardupilot" else 1
    s.pump(60.0, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq >= task_seq)
    s.pump(2.0)
    return ("MISSION_START without a mission, with a mission (ArduCopter: param1=1, disarmed, "
            "then arm in AUTO, GUIDED -> arm -> MISSION_START), flown until the task waypoint "
            "is reached.")


#: How each SITL's simulated GPS is switched off and on again (parameter, off, on, INT32?).
#: ArduPilot: SIM_GPS1_ENABLE (libraries/SITL/SIM_GPS.cpp: ``have_lock = params.enabled && ...``).
#: PX4 SIH: SIM_GPS_USED, the satellites sensor_gps_sim reports (SensorGpsSim.cpp: fewer than 4
#: gives fix_type 0, eph = epv = 100 m); MAV_CMD_INJECT_FAILURE(GPS) is handled only by
#: SimulatorMavlink (not SIH), so SIH ignores it.
GPS_SWITCH = {"ardupilot": ("SIM_GPS1_ENABLE", 0, 1, False), "px4": ("SIM_GPS_USED", 0, 10, True)}
OUTAGE_S = 40.0


def scenario_gps_outage(s: Session, autopilot: str) -> str:
    """Boot until the estimator uses GPS, 20 s steady, the simulated GPS off for OUTAGE_S, on
    again, 40 s more: the fix, the reported accuracies and the estimator's flags through it."""
    s.wait_heartbeat()
    s.request_streams(autopilot)
    if autopilot == "ardupilot":
        # EKF_STATUS_REPORT flags with POS_HORIZ_ABS (16) and not CONST_POS_MODE (128).
        s.pump(90.0, lambda m: m.get_type() == "EKF_STATUS_REPORT"
               and m.flags & 16 and not m.flags & 128)
    else:
        s.wait_ready(autopilot)
    s.pump(20.0)
    name, off, on, int32 = GPS_SWITCH[autopilot]
    s.set_param(name, off, int32=int32)
    s.pump(OUTAGE_S)
    s.set_param(name, on, int32=int32)
    s.pump(40.0)
    return (f"disarmed on the ground: streams requested, the estimator using GPS, 20 s, then "
            f"PARAM_SET {name} {off} (the simulated GPS off) for {OUTAGE_S:.0f} s, {name} {on} "
            "again, 40 s more.")


def scenario_estimator_reset(s: Session, autopilot: str) -> str:
    """PX4: boot until ready, 20 s, then its estimator restarted from the MAVLink shell
    (``ekf2 stop``, ``ekf2 start``), 60 s more. ArduPilot has no way to restart EKF3 alone
    (a reboot is a boot: see the boot scenario)."""
    if autopilot != "px4":
        raise SystemExit("record.py: estimator-reset is PX4 only (ArduPilot restarts its EKF "
                         "only with a reboot, which the boot scenario records)")
    s.wait_heartbeat()
    s.wait_ready(autopilot)
    s.pump(20.0)
    s.shell("ekf2 stop")
    s.shell("ekf2 start")
    s.pump(60.0)
    s.shell("", wait_s=0.5)
    return ("disarmed on the ground: ready, 20 s, then `ekf2 stop` and `ekf2 start` sent to the "
            "MAVLink shell (SERIAL_CONTROL), 60 s more.")


# ----------------------------------------------------------------------------- vehicles

@contextmanager
def real_vehicle(autopilot: str, workdir: Path) -> Iterator[tuple[Any, float, int, str]]:
    if autopilot == "ardupilot":
        from tests.sitl.ardupilot_sitl import ArduCopterSitl, skip_reason
        why = skip_reason()
        if why:
            raise SystemExit(f"record.py: {why}")
        v = ArduCopterSitl(0, home=(*HOME, 0.0), workdir=workdir)
        firmware = _firmware_of("ardupilot")
    else:
        from tests.sitl.px4_sitl import Px4Sitl, skip_reason
        why = skip_reason()
        if why:
            raise SystemExit(f"record.py: {why}")
        v = Px4Sitl(0, home=HOME, workdir=workdir)
        firmware = _firmware_of("px4")
    if autopilot == "px4":
        conn = mavutil.mavlink_connection(v.endpoint, source_system=GCS_SYSID,
                                          source_component=GCS_COMPID)
        t0 = time.monotonic()
        v.start()
    else:
        t0 = time.monotonic()
        v.start()
        conn = mavutil.mavlink_connection(v.endpoint, source_system=GCS_SYSID,
                                          source_component=GCS_COMPID)
    try:
        yield conn, t0, v.sysid, firmware
    finally:
        conn.close()
        v.stop()


@contextmanager
def mock_vehicle(autopilot: str, workdir: Path) -> Iterator[tuple[Any, float, int, str]]:
    import socket

    from sitl_mock import EstimatorProfile, Fleet, GeoPosition, MockFleetConfig, VehicleConfig
    from sitl_mock.config import BootProfile
    from sitl_mock.constants import Flavour

    flavour = Flavour(autopilot)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSID,
                                      source_component=GCS_COMPID)
    cfg = MockFleetConfig(home=GeoPosition(lat_deg=HOME[0], lon_deg=HOME[1], alt_msl_m=HOME[2]),
                          vehicles=(VehicleConfig(system_id=1, flavour=flavour,
                                                  boot=BootProfile.firmware_like(flavour),
                                                  estimator=EstimatorProfile.firmware_like(
                                                      flavour)),),
                          base_port=port)
    t0 = time.monotonic()
    fleet = Fleet.start(cfg)
    try:
        yield conn, t0, 1, f"sitl_mock ({autopilot} flavour, firmware-like boot) -- NOT FIRMWARE"
    finally:
        conn.close()
        fleet.stop()


def _firmware_of(autopilot: str) -> str:
    env = REPO / ".sitl" / f"{autopilot}.env"
    # The launchers also take the build from the environment (e.g. a worktree without .sitl/).
    kv = {k: v for k, v in os.environ.items() if k.startswith(("PX4_", "ARDUPILOT_"))}
    for line in env.read_text().splitlines() if env.exists() else []:
        if "=" in line and not line.startswith("#"):
            k, _, v = line.partition("=")
            kv[k.strip()] = v.strip()
    if autopilot == "px4":
        return f"PX4 {kv.get('PX4_VERSION', '?')} SIH sihsim_quadx, commit {kv.get('PX4_COMMIT', '?')}"
    src = kv.get("ARDUPILOT_SRC", "/work/sitl/ardupilot")
    try:
        import subprocess
        commit = subprocess.run(["git", "-C", src, "rev-parse", "HEAD"], capture_output=True,
                                text=True, check=True).stdout.strip()
        ver = subprocess.run(["grep", "-m1", "THISFIRMWARE", f"{src}/ArduCopter/version.h"],
                             capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit, ver = "?", "?"
    name = ver.split('"')[1] if '"' in ver else "ArduCopter"
    return f"{name} SITL, commit {commit}"


def record(autopilot: str, scenario: str, *, from_mock: bool, out_dir: Path) -> Path:
    fn = globals()[f"scenario_{scenario.replace('-', '_')}"]
    with tempfile.TemporaryDirectory(prefix="record-") as tmp:
        ctx = mock_vehicle if from_mock else real_vehicle
        with ctx(autopilot, Path(tmp)) as (conn, t0, sysid, firmware):
            s = Session(conn, t0, sysid)
            notes = fn(s, autopilot)
    doc = {
        "firmware": firmware,
        "autopilot": autopilot,
        "recorded_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "scenario": scenario,
        "home": list(HOME),
        "gcs": [GCS_SYSID, GCS_COMPID],
        "notes": notes,
        "messages": thin(s.messages, FINE_PERIODS_S.get(scenario)),
    }
    suffix = "-DEV-from-mock" if from_mock else ""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{autopilot}-{scenario}{suffix}.json"
    path.write_text(json.dumps(doc, indent=0, separators=(",", ":")) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Record transcripts from a real SITL (or the mock).")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), required=True)
    p.add_argument("--scenario", choices=SCENARIOS, action="append",
                   help="scenario(s) to record (default: all)")
    p.add_argument("--from-mock", action="store_true",
                   help="record sitl_mock instead (files named *-DEV-from-mock.json)")
    p.add_argument("--out", type=Path, default=OUT_DIR)
    args = p.parse_args(argv)
    for scenario in args.scenario or SCENARIOS:
        path = record(args.autopilot, scenario, from_mock=args.from_mock, out_dir=args.out)
        print(f"{path} ({path.stat().st_size // 1024} KiB)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
