"""MAVLink 2 message signing and the fleet allowlist, as a sans-I/O filter over parsed frames.

What this is for: the link adapter hands every parsed message to :meth:`IncomingFilter.check`
(with the wall-clock time) and drops the ones it rejects, counting them by
:class:`RejectReason`; :class:`OutgoingSigner` stamps the signing state of the pymavlink encoder
before each pack, so outgoing frames carry spec timestamps. :func:`load_key_file` reads the
32-byte secret key.

What it must not do: open sockets, read a clock (times are passed in), or log a key, a signature
or a SETUP_SIGNING message (whose payload *is* a key). :class:`SigningKey` hides its bytes from
``repr``/``str`` so that a stray log line or traceback cannot leak it.

Theory of operation (MAVLink 2 signing, https://mavlink.io/en/guide/message_signing.html):

* A signed frame has ``incompat_flags & 0x01`` and a 13-byte trailer after the CRC: link id (1
  byte), timestamp (48 bit little endian, units of 10 us since 2015-01-01 00:00 UTC) and
  signature = first 6 bytes of SHA-256(key + frame up to and including the timestamp).
* The receiver keeps the last timestamp of each stream (link id, system id, component id) and
  rejects a timestamp that does not increase (a replay, a duplicate or a reordered packet). A
  stream never seen before is accepted only if its timestamp is at most one minute behind the
  local time.
* Unlike pymavlink's ``MAVLink.check_signature``, the signature is verified *before* the stream's
  timestamp is recorded: there, one forged frame with a timestamp far in the future makes every
  later genuine frame of that stream look like a replay, and junk frames grow the stream table.
  Here only correctly signed frames touch it.
* The allowlist is checked first (cheapest): a frame from a system id outside the fleet is dropped
  whatever its signature, and never costs a hash.
* Incoming SETUP_SIGNING is always dropped: a GCS has no business receiving a key, and dropping it
  here guarantees it never reaches a subscriber that logs raw telemetry.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import struct
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError

__all__ = [
    "KEY_LENGTH",
    "IncomingFilter",
    "LinkSigning",
    "OutgoingSigner",
    "RejectReason",
    "SigningKey",
    "SigningMode",
    "load_key_file",
    "parse_key",
    "signing_timestamp",
]

_log = logging.getLogger(__name__)

KEY_LENGTH: Final = 32
#: 1 January 2015 00:00:00 UTC as a Unix time: the epoch of MAVLink 2 signing timestamps.
SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400
#: Timestamp units per second (the timestamp counts 10 microseconds).
TICKS_PER_S: Final = 100_000
#: A new stream may start at most this many ticks (one minute) behind the local timestamp.
NEW_STREAM_MAX_LAG_TICKS: Final = 60 * TICKS_PER_S
_SIGNATURE_BLOCK_LEN: Final = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN  # 13
_IFLAG_SIGNED: Final = mavlink2.MAVLINK_IFLAG_SIGNED
_MAX_TIMESTAMP: Final = (1 << 48) - 1
_SETUP_SIGNING_ID: Final = mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING


class SigningMode(StrEnum):
    """What a link does about signatures."""

    OFF = "off"
    """No checks; outgoing frames unsigned. Signed incoming frames pass unchecked."""
    REQUIRE = "require"
    """Only correctly signed, fresh frames pass; unsigned and badly signed are dropped."""
    ACCEPT_UNSIGNED = "accept-unsigned"
    """Unsigned frames pass (counted); signed frames must still be correct and fresh."""


class RejectReason(StrEnum):
    """Why an incoming frame was dropped (the keys of ``LinkStats.rejected``)."""

    NOT_ALLOWED = "not_allowed"
    """Its system id is not in the fleet allowlist."""
    UNSIGNED = "unsigned"
    """No signature (or a MAVLink 1 frame) on a link that requires one."""
    BAD_SIGNATURE = "bad_signature"
    """The signature does not match our key: a wrong key, or a frame altered in transit."""
    REPLAY = "replay"
    """Correctly signed but its timestamp does not increase on its stream (replay, duplicate or
    reordered packet)."""
    STALE_STREAM = "stale_stream"
    """Correctly signed, from a stream not seen before, but more than a minute behind our time."""
    SETUP_SIGNING = "setup_signing"
    """A SETUP_SIGNING message: it carries a key; never passed on."""


class SigningKey:
    """A 32-byte MAVLink 2 secret key. Its bytes never appear in ``repr`` or ``str``.

    Equality compares the bytes in constant time; the key is not hashable on purpose (it should
    not end up as a dict key or in a set that someone might print).
    """

    __slots__ = ("_secret", "_source")

    def __init__(self, secret: bytes, *, source: str = "<memory>") -> None:
        if not isinstance(secret, bytes | bytearray) or len(secret) != KEY_LENGTH:
            raise InputError(f"signing key from {source}: expected {KEY_LENGTH} bytes")
        self._secret = bytes(secret)
        self._source = source

    @property
    def secret(self) -> bytes:
        """The raw key (hand it to the codec; never log it)."""
        return self._secret

    @property
    def source(self) -> str:
        """Where the key came from (a file name; safe to log)."""
        return self._source

    @property
    def fingerprint(self) -> str:
        """8 hex digits of SHA-256(SHA-256(key)): tells keys apart in logs, reveals nothing."""
        return hashlib.sha256(hashlib.sha256(self._secret).digest()).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SigningKey(source={self._source!r}, fingerprint={self.fingerprint!r})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SigningKey):
            return NotImplemented
        return hmac.compare_digest(self._secret, other._secret)

    __hash__ = None  # type: ignore[assignment]


def parse_key(data: bytes, *, source: str = "<memory>") -> SigningKey:
    """A key from the contents of a key file: exactly 32 raw bytes, or 64 hex digits.

    Hex may be upper or lower case, with surrounding whitespace (a trailing newline) and an
    optional ``0x`` prefix. The error never quotes the contents.

    Examples
    --------
    >>> parse_key(b"00" * 32 + b"\\n").secret == bytes(32)
    True
    """
    if len(data) == KEY_LENGTH:
        return SigningKey(data, source=source)
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        raise InputError(
            f"key file {source}: expected {KEY_LENGTH} raw bytes or {2 * KEY_LENGTH} hex digits, "
            f"got {len(data)} bytes that are not text"
        ) from None
    text = text.removeprefix("0x").removeprefix("0X")
    if len(text) != 2 * KEY_LENGTH:
        raise InputError(
            f"key file {source}: expected {KEY_LENGTH} raw bytes or {2 * KEY_LENGTH} hex digits, "
            f"got {len(data)} bytes ({len(text)} characters of text)"
        )
    try:
        secret = bytes.fromhex(text)
    except ValueError:
        raise InputError(
            f"key file {source}: {2 * KEY_LENGTH} characters but not all are hex digits"
        ) from None
    return SigningKey(secret, source=source)


def load_key_file(path: str | os.PathLike[str]) -> SigningKey:
    """Read a key file (see :func:`parse_key`).

    A key readable by group or others is accepted, with a warning in the log (the path only).

    Raises
    ------
    InputError
        Missing, unreadable, or malformed file, naming the file and what was expected.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise InputError(f"key file {p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"key file {p}: is a directory, expected a file") from None
    except OSError as exc:
        raise InputError(f"key file {p}: cannot read ({exc.strerror})") from None
    key = parse_key(data, source=str(p))
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        _log.warning("signing key file %s is accessible to group/others; chmod 600 it", p)
    return key


def signing_timestamp(unix_time_s: float) -> int:
    """The MAVLink 2 signing timestamp (10 us ticks since 2015-01-01 UTC) of a Unix time."""
    ticks = int((unix_time_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)
    return min(max(ticks, 0), _MAX_TIMESTAMP)


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkSigning:
    """The signing settings of one link.

    Parameters
    ----------
    mode : SigningMode
    key : SigningKey | None
        Required unless ``mode`` is OFF.
    sign_outgoing : bool
        Sign what we send (ignored when OFF).
    link_id : int
        The link id (0..255) in our outgoing signatures; each link of ours should have its own.
    """

    mode: SigningMode = SigningMode.OFF
    key: SigningKey | None = None
    sign_outgoing: bool = True
    link_id: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.mode, SigningMode):
            raise InputError(f"LinkSigning.mode must be a SigningMode, got {self.mode!r}")
        if self.mode is not SigningMode.OFF and self.key is None:
            raise InputError(f"LinkSigning: mode {self.mode.value!r} needs a key")
        if isinstance(self.link_id, bool) or not isinstance(self.link_id, int) or not (
            0 <= self.link_id <= 255
        ):
            raise InputError(f"LinkSigning.link_id={self.link_id!r} must be an int in [0, 255]")

    @property
    def signs(self) -> bool:
        """True when outgoing frames are signed."""
        return self.mode is not SigningMode.OFF and self.sign_outgoing


def _frame_of(msg: Any) -> bytes:
    return bytes(msg.get_msgbuf())


def _is_signed_frame(frame: bytes) -> bool:
    return (
        len(frame) > _SIGNATURE_BLOCK_LEN + 12
        and frame[0] == mavlink2.PROTOCOL_MARKER_V2
        and bool(frame[2] & _IFLAG_SIGNED)
    )


def _msg_id(msg: Any) -> int:
    header = msg.get_header()
    return int(header.msgId) if header is not None else int(msg.get_msgId())


def _compute_signature(key: bytes, frame: bytes) -> bytes:
    return hashlib.sha256(key + frame[:-6]).digest()[:6]


StreamKey = tuple[int, int, int]
"""(link id, system id, component id) of a signed stream, as the spec keys its timestamps."""


@dataclass(slots=True)
class IncomingFilter:
    """Decides, frame by frame, what a link passes on (mutable: it remembers stream timestamps).

    Parameters
    ----------
    signing : LinkSigning
    allowed_system_ids : frozenset[int] | None
        Only these system ids pass; None passes every system id (discovery mode).

    Examples
    --------
    >>> key = SigningKey(bytes(range(32)))
    >>> tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    >>> signer = OutgoingSigner(LinkSigning(mode=SigningMode.REQUIRE, key=key))
    >>> hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    >>> signer.prepare(tx, unix_time_s=1.7e9)
    >>> [msg] = mavlink2.MAVLink(None).parse_buffer(hb.pack(tx))
    >>> rx = IncomingFilter(signing=LinkSigning(mode=SigningMode.REQUIRE, key=key),
    ...                     allowed_system_ids=frozenset({1}))
    >>> rx.check(msg, unix_time_s=1.7e9) is None   # accepted
    True
    >>> rx.check(msg, unix_time_s=1.7e9).value     # the same frame again
    'replay'
    """

    signing: LinkSigning
    allowed_system_ids: frozenset[int] | None = None
    _stream_timestamps: dict[StreamKey, int] = field(default_factory=dict)
    _unsigned_accepted: int = 0

    @property
    def unsigned_accepted(self) -> int:
        """Unsigned frames passed because the mode is ACCEPT_UNSIGNED."""
        return self._unsigned_accepted

    @property
    def streams(self) -> int:
        """Number of signed streams seen (each one correctly signed at least once)."""
        return len(self._stream_timestamps)

    def check(self, msg: Any, *, unix_time_s: float) -> RejectReason | None:
        """None when ``msg`` (a message parsed by pymavlink's generated codec) may pass, else why
        it must be dropped. ``unix_time_s`` is the wall-clock time (for the new-stream rule)."""
        if _msg_id(msg) == _SETUP_SIGNING_ID:
            return RejectReason.SETUP_SIGNING
        if (
            self.allowed_system_ids is not None
            and int(msg.get_srcSystem()) not in self.allowed_system_ids
        ):
            return RejectReason.NOT_ALLOWED
        mode = self.signing.mode
        if mode is SigningMode.OFF:
            return None
        frame = _frame_of(msg)
        if not _is_signed_frame(frame):
            if mode is SigningMode.ACCEPT_UNSIGNED:
                self._unsigned_accepted += 1
                return None
            return RejectReason.UNSIGNED
        key = self.signing.key
        assert key is not None  # LinkSigning guarantees it for modes other than OFF
        if not hmac.compare_digest(_compute_signature(key.secret, frame), frame[-6:]):
            return RejectReason.BAD_SIGNATURE
        link_id = frame[-_SIGNATURE_BLOCK_LEN]
        low, high = struct.unpack("<IH", frame[-12:-6])
        timestamp = low | (high << 32)
        stream: StreamKey = (link_id, int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        last = self._stream_timestamps.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_MAX_LAG_TICKS < signing_timestamp(unix_time_s):
                return RejectReason.STALE_STREAM
        elif timestamp <= last:
            return RejectReason.REPLAY
        self._stream_timestamps[stream] = timestamp
        return None

class OutgoingSigner:
    """Keeps a pymavlink encoder's signing state right for the spec.

    The encoder (``mavlink2.MAVLink``) signs in ``msg.pack`` when ``signing.sign_outgoing`` is
    set, with ``signing.timestamp`` and then increments it. :meth:`prepare`, called before each
    pack, moves the timestamp up to the wall clock (never back), so timestamps both follow real
    time and strictly increase on the link, even if the wall clock steps backwards.
    """

    __slots__ = ("_signing",)

    def __init__(self, signing: LinkSigning) -> None:
        self._signing = signing

    @property
    def signing(self) -> LinkSigning:
        return self._signing

    def configure(self, encoder: Any) -> None:
        """Install the key, link id and sign flag in ``encoder.signing`` (once, at start)."""
        state = encoder.signing
        if self._signing.signs:
            assert self._signing.key is not None
            state.secret_key = self._signing.key.secret
            state.link_id = self._signing.link_id
            state.sign_outgoing = True
        else:
            state.secret_key = None
            state.sign_outgoing = False
        # The encoder never parses, so pymavlink's own incoming check never runs on it.
        state.allow_unsigned_callback = None

    def prepare(self, encoder: Any, *, unix_time_s: float) -> None:
        """Call before packing a message with ``encoder`` (configures it on first use)."""
        state = encoder.signing
        if not self._signing.signs:
            if state.sign_outgoing:
                self.configure(encoder)
            return
        if state.secret_key is None:
            self.configure(encoder)
        state.timestamp = max(int(state.timestamp), signing_timestamp(unix_time_s))
