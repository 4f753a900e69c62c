"""The root of every error gcs-alloc raises on purpose.

Callers catch :class:`GcsAllocError` to tell our refusals from bugs; the subclasses say whose
fault it is (bad input, bad config, a misbehaving peer).
"""

from __future__ import annotations


class GcsAllocError(Exception):
    """Root of all errors raised deliberately by gcs-alloc."""


class InputError(GcsAllocError, ValueError):
    """The caller's input is invalid; the message names the item and the field."""


class ProtocolError(GcsAllocError):
    """A MAVLink protocol exchange went wrong; the subclass says whose fault it was."""


class LocalProtocolError(ProtocolError):
    """We misused a protocol state machine (e.g. started a transfer while one is running)."""


class RemoteProtocolError(ProtocolError):
    """The peer broke the protocol, refused the operation, or stopped answering."""


class ConfigError(GcsAllocError):
    """A configuration file is invalid.

    Carries the file, the key path in it (``tasks[2].lat_deg``; a TOML syntax error gives its line
    and column instead) and what was expected; ``str()`` is ``FILE: KEY: PROBLEM``.
    """

    def __init__(self, file: str, key: str, problem: str) -> None:
        super().__init__(f"{file}: {key}: {problem}")
        self.file = file
        self.key = key
        self.problem = problem

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str, str]]:
        return (type(self), (self.file, self.key, self.problem))


class LinkError(GcsAllocError):
    """A MAVLink link could not be opened (port in use, address not available, unknown host);
    the message names the link."""
