"""StreamRequester: one SET_MESSAGE_INTERVAL at a time, refusals remembered until a reboot.

The vehicle's COMMAND_ACKs are real pymavlink messages, packed with its system id and parsed
back; MAV_CMD and MAV_RESULT numbers are pymavlink's own, not the project's enums.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.supervisor.policy import StreamPolicy
from gcs_alloc.supervisor.streams import IntervalAsk, IntervalRefused, StreamRequester

GCS = (246, 190)
SET_MESSAGE_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
ACCEPTED, DENIED = mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED
RATES = {"GLOBAL_POSITION_INT": 4.0, "ODOMETRY": 2.0, "NOT_A_MESSAGE": 1.0, "SYS_STATUS": 0.0,
         "GPS_RAW_INT": 1.0}


def requester(**kw: Any) -> StreamRequester:
    policy = StreamPolicy(message_rates_hz=RATES, data_stream_rate_hz=5, rerequest_s=3.0, **kw)
    return StreamRequester(policy, own_system=GCS[0], own_component=GCS[1])


def answer(ask: IntervalAsk, result: int, now_s: float) -> None:
    """The vehicle's COMMAND_ACK to ``ask``, as a link would bring it."""
    codec = mavlink2.MAVLink(None, srcSystem=ask.sysid, srcComponent=1)
    msg = mavlink2.MAVLink_command_ack_message(SET_MESSAGE_INTERVAL, result, 0, 0, *GCS)
    (decoded,) = mavlink2.MAVLink(None).parse_buffer(msg.pack(codec))
    assert ask.exchange.receive_message(decoded, now_s)


def ask_all(req: StreamRequester, sysid: int, now_s: float, refuse: set[str]) -> list[str]:
    """Request, then answer every interval in turn; the messages asked, in order."""
    _, ask = req.request(sysid, now_s)
    asked = []
    while ask is not None:
        asked.append(ask.message)
        answer(ask, DENIED if ask.message in refuse else ACCEPTED, now_s)
        _, ask = req.answered(sysid, now_s)
    return asked


def test_a_request_sends_the_data_stream_and_asks_the_first_interval_in_the_policys_order():
    req = requester()
    data_stream, ask = req.request(7, 0.0)
    assert data_stream.get_type() == "REQUEST_DATA_STREAM"
    assert (data_stream.target_system, data_stream.target_component, data_stream.req_stream_id,
            data_stream.req_message_rate, data_stream.start_stop) == \
        (7, 1, mavlink2.MAV_DATA_STREAM_ALL, 5, 1)
    assert ask is not None and (ask.sysid, ask.message) == (7, "GLOBAL_POSITION_INT")
    [sent] = ask.exchange.messages_to_send()
    assert (sent.get_type(), sent.target_system, sent.target_component, sent.command) == \
        ("COMMAND_LONG", 7, 1, SET_MESSAGE_INTERVAL)
    assert (sent.param1, sent.param2) == (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 250000.0)


def test_intervals_are_asked_one_at_a_time_skipping_unknown_names_and_zero_rates():
    req = requester()
    _, first = req.request(1, 0.0)
    assert first is not None
    # A request while an exchange runs: the data stream again, no second exchange.
    data_stream, again = req.request(1, 0.1)
    assert data_stream.get_type() == "REQUEST_DATA_STREAM" and again is None
    answer(first, ACCEPTED, 0.2)
    refusal, second = req.answered(1, 0.2)
    assert refusal is None and second is not None and second.message == "ODOMETRY"
    assert second.exchange.messages_to_send()[0].param2 == 500000.0
    _, third = req.answered(1, 0.3)  # unanswered (timed out): no refusal, the next one
    assert third is not None and third.message == "GPS_RAW_INT"
    assert req.answered(1, 0.4) == (None, None)
    assert req.refused() == {}


def test_a_refusal_is_said_once_remembered_and_asked_again_only_after_a_reboot():
    req = requester()
    _, ask = req.request(1, 0.0)
    assert ask is not None
    answer(ask, ACCEPTED, 0.0)
    _, ask = req.answered(1, 0.0)
    assert ask is not None and ask.message == "ODOMETRY"
    answer(ask, DENIED, 0.1)
    refusal, _ = req.answered(1, 0.1)
    assert refusal == IntervalRefused(sysid=1, message="ODOMETRY",
                                      msgid=mavlink2.MAVLINK_MSG_ID_ODOMETRY, result=DENIED)
    assert refusal.logged == (f"vehicle 1: SET_MESSAGE_INTERVAL ODOMETRY "
                              f"({mavlink2.MAVLINK_MSG_ID_ODOMETRY}): DENIED; not asked again")
    assert refusal.details["result"] == DENIED
    req.answered(1, 0.2)
    assert req.refused() == {1: {"ODOMETRY": "DENIED"}}
    assert ask_all(req, 1, 5.0, refuse=set()) == ["GLOBAL_POSITION_INT", "GPS_RAW_INT"]
    assert ask_all(req, 2, 5.0, refuse=set()) == ["GLOBAL_POSITION_INT", "ODOMETRY",
                                                  "GPS_RAW_INT"]  # per vehicle
    req.rebooted(1)
    assert req.refused() == {}
    assert ask_all(req, 1, 9.0, refuse=set()) == ["GLOBAL_POSITION_INT", "ODOMETRY",
                                                  "GPS_RAW_INT"]


def test_a_request_is_due_again_after_rerequest_s():
    req = requester()
    assert req.due(1, 0.0)  # never asked
    req.request(1, 10.0)
    assert not req.due(1, 13.0)
    assert req.due(1, 13.01)


# --- rates set per vehicle (what gcs_alloc.supervisor.rates decides) ----------------------------

def accept_all(req: StreamRequester, sysid: int, ask: IntervalAsk | None, now_s: float,
               refuse: set[str] = frozenset()) -> list[tuple[str, float]]:
    """Answer ``ask`` and every interval after it; (message, Hz) asked, in order."""
    asked = []
    while ask is not None:
        asked.append((ask.message, ask.exchange.messages_to_send()[0].param2))
        answer(ask, DENIED if ask.message in refuse else ACCEPTED, now_s)
        _, ask = req.answered(sysid, now_s)
    return [(m, 1e6 / us) for m, us in asked]


def test_set_rates_asks_only_what_the_vehicle_has_not_accepted_and_never_what_it_refused():
    req = requester()
    _, ask = req.request(1, 0.0)
    assert accept_all(req, 1, ask, 0.0, refuse={"ODOMETRY"}) == [
        ("GLOBAL_POSITION_INT", 4.0), ("ODOMETRY", 2.0), ("GPS_RAW_INT", 1.0)]
    # The accepted rates are not asked again; a refused message is not asked at all.
    assert req.set_rates(1, {"GLOBAL_POSITION_INT": 4.0, "GPS_RAW_INT": 1.0}, 1.0) is None
    assert req.set_rates(1, {"ODOMETRY": 1.0}, 1.0) is None
    ask = req.set_rates(1, {"GLOBAL_POSITION_INT": 1.0, "GPS_RAW_INT": 1.0}, 2.0)
    assert accept_all(req, 1, ask, 2.0) == [("GLOBAL_POSITION_INT", 1.0)]
    assert req.rates_hz(1)["GLOBAL_POSITION_INT"] == 1.0
    assert req.rates_hz(2)["GLOBAL_POSITION_INT"] == 4.0  # per vehicle


def test_set_rates_while_an_exchange_runs_queues_one_ask_per_message_at_its_latest_rate():
    req = requester()
    _, first = req.request(1, 0.0)  # GLOBAL_POSITION_INT at 4 Hz running, two more queued
    assert first is not None and first.message == "GLOBAL_POSITION_INT"
    assert req.set_rates(1, {"GLOBAL_POSITION_INT": 4.0, "ODOMETRY": 1.0}, 0.1) is None
    assert req.set_rates(1, {"ODOMETRY": 0.5}, 0.2) is None
    answer(first, ACCEPTED, 0.3)
    _, ask = req.answered(1, 0.3)
    assert accept_all(req, 1, ask, 0.3) == [("GPS_RAW_INT", 1.0), ("ODOMETRY", 0.5)]


def test_an_unanswered_rate_is_asked_again_and_a_request_asks_the_rates_set():
    req = requester()
    _, ask = req.request(1, 0.0)
    accept_all(req, 1, ask, 0.0)
    ask = req.set_rates(1, {"GLOBAL_POSITION_INT": 1.0}, 1.0)
    assert ask is not None
    assert req.answered(1, 1.6) == (None, None)  # timed out: not accepted
    again = req.set_rates(1, {"GLOBAL_POSITION_INT": 1.0}, 5.0)
    assert accept_all(req, 1, again, 5.0) == [("GLOBAL_POSITION_INT", 1.0)]
    # A new request (a reconnect, a reboot) asks everything again, at the rates set.
    _, ask = req.request(1, 9.0)
    assert accept_all(req, 1, ask, 9.0) == [
        ("GLOBAL_POSITION_INT", 1.0), ("ODOMETRY", 2.0), ("GPS_RAW_INT", 1.0)]
