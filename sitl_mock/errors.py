"""Errors raised by sitl_mock.

One root type, :class:`SitlMockError`; configuration problems name the key (and file) at fault.
The mock never raises on what a peer sends it: a malformed or unexpected message from the GCS is
answered on the wire (an error ACK) or ignored, as an autopilot would.
"""

from __future__ import annotations


class SitlMockError(Exception):
    """Root of every error raised by sitl_mock."""


class ConfigError(SitlMockError, ValueError):
    """A scenario, option or API argument is invalid; the message names the key at fault."""


class FleetError(SitlMockError, RuntimeError):
    """The fleet was misused (e.g. started twice, or asked for a vehicle it does not have)."""
