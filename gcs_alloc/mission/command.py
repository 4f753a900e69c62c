"""The GCS side of the MAVLink command protocol (COMMAND_LONG → COMMAND_ACK), sans-I/O.

What this is for: one command sent to one vehicle and its verdict, reliably over a lossy link:
arming, a mode change, MAV_CMD_MISSION_START, a message interval. :class:`CommandExchange` runs
one command at a time; :mod:`gcs_alloc.mission.start` strings them together.

What it must not do: no sockets, no clock, no asyncio. It is fed decoded messages and ``now_s``
(monotonic seconds) and hands back messages to send, a deadline and one terminal event.

The exchange (MAVLink command protocol, "Command Protocol" in the spec):

- COMMAND_LONG goes out with ``confirmation`` 0; when no COMMAND_ACK for that command comes
  within ``ack_timeout_s`` it is sent again with ``confirmation`` + 1, up to ``max_resends``
  times, then :class:`CommandTimedOut`.
- An ACK with MAV_RESULT_IN_PROGRESS means the vehicle is executing it: we stop resending and
  wait up to ``in_progress_timeout_s`` (renewed by every further IN_PROGRESS) for the final ACK.
- Any other result ends the exchange (:class:`CommandAcked`). Whether a refusal is worth trying
  again is the caller's call: TEMPORARILY_REJECTED says "later", FAILED says "valid, but it did
  not work now" (ArduPilot's pre-arm refusals), DENIED/UNSUPPORTED are final.
- An ACK counts when it names our command and comes from the target (system, component), and
  its ``target_system`` is ours or 0 (some senders leave it unset).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import LocalProtocolError
from gcs_alloc.mavlink_vocab import MavResult  # re-exported: the starter and tests use it from here

__all__ = [
    "CommandAcked",
    "CommandConfig",
    "CommandEvent",
    "CommandExchange",
    "CommandTimedOut",
    "MavResult",
]


def result_name(result: int) -> str:
    """``FAILED`` for 4; the number for a value MAV_RESULT does not list."""
    try:
        return MavResult(result).name
    except ValueError:
        return str(result)


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandConfig:
    """Timeouts of one exchange, seconds (the spec suggests about 1 s and a few resends)."""

    ack_timeout_s: float = 1.0
    max_resends: int = 4
    in_progress_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.ack_timeout_s > 0 or not self.in_progress_timeout_s > 0:
            raise ValueError("CommandConfig timeouts must be > 0")
        if self.max_resends < 0:
            raise ValueError(f"CommandConfig.max_resends={self.max_resends} must be >= 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandAcked:
    """The vehicle's verdict: ``result`` (a :class:`MavResult` or a plain int)."""

    command: int
    result: int
    result_param2: int
    sends: int
    elapsed_s: float

    @property
    def accepted(self) -> bool:
        return self.result == MavResult.ACCEPTED


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandTimedOut:
    """No final COMMAND_ACK after ``sends`` sends (or an IN_PROGRESS that never finished)."""

    command: int
    sends: int
    elapsed_s: float
    in_progress: bool


CommandEvent = CommandAcked | CommandTimedOut


class CommandExchange:
    """One COMMAND_LONG and its COMMAND_ACK, with the spec's resends.

    Examples
    --------
    >>> from gcs_alloc.mission.items import MavCmd
    >>> ex = CommandExchange(own_system=246, own_component=190, target_system=1,
    ...                      command=MavCmd.COMPONENT_ARM_DISARM, params=(1,), now_s=0.0)
    >>> [m.get_type() for m in ex.messages_to_send()], ex.next_deadline()
    (['COMMAND_LONG'], 1.0)
    >>> ex.handle_timer(1.0); ex.messages_to_send()[0].confirmation
    1
    """

    def __init__(self, *, own_system: int, own_component: int, target_system: int,
                 target_component: int = 1, command: int, params: Sequence[float] = (),
                 now_s: float, config: CommandConfig | None = None) -> None:
        if len(params) > 7:
            raise LocalProtocolError(f"command {command}: {len(params)} params, at most 7")
        self.config = config or CommandConfig()
        self.own_system = own_system
        self.own_component = own_component
        self.target_system = target_system
        self.target_component = target_component
        self.command = int(command)
        self._params = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        self._started_s = now_s
        self._sends = 0
        self._outbox: list[Any] = []
        self._event: CommandEvent | None = None
        self._in_progress = False
        self._deadline_s: float | None = None
        self._send(now_s)

    @property
    def done(self) -> bool:
        return self._event is not None

    def messages_to_send(self) -> list[Any]:
        out, self._outbox = self._outbox, []
        return out

    def next_event(self) -> CommandEvent | None:
        return self._event

    def next_deadline(self) -> float | None:
        return None if self._event is not None else self._deadline_s

    def receive_message(self, msg: Any, now_s: float) -> bool:
        """Feed one message; True when it was this command's ACK."""
        if self._event is not None or msg.get_type() != "COMMAND_ACK":
            return False
        if msg.get_srcSystem() != self.target_system or int(msg.command) != self.command:
            return False
        if msg.get_srcComponent() != self.target_component:
            return False
        target = int(getattr(msg, "target_system", 0) or 0)
        if target not in (0, self.own_system):
            return False  # an answer to another GCS's command
        result = int(msg.result)
        if result == MavResult.IN_PROGRESS:
            self._in_progress = True
            self._deadline_s = now_s + self.config.in_progress_timeout_s
            return True
        self._event = CommandAcked(command=self.command, result=_as_result(result),
                                   result_param2=int(getattr(msg, "result_param2", 0) or 0),
                                   sends=self._sends, elapsed_s=now_s - self._started_s)
        return True

    def handle_timer(self, now_s: float) -> None:
        if self._event is not None or self._deadline_s is None or now_s < self._deadline_s:
            return
        if self._in_progress or self._sends > self.config.max_resends:
            self._event = CommandTimedOut(command=self.command, sends=self._sends,
                                          elapsed_s=now_s - self._started_s,
                                          in_progress=self._in_progress)
            return
        self._send(now_s)

    def _send(self, now_s: float) -> None:
        self._outbox.append(mavlink2.MAVLink_command_long_message(
            self.target_system, self.target_component, self.command, self._sends, *self._params))
        self._sends += 1
        self._deadline_s = now_s + self.config.ack_timeout_s


def _as_result(value: int) -> int:
    try:
        return MavResult(value)
    except ValueError:
        return value
