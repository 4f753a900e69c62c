"""Read gcs-alloc MCAP logs: finished files through their index, crashed files as a stream.

What this is for: replay and tests get ``LoggedMessage(topic, schema_name, log_time_ns,
publish_time_ns, data)`` tuples with ``data`` the decoded JSON.

* :func:`read_finished` uses mcap's seeking reader and the summary written by ``finish()``;
  messages come in log-time order. A file without a valid summary/footer is refused with
  :class:`LogReadError` (it was cut short: use :func:`read_stream`).
* :class:`StreamLogReader` / :func:`read_stream` use mcap's non-seeking ``StreamReader`` and read
  records in file order until the end, or until the file stops mid-record (a crash, a SIGKILL, a
  copy cut short): every complete chunk before that point is delivered, the partial one is not,
  and :attr:`ReadSummary.end` says ``TRUNCATED`` with the byte offset of the last complete record.
  Damage *before* the end of the file (a CRC mismatch with more data after it) is not a truncation:
  that raises :class:`LogReadError` after the messages before it.

What it must not do: write, repair files, or interpret message contents (replay does).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import IO, Any, Final, NamedTuple, cast

import zstandard
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from gcs_alloc.mcaplog.errors import LogReadError
from gcs_alloc.mcaplog.topics import LOG_METADATA_NAME, MESSAGE_ENCODING

__all__ = [
    "EndState",
    "LoggedMessage",
    "ReadSummary",
    "StreamLogReader",
    "read_finished",
    "read_log_metadata",
    "read_stream",
]

_RECORD_SIZE_LIMIT: Final = 512 * 2**20  # a garbage length must not allocate gigabytes


class LoggedMessage(NamedTuple):
    """One message of a log. Times are int nanoseconds as written."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    data: Any


class EndState(StrEnum):
    """How a stream read ended."""

    COMPLETE = "complete"  # footer and closing magic read
    TRUNCATED = "truncated"  # the file stops mid-record (crash, kill, cut copy)


@dataclass(frozen=True, slots=True, kw_only=True)
class ReadSummary:
    """What a stream read found.

    Attributes
    ----------
    end
        ``COMPLETE`` or ``TRUNCATED``.
    messages
        Messages delivered (after the topic filter).
    good_bytes
        Offset just past the last complete record read.
    error
        For ``TRUNCATED``: what the reader hit at the end.
    metadata
        MCAP Metadata records by name (``"gcs_alloc"`` holds ``log_schema_version``).
    library
        The Header's library string.
    """

    end: EndState
    messages: int
    good_bytes: int
    error: str | None
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    library: str = ""

    @property
    def log_schema_version(self) -> int | None:
        """The ``log_schema_version`` the writer recorded, if any."""
        raw = self.metadata.get(LOG_METADATA_NAME, {}).get("log_schema_version")
        try:
            return None if raw is None else int(raw)
        except ValueError:
            return None

    @property
    def software_version(self) -> str | None:
        """The ``software_version`` the writer recorded, if any."""
        return self.metadata.get(LOG_METADATA_NAME, {}).get("software_version")


class _CountingReader:
    """A read-only wrapper counting bytes; deliberately not an ``io.RawIOBase`` (mcap would wrap
    those in a read-ahead buffer and the count would run ahead of the records)."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw
        self.count = 0

    def read(self, n: int = -1) -> bytes:
        data = self._raw.read(n)
        self.count += len(data)
        return data


def _name_of(source: Path | str | IO[bytes]) -> str:
    return str(source) if isinstance(source, Path | str) else "<stream>"


def _decode(path: str, channel: Channel, message: Message) -> Any:
    if channel.message_encoding != MESSAGE_ENCODING:
        raise LogReadError(
            path, f"topic {channel.topic!r} has encoding {channel.message_encoding!r}, not json"
        )
    try:
        return json.loads(message.data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogReadError(path, f"topic {channel.topic!r}: message is not JSON: {exc}") from exc


# Everything mcap 1.6.0 raises when the bytes run out mid-record (short reads surface as EOF,
# struct errors, a zstd frame that stops early, or a CRC over a partial chunk).
_CUT_ERRORS: Final = (EndOfFile, struct.error, McapError, CRCValidationError, zstandard.ZstdError)


class StreamLogReader:
    """Read a log front to back without seeking; copes with a file cut short.

    Iterate once; afterwards :attr:`summary` tells how it ended.

    Parameters
    ----------
    source
        A path or a binary stream positioned at the start of the file.
    topics
        Only deliver these topics (``None``: all).

    Examples
    --------
    >>> import io
    >>> from gcs_alloc.mcaplog.writer import McapLogWriter
    >>> from gcs_alloc.mcaplog.topics import DAEMON_EVENTS
    >>> buf = io.BytesIO()
    >>> w = McapLogWriter(buf, software_version="0.1.0")
    >>> w.start(now_s=0.0); _ = w.register(DAEMON_EVENTS)
    >>> w.write(DAEMON_EVENTS, {"kind": "start", "message": ""}, log_time_ns=5,
    ...         publish_time_ns=4, now_s=0.0)
    >>> w.flush(now_s=0.0)             # the process "dies" here: no finish()
    >>> reader = StreamLogReader(io.BytesIO(buf.getvalue()))
    >>> [(m.topic, m.log_time_ns, m.data["kind"]) for m in reader]
    [('/daemon/events', 5, 'start')]
    >>> reader.summary.end.value, reader.summary.log_schema_version
    ('truncated', 1)
    """

    def __init__(self, source: Path | str | IO[bytes], *, topics: Iterable[str] | None = None):
        self._source = source
        self._name = _name_of(source)
        self._topics = None if topics is None else frozenset(topics)
        self._summary: ReadSummary | None = None
        self._used = False
        self._metadata: dict[str, dict[str, str]] = {}
        self._counting: _CountingReader | None = None

    @property
    def summary(self) -> ReadSummary:
        """How the read ended (available once iteration has finished)."""
        if self._summary is None:
            raise LogReadError(self._name, "the log has not been read to its end yet")
        return self._summary

    @property
    def metadata(self) -> Mapping[str, Mapping[str, str]]:
        """The Metadata records read *so far* (a gcs-alloc log writes its own before any chunk,
        so it is known by the first message)."""
        return self._metadata

    @property
    def log_schema_version(self) -> int | None:
        """``log_schema_version`` from the metadata read so far (see :attr:`metadata`)."""
        raw = self._metadata.get(LOG_METADATA_NAME, {}).get("log_schema_version")
        try:
            return None if raw is None else int(raw)
        except ValueError:
            return None

    @property
    def bytes_read(self) -> int:
        """Bytes consumed from the source so far (for progress on long files)."""
        return 0 if self._counting is None else self._counting.count

    def __iter__(self) -> Iterator[LoggedMessage]:
        if self._used:
            raise LogReadError(self._name, "a StreamLogReader can be iterated only once")
        self._used = True
        if isinstance(self._source, Path | str):
            try:
                with open(self._source, "rb") as f:
                    yield from self._iter(f)
            except OSError as exc:
                raise LogReadError(self._name, f"cannot open: {exc.strerror or exc}") from exc
        else:
            yield from self._iter(self._source)

    def _iter(self, raw: IO[bytes]) -> Iterator[LoggedMessage]:
        counting = _CountingReader(raw)
        self._counting = counting
        reader = StreamReader(
            cast(IO[bytes], counting), validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT
        )
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        metadata = self._metadata
        library = ""
        delivered = 0
        good_bytes = 0
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                end, error = EndState.COMPLETE, None
                good_bytes = counting.count
                break
            except _CUT_ERRORS as exc:
                if (isinstance(exc, InvalidMagic) and good_bytes == 0) or counting.count < 8:
                    raise LogReadError(self._name, f"not an MCAP log: {exc}", 0) from exc
                if raw.read(1) != b"":
                    raise LogReadError(
                        self._name,
                        f"damaged before its end: {type(exc).__name__}: {exc}",
                        good_bytes,
                    ) from exc
                end, error = EndState.TRUNCATED, f"{type(exc).__name__}: {exc}".strip()
                break
            if isinstance(record, Header):
                library = record.library
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise LogReadError(
                        self._name, f"message on unknown channel {record.channel_id}", good_bytes
                    )
                if self._topics is None or channel.topic in self._topics:
                    schema = schemas.get(channel.schema_id)
                    delivered += 1
                    yield LoggedMessage(
                        topic=channel.topic,
                        schema_name="" if schema is None else schema.name,
                        log_time_ns=record.log_time,
                        publish_time_ns=record.publish_time,
                        data=_decode(self._name, channel, record),
                    )
            elif isinstance(record, Footer):
                pass
            good_bytes = counting.count
        self._summary = ReadSummary(
            end=end,
            messages=delivered,
            good_bytes=good_bytes,
            error=error,
            metadata=metadata,
            library=library,
        )


def read_stream(
    source: Path | str | IO[bytes], *, topics: Iterable[str] | None = None
) -> tuple[list[LoggedMessage], ReadSummary]:
    """All messages of a (possibly crashed) log in file order, and how the read ended."""
    reader = StreamLogReader(source, topics=topics)
    messages = list(reader)
    return messages, reader.summary


def _read_finished(
    name: str, stream: IO[bytes], topics: Iterable[str] | None
) -> Iterator[LoggedMessage]:
    if not stream.seekable():
        raise LogReadError(name, "read_finished needs a seekable file; use read_stream")
    try:
        reader = SeekingReader(stream, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT)
        summary = reader.get_summary()
    except (*_CUT_ERRORS, ValueError) as exc:
        raise LogReadError(
            name, f"not a finished MCAP log (cut short? use read_stream): {exc}"
        ) from exc
    if summary is None:
        raise LogReadError(name, "the log has no summary (cut short? use read_stream)")
    topic_list = None if topics is None else list(topics)
    try:
        for schema, channel, message in reader.iter_messages(
            topics=topic_list, log_time_order=True
        ):
            yield LoggedMessage(
                topic=channel.topic,
                schema_name="" if schema is None else schema.name,
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                data=_decode(name, channel, message),
            )
    except _CUT_ERRORS as exc:
        raise LogReadError(name, f"damaged: {type(exc).__name__}: {exc}") from exc


def read_finished(
    source: Path | str | IO[bytes], *, topics: Iterable[str] | None = None
) -> Iterator[LoggedMessage]:
    """Messages of a finished log through its index, in log-time order.

    Raises
    ------
    LogReadError
        The file is not MCAP, has no summary/footer (cut short), or is damaged.
    """
    name = _name_of(source)
    if isinstance(source, Path | str):
        try:
            f = open(source, "rb")  # noqa: SIM115 - closed below, after the generator ends
        except OSError as exc:
            raise LogReadError(name, f"cannot open: {exc.strerror or exc}") from exc
        with f:
            yield from _read_finished(name, f, topics)
    else:
        yield from _read_finished(name, source, topics)


def read_log_metadata(source: Path | str | IO[bytes]) -> Mapping[str, Mapping[str, str]]:
    """The MCAP Metadata records of a log (finished or not), by name, without decoding messages."""
    reader = StreamLogReader(source, topics=())
    for _ in reader:
        pass
    return reader.summary.metadata
