"""gcs_alloc.mcaplog writer and reader: whole-record round trips, flush policy, cut files."""

from __future__ import annotations

import io
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import GcsAllocError, InputError
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog import writer as writer_module
from gcs_alloc.mcaplog.errors import LogReadError, LogStateError
from gcs_alloc.mcaplog.reader import (
    EndState,
    LoggedMessage,
    read_finished,
    read_log_metadata,
    read_stream,
)
from gcs_alloc.mcaplog.writer import Compression, McapLogWriter, default_run_name

V1 = T.vehicle_location_topic(1, 1)
V2 = T.vehicle_location_topic(2, 1)


def fix(i: int) -> dict[str, Any]:
    return T.location_fix_message(
        timestamp_ns=1_700_000_000_000_000_000 + i,
        frame_id="enu",
        lat_deg=47.0 + i * 1e-5,
        lon_deg=8.0,
        alt_m=500.0,
        cov_enu_m2=np.diag([1.0 + i, 2.0, 3.0]),
    )


def event(i: int) -> dict[str, Any]:
    return {"kind": "note", "message": f"event {i}", "monotonic_s": float(i), "details": {"i": i}}


def write_log(out: Any, n: int = 30, **opts: Any) -> list[LoggedMessage]:
    """Write n messages over three topics; return what a reader must give back."""
    w = McapLogWriter(out, software_version="9.9.9", metadata={"run": "test"}, **opts)
    w.start(now_s=0.0)
    expected = []
    for i in range(n):
        topic = (V1, V2, T.DAEMON_EVENTS)[i % 3]
        w.register(topic)
        msg = event(i) if topic is T.DAEMON_EVENTS else fix(i)
        w.write(topic, msg, log_time_ns=1000 + i, publish_time_ns=500 + i, now_s=0.01 * i)
        expected.append(
            LoggedMessage(
                topic.name, topic.schema_name, 1000 + i, 500 + i, json.loads(json.dumps(msg))
            )
        )
    w.finish(now_s=1.0)
    return expected


def test_round_trip_finished_log_through_bytesio() -> None:
    buf = io.BytesIO()
    expected = write_log(buf)
    buf.seek(0)
    assert list(read_finished(buf)) == expected
    messages, summary = read_stream(io.BytesIO(buf.getvalue()))
    assert messages == expected
    assert summary.end is EndState.COMPLETE and summary.error is None
    assert summary.messages == len(expected) and summary.good_bytes == len(buf.getvalue())
    assert summary.log_schema_version == T.LOG_SCHEMA_VERSION
    assert summary.software_version == "9.9.9"
    assert summary.metadata["gcs_alloc"]["run"] == "test"
    assert summary.library == "gcs-alloc 9.9.9"


@pytest.mark.parametrize("chunk_size_bytes", [64, 1024, 256 * 1024])
def test_the_writers_own_message_append_writes_what_mcaps_add_message_writes(
        monkeypatch: pytest.MonkeyPatch, chunk_size_bytes: int) -> None:
    # The same messages (three channels, raw packets among them, chunks cut small or not, log
    # times out of order) with the writer's one-pack append and with mcap's add_message.
    def write(fast: bool) -> bytes:
        if not fast:
            monkeypatch.setattr(writer_module, "message_appender", lambda *a: None)
        buf = io.BytesIO()
        w = McapLogWriter(buf, software_version="9.9.9", chunk_size_bytes=chunk_size_bytes,
                          flush_every_messages=7)
        w.start(now_s=0.0)
        assert (w._appender is not None) is fast
        for i in range(60):
            t = 1000 + (i * 7919) % 61  # out of order, as two clocks' records can be
            if i % 4 == 3:
                w.write_raw_telemetry(bytes([0xFE, 9, i % 256, 1, 1, 0]) + bytes(11), link="l",
                                      arrival_monotonic_s=0.1 * i, log_time_ns=t, now_s=0.1 * i)
                continue
            topic = (V1, V2, T.DAEMON_EVENTS)[i % 3]
            w.register(topic)
            msg = event(i) if topic is T.DAEMON_EVENTS else fix(i)
            w.write(topic, msg, log_time_ns=t, publish_time_ns=500 + i, now_s=0.1 * i)
        w.finish(now_s=9.0)
        monkeypatch.undo()
        return buf.getvalue()

    assert write(True) == write(False)


def test_topic_filter() -> None:
    buf = io.BytesIO()
    expected = write_log(buf)
    buf.seek(0)
    only = [m for m in expected if m.topic == T.DAEMON_EVENTS.name]
    assert list(read_finished(buf, topics=[T.DAEMON_EVENTS.name])) == only
    assert read_stream(io.BytesIO(buf.getvalue()), topics=[T.DAEMON_EVENTS.name])[0] == only


def test_the_plain_mcap_library_reads_our_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = write_log(path, compression=Compression.LZ4)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(expected)
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            "foxglove.LocationFix": "jsonschema",
            "gcs_alloc.DaemonEvent": "jsonschema",
        }
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        got = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in reader.iter_messages()]
    assert got == [(m.topic, m.log_time_ns, m.data) for m in expected]


def test_one_schema_record_per_schema_name(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_log(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    names = sorted(s.name for s in summary.schemas.values())
    assert names == ["foxglove.LocationFix", "gcs_alloc.DaemonEvent"]
    assert len(summary.channels) == 3


def test_never_overwrites(tmp_path: Path) -> None:
    a = McapLogWriter.create_in_dir(tmp_path / "logs", "run", software_version="1")
    b = McapLogWriter.create_in_dir(tmp_path / "logs", "run", software_version="1")
    assert a.path == tmp_path / "logs" / "run.mcap"
    assert b.path == tmp_path / "logs" / "run-1.mcap"
    for w in (a, b):
        w.start(now_s=0.0)
        w.finish(now_s=0.0)
    existing = tmp_path / "logs" / "keep.mcap"
    existing.write_bytes(b"precious")
    with pytest.raises(InputError, match="never overwritten"):
        McapLogWriter(existing, software_version="1").start(now_s=0.0)
    assert existing.read_bytes() == b"precious"


def test_run_name_from_an_injected_wall_time() -> None:
    assert default_run_name(datetime(2026, 12, 13, 8, 30, 5, tzinfo=UTC)) == (
        "gcs-alloc-20261213T083005Z"
    )
    with pytest.raises(InputError, match="timezone"):
        default_run_name(datetime(2026, 12, 13))


def test_flush_by_message_count_and_by_time() -> None:
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="1", flush_every_messages=3, flush_interval_s=2.0)
    w.start(now_s=0.0)
    w.register(T.DAEMON_EVENTS)
    for i in range(3):
        w.write(T.DAEMON_EVENTS, event(i), log_time_ns=i, publish_time_ns=i, now_s=0.0)
    assert w.flush_count == 1 and w.messages_pending == 0
    w.write(T.DAEMON_EVENTS, event(3), log_time_ns=3, publish_time_ns=3, now_s=0.5)
    assert w.messages_pending == 1 and w.next_flush_deadline_s() == 2.0
    assert not w.poll(now_s=1.9)
    assert w.poll(now_s=2.0)
    assert w.flush_count == 2 and w.messages_pending == 0 and w.next_flush_deadline_s() is None
    assert not w.poll(now_s=10.0)  # nothing pending: no empty flush
    # a write long after the last flush goes out at once
    w.write(T.DAEMON_EVENTS, event(4), log_time_ns=4, publish_time_ns=4, now_s=12.5)
    assert w.flush_count == 3
    # everything flushed is readable although the file is not finished
    messages, summary = read_stream(io.BytesIO(buf.getvalue()))
    assert [m.data["message"] for m in messages] == [f"event {i}" for i in range(5)]
    assert summary.end is EndState.TRUNCATED


def test_unflushed_messages_are_what_a_crash_loses() -> None:
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="1", flush_every_messages=10)
    w.start(now_s=0.0)
    w.register(T.DAEMON_EVENTS)
    for i in range(25):
        w.write(T.DAEMON_EVENTS, event(i), log_time_ns=i, publish_time_ns=i, now_s=0.0)
    snapshot = buf.getvalue()  # the process dies now: 5 messages only in memory
    messages, summary = read_stream(io.BytesIO(snapshot))
    assert [m.log_time_ns for m in messages] == list(range(20))
    assert summary.end is EndState.TRUNCATED and summary.good_bytes == len(snapshot)
    with pytest.raises(LogReadError, match="cut short"):
        list(read_finished(io.BytesIO(snapshot)))


def test_a_file_cut_anywhere_reads_as_a_prefix_up_to_its_last_complete_chunk() -> None:
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="1", flush_every_messages=4)
    w.start(now_s=0.0)
    w.register_all([V1, T.DAEMON_EVENTS])
    flushed_at: list[tuple[int, int]] = []  # (file size after a flush, messages durable)
    expected = []
    for i in range(24):
        topic = V1 if i % 2 else T.DAEMON_EVENTS
        msg = fix(i) if i % 2 else event(i)
        w.write(topic, msg, log_time_ns=i, publish_time_ns=i, now_s=0.0)
        expected.append(json.loads(json.dumps(msg)))
        if w.messages_pending == 0:
            flushed_at.append((len(buf.getvalue()), i + 1))
    w.finish(now_s=0.0)
    data = buf.getvalue()
    cuts = sorted(
        {
            *range(0, len(data), 53),
            *(s for s, _ in flushed_at),
            *(s - 1 for s, _ in flushed_at),
            *(s + 9 for s, _ in flushed_at),
            len(data) - 1,
        }
    )
    for cut in cuts:
        if cut < 8:
            with pytest.raises(LogReadError, match="not an MCAP log"):
                read_stream(io.BytesIO(data[:cut]))
            continue
        messages, summary = read_stream(io.BytesIO(data[:cut]))
        got = [m.data for m in messages]
        assert got == expected[: len(got)], cut
        durable = max([n for size, n in flushed_at if size <= cut], default=0)
        assert len(got) >= durable, (cut, len(got), durable)
        assert summary.end is EndState.TRUNCATED
        assert summary.good_bytes <= cut


def test_damage_in_the_middle_is_an_error_not_a_truncation() -> None:
    buf = io.BytesIO()
    write_log(buf, n=40, flush_every_messages=5, compression=Compression.NONE)
    data = bytearray(buf.getvalue())
    # Flip a byte inside the JSON of an early message (the chunk CRC catches it).
    pos = data.find(b'"event 2"')
    assert pos > 0
    data[pos + 2] ^= 0xFF
    with pytest.raises(LogReadError, match="damaged"):
        read_stream(io.BytesIO(bytes(data)))


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello, this is not mcap at all" * 10)
    with pytest.raises(LogReadError, match="not an MCAP log") as exc:
        read_stream(path)
    assert isinstance(exc.value, GcsAllocError)
    with pytest.raises(LogReadError):
        list(read_finished(path))
    with pytest.raises(LogReadError, match="cannot open"):
        read_stream(tmp_path / "missing.mcap")


def test_metadata_of_a_crashed_log() -> None:
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="2.0")
    w.start(now_s=0.0)  # metadata is written at start, outside any chunk
    meta = read_log_metadata(io.BytesIO(buf.getvalue()))
    assert meta["gcs_alloc"] == {"log_schema_version": str(T.LOG_SCHEMA_VERSION),
                                 "software_version": "2.0"}


def test_setup_signing_never_reaches_the_file() -> None:
    key = bytes(range(101, 133))
    signing = mavlink2.MAVLink_setup_signing_message(1, 1, key, 42).pack(
        mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    )
    hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(
        mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    )
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="1", compression=Compression.NONE)
    w.start(now_s=0.0)
    assert w.write_raw_telemetry(hb, link="l", arrival_monotonic_s=1.0, log_time_ns=1, now_s=1.0)
    assert not w.write_raw_telemetry(
        signing, link="l", arrival_monotonic_s=1.1, log_time_ns=2, now_s=1.1
    )
    # A hand-built record cannot smuggle it in either.
    forged = T.raw_telemetry_message(data=hb, link="l", arrival_monotonic_s=1.2)
    assert forged is not None
    import base64

    forged["data_b64"] = base64.b64encode(signing).decode()
    with pytest.raises(InputError, match="SETUP_SIGNING"):
        w.write(T.RAW_TELEMETRY, forged, log_time_ns=3, publish_time_ns=3, now_s=1.2)
    w.finish(now_s=2.0)
    assert w.dropped_setup_signing == 1
    data = buf.getvalue()
    assert key not in data and base64.b64encode(key) not in data
    messages, _ = read_stream(io.BytesIO(data))
    assert [base64.b64decode(m.data["data_b64"]) for m in messages] == [hb]
    assert messages[0].data["msgid"] == 0 and messages[0].publish_time_ns == 1


def test_lifecycle_and_input_errors() -> None:
    w = McapLogWriter(io.BytesIO(), software_version="1")
    with pytest.raises(LogStateError, match="new"):
        w.write(T.DAEMON_EVENTS, event(0), log_time_ns=0, publish_time_ns=0, now_s=0.0)
    w.start(now_s=0.0)
    with pytest.raises(LogStateError, match="started"):
        w.start(now_s=0.0)
    with pytest.raises(LogStateError, match="not registered"):
        w.write(T.DAEMON_EVENTS, event(0), log_time_ns=0, publish_time_ns=0, now_s=0.0)
    w.register(T.DAEMON_EVENTS)
    assert w.register(T.DAEMON_EVENTS) == 1  # idempotent
    with pytest.raises(InputError, match="lacks required field"):
        w.write(T.DAEMON_EVENTS, {"kind": "x"}, log_time_ns=0, publish_time_ns=0, now_s=0.0)
    with pytest.raises(InputError, match="NaN"):
        w.write(
            T.DAEMON_EVENTS,
            {"kind": "x", "message": "", "monotonic_s": float("nan")},
            log_time_ns=0,
            publish_time_ns=0,
            now_s=0.0,
        )
    with pytest.raises(InputError, match="int nanoseconds"):
        w.write(
            T.DAEMON_EVENTS,
            event(0),
            log_time_ns=1.5,  # type: ignore[arg-type]
            publish_time_ns=0,
            now_s=0.0,
        )
    with pytest.raises(InputError, match="u64"):
        w.write(T.DAEMON_EVENTS, event(0), log_time_ns=-1, publish_time_ns=0, now_s=0.0)
    # numpy values are fine
    w.write(
        T.DAEMON_EVENTS,
        {"kind": "x", "message": "", "details": {"a": np.arange(3), "b": np.float64(2.5)}},
        log_time_ns=np.int64(5),  # type: ignore[arg-type]
        publish_time_ns=5,
        now_s=0.0,
    )
    w.finish(now_s=0.0)
    with pytest.raises(LogStateError, match="finished"):
        w.flush(now_s=0.0)


def test_context_manager_finishes_on_error(tmp_path: Path) -> None:
    path = tmp_path / "ctx.mcap"
    with pytest.raises(RuntimeError, match="boom"), McapLogWriter(path, software_version="1") as w:
        w.start(now_s=0.0)
        w.register(T.DAEMON_EVENTS)
        w.write(T.DAEMON_EVENTS, event(0), log_time_ns=0, publish_time_ns=0, now_s=0.0)
        raise RuntimeError("boom")
    assert [m.data["message"] for m in read_finished(path)] == ["event 0"]
