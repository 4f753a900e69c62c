"""The MCAP ``sequence`` of each message: 1, 2, ... per channel, going on across rotated parts."""

from __future__ import annotations

import io
from pathlib import Path

from mcap.reader import make_reader

from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.rotating import RotatingLogWriter
from gcs_alloc.mcaplog.writer import McapLogWriter


def _sequences(stream) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
        out.setdefault(channel.topic, []).append(message.sequence)
    return out


def _event(k: int) -> dict:
    return {"kind": "tick", "message": f"event {k}", "monotonic_s": float(k)}


def test_each_channel_counts_its_own_messages_from_one():
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="0.1.0")
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    for k in range(5):
        w.write(topics.DAEMON_EVENTS, _event(k), log_time_ns=k + 1, publish_time_ns=k + 1,
                now_s=0.0)
        if k % 2:
            w.write(topics.TASKS_GEOJSON, {"geojson": "{}"}, log_time_ns=k + 1,
                    publish_time_ns=k + 1, now_s=0.0)
    w.finish(now_s=1.0)
    buf.seek(0)
    assert _sequences(buf) == {"/daemon/events": [1, 2, 3, 4, 5], "/tasks": [1, 2]}


def test_a_rotated_log_goes_on_counting_in_its_next_part(tmp_path: Path):
    w = RotatingLogWriter(tmp_path, "run", software_version="0.1.0", max_age_s=10.0)
    w.start(now_s=0.0)
    w.register(topics.DAEMON_EVENTS)
    for k in range(25):
        w.write(topics.DAEMON_EVENTS, _event(k), log_time_ns=k + 1, publish_time_ns=k + 1,
                now_s=float(k))
    w.finish(now_s=26.0)
    got = []
    for p in w.paths:
        with p.open("rb") as f:
            got += _sequences(f)["/daemon/events"]
    assert len(w.paths) == 3
    assert got == list(range(1, 26))
