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
