"""Watching the missions we uploaded: is each still the vehicle's, or did someone change it?

What this is for: an operator may change a vehicle's mission behind our back (a GCS's upload, a
clear); the supervisor then holds the vehicle until it is released. :class:`MissionWatch` decides
when a vehicle's mission is read back to see (:meth:`MissionWatch.due`): soon after a
MISSION_CURRENT.total that is not ours (the cheap sign; believed only ``HoldPolicy.total_grace_s``
after our upload ended, when the vehicle may still report the old count), else every
``HoldPolicy.mission_check_period_s``. One check per vehicle at a time; none to a held vehicle,
nor of a mission that is not held or is empty.

What it must not do: no I/O, no clock, no jobs of its own. It is told facts with ``now_s``
(monotonic seconds); the supervisor runs the read-backs and compares them (``job``: its id of
the one running).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from gcs_alloc.supervisor.missions import MissionJob
from gcs_alloc.supervisor.policy import HoldPolicy

__all__ = ["MissionWatch"]


class MissionWatch:
    """Suspected mission changes and running read-back checks, by vehicle."""

    def __init__(self, policy: HoldPolicy) -> None:
        self.policy = policy
        self._suspect: dict[int, str] = {}  # sysid -> why its mission may not be ours
        self._checks: dict[int, int] = {}  # sysid -> job

    def mission_current(self, sysid: int, mission: MissionJob | None, total: int,
                        now_s: float) -> None:
        """``sysid``'s MISSION_CURRENT said ``total`` (``mission``: ours, if any)."""
        if (not self.policy.watch_missions or mission is None or not mission.ok
                or mission.task_id is None or mission.ended_s is None
                or now_s < mission.ended_s + self.policy.total_grace_s):
            return
        why = mission.foreign_total(total)
        if why is not None:
            self._suspect.setdefault(sysid, why)  # the first sign is the one said

    def due(self, missions: Mapping[int, MissionJob], held: Callable[[int], bool],
            now_s: float) -> list[tuple[int, MissionJob, str]]:
        """The checks to start now, in ``missions``' order, each with why; their missions are
        marked checked at ``now_s``. A held vehicle keeps its suspicion for after its release."""
        if not self.policy.watch_missions:
            return []
        out = []
        period_s = self.policy.mission_check_period_s
        for sysid, mission in missions.items():
            if (not mission.ok or mission.task_id is None or held(sysid)
                    or sysid in self._checks or mission.checked_s is None):
                continue
            why = self._suspect.pop(sysid, None)
            if why is None and period_s is not None and now_s - mission.checked_s >= period_s:
                why = "periodic check"
            if why is None:
                continue
            mission.checked_s = now_s
            out.append((sysid, mission, why))
        return out

    def checking(self, sysid: int, job: int) -> None:
        """``job`` reads ``sysid``'s mission back."""
        self._checks[sysid] = job

    def check_ended(self, sysid: int) -> None:
        self._checks.pop(sysid, None)

    def stop(self, sysid: int) -> int | None:
        """No check of ``sysid`` goes on (a new upload, a hold): the job to cancel, or None."""
        return self._checks.pop(sysid, None)

    def released(self, sysid: int) -> None:
        """The operator released ``sysid``: what was suspected before is forgotten."""
        self._suspect.pop(sysid, None)
