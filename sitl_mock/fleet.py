"""The I/O shell: a fleet of :class:`~sitl_mock.vehicle.VehicleCore` behind UDP sockets.

One background thread serves every vehicle with a selector and a deadline heap, so a fleet costs
one thread however large it is. Vehicle k sends from its own ephemeral socket on ``host`` to
``host:(base_port + k - 1)`` and answers whoever talks to it there, as PX4 SITL does (a GCS
listens with ``udpin:127.0.0.1:PORT``). With ``router_port`` the fleet shares one socket and
routes incoming messages by ``target_system``, as a MAVLink router would. Datagrams pass through
each vehicle's seeded :class:`~sitl_mock.faults.FaultyLink` in each direction.

Usage::

    from sitl_mock import Fleet, default_fleet
    with Fleet.start(default_fleet(3, base_port=port)) as fleet:
        truth = fleet.vehicle(1).truth()
        fleet.vehicle(2).silence(duration_s=5.0)

Everything the thread touches is guarded by one lock; :class:`VehicleHandle` methods take it.
Stopping joins the thread and closes every socket; an error in the thread is re-raised by
:meth:`Fleet.stop` as :class:`~sitl_mock.errors.FleetError`.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import selectors
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from types import TracebackType
from typing import Self

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .config import MockFleetConfig, SilenceWindow, VehicleFaults
from .constants import Flavour, FlightMode
from .errors import FleetError
from .faults import FaultyLink
from .geo import GeoPosition
from .mavlink_vocab import MavResult
from .mission import MissionItem
from .vehicle import Truth, VehicleCore

log = logging.getLogger(__name__)

_MAX_SELECT_S = 0.05
_RECV_BYTES = 65535


class _Slot:
    """A vehicle and its link: codec, socket, destination, faulty links."""

    __slots__ = (
        "core",
        "deadline",
        "dest",
        "downlink",
        "encoder",
        "index",
        "parser",
        "received",
        "sent",
        "sock",
        "uplink",
    )

    def __init__(self, core: VehicleCore, sock: socket.socket, dest: tuple[str, int],
                 uplink: FaultyLink, downlink: FaultyLink, index: int) -> None:
        self.core = core
        self.encoder = mavlink2.MAVLink(None, srcSystem=core.system_id, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.sock = sock
        self.dest = dest
        self.uplink = uplink
        self.downlink = downlink
        self.deadline: float | None = None
        self.index = index
        self.sent = 0
        self.received = 0

    def next_deadline(self) -> float | None:
        ds = [d for d in (self.core.next_deadline(), self.uplink.next_deadline(),
                          self.downlink.next_deadline()) if d is not None]
        return min(ds) if ds else None

    def service(self, now_s: float) -> None:
        for data in self.uplink.due(now_s):
            try:
                msgs = self.parser.parse_buffer(data) or []
            except mavlink2.MAVError:
                msgs = []
            for msg in msgs:
                self.received += 1
                self.core.receive_message(msg, now_s)
        self.core.handle_timer(now_s)
        for msg in self.core.messages_to_send():
            self.downlink.submit(msg.pack(self.encoder), now_s)
        for data in self.downlink.due(now_s):
            try:
                self.sock.sendto(data, self.dest)
                self.sent += 1
            except OSError:
                pass  # nobody listening yet (ICMP port unreachable) or buffer full: as UDP does


class VehicleHandle:
    """Thread-safe access to one running vehicle of a :class:`Fleet`."""

    def __init__(self, fleet: Fleet, slot: _Slot) -> None:
        self._fleet = fleet
        self._slot = slot

    @property
    def system_id(self) -> int:
        return self._slot.core.system_id

    @property
    def flavour(self) -> Flavour:
        return self._slot.core.flavour

    @property
    def port(self) -> int:
        """The UDP port a GCS listens on (``udpin:HOST:PORT``) to talk to this vehicle."""
        return self._fleet.config.port_of(self.system_id)

    @property
    def local_address(self) -> tuple[str, int]:
        """The address the vehicle sends from."""
        addr = self._slot.sock.getsockname()
        return (addr[0], addr[1])

    def truth(self) -> Truth:
        """The vehicle's true state now (position, velocity, mode, mission progress)."""
        with self._fleet._lock:
            return self._slot.core.truth(self._fleet.now_s())

    def truth_position(self) -> GeoPosition:
        """The vehicle's true position now (WGS-84, altitude MSL)."""
        return self.truth().position

    @property
    def mission_items(self) -> tuple[MissionItem, ...]:
        """The stored mission as a download would return it."""
        with self._fleet._lock:
            return self._slot.core.mission.items

    @property
    def faults(self) -> VehicleFaults:
        return self._slot.core.faults

    def set_faults(self, faults: VehicleFaults) -> None:
        """Replace the vehicle's faults (both directions, mission rejection, slowness) now."""
        with self._fleet._lock:
            self._slot.core.set_faults(faults)
            self._slot.uplink.faults = faults.uplink
            self._slot.downlink.faults = faults.downlink
            self._fleet._wake()

    def silence(self, duration_s: float | None = None, *, uplink: bool = True,
                downlink: bool = True) -> None:
        """Make the link carry nothing from now, for ``duration_s`` (None: for good)."""
        with self._fleet._lock:
            now = self._fleet.now_s()
            window = SilenceWindow(start_s=now, end_s=None if duration_s is None else now + duration_s)
            f = self._slot.core.faults
            new = replace(
                f,
                uplink=f.uplink.with_silence(window, now) if uplink else f.uplink,
                downlink=f.downlink.with_silence(window, now) if downlink else f.downlink)
        self.set_faults(new)

    def counters(self) -> dict[str, int]:
        """Datagrams sent/received and dropped/corrupted/duplicated by its faults; mission
        uploads begun and accepted by the vehicle."""
        s = self._slot
        with self._fleet._lock:
            return {"sent": s.sent, "received_messages": s.received,
                    "downlink_dropped": s.downlink.dropped, "uplink_dropped": s.uplink.dropped,
                    "downlink_corrupted": s.downlink.corrupted,
                    "downlink_duplicated": s.downlink.duplicated,
                    "mission_uploads_started": s.core.mission.uploads_started,
                    "mission_uploads_accepted": s.core.mission.uploads_accepted}

    # The operator's hand (see VehicleCore.operator_*): what a pilot or another GCS does.

    def set_mode(self, mode: FlightMode) -> MavResult:
        """The pilot switches the vehicle to ``mode`` (as with the RC mode switch)."""
        with self._fleet._lock:
            result = self._slot.core.operator_set_mode(mode, self._fleet.now_s())
            self._fleet._wake()
            return result

    def arm(self) -> MavResult:
        """The pilot arms the vehicle."""
        with self._fleet._lock:
            result = self._slot.core.operator_arm(self._fleet.now_s())
            self._fleet._wake()
            return result

    def load_mission(self, items: list[MissionItem] | tuple[MissionItem, ...]) -> None:
        """Someone else replaces the stored mission with ``items`` (empty: clears it)."""
        with self._fleet._lock:
            self._slot.core.operator_load_mission(items, self._fleet.now_s())
            self._fleet._wake()


class Fleet:
    """A running fleet of emulated vehicles. Build with :meth:`start`; stop with :meth:`stop`
    or by leaving the ``with`` block."""

    def __init__(self, config: MockFleetConfig) -> None:
        self.config = config
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sockets: list[socket.socket] = []
        self._slots: dict[int, _Slot] = {}
        self._by_socket: dict[socket.socket, list[_Slot]] = {}
        self._heap: list[tuple[float, int, int]] = []
        self._order = itertools.count()
        self._slot_list: list[_Slot] = []
        self._t0 = time.monotonic()
        self._error: BaseException | None = None
        self._closed = False

    # ------------------------------------------------------------------ lifecycle

    @classmethod
    def start(cls, config: MockFleetConfig) -> Fleet:
        """Bind the sockets and start serving ``config``'s vehicles in a background thread."""
        fleet = cls(config)
        try:
            fleet._open()
        except BaseException:
            fleet._close()
            raise
        return fleet

    def _open(self) -> None:
        cfg = self.config
        self._t0 = time.monotonic()
        self._selector.register(self._wake_r, selectors.EVENT_READ)
        shared: socket.socket | None = None
        if cfg.router_port is not None:
            shared = self._new_socket()
            self._by_socket[shared] = []
        for i, vcfg in enumerate(cfg.vehicles):
            seq = np.random.SeedSequence([cfg.seed, vcfg.system_id])
            est_seed, up_seed, down_seed = seq.spawn(3)
            core = VehicleCore(vcfg, home=cfg.home, rng=np.random.default_rng(est_seed),
                               start_s=0.0, speedup=cfg.speedup)
            sock = shared if shared is not None else self._new_socket()
            slot = _Slot(core, sock, (cfg.host, cfg.port_of(vcfg.system_id)),
                         FaultyLink(vcfg.faults.uplink, np.random.default_rng(up_seed)),
                         FaultyLink(vcfg.faults.downlink, np.random.default_rng(down_seed)), i)
            self._slots[vcfg.system_id] = slot
            self._slot_list.append(slot)
            self._by_socket.setdefault(sock, []).append(slot)
            self._reschedule(slot)
        self._thread = threading.Thread(target=self._run, name="sitl-mock-fleet", daemon=True)
        self._thread.start()

    def _new_socket(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sockets.append(sock)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        sock.bind((self.config.host, 0))
        sock.setblocking(False)
        self._selector.register(sock, selectors.EVENT_READ)
        return sock

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread, close every socket. Idempotent. Re-raises a thread error."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise FleetError(f"fleet thread did not stop within {timeout_s} s")
        self._close()
        if self._error is not None:
            err, self._error = self._error, None
            raise FleetError(f"the fleet thread failed: {err!r}") from err

    def _close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in self._sockets:
            s.close()
        self._wake_r.close()
        self._wake_w.close()
        self._selector.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ access

    def now_s(self) -> float:
        """Fleet time: wall seconds since start (what silence windows are expressed in)."""
        return time.monotonic() - self._t0

    def vehicle(self, system_id: int) -> VehicleHandle:
        slot = self._slots.get(system_id)
        if slot is None:
            raise FleetError(f"no vehicle with system id {system_id}; have {sorted(self._slots)}")
        return VehicleHandle(self, slot)

    def __iter__(self) -> Iterator[VehicleHandle]:
        return (VehicleHandle(self, s) for s in self._slot_list)

    def __len__(self) -> int:
        return len(self._slot_list)

    def endpoints(self) -> list[tuple[int, Flavour, str, int]]:
        """(system id, flavour, host, port) of every vehicle, in order."""
        return [(s.core.system_id, s.core.flavour, self.config.host,
                 self.config.port_of(s.core.system_id)) for s in self._slot_list]

    # ------------------------------------------------------------------ the loop

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass

    def _reschedule(self, slot: _Slot) -> None:
        d = slot.next_deadline()
        slot.deadline = d
        if d is not None:
            heapq.heappush(self._heap, (d, next(self._order), slot.index))

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                now = self.now_s()
                with self._lock:
                    top = self._heap[0][0] if self._heap else now + _MAX_SELECT_S
                timeout = min(max(0.0, top - now), _MAX_SELECT_S)
                events = self._selector.select(timeout)
                with self._lock:
                    now = self.now_s()
                    for key, _ in events:
                        sock = key.fileobj
                        if sock is self._wake_r:
                            try:
                                while self._wake_r.recv(4096):
                                    pass
                            except BlockingIOError:
                                pass
                            for slot in self._slot_list:  # faults may have changed
                                self._reschedule(slot)
                            continue
                        assert isinstance(sock, socket.socket)
                        self._receive(sock, now)
                    self._service_due(now)
        except BaseException as exc:  # reported by stop()
            log.exception("sitl-mock fleet thread failed")
            self._error = exc

    def _receive(self, sock: socket.socket, now: float) -> None:
        slots = self._by_socket.get(sock, [])
        routed = self.config.router_port is not None
        while True:
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ECONNREFUSED reported late: nothing to read
            if routed:
                targets = self._route(data, slots)
            else:
                targets = slots
            for slot in targets:
                slot.dest = addr  # answer whoever talks to us
                slot.uplink.submit(data, now)
                self._reschedule(slot)

    def _route(self, data: bytes, slots: list[_Slot]) -> list[_Slot]:
        # Peek at target_system of the first message in the datagram (a router's job).
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except mavlink2.MAVError:
            msgs = []
        targets: set[int] = set()
        for m in msgs:
            t = getattr(m, "target_system", 0)
            if t == 0 or m.get_type() == "BAD_DATA":
                return slots
            targets.add(t)
        return [s for s in slots if s.core.system_id in targets] if targets else slots

    def _service_due(self, now: float) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now:
            d, _, idx = heapq.heappop(heap)
            slot = self._slot_list[idx]
            if slot.deadline != d:
                continue  # stale entry
            slot.service(now)
            self._reschedule(slot)
