"""The release machine (``gcs_alloc.mission.release``): a mode change confirmed by the vehicle's
own HEARTBEAT, retried while a refusal may pass, final on DENIED; and the ClaimBook's rules of
when a vehicle no longer may be flying to a task. Hand-advanced clock, messages built here."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from supervisor_shell import wire

from gcs_alloc.mission.release import (
    ModeChange,
    ModeChangeConfig,
    ReleaseAction,
    Released,
    ReleaseFailed,
    release_mode,
)
from gcs_alloc.supervisor.claims import ClaimBook

AP = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
PX4 = mavlink2.MAV_AUTOPILOT_PX4
CUSTOM = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


def heartbeat(custom_mode: int, armed: bool = True, autopilot: int = AP) -> object:
    return wire(mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, autopilot, CUSTOM | (ARMED if armed else 0), custom_mode,
        mavlink2.MAV_STATE_ACTIVE, 3), 1)


def ack(result: int) -> object:
    return wire(mavlink2.MAVLink_command_ack_message(
        mavlink2.MAV_CMD_DO_SET_MODE, result, 0, 0, 250, 190), 1)


def machine(action: ReleaseAction = ReleaseAction.HOLD, autopilot: int = AP,
            **cfg) -> ModeChange:
    target = release_mode(autopilot, action)
    assert target is not None
    return ModeChange(own_system=250, own_component=190, target_system=1, autopilot=autopilot,
                      target=target, now_s=0.0, config=ModeChangeConfig(**cfg))


def sent(m: ModeChange) -> list[object]:
    return [msg for msg in m.messages_to_send() if msg.get_type() == "COMMAND_LONG"]


def test_release_modes_are_each_firmwares_own_numbers():
    # From pymavlink's dialect (COPTER_MODE) and PX4's px4_custom_mode.h packing.
    assert release_mode(AP, ReleaseAction.HOLD).custom_mode == mavlink2.COPTER_MODE_BRAKE
    assert release_mode(AP, ReleaseAction.RTL).custom_mode == mavlink2.COPTER_MODE_RTL
    assert release_mode(AP, ReleaseAction.LAND).custom_mode == mavlink2.COPTER_MODE_LAND
    assert release_mode(PX4, ReleaseAction.HOLD).params == (CUSTOM, 4.0, 3.0)
    assert release_mode(PX4, ReleaseAction.LAND).custom_mode == (4 << 16) | (6 << 24)
    assert release_mode(mavlink2.MAV_AUTOPILOT_GENERIC, ReleaseAction.HOLD) is None


def test_accepted_is_not_enough_the_heartbeat_must_show_it():
    m = machine()
    [cmd] = sent(m)
    assert cmd.command == mavlink2.MAV_CMD_DO_SET_MODE and cmd.param2 == mavlink2.COPTER_MODE_BRAKE
    m.receive_message(heartbeat(mavlink2.COPTER_MODE_AUTO), 0.1)  # before the ACK: says nothing
    m.receive_message(ack(mavlink2.MAV_RESULT_ACCEPTED), 0.2)
    m.receive_message(heartbeat(mavlink2.COPTER_MODE_AUTO), 0.3)  # still in AUTO
    assert not m.done
    m.receive_message(heartbeat(mavlink2.COPTER_MODE_BRAKE), 0.9)
    ev = m.next_event()
    assert isinstance(ev, Released) and ev.mode == "BRAKE" and ev.elapsed_s == pytest.approx(0.9)


def test_a_transient_refusal_and_a_missing_confirmation_are_sent_again():
    m = machine(retry_s=0.5, confirm_s=1.0, give_up_s=10.0)
    sent(m)
    m.receive_message(ack(mavlink2.MAV_RESULT_TEMPORARILY_REJECTED), 0.1)
    assert sent(m) == [] and m.next_deadline() == pytest.approx(0.6)
    m.handle_timer(0.6)
    assert len(sent(m)) == 1 and m.attempts == 2
    m.receive_message(ack(mavlink2.MAV_RESULT_ACCEPTED), 0.7)
    m.handle_timer(1.7)  # no HEARTBEAT showed it within confirm_s
    m.handle_timer(2.2)
    assert len(sent(m)) == 1 and m.attempts == 3
    m.receive_message(ack(mavlink2.MAV_RESULT_ACCEPTED), 2.3)
    m.receive_message(heartbeat(mavlink2.COPTER_MODE_BRAKE, armed=False), 2.5)
    ev = m.next_event()
    assert isinstance(ev, Released) and ev.attempts == 3 and ev.mode == "BRAKE"


def test_denied_is_final_and_a_vehicle_that_never_stops_fails_at_give_up():
    m = machine()
    sent(m)
    m.receive_message(ack(mavlink2.MAV_RESULT_DENIED), 0.1)
    ev = m.next_event()
    assert isinstance(ev, ReleaseFailed) and ev.result == mavlink2.MAV_RESULT_DENIED
    assert "COMMAND_ACK DENIED" in ev.detail and m.done
    m = machine(give_up_s=3.0, confirm_s=1.0, retry_s=0.5)
    t = 0.0
    while not m.done:
        for _ in sent(m):
            m.receive_message(ack(mavlink2.MAV_RESULT_ACCEPTED), t)
        m.receive_message(heartbeat(mavlink2.COPTER_MODE_AUTO), t)
        t = m.next_deadline()
        m.handle_timer(t)
    ev = m.next_event()
    assert isinstance(ev, ReleaseFailed) and "not confirmed after 3 s" in ev.detail
    assert t == pytest.approx(3.0) and ev.attempts >= 2


def test_px4_is_released_by_its_auto_loiter():
    m = machine(autopilot=PX4)
    [cmd] = sent(m)
    assert (cmd.param2, cmd.param3) == (4.0, 3.0)
    m.receive_message(ack(mavlink2.MAV_RESULT_ACCEPTED), 0.1)
    m.receive_message(heartbeat((4 << 16) | (4 << 24), autopilot=PX4), 0.5)  # AUTO.MISSION
    assert not m.done
    m.receive_message(heartbeat((4 << 16) | (3 << 24), autopilot=PX4), 1.0)
    ev = m.next_event()
    assert isinstance(ev, Released) and ev.mode == "AUTO.LOITER"


# --- ClaimBook ----------------------------------------------------------------------------------

def test_one_vehicle_per_task_and_a_claim_ends_only_on_the_vehicles_word():
    book = ClaimBook(settle_s=1.5, silent_s=None)
    book.take(1, "T1", 0.0)
    with pytest.raises(ValueError, match="claimed by vehicle 1"):
        book.take(2, "T1", 0.1)
    book.heartbeat(1, flying_mission=True, now_s=1.0, mode="AUTO")
    assert book.follow_plan({2: "T1"}, 2.0)[0].sysid == 1  # releasing, not ended
    assert not book.free_for("T1", 2)
    book.heartbeat(1, flying_mission=True, now_s=5.0)
    book.expire_silent({1: 5.0}, 1000.0)  # silent_s None: never presumed lost
    assert book.claimant("T1") == 1
    book.heartbeat(1, flying_mission=False, now_s=6.0, mode="BRAKE")
    assert book.free_for("T1", 2)
    [ended] = book.drain_ended()
    assert ended.why == "not flying its mission (BRAKE)"


def test_a_heartbeat_right_after_a_cancelled_start_does_not_release():
    book = ClaimBook(settle_s=1.5)
    book.take(1, "T1", 0.0)
    book.heartbeat(1, flying_mission=False, now_s=0.5, mode="GUIDED")
    book.commanded(1, 1.0)  # our start was cancelled: its MISSION_START may still act
    assert book.follow_plan({}, 1.0)  # releasing; the HEARTBEAT of 0.5 s does not count
    book.heartbeat(1, flying_mission=False, now_s=2.0)
    assert book.claimant("T1") == 1
    book.heartbeat(1, flying_mission=False, now_s=2.6)
    assert book.claimant("T1") is None


def test_a_vehicle_last_seen_not_flying_is_released_as_the_plan_takes_its_task():
    book = ClaimBook()
    book.take(1, "T1", 0.0)
    book.heartbeat(1, flying_mission=False, now_s=0.5, mode="GUIDED, disarmed")
    assert book.follow_plan({}, 10.0) == []
    assert book.claimant("T1") is None


def test_a_started_new_mission_and_a_done_task_end_claims_and_silence_presumes_lost():
    book = ClaimBook(silent_s=30.0)
    book.take(1, "T1", 0.0)
    book.heartbeat(1, flying_mission=True, now_s=0.0)
    book.follow_plan({1: "T2"}, 1.0)
    book.take(1, "T2", 1.0)
    book.started(1, "T2", 2.0)
    assert book.claimant("T1") is None and book.claimant("T2") == 1
    book.task_done("T2", 3.0)
    assert book.all() == {}
    book.take(2, "T3", 0.0)
    book.expire_silent({2: 0.0}, 29.0)
    assert book.claimant("T3") == 2
    book.expire_silent({2: 0.0}, 30.0)
    assert book.claimant("T3") is None
    assert "presumed lost" in book.drain_ended()[-1].why
