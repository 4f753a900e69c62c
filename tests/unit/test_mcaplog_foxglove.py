"""The Foxglove messages the daemon writes: valid against Foxglove's own schemas, built through
foxglove-sdk's own types, and drawing what they claim (ellipses of the right size, lines from
each vehicle to its task, the right covariance type and log level)."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import foxglove.messages as fm
import numpy as np
import pytest

from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog import foxglove as F
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.schema import schema_errors
from gcs_alloc.telemetry.state import CovarianceSource

FRAME = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
NS = 1_700_000_000_123_456_789
COV = ((9.0, 0.0, 0.0), (0.0, 16.0, 0.0), (0.0, 0.0, 25.0))  # σ east 3 m, north 4 m


def vehicles() -> list[F.PlanVehicle]:
    return [F.PlanVehicle(sysid=1, enu_m=(-10.0, -10.0, 10.0), cov_enu_m2=COV, task_id="T1",
                          cov_source="gps_raw_int_accuracy", expected_cost=22.4, p_pair_optimal=0.83,
                          p_cost_over=0.12),
            F.PlanVehicle(sysid=2, enu_m=(10.0, -10.0, 10.0), cov_enu_m2=COV, task_id=None,
                          cov_source="default")]


def tasks() -> list[F.PlanTask]:
    return [F.PlanTask(id="T1", name="north", enu_m=(0.0, 50.0, 10.0),
                       cov_enu_m2=((4.0, 0.0, 0.0), (0.0, 4.0, 0.0), (0.0, 0.0, 0.0)), done=False),
            F.PlanTask(id="T2", name="south", enu_m=(0.0, -50.0, 10.0), cov_enu_m2=None,
                       done=True)]


def _messages() -> dict[str, dict[str, Any]]:
    return {
        "Log": F.log_message(timestamp_ns=NS, kind="vehicle_held", message="vehicle 2: manual"),
        "GeoJSON": F.plan_geojson(FRAME, vehicles(), tasks(), decision_id=3),
        "SceneUpdate": F.scene_update(timestamp_ns=NS, vehicles=vehicles(), tasks=tasks()),
        "FrameTransforms": F.frame_transforms(timestamp_ns=NS,
                                              positions_enu_m={1: (1.0, 2.0, 3.0)}),
        "LocationFix": T.location_fix_message(
            timestamp_ns=NS, frame_id="vehicle_1", lat_deg=47.4, lon_deg=8.5, alt_m=500.0,
            cov_enu_m2=COV, cov_type=F.covariance_type("gps_raw_int_accuracy", COV)),
    }


@pytest.mark.parametrize("name", list(_messages()))
def test_each_message_validates_against_foxglove_s_schema(name: str) -> None:
    assert schema_errors(_messages()[name], dict(T.foxglove_schemas.load(name))) == []


def test_an_assignment_line_update_and_its_deletion_validate() -> None:
    schema = dict(T.SCENE_UPDATE_SCHEMA)
    moved = F.assignment_line_update(timestamp_ns=NS, sysid=1, from_enu_m=(0, 0, 0),
                                     to_enu_m=(5, 5, 0))
    gone = F.assignment_line_update(timestamp_ns=NS, sysid=1, from_enu_m=(0, 0, 0),
                                    to_enu_m=None)
    assert schema_errors(moved, schema) == [] and schema_errors(gone, schema) == []
    assert gone["deletions"][0]["id"] == "assignment/1" and not gone["entities"]


# --- through foxglove-sdk's own types: the field names and types fit ----------------------------

# What each nested field is, by name (the SDK's constructors refuse any other keyword).
_FIELD_TYPES: dict[str, Any] = {
    "timestamp": fm.Timestamp, "lifetime": fm.Duration, "translation": fm.Vector3,
    "rotation": fm.Quaternion, "orientation": fm.Quaternion, "position": fm.Vector3,
    "size": fm.Vector3, "color": fm.Color, "pose": fm.Pose, "metadata": fm.KeyValuePair,
    "points": fm.Point3, "texts": fm.TextPrimitive, "spheres": fm.SpherePrimitive,
    "cubes": fm.CubePrimitive, "lines": fm.LinePrimitive, "entities": fm.SceneEntity,
    "deletions": fm.SceneEntityDeletion, "transforms": fm.FrameTransform,
}
_ENUMS: dict[str, Any] = {"level": fm.LogLevel, "position_covariance_type":
                          fm.LocationFixPositionCovarianceType}


def _enum(enum: Any, value: int) -> Any:
    """The SDK's enum member of ``value`` (its enums are not callable)."""
    members = [getattr(enum, n) for n in dir(enum) if n[:1].isupper()]
    [member] = [m for m in members if int(m) == value]
    return member


def _sdk(cls: Any, data: dict[str, Any]) -> Any:
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key in _ENUMS:
            kwargs[key] = _enum(_ENUMS[key], value)
        elif key == "type" and cls is fm.LinePrimitive:
            kwargs[key] = _enum(fm.LinePrimitiveLineType, value)
        elif key == "type" and cls is fm.SceneEntityDeletion:
            kwargs[key] = _enum(fm.SceneEntityDeletionType, value)
        elif isinstance(value, dict):
            kwargs[key] = _sdk(_FIELD_TYPES[key], value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            kwargs[key] = [_sdk(_FIELD_TYPES[key], v) for v in value]
        else:
            kwargs[key] = value
    return cls(**kwargs)


@pytest.mark.parametrize(("name", "cls"), [("Log", fm.Log), ("SceneUpdate", fm.SceneUpdate),
                                           ("FrameTransforms", fm.FrameTransforms),
                                           ("LocationFix", fm.LocationFix),
                                           ("GeoJSON", fm.GeoJson)])
def test_each_message_builds_through_the_sdk_s_types(name: str, cls: Any) -> None:
    built = _sdk(cls, _messages()[name])
    assert built.encode()  # protobuf: every field had a type the SDK accepts


# --- what they draw -----------------------------------------------------------------------------

def _features(kind: str) -> list[dict[str, Any]]:
    collection = json.loads(_messages()["GeoJSON"]["geojson"])
    return [f for f in collection["features"] if f["properties"]["kind"] == kind]


def test_the_plan_has_a_line_from_each_assigned_vehicle_to_its_task() -> None:
    [line] = _features("assignment")
    assert line["properties"]["sysid"] == 1 and line["properties"]["task"] == "T1"
    start, end = (FRAME.to_enu_m(lat, lon, FRAME.alt_m) for lon, lat in line["geometry"]["coordinates"])
    assert np.allclose(start[:2], (-10.0, -10.0), atol=0.05)
    assert np.allclose(end[:2], (0.0, 50.0), atol=0.05)


def test_the_pair_s_probabilities_are_named_for_their_event() -> None:
    [line] = _features("assignment")
    props = line["properties"]
    assert (props["p_pair_optimal"], props["p_cost_over"]) == (0.83, 0.12)
    assert props["name"] == "vehicle 1 → T1, P(opt) 0.83"
    assert "confidence" not in json.dumps(_messages()["GeoJSON"])
    scene = _messages()["SceneUpdate"]
    [label] = next(e for e in scene["entities"] if e["id"] == "vehicle/1")["texts"]
    assert label["text"] == "1 → T1 (P(opt) 0.83)"


def test_the_ellipses_are_the_one_and_two_sigma_contours_in_lat_lon() -> None:
    rings = {(f["properties"]["sysid"], f["properties"]["sigma"]): f["geometry"]["coordinates"][0]
             for f in _features("vehicle_sigma")}
    assert set(rings) == {(1, 1), (1, 2), (2, 1), (2, 2)}
    for k in (1, 2):
        ring = rings[(1, k)]
        assert ring[0] == ring[-1]  # closed
        enu = np.array([FRAME.to_enu_m(lat, lon, FRAME.alt_m) for lon, lat in ring])
        east, north = enu[:, 0] + 10.0, enu[:, 1] + 10.0
        # On the k-sigma contour of diag(9, 16): (e/3)^2 + (n/4)^2 = k^2.
        assert np.allclose((east / 3.0) ** 2 + (north / 4.0) ** 2, k * k, rtol=0.01)
        assert math.isclose(east.max(), 3.0 * k, rel_tol=0.01)
    task_rings = {f["properties"]["sigma"] for f in _features("task_sigma")}
    assert task_rings == {1, 2}  # T1 is uncertain; T2 is exact and has none


def test_vehicles_move_with_their_frame_and_tasks_stay_in_the_local_frame() -> None:
    scene = _messages()["SceneUpdate"]
    by_id = {e["id"]: e for e in scene["entities"]}
    assert by_id["vehicle/1"]["frame_id"] == "vehicle_1" and by_id["vehicle/1"]["frame_locked"]
    assert by_id["task/T1"]["frame_id"] == F.ENU_FRAME_ID
    assert "assignment/1" in by_id and "assignment/2" not in by_id
    # The 1σ ellipsoid of diag(9, 16, 25) has axes 6, 8, 10 m (sorted: eigh orders them).
    sizes = sorted(by_id["vehicle/1"]["spheres"][0]["size"].values())
    assert sizes == pytest.approx([6.0, 8.0, 10.0])
    tf = _messages()["FrameTransforms"]["transforms"][0]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == (F.ENU_FRAME_ID, "vehicle_1")


@pytest.mark.parametrize(("source", "cov", "want"), [
    (CovarianceSource.GLOBAL_POSITION_INT_COV, np.eye(3), T.PositionCovarianceType.KNOWN),
    (CovarianceSource.ODOMETRY, np.diag([1.0, 2.0, 3.0]), T.PositionCovarianceType.DIAGONAL_KNOWN),
    (CovarianceSource.ODOMETRY, [[1, 0.5, 0], [0.5, 1, 0], [0, 0, 1]],
     T.PositionCovarianceType.KNOWN),
    (CovarianceSource.GPS_RAW_INT_ACCURACY, np.eye(3), T.PositionCovarianceType.DIAGONAL_KNOWN),
    (CovarianceSource.ESTIMATOR_STATUS, np.eye(3), T.PositionCovarianceType.DIAGONAL_KNOWN),
    (CovarianceSource.GPS_RAW_INT_DOP, np.eye(3), T.PositionCovarianceType.APPROXIMATED),
    (CovarianceSource.DEFAULT, np.eye(3) * 100, T.PositionCovarianceType.APPROXIMATED),
])
def test_the_covariance_type_follows_its_source(source, cov, want) -> None:
    assert F.covariance_type(source.value, cov) is want


def test_every_covariance_source_has_a_known_type() -> None:
    for source in CovarianceSource:
        assert F.covariance_type(source.value, np.eye(3)) is not T.PositionCovarianceType.UNKNOWN


@pytest.mark.parametrize(("kind", "level"), [
    ("vehicle_held", F.LogLevel.WARNING), ("upload_failed", F.LogLevel.WARNING),
    ("start_failed", F.LogLevel.WARNING), ("sysid_conflict", F.LogLevel.ERROR),
    ("start", F.LogLevel.INFO), ("task_done", F.LogLevel.INFO)])
def test_log_levels_follow_the_event_kind(kind: str, level: F.LogLevel) -> None:
    msg = F.log_message(timestamp_ns=NS, kind=kind, message="x")
    assert msg["level"] == level and msg["message"] == f"{kind}: x"
    assert msg["timestamp"] == {"sec": NS // 10**9, "nsec": NS % 10**9}


def test_one_colour_per_vehicle_id() -> None:
    assert F.vehicle_colour(3) == F.vehicle_colour(3) != F.vehicle_colour(4)
    assert F.vehicle_colour(1) == F.vehicle_colour(11)  # the palette has ten


def test_a_route_is_drawn_beyond_its_first_task_and_one_task_is_not() -> None:
    routed = [dataclasses.replace(vehicles()[0], route=("T1", "T2"))]
    msg = json.loads(F.plan_geojson(FRAME, routed, tasks(), decision_id=4)["geojson"])
    [route] = [f for f in msg["features"] if f["properties"]["kind"] == "route"]
    assert route["properties"]["route"] == ["T1", "T2"]
    ends = [FRAME.to_enu_m(lat, lon, FRAME.alt_m) for lon, lat in route["geometry"]["coordinates"]]
    assert np.allclose(ends[0][:2], (0.0, 50.0), atol=0.05)
    assert np.allclose(ends[1][:2], (0.0, -50.0), atol=0.05)
    single = json.loads(F.plan_geojson(FRAME, vehicles(), tasks(), decision_id=4)["geojson"])
    assert not [f for f in single["features"] if f["properties"]["kind"] == "route"]


def test_the_3d_scene_draws_the_route_beyond_its_first_task() -> None:
    routed = [dataclasses.replace(vehicles()[0], route=("T1", "T2"))]
    scene = F.scene_update(timestamp_ns=NS, vehicles=routed, tasks=tasks())
    [route] = [e for e in scene["entities"] if e["id"] == f"route/{routed[0].sysid}"]
    points = [(p["x"], p["y"]) for p in route["lines"][0]["points"]]
    assert np.allclose(points, [(0.0, 50.0), (0.0, -50.0)], atol=1e-9)
    single = F.scene_update(timestamp_ns=NS, vehicles=vehicles(), tasks=tasks())
    assert not [e for e in single["entities"] if e["id"].startswith("route/")]


def test_a_vehicles_battery_and_chance_of_coming_home_are_on_the_map_and_its_label() -> None:
    v = dataclasses.replace(vehicles()[0], battery_pct=62.0, p_return_with_reserve=0.987,
                            end_pct=41.4)
    msg = json.loads(F.plan_geojson(FRAME, [v], tasks(), decision_id=4)["geojson"])
    [point] = [f for f in msg["features"] if f["properties"]["kind"] == "vehicle"]
    props = point["properties"]
    assert (props["battery_pct"], props["p_return_with_reserve"], props["end_pct"]) == \
        (62.0, 0.987, 41.4)
    assert props["name"].endswith("; battery 62 %, home with 41 % (P 0.99)")
    scene = F.scene_update(timestamp_ns=NS, vehicles=[v], tasks=tasks())
    [entity] = [e for e in scene["entities"] if e["id"] == f"vehicle/{v.sysid}"]
    assert entity["texts"][0]["text"].endswith("\nbattery 62 %, home with 41 % (P 0.99)")
    plain = json.loads(F.plan_geojson(FRAME, vehicles()[:1], tasks(), decision_id=4)["geojson"])
    [point] = [f for f in plain["features"] if f["properties"]["kind"] == "vehicle"]
    assert "battery_pct" not in point["properties"] and "battery" not in point["properties"]["name"]
