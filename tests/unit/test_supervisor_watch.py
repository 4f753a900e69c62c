"""MissionWatch: when our missions are read back to see they are still ours.

A hand-advanced clock; missions are MissionJobs put in the phase each case needs.
"""

from __future__ import annotations

from gcs_alloc.supervisor.missions import MissionJob, Phase
from gcs_alloc.supervisor.policy import HoldPolicy
from gcs_alloc.supervisor.watch import MissionWatch

POLICY = HoldPolicy(mission_check_period_s=30.0, total_grace_s=0.5)


def held_mission(ended_s: float = 0.0, total: int = 3) -> MissionJob:
    """Our mission of task a, held since ``ended_s``: ``total`` items besides home."""
    return MissionJob(task_id="a", route=("a",), phase=Phase.HELD, verified=True,
                      items=(None,) * total, ended_s=ended_s, checked_s=ended_s)  # type: ignore[arg-type]


def nobody_held(sysid: int) -> bool:
    return False


def test_a_foreign_total_is_checked_at_the_next_look_with_its_reason():
    watch = MissionWatch(POLICY)
    missions = {1: held_mission(), 2: held_mission()}
    watch.mission_current(1, missions[1], 5, 1.0)
    watch.mission_current(1, missions[1], 6, 1.1)  # the first sign is the one said
    watch.mission_current(2, missions[2], 3, 1.0)  # ours
    assert watch.due(missions, nobody_held, 2.0) == [(1, missions[1],
                                                     "MISSION_CURRENT.total 5, ours 3")]
    assert missions[1].checked_s == 2.0 and missions[2].checked_s == 0.0
    watch.checking(1, job=41)
    watch.mission_current(1, missions[1], 5, 2.5)
    assert watch.due(missions, nobody_held, 3.0) == []  # one check at a time
    watch.check_ended(1)
    assert [s for s, _, _ in watch.due(missions, nobody_held, 3.0)] == [1]


def test_a_total_within_the_grace_after_our_upload_or_of_no_mission_is_not_believed():
    watch = MissionWatch(POLICY)
    mission = held_mission(ended_s=10.0)
    watch.mission_current(1, mission, 5, 10.4)  # the vehicle may still report the old count
    watch.mission_current(1, mission, 0, 11.0)  # may not fill it in
    assert watch.due({1: mission}, nobody_held, 12.0) == []
    sending = MissionJob(task_id="a", ended_s=0.0, checked_s=0.0)
    watch.mission_current(2, sending, 5, 12.0)
    assert watch.due({2: sending}, nobody_held, 40.0) == []  # not held: nothing to check


def test_each_held_mission_is_checked_every_period_but_never_one_of_a_held_vehicle():
    watch = MissionWatch(POLICY)
    missions = {1: held_mission(), 2: held_mission()}
    assert watch.due(missions, nobody_held, 29.9) == []
    assert [(s, why) for s, _, why in watch.due(missions, lambda s: s == 2, 30.0)] == \
        [(1, "periodic check")]
    assert watch.due(missions, nobody_held, 31.0) == [(2, missions[2], "periodic check")]


def test_a_suspicion_waits_out_a_hold_and_a_release_forgets_it():
    watch = MissionWatch(POLICY)
    missions = {1: held_mission()}
    watch.mission_current(1, missions[1], 5, 1.0)
    assert watch.due(missions, lambda s: True, 2.0) == []
    assert [why for _, _, why in watch.due(missions, nobody_held, 3.0)] == \
        ["MISSION_CURRENT.total 5, ours 3"]
    watch.mission_current(1, missions[1], 5, 4.0)
    watch.released(1)
    assert watch.due(missions, nobody_held, 5.0) == []


def test_a_stopped_check_hands_back_its_job_and_watching_can_be_switched_off():
    watch = MissionWatch(POLICY)
    watch.checking(1, job=7)
    assert watch.stop(1) == 7 and watch.stop(1) is None
    off = MissionWatch(HoldPolicy(watch_missions=False))
    mission = held_mission()
    off.mission_current(1, mission, 5, 1.0)
    assert off.due({1: mission}, nobody_held, 100.0) == []
