"""A vehicle's mission job: what we last asked it to hold, where that stands, and its steps.

What this is for: each vehicle's mission is a :class:`MissionJob` whose :class:`Phase` says where
it is — an upload (or clear) running, a retry due at ``retry_at_s`` (a deadline, not a sleep), the
mission held, given up (reconcile tries again later), or refused by the vehicle. Its transitions
are methods that set every field they concern at once (:meth:`MissionJob.begin_attempt`,
:meth:`MissionJob.succeeded`, :meth:`MissionJob.failed`, :meth:`MissionJob.give_up`); whether a
failure is worth another attempt is :func:`retryable`'s word. It also reads MISSION_CURRENT.total
against our mission (:meth:`MissionJob.foreign_total`: the cheap sign that someone else changed it).

What it must not do: no I/O, no clock, no jobs of its own. The supervisor runs the uploads and
tells it how they went, with ``now_s`` (monotonic seconds); ``job`` is the supervisor's id of the
one running.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from gcs_alloc.mission.client import FailureReason, TransferFailed
from gcs_alloc.mission.items import ItemDifference, MavMissionResult, MissionItem
from gcs_alloc.mission.planner import PlannedMission
from gcs_alloc.supervisor.policy import UploadPolicy

__all__ = ["UINT16_MAX", "MissionJob", "Phase", "differences_text", "failure_name", "retryable"]

#: MISSION_CURRENT.total of a vehicle that does not fill the field in.
UINT16_MAX = 65535


class Phase(StrEnum):
    """Where a vehicle's mission job stands."""

    SENDING = "sending"
    """An upload (or clear) job runs."""
    RETRY_WAIT = "retry_wait"
    """An attempt failed in a way worth retrying; the next starts at ``retry_at_s``."""
    HELD = "held"
    """The vehicle holds the mission (verified, accepted, or cleared)."""
    GAVE_UP = "gave_up"
    """Every attempt failed, or the job was cut short; reconcile tries again later."""
    REFUSED = "refused"
    """The vehicle refused it (an error ACK): not retried until released or the hold is over."""


@dataclass(slots=True)
class MissionJob:
    """What we last asked a vehicle to hold (``task_id`` None: an empty mission; ``route``
    its tasks in order, ``task_id`` the first), and how it went. ``items`` are what the vehicle
    holds once ``phase`` is HELD; ``ended_s`` when the last attempt ended."""

    task_id: str | None
    route: tuple[str, ...] = ()
    phase: Phase = Phase.SENDING
    job: int | None = None
    planned: PlannedMission | None = None
    verified: bool = False
    task_seq: int | None = None
    attempts: int = 0
    attempt_started_s: float = 0.0
    retry_at_s: float | None = None
    last_result: str = "pending"
    items: tuple[MissionItem, ...] = ()
    has_home: bool = False
    ended_s: float | None = None
    total_seen: bool = False
    checked_s: float | None = None
    differences: tuple[ItemDifference, ...] = ()
    start_result: str | None = None
    reached: set[str] = field(default_factory=set)  # tasks the vehicle said it reached

    @property
    def running(self) -> bool:
        """An attempt runs or the next one is due: the vehicle's mission is being changed."""
        return self.phase in (Phase.SENDING, Phase.RETRY_WAIT)

    @property
    def ok(self) -> bool:
        return self.phase is Phase.HELD

    @property
    def final(self) -> bool:
        return self.phase is Phase.REFUSED

    @property
    def expected_total(self) -> int:
        """MISSION_CURRENT.total for our mission (it excludes an ArduPilot home item)."""
        return len(self.items) - (1 if self.has_home else 0)

    def begin_attempt(self, now_s: float) -> None:
        """The next upload attempt starts (its job is the supervisor's to run)."""
        self.attempts += 1
        self.attempt_started_s = now_s
        self.phase = Phase.SENDING
        self.retry_at_s = None

    def succeeded(self, now_s: float, result: str) -> None:
        """The vehicle holds the planned mission (``result``: verified, or accepted)."""
        assert self.planned is not None
        self.phase = Phase.HELD
        self.verified = True
        self.items = tuple(self.planned.items)
        self.checked_s = now_s
        self.last_result = result

    def failed(self, final: Any, *, detail: str, differs: bool, now_s: float,
               policy: UploadPolicy) -> bool:
        """The attempt failed (``final``: how the upload ended; ``detail``: why, if it was not a
        TransferFailed; ``differs``: its read-back differed). False: the next attempt is due at
        ``retry_at_s``; True: the job ended, REFUSED (not retried) or GAVE_UP (attempts used)."""
        self.last_result = failure_name(final) if isinstance(final, TransferFailed) else detail
        if not retryable(final, differs):
            self.phase = Phase.REFUSED
        elif self.attempts < policy.attempts:
            self.phase = Phase.RETRY_WAIT
            self.retry_at_s = now_s + policy.retry_s
            return False
        else:
            self.phase = Phase.GAVE_UP
        return True

    def give_up(self, now_s: float, result: str) -> int | None:
        """The job ends here, cut short or not retried (``result`` says why); reconcile makes the
        mission again later. Returns the job that ran (the supervisor cancels it), or None."""
        job, self.job = self.job, None
        self.phase = Phase.GAVE_UP
        self.retry_at_s = None
        self.ended_s = now_s
        self.last_result = result
        return job

    def start_cancelled(self, why: str | None) -> None:
        """A start of this mission was cut short (``why``; None: the daemon stops)."""
        result = self.start_result or ""
        if result == "starting":
            self.start_result = f"cancelled: {why}" if why else "cancelled"
        elif result.startswith("refused"):
            self.start_result = "cancelled"

    def foreign_total(self, total: int) -> str | None:
        """MISSION_CURRENT.total ``total`` came: why our mission may no longer be the vehicle's,
        or None. 0 / UINT16_MAX: no mission, or a vehicle that does not fill the field in; only
        believed from one that has shown our count before."""
        if total == self.expected_total:
            self.total_seen = True
            return None
        if total in (0, UINT16_MAX) and not self.total_seen:
            return None
        return f"MISSION_CURRENT.total {total}, ours {self.expected_total}"


def retryable(final: Any, verified_differs: bool) -> bool:
    """Is a failed upload worth another attempt? Timeouts, NO_SPACE (ArduPilot booting),
    MAV_MISSION_ERROR (maybe the answer to a stray copy of an earlier item:
    ``TransferFailed.retry_later``), OPERATION_CANCELLED (the vehicle's own item timeout: a lossy
    link), a read-back that differs. An error ACK that refuses the mission is final."""
    if not isinstance(final, TransferFailed):
        return True  # accepted, but the read-back failed or differed
    if final.retry_later or final.reason is FailureReason.TIMEOUT:
        return True
    return final.result == MavMissionResult.OPERATION_CANCELLED or verified_differs


def differences_text(diffs: Sequence[ItemDifference], shown: int = 4) -> str:
    """``2 differences: seq 2 param2: sent 2, expected 0, got 5; ...`` for logs and operators."""
    head = "; ".join(d.describe() for d in diffs[:shown])
    more = f"; and {len(diffs) - shown} more" if len(diffs) > shown else ""
    return f"{len(diffs)} difference{'s' if len(diffs) != 1 else ''}: {head}{more}"


def failure_name(final: Any) -> str:
    """MAV_MISSION_RESULT name of a failure's ACK, else its reason (``timeout``, ...)."""
    result = getattr(final, "result", None)
    if result is not None:
        try:
            return MavMissionResult(int(result)).name
        except ValueError:
            return str(result)
    reason = getattr(final, "reason", None)
    return str(getattr(reason, "value", None) or type(final).__name__)
