"""Links: the only part of gcs-alloc that touches sockets.

``endpoints`` parses pymavlink-style connection strings; ``mavlink_link`` is the asyncio UDP/TCP
adapter (MAVLink 2 framing, arrival times, bad packets counted); ``driver`` runs the sans-I/O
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

__all__ = [
    "Endpoint",
    "LinkKind",
    "LinkStats",
    "MavlinkLink",
    "Received",
    "VerifiedUpload",
    "clear_mission",
    "download_mission",
    "open_link",
    "parse_connection_string",
    "run_client",
    "upload_and_verify",
    "upload_mission",
]
