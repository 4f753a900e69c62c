"""Seeded link impairments (sans-I/O): each fault does what it says, and replays from its seed."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import LinkFaults, SilenceWindow
from sitl_mock.faults import FaultyLink


def link(seed: int = 0, **kw: float) -> FaultyLink:
    return FaultyLink(LinkFaults(**kw), np.random.default_rng(seed))


def packets(n: int) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return [mavlink2.MAVLink_heartbeat_message(2, 12, 0, i, 3, 3).pack(mav) for i in range(n)]


def push_all(l: FaultyLink, data: list[bytes], dt_s: float = 0.01) -> list[tuple[float, bytes]]:
    """Submit one packet every dt_s and collect (delivery time, packet)."""
    out: list[tuple[float, bytes]] = []
    for i, p in enumerate(data):
        t = round(i * dt_s, 9)
        l.submit(p, t)
        out += [(t, q) for q in l.due(t)]
    while (d := l.next_deadline()) is not None:
        out += [(d, q) for q in l.due(d)]
    return out


def test_clean_link_passes_everything_in_order_at_once():
    data = packets(50)
    got = push_all(link(), data)
    assert [p for _, p in got] == data


def test_loss_drops_about_the_given_fraction():
    data = packets(4000)
    got = push_all(link(loss_probability=0.3), data)
    assert len(got) / len(data) == pytest.approx(0.7, abs=0.03)


def test_latency_and_jitter_bound_the_delay():
    l = link(latency_s=0.2, jitter_s=0.1)
    delays = []
    for i, p in enumerate(packets(500)):
        t = i * 1.0
        l.submit(p, t)
        d = l.next_deadline()
        assert d is not None
        delays.append(d - t)
        assert l.due(d) == [p]
    assert min(delays) >= 0.2 and max(delays) <= 0.3
    assert max(delays) - min(delays) > 0.09  # jitter is used


def test_duplication_delivers_copies():
    data = packets(2000)
    got = push_all(link(duplicate_probability=0.25), data)
    assert len(got) / len(data) == pytest.approx(1.25, abs=0.04)


def test_reordering_lets_later_packets_overtake():
    data = packets(500)
    got = [p for _, p in push_all(link(reorder_probability=0.2, reorder_delay_s=0.05), data)]
    assert sorted(got, key=data.index) == data  # nothing lost
    assert got != data
    inversions = sum(1 for a, b in itertools.pairwise(got) if data.index(a) > data.index(b))
    assert inversions > 50


def test_corruption_is_caught_by_the_mavlink_crc():
    data = packets(500)
    l = link(corrupt_probability=0.5)
    got = [p for _, p in push_all(l, data)]
    assert l.corrupted > 200
    good = 0
    for p in got:
        # A fresh parser per datagram: with one stream parser, a corrupted length byte can
        # also swallow the next datagram (as it would in a real GCS's parser).
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        msgs = parser.parse_buffer(p) or []
        good += sum(1 for m in msgs if m.get_type() == "HEARTBEAT")
    assert good == 500 - l.corrupted  # the X.25 CRC catches every single-byte error


def test_silence_windows_drop_everything_inside_them():
    l = FaultyLink(LinkFaults(silences=(SilenceWindow(start_s=1.0, end_s=2.0),
                                        SilenceWindow(start_s=3.0))), np.random.default_rng(0))
    got = push_all(l, packets(400), dt_s=0.01)  # t = 0 .. 4 s
    times = [t for t, _ in got]
    assert not any(1.0 <= t < 2.0 for t in times)
    assert not any(t >= 3.0 for t in times)
    assert sum(1 for t in times if t < 1.0) == 100
    assert sum(1 for t in times if 2.0 <= t < 3.0) == 100


def test_faults_replay_from_their_seed():
    kw = {"loss_probability": 0.2, "jitter_s": 0.05, "duplicate_probability": 0.1,
              "reorder_probability": 0.1, "corrupt_probability": 0.1}
    a = push_all(link(7, **kw), packets(300))
    b = push_all(link(7, **kw), packets(300))
    c = push_all(link(8, **kw), packets(300))
    assert a == b
    assert a != c


@pytest.mark.parametrize("kw", [{"loss_probability": 1.5}, {"latency_s": -1.0},
                                {"corrupt_probability": -0.1}])
def test_invalid_faults_are_refused_with_the_key(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        LinkFaults(**kw)
