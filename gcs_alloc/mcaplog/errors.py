"""Errors of the MCAP log adapter (all under :class:`gcs_alloc.errors.GcsAllocError`)."""

from __future__ import annotations

from gcs_alloc.errors import GcsAllocError

__all__ = ["LogReadError", "LogStateError", "McapLogError", "RecordError"]


class McapLogError(GcsAllocError):
    """Root of the MCAP log errors."""


class LogStateError(McapLogError, RuntimeError):
    """The writer was used out of its lifecycle (our fault): e.g. write before start."""


class LogReadError(McapLogError):
    """A log cannot be read: not MCAP, corrupt (not merely cut short), or not one of ours.

    Attributes
    ----------
    path : str
        The file (or ``"<stream>"``).
    offset : int | None
        Byte offset where reading failed, when known.
    """

    def __init__(self, path: str, message: str, offset: int | None = None) -> None:
        self.path = path
        self.offset = offset
        where = "" if offset is None else f" at byte {offset}"
        super().__init__(f"{path}{where}: {message}")


class RecordError(McapLogError, ValueError):
    """A logged record does not have the shape its schema says, or cannot be rebuilt.

    Attributes
    ----------
    topic : str
        The record's topic (e.g. ``"/alloc/input"``), or its schema name.
    decision_id : int | None
        The record's decision id, when it has one that could be read.
    """

    def __init__(self, topic: str, decision_id: int | None, message: str) -> None:
        self.topic = topic
        self.decision_id = decision_id
        which = "" if decision_id is None else f" decision {decision_id}"
        super().__init__(f"{topic}{which}: {message}")
