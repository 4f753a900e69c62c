"""The vehicle side of the mission protocol, driven by hand on a manual clock (no sockets)."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.constants import Flavour
from sitl_mock.mavlink_vocab import MavFrame, MavMissionResult
from sitl_mock.mission import (
    CurrentItemSet,
    MissionCleared,
    MissionItem,
    MissionServer,
    MissionUploaded,
    MissionUploadFailed,
)
from sitl_mock.testing import GcsCodec

SYSID = 7
HOME = MissionItem(seq=0, frame=0, command=16, x_int=473977420, y_int=85455940, z=488.0)
R = MavMissionResult


def make(flavour: Flavour = Flavour.PX4, **kw: Any) -> MissionServer:
    return MissionServer(system_id=SYSID, flavour=flavour, home_item=lambda: HOME, **kw)


gcs = GcsCodec()


def count(n: int, mission_type: int = 0) -> Any:
    return gcs(mavlink2.MAVLink_mission_count_message(SYSID, 1, n, mission_type))


def item_int(seq: int, frame: int = 6, command: int = 16, z: float = 10.0) -> Any:
    return gcs(mavlink2.MAVLink_mission_item_int_message(
        SYSID, 1, seq, frame, command, 1 if seq == 0 else 0, 1, 0.0, 2.0, 0.0, 0.0,
        473977420 + 1000 * seq, 85455940 + 1000 * seq, z + seq, 0))


def item_float(seq: int) -> Any:
    return gcs(mavlink2.MAVLink_mission_item_message(
        SYSID, 1, seq, 3, 16, 0, 1, 0.0, 2.0, 0.0, 0.0,
        47.397742 + 1e-4 * seq, 8.545594 + 1e-4 * seq, 10.0 + seq, 0))


def out_types(m: MissionServer) -> list[tuple[str, int]]:
    res = []
    for msg in m.messages_to_send():
        kind = msg.get_type()
        val = msg.type if kind == "MISSION_ACK" else getattr(msg, "seq", getattr(msg, "count", -1))
        res.append((kind, int(val)))
    return res


def events(m: MissionServer) -> list[Any]:
    out = []
    while (e := m.next_event()) is not None:
        out.append(e)
    return out


def upload(m: MissionServer, n: int, now: float = 0.0) -> list[tuple[str, int]]:
    log = []
    m.receive_message(count(n), now)
    log += out_types(m)
    for seq in range(n):
        m.receive_message(item_int(seq), now)
        log += out_types(m)
    return log


@pytest.mark.parametrize("flavour, first_kind, request_kind", [
    # PX4 starts in float mode (mavlink_mission.h ``_int_mode{false}``; transcript px4-mission)
    # and switches to MISSION_REQUEST_INT once the GCS sends MISSION_ITEM_INT.
    (Flavour.PX4, "MISSION_REQUEST", "MISSION_REQUEST_INT"),
    (Flavour.ARDUPILOT, "MISSION_REQUEST", "MISSION_REQUEST")])
def test_upload_requests_each_item_with_the_flavours_message_and_acks(flavour, first_kind,
                                                                     request_kind):
    m = make(flavour)
    log = upload(m, 3)
    assert log == [(first_kind, 0), (request_kind, 1), (request_kind, 2), ("MISSION_ACK", 0)]
    assert events(m) == [MissionUploaded(count=3)]
    assert m.stored_count == 3


def test_ack_is_addressed_to_the_uploading_gcs():
    m = make()
    m.receive_message(count(1), 0.0)
    req = m.messages_to_send()[0]
    assert (req.target_system, req.target_component) == (255, 190)


def test_legacy_mission_item_is_accepted_and_stored_as_int():
    m = make()
    m.receive_message(count(1), 0.0)
    m.messages_to_send()
    m.receive_message(item_float(0), 0.0)
    assert out_types(m) == [("MISSION_ACK", 0)]
    # MISSION_ITEM carries float32 degrees: ~4e-6 deg (40 degE7) resolution at 47 deg.
    assert abs(m.stored_item(0).x_int - 473977420) <= 40
    assert abs(m.stored_item(0).y_int - 85455940) <= 40


def test_lost_item_is_requested_again_after_the_item_timeout():
    m = make(item_timeout_s=0.25, retries=5)
    m.receive_message(count(2), 0.0)
    assert out_types(m) == [("MISSION_REQUEST", 0)]  # PX4 starts in float mode
    assert m.next_deadline() == pytest.approx(0.25)
    m.handle_timer(0.2)
    assert out_types(m) == []
    m.handle_timer(0.25)
    assert out_types(m) == [("MISSION_REQUEST", 0)]
    m.receive_message(item_int(0), 0.3)
    assert out_types(m) == [("MISSION_REQUEST_INT", 1)]
    m.receive_message(item_int(1), 0.31)
    assert out_types(m) == [("MISSION_ACK", R.ACCEPTED)]


def test_upload_gives_up_after_retries_with_operation_cancelled():
    m = make(item_timeout_s=0.25, retries=2)
    m.receive_message(count(2), 0.0)
    m.messages_to_send()
    t = 0.0
    requests = 0
    while m.next_deadline() is not None:
        t = m.next_deadline()
        m.handle_timer(t)
        out = out_types(m)
        requests += sum(1 for k, _ in out if k in ("MISSION_REQUEST", "MISSION_REQUEST_INT"))
        if ("MISSION_ACK", R.OPERATION_CANCELLED) in out:
            break
    assert requests == 2
    assert t == pytest.approx(0.75)
    assert not m.uploading
    assert events(m) == [MissionUploadFailed(result=R.OPERATION_CANCELLED)]


def test_out_of_sequence_item_is_ignored_and_the_expected_one_rerequested():
    m = make()
    m.receive_message(count(3), 0.0)
    m.messages_to_send()
    m.receive_message(item_int(0), 0.0)
    assert out_types(m) == [("MISSION_REQUEST_INT", 1)]
    m.receive_message(item_int(2), 0.01)  # ahead of sequence
    assert out_types(m) == [("MISSION_REQUEST_INT", 1)]
    m.receive_message(item_int(0), 0.02)  # a duplicate: ignored
    assert out_types(m) == []
    m.receive_message(item_int(1), 0.03)
    m.receive_message(item_int(2), 0.04)
    assert out_types(m)[-1] == ("MISSION_ACK", 0)
    assert [i.seq for i in m.items] == [0, 1, 2]


def test_a_count_again_mid_upload_px4_says_busy_and_goes_on_ardupilot_starts_over():
    # A copy of the GCS's MISSION_COUNT (the link duplicated or delayed it) after item 0:
    # PX4 (handle_mission_count, "busy, already receiving seq 1") answers MAV_MISSION_ERROR and
    # keeps the upload; ArduPilot (cancel_upload) starts it over from item 0.
    px4 = make(Flavour.PX4)
    px4.receive_message(count(3), 0.0)
    px4.messages_to_send()
    px4.receive_message(item_int(0), 0.01)
    assert out_types(px4) == [("MISSION_REQUEST_INT", 1)]
    px4.receive_message(count(3), 0.02)
    assert out_types(px4) == [("MISSION_ACK", int(R.ERROR))]
    assert px4.next_text().text == "WPM: REJ. CMD: Busy"
    px4.receive_message(item_int(1), 0.03)
    px4.receive_message(item_int(2), 0.04)
    assert out_types(px4) == [("MISSION_REQUEST_INT", 2), ("MISSION_ACK", 0)]
    assert [i.seq for i in px4.items] == [0, 1, 2]
    ap = make(Flavour.ARDUPILOT)
    ap.receive_message(count(3), 0.0)
    ap.messages_to_send()
    ap.receive_message(item_int(0), 0.01)
    ap.messages_to_send()
    ap.receive_message(count(3), 0.02)
    assert out_types(ap) == [("MISSION_REQUEST", 0)]


def test_lost_final_ack_is_sent_again_when_the_last_item_is_resent():
    m = make()
    upload(m, 2)
    m.receive_message(item_int(1), 2.0)  # the GCS timed out waiting for our ACK
    assert out_types(m) == [("MISSION_ACK", 0)]


def test_more_items_than_capacity_is_no_space():
    m = make(capacity=3)
    m.receive_message(count(4), 0.0)
    assert out_types(m) == [("MISSION_ACK", R.NO_SPACE)]
    assert not m.uploading


def test_ardupilot_refuses_uploads_with_no_space_while_booting_px4_does_not():
    ap = make(Flavour.ARDUPILOT, booting_until_s=2.0)
    ap.receive_message(count(2), 1.0)
    assert out_types(ap) == [("MISSION_ACK", R.NO_SPACE)]
    ap.receive_message(count(2), 2.5)
    assert out_types(ap) == [("MISSION_REQUEST", 0)]
    px4 = make(Flavour.PX4, booting_until_s=2.0)
    px4.receive_message(count(2), 1.0)
    assert out_types(px4) == [("MISSION_REQUEST", 0)]  # PX4 starts in float mode


@pytest.mark.parametrize("frame, command, result", [
    (MavFrame.LOCAL_NED, 16, R.UNSUPPORTED_FRAME),
    (MavFrame.GLOBAL_TERRAIN_ALT_INT, 16, R.UNSUPPORTED_FRAME),
    (6, 31000, R.UNSUPPORTED),  # MAV_CMD_WAYPOINT_USER_1
])
def test_unsupported_frame_or_command_ends_the_upload_with_an_error_ack(frame, command, result):
    m = make()
    m.receive_message(count(2), 0.0)
    m.messages_to_send()
    m.receive_message(item_int(0, frame=frame, command=command), 0.0)
    assert out_types(m) == [("MISSION_ACK", result)]
    assert not m.uploading and m.stored_count == 0


@pytest.mark.parametrize("mission_type", [1, 2])
def test_fence_and_rally_are_unsupported(mission_type):
    m = make()
    m.receive_message(count(2, mission_type=mission_type), 0.0)
    out = m.messages_to_send()
    assert [(o.get_type(), o.type, o.mission_type) for o in out] == [
        ("MISSION_ACK", R.UNSUPPORTED, mission_type)]
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_list_message(SYSID, 1, mission_type)), 0)
    assert out_types(m) == [("MISSION_ACK", R.UNSUPPORTED)]


def test_px4_download_returns_items_unchanged_with_int_and_legacy_requests():
    m = make()
    upload(m, 3)
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_list_message(SYSID, 1, 0)), 1.0)
    assert out_types(m) == [("MISSION_COUNT", 3)]
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_int_message(SYSID, 1, 1, 0)), 1.0)
    (it,) = m.messages_to_send()
    assert it.get_type() == "MISSION_ITEM_INT"
    assert (it.seq, it.frame, it.x, it.y, it.z, it.param2) == (1, 6, 473978420, 85456940, 11.0, 2.0)
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_message(SYSID, 1, 2, 0)), 1.0)
    (legacy,) = m.messages_to_send()
    assert legacy.get_type() == "MISSION_ITEM"
    assert legacy.x == pytest.approx(47.397942) and legacy.y == pytest.approx(8.545794)


def test_ardupilot_reads_back_home_at_seq0_plain_frames_and_rounded_altitude():
    m = make(Flavour.ARDUPILOT)
    m.receive_message(count(3), 0.0)
    m.messages_to_send()
    for seq in range(3):
        m.receive_message(item_int(seq, z=10.123456), 0.0)
    assert out_types(m)[-1] == ("MISSION_ACK", 0)
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_list_message(SYSID, 1, 0)), 1.0)
    assert out_types(m) == [("MISSION_COUNT", 3)]
    got = []
    for seq in range(3):
        m.receive_message(gcs(mavlink2.MAVLink_mission_request_int_message(SYSID, 1, seq, 0)), 1.0)
        got += m.messages_to_send()
    home, first, second = got
    assert (home.frame, home.x, home.y, home.z) == (0, HOME.x_int, HOME.y_int, HOME.z)
    assert first.frame == MavFrame.GLOBAL_RELATIVE_ALT  # uploaded as 6, read back as 3
    assert first.z == pytest.approx(11.12, abs=1e-6)  # stored in centimetres
    assert second.frame == 3


def test_download_of_a_seq_beyond_the_count_is_invalid_sequence():
    m = make()
    upload(m, 1)
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_int_message(SYSID, 1, 5, 0)), 1.0)
    assert out_types(m) == [("MISSION_ACK", R.INVALID_SEQUENCE)]


def test_empty_ardupilot_mission_still_reads_back_home():
    # A fresh ArduCopter answers MISSION_REQUEST_LIST with count 0 (transcript ardupilot-mission)
    # but still reads seq 0 back as home (MissionItemProtocol_Waypoints::get_item).
    m = make(Flavour.ARDUPILOT)
    assert m.count == 0
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_int_message(SYSID, 1, 0, 0)), 0.0)
    (item,) = m.messages_to_send()
    assert item.get_type() == "MISSION_ITEM_INT" and item.x == HOME.x_int


def test_clear_all_empties_and_acks():
    m = make()
    upload(m, 2)
    events(m)
    m.receive_message(gcs(mavlink2.MAVLink_mission_clear_all_message(SYSID, 1, 0)), 1.0)
    assert out_types(m) == [("MISSION_ACK", 0)]
    assert m.count == 0
    assert events(m) == [MissionCleared()]


def test_empty_upload_clears():
    m = make()
    upload(m, 2)
    events(m)
    m.receive_message(count(0), 1.0)
    assert out_types(m) == [("MISSION_ACK", 0)]
    assert m.count == 0 and events(m) == [MissionCleared()]


def test_set_current_moves_the_current_item_and_ignores_invalid_seq():
    m = make()
    upload(m, 3)
    events(m)
    m.receive_message(gcs(mavlink2.MAVLink_mission_set_current_message(SYSID, 1, 2)), 1.0)
    assert m.current_seq == 2 and events(m) == [CurrentItemSet(seq=2)]
    m.receive_message(gcs(mavlink2.MAVLink_mission_set_current_message(SYSID, 1, 9)), 1.0)
    assert m.current_seq == 2 and events(m) == [CurrentItemSet(seq=2)]


def test_reject_fault_answers_count_with_the_chosen_result():
    m = make(reject_result=R.DENIED)
    m.receive_message(count(2), 0.0)
    assert out_types(m) == [("MISSION_ACK", R.DENIED)]
    assert events(m) == [MissionUploadFailed(result=R.DENIED)]


def test_px4_upload_is_atomic_ardupilot_is_not():
    for flavour, expected_seq1_z in ((Flavour.PX4, 11.0), (Flavour.ARDUPILOT, 51.0)):
        m = make(flavour, retries=0)
        upload(m, 3)
        m.receive_message(count(3), 1.0)
        m.messages_to_send()
        m.receive_message(item_int(0, z=50.0), 1.0)
        m.receive_message(item_int(1, z=50.0), 1.0)
        m.messages_to_send()
        m.handle_timer(5.0)  # item 2 never comes: the upload fails
        assert out_types(m) == [("MISSION_ACK", R.OPERATION_CANCELLED)]
        assert m.stored_item(1).z == expected_seq1_z, flavour


def test_second_gcs_is_denied_while_an_upload_is_in_progress():
    m = make()
    m.receive_message(count(2), 0.0)
    m.messages_to_send()
    other = GcsCodec(system_id=254, component_id=190)
    m.receive_message(other(mavlink2.MAVLink_mission_count_message(SYSID, 1, 2, 0)), 0.01)
    assert out_types(m) == [("MISSION_ACK", R.DENIED)]
    assert m.uploading


def test_messages_for_another_system_are_not_ours():
    m = make()
    msg = gcs(mavlink2.MAVLink_mission_count_message(SYSID + 1, 1, 2, 0))
    assert m.receive_message(msg, 0.0) is False
    assert m.messages_to_send() == []


def test_final_ack_and_download_count_carry_the_plans_opaque_id_on_the_wire():
    import struct
    m = make()
    m.receive_message(count(2), 0.0)
    m.messages_to_send()
    m.receive_message(item_int(0), 0.0)
    m.messages_to_send()
    m.receive_message(item_int(1), 0.0)
    (ack,) = m.messages_to_send()
    enc = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    wire = ack.pack(enc)
    payload_len = wire[1]
    assert payload_len == 8  # 4 base bytes + uint32 opaque_id extension
    (opaque,) = struct.unpack("<I", wire[10 + 4:10 + 8])
    assert opaque != 0 and opaque == m.opaque_id
    # pymavlink's own (older) decoder still reads it.
    decoded = mavlink2.MAVLink(None).parse_buffer(wire)[0]
    assert decoded.get_type() == "MISSION_ACK" and decoded.type == 0
    m.receive_message(gcs(mavlink2.MAVLink_mission_request_list_message(SYSID, 1, 0)), 1.0)
    (cnt,) = m.messages_to_send()
    wire = cnt.pack(enc)
    assert struct.unpack("<I", wire[10 + 5:10 + 9])[0] == opaque
    # Another plan, another id; cleared, none.
    upload(m, 3)
    assert m.opaque_id not in (0, opaque)
    m.receive_message(gcs(mavlink2.MAVLink_mission_clear_all_message(SYSID, 1, 0)), 2.0)
    assert m.opaque_id == 0
