"""Connection strings (pymavlink style) parsed into values.

What this is for: ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` and ``tcp:HOST:PORT`` from the config
become a validated :class:`Endpoint`; the link adapter opens it. Parsing only: no sockets here.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from gcs_alloc.errors import InputError

__all__ = ["Endpoint", "LinkKind", "parse_connection_string"]


class LinkKind(Enum):
    """How a link reaches its peer."""

    UDPIN = "udpin"
    """Bind HOST:PORT and answer whoever sends to it (learns peers from their packets)."""
    UDPOUT = "udpout"
    """Send to HOST:PORT from an ephemeral port and listen for replies there."""
    TCP = "tcp"
    """Connect to a TCP server at HOST:PORT; reconnect when it drops."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Endpoint:
    """A parsed connection string."""

    kind: LinkKind
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind.value}:{self.host}:{self.port}"


def parse_connection_string(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``tcp:HOST:PORT``.

    ``udp:`` is pymavlink's alias of ``udpin:``; a ``://`` after the scheme (MAVSDK style) is
    accepted too. Port 0 is allowed for ``udpin`` (bind any free port; see
    ``MavlinkLink.local_address``).

    Raises
    ------
    InputError
        Naming the string and what is wrong with it.

    Examples
    --------
    >>> parse_connection_string("udpin:127.0.0.1:14550")
    Endpoint(kind=<LinkKind.UDPIN: 'udpin'>, host='127.0.0.1', port=14550)
    """
    if not isinstance(text, str):
        raise InputError(f"connection string must be a str, got {text!r}")
    scheme, sep, rest = text.strip().partition(":")
    if not sep:
        raise InputError(f"connection string {text!r}: expected SCHEME:HOST:PORT")
    rest = rest.removeprefix("//")
    scheme = scheme.lower()
    if scheme == "udp":
        scheme = "udpin"
    try:
        kind = LinkKind(scheme)
    except ValueError:
        names = ", ".join(k.value for k in LinkKind)
        raise InputError(
            f"connection string {text!r}: unsupported scheme {scheme!r} (supported: {names})"
        ) from None
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise InputError(f"connection string {text!r}: expected {scheme}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(
            f"connection string {text!r}: port {port_text!r} is not a number"
        ) from None
    low = 0 if kind is LinkKind.UDPIN else 1
    if not low <= port <= 65535:
        raise InputError(f"connection string {text!r}: port {port} is outside [{low}, 65535]")
    return Endpoint(kind=kind, host=host, port=port)
