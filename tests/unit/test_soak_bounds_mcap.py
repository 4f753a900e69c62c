"""The MCAP writer's memory does not grow by a Python object per chunk (the soak's main leak).

mcap 1.6.0's ``Writer`` keeps a ``ChunkIndex`` dataclass (with a dict of per-channel offsets)
for every chunk until ``finish``; the daemon flushes (= ends a chunk) after every decision and
upload result, so that list was a leak of ~0.5-2.5 kB per flush. ``McapLogWriter`` keeps only the
bytes of the summary's chunk-index records (``PackedChunkIndexes``): these tests check the memory
per flush, that the bytes held are exactly those records, and that the file is unchanged.
"""

from __future__ import annotations

import collections
import importlib.metadata
import io
import logging
import tracemalloc
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

import gcs_alloc.mcaplog.writer as writer_module
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mcaplog.writer import Compression, McapLogWriter

CHANNELS_PER_CHUNK = 6
#: One ChunkIndex record: opcode+length 9, 4 times u64, u32 map length, 10 per channel, u64
#: message-index length, compression string (u32 length + "" for none), two u64 sizes.
RECORD_BYTES = 9 + 4 * 8 + 4 + 10 * CHANNELS_PER_CHUNK + 8 + 4 + 8 + 8


class _Sink(io.RawIOBase):
    """A write-only stream that keeps nothing (so the file itself is not measured)."""

    def __init__(self) -> None:
        self.count = 0

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        n = len(data)
        self.count += n
        return n

    def tell(self) -> int:
        return self.count


def _location_topics() -> list[topics.Topic]:
    return [topics.vehicle_location_topic(sysid, 1) for sysid in range(1, CHANNELS_PER_CHUNK + 1)]


def _chunk(w: McapLogWriter, chans: list[topics.Topic], k: int) -> None:
    msg = topics.location_fix_message(timestamp_ns=k, frame_id="vehicle_1", lat_deg=47.0,
                                      lon_deg=8.0, alt_m=500.0,
                                      cov_enu_m2=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    for t in chans:
        w.write(t, msg, log_time_ns=k + 1, publish_time_ns=k + 1, now_s=0.0)
    w.flush(now_s=0.0)


def _grown_over_flushes(cap: int, warm_up: int, flushes: int) -> tuple[McapLogWriter, int]:
    """A writer with chunk-index cap ``cap`` after ``warm_up`` one-chunk flushes, and the bytes
    Python allocated (and kept) over ``flushes`` more."""
    w = McapLogWriter(io.BufferedWriter(_Sink()), software_version="test",
                      compression=Compression.NONE, flush_interval_s=3600.0,
                      chunk_index_memory_cap_bytes=cap)
    w.start(now_s=0.0)
    chans = _location_topics()
    w.register_all(chans)
    for k in range(warm_up):  # the channels' first chunk, caches, free lists (and a spill)
        _chunk(w, chans, k)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(warm_up, warm_up + flushes):
            _chunk(w, chans, k)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    return w, grown


def test_writer_memory_after_2000_flushes_is_the_summary_bytes_only() -> None:
    # 2,000 flushes under tracemalloc (12 s; 10,000 took 62 s and told no more: the growth is
    # linear, and the soak, benchmarks/soak.py, runs the daemon for hours).
    w, grown = _grown_over_flushes(10**9, 100, 2_000)  # all in memory: measure the records
    # Only the packed records (plus bytearray slack): ~130 B per flush. mcap's own ChunkIndex
    # objects cost ~800 B per flush here, which this bound fails.
    per_flush = grown / 2_000
    assert per_flush < 1.3 * RECORD_BYTES, f"{per_flush:.0f} B per flush"
    assert w.chunks_written == 2_100
    assert w.chunk_index_bytes == w.chunk_index_memory_bytes == 2_100 * RECORD_BYTES
    w.finish(now_s=0.0)


def test_past_the_cap_the_chunk_index_waits_on_disk_and_memory_stays_flat() -> None:
    cap = 16 * 1024
    # 300 flushes first: past the first spill (~120 chunks), the temporary file is open.
    w, grown = _grown_over_flushes(cap, 300, 1500)
    assert w.chunk_index_bytes == 1800 * RECORD_BYTES  # 240 kB, 15 times the cap
    assert w.chunk_index_memory_bytes < cap
    assert grown < 2 * cap, f"grew {grown} B over 1500 flushes"  # kept in memory: 200 kB
    w.finish(now_s=0.0)


def _write_log(stream: io.BytesIO, **options: Any) -> McapLogWriter:
    w = McapLogWriter(stream, software_version="test", **options)
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    chans = _location_topics()
    w.register_all(chans)
    for k in range(50):
        w.write(topics.DAEMON_EVENTS, {"kind": "tick", "message": str(k)}, log_time_ns=k + 1,
                publish_time_ns=k + 1, now_s=0.0)
        if k % 3:
            _chunk(w, chans[: 1 + k % len(chans)], k)
    w.finish(now_s=0.0)
    return w


def test_packed_chunk_indexes_leave_the_file_byte_for_byte_unchanged(
        monkeypatch: pytest.MonkeyPatch) -> None:
    packed = io.BytesIO()
    w = _write_log(packed)
    assert w.chunks_written is not None and w.chunks_written > 30
    spilled = io.BytesIO()
    w_spill = _write_log(spilled, chunk_index_memory_cap_bytes=500)  # a spill every few chunks
    assert w_spill.chunk_index_bytes == w.chunk_index_bytes
    monkeypatch.setattr(writer_module, "_pack_chunk_indexes", lambda writer, cap: None)
    plain = io.BytesIO()
    w_plain = _write_log(plain)
    assert w_plain.chunk_index_bytes is None  # mcap's own list this time
    assert packed.getvalue() == plain.getvalue()

    packed.seek(0)
    summary = make_reader(packed).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == w.chunks_written
    assert summary.statistics is not None and summary.statistics.chunk_count == w.chunks_written
    packed.seek(0)
    messages = list(read_finished(packed))
    assert len(messages) == w.messages_written
    assert spilled.getvalue() == plain.getvalue()


def test_an_empty_log_still_has_a_valid_summary() -> None:
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="test")
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    w.finish(now_s=0.0)
    assert w.chunks_written == 0 and w.chunk_index_bytes == 0
    buf.seek(0)
    summary = make_reader(buf).get_summary()
    assert summary is not None and summary.chunk_indexes == []


def test_mcap_writer_still_keeps_its_chunk_indexes_where_the_workaround_expects() -> None:
    # writer._pack_chunk_indexes swaps a private list of mcap's Writer (its public API cannot
    # bound that memory). This fails when an mcap release moves it: look again at whether the
    # public API can do it by then, else follow the list to its new place.
    w = McapLogWriter(io.BytesIO(), software_version="test")
    w.start(now_s=0.0)
    version = importlib.metadata.version("mcap")
    assert w.chunks_written == 0, f"mcap {version}: chunk indexes are no longer packed"
    w.register(topics.DAEMON_EVENTS)
    for k in range(3):
        w.write(topics.DAEMON_EVENTS, {"kind": "tick", "message": str(k)}, log_time_ns=k + 1,
                publish_time_ns=k + 1, now_s=0.0)
        w.flush(now_s=0.0)
    assert w.chunks_written == 3  # mcap appended one index per chunk to what we gave it
    w.finish(now_s=0.0)


def test_a_writer_whose_chunk_indexes_cannot_be_packed_still_works_and_says_so(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    class OtherWriter(Writer):  # as if a new mcap kept its chunk indexes in something else
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._Writer__chunk_indices: collections.deque[Any] = collections.deque()

    monkeypatch.setattr(writer_module, "Writer", OtherWriter)
    writer_module._warn_unpacked.cache_clear()
    buf = io.BytesIO()
    with caplog.at_level(logging.WARNING, logger=writer_module.__name__):
        w = _write_log(buf)
    writer_module._warn_unpacked.cache_clear()
    assert w.chunks_written is None and w.chunk_index_bytes is None
    assert "not packed" in caplog.text
    buf.seek(0)
    assert len(list(read_finished(buf))) == w.messages_written  # mcap's own way: unbounded
