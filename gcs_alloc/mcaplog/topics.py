"""Topic names of the gcs-alloc MCAP log and the JSON Schema of each.

What this is for: one table that the writer, the reader, replay and the tests agree on. Every
channel is JSON-encoded (``message_encoding="json"``) with a ``jsonschema`` schema. These use Foxglove's
well-known schemas (verbatim from foxglove-sdk, :mod:`gcs_alloc.mcaplog.foxglove_schemas`), so
that the log opens on Foxglove's Map, 3D and Log panels (:mod:`gcs_alloc.mcaplog.foxglove`
builds them):

* ``/vehicle/<sysid>/<compid>/location`` - ``foxglove.LocationFix``: latitude/longitude (deg),
  altitude (m), ``position_covariance`` float64[9] ENU m^2 row-major, ``position_covariance_type``
  0..3 (UNKNOWN, APPROXIMATED, DIAGONAL_KNOWN, KNOWN) by covariance source, ``timestamp``
  {sec, nsec}, ``frame_id`` ``vehicle_<sysid>``.
* ``/tasks`` - ``foxglove.GeoJSON``: one ``geojson`` string (the task points).
* ``/plan`` - ``foxglove.GeoJSON``: each decision's plan (assignment lines, 1σ/2σ ellipses of
  every vehicle's horizontal covariance and of uncertain tasks).
* ``/log`` - ``foxglove.Log``: every daemon event (beside ``/daemon/events``), its level by kind.
* ``/scene`` - ``foxglove.SceneUpdate`` in the local ENU frame ``local_enu``: tasks, vehicles
  and their covariance ellipsoids, assignment lines.
* ``/tf`` - ``foxglove.FrameTransforms``: ``local_enu`` → ``vehicle_<sysid>``.

and our own ``gcs_alloc.*`` topics: raw telemetry as it arrived, the allocation input, the
decision, each upload's result, daemon events, and each vehicle's decoded state
(``/vehicle/<sysid>/<compid>/state``: mode, armed, battery, fix, covariance source). Each carries one record type of
:mod:`gcs_alloc.mcaplog.messages` and registers the JSON Schema generated from it
(:mod:`gcs_alloc.mcaplog.schema`). Their required fields are the contract replay relies on;
extra fields are allowed (``additionalProperties`` is left open) so the daemon can add detail
without a schema bump. Changing a required field means bumping :data:`LOG_SCHEMA_VERSION`
(and saying in :data:`READABLE_LOG_SCHEMA_VERSIONS` which older ones still read).

What it must not do: write files, or know how the allocation core computes anything.

Times inside messages: ``*_monotonic_s`` are the daemon's injected monotonic clock (what the
telemetry and allocation code ran on; replay feeds them back), Foxglove ``timestamp`` is wall
time. The MCAP record's ``log_time``/``publish_time`` are int nanoseconds (see ``writer``).
"""

from __future__ import annotations

import base64
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Final

from gcs_alloc.errors import InputError
from gcs_alloc.mcaplog import foxglove_schemas
from gcs_alloc.mcaplog.messages import (
    AllocationInputRecord,
    DaemonEventRecord,
    DecisionRecord,
    RawTelemetryRecord,
    RouteDecisionRecord,
    UploadResultRecord,
    VehicleStatusRecord,
)
from gcs_alloc.mcaplog.schema import JsonRecord

__all__ = [
    "ALLOCATION_INPUT",
    "DAEMON_EVENTS",
    "DECISION",
    "LOG",
    "LOG_METADATA_NAME",
    "LOG_SCHEMA_VERSION",
    "MESSAGE_ENCODING",
    "PLAN_GEOJSON",
    "RAW_TELEMETRY",
    "READABLE_LOG_SCHEMA_VERSIONS",
    "ROUTES",
    "SCENE",
    "SCHEMA_ENCODING",
    "SETUP_SIGNING_MSGID",
    "STATIC_TOPICS",
    "TASKS_GEOJSON",
    "TRANSFORMS",
    "UPLOAD_RESULT",
    "PositionCovarianceType",
    "Topic",
    "contains_setup_signing",
    "geojson_message",
    "location_fix_message",
    "parse_vehicle_location_topic",
    "raw_telemetry_json",
    "raw_telemetry_message",
    "raw_telemetry_record",
    "topic_for",
    "vehicle_location_topic",
    "vehicle_state_topic",
]

LOG_SCHEMA_VERSION: Final = 2
"""Version of the set of topics and required fields below, recorded in the log's metadata.

2: the core decision's ``gamma_s``/``sigma_s`` may be null (the paper's framework runs only where
asked) and the Γs "confidence" gave way to calibrated probabilities (issue 13)."""

READABLE_LOG_SCHEMA_VERSIONS: Final = frozenset({1, LOG_SCHEMA_VERSION})
"""The versions this version reads: a log of schema 1 reads as
:mod:`gcs_alloc.mcaplog.messages` says under "Older logs"."""

LOG_METADATA_NAME: Final = "gcs_alloc"
"""Name of the MCAP Metadata record holding ``log_schema_version`` and ``software_version``."""

MESSAGE_ENCODING: Final = "json"
SCHEMA_ENCODING: Final = "jsonschema"

SETUP_SIGNING_MSGID: Final = 256
"""MAVLink SETUP_SIGNING carries a signing key: it never goes into a log."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Topic:
    """A channel of the log: topic name, schema name and its JSON Schema.

    ``record`` is the record type of our own topics (the schema is generated from it); ``None``
    for the Foxglove topics, whose schemas are Foxglove's.
    """

    name: str
    schema_name: str
    schema: Mapping[str, Any]
    record: type[JsonRecord] | None = None

    @classmethod
    def of_record(cls, name: str, record: type[JsonRecord]) -> Topic:
        """The topic ``name`` carrying ``record``: its schema name and generated schema."""
        if record.SCHEMA_NAME is None:
            raise InputError(f"{record.__name__} is not a top-level record (no SCHEMA_NAME)")
        return cls(name=name, schema_name=record.SCHEMA_NAME, schema=record.json_schema(),
                   record=record)

    def schema_bytes(self) -> bytes:
        """The schema as stored in the MCAP Schema record (UTF-8 JSON, keys sorted)."""
        return json.dumps(self.schema, sort_keys=True, separators=(",", ":")).encode("utf-8")


class PositionCovarianceType(IntEnum):
    """foxglove.PositionCovarianceType."""

    UNKNOWN = 0
    APPROXIMATED = 1
    DIAGONAL_KNOWN = 2
    KNOWN = 3


# --- schemas -------------------------------------------------------------------------------------

# Foxglove's schemas, verbatim from foxglove-sdk (gcs_alloc/mcaplog/foxglove_schemas).
LOCATION_FIX_SCHEMA: Final[Mapping[str, Any]] = foxglove_schemas.load("LocationFix")
GEOJSON_SCHEMA: Final[Mapping[str, Any]] = foxglove_schemas.load("GeoJSON")
LOG_SCHEMA: Final[Mapping[str, Any]] = foxglove_schemas.load("Log")
SCENE_UPDATE_SCHEMA: Final[Mapping[str, Any]] = foxglove_schemas.load("SceneUpdate")
FRAME_TRANSFORMS_SCHEMA: Final[Mapping[str, Any]] = foxglove_schemas.load("FrameTransforms")

# Our own schemas: generated from the record types (gcs_alloc.mcaplog.messages), never by hand.
RAW_TELEMETRY_SCHEMA: Final[Mapping[str, Any]] = RawTelemetryRecord.json_schema()
ALLOCATION_INPUT_SCHEMA: Final[Mapping[str, Any]] = AllocationInputRecord.json_schema()
DECISION_SCHEMA: Final[Mapping[str, Any]] = DecisionRecord.json_schema()
UPLOAD_RESULT_SCHEMA: Final[Mapping[str, Any]] = UploadResultRecord.json_schema()
DAEMON_EVENT_SCHEMA: Final[Mapping[str, Any]] = DaemonEventRecord.json_schema()
VEHICLE_STATUS_SCHEMA: Final[Mapping[str, Any]] = VehicleStatusRecord.json_schema()

TASKS_GEOJSON: Final = Topic(name="/tasks", schema_name="foxglove.GeoJSON", schema=GEOJSON_SCHEMA)
RAW_TELEMETRY: Final = Topic.of_record("/telemetry/raw", RawTelemetryRecord)
ALLOCATION_INPUT: Final = Topic.of_record("/alloc/input", AllocationInputRecord)
DECISION: Final = Topic.of_record("/alloc/decision", DecisionRecord)
ROUTES: Final = Topic.of_record("/alloc/routes", RouteDecisionRecord)
UPLOAD_RESULT: Final = Topic.of_record("/mission/upload", UploadResultRecord)
DAEMON_EVENTS: Final = Topic.of_record("/daemon/events", DaemonEventRecord)
PLAN_GEOJSON: Final = Topic(name="/plan", schema_name="foxglove.GeoJSON", schema=GEOJSON_SCHEMA)
LOG: Final = Topic(name="/log", schema_name="foxglove.Log", schema=LOG_SCHEMA)
SCENE: Final = Topic(name="/scene", schema_name="foxglove.SceneUpdate", schema=SCENE_UPDATE_SCHEMA)
TRANSFORMS: Final = Topic(name="/tf", schema_name="foxglove.FrameTransforms",
                          schema=FRAME_TRANSFORMS_SCHEMA)

STATIC_TOPICS: Final = (
    TASKS_GEOJSON,
    RAW_TELEMETRY,
    ALLOCATION_INPUT,
    DECISION,
    ROUTES,
    UPLOAD_RESULT,
    DAEMON_EVENTS,
    PLAN_GEOJSON,
    LOG,
    SCENE,
    TRANSFORMS,
)
"""Every topic with a fixed name (per-vehicle location topics come from :func:`topic_for`)."""

_VEHICLE_TOPIC_RE: Final = re.compile(r"^/vehicle/(\d{1,3})/(\d{1,3})/(location|state)$")


def _check_id(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise InputError(f"{name} must be an integer in 0..255, got {value!r}")
    return value


def vehicle_location_topic(sysid: int, compid: int) -> Topic:
    """The ``foxglove.LocationFix`` topic of one vehicle: ``/vehicle/<sysid>/<compid>/location``."""
    s = _check_id("sysid", sysid)
    c = _check_id("compid", compid)
    return Topic(
        name=f"/vehicle/{s}/{c}/location",
        schema_name="foxglove.LocationFix",
        schema=LOCATION_FIX_SCHEMA,
    )


def vehicle_state_topic(sysid: int, compid: int) -> Topic:
    """The ``gcs_alloc.VehicleStatus`` topic of one vehicle: ``/vehicle/<sysid>/<compid>/state``."""
    s = _check_id("sysid", sysid)
    c = _check_id("compid", compid)
    return Topic(name=f"/vehicle/{s}/{c}/state", schema_name="gcs_alloc.VehicleStatus",
                 schema=VEHICLE_STATUS_SCHEMA, record=VehicleStatusRecord)


def _parse_vehicle_topic(name: str) -> tuple[int, int, str] | None:
    m = _VEHICLE_TOPIC_RE.match(name)
    if m is None:
        return None
    sysid, compid = int(m.group(1)), int(m.group(2))
    if sysid > 255 or compid > 255:
        return None
    return sysid, compid, m.group(3)


def parse_vehicle_location_topic(name: str) -> tuple[int, int] | None:
    """(sysid, compid) of a vehicle location topic name, ``None`` for any other topic."""
    m = _VEHICLE_TOPIC_RE.match(name)
    if m is None or m.group(3) != "location":
        return None
    sysid, compid = int(m.group(1)), int(m.group(2))
    if sysid > 255 or compid > 255:
        return None
    return sysid, compid


def topic_for(name: str) -> Topic | None:
    """The :class:`Topic` of a topic name in our logs, ``None`` if it is not one of ours."""
    for t in STATIC_TOPICS:
        if t.name == name:
            return t
    parsed = _parse_vehicle_topic(name)
    if parsed is None:
        return None
    sysid, compid, kind = parsed
    return (vehicle_location_topic(sysid, compid) if kind == "location"
            else vehicle_state_topic(sysid, compid))


# --- message builders ----------------------------------------------------------------------------


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    return v


def location_fix_message(
    *,
    timestamp_ns: int,
    frame_id: str,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    cov_enu_m2: Sequence[Sequence[float]] | Any,
    cov_type: PositionCovarianceType = PositionCovarianceType.KNOWN,
) -> dict[str, Any]:
    """A ``foxglove.LocationFix`` message dict.

    Parameters
    ----------
    timestamp_ns
        Wall time of the fix, int nanoseconds since the UNIX epoch (Foxglove shows it).
    cov_enu_m2
        3x3 covariance in m^2 on the ENU axes at the fix (nested sequences or a numpy array);
        stored row-major as float64[9].
    """
    if isinstance(timestamp_ns, bool) or not isinstance(timestamp_ns, int) or timestamp_ns < 0:
        raise InputError(f"timestamp_ns must be a non-negative int, got {timestamp_ns!r}")
    tolist = getattr(cov_enu_m2, "tolist", None)  # a numpy array: its floats in one call
    rows = tolist() if callable(tolist) else [list(r) for r in cov_enu_m2]
    if len(rows) != 3 or any(not isinstance(r, list) or len(r) != 3 for r in rows):
        raise InputError("cov_enu_m2 must be 3x3")
    values = [x for row in rows for x in row]
    flat = [float(x) for x in values]
    if not all(map(math.isfinite, flat)):  # the names only for the error (a location a second)
        for i, x in enumerate(values):
            _finite(f"cov_enu_m2[{i // 3}][{i % 3}]", x)
    sec, nsec = divmod(timestamp_ns, 1_000_000_000)
    return {
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_id": frame_id,
        "latitude": _finite("lat_deg", lat_deg),
        "longitude": _finite("lon_deg", lon_deg),
        "altitude": _finite("alt_m", alt_m),
        "position_covariance": flat,
        "position_covariance_type": int(PositionCovarianceType(cov_type)),
    }


def geojson_message(feature_collection: Mapping[str, Any]) -> dict[str, Any]:
    """A ``foxglove.GeoJSON`` message: the GeoJSON object serialised into one string."""
    if feature_collection.get("type") not in (
        "FeatureCollection",
        "Feature",
        "Point",
        "LineString",
        "Polygon",
        "MultiPoint",
        "MultiLineString",
        "MultiPolygon",
        "GeometryCollection",
    ):
        raise InputError(f"not a GeoJSON object: type {feature_collection.get('type')!r}")
    return {"geojson": json.dumps(feature_collection, separators=(",", ":"), allow_nan=False)}


def _walk_frames(data: bytes) -> list[int] | None:
    """Message ids of ``data`` read as back-to-back MAVLink frames, ``None`` if it is not that."""
    ids: list[int] = []
    i = 0
    while i < len(data):
        if data[i] == 0xFD and i + 10 <= len(data):
            signed = data[i + 2] & 0x01
            ids.append(int.from_bytes(data[i + 7 : i + 10], "little"))
            i += 10 + data[i + 1] + 2 + (13 if signed else 0)
        elif data[i] == 0xFE and i + 6 <= len(data):
            ids.append(data[i + 5])
            i += 6 + data[i + 1] + 2
        else:
            return None
    return ids if i == len(data) else None


def contains_setup_signing(data: bytes) -> bool:
    """True if ``data`` holds, or may hold, a MAVLink 2 SETUP_SIGNING frame (msgid 256).

    ``data`` that reads as back-to-back MAVLink frames (one packet, or a datagram of several) is
    judged by its frame headers. Anything else is scanned at every MAVLink 2 start byte (0xFD):
    a false positive there only drops a record of unparseable bytes, a false negative would leak
    a key.
    """
    ids = _walk_frames(data)
    if ids is not None:
        return SETUP_SIGNING_MSGID in ids
    marker = SETUP_SIGNING_MSGID.to_bytes(3, "little")
    start = data.find(b"\xfd")
    while start != -1:
        if data[start + 7 : start + 10] == marker:
            return True
        start = data.find(b"\xfd", start + 1)
    return False


def _frame_ids(data: bytes) -> tuple[int, int, int] | None:
    """(sysid, compid, msgid) of a single MAVLink frame at the start of ``data``."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[5], data[6], int.from_bytes(data[7:10], "little")
    if len(data) >= 6 and data[0] == 0xFE:
        return data[3], data[4], data[5]
    return None


def raw_telemetry_record(
    *, data: bytes, link: str, arrival_monotonic_s: float, msg_name: str | None = None
) -> RawTelemetryRecord | None:
    """A ``gcs_alloc.RawTelemetry`` record, or ``None`` for bytes that must not be logged.

    ``None`` when ``data`` holds a SETUP_SIGNING frame: its payload is the signing key.
    ``sysid``/``compid``/``msgid`` are read from the frame header when ``data`` starts with one.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise InputError(f"data must be bytes, got {type(data).__name__}")
    raw = bytes(data)
    if contains_setup_signing(raw):
        return None
    ids = _frame_ids(raw)
    sysid, compid, msgid = (None, None, None) if ids is None else ids
    return RawTelemetryRecord(
        link=link,
        arrival_monotonic_s=_finite("arrival_monotonic_s", arrival_monotonic_s),
        data_b64=base64.b64encode(raw).decode("ascii"),
        sysid=sysid, compid=compid, msgid=msgid, msg_name=msg_name,
    )


def raw_telemetry_message(
    *, data: bytes, link: str, arrival_monotonic_s: float, msg_name: str | None = None
) -> dict[str, Any] | None:
    """:func:`raw_telemetry_record` as the JSON-ready dict the writer encodes."""
    record = raw_telemetry_record(data=data, link=link, arrival_monotonic_s=arrival_monotonic_s,
                                  msg_name=msg_name)
    return None if record is None else record.to_json()


#: JSON strings of link and message names as ``json.dumps`` writes them, kept as they are met
#: (a daemon has a few links and a few hundred message names): bounded, see ``_json_str``.
_JSON_STRINGS: dict[str, bytes] = {}
_JSON_STRINGS_MAX: Final = 4096


def _json_str(text: str) -> bytes:
    out = _JSON_STRINGS.get(text)
    if out is None:
        out = json.dumps(text).encode("utf-8")
        if len(_JSON_STRINGS) < _JSON_STRINGS_MAX:
            _JSON_STRINGS[text] = out
    return out


def raw_telemetry_json(
    *, data: bytes, link: str, arrival_monotonic_s: float, msg_name: str | None = None
) -> bytes | None:
    """:func:`raw_telemetry_message` as the writer encodes it, byte for byte, without building
    the record and its dict (the daemon logs every packet it receives: this is its hot path).

    ``None`` for a SETUP_SIGNING frame, as :func:`raw_telemetry_record`; the same checks
    (``data`` bytes, a finite arrival time).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise InputError(f"data must be bytes, got {type(data).__name__}")
    raw = bytes(data)
    if contains_setup_signing(raw):
        return None
    arrival = _finite("arrival_monotonic_s", arrival_monotonic_s)
    parts = [b'{"link":', _json_str(link), b',"arrival_monotonic_s":',
             float.__repr__(arrival).encode("ascii"), b',"data_b64":"',
             base64.b64encode(raw), b'"']
    ids = _frame_ids(raw)
    if ids is not None:
        parts.append(b',"sysid":%d,"compid":%d,"msgid":%d' % ids)
    if msg_name is not None:
        parts += (b',"msg_name":', _json_str(msg_name))
    parts.append(b"}")
    return b"".join(parts)
