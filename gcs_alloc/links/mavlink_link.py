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
import contextlib
import logging
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field
from typing import Any, Final, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError, LinkError
from gcs_alloc.links.endpoints import Endpoint, LinkKind, parse_connection_string
from gcs_alloc.links.signing import (
    IncomingFilter,
    LinkSigning,
    OutgoingSigner,
    RejectReason,
    SigningMode,
)

__all__ = ["LinkStats", "MavlinkLink", "Received", "open_link"]

_log = logging.getLogger(__name__)

Address = tuple[str, int]


#: SO_RCVBUF asked for on UDP links (the kernel caps it at net.core.rmem_max).
UDP_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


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
    """Stretches of bytes that gave no valid MAVLink packet: junk, a bad CRC, length or header,
    truncation (a corrupted frame with junk around it counts once)."""
    unknown_messages: int = 0
    """Frames with a message id the dialect lacks: unverifiable (no CRC_EXTRA), so dropped.
    Junk that begins with a start marker usually counts here rather than in bad_packets."""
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


_MAGIC_V1: Final = 0xFE
_MAGIC_V2: Final = 0xFD
_HEADER_LEN_V1: Final = 6
_HEADER_LEN_V2: Final = 10
_CRC_LEN: Final = 2
_SIGNATURE_LEN: Final = 13
_IFLAG_SIGNED: Final = 0x01
_DECODE_ERRORS: Final = (mavlink2.MAVError, struct.error, ValueError, IndexError, TypeError)


class _Decoder:
    """MAVLink 2 (and 1) framing with garbage counted, not raised, and resynchronisation.

    pymavlink's own parser, after a frame fails (bad CRC, truncated, a junk byte that looks like
    a start marker), throws away as many bytes as the bad header claimed (up to 280): good frames
    behind it in the same datagram or TCP stream are lost with it, and a run of junk can chain
    that loss. This scanner instead retries one byte after the start of a frame that failed, so
    every intact frame is found wherever it sits. pymavlink's generated codec still checks each
    candidate (length, CRC with CRC_EXTRA, payload); signing is checked later by
    ``IncomingFilter``.

    Counting: ``bad_packets`` counts stretches of bytes that gave no message (a run of junk, a
    corrupted or truncated frame, or both together count once); frames with a message id this
    dialect does not know cannot be CRC-checked (no CRC_EXTRA), so they are dropped and counted
    in ``unknown_messages`` instead of reaching subscribers with made-up contents (junk that
    starts with a start marker mostly lands there too: most 24-bit message ids are unknown).
    """

    def __init__(self, stats: LinkStats) -> None:
        self._stats = stats
        # decode() only: header, length, CRC, payload. No key: signing is IncomingFilter's job.
        self._codec = mavlink2.MAVLink(file=None)
        self._pending = bytearray()
        self._stream_in_bad = False

    def datagram(self, data: bytes) -> list[Any]:
        """Every message in one datagram (a datagram never continues in the next one)."""
        messages, _, _ = self._scan(bytes(data), final=True, in_bad=False)
        return messages

    def stream(self, data: bytes) -> list[Any]:
        """Every message completed by ``data`` on a byte stream (TCP); keeps a partial frame."""
        self._pending += data
        messages, consumed, self._stream_in_bad = self._scan(
            bytes(self._pending), final=False, in_bad=self._stream_in_bad
        )
        del self._pending[:consumed]
        return messages

    def reset_stream(self) -> None:
        self._pending = bytearray()
        self._stream_in_bad = False

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete frame kept from the stream (never more than one frame)."""
        return len(self._pending)

    def _bad(self, in_bad: bool) -> bool:
        if not in_bad:
            self._stats.bad_packets += 1
        return True

    def _scan(self, buf: bytes, *, final: bool, in_bad: bool) -> tuple[list[Any], int, bool]:
        """Messages in ``buf``, bytes consumed, and whether it ends inside a bad stretch.

        ``final``: nothing follows ``buf`` (a datagram), so an incomplete frame is garbage;
        otherwise scanning stops at it and it is kept for the next call.
        """
        out: list[Any] = []
        pos = 0
        n = len(buf)
        while pos < n:
            magic = buf[pos]
            if magic != _MAGIC_V2 and magic != _MAGIC_V1:
                in_bad = self._bad(in_bad)
                v2 = buf.find(_MAGIC_V2, pos)
                v1 = buf.find(_MAGIC_V1, pos)
                starts = [i for i in (v1, v2) if i >= 0]
                pos = min(starts) if starts else n
                continue
            v2_frame = magic == _MAGIC_V2
            need = 3 if v2_frame else 2
            if n - pos < need:
                if not final:
                    break
                in_bad = self._bad(in_bad)
                pos = n
                continue
            payload_len = buf[pos + 1]
            flags = buf[pos + 2] if v2_frame else 0
            length = (_HEADER_LEN_V2 if v2_frame else _HEADER_LEN_V1) + payload_len + _CRC_LEN
            if flags & _IFLAG_SIGNED:
                length += _SIGNATURE_LEN
            if n - pos < length:
                if not final:
                    break
                in_bad = self._bad(in_bad)  # truncated: a real frame may start inside it
                pos += 1
                continue
            msg = None
            if not flags & ~_IFLAG_SIGNED:  # unknown incompat flags: the spec says drop
                try:
                    msg = self._codec.decode(bytearray(buf[pos : pos + length]))
                except _DECODE_ERRORS as exc:
                    _log.debug("undecodable MAVLink frame: %s", exc)
            if msg is None:
                in_bad = self._bad(in_bad)
                pos += 1
                continue
            if isinstance(msg, mavlink2.MAVLink_unknown):
                # Unverifiable: rescan inside it (it may be junk hiding a real frame), but count
                # its bytes as this, not as bad packets: a newer autopilot's message is no fault.
                self._stats.unknown_messages += 1
                in_bad = True
                pos += 1
                continue
            out.append(msg)
            in_bad = False
            pos += length
        return out, pos, in_bad


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._link.feed_datagram(data, (str(addr[0]), int(addr[1])))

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
    peer_timeout_s : float
        ``udpin``: a peer not heard from for this long gets no more untargeted messages
        (HEARTBEAT, STATUSTEXT); at most ``MAX_PEERS`` are kept, the longest silent dropped first.
        On an unsigned link a peer counts even when the allowlist drops its messages (a GCS
        beside an allowlisted fleet hears us; nothing targeted is sent to it).
    """

    #: ``udpin``: how many peers get untargeted messages (a router, a few GCSs, the vehicles).
    MAX_PEERS = 64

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
        peer_timeout_s: float = 30.0,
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
        self._by_system: dict[int, list[asyncio.Queue[Received]]] = {}
        # A per-system queue's message types, where it asked for some only (a mission transfer
        # need not wake for the vehicle's telemetry).
        self._kinds: dict[asyncio.Queue[Received], frozenset[str]] = {}
        self._callbacks: list[Callable[[Received], None]] = []
        self._transport: asyncio.DatagramTransport | None = None
        self._peers_by_system: dict[int, Address] = {}
        self._last_peer: Address | None = None
        self._peer_heard_s: dict[Address, float] = {}  # udpin: every peer, last heard
        self._peer_timeout_s = peer_timeout_s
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
            self._grow_receive_buffer()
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
            self._grow_receive_buffer()
            self._last_peer = (self.endpoint.host, self.endpoint.port)
        else:
            self._tcp_task = asyncio.create_task(self._tcp_loop(), name=f"tcp {self.endpoint}")

    def _grow_receive_buffer(self) -> None:
        # The default (~200 kB) holds only tens of milliseconds of a 200-vehicle fleet's telemetry;
        # the kernel caps the request at net.core.rmem_max.
        sock = None if self._transport is None else self._transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)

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

    def subscribe(self, system_id: int | None = None,
                  kinds: Collection[str] | None = None) -> asyncio.Queue[Received]:
        """A new queue that gets every message received from now on — or, with ``system_id``,
        only that system's (a mission transfer to one vehicle need not wake for 199 others),
        and with ``kinds`` too, only messages of those types (``get_type()`` names: nor for
        the vehicle's own telemetry, ~18 messages a second)."""
        if kinds is not None and system_id is None:
            raise ValueError("subscribe: kinds are for one system's queue (give system_id)")
        queue: asyncio.Queue[Received] = asyncio.Queue(maxsize=self._queue_size)
        if system_id is None:
            self._subscribers.append(queue)
        else:
            self._by_system.setdefault(int(system_id), []).append(queue)
            if kinds is not None:
                self._kinds[queue] = frozenset(kinds)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[Received]) -> None:
        """Stop feeding ``queue`` (no error if it was not subscribed)."""
        self._kinds.pop(queue, None)
        if queue in self._subscribers:
            self._subscribers.remove(queue)
            return
        for sysid, queues in list(self._by_system.items()):
            if queue in queues:
                queues.remove(queue)
                if not queues:
                    del self._by_system[sysid]
                return

    def add_callback(self, callback: Callable[[Received], None]) -> None:
        """Call ``callback(received)`` for every message, in the event loop."""
        self._callbacks.append(callback)

    def feed_datagram(self, data: bytes, peer: Address) -> None:
        """Handle one datagram from ``peer`` as if it had just arrived on the socket.

        What the UDP socket calls; public for tests without sockets and for adapters that read
        datagrams themselves. Garbage is counted in :attr:`stats`, never raised.
        """
        self.stats.datagrams_received += 1
        self.stats.bytes_received += len(data)
        self._dispatch(self._decoder.datagram(data), peer)

    def feed_stream(self, data: bytes, peer: Address) -> None:
        """Handle bytes of a byte stream (TCP, a serial port) from ``peer``.

        A frame split across calls is completed by the next call (at most one frame is kept);
        after garbage the next intact frame is found again.
        """
        self.stats.bytes_received += len(data)
        self._dispatch(self._decoder.stream(data), peer)

    _on_datagram = feed_datagram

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
                if (udpin and reason is RejectReason.NOT_ALLOWED
                        and self.signing.mode is SigningMode.OFF):
                    # The allowlist says whose messages we believe, not who hears us: a GCS
                    # (system 255) beside an allowlisted fleet still gets our HEARTBEAT and
                    # STATUSTEXT. Nothing targeted follows it, and on an unsigned link anyone
                    # could get the same by claiming an allowed system id.
                    self._heard_peer(addr, now_s)
                continue
            self.stats.unsigned_accepted = self._filter.unsigned_accepted
            self.stats.messages_received += 1
            if udpin:
                if self._last_peer is None:
                    _log.info("%s: first packet from %s:%d", self.endpoint, *addr)
                self._last_peer = addr
                self._connected.set()
                self._peers_by_system[int(msg.get_srcSystem())] = addr
                self._heard_peer(addr, now_s)
            received = Received(msg=msg, arrival_s=now_s, peer=addr)
            targets = self._subscribers
            per_system = self._by_system.get(int(msg.get_srcSystem())) if self._by_system else None
            if per_system:
                kind = msg.get_type()
                targets = [*targets, *(q for q in per_system if (wanted := self._kinds.get(q))
                                       is None or kind in wanted)]
            for queue in targets:
                try:
                    queue.put_nowait(received)
                except asyncio.QueueFull:
                    self.stats.queue_overflows += 1
            for callback in self._callbacks:
                callback(received)

    # ------------------------------------------------------------------ sending

    def send(self, msg: Any) -> bool:
        """Pack ``msg`` as MAVLink 2 from our system/component and send it.

        UDP ``udpin`` sends a targeted message to the address its target system was last heard
        from (an unknown system: the last peer heard), and an untargeted one (HEARTBEAT,
        STATUSTEXT, ``target_system`` 0) to every peer heard within ``peer_timeout_s`` — a
        router and each GCS behind its own port all hear us. Returns False, and counts it, when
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
        if target == 0 and self.endpoint.kind is LinkKind.UDPIN:
            addrs = self._live_peers()
        else:
            addr = self._peers_by_system.get(target, self._last_peer)
            addrs = [] if addr is None else [addr]
        if not addrs:
            self.stats.dropped_no_peer += 1
            return False
        sent = False
        for addr in addrs:
            try:
                self._transport.sendto(data, addr)
                sent = True
            except OSError as exc:
                self.stats.send_failures += 1
                _log.debug("%s: send to %s failed: %s", self.endpoint, addr, exc)
        if sent:
            self.stats.messages_sent += 1
        return sent

    def _heard_peer(self, addr: Address, now_s: float) -> None:
        heard = self._peer_heard_s
        if addr not in heard and len(heard) >= self.MAX_PEERS:
            del heard[min(heard, key=heard.__getitem__)]
        heard[addr] = now_s

    def _live_peers(self) -> list[Address]:
        """``udpin`` peers heard within ``peer_timeout_s`` (the last one heard always)."""
        now_s = self._clock()
        live = [a for a, t in self._peer_heard_s.items() if now_s - t <= self._peer_timeout_s]
        if not live and self._last_peer is not None:
            live = [self._last_peer]
        return live

    @property
    def peers(self) -> list[Address]:
        """``udpin``: the peers untargeted messages go to now."""
        return self._live_peers()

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
                    self.feed_stream(data, (host, port))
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
