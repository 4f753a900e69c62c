"""gcs_alloc.mcaplog.topics: names, JSON Schemas, and the message builders.

Messages are checked with ``jsonschema`` (``gcs_alloc.mcaplog.schema.schema_errors``); our own
topics' schemas are generated from their record types (test_mcaplog_schema.py). The allocation
input and decision samples are built by ``gcs_alloc.mcaplog.records`` from a solved problem, as
the daemon builds them.
"""

from __future__ import annotations

import base64
import io
import json
import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.alloc import Decision, PolicyConfig, Problem, Task, Vehicle, solve
from gcs_alloc.errors import InputError
from gcs_alloc.mcaplog import records
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mcaplog.schema import schema_errors
from gcs_alloc.mcaplog.writer import McapLogWriter

# --- sample messages for every topic ---------------------------------------------------------

COV = np.array([[4.0, 0.5, 0.1], [0.5, 9.0, 0.2], [0.1, 0.2, 16.0]])


def _solved() -> tuple[Problem, Decision]:
    problem = Problem.build(
        [Vehicle(id="1", position_m=[1.0, 2.0, 3.0], covariance_m2=COV),
         Vehicle(id="2", position_m=[30.0, 2.0, 3.0], covariance_m2=np.eye(3))],
        [Task(id="t1", position_m=[10.0, 0.0, 0.0]),
         Task(id="t2", position_m=[25.0, 5.0, 0.0], covariance_m2=np.eye(3))],
        forbidden=[("2", "t1")],
    )
    return problem, solve(problem, "expected")


def allocation_input() -> dict[str, Any]:
    problem, _ = _solved()
    return records.allocation_input_record(
        decision_id=1, now_s=100.0, problem=problem, cost_name="distance",
        default_speed_m_s=None, policy="expected", policy_config=PolicyConfig(seed=7),
        frame={"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 488.0}, trigger="first decision",
        vehicle_meta={"1": {"sysid": 1, "compid": 1, "cov_source": "default", "age_s": 0.2}},
        previous_plan={}, min_improvement=0.05)


def decision() -> dict[str, Any]:
    _, d = _solved()
    return records.decision_record(
        decision_id=1, now_s=100.0, decision=d, plan={1: "t1", 2: "t2"},
        changes={1: (None, "t1"), 2: (None, "t2")}, kept_incumbent=False,
        incumbent_cost=None, candidate_cost=d.total_expected_cost, reason="first decision",
        rows=[{"sysid": 1, "task_id": "t1"}], table="vehicle task")
def location() -> dict[str, Any]:
    return T.location_fix_message(
        timestamp_ns=1_765_000_000_123_456_789,
        frame_id="vehicle/1/1",
        lat_deg=47.397742,
        lon_deg=8.545594,
        alt_m=498.0,
        cov_enu_m2=COV,
    )


def samples() -> dict[str, dict[str, Any]]:
    heartbeat = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(
        mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    )
    raw = T.raw_telemetry_message(
        data=heartbeat,
        link="udpin:127.0.0.1:14540",
        arrival_monotonic_s=12.5,
        msg_name="HEARTBEAT",
    )
    assert raw is not None
    return {
        T.vehicle_location_topic(1, 1).name: location(),
        T.TASKS_GEOJSON.name: T.geojson_message(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "geometry": {"type": "Point", "coordinates": [8.5, 47.4]},
                        "properties": {"task": "t1"},
                    },
                ],
            }
        ),
        T.RAW_TELEMETRY.name: raw,
        T.ALLOCATION_INPUT.name: allocation_input(),
        T.DECISION.name: decision(),
        T.UPLOAD_RESULT.name: {
            "vehicle_id": 1,
            "sysid": 1,
            "compid": 1,
            "decision_id": 1,
            "items": [{"seq": 0}],
            "attempts": 1,
            "retries": 2,
            "result": "accepted",
            "mav_mission_result": 0,
            "duration_s": 0.4,
            "verified": True,
        },
        T.DAEMON_EVENTS.name: {"kind": "start", "message": "gcs-alloc 0.1.0", "monotonic_s": 0.0},
    }


@pytest.mark.parametrize("topic_name", list(samples()))
def test_sample_messages_validate_against_their_schema(topic_name: str) -> None:
    topic = T.topic_for(topic_name)
    assert topic is not None
    assert schema_errors(samples()[topic_name], dict(topic.schema)) == []


def test_the_validator_catches_wrong_messages() -> None:
    schema = dict(T.LOCATION_FIX_SCHEMA)
    bad = location()
    bad["position_covariance"] = bad["position_covariance"][:8]
    assert schema_errors(bad, schema)
    bad = location()
    bad["position_covariance_type"] = 4
    assert schema_errors(bad, schema)
    bad = location()
    del bad["frame_id"]
    assert schema_errors(bad, schema)
    bad = samples()[T.DECISION.name]
    bad["assignment"] = {"1": 2.5}
    assert schema_errors(bad, dict(T.DECISION_SCHEMA))


def test_location_fix_fields_as_foxglove_defines_them() -> None:
    m = location()
    assert set(m) == {
        "timestamp",
        "frame_id",
        "latitude",
        "longitude",
        "altitude",
        "position_covariance",
        "position_covariance_type",
    }
    assert m["timestamp"] == {"sec": 1_765_000_000, "nsec": 123_456_789}
    # ENU row-major: [0][1] is element 1, [1][0] element 3, [2][2] element 8.
    assert m["position_covariance"] == COV.reshape(-1).tolist()
    assert m["position_covariance_type"] == 3 == int(T.PositionCovarianceType.KNOWN)
    assert all(isinstance(x, float) for x in m["position_covariance"])


def test_location_fix_refuses_nan_and_wrong_shapes() -> None:
    with pytest.raises(InputError, match="cov_enu_m2\\[1\\]\\[1\\]"):
        T.location_fix_message(
            timestamp_ns=0,
            frame_id="",
            lat_deg=0,
            lon_deg=0,
            alt_m=0,
            cov_enu_m2=np.diag([1.0, math.nan, 1.0]),
        )
    with pytest.raises(InputError, match="3x3"):
        T.location_fix_message(
            timestamp_ns=0, frame_id="", lat_deg=0, lon_deg=0, alt_m=0, cov_enu_m2=np.eye(2)
        )
    with pytest.raises(InputError, match="timestamp_ns"):
        T.location_fix_message(
            timestamp_ns=1.5,  # type: ignore[arg-type]
            frame_id="",
            lat_deg=0,
            lon_deg=0,
            alt_m=0,
            cov_enu_m2=np.eye(3),
        )


def test_geojson_is_one_string_that_parses_back() -> None:
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[8.5, 47.4], [8.6, 47.5]]},
                "properties": {"vehicle": 1, "task": "t1"},
            }
        ],
    }
    m = T.geojson_message(fc)
    assert list(m) == ["geojson"] and json.loads(m["geojson"]) == fc
    with pytest.raises(InputError, match="GeoJSON"):
        T.geojson_message({"features": []})


def test_vehicle_topic_names() -> None:
    t = T.vehicle_location_topic(12, 1)
    assert t.name == "/vehicle/12/1/location" and t.schema_name == "foxglove.LocationFix"
    assert T.parse_vehicle_location_topic(t.name) == (12, 1)
    assert T.parse_vehicle_location_topic("/vehicle/300/1/location") is None
    assert T.parse_vehicle_location_topic("/tasks") is None
    assert T.topic_for("/tasks") is T.TASKS_GEOJSON
    assert T.topic_for("/nope") is None
    with pytest.raises(InputError, match="sysid"):
        T.vehicle_location_topic(256, 1)


def test_schemas_are_titled_by_their_schema_name_and_names_are_unique() -> None:
    all_topics = [*T.STATIC_TOPICS, T.vehicle_location_topic(1, 1)]
    assert len({t.name for t in all_topics}) == len(all_topics)
    for t in all_topics:
        decoded = json.loads(t.schema_bytes())
        assert decoded["title"] == t.schema_name
        assert decoded["type"] == "object"


def signing_packet(key: bytes) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    packet: bytes = mavlink2.MAVLink_setup_signing_message(1, 1, key, 123456).pack(mav)
    return packet


def test_raw_telemetry_records_what_arrived_and_never_setup_signing() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=5, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    m = T.raw_telemetry_message(data=hb, link="l", arrival_monotonic_s=1.25)
    assert m is not None
    assert base64.b64decode(m["data_b64"]) == hb
    assert (m["sysid"], m["compid"], m["msgid"]) == (5, 1, 0)
    key = bytes(range(1, 33))
    packet = signing_packet(key)
    assert T.raw_telemetry_message(data=packet, link="l", arrival_monotonic_s=1) is None
    # Several frames in one datagram, one of them SETUP_SIGNING: dropped whole.
    assert (
        T.raw_telemetry_message(data=hb + signing_packet(key) + hb, link="l", arrival_monotonic_s=1)
        is None
    )
    # Garbage around it cannot hide it either.
    assert T.contains_setup_signing(b"\x00junk" + signing_packet(key))
    assert not T.contains_setup_signing(hb + hb)


@pytest.mark.parametrize("link", ["udpin:127.0.0.1:14550", "serial:/dev/ttyUSB0:57600",
                                  'odd "link"\\ é\n'])
@pytest.mark.parametrize("msg_name", [None, "HEARTBEAT", "ODD\u00e9\"NAME"])
def test_raw_telemetry_json_is_the_record_the_writer_would_encode(link: str,
                                                                    msg_name: str | None) -> None:
    """The daemon's hot path (``raw_telemetry_json``) writes, byte for byte, what encoding the
    record's dict gives: MAVLink 2 and 1 frames, several in one datagram, bytes that are no
    frame, and arrival times of every shape of float."""
    from gcs_alloc.mcaplog.writer import encode_json

    mav2 = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav2)
    pos = mavlink2.MAVLink_global_position_int_message(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(mav2)
    mav1 = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    mav1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav1, force_mavlink1=True))
    for data in (hb, bytearray(pos), memoryview(hb + pos), v1, b"", b"\x00junk\xff", b"\xfd"):
        for arrival in (0.0, 1.25, 12345.678901234567, 1e-7, 3e16, 7, -2.5):
            fast = T.raw_telemetry_json(data=data, link=link, arrival_monotonic_s=arrival,
                                        msg_name=msg_name)
            slow = T.raw_telemetry_message(data=data, link=link, arrival_monotonic_s=arrival,
                                           msg_name=msg_name)
            assert slow is not None and fast == encode_json(slow)
    for bad in (math.nan, math.inf):
        with pytest.raises(InputError):
            T.raw_telemetry_json(data=hb, link=link, arrival_monotonic_s=bad)
    with pytest.raises(InputError):
        T.raw_telemetry_json(data="not bytes", link=link, arrival_monotonic_s=1.0)  # type: ignore[arg-type]
    assert T.raw_telemetry_json(data=hb + signing_packet(bytes(range(1, 33))), link=link,
                                arrival_monotonic_s=1.0) is None


def test_every_message_of_a_written_log_validates() -> None:
    buf = io.BytesIO()
    w = McapLogWriter(buf, software_version="test")
    w.start(now_s=0.0)
    for name, message in samples().items():
        topic = T.topic_for(name)
        assert topic is not None
        w.register(topic)
        w.write(topic, message, log_time_ns=1, publish_time_ns=1, now_s=0.0)
    w.finish(now_s=0.0)
    buf.seek(0)
    logged = list(read_finished(buf))
    assert len(logged) == len(samples())
    for m in logged:
        topic = T.topic_for(m.topic)
        assert topic is not None and topic.schema_name == m.schema_name
        assert schema_errors(m.data, dict(topic.schema)) == [], m.topic
