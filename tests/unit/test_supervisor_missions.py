"""MissionJob: its transitions, which failures are retried, and MISSION_CURRENT.total read against it.

MAV_MISSION_RESULT numbers are pymavlink's own, not the project's enums.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.mission.client import FailureReason, Fault, Operation, TransferFailed
from gcs_alloc.mission.items import ItemDifference, MissionItem
from gcs_alloc.mission.planner import PlannedMission
from gcs_alloc.supervisor.missions import (
    UINT16_MAX,
    MissionJob,
    Phase,
    differences_text,
    failure_name,
    retryable,
)
from gcs_alloc.supervisor.policy import UploadPolicy

POLICY = UploadPolicy(attempts=3, retry_s=2.0)


def failure(reason: FailureReason = FailureReason.ERROR_ACK, result: int | None = None) -> TransferFailed:
    return TransferFailed(operation=Operation.UPLOAD, reason=reason, fault=Fault.REMOTE,
                          result=result, detail="", attempts=1, retries=0, duration_s=0.1)


def planned(n_items: int, home: bool) -> PlannedMission:
    items = tuple(MissionItem(seq=i, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                              command=mavlink2.MAV_CMD_NAV_WAYPOINT, x=470000000 + i, y=80000000,
                              z=10.0) for i in range(n_items))
    return PlannedMission(items=items, task_seq=1, has_home_item=home)


DENIED = failure(result=mavlink2.MAV_MISSION_DENIED)


@pytest.mark.parametrize(("final", "differs", "worth_it"), [
    (failure(FailureReason.TIMEOUT), False, True),
    (failure(result=mavlink2.MAV_MISSION_NO_SPACE), False, True),  # ArduPilot booting
    (failure(result=mavlink2.MAV_MISSION_ERROR), False, True),  # maybe a stray item's answer
    (failure(result=mavlink2.MAV_MISSION_OPERATION_CANCELLED), False, True),  # a lossy link
    (DENIED, False, False),
    (DENIED, True, True),
    (failure(result=mavlink2.MAV_MISSION_INVALID_SEQUENCE), False, False),
    ("accepted, the read-back failed", False, True),
])
def test_which_failures_are_worth_another_attempt(final, differs, worth_it):
    assert retryable(final, differs) is worth_it


def test_a_retryable_failure_waits_retry_s_until_the_attempts_are_used_then_gives_up():
    mission = MissionJob(task_id="a", route=("a",), planned=planned(3, home=False))
    mission.begin_attempt(10.0)
    assert (mission.phase, mission.attempts, mission.attempt_started_s) == (Phase.SENDING, 1, 10.0)
    timeout = failure(FailureReason.TIMEOUT)
    assert mission.failed(timeout, detail="", differs=False, now_s=11.0, policy=POLICY) is False
    assert (mission.phase, mission.retry_at_s, mission.last_result) == \
        (Phase.RETRY_WAIT, 13.0, "timeout")
    assert mission.running
    mission.begin_attempt(13.0)
    assert mission.retry_at_s is None and mission.attempts == 2
    mission.failed(timeout, detail="", differs=False, now_s=14.0, policy=POLICY)
    mission.begin_attempt(16.0)
    assert mission.failed(timeout, detail="", differs=False, now_s=17.0, policy=POLICY) is True
    assert mission.phase is Phase.GAVE_UP and not mission.running and not mission.final


def test_a_refusal_ends_the_job_at_once_and_is_final():
    mission = MissionJob(task_id="a", planned=planned(3, home=False))
    mission.begin_attempt(0.0)
    assert mission.failed(DENIED, detail="", differs=False, now_s=1.0, policy=POLICY) is True
    assert mission.phase is Phase.REFUSED and mission.final and mission.last_result == "DENIED"
    other = MissionJob(task_id="a", planned=planned(3, home=False))
    other.begin_attempt(0.0)
    other.failed("not verified", detail="read-back failed", differs=False, now_s=1.0,
                 policy=POLICY)
    assert other.last_result == "read-back failed" and other.phase is Phase.RETRY_WAIT


def test_success_holds_the_planned_items_and_expects_their_count_without_home():
    mission = MissionJob(task_id="a", planned=planned(4, home=True), has_home=True)
    mission.begin_attempt(0.0)
    mission.succeeded(2.0, "verified")
    assert mission.ok and mission.verified and mission.checked_s == 2.0
    assert mission.items == mission.planned.items and mission.last_result == "verified"
    assert mission.expected_total == 3


def test_giving_up_hands_back_the_running_job_and_ends_the_job():
    mission = MissionJob(task_id="a", job=7, retry_at_s=5.0)
    assert mission.give_up(3.0, "cancelled: vehicle held") == 7
    assert (mission.phase, mission.job, mission.retry_at_s, mission.ended_s, mission.last_result) \
        == (Phase.GAVE_UP, None, None, 3.0, "cancelled: vehicle held")
    assert mission.give_up(-math.inf, "again") is None


def test_mission_current_total_is_believed_only_once_our_count_was_seen_for_no_mission_values():
    mission = MissionJob(task_id="a", planned=planned(4, home=True), has_home=True)
    mission.begin_attempt(0.0)
    mission.succeeded(1.0, "verified")
    assert mission.foreign_total(0) is None  # may not fill it in
    assert mission.foreign_total(UINT16_MAX) is None
    assert mission.foreign_total(5) == "MISSION_CURRENT.total 5, ours 3"
    assert mission.foreign_total(3) is None and mission.total_seen
    assert mission.foreign_total(0) == "MISSION_CURRENT.total 0, ours 3"  # cleared by someone


def test_a_cancelled_start_says_so_only_when_one_was_under_way():
    mission = MissionJob(task_id="a", start_result="starting")
    mission.start_cancelled("vehicle held")
    assert mission.start_result == "cancelled: vehicle held"
    mission.start_result = "refused, retrying: PreArm: ..."
    mission.start_cancelled(None)
    assert mission.start_result == "cancelled"
    mission.start_result = "started"
    mission.start_cancelled("new upload")
    assert mission.start_result == "started"


def test_failure_names_and_differences_read_on_one_line():
    assert failure_name(DENIED) == "DENIED"
    assert failure_name(failure(FailureReason.TIMEOUT)) == "timeout"
    diffs = [ItemDifference(seq=s, field="param2", sent=2.0, received=5.0) for s in range(6)]
    text = differences_text(diffs)
    assert text.startswith("6 differences: seq 0 param2: ") and text.endswith("; and 2 more")
    assert differences_text(diffs[:1]).startswith("1 difference: ")
