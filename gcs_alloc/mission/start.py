"""Starting an uploaded mission: each autopilot's own command sequence, sans-I/O.

What this is for: after a mission is on the vehicle (uploaded and verified, or found there at
startup), :class:`MissionStarter` makes the vehicle fly it. It waits until the vehicle can arm,
sends the autopilot's sequence one :class:`~gcs_alloc.mission.command.CommandExchange` at a
time, reads every COMMAND_ACK and the vehicle's STATUSTEXT, retries while the refusal is
transient, and reports :class:`MissionStarted` or :class:`StartFailed` (with the ACK result and
the vehicle's own words).

What it must not do: no sockets, no clock, no asyncio (``now_s`` is monotonic seconds).

The sequences (:func:`start_steps`), from the firmware:

- ArduCopter refuses to arm in AUTO (``Arm: Auto mode not armable``) and until its pre-arm
  checks pass (SYS_STATUS health bit MAV_SYS_STATUS_PREARM_CHECK; ~30 s after boot in SITL). So:
  wait for that bit and a 3-D fix, MAV_CMD_DO_SET_MODE GUIDED, arm, MAV_CMD_MISSION_START (which
  switches to AUTO and starts the mission from its first item). Armed and flying in AUTO: a
  new mission is flown from the task item (MAV_CMD_DO_SET_MISSION_CURRENT); armed in another
  mode: set the current item, then MISSION_START.
- PX4's commander (``Commander.cpp``, VEHICLE_CMD_MISSION_START) answers MAV_CMD_MISSION_START
  by switching to AUTO.MISSION and arming, in one command (TEMPORARILY_REJECTED when arming is
  refused). Armed in AUTO.MISSION: nothing to send (PX4 1.15 answers DO_SET_MISSION_CURRENT
  with UNSUPPORTED, and flies a new upload from the item the upload marked current); armed in
  another mode: DO_SET_MODE AUTO.MISSION.
- Anything else (MAVSDK's vehicle, unknown autopilots): arm, MISSION_START.

Transient refusals — TEMPORARILY_REJECTED, FAILED (ArduPilot's "PreArm: ..." refusals), no ACK —
start the sequence again after ``retry_s`` (from a fresh look at the vehicle: an operator may
have changed its mode) until ``give_up_s`` after the start; DENIED, UNSUPPORTED and the rest are
final. A sequence whose last command was accepted is done when a HEARTBEAT shows the vehicle
armed in the mode the sequence aimed at (within ``confirm_s``; else it counts as transient).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Final

from gcs_alloc.mavlink_vocab import (
    GpsFixType,
    MavAutopilot,
    MavCmd,
    MavModeFlag,
    MavResult,
    MavSysStatusSensor,
)
from gcs_alloc.mission.command import (
    CommandAcked,
    CommandConfig,
    CommandExchange,
    CommandTimedOut,
    result_name,
)
from gcs_alloc.vehicle_types import VehicleType, ardupilot_modes

__all__ = [
    "MissionStarted",
    "MissionStarter",
    "StartConfig",
    "StartEvent",
    "StartFailed",
    "StartRefused",
    "StartStep",
    "flies_mission",
    "start_steps",
]

# PX4's custom_mode packing (px4_custom_mode.h) is no MAVLink enum.
_PX4_MAIN_AUTO = 4
_PX4_SUB_MISSION = 4
_PX4_AUTO_MISSION = (_PX4_MAIN_AUTO << 16) | (_PX4_SUB_MISSION << 24)
_TRANSIENT = frozenset({MavResult.TEMPORARILY_REJECTED, MavResult.FAILED})


# One shared default, as before (CommandConfig is frozen, so sharing it is safe).
_DEFAULT_COMMAND: Final = CommandConfig()


@dataclass(frozen=True, slots=True, kw_only=True)
class StartConfig:
    """Patience of a mission start, seconds.

    ``give_up_s`` bounds the whole start, the wait for readiness included (ArduCopter SITL
    needs ~30 s after boot, PX4 SITL ~35 s before it has a position).
    """

    give_up_s: float = 120.0
    retry_s: float = 2.0
    confirm_s: float = 5.0
    status_wait_s: float = 3.0
    recheck_s: float = 1.5
    command: CommandConfig = _DEFAULT_COMMAND

    def __post_init__(self) -> None:
        for name in ("give_up_s", "retry_s", "confirm_s", "status_wait_s", "recheck_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"StartConfig.{name}={value!r} must be a number >= 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class StartStep:
    """One command of a start sequence."""

    name: str
    command: MavCmd
    params: tuple[float, ...] = ()
    needs_ready: bool = False
    """Sent only once the vehicle reports it can arm, in a SYS_STATUS that came at least
    ``StartConfig.recheck_s`` after the previous step was accepted (ArduPilot re-runs its
    pre-arm checks once a second, for the mode it is in *now*)."""


def _arm() -> StartStep:
    return StartStep(name="arm", command=MavCmd.COMPONENT_ARM_DISARM, params=(1.0,),
                     needs_ready=True)


def _set_current(seq: int) -> StartStep:
    return StartStep(name=f"set current item {seq}", command=MavCmd.DO_SET_MISSION_CURRENT,
                     params=(float(seq),))


def start_steps(*, autopilot: int, armed: bool, custom_mode: int | None,
                task_seq: int,
                vehicle_type: VehicleType = VehicleType.COPTER) -> tuple[StartStep, ...]:
    """The command sequence that makes a vehicle fly the mission it holds.

    ``custom_mode`` is HEARTBEAT.custom_mode (None when unknown); ``task_seq`` the item an
    armed (flying) vehicle continues from; ``vehicle_type`` picks the ArduPilot firmware's
    mode numbers (ArduCopter, ArduPlane, Rover). The sequence is the same for the three:
    ArduPlane SITL took GUIDED, arm ("Throttle armed"), MISSION_START ("Mission: 1 Takeoff")
    as ArduCopter does (docs/vehicle-types-firmware.md, measured); Rover's GUIDED arms too.
    """
    ap = int(autopilot)
    if ap == MavAutopilot.ARDUPILOTMEGA:
        modes = ardupilot_modes(vehicle_type)
        if not armed:
            return (StartStep(name="set mode GUIDED", command=MavCmd.DO_SET_MODE,
                              params=(MavModeFlag.CUSTOM_MODE_ENABLED, modes.guided)),
                    _arm(),
                    StartStep(name="start mission", command=MavCmd.MISSION_START))
        if custom_mode == modes.auto:
            return (_set_current(task_seq),)
        return (_set_current(task_seq),
                StartStep(name="start mission", command=MavCmd.MISSION_START))
    if ap == MavAutopilot.PX4:
        mode = StartStep(name="set mode AUTO.MISSION", command=MavCmd.DO_SET_MODE,
                         params=(MavModeFlag.CUSTOM_MODE_ENABLED, _PX4_MAIN_AUTO,
                                 _PX4_SUB_MISSION))
        if not armed:  # Commander: MISSION_START = switch to AUTO_MISSION and arm, in one
            return (StartStep(name="start mission", command=MavCmd.MISSION_START,
                              needs_ready=True),)
        # PX4 1.15 answers MAV_CMD_DO_SET_MISSION_CURRENT with UNSUPPORTED (SITL, issue 11); in
        # AUTO.MISSION it flies a new upload from the item the upload marked current.
        if custom_mode == _PX4_AUTO_MISSION:
            return ()
        return (mode,)
    if not armed:
        return (_arm(), StartStep(name="start mission", command=MavCmd.MISSION_START))
    return (StartStep(name="start mission", command=MavCmd.MISSION_START),)


def flies_mission(*, autopilot: int, armed: bool, custom_mode: int | None,
                  vehicle_type: VehicleType = VehicleType.COPTER) -> bool:
    """Whether a HEARTBEAT (``armed``, ``custom_mode``) says the vehicle is flying its mission:
    armed in ArduPilot's AUTO (its firmware's number for ``vehicle_type``) or PX4's
    AUTO.MISSION (any mode for other autopilots)."""
    if not armed:
        return False
    ap = int(autopilot)
    if ap == MavAutopilot.ARDUPILOTMEGA:
        return custom_mode == ardupilot_modes(vehicle_type).auto
    if ap == MavAutopilot.PX4:
        return custom_mode == _PX4_AUTO_MISSION
    return True


@dataclass(frozen=True, slots=True, kw_only=True)
class StartRefused:
    """A step was refused (or not answered) and the sequence will be tried again."""

    step: str
    result: int | None  # None: no COMMAND_ACK
    reasons: tuple[str, ...]
    retry_in_s: float

    def describe(self) -> str:
        verdict = "no answer" if self.result is None else result_name(self.result)
        said = f" ({'; '.join(self.reasons)})" if self.reasons else ""
        return f"{self.step}: {verdict}{said}; again in {self.retry_in_s:g} s"


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionStarted:
    steps: tuple[str, ...]
    attempts: int
    elapsed_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class StartFailed:
    """The start is given up: ``detail`` says why, in the vehicle's words where it gave any."""

    step: str | None
    result: int | None
    reasons: tuple[str, ...]
    detail: str
    attempts: int
    elapsed_s: float


StartEvent = StartRefused | MissionStarted | StartFailed


class _Phase(Enum):
    WAIT_STATUS = "wait_status"  # for a first SYS_STATUS (or ``status_wait_s``)
    WAIT_READY = "wait_ready"  # for the vehicle to be armable before a needs_ready step
    COMMAND = "command"
    BACK_OFF = "back_off"
    CONFIRM = "confirm"
    DONE = "done"


class MissionStarter:
    """Drive one vehicle from "holds the mission" to "flies it".

    Feed it every message from the vehicle (HEARTBEAT, SYS_STATUS, GPS_RAW_INT, STATUSTEXT,
    COMMAND_ACK; the rest is ignored), call :meth:`handle_timer` at :meth:`next_deadline`, send
    what :meth:`messages_to_send` returns, and read :meth:`next_event` until a
    :class:`MissionStarted` or :class:`StartFailed`.
    """

    def __init__(self, *, own_system: int, own_component: int, target_system: int,
                 target_component: int = 1, autopilot: int, task_seq: int, now_s: float,
                 config: StartConfig | None = None, heartbeat: Any = None,
                 vehicle_type: VehicleType = VehicleType.COPTER) -> None:
        self.config = config or StartConfig()
        self.vehicle_type = vehicle_type
        self.own_system = own_system
        self.own_component = own_component
        self.target_system = target_system
        self.target_component = target_component
        self.autopilot = int(autopilot)
        self.task_seq = task_seq
        self._started_s = now_s
        self._events: deque[StartEvent] = deque()
        self._outbox: list[Any] = []
        self._armed: bool | None = None
        self._custom_mode: int | None = None
        self._health_known = False
        self._status_s = -math.inf  # when the last SYS_STATUS came
        self._gate_s = -math.inf  # a step that needs_ready waits for a SYS_STATUS after this
        self._prearm_ok = True
        self._fix_type: int | None = None
        self._texts: deque[tuple[float, str]] = deque(maxlen=20)
        self._steps: tuple[StartStep, ...] = ()
        self._step = 0
        self._exchange: CommandExchange | None = None
        self._step_sent_s = now_s
        self._phase = _Phase.WAIT_STATUS
        self._phase_until_s = now_s + self.config.status_wait_s
        self.attempts = 0
        self._last_refusal: tuple[str, int | None, tuple[str, ...]] | None = None
        if heartbeat is not None:
            self._on_heartbeat(heartbeat)
        self._advance(now_s)

    # --- the sans-I/O surface ------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self._phase is _Phase.DONE

    def messages_to_send(self) -> list[Any]:
        if self._exchange is not None:
            self._outbox.extend(self._exchange.messages_to_send())
        out, self._outbox = self._outbox, []
        return out

    def next_event(self) -> StartEvent | None:
        return self._events.popleft() if self._events else None

    def next_deadline(self) -> float | None:
        if self._phase is _Phase.DONE:
            return None
        give_up = self._started_s + self.config.give_up_s
        if self._phase is _Phase.COMMAND and self._exchange is not None:
            deadline = self._exchange.next_deadline()
            return give_up if deadline is None else min(deadline, give_up)
        return min(self._phase_until_s, give_up)

    def receive_message(self, msg: Any, now_s: float) -> None:
        if self._phase is _Phase.DONE or msg.get_srcSystem() != self.target_system:
            return
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            if self._exchange is not None and self._exchange.receive_message(msg, now_s):
                self._after_exchange(now_s)
            return
        if msg.get_srcComponent() != self.target_component:
            return
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg)
            if self._phase is _Phase.CONFIRM and self._confirmed():
                self._finish(MissionStarted(steps=tuple(s.name for s in self._steps),
                                            attempts=self.attempts,
                                            elapsed_s=now_s - self._started_s))
        elif kind == "SYS_STATUS":
            present = int(msg.onboard_control_sensors_present)
            # ArduPilot marks the pre-arm bit present; PX4 1.15 sets only its health bit, once
            # its checks pass (~35 s after boot in SITL), so for PX4 its absence means "not yet".
            prearm = MavSysStatusSensor.PREARM_CHECK
            if present & prearm or self.autopilot == MavAutopilot.PX4:
                self._prearm_ok = bool(int(msg.onboard_control_sensors_health) & prearm)
            self._health_known = True
            self._status_s = now_s
        elif kind == "GPS_RAW_INT":
            self._fix_type = int(msg.fix_type)
        elif kind == "STATUSTEXT":
            text = msg.text
            if isinstance(text, bytes | bytearray):
                text = bytes(text).split(b"\0", 1)[0].decode("utf-8", "replace")
            self._texts.append((now_s, str(text).rstrip("\0").strip()))
        self._advance(now_s)

    def handle_timer(self, now_s: float) -> None:
        if self._phase is _Phase.DONE:
            return
        if self._exchange is not None:
            self._exchange.handle_timer(now_s)
            if self._exchange.done:
                self._after_exchange(now_s)
                return
        self._advance(now_s)

    # --- the sequence ----------------------------------------------------------------------------

    def ready_problem(self) -> str | None:
        """Why the vehicle cannot arm yet, or None (it may still refuse: the ACK decides)."""
        if self._armed:
            return None
        if not self._prearm_ok:
            return "pre-arm checks not passed (SYS_STATUS)"
        if not self._fix_ok():
            return f"no 3-D fix (fix_type {self._fix_type})"
        return None

    def _fix_ok(self) -> bool:
        return self._fix_type is None or self._fix_type >= GpsFixType.TYPE_3D_FIX

    def _on_heartbeat(self, msg: Any) -> None:
        base = int(msg.base_mode)
        self._armed = bool(base & MavModeFlag.SAFETY_ARMED)
        self._custom_mode = int(msg.custom_mode) if base & MavModeFlag.CUSTOM_MODE_ENABLED \
            else None

    def _confirmed(self) -> bool:
        return flies_mission(autopilot=self.autopilot, armed=bool(self._armed),
                             custom_mode=self._custom_mode, vehicle_type=self.vehicle_type)

    def _advance(self, now_s: float) -> None:
        if self._phase is _Phase.DONE:
            return
        if now_s >= self._started_s + self.config.give_up_s:
            self._give_up(now_s)
            return
        if self._phase is _Phase.WAIT_STATUS:
            if self._health_known or now_s >= self._phase_until_s:
                self._begin_sequence(now_s)
        elif self._phase is _Phase.WAIT_READY:
            if self._status_s > self._gate_s and self.ready_problem() is None:
                self._send_step(now_s)
            elif now_s >= self._phase_until_s:  # no SYS_STATUS at all: go by the ACK
                if not self._health_known:
                    self._send_step(now_s)
                else:
                    self._phase_until_s = now_s + self.config.retry_s
        elif self._phase is _Phase.BACK_OFF and now_s >= self._phase_until_s:
            self._begin_sequence(now_s)
        elif self._phase is _Phase.CONFIRM and now_s >= self._phase_until_s:
            self._refused(now_s, step="confirm (HEARTBEAT)", result=None,
                          extra="the vehicle is not armed in the mission's mode")

    def _begin_sequence(self, now_s: float) -> None:
        self.attempts += 1
        self._steps = start_steps(autopilot=self.autopilot, armed=bool(self._armed),
                                  custom_mode=self._custom_mode, task_seq=self.task_seq,
                                  vehicle_type=self.vehicle_type)
        self._step = 0
        self._gate_s = -math.inf
        if self._steps:
            self._next_step(now_s)
        else:  # already flying its mission: only the HEARTBEAT has to say so
            self._phase = _Phase.CONFIRM
            self._phase_until_s = now_s + self.config.confirm_s

    def _next_step(self, now_s: float) -> None:
        """Send the current step, or wait until the vehicle can arm if the step needs it."""
        if self._steps[self._step].needs_ready and self._health_known and not (
                self._status_s > self._gate_s and self.ready_problem() is None):
            self._phase = _Phase.WAIT_READY
            self._phase_until_s = now_s + self.config.status_wait_s
            return
        self._send_step(now_s)

    def _send_step(self, now_s: float) -> None:
        step = self._steps[self._step]
        self._phase = _Phase.COMMAND
        self._step_sent_s = now_s
        self._exchange = CommandExchange(
            own_system=self.own_system, own_component=self.own_component,
            target_system=self.target_system, target_component=self.target_component,
            command=step.command, params=step.params, now_s=now_s, config=self.config.command)

    def _reasons(self, since_s: float) -> tuple[str, ...]:
        seen: list[str] = []
        for t, text in self._texts:
            if t >= since_s - 0.25 and text and text not in seen:
                seen.append(text)
        return tuple(seen)

    def _after_exchange(self, now_s: float) -> None:
        assert self._exchange is not None
        event = self._exchange.next_event()
        self._outbox.extend(self._exchange.messages_to_send())
        self._exchange = None
        step = self._steps[self._step]
        if isinstance(event, CommandAcked) and event.accepted:
            self._step += 1
            self._gate_s = now_s + self.config.recheck_s
            if self._step < len(self._steps):
                self._next_step(now_s)
            else:
                self._phase = _Phase.CONFIRM
                self._phase_until_s = now_s + self.config.confirm_s
            return
        if isinstance(event, CommandTimedOut):
            self._refused(now_s, step=step.name, result=None)
            return
        assert isinstance(event, CommandAcked)
        if event.result in _TRANSIENT or self._denied_for_now(step, event.result):
            self._refused(now_s, step=step.name, result=event.result)
            return
        reasons = self._reasons(self._step_sent_s)
        self._finish(StartFailed(step=step.name, result=event.result, reasons=reasons,
                                 detail=_detail(step.name, event.result, reasons),
                                 attempts=self.attempts, elapsed_s=now_s - self._started_s))

    def _denied_for_now(self, step: StartStep, result: int) -> bool:
        """PX4 answers MISSION_START with DENIED ("Mission start denied! No valid mission")
        until its navigator has checked the mission, which needs a position: after an upload
        we just verified, that is a "not yet", not a "no"."""
        return (self.autopilot == MavAutopilot.PX4 and step.command == MavCmd.MISSION_START
                and result == MavResult.DENIED)

    def _refused(self, now_s: float, *, step: str, result: int | None, extra: str = "") -> None:
        reasons = self._reasons(self._step_sent_s)
        if extra:
            reasons = (*reasons, extra)
        self._last_refusal = (step, result, reasons)
        self._events.append(StartRefused(step=step, result=result, reasons=reasons,
                                         retry_in_s=self.config.retry_s))
        self._phase = _Phase.BACK_OFF
        self._phase_until_s = now_s + self.config.retry_s

    def _give_up(self, now_s: float) -> None:
        last = self._last_refusal
        step, result, reasons = last if last is not None else (None, None, ())
        if self._phase is _Phase.WAIT_READY:  # the vehicle's own words since the start
            reasons = (*self._reasons(self._started_s), self.ready_problem() or "not ready")
        detail = (f"not started after {self.config.give_up_s:g} s: "
                  + _detail(step or "waiting until it can arm", result, reasons))
        self._finish(StartFailed(step=step, result=result, reasons=tuple(reasons), detail=detail,
                                 attempts=self.attempts, elapsed_s=now_s - self._started_s))

    def _finish(self, event: MissionStarted | StartFailed) -> None:
        self._phase = _Phase.DONE
        self._exchange = None
        self._events.append(event)


def _detail(step: str, result: int | None, reasons: Sequence[str]) -> str:
    verdict = "no COMMAND_ACK" if result is None else f"COMMAND_ACK {result_name(result)}"
    said = f": {'; '.join(reasons)}" if reasons else ""
    return f"{step}: {verdict}{said}"
