"""What each autopilot keeps of a mission item, and verification against that.

The rules are ArduPilot's AP_Mission (``mavlink_int_to_mission_cmd`` / ``mission_cmd_to_mavlink_int``,
Copter build); the same read-backs are checked against real ArduCopter SITL's in the conformance
tests (tests/conformance, tests/data/transcripts).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from gcs_alloc.mission.items import HomePolicy, MavCmd, MavFrame, MissionItem
from gcs_alloc.mission.planner import GeoPoint, MissionTemplate, plan_task_mission
from gcs_alloc.mission.stored import (
    StorageModel,
    storage_model_for,
    stored_form,
    verify_readback,
)

NAN = math.nan
REL_INT = MavFrame.GLOBAL_RELATIVE_ALT_INT


def item(command: int, **kw: object) -> MissionItem:
    base: dict[str, object] = {"seq": 1, "frame": REL_INT, "command": command, "x": 473977420,
                                   "y": 85455940, "z": 20.0}
    base.update(kw)
    return MissionItem(**base)  # type: ignore[arg-type]


def test_copter_waypoint_keeps_the_hold_time_only_truncated_and_reads_frame_3() -> None:
    got = stored_form(item(MavCmd.NAV_WAYPOINT, param1=2.7, param2=2.0, param3=1.0, param4=NAN),
                      StorageModel.ARDUPILOT)
    assert got.frame == MavFrame.GLOBAL_RELATIVE_ALT
    assert (got.param1, got.param2, got.param3, got.param4) == (2.0, 0.0, 0.0, 0.0)
    assert (got.x, got.y) == (473977420, 85455940) and abs(got.z - 20.0) < 1e-6


def test_plane_waypoint_keeps_radius_and_pass_by_instead() -> None:
    got = stored_form(item(MavCmd.NAV_WAYPOINT, param1=3.0, param2=2.0, param3=5.0),
                      StorageModel.ARDUPLANE)
    assert (got.param1, got.param2, got.param3) == (0.0, 2.0, 5.0)


def test_land_nan_yaw_reads_back_as_plus_one_and_rtl_has_no_location() -> None:
    land = stored_form(item(MavCmd.NAV_LAND, param4=NAN, z=0.0), StorageModel.ARDUPILOT)
    assert land.param4 == 1.0
    rtl = stored_form(item(MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION, x=0, y=0, z=0),
                      StorageModel.ARDUPILOT)
    assert (int(rtl.frame), rtl.x, rtl.y, rtl.z) == (0, 0, 0, 0.0)


def test_altitude_goes_through_integer_centimetres() -> None:
    got = stored_form(item(MavCmd.NAV_TAKEOFF, z=12.3456), StorageModel.ARDUPILOT)
    assert abs(got.z - 12.34) < 1e-5


def test_models_from_heartbeat() -> None:
    assert storage_model_for(3, 2) is StorageModel.ARDUPILOT  # quadrotor
    assert storage_model_for(3, 1) is StorageModel.ARDUPLANE  # fixed wing
    assert storage_model_for(12, 2) is StorageModel.EXACT  # PX4
    assert storage_model_for(0, None) is StorageModel.EXACT


def planned() -> list[MissionItem]:
    plan = plan_task_mission(task=GeoPoint(lat_deg=47.3982, lon_deg=8.5462, alt_rel_m=15.0),
                             start=GeoPoint(lat_deg=47.397742, lon_deg=8.545594),
                             template=MissionTemplate(acceptance_radius_m=2.0, loiter_time_s=3.0),
                             autopilot=3, home_alt_amsl_m=488.0)
    return list(plan.items)


def test_copter_read_back_in_its_stored_form_verifies() -> None:
    sent = planned()
    back = [stored_form(it, StorageModel.ARDUPILOT) for it in sent]
    # Before home is set ArduCopter reads seq 0 as all zero: home is the vehicle's own.
    back[0] = MissionItem(seq=0, frame=0, command=MavCmd.NAV_WAYPOINT)
    assert verify_readback(sent, back, model=StorageModel.ARDUPILOT,
                           home=HomePolicy.VEHICLE_REPORTS) == []
    # Read back as sent (a firmware that keeps more) is just as good.
    assert verify_readback(sent, sent, model=StorageModel.ARDUPILOT,
                           home=HomePolicy.VEHICLE_REPORTS) == []


def test_a_real_change_is_named_with_sent_expected_and_received() -> None:
    sent = planned()
    back = [stored_form(it, StorageModel.ARDUPILOT) for it in sent]
    wp = next(i for i, it in enumerate(sent) if it.command == MavCmd.NAV_WAYPOINT and it.seq > 0)
    back[wp] = back[wp].replace(param1=9.0, x=back[wp].x + 500)
    diffs = verify_readback(sent, back, model=StorageModel.ARDUPILOT,
                            home=HomePolicy.VEHICLE_REPORTS)
    assert {(d.seq, d.field) for d in diffs} == {(wp, "param1"), (wp, "x")}
    hold = next(d for d in diffs if d.field == "param1")
    assert (hold.sent, hold.received) == (3.0, 9.0) and hold.expected is None
    assert hold.describe() == f"seq {wp} param1: sent 3, got 9"
    assert hold.as_record() == {"seq": wp, "field": "param1", "sent": 3.0, "received": 9.0}


def test_what_copter_drops_is_a_difference_on_an_exact_autopilot() -> None:
    sent = planned()[1:]  # PX4 has no home item
    sent = [it.replace(seq=k) for k, it in enumerate(sent)]
    back = [stored_form(it, StorageModel.ARDUPILOT) for it in sent]
    diffs = verify_readback(sent, back, model=StorageModel.EXACT)
    lost = {(d.seq, d.field) for d in diffs}
    assert (1, "param2") in lost and (1, "param4") in lost  # radius and NaN yaw are kept on PX4
    d = next(d for d in diffs if (d.seq, d.field) == (1, "param4"))
    assert d.as_record()["sent"] == "NaN" and d.received == 0.0


# --- against the real firmware's read-back (tests/data/transcripts, recorded from SITL) ----------

TRANSCRIPTS = Path(__file__).resolve().parents[1] / "data" / "transcripts"


def _item(fields: dict[str, object]) -> MissionItem:
    values = {k: (math.nan if v == "NaN" else v) for k, v in fields.items()}
    return MissionItem(seq=int(values["seq"]), frame=int(values["frame"]),  # type: ignore[arg-type]
                       command=int(values["command"]), current=bool(values["current"]),
                       autocontinue=bool(values["autocontinue"]),
                       param1=float(values["param1"]), param2=float(values["param2"]),  # type: ignore[arg-type]
                       param3=float(values["param3"]), param4=float(values["param4"]),  # type: ignore[arg-type]
                       x=int(values["x"]), y=int(values["y"]), z=float(values["z"]))  # type: ignore[arg-type]


def uploads_and_read_backs(name: str) -> list[tuple[list[MissionItem], list[MissionItem]]]:
    """(items the GCS uploaded and the vehicle accepted, the next download of them) pairs."""
    messages = json.loads((TRANSCRIPTS / name).read_text())["messages"]
    pairs: list[tuple[list[MissionItem], list[MissionItem]]] = []
    sent: list[MissionItem] = []
    accepted: list[MissionItem] | None = None
    got: list[MissionItem] = []
    for m in messages:
        kind, who = m["type"], m["from"]
        if kind == "MISSION_COUNT" and who == "gcs":
            sent = []
        elif kind == "MISSION_ITEM_INT" and who == "gcs":
            sent.append(_item(m["fields"]))
        elif kind == "MISSION_ACK" and who == "vehicle" and sent:
            accepted = sent if m["fields"]["type"] == 0 else None
            sent = []
        elif kind == "MISSION_COUNT" and who == "vehicle":
            got = []
        elif kind == "MISSION_ITEM_INT" and who == "vehicle":
            got.append(_item(m["fields"]))
        elif kind == "MISSION_ACK" and who == "gcs" and got and accepted is not None:
            if len(got) == len(accepted):
                pairs.append((accepted, got))
            got = []
    return pairs


def test_real_arducopter_read_backs_verify_against_its_stored_form_and_not_as_sent() -> None:
    pairs = uploads_and_read_backs("ardupilot-mission.json")
    assert len(pairs) >= 3  # before and after home is set, and a mission with more commands
    for sent, back in pairs:
        assert verify_readback(sent, back, model=StorageModel.ARDUPILOT,
                               home=HomePolicy.VEHICLE_REPORTS) == []
        # Taken literally, the same read-back "differs": the bug issue 11 found.
        assert verify_readback(sent, back, model=StorageModel.EXACT,
                               home=HomePolicy.VEHICLE_REPORTS) != []


def test_real_px4_reads_back_what_it_was_sent() -> None:
    pairs = uploads_and_read_backs("px4-mission.json")
    assert pairs
    for sent, back in pairs:
        assert verify_readback(sent, back, model=StorageModel.EXACT) == []
