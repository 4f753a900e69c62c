"""Mission item values: enums against pymavlink, the wire conversion, comparison by meaning."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError, RemoteProtocolError
from gcs_alloc.mission import (
    HomePolicy,
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavMissionResult,
    MavMissionType,
    MeaningTolerance,
    MissionItem,
    compare_missions,
    item_from_message,
    item_to_message,
)


def wire(msg: Any) -> Any:
    """Pack with the MAVLink 2 codec and parse back, as a link would."""
    data = msg.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    (decoded,) = mavlink2.MAVLink(None).parse_buffer(data)
    return decoded


@pytest.mark.parametrize(
    ("enum", "prefix"),
    [
        (MavFrame, "MAV_FRAME_"),
        (MavCmd, "MAV_CMD_"),
        (MavMissionResult, "MAV_MISSION_"),
        (MavMissionType, "MAV_MISSION_TYPE_"),
        (MavAutopilot, "MAV_AUTOPILOT_"),
    ],
)
def test_enums_mirror_the_mavlink_definitions(enum: Any, prefix: str) -> None:
    mavlink_name = {
        MavFrame: "MAV_FRAME",
        MavCmd: "MAV_CMD",
        MavMissionResult: "MAV_MISSION_RESULT",
        MavMissionType: "MAV_MISSION_TYPE",
        MavAutopilot: "MAV_AUTOPILOT",
    }[enum]
    definitions = mavlink2.enums[mavlink_name]
    for member in enum:
        assert definitions[member.value].name == prefix + member.name, member


def test_every_mav_mission_result_is_listed() -> None:
    values = {
        k
        for k, v in mavlink2.enums["MAV_MISSION_RESULT"].items()
        if not v.name.endswith("ENUM_END")
    }
    assert values == {m.value for m in MavMissionResult}


def item(**changes: Any) -> MissionItem:
    base: dict[str, Any] = {
        "seq": 1,
        "frame": MavFrame.GLOBAL_RELATIVE_ALT_INT,
        "command": MavCmd.NAV_WAYPOINT,
        "param1": 5.0,
        "param2": 2.0,
        "param4": math.nan,
        "x": 473_977_420,
        "y": 85_455_940,
        "z": 25.5,
    }
    base.update(changes)
    return MissionItem(**base)


def test_round_trip_through_mission_item_int_is_exact() -> None:
    original = item(
        current=True, autocontinue=False, mission_type=MavMissionType.FENCE, param3=-1.25
    )
    msg = wire(item_to_message(original, target_system=7, target_component=1))
    assert msg.get_type() == "MISSION_ITEM_INT"
    assert (msg.target_system, msg.target_component) == (7, 1)
    back = item_from_message(msg)
    assert compare_missions([original], [back]) == []
    assert back.replace(param4=0.0) == original.replace(param4=0.0)  # NaN != NaN in ==
    assert math.isnan(back.param4)
    assert isinstance(back.frame, MavFrame) and isinstance(back.command, MavCmd)


def test_unknown_command_and_frame_values_are_kept_as_ints() -> None:
    msg = wire(
        mavlink2.MAVLink_mission_item_int_message(1, 1, 0, 2, 65000, 0, 1, 1, 2, 3, 4, 5, 6, 7.0, 0)
    )
    got = item_from_message(msg)
    assert got.command == 65000 and not isinstance(got.command, MavCmd)  # no MAV_CMD
    assert got.frame is MavFrame.MISSION and (got.x, got.y) == (5, 6)


def test_legacy_mission_item_floats_are_scaled_by_frame() -> None:
    global_item = wire(
        mavlink2.MAVLink_mission_item_message(
            1,
            1,
            3,
            MavFrame.GLOBAL_RELATIVE_ALT,
            MavCmd.NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            47.397742,
            8.545594,
            30.0,
            0,
        )
    )
    got = item_from_message(global_item)
    assert abs(got.x - 473_977_420) <= 40 and abs(got.y - 85_455_940) <= 40  # float32 degrees
    assert got.lat_deg == pytest.approx(47.397742, abs=4e-6)
    local_item = wire(
        mavlink2.MAVLink_mission_item_message(
            1, 1, 0, MavFrame.LOCAL_NED, MavCmd.NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 1.5, -2.25, 3.0, 0
        )
    )
    assert (item_from_message(local_item).x, item_from_message(local_item).y) == (15000, -22500)


def test_item_from_message_rejects_other_messages_and_bad_values() -> None:
    with pytest.raises(RemoteProtocolError, match="HEARTBEAT"):
        item_from_message(wire(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)))
    bad_lat = wire(
        mavlink2.MAVLink_mission_item_int_message(
            1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 950_000_000, 0, 1.0, 0
        )
    )
    with pytest.raises(RemoteProtocolError, match="latitude"):
        item_from_message(bad_lat)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"seq": -1}, "seq"),
        ({"seq": 70000}, "seq"),
        ({"x": 2**31}, "x"),
        ({"x": 910_000_000}, "latitude"),
        ({"y": -1_800_000_001}, "longitude"),
        ({"param1": "5"}, "param1"),
        ({"z": True}, "z"),
        ({"command": 1.5}, "command"),
    ],
)
def test_invalid_items_name_the_field(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        item(**changes)


def test_local_frames_do_not_check_latitude_range() -> None:
    assert item(frame=MavFrame.LOCAL_NED, x=950_000_000).x == 950_000_000


# ---------------------------------------------------------------------------- by meaning


def test_plain_and_int_frames_are_alike_but_relative_and_amsl_are_not() -> None:
    sent = [item(frame=MavFrame.GLOBAL_RELATIVE_ALT_INT), item(seq=2, frame=MavFrame.GLOBAL_INT)]
    assert (
        compare_missions(
            sent,
            [
                sent[0].replace(frame=MavFrame.GLOBAL_RELATIVE_ALT),
                sent[1].replace(frame=MavFrame.GLOBAL),
            ],
        )
        == []
    )
    (diff,) = compare_missions(sent[:1], [sent[0].replace(frame=MavFrame.GLOBAL_INT)])
    assert (diff.seq, diff.field) == (1, "frame")


def test_coordinates_alike_within_float32_rounding_but_not_metres_apart() -> None:
    sent = item()
    degrees32 = float(mavlink2.struct.unpack("<f", mavlink2.struct.pack("<f", sent.lat_deg))[0])
    rounded = sent.replace(frame=MavFrame.GLOBAL_RELATIVE_ALT, x=round(degrees32 * 1e7))
    assert rounded.x != sent.x
    assert compare_missions([sent], [rounded]) == []
    (diff,) = compare_missions([sent], [sent.replace(x=sent.x + 100)])  # ~1.1 m north
    assert (diff.field, diff.sent, diff.received) == ("x", sent.x, sent.x + 100)


def test_altitude_in_centimetres_and_params_through_float32_are_alike() -> None:
    sent = item(z=25.504, param1=0.1)
    assert (
        compare_missions(
            [sent],
            [
                sent.replace(
                    z=25.5,
                    param1=float(mavlink2.struct.unpack("<f", mavlink2.struct.pack("<f", 0.1))[0]),
                )
            ],
        )
        == []
    )
    assert [d.field for d in compare_missions([sent], [sent.replace(z=26.0)])] == ["z"]
    assert [d.field for d in compare_missions([sent], [sent.replace(param2=3.0)])] == ["param2"]


def test_nan_matches_only_nan() -> None:
    sent = item(param4=math.nan)
    assert compare_missions([sent], [sent]) == []
    assert [d.field for d in compare_missions([sent], [sent.replace(param4=0.0)])] == ["param4"]


def test_current_flag_is_not_compared() -> None:
    sent = item(current=True)
    assert compare_missions([sent], [sent.replace(current=False)]) == []


def test_ardupilot_home_item_is_taken_as_the_vehicle_reports_it() -> None:
    home = item(seq=0, frame=MavFrame.GLOBAL_INT, command=MavCmd.NAV_WAYPOINT, z=0.0)
    rest = item(seq=1)
    reported_home = home.replace(x=home.x + 12345, y=home.y - 999, z=488.2, frame=MavFrame.GLOBAL)
    received = [reported_home, rest.replace(frame=MavFrame.GLOBAL_RELATIVE_ALT)]
    assert compare_missions([home, rest], received, home=HomePolicy.VEHICLE_REPORTS) == []
    fields = {d.field for d in compare_missions([home, rest], received)}
    assert fields == {"x", "y", "z"}


def test_missing_items_and_wrong_commands_are_reported() -> None:
    sent = [item(seq=0), item(seq=1)]
    diffs = compare_missions(sent, sent[:1])
    assert [(d.seq, d.field, d.sent, d.received) for d in diffs] == [(None, "count", 2, 1)]
    (diff,) = compare_missions(sent, [sent[0], sent[1].replace(command=MavCmd.NAV_LAND)])
    assert (diff.seq, diff.field) == (1, "command")


def test_tolerance_is_configurable() -> None:
    sent = item(param1=10.0)
    coarse = sent.replace(param1=10.4, x=sent.x + 50)
    assert {d.field for d in compare_missions([sent], [coarse])} == {"param1", "x"}
    assert (
        compare_missions(
            [sent], [coarse], tolerance=MeaningTolerance(param_abs=0.5, coord_degE7=60)
        )
        == []
    )
