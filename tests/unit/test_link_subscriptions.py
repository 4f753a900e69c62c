"""Who a received message wakes: a mission transfer to one vehicle is fed that vehicle's mission
messages only, not its telemetry (at 200 vehicles nearly every vehicle has a transfer running
in the cold start, and each telemetry message woke one)."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.links import MavlinkLink, parse_connection_string
from gcs_alloc.links.driver import upload_mission
from gcs_alloc.mission.client import MISSION_MESSAGES, UploadSucceeded
from gcs_alloc.mission.items import MissionItem

PEER = ("127.0.0.1", 14540)


def _link() -> MavlinkLink:
    return MavlinkLink(parse_connection_string("udpin:127.0.0.1:0"), source_system=245,
                       source_component=190)


def _datagram(msg, sysid: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return msg.pack(mav)


def _heartbeat() -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


def _drain(queue: asyncio.Queue) -> list[str]:
    out = []
    while not queue.empty():
        out.append(queue.get_nowait().msg.get_type())
    return out


def test_a_queue_with_kinds_gets_only_its_systems_messages_of_those_kinds():
    async def run() -> None:
        link = _link()
        everything = link.subscribe()
        one = link.subscribe(3)
        mission = link.subscribe(3, MISSION_MESSAGES)
        ack = mavlink2.MAVLink_mission_ack_message(245, 190, 0, 0)
        for msg, sysid in ((_heartbeat(), 3), (ack, 3), (_heartbeat(), 4), (ack, 4)):
            link.feed_datagram(_datagram(msg, sysid), PEER)
        assert _drain(everything) == ["HEARTBEAT", "MISSION_ACK", "HEARTBEAT", "MISSION_ACK"]
        assert _drain(one) == ["HEARTBEAT", "MISSION_ACK"]
        assert _drain(mission) == ["MISSION_ACK"]
        link.unsubscribe(mission)
        link.feed_datagram(_datagram(ack, 3), PEER)
        assert _drain(mission) == [] and _drain(one) == ["MISSION_ACK"]
    asyncio.run(run())


def test_kinds_are_for_one_systems_queue():
    with pytest.raises(ValueError, match="system_id"):
        _link().subscribe(None, {"MISSION_ACK"})


def test_an_upload_is_not_woken_by_the_vehicles_telemetry_and_still_completes():
    """A vehicle answering an upload while it streams 50 HEARTBEATs between each answer: the
    transfer's queue never holds one, and the upload succeeds."""
    async def run() -> None:
        link = _link()
        seen: list[int] = []
        items = [MissionItem(seq=0, frame=3, command=16, current=0, autocontinue=1,
                             x=473977420, y=85455940, z=10.0)]
        task = asyncio.ensure_future(upload_mission(link, 3, items))
        await asyncio.sleep(0)  # it subscribes and sends MISSION_COUNT
        queues = link._by_system[3]  # what the transfer subscribed
        assert len(queues) == 1
        mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
        for answer in (mavlink2.MAVLink_mission_request_int_message(245, 190, 0, 0),
                       mavlink2.MAVLink_mission_ack_message(245, 190, 0, 0)):
            for _ in range(50):
                link.feed_datagram(_heartbeat().pack(mav), PEER)
            seen.append(queues[0].qsize())
            link.feed_datagram(answer.pack(mav), PEER)
            await asyncio.sleep(0.01)
        result = await asyncio.wait_for(task, 2.0)
        assert isinstance(result, UploadSucceeded), result
        assert seen == [0, 0]  # 100 HEARTBEATs, none queued for it
    asyncio.run(run())
