"""Fuzzing the link decoder (MavlinkLink.feed_datagram / feed_stream) with hypothesis, no sockets.

Inputs: random bytes, valid MAVLink 2 frames (pymavlink's codec) truncated, bit-flipped, wrapped
in junk, and signed frames tampered with. Properties: nothing is raised; garbage is counted; the
decoder never gets stuck (the next intact frame is decoded, in a datagram and on a stream); a
tampered signed frame never passes and never blocks the genuine frames after it. Then the corpus
in ``tests/data/fuzz/link`` is replayed with its expected counts.

Bounded for CI: ``derandomize=True`` (the same examples every run), no example database, fixed
``max_examples``; the whole file takes a few seconds. Packets fed are counted in ``FED``; set
``GCS_FUZZ_COUNTS=path.json`` to have the counts written there (nothing is printed).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from fuzzing import count_reporter, fuzz_settings  # this folder is on sys.path (conftest.py)
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.geo import LocalFrame
from gcs_alloc.links import (
    LinkSigning,
    MavlinkLink,
    OutgoingSigner,
    Received,
    RejectReason,
    SigningKey,
    SigningMode,
    parse_connection_string,
)
from gcs_alloc.telemetry.registry import VehicleRegistry
from gcs_alloc.telemetry.state import RegistryConfig, VehicleKey

CORPUS = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "link"
KEY = SigningKey(bytes(range(7, 39)))
NOW_UNIX_S = 1_765_000_000.0
PEER = ("127.0.0.1", 14540)
HOME = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
LAT_E7, LON_E7 = 473977420, 85455940

FUZZ = fuzz_settings(300)
FED: Counter[str] = Counter()
"""Packets (datagrams or stream chunks) fed to a link, by kind of input."""


_report_counts = count_reporter("link", FED)


# --------------------------------------------------------------------------- frames and links


class Vehicle:
    """Packs messages as system ``sysid`` component 1 (signed with ``key`` when given)."""

    def __init__(self, sysid: int = 1, key: SigningKey | None = None) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        mode = SigningMode.OFF if key is None else SigningMode.REQUIRE
        self._signer = OutgoingSigner(LinkSigning(mode=mode, key=key))
        self.t_ms = 1000

    def pack(self, msg: Any) -> bytes:
        self._signer.prepare(self.mav, unix_time_s=NOW_UNIX_S)
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        return self.pack(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3))

    def position(self, d_lat_e7: int = 0) -> bytes:
        self.t_ms += 200
        return self.pack(mavlink2.MAVLink_global_position_int_message(
            self.t_ms, LAT_E7 + d_lat_e7, LON_E7, 498_000, 10_000, 100, -50, 0, 9000))

    def gps(self) -> bytes:
        return self.pack(mavlink2.MAVLink_gps_raw_int_message(
            self.t_ms * 1000, 3, LAT_E7, LON_E7, 498_000, 80, 120, 0, 0, 12, 0, 1500, 2500))

    def covariance(self) -> bytes:
        cov = [0.0] * 36
        cov[0], cov[7], cov[14] = 4.0, 4.0, 9.0
        return self.pack(mavlink2.MAVLink_global_position_int_cov_message(
            self.t_ms * 1000, 2, LAT_E7, LON_E7, 498_000, 10_000, 1.0, -0.5, 0.0, cov))

    def odometry(self) -> bytes:
        tri = [0.0] * 21
        tri[0], tri[6], tri[11] = 2.0, 2.0, 3.0
        return self.pack(mavlink2.MAVLink_odometry_message(
            self.t_ms * 1000, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
            1.0, 2.0, -10.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, tri, [float("nan")] * 21))


def _frames(v: Vehicle) -> list[bytes]:
    return [v.heartbeat(), v.position(), v.gps(), v.covariance(), v.odometry()]


VALID_FRAMES = _frames(Vehicle(sysid=3))
"""One valid frame of every kind the telemetry uses, for truncation and bit flips."""


class Sink:
    """A link that was never opened, and what it passed on."""

    def __init__(self, signing: LinkSigning | None = None) -> None:
        self.link = MavlinkLink(parse_connection_string("udpin:127.0.0.1:0"), source_system=245,
                                source_component=190, clock=lambda: 0.0, signing=signing,
                                wall_clock=lambda: NOW_UNIX_S)
        self.got: list[Received] = []
        self.link.add_callback(self.got.append)

    def datagram(self, data: bytes, kind: str) -> None:
        FED[kind] += 1
        self.link.feed_datagram(data, PEER)

    def stream(self, data: bytes, kind: str) -> None:
        FED[kind] += 1
        self.link.feed_stream(data, PEER)

    def types(self) -> list[str]:
        return [r.msg.get_type() for r in self.got]

    def take(self) -> list[Any]:
        got, self.got[:] = list(self.got), []
        return [r.msg for r in got]


def _same_frame(msg: Any, frame: bytes) -> bool:
    return bytes(msg.get_msgbuf()) == frame


# --------------------------------------------------------------------------- strategies

junk = st.binary(min_size=1, max_size=300)
# Junk rich in start markers: the hard case for resynchronisation.
marker_junk = st.lists(
    st.sampled_from([0xFD, 0xFE, 0x00, 0x01, 0xFF, 0x1C, 0x21]) | st.integers(0, 255),
    min_size=1, max_size=120,
).map(bytes)
frame_index = st.integers(0, len(VALID_FRAMES) - 1)


@st.composite
def truncated(draw: st.DrawFn) -> bytes:
    frame = VALID_FRAMES[draw(frame_index)]
    return frame[: draw(st.integers(1, len(frame) - 1))]


@st.composite
def bit_flipped(draw: st.DrawFn) -> bytes:
    frame = bytearray(VALID_FRAMES[draw(frame_index)])
    bits = draw(st.sets(st.integers(0, 8 * len(frame) - 1), min_size=1, max_size=3))
    for bit in bits:
        frame[bit // 8] ^= 1 << (bit % 8)
    return bytes(frame)


def _payload(frame: bytes) -> bytes:
    """The payload bytes of a MAVLink 2 frame (pymavlink's get_payload() is off by 4 for v2)."""
    return frame[10:10 + frame[1]]


damaged = st.one_of(junk, marker_junk, truncated(), bit_flipped())


# --------------------------------------------------------------------------- datagrams


@FUZZ
@given(junk)
def test_random_datagrams_raise_nothing_and_the_next_frame_decodes(data: bytes) -> None:
    sink = Sink()
    sink.datagram(data, "random_datagram")
    stats = sink.link.stats
    assert stats.bad_packets + stats.unknown_messages + stats.messages_received >= 1
    sink.take()
    good = Vehicle().position()
    sink.datagram(good, "good_datagram")
    [msg] = sink.take()
    assert _same_frame(msg, good)


@FUZZ
@given(st.lists(damaged, min_size=1, max_size=6))
def test_damage_then_a_good_frame_in_one_datagram_still_gives_the_good_frame(
    parts: list[bytes],
) -> None:
    # pymavlink's own parser loses the good frame here about half the time (a junk start
    # marker's claimed length swallows it); the link's scanner must not.
    sink = Sink()
    good = Vehicle(sysid=9).position()
    sink.datagram(b"".join(parts) + good, "junk_then_good_datagram")
    msgs = sink.take()
    assert msgs and _same_frame(msgs[-1], good)
    assert sink.link.stats.bad_packets + sink.link.stats.unknown_messages >= 1


@FUZZ
@given(truncated())
def test_a_truncated_frame_is_counted_and_never_passed_on(data: bytes) -> None:
    sink = Sink()
    sink.datagram(data, "truncated_datagram")
    assert sink.types() == []
    assert sink.link.stats.bad_packets == 1  # one bad stretch, however it was cut


@FUZZ
@given(bit_flipped())
def test_a_bit_flipped_frame_never_passes_with_changed_content(data: bytes) -> None:
    sink = Sink()
    sink.datagram(data, "bit_flipped_datagram")
    for msg in sink.take():
        # Only a flip that leaves the frame's checked bytes intact may pass (e.g. the SIGNED
        # flag of an unsigned frame followed by enough bytes); its payload is the original.
        got = bytes(msg.get_msgbuf())
        assert any(_payload(got) == _payload(f) and got[7:10] == f[7:10] for f in VALID_FRAMES), \
            f"a corrupted frame passed as {msg}"


# --------------------------------------------------------------------------- the stream (TCP)


@FUZZ
@given(st.lists(damaged, min_size=1, max_size=5), st.integers(1, 64))
def test_the_stream_parser_is_never_stuck(parts: list[bytes], chunk: int) -> None:
    sink = Sink()
    v = Vehicle(sysid=4)
    # More good bytes than the longest frame, so that a junk header's claimed length ends
    # inside them (and is found out) rather than after them.
    goods = [v.position() for _ in range(8)]
    data = b"".join(parts) + b"".join(goods)
    for i in range(0, len(data), chunk):
        sink.stream(data[i:i + chunk], "stream_chunk")
    msgs = sink.take()
    decoded = [m for m in msgs if bytes(m.get_msgbuf()) in goods]
    # Every good frame but possibly the first (a damaged frame whose SIGNED flag was flipped
    # can take 13 of its bytes as a "signature") is decoded.
    assert len(decoded) >= len(goods) - 1
    assert _same_frame(decoded[-1], goods[-1])
    # Nothing but one partial frame is ever kept.
    assert sink.link._decoder.pending_bytes == 0


@FUZZ
@given(st.binary(min_size=0, max_size=2000))
def test_the_stream_never_keeps_more_than_one_frame_of_bytes(data: bytes) -> None:
    sink = Sink()
    sink.stream(data, "stream_random")
    assert sink.link._decoder.pending_bytes <= 280  # the longest MAVLink 2 frame, signed


# --------------------------------------------------------------------------- signing


@FUZZ
@given(st.lists(st.one_of(damaged, st.just(b"replay")), min_size=1, max_size=6))
def test_tampered_signed_frames_never_pass_nor_block_the_genuine_ones(parts: list[bytes]) -> None:
    signing = LinkSigning(mode=SigningMode.REQUIRE, key=KEY)
    sink = Sink(signing)
    v = Vehicle(sysid=2, key=KEY)
    first = v.position()
    sink.datagram(first, "signed_good")
    assert len(sink.take()) == 1
    intruder = Vehicle(sysid=2)  # no key
    for part in parts:
        if part == b"replay":
            sink.datagram(first, "signed_replay")
            continue
        # A signed frame with bits flipped, and the same junk as an unsigned sender would send.
        frame = bytearray(v.position())
        frame[len(part) % len(frame)] ^= 1 + part[0] % 255
        sink.datagram(bytes(frame), "signed_tampered")
        sink.datagram(intruder.position() + part, "unsigned_intruder")
    assert sink.take() == []
    good = v.position()
    sink.datagram(good, "signed_good")
    [msg] = sink.take()
    assert _same_frame(msg, good)
    rejected = sink.link.stats.rejected
    if any(p != b"replay" for p in parts):
        assert rejected[RejectReason.UNSIGNED] >= 1
    if b"replay" in parts:
        assert rejected[RejectReason.REPLAY] >= 1


# --------------------------------------------------------------------------- link + registry


@FUZZ
@given(st.lists(st.one_of(damaged, st.just(b"good")), min_size=1, max_size=20))
def test_through_link_and_registry_the_vehicle_keeps_its_good_state(parts: list[bytes]) -> None:
    sink = Sink()
    reg = VehicleRegistry(RegistryConfig(), HOME)
    v = Vehicle(sysid=1)
    now = [0.0]

    def feed(data: bytes, kind: str) -> None:
        sink.datagram(data, kind)
        for msg in sink.take():
            now[0] += 0.01
            reg.ingest(msg, now[0])

    for frame in _frames(v):
        feed(frame, "registry_good")
    good_frames = 0
    for part in parts:
        if part == b"good":
            feed(v.position(), "registry_good")
            good_frames += 1
        else:
            feed(part, "registry_damaged")
    state = reg.state(VehicleKey(1, 1), now[0])
    assert state is not None
    assert state.time_boot_ms == v.t_ms  # the last good fix, never a damaged one
    assert abs(state.lat_deg - LAT_E7 / 1e7) < 1e-9


# --------------------------------------------------------------------------- the corpus


def _corpus_cases() -> list[Path]:
    return sorted(CORPUS.glob("*.hex"))


def _read_case(path: Path) -> tuple[dict[str, int], list[bytes]]:
    expect: dict[str, int] = {}
    datagrams: list[bytes] = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("# expect:"):
            for item in line.removeprefix("# expect:").split():
                k, v = item.split("=")
                expect[k] = int(v)
        elif line and not line.startswith("#"):
            datagrams.append(bytes.fromhex(line))
    return expect, datagrams


def test_the_corpus_is_there() -> None:
    assert len(_corpus_cases()) >= 8


@pytest.mark.parametrize("path", _corpus_cases(), ids=lambda p: p.stem)
def test_corpus_replay(path: Path) -> None:
    expect, datagrams = _read_case(path)
    assert datagrams and "messages" in expect, f"{path.name}: no datagrams or no '# expect:' line"
    sink = Sink()
    for d in datagrams:
        sink.datagram(d, "corpus_datagram")
    s = sink.link.stats
    got = {"messages": s.messages_received, "bad_packets": s.bad_packets,
           "unknown": s.unknown_messages, "rejected": s.messages_rejected}
    assert {k: got[k] for k in expect} == expect
    # The same bytes as one TCP stream, cut in 7-byte chunks: nothing raised, and no more
    # messages than the datagrams gave (a stream cannot resync better than datagram borders).
    stream = Sink()
    data = b"".join(datagrams)
    for i in range(0, len(data), 7):
        stream.stream(data[i:i + 7], "corpus_stream_chunk")
    assert stream.link.stats.messages_received <= expect["messages"] + 1
    v = Vehicle()
    goods = [v.heartbeat() for _ in range(16)]  # > 280 bytes: any pending junk header is undone
    for good in goods:
        stream.stream(good, "corpus_stream_chunk")
    assert _same_frame(stream.got[-1].msg, goods[-1])
