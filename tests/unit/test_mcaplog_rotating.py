"""Rotation of the log into numbered parts: by size and by age, never overwriting."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mcaplog.rotating import RotatingLogWriter


def event(k: int) -> dict:
    return {"kind": "tick", "message": f"event {k} " + "x" * 200, "monotonic_s": float(k)}


def test_size_rotation_splits_into_complete_parts_that_keep_every_message(tmp_path: Path):
    w = RotatingLogWriter(tmp_path, "run", software_version="0.1.0", max_bytes=8192,
                          flush_every_messages=50)
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    for k in range(3000):
        w.write(topics.DAEMON_EVENTS, event(k), log_time_ns=k + 1, publish_time_ns=k + 1, now_s=k * 0.01)
    w.finish(now_s=100.0)
    assert len(w.paths) >= 3
    assert w.paths[0].name == "run.mcap" and w.paths[1].name == "run-part002.mcap"
    got = []
    for p in w.paths:
        msgs = list(read_finished(p))  # each part is a finished MCAP file of its own
        got += [m.data["message"] for m in msgs]
    assert got == [event(k)["message"] for k in range(3000)]
    assert w.messages_written == 3000


def test_age_rotation_and_topics_carried_into_each_part(tmp_path: Path):
    w = RotatingLogWriter(tmp_path, "run", software_version="0.1.0", max_age_s=10.0)
    w.start(now_s=0.0)
    w.register(topics.DAEMON_EVENTS)
    for k in range(25):
        w.write(topics.DAEMON_EVENTS, event(k), log_time_ns=k + 1, publish_time_ns=k + 1, now_s=float(k))
    assert w.write_raw_telemetry(b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00" + bytes(11), link="l",
                                 arrival_monotonic_s=25.0, log_time_ns=99, now_s=25.0)
    w.finish(now_s=26.0)
    assert [p.name for p in w.paths] == ["run.mcap", "run-part002.mcap", "run-part003.mcap"]
    counts = [len(list(read_finished(p))) for p in w.paths]
    assert counts == [10, 10, 6]


def test_parts_never_overwrite_existing_files(tmp_path: Path):
    (tmp_path / "run-part002.mcap").write_bytes(b"someone else's")
    w = RotatingLogWriter(tmp_path, "run", software_version="0.1.0", max_age_s=1.0)
    w.start(now_s=0.0)
    w.register(topics.DAEMON_EVENTS)
    for k in range(3):
        w.write(topics.DAEMON_EVENTS, event(k), log_time_ns=k + 1, publish_time_ns=k + 1, now_s=float(k))
    w.finish(now_s=3.0)
    assert (tmp_path / "run-part002.mcap").read_bytes() == b"someone else's"
    assert w.paths[1].name == "run-part002-1.mcap"


def test_bad_rotation_settings_are_refused(tmp_path: Path):
    with pytest.raises(InputError, match="max_bytes"):
        RotatingLogWriter(tmp_path, "run", software_version="0.1.0", max_bytes=10)
    with pytest.raises(InputError, match="max_age_s"):
        RotatingLogWriter(tmp_path, "run", software_version="0.1.0", max_age_s=0)
