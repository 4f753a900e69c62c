"""Asking each vehicle for the telemetry the allocation needs, and remembering its refusals.

What this is for: ArduPilot streams nothing but HEARTBEAT until a GCS asks, and an autopilot may
forget the rates asked on an old connection. :class:`StreamRequester` makes each request: one
REQUEST_DATA_STREAM (ArduPilot listens to it) and then MAV_CMD_SET_MESSAGE_INTERVAL per message of
``StreamPolicy.message_rates_hz`` (PX4 and ArduPilot both do), one :class:`IntervalAsk` at a
time — a COMMAND_ACK does not say which message it answers, so the next is asked only once the
last one's exchange has ended. A refusal (ArduPilot: DENIED for what it never sends; PX4: FAILED)
is remembered and not asked again until the vehicle reboots; an unanswered one is asked again
with the next request. A request made while an exchange runs sends the REQUEST_DATA_STREAM only.

A vehicle's rates may be changed (:meth:`StreamRequester.set_rates`: what
``gcs_alloc.supervisor.rates`` decides): its requests ask those from then on, and only a rate
the vehicle has not accepted yet is asked. What a vehicle accepted is forgotten with each request
(a REQUEST_DATA_STREAM resets ArduPilot's streams, and a reconnect may have lost the rates).

What it must not do: no I/O, no clock. It makes messages and the sans-I/O
:class:`~gcs_alloc.mission.command.CommandExchange` machines the supervisor has run as jobs,
and is told when they end, with ``now_s`` (monotonic seconds).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.mavlink_vocab import MavComponent, MavDataStream
from gcs_alloc.mission.command import CommandAcked, CommandExchange, result_name
from gcs_alloc.mission.items import MavCmd
from gcs_alloc.supervisor.policy import StreamPolicy

__all__ = ["IntervalAsk", "IntervalRefused", "StreamRequester"]


@dataclass(frozen=True, slots=True, kw_only=True)
class IntervalAsk:
    """A SET_MESSAGE_INTERVAL of ``message`` (``msgid``) at ``rate_hz`` to ``sysid``:
    ``exchange`` to run."""

    sysid: int
    message: str
    msgid: int
    rate_hz: float
    exchange: CommandExchange = field(compare=False)


@dataclass(frozen=True, slots=True, kw_only=True)
class IntervalRefused:
    """``sysid`` refused the interval of ``message`` with MAV_RESULT ``result``."""

    sysid: int
    message: str
    msgid: int
    result: int

    @property
    def logged(self) -> str:
        return (f"vehicle {self.sysid}: SET_MESSAGE_INTERVAL {self.message} ({self.msgid}): "
                f"{result_name(self.result)}; not asked again")

    @property
    def details(self) -> dict[str, Any]:
        return {"sysid": self.sysid, "message": self.message, "msgid": self.msgid,
                "result": self.result}


@dataclass(slots=True)
class _Queue:
    """The intervals still to ask a vehicle, and the one being asked."""

    pending: list[tuple[str, int, float]] = field(default_factory=list)
    asking: IntervalAsk | None = None


class StreamRequester:
    """Telemetry requests by vehicle, as ``own_system``/``own_component`` (our MAVLink id)."""

    def __init__(self, policy: StreamPolicy, *, own_system: int, own_component: int) -> None:
        self.policy = policy
        self.own_system = own_system
        self.own_component = own_component
        self._requested_at_s: dict[int, float] = {}
        self._queues: dict[int, _Queue] = {}
        self._refused: dict[int, dict[str, str]] = {}  # sysid -> message -> MAV_RESULT name
        self._rates: dict[int, dict[str, float]] = {}  # sysid -> message -> Hz, set_rates'
        self._accepted: dict[int, dict[str, float]] = {}  # sysid -> message -> Hz it accepted

    def refused(self) -> dict[int, dict[str, str]]:
        """The messages each vehicle refused, with its answer (a copy; vehicles with none
        left out)."""
        return {k: dict(v) for k, v in self._refused.items() if v}

    def rates_hz(self, sysid: int) -> dict[str, float]:
        """What ``sysid`` is asked for: the policy's rates, with those set for it."""
        return {**self.policy.message_rates_hz, **self._rates.get(sysid, {})}

    def due(self, sysid: int, now_s: float) -> bool:
        """Is a request to ``sysid`` (heard, but no position) due again?"""
        return now_s - self._requested_at_s.get(sysid, float("-inf")) > self.policy.rerequest_s

    def rebooted(self, sysid: int) -> None:
        """New firmware, maybe: what it refused is asked again."""
        self._refused.pop(sysid, None)

    def request(self, sysid: int, now_s: float) -> tuple[Any, IntervalAsk | None]:
        """A request to ``sysid`` now: the REQUEST_DATA_STREAM to send it, and the first
        interval to ask (None: none, or an exchange runs; what this round adds is asked the next
        time)."""
        self._requested_at_s[sysid] = now_s
        data_stream = mavlink2.MAVLink_request_data_stream_message(
            sysid, MavComponent.AUTOPILOT1, MavDataStream.ALL, self.policy.data_stream_rate_hz, 1)
        self._accepted.pop(sysid, None)
        queue = self._queues.setdefault(sysid, _Queue())
        if queue.asking is not None:
            return data_stream, None
        refused = self._refused.setdefault(sysid, {})
        queue.pending = []
        for name, rate in self.rates_hz(sysid).items():
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
            if msgid is not None and rate > 0 and name not in refused:
                queue.pending.append((name, int(msgid), float(rate)))
        return data_stream, self._next(sysid, now_s)

    def set_rates(self, sysid: int, rates_hz: Mapping[str, float],
                  now_s: float) -> IntervalAsk | None:
        """``sysid`` should stream ``rates_hz`` (message name -> Hz, > 0) from now on: each
        rate it has not accepted yet, and did not refuse, is queued (in place of one of the
        same message still queued). Returns the interval to ask now (None: nothing to ask, or
        an exchange runs: the rest is asked as each ends)."""
        self._rates.setdefault(sysid, {}).update(rates_hz)
        queue = self._queues.setdefault(sysid, _Queue())
        refused = self._refused.get(sysid, {})
        accepted = self._accepted.get(sysid, {})
        asking = queue.asking
        for name, rate in rates_hz.items():
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
            if msgid is None or rate <= 0 or name in refused or accepted.get(name) == rate \
                    or (asking is not None and (asking.message, asking.rate_hz) == (name, rate)):
                continue
            queue.pending = [p for p in queue.pending if p[0] != name]
            queue.pending.append((name, int(msgid), float(rate)))
        return None if queue.asking is not None else self._next(sysid, now_s)

    def answered(self, sysid: int, now_s: float) -> tuple[IntervalRefused | None, IntervalAsk | None]:
        """The exchange asked of ``sysid`` ended (answered, or not): its refusal if it was one,
        and the next interval to ask."""
        queue = self._queues.get(sysid)
        ask = None if queue is None else queue.asking
        refusal = None
        verdict = None if ask is None else ask.exchange.next_event()
        if ask is not None and isinstance(verdict, CommandAcked) and not verdict.accepted:
            self._refused.setdefault(sysid, {})[ask.message] = result_name(verdict.result)
            refusal = IntervalRefused(sysid=sysid, message=ask.message, msgid=ask.msgid,
                                      result=int(verdict.result))
        elif ask is not None and isinstance(verdict, CommandAcked):
            self._accepted.setdefault(sysid, {})[ask.message] = ask.rate_hz
        return refusal, self._next(sysid, now_s)

    def _next(self, sysid: int, now_s: float) -> IntervalAsk | None:
        queue = self._queues.setdefault(sysid, _Queue())
        queue.asking = None
        if not queue.pending:
            return None
        name, msgid, rate = queue.pending.pop(0)
        exchange = CommandExchange(
            own_system=self.own_system, own_component=self.own_component, target_system=sysid,
            target_component=MavComponent.AUTOPILOT1, command=MavCmd.SET_MESSAGE_INTERVAL,
            params=(float(msgid), 1e6 / rate), now_s=now_s, config=self.policy.interval_command)
        queue.asking = IntervalAsk(sysid=sysid, message=name, msgid=msgid, rate_hz=rate,
                                   exchange=exchange)
        return queue.asking
