"""The MCAP log writer: one file per run, JSON messages, flushed often enough to survive a crash.

What this is for: a thin lifecycle around ``mcap.writer.Writer`` (mcap 1.6.0) -
:meth:`McapLogWriter.start`, :meth:`~McapLogWriter.register`, :meth:`~McapLogWriter.write`,
:meth:`~McapLogWriter.poll` / :meth:`~McapLogWriter.flush`, :meth:`~McapLogWriter.finish` - that
never overwrites a file, JSON-encodes messages for the channels of ``topics``, and keeps a crash
cheap.

What it must not do: read clocks (``now_s`` is injected, monotonic seconds; ``log_time_ns`` and
``publish_time_ns`` are int nanoseconds chosen by the caller), decide what to log, or log a
MAVLink SETUP_SIGNING packet (its payload is the signing key; dropped here as a last line).

How mcap's Writer buffers (read from its source): messages, and the Schema/Channel records
registered since the last chunk, are collected in memory in a chunk builder; a chunk is
compressed and written when the builder passes ``chunk_size`` bytes, or when
``Writer.flush()`` is called (which finalises the chunk in progress, writes it and flushes the
stream; a chunk with no messages is not written, its schemas/channels wait for the next one).
Only ``finish()`` writes the summary and footer. A process killed before ``finish`` leaves a file
without summary whose complete chunks are readable by the non-seeking stream reader
(``reader.read_stream``). So this writer calls ``Writer.flush()`` at least every
``flush_interval_s`` (checked on every write and on :meth:`poll`) and every
``flush_every_messages`` messages; what a SIGKILL loses is at most what came after the last flush.
``fsync=True`` adds ``os.fsync`` to each flush, for power loss rather than process death.

Memory: mcap's Writer keeps, for the summary that ``finish()`` writes, one ``ChunkIndex``
dataclass per chunk written (with a dict of message-index offsets, one entry per channel in the
chunk): ~0.5 kB for a chunk of one channel, ~2.3 kB for one of 26 (2.5 kB on average in the
soak), never released until ``finish``. Flushing often (the daemon flushes after every decision
and every upload result: ~3 chunks/s in the 50-vehicle soak) makes many chunks, so the daemon
grew by ~29 MiB/h from this alone. mcap's public API has no way to bound that (see
:func:`_pack_chunk_indexes`, the one place that reaches into the Writer), so this writer gives
it a :class:`PackedChunkIndexes` instead of its list, which serialises each index at once into
the exact bytes ``finish()`` writes (77 + 10 per channel bytes: ~90 B for one channel, ~340 B
for 26) and keeps at most ``chunk_index_memory_cap_bytes`` (1 MiB) of them in memory; the rest
waits in an anonymous temporary file (one descriptor per part, from the first spill) until
``finish()``. The file is byte-for-byte the same. The summary itself still grows with the number
of chunks (``finish()`` builds it in memory once); rotate the log into parts
(``RotatingLogWriter``, ``log_max_bytes`` / ``log_max_age_s``) for runs of days.
"""

from __future__ import annotations

import base64
import binascii
import functools
import importlib.metadata
import io
import json
import logging
import math
import os
import struct
import tempfile
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from datetime import UTC, datetime
from enum import Enum
from pathlib import Path
from typing import IO, Any, Final, Self

import numpy as np
from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, Writer

from gcs_alloc.errors import InputError
from gcs_alloc.mcaplog.errors import LogStateError
from gcs_alloc.mcaplog.schema import JsonRecord
from gcs_alloc.mcaplog.topics import (
    LOG_METADATA_NAME,
    LOG_SCHEMA_VERSION,
    MESSAGE_ENCODING,
    RAW_TELEMETRY,
    SCHEMA_ENCODING,
    Topic,
    contains_setup_signing,
    raw_telemetry_json,
)

__all__ = [
    "Compression",
    "McapLogWriter",
    "PackedChunkIndexes",
    "WriterState",
    "default_run_name",
    "encode_json",
    "open_new_log_file",
]

_MAX_SUFFIX: Final = 9999

#: Chunk-index bytes a log part keeps in memory before moving them to a temporary file (~3000
#: chunks of the daemon's log, where a chunk index is ~350 B).
CHUNK_INDEX_MEMORY_CAP_BYTES: Final = 1024 * 1024

log = logging.getLogger(__name__)


class _RawRecords:
    """Already serialised summary records; ``write`` appends them as they are."""

    __slots__ = ("_data",)

    def __init__(self, data: bytes) -> None:
        self._data = data

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self._data)


class PackedChunkIndexes:
    """Stands in for mcap ``Writer``'s list of ``ChunkIndex`` records, in bounded memory.

    ``Writer`` only appends to that list (once per chunk) and, in ``finish()``, iterates it
    calling ``record.write(summary_builder)``. Here each index is serialised when appended (the
    bytes it would write in ``finish``) into one ``bytearray``; once that holds
    ``memory_cap_bytes`` it is moved to an anonymous temporary file (created on the first spill,
    unlinked at once, closed by :meth:`close`: one file descriptor per log part from then on).
    Iteration gives a single record that writes them all, so the summary is byte-for-byte what
    the list would have given.

    Parameters
    ----------
    memory_cap_bytes
        Most bytes kept in memory (about ``memory_cap_bytes / 350`` chunks of the daemon's log).
    """

    __slots__ = ("_buf", "_cap", "_count", "_spill", "_spilled_bytes")

    def __init__(self, memory_cap_bytes: int = CHUNK_INDEX_MEMORY_CAP_BYTES) -> None:
        if isinstance(memory_cap_bytes, bool) or memory_cap_bytes < 1:
            raise InputError(f"memory_cap_bytes must be >= 1, got {memory_cap_bytes!r}")
        self._cap = int(memory_cap_bytes)
        self._buf = bytearray()
        self._count = 0
        self._spill: IO[bytes] | None = None
        self._spilled_bytes = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        # mcap 1.6 ships py.typed but leaves RecordBuilder.end() (-> bytes) unannotated.
        self._buf += builder.end()  # type: ignore[no-untyped-call]
        self._count += 1
        if len(self._buf) >= self._cap:
            if self._spill is None:
                self._spill = tempfile.TemporaryFile(prefix="gcs-alloc-chunk-index-")  # noqa: SIM115
            self._spill.write(self._buf)
            self._spilled_bytes += len(self._buf)
            self._buf = bytearray()  # a new one: clearing would keep the old capacity

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[_RawRecords]:
        if self._spill is not None:
            self._spill.flush()
            self._spill.seek(0)
            data = self._spill.read()
            self._spill.seek(0, os.SEEK_END)
            yield _RawRecords(data + self._buf)
        elif self._buf:
            yield _RawRecords(bytes(self._buf))

    @property
    def nbytes(self) -> int:
        """Bytes of records held, in memory and spilled (= the summary's chunk-index group)."""
        return self._spilled_bytes + len(self._buf)

    @property
    def memory_bytes(self) -> int:
        """Bytes of records held in memory (at most ``memory_cap_bytes``)."""
        return len(self._buf)

    def close(self) -> None:
        """Close the temporary file, if any (after ``finish()``; the records are then gone)."""
        if self._spill is not None:
            self._spill.close()
            self._spill = None


def _pack_chunk_indexes(writer: Writer, memory_cap_bytes: int) -> PackedChunkIndexes | None:
    """Give ``writer`` a :class:`PackedChunkIndexes` for its chunk indexes (before any chunk).

    The one place that touches a private attribute of mcap, because its public API cannot bound
    this memory (mcap 1.6.0, the newest release): ``Writer.__finalize_chunk`` appends a
    ``ChunkIndex`` to ``self.__chunk_indices`` for every chunk, unconditionally - the
    ``index_types`` option only decides whether ``finish()`` *writes* them (without
    ``IndexType.CHUNK`` they are still kept, and the file loses its chunk index) - and the list
    cannot be passed in or reached from a subclass (the name is mangled per class). The public
    ways around it change the file: ``use_chunking=False`` keeps no chunk indexes but writes no
    chunks, so no compression (the golden log's messages take 161 kB instead of 56 kB
    chunked with the daemon's flushes: 2.9 times) and no chunk or message index for seeking
    readers; rotating into parts bounds the memory only per part, not per writer. (mcap's Rust
    writer answered the same growth with an unchunked mode, foxglove/mcap#1201.)

    Returns None, leaving the writer as it was (mcap's own list, memory growing per chunk), if
    this mcap version keeps them elsewhere; that is logged once, and
    ``tests/unit/test_soak_bounds_mcap.py`` fails on it.
    """
    attribute = "_Writer__chunk_indices"  # mcap.writer.Writer's self.__chunk_indices
    held = getattr(writer, attribute, None)
    if not isinstance(held, list) or held:
        _warn_unpacked()
        return None
    packed = PackedChunkIndexes(memory_cap_bytes)
    setattr(writer, attribute, packed)
    return packed


#: mcap's Message record ahead of its data: opcode, record length, channel id, sequence, log
#: and publish times (what ``Message.write`` writes in six calls and a seek back).
_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ")
_MESSAGE_OPCODE: Final = 0x05
_MESSAGE_FIXED_LEN: Final = 22
_FAST_APPEND_MCAP: Final = "1.6.0"  # the version whose add_message this was checked against


class _MessageAppender:
    """``mcap.writer.Writer.add_message`` of a chunked writer, byte for byte, in one pack: the
    same statistics, chunk bookkeeping, message index entry and record bytes, then the same
    chunk-size check. The daemon appends a record for every message it receives (~3,500/s
    from 200 vehicles); mcap's own call builds a ``Message`` and writes it in six struct calls
    and a seek back, ~14 us of the ~26 us a record cost (mcap 1.6.0, this machine).

    The second place that reads mcap's private attributes (``_pack_chunk_indexes`` is the
    first), so it is used only with the mcap version it was checked against and only when they
    are what it expects; :func:`message_appender` returns None otherwise and the writer calls
    ``add_message``. ``tests/unit/test_mcaplog_roundtrip.py`` compares both ways' bytes.
    """

    __slots__ = ("_chunk", "_finalize", "_limit", "_stats")

    def __init__(self, writer: Writer, chunk: ChunkBuilder, chunk_size: int) -> None:
        self._stats = writer._Writer__statistics  # type: ignore[attr-defined]
        self._chunk = chunk
        self._finalize = writer._Writer__finalize_chunk  # type: ignore[attr-defined]
        self._limit = chunk_size

    def add(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
            sequence: int) -> None:
        stats = self._stats
        if stats.message_count == 0:
            stats.message_start_time = log_time
        else:
            stats.message_start_time = min(log_time, stats.message_start_time)
        stats.message_end_time = max(log_time, stats.message_end_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        chunk = self._chunk
        if chunk.num_messages == 0:
            chunk.message_start_time = log_time
        else:
            chunk.message_start_time = min(chunk.message_start_time, log_time)
        chunk.message_end_time = max(chunk.message_end_time, log_time)
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                                     records=[])
        buffer = chunk.record_writer._buffer  # a new BytesIO after each chunk: fetched here
        index.records.append((log_time, buffer.tell()))
        chunk.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED_LEN + len(data),
                                        channel_id, sequence, log_time, publish_time))
        buffer.write(data)
        if buffer.tell() > self._limit:  # Writer.__maybe_finalize_chunk
            self._finalize()


def message_appender(writer: Writer, chunk_size: int) -> _MessageAppender | None:
    """A :class:`_MessageAppender` for ``writer`` (just started), or None to use
    ``add_message``: another mcap version, no chunking, or internals not as expected."""
    if importlib.metadata.version("mcap") != _FAST_APPEND_MCAP or type(writer) is not Writer:
        return None
    chunk = getattr(writer, "_Writer__chunk_builder", None)
    stats = getattr(writer, "_Writer__statistics", None)
    if not isinstance(chunk, ChunkBuilder) or not isinstance(
            getattr(chunk.record_writer, "_buffer", None), io.BytesIO) \
            or not isinstance(getattr(stats, "channel_message_counts", None), defaultdict) \
            or not callable(getattr(writer, "_Writer__finalize_chunk", None)) \
            or getattr(writer, "_Writer__chunk_size", None) != chunk_size:
        return None
    return _MessageAppender(writer, chunk, chunk_size)


@functools.cache
def _warn_unpacked() -> None:
    log.warning("mcap %s's Writer keeps its chunk indexes differently from 1.6.0: they are not "
                "packed, and the writer's memory grows by ~0.5-2.5 kB per flush until finish()",
                importlib.metadata.version("mcap"))


class Compression(Enum):
    """Chunk compression (mirrors ``mcap.writer.CompressionType``)."""

    NONE = CompressionType.NONE
    LZ4 = CompressionType.LZ4
    ZSTD = CompressionType.ZSTD


class WriterState(Enum):
    """Lifecycle of :class:`McapLogWriter`."""

    NEW = "new"
    STARTED = "started"
    FINISHED = "finished"


def default_run_name(wall_time_utc: datetime, prefix: str = "gcs-alloc") -> str:
    """``<prefix>-YYYYmmddTHHMMSSZ`` for a timezone-aware UTC time (the caller reads the clock)."""
    if wall_time_utc.tzinfo is None or wall_time_utc.utcoffset() is None:
        raise InputError("wall_time_utc must be timezone-aware (UTC)")
    utc = wall_time_utc.astimezone(UTC)
    return f"{prefix}-{utc.strftime('%Y%m%dT%H%M%SZ')}"


def open_new_log_file(log_dir: Path | str, run_name: str) -> tuple[Path, IO[bytes]]:
    """Create ``<log_dir>/<run_name>.mcap``, or ``<run_name>-1.mcap``, ... never an existing file.

    Uses exclusive creation (``open(..., "xb")``), so two processes racing for one name cannot
    both get it. Creates ``log_dir`` if needed.

    Returns
    -------
    (path, stream)
        The file created and its binary stream (the caller, usually :class:`McapLogWriter`,
        closes it).
    """
    if not run_name or "/" in run_name or os.sep in run_name or run_name in (".", ".."):
        raise InputError(f"run_name must be a plain file stem, got {run_name!r}")
    directory = Path(log_dir)
    directory.mkdir(parents=True, exist_ok=True)
    for n in range(_MAX_SUFFIX + 1):
        path = directory / (f"{run_name}.mcap" if n == 0 else f"{run_name}-{n}.mcap")
        try:
            stream = open(path, "xb")  # noqa: SIM115 - the writer owns and closes it
        except FileExistsError:
            continue
        return path, stream
    raise InputError(f"{directory}: {run_name}.mcap and {_MAX_SUFFIX} numbered variants all exist")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, bytes | bytearray):
        raise TypeError("bytes are not JSON: base64-encode them")
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def encode_json(message: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON; numpy arrays/scalars become lists/numbers; NaN/inf are refused."""
    try:
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=_json_default)
    except ValueError as exc:
        raise InputError(f"message is not valid JSON (NaN or inf?): {exc}") from exc
    except TypeError as exc:
        raise InputError(f"message is not JSON serialisable: {exc}") from exc
    return text.encode("utf-8")


def _check_ns(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InputError(f"{name} must be int nanoseconds, got {type(value).__name__}")
    v = int(value)
    if not 0 <= v < 2**64:
        raise InputError(f"{name} must fit in u64 nanoseconds, got {v}")
    return v


def _check_now(now_s: float) -> float:
    if not isinstance(now_s, int | float) or not math.isfinite(now_s):
        raise InputError(f"now_s must be a finite number of seconds, got {now_s!r}")
    return float(now_s)


class McapLogWriter:
    """Writes one gcs-alloc MCAP log.

    Parameters
    ----------
    output
        A path (created exclusively: an existing file is an error, never overwritten) or a
        binary stream (e.g. ``io.BytesIO``; not closed by :meth:`finish`). Use
        :meth:`create_in_dir` for "one new file per run under the log directory".
    software_version
        Recorded in the log's metadata (replay refuses logs it does not understand).
    flush_interval_s
        Longest time (by the injected ``now_s``) a written message may stay unflushed.
    flush_every_messages
        Flush after this many messages at the latest.
    chunk_size_bytes
        mcap's own chunk boundary (uncompressed bytes).
    compression, fsync
        Chunk compression; ``os.fsync`` after each flush.
    metadata
        Extra string key/values stored in the ``gcs_alloc`` metadata record.
    chunk_index_memory_cap_bytes
        Most bytes of the summary's chunk index kept in memory; beyond that they wait in an
        anonymous temporary file until :meth:`finish` (see :class:`PackedChunkIndexes`).
    sequences
        The last MCAP ``sequence`` written per topic name, to go on from (a rotated log's
        next part continues its predecessor's; see :meth:`sequences`).

    Examples
    --------
    >>> import io
    >>> from gcs_alloc.mcaplog.topics import DAEMON_EVENTS
    >>> buf = io.BytesIO()
    >>> w = McapLogWriter(buf, software_version="0.1.0")
    >>> w.start(now_s=0.0)
    >>> w.register(DAEMON_EVENTS)
    1
    >>> w.write(DAEMON_EVENTS, {"kind": "start", "message": "hello"}, log_time_ns=1,
    ...         publish_time_ns=1, now_s=0.0)
    >>> w.finish(now_s=0.1)
    >>> buf.getvalue()[:8] == b"\\x89MCAP0\\r\\n"
    True
    """

    def __init__(
        self,
        output: Path | str | IO[bytes],
        *,
        software_version: str,
        flush_interval_s: float = 2.0,
        flush_every_messages: int = 500,
        chunk_size_bytes: int = 256 * 1024,
        compression: Compression = Compression.ZSTD,
        fsync: bool = False,
        metadata: Mapping[str, str] | None = None,
        chunk_index_memory_cap_bytes: int = CHUNK_INDEX_MEMORY_CAP_BYTES,
        sequences: Mapping[str, int] | None = None,
    ) -> None:
        if not (math.isfinite(flush_interval_s) and flush_interval_s > 0):
            raise InputError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if isinstance(flush_every_messages, bool) or flush_every_messages < 1:
            raise InputError(f"flush_every_messages must be >= 1, got {flush_every_messages!r}")
        if chunk_size_bytes < 1:
            raise InputError(f"chunk_size_bytes must be >= 1, got {chunk_size_bytes!r}")
        if isinstance(chunk_index_memory_cap_bytes, bool) or chunk_index_memory_cap_bytes < 1:
            raise InputError("chunk_index_memory_cap_bytes must be >= 1, got "
                             f"{chunk_index_memory_cap_bytes!r}")
        self._chunk_index_cap = int(chunk_index_memory_cap_bytes)
        self._output = output
        self._path: Path | None = None if not isinstance(output, Path | str) else Path(output)
        self._software_version = software_version
        self._flush_interval_s = float(flush_interval_s)
        self._flush_every = int(flush_every_messages)
        self._chunk_size = int(chunk_size_bytes)
        self._compression = compression
        self._fsync = fsync
        self._metadata = dict(metadata or {})
        for k, v in self._metadata.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise InputError(f"metadata must map str to str, got {k!r}: {v!r}")
        self._stream: IO[bytes] | None = None
        self._owns_stream = False
        self._writer: Writer | None = None
        self._appender: _MessageAppender | None = None
        self._chunk_indexes: PackedChunkIndexes | None = None
        self._state = WriterState.NEW
        self._schema_ids: dict[str, tuple[int, bytes]] = {}
        self._channels: dict[str, tuple[int, Topic]] = {}
        # The MCAP ``sequence`` of the last message per topic (u32, wrapping): 1 is the first.
        self._sequences: dict[str, int] = dict(sequences or {})
        self._last_flush_s = 0.0
        self._pending = 0
        self._messages_written = 0
        self._flushes = 0
        self._dropped_signing = 0

    @classmethod
    def create_in_dir(
        cls, log_dir: Path | str, run_name: str, *, software_version: str, **options: Any
    ) -> McapLogWriter:
        """A writer on a new file ``<log_dir>/<run_name>[-N].mcap`` (created now, exclusively)."""
        path, stream = open_new_log_file(log_dir, run_name)
        writer = cls(stream, software_version=software_version, **options)
        writer._path = path
        writer._owns_stream = True
        return writer

    # --- properties ------------------------------------------------------------------------------

    @property
    def path(self) -> Path | None:
        """The file written (``None`` for a caller's stream)."""
        return self._path

    @property
    def state(self) -> WriterState:
        """Where the writer is in its lifecycle."""
        return self._state

    @property
    def messages_written(self) -> int:
        """Messages accepted by :meth:`write` so far."""
        return self._messages_written

    @property
    def messages_pending(self) -> int:
        """Messages written since the last flush (what a crash now could lose)."""
        return self._pending

    @property
    def flush_count(self) -> int:
        """Flushes done (by policy or by hand)."""
        return self._flushes

    @property
    def dropped_setup_signing(self) -> int:
        """Raw records refused because they held a SETUP_SIGNING packet."""
        return self._dropped_signing

    @property
    def chunk_index_bytes(self) -> int | None:
        """Bytes held for the summary's chunk index (grows ~80-600 B per chunk written);
        None if this mcap version's Writer could not be given :class:`PackedChunkIndexes`."""
        return None if self._chunk_indexes is None else self._chunk_indexes.nbytes

    @property
    def chunk_index_memory_bytes(self) -> int | None:
        """Of :attr:`chunk_index_bytes`, those in memory (at most the cap; the rest is in a
        temporary file); None as for :attr:`chunk_index_bytes`."""
        return None if self._chunk_indexes is None else self._chunk_indexes.memory_bytes

    @property
    def chunks_written(self) -> int | None:
        """Chunks written so far (None as for :attr:`chunk_index_bytes`)."""
        return None if self._chunk_indexes is None else len(self._chunk_indexes)

    def sequences(self) -> dict[str, int]:
        """The last MCAP ``sequence`` written per topic name (a copy)."""
        return dict(self._sequences)

    def topics(self) -> list[Topic]:
        """The topics registered so far, in registration order."""
        return [t for _, t in self._channels.values()]

    @property
    def topic_count(self) -> int:
        """How many topics are registered (cheap: no list is built)."""
        return len(self._channels)

    # --- lifecycle -------------------------------------------------------------------------------

    def _require(self, state: WriterState, action: str) -> Writer:
        if self._state is not state or self._writer is None:
            raise LogStateError(f"cannot {action}: the log writer is {self._state.value}")
        return self._writer

    def start(self, now_s: float) -> None:
        """Open the output, write the MCAP header and the ``gcs_alloc`` metadata record."""
        if self._state is not WriterState.NEW:
            raise LogStateError(f"cannot start: the log writer is {self._state.value}")
        now = _check_now(now_s)
        if isinstance(self._output, Path | str):
            try:
                self._stream = open(self._output, "xb")  # noqa: SIM115 - closed in finish()
            except FileExistsError as exc:
                raise InputError(
                    f"{self._output}: the file exists; a log is never overwritten"
                ) from exc
            self._owns_stream = True
        else:
            self._stream = self._output
        self._writer = Writer(
            self._stream,
            chunk_size=self._chunk_size,
            compression=self._compression.value,
        )
        self._chunk_indexes = _pack_chunk_indexes(self._writer, self._chunk_index_cap)
        self._writer.start(profile="", library=f"gcs-alloc {self._software_version}")
        self._appender = message_appender(self._writer, self._chunk_size)
        meta = {
            **self._metadata,
            "log_schema_version": str(LOG_SCHEMA_VERSION),
            "software_version": self._software_version,
        }
        self._writer.add_metadata(LOG_METADATA_NAME, meta)  # written at once, outside chunks
        self._state = WriterState.STARTED
        self._last_flush_s = now
        self._flush_stream()

    def register(self, topic: Topic) -> int:
        """Register ``topic`` (idempotent) and return its channel id.

        A schema is stored once per schema name; registering a different schema under a name
        already used is an error.
        """
        writer = self._require(WriterState.STARTED, "register a topic")
        existing = self._channels.get(topic.name)
        if existing is not None:
            if existing[1].schema_name != topic.schema_name:
                raise InputError(
                    f"topic {topic.name!r} is registered with schema {existing[1].schema_name!r}, "
                    f"not {topic.schema_name!r}"
                )
            return existing[0]
        data = topic.schema_bytes()
        known = self._schema_ids.get(topic.schema_name)
        if known is None:
            schema_id = writer.register_schema(
                name=topic.schema_name, encoding=SCHEMA_ENCODING, data=data
            )
            self._schema_ids[topic.schema_name] = (schema_id, data)
        elif known[1] != data:
            raise InputError(f"schema {topic.schema_name!r} is already registered differently")
        else:
            schema_id = known[0]
        channel_id = writer.register_channel(
            topic=topic.name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id
        )
        self._channels[topic.name] = (channel_id, topic)
        return channel_id

    def register_all(self, topics: Iterable[Topic]) -> None:
        """:meth:`register` each of ``topics``."""
        for t in topics:
            self.register(t)

    def write(
        self,
        topic: Topic | str,
        message: Mapping[str, Any] | JsonRecord,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        now_s: float,
    ) -> bytes:
        """Append one message to a registered topic, then flush if the policy says so.

        Each message gets its channel's next MCAP ``sequence`` (1, 2, ... per topic, wrapping
        at 2**32), so a reader can tell a gap from a quiet channel. Returns the message's
        JSON bytes as written (the live view sends the same bytes).

        Parameters
        ----------
        topic
            A registered :class:`Topic` or its name.
        message
            A record of the topic's type (:mod:`gcs_alloc.mcaplog.messages`), or a JSON-able
            mapping (such as its ``to_json()``) holding the top-level fields the schema requires.
        log_time_ns
            When it was recorded, int ns (wall clock since the UNIX epoch, for Foxglove).
        publish_time_ns
            When it was produced (the vehicle's or the decision's time), int ns.
        now_s
            The daemon's monotonic clock, for the flush policy only.
        """
        writer = self._require(WriterState.STARTED, "write")
        name = topic if isinstance(topic, str) else topic.name
        entry = self._channels.get(name)
        if entry is None:
            raise LogStateError(f"topic {name!r} is not registered")
        channel_id, registered = entry
        if isinstance(message, JsonRecord):
            if registered.record is not None and not isinstance(message, registered.record):
                raise InputError(f"topic {name!r} carries {registered.record.__name__}, not "
                                 f"{type(message).__name__}")
            message = message.to_json()
        missing = [k for k in registered.schema.get("required", ()) if k not in message]
        if missing:
            raise InputError(f"message for {name!r} lacks required field(s) {missing}")
        if name == RAW_TELEMETRY.name:
            self._check_raw_record(message)
        data = encode_json(message)
        self._append(writer, name, channel_id, data, log_time_ns, publish_time_ns, now_s)
        return data

    def _append(self, writer: Writer, name: str, channel_id: int, data: bytes,
                log_time_ns: int, publish_time_ns: int, now_s: float) -> None:
        sequence = self._sequences.get(name, 0) % 0xFFFF_FFFF + 1
        log_time = _check_ns("log_time_ns", log_time_ns)
        publish_time = _check_ns("publish_time_ns", publish_time_ns)
        if self._appender is not None:
            self._appender.add(channel_id, log_time, data, publish_time, sequence)
        else:
            writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                               publish_time=publish_time, sequence=sequence)
        self._sequences[name] = sequence
        self._messages_written += 1
        self._pending += 1
        self._maybe_flush(_check_now(now_s))

    def _check_raw_record(self, message: Mapping[str, Any]) -> None:
        # Last line of defence: the raw topic never carries SETUP_SIGNING, however it was built.
        if message.get("msgid") == 256:
            raise InputError("refusing to log a SETUP_SIGNING packet (it carries the signing key)")
        try:
            raw = base64.b64decode(str(message.get("data_b64", "")), validate=True)
        except binascii.Error as exc:
            raise InputError(f"raw telemetry data_b64 is not base64: {exc}") from exc
        if contains_setup_signing(raw):
            raise InputError("refusing to log a SETUP_SIGNING packet (it carries the signing key)")

    def write_raw_telemetry(
        self,
        data: bytes,
        *,
        link: str,
        arrival_monotonic_s: float,
        log_time_ns: int,
        now_s: float,
        msg_name: str | None = None,
    ) -> bool:
        """Log one MAVLink packet as it arrived on ``link``; ``False`` if dropped (SETUP_SIGNING).

        Registers the raw topic on first use. ``publish_time`` is the arrival (= ``log_time_ns``).
        The record's bytes are what :meth:`write` would write for
        :func:`~gcs_alloc.mcaplog.topics.raw_telemetry_message` (``raw_telemetry_json``), made
        without the dict, its schema check and its second look for SETUP_SIGNING: the one look
        is at the packet's own bytes, before anything is encoded.
        """
        encoded = raw_telemetry_json(
            data=data, link=link, arrival_monotonic_s=arrival_monotonic_s, msg_name=msg_name
        )
        if encoded is None:
            self._dropped_signing += 1
            return False
        writer = self._require(WriterState.STARTED, "write")
        entry = self._channels.get(RAW_TELEMETRY.name)
        channel_id = self.register(RAW_TELEMETRY) if entry is None else entry[0]
        self._append(writer, RAW_TELEMETRY.name, channel_id, encoded, log_time_ns, log_time_ns,
                     now_s)
        return True

    def _maybe_flush(self, now_s: float) -> None:
        if self._pending >= self._flush_every or (
            self._pending > 0 and now_s - self._last_flush_s >= self._flush_interval_s
        ):
            self.flush(now_s)

    def poll(self, now_s: float) -> bool:
        """Flush if messages have waited ``flush_interval_s``; call it from the daemon's loop.

        Returns True when it flushed.
        """
        self._require(WriterState.STARTED, "poll")
        before = self._flushes
        self._maybe_flush(_check_now(now_s))
        return self._flushes != before

    def next_flush_deadline_s(self) -> float | None:
        """When :meth:`poll` should next be called (``None`` with nothing pending)."""
        if self._state is not WriterState.STARTED or self._pending == 0:
            return None
        return self._last_flush_s + self._flush_interval_s

    def flush(self, now_s: float) -> None:
        """Close the chunk in progress and push everything to the OS (and disk, with fsync)."""
        writer = self._require(WriterState.STARTED, "flush")
        writer.flush()  # type: ignore[no-untyped-call]
        self._flush_stream()
        self._pending = 0
        self._flushes += 1
        self._last_flush_s = _check_now(now_s)

    def _flush_stream(self) -> None:
        stream = self._stream
        if stream is None:
            return
        stream.flush()
        if self._fsync:
            try:
                fd = stream.fileno()
            except (AttributeError, OSError, ValueError):
                return  # an in-memory stream has nothing to sync
            os.fsync(fd)

    def finish(self, now_s: float) -> None:
        """Write the last chunk, the summary and the footer; close a file this writer opened."""
        writer = self._require(WriterState.STARTED, "finish")
        _check_now(now_s)
        writer.finish()  # type: ignore[no-untyped-call]
        if self._chunk_indexes is not None:
            self._chunk_indexes.close()
        self._state = WriterState.FINISHED
        self._pending = 0
        self._flush_stream()
        if self._owns_stream and self._stream is not None:
            self._stream.close()

    def close_unfinished(self) -> None:
        """Close the file without a summary (as a crash would); for tests and emergencies."""
        if self._owns_stream and self._stream is not None and not self._stream.closed:
            self._stream.close()
        if self._chunk_indexes is not None:
            self._chunk_indexes.close()
        self._state = WriterState.FINISHED

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._state is WriterState.STARTED:
            self.finish(self._last_flush_s)
