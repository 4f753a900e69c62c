"""The GCS side of the MAVLink mission protocol, as a sans-I/O state machine.

What this is for: uploading, downloading and clearing one vehicle's mission (or fence, or rally
list) reliably over a lossy link. One :class:`MissionClient` serves one (target system, target
component, mission type) and runs one transfer at a time; the daemon keeps one per vehicle, so a
slow vehicle never delays another.

What it must not do: no sockets, no clock, no asyncio, no ``pymavlink.mavutil``. It is fed decoded
messages and the time (``now_s``, monotonic seconds) and hands back messages to send, a deadline
and events; a thin shell (``gcs_alloc.links.driver``) does the I/O.

Theory of operation (h11/aioquic style)
---------------------------------------
The caller starts a transfer (:meth:`MissionClient.start_upload`, ``start_download``,
``start_clear``), then loops: send everything :meth:`~MissionClient.messages_to_send` returns,
wait for a message or until :meth:`~MissionClient.next_deadline`, pass what arrived to
:meth:`~MissionClient.receive_message` or call :meth:`~MissionClient.handle_timer`, and read
:meth:`~MissionClient.next_event` until it gives a terminal event (``UploadSucceeded``,
``DownloadSucceeded``, ``ClearSucceeded`` or ``TransferFailed``).

The exchanges (MAVLink mission protocol; spec defaults 1500 ms, 250 ms for items, 5 retries)::

    upload:   COUNT(n) -> vehicle requests seq k (MISSION_REQUEST_INT or legacy MISSION_REQUEST)
              -> MISSION_ITEM_INT(k) ... -> vehicle MISSION_ACK
    download: REQUEST_LIST -> vehicle COUNT(n) -> REQUEST_INT(k) -> ITEM(k) ... -> our MISSION_ACK
    clear:    CLEAR_ALL -> vehicle MISSION_ACK

States and the messages each one acts on are in ``_TRANSITIONS`` (one table); anything else is
ignored and counted in :attr:`MissionClient.ignored_messages`. Timeouts:

- waiting for the first request after COUNT, for COUNT after REQUEST_LIST, for the ACK of
  CLEAR_ALL (and for the final ACK, below): the vehicle's smoothed round trip plus four times
  its variation (RFC 6298's SRTT + 4·RTTVAR, from the replies to messages sent once, kept across
  transfers in a :class:`RoundTripEstimate`), doubled at each resend, within
  [``min_timeout_s``, ``timeout_s``]; ``timeout_s`` until the first reply is measured. A lost
  COUNT or ACK on a fast link then costs a few round trips instead of the spec's 1.5 s;
- during an upload the vehicle drives (it re-requests lost items itself), so when it falls
  silent for ``timeout_s`` we only count a retry and keep waiting; once every item has gone out
  we send the last item again instead (it, or the final ACK, was lost: PX4 re-acknowledges a
  repeated last item). If the ACK never comes, ``TransferFailed.maybe_accepted`` says so;
- during a download each MISSION_REQUEST_INT waits ``item_timeout_s``, then is sent again.

``max_retries`` sets the patience: a transfer fails after ``max_retries`` resends and
``(max_retries + 1)`` waits of ``timeout_s`` (``item_timeout_s`` for download items) without
progress, however short the adaptive waits were; ``retries`` in the events counts
all of them (plus items sent again because the vehicle asked twice), for the daemon's log.
A MISSION_ACK with an error ends the transfer with its :class:`MavMissionResult`, except
``INVALID_SEQUENCE`` during an upload: ArduPilot sends it for an out-of-order item and goes on
requesting, so it is counted, not fatal (a vehicle that really gave up is caught by the timeout).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError, LocalProtocolError, ProtocolError, RemoteProtocolError
from gcs_alloc.mavlink_vocab import MavMissionResult, MavMissionType
from gcs_alloc.mission.items import MissionItem, item_from_message, item_to_message

__all__ = [
    "MISSION_MESSAGES",
    "ClearSucceeded",
    "DownloadSucceeded",
    "Event",
    "FailureReason",
    "Fault",
    "MissionClient",
    "MissionProtocolConfig",
    "Operation",
    "TransferFailed",
    "UploadSucceeded",
]


class Operation(Enum):
    """The kind of transfer."""

    UPLOAD = "upload"
    DOWNLOAD = "download"
    CLEAR = "clear"


class Fault(Enum):
    """Whose fault a failed transfer is."""

    LOCAL = "local"
    """We cancelled it or misused the protocol."""
    REMOTE = "remote"
    """The vehicle refused, broke the protocol, or stopped answering (or the link lost it all)."""


class FailureReason(Enum):
    """Why a transfer failed."""

    TIMEOUT = "timeout"
    ERROR_ACK = "error_ack"
    PROTOCOL_VIOLATION = "protocol_violation"
    CANCELLED = "cancelled"


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionProtocolConfig:
    """Timeouts and retries of the mission protocol (defaults from the MAVLink spec).

    Parameters
    ----------
    timeout_s : float
        Wait for a COUNT, the first request, an ACK, or the vehicle's next request, s.
    item_timeout_s : float
        Wait for a requested item during a download, s.
    min_timeout_s : float or None
        Shortest adaptive wait for a reply, s (``<= timeout_s``; equal to it: the spec's fixed
        timeout). None: 0.2 s, or ``timeout_s`` if that is shorter.
    max_retries : int
        Resends without progress before the transfer may fail (>= 0); it fails once it has
        also waited ``(max_retries + 1) * timeout_s`` since its last progress.
    max_items : int
        Largest mission accepted in a download (a larger COUNT is a protocol violation).
    """

    timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    min_timeout_s: float | None = None
    max_retries: int = 5
    max_items: int = 65535

    def __post_init__(self) -> None:
        for name in ("timeout_s", "item_timeout_s", "min_timeout_s"):
            value = getattr(self, name)
            if value is None and name == "min_timeout_s":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise InputError(f"MissionProtocolConfig.{name} must be > 0, got {value!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int):
            raise InputError(
                f"MissionProtocolConfig.max_retries must be an int, got {self.max_retries!r}"
            )
        if self.max_retries < 0:
            raise InputError(f"MissionProtocolConfig.max_retries={self.max_retries} must be >= 0")
        if not 1 <= self.max_items <= 65535:
            raise InputError(f"MissionProtocolConfig.max_items={self.max_items} not in [1, 65535]")
        if self.min_timeout_s is not None and self.min_timeout_s > self.timeout_s:
            raise InputError(f"MissionProtocolConfig.min_timeout_s={self.min_timeout_s} is above "
                             f"timeout_s={self.timeout_s}")


    @property
    def reply_floor_s(self) -> float:
        """The shortest adaptive wait in effect."""
        if self.min_timeout_s is None:
            return min(_DEFAULT_MIN_TIMEOUT_S, self.timeout_s)
        return self.min_timeout_s


_DEFAULT_MIN_TIMEOUT_S: Final = 0.2


class RoundTripEstimate:
    """One vehicle's round trip (RFC 6298: SRTT and RTTVAR), shared by its transfers.

    Mutable on purpose: every client of one vehicle feeds it, so a transfer starts with what
    the last one measured. Samples come only from replies to a message sent once (Karn's rule:
    after a resend, which copy was answered is unknown).
    """

    __slots__ = ("rttvar_s", "samples", "srtt_s")

    def __init__(self) -> None:
        self.srtt_s: float | None = None
        self.rttvar_s = 0.0
        self.samples = 0

    def add(self, rtt_s: float) -> None:
        """One measured round trip, s (negative or non-finite ones are ignored)."""
        if not (rtt_s >= 0.0 and rtt_s < float("inf")):
            return
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = rtt_s, rtt_s / 2
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - rtt_s)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * rtt_s
        self.samples += 1

    def wait_s(self, floor_s: float, cap_s: float) -> float:
        """SRTT + 4·RTTVAR within [floor_s, cap_s]; ``cap_s`` before the first sample."""
        if self.srtt_s is None:
            return cap_s
        return min(cap_s, max(floor_s, self.srtt_s + 4.0 * self.rttvar_s))


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadSucceeded:
    """The vehicle acknowledged the whole mission with MAV_MISSION_ACCEPTED.

    ``attempts`` counts MISSION_COUNT sends; ``retries`` counts every resend and every silent
    period waited out; ``duration_s`` runs from ``start_upload`` to the ACK.
    """

    item_count: int
    attempts: int
    retries: int
    duration_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class DownloadSucceeded:
    """The vehicle's whole list was read; we sent the final MISSION_ACK."""

    items: tuple[MissionItem, ...]
    attempts: int
    retries: int
    duration_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ClearSucceeded:
    """The vehicle acknowledged MISSION_CLEAR_ALL with MAV_MISSION_ACCEPTED."""

    attempts: int
    retries: int
    duration_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class TransferFailed:
    """A transfer ended without success.

    Parameters
    ----------
    operation : Operation
        What was attempted.
    reason : FailureReason
        Timeout, error ACK, protocol violation by the vehicle, or our cancel.
    fault : Fault
        Whose fault it is.
    result : MavMissionResult | int | None
        The MAV_MISSION_RESULT of the vehicle's error ACK, or the one we sent it, or None.
    detail : str
        One line for the operator's log.
    items_sent : int
        Upload: distinct items the vehicle requested and we sent.
    item_count : int
        Upload: items in the mission (0 for download and clear).
    """

    operation: Operation
    reason: FailureReason
    fault: Fault
    result: int | None
    detail: str
    attempts: int
    retries: int
    duration_s: float
    items_sent: int = 0
    item_count: int = 0

    @property
    def maybe_accepted(self) -> bool:
        """An upload timed out after every item went out: only the final ACK is missing, and
        the vehicle may well hold the mission. Verify by downloading before uploading again."""
        return (
            self.operation is Operation.UPLOAD
            and self.reason is FailureReason.TIMEOUT
            and self.item_count > 0
            and self.items_sent == self.item_count
        )

    @property
    def retry_later(self) -> bool:
        """Whether trying the same transfer again later is reasonable.

        True for timeouts; for NO_SPACE (ArduPilot refuses uploads with it while booting:
        "Only 0 items are supported"); and for MAV_MISSION_ERROR, the generic code, which both
        autopilots also send in answer to a stray item (ArduPilot to any item while it is not
        receiving, PX4 to one while idle). A copy of an item of an earlier attempt or transfer,
        duplicated or delayed by the link, gets that answer, and it can arrive in the middle of
        the next upload: no refusal of this mission (tests/integration/test_chaos.py held a
        vehicle that took its mission for one). The daemon decides, e.g. from
        HEARTBEAT.system_status, and bounds the attempts.
        """
        return self.reason is FailureReason.TIMEOUT or self.result in (
            MavMissionResult.NO_SPACE, MavMissionResult.ERROR)

    def to_exception(self) -> ProtocolError:
        """The error to raise for this failure: local or remote, as ``fault`` says."""
        result = "" if self.result is None else f" ({_result_name(self.result)})"
        text = f"mission {self.operation.value} failed: {self.reason.value}{result}: {self.detail}"
        if self.fault is Fault.LOCAL:
            return LocalProtocolError(text)
        return RemoteProtocolError(text)


Event = UploadSucceeded | DownloadSucceeded | ClearSucceeded | TransferFailed


def _result_name(result: int) -> str:
    try:
        return MavMissionResult(result).name
    except ValueError:
        return str(result)


class _State(Enum):
    IDLE = "idle"
    UPLOAD_AWAIT_FIRST_REQUEST = "upload_await_first_request"
    UPLOAD_SENDING_ITEMS = "upload_sending_items"
    DOWNLOAD_AWAIT_COUNT = "download_await_count"
    DOWNLOAD_AWAIT_ITEM = "download_await_item"
    CLEAR_AWAIT_ACK = "clear_await_ack"


_OPERATION_OF: Final = {
    _State.UPLOAD_AWAIT_FIRST_REQUEST: Operation.UPLOAD,
    _State.UPLOAD_SENDING_ITEMS: Operation.UPLOAD,
    _State.DOWNLOAD_AWAIT_COUNT: Operation.DOWNLOAD,
    _State.DOWNLOAD_AWAIT_ITEM: Operation.DOWNLOAD,
    _State.CLEAR_AWAIT_ACK: Operation.CLEAR,
}

#: The message types a transfer reads (any other is ignored: the driver need not feed them).
MISSION_MESSAGES: Final = frozenset(
    {
        "MISSION_ACK",
        "MISSION_COUNT",
        "MISSION_REQUEST",
        "MISSION_REQUEST_INT",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "MISSION_REQUEST_LIST",
        "MISSION_CLEAR_ALL",
    }
)


class MissionClient:
    """Mission-protocol client for one vehicle component and one mission type.

    Parameters
    ----------
    own_system, own_component : int
        Our MAVLink address; messages the vehicle addresses to someone else (e.g. the
        operator's GCS doing its own transfer) are ignored.
    target_system, target_component : int
        The vehicle's address. ``target_component=0`` accepts answers from any component.
    mission_type : MavMissionType
        Which list this client transfers; ``ALL`` only for :meth:`start_clear`.
    config : MissionProtocolConfig
        Timeouts and retries.

    Examples
    --------
    >>> client = MissionClient(own_system=250, own_component=190, target_system=1)
    >>> client.start_clear(now_s=0.0)
    >>> [m.get_type() for m in client.messages_to_send()], client.next_deadline()
    (['MISSION_CLEAR_ALL'], 1.5)
    """

    def __init__(
        self,
        *,
        own_system: int,
        own_component: int,
        target_system: int,
        target_component: int = 1,
        mission_type: int = MavMissionType.MISSION,
        config: MissionProtocolConfig | None = None,
        round_trip: RoundTripEstimate | None = None,
    ) -> None:
        for name, value in (
            ("own_system", own_system),
            ("own_component", own_component),
            ("target_system", target_system),
            ("target_component", target_component),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
                raise InputError(f"MissionClient {name}={value!r} must be an int in [0, 255]")
        if own_system == 0 or target_system == 0:
            raise InputError("MissionClient own_system and target_system must not be 0 (broadcast)")
        try:
            self.mission_type = MavMissionType(mission_type)
        except ValueError as exc:
            raise InputError(
                f"MissionClient mission_type={mission_type!r} is not a MAV_MISSION_TYPE"
            ) from exc
        self.own_system = own_system
        self.own_component = own_component
        self.target_system = target_system
        self.target_component = target_component
        self.config = config if config is not None else MissionProtocolConfig()
        #: This vehicle's round trip (pass the same object to its next clients).
        self.round_trip = round_trip if round_trip is not None else RoundTripEstimate()
        self.ignored_messages = 0
        """Mission-protocol messages dropped: other sender, addressee or type, stale, unexpected."""
        self._state = _State.IDLE
        self._outbox: list[Any] = []
        self._events: deque[Event] = deque()
        self._deadline: float | None = None
        self._started_s = 0.0
        self._attempts = 0
        self._retries = 0
        self._step_retries = 0
        self._progress_s = 0.0
        # The message whose reply is timed: when it went out, and whether it was sent once.
        self._probe_s: float | None = None
        self._upload: tuple[MissionItem, ...] = ()
        self._sent_seqs: set[int] = set()
        self._last_sent_seq: int | None = None
        self._repeated_item = False  # some item went out more than once
        # When a MAV_MISSION_ERROR came before every item went out (None: none did): perhaps the
        # answer to a stray copy, so the upload waits for the vehicle to go on (see _on_upload_ack).
        self._error_s: float | None = None
        self._error_result = int(MavMissionResult.ERROR)
        self._reply_to = target_component
        self._download_count = 0
        self._downloaded: list[MissionItem] = []

    # ------------------------------------------------------------------ public API

    @property
    def busy(self) -> bool:
        """Whether a transfer is running."""
        return self._state is not _State.IDLE

    @property
    def state(self) -> str:
        """The state's name, for logs and tests."""
        return self._state.value

    def start_upload(self, items: Sequence[MissionItem], now_s: float) -> None:
        """Start uploading ``items`` (seq 0..n-1, this client's mission type).

        Raises
        ------
        LocalProtocolError
            If a transfer is running, ``items`` is empty (use :meth:`start_clear`: an empty
            upload means "clear", and MAVSDK's vehicle side freezes after one), or the items
            are not numbered 0..n-1 or are of another mission type.
        """
        self._require_idle("upload")
        if self.mission_type is MavMissionType.ALL:
            raise LocalProtocolError(
                "cannot upload with mission_type ALL; use MISSION, FENCE or RALLY"
            )
        items = tuple(items)
        if not items:
            raise LocalProtocolError("empty upload: use start_clear() to remove a mission")
        if len(items) > 65535:
            raise LocalProtocolError(f"{len(items)} items do not fit MISSION_COUNT (max 65535)")
        for index, item in enumerate(items):
            if not isinstance(item, MissionItem):
                raise LocalProtocolError(
                    f"items[{index}] is {type(item).__name__}, not MissionItem"
                )
            if item.seq != index:
                raise LocalProtocolError(
                    f"items[{index}].seq is {item.seq}; items must be numbered 0..n-1"
                )
            if item.mission_type != self.mission_type:
                raise LocalProtocolError(
                    f"items[{index}].mission_type is {item.mission_type!r}, client is {self.mission_type!r}"
                )
        self._begin(_State.UPLOAD_AWAIT_FIRST_REQUEST, now_s)
        self._upload = items
        self._sent_seqs = set()
        self._last_sent_seq = None
        self._repeated_item = False
        self._error_s = None
        self._send_count()
        self._await_reply(now_s)

    def start_download(self, now_s: float) -> None:
        """Start reading the vehicle's list.

        Raises
        ------
        LocalProtocolError
            If a transfer is running or this client's mission type is ALL.
        """
        self._require_idle("download")
        if self.mission_type is MavMissionType.ALL:
            raise LocalProtocolError("cannot download with mission_type ALL")
        self._begin(_State.DOWNLOAD_AWAIT_COUNT, now_s)
        self._downloaded = []
        self._download_count = 0
        self._send_request_list()
        self._await_reply(now_s)

    def start_clear(self, now_s: float) -> None:
        """Start clearing the vehicle's list (MISSION_CLEAR_ALL).

        Raises
        ------
        LocalProtocolError
            If a transfer is running.
        """
        self._require_idle("clear")
        self._begin(_State.CLEAR_AWAIT_ACK, now_s)
        self._send_clear_all()
        self._await_reply(now_s)

    def cancel(self, now_s: float) -> None:
        """Abandon the running transfer: tell the vehicle (OPERATION_CANCELLED) and fail it.

        Raises
        ------
        LocalProtocolError
            If no transfer is running.
        """
        if self._state is _State.IDLE:
            raise LocalProtocolError("cancel(): no transfer is running")
        self._send_ack(MavMissionResult.OPERATION_CANCELLED)
        self._fail(
            now_s,
            FailureReason.CANCELLED,
            Fault.LOCAL,
            MavMissionResult.OPERATION_CANCELLED,
            "cancelled by the caller",
        )

    def receive_message(self, msg: Any, now_s: float) -> None:
        """Feed one decoded MAVLink message (any type; the irrelevant ones are ignored)."""
        kind = msg.get_type()
        if kind not in MISSION_MESSAGES:
            return
        if not self._is_for_us(msg):
            self.ignored_messages += 1
            return
        handler = _TRANSITIONS.get((self._state, kind))
        if handler is None:
            self.ignored_messages += 1
            return
        handler(self, msg, now_s)

    def messages_to_send(self) -> list[Any]:
        """The pymavlink messages to send now, in order (the caller packs them)."""
        outbox, self._outbox = self._outbox, []
        return outbox

    def next_deadline(self) -> float | None:
        """When :meth:`handle_timer` should next be called (``now_s`` scale), None if idle."""
        return self._deadline

    def handle_timer(self, now_s: float) -> None:
        """Act on an expired deadline: resend, count a retry, or fail; no-op before it."""
        if self._deadline is None or now_s < self._deadline:
            return
        state = self._state
        if (self._error_s is not None and self._progress_s <= self._error_s
                and state in (_State.UPLOAD_AWAIT_FIRST_REQUEST, _State.UPLOAD_SENDING_ITEMS)):
            self._fail(
                now_s,
                FailureReason.ERROR_ACK,
                Fault.REMOTE,
                _result_or_int(self._error_result),
                f"vehicle answered {_result_name(self._error_result)} and went no further for "
                f"{self.config.timeout_s:g} s",
            )
            return
        cap = self.config.item_timeout_s if state is _State.DOWNLOAD_AWAIT_ITEM else \
            self.config.timeout_s
        patience = (self.config.max_retries + 1) * cap
        if (self._step_retries >= self.config.max_retries
                and now_s - self._progress_s >= patience - 1e-9):
            self._fail_timeout(now_s)
            return
        self._step_retries += 1
        self._retries += 1
        self._probe_s = None  # resent: its reply is not a clean sample
        if state is _State.UPLOAD_AWAIT_FIRST_REQUEST:
            self._send_count()
            self._resend_wait(now_s)
        elif state is _State.UPLOAD_SENDING_ITEMS:
            # The vehicle drives an upload and re-requests lost items itself: just wait. Once
            # every item went out, the final ACK (or the last item) may be lost: send the last
            # item again. A vehicle still waiting for it takes it; PX4 re-sends its ACK for a
            # duplicate last item; ArduPilot, no longer receiving, answers MAV_MISSION_ERROR
            # (GCS_MAVLINK::handle_mission_item: the upload ended, so the failure says
            # maybe_accepted and the caller reads back); MAVSDK ignores it.
            if self._all_items_sent():
                self._outbox.append(self._item_message(len(self._upload) - 1))
                self._repeated_item = True
                self._resend_wait(now_s)
            else:
                self._deadline = now_s + self.config.timeout_s
        elif state is _State.DOWNLOAD_AWAIT_COUNT:
            self._send_request_list()
            self._resend_wait(now_s)
        elif state is _State.DOWNLOAD_AWAIT_ITEM:
            self._send_request_int(len(self._downloaded))
            self._deadline = now_s + self.config.item_timeout_s
        elif state is _State.CLEAR_AWAIT_ACK:
            self._send_clear_all()
            self._resend_wait(now_s)
        if self._deadline is not None and self._progress_s + patience > now_s:
            # The give-up moment is the same as with fixed waits, however short these were.
            self._deadline = min(self._deadline, self._progress_s + patience)

    def next_event(self) -> Event | None:
        """The oldest event not yet read, or None."""
        return self._events.popleft() if self._events else None

    # ------------------------------------------------------------------ filtering

    def _is_for_us(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if self.target_component != 0 and msg.get_srcComponent() != self.target_component:
            return False
        if getattr(msg, "target_system", 0) not in (0, self.own_system):
            return False
        if getattr(msg, "target_component", 0) not in (0, self.own_component):
            return False
        if self.mission_type is MavMissionType.ALL:
            return True
        return int(getattr(msg, "mission_type", 0)) == self.mission_type

    # ------------------------------------------------------------------ transitions

    def _on_upload_request(self, msg: Any, now_s: float) -> None:
        seq = int(msg.seq)
        count = len(self._upload)
        if self._state is _State.UPLOAD_AWAIT_FIRST_REQUEST:
            if seq != 0:
                # A late request from an earlier transfer; the vehicle restarts at 0 on COUNT.
                self.ignored_messages += 1
                return
            self._state = _State.UPLOAD_SENDING_ITEMS
        if seq >= count:
            self._send_ack(MavMissionResult.INVALID_SEQUENCE)
            self._fail(
                now_s,
                FailureReason.PROTOCOL_VIOLATION,
                Fault.REMOTE,
                MavMissionResult.INVALID_SEQUENCE,
                f"vehicle requested item {seq} of a {count}-item mission",
            )
            return
        resent = seq in self._sent_seqs
        if resent:
            self._retries += 1  # the vehicle lost our item (or we lost its first request)
            self._probe_s = None
            self._repeated_item = True
        else:
            self._sample(now_s)
            self._made_progress(now_s)
        self._sent_seqs.add(seq)
        self._last_sent_seq = seq
        self._reply_to = self._reply_component(msg)
        self._outbox.append(self._item_message(seq))
        if self._all_items_sent():
            self._await_reply(now_s)  # the final ACK
            if resent:
                self._probe_s = None
        else:
            # The vehicle's next request times this item (unless it went out before).
            self._probe_s = None if resent else now_s
            self._deadline = now_s + self.config.timeout_s

    def _on_upload_ack(self, msg: Any, now_s: float) -> None:
        result = int(msg.type)
        count = len(self._upload)
        if result == MavMissionResult.ACCEPTED:
            if not self._all_items_sent():
                self.ignored_messages += 1  # stale ACK of an earlier transfer
                return
            self._sample(now_s)
            self._succeed(
                UploadSucceeded(
                    item_count=count,
                    attempts=self._attempts,
                    retries=self._retries,
                    duration_s=now_s - self._started_s,
                )
            )
            return
        if result == MavMissionResult.INVALID_SEQUENCE:
            self._retries += 1  # ArduPilot: out-of-order item, it keeps requesting
            return
        if result == MavMissionResult.ERROR:
            # The generic code, which both autopilots also send to a stray message: PX4 to a
            # MISSION_COUNT that arrives once it has requested past item 0 (a copy the link
            # duplicated or delayed: "busy, already receiving"), ArduPilot to any item that
            # arrives while it is not receiving (a copy of one of ours, whether we sent it twice
            # or the link did). Neither ends an upload under way by it.
            if not self._all_items_sent():
                # It ends nothing by itself (TransferFailed.retry_later if nothing follows). A
                # vehicle that does abort on it (ArduPilot when an item cannot be stored) costs
                # that wait.
                self._await_the_vehicle(result, now_s)
                return
            # Every item went out, so the upload ended, and its own ACK (maybe lost: in
            # tests/integration/test_chaos.py an ACCEPTED lost and this ERROR read as a refusal
            # held a vehicle that had the mission) said how. Read back.
            copy = "one of them twice" if self._repeated_item else "a copy perhaps made by the link"
            self._fail(
                now_s,
                FailureReason.TIMEOUT,
                Fault.REMOTE,
                _result_or_int(result),
                f"{_result_name(result)} after every item went out ({copy}): the answer to a "
                "copy arriving after the upload ended (it may have the mission)",
            )
            return
        if (result == MavMissionResult.DENIED and self._state is _State.UPLOAD_SENDING_ITEMS
                and not self._all_items_sent()):
            # ArduPilot answers DENIED to a download request that arrives while it receives an
            # upload (MissionItemProtocol::handle_mission_request_list / _request_int: "someone
            # is uploading a mission; reject fetching of points"): a late copy of one of our
            # read-back's requests (tests/integration/test_chaos.py held a vehicle for one). It
            # never denies the items of an upload it is receiving from us (only another system's),
            # and it has requested ours: so, as for ERROR, it has timeout_s to go on.
            self._await_the_vehicle(result, now_s)
            return
        self._fail(
            now_s,
            FailureReason.ERROR_ACK,
            Fault.REMOTE,
            _result_or_int(result),
            f"vehicle refused the upload with {_result_name(result)}",
        )

    def _await_the_vehicle(self, result: int, now_s: float) -> None:
        """An error ACK that may be a stray answer: the vehicle has timeout_s to request its next
        item, else the upload fails with ``result`` (handle_timer)."""
        self._error_s = now_s
        self._error_result = result
        self._deadline = now_s + self.config.timeout_s
        self._probe_s = None

    def _on_download_count(self, msg: Any, now_s: float) -> None:
        count = int(msg.count)
        if count > self.config.max_items:
            self._send_ack(MavMissionResult.NO_SPACE)
            self._fail(
                now_s,
                FailureReason.PROTOCOL_VIOLATION,
                Fault.REMOTE,
                MavMissionResult.NO_SPACE,
                f"vehicle announced {count} items, more than max_items={self.config.max_items}",
            )
            return
        self._sample(now_s)
        self._made_progress(now_s)
        if count == 0:
            self._send_ack(MavMissionResult.ACCEPTED)
            self._succeed_download(now_s)
            return
        self._download_count = count
        self._state = _State.DOWNLOAD_AWAIT_ITEM
        self._send_request_int(0)
        self._deadline = now_s + self.config.item_timeout_s

    def _on_download_item(self, msg: Any, now_s: float) -> None:
        expected = len(self._downloaded)
        if int(msg.seq) != expected:
            self.ignored_messages += 1  # out of order or duplicate: re-requested on the timer
            return
        try:
            item = item_from_message(msg)
        except RemoteProtocolError as exc:
            self._send_ack(MavMissionResult.ERROR)
            self._fail(now_s, FailureReason.PROTOCOL_VIOLATION, Fault.REMOTE, None, str(exc))
            return
        self._downloaded.append(item)
        self._made_progress(now_s)
        if len(self._downloaded) == self._download_count:
            self._send_ack(MavMissionResult.ACCEPTED)
            self._succeed_download(now_s)
            return
        self._send_request_int(expected + 1)
        self._deadline = now_s + self.config.item_timeout_s

    def _on_download_duplicate_count(self, msg: Any, now_s: float) -> None:
        # Our REQUEST_LIST was resent and both copies were answered; nothing to do.
        self.ignored_messages += 1

    def _on_error_ack(self, msg: Any, now_s: float) -> None:
        result = int(msg.type)
        if result == MavMissionResult.ACCEPTED:
            self.ignored_messages += 1  # not an answer to anything we sent in this state
            return
        self._fail(
            now_s,
            FailureReason.ERROR_ACK,
            Fault.REMOTE,
            _result_or_int(result),
            f"vehicle refused the {_OPERATION_OF[self._state].value} with {_result_name(result)}",
        )

    def _on_clear_ack(self, msg: Any, now_s: float) -> None:
        result = int(msg.type)
        if result != MavMissionResult.ACCEPTED:
            self._on_error_ack(msg, now_s)
            return
        self._sample(now_s)
        self._succeed(
            ClearSucceeded(
                attempts=self._attempts,
                retries=self._retries,
                duration_s=now_s - self._started_s,
            )
        )

    # ------------------------------------------------------------------ helpers

    def _require_idle(self, what: str) -> None:
        if self._state is not _State.IDLE:
            running = _OPERATION_OF[self._state].value
            raise LocalProtocolError(
                f"cannot start a {what} to system {self.target_system}: a {running} is running"
            )

    def _begin(self, state: _State, now_s: float) -> None:
        self._state = state
        self._started_s = now_s
        self._attempts = 0
        self._retries = 0
        self._made_progress(now_s)

    def _made_progress(self, now_s: float) -> None:
        self._step_retries = 0
        self._progress_s = now_s

    def _await_reply(self, now_s: float) -> None:
        """A message that the vehicle answers went out once: time it, wait adaptively."""
        self._probe_s = now_s
        self._deadline = now_s + self.round_trip.wait_s(self.config.reply_floor_s,
                                                        self.config.timeout_s)

    def _resend_wait(self, now_s: float) -> None:
        # Exponential back-off from the adaptive wait, capped at the spec's timeout.
        base = self.round_trip.wait_s(self.config.reply_floor_s, self.config.timeout_s)
        self._deadline = now_s + min(self.config.timeout_s, base * 2.0 ** self._step_retries)

    def _sample(self, now_s: float) -> None:
        """A reply to the timed message arrived: a round-trip sample, if it was sent once."""
        if self._probe_s is not None:
            self.round_trip.add(now_s - self._probe_s)
            self._probe_s = None

    def _all_items_sent(self) -> bool:
        # Every item went out at least once. (Not "the last one sent was the last item": a late
        # duplicate request for an earlier item, answered after the last, made the real ACK
        # look stale and the upload time out with the mission on board.)
        return len(self._sent_seqs) == len(self._upload)

    def _item_message(self, seq: int) -> Any:
        return item_to_message(
            self._upload[seq], target_system=self.target_system, target_component=self._reply_to
        )

    def _reply_component(self, msg: Any) -> int:
        return self.target_component if self.target_component != 0 else int(msg.get_srcComponent())

    def _send_count(self) -> None:
        self._attempts += 1
        self._outbox.append(
            mavlink2.MAVLink_mission_count_message(
                target_system=self.target_system,
                target_component=self.target_component,
                count=len(self._upload),
                mission_type=int(self.mission_type),
            )
        )

    def _send_request_list(self) -> None:
        self._attempts += 1
        self._outbox.append(
            mavlink2.MAVLink_mission_request_list_message(
                target_system=self.target_system,
                target_component=self.target_component,
                mission_type=int(self.mission_type),
            )
        )

    def _send_request_int(self, seq: int) -> None:
        self._outbox.append(
            mavlink2.MAVLink_mission_request_int_message(
                target_system=self.target_system,
                target_component=self.target_component,
                seq=seq,
                mission_type=int(self.mission_type),
            )
        )

    def _send_clear_all(self) -> None:
        self._attempts += 1
        self._outbox.append(
            mavlink2.MAVLink_mission_clear_all_message(
                target_system=self.target_system,
                target_component=self.target_component,
                mission_type=int(self.mission_type),
            )
        )

    def _send_ack(self, result: MavMissionResult) -> None:
        self._outbox.append(
            mavlink2.MAVLink_mission_ack_message(
                target_system=self.target_system,
                target_component=self.target_component,
                type=int(result),
                mission_type=int(self.mission_type),
            )
        )

    def _succeed(self, event: Event) -> None:
        self._events.append(event)
        self._reset()

    def _succeed_download(self, now_s: float) -> None:
        self._succeed(
            DownloadSucceeded(
                items=tuple(self._downloaded),
                attempts=self._attempts,
                retries=self._retries,
                duration_s=now_s - self._started_s,
            )
        )

    def _fail_timeout(self, now_s: float) -> None:
        state = self._state
        waits = {
            _State.UPLOAD_AWAIT_FIRST_REQUEST: "a MISSION_REQUEST for MISSION_COUNT",
            _State.UPLOAD_SENDING_ITEMS: (
                "the MISSION_ACK after the last item (the vehicle may have the mission)"
                if self._all_items_sent()
                else f"the request after item {self._last_sent_seq}"
            ),
            _State.DOWNLOAD_AWAIT_COUNT: "MISSION_COUNT",
            _State.DOWNLOAD_AWAIT_ITEM: f"item {len(self._downloaded)} of {self._download_count}",
            _State.CLEAR_AWAIT_ACK: "the MISSION_ACK of MISSION_CLEAR_ALL",
        }
        self._fail(
            now_s,
            FailureReason.TIMEOUT,
            Fault.REMOTE,
            None,
            f"no answer from system {self.target_system}: waited for {waits[state]} "
            f"through {self._step_retries} retries",
        )

    def _fail(
        self,
        now_s: float,
        reason: FailureReason,
        fault: Fault,
        result: int | None,
        detail: str,
    ) -> None:
        self._events.append(
            TransferFailed(
                operation=_OPERATION_OF[self._state],
                reason=reason,
                fault=fault,
                result=result,
                detail=detail,
                attempts=self._attempts,
                retries=self._retries,
                duration_s=now_s - self._started_s,
                items_sent=len(self._sent_seqs) if self._state in _UPLOAD_STATES else 0,
                item_count=len(self._upload) if self._state in _UPLOAD_STATES else 0,
            )
        )
        self._reset()

    def _reset(self) -> None:
        self._state = _State.IDLE
        self._deadline = None
        self._error_s = None
        self._upload = ()
        self._sent_seqs = set()
        self._last_sent_seq = None
        self._downloaded = []
        self._download_count = 0


def _result_or_int(result: int) -> int:
    try:
        return MavMissionResult(result)
    except ValueError:
        return result


_UPLOAD_STATES: Final = frozenset({_State.UPLOAD_AWAIT_FIRST_REQUEST, _State.UPLOAD_SENDING_ITEMS})

_Handler = Callable[[MissionClient, Any, float], None]

# The whole protocol: which message each state acts on, and how. Everything else is ignored.
_TRANSITIONS: Final[dict[tuple[_State, str], _Handler]] = {
    (_State.UPLOAD_AWAIT_FIRST_REQUEST, "MISSION_REQUEST_INT"): MissionClient._on_upload_request,
    (_State.UPLOAD_AWAIT_FIRST_REQUEST, "MISSION_REQUEST"): MissionClient._on_upload_request,
    (_State.UPLOAD_AWAIT_FIRST_REQUEST, "MISSION_ACK"): MissionClient._on_upload_ack,
    (_State.UPLOAD_SENDING_ITEMS, "MISSION_REQUEST_INT"): MissionClient._on_upload_request,
    (_State.UPLOAD_SENDING_ITEMS, "MISSION_REQUEST"): MissionClient._on_upload_request,
    (_State.UPLOAD_SENDING_ITEMS, "MISSION_ACK"): MissionClient._on_upload_ack,
    (_State.DOWNLOAD_AWAIT_COUNT, "MISSION_COUNT"): MissionClient._on_download_count,
    (_State.DOWNLOAD_AWAIT_COUNT, "MISSION_ACK"): MissionClient._on_error_ack,
    (_State.DOWNLOAD_AWAIT_ITEM, "MISSION_ITEM_INT"): MissionClient._on_download_item,
    (_State.DOWNLOAD_AWAIT_ITEM, "MISSION_ITEM"): MissionClient._on_download_item,
    (_State.DOWNLOAD_AWAIT_ITEM, "MISSION_COUNT"): MissionClient._on_download_duplicate_count,
    (_State.DOWNLOAD_AWAIT_ITEM, "MISSION_ACK"): MissionClient._on_error_ack,
    (_State.CLEAR_AWAIT_ACK, "MISSION_ACK"): MissionClient._on_clear_ack,
}
