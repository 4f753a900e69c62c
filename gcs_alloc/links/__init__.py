"""Links: the only part of gcs-alloc that touches sockets.

``endpoints`` parses pymavlink-style connection strings; ``mavlink_link`` is the asyncio UDP/TCP
adapter (MAVLink 2 framing, arrival times, bad packets counted); ``signing`` is MAVLink 2 signing
and the fleet allowlist as a sans-I/O filter the adapter applies; ``driver`` runs the sans-I/O
mission client over a link with a real clock.
"""

from gcs_alloc.links.driver import (
    VerifiedUpload,
    clear_mission,
    download_mission,
    run_client,
    upload_and_verify,
    upload_mission,
)
from gcs_alloc.links.endpoints import Endpoint, LinkKind, parse_connection_string
from gcs_alloc.links.mavlink_link import LinkStats, MavlinkLink, Received, open_link
from gcs_alloc.links.signing import (
    IncomingFilter,
    LinkSigning,
    OutgoingSigner,
    RejectReason,
    SigningKey,
    SigningMode,
    load_key_file,
    parse_key,
)

__all__ = [
    "Endpoint",
    "IncomingFilter",
    "LinkKind",
    "LinkSigning",
    "LinkStats",
    "MavlinkLink",
    "OutgoingSigner",
    "Received",
    "RejectReason",
    "SigningKey",
    "SigningMode",
    "VerifiedUpload",
    "clear_mission",
    "download_mission",
    "load_key_file",
    "open_link",
    "parse_connection_string",
    "parse_key",
    "run_client",
    "upload_and_verify",
    "upload_mission",
]
