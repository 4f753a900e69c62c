"""Which vehicles are held out of the allocation, and the flight modes that hold them.

What this is for: a vehicle a pilot flies (armed in a manual mode), whose mission someone else
changed, or that refused our mission is *held*: out of the allocation and never uploaded to until
the hold ends. :class:`HoldBook` keeps each vehicle's holds (a :class:`Hold` per
:class:`HoldReason`) and its latest flight mode (:class:`VehicleMode`, from its HEARTBEAT), and
decides when a manual-mode hold starts (once the mode has lasted ``HoldPolicy.manual_debounce_s``)
and when holds end: back in an automatic mode, a refusal's hold time over (:meth:`HoldBook.update`),
or the operator's release (:meth:`HoldBook.release`; a manual mode the vehicle is in then holds it
no more, a new one will). Each change comes back as a :class:`HoldStarted` or :class:`HoldEnded`
carrying its log and GCS texts; the supervisor reacts (its jobs to that vehicle, the log, the GCS).

What it must not do: no I/O, no clock, no missions, no MAVLink messages. It is told facts with
``now_s`` (monotonic seconds) and answers questions.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from gcs_alloc.mavlink_vocab import MavModeFlag
from gcs_alloc.supervisor.engine import FlightModeInfo, classify_flight_mode
from gcs_alloc.supervisor.policy import HoldPolicy
from gcs_alloc.vehicle_types import VehicleType

__all__ = ["Hold", "HoldBook", "HoldEnded", "HoldReason", "HoldStarted", "VehicleMode"]


class HoldReason(StrEnum):
    """Why a vehicle is held out of the allocation. Values appear in logs: keep them stable."""

    MANUAL_MODE = "manual_mode"
    """A pilot flies it; ends when it is back in an automatic mode (or on release)."""
    MISSION_CHANGED = "mission_changed"
    """Its mission is no longer the one we uploaded; ends on release."""
    UPLOAD_FAILED = "upload_failed"
    """It refused our mission; ends after ``UploadPolicy.refusal_hold_s`` (or on release)."""


#: How a hold reads on a GCS's one-line banner.
_HOLD_LABEL: dict[HoldReason, str] = {
    HoldReason.MANUAL_MODE: "manual mode",
    HoldReason.MISSION_CHANGED: "mission changed",
    HoldReason.UPLOAD_FAILED: "upload failed",
}


@dataclass(frozen=True, slots=True, kw_only=True)
class Hold:
    """One reason a vehicle is out of the allocation; ``until_s`` None: until released."""

    reason: HoldReason
    since_s: float
    detail: str
    until_s: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleMode:
    """A vehicle's latest HEARTBEAT mode: decoded, armed, and its raw ``custom_mode``."""

    info: FlightModeInfo
    armed: bool
    custom_mode: int


@dataclass(frozen=True, slots=True, kw_only=True)
class HoldStarted:
    """``sysid`` is held from now on for ``hold.reason``."""

    sysid: int
    hold: Hold

    @property
    def logged(self) -> str:
        return f"vehicle {self.sysid}: {self.hold.reason.value}: {self.hold.detail}"

    @property
    def told(self) -> str:
        """The GCS's banner: the vehicle and the reason first (its first 50 bytes may be all)."""
        return f"gcs-alloc: veh {self.sysid} held ({_HOLD_LABEL[self.hold.reason]}): {self.hold.detail}"


@dataclass(frozen=True, slots=True, kw_only=True)
class HoldEnded:
    """``reason`` no longer holds ``sysid`` (``why``); ``still``: the reasons that still do."""

    sysid: int
    reason: HoldReason
    why: str
    still: tuple[HoldReason, ...] = ()

    @property
    def logged(self) -> str:
        return f"vehicle {self.sysid}: {self.reason.value}: {self.why}"

    @property
    def told(self) -> str:
        label = _HOLD_LABEL[self.reason]
        if self.still:  # another reason still holds it
            still = ", ".join(_HOLD_LABEL[r] for r in self.still)
            return f"gcs-alloc: veh {self.sysid} still held ({still}); {label} over: {self.why}"
        return f"gcs-alloc: veh {self.sysid} back ({label} over): {self.why}"


HoldChange = HoldStarted | HoldEnded


class HoldBook:
    """Holds and flight modes by vehicle (``policy``: when a manual mode holds)."""

    def __init__(self, policy: HoldPolicy) -> None:
        self.policy = policy
        self._holds: dict[int, dict[HoldReason, Hold]] = {}
        self._modes: dict[int, VehicleMode] = {}
        # sysid -> since when a pilot flies it (a manual mode, armed unless told otherwise).
        self._manual_since: dict[int, float] = {}
        # sysid -> the custom mode it was released in: that mode holds it no more.
        self._released_mode: dict[int, int] = {}

    # --- questions ------------------------------------------------------------------------------

    def held(self, sysid: int) -> bool:
        return bool(self._holds.get(sysid))

    def holds(self) -> dict[int, dict[HoldReason, Hold]]:
        """Vehicles held out of the allocation, with why (a copy)."""
        return {k: dict(v) for k, v in self._holds.items() if v}

    def reasons(self, sysid: int) -> list[HoldReason]:
        """Why ``sysid`` is held, sorted (empty: it is not)."""
        return sorted(self._holds.get(sysid, {}))

    def mode(self, sysid: int) -> VehicleMode | None:
        """``sysid``'s mode as its latest HEARTBEAT gave it (None: none heard)."""
        return self._modes.get(sysid)

    def modes(self) -> dict[int, VehicleMode]:
        return dict(self._modes)

    # --- facts ----------------------------------------------------------------------------------

    def heartbeat(self, sysid: int, *, autopilot: int, base_mode: int, custom_mode: int,
                  now_s: float, vehicle_type: VehicleType = VehicleType.COPTER) -> VehicleMode:
        """An autopilot's HEARTBEAT: its mode (returned) and whether a pilot flies it."""
        info = classify_flight_mode(autopilot=autopilot, base_mode=base_mode,
                                    custom_mode=custom_mode, vehicle_type=vehicle_type)
        mode = VehicleMode(info=info, armed=bool(base_mode & MavModeFlag.SAFETY_ARMED),
                           custom_mode=custom_mode)
        self._modes[sysid] = mode
        if self._released_mode.get(sysid, custom_mode) != custom_mode:
            del self._released_mode[sysid]  # the mode changed since the release
        if info.manual and (mode.armed or self.policy.manual_when_disarmed):
            self._manual_since.setdefault(sysid, now_s)
        else:
            self._manual_since.pop(sysid, None)
        return mode

    def hold(self, sysid: int, reason: HoldReason, detail: str, now_s: float,
             until_s: float | None = None) -> HoldStarted | None:
        """Hold ``sysid`` for ``reason`` (None: it already was, for that reason)."""
        holds = self._holds.setdefault(sysid, {})
        if reason in holds:
            return None
        holds[reason] = Hold(reason=reason, since_s=now_s, detail=detail, until_s=until_s)
        return HoldStarted(sysid=sysid, hold=holds[reason])

    def release(self, sysid: int) -> tuple[HoldReason, ...]:
        """The operator gives ``sysid`` back: every hold ends; returns those that did (sorted;
        empty: it was not held, and nothing changes). The manual mode it is in holds it no more."""
        held = self._holds.pop(sysid, {})
        if not held:
            return ()
        mode = self._modes.get(sysid)
        if mode is not None:
            self._released_mode[sysid] = mode.custom_mode
        self._manual_since.pop(sysid, None)
        return tuple(sorted(held))

    def update(self, now_s: float) -> list[HoldChange]:
        """Holds that end or start at ``now_s``, in order: manual holds of vehicles back in an
        automatic mode and refusals whose hold time is over end; manual modes that lasted the
        debounce (and were not released) start holding."""
        changes: list[HoldChange] = []
        for sysid, holds in list(self._holds.items()):
            if HoldReason.MANUAL_MODE in holds and sysid not in self._manual_since:
                info = self._modes[sysid].info
                changes += self._unhold(sysid, HoldReason.MANUAL_MODE, f"in {info.name}")
            hold = holds.get(HoldReason.UPLOAD_FAILED)
            if hold is not None and hold.until_s is not None and now_s >= hold.until_s:
                changes += self._unhold(sysid, HoldReason.UPLOAD_FAILED,
                                        "hold time over, trying again")
        if not self.policy.manual_modes:
            return changes
        for sysid, since_s in self._manual_since.items():
            if now_s - since_s < self.policy.manual_debounce_s or sysid in self._released_mode:
                continue
            mode = self._modes[sysid]
            started = self.hold(sysid, HoldReason.MANUAL_MODE,
                                f"{mode.info.name}{' armed' if mode.armed else ''}", now_s)
            if started is not None:
                changes.append(started)
        return changes

    def _unhold(self, sysid: int, reason: HoldReason, why: str) -> list[HoldChange]:
        holds = self._holds.get(sysid, {})
        if holds.pop(reason, None) is None:
            return []
        if not holds:
            self._holds.pop(sysid, None)
        return [HoldEnded(sysid=sysid, reason=reason, why=why, still=tuple(sorted(holds)))]
