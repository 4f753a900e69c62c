"""MAVLink 2 signing between two real links on loopback, plus an attacker's socket."""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import LinkError
from gcs_alloc.links import LinkSigning, RejectReason, SigningKey, SigningMode, open_link

pytestmark = pytest.mark.integration

KEY = SigningKey(bytes(range(1, 33)))
OTHER_KEY = SigningKey(bytes(range(101, 133)))


def _heartbeat(mav_type: int) -> Any:
    return mavlink2.MAVLink_heartbeat_message(mav_type, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)


def _signed_frame(key: SigningKey | None, sysid: int, timestamp: int) -> bytes:
    """A frame signed with pymavlink's own signing state, on link id 5 (the vehicle link's
    stream is link id 0, so the two never share a timestamp sequence)."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key.secret
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp
        mav.signing.link_id = 5
    return bytes(_heartbeat(mavlink2.MAV_TYPE_QUADROTOR).pack(mav))


async def _next(queue: asyncio.Queue[Any], timeout_s: float = 2.0) -> Any:
    return (await asyncio.wait_for(queue.get(), timeout_s)).msg


@pytest.mark.timeout(20)
def test_signed_loopback_accepts_the_fleet_and_drops_the_rest() -> None:
    async def scenario() -> None:
        gcs_signing = LinkSigning(mode=SigningMode.REQUIRE, key=KEY, link_id=1)
        gcs = await open_link("udpin:127.0.0.1:0", source_system=246, source_component=190,
                              signing=gcs_signing, allowed_system_ids={1})
        port = gcs.local_address[1]  # type: ignore[index]
        vehicle = await open_link(f"udpout:127.0.0.1:{port}", source_system=1,
                                  source_component=1,
                                  signing=LinkSigning(mode=SigningMode.REQUIRE, key=KEY))
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            gcs_rx, vehicle_rx = gcs.subscribe(), vehicle.subscribe()
            # The vehicle speaks first (udpin learns its peer), signed; the GCS answers signed.
            assert vehicle.send(_heartbeat(mavlink2.MAV_TYPE_QUADROTOR))
            msg = await _next(gcs_rx)
            assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
            assert gcs.send(_heartbeat(mavlink2.MAV_TYPE_GCS))
            reply = await _next(vehicle_rx)
            assert reply.get_srcSystem() == 246
            assert reply.get_msgbuf()[2] & mavlink2.MAVLINK_IFLAG_SIGNED
            assert reply.get_msgbuf()[-13] == 1  # our link id

            # An attacker on the same port: unsigned, wrong key, a replay, a foreign sysid.
            now_ticks = int((time.time() - 1_420_070_400) * 100_000)
            genuine = _signed_frame(KEY, 1, now_ticks)
            for frame in (
                _signed_frame(None, 1, 0),
                _signed_frame(OTHER_KEY, 1, now_ticks),
                genuine,
                genuine,
                _signed_frame(KEY, 9, now_ticks),
            ):
                attacker.sendto(frame, ("127.0.0.1", port))
            assert (await _next(gcs_rx)).get_msgbuf() == genuine  # only the first copy passes
            # The vehicle's own stream is unaffected by all of it.
            assert vehicle.send(_heartbeat(mavlink2.MAV_TYPE_QUADROTOR))
            after = await _next(gcs_rx)
            assert after.get_srcSystem() == 1 and after.get_msgbuf()[-13] == 0
            assert gcs_rx.empty()
            assert dict(gcs.stats.rejected) == {
                RejectReason.UNSIGNED: 1,
                RejectReason.BAD_SIGNATURE: 1,
                RejectReason.REPLAY: 1,
                RejectReason.NOT_ALLOWED: 1,
            }
            assert gcs.stats.messages_received == 3
            assert vehicle.stats.messages_rejected == 0
        finally:
            attacker.close()
            await vehicle.close()
            await gcs.close()

    asyncio.run(scenario())


@pytest.mark.timeout(20)
def test_a_port_in_use_is_one_clear_error() -> None:
    async def scenario() -> None:
        first = await open_link("udpin:127.0.0.1:0", source_system=246, source_component=190)
        port = first.local_address[1]  # type: ignore[index]
        try:
            with pytest.raises(LinkError, match=f"udpin:127.0.0.1:{port}: cannot bind"):
                await open_link(f"udpin:127.0.0.1:{port}", source_system=246,
                                source_component=190)
        finally:
            await first.close()

    asyncio.run(scenario())
