"""Fuzzing the mission protocol under a faulty radio, sans-I/O: our MissionClient against the mock
vehicle's MissionServer (sitl_mock, written independently), no sockets, no clock.

Hypothesis picks, for every message in either direction, whether it is lost, delivered twice,
and how late (up to 0.7 s: jitter and reordering). Time advances from deadline to deadline, so
one example is a whole upload in microseconds. Properties:

* the upload always ends (a terminal event, within a bounded simulated time), never hangs;
* ``UploadSucceeded`` means the vehicle really stores exactly our items;
* a failure says what it knows: if the vehicle ended up storing our mission although the client
  failed, ``maybe_accepted`` is set (the daemon then reads back instead of uploading again);
* ``retries`` is 0 on a clean link.

Bounded and reproducible as the other fuzzers (derandomize, no database, max_examples).
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter
from typing import Any

import pytest
from fuzzing import count_reporter, fuzz_settings  # this folder is on sys.path (conftest.py)
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.mission.client import (
    MissionClient,
    MissionProtocolConfig,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.items import MavCmd, MavFrame, MissionItem
from sitl_mock.constants import Flavour
from sitl_mock.mission import MissionItem as MockItem
from sitl_mock.mission import MissionServer

FUZZ = fuzz_settings(200)
FED: Counter[str] = Counter()
GIVE_UP_S = 600.0  # simulated seconds: far beyond any sane retry budget


_report_counts = count_reporter("mission", FED)


class Codec:
    def __init__(self, sysid: int, compid: int) -> None:
        self.tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink2.MAVLink(None)

    def __call__(self, msg: Any) -> Any:
        [out] = self.rx.parse_buffer(msg.pack(self.tx))
        return out


def mission(n: int) -> list[MissionItem]:
    return [MissionItem(seq=k, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT, command=MavCmd.NAV_WAYPOINT,
                        x=473977420 + 100 * k, y=85455940 - 50 * k, z=10.0 + k, current=k == 0)
            for k in range(n)]


def home() -> MockItem:
    return MockItem(seq=0, frame=0, command=16, x_int=473977420, y_int=85455940, z=488.0)


class Radio:
    """Both directions; each message's fate comes from ``fates`` (cycled): (lost, twice, delay)."""

    def __init__(self, fates: list[tuple[bool, bool, float]]) -> None:
        self._fates = itertools.cycle(fates) if fates else itertools.repeat((False, False, 0.0))
        self._queue: list[tuple[float, int, str, Any]] = []
        self._order = itertools.count()
        self.lost = 0
        self.doubled = 0

    def send(self, to: str, msg: Any, now_s: float) -> None:
        lost, twice, delay = next(self._fates)
        FED["messages"] += 1
        if lost:
            self.lost += 1
            return
        copies = 2 if twice else 1
        self.doubled += copies - 1
        for c in range(copies):
            heapq.heappush(self._queue, (now_s + delay + 0.05 * c, next(self._order), to, msg))

    def next_time(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def due(self, now_s: float) -> list[tuple[str, Any]]:
        out = []
        while self._queue and self._queue[0][0] <= now_s:
            _, _, to, msg = heapq.heappop(self._queue)
            out.append((to, msg))
        return out


def run_upload(items: list[MissionItem], fates: list[tuple[bool, bool, float]],
               flavour: Flavour) -> tuple[Any, MissionServer, Radio, float]:
    vehicle = MissionServer(system_id=1, flavour=flavour, home_item=home, item_timeout_s=0.25,
                            retries=5)
    client = MissionClient(own_system=245, own_component=190, target_system=1,
                           target_component=1, mission_type=0,
                           config=MissionProtocolConfig(timeout_s=1.5, item_timeout_s=0.5))
    to_vehicle, to_gcs = Codec(245, 190), Codec(1, 1)
    radio = Radio(fates)
    now = 0.0
    client.start_upload(items, now)
    while now < GIVE_UP_S:
        for msg in client.messages_to_send():
            radio.send("vehicle", to_vehicle(msg), now)
        for msg in vehicle.messages_to_send():
            radio.send("gcs", to_gcs(msg), now)
        event = client.next_event()
        if event is not None:
            return event, vehicle, radio, now
        times = [t for t in (client.next_deadline(), vehicle.next_deadline(), radio.next_time())
                 if t is not None]
        assert times, "both sides idle and nothing in flight, but no event"
        now = max(now, min(times))
        for to, msg in radio.due(now):
            (vehicle if to == "vehicle" else client).receive_message(msg, now)
        client.handle_timer(now)
        vehicle.handle_timer(now)
    raise AssertionError(f"no terminal event after {GIVE_UP_S} simulated seconds")


def stores(vehicle: MissionServer, items: list[MissionItem], flavour: Flavour) -> bool:
    stored = [vehicle.stored_item(k) for k in range(vehicle.stored_count)]
    if len(stored) != len(items):
        return False
    start = 1 if flavour is Flavour.ARDUPILOT else 0  # seq 0 is home there
    return all(s.x_int == i.x and s.y_int == i.y and s.command == int(i.command)
               for s, i in zip(stored[start:], items[start:], strict=True))


lossy = st.lists(st.tuples(st.sampled_from([False] * 4 + [True]),  # ~20% lost
                           st.sampled_from([False] * 9 + [True]),  # ~10% twice
                           st.floats(0.0, 0.7)),
                 min_size=1, max_size=60)


@FUZZ
@given(st.integers(1, 12), lossy, st.sampled_from([Flavour.PX4, Flavour.ARDUPILOT]))
def test_an_upload_over_a_faulty_radio_always_ends_and_tells_the_truth(
    n: int, fates: list[tuple[bool, bool, float]], flavour: Flavour
) -> None:
    items = mission(n)
    event, vehicle, _radio, _t_end = run_upload(items, fates, flavour)
    FED["uploads"] += 1
    assert isinstance(event, UploadSucceeded | TransferFailed), event
    if isinstance(event, UploadSucceeded):
        assert stores(vehicle, items, flavour), "UploadSucceeded but the vehicle lacks the items"
        FED["succeeded"] += 1
    else:
        FED[f"failed_{event.reason.value}"] += 1
        if stores(vehicle, items, flavour) and vehicle.uploads_accepted:
            assert event.maybe_accepted, f"vehicle holds the mission, client says {event}"


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_a_clean_radio_needs_no_retry(flavour: Flavour) -> None:
    items = mission(5)
    event, vehicle, _, _ = run_upload(items, [], flavour)
    assert isinstance(event, UploadSucceeded) and event.retries == 0
    assert stores(vehicle, items, flavour)
