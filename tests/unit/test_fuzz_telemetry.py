"""Fuzzing VehicleRegistry.ingest with valid MAVLink 2 frames carrying absurd or arbitrary fields.

Every message is packed by pymavlink's codec as a vehicle would and parsed back, so the registry
sees exactly what the wire gives. Properties:

* absurd telemetry (latitude beyond +-90, NaN / negative / enormous covariance in
  GLOBAL_POSITION_INT_COV and ODOMETRY, h_acc beyond 10 km, time going backwards, a jump of
  kilometres) is REJECTED with its reason, counted once, and the vehicle keeps its last good
  state field for field;
* any sequence of frames with arbitrary wire values raises nothing, and whatever the registry
  then holds is sane: a latitude in range, a finite ENU position, a finite, symmetric, positive
  semi-definite covariance within the codec's bound, and it propagates to finite values;
* the corpus in ``tests/data/fuzz/telemetry`` gives the counts written next to it.

Bounded for CI as in test_fuzz_link.py (derandomized, no database, fixed max_examples).
Messages ingested are counted in ``FED`` (written to ``$GCS_FUZZ_COUNTS`` if set).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzzing import count_reporter, fuzz_settings  # this folder is on sys.path (conftest.py)
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.geo import LocalFrame
from gcs_alloc.links import MavlinkLink, parse_connection_string
from gcs_alloc.telemetry.codec import MAX_POSITION_VARIANCE_M2, RejectReason
from gcs_alloc.telemetry.propagate import PropagationConfig, propagate
from gcs_alloc.telemetry.registry import IngestStatus, VehicleRegistry
from gcs_alloc.telemetry.state import RegistryConfig, VehicleKey, VehicleState

CORPUS = Path(__file__).resolve().parents[1] / "data" / "fuzz" / "telemetry"
HOME = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
LAT_E7, LON_E7 = 473977420, 85455940
V1 = VehicleKey(1, 1)
NAN = math.nan

FUZZ = fuzz_settings(250)
FED: Counter[str] = Counter()


_report_counts = count_reporter("telemetry", FED)


class Wire:
    """Packs as system 1 component 1 and parses back as a GCS would."""

    def __init__(self) -> None:
        self.tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)

    def __call__(self, msg: Any) -> Any:
        [parsed] = self.rx.parse_buffer(msg.pack(self.tx))
        return parsed


WIRE = Wire()


def heartbeat() -> Any:
    return WIRE(mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
        mavlink2.MAV_STATE_ACTIVE, 3))


def position(t_ms: int, lat: int = LAT_E7, lon: int = LON_E7, alt: int = 498_000,
             rel: int = 10_000, vx: int = 0, vy: int = 0, vz: int = 0, hdg: int = 65535) -> Any:
    return WIRE(mavlink2.MAVLink_global_position_int_message(
        t_ms, lat, lon, alt, rel, vx, vy, vz, hdg))


def cov_msg(t_us: int, block: list[float], *, lat: int = LAT_E7, first: float | None = None) -> Any:
    flat = [0.0] * 36
    for i in range(3):
        for j in range(3):
            flat[6 * i + j] = block[3 * i + j]
    if first is not None:
        flat[0] = first
    return WIRE(mavlink2.MAVLink_global_position_int_cov_message(
        t_us, 2, lat, LON_E7, 498_000, 10_000, 0.0, 0.0, 0.0, flat))


def odometry(t_us: int, tri6: list[float], frame_id: int = mavlink2.MAV_FRAME_LOCAL_NED) -> Any:
    tri = [0.0] * 21
    # Position block of the upper triangle, row-major over 6x6: indices 0,1,2 / 6,7 / 11.
    for idx, v in zip((0, 1, 2, 6, 7, 11), tri6, strict=True):
        tri[idx] = v
    return WIRE(mavlink2.MAVLink_odometry_message(
        t_us, frame_id, mavlink2.MAV_FRAME_BODY_FRD, 0.0, 0.0, -10.0, [1, 0, 0, 0],
        0, 0, 0, 0, 0, 0, tri, [NAN] * 21))


def gps(t_us: int, h_acc_mm: int, v_acc_mm: int = 2000, fix: int = 3, eph: int = 80) -> Any:
    return WIRE(mavlink2.MAVLink_gps_raw_int_message(
        t_us, fix, LAT_E7, LON_E7, 498_000, eph, 120, 0, 0, 12, 0, h_acc_mm, v_acc_mm))


def estimator(t_us: int, horiz_m: float, vert_m: float) -> Any:
    return WIRE(mavlink2.MAVLink_estimator_status_message(
        t_us, 0, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, horiz_m, vert_m))


def snapshot(s: VehicleState | None) -> Any:
    if s is None:
        return None
    return (s.time_s, s.time_boot_ms, s.lat_deg, s.lon_deg, s.alt_msl_m, s.alt_rel_m,
            s.cov_source, s.cov_time_s, tuple(s.cov_enu_m2.ravel()),
            tuple(s.velocity_enu_m_s.ravel()),
            None if s.position_enu_m is None else tuple(s.position_enu_m))


def assert_sane(s: VehicleState) -> None:
    assert -90.0 <= s.lat_deg <= 90.0 and -180.0 <= s.lon_deg <= 180.0
    assert s.position_enu_m is not None and np.all(np.isfinite(s.position_enu_m))
    assert np.all(np.isfinite(s.velocity_enu_m_s))
    for c in (s.cov_enu_m2, s.cov_local_enu_m2):
        assert np.all(np.isfinite(c))
        assert np.allclose(c, c.T, rtol=1e-6, atol=1e-9)
        scale = max(1.0, float(np.max(np.diag(c))))
        assert float(np.min(np.linalg.eigvalsh(c))) >= -1e-6 * scale
        assert float(np.max(np.diag(c))) <= MAX_POSITION_VARIANCE_M2 * 1.001
    p = propagate(s, s.time_s + 2.0, PropagationConfig())
    assert np.all(np.isfinite(p.position_enu_m)) and np.all(np.isfinite(p.cov_enu_m2))


class Feed:
    """A registry with a good vehicle 1, fed messages at a steadily advancing clock."""

    def __init__(self) -> None:
        self.reg = VehicleRegistry(RegistryConfig(), HOME)
        self.now_s = 0.0
        self.t_ms = 10_000
        self.t_us = 10_000_000
        good_cov = cov_msg(self.t_us, [4, 0, 0, 0, 4, 0, 0, 0, 9])
        for msg in (heartbeat(), position(self.t_ms), good_cov):
            self.ingest(msg, "setup")

    def ingest(self, msg: Any, kind: str) -> Any:
        FED[kind] += 1
        self.now_s += 0.1
        return self.reg.ingest(msg, self.now_s)

    def state(self) -> VehicleState | None:
        return self.reg.state(V1, self.now_s)

    def good_fix(self) -> None:
        self.t_ms += 100
        self.t_us += 100_000
        assert self.ingest(position(self.t_ms), "good").status is IngestStatus.ACCEPTED


def reject_keeps_state(feed: Feed, msg: Any, reason: RejectReason, kind: str) -> None:
    before = snapshot(feed.state())
    counts = dict(feed.reg.rejection_counts(V1))
    out = feed.ingest(msg, kind)
    assert out.status is IngestStatus.REJECTED and out.reason is reason, out
    assert snapshot(feed.state()) == before
    after = dict(feed.reg.rejection_counts(V1))
    assert after.get(reason, 0) == counts.get(reason, 0) + 1
    assert sum(after.values()) == sum(counts.values()) + 1


# --------------------------------------------------------------------------- absurd fields


f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@FUZZ
@given(st.integers(900_000_001, 2**31 - 1) | st.integers(-(2**31), -900_000_001), st.booleans())
def test_latitude_beyond_90_is_rejected_and_the_state_kept(lat: int, with_cov: bool) -> None:
    feed = Feed()
    feed.good_fix()
    msg = cov_msg(feed.t_us + 1, [4, 0, 0, 0, 4, 0, 0, 0, 9], lat=lat) if with_cov else \
        position(feed.t_ms + 100, lat=lat)
    reject_keeps_state(feed, msg, RejectReason.LATITUDE_OUT_OF_RANGE, "absurd_latitude")
    feed.good_fix()


bad_variance = st.one_of(
    st.just(NAN), st.just(math.inf), st.just(-math.inf), st.sampled_from([-1e-30, -1e-3]),
    st.floats(width=32, max_value=-1.0, allow_nan=False, allow_infinity=False),
    st.floats(width=32, min_value=1.5e8, allow_nan=False, allow_infinity=False),
)


def _reason_for(v: float) -> RejectReason:
    if not math.isfinite(v):
        return RejectReason.COVARIANCE_NOT_FINITE
    return RejectReason.COVARIANCE_NEGATIVE_VARIANCE if v < 0 else RejectReason.COVARIANCE_TOO_LARGE


@FUZZ
@given(bad_variance, st.integers(0, 2), st.sampled_from(["cov", "odometry"]))
def test_absurd_covariance_is_rejected_and_the_last_good_one_kept(
    bad: float, axis: int, source: str
) -> None:
    feed = Feed()
    feed.good_fix()
    if source == "odometry":
        good = odometry(feed.t_us, [2, 0, 0, 2, 0, 3])
        assert feed.ingest(good, "good").status is IngestStatus.ACCEPTED
    diag = [4.0, 4.0, 9.0]
    diag[axis] = bad
    if axis == 0 and math.isnan(bad):
        # A NaN first element is the spec's "unknown", not an error: NaN elsewhere is.
        diag[0], diag[1] = 4.0, bad
    reason = _reason_for(bad)
    if source == "cov":
        msg = cov_msg(feed.t_us + 1, [diag[0], 0, 0, 0, diag[1], 0, 0, 0, diag[2]])
    else:
        msg = odometry(feed.t_us + 1, [diag[0], 0, 0, diag[1], 0, diag[2]])
    if source == "odometry" and math.isnan(bad):
        # ODOMETRY: a NaN variance on any axis is the sender's "unknown" (PX4 fills with NaN),
        # not an error: accepted, with no position covariance.
        out = feed.ingest(msg, f"absurd_covariance_{source}")
        assert out.status is IngestStatus.ACCEPTED and out.decoded.pos_cov_m2 is None
    else:
        reject_keeps_state(feed, msg, reason, f"absurd_covariance_{source}")
    feed.good_fix()
    state = feed.state()
    assert state is not None
    assert state.cov_source.value == "global_position_int_cov"
    assert_sane(state)


@FUZZ
@given(st.lists(f32, min_size=9, max_size=9))
def test_any_covariance_block_is_either_refused_or_sane(block: list[float]) -> None:
    feed = Feed()
    out = feed.ingest(cov_msg(feed.t_us + 1, block), "arbitrary_covariance")
    feed.good_fix()
    state = feed.state()
    assert state is not None
    assert_sane(state)
    if out.status is IngestStatus.REJECTED:
        assert out.reason is not None and out.reason.value.startswith("covariance_")


@FUZZ
@given(st.integers(10_000_001, 2**32 - 1))
def test_h_acc_beyond_10_km_is_rejected(h_acc_mm: int) -> None:
    feed = Feed()
    reject_keeps_state(feed, gps(feed.t_us + 1, h_acc_mm), RejectReason.ACCURACY_TOO_LARGE,
                       "absurd_h_acc")


def test_h_acc_zero_means_not_given() -> None:
    feed = Feed()
    feed.reg = VehicleRegistry(RegistryConfig(), HOME)
    feed.ingest(heartbeat(), "h_acc")
    feed.ingest(gps(feed.t_us, 0), "h_acc")
    feed.ingest(position(feed.t_ms), "h_acc")
    state = feed.state()
    assert state is not None and state.cov_source.value == "gps_raw_int_dop"  # eph, not h_acc


@FUZZ
@given(st.integers(1, 2000), st.integers(0, 5))
def test_time_going_backwards_is_rejected_and_the_newer_fix_kept(back_ms: int, extra: int) -> None:
    feed = Feed()
    for _ in range(extra):
        feed.good_fix()
    stale = position(feed.t_ms - back_ms, lat=LAT_E7 - 1000)  # 11 m south, where it was before
    reject_keeps_state(feed, stale, RejectReason.OUT_OF_ORDER, "time_backwards")
    state = feed.state()
    assert state is not None and state.time_boot_ms == feed.t_ms


def test_time_going_back_beyond_the_reboot_threshold_is_a_reboot_not_a_rejection() -> None:
    feed = Feed()
    feed.t_ms = 60_000
    feed.good_fix()
    out = feed.ingest(position(500), "reboot")
    assert out.status is IngestStatus.ACCEPTED
    kinds = [e.kind.value for e in feed.reg.drain_events()]
    assert "vehicle_rebooted" in kinds


@FUZZ
@given(st.integers(1_000, 200_000), st.floats(0.0, 2 * math.pi))
def test_a_jump_of_kilometres_is_rejected_and_the_state_kept(dist_m: int, bearing: float) -> None:
    feed = Feed()
    feed.good_fix()
    d_lat = round(dist_m * 1.2 * math.cos(bearing) / 111_320 * 1e7)
    d_lon = round(dist_m * 1.2 * math.sin(bearing) / (111_320 * math.cos(math.radians(47.4))) * 1e7)
    jump = position(feed.t_ms + 100, lat=LAT_E7 + d_lat, lon=LON_E7 + d_lon)
    reject_keeps_state(feed, jump, RejectReason.POSITION_JUMP, "km_jump")
    feed.good_fix()  # back where it was: accepted, the jump was a glitch
    state = feed.state()
    assert state is not None and abs(state.lat_deg - LAT_E7 / 1e7) < 1e-9


# --------------------------------------------------------------------------- arbitrary sequences

i32 = st.integers(-(2**31), 2**31 - 1)
u32 = st.integers(0, 2**32 - 1)
u16 = st.integers(0, 2**16 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
u8 = st.integers(0, 255)
near_lat = st.integers(LAT_E7 - 50_000, LAT_E7 + 50_000) | i32
near_lon = st.integers(LON_E7 - 50_000, LON_E7 + 50_000) | i32
anyf = st.floats(width=32)  # NaN, +-inf, subnormals, +-3.4e38 included


def _msg_strategies() -> list[st.SearchStrategy[Callable[[], Any]]]:
    def build(ctor: Any, *args: st.SearchStrategy[Any]) -> st.SearchStrategy[Callable[[], Any]]:
        return st.tuples(*args).map(lambda a: (lambda: WIRE(ctor(*a))))

    m = mavlink2
    return [
        build(m.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, u8),
        build(m.MAVLink_global_position_int_message, u32, near_lat, near_lon, i32, i32, i16, i16,
              i16, u16),
        build(m.MAVLink_global_position_int_cov_message, st.integers(0, 2**64 - 1), u8, near_lat,
              near_lon, i32, i32, anyf, anyf, anyf, st.lists(anyf | st.just(0.0), min_size=36,
                                                             max_size=36)),
        build(m.MAVLink_gps_raw_int_message, st.integers(0, 2**64 - 1), u8, near_lat, near_lon,
              i32, u16, u16, u16, u16, u8, i32, u32, u32, u32, u32, u16),
        build(m.MAVLink_odometry_message, st.integers(0, 2**64 - 1), u8, u8, anyf, anyf, anyf,
              st.lists(anyf, min_size=4, max_size=4), anyf, anyf, anyf, anyf, anyf, anyf,
              st.lists(anyf | st.just(0.0), min_size=21, max_size=21),
              st.lists(anyf, min_size=21, max_size=21)),
        build(m.MAVLink_estimator_status_message, st.integers(0, 2**64 - 1), u16, anyf, anyf, anyf,
              anyf, anyf, anyf, anyf, anyf),
        build(m.MAVLink_ekf_status_report_message, u16, anyf, anyf, anyf, anyf, anyf, anyf),
        build(m.MAVLink_mission_current_message, u16, u16, u8, u8),
        build(m.MAVLink_mission_item_reached_message, u16),
    ]


any_message = st.one_of(_msg_strategies())


@FUZZ
@given(st.lists(any_message, min_size=1, max_size=25), st.lists(st.floats(0.0, 3.0), min_size=25,
                                                                 max_size=25))
def test_any_sequence_raises_nothing_and_leaves_a_sane_state(
    makers: list[Callable[[], Any]], gaps_s: list[float]
) -> None:
    feed = Feed()
    rejected = 0
    for make, gap in zip(makers, gaps_s, strict=False):
        feed.now_s += gap
        out = feed.ingest(make(), "arbitrary_field_values")
        rejected += out.status is IngestStatus.REJECTED
        assert out.status is not IngestStatus.REJECTED or out.reason is not None
    assert sum(feed.reg.rejection_counts().values()) == rejected
    for key, state in feed.reg.states(feed.now_s).items():
        assert state.key == key
        assert_sane(state)


# --------------------------------------------------------------------------- the corpus


def _corpus_cases() -> list[Path]:
    return sorted(CORPUS.glob("*.hex"))


def test_the_corpus_is_there() -> None:
    assert len(_corpus_cases()) >= 5


@pytest.mark.parametrize("path", _corpus_cases(), ids=lambda p: p.stem)
def test_corpus_replay(path: Path) -> None:
    expect: dict[str, str] = {}
    datagrams: list[bytes] = []
    for line in path.read_text().splitlines():
        if line.startswith("# expect:"):
            expect.update(item.split("=") for item in line.removeprefix("# expect:").split())
        elif line.strip() and not line.startswith("#"):
            datagrams.append(bytes.fromhex(line))
    link = MavlinkLink(parse_connection_string("udpin:127.0.0.1:0"), source_system=245,
                       source_component=190)
    got: list[Any] = []
    link.add_callback(lambda r: got.append(r.msg))
    reg = VehicleRegistry(RegistryConfig(), HOME)
    outcomes: Counter[str] = Counter()
    now_s = 0.0
    for d in datagrams:
        link.feed_datagram(d, ("127.0.0.1", 14540))
        for msg in got:
            now_s += 0.1
            FED["corpus"] += 1
            out = reg.ingest(msg, now_s)
            outcomes["accepted" if out.status is IngestStatus.ACCEPTED else
                     f"rejected.{out.reason.value}" if out.reason else out.status.value] += 1
        got.clear()
    state = reg.state(V1, now_s)
    assert state is not None
    assert_sane(state)
    for k, v in expect.items():
        if k == "final_time_boot_ms":
            assert state.time_boot_ms == int(v)
        elif k == "final_cov_source":
            assert state.cov_source.value == v
        elif k == "final_var_e":
            assert state.cov_local_enu_m2[0, 0] == pytest.approx(float(v))
        else:
            assert outcomes[k] == int(v), (k, dict(outcomes))
    assert sum(v for k, v in outcomes.items() if k.startswith("rejected.")) == sum(
        int(v) for k, v in expect.items() if k.startswith("rejected."))
