"""HoldBook: manual-mode holds with their debounce, refusal holds with their end, releases.

A hand-advanced clock; HEARTBEAT fields are pymavlink's own wire values (ArduCopter's custom
modes), not the project's enums.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.supervisor.holds import HoldBook, HoldEnded, HoldReason, HoldStarted
from gcs_alloc.supervisor.policy import HoldPolicy

ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
CUSTOM = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
STABILIZE, AUTO, LOITER = 0, 3, 5


def beat(book: HoldBook, sysid: int, custom_mode: int, now_s: float, armed: bool = True) -> None:
    book.heartbeat(sysid, autopilot=ARDUPILOT, base_mode=CUSTOM | (ARMED if armed else 0),
                   custom_mode=custom_mode, now_s=now_s)


def test_a_manual_mode_holds_after_its_debounce_and_ends_back_in_an_automatic_mode() -> None:
    book = HoldBook(HoldPolicy(manual_debounce_s=1.5))
    beat(book, 1, STABILIZE, 0.0)
    assert book.update(1.0) == []
    assert not book.held(1)
    beat(book, 1, STABILIZE, 1.4)  # the same mode goes on: the debounce counts from 0.0
    [started] = book.update(1.5)
    assert isinstance(started, HoldStarted)
    assert (started.sysid, started.hold.reason, started.hold.detail, started.hold.since_s) == \
        (1, HoldReason.MANUAL_MODE, "STABILIZE armed", 1.5)
    assert started.told == "gcs-alloc: veh 1 held (manual mode): STABILIZE armed"
    assert book.held(1) and book.reasons(1) == [HoldReason.MANUAL_MODE]
    assert book.update(2.0) == []  # held once, not again
    beat(book, 1, AUTO, 3.0)
    [ended] = book.update(3.0)
    assert ended == HoldEnded(sysid=1, reason=HoldReason.MANUAL_MODE, why="in AUTO")
    assert ended.told == "gcs-alloc: veh 1 back (manual mode over): in AUTO"
    assert not book.held(1) and book.holds() == {}


def test_a_mode_passing_through_manual_holds_nothing() -> None:
    book = HoldBook(HoldPolicy(manual_debounce_s=1.5))
    beat(book, 1, LOITER, 0.0)
    beat(book, 1, AUTO, 1.0)
    beat(book, 1, LOITER, 2.0)  # a new manual spell: its debounce starts again
    assert book.update(3.0) == []
    assert [c.hold.reason for c in book.update(3.5) if isinstance(c, HoldStarted)] == \
        [HoldReason.MANUAL_MODE]


def test_disarmed_in_a_manual_mode_holds_only_when_the_policy_says_so() -> None:
    book = HoldBook(HoldPolicy())
    beat(book, 1, STABILIZE, 0.0, armed=False)
    assert book.update(10.0) == []
    assert book.mode(1) is not None and not book.mode(1).armed
    strict = HoldBook(HoldPolicy(manual_when_disarmed=True))
    beat(strict, 1, STABILIZE, 0.0, armed=False)
    [started] = strict.update(10.0)
    assert isinstance(started, HoldStarted) and started.hold.detail == "STABILIZE"


def test_manual_holds_switched_off_start_nothing() -> None:
    book = HoldBook(HoldPolicy(manual_modes=False))
    beat(book, 1, STABILIZE, 0.0)
    assert book.update(10.0) == []
    assert not book.held(1)


def test_a_refusal_ends_at_its_time_and_says_what_still_holds_the_vehicle() -> None:
    book = HoldBook(HoldPolicy())
    first = book.hold(2, HoldReason.UPLOAD_FAILED, "refused: DENIED", 0.0, until_s=60.0)
    assert first is not None and first.told == \
        "gcs-alloc: veh 2 held (upload failed): refused: DENIED"
    assert book.hold(2, HoldReason.UPLOAD_FAILED, "again", 1.0) is None  # one per reason
    assert book.hold(2, HoldReason.MISSION_CHANGED, "not ours", 2.0) is not None
    assert book.update(59.9) == []
    [ended] = book.update(60.0)
    assert ended == HoldEnded(sysid=2, reason=HoldReason.UPLOAD_FAILED,
                              why="hold time over, trying again",
                              still=(HoldReason.MISSION_CHANGED,))
    assert ended.told == ("gcs-alloc: veh 2 still held (mission changed); upload failed over: "
                          "hold time over, trying again")
    assert book.reasons(2) == [HoldReason.MISSION_CHANGED]  # ends only on release
    assert book.update(1e6) == []


def test_a_release_ends_every_hold_and_the_mode_it_is_in_holds_it_no_more() -> None:
    book = HoldBook(HoldPolicy(manual_debounce_s=1.0))
    assert book.release(1) == ()  # not held: nothing changes
    beat(book, 1, STABILIZE, 0.0)
    book.update(1.0)
    book.hold(1, HoldReason.MISSION_CHANGED, "not ours", 1.0)
    assert book.release(1) == (HoldReason.MANUAL_MODE, HoldReason.MISSION_CHANGED)
    assert not book.held(1)
    beat(book, 1, STABILIZE, 2.0)
    assert book.update(10.0) == []  # still the mode it was released in
    beat(book, 1, LOITER, 11.0)  # another manual mode holds again (manual since 2.0)
    [started] = book.update(11.0)
    assert isinstance(started, HoldStarted) and started.hold.detail == "LOITER armed"
