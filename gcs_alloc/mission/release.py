"""Stopping a vehicle that flies a mission we no longer want it to fly, sans-I/O.

What this is for: a re-plan takes a task from a vehicle that may be flying it. Before any other
vehicle may be sent there, this one must be seen to stop: :class:`ModeChange` commands the
configured *release action* — hold where it is, return to launch, or land — by a mode change its
firmware accepts in flight, and reports :class:`Released` once a HEARTBEAT shows the vehicle no
longer flying its mission (or :class:`ReleaseFailed`).

What it must not do: no sockets, no clock, no asyncio (``now_s`` is monotonic seconds).

Why a mode change, from the firmware sources (ArduPilot 4.8.0-dev 64a9c787, PX4 v1.15.2):

- ArduCopter refuses MISSION_CLEAR_ALL while armed with its mission running
  (``AP_Mission::clear``: "do not allow clearing the mission while it is running unless
  disarmed"; the GCS gets MAV_MISSION_ERROR), and a mission uploaded during AUTO only rewrites
  storage (``replace_cmd``): the loaded nav command flies on to the old waypoint. A mode change
  is accepted in flight; leaving AUTO stops the mission (``ModeAuto::exit`` calls
  ``mission.stop()``), after which a clear is accepted. Hold is BRAKE (stop, then hold the
  position; automatic — LOITER would fly the pilot's sticks), RTL is RTL, land is LAND.
- PX4 accepts a clear in flight, but its navigator then holds *in AUTO.MISSION*, which a
  HEARTBEAT cannot tell from flying the mission. Its AUTO.LOITER / AUTO.RTL / AUTO.LAND are
  entered by MAV_CMD_DO_SET_MODE (base CUSTOM, main 4, sub 3 / 5 / 6), and the HEARTBEAT says so.
- Other autopilots (MAVSDK's vehicle, GENERIC) have no mode numbers we know: :func:`release_mode`
  returns None and the caller clears the mission instead.

Refusals that may pass (TEMPORARILY_REJECTED, FAILED, no ACK, an unconfirmed mode) are tried
again ``retry_s`` later until ``give_up_s`` after the start; DENIED and UNSUPPORTED are final.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final

from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavModeFlag, MavResult
from gcs_alloc.mission.command import (
    CommandAcked,
    CommandConfig,
    CommandExchange,
    CommandTimedOut,
    result_name,
)
from gcs_alloc.mission.start import flies_mission
from gcs_alloc.vehicle_types import VehicleType, ardupilot_modes

__all__ = [
    "ModeChange",
    "ModeChangeConfig",
    "ModeTarget",
    "ReleaseAction",
    "ReleaseEvent",
    "ReleaseFailed",
    "Released",
    "release_mode",
]

_PX4_MAIN_AUTO: Final = 4
_PX4_SUB: Final = {"hold": 3, "rtl": 5, "land": 6}  # px4_custom_mode.h: LOITER, RTL, LAND
_TRANSIENT: Final = frozenset({MavResult.TEMPORARILY_REJECTED, MavResult.FAILED})


class ReleaseAction(StrEnum):
    """What a flying vehicle that lost its task does. Values appear in the config and logs."""

    HOLD = "hold"
    """Stop and hold where it is (ArduCopter BRAKE, PX4 AUTO.LOITER)."""
    RTL = "rtl"
    """Return to launch (ArduCopter RTL, PX4 AUTO.RTL)."""
    LAND = "land"
    """Land where it is (ArduCopter LAND, PX4 AUTO.LAND)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ModeTarget:
    """A flight mode to command: its name, the DO_SET_MODE params, HEARTBEAT's custom_mode."""

    name: str
    params: tuple[float, ...]
    custom_mode: int


def release_mode(autopilot: int, action: ReleaseAction,
                 vehicle_type: VehicleType = VehicleType.COPTER) -> ModeTarget | None:
    """The mode that carries out ``action`` on ``autopilot``, or None when we know none.

    ``vehicle_type`` picks the ArduPilot firmware's numbers. A vehicle that cannot do the
    action gets the nearest it can: an ArduPlane without VTOL motors cannot land where it
    is and returns to launch (RTL, where it circles home); a rover "lands" by holding. PX4
    names its modes alike for every type (a rover has no AUTO.LAND: it holds in AUTO.LOITER).

    >>> release_mode(3, ReleaseAction.HOLD).name
    'BRAKE'
    >>> release_mode(3, ReleaseAction.HOLD, VehicleType.PLANE).name
    'LOITER'
    >>> release_mode(3, ReleaseAction.LAND, VehicleType.PLANE).name
    'RTL'
    >>> release_mode(12, ReleaseAction.RTL).custom_mode == (4 << 16) | (5 << 24)
    True
    """
    ap = int(autopilot)
    if ap == MavAutopilot.ARDUPILOTMEGA:
        modes = ardupilot_modes(vehicle_type)
        if action is ReleaseAction.HOLD:
            number = modes.hold
        elif action is ReleaseAction.RTL:
            number = modes.rtl
        elif modes.land is not None:
            number = modes.land
        else:  # no landing where it is: an aircraft returns, a rover holds
            number = modes.rtl if vehicle_type.airborne else modes.hold
        return ModeTarget(name=modes.names[number],
                          params=(float(MavModeFlag.CUSTOM_MODE_ENABLED), float(number)),
                          custom_mode=int(number))
    if ap == MavAutopilot.PX4:
        value = action.value
        if action is ReleaseAction.LAND and not vehicle_type.airborne:
            value = "hold"
        sub = _PX4_SUB[value]
        name = {3: "AUTO.LOITER", 5: "AUTO.RTL", 6: "AUTO.LAND"}[sub]
        return ModeTarget(name=name, params=(float(MavModeFlag.CUSTOM_MODE_ENABLED),
                                             float(_PX4_MAIN_AUTO), float(sub)),
                          custom_mode=(_PX4_MAIN_AUTO << 16) | (sub << 24))
    return None


@dataclass(frozen=True, slots=True, kw_only=True)
class ModeChangeConfig:
    """Patience of a release, seconds: ``confirm_s`` for the HEARTBEAT after an accepted
    command, ``retry_s`` between attempts, ``give_up_s`` for the whole release."""

    confirm_s: float = 2.5
    retry_s: float = 0.5
    give_up_s: float = 8.0
    command: CommandConfig = field(
        default_factory=lambda: CommandConfig(ack_timeout_s=0.5, max_resends=3))

    def __post_init__(self) -> None:
        for name in ("confirm_s", "retry_s", "give_up_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
                raise ValueError(f"ModeChangeConfig.{name}={value!r} must be a number >= 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class Released:
    """A HEARTBEAT showed the vehicle not flying its mission: ``mode`` as it reported it."""

    mode: str
    armed: bool
    attempts: int
    elapsed_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ReleaseFailed:
    """The vehicle could not be seen to stop: it may still fly its mission."""

    detail: str
    result: int | None
    attempts: int
    elapsed_s: float


ReleaseEvent = Released | ReleaseFailed


class ModeChange:
    """Command ``target`` until a HEARTBEAT shows the vehicle no longer flying its mission.

    The shell's ``pump`` feeds it every message from the vehicle (HEARTBEAT and COMMAND_ACK
    count), calls :meth:`handle_timer` at :meth:`next_deadline` and sends
    :meth:`messages_to_send`; :meth:`next_event` gives the one terminal event. A HEARTBEAT
    counts only once the command was accepted: one sent before says nothing of our command.
    """

    def __init__(self, *, own_system: int, own_component: int, target_system: int,
                 autopilot: int, target: ModeTarget, now_s: float,
                 config: ModeChangeConfig | None = None, target_component: int = 1,
                 vehicle_type: VehicleType = VehicleType.COPTER) -> None:
        self.config = config or ModeChangeConfig()
        self.vehicle_type = vehicle_type
        self.own_system = own_system
        self.own_component = own_component
        self.target_system = target_system
        self.target_component = target_component
        self.autopilot = int(autopilot)
        self.target = target
        self.attempts = 0
        self._started_s = now_s
        self._events: deque[ReleaseEvent] = deque()
        self._outbox: list[Any] = []
        self._exchange: CommandExchange | None = None
        self._confirm_until_s: float | None = None
        self._retry_at_s: float | None = None
        self._last: tuple[str, int | None] = ("no attempt", None)
        self._done = False
        self._send(now_s)

    @property
    def done(self) -> bool:
        return self._done

    def messages_to_send(self) -> list[Any]:
        if self._exchange is not None:
            self._outbox.extend(self._exchange.messages_to_send())
        out, self._outbox = self._outbox, []
        return out

    def next_event(self) -> ReleaseEvent | None:
        return self._events.popleft() if self._events else None

    def next_deadline(self) -> float | None:
        if self._done:
            return None
        give_up = self._started_s + self.config.give_up_s
        if self._exchange is not None:
            deadline = self._exchange.next_deadline()
        else:
            deadline = self._confirm_until_s if self._confirm_until_s is not None \
                else self._retry_at_s
        return give_up if deadline is None else min(deadline, give_up)

    def receive_message(self, msg: Any, now_s: float) -> None:
        if self._done or msg.get_srcSystem() != self.target_system:
            return
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            if self._exchange is not None and self._exchange.receive_message(msg, now_s):
                self._after_ack(now_s)
        elif (kind == "HEARTBEAT" and msg.get_srcComponent() == self.target_component
              and self._confirm_until_s is not None):
            base = int(msg.base_mode)
            armed = bool(base & MavModeFlag.SAFETY_ARMED)
            custom = int(msg.custom_mode) if base & MavModeFlag.CUSTOM_MODE_ENABLED else None
            if not flies_mission(autopilot=self.autopilot, armed=armed, custom_mode=custom,
                                 vehicle_type=self.vehicle_type):
                self._finish(Released(mode=self._mode_name(custom, armed), armed=armed,
                                      attempts=self.attempts, elapsed_s=now_s - self._started_s))
        self.handle_timer(now_s)

    def handle_timer(self, now_s: float) -> None:
        if self._done:
            return
        if self._exchange is not None:
            self._exchange.handle_timer(now_s)
            if self._exchange.done:
                self._after_ack(now_s)
        if self._done:
            return
        if now_s >= self._started_s + self.config.give_up_s:
            step, result = self._last
            self._finish(ReleaseFailed(
                detail=f"{self.target.name} not confirmed after {self.config.give_up_s:g} s "
                       f"({self.attempts} attempt(s); last: {step})",
                result=result, attempts=self.attempts, elapsed_s=now_s - self._started_s))
        elif self._confirm_until_s is not None and now_s >= self._confirm_until_s:
            self._retry(now_s, "accepted, but no HEARTBEAT showed the mode", None)
        elif self._retry_at_s is not None and now_s >= self._retry_at_s:
            self._send(now_s)

    # --- the steps ------------------------------------------------------------------------------

    def _send(self, now_s: float) -> None:
        self.attempts += 1
        self._retry_at_s = None
        self._confirm_until_s = None
        self._exchange = CommandExchange(
            own_system=self.own_system, own_component=self.own_component,
            target_system=self.target_system, target_component=self.target_component,
            command=MavCmd.DO_SET_MODE, params=self.target.params, now_s=now_s,
            config=self.config.command)

    def _after_ack(self, now_s: float) -> None:
        assert self._exchange is not None
        event = self._exchange.next_event()
        self._outbox.extend(self._exchange.messages_to_send())
        self._exchange = None
        if isinstance(event, CommandAcked) and event.accepted:
            self._confirm_until_s = now_s + self.config.confirm_s
            return
        if isinstance(event, CommandTimedOut):
            self._retry(now_s, "no COMMAND_ACK", None)
            return
        assert isinstance(event, CommandAcked)
        if event.result in _TRANSIENT:
            self._retry(now_s, f"COMMAND_ACK {result_name(event.result)}", event.result)
            return
        self._finish(ReleaseFailed(
            detail=f"set mode {self.target.name}: COMMAND_ACK {result_name(event.result)}",
            result=event.result, attempts=self.attempts, elapsed_s=now_s - self._started_s))

    def _retry(self, now_s: float, why: str, result: int | None) -> None:
        self._last = (why, result)
        self._confirm_until_s = None
        self._retry_at_s = now_s + self.config.retry_s

    def _mode_name(self, custom: int | None, armed: bool) -> str:
        if custom == self.target.custom_mode:
            return self.target.name
        return "disarmed" if not armed else f"custom mode {custom}"

    def _finish(self, event: ReleaseEvent) -> None:
        self._done = True
        self._exchange = None
        self._events.append(event)
