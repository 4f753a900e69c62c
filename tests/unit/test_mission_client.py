"""The sans-I/O mission-protocol client, driven deterministically (aioquic style).

A tiny scripted vehicle lives in this file (not sitl_mock: that is the daemon's independent
peer). Every message crosses a fake wire through the real MAVLink 2 codec (pack, then parse),
time only moves when the harness advances it, and a packet is "lost" by not delivering it.
"""

from __future__ import annotations

import ast
import math
import random
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import GcsAllocError, InputError, LocalProtocolError, RemoteProtocolError
from gcs_alloc.mission import (
    ClearSucceeded,
    DownloadSucceeded,
    FailureReason,
    Fault,
    MavCmd,
    MavFrame,
    MavMissionResult,
    MavMissionType,
    MissionClient,
    MissionItem,
    MissionProtocolConfig,
    Operation,
    RoundTripEstimate,
    TransferFailed,
    UploadSucceeded,
    item_from_message,
    item_to_message,
)

GCS_SYSTEM, GCS_COMPONENT = 250, 190
VEHICLE_SYSTEM, VEHICLE_COMPONENT = 1, 1


def sample_items(
    count: int = 4, mission_type: int = MavMissionType.MISSION
) -> tuple[MissionItem, ...]:
    """Items whose floats survive float32 exactly, so that equality is exact."""
    return tuple(
        MissionItem(
            seq=seq,
            frame=MavFrame.GLOBAL_RELATIVE_ALT_INT,
            command=MavCmd.NAV_TAKEOFF if seq == 0 else MavCmd.NAV_WAYPOINT,
            current=seq == 0,
            param1=float(seq),
            param2=2.5,
            x=473_977_420 + 1000 * seq,
            y=85_455_940 - 1000 * seq,
            z=20.0 + seq,
            mission_type=mission_type,
        )
        for seq in range(count)
    )


# ---------------------------------------------------------------------------- scripted vehicle


class ScriptedVehicle:
    """The vehicle side of the mission protocol, as small as these tests need.

    ``flavour="mavsdk"`` requests with MISSION_REQUEST_INT and ignores items it did not ask for;
    ``"px4"`` also re-acknowledges a repeated last item after an upload; ``"ardupilot"`` requests
    with the legacy MISSION_REQUEST, NACKs unexpected items with INVALID_SEQUENCE, reports frame
    6 as 3 and puts its own home at seq 0 when read back. ``refuse_count`` answers MISSION_COUNT with
    that MAV_MISSION_RESULT; ``nack_after`` = (seq, result) answers that item with an error ACK.
    """

    def __init__(
        self,
        *,
        system: int = VEHICLE_SYSTEM,
        component: int = VEHICLE_COMPONENT,
        flavour: str = "mavsdk",
        stored: Sequence[MissionItem] = (),
        refuse_count: int | None = None,
        nack_after: tuple[int, int] | None = None,
        home: MissionItem | None = None,
        item_timeout_s: float = 0.25,
        max_retries: int = 5,
        mission_type: int = MavMissionType.MISSION,
    ) -> None:
        self.system, self.component, self.flavour = system, component, flavour
        self.stored: list[MissionItem] = list(stored)
        self.refuse_count, self.nack_after, self.home = refuse_count, nack_after, home
        self.item_timeout_s, self.max_retries = item_timeout_s, max_retries
        self.mission_type = mission_type
        self.state = "idle"
        self.deadline: float | None = None
        self.requests: Counter[int] = Counter()
        self.acks_received: list[int] = []
        self.clears = 0
        self.items_received: list[str] = []
        self._incoming: list[MissionItem] = []
        self._expected_count = 0
        self._retries = 0
        self._peer = (GCS_SYSTEM, GCS_COMPONENT)

    # Messages in, replies out.
    def receive(self, msg: Any, now_s: float) -> list[Any]:
        if getattr(msg, "target_system", self.system) not in (0, self.system):
            return []
        if int(getattr(msg, "mission_type", 0)) != self.mission_type:
            return []
        self._peer = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            if self.refuse_count is not None:
                return [self._ack(self.refuse_count)]
            self._incoming, self._expected_count = [], int(msg.count)
            self.state, self._retries = "receiving", 0
            return [self._request(0, now_s)]
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self.items_received.append(kind)
            if kind == "MISSION_ITEM":  # legacy items are ignored (as MAVSDK does)
                return []
            if self.state != "receiving":
                last = len(self.stored) - 1
                if self.flavour == "px4" and self.stored and msg.seq == last:
                    return [self._ack(MavMissionResult.ACCEPTED)]  # "our ACK got lost"
                if self.flavour == "ardupilot":
                    return [self._ack(MavMissionResult.INVALID_SEQUENCE)]
                return []
            expected = len(self._incoming)
            if msg.seq != expected:
                return (
                    [self._ack(MavMissionResult.INVALID_SEQUENCE)]
                    if self.flavour == "ardupilot"
                    else []
                )
            if self.nack_after is not None and msg.seq == self.nack_after[0]:
                self.state, self.deadline = "idle", None
                return [self._ack(self.nack_after[1])]
            self._incoming.append(item_from_message(msg))
            self._retries = 0
            if len(self._incoming) == self._expected_count:
                self.stored, self.state, self.deadline = self._incoming, "idle", None
                return [self._ack(MavMissionResult.ACCEPTED)]
            return [self._request(expected + 1, now_s)]
        if kind == "MISSION_REQUEST_LIST":
            self.state = "sending"
            return [
                mavlink2.MAVLink_mission_count_message(
                    *self._peer, count=len(self.stored), mission_type=self.mission_type
                )
            ]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and self.state == "sending":
            seq = int(msg.seq)
            if seq >= len(self.stored):
                return [self._ack(MavMissionResult.INVALID_SEQUENCE)]
            return [
                item_to_message(
                    self._report(seq), target_system=self._peer[0], target_component=self._peer[1]
                )
            ]
        if kind == "MISSION_ACK":
            self.acks_received.append(int(msg.type))
            if self.state == "sending":
                self.state = "idle"
            return []
        if kind == "MISSION_CLEAR_ALL":
            self.clears += 1
            self.stored = []
            return [self._ack(MavMissionResult.ACCEPTED)]
        return []

    def handle_timer(self, now_s: float) -> list[Any]:
        if self.deadline is None or now_s < self.deadline:
            return []
        if self._retries >= self.max_retries:
            self.state, self.deadline = "idle", None  # the vehicle gives up too
            return []
        self._retries += 1
        return [self._request(len(self._incoming), now_s)]

    def _report(self, seq: int) -> MissionItem:
        item = self.stored[seq]
        if self.flavour != "ardupilot":
            return item
        if seq == 0 and self.home is not None:
            return self.home
        if item.frame == MavFrame.GLOBAL_RELATIVE_ALT_INT:
            return item.replace(frame=MavFrame.GLOBAL_RELATIVE_ALT)
        return item

    def _request(self, seq: int, now_s: float) -> Any:
        self.requests[seq] += 1
        self.deadline = now_s + self.item_timeout_s
        cls = (
            mavlink2.MAVLink_mission_request_message
            if self.flavour == "ardupilot"
            else mavlink2.MAVLink_mission_request_int_message
        )
        return cls(*self._peer, seq=seq, mission_type=self.mission_type)

    def _ack(self, result: int) -> Any:
        return mavlink2.MAVLink_mission_ack_message(
            *self._peer, type=int(result), mission_type=self.mission_type
        )


# ---------------------------------------------------------------------------- the fake wire

Drop = Callable[[str, Any], bool]


class Wire:
    """Client and vehicle joined by a zero-latency wire through the real codec.

    ``drop(direction, msg)`` returns True to lose a packet; direction is "up" (to the vehicle)
    or "down" (to the GCS). Time moves only in :meth:`run`, from deadline to deadline.
    """

    def __init__(
        self, client: MissionClient, vehicle: ScriptedVehicle, drop: Drop | None = None
    ) -> None:
        self.client, self.vehicle = client, vehicle
        self.drop: Drop = drop or (lambda direction, msg: False)
        self.now = 0.0
        self.sent_up: list[Any] = []
        self.sent_down: list[Any] = []
        self._gcs = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self._veh = mavlink2.MAVLink(None, srcSystem=vehicle.system, srcComponent=vehicle.component)

    @staticmethod
    def carry(msg: Any, codec: Any) -> Any:
        data = msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        (decoded,) = mavlink2.MAVLink(None).parse_buffer(data)
        return decoded

    def down(self, messages: list[Any]) -> None:
        for msg in messages:
            self.sent_down.append(msg)
            if not self.drop("down", msg):
                self.client.receive_message(self.carry(msg, self._veh), self.now)

    def flush(self) -> None:
        while True:
            outgoing = self.client.messages_to_send()
            if not outgoing:
                return
            for msg in outgoing:
                self.sent_up.append(msg)
                if not self.drop("up", msg):
                    self.down(self.vehicle.receive(self.carry(msg, self._gcs), self.now))

    def run(self, limit_s: float = 120.0) -> Any:
        while True:
            self.flush()
            event = self.client.next_event()
            if event is not None:
                return event
            deadlines = [
                d for d in (self.client.next_deadline(), self.vehicle.deadline) if d is not None
            ]
            assert deadlines, "nothing left to wait for and no event"
            self.now = max(self.now, min(deadlines))
            assert self.now <= limit_s, "transfer did not end"
            self.client.handle_timer(self.now)
            self.down(self.vehicle.handle_timer(self.now))


def make_client(**kwargs: Any) -> MissionClient:
    return MissionClient(
        own_system=GCS_SYSTEM,
        own_component=GCS_COMPONENT,
        target_system=kwargs.pop("target_system", VEHICLE_SYSTEM),
        target_component=kwargs.pop("target_component", VEHICLE_COMPONENT),
        **kwargs,
    )


def upload(
    items: Sequence[MissionItem], vehicle: ScriptedVehicle, drop: Drop | None = None, **kw: Any
) -> tuple[Any, Wire]:
    client = make_client(**kw)
    wire = Wire(client, vehicle, drop)
    client.start_upload(items, wire.now)
    return wire.run(), wire


def drop_nth(kind: str, direction: str, nth: set[int]) -> Drop:
    """Lose the listed occurrences (0-based) of ``kind`` travelling in ``direction``."""
    seen = Counter[str]()

    def drop(d: str, msg: Any) -> bool:
        if d != direction or msg.get_type() != kind:
            return False
        seen[kind] += 1
        return seen[kind] - 1 in nth

    return drop


# ---------------------------------------------------------------------------- happy paths


def test_upload_happy_path_delivers_every_item_exactly() -> None:
    items = sample_items(5)
    vehicle = ScriptedVehicle()
    event, wire = upload(items, vehicle)
    assert event == UploadSucceeded(item_count=5, attempts=1, retries=0, duration_s=0.0)
    assert tuple(vehicle.stored) == items
    assert [m.get_type() for m in wire.sent_up] == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * 5
    assert wire.sent_up[0].count == 5
    assert not wire.client.busy and wire.client.next_deadline() is None


def test_download_happy_path_returns_items_and_sends_final_ack() -> None:
    items = sample_items(3)
    vehicle = ScriptedVehicle(stored=items)
    client = make_client()
    wire = Wire(client, vehicle)
    client.start_download(0.0)
    event = wire.run()
    assert isinstance(event, DownloadSucceeded)
    assert event.items == items
    assert vehicle.acks_received == [MavMissionResult.ACCEPTED]
    requests = [m for m in wire.sent_up if m.get_type().startswith("MISSION_REQUEST")]
    assert [m.get_type() for m in requests] == ["MISSION_REQUEST_LIST"] + [
        "MISSION_REQUEST_INT"
    ] * 3
    assert [m.seq for m in requests[1:]] == [0, 1, 2]


def test_download_of_empty_mission_acks_and_returns_no_items() -> None:
    vehicle = ScriptedVehicle(stored=())
    client = make_client()
    wire = Wire(client, vehicle)
    client.start_download(0.0)
    event = wire.run()
    assert isinstance(event, DownloadSucceeded) and event.items == ()
    assert vehicle.acks_received == [MavMissionResult.ACCEPTED]


def test_clear_happy_path() -> None:
    vehicle = ScriptedVehicle(stored=sample_items(2))
    client = make_client()
    wire = Wire(client, vehicle)
    client.start_clear(0.0)
    assert wire.run() == ClearSucceeded(attempts=1, retries=0, duration_s=0.0)
    assert vehicle.stored == [] and vehicle.clears == 1


def test_upload_then_download_round_trip_through_the_same_client() -> None:
    items = sample_items(4)
    vehicle = ScriptedVehicle()
    client = make_client()
    wire = Wire(client, vehicle)
    client.start_upload(items, wire.now)
    assert isinstance(wire.run(), UploadSucceeded)
    client.start_download(wire.now)
    event = wire.run()
    assert isinstance(event, DownloadSucceeded) and event.items == items


# ---------------------------------------------------------------------------- losses and retries


def test_lost_count_is_resent_after_the_protocol_timeout() -> None:
    event, _ = upload(sample_items(3), ScriptedVehicle(), drop_nth("MISSION_COUNT", "up", {0}))
    assert isinstance(event, UploadSucceeded)
    assert (event.attempts, event.retries) == (2, 1)
    assert event.duration_s == pytest.approx(1.5)


def test_every_count_lost_fails_after_max_retries_with_timeout() -> None:
    vehicle = ScriptedVehicle()
    event, _ = upload(sample_items(3), vehicle, lambda d, m: d == "up")
    assert isinstance(event, TransferFailed)
    assert event.operation is Operation.UPLOAD
    assert (event.reason, event.fault, event.result) == (FailureReason.TIMEOUT, Fault.REMOTE, None)
    assert event.attempts == 6 and event.retries == 5  # 1 + 5 retries, spec default
    assert event.duration_s == pytest.approx(6 * 1.5)
    assert event.retry_later
    assert isinstance(event.to_exception(), RemoteProtocolError)


def test_retry_and_timeout_settings_are_configurable() -> None:
    config = MissionProtocolConfig(timeout_s=0.5, item_timeout_s=0.1, max_retries=2)
    event, _ = upload(sample_items(2), ScriptedVehicle(), lambda d, m: d == "up", config=config)
    assert isinstance(event, TransferFailed)
    assert event.attempts == 3 and event.duration_s == pytest.approx(1.5)


def test_lost_request_is_recovered_by_the_vehicle_re_requesting() -> None:
    vehicle = ScriptedVehicle()
    event, _ = upload(sample_items(4), vehicle, drop_nth("MISSION_REQUEST_INT", "down", {2}))
    assert isinstance(event, UploadSucceeded)
    assert vehicle.requests[2] == 2  # asked twice; the client only heard it once
    assert event.retries == 0
    assert event.duration_s == pytest.approx(0.25)


def test_lost_item_is_sent_again_and_counted_as_a_retry() -> None:
    vehicle = ScriptedVehicle()
    items = sample_items(4)
    event, wire = upload(items, vehicle, drop_nth("MISSION_ITEM_INT", "up", {1, 2}))
    assert isinstance(event, UploadSucceeded)
    assert event.retries == 2
    assert tuple(vehicle.stored) == items
    assert [m.seq for m in wire.sent_up if m.get_type() == "MISSION_ITEM_INT"] == [0, 1, 1, 1, 2, 3]


#: The spec's fixed waits (no adaptive timeout): min_timeout_s = timeout_s.
SPEC_WAITS = MissionProtocolConfig(min_timeout_s=1.5)
#: After the zero-latency wire's first reply the adaptive wait is its floor, 0.2 s, doubled at
#: each resend up to 1.5 s: resends 0.2, 0.6, 1.4, 2.9, 4.4, 5.9, 7.4 and 8.9 s after the last
#: item, and the give-up at 9 s, as with fixed waits (6 × 1.5 s).
ADAPTIVE_RESENDS = 8


@pytest.mark.parametrize("flavour", ["mavsdk", "ardupilot"])
@pytest.mark.parametrize(("config", "resends"), [(SPEC_WAITS, 5), (None, ADAPTIVE_RESENDS)])
def test_lost_final_ack_times_out_but_says_the_vehicle_may_have_the_mission(
        flavour: str, config: MissionProtocolConfig | None, resends: int) -> None:
    items = sample_items(3)
    vehicle = ScriptedVehicle(flavour=flavour)
    event, wire = upload(items, vehicle, drop_nth("MISSION_ACK", "down", {0}), config=config)
    assert isinstance(event, TransferFailed)
    assert event.reason is FailureReason.TIMEOUT
    assert (event.items_sent, event.item_count) == (3, 3) and event.maybe_accepted
    assert "may have the mission" in event.detail
    assert event.duration_s == pytest.approx(6 * 1.5)  # the same patience either way
    # The last item was offered again on each timeout.
    assert [m.seq for m in wire.sent_up if m.get_type() == "MISSION_ITEM_INT"] == [0, 1, 2] + [
        2
    ] * resends
    assert tuple(vehicle.stored) == items  # which is why the daemon verifies by downloading


@pytest.mark.parametrize(("config", "wait_s"), [(SPEC_WAITS, 1.5), (None, 0.2)])
def test_lost_final_ack_is_recovered_from_a_vehicle_that_re_acks_the_last_item(
        config: MissionProtocolConfig | None, wait_s: float) -> None:
    items = sample_items(3)
    vehicle = ScriptedVehicle(flavour="px4")
    event, _ = upload(items, vehicle, drop_nth("MISSION_ACK", "down", {0}), config=config)
    assert isinstance(event, UploadSucceeded)
    assert event.retries == 1 and event.duration_s == pytest.approx(wait_s)


@pytest.mark.parametrize(("config", "wait_s"), [(SPEC_WAITS, 1.5), (None, 0.2)])
def test_last_item_lost_and_vehicle_silent_is_recovered_by_resending_it(
        config: MissionProtocolConfig | None, wait_s: float) -> None:
    # The last item is lost and so are all of the vehicle's re-requests for it.
    items = sample_items(3)
    vehicle = ScriptedVehicle(max_retries=10)

    last_item_sends: list[Any] = []

    def drop(direction: str, msg: Any) -> bool:
        if direction == "up" and msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 2:
            last_item_sends.append(msg)
            return len(last_item_sends) == 1
        return (
            direction == "down"
            and msg.get_type() == "MISSION_REQUEST_INT"
            and msg.seq == 2
            and vehicle.requests[2] > 1
        )

    event, _ = upload(items, vehicle, drop, config=config)
    assert isinstance(event, UploadSucceeded) and tuple(vehicle.stored) == items
    assert len(last_item_sends) == 2 and event.duration_s == pytest.approx(wait_s)


def test_download_lost_request_list_and_count_are_retried() -> None:
    items = sample_items(2)
    for kind, direction in (("MISSION_REQUEST_LIST", "up"), ("MISSION_COUNT", "down")):
        client = make_client()
        wire = Wire(client, ScriptedVehicle(stored=items), drop_nth(kind, direction, {0}))
        client.start_download(0.0)
        event = wire.run()
        assert isinstance(event, DownloadSucceeded) and event.items == items, kind
        assert (event.attempts, event.retries) == (2, 1), kind
        assert event.duration_s == pytest.approx(1.5), kind


def test_download_lost_item_is_re_requested_after_the_item_timeout() -> None:
    items = sample_items(3)
    client = make_client()
    wire = Wire(client, ScriptedVehicle(stored=items), drop_nth("MISSION_ITEM_INT", "down", {1}))
    client.start_download(0.0)
    event = wire.run()
    assert isinstance(event, DownloadSucceeded) and event.items == items
    assert event.retries == 1
    assert event.duration_s == pytest.approx(0.25)
    assert [m.seq for m in wire.sent_up if m.get_type() == "MISSION_REQUEST_INT"] == [0, 1, 1, 2]


def test_download_all_items_lost_fails_with_timeout() -> None:
    client = make_client()
    wire = Wire(
        client,
        ScriptedVehicle(stored=sample_items(3)),
        lambda d, m: m.get_type() == "MISSION_ITEM_INT",
    )
    client.start_download(0.0)
    event = wire.run()
    assert isinstance(event, TransferFailed)
    assert (event.operation, event.reason) == (Operation.DOWNLOAD, FailureReason.TIMEOUT)
    assert event.retries == 5 and event.duration_s == pytest.approx(6 * 0.25)
    assert "item 0 of 3" in event.detail


def test_download_with_lost_final_ack_still_succeeds_locally() -> None:
    items = sample_items(2)
    vehicle = ScriptedVehicle(stored=items)
    client = make_client()
    wire = Wire(client, vehicle, lambda d, m: m.get_type() == "MISSION_ACK")
    client.start_download(0.0)
    event = wire.run()
    assert isinstance(event, DownloadSucceeded) and event.items == items
    assert vehicle.acks_received == []


def test_clear_lost_ack_is_retried() -> None:
    vehicle = ScriptedVehicle(stored=sample_items(1))
    client = make_client()
    wire = Wire(client, vehicle, drop_nth("MISSION_ACK", "down", {0}))
    client.start_clear(0.0)
    event = wire.run()
    assert event == ClearSucceeded(attempts=2, retries=1, duration_s=1.5)
    assert vehicle.clears == 2


@pytest.mark.parametrize("loss", [0.2, 0.4])
def test_random_loss_never_yields_a_wrong_mission(loss: float) -> None:
    """Seeded loss both ways: success means the vehicle holds exactly our items."""
    items = sample_items(8)
    outcomes = Counter[str]()
    for seed in range(60):
        rng = random.Random(seed)

        def lossy(direction: str, msg: Any, rng: random.Random = rng) -> bool:
            return rng.random() < loss

        vehicle = ScriptedVehicle(flavour="px4")
        event, _ = upload(items, vehicle, lossy)
        if isinstance(event, UploadSucceeded):
            assert tuple(vehicle.stored) == items, seed
            outcomes["ok"] += 1
        else:
            assert isinstance(event, TransferFailed) and event.reason is FailureReason.TIMEOUT, seed
            if event.maybe_accepted:
                outcomes["maybe"] += 1
            else:
                outcomes["timeout"] += 1
    if loss == 0.2:
        assert outcomes["ok"] >= 58, outcomes  # the spec's retries carry 20 % loss


# ---------------------------------------------------------------------------- odd vehicles


def test_legacy_mission_request_is_answered_with_mission_item_int() -> None:
    items = sample_items(3)
    vehicle = ScriptedVehicle(flavour="ardupilot")
    event, wire = upload(items, vehicle)
    assert isinstance(event, UploadSucceeded)
    assert set(vehicle.items_received) == {"MISSION_ITEM_INT"}
    assert all(m.get_type() != "MISSION_ITEM" for m in wire.sent_up)
    assert tuple(vehicle.stored) == items


def test_duplicate_and_out_of_order_requests_are_answered_with_the_asked_item() -> None:
    items = sample_items(4)
    client = make_client()
    client.start_upload(items, 0.0)
    client.messages_to_send()

    def request(seq: int) -> Any:
        msg = mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, GCS_COMPONENT, seq, 0)
        return Wire.carry(
            msg, mavlink2.MAVLink(None, srcSystem=VEHICLE_SYSTEM, srcComponent=VEHICLE_COMPONENT)
        )

    for seq in (0, 0, 2, 1, 3):
        client.receive_message(request(seq), 0.1)
    sent = client.messages_to_send()
    assert [(m.get_type(), m.seq) for m in sent] == [
        ("MISSION_ITEM_INT", s) for s in (0, 0, 2, 1, 3)
    ]
    assert all(
        (m.target_system, m.target_component) == (VEHICLE_SYSTEM, VEHICLE_COMPONENT) for m in sent
    )
    ack = mavlink2.MAVLink_mission_ack_message(
        GCS_SYSTEM, GCS_COMPONENT, MavMissionResult.ACCEPTED, 0
    )
    client.receive_message(
        Wire.carry(ack, mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)), 0.2
    )
    event = client.next_event()
    assert isinstance(event, UploadSucceeded) and event.retries == 1


def test_ardupilot_nack_for_out_of_sequence_item_is_not_fatal() -> None:
    # Deliver item 1 twice (a duplicate request): ArduPilot NACKs the stale copy and goes on.
    items = sample_items(3)
    vehicle = ScriptedVehicle(flavour="ardupilot")
    client = make_client()
    wire = Wire(client, vehicle)
    client.start_upload(items, 0.0)
    wire.flush()  # whole upload done at once; now replay a stale item to a second upload
    assert isinstance(client.next_event(), UploadSucceeded)
    client.start_upload(items, 1.0)
    count = client.messages_to_send()
    wire.down(vehicle.receive(Wire.carry(count[0], wire._gcs), 1.0))  # vehicle asks for 0
    (item0,) = client.messages_to_send()
    stale = item_to_message(items[2], target_system=1, target_component=1)
    wire.down(vehicle.receive(Wire.carry(stale, wire._gcs), 1.0))  # out of order -> NACK 13
    assert client.busy
    wire.down(vehicle.receive(Wire.carry(item0, wire._gcs), 1.0))
    wire.now = 1.0
    event = wire.run()
    assert isinstance(event, UploadSucceeded)
    assert event.retries == 1  # the INVALID_SEQUENCE NACK
    assert tuple(vehicle.stored) == items


@pytest.mark.parametrize(
    ("result", "retry_later"),
    [
        (MavMissionResult.DENIED, False),
        (MavMissionResult.NO_SPACE, True),
    ],
)
def test_error_ack_to_count_ends_the_upload_with_its_result(
    result: MavMissionResult, retry_later: bool
) -> None:
    event, wire = upload(sample_items(3), ScriptedVehicle(refuse_count=result))
    assert isinstance(event, TransferFailed)
    assert (event.reason, event.fault, event.result) == (
        FailureReason.ERROR_ACK,
        Fault.REMOTE,
        result,
    )
    assert event.result is result  # the enum, for the daemon's log
    assert event.retry_later is retry_later
    assert event.attempts == 1 and event.duration_s == 0.0
    assert [m.get_type() for m in wire.sent_up] == ["MISSION_COUNT"]
    assert result.name in str(event.to_exception())


def test_error_ack_in_the_middle_of_an_upload_ends_it() -> None:
    vehicle = ScriptedVehicle(nack_after=(1, MavMissionResult.INVALID_PARAM1))
    event, _ = upload(sample_items(4), vehicle)
    assert isinstance(event, TransferFailed)
    assert event.result == MavMissionResult.INVALID_PARAM1
    assert event.items_sent == 2


def test_error_ack_to_download_and_clear() -> None:
    for start in ("start_download", "start_clear"):
        client = make_client()
        client.__getattribute__(start)(0.0)
        client.messages_to_send()
        ack = mavlink2.MAVLink_mission_ack_message(
            GCS_SYSTEM, GCS_COMPONENT, MavMissionResult.DENIED, 0
        )
        client.receive_message(
            Wire.carry(ack, mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)), 0.5
        )
        event = client.next_event()
        assert isinstance(event, TransferFailed), start
        assert event.result == MavMissionResult.DENIED and event.duration_s == 0.5, start


def test_request_beyond_the_count_is_a_remote_protocol_violation() -> None:
    client = make_client()
    client.start_upload(sample_items(2), 0.0)
    client.messages_to_send()
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    for seq in (0, 5):
        msg = mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, GCS_COMPONENT, seq, 0)
        client.receive_message(Wire.carry(msg, codec), 0.0)
    event = client.next_event()
    assert isinstance(event, TransferFailed)
    assert (event.reason, event.fault) == (FailureReason.PROTOCOL_VIOLATION, Fault.REMOTE)
    sent = client.messages_to_send()
    assert (
        sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == MavMissionResult.INVALID_SEQUENCE
    )


def test_stale_request_before_the_first_one_is_ignored() -> None:
    client = make_client()
    client.start_upload(sample_items(2), 0.0)
    client.messages_to_send()
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, GCS_COMPONENT, 7, 0)
    client.receive_message(Wire.carry(msg, codec), 0.0)
    assert client.busy and client.messages_to_send() == [] and client.ignored_messages == 1


def test_stale_accepted_ack_before_all_items_is_ignored() -> None:
    client = make_client()
    client.start_upload(sample_items(2), 0.0)
    client.messages_to_send()
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    ack = mavlink2.MAVLink_mission_ack_message(
        GCS_SYSTEM, GCS_COMPONENT, MavMissionResult.ACCEPTED, 0
    )
    client.receive_message(Wire.carry(ack, codec), 0.0)
    assert client.busy and client.next_event() is None


def test_download_ignores_out_of_order_items_and_converts_legacy_items() -> None:
    client = make_client()
    client.start_download(0.0)
    client.messages_to_send()
    codec = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    count = mavlink2.MAVLink_mission_count_message(GCS_SYSTEM, GCS_COMPONENT, 2, 0)
    client.receive_message(Wire.carry(count, codec), 0.0)
    items = sample_items(2)
    client.receive_message(
        Wire.carry(item_to_message(items[1], target_system=250, target_component=190), codec), 0.0
    )
    assert client.ignored_messages == 1  # seq 1 before seq 0
    legacy = mavlink2.MAVLink_mission_item_message(
        GCS_SYSTEM,
        GCS_COMPONENT,
        0,
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavCmd.NAV_TAKEOFF,
        1,
        1,
        0.0,
        2.5,
        0.0,
        0.0,
        47.397742,
        8.545594,
        20.0,
        0,
    )
    client.receive_message(Wire.carry(legacy, codec), 0.0)
    client.receive_message(
        Wire.carry(item_to_message(items[1], target_system=250, target_component=190), codec), 0.0
    )
    event = client.next_event()
    assert isinstance(event, DownloadSucceeded)
    first = event.items[0]
    assert first.frame == MavFrame.GLOBAL_RELATIVE_ALT and first.command == MavCmd.NAV_TAKEOFF
    assert abs(first.x - 473_977_420) <= 40 and abs(first.y - 85_455_940) <= 40  # float32 degrees
    assert event.items[1] == items[1]


# ---------------------------------------------------------------------------- who is talking


def _from(system: int, component: int, msg: Any) -> Any:
    return Wire.carry(msg, mavlink2.MAVLink(None, srcSystem=system, srcComponent=component))


def test_messages_from_other_systems_components_addressees_and_types_are_ignored() -> None:
    client = make_client()
    client.start_upload(sample_items(1), 0.0)
    client.messages_to_send()
    request = mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, GCS_COMPONENT, 0, 0)
    strangers = [
        _from(2, 1, request),  # another vehicle
        _from(1, 100, request),  # another component of our vehicle (a camera)
        _from(
            1, 1, mavlink2.MAVLink_mission_request_int_message(255, 190, 0, 0)
        ),  # to the operator's GCS
        _from(
            1, 1, mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, 191, 0, 0)
        ),  # another of our comps
        _from(
            1,
            1,
            mavlink2.MAVLink_mission_request_int_message(
                GCS_SYSTEM, GCS_COMPONENT, 0, MavMissionType.FENCE
            ),
        ),
        _from(
            2,
            1,
            mavlink2.MAVLink_mission_ack_message(
                GCS_SYSTEM, GCS_COMPONENT, MavMissionResult.DENIED, 0
            ),
        ),
    ]
    for msg in strangers:
        client.receive_message(msg, 0.0)
    client.receive_message(_from(1, 1, mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)), 0.0)
    assert client.messages_to_send() == [] and client.next_event() is None and client.busy
    assert client.ignored_messages == len(strangers)  # the HEARTBEAT is not a mission message
    client.receive_message(_from(1, 1, request), 0.0)
    assert [m.get_type() for m in client.messages_to_send()] == ["MISSION_ITEM_INT"]


def test_fence_client_uploads_fence_items_only() -> None:
    fence = sample_items(2, mission_type=MavMissionType.FENCE)
    vehicle = ScriptedVehicle(mission_type=MavMissionType.FENCE)
    event, wire = upload(fence, vehicle, mission_type=MavMissionType.FENCE)
    assert isinstance(event, UploadSucceeded)
    assert all(m.mission_type == MavMissionType.FENCE for m in wire.sent_up)
    with pytest.raises(LocalProtocolError, match="mission_type"):
        make_client().start_upload(fence, 0.0)


def test_target_component_zero_accepts_any_component_and_replies_to_it() -> None:
    client = make_client(target_component=0)
    client.start_upload(sample_items(1), 0.0)
    client.messages_to_send()
    request = mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, GCS_COMPONENT, 0, 0)
    client.receive_message(_from(1, 42, request), 0.0)
    (item,) = client.messages_to_send()
    assert item.target_component == 42


# ---------------------------------------------------------------------------- our own mistakes


def test_local_misuse_raises_local_protocol_error() -> None:
    client = make_client()
    with pytest.raises(LocalProtocolError, match="start_clear"):
        client.start_upload([], 0.0)
    with pytest.raises(LocalProtocolError, match="numbered"):
        client.start_upload([sample_items(2)[1]], 0.0)
    with pytest.raises(LocalProtocolError, match="no transfer"):
        client.cancel(0.0)
    client.start_download(0.0)
    with pytest.raises(LocalProtocolError, match="download is running"):
        client.start_upload(sample_items(1), 0.0)
    with pytest.raises(LocalProtocolError, match="download is running"):
        client.start_clear(0.0)
    assert issubclass(LocalProtocolError, GcsAllocError) and issubclass(
        RemoteProtocolError, GcsAllocError
    )


def test_cancel_tells_the_vehicle_and_reports_a_local_failure() -> None:
    client = make_client()
    client.start_upload(sample_items(3), 0.0)
    client.messages_to_send()
    client.cancel(0.7)
    (ack,) = client.messages_to_send()
    assert ack.get_type() == "MISSION_ACK" and ack.type == MavMissionResult.OPERATION_CANCELLED
    event = client.next_event()
    assert isinstance(event, TransferFailed)
    assert (event.reason, event.fault, event.duration_s) == (
        FailureReason.CANCELLED,
        Fault.LOCAL,
        0.7,
    )
    assert isinstance(event.to_exception(), LocalProtocolError)
    assert not client.busy


def test_handle_timer_before_the_deadline_does_nothing() -> None:
    client = make_client()
    client.start_clear(0.0)
    client.messages_to_send()
    client.handle_timer(1.49)
    assert client.messages_to_send() == []
    client.handle_timer(1.5)
    assert [m.get_type() for m in client.messages_to_send()] == ["MISSION_CLEAR_ALL"]
    assert client.next_deadline() == pytest.approx(3.0)


def test_bad_configuration_and_addresses_are_refused() -> None:
    with pytest.raises(InputError, match="timeout_s"):
        MissionProtocolConfig(timeout_s=0)
    with pytest.raises(InputError, match="max_retries"):
        MissionProtocolConfig(max_retries=-1)
    with pytest.raises(InputError, match="target_system"):
        make_client(target_system=300)
    with pytest.raises(InputError, match="mission_type"):
        make_client(mission_type=7)


def test_mission_type_all_can_clear_but_not_upload() -> None:
    client = make_client(mission_type=MavMissionType.ALL)
    with pytest.raises(LocalProtocolError):
        client.start_download(0.0)
    client.start_clear(0.0)
    (clear,) = client.messages_to_send()
    assert clear.mission_type == MavMissionType.ALL
    ack = mavlink2.MAVLink_mission_ack_message(
        GCS_SYSTEM, GCS_COMPONENT, MavMissionResult.ACCEPTED, 0
    )
    client.receive_message(_from(1, 1, ack), 0.1)
    assert isinstance(client.next_event(), ClearSucceeded)


# ---------------------------------------------------------------------------- layering


def test_core_modules_import_no_io() -> None:
    """The mission core must not import asyncio, socket, time or pymavlink.mavutil."""
    forbidden = {"asyncio", "socket", "time", "pymavlink.mavutil", "selectors", "threading"}
    mission_dir = Path(__file__).resolve().parents[2] / "gcs_alloc" / "mission"
    files = sorted(mission_dir.glob("*.py"))
    assert files
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            for name in names:
                assert name not in forbidden, f"{path.name} imports {name}"


def test_nan_params_survive_the_wire() -> None:
    item = MissionItem(seq=0, command=MavCmd.NAV_TAKEOFF, param4=math.nan, x=1, y=2, z=3.0)
    back = item_from_message(
        Wire.carry(
            item_to_message(item, target_system=1, target_component=1),
            mavlink2.MAVLink(None, 250, 190),
        )
    )
    assert math.isnan(back.param4)


# --- adaptive waits: the vehicle's round trip ------------------------------------------------

def test_round_trip_estimate_follows_rfc_6298() -> None:
    est = RoundTripEstimate()
    assert est.wait_s(0.2, 1.5) == 1.5  # nothing measured: the spec's timeout
    est.add(0.1)
    assert (est.srtt_s, est.rttvar_s) == (0.1, 0.05)
    assert est.wait_s(0.2, 1.5) == pytest.approx(0.3)  # 0.1 + 4 × 0.05
    est.add(0.5)
    assert est.rttvar_s == pytest.approx(0.75 * 0.05 + 0.25 * 0.4)
    assert est.srtt_s == pytest.approx(0.875 * 0.1 + 0.125 * 0.5)
    assert est.wait_s(0.2, 0.4) == 0.4  # capped
    for bad in (-1.0, float("nan"), float("inf")):
        est.add(bad)
    assert est.samples == 2


def test_a_lost_count_costs_the_measured_wait_once_the_vehicle_was_timed() -> None:
    items = sample_items(3)
    est = RoundTripEstimate()
    first, _ = upload(items, ScriptedVehicle(), round_trip=est)
    assert isinstance(first, UploadSucceeded) and first.duration_s == 0.0
    # COUNT → first request, two item → next request, last item → ACK: four clean replies.
    assert est.samples == 4 and est.srtt_s == 0.0
    again, _ = upload(items, ScriptedVehicle(), drop_nth("MISSION_COUNT", "up", {0}),
                      round_trip=est)
    assert isinstance(again, UploadSucceeded) and again.attempts == 2
    assert again.duration_s == pytest.approx(0.2)  # the floor, not the spec's 1.5 s
    # Karn's rule: the reply to the resent COUNT is no sample; the three others are.
    assert est.samples == 4 + 3


def test_a_fresh_vehicle_gets_the_spec_timeout_for_a_lost_count() -> None:
    event, _ = upload(sample_items(2), ScriptedVehicle(), drop_nth("MISSION_COUNT", "up", {0}))
    assert isinstance(event, UploadSucceeded) and event.duration_s == pytest.approx(1.5)


def test_min_timeout_above_timeout_is_refused() -> None:
    with pytest.raises(InputError, match="min_timeout_s"):
        MissionProtocolConfig(timeout_s=1.0, min_timeout_s=2.0)


# --- the end of an upload, seen from a vehicle that answers late or in ArduPilot's way -----

def _from_vehicle(msg: Any) -> Any:
    enc = mavlink2.MAVLink(None, srcSystem=VEHICLE_SYSTEM, srcComponent=VEHICLE_COMPONENT)
    [out] = mavlink2.MAVLink(None).parse_buffer(msg.pack(enc))
    return out


def _request(seq: int) -> Any:
    return _from_vehicle(mavlink2.MAVLink_mission_request_int_message(GCS_SYSTEM, GCS_COMPONENT,
                                                                      seq, 0))


def _ack(result: MavMissionResult) -> Any:
    return _from_vehicle(mavlink2.MAVLink_mission_ack_message(GCS_SYSTEM, GCS_COMPONENT,
                                                              int(result), 0))


def test_a_late_duplicate_request_does_not_hide_the_final_ack() -> None:
    # Found by benchmarks/mission_loss.py with jitter and no loss: the vehicle's re-request for
    # item 0 arrives after item 1 went out; its ACCEPTED must still end the upload.
    client = make_client()
    client.start_upload(sample_items(2), 0.0)
    client.messages_to_send()
    for seq, t in ((0, 0.04), (1, 0.08), (0, 0.30)):
        client.receive_message(_request(seq), t)
        client.messages_to_send()
    client.receive_message(_ack(MavMissionResult.ACCEPTED), 0.32)
    event = client.next_event()
    assert isinstance(event, UploadSucceeded) and event.duration_s == pytest.approx(0.32)


def _requested(count: int, requested: int) -> MissionClient:
    """A client uploading ``count`` items, the first ``requested`` of them asked for (0.04 s
    apart) and sent."""
    client = make_client()
    client.start_upload(sample_items(count), 0.0)
    client.messages_to_send()
    for seq in range(requested):
        client.receive_message(_request(seq), 0.04 * (seq + 1))
    client.messages_to_send()
    return client


def test_ardupilots_error_for_the_repeated_last_item_says_the_vehicle_may_have_it() -> None:
    # The final ACK is lost; the client offers the last item again; ArduPilot, whose upload has
    # ended, answers an item outside an upload with MAV_MISSION_ERROR. That is no refusal of the
    # mission: the failure says maybe_accepted, so the caller reads the mission back.
    client = _requested(2, 2)
    deadline = client.next_deadline()
    assert deadline is not None
    client.handle_timer(deadline)
    assert [m.seq for m in client.messages_to_send()] == [1]  # the last item again
    client.receive_message(_ack(MavMissionResult.ERROR), deadline + 0.04)
    event = client.next_event()
    assert isinstance(event, TransferFailed) and event.maybe_accepted
    assert event.result == MavMissionResult.ERROR and "may have the mission" in event.detail


def test_an_error_ack_once_every_item_went_out_may_answer_a_copy_the_link_made() -> None:
    # No item went out twice from here, but a link can duplicate or delay a datagram: ArduPilot
    # then answers the copy of the last item with MAV_MISSION_ERROR after its ACCEPTED, which may
    # be lost. The upload may have landed: read back, do not hold the vehicle as refusing.
    client = _requested(2, 2)
    client.receive_message(_ack(MavMissionResult.ERROR), 0.12)
    event = client.next_event()
    assert isinstance(event, TransferFailed) and event.maybe_accepted
    assert "perhaps made by the link" in event.detail


@pytest.mark.parametrize("result", [MavMissionResult.ERROR, MavMissionResult.DENIED])
def test_an_error_ack_before_every_item_went_out_is_a_stray_answer_if_the_vehicle_goes_on(
        result: MavMissionResult) -> None:
    # PX4 answers a duplicated MISSION_COUNT with MAV_MISSION_ERROR ("busy, already receiving")
    # and goes on requesting; ArduPilot's answer to an earlier attempt's item can arrive here.
    # ArduPilot answers DENIED to a MISSION_REQUEST_LIST / _INT that arrives while it receives an
    # upload ("someone is uploading a mission; reject fetching of points"): a late copy of one of
    # our read-back's requests; it never denies the items of our own upload, which it is
    # requesting (tests/integration/test_chaos.py was held for one). The upload goes on with the
    # vehicle, to its ACCEPTED.
    client = _requested(3, 2)
    client.receive_message(_ack(result), 0.12)
    assert client.next_event() is None and client.busy
    client.receive_message(_request(2), 0.16)
    assert [m.seq for m in client.messages_to_send()] == [2]
    client.receive_message(_ack(MavMissionResult.ACCEPTED), 0.2)
    event = client.next_event()
    assert isinstance(event, UploadSucceeded) and event.item_count == 3


def test_an_error_ack_the_vehicle_does_not_go_on_from_fails_the_upload_to_be_tried_again() -> None:
    # An abort (ArduPilot when an item cannot be stored), or a busy vehicle: nothing follows the
    # ERROR for timeout_s, and the upload ends with it. No read-back (items are missing), and it
    # is no final refusal: the daemon tries again. A specific code (INVALID_PARAM1) ends it at once.
    client = _requested(3, 2)
    client.receive_message(_ack(MavMissionResult.ERROR), 0.12)
    timeout = client.config.timeout_s
    assert client.next_deadline() == pytest.approx(0.12 + timeout)
    client.handle_timer(0.12 + timeout)
    event = client.next_event()
    assert isinstance(event, TransferFailed) and event.reason is FailureReason.ERROR_ACK
    assert event.result == MavMissionResult.ERROR and "went no further" in event.detail
    assert not event.maybe_accepted and event.retry_later
    assert event.duration_s == pytest.approx(0.12 + timeout)
    client = _requested(3, 2)
    client.receive_message(_ack(MavMissionResult.INVALID_PARAM1), 0.12)
    event = client.next_event()
    assert isinstance(event, TransferFailed) and not event.retry_later


def test_an_error_ack_to_count_with_nothing_after_it_fails_after_the_wait() -> None:
    event, wire = upload(sample_items(3), ScriptedVehicle(refuse_count=MavMissionResult.ERROR))
    assert isinstance(event, TransferFailed) and event.result == MavMissionResult.ERROR
    assert event.retry_later and event.attempts == 1
    assert [m.get_type() for m in wire.sent_up] == ["MISSION_COUNT"]


def test_a_denied_ack_mid_upload_that_nothing_follows_is_a_refusal() -> None:
    # The DENIED of a stray download request (above); nothing after it for timeout_s: it fails
    # with DENIED, a refusal.
    client = _requested(3, 2)
    client.receive_message(_ack(MavMissionResult.DENIED), 0.12)
    client.handle_timer(0.12 + client.config.timeout_s)
    event = client.next_event()
    assert isinstance(event, TransferFailed) and event.result == MavMissionResult.DENIED
    assert "DENIED and went no further" in event.detail and not event.retry_later


def test_a_denied_answer_to_count_is_a_refusal_at_once() -> None:
    event, _ = upload(sample_items(3), ScriptedVehicle(refuse_count=MavMissionResult.DENIED))
    assert isinstance(event, TransferFailed) and event.result == MavMissionResult.DENIED
    assert event.reason is FailureReason.ERROR_ACK and not event.retry_later
    assert event.duration_s == 0.0
