"""Writes the fuzz corpus replayed by tests/unit/test_fuzz_link.py and test_fuzz_telemetry.py.

Run from the repository root: ``.venv/bin/python tests/data/fuzz/make_corpus.py``. Deterministic:
the same files every time. Each ``.hex`` file holds one datagram per line (hex) and a
``# expect:`` line; the expectations are written here by hand from what each case *should* give,
not computed by the code under test. Add a case here when a fuzzer finds a new failure.
"""

from __future__ import annotations

import math
from pathlib import Path

from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

HERE = Path(__file__).resolve().parent
LAT_E7, LON_E7 = 473977420, 85455940


def _tx(sysid: int = 1) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)


def heartbeat(tx: mavlink2.MAVLink) -> bytes:
    return bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(tx))


def position(tx: mavlink2.MAVLink, t_ms: int, lat: int = LAT_E7, lon: int = LON_E7) -> bytes:
    return bytes(mavlink2.MAVLink_global_position_int_message(
        t_ms, lat, lon, 498_000, 10_000, 0, 0, 0, 65535).pack(tx))


def cov_msg(tx: mavlink2.MAVLink, t_us: int, block: list[float]) -> bytes:
    cov = [0.0] * 36
    cov[0], cov[7], cov[14] = block
    return bytes(mavlink2.MAVLink_global_position_int_cov_message(
        t_us, 2, LAT_E7, LON_E7, 498_000, 10_000, 0.0, 0.0, 0.0, cov).pack(tx))


def gps(tx: mavlink2.MAVLink, t_us: int, h_acc_mm: int) -> bytes:
    return bytes(mavlink2.MAVLink_gps_raw_int_message(
        t_us, 3, LAT_E7, LON_E7, 498_000, 80, 120, 0, 0, 12, 0, h_acc_mm, 2000).pack(tx))


def odometry(tx: mavlink2.MAVLink, t_us: int, first: float) -> bytes:
    tri = [0.0] * 21
    tri[0], tri[6], tri[11] = first, 2.0, 3.0
    return bytes(mavlink2.MAVLink_odometry_message(
        t_us, 1, 12, 0.0, 0.0, -10.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, tri, [0.0] * 21).pack(tx))


def with_crc(frame: bytearray, crc_extra: int) -> bytes:
    crc = x25crc(bytes(frame[1:-2]) + bytes([crc_extra])).crc
    frame[-2:] = bytes([crc & 0xFF, crc >> 8])
    return bytes(frame)


def write(kind: str, name: str, expect: str, datagrams: list[bytes], note: str) -> None:
    lines = [f"# {note}", f"# expect: {expect}"] + [d.hex() for d in datagrams]
    (HERE / kind / f"{name}.hex").write_text("\n".join(lines) + "\n")


def link_cases() -> None:
    tx = _tx()
    hb, pos = heartbeat(tx), position(tx, 1000)
    write("link", "text_before_mavlink", "messages=1 bad_packets=1",
          [b"Init ArduCopter V4.5.7 (abcdef12)\r\nFrame: QUAD/X\r\n" + hb],
          "ArduPilot SITL prints text before MAVLink starts")
    write("link", "truncated_then_good", "messages=1 bad_packets=1",
          [pos[:17] + position(tx, 1200)], "a cut frame, then a whole one, in one datagram")
    write("link", "marker_storm_then_good", "messages=1 bad_packets=1",
          [b"\xfd" * 50 + position(tx, 1400)], "fifty start markers, each claiming 265 bytes")
    flipped = bytearray(hb)
    flipped[2] |= 0x01  # SIGNED flag on an unsigned frame: the next 13 bytes become its trailer
    write("link", "signed_flag_flipped_then_good", "messages=1 bad_packets=1",
          [bytes(flipped) + position(tx, 1600)],
          "known limit: the flipped frame passes (content intact) and eats the next frame's head")
    unknown = bytearray(pos)
    unknown[7:10] = bytes([0xEF, 0xCD, 0xAB])  # message id 0xABCDEF: not in the dialect
    write("link", "unknown_message_id", "messages=0 bad_packets=0 unknown=1", [bytes(unknown)],
          "no CRC_EXTRA to check it with: dropped, counted as unknown")
    v1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    write("link", "mavlink1_heartbeat", "messages=1 bad_packets=0",
          [bytes(mavlink1.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(v1))],
          "MAVLink 1 frames are still decoded")
    bad_crc = bytearray(pos)
    bad_crc[-1] ^= 0x55
    write("link", "bad_crc", "messages=0 bad_packets=1", [bytes(bad_crc)], "CRC damaged")
    flags = bytearray(position(tx, 1800))
    flags[2] = 0x02  # an incompat flag nobody defined, CRC made right again
    write("link", "unknown_incompat_flag", "messages=0 bad_packets=1",
          [with_crc(flags, mavlink2.MAVLink_global_position_int_message.crc_extra)],
          "the spec: a frame with an unknown incompat flag must be dropped")
    write("link", "two_frames_one_datagram", "messages=2 bad_packets=0", [hb + position(tx, 2000)],
          "routers pack several frames in one datagram")
    write("link", "lone_marker", "messages=0 bad_packets=1", [b"\xfd"], "one start byte")
    setup = bytes(mavlink2.MAVLink_setup_signing_message(1, 1, bytes(range(32)), 0).pack(tx))
    write("link", "setup_signing_dropped", "messages=0 bad_packets=0 rejected=1", [setup],
          "a key arriving at the GCS is never passed on (nor logged)")
    write("link", "junk_datagrams_between_good", "messages=2 bad_packets=3",
          [bytes(range(256)), position(tx, 2200), b"\xfe\x09", b"\x00" * 64, position(tx, 2400)],
          "garbage datagrams never stall the next one")


def telemetry_cases() -> None:
    tx = _tx()
    write("telemetry", "latitude_beyond_90",
          "accepted=2 rejected.latitude_out_of_range=1 final_time_boot_ms=1000",
          [heartbeat(tx), position(tx, 1000), position(tx, 1200, lat=910_000_000)],
          "lat 91 degrees: refused, the last good fix kept")
    write("telemetry", "time_goes_backwards",
          "accepted=3 rejected.out_of_order=1 final_time_boot_ms=1400",
          [heartbeat(tx), position(tx, 1000), position(tx, 1400), position(tx, 1200)],
          "a reordered packet is older than the fix held")
    write("telemetry", "jump_of_kilometres",
          "accepted=2 rejected.position_jump=1 final_time_boot_ms=1000",
          [heartbeat(tx), position(tx, 1000), position(tx, 1200, lat=LAT_E7 + 900_000)],
          "10 km away 0.1 s later: held back as a jump")
    write("telemetry", "nan_negative_huge_covariance",
          "accepted=3 rejected.covariance_not_finite=1 rejected.covariance_negative_variance=1 "
          "rejected.covariance_too_large=1 final_cov_source=global_position_int_cov final_var_e=4",
          [heartbeat(tx), position(tx, 1000), cov_msg(tx, 1_000_000, [4.0, 4.0, 9.0]),
           cov_msg(tx, 1_100_000, [4.0, math.nan, 9.0]),
           cov_msg(tx, 1_200_000, [-1.0, 4.0, 9.0]),
           cov_msg(tx, 1_300_000, [3e38, 4.0, 9.0])],
          "bad covariances refused; the good one stays in use")
    write("telemetry", "odometry_nan_is_unknown_inf_is_refused",
          "accepted=3 rejected.covariance_not_finite=1",
          [heartbeat(tx), position(tx, 1000), odometry(tx, 1_000_000, math.nan),
           odometry(tx, 1_100_000, math.inf)],
          "NaN first = unknown (accepted as such); +inf refused")
    write("telemetry", "h_acc_zero_and_huge",
          "accepted=3 rejected.accuracy_too_large=1 final_cov_source=gps_raw_int_dop",
          [heartbeat(tx), position(tx, 1000), gps(tx, 1_000_000, 0),
           gps(tx, 1_100_000, 20_000_000)],
          "h_acc 0 = unknown (HDOP x UERE is used instead); 20 km refused")


if __name__ == "__main__":
    link_cases()
    telemetry_cases()
