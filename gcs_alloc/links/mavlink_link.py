"""An asyncio MAVLink 2 link over UDP (udpin/udpout) or TCP: the only code here with sockets.

What this is for: bytes in, decoded messages out (with their arrival time), and messages out with
our own system/component id. Garbled or truncated packets are counted, never raised; a TCP link
reconnects by itself. Every subscriber (the telemetry ingest, each mission transfer) gets its own
queue of everything received, so one slow consumer does not hold up another. MAVLink 2 signing
and the fleet allowlist (``signing``) are applied here, before any subscriber sees a message:
dropped messages are counted by reason in ``LinkStats.rejected``, and only accepted messages teach
the link where a system lives (a spoofed packet cannot redirect our uploads).

What it must not do: know any protocol above framing. It uses pymavlink's generated codec, not
``mavutil``.
"""

from __future__ import annotations

import asyncio
import logging
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError, LinkError
from gcs_alloc.links.endpoints import Endpoint, LinkKind, parse_connection_string
from gcs_alloc.links.signing import (
    IncomingFilter,
    LinkSigning,
    OutgoingSigner,
    RejectReason,
)

__all__ = ["LinkStats", "MavlinkLink", "Received", "open_link"]

_log = logging.getLogger(__name__)

Address = tuple[str, int]


@dataclass(frozen=True, slots=True, kw_only=True)
class Received:
    """A decoded message, when it arrived (the link's clock, s) and where from."""

    msg: Any
    arrival_s: float
    peer: Address


@dataclass(slots=True)
class LinkStats:
    """Counters of one link (mutable; read them, do not write them)."""

    datagrams_received: int = 0
    bytes_received: int = 0
    messages_received: int = 0
    """Messages accepted and passed to subscribers."""
    bad_packets: int = 0
    """Bytes that were not a valid MAVLink packet: bad prefix, CRC, length, or truncation."""
    messages_sent: int = 0
    send_failures: int = 0
    dropped_no_peer: int = 0
    """Messages not sent because no peer was known yet (udpin before the first packet, TCP down)."""
    queue_overflows: int = 0
    """Received messages a full subscriber queue did not take."""
    connects: int = 0
    rejected: Counter[RejectReason] = field(default_factory=Counter)
    """Well-formed messages dropped by signing or the allowlist, by reason."""
    unsigned_accepted: int = 0
    """Unsigned messages passed because the link's signing mode is ``accept-unsigned``."""

    @property
    def messages_rejected(self) -> int:
        """Total of :attr:`rejected`."""
        return sum(self.rejected.values())


class _Decoder:
    """MAVLink 2 (and 1) framing with garbage counted, not raised."""

    def __init__(self, stats: LinkStats) -> None:
        self._stats = stats
        self._stream = self._new_parser()

    @staticmethod
    def _new_parser() -> Any:
        parser = mavlink2.MAVLink(file=None)
        parser.robust_parsing = True  # bad bytes become MAVLink_bad_data instead of exceptions
        return parser

    def datagram(self, data: bytes) -> list[Any]:
        # A fresh parser per datagram: a truncated packet cannot swallow the next datagram.
        parser = self._new_parser()
        messages = self._parse(parser, data)
        if parser.buf_len() > 0:
            self._stats.bad_packets += 1
        return messages

    def stream(self, data: bytes) -> list[Any]:
        return self._parse(self._stream, data)

    def reset_stream(self) -> None:
        self._stream = self._new_parser()

    def _parse(self, parser: Any, data: bytes) -> list[Any]:
        try:
            decoded = parser.parse_buffer(data) or []
        except (mavlink2.MAVError, struct.error, ValueError, IndexError, TypeError) as exc:
            self._stats.bad_packets += 1
            _log.debug("undecodable MAVLink bytes: %s", exc)
            return []
        good = []
        for msg in decoded:
            if isinstance(msg, mavlink2.MAVLink_bad_data) or msg.get_type() == "BAD_DATA":
                self._stats.bad_packets += 1
            else:
                good.append(msg)
        return good


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._link._on_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable etc. on loopback when the peer is not (yet) listening.
        self._link.stats.send_failures += 1
        _log.debug("UDP error on %s: %s", self._link.endpoint, exc)


class MavlinkLink:
    """One MAVLink link (see :func:`open_link`).

    Parameters
    ----------
    endpoint : Endpoint
        Where to bind or connect.
    source_system, source_component : int
        Our MAVLink address, stamped on everything we send.
    clock : callable
        Monotonic seconds for ``Received.arrival_s`` (inject to match the consumer's clock).
    queue_size : int
        Capacity of each subscriber queue; when full, new messages for it are dropped and
        counted in ``stats.queue_overflows``.
    signing : LinkSigning | None
        MAVLink 2 signing of this link (mode, key, sign outgoing, link id); None is off.
    allowed_system_ids : iterable of int | None
        Only messages from these system ids are passed on (others are counted in
        ``stats.rejected[RejectReason.NOT_ALLOWED]``); None passes every system id.
    wall_clock : callable
        Unix time in seconds, for signing timestamps (inject to test).
    """

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        source_system: int,
        source_component: int,
        clock: Callable[[], float] = time.monotonic,
        queue_size: int = 10_000,
        tcp_reconnect_s: float = 1.0,
        signing: LinkSigning | None = None,
        allowed_system_ids: Iterable[int] | None = None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        for name, value in (
            ("source_system", source_system),
            ("source_component", source_component),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise InputError(f"link {name}={value!r} must be an int in [1, 255]")
        self.endpoint = endpoint
        self.source_system = source_system
        self.source_component = source_component
        self.stats = LinkStats()
        self._clock = clock
        self._queue_size = queue_size
        self._tcp_reconnect_s = tcp_reconnect_s
        self._encoder = mavlink2.MAVLink(
            file=None, srcSystem=source_system, srcComponent=source_component
        )
        self._decoder = _Decoder(self.stats)
        self.signing = signing if signing is not None else LinkSigning()
        allowed = None if allowed_system_ids is None else frozenset(allowed_system_ids)
        self._filter = IncomingFilter(signing=self.signing, allowed_system_ids=allowed)
        self._signer = OutgoingSigner(self.signing)
        self._signer.configure(self._encoder)
        self._wall_clock = wall_clock
        self._subscribers: list[asyncio.Queue[Received]] = []
        self._callbacks: list[Callable[[Received], None]] = []
        self._transport: asyncio.DatagramTransport | None = None
        self._peers_by_system: dict[int, Address] = {}
        self._last_peer: Address | None = None
        self._tcp_writer: asyncio.StreamWriter | None = None
        self._tcp_task: asyncio.Task[None] | None = None
        self._connected = asyncio.Event()
        self._closed = False

    # ------------------------------------------------------------------ lifecycle

    async def open(self) -> None:
        """Bind or connect. For TCP, returns at once; the connection is made in the background.

        Raises
        ------
        LinkError
            A UDP socket could not be bound (port in use, address not available), naming the
            link.
        """
        loop = asyncio.get_running_loop()
        kind = self.endpoint.kind
        if kind is LinkKind.UDPIN:
            try:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self),
                    local_addr=(self.endpoint.host, self.endpoint.port),
                )
            except OSError as exc:
                raise LinkError(
                    f"{self.endpoint}: cannot bind {self.endpoint.host}:{self.endpoint.port} "
                    f"({exc.strerror or exc})"
                ) from None
            self._transport = transport
        elif kind is LinkKind.UDPOUT:
            # Reply port: on loopback stay on loopback; otherwise any interface.
            loopback = self.endpoint.host in ("localhost", "::1") or self.endpoint.host.startswith(
                "127."
            )
            local_host = "127.0.0.1" if loopback else "0.0.0.0"
            try:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=(local_host, 0)
                )
            except OSError as exc:
                raise LinkError(
                    f"{self.endpoint}: cannot open a reply socket ({exc.strerror or exc})"
                ) from None
            self._transport = transport
            self._last_peer = (self.endpoint.host, self.endpoint.port)
        else:
            self._tcp_task = asyncio.create_task(self._tcp_loop(), name=f"tcp {self.endpoint}")

    async def close(self) -> None:
        """Close the socket(s) and stop reconnecting."""
        self._closed = True
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._tcp_task is not None:
            self._tcp_task.cancel()
            try:
                await self._tcp_task
            except asyncio.CancelledError:
                pass
            self._tcp_task = None
        if self._tcp_writer is not None:
            self._tcp_writer.close()
            self._tcp_writer = None

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def local_address(self) -> Address | None:
        """The bound (host, port) of a UDP link, e.g. to learn the port after binding port 0."""
        if self._transport is None:
            return None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return (str(host), int(port))

    @property
    def peer(self) -> Address | None:
        """Where messages go when their target has no address of its own yet."""
        return self._last_peer

    async def wait_connected(self, timeout_s: float) -> bool:
        """For TCP: wait until connected; for UDP: until a peer is known. False on timeout."""
        if self.endpoint.kind is not LinkKind.TCP and self._last_peer is not None:
            return True
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    # ------------------------------------------------------------------ receiving

    def subscribe(self) -> asyncio.Queue[Received]:
        """A new queue that gets every message received from now on."""
        queue: asyncio.Queue[Received] = asyncio.Queue(maxsize=self._queue_size)
        self._subscribers.append(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[Received]) -> None:
        """Stop feeding ``queue`` (no error if it was not subscribed)."""
        if queue in self._subscribers:
            self._subscribers.remove(queue)

    def add_callback(self, callback: Callable[[Received], None]) -> None:
        """Call ``callback(received)`` for every message, in the event loop."""
        self._callbacks.append(callback)

    def _on_datagram(self, data: bytes, addr: Address) -> None:
        self.stats.datagrams_received += 1
        self.stats.bytes_received += len(data)
        self._dispatch(self._decoder.datagram(data), addr)

    def _dispatch(self, messages: list[Any], addr: Address) -> None:
        if not messages:
            return
        now_s = self._clock()
        unix_time_s = self._wall_clock()
        udpin = self.endpoint.kind is LinkKind.UDPIN
        for msg in messages:
            reason = self._filter.check(msg, unix_time_s=unix_time_s)
            if reason is not None:
                # Never the message itself: a SETUP_SIGNING payload is a key.
                self.stats.rejected[reason] += 1
                continue
            self.stats.unsigned_accepted = self._filter.unsigned_accepted
            self.stats.messages_received += 1
            if udpin:
                if self._last_peer is None:
                    _log.info("%s: first packet from %s:%d", self.endpoint, *addr)
                self._last_peer = addr
                self._connected.set()
                self._peers_by_system[int(msg.get_srcSystem())] = addr
            received = Received(msg=msg, arrival_s=now_s, peer=addr)
            for queue in self._subscribers:
                try:
                    queue.put_nowait(received)
                except asyncio.QueueFull:
                    self.stats.queue_overflows += 1
            for callback in self._callbacks:
                callback(received)

    # ------------------------------------------------------------------ sending

    def send(self, msg: Any) -> bool:
        """Pack ``msg`` as MAVLink 2 from our system/component and send it.

        UDP ``udpin`` sends to the address the target system was last heard from (broadcast
        targets and unknown systems: the last peer heard). Returns False, and counts it, when
        there is nowhere to send yet.
        Signed when the link's signing says so (timestamps from ``wall_clock``, strictly
        increasing).
        """
        self._signer.prepare(self._encoder, unix_time_s=self._wall_clock())
        data = msg.pack(self._encoder)
        self._encoder.seq = (self._encoder.seq + 1) % 256
        if self.endpoint.kind is LinkKind.TCP:
            if self._tcp_writer is None:
                self.stats.dropped_no_peer += 1
                return False
            self._tcp_writer.write(data)
            self.stats.messages_sent += 1
            return True
        if self._transport is None:
            self.stats.dropped_no_peer += 1
            return False
        target = int(getattr(msg, "target_system", 0))
        addr = self._peers_by_system.get(target, self._last_peer)
        if addr is None:
            self.stats.dropped_no_peer += 1
            return False
        try:
            self._transport.sendto(data, addr)
        except OSError as exc:
            self.stats.send_failures += 1
            _log.debug("%s: send to %s failed: %s", self.endpoint, addr, exc)
            return False
        self.stats.messages_sent += 1
        return True

    # ------------------------------------------------------------------ TCP

    async def _tcp_loop(self) -> None:
        host, port = self.endpoint.host, self.endpoint.port
        while not self._closed:
            try:
                reader, writer = await asyncio.open_connection(host, port)
            except OSError as exc:
                _log.debug("%s: connect failed: %s", self.endpoint, exc)
                await asyncio.sleep(self._tcp_reconnect_s)
                continue
            self.stats.connects += 1
            _log.info("%s: connected", self.endpoint)
            self._decoder.reset_stream()
            self._tcp_writer = writer
            self._last_peer = (host, port)
            self._connected.set()
            try:
                while True:
                    data = await reader.read(65536)
                    if not data:
                        break
                    self.stats.bytes_received += len(data)
                    self._dispatch(self._decoder.stream(data), (host, port))
            except OSError as exc:
                _log.info("%s: connection lost: %s", self.endpoint, exc)
            finally:
                self._tcp_writer = None
                self._connected.clear()
                writer.close()
            if not self._closed:
                _log.info("%s: disconnected, reconnecting", self.endpoint)
                await asyncio.sleep(self._tcp_reconnect_s)


async def open_link(
    connection: str | Endpoint,
    *,
    source_system: int,
    source_component: int,
    clock: Callable[[], float] = time.monotonic,
    queue_size: int = 10_000,
    signing: LinkSigning | None = None,
    allowed_system_ids: Iterable[int] | None = None,
    wall_clock: Callable[[], float] = time.time,
) -> MavlinkLink:
    """Parse ``connection`` (e.g. ``"udpin:127.0.0.1:14550"``), open it, and return the link.

    ``signing`` and ``allowed_system_ids`` as in :class:`MavlinkLink`.

    Close it with ``await link.close()`` (or use ``async with`` on an unopened MavlinkLink).
    """
    endpoint = (
        connection if isinstance(connection, Endpoint) else parse_connection_string(connection)
    )
    link = MavlinkLink(
        endpoint,
        source_system=source_system,
        source_component=source_component,
        clock=clock,
        queue_size=queue_size,
        signing=signing,
        allowed_system_ids=allowed_system_ids,
        wall_clock=wall_clock,
    )
    await link.open()
    return link
