"""The mock's plane and rover follow ArduPlane and Rover: what they are, and what they store.

``tests/data/transcripts/vehicle-types/*.json`` (the ArduPilot ones) were recorded from ArduPlane and Rover
SITL (V4.8.0-dev 64a9c787, ``scripts/sitl/probe_vehicle_types.py``): boot, then candidate mission
shapes uploaded and read back, and flights. Here, for each, the mock of the same airframe must

* call itself what the firmware did (HEARTBEAT ``type``) and boot in the same mode number;
* store each accepted upload as the firmware read it back: frame, command, params (NaN = NaN),
  x/y (degE7, +-1), z (+-1 cm), item for item (seq 0, home, is the vehicle's own: skipped);
* accept what it accepted, and refuse each refused upload with the same MAV_MISSION_RESULT
  (but a NO_SPACE while the storage is not up at boot: timing, not storage).

(The multicopter conformance, test_mock_vs_firmware.py, replays the copter transcripts whole.)
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import ap_mission
from sitl_mock.config import VehicleConfig
from sitl_mock.constants import Airframe, Flavour, FlightMode, custom_mode_of
from sitl_mock.mavlink_vocab import MavCmd, MavMissionResult
from sitl_mock.mission import MissionItem

DIR = Path(__file__).resolve().parents[1] / "data" / "transcripts" / "vehicle-types"
TRANSCRIPTS = sorted(p for p in DIR.glob("*.json") if not p.name.endswith(".summary.json")
                     and json.loads(p.read_text()).get("autopilot") == "ardupilot")
AIRFRAME_OF_TYPE = {1: Airframe.PLANE, 10: Airframe.ROVER, 2: Airframe.COPTER}


def _messages(path: Path) -> list[dict[str, Any]]:
    data = json.loads(path.read_text())
    assert data["autopilot"] == "ardupilot", path.name
    out: list[dict[str, Any]] = data["messages"]
    return out


def _item(fields: dict[str, Any]) -> MissionItem:
    f = {k: (math.nan if v == "NaN" else v) for k, v in fields.items()}
    msg = mavlink2.MAVLink_mission_item_int_message(
        f["target_system"], f["target_component"], f["seq"], f["frame"], f["command"],
        f["current"], f["autocontinue"], float(f["param1"]), float(f["param2"]),
        float(f["param3"]), float(f["param4"]), f["x"], f["y"], float(f["z"]), f["mission_type"])
    return MissionItem.from_message(msg)


def _exchanges(messages: list[dict[str, Any]]) -> list[tuple[list[MissionItem], int,
                                                             list[MissionItem] | None]]:
    """(items sent, the MISSION_ACK type, the items read back next) of every upload."""
    out: list[tuple[list[MissionItem], int, list[MissionItem] | None]] = []
    sent: list[MissionItem] | None = None
    got: list[MissionItem] | None = None
    for m in messages:
        kind, side = m["type"], m["from"]
        if side == "gcs" and kind == "MISSION_COUNT":
            sent = []
        elif side == "gcs" and kind == "MISSION_ITEM_INT" and sent is not None:
            sent.append(_item(m["fields"]))
        elif side == "vehicle" and kind == "MISSION_ACK" and sent is not None:
            out.append((sent, int(m["fields"]["type"]), None))
            sent = None
        elif side == "gcs" and kind == "MISSION_REQUEST_LIST":
            got = []
        elif side == "vehicle" and kind == "MISSION_ITEM_INT" and got is not None:
            got.append(_item(m["fields"]))
        elif side == "gcs" and kind == "MISSION_ACK" and got is not None:
            if out and out[-1][2] is None:
                out[-1] = (out[-1][0], out[-1][1], got)
            got = None
    return out


def _alike(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return bool(np.float32(a) == np.float32(b))


@pytest.mark.skipif(not TRANSCRIPTS, reason=f"no vehicle-types transcripts in {DIR}")
@pytest.mark.parametrize("path", TRANSCRIPTS, ids=lambda p: p.stem)
def test_the_mock_stores_and_refuses_as_the_firmware(path: Path) -> None:
    messages = _messages(path)
    beat = next(m["fields"] for m in messages if m["from"] == "vehicle"
                and m["type"] == "HEARTBEAT")
    airframe = AIRFRAME_OF_TYPE[beat["type"]]
    assert airframe.mav_type == beat["type"]
    # It boots INITIALISING, then in its boot mode (MANUAL on both): the mock's boot mode.
    modes = [m["fields"]["custom_mode"] for m in messages if m["from"] == "vehicle"
             and m["type"] == "HEARTBEAT"]
    boot = next(c for c in modes if c != 16)  # 16: INITIALISING, on both
    assert custom_mode_of(Flavour.ARDUPILOT, FlightMode.STABILIZE, airframe) == boot == 0
    exchanges = _exchanges(messages)
    assert exchanges, f"{path.name}: no upload"
    plane = airframe is Airframe.PLANE
    checked = 0
    for sent, ack, back in exchanges:
        stored = [ap_mission.store(it, plane=plane) for it in sent[1:]]
        refusals = [s for s in stored if isinstance(s, MavMissionResult)]
        if ack == MavMissionResult.NO_SPACE:  # storage not up yet at boot ("Only 0 items
            continue  # are supported"): timing, which test_sitl_vehicle covers for the mock
        if ack != MavMissionResult.ACCEPTED:
            assert refusals and int(refusals[0]) == ack, (path.name, ack, refusals)
            continue
        assert not refusals, (path.name, refusals)
        if back is None:  # a flight's upload, not read back
            continue
        assert len(back) == len(sent), (path.name, len(sent))
        for ours, theirs in zip(stored, back[1:], strict=True):
            assert isinstance(ours, MissionItem)
            where = f"{path.name} seq {theirs.seq} cmd {theirs.command}"
            assert (ours.frame, ours.command) == (theirs.frame, theirs.command), where
            for name in ("param1", "param2", "param3", "param4"):
                assert _alike(getattr(ours, name), getattr(theirs, name)), (
                    where, name, getattr(ours, name), getattr(theirs, name))
            assert abs(ours.x_int - theirs.x_int) <= 1 and abs(ours.y_int - theirs.y_int) <= 1
            assert abs(ours.z - theirs.z) <= 0.011, (where, ours.z, theirs.z)
            checked += 1
    assert checked > 0


# --- the QuadPlane's flights -----------------------------------------------------------------

QUADPLANE_FLIGHTS = sorted(p for p in DIR.glob("quadplane-flight-*.json")
                           if not p.name.endswith(".summary.json"))
#: The mock QuadPlane as quadplane.parm's SITL flew: 26.2 m/s ground speed (AIRSPEED_CRUISE 25),
#: a 46 m turn, a ~72 m circle (WP_LOITER_RAD 60 flown wider, as ArduPlane's), 2.5 m/s up
#: (Q_WP_SPEED_UP), 1.4 m/s down (measured 50 m -> 6 m in 32 s).
QUADPLANE = VehicleConfig(system_id=7, flavour=Flavour.ARDUPILOT, airframe=Airframe.VTOL,
                          boot_time_s=0.0, cruise_speed_m_s=26.2, turn_radius_m=46.0,
                          loiter_radius_m=72.0, climb_rate_m_s=2.5, descent_rate_m_s=1.4)
_M_PER_DEG = 111_320.0


def _flight_of(messages: list[dict[str, Any]]) -> dict[str, Any]:
    """What the probe did: the mission flown (the last upload before the start), the start
    (the arm's time) and the mode changes after it, each as (the MISSION_ITEM_REACHED seq
    before it, s after that, custom mode): the probe changed modes some time into an item."""
    ups = _exchanges(messages)
    arm = next(m["t_s"] for m in messages if m["from"] == "vehicle" and m["type"] == "COMMAND_ACK"
               and m["fields"]["command"] == 400 and m["fields"]["result"] == 0)
    items = [sent for sent, ack, _ in ups if ack == 0][-1]
    modes = []
    for m in messages:
        if m["from"] == "gcs" and m["type"] == "COMMAND_LONG" \
                and m["fields"]["command"] == 176 and m["t_s"] > arm + 2.0:
            t, seq = max((r["t_s"], r["fields"]["seq"]) for r in messages
                         if r["type"] == "MISSION_ITEM_REACHED" and arm < r["t_s"] < m["t_s"])
            modes.append((seq, m["t_s"] - t, int(m["fields"]["param2"])))
    return {"items": items, "start_s": arm, "modes": modes}


def _figures(track: list[tuple[float, float, float, float]], reached: list[tuple[float, int]],
             task: tuple[float, float], hold: tuple[float, float] | None) -> dict[str, Any]:
    """From (s after start, north m, east m, alt m) and (s, MISSION_ITEM_REACHED seq): the
    figures the mock must match."""
    off = [(t, math.hypot(n - task[0], e - task[1]), a) for t, n, e, a in track]
    up = next(p for p in track if p[3] >= 45.0)
    out: dict[str, Any] = {"reached": [s for _, s in reached],
                           "climb_off_home_m": math.hypot(up[1], up[2]),
                           "reached_s": {s: t for t, s in reached}}
    if hold is not None:
        during = [(t, d) for t, d, _ in off if hold[0] + 5.0 <= t <= hold[1]]
        out["hold_median_m"] = sorted(d for _, d in during)[len(during) // 2]
        far_t, out["hold_max_m"] = max(during, key=lambda p: p[1])
        # a hover: back within 10 m of the task after its braking overshoot (None: a circle)
        out["hover_back_s"] = next((t - hold[0] for t, d in during if t > far_t and d < 10.0),
                                   None)
    last = track[-1]
    out["end"] = (last[1], last[2], last[3])
    landed = next((t for t, _n, _e, a in track if a < 0.3 and t > 30.0), None)
    out["landed_s"] = landed
    return out


def _firmware_track(messages: list[dict[str, Any]], start_s: float) -> list[tuple[float, ...]]:
    home_lat, home_lon = 47.397742, 8.545594
    out = []
    for m in messages:
        if m["type"] == "GLOBAL_POSITION_INT" and m["t_s"] >= start_s:
            f = m["fields"]
            out.append((m["t_s"] - start_s, (f["lat"] * 1e-7 - home_lat) * _M_PER_DEG,
                        (f["lon"] * 1e-7 - home_lon) * _M_PER_DEG * math.cos(math.radians(home_lat)),
                        f["relative_alt"] / 1000.0))
    return out


def _fly_mock(flight: dict[str, Any], seconds: float) -> tuple[list[tuple[float, ...]],
                                                                 list[tuple[float, int]]]:
    from sitl_mock import DEFAULT_HOME, VehicleCore
    from sitl_mock.testing import CoreDriver

    d = CoreDriver(VehicleCore(QUADPLANE, home=DEFAULT_HOME, rng=np.random.default_rng(1)))
    sysid = QUADPLANE.system_id
    items = flight["items"]
    d.send(mavlink2.MAVLink_mission_count_message(sysid, 1, len(items), 0))
    for it in items:
        d.send(mavlink2.MAVLink_mission_item_int_message(
            sysid, 1, it.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
            it.param4, it.x_int, it.y_int, it.z, 0))

    def command(cmd: int, *p: float) -> None:
        args = list(p) + [0.0] * (7 - len(p))
        d.send(mavlink2.MAVLink_command_long_message(sysid, 1, cmd, 0, *args))

    command(176, 1, 15)  # GUIDED, arm, MISSION_START: the daemon's (and the probe's) start
    command(400, 1)
    t0 = d.now_s
    command(300)
    modes = list(flight["modes"])
    track, reached = [], []
    due: float | None = None
    while d.now_s - t0 < seconds:
        if modes and due is not None and d.now_s - t0 >= due:
            command(176, 1, modes.pop(0)[2])
            due = None
        for m in d.advance(0.5):
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append((d.now_s - t0, int(m.seq)))
                if modes and int(m.seq) == modes[0][0]:
                    due = d.now_s - t0 + modes[0][1]
        t = d.core.truth()
        track.append((d.now_s - t0, t.enu_m[1], t.enu_m[0], t.alt_rel_m))
    return track, reached


@pytest.mark.skipif(not QUADPLANE_FLIGHTS, reason=f"no quadplane flights in {DIR}")
@pytest.mark.parametrize("path", QUADPLANE_FLIGHTS, ids=lambda p: p.stem)
def test_the_mock_quadplane_flies_as_arduplane_did(path: Path) -> None:
    """The mission each flight flew, flown by the mock vtol with the same start and mode changes:
    the same MISSION_ITEM_REACHED sequence, a vertical climb, the task reached as soon within
    20 %, the hold (a hover with its braking overshoot, or a plane's circle) alike within 25 %,
    the landing where the firmware landed within 25 m (and as long after the start within 15 %)."""
    messages = _messages(path)
    beat = next(m["fields"] for m in messages if m["from"] == "vehicle" and m["type"] == "HEARTBEAT")
    assert Airframe.VTOL.mav_type == beat["type"] == 1  # a QuadPlane says FIXED_WING
    flight = _flight_of(messages)
    fw_track = _firmware_track(messages, flight["start_s"])
    fw_reached = [(m["t_s"] - flight["start_s"], int(m["fields"]["seq"])) for m in messages
                  if m["type"] == "MISSION_ITEM_REACHED" and m["t_s"] > flight["start_s"]]
    mock_track, mock_reached = _fly_mock(flight, fw_track[-1][0])
    hold_it = next(it for it in flight["items"] if it.command == MavCmd.NAV_LOITER_TIME)
    task = ((hold_it.lat_deg - 47.397742) * _M_PER_DEG,
            (hold_it.lon_deg - 8.545594) * _M_PER_DEG * math.cos(math.radians(47.397742)))

    def hold(reached: list[tuple[float, int]]) -> tuple[float, float]:
        """The hold: from the MISSION_ITEM_REACHED before its item's to the next."""
        start = max(t for t, s in reached if s < hold_it.seq)
        return start, next(t for t, _ in reached if t > start)

    fw = _figures(fw_track, fw_reached, task, hold(fw_reached))
    mock = _figures(mock_track, mock_reached, task, hold(mock_reached))
    where = f"{path.name}: firmware {fw}, mock {mock}"
    assert mock["reached"] == fw["reached"], where
    assert fw["climb_off_home_m"] < 2.0 and mock["climb_off_home_m"] < 2.0, where
    for seq, t in fw["reached_s"].items():
        assert mock["reached_s"][seq] == pytest.approx(t, rel=0.2), (seq, where)
    if fw["hover_back_s"] is None:  # circled, as a plane
        assert mock["hover_back_s"] is None, where
        assert mock["hold_median_m"] == pytest.approx(fw["hold_median_m"], rel=0.25), where
    else:  # hovered, after braking on its course
        assert mock["hover_back_s"] == pytest.approx(fw["hover_back_s"], rel=0.25), where
        if fw["hold_median_m"] > 5.0:  # its hold began on the task: the braking overshoot
            assert mock["hold_max_m"] == pytest.approx(fw["hold_max_m"], rel=0.25), where
        # (from 200 m short, ArduPlane braked across its line, 176 m off at most; the mock flies
        # straight at its approach point and brakes toward the task: not compared)
    # (a QLAND in forward flight lands where its braking ends: 19 m from the firmware's after
    # a hover, a transition and 8 s of a leg; at the task, within a metre)
    assert math.hypot(mock["end"][0] - fw["end"][0], mock["end"][1] - fw["end"][1]) < 25.0, where
    assert fw["landed_s"] is not None and mock["landed_s"] is not None, where
    assert mock["landed_s"] == pytest.approx(fw["landed_s"], rel=0.15), where
