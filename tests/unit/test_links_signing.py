"""MAVLink 2 signing and the allowlist, without sockets: frames signed by one pymavlink MAVLink
object are parsed and fed to the filter (or to a link that was never opened)."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError
from gcs_alloc.links import (
    IncomingFilter,
    LinkSigning,
    MavlinkLink,
    OutgoingSigner,
    RejectReason,
    SigningKey,
    SigningMode,
    load_key_file,
    parse_connection_string,
    parse_key,
)
from gcs_alloc.links.signing import SIGNING_EPOCH_UNIX_S, TICKS_PER_S, signing_timestamp

KEY = SigningKey(bytes(range(1, 33)))
OTHER_KEY = SigningKey(bytes(range(101, 133)))
NOW_UNIX_S = 1_765_000_000.0  # December 2025


def _heartbeat() -> Any:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, mavlink2.MAV_STATE_STANDBY, 3
    )


class Sender:
    """A vehicle-side encoder that signs with ``key`` (None: unsigned)."""

    def __init__(self, key: SigningKey | None, *, sysid: int = 1, compid: int = 1,
                 link_id: int = 0) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        mode = SigningMode.OFF if key is None else SigningMode.REQUIRE
        self.signer = OutgoingSigner(LinkSigning(mode=mode, key=key, link_id=link_id))

    def frame(self, msg: Any | None = None, *, unix_time_s: float = NOW_UNIX_S) -> bytes:
        self.signer.prepare(self.mav, unix_time_s=unix_time_s)
        data = (msg if msg is not None else _heartbeat()).pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(data)


def _parse(frame: bytes) -> Any:
    [msg] = mavlink2.MAVLink(None).parse_buffer(frame)
    assert msg.get_type() != "BAD_DATA"
    return msg


def _filter(mode: SigningMode = SigningMode.REQUIRE, key: SigningKey | None = KEY,
            allowed: set[int] | None = None) -> IncomingFilter:
    return IncomingFilter(
        signing=LinkSigning(mode=mode, key=key),
        allowed_system_ids=None if allowed is None else frozenset(allowed),
    )


def _check(flt: IncomingFilter, frame: bytes,
           unix_time_s: float = NOW_UNIX_S) -> RejectReason | None:
    return flt.check(_parse(frame), unix_time_s=unix_time_s)


# --------------------------------------------------------------------------- accepted / rejected


def test_correctly_signed_frames_are_accepted() -> None:
    flt, tx = _filter(), Sender(KEY)
    assert [_check(flt, tx.frame()) for _ in range(5)] == [None] * 5
    assert flt.streams == 1


def test_our_signatures_verify_with_pymavlinks_own_check() -> None:
    # Oracle: pymavlink's decoder with the key set raises on a bad signature.
    frame = Sender(KEY).frame()
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY.secret
    [msg] = rx.parse_buffer(frame)
    assert msg.get_signed() and rx.signing.goodsig_count == 1
    rx_wrong = mavlink2.MAVLink(None)
    rx_wrong.signing.secret_key = OTHER_KEY.secret
    with pytest.raises(mavlink2.MAVError, match="signature"):
        rx_wrong.parse_buffer(frame)


def test_unsigned_frames_are_rejected_when_required() -> None:
    flt = _filter()
    assert _check(flt, Sender(None).frame()) is RejectReason.UNSIGNED
    mav1 = _heartbeat().pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1),
                             force_mavlink1=True)
    assert _check(flt, bytes(mav1)) is RejectReason.UNSIGNED  # MAVLink 1 cannot be signed


def test_accept_unsigned_passes_unsigned_and_counts_it_but_still_checks_signatures() -> None:
    flt = _filter(SigningMode.ACCEPT_UNSIGNED)
    assert _check(flt, Sender(None).frame()) is None
    assert flt.unsigned_accepted == 1
    assert _check(flt, Sender(OTHER_KEY).frame()) is RejectReason.BAD_SIGNATURE
    signed = Sender(KEY).frame()
    assert _check(flt, signed) is None
    assert _check(flt, signed) is RejectReason.REPLAY
    assert flt.unsigned_accepted == 1


def test_wrong_key_is_rejected() -> None:
    assert _check(_filter(), Sender(OTHER_KEY).frame()) is RejectReason.BAD_SIGNATURE


def test_editing_the_trailer_breaks_the_signature() -> None:
    # The CRC does not cover link id and timestamp: bumping the timestamp to dodge the replay
    # check must be caught by the signature.
    flt, frame = _filter(), bytearray(Sender(KEY).frame())
    assert _check(flt, bytes(frame)) is None
    frame[-12] = (frame[-12] + 1) % 256
    assert _check(flt, bytes(frame)) is RejectReason.BAD_SIGNATURE


def test_replayed_and_older_frames_are_rejected_newer_accepted() -> None:
    flt, tx = _filter(), Sender(KEY)
    old = tx.frame()
    current = tx.frame()
    assert _check(flt, current) is None
    assert _check(flt, current) is RejectReason.REPLAY  # the same frame again (or a duplicate)
    assert _check(flt, old) is RejectReason.REPLAY  # older timestamp (or reordered)
    assert _check(flt, tx.frame()) is None


def test_streams_are_per_link_system_and_component() -> None:
    flt = _filter()
    frames = [Sender(KEY, sysid=s, compid=c, link_id=link).frame()
              for s, c, link in [(1, 1, 0), (2, 1, 0), (1, 2, 0), (1, 1, 7)]]
    # Same wall clock, so the same timestamps: each is a stream of its own.
    assert [_check(flt, f) for f in frames] == [None] * 4
    assert flt.streams == 4


def test_a_forged_frame_does_not_poison_the_stream() -> None:
    # pymavlink's check_signature records the timestamp before checking the signature; a forged
    # frame from the far future would then make the genuine stream look replayed.
    flt, good, forger = _filter(), Sender(KEY), Sender(OTHER_KEY)
    assert _check(flt, good.frame()) is None
    forged = forger.frame(unix_time_s=NOW_UNIX_S + 10 * 365 * 86400)
    assert _check(flt, forged) is RejectReason.BAD_SIGNATURE
    assert _check(flt, good.frame()) is None


def test_new_stream_more_than_a_minute_behind_is_stale() -> None:
    flt = _filter()
    late = Sender(KEY, sysid=1).frame(unix_time_s=NOW_UNIX_S - 61)
    assert _check(flt, late) is RejectReason.STALE_STREAM
    ok = Sender(KEY, sysid=2).frame(unix_time_s=NOW_UNIX_S - 59)
    assert _check(flt, ok) is None
    # Once a stream is known, only monotonicity matters (the vehicle's clock may lag ours).
    assert _check(flt, Sender(KEY, sysid=2).frame(unix_time_s=NOW_UNIX_S - 58),
                  unix_time_s=NOW_UNIX_S + 3600) is None


def test_allowlist_drops_other_system_ids_even_when_signed() -> None:
    flt = _filter(allowed={1, 2})
    assert _check(flt, Sender(KEY, sysid=2).frame()) is None
    assert _check(flt, Sender(KEY, sysid=3).frame()) is RejectReason.NOT_ALLOWED
    off = _filter(SigningMode.OFF, key=None, allowed={1})
    assert _check(off, Sender(None, sysid=9).frame()) is RejectReason.NOT_ALLOWED
    assert _check(off, Sender(None, sysid=1).frame()) is None
    assert _check(_filter(SigningMode.OFF, key=None), Sender(None, sysid=200).frame()) is None


def test_setup_signing_is_never_passed_on() -> None:
    msg = mavlink2.MAVLink_setup_signing_message(245, 190, list(KEY.secret), 1)
    for flt in (_filter(), _filter(SigningMode.OFF, key=None)):
        assert _check(flt, Sender(KEY).frame(msg)) is RejectReason.SETUP_SIGNING


# --------------------------------------------------------------------------- outgoing timestamps


def test_signing_timestamp_units_and_epoch() -> None:
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S) == 0
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000
    assert signing_timestamp(0.0) == 0  # before 2015: clamped, never negative
    assert TICKS_PER_S == 100_000


def _timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def test_outgoing_timestamps_follow_the_clock_and_strictly_increase() -> None:
    tx = Sender(KEY)
    t0 = _timestamp(tx.frame(unix_time_s=NOW_UNIX_S))
    assert t0 == signing_timestamp(NOW_UNIX_S)
    t1 = _timestamp(tx.frame(unix_time_s=NOW_UNIX_S))  # same clock reading: +1
    t2 = _timestamp(tx.frame(unix_time_s=NOW_UNIX_S - 100))  # the clock stepped back
    t3 = _timestamp(tx.frame(unix_time_s=NOW_UNIX_S + 10))  # and forward
    assert t0 < t1 < t2 < t3
    assert t3 == signing_timestamp(NOW_UNIX_S + 10)


def test_off_mode_sends_unsigned() -> None:
    frame = Sender(None).frame()
    assert frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED == 0
    assert len(frame) == 12 + 9  # header 10 + heartbeat payload 9 + CRC 2, no trailer
    assert Sender(KEY).frame()[2] & mavlink2.MAVLINK_IFLAG_SIGNED


# --------------------------------------------------------------------------- keys


def test_key_file_formats(tmp_path: Path) -> None:
    secret = bytes(range(1, 33))
    raw = tmp_path / "raw.key"
    raw.write_bytes(secret)
    hexed = tmp_path / "hex.key"
    hexed.write_text(secret.hex().upper() + "\n")
    prefixed = tmp_path / "prefixed.key"
    prefixed.write_text("0x" + secret.hex())
    for path in (raw, hexed, prefixed):
        assert load_key_file(path) == KEY


@pytest.mark.parametrize(
    ("contents", "problem"),
    [
        (b"", "32 raw bytes or 64 hex digits, got 0 bytes"),
        (b"ab" * 31, "got 62 bytes"),
        (b"zz" * 32, "not all are hex digits"),
        (bytes([0xFF]) * 40, "not text"),
    ],
)
def test_malformed_key_files_are_clear_errors(tmp_path: Path, contents: bytes,
                                              problem: str) -> None:
    path = tmp_path / "bad.key"
    path.write_bytes(contents)
    with pytest.raises(InputError, match=problem) as info:
        load_key_file(path)
    assert str(path) in str(info.value)


def test_missing_key_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        load_key_file(tmp_path / "absent.key")
    with pytest.raises(InputError, match="directory"):
        load_key_file(tmp_path)


def test_the_key_never_shows_in_repr_or_errors(tmp_path: Path) -> None:
    secret = os.urandom(32)
    key = parse_key(secret.hex().encode(), source="k")
    for text in (repr(key), str(key), repr(LinkSigning(mode=SigningMode.REQUIRE, key=key))):
        assert secret.hex() not in text and secret.hex().upper() not in text
        assert "fingerprint" in text
    bad = tmp_path / "bad.key"
    bad.write_text(secret.hex()[:-1] + "g")
    with pytest.raises(InputError) as info:
        load_key_file(bad)
    assert secret.hex()[:16] not in str(info.value)


def test_signing_needs_a_key_and_a_valid_link_id() -> None:
    with pytest.raises(InputError, match="needs a key"):
        LinkSigning(mode=SigningMode.REQUIRE)
    with pytest.raises(InputError, match="link_id"):
        LinkSigning(mode=SigningMode.REQUIRE, key=KEY, link_id=256)
    with pytest.raises(InputError, match="32 bytes"):
        SigningKey(b"short")


# --------------------------------------------------------------------------- inside the link


def test_link_counts_rejections_by_reason_and_learns_peers_only_from_accepted() -> None:
    # The link is never opened: its datagram path is driven by hand (no socket).
    link = MavlinkLink(
        parse_connection_string("udpin:127.0.0.1:0"),
        source_system=246,
        source_component=190,
        signing=LinkSigning(mode=SigningMode.REQUIRE, key=KEY),
        allowed_system_ids={1, 2},
        wall_clock=lambda: NOW_UNIX_S,
    )
    queue: asyncio.Queue[Any] = link.subscribe()
    attacker, vehicle = ("10.0.0.66", 4242), ("10.0.0.1", 14540)
    link._on_datagram(Sender(None, sysid=1).frame(), attacker)
    link._on_datagram(Sender(OTHER_KEY, sysid=1).frame(), attacker)
    link._on_datagram(Sender(KEY, sysid=5).frame(), attacker)
    assert link.peer is None and queue.empty()  # spoofed packets do not redirect our traffic
    good = Sender(KEY, sysid=1)
    first = good.frame()
    link._on_datagram(first, vehicle)
    link._on_datagram(first, attacker)  # replayed from elsewhere
    link._on_datagram(good.frame(), vehicle)
    assert dict(link.stats.rejected) == {
        RejectReason.UNSIGNED: 1,
        RejectReason.BAD_SIGNATURE: 1,
        RejectReason.NOT_ALLOWED: 1,
        RejectReason.REPLAY: 1,
    }
    assert link.stats.messages_rejected == 4
    assert link.stats.messages_received == 2 and queue.qsize() == 2
    assert link.peer == vehicle
