"""Which vehicle may be flying to which task: the invariant that keeps two vehicles off one point.

What this is for: a task is *claimed* by a vehicle from the moment we start giving it that task's
mission (or find it holding that mission at startup) until the vehicle itself shows it is no
longer flying it. While a task is claimed, no other vehicle is given it: the supervisor asks
:meth:`ClaimBook.claimant` before every upload and the engine leaves out tasks claimed by
vehicles outside the decision. A re-plan that takes a task from its claimant makes the claim
*releasing*; it ends (:class:`ClaimEnded`) only on the vehicle's own word:

* the vehicle's latest HEARTBEAT says it is not flying its mission (disarmed, or in a mode other
  than the mission's: the release action's BRAKE / RTL / LAND, or a pilot's), and it came at
  least ``settle_s`` after the last time a start of ours could still take effect
  (:meth:`ClaimBook.commanded`: a MISSION_START sent just before we cancelled a start may yet
  make it fly);
* or the confirmed start of its new mission (:meth:`ClaimBook.started`): it flies another task;
* or the task is done (:meth:`ClaimBook.task_done`), or the vehicle, last seen flying its
  mission, has been silent for ``silent_s`` (:meth:`ClaimBook.expire_silent`; None: never —
  it may still be flying there).

What it must not do: no I/O, no clock, no MAVLink. It is told facts with ``now_s`` (monotonic
seconds) and answers questions; the supervisor acts.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, replace

__all__ = ["Claim", "ClaimBook", "ClaimEnded"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Claim:
    """``sysid`` may be flying to ``task_id`` (since ``since_s``); ``releasing_s`` is when the
    plan took the task from it (None: the plan still gives it the task)."""

    sysid: int
    task_id: str
    since_s: float
    releasing_s: float | None = None

    @property
    def releasing(self) -> bool:
        return self.releasing_s is not None


@dataclass(frozen=True, slots=True, kw_only=True)
class ClaimEnded:
    """A claim ended; ``why`` in the log's words."""

    claim: Claim
    why: str
    now_s: float


class ClaimBook:
    """Claims by task (one vehicle per task at most: that is the invariant)."""

    def __init__(self, *, settle_s: float = 1.5, silent_s: float | None = 30.0) -> None:
        self.settle_s = settle_s
        self.silent_s = silent_s
        self._by_task: dict[str, Claim] = {}
        self._ended: list[ClaimEnded] = []
        # sysid -> (flying its mission, mode, when heard): its latest HEARTBEAT's word.
        self._seen: dict[int, tuple[bool, str, float]] = {}
        # sysid -> a HEARTBEAT counts only from this time on (a start of ours may still act).
        self._quiet_from_s: dict[int, float] = {}

    # --- questions ------------------------------------------------------------------------------

    def claimant(self, task_id: str) -> int | None:
        """The vehicle that may be flying to ``task_id``, or None."""
        claim = self._by_task.get(task_id)
        return None if claim is None else claim.sysid

    def free_for(self, task_id: str, sysid: int) -> bool:
        """May ``sysid`` be given ``task_id`` now (nobody else may be flying there)?"""
        return self.claimant(task_id) in (None, sysid)

    def of(self, sysid: int) -> list[Claim]:
        return [c for c in self._by_task.values() if c.sysid == sysid]

    def releasing_of(self, sysid: int) -> list[Claim]:
        return [c for c in self.of(sysid) if c.releasing]

    def releasing(self) -> list[Claim]:
        return [c for c in self._by_task.values() if c.releasing]

    def blocked(self, participants: Iterable[int]) -> dict[str, int]:
        """Tasks claimed by vehicles not in ``participants``: no decision may hand them out."""
        inside = set(participants)
        return {t: c.sysid for t, c in self._by_task.items() if c.sysid not in inside}

    def all(self) -> dict[str, Claim]:
        return dict(self._by_task)

    def drain_ended(self) -> list[ClaimEnded]:
        out, self._ended = self._ended, []
        return out

    # --- facts ----------------------------------------------------------------------------------

    def take(self, sysid: int, task_id: str, now_s: float) -> None:
        """We start giving ``sysid`` the mission of ``task_id`` (or found it holding it).

        Raises ValueError if another vehicle claims it: the caller broke the invariant."""
        claim = self._by_task.get(task_id)
        if claim is not None and claim.sysid != sysid:
            raise ValueError(f"task {task_id} is claimed by vehicle {claim.sysid}; "
                             f"vehicle {sysid} may not be given it")
        if claim is None:
            self._by_task[task_id] = Claim(sysid=sysid, task_id=task_id, since_s=now_s)
        elif claim.releasing:  # given back before it was released: it keeps flying there
            self._by_task[task_id] = replace(claim, releasing_s=None)

    def follow_plan(self, plan: Mapping[int, str | Collection[str] | None],
                    now_s: float) -> list[Claim]:
        """Claims whose task the plan no longer gives their vehicle start releasing (returned,
        those that did not end at once: a vehicle already seen not flying its mission is
        released now); those the plan gives back stop releasing. ``plan``: each vehicle's task,
        or the tasks of its route."""
        started = []
        for task_id, claim in list(self._by_task.items()):
            given = plan.get(claim.sysid)
            planned = given == task_id if given is None or isinstance(given, str) \
                else task_id in given
            if not planned and not claim.releasing:
                claim = replace(claim, releasing_s=now_s)
                self._by_task[task_id] = claim
                started.append(claim)
            elif planned and claim.releasing:
                self._by_task[task_id] = replace(claim, releasing_s=None)
        for sysid in {c.sysid for c in started}:
            self._settle(sysid, now_s)
        return [c for c in started if self._by_task.get(c.task_id) == c]

    def keep(self, sysid: int, task_id: str) -> None:
        """The vehicle could not be released: it keeps the claim (not releasing)."""
        claim = self._by_task.get(task_id)
        if claim is not None and claim.sysid == sysid:
            self._by_task[task_id] = replace(claim, releasing_s=None)

    def heartbeat(self, sysid: int, *, flying_mission: bool, now_s: float,
                  mode: str = "") -> None:
        """A HEARTBEAT of ``sysid`` (``mode``: its name, for the log)."""
        self._seen[sysid] = (flying_mission, mode, now_s)
        self._settle(sysid, now_s)

    def commanded(self, sysid: int, now_s: float) -> None:
        """A start of ours to ``sysid`` ran until now (it ended, or was cancelled): only a
        HEARTBEAT ``settle_s`` later tells whether it made the vehicle fly."""
        self._quiet_from_s[sysid] = now_s + self.settle_s

    def _settle(self, sysid: int, now_s: float) -> None:
        seen = self._seen.get(sysid)
        if seen is None or seen[0] or seen[2] < self._quiet_from_s.get(sysid, -float("inf")):
            return
        for claim in self.releasing_of(sysid):
            self._end(claim, f"not flying its mission ({seen[1] or 'HEARTBEAT'})", now_s)

    def released(self, sysid: int, mode: str, now_s: float) -> None:
        """A release action was confirmed (its own HEARTBEAT, after our accepted command)."""
        for claim in self.releasing_of(sysid):
            self._end(claim, f"released: {mode}", now_s)

    def started(self, sysid: int, task_id: str | Collection[str], now_s: float) -> None:
        """``sysid`` was seen to start the mission of ``task_id`` (or of a route of those
        tasks): it flies nothing else."""
        tasks = {task_id} if isinstance(task_id, str) else set(task_id)
        words = " > ".join(sorted(tasks)) if isinstance(task_id, str) else " > ".join(task_id)
        for claim in self.of(sysid):
            if claim.task_id not in tasks and claim.releasing:
                self._end(claim, f"flies task {words} now", now_s)

    def task_done(self, task_id: str, now_s: float) -> None:
        claim = self._by_task.get(task_id)
        if claim is not None:
            self._end(claim, "task done", now_s)

    def expire_silent(self, last_heard_s: Mapping[int, float], now_s: float) -> None:
        """Claims of vehicles unheard for ``silent_s`` end (presumed lost)."""
        if self.silent_s is None:
            return
        for claim in list(self._by_task.values()):
            heard = last_heard_s.get(claim.sysid)
            if heard is not None and now_s - heard >= self.silent_s:
                self._end(claim, f"silent for {now_s - heard:.0f} s: presumed lost", now_s)

    def _end(self, claim: Claim, why: str, now_s: float) -> None:
        if self._by_task.get(claim.task_id) is not None:
            del self._by_task[claim.task_id]
            self._ended.append(ClaimEnded(claim=claim, why=why, now_s=now_s))
