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
from sitl_mock.constants import Airframe, Flavour, FlightMode, custom_mode_of
from sitl_mock.mavlink_vocab import MavMissionResult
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
