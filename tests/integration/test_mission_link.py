"""The link adapter and the mission driver over real loopback sockets.

The vehicle is the scripted one from ``tests/unit/test_mission_client.py`` (loaded by path, so
that there is one tiny vehicle for both), put on a UDP socket with seeded packet loss.
"""

from __future__ import annotations

import asyncio
import importlib.util
import random
import socket
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, Self

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError
from gcs_alloc.links import (
    LinkKind,
    MavlinkLink,
    download_mission,
    open_link,
    parse_connection_string,
    upload_and_verify,
    upload_mission,
)
from gcs_alloc.links.signing import RejectReason
from gcs_alloc.mission import (
    DownloadSucceeded,
    FailureReason,
    HomePolicy,
    MavFrame,
    MissionProtocolConfig,
    TransferFailed,
    UploadSucceeded,
)

pytestmark = pytest.mark.integration

GCS_SYSTEM, GCS_COMPONENT = 250, 190


def _load_scripted_vehicle_module() -> Any:
    path = Path(__file__).resolve().parents[1] / "unit" / "test_mission_client.py"
    spec = importlib.util.spec_from_file_location("_mission_scripted_vehicle", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


scripted = _load_scripted_vehicle_module()

# Fast protocol settings so that lossy runs stay quick on a real clock.
FAST = MissionProtocolConfig(timeout_s=0.12, item_timeout_s=0.04, max_retries=5)


def run(scenario: Callable[[], Awaitable[None]], timeout_s: float = 30.0) -> None:
    asyncio.run(asyncio.wait_for(scenario(), timeout_s))


def heartbeat() -> Any:
    return mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


class UdpVehicle:
    """A scripted vehicle on a UDP socket that sends to ``gcs_port`` (as PX4 SITL does)."""

    def __init__(
        self,
        system: int,
        gcs_port: int,
        *,
        loss: float = 0.0,
        seed: int = 0,
        alive: bool = True,
        drop_reply: Callable[[Any], bool] | None = None,
        **kw: Any,
    ) -> None:
        self.core = scripted.ScriptedVehicle(
            system=system, item_timeout_s=FAST.item_timeout_s, **kw
        )
        self.system, self.gcs = system, ("127.0.0.1", gcs_port)
        self.loss, self.rng, self.alive = loss, random.Random(seed), alive
        self.codec = mavlink2.MAVLink(None, srcSystem=system, srcComponent=1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.lost = 0
        self.drop_reply = drop_reply or (lambda msg: False)
        self._task: asyncio.Task[None] | None = None

    def send(self, msg: Any, *, lossy: bool = True) -> None:
        if lossy and self.rng.random() < self.loss:
            self.lost += 1
            return
        data = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        self.sock.sendto(data, self.gcs)

    async def serve(self) -> None:
        loop = asyncio.get_running_loop()
        parser = mavlink2.MAVLink(None)
        next_heartbeat = 0.0
        while True:
            now = time.monotonic()
            if now >= next_heartbeat:
                self.send(heartbeat(), lossy=False)  # so that udpin learns where we are
                next_heartbeat = now + 0.05
            try:
                data = await asyncio.wait_for(loop.sock_recv(self.sock, 4096), 0.01)
            except TimeoutError:
                data = b""
            now = time.monotonic()
            replies: list[Any] = []
            for msg in parser.parse_buffer(data) or [] if data else []:
                if not self.alive:
                    continue
                if self.rng.random() < self.loss:
                    self.lost += 1
                    continue
                replies += self.core.receive(msg, now)
            if self.alive:
                replies += self.core.handle_timer(now)
            for reply in replies:
                if not self.drop_reply(reply):
                    self.send(reply)

    async def __aenter__(self) -> Self:
        self._task = asyncio.create_task(self.serve())
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        await asyncio.gather(self._task, return_exceptions=True)
        self.sock.close()


async def gcs_link() -> tuple[MavlinkLink, int]:
    link = await open_link(
        "udpin:127.0.0.1:0", source_system=GCS_SYSTEM, source_component=GCS_COMPONENT
    )
    address = link.local_address
    assert address is not None
    return link, address[1]


# ---------------------------------------------------------------------------- connection strings


def test_connection_strings() -> None:
    assert parse_connection_string("udpin:0.0.0.0:14550").kind is LinkKind.UDPIN
    assert parse_connection_string("udp:127.0.0.1:14550").kind is LinkKind.UDPIN
    out = parse_connection_string("udpout://127.0.0.1:14540")
    assert (out.kind, out.host, out.port) == (LinkKind.UDPOUT, "127.0.0.1", 14540)
    assert str(parse_connection_string("tcp:localhost:5760")) == "tcp:localhost:5760"
    for bad, message in [
        ("serial:/dev/ttyUSB0:57600", "unsupported scheme"),
        ("udpin:127.0.0.1", "HOST:PORT"),
        ("udpout:127.0.0.1:0", "outside"),
        ("tcp:host:port", "not a number"),
        ("14550", "SCHEME"),
    ]:
        with pytest.raises(InputError, match=message):
            parse_connection_string(bad)


# ---------------------------------------------------------------------------- the link itself


def test_udpin_learns_the_peer_and_sends_with_our_ids() -> None:
    async def scenario() -> None:
        link, port = await gcs_link()
        queue = link.subscribe()
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        peer.setblocking(False)
        try:
            assert not link.send(heartbeat())  # no peer yet: counted, not raised
            assert link.stats.dropped_no_peer == 1
            vehicle_codec = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
            before = time.monotonic()
            peer.sendto(heartbeat().pack(vehicle_codec), ("127.0.0.1", port))
            received = await asyncio.wait_for(queue.get(), 2.0)
            assert received.msg.get_type() == "HEARTBEAT" and received.msg.get_srcSystem() == 7
            assert received.peer == peer.getsockname()
            assert before <= received.arrival_s <= time.monotonic()
            assert link.send(mavlink2.MAVLink_mission_request_list_message(7, 1, 0))
            data = await asyncio.wait_for(asyncio.get_running_loop().sock_recv(peer, 4096), 2.0)
            (msg,) = mavlink2.MAVLink(None).parse_buffer(data)
            assert msg.get_type() == "MISSION_REQUEST_LIST"
            assert (msg.get_srcSystem(), msg.get_srcComponent()) == (GCS_SYSTEM, GCS_COMPONENT)
            assert data[0] == 0xFD  # MAVLink 2
        finally:
            peer.close()
            await link.close()

    run(scenario)


def test_udpin_sends_untargeted_messages_to_every_peer_and_targeted_ones_to_theirs() -> None:
    """A router and two GCSs on one ``udpin`` port: HEARTBEAT and STATUSTEXT reach all three
    (not only the last one heard), a command to system 7 only the peer system 7 spoke from, and
    a peer silent for longer than ``peer_timeout_s`` gets no more untargeted messages."""
    now = [100.0]

    async def recv_all(sock: socket.socket) -> list[Any]:
        out: list[Any] = []
        loop = asyncio.get_running_loop()
        try:
            while True:
                data = await asyncio.wait_for(loop.sock_recv(sock, 4096), 0.3)
                out.extend(mavlink2.MAVLink(None).parse_buffer(data) or [])
        except TimeoutError:
            return out

    async def scenario() -> None:
        link = await open_link("udpin:127.0.0.1:0", source_system=GCS_SYSTEM,
                               source_component=GCS_COMPONENT, clock=lambda: now[0])
        assert isinstance(link, MavlinkLink)
        port = link.local_address[1] if link.local_address else 0
        queue = link.subscribe()
        socks = []
        try:
            for sysid in (7, 255, 254):  # a vehicle (via a router) and two GCSs
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind(("127.0.0.1", 0))
                sock.setblocking(False)
                socks.append(sock)
                codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
                sock.sendto(heartbeat().pack(codec), ("127.0.0.1", port))
                await asyncio.wait_for(queue.get(), 2.0)
            assert sorted(link.peers) == sorted(s.getsockname() for s in socks)
            assert link.send(heartbeat())
            assert link.send(mavlink2.MAVLink_statustext_message(6, b"gcs-alloc: hello"))
            assert link.send(mavlink2.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            got = [[m.get_type() for m in await recv_all(sock)] for sock in socks]
            assert got[0] == ["HEARTBEAT", "STATUSTEXT", "COMMAND_LONG"]
            assert got[1] == got[2] == ["HEARTBEAT", "STATUSTEXT"]
            now[0] += 31.0  # the two GCSs fall silent; the vehicle speaks again
            codec = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
            socks[0].sendto(heartbeat().pack(codec), ("127.0.0.1", port))
            await asyncio.wait_for(queue.get(), 2.0)
            assert link.send(heartbeat())
            got = [[m.get_type() for m in await recv_all(sock)] for sock in socks]
            assert got == [["HEARTBEAT"], [], []]
        finally:
            for sock in socks:
                sock.close()
            await link.close()

    run(scenario)


def test_udpin_announces_to_a_gcs_the_fleet_allowlist_drops_but_sends_it_nothing_targeted() -> None:
    """An allowlisted fleet (system 7) and a GCS (255) on one ``udpin`` port: the GCS's messages
    are dropped (counted), yet our HEARTBEAT and STATUSTEXT reach it (MAVProxy as the GCS beside
    gcs-alloc); a command to system 7 goes to system 7's address only."""

    async def recv_types(sock: socket.socket) -> list[str]:
        out: list[str] = []
        loop = asyncio.get_running_loop()
        try:
            while True:
                data = await asyncio.wait_for(loop.sock_recv(sock, 4096), 0.3)
                out.extend(m.get_type() for m in mavlink2.MAVLink(None).parse_buffer(data) or [])
        except TimeoutError:
            return out

    async def scenario() -> None:
        link = await open_link("udpin:127.0.0.1:0", source_system=GCS_SYSTEM,
                               source_component=GCS_COMPONENT, allowed_system_ids={7})
        assert isinstance(link, MavlinkLink)
        port = link.local_address[1] if link.local_address else 0
        queue = link.subscribe()
        vehicle, gcs = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        try:
            for sock, sysid in ((gcs, 255), (vehicle, 7)):
                sock.bind(("127.0.0.1", 0))
                sock.setblocking(False)
                sock.sendto(heartbeat().pack(mavlink2.MAVLink(None, srcSystem=sysid,
                                                              srcComponent=1)), ("127.0.0.1", port))
            got = await asyncio.wait_for(queue.get(), 2.0)
            assert got.msg.get_srcSystem() == 7 and queue.empty()  # 255 was not passed on
            assert link.stats.rejected[RejectReason.NOT_ALLOWED] == 1
            assert link.send(heartbeat())
            assert link.send(mavlink2.MAVLink_statustext_message(6, b"gcs-alloc: hello"))
            assert link.send(mavlink2.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            assert link.send(mavlink2.MAVLink_command_long_message(255, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            # 255's command follows the last peer accepted (the vehicle), never the GCS.
            assert await recv_types(vehicle) == ["HEARTBEAT", "STATUSTEXT", "COMMAND_LONG",
                                                 "COMMAND_LONG"]
            assert await recv_types(gcs) == ["HEARTBEAT", "STATUSTEXT"]
        finally:
            vehicle.close()
            gcs.close()
            await link.close()

    run(scenario)


def test_garbage_is_counted_and_good_packets_still_arrive() -> None:
    async def scenario() -> None:
        link, port = await gcs_link()
        queue = link.subscribe()
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        codec = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
        good = heartbeat().pack(codec)
        corrupted = bytearray(good)
        corrupted[-1] ^= 0xFF  # CRC
        try:
            for data in (
                b"hello, not mavlink\n",
                good[:7],
                bytes(corrupted),
                bytes(random.Random(1).randbytes(300)),
                good,
            ):
                peer.sendto(data, ("127.0.0.1", port))
            received = await asyncio.wait_for(queue.get(), 2.0)
            assert received.msg.get_type() == "HEARTBEAT"
            assert queue.empty()
            assert link.stats.datagrams_received == 5
            assert link.stats.bad_packets >= 4  # one or more per bad datagram, none raised
            assert link.stats.messages_received == 1
        finally:
            peer.close()
            await link.close()

    run(scenario)


def test_udpout_receives_replies_on_its_ephemeral_port() -> None:
    async def scenario() -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        server.bind(("127.0.0.1", 0))
        server.setblocking(False)
        port = server.getsockname()[1]
        link = await open_link(
            f"udpout:127.0.0.1:{port}", source_system=GCS_SYSTEM, source_component=GCS_COMPONENT
        )
        queue = link.subscribe()
        loop = asyncio.get_running_loop()
        try:
            assert link.send(heartbeat())
            _, addr = await asyncio.wait_for(loop.sock_recvfrom(server, 4096), 2.0)
            assert addr == link.local_address
            server.sendto(
                heartbeat().pack(mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)), addr
            )
            received = await asyncio.wait_for(queue.get(), 2.0)
            assert received.msg.get_srcSystem() == 9
        finally:
            server.close()
            await link.close()

    run(scenario)


def test_tcp_client_reconnects_after_the_server_drops_it() -> None:
    async def scenario() -> None:
        connections: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = (
            asyncio.Queue()
        )

        async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            await connections.put((reader, writer))

        server = await asyncio.start_server(on_client, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = MavlinkLink(
            parse_connection_string(f"tcp:127.0.0.1:{port}"),
            source_system=GCS_SYSTEM,
            source_component=GCS_COMPONENT,
            tcp_reconnect_s=0.05,
        )
        await link.open()
        queue = link.subscribe()
        codec = mavlink2.MAVLink(None, srcSystem=5, srcComponent=1)
        try:
            for round_ in range(2):
                reader, writer = await asyncio.wait_for(connections.get(), 5.0)
                assert await link.wait_connected(2.0)
                # Bytes split across writes, and text before MAVLink (as ArduPilot SITL may print).
                data = b"SITL starting\n" + heartbeat().pack(codec)
                writer.write(data[:10])
                await writer.drain()
                writer.write(data[10:])
                await writer.drain()
                received = await asyncio.wait_for(queue.get(), 2.0)
                assert received.msg.get_srcSystem() == 5
                assert link.send(mavlink2.MAVLink_mission_clear_all_message(5, 1, 0))
                out = await asyncio.wait_for(reader.read(4096), 2.0)
                (msg,) = mavlink2.MAVLink(None).parse_buffer(out)
                assert msg.get_type() == "MISSION_CLEAR_ALL"
                writer.close()  # drop the link; it must come back by itself
            assert link.stats.connects == 2
            assert link.stats.bad_packets >= 1  # the text
        finally:
            await link.close()
            server.close()
            await server.wait_closed()

    run(scenario)


# ---------------------------------------------------------------------------- the mission driver


def test_upload_and_download_over_udp_with_20_percent_loss() -> None:
    """Each upload ends; retries bring it through, and the mission read back is the one sent."""
    items = scripted.sample_items(10)

    async def scenario() -> None:
        link, port = await gcs_link()
        results: list[str] = []
        try:
            for seed in range(4):
                async with UdpVehicle(
                    1 + seed, port, loss=0.2, seed=seed, flavour="px4"
                ) as vehicle:
                    assert await link.wait_connected(2.0)
                    for _attempt in range(3):  # what the daemon does with retry_later
                        event = await upload_mission(link, vehicle.system, items, config=FAST)
                        if isinstance(event, UploadSucceeded) or not event.retry_later:
                            break
                    assert isinstance(event, UploadSucceeded | TransferFailed)
                    results.append(type(event).__name__)
                    if isinstance(event, TransferFailed):
                        assert event.reason is FailureReason.TIMEOUT
                    for _attempt in range(3):
                        back = await download_mission(link, vehicle.system, config=FAST)
                        if isinstance(back, DownloadSucceeded):
                            break
                    assert isinstance(back, DownloadSucceeded), back
                    assert back.items == items  # the vehicle holds exactly what we sent
                    assert vehicle.lost > 0
        finally:
            await link.close()
        assert results.count("UploadSucceeded") >= 3, results

    run(scenario, timeout_s=60.0)


def test_a_dead_vehicle_delays_no_other() -> None:
    items = scripted.sample_items(6)

    async def scenario() -> None:
        link, port = await gcs_link()
        try:
            async with UdpVehicle(1, port) as live, UdpVehicle(2, port, alive=False) as dead:
                await asyncio.sleep(0.1)  # both heartbeats heard: the link knows both addresses
                started = time.monotonic()
                finished: dict[int, float] = {}

                async def one(system: int) -> Any:
                    event = await upload_mission(link, system, items, config=FAST)
                    finished[system] = time.monotonic() - started
                    return event

                live_event, dead_event = await asyncio.gather(one(live.system), one(dead.system))
                assert isinstance(live_event, UploadSucceeded) and tuple(live.core.stored) == items
                assert (
                    isinstance(dead_event, TransferFailed)
                    and dead_event.reason is FailureReason.TIMEOUT
                )
                # The live upload ended while the dead one still waited out its resends (an
                # order, no duration bound; the dead one's (max_retries + 1) x timeout_s is
                # pinned with a hand clock in tests/unit/test_mission_client.py::
                # test_every_count_lost_fails_after_max_retries_with_timeout). The lower bound
                # below can only grow on a loaded machine.
                assert finished[1] < finished[2]
                assert (FAST.max_retries + 1) * FAST.timeout_s * 0.9 < finished[2]
                assert dead_event.attempts == FAST.max_retries + 1
        finally:
            await link.close()

    run(scenario)


def test_upload_and_verify_reads_back_after_a_lost_final_ack() -> None:
    items = scripted.sample_items(4)
    dropped: list[int] = []

    def drop_first_ack(msg: Any) -> bool:
        if msg.get_type() == "MISSION_ACK" and not dropped:
            dropped.append(msg.type)
            return True
        return False

    async def scenario() -> None:
        link, port = await gcs_link()
        try:
            async with UdpVehicle(
                1, port, drop_reply=drop_first_ack
            ):  # ignores repeated items, as MAVSDK
                assert await link.wait_connected(2.0)
                result = await upload_and_verify(link, 1, items, config=FAST)
                assert isinstance(result.upload, TransferFailed) and result.upload.maybe_accepted
                assert isinstance(result.download, DownloadSucceeded)
                assert result.verified and result.differences == ()
        finally:
            await link.close()

    run(scenario)


def test_upload_and_verify_compares_ardupilot_by_meaning() -> None:
    items = scripted.sample_items(3)
    home = items[0].replace(frame=MavFrame.GLOBAL, x=items[0].x + 5000, z=488.0)

    async def scenario() -> None:
        link, port = await gcs_link()
        try:
            async with UdpVehicle(1, port, flavour="ardupilot", home=home):
                assert await link.wait_connected(2.0)
                strict = await upload_and_verify(link, 1, items, config=FAST)
                assert isinstance(strict.upload, UploadSucceeded) and not strict.verified
                assert {(d.seq, d.field) for d in strict.differences} == {
                    (0, "frame"),
                    (0, "x"),
                    (0, "z"),
                }
                assert isinstance(strict.download, DownloadSucceeded)
                assert (
                    strict.download.items[1].frame == MavFrame.GLOBAL_RELATIVE_ALT
                )  # 6 came back as 3
                lenient = await upload_and_verify(
                    link, 1, items, home=HomePolicy.VEHICLE_REPORTS, config=FAST
                )
                assert lenient.verified
        finally:
            await link.close()

    run(scenario)
