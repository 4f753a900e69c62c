"""The command exchange and the per-autopilot mission start, driven with a hand-advanced clock.

The vehicle's answers here are the ones real ArduCopter and PX4 SITL gave (issue 11's transcripts:
``Arm: Auto mode not armable``, ``PreArm: ...`` with COMMAND_ACK FAILED, DENIED for nonsense).
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.mission.command import (
    CommandAcked,
    CommandConfig,
    CommandExchange,
    CommandTimedOut,
    MavResult,
)
from gcs_alloc.mission.items import MavCmd
from gcs_alloc.mission.start import (
    MissionStarted,
    MissionStarter,
    StartConfig,
    StartFailed,
    StartRefused,
    start_steps,
)

GCS = (246, 190)
ARDUPILOT, PX4, GENERIC = 3, 12, 0
ARMED = 128
CUSTOM = 1
COPTER_AUTO, COPTER_GUIDED = 3, 4
MAV_SYS_STATUS_PREARM_CHECK = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
PX4_AUTO_MISSION = (4 << 16) | (4 << 24)
PX4_AUTO_LOITER = (4 << 16) | (3 << 24)


def carry(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    """``msg`` as the GCS would receive it from (sysid, compid)."""
    codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    (decoded,) = mavlink2.MAVLink(None).parse_buffer(msg.pack(codec))
    return decoded


def ack(command: int, result: int, target: int = GCS[0], sysid: int = 1) -> Any:
    return carry(mavlink2.MAVLink_command_ack_message(command, result, 0, 0, target, GCS[1]),
                 sysid)


def heartbeat(*, autopilot: int = ARDUPILOT, armed: bool = False, custom_mode: int = 0) -> Any:
    base = CUSTOM | (ARMED if armed else 0)
    return carry(mavlink2.MAVLink_heartbeat_message(2, autopilot, base, custom_mode, 3, 3))


def sys_status(prearm_ok: bool) -> Any:
    health = MAV_SYS_STATUS_PREARM_CHECK if prearm_ok else 0
    return carry(mavlink2.MAVLink_sys_status_message(
        MAV_SYS_STATUS_PREARM_CHECK, MAV_SYS_STATUS_PREARM_CHECK, health, 0, 12000, -1, -1,
        0, 0, 0, 0, 0, 0))


def gps(fix_type: int) -> Any:
    return carry(mavlink2.MAVLink_gps_raw_int_message(0, fix_type, 0, 0, 0, 100, 100, 0, 0, 10))


def statustext(text: str) -> Any:
    return carry(mavlink2.MAVLink_statustext_message(4, text.encode()))


def sent_commands(machine: Any) -> list[tuple[int, tuple[float, ...], int]]:
    return [(int(m.command), (m.param1, m.param2, m.param3), int(m.confirmation))
            for m in machine.messages_to_send() if m.get_type() == "COMMAND_LONG"]


def events(machine: MissionStarter) -> list[Any]:
    out = []
    while (ev := machine.next_event()) is not None:
        out.append(ev)
    return out


# --- the command exchange ----------------------------------------------------------------------


def test_command_resent_with_confirmation_counting_up_then_timed_out() -> None:
    ex = CommandExchange(own_system=GCS[0], own_component=GCS[1], target_system=1,
                         command=MavCmd.MISSION_START, now_s=0.0,
                         config=CommandConfig(ack_timeout_s=1.0, max_resends=2))
    confirmations = [m.confirmation for m in ex.messages_to_send()]
    for t in (1.0, 2.0, 3.0):
        ex.handle_timer(t)
        confirmations += [m.confirmation for m in ex.messages_to_send()]
    assert confirmations == [0, 1, 2]
    event = ex.next_event()
    assert isinstance(event, CommandTimedOut) and event.sends == 3 and not event.in_progress


def test_in_progress_stops_resends_and_waits_for_the_final_ack() -> None:
    ex = CommandExchange(own_system=GCS[0], own_component=GCS[1], target_system=1,
                         command=MavCmd.COMPONENT_ARM_DISARM, params=(1,), now_s=0.0,
                         config=CommandConfig(ack_timeout_s=1.0, in_progress_timeout_s=5.0))
    ex.messages_to_send()
    assert ex.receive_message(ack(400, MavResult.IN_PROGRESS), 0.5)
    ex.handle_timer(3.0)
    assert ex.messages_to_send() == [] and ex.next_event() is None  # no resend while in progress
    ex.receive_message(ack(400, MavResult.ACCEPTED), 4.0)
    event = ex.next_event()
    assert isinstance(event, CommandAcked) and event.accepted and event.sends == 1


def test_ack_for_another_gcs_or_command_is_not_ours() -> None:
    ex = CommandExchange(own_system=GCS[0], own_component=GCS[1], target_system=1,
                         command=MavCmd.COMPONENT_ARM_DISARM, params=(1,), now_s=0.0)
    assert not ex.receive_message(ack(400, MavResult.FAILED, target=255), 0.1)  # MAVProxy's
    assert not ex.receive_message(ack(300, MavResult.ACCEPTED), 0.1)
    assert not ex.receive_message(ack(400, MavResult.ACCEPTED, sysid=2), 0.1)
    assert ex.next_event() is None
    assert ex.receive_message(ack(400, MavResult.FAILED, target=0), 0.2)  # unset target: ours
    event = ex.next_event()
    assert isinstance(event, CommandAcked) and event.result == MavResult.FAILED


# --- which sequence ------------------------------------------------------------------------------


def test_sequences_per_autopilot_and_state() -> None:
    def names(**kw: Any) -> list[str]:
        return [s.name for s in start_steps(task_seq=2, **kw)]

    # ArduCopter never arms in AUTO: GUIDED first.
    assert names(autopilot=ARDUPILOT, armed=False, custom_mode=COPTER_AUTO) == [
        "set mode GUIDED", "arm", "start mission"]
    assert names(autopilot=ARDUPILOT, armed=True, custom_mode=COPTER_AUTO) == [
        "set current item 2"]
    assert names(autopilot=ARDUPILOT, armed=True, custom_mode=COPTER_GUIDED) == [
        "set current item 2", "start mission"]
    assert names(autopilot=PX4, armed=False, custom_mode=PX4_AUTO_LOITER) == ["start mission"]
    assert names(autopilot=PX4, armed=True, custom_mode=PX4_AUTO_LOITER) == [
        "set mode AUTO.MISSION"]
    assert names(autopilot=PX4, armed=True, custom_mode=PX4_AUTO_MISSION) == []
    assert names(autopilot=GENERIC, armed=False, custom_mode=None) == ["arm", "start mission"]


# --- ArduCopter -----------------------------------------------------------------------------------


def starter(autopilot: int = ARDUPILOT, **config: Any) -> MissionStarter:
    return MissionStarter(own_system=GCS[0], own_component=GCS[1], target_system=1,
                          autopilot=autopilot, task_seq=2, now_s=0.0,
                          config=StartConfig(retry_s=2.0, give_up_s=60.0, **config))


def test_ardupilot_guided_first_then_waits_for_prearm_in_guided_then_arm_start() -> None:
    # ArduCopter's pre-arm bit is for the mode it is in: healthy in STABILIZE at ~24 s, in
    # GUIDED only at ~42 s (SITL). So GUIDED first, then a SYS_STATUS from GUIDED must say ready.
    st = starter()
    st.receive_message(heartbeat(custom_mode=COPTER_AUTO), 0.1)
    st.receive_message(gps(3), 0.1)
    st.receive_message(sys_status(prearm_ok=True), 0.2)  # ready in the mode it was in
    assert sent_commands(st) == [(176, (1.0, 4.0, 0.0), 0)]  # GUIDED
    st.receive_message(ack(176, MavResult.ACCEPTED), 0.3)
    st.receive_message(sys_status(prearm_ok=True), 0.5)  # from before GUIDED took effect
    assert sent_commands(st) == []
    st.receive_message(sys_status(prearm_ok=False), 2.0)
    st.handle_timer(30.0)
    assert sent_commands(st) == [] and "pre-arm" in (st.ready_problem() or "")
    st.receive_message(sys_status(prearm_ok=True), 42.0)
    assert sent_commands(st) == [(400, (1.0, 0.0, 0.0), 0)]
    st.receive_message(ack(400, MavResult.ACCEPTED), 42.1)
    assert sent_commands(st) == [(300, (0.0, 0.0, 0.0), 0)]
    st.receive_message(ack(300, MavResult.ACCEPTED), 42.2)
    assert events(st) == [] and not st.done  # ACKed, but not yet seen flying it
    st.receive_message(heartbeat(armed=True, custom_mode=COPTER_AUTO), 43.0)
    (ev,) = events(st)
    assert isinstance(ev, MissionStarted) and ev.attempts == 1
    assert ev.steps == ("set mode GUIDED", "arm", "start mission")


def test_ardupilot_prearm_refusal_is_reported_with_its_text_and_retried() -> None:
    st = starter()
    st.receive_message(heartbeat(), 0.0)
    st.receive_message(sys_status(prearm_ok=True), 0.0)
    sent_commands(st)
    st.receive_message(ack(176, MavResult.ACCEPTED), 0.1)
    st.receive_message(sys_status(prearm_ok=True), 2.0)
    assert [c for c, _, _ in sent_commands(st)] == [400]
    st.receive_message(statustext("Arm: Gyros inconsistent"), 2.05)
    st.receive_message(ack(400, MavResult.FAILED), 2.1)
    (refused,) = events(st)
    assert isinstance(refused, StartRefused) and refused.step == "arm"
    assert refused.result == MavResult.FAILED and refused.reasons == ("Arm: Gyros inconsistent",)
    st.handle_timer(3.0)
    assert sent_commands(st) == []  # backing off
    st.handle_timer(4.2)
    assert [c for c, _, _ in sent_commands(st)] == [176]  # the whole sequence again
    assert st.attempts == 2


def test_refusal_that_is_final_ends_the_start_with_the_vehicles_words() -> None:
    st = starter()
    st.receive_message(heartbeat(), 0.0)
    st.receive_message(sys_status(prearm_ok=True), 0.0)
    st.receive_message(ack(176, MavResult.ACCEPTED), 0.1)
    st.receive_message(sys_status(prearm_ok=True), 2.0)
    st.receive_message(statustext("Arm: Throttle too high"), 2.1)
    st.receive_message(ack(400, MavResult.DENIED), 2.1)
    (ev,) = events(st)
    assert isinstance(ev, StartFailed) and ev.result == MavResult.DENIED and st.done
    assert "COMMAND_ACK DENIED" in ev.detail and "Throttle too high" in ev.detail


def test_never_ready_gives_up_at_the_deadline_saying_why() -> None:
    st = starter()
    st.receive_message(heartbeat(), 0.0)
    st.receive_message(statustext("PreArm: Need Position Estimate"), 1.0)
    st.receive_message(sys_status(prearm_ok=False), 1.0)
    st.receive_message(ack(176, MavResult.ACCEPTED), 1.1)  # GUIDED: fine, but never armable
    t = 1.1
    while not st.done and t < 100:
        t = max(t + 0.5, st.next_deadline() or t)
        st.receive_message(sys_status(prearm_ok=False), t)
        st.handle_timer(t)
    assert [c for c, _, _ in sent_commands(st)] == [176]  # never an arm it would refuse
    (ev,) = events(st)
    assert isinstance(ev, StartFailed) and 60.0 <= ev.elapsed_s < 61.0
    assert "Need Position Estimate" in ev.detail and "pre-arm" in ev.detail


def test_no_sys_status_at_all_still_starts_after_the_status_wait() -> None:
    st = starter(autopilot=GENERIC, status_wait_s=3.0)
    st.handle_timer(1.0)
    assert sent_commands(st) == []
    st.handle_timer(3.0)
    assert [c for c, _, _ in sent_commands(st)] == [400]


def test_unanswered_command_is_transient() -> None:
    st = starter(command=CommandConfig(ack_timeout_s=1.0, max_resends=1))
    st.receive_message(heartbeat(), 0.0)
    st.receive_message(sys_status(prearm_ok=True), 0.0)
    for t in (1.0, 2.0):
        st.handle_timer(t)
    (ev,) = events(st)
    assert isinstance(ev, StartRefused) and ev.result is None and not st.done


def test_px4_flying_in_mission_mode_needs_no_command() -> None:
    st = starter(autopilot=PX4)
    st.receive_message(heartbeat(autopilot=PX4, armed=True, custom_mode=PX4_AUTO_MISSION), 0.0)
    st.receive_message(sys_status(prearm_ok=True), 0.0)
    assert sent_commands(st) == []
    st.receive_message(heartbeat(autopilot=PX4, armed=True, custom_mode=PX4_AUTO_MISSION), 0.5)
    assert isinstance(events(st)[-1], MissionStarted)


def test_ardupilot_flying_in_auto_continues_from_the_task_item() -> None:
    st = starter()
    st.receive_message(heartbeat(armed=True, custom_mode=COPTER_AUTO), 0.0)
    st.receive_message(sys_status(prearm_ok=True), 0.0)
    assert sent_commands(st) == [(224, (2.0, 0.0, 0.0), 0)]
    st.receive_message(ack(224, MavResult.ACCEPTED), 0.1)
    st.receive_message(heartbeat(armed=True, custom_mode=COPTER_AUTO), 0.5)
    assert isinstance(events(st)[-1], MissionStarted)


def test_px4_waits_for_its_prearm_health_bit_and_retries_a_denied_start() -> None:
    # PX4 1.15 never marks the bit present; before ready it answers MISSION_START with DENIED.
    st = starter(autopilot=PX4)
    st.receive_message(heartbeat(autopilot=PX4, custom_mode=PX4_AUTO_LOITER), 0.0)
    not_ready = mavlink2.MAVLink_sys_status_message(0, 0, 0, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
    st.receive_message(carry(not_ready), 0.1)
    st.handle_timer(10.0)
    assert sent_commands(st) == []
    ready = mavlink2.MAVLink_sys_status_message(0, 0, MAV_SYS_STATUS_PREARM_CHECK, 0, 12000, -1,
                                                -1, 0, 0, 0, 0, 0, 0)
    st.receive_message(carry(ready), 34.0)
    assert [c for c, _, _ in sent_commands(st)] == [300]
    st.receive_message(statustext("Mission start denied! No valid mission"), 34.1)
    st.receive_message(ack(300, MavResult.DENIED), 34.1)
    (ev,) = events(st)
    assert isinstance(ev, StartRefused) and "No valid mission" in ev.describe()
    st.handle_timer(36.2)
    assert [c for c, _, _ in sent_commands(st)] == [300]
    st.receive_message(ack(300, MavResult.ACCEPTED), 36.3)
    st.receive_message(heartbeat(autopilot=PX4, armed=True, custom_mode=PX4_AUTO_MISSION), 37.0)
    assert isinstance(events(st)[-1], MissionStarted)


# --- telling the operator: STATUSTEXT chunks ---------------------------------------------------


def test_a_long_statustext_goes_in_chunks_a_short_one_alone() -> None:
    from gcs_alloc.links.statustext import statustext_messages

    (one,) = statustext_messages("gcs-alloc: veh 1 released by the operator", 6, 9)
    assert (one.id, one.chunk_seq) == (0, 0)
    text = "gcs-alloc: veh 2 not started: arm: COMMAND_ACK FAILED: Arm: Need Position Estimate"
    msgs = [carry(m) for m in statustext_messages(text, 4, 9)]  # through the real codec
    assert [(m.id, m.chunk_seq, m.severity) for m in msgs] == [(9, 0, 4), (9, 1, 4)]
    assert "".join(m.text for m in msgs) == text
    exact = statustext_messages("y" * 100, 6, 3)
    assert [len(m.text) for m in exact] == [50, 50, 0]  # a short chunk says "complete"
