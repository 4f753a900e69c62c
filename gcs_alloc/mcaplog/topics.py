"""Topic names of the gcs-alloc MCAP log and the JSON Schema of each.

What this is for: one table that the writer, the reader, replay and the tests agree on. Every
channel is JSON-encoded (``message_encoding="json"``) with a ``jsonschema`` schema. Two topics use
Foxglove's well-known schemas so that the log opens on Foxglove's map:

* ``/vehicle/<sysid>/<compid>/location`` - ``foxglove.LocationFix``: latitude/longitude (deg),
  altitude (m), ``position_covariance`` float64[9] ENU m^2 row-major, ``position_covariance_type``
  0..3 (UNKNOWN, APPROXIMATED, DIAGONAL_KNOWN, KNOWN), ``timestamp`` {sec, nsec}, ``frame_id``.
* ``/tasks`` - ``foxglove.GeoJSON``: one ``geojson`` string (tasks and assignment lines).

and our own ``gcs_alloc.*`` schemas: raw telemetry as it arrived, the allocation input, the
decision, each upload's result, and daemon events. Their required fields are the contract replay
relies on; extra fields are allowed (``additionalProperties`` is left open) so the daemon can add
detail without a schema bump. Changing a required field means bumping :data:`LOG_SCHEMA_VERSION`.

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

__all__ = [
    "ALLOCATION_INPUT",
    "DAEMON_EVENTS",
    "DECISION",
    "LOG_METADATA_NAME",
    "LOG_SCHEMA_VERSION",
    "MESSAGE_ENCODING",
    "RAW_TELEMETRY",
    "SCHEMA_ENCODING",
    "SETUP_SIGNING_MSGID",
    "STATIC_TOPICS",
    "TASKS_GEOJSON",
    "UPLOAD_RESULT",
    "PositionCovarianceType",
    "Topic",
    "contains_setup_signing",
    "geojson_message",
    "location_fix_message",
    "parse_vehicle_location_topic",
    "raw_telemetry_message",
    "topic_for",
    "vehicle_location_topic",
]

LOG_SCHEMA_VERSION: Final = 1
"""Version of the set of topics and required fields below, recorded in the log's metadata."""

LOG_METADATA_NAME: Final = "gcs_alloc"
"""Name of the MCAP Metadata record holding ``log_schema_version`` and ``software_version``."""

MESSAGE_ENCODING: Final = "json"
SCHEMA_ENCODING: Final = "jsonschema"

SETUP_SIGNING_MSGID: Final = 256
"""MAVLink SETUP_SIGNING carries a signing key: it never goes into a log."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Topic:
    """A channel of the log: topic name, schema name and its JSON Schema."""

    name: str
    schema_name: str
    schema: Mapping[str, Any]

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

_NUMBER: Final = {"type": "number"}
_INT: Final = {"type": "integer"}
_STR: Final = {"type": "string"}
_ID: Final = {"type": ["string", "integer"]}
_VEC3: Final = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}
_VEC23: Final = {"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 3}
_MATRIX: Final = {"type": "array", "items": {"type": "array", "items": _NUMBER}}
_TIME: Final = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}

# Field names and constraints as foxglove's schemas/jsonschema/LocationFix.json defines them.
LOCATION_FIX_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of the message"},
        "frame_id": {
            "type": "string",
            "description": "Frame for the sensor. Latitude and longitude readings are at the "
            "origin of the frame.",
        },
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
            "description": "Position covariance (m^2) defined relative to a tangential plane "
            "through the reported position. The components are East, North, and Up (ENU), in "
            "row-major order.",
        },
        "position_covariance_type": {
            "title": "foxglove.PositionCovarianceType",
            "description": "If `position_covariance` is available, `position_covariance_type` "
            "must be set to indicate the type of covariance.",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "APPROXIMATED", "const": 1},
                {"title": "DIAGONAL_KNOWN", "const": 2},
                {"title": "KNOWN", "const": 3},
            ],
        },
    },
    "required": [
        "timestamp",
        "frame_id",
        "latitude",
        "longitude",
        "altitude",
        "position_covariance",
        "position_covariance_type",
    ],
}

GEOJSON_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "foxglove.GeoJSON",
    "description": "GeoJSON data for annotating maps",
    "type": "object",
    "properties": {
        "geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"}
    },
    "required": ["geojson"],
}

RAW_TELEMETRY_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "gcs_alloc.RawTelemetry",
    "description": "One MAVLink packet exactly as it arrived (SETUP_SIGNING never logged).",
    "type": "object",
    "properties": {
        "link": {"type": "string", "description": "Link name or connection string it came in on"},
        "arrival_monotonic_s": {
            "type": "number",
            "description": "The daemon's monotonic clock at arrival: the now_s ingest ran with",
        },
        "data_b64": {"type": "string", "description": "The packet's bytes, base64 (RFC 4648)"},
        "sysid": _INT,
        "compid": _INT,
        "msgid": _INT,
        "msg_name": _STR,
    },
    "required": ["link", "arrival_monotonic_s", "data_b64"],
}

_NUMBER_OR_NULL: Final = {"type": ["number", "null"]}
_MATRIX_OR_NULLS: Final = {
    "type": "array",
    "items": {"type": "array", "items": _NUMBER_OR_NULL},
}
_SIGMA_PARAMS: Final = {
    "type": "object",
    "properties": {
        "kind": {"type": "string", "enum": ["julier", "merwe"]},
        "alpha": _NUMBER,
        "beta": _NUMBER,
        "kappa": _NUMBER_OR_NULL,
    },
    "required": ["kind", "alpha", "beta", "kappa"],
}

_VEHICLE_INPUT: Final = {
    "type": "object",
    "description": "One vehicle as the core received it (id, mean, covariance, speed), plus what "
    "the daemon knew about it (sysid, covariance source, fix age, ...).",
    "properties": {
        "id": _STR,
        "position_m": _VEC23,
        "covariance_m2": _MATRIX,
        "speed_m_s": _NUMBER_OR_NULL,
        "sysid": _INT,
        "compid": _INT,
        "velocity_m_s": _VEC23,
        "cov_source": _STR,
        "fix_monotonic_s": _NUMBER,
        "age_s": _NUMBER,
    },
    "required": ["id", "position_m", "covariance_m2", "speed_m_s"],
}

_TASK_INPUT: Final = {
    "type": "object",
    "properties": {
        "id": _STR,
        "name": _STR,
        "position_m": _VEC23,
        "covariance_m2": {"type": ["array", "null"], "items": {"type": "array", "items": _NUMBER}},
        "lat_deg": _NUMBER,
        "lon_deg": _NUMBER,
        "alt_rel_m": _NUMBER,
    },
    "required": ["id", "position_m", "covariance_m2"],
}

ALLOCATION_INPUT_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "gcs_alloc.AllocationInput",
    "description": "Everything one decision was computed from, exactly as the core received it "
    "(floats as Python writes them, so they read back bit for bit). Written and read by "
    "gcs_alloc.mcaplog.records.",
    "type": "object",
    "properties": {
        "decision_id": _INT,
        "decision_monotonic_s": _NUMBER,
        "software_version": _STR,
        "trigger": _STR,
        "policy": _STR,
        "policy_params": {
            "type": "object",
            "properties": {
                "sigma": _SIGMA_PARAMS,
                "pair_sigma": _SIGMA_PARAMS,
                "samples": _INT,
                "seed": _INT,
                "allocator": _STR,
            },
            "required": ["sigma", "pair_sigma", "samples", "seed", "allocator"],
        },
        "cost": {
            "type": "object",
            "properties": {
                "type": {"type": "string", "enum": ["distance", "travel_time"]},
                "default_speed_m_s": _NUMBER_OR_NULL,
            },
            "required": ["type", "default_speed_m_s"],
        },
        "seed": {"type": ["integer", "null"]},
        "frame": {
            "type": ["object", "null"],
            "properties": {"lat_deg": _NUMBER, "lon_deg": _NUMBER, "alt_m": _NUMBER},
            "required": ["lat_deg", "lon_deg", "alt_m"],
        },
        "vehicles": {"type": "array", "items": _VEHICLE_INPUT},
        "tasks": {"type": "array", "items": _TASK_INPUT},
        "forbidden": {
            "type": "array",
            "items": {"type": "array", "items": _STR, "minItems": 2, "maxItems": 2},
        },
        "hysteresis": {
            "type": ["object", "null"],
            "description": "What the daemon's hysteresis compared the new plan with: the "
            "incumbent pairs of the vehicles in this problem, and the improvement it needed",
            "properties": {
                "incumbent": {"type": "object", "additionalProperties": _STR},
                "min_improvement": _NUMBER,
            },
            "required": ["incumbent", "min_improvement"],
        },
        "pinned": {
            "type": "object",
            "description": "Pairs held out of the problem by the dwell time: vehicle -> task",
            "additionalProperties": _STR,
        },
        "fleet": {
            "type": "array",
            "description": "Every vehicle eligible at this decision, pinned ones included",
            "items": _STR,
        },
    },
    "required": [
        "decision_id",
        "decision_monotonic_s",
        "software_version",
        "policy",
        "policy_params",
        "cost",
        "seed",
        "frame",
        "vehicles",
        "tasks",
        "forbidden",
    ],
}

_CORE_DECISION: Final = {
    "type": ["object", "null"],
    "description": "The core's Decision.to_json() for the vehicles that were free to move "
    "(null when none were); null in expected_cost/cost_std is +inf (a forbidden pair)",
    "properties": {
        "policy": _STR,
        "assignment": {"type": "object", "additionalProperties": {"type": ["string", "null"]}},
        "total_expected_cost": _NUMBER,
        "vehicles": {"type": "array", "items": {"type": "object"}},
        "params": {"type": "object"},
        "vehicle_ids": {"type": "array", "items": _STR},
        "task_ids": {"type": "array", "items": _STR},
        "gamma0": _MATRIX_OR_NULLS,
        "gamma_s": _MATRIX_OR_NULLS,
        "sigma_s": _MATRIX_OR_NULLS,
        "expected_cost": _MATRIX_OR_NULLS,
        "cost_std": _MATRIX_OR_NULLS,
    },
    "required": [
        "policy",
        "assignment",
        "total_expected_cost",
        "params",
        "vehicle_ids",
        "task_ids",
        "gamma0",
        "gamma_s",
        "sigma_s",
        "expected_cost",
        "cost_std",
    ],
}

DECISION_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "gcs_alloc.Decision",
    "description": "One allocation decision in full: the plan the fleet got, what changed, the "
    "hysteresis figures, the operator's table and the core's decision. Written and read by "
    "gcs_alloc.mcaplog.records.",
    "type": "object",
    "properties": {
        "decision_id": _INT,
        "decision_monotonic_s": _NUMBER,
        "reason": _STR,
        "policy": {"type": ["string", "null"]},
        "assignment": {
            "type": "object",
            "description": "The whole fleet's plan afterwards: vehicle id (a string) -> task id",
            "additionalProperties": {"type": ["string", "null"]},
        },
        "changes": {
            "type": "object",
            "description": "vehicle id -> [old task, new task] for the vehicles whose task changed",
            "additionalProperties": {
                "type": "array",
                "items": {"type": ["string", "null"]},
                "minItems": 2,
                "maxItems": 2,
            },
        },
        "applied": {"type": "boolean", "description": "False when hysteresis kept the old plan"},
        "kept_incumbent": {"type": "boolean"},
        "incumbent_cost": _NUMBER_OR_NULL,
        "candidate_cost": _NUMBER_OR_NULL,
        "expected_cost": {
            "type": ["number", "null"],
            "description": "Expected total cost of the free vehicles' plan as applied",
        },
        "confidence": {
            "type": ["number", "null"],
            "description": "The lowest confidence (clipped Γs) among the free vehicles' pairs",
        },
        "rows": {"type": "array", "items": {"type": "object"}},
        "table": _STR,
        "core": _CORE_DECISION,
    },
    "required": [
        "decision_id",
        "decision_monotonic_s",
        "reason",
        "policy",
        "assignment",
        "changes",
        "applied",
        "kept_incumbent",
        "incumbent_cost",
        "candidate_cost",
        "core",
    ],
}

UPLOAD_RESULT_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "gcs_alloc.UploadResult",
    "description": "One mission upload to one vehicle and how it ended.",
    "type": "object",
    "properties": {
        "vehicle_id": _ID,
        "sysid": _INT,
        "compid": _INT,
        "decision_id": {"type": ["integer", "null"]},
        "items": {"type": "array", "items": {"type": "object"}},
        "attempts": _INT,
        "retries": _INT,
        "result": {"type": "string", "description": "e.g. accepted, error_ack, timeout"},
        "mav_mission_result": {"type": ["integer", "null"]},
        "duration_s": _NUMBER,
        "verified": {"type": ["boolean", "null"]},
        "started_monotonic_s": _NUMBER,
        "differences": {
            "type": "array",
            "description": "How the read-back differed in meaning: seq, field, sent, received "
                           "and, where the autopilot stores less than it is sent, expected.",
            "items": {"type": "object", "required": ["seq", "field", "sent", "received"]},
        },
    },
    "required": ["vehicle_id", "sysid", "items", "attempts", "retries", "result", "duration_s"],
}

DAEMON_EVENT_SCHEMA: Final[Mapping[str, Any]] = {
    "title": "gcs_alloc.DaemonEvent",
    "description": "Start, stop, config reload, errors and other things the daemon did or saw.",
    "type": "object",
    "properties": {
        "kind": {"type": "string", "description": "e.g. start, stop, config_reload, error"},
        "message": _STR,
        "monotonic_s": _NUMBER,
        "details": {"type": "object"},
    },
    "required": ["kind", "message"],
}

TASKS_GEOJSON: Final = Topic(name="/tasks", schema_name="foxglove.GeoJSON", schema=GEOJSON_SCHEMA)
RAW_TELEMETRY: Final = Topic(
    name="/telemetry/raw", schema_name="gcs_alloc.RawTelemetry", schema=RAW_TELEMETRY_SCHEMA
)
ALLOCATION_INPUT: Final = Topic(
    name="/alloc/input", schema_name="gcs_alloc.AllocationInput", schema=ALLOCATION_INPUT_SCHEMA
)
DECISION: Final = Topic(
    name="/alloc/decision", schema_name="gcs_alloc.Decision", schema=DECISION_SCHEMA
)
UPLOAD_RESULT: Final = Topic(
    name="/mission/upload", schema_name="gcs_alloc.UploadResult", schema=UPLOAD_RESULT_SCHEMA
)
DAEMON_EVENTS: Final = Topic(
    name="/daemon/events", schema_name="gcs_alloc.DaemonEvent", schema=DAEMON_EVENT_SCHEMA
)

STATIC_TOPICS: Final = (
    TASKS_GEOJSON,
    RAW_TELEMETRY,
    ALLOCATION_INPUT,
    DECISION,
    UPLOAD_RESULT,
    DAEMON_EVENTS,
)
"""Every topic with a fixed name (per-vehicle location topics come from :func:`topic_for`)."""

_VEHICLE_TOPIC_RE: Final = re.compile(r"^/vehicle/(\d{1,3})/(\d{1,3})/location$")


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


def parse_vehicle_location_topic(name: str) -> tuple[int, int] | None:
    """(sysid, compid) of a vehicle location topic name, ``None`` for any other topic."""
    m = _VEHICLE_TOPIC_RE.match(name)
    if m is None:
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
    ids = parse_vehicle_location_topic(name)
    return None if ids is None else vehicle_location_topic(*ids)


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
    rows = [list(r) for r in cov_enu_m2]
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise InputError("cov_enu_m2 must be 3x3")
    values = [x for row in rows for x in row]
    flat = [_finite(f"cov_enu_m2[{i // 3}][{i % 3}]", x) for i, x in enumerate(values)]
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


def raw_telemetry_message(
    *, data: bytes, link: str, arrival_monotonic_s: float, msg_name: str | None = None
) -> dict[str, Any] | None:
    """A ``gcs_alloc.RawTelemetry`` message, or ``None`` for bytes that must not be logged.

    ``None`` when ``data`` holds a SETUP_SIGNING frame: its payload is the signing key.
    ``sysid``/``compid``/``msgid`` are read from the frame header when ``data`` starts with one.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise InputError(f"data must be bytes, got {type(data).__name__}")
    raw = bytes(data)
    if contains_setup_signing(raw):
        return None
    out: dict[str, Any] = {
        "link": link,
        "arrival_monotonic_s": _finite("arrival_monotonic_s", arrival_monotonic_s),
        "data_b64": base64.b64encode(raw).decode("ascii"),
    }
    ids = _frame_ids(raw)
    if ids is not None:
        out["sysid"], out["compid"], out["msgid"] = ids
    if msg_name is not None:
        out["msg_name"] = msg_name
    return out
