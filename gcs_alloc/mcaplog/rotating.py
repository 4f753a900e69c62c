"""Size- or time-based rotation of the log into numbered files, never overwriting one.

A daemon runs for days; one ever-growing file is hard to copy, open and replay. A
:class:`RotatingLogWriter` has :class:`~gcs_alloc.mcaplog.writer.McapLogWriter`'s interface and
writes ``<run>.mcap``, then ``<run>-part002.mcap``, ``<run>-part003.mcap``, … (each created
exclusively: an existing name gets a further ``-N``). A part is finished and the next begun, at a
message boundary, once it has passed ``max_bytes`` on disk or ``max_age_s`` of the injected clock.
Every part is a complete MCAP file with its own schemas, channels and metadata (``part``, ``run``),
so each opens and replays on its own: the daemon writes a decision's input and the decision
together, and they land in the same part.

What it must not do: read clocks (``now_s`` is passed in) or decide what is logged.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from gcs_alloc.errors import InputError
from gcs_alloc.mcaplog.topics import Topic
from gcs_alloc.mcaplog.writer import McapLogWriter

#: How often (in messages) the size of the current part is looked at between polls.
SIZE_CHECK_EVERY = 200


class RotatingLogWriter:
    """A log in numbered parts; see the module docstring.

    Parameters
    ----------
    log_dir, run_name
        Where, and the stem of the first part's name.
    software_version
        Recorded in every part.
    max_bytes, max_age_s
        Rotate once a part is larger / older than this; None: never for that reason.
    **options
        Passed to each part's :class:`McapLogWriter` (flush policy, compression, ...).
    """

    def __init__(self, log_dir: Path | str, run_name: str, *, software_version: str,
                 max_bytes: int | None = None, max_age_s: float | None = None,
                 **options: Any) -> None:
        if max_bytes is not None and (isinstance(max_bytes, bool) or max_bytes < 4096):
            raise InputError(f"max_bytes must be >= 4096 (or None), got {max_bytes!r}")
        if max_age_s is not None and not max_age_s > 0:
            raise InputError(f"max_age_s must be > 0 (or None), got {max_age_s!r}")
        self._dir = Path(log_dir)
        self._run = run_name
        self._version = software_version
        self._max_bytes = max_bytes
        self._max_age_s = max_age_s
        self._options = options
        self._topics: dict[str, Topic] = {}
        self._part: McapLogWriter | None = None
        self._part_no = 0
        self._part_started_s = 0.0
        self._since_check = 0
        self._written_before = 0
        self.paths: list[Path] = []

    # --- the McapLogWriter interface ----------------------------------------------------------

    @property
    def path(self) -> Path | None:
        """The part being written (after :meth:`finish`, the last one written)."""
        if self._part is not None:
            return self._part.path
        return self.paths[-1] if self.paths else None

    @property
    def messages_written(self) -> int:
        return self._written_before + (0 if self._part is None else self._part.messages_written)

    def start(self, now_s: float) -> None:
        self._open_part(now_s)

    def register(self, topic: Topic) -> int:
        self._topics[topic.name] = topic
        return self._current().register(topic)

    def register_all(self, topics: Iterable[Topic]) -> None:
        for t in topics:
            self.register(t)

    def write(self, topic: Topic | str, message: Mapping[str, Any], *, log_time_ns: int,
              publish_time_ns: int, now_s: float) -> bytes:
        self._maybe_rotate(now_s)
        return self._current().write(topic, message, log_time_ns=log_time_ns,
                                     publish_time_ns=publish_time_ns, now_s=now_s)

    def write_raw_telemetry(self, data: bytes, *, link: str, arrival_monotonic_s: float,
                            log_time_ns: int, now_s: float, msg_name: str | None = None) -> bool:
        self._maybe_rotate(now_s)
        part = self._current()
        ok = part.write_raw_telemetry(data, link=link, arrival_monotonic_s=arrival_monotonic_s,
                                      log_time_ns=log_time_ns, now_s=now_s, msg_name=msg_name)
        if part.topic_count != len(self._topics):
            # The part registered a topic of its own (the raw-telemetry one, on first use): carry
            # it to the next parts. Checked by count, not by walking every topic per message.
            for t in part.topics():
                self._topics.setdefault(t.name, t)
        return ok

    def poll(self, now_s: float) -> bool:
        self._maybe_rotate(now_s, force_check=True)
        return self._current().poll(now_s)

    def next_flush_deadline_s(self) -> float | None:
        return self._current().next_flush_deadline_s()

    def flush(self, now_s: float) -> None:
        self._current().flush(now_s)

    def finish(self, now_s: float) -> None:
        if self._part is not None:
            self._written_before += self._part.messages_written
            self._part.finish(now_s)
            self._part = None

    # --- rotation -----------------------------------------------------------------------------

    def _current(self) -> McapLogWriter:
        if self._part is None:
            raise InputError("the rotating log is not started (or already finished)")
        return self._part

    def _open_part(self, now_s: float, sequences: Mapping[str, int] | None = None) -> None:
        self._part_no += 1
        stem = self._run if self._part_no == 1 else f"{self._run}-part{self._part_no:03d}"
        part = McapLogWriter.create_in_dir(
            self._dir, stem, software_version=self._version,
            metadata={"run": self._run, "part": str(self._part_no)}, sequences=sequences,
            **self._options)
        part.start(now_s=now_s)
        for t in self._topics.values():
            part.register(t)
        self._part = part
        self._part_started_s = now_s
        self._since_check = 0
        assert part.path is not None
        self.paths.append(part.path)

    def _maybe_rotate(self, now_s: float, force_check: bool = False) -> None:
        part = self._current()
        due = self._max_age_s is not None and now_s - self._part_started_s >= self._max_age_s
        if not due and self._max_bytes is not None:
            self._since_check += 1
            if force_check or self._since_check >= SIZE_CHECK_EVERY:
                self._since_check = 0
                part.flush(now_s)
                assert part.path is not None
                due = os.path.getsize(part.path) >= self._max_bytes
        if due and part.messages_written > 0:
            self._written_before += part.messages_written
            part.finish(now_s)
            self._part = None
            # Each channel's MCAP sequence goes on across parts: a gap means a lost message.
            self._open_part(now_s, part.sequences())
