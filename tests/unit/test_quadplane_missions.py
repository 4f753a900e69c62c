"""gcs-alloc's missions for an ArduPlane QuadPlane, against what ArduPlane V4.8.0-dev SITL
(``--model quadplane``) did with them (tests/data/transcripts/vehicle-types/quadplane-*.json,
scripts/sitl/probe_vehicle_types.py; docs/vehicle-types-firmware.md):

* it reads back NAV_VTOL_TAKEOFF / NAV_VTOL_LAND with param4 0 for a NaN, DO_VTOL_TRANSITION
  in frame 0 without a place: the read-back must verify as ours;
* at a NAV_LOITER_TIME it circles as a plane (~71 m off its task) unless a DO_VTOL_TRANSITION
  put it in VTOL flight, where it hovers on the task: the hold is planned so;
* a DO_ item right after the task's waypoint takes its MISSION_ITEM_REACHED (it said 3, not 2):
  that one marks the task reached.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavFrame, MavVtolState
from gcs_alloc.mission import EndAction, GeoPoint, MissionTemplate
from gcs_alloc.mission.items import MissionItem
from gcs_alloc.mission.planner import plan_route_mission
from gcs_alloc.mission.stored import HomePolicy, StorageModel, verify_readback
from gcs_alloc.vehicle_types import VehicleType

DIR = Path(__file__).resolve().parents[1] / "data" / "transcripts" / "vehicle-types"
AP = MavAutopilot.ARDUPILOTMEGA
HOME = GeoPoint(lat_deg=47.397742, lon_deg=8.545594)
A = GeoPoint(lat_deg=47.394598, lon_deg=8.545594, alt_rel_m=50.0)
B = GeoPoint(lat_deg=47.397742, lon_deg=8.549578, alt_rel_m=50.0)
MC, FW = float(MavVtolState.MC), float(MavVtolState.FW)


def plan(route: list[tuple[str, GeoPoint]], autopilot: int = AP, **template: Any) -> Any:
    return plan_route_mission(route=route, start=HOME, home=HOME, home_alt_amsl_m=488.0,
                              template=MissionTemplate(takeoff_alt_rel_m=50.0, **template),
                              autopilot=autopilot, vehicle_type=VehicleType.VTOL)


def shape(planned: Any) -> list[tuple[str, float]]:
    return [(MavCmd(i.command).name, i.param1) for i in planned.items]


def _item(f: dict[str, Any]) -> MissionItem:
    f = {k: (math.nan if v == "NaN" else v) for k, v in f.items()}
    return MissionItem(seq=f["seq"], frame=f["frame"], command=f["command"],
                       current=bool(f["current"]), autocontinue=bool(f["autocontinue"]),
                       param1=f["param1"], param2=f["param2"], param3=f["param3"],
                       param4=f["param4"], x=f["x"], y=f["y"], z=f["z"])


def _uploads(name: str) -> list[tuple[list[MissionItem], list[MissionItem]]]:
    """(sent, read back) of each upload of a transcript that was read back."""
    messages = json.loads((DIR / name).read_text())["messages"]
    out: list[tuple[list[MissionItem], list[MissionItem]]] = []
    sent: list[MissionItem] | None = None
    last: list[MissionItem] | None = None
    got: list[MissionItem] | None = None
    for m in messages:
        side, kind = m["from"], m["type"]
        if side == "gcs" and kind == "MISSION_COUNT":
            sent = []
        elif side == "gcs" and kind == "MISSION_ITEM_INT" and sent is not None:
            sent.append(_item(m["fields"]))
        elif side == "vehicle" and kind == "MISSION_ACK" and sent is not None:
            last, sent = sent, None
        elif side == "gcs" and kind == "MISSION_REQUEST_LIST":
            got = []
        elif side == "vehicle" and kind == "MISSION_ITEM_INT" and got is not None:
            got.append(_item(m["fields"]))
        elif side == "gcs" and kind == "MISSION_ACK" and got is not None and last is not None:
            out.append((last, got))
            got = last = None
    return out


@pytest.mark.parametrize("name", ["quadplane-flight-gcs-alloc-land.json",
                                  "quadplane-flight-hover-land.json"])
def test_what_arduplane_read_back_of_a_vtol_mission_verifies(name: str) -> None:
    uploads = _uploads(name)
    assert uploads, name
    for sent, back in uploads:
        commands = {int(i.command) for i in sent}
        assert MavCmd.NAV_VTOL_TAKEOFF in commands and MavCmd.NAV_VTOL_LAND in commands
        assert verify_readback(sent, back, model=StorageModel.ARDUPLANE,
                               home=HomePolicy.VEHICLE_REPORTS) == []


def test_a_quadplane_hovers_for_each_hold_and_flies_forward_between_tasks() -> None:
    planned = plan([("A", A), ("B", B)], loiter_time_s=30.0, end_action=EndAction.HOLD)
    assert shape(planned) == [
        ("NAV_WAYPOINT", 0.0), ("NAV_VTOL_TAKEOFF", 0.0),
        ("NAV_WAYPOINT", 0.0), ("DO_VTOL_TRANSITION", MC), ("NAV_LOITER_TIME", 30.0),
        ("DO_VTOL_TRANSITION", FW),
        ("NAV_WAYPOINT", 0.0), ("DO_VTOL_TRANSITION", MC), ("NAV_LOITER_TIME", 30.0),
        ("NAV_LOITER_UNLIM", 0.0)]
    transition = planned.items[3]
    assert transition.frame == MavFrame.MISSION and (transition.x, transition.y) == (0, 0)
    assert planned.task_seqs == (("A", 2), ("B", 6))
    # ArduPlane reports the DO_VTOL_TRANSITION after a waypoint, not the waypoint: both count.
    assert planned.reached_as == (("A", 3), ("B", 7))
    assert [planned.task_at(s) for s in (2, 3, 4, 5, 6, 7, 8)] == [
        "A", "A", None, None, "B", "B", None]


def test_a_quadplane_without_a_hold_flies_through_and_hovers_only_at_the_end() -> None:
    held = plan([("A", A), ("B", B)], end_action=EndAction.HOLD)
    assert [c for c, _ in shape(held)] == [
        "NAV_WAYPOINT", "NAV_VTOL_TAKEOFF", "NAV_WAYPOINT", "NAV_WAYPOINT",
        "DO_VTOL_TRANSITION", "NAV_LOITER_UNLIM"]
    assert held.reached_as == (("B", 4),)
    landed = plan([("A", A)], loiter_time_s=20.0, end_action=EndAction.LAND)
    assert [c for c, _ in shape(landed)] == [  # lands vertically from its hover, at the task
        "NAV_WAYPOINT", "NAV_VTOL_TAKEOFF", "NAV_WAYPOINT", "DO_VTOL_TRANSITION",
        "NAV_LOITER_TIME", "NAV_VTOL_LAND"]
    returns = plan([("A", A)], loiter_time_s=20.0, end_action=EndAction.RTL)
    assert [c for c, _ in shape(returns)][-2:] == ["DO_VTOL_TRANSITION", "NAV_RETURN_TO_LAUNCH"]
    assert returns.items[-2].param1 == FW


def test_a_flying_quadplane_goes_on_from_forward_flight() -> None:
    """Re-tasked while it may hover (VTOL flight lasts until a transition back or a new AUTO:
    ModeAuto::_enter), it is started at a DO_VTOL_TRANSITION to forward flight."""
    planned = plan_route_mission(route=[("A", A)], start=HOME, home=HOME,
                                 template=MissionTemplate(), autopilot=AP,
                                 vehicle_type=VehicleType.VTOL, from_first_task=True)
    seq = planned.start_seq
    assert planned.items[seq].command == MavCmd.DO_VTOL_TRANSITION
    assert planned.items[seq].param1 == FW and planned.items[seq].current
    assert planned.items[seq + 1].command == MavCmd.NAV_WAYPOINT and planned.task_seq == seq + 1


def test_px4_vtol_keeps_its_circle() -> None:
    """PX4's VTOL never flew here (its SIH tailsitter does not climb): its shape is unchanged."""
    planned = plan([("A", A)], autopilot=MavAutopilot.PX4, loiter_time_s=10.0)
    assert [c for c, _ in shape(planned)] == [
        "NAV_VTOL_TAKEOFF", "NAV_WAYPOINT", "NAV_LOITER_TIME", "NAV_LOITER_UNLIM",
        "NAV_VTOL_LAND"]
    assert planned.reached_as == ()
