"""Task files in the operators' formats: real-shaped files read to the exact tasks, fences and
rally points; every kind of mistake is one line naming the file, the item and the problem; a
damaged file never gives a traceback; several files are read all or nothing."""

from __future__ import annotations

import json
import random
import zipfile
from pathlib import Path

import pytest

from gcs_alloc.daemon.settings import GeoTask
from gcs_alloc.errors import ConfigError
from gcs_alloc.sources import (
    FORMATS,
    Fence,
    RallyPoint,
    SourceContents,
    read_source,
    read_sources,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "sources"
SITE_KML = (DATA / "site.kml").read_text(encoding="utf-8")


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Work in a fresh directory, so messages name files as short relative paths."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write(name: str, content: str | bytes) -> Path:
    path = Path(name)
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    return path


def error(name: str, content: str | bytes, **kwargs: float) -> str:
    """The one-line message reading ``content`` as file ``name`` gives."""
    write(name, content)
    with pytest.raises(ConfigError) as exc:
        read_source(name, **kwargs)
    return str(exc.value)


def plan(items: list[dict[str, object]], *, fence: dict[str, object] | None = None,
         rally: dict[str, object] | None = None, home: list[float] | None = None) -> str:
    """A QGroundControl plan around ``items`` (what QGC writes, minus the keys we ignore)."""
    return json.dumps({
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": fence or {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": rally or {"points": [], "version": 2},
        "mission": {"firmwareType": 12, "globalPlanAltitudeMode": 1, "vehicleType": 2,
                    "version": 2, "items": items,
                    "plannedHomePosition": home or [47.3977419, 8.545594, 488]},
    }, indent=4)


def waypoint(lat: float = 47.3985, lon: float = 8.5462, alt: float | None = 30, *,
             frame: int = 3, command: int = 16, jump: int = 1,
             hold: float = 0) -> dict[str, object]:
    return {"autoContinue": True, "command": command, "doJumpId": jump, "frame": frame,
            "params": [hold, 0, 0, None, lat, lon, alt], "type": "SimpleItem"}


def feature(geometry: dict[str, object] | None, **properties: object) -> dict[str, object]:
    return {"type": "Feature", "properties": properties, "geometry": geometry}


def collection(*features: dict[str, object]) -> str:
    return json.dumps({"type": "FeatureCollection", "features": list(features)}, indent=2)


def point(lon: float, lat: float, *alt: float) -> dict[str, object]:
    return {"type": "Point", "coordinates": [lon, lat, *alt]}


SQUARE = [[8.5430, 47.3980], [8.5436, 47.3980], [8.5436, 47.3984], [8.5430, 47.3984],
          [8.5430, 47.3980]]


def kml(placemarks: str) -> str:
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2">'
            f"\n<Document>\n{placemarks}\n</Document>\n</kml>\n")


def kmz(members: dict[str, str | bytes]) -> bytes:
    path = Path("built.kmz.zip")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    return path.read_bytes()


CSV_HEADER = "id,lat_deg,lon_deg,alt_rel_m\n"


# ==================================================================== real files, read exactly


def test_a_qgroundcontrol_plan_gives_its_waypoints_survey_fence_and_rally_points() -> None:
    contents = read_source(DATA / "site.plan", name="site.plan")
    assert contents.format == "plan"
    assert contents.path == DATA / "site.plan"
    assert contents.tasks == (
        GeoTask(id="M2", lat_deg=47.3985, lon_deg=8.5462, alt_rel_m=30.0, service_s=5.0),
        # frame 0 (AMSL 528 m) less the plannedHomePosition's 488 m
        GeoTask(id="M4", lat_deg=47.399, lon_deg=8.544, alt_rel_m=40.0),
        # NAV_LOITER_TIME: its 20 s loiter is the service time
        GeoTask(id="M5", lat_deg=47.397, lon_deg=8.543, alt_rel_m=35.0, service_s=20.0),
        # the survey (mission.items[5]) through its TransectStyleComplexItem.Items
        GeoTask(id="M6.1", lat_deg=47.3963, lon_deg=8.5478, alt_rel_m=50.0),
        GeoTask(id="M6.2", lat_deg=47.3963, lon_deg=8.549, alt_rel_m=50.0),
        GeoTask(id="M6.3", lat_deg=47.3966, lon_deg=8.549, alt_rel_m=50.0),
        GeoTask(id="M6.4", lat_deg=47.3966, lon_deg=8.5478, alt_rel_m=50.0),
    )
    assert contents.source_of("M6.2") == \
        "site.plan: mission.items[5].TransectStyleComplexItem.Items[2]"
    assert contents.fences == (
        Fence(kind="inclusion", polygon=((47.4005, 8.54), (47.4005, 8.551), (47.395, 8.551),
                                         (47.395, 8.54)),
              source="site.plan: geoFence.polygons[0]"),
        Fence(kind="exclusion", center=(47.3981, 8.5431), radius_m=40.0,
              source="site.plan: geoFence.circles[0]"),
    )
    assert contents.rally == (RallyPoint(lat_deg=47.3992, lon_deg=8.5475, alt_rel_m=20.0),
                              RallyPoint(lat_deg=47.3958, lon_deg=8.5442, alt_rel_m=25.0))
    assert contents.skipped == (
        ("site.plan: mission.items[0]: MAV_CMD_NAV_TAKEOFF (22): a takeoff, part of the "
         "vehicle's own flight, not a task"),
        ("site.plan: mission.items[2]: MAV_CMD_DO_CHANGE_SPEED (178): a command, not a place to "
         "fly to"),
        ("site.plan: mission.items[5].TransectStyleComplexItem.Items[1]: "
         "MAV_CMD_DO_SET_CAM_TRIGG_DIST (206): a command, not a place to fly to"),
        ("site.plan: mission.items[5].TransectStyleComplexItem.Items[5]: "
         "MAV_CMD_DO_SET_CAM_TRIGG_DIST (206): a command, not a place to fly to"),
        ("site.plan: mission.items[6]: MAV_CMD_NAV_RETURN_TO_LAUNCH (20): a return to launch, "
         "part of the vehicle's own flight, not a task"),
    )


def test_a_geojson_io_collection_gives_points_as_tasks_and_fence_polygons(here: Path) -> None:
    contents = read_source(DATA / "site.geojson", name="site.geojson")
    assert contents.format == "geojson"
    assert contents.tasks == (
        GeoTask(id="T1", name="North pad", lat_deg=47.3985, lon_deg=8.5462, alt_rel_m=25.0,
                sigma_m=3.0),
        # no id: its name; the Point's third coordinate is its altitude; a priority alone
        # makes it optional
        GeoTask(id="Roof", lat_deg=47.3991, lon_deg=8.5441, alt_rel_m=18.0, required=False,
                priority=120.0),
        # nothing but a service time (written as text): P<index + 1>, the default altitude
        GeoTask(id="P3", lat_deg=47.3969, lon_deg=8.547, alt_rel_m=15.0, service_s=30.0),
    )
    assert contents.fences == (
        Fence(kind="exclusion", polygon=((47.398, 8.543), (47.398, 8.5436), (47.3984, 8.5436),
                                         (47.3984, 8.543)),
              name="Tower", source="site.geojson: features[3] (name 'Tower')"),
        Fence(kind="inclusion", polygon=((47.395, 8.54), (47.395, 8.546), (47.4005, 8.546)),
              name="site", source="site.geojson: features[6] (id 'site') polygon 0"),
        Fence(kind="inclusion", polygon=((47.395, 8.546), (47.395, 8.551), (47.4005, 8.551),
                                         (47.4005, 8.546)),
              name="site", source="site.geojson: features[6] (id 'site') polygon 1"),
    )
    assert contents.rally == ()
    assert contents.skipped == (
        ("site.geojson: features[4] (name 'Survey area'): a Polygon without a \"fence\" "
         "property (exclusion or inclusion): not a fence"),
        ("site.geojson: features[5]: a LineString: not a task or a fence (tasks are Points, "
         "fences are Polygons)"),
    )
    # positions are not rounded (the geojson package would round them to 6 decimals)
    write("fine.geojson", collection(feature(point(8.54623456789, 47.39851234567), id="A")))
    assert read_source("fine.geojson").tasks[0].lat_deg == 47.39851234567


KML_TASKS = (
    # id attribute; ExtendedData priority alone: optional; relativeToGround: its altitude
    GeoTask(id="K-north", name="North pad", lat_deg=47.3985, lon_deg=8.5462, alt_rel_m=25.0,
            sigma_m=2.5, required=False, priority=40.0),
    # no id: its name; clampToGround (the default): the default altitude, not its 100 m
    GeoTask(id="South gate", lat_deg=47.3969, lon_deg=8.547, alt_rel_m=15.0, service_s=12.0),
    # no id, no name: K<n>; SchemaData's SimpleData maps like Data
    GeoTask(id="K3", lat_deg=47.3991, lon_deg=8.5441, alt_rel_m=15.0, required=True),
)
KML_FENCES = (
    # in the Folder "Inclusion zones"; "Tower" has no "inclusion" anywhere; "Car park" has it in
    # its styleUrl
    ("inclusion", ((47.395, 8.54), (47.395, 8.551), (47.4005, 8.551), (47.4005, 8.54)), "Field"),
    ("exclusion", ((47.398, 8.543), (47.398, 8.5436), (47.3984, 8.5436), (47.3984, 8.543)),
     "Tower"),
    ("inclusion", ((47.396, 8.544), (47.396, 8.545), (47.3966, 8.545)), "Car park"),
)


def test_a_google_earth_kml_gives_point_placemarks_as_tasks_polygons_as_fences() -> None:
    contents = read_source(DATA / "site.kml", name="site.kml")
    assert contents.format == "kml"
    assert contents.tasks == KML_TASKS
    assert tuple((f.kind, f.polygon, f.name) for f in contents.fences) == KML_FENCES
    assert [f.source for f in contents.fences] == [
        "site.kml: Placemark 'Field'", "site.kml: Placemark 'Tower'",
        "site.kml: Placemark 'Car park'"]
    assert contents.skipped == (
        ("site.kml: Placemark 'Road': a LineString: not a task or a fence (tasks are Points, "
         "each in its own Placemark; fences are Polygons)"),)


def test_a_kmz_is_read_through_its_doc_kml(here: Path) -> None:
    write("site.kmz", kmz({"doc.kml": SITE_KML, "files/icon.png": b"\x89PNG\r\n"}))
    contents = read_source("site.kmz")
    assert contents.format == "kmz"
    assert contents.tasks == KML_TASKS
    assert tuple((f.kind, f.polygon, f.name) for f in contents.fences) == KML_FENCES
    assert contents.fences[0].source == "site.kmz: Placemark 'Field'"
    # a KMZ whose KML has another name: its first .kml at the top level
    write("other.kmz", kmz({"images/a.kml": kml(""), "Site.kml": SITE_KML}))
    assert read_source("other.kmz").tasks == KML_TASKS


def test_a_mission_planner_waypoints_file_gives_its_waypoints() -> None:
    contents = read_source(DATA / "site.waypoints", name="site.waypoints")
    assert contents.format == "wpl"
    assert contents.tasks == (
        GeoTask(id="W2", lat_deg=47.3985, lon_deg=8.5462, alt_rel_m=30.0, service_s=3.0),
        # frame 0: 523 m AMSL less the home line's 488 m
        GeoTask(id="W4", lat_deg=47.399, lon_deg=8.544, alt_rel_m=35.0),
        GeoTask(id="W5", lat_deg=47.397, lon_deg=8.543, alt_rel_m=35.0, service_s=15.0),
        # NAV_LOITER_UNLIM: a task with the mission's default service time
        GeoTask(id="W6", lat_deg=47.3965, lon_deg=8.548, alt_rel_m=40.0),
    )
    assert contents.fences == () and contents.rally == ()
    assert contents.skipped == (
        "site.waypoints: line 2: the home position (seq 0), not a task",
        ("site.waypoints: line 3: MAV_CMD_NAV_TAKEOFF (22): a takeoff, part of the vehicle's own "
         "flight, not a task"),
        "site.waypoints: line 5: MAV_CMD_DO_CHANGE_SPEED (178): a command, not a place to fly to",
        ("site.waypoints: line 9: MAV_CMD_NAV_RETURN_TO_LAUNCH (20): a return to launch, part of "
         "the vehicle's own flight, not a task"),
    )


def test_a_spreadsheet_csv_with_a_byte_order_mark_gives_one_task_a_row() -> None:
    assert (DATA / "tasks.csv").read_bytes().startswith(b"\xef\xbb\xbfid,")
    contents = read_source(DATA / "tasks.csv", name="tasks.csv")
    assert contents.format == "csv"
    assert contents.tasks == (
        GeoTask(id="C1", name="Gate", lat_deg=47.3985, lon_deg=8.5462, alt_rel_m=25.0,
                sigma_m=2.0),
        GeoTask(id="C2", name="Roof", lat_deg=47.3991, lon_deg=8.5441, alt_rel_m=15.0,
                required=False, priority=80.0, service_s=10.0),
        GeoTask(id="C3", name="Pond, east side", lat_deg=47.3969, lon_deg=8.547,
                alt_rel_m=30.0),
    )
    assert contents.source_of("C3") == "tasks.csv: line 5"
    assert contents.skipped == ()


# ============================================================================ rules in detail


def test_the_extension_chooses_the_format(here: Path) -> None:
    assert dict(FORMATS) == {"plan": (".plan",), "geojson": (".geojson", ".json"),
                             "kml": (".kml",), "kmz": (".kmz",), "wpl": (".waypoints", ".txt"),
                             "csv": (".csv",)}
    write("tasks.JSON", collection(feature(point(8.5462, 47.3985), id="A")))
    assert read_source("tasks.JSON").format == "geojson"
    write("mission.txt", (DATA / "site.waypoints").read_text())
    assert [t.id for t in read_source("mission.txt").tasks] == ["W2", "W4", "W5", "W6"]
    assert error("notes.txt", "some notes\n") == \
        "notes.txt: line 1: expected 'QGC WPL 110' (a QGroundControl / Mission Planner " \
        "waypoint file), got 'some notes'"
    assert error("tasks.xlsx", b"PK") == \
        "tasks.xlsx: file: unknown extension '.xlsx': a task file is one of .plan, .geojson, " \
        ".json, .kml, .kmz, .waypoints, .txt, .csv"


def test_a_valid_file_with_nothing_in_it_is_empty(here: Path) -> None:
    files = {"empty.plan": plan([]), "empty.geojson": collection(),
             "empty.csv": CSV_HEADER, "empty.waypoints": "QGC WPL 110\n",
             "empty.kml": kml("")}
    for name, content in files.items():
        write(name, content)
        contents = read_source(name)
        assert (contents.tasks, contents.fences, contents.rally, contents.skipped) == \
            ((), (), (), ()), name


def test_the_default_altitude_is_for_tasks_whose_file_gives_none(here: Path) -> None:
    write("a.csv", CSV_HEADER + "A,47.3985,8.5462,\nB,47.3986,8.5462,12\n")
    assert [t.alt_rel_m for t in read_source("a.csv", default_alt_rel_m=40.0).tasks] == \
        [40.0, 12.0]


def test_plan_rally_points_version_3_and_a_home_centred_circle(here: Path) -> None:
    write("v3.plan", plan(
        [], home=[47.3977419, 8.545594, 488.0],
        rally={"version": 3, "points": [
            {"coordinate": [47.3992, 8.5475, 20], "frame": 3},
            {"coordinate": [47.3958, 8.5442, 518.5], "frame": 0}]},
        fence={"version": 2, "polygons": [], "circles": [
            {"circle": {"center": [0, 0], "radius": 300}, "inclusion": True, "version": 2,
             "homeCentered": True}]}))
    contents = read_source("v3.plan")
    assert contents.rally == (RallyPoint(lat_deg=47.3992, lon_deg=8.5475, alt_rel_m=20.0),
                              RallyPoint(lat_deg=47.3958, lon_deg=8.5442, alt_rel_m=30.5))
    assert contents.fences == (Fence(kind="inclusion", center=(47.3977419, 8.545594),
                                     radius_m=300.0, source="v3.plan: geoFence.circles[0]"),)


def test_plan_items_without_doJumpId_structure_scans_and_other_nav_commands(here: Path) -> None:
    nameless = waypoint()
    del nameless["doJumpId"]
    write("m.plan", plan([
        nameless,
        {"type": "ComplexItem", "complexItemType": "StructureScan", "version": 3},
        {"type": "ComplexItem", "complexItemType": "survey", "version": 5,
         "TransectStyleComplexItem": {"Items": [], "version": 2}},
        waypoint(command=82, jump=4, hold=2),  # NAV_SPLINE_WAYPOINT
        waypoint(command=18, jump=5),  # NAV_LOITER_TURNS
        waypoint(command=31, jump=6),  # NAV_LOITER_TO_ALT
    ]))
    contents = read_source("m.plan")
    assert [(t.id, t.service_s) for t in contents.tasks] == [("M1", None), ("M4", 2.0),
                                                            ("M5", None)]
    assert contents.skipped == (
        ("m.plan: mission.items[1]: StructureScan complex item: QGroundControl generates a "
         "structure scan's path when it loads the plan; the file does not hold it"),
        ("m.plan: mission.items[2]: survey complex item: TransectStyleComplexItem.Items is empty "
         "(no generated items)"),
        ("m.plan: mission.items[5]: MAV_CMD_NAV_LOITER_TO_ALT (31): not a waypoint or a loiter "
         "(tasks are NAV_WAYPOINT, NAV_SPLINE_WAYPOINT and NAV_LOITER_UNLIM/TURNS/TIME)"),
    )


def test_a_plan_in_qgroundcontrols_older_item_form_reads_as_qgc_reads_it(here: Path) -> None:
    """QGroundControl's own older plans (its unit-test SectionTest.plan is one) write four params
    and the position apart in ``coordinate``, a version 1 geoFence with an empty ``polygon``
    and version 1 rallyPoints; QGC converts them on load, and so is each read here."""
    def old(command: int, lat: float, lon: float, alt: float, *, jump: int,
            frame: int = 3, hold: float = 0) -> dict[str, object]:
        return {"autoContinue": True, "command": command, "coordinate": [lat, lon, alt],
                "doJumpId": jump, "frame": frame, "params": [hold, 0, 0, None],
                "type": "SimpleItem"}

    items = [old(22, 47.3980, 8.5455, 20, jump=1), old(16, 47.3986, 8.5468, 25, jump=2),
             old(205, 0, 0, 2, jump=3, frame=2),  # DO_MOUNT_CONTROL: a command
             old(19, 47.3992, 8.5461, 30, jump=4, hold=12)]
    document = json.loads(plan(items))
    document["geoFence"] = {"polygon": [], "version": 1}
    document["rallyPoints"] = {"points": [], "version": 1}
    write("old.plan", json.dumps(document))
    contents = read_source("old.plan")
    assert [(t.id, t.lat_deg, t.lon_deg, t.alt_rel_m, t.service_s) for t in contents.tasks] == [
        ("M2", 47.3986, 8.5468, 25.0, None), ("M4", 47.3992, 8.5461, 30.0, 12.0)]
    assert contents.fences == () and contents.rally == ()
    document["mission"]["items"] = [{**old(16, 47.3986, 8.5468, 25, jump=2),
                                     "coordinate": [47.3986, 8.5468]}]
    assert error("bad.plan", json.dumps(document)) == (
        "bad.plan: mission.items[0]: coordinate: expected [latitude, longitude, altitude], got "
        "[47.3986, 8.5468]")
    document["mission"]["items"] = items
    document["geoFence"] = {"polygon": [[47.39, 8.54], [47.40, 8.54], [47.40, 8.55]],
                            "version": 1}
    assert "a version 1 geofence (one 'polygon')" in error("fenced.plan", json.dumps(document))


def test_geojson_a_single_feature_and_the_features_own_id(here: Path) -> None:
    write("one.geojson", json.dumps({**feature(point(8.5462, 47.3985, 22), name="Mast"),
                                     "id": 7}))
    assert read_source("one.geojson").tasks == (
        GeoTask(id="7", name="Mast", lat_deg=47.3985, lon_deg=8.5462, alt_rel_m=22.0),)


def test_geojson_points_of_kind_rally_are_rally_points_not_tasks(here: Path) -> None:
    write("r.geojson", collection(
        feature(point(8.5462, 47.3985), id="T1"),
        feature(point(8.5470, 47.3990), kind="Rally", name="north", alt_rel_m="25"),
        feature(point(8.5440, 47.3975, 18), kind="rally"),
        feature(point(8.5441, 47.3976), kind="rally"),
        feature(point(8.5442, 47.3977), kind="task", id="T2"),
    ))
    got = read_source("r.geojson")
    assert [t.id for t in got.tasks] == ["T1", "T2"]
    assert got.rally == (RallyPoint(lat_deg=47.3990, lon_deg=8.5470, alt_rel_m=25.0),
                         RallyPoint(lat_deg=47.3975, lon_deg=8.5440, alt_rel_m=18.0),
                         RallyPoint(lat_deg=47.3976, lon_deg=8.5441, alt_rel_m=0.0))


def test_kml_points_in_a_rally_folder_or_of_kind_rally_are_rally_points(here: Path) -> None:
    def placemark(name: str, coordinates: str, data: str = "", mode: str = "") -> str:
        extended = f"<ExtendedData>{data}</ExtendedData>" if data else ""
        return (f"<Placemark><name>{name}</name>{extended}<Point>{mode}<coordinates>"
                f"{coordinates}</coordinates></Point></Placemark>")

    kind = '<Data name="kind"><value>{}</value></Data>'
    write("r.kml", kml(
        placemark("T1", "8.5462,47.3985")
        + "<Folder><name>Rally points</name>"
        + placemark("R1", "8.5470,47.3990,30", mode="<altitudeMode>relativeToGround"
                    "</altitudeMode>")
        + placemark("R2", "8.5440,47.3975", '<Data name="alt_rel_m"><value>12</value></Data>')
        + placemark("T2", "8.5441,47.3976", kind.format("task"))
        + "</Folder>"
        + placemark("R3", "8.5442,47.3977", kind.format("rally"))))
    got = read_source("r.kml")
    assert [t.id for t in got.tasks] == ["T1", "T2"]
    assert got.rally == (RallyPoint(lat_deg=47.3990, lon_deg=8.5470, alt_rel_m=30.0),
                         RallyPoint(lat_deg=47.3975, lon_deg=8.5440, alt_rel_m=12.0),
                         RallyPoint(lat_deg=47.3977, lon_deg=8.5442, alt_rel_m=0.0))


# ================================================================== mistakes, one line each


def test_a_geojson_ring_that_is_not_closed(here: Path) -> None:
    ring = SQUARE[:-1]
    assert error("site.geojson", collection(
        feature(point(8.5462, 47.3985), id="T1"), feature(point(8.5463, 47.3985), id="T2"),
        feature({"type": "Polygon", "coordinates": [ring]}, id="T3", fence="exclusion"),
    )) == "site.geojson: features[2] (id 'T3'): polygon ring not closed (its last position " \
          "must repeat its first)"


def test_a_kml_ring_that_is_not_closed_and_a_placemark_with_no_name(here: Path) -> None:
    assert error("zones.kml", kml(
        "<Placemark><Polygon><outerBoundaryIs><LinearRing><coordinates>8.5430,47.3980 "
        "8.5436,47.3980 8.5436,47.3984</coordinates></LinearRing></outerBoundaryIs></Polygon>"
        "</Placemark>")) == \
        "zones.kml: Placemark 1 (line 4): polygon ring not closed (its last position must " \
        "repeat its first)"


def test_a_polygon_with_fewer_than_three_distinct_vertices(here: Path) -> None:
    fence = {"version": 2, "circles": [], "polygons": [
        {"inclusion": True, "version": 1,
         "polygon": [[47.4005, 8.5400], [47.4005, 8.5510], [47.4005, 8.5400]]}]}
    assert error("site.plan", plan([], fence=fence)) == \
        "site.plan: geoFence.polygons[0]: a polygon needs at least 3 distinct vertices, got 2"


def test_a_polygon_whose_edges_cross_or_that_has_holes(here: Path) -> None:
    bow_tie = [[8.543, 47.398], [8.544, 47.399], [8.544, 47.398], [8.543, 47.399],
               [8.543, 47.398]]
    assert error("z.geojson", collection(
        feature({"type": "Polygon", "coordinates": [bow_tie]}, name="Tie", fence="exclusion"),
    )) == "z.geojson: features[0] (name 'Tie'): polygon is not a simple ring: its edges cross " \
          "near lat 47.3985, lon 8.5435"
    line = [[8.543, 47.398], [8.544, 47.399], [8.545, 47.400], [8.543, 47.398]]
    assert error("l.geojson", collection(
        feature({"type": "Polygon", "coordinates": [line]}, fence="exclusion"),
    )) == "l.geojson: features[0]: polygon has no area (its vertices are on one line)"
    hole = [[8.5432, 47.3981], [8.5434, 47.3981], [8.5434, 47.3983], [8.5432, 47.3981]]
    assert error("h.geojson", collection(
        feature({"type": "Polygon", "coordinates": [SQUARE, hole]}, fence="inclusion"),
    )) == "h.geojson: features[0]: a fence is one ring: holes (interior rings) are not supported"


def test_a_latitude_or_longitude_out_of_range(here: Path) -> None:
    # the usual cause: [lat, lon] where GeoJSON wants [lon, lat]
    assert error("s.geojson", collection(feature(point(8.5462, 147.3985), id="T1"))) == \
        "s.geojson: features[0] (id 'T1'): latitude 147.399 outside [-90, 90] (GeoJSON " \
        "positions are [longitude, latitude]: swapped?)"
    assert error("t.csv", CSV_HEADER + "T1,47.3985,208.5462,20\n") == \
        "t.csv: line 2: longitude 208.546 outside [-180, 180]"
    fence = {"version": 2, "circles": [], "polygons": [
        {"inclusion": True, "version": 1,
         "polygon": [[47.4, 8.54], [97.4, 8.55], [47.39, 8.55]]}]}
    assert error("p.plan", plan([], fence=fence)) == \
        "p.plan: geoFence.polygons[0]: vertex 1: latitude 97.4 outside [-90, 90]"


def test_a_missing_or_duplicate_id(here: Path) -> None:
    assert error("t.csv", CSV_HEADER + "T1,47.3985,8.5462,20\n,47.3986,8.5462,20\n") == \
        "t.csv: line 3: id: missing (every row needs an id)"
    assert error("d.geojson", collection(feature(point(8.5462, 47.3985), id="T1"),
                                         feature(point(8.5463, 47.3986), id="T1"))) == \
        "d.geojson: features[1] (id 'T1'): duplicate id 'T1' (also features[0] (id 'T1'))"
    assert error("d.plan", plan([waypoint(jump=2), waypoint(lat=47.399, jump=2)])) == \
        "d.plan: mission.items[1]: duplicate id 'M2' (also mission.items[0])"


def test_a_task_command_without_a_position(here: Path) -> None:
    loiter = waypoint(command=19, jump=3)
    loiter["params"] = [10, 0, 0, None, None, None, 30]
    assert error("l.plan", plan([loiter])) == \
        "l.plan: mission.items[0]: MAV_CMD_NAV_LOITER_TIME (19) has no position (its latitude " \
        "and longitude are not given)"


def test_a_task_command_at_0_0_is_where_the_vehicle_is_and_skipped(here: Path) -> None:
    write("m.plan", plan([waypoint(jump=1), waypoint(lat=0, lon=0, jump=2)]))
    contents = read_source("m.plan")
    assert [t.id for t in contents.tasks] == ["M1"]
    assert contents.skipped == (("m.plan: mission.items[1]: MAV_CMD_NAV_WAYPOINT (16) at "
                                 "latitude and longitude 0: \"where the vehicle is\", not a "
                                 "place"),)


def test_an_ardupilot_mission_file_reads_as_ardupilot_flies_it(here: Path) -> None:
    """As ArduPilot's own mission files are written (its autotest missions: comment lines, a
    waypoint at altitude 0, a loiter at 0, 0) and as ArduCopter flies them
    (``ModeAuto::loc_from_cmd``): altitude 0 is the altitude it is at, 0, 0 where it is."""
    write("ap.waypoints", "QGC WPL 110\n"
          "# home\n"
          "0\t1\t0\t16\t0\t0\t0\t0\t-35.362881\t149.165222\t582.000000\t1\n"
          "1\t0\t3\t22\t0\t0\t0\t0\t-35.362881\t149.165222\t20.000000\t1\n"
          "# the first leg, at the takeoff's altitude\n"
          "2\t0\t3\t16\t0\t0\t0\t0\t-35.364652\t149.163501\t0.000000\t1\n"
          "3\t0\t3\t19\t5\t0\t0\t1\t0\t0\t25.000000\t1\n"
          "4\t0\t3\t16\t0\t0\t0\t0\t-35.365000\t149.164000\t0\t1\n"
          "5\t0\t0\t16\t0\t0\t0\t0\t-35.366000\t149.165000\t612.5\t1\n")
    contents = read_source("ap.waypoints")
    # W2 at the takeoff's 20 m; the loiter in place (25 m) is skipped but the vehicle is then at
    # 25 m, W4's; W5 AMSL less home.
    assert [(t.id, t.alt_rel_m) for t in contents.tasks] == [("W2", 20.0), ("W4", 25.0),
                                                            ("W5", 30.5)]
    assert "ap.waypoints: line 7: MAV_CMD_NAV_LOITER_TIME (19) at latitude and longitude 0: " \
        "\"where the vehicle is\", not a place" in contents.skipped
    write("first.waypoints", "QGC WPL 110\n"
          "1\t0\t3\t16\t0\t0\t0\t0\t-35.364652\t149.163501\t0\t1\n")
    assert [t.alt_rel_m for t in read_source("first.waypoints", default_alt_rel_m=12.0).tasks] \
        == [12.0]  # no altitude before it: the reader's default


def test_an_altitude_the_daemon_cannot_make_relative_to_home(here: Path) -> None:
    assert error("t.plan", plan([waypoint(frame=10)])) == \
        "t.plan: mission.items[0]: MAV_CMD_NAV_WAYPOINT (16): altitude above terrain " \
        "(MAV_FRAME_GLOBAL_TERRAIN_ALT (10)): the daemon plans altitudes above home; give the " \
        "item a relative or AMSL altitude"
    assert error("l.plan", plan([waypoint(frame=1)])) == \
        "l.plan: mission.items[0]: MAV_CMD_NAV_WAYPOINT (16): MAV_FRAME_LOCAL_NED (1) is not a " \
        "global position frame (expected 3, relative to home, or 0, AMSL)"
    # "calculated above terrain" with no terrain data: QGC writes a null altitude
    terrain = {**waypoint(frame=0, alt=None), "AltitudeMode": 3, "Altitude": 40}
    assert error("n.plan", plan([terrain])) == \
        "n.plan: mission.items[0]: MAV_CMD_NAV_WAYPOINT (16): its altitude (params[6]) is null " \
        "(AltitudeMode 3, calculated above terrain: QGroundControl had no terrain data for it)"
    assert error("below.plan", plan([waypoint(frame=0, alt=480)])) == \
        "below.plan: mission.items[0]: altitude -8 m above home: a task must be above home " \
        "(> 0 m)"
    assert error("h.waypoints", "QGC WPL 110\n1\t0\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t520\t1\n") \
        == "h.waypoints: line 2: MAV_CMD_NAV_WAYPOINT (16): altitude 520 m is AMSL " \
           "(MAV_FRAME_GLOBAL (0)) and the file (no home line, seq 0) gives no AMSL altitude " \
           "to make it relative to home"


def test_text_that_is_not_utf8(here: Path) -> None:
    assert error("t.csv", (CSV_HEADER + "T1,47.3985,8.5462,20\n").encode()
                 + "T2,Zürich,8.5462,20\n".encode("latin-1")) == \
        "t.csv: line 3: not UTF-8 text (byte 0xfc); save the file as UTF-8"
    assert error("p.plan", plan([]).encode().replace(b"QGroundControl", b"QGr\xf6und")) == \
        "p.plan: line 3: not UTF-8 text (byte 0xf6); save the file as UTF-8"
    assert error("k.kml", kml("<Placemark><name>Zürich</name></Placemark>")
                 .encode().replace("ü".encode(), b"\xfc")) == \
        "k.kml: line 4 column 19: invalid XML: Invalid bytes in character encoding: not UTF-8 " \
        "text (or not the encoding its XML declaration names); save the file as UTF-8"


def test_json_and_xml_that_do_not_parse_name_the_line_and_column(here: Path) -> None:
    assert error("p.plan", '{\n    "fileType": "Plan",\n    "mission": {,}\n}') == \
        "p.plan: line 3 column 17: invalid JSON: Expecting property name enclosed in double " \
        "quotes"
    assert error("g.geojson", '{"type": "FeatureCollection", "features": [NaN]}') == \
        "g.geojson: JSON: invalid JSON: NaN is not a JSON number"
    assert error("k.kml", kml("<Placemark><name>A</Placemark>")) == \
        "k.kml: line 4 column 31: invalid XML: Opening and ending tag mismatch: name line 4 and " \
        "Placemark"


def test_a_file_that_is_not_of_its_format(here: Path) -> None:
    assert error("x.plan", json.dumps({"fileType": "Mission", "mission": {}})) == \
        'x.plan: fileType: expected "Plan", got \'Mission\': not a QGroundControl plan'
    assert error("x.geojson", json.dumps({"type": "Point", "coordinates": [8.5, 47.3]})) == \
        'x.geojson: type: expected "FeatureCollection" or "Feature", got \'Point\' (wrap the ' \
        "geometry in a Feature)"
    assert error("plan.json", plan([])) == \
        "plan.json: fileType: this is a QGroundControl plan: name the file .plan"
    assert error("x.kml", '<?xml version="1.0"?><gpx><wpt lat="1" lon="2"/></gpx>') == \
        "x.kml: line 1: expected a <kml> document, got <gpx>"
    assert error("y.geojson", collection(feature({"type": "Pointy", "coordinates": [8.5, 47.3]},
                                                 id="X"))) == \
        "y.geojson: features[0] (id 'X'): geometry: type 'Pointy' is not a GeoJSON geometry " \
        "(one of Point, MultiPoint, LineString, MultiLineString, Polygon, MultiPolygon, " \
        "GeometryCollection)"


def test_kml_that_fastkml_refuses_names_the_placemark_and_the_element(here: Path) -> None:
    assert error("a.kml", kml("<Placemark><name>A</name><Point><altitudeMode>above</altitudeMode>"
                              "<coordinates>8.5,47.3,3</coordinates></Point></Placemark>")) == \
        "a.kml: Placemark 'A': invalid KML: <altitudeMode>: Unknown value 'above' for " \
        "AltitudeMode. Known values are clampToGround, relativeToGround, absolute, " \
        "clampToSeaFloor, relativeToSeaFloor."
    assert error("b.kml", kml("<Placemark><name>B</name><Point><coordinates>8.5,47.3 8.6,47.3"
                              "</coordinates></Point></Placemark>")) == \
        "b.kml: Placemark 'B': a Point has one position, got 2"


def test_a_kmz_without_a_kml_inside_or_not_a_zip(here: Path) -> None:
    assert error("s.kmz", kmz({"files/icon.png": b"\x89PNG", "readme.txt": "hello"})) == \
        "s.kmz: file: no .kml file inside (a KMZ is a zip archive holding doc.kml)"
    assert error("t.kmz", SITE_KML) == \
        "t.kmz: file: not a KMZ: a KMZ is a zip archive holding doc.kml"
    assert error("u.kmz", kmz({"doc.kml": kml("<Placemark><name>A</name><Point><coordinates>"
                                              "8.5,47.3,1,2</coordinates></Point></Placemark>")})) \
        == "u.kmz: Placemark 'A': coordinates: '8.5,47.3,1,2': expected " \
           "longitude,latitude[,altitude]"
    assert error("v.kmz", kmz({"doc.kml": "<kml>"})) == \
        "v.kmz: doc.kml line 1 column 6: invalid XML: Premature end of data in tag kml line 1"


def test_a_csv_missing_a_required_column(here: Path) -> None:
    assert error("t.csv", "id,latitude,alt_rel_m\nT1,47.3985,20\n") == \
        "t.csv: line 1: missing column 'lon_deg' (or lon, lng, longitude): the header needs " \
        "id, lat_deg, lon_deg"
    assert error("u.csv", "id,lat,latitude,lon\nT1,47.3985,47.3985,8.5462\n") == \
        "u.csv: line 1: columns 'lat' and 'latitude' are both lat_deg"
    assert error("e.csv", "") == \
        "e.csv: line 1: no header line (expected at least id, lat_deg, lon_deg)"


def test_a_number_that_is_not_a_number(here: Path) -> None:
    assert error("t.csv", CSV_HEADER + "T1,\"47,3985\",8.5462,20\n") == \
        "t.csv: line 2: lat_deg: '47,3985' is not a number (use a decimal point)"
    assert error("g.geojson", collection(feature(point(8.5462, 47.3985), id="T1",
                                                 priority="high"))) == \
        "g.geojson: features[0] (id 'T1'): priority: 'high' is not a number"
    assert error("k.kml", kml("<Placemark><name>North pad</name><Point><coordinates>"
                              "8.5462,47.39x</coordinates></Point></Placemark>")) == \
        "k.kml: Placemark 'North pad': coordinates: '47.39x' is not a number"
    hold = waypoint()
    hold["params"] = ["5", 0, 0, None, 47.3985, 8.5462, 30]
    assert error("p.plan", plan([hold])) == "p.plan: mission.items[0]: params[0]: '5' is not a " \
                                            "number"
    assert error("w.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t488\t1\n"
                                "1\t0\t3\tsixteen\t0\t0\t0\t0\t47.4\t8.54\t30\t1\n") == \
        "w.waypoints: line 3: command: 'sixteen' is not an integer"
    assert error("f.waypoints", "QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t47.4\t8.54\t30\t1\n") == \
        "f.waypoints: line 2: expected 12 tab-separated fields (seq current frame command " \
        "param1 param2 param3 param4 lat lon alt autocontinue), got 11"


def test_priority_and_required_follow_geotask(here: Path) -> None:
    assert error("r.geojson", collection(feature(point(8.5462, 47.3985), id="T1", priority=5,
                                                 required=True))) == \
        "r.geojson: features[0] (id 'T1'): priority: task T1 is required; a priority is what " \
        "leaving out an optional one costs (set required = false)"
    assert error("o.csv", "id,lat,lon,required\nT1,47.3985,8.5462,no\n") == \
        "o.csv: line 2: priority: task T1 is optional (required = false) and needs a priority: " \
        "what leaving it out costs, in the cost's unit"
    assert error("b.csv", "id,lat,lon,required\nT1,47.3985,8.5462,maybe\n") == \
        "b.csv: line 2: required: expected true or false, got 'maybe'"


def test_a_misspelt_property_or_column_is_an_error_other_unknown_ones_are_ignored(
        here: Path) -> None:
    assert error("g.geojson", collection(feature(point(8.5462, 47.3985), id="T1",
                                                 prority=5))) == \
        "g.geojson: features[0] (id 'T1'): unknown property 'prority' (did you mean 'priority'?)"
    assert error("t.csv", "id,lat,lon,sigma\nT1,47.3985,8.5462,3\n") == \
        "t.csv: line 1: unknown column 'sigma' (did you mean 'sigma_m'?)"
    assert error("k.kml", kml('<Placemark><name>A</name><ExtendedData><Data name="service">'
                              "<value>3</value></Data></ExtendedData><Point><coordinates>"
                              "8.5,47.3</coordinates></Point></Placemark>")) == \
        "k.kml: Placemark 'A': unknown ExtendedData name 'service' (did you mean 'service_s'?)"


def test_a_fence_property_on_a_point_or_an_unknown_fence_kind(here: Path) -> None:
    assert error("f.geojson", collection(feature(point(8.5462, 47.3985), id="T1",
                                                 fence="exclusion"))) == \
        "f.geojson: features[0] (id 'T1'): fence: a Point is no fence (only a Polygon or a " \
        "MultiPolygon)"
    assert error("k.geojson", collection(feature({"type": "Polygon", "coordinates": [SQUARE]},
                                                 fence="keep-out"))) == \
        "k.geojson: features[0]: fence: expected 'exclusion' or 'inclusion', got 'keep-out'"


def test_a_tasks_own_property_on_a_rally_point(here: Path) -> None:
    assert error("r.geojson", collection(feature(point(8.5462, 47.3985), id="R1", kind="rally",
                                                 priority=40))) == \
        "r.geojson: features[0] (id 'R1'): priority: a rally point has no priority (it is no " \
        "task)"
    assert error("r.kml", kml(
        "<Folder><name>rally</name><Placemark><name>R1</name><ExtendedData><Data "
        'name="service_s"><value>5</value></Data></ExtendedData><Point><coordinates>8.5462,'
        "47.3985</coordinates></Point></Placemark></Folder>")) == \
        "r.kml: Placemark 'R1': service_s: a rally point has no service_s (it is no task)"


def test_a_file_that_cannot_be_read(here: Path) -> None:
    with pytest.raises(ConfigError, match=r"^gone\.plan: file: no such file$"):
        read_source("gone.plan")
    Path("dir.csv").mkdir()
    with pytest.raises(ConfigError, match=r"^dir\.csv: file: is a directory, expected a task "
                                          r"file$"):
        read_source("dir.csv")
    write("x.csv", CSV_HEADER + "T1,47.3985,8.5462,x\n")
    with pytest.raises(ConfigError, match=r"^ops/x\.csv: line 2: alt_rel_m: 'x' is not a "
                                          r"number$"):
        read_source("x.csv", name="ops/x.csv")


# ================================================================ several files, and damage


def test_read_sources_reads_several_files(here: Path) -> None:
    write("a.csv", CSV_HEADER + "A1,47.3985,8.5462,20\n")
    contents = read_sources([DATA / "site.plan", "a.csv"])
    assert [c.format for c in contents] == ["plan", "csv"]
    assert all(isinstance(c, SourceContents) for c in contents)
    assert [t.id for c in contents for t in c.tasks][-2:] == ["M6.4", "A1"]


def test_a_task_id_in_two_files_names_both(here: Path) -> None:
    write("a.csv", CSV_HEADER + "A1,47.3985,8.5462,20\nT1,47.3986,8.5462,20\n")
    write("b.geojson", collection(feature(point(8.5462, 47.3987), name="Mast"),
                                  feature(point(8.5462, 47.3988), id="T1")))
    with pytest.raises(ConfigError) as exc:
        read_sources(["a.csv", "b.geojson"])
    assert str(exc.value) == "b.geojson: features[1] (id 'T1'): task id 'T1' is also a.csv: " \
                             "line 3"


def test_read_sources_with_one_bad_file_raises_and_returns_nothing(here: Path) -> None:
    write("good.csv", CSV_HEADER + "A1,47.3985,8.5462,20\n")
    write("bad.geojson", collection(feature(point(8.5462, 147.3985), id="T1")))
    result: tuple[SourceContents, ...] | None = None
    with pytest.raises(ConfigError, match=r"^bad\.geojson: features\[0\] \(id 'T1'\): latitude"):
        result = read_sources(["good.csv", "bad.geojson"])
    assert result is None
    assert len(read_sources(["good.csv"])) == 1  # the good one alone is fine


@pytest.mark.parametrize("name", ["site.plan", "site.geojson", "site.kml", "site.waypoints",
                                  "tasks.csv", "site.kmz"])
def test_a_damaged_file_gives_a_config_error_never_a_traceback(here: Path, name: str) -> None:
    """Cut short anywhere, or with bytes flipped: contents or one ConfigError, nothing else."""
    if name == "site.kmz":
        data = kmz({"doc.kml": SITE_KML})
    else:
        data = (DATA / name).read_bytes()
    rng = random.Random(22)
    damaged = [data[:cut] for cut in range(0, len(data), max(1, len(data) // 60))]
    for _ in range(60):
        flipped = bytearray(data)
        for at in rng.sample(range(len(data)), 3):
            flipped[at] = rng.randrange(256)
        damaged.append(bytes(flipped))
    for k, content in enumerate(damaged):
        write(name, content)
        try:
            read_source(name)
        except ConfigError as exc:
            assert str(exc).startswith(f"{name}: ") and "\n" not in str(exc), (k, str(exc))


def test_a_task_file_may_name_the_kinds_of_vehicle_for_each_task(here: Path) -> None:
    from gcs_alloc.vehicle_types import VehicleType
    write("pads.geojson", json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.5456, 47.3978]},
         "properties": {"id": "PAD", "alt_rel_m": 10, "vehicle_types": ["copter", "VTOL"]}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.5460, 47.3980]},
         "properties": {"id": "ANY", "alt_rel_m": 10}}]}))
    tasks = {t.id: t for t in read_source("pads.geojson").tasks}
    assert tasks["PAD"].vehicle_types == (VehicleType.COPTER, VehicleType.VTOL)
    assert tasks["ANY"].vehicle_types == ()
    write("ground.csv", "id,lat_deg,lon_deg,alt_rel_m,types\nG1,47.3978,8.5456,5,rover\n"
                        "G2,47.3979,8.5457,5,copter; rover\n")
    rows = {t.id: t.vehicle_types for t in read_source("ground.csv").tasks}
    assert rows == {"G1": (VehicleType.ROVER,), "G2": (VehicleType.COPTER, VehicleType.ROVER)}
    bad = error("bad.csv", "id,lat_deg,lon_deg,alt_rel_m,vehicle_types\nB,47.3,8.5,5,boat\n")
    assert "bad.csv: line 2" in bad and "'boat' is not one of" in bad, bad
