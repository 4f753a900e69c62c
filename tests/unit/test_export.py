"""``gcs-alloc export``: the logged plan as QGroundControl .plan files, GeoJSON and KML.

The logs are the real fleet supervisor's (``report_routes_scenario``: two PX4 vehicles flying
routes of several tasks, a route changed by a reload; an ArduPilot pair written here the same
way), written with the daemon's own writer; ``tests/data/golden-demo.mcap`` is a real demo run
logged before the items' params were, so its params are made again by the planner. What the
exports say is compared with what the supervisor sent (its Upload actions) and logged, by meaning.
"""

from __future__ import annotations

import base64
import copy
import dataclasses
import io
import json
import math
from collections.abc import Mapping
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any

import geojson
import pytest
from fastkml import kml
from report_routes_scenario import ROUTES, run_routes_scenario
from report_scenario import WALL0_NS, _StampedShell, write_log, write_operator_log
from supervisor_shell import ARDUPILOT, FakeVehicle, geo_task, settings

from gcs_alloc.cli.main import main
from gcs_alloc.export import ExportError, ParamsSource, snapshot_at
from gcs_alloc.export.geojson_doc import geojson_document
from gcs_alloc.export.kml_doc import UNASSIGNED_FOLDER, kml_document
from gcs_alloc.export.qgc import plan_document
from gcs_alloc.mavlink_vocab import MavAutopilot, MavFrame
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import LoggedMessage, read_stream
from gcs_alloc.mcaplog.writer import McapLogWriter
from gcs_alloc.mission.items import HomePolicy, MissionItem, compare_missions, item_from_message
from gcs_alloc.mission.planner import MissionTemplate
from gcs_alloc.mission.stored import storage_model_for, stored_mission
from gcs_alloc.supervisor import actions as act

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "data" / "golden-demo.mcap"
DEMO_CONFIG = ROOT / "config" / "daemon-demo.toml"


# --- the logs ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def routes(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, _StampedShell]:
    path = tmp_path_factory.mktemp("export") / "routes.mcap"
    return path, write_log(path, run_routes_scenario())


def _ardupilot_scenario() -> _StampedShell:
    """Two ArduCopters, three tasks each way: routes with ArduPilot's home item at seq 0."""
    tasks = (geo_task("A1", -60, 10), geo_task("A2", -55, 40, 15.0), geo_task("B1", 60, 10),
             geo_task("B2", 55, 40), geo_task("B3", 50, 70, 20.0))
    vehicles = [FakeVehicle(1, (-50, 0, 0), autopilot=ARDUPILOT),
                FakeVehicle(2, (50, 0, 0), autopilot=ARDUPILOT)]
    sh = _StampedShell(settings(tasks, fleet=frozenset({1, 2}), engine=ROUTES), vehicles)
    sh.sup.started(["udpin:127.0.0.1:14540"], sh.now)
    sh.collect()
    sh.telemetry()
    sh.settle()
    sh.run(3.0, 0.5)
    return sh


@pytest.fixture(scope="module")
def ardupilot(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, _StampedShell]:
    path = tmp_path_factory.mktemp("export") / "ardupilot.mcap"
    return path, write_log(path, _ardupilot_scenario())


def _messages(path: Path) -> list[LoggedMessage]:
    messages, _ = read_stream(path)
    return messages


def _uploads(sh: _StampedShell) -> list[tuple[float, act.Upload]]:
    return [(t, a) for t, a in sh.stamped if isinstance(a, act.Upload)]


def _last_upload(sh: _StampedShell, sysid: int, at_s: float = math.inf) -> act.Upload:
    """The last mission the supervisor sent ``sysid`` (every upload of these scenarios is
    accepted) at or before ``at_s``."""
    return [a for t, a in _uploads(sh) if a.sysid == sysid and t <= at_s][-1]


def _logged_items(record: Mapping[str, Any]) -> tuple[MissionItem, ...]:
    """An upload record's items as mission items (a null param is NaN)."""
    return tuple(MissionItem(
        seq=it["seq"], command=it["command"], frame=it["frame"], x=it["x"], y=it["y"], z=it["z"],
        autocontinue=it["autocontinue"],
        **{f"param{k}": math.nan if v is None else v for k, v in enumerate(it["params"], 1)})
        for it in record["items"])


def _without_params(messages: list[LoggedMessage]) -> list[LoggedMessage]:
    """``messages`` as a log written before the items' params were logged has them."""
    out = []
    for m in messages:
        if m.topic == topics.UPLOAD_RESULT.name:
            items = [{k: v for k, v in it.items()
                      if k not in ("params", "autocontinue", "current")}
                     for it in m.data["items"]]
            m = m._replace(data={**m.data, "items": items})
        out.append(m)
    return out


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


# --- a checker of the .plan format, from QGC's published format and its loaders ------------------


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def qgc_plan_problems(doc: Mapping[str, Any]) -> list[str]:
    """What keeps ``doc`` from being a .plan QGroundControl loads (empty: nothing).

    From docs.qgroundcontrol.com's Plan File Format and the keys QGC's loaders require:
    ``JsonHelper::validateExternalQGCJsonFile`` (fileType "Plan", version 1, groundStation),
    ``MissionController::_loadJsonMissionFileV2`` (mission version 2; plannedHomePosition,
    items, firmwareType required; vehicleType, cruiseSpeed, hoverSpeed, globalPlanAltitudeMode
    numbers if there), ``MissionItem::load`` (type "SimpleItem", frame, command, params of 7
    numbers or nulls, autoContinue; doJumpId a number if there), ``SimpleMissionItem::load``
    (AltitudeMode, Altitude, AMSLAltAboveTerrain all three or none), the fence and rally
    versions 2.
    """
    p: list[str] = []
    if doc.get("fileType") != "Plan":
        p.append("fileType is not 'Plan'")
    if doc.get("version") != 1 or not isinstance(doc.get("version"), int):
        p.append("version is not 1")
    if not isinstance(doc.get("groundStation"), str):
        p.append("groundStation is not a string")
    m = doc.get("mission")
    if not isinstance(m, dict):
        return [*p, "no mission object"]
    if m.get("version") != 2:
        p.append("mission.version is not 2")
    for key in ("firmwareType",):
        if not _number(m.get(key)):
            p.append(f"mission.{key} is not a number")
    for key in ("vehicleType", "cruiseSpeed", "hoverSpeed", "globalPlanAltitudeMode"):
        if key in m and not _number(m[key]):
            p.append(f"mission.{key} is not a number")
    home = m.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3 and all(_number(v) for v in home)):
        p.append("mission.plannedHomePosition is not [lat, lon, alt]")
    items = m.get("items")
    if not isinstance(items, list) or not items:
        return [*p, "mission.items is not a non-empty list"]
    for k, it in enumerate(items):
        where = f"mission.items[{k}]"
        if it.get("type") != "SimpleItem":
            p.append(f"{where}.type is not 'SimpleItem'")
        if not isinstance(it.get("autoContinue"), bool):
            p.append(f"{where}.autoContinue is not a bool")
        for key in ("command", "frame"):
            if not isinstance(it.get(key), int) or isinstance(it.get(key), bool):
                p.append(f"{where}.{key} is not an integer")
        if "doJumpId" in it and not _number(it["doJumpId"]):
            p.append(f"{where}.doJumpId is not a number")
        params = it.get("params")
        if not (isinstance(params, list) and len(params) == 7
                and all(v is None or _number(v) for v in params)):
            p.append(f"{where}.params is not 7 numbers or nulls")
        alt_keys = {"AltitudeMode", "Altitude", "AMSLAltAboveTerrain"} & set(it)
        if alt_keys and len(alt_keys) != 3:
            p.append(f"{where} has {sorted(alt_keys)} of AltitudeMode/Altitude/"
                     "AMSLAltAboveTerrain, not all three")
        elif alt_keys and not (_number(it["AltitudeMode"]) and _number(it["Altitude"])
                               and (it["AMSLAltAboveTerrain"] is None
                                    or _number(it["AMSLAltAboveTerrain"]))):
            p.append(f"{where}'s altitude keys are not numbers")
    for key, lists in (("geoFence", ("circles", "polygons")), ("rallyPoints", ("points",))):
        part = doc.get(key)
        if part is None:
            continue  # optional
        if part.get("version") != 2 or not all(isinstance(part.get(x), list) for x in lists):
            p.append(f"{key} is not version 2 with {', '.join(lists)}")
    return p


def test_the_checker_refuses_what_qgc_refuses():
    good = {"fileType": "Plan", "version": 1, "groundStation": "x",
            "mission": {"version": 2, "firmwareType": 12, "plannedHomePosition": [1, 2, 3],
                        "items": [{"type": "SimpleItem", "autoContinue": True, "command": 16,
                                   "frame": 3, "params": [0, 0, 0, None, 1, 2, 3]}]}}
    assert qgc_plan_problems(good) == []
    for path, value, says in ((("fileType",), "plan", "fileType"),
                              (("mission", "items", 0, "params"), [0, 0, 0, 1, 2, 3], "params"),
                              (("mission", "items", 0, "Altitude"), 3, "not all three"),
                              (("mission", "firmwareType"), "PX4", "firmwareType")):
        broken = copy.deepcopy(good)
        where: Any = broken
        for key in path[:-1]:
            where = where[key]
        where[path[-1]] = value
        assert any(says in x for x in qgc_plan_problems(broken)), says


# --- .plan --------------------------------------------------------------------------------------


def _plan_items_mean(plan: Mapping[str, Any], sent: tuple[MissionItem, ...]) -> None:
    """The .plan's items are ``sent`` (less ArduPilot's home item), field by field."""
    body = [it for it in sent if not (it.seq == 0 and it.frame == MavFrame.GLOBAL_INT)]
    items = plan["mission"]["items"]
    assert len(items) == len(body)
    plain = {MavFrame.GLOBAL_RELATIVE_ALT_INT: 3, MavFrame.GLOBAL_INT: 0}
    for k, (got, want) in enumerate(zip(items, body, strict=True), start=1):
        assert got["doJumpId"] == k
        assert got["command"] == int(want.command)
        assert got["frame"] == plain.get(want.frame, int(want.frame))
        assert got["autoContinue"] is want.autocontinue
        p = got["params"]
        for mine, theirs in zip(p[:4], (want.param1, want.param2, want.param3, want.param4),
                                strict=True):
            assert (mine is None and math.isnan(theirs)) or mine == theirs
        assert abs(p[4] * 1e7 - want.x) < 1e-6 and abs(p[5] * 1e7 - want.y) < 1e-6
        assert p[6] == want.z
        if got["frame"] == 3:
            assert (got["AltitudeMode"], got["Altitude"], got["AMSLAltAboveTerrain"]) == \
                (1, want.z, None)


def test_plan_per_vehicle_is_its_last_uploaded_mission(routes, tmp_path):
    path, sh = routes
    code, out, err = _cli("export", str(path), "--format", "plan", "--out", str(tmp_path))
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tasks.plan", "veh1.plan",
                                                          "veh2.plan"]
    logged = {m.data["sysid"]: m.data for m in _messages(path)
              if m.topic == topics.UPLOAD_RESULT.name}  # the last upload record of each
    for sysid in (1, 2):
        plan = json.loads((tmp_path / f"veh{sysid}.plan").read_text())
        assert qgc_plan_problems(plan) == []
        sent = _last_upload(sh, sysid).items
        _plan_items_mean(plan, sent)  # what the supervisor sent
        _plan_items_mean(plan, _logged_items(logged[sysid]))  # what its log says it sent
        m = plan["mission"]
        assert (m["firmwareType"], m["vehicleType"]) == (12, 2)  # PX4 quadrotors
        takeoff = sent[0]
        assert m["plannedHomePosition"] == [takeoff.x / 1e7, takeoff.y / 1e7, 488.0]
        assert plan["groundStation"] == "gcs-alloc"
        assert f"veh{sysid}.plan" in out
    # Vehicle 1's route changed on the reload: its plan is the last one sent, W2 > W4 > W3.
    wps = [it["params"][4:6] for it in json.loads((tmp_path / "veh1.plan").read_text())
           ["mission"]["items"] if it["command"] == 16]
    snap = snapshot_at(_messages(path))
    assert wps == [pytest.approx([snap.task(t).lat_deg, snap.task(t).lon_deg], abs=1e-7)
                   for t in ("W2", "W4", "W3")]
    assert snap.vehicle(1).mission is not None
    assert snap.vehicle(1).mission.route == ("W2", "W4", "W3")
    assert snap.vehicle(1).mission.params is ParamsSource.LOGGED


def test_plan_of_an_ardupilot_keeps_its_home_item_as_the_planned_home(ardupilot, tmp_path):
    path, sh = ardupilot
    code, _, err = _cli("export", str(path), "--format", "plan", "--out", str(tmp_path))
    assert code == 0, err
    for sysid in (1, 2):
        plan = json.loads((tmp_path / f"veh{sysid}.plan").read_text())
        assert qgc_plan_problems(plan) == []
        sent = _last_upload(sh, sysid).items
        home = sent[0]
        assert home.frame == MavFrame.GLOBAL_INT  # the planner's home item for ArduPilot
        assert plan["mission"]["firmwareType"] == 3
        assert plan["mission"]["plannedHomePosition"] == [home.x / 1e7, home.y / 1e7, home.z]
        _plan_items_mean(plan, sent)
        assert len(plan["mission"]["items"]) == len(sent) - 1


def test_params_made_again_by_the_planner_are_those_logged(routes):
    """A log without params (written before they were logged): the planner, given the
    template, makes the same params as the daemon sent."""
    path, sh = routes
    stripped = _without_params(_messages(path))
    rebuilt = snapshot_at(stripped, template=sh.sup.settings.template)
    logged = snapshot_at(_messages(path))
    for sysid in (1, 2):
        a, b = rebuilt.vehicle(sysid).mission, logged.vehicle(sysid).mission
        assert a is not None and b is not None
        assert (a.params, b.params) == (ParamsSource.REBUILT, ParamsSource.LOGGED)
        assert compare_missions(a.items, b.items) == []
        assert compare_missions(a.items, _last_upload(sh, sysid).items) == []
    assert any("made again with the daemon's planner" in n for n in rebuilt.notes)
    # Another template (a 5 m radius) makes other params: they are not taken from the log.
    other = snapshot_at(stripped, template=MissionTemplate(acceptance_radius_m=5.0))
    mission = other.vehicle(1).mission
    assert mission is not None and mission.items[1].param2 == 5.0


def test_params_the_planner_does_not_make_again_are_refused(routes):
    """An item the planner never makes (a speed change) in a log without params: refused with
    the reason, not given made-up params."""
    path, _ = routes
    messages = _without_params(_messages(path))
    k = max(i for i, m in enumerate(messages) if m.topic == topics.UPLOAD_RESULT.name)
    rec = messages[k].data
    items = [dict(it) for it in rec["items"]]
    items[1] = {**items[1], "command": 178, "frame": 2}  # MAV_CMD_DO_CHANGE_SPEED
    messages[k] = messages[k]._replace(data={**rec, "items": items})
    with pytest.raises(ExportError, match=f"vehicle {rec['sysid']}'s mission .* has no params "
                                          "in the log and the planner does not make it again"):
        snapshot_at(messages)


def _read_back(messages: list[LoggedMessage], sysid: int, before_ns: int) -> list[MissionItem]:
    """The mission ``sysid`` read back (its MISSION_ITEM_INTs in the raw telemetry) by
    ``before_ns``: each seq's last item."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    by_seq: dict[int, MissionItem] = {}
    for m in messages:
        if m.topic != topics.RAW_TELEMETRY.name or m.log_time_ns > before_ns \
                or m.data["sysid"] != sysid or m.data["msg_name"] != "MISSION_ITEM_INT":
            continue
        for msg in mavlink2.MAVLink(None).parse_buffer(base64.b64decode(m.data["data_b64"])):
            by_seq[msg.seq] = item_from_message(msg)
    return [by_seq[k] for k in sorted(by_seq)]


def test_golden_demo_params_made_again_are_what_the_vehicles_read_back():
    """The demo log predates logged params: made again from the demo's config, they are what
    each mock vehicle read back after storing them (PX4 keeps them; ArduPilot what it packs)."""
    from gcs_alloc.daemon.config import load_config

    messages = _messages(GOLDEN)
    template = load_config(DEMO_CONFIG).settings.template
    snap = snapshot_at(messages, template=template)
    uploads = {m.data["sysid"]: m for m in messages if m.topic == topics.UPLOAD_RESULT.name}
    assert sorted(uploads) == [1, 2, 3, 4]
    autopilots = {}
    for sysid, rec in uploads.items():
        v = snap.vehicle(sysid)
        assert v.mission is not None and v.mission.params is ParamsSource.REBUILT
        assert v.autopilot is not None  # from the raw HEARTBEATs
        autopilots[sysid] = v.autopilot
        back = _read_back(messages, sysid, rec.log_time_ns)
        model = storage_model_for(v.autopilot)
        home = HomePolicy.VEHICLE_REPORTS if v.autopilot == MavAutopilot.ARDUPILOTMEGA \
            else HomePolicy.COMPARE
        assert compare_missions(stored_mission(v.mission.items, model), back, home=home) == []
        waypoint = next(it for it in v.mission.items
                        if it.command == 16 and it.frame != MavFrame.GLOBAL_INT)  # not home
        assert (waypoint.param1, waypoint.param2) == (template.loiter_time_s,
                                                      template.acceptance_radius_m)
        plan = plan_document(v, home_alt_amsl_m=snap.home_alt_amsl_m)
        assert qgc_plan_problems(plan) == []
        assert plan["mission"]["firmwareType"] == v.autopilot
    assert set(autopilots.values()) == {MavAutopilot.PX4, MavAutopilot.ARDUPILOTMEGA}


def test_golden_demo_without_config_says_its_params_are_the_template_defaults(tmp_path):
    code, _, err = _cli("export", str(GOLDEN), "--format", "plan", "--out", str(tmp_path))
    assert code == 0
    assert "no --config given" in err
    assert len(list(tmp_path.glob("veh*.plan"))) == 4


def test_a_refused_or_unverified_upload_is_said(tmp_path):
    """The operator scenario: vehicle 2 refuses its first upload (NO_SPACE), vehicle 3's first
    read-back fails; both verified 2 s later."""
    path = tmp_path / "operator.mcap"
    write_operator_log(path)
    early = snapshot_at(_messages(path), at_s=1.0)
    assert early.vehicle(2).mission is None
    assert "failed (MAV_MISSION_NO_SPACE)" in str(early.vehicle(2).mission_note)
    assert early.vehicle(3).mission is not None  # acknowledged: it was uploaded
    assert "not verified (read-back failed)" in str(early.vehicle(3).mission_note)
    code, out, _ = _cli("export", str(path), "--format", "plan", "--at", "1",
                        "--out", str(tmp_path / "early"))
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "early").iterdir()) == \
        ["tasks.plan", "veh1.plan", "veh3.plan", "veh4.plan"]
    assert "vehicle 2: no .plan (an upload at 0.0 s failed (MAV_MISSION_NO_SPACE)" in out
    late = snapshot_at(_messages(path))
    assert all(v.mission is not None and v.mission_note is None and v.mission.verified
               for v in late.vehicles)


# --- GeoJSON ------------------------------------------------------------------------------------


def _last_routes(path: Path, at_ns: float = math.inf) -> dict[int, list[str]]:
    recs = [m.data for m in _messages(path) if m.topic == topics.ROUTES.name
            and m.log_time_ns <= at_ns]
    return {int(k): v for k, v in recs[-1]["routes"].items()}


def test_geojson_is_valid_with_every_task_once_and_routes_in_order(routes, tmp_path):
    path, _ = routes
    code, _, err = _cli("export", str(path), "--format", "geojson", "--out", str(tmp_path))
    assert code == 0, err
    text = (tmp_path / "plan.geojson").read_text()
    checked = geojson.loads(text)  # (which rounds coordinates to 6 decimals as it reads)
    assert checked.is_valid, checked.errors()
    feats = json.loads(text)["features"]
    tasks = [f for f in feats if f["properties"]["kind"] == "task"]
    ids = [f["properties"]["id"] for f in tasks]
    last_map = json.loads([m.data for m in _messages(path)
                           if m.topic == topics.TASKS_GEOJSON.name][-1]["geojson"])
    assert sorted(ids) == sorted(f["properties"]["id"] for f in last_map["features"])
    assert len(ids) == len(set(ids))
    by_id = {f["properties"]["id"]: f for f in tasks}
    routes_now = _last_routes(path)
    snap = snapshot_at(_messages(path))
    for sysid, route in routes_now.items():
        [line] = [f for f in feats if f["properties"]["kind"] == "route"
                  and f["properties"]["vehicle"] == sysid]
        assert line["properties"]["tasks"] == route
        coords = line["geometry"]["coordinates"]
        assert coords[1:] == [by_id[t]["geometry"]["coordinates"] for t in route]
        v = snap.vehicle(sysid)
        assert coords[0] == pytest.approx([v.lon_deg, v.lat_deg], abs=1e-7)
        [here] = [f for f in feats if f["properties"]["kind"] == "vehicle"
                  and f["properties"]["vehicle"] == sysid]
        assert here["geometry"]["coordinates"] == coords[0]
        for order, t in enumerate(route, start=1):
            assert (by_id[t]["properties"]["vehicle"], by_id[t]["properties"]["order"]) == \
                (sysid, order)
    routed = {t for r in routes_now.values() for t in r}
    for tid, f in by_id.items():
        if tid not in routed:
            assert f["properties"]["vehicle"] is None and f["properties"]["order"] is None
        assert f["properties"]["alt_rel_m"] == 10.0
        lon, lat = f["geometry"]["coordinates"]
        assert (lat, lon) == pytest.approx((snap.task(tid).lat_deg, snap.task(tid).lon_deg),
                                           abs=1e-7)
    done = {f["properties"]["id"] for f in tasks if f["properties"]["done"]}
    assert {"W1", "W2", "E1"} <= done  # reached in the story
    assert not done & routed


def test_geojson_refuses_what_is_not_geojson(routes):
    path, _ = routes
    snap = snapshot_at(_messages(path))
    far = dataclasses.replace(snap.vehicles[0], route=())
    off = dataclasses.replace(snap.tasks[0], lat_deg=math.nan)  # no position GeoJSON allows
    with pytest.raises(ExportError, match="not valid GeoJSON"):
        geojson_document(dataclasses.replace(snap, vehicles=(far,), tasks=(off,)))


# --- KML ------------------------------------------------------------------------------------------


def test_kml_parses_back_with_the_same_placemarks(routes, tmp_path):
    path, _ = routes
    code, _, err = _cli("export", str(path), "--format", "kml", "--out", str(tmp_path))
    assert code == 0, err
    text = (tmp_path / "plan.kml").read_text(encoding="utf-8")
    [doc] = kml.KML.from_string(text.encode("utf-8")).features
    folders = {f.name: f for f in doc.features}
    snap = snapshot_at(_messages(path))
    assert set(folders) == {f"vehicle {v.sysid}" for v in snap.vehicles} | {UNASSIGNED_FOLDER}
    seen: list[str] = []
    for v in snap.vehicles:
        marks = {p.name: p for p in folders[f"vehicle {v.sysid}"].features}
        line = marks.pop(f"route of vehicle {v.sysid}")
        here = marks.pop(f"vehicle {v.sysid}")
        assert (here.geometry.x, here.geometry.y) == pytest.approx((v.lon_deg, v.lat_deg),
                                                                   abs=1e-7)
        names = list(marks)
        assert names == [f"{k}. {snap.task(t).name}" for k, t in enumerate(v.route, start=1)]
        coords = list(line.geometry.coords)
        assert coords[1:] == [tuple(marks[n].geometry.coords[0]) for n in names]
        for mark in marks.values():
            data = {d.name: d.value for d in mark.extended_data.elements}
            assert data["vehicle"] == str(v.sysid)
            seen.append(data["id"])
    for mark in folders[UNASSIGNED_FOLDER].features:
        data = {d.name: d.value for d in mark.extended_data.elements}
        t = snap.task(data["id"])
        assert (mark.geometry.x, mark.geometry.y) == pytest.approx((t.lon_deg, t.lat_deg),
                                                                   abs=1e-7)
        assert data["done"] == ("true" if t.done else "false")
        seen.append(data["id"])
    assert sorted(seen) == sorted(t.id for t in snap.tasks)  # every task once
    assert kml_document(snap) == text


# --- --at ---------------------------------------------------------------------------------------


def test_at_picks_the_plan_of_that_moment(routes, tmp_path):
    """At 3 s vehicle 1 had been sent W1 > W2 > W3; by the end, after the reload, W2 > W4 > W3."""
    path, sh = routes
    early, late = tmp_path / "early", tmp_path / "late"
    assert _cli("export", str(path), "--format", "plan", "--at", "3", "--out", str(early))[0] == 0
    assert _cli("export", str(path), "--format", "plan", "--out", str(late))[0] == 0
    then, now = (json.loads((d / "veh1.plan").read_text()) for d in (early, late))
    _plan_items_mean(then, _last_upload(sh, 1, at_s=3.0).items)
    _plan_items_mean(now, _last_upload(sh, 1).items)
    assert then != now
    snap_then = snapshot_at(_messages(path), at_s=3.0)
    snap_now = snapshot_at(_messages(path))
    assert snap_then.vehicle(1).mission is not None and snap_now.vehicle(1).mission is not None
    assert snap_then.vehicle(1).mission.route == ("W1", "W2", "W3")
    assert snap_now.vehicle(1).mission.route == ("W2", "W4", "W3")
    assert snap_then.vehicle(1).route == tuple(_last_routes(path, WALL0_NS + 3 * 10**9)[1])
    assert "W4" not in {t.id for t in snap_then.tasks}  # not yet loaded
    assert snap_then.decision_id < snap_now.decision_id


# --- bad input ----------------------------------------------------------------------------------


def _no_decision_log(path: Path) -> Path:
    w = McapLogWriter(path, software_version="test")
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    w.write(topics.DAEMON_EVENTS, {"kind": "start", "message": "started", "monotonic_s": 0.0},
            log_time_ns=1, publish_time_ns=1, now_s=0.0)
    w.finish(0.0)
    return path


@pytest.mark.parametrize("case", ["not mcap", "missing", "no decision", "before the first",
                                  "not finite", "no config"])
def test_bad_input_is_one_line_and_exit_2(routes, tmp_path, case):
    path, _ = routes
    args = {
        "not mcap": [str(tmp_path / "a.mcap"), "--format", "plan"],
        "missing": [str(tmp_path / "none.mcap"), "--format", "kml"],
        "no decision": [str(_no_decision_log(tmp_path / "quiet.mcap")), "--format", "geojson"],
        "before the first": [str(path), "--format", "plan", "--at", "-1"],
        "not finite": [str(path), "--format", "plan", "--at", "inf"],
        "no config": [str(path), "--format", "plan", "--config", str(tmp_path / "x.toml")],
    }[case]
    (tmp_path / "a.mcap").write_text("not a log\n")
    code, out, err = _cli("export", *args, "--out", str(tmp_path / "out"))
    assert code == 2
    assert out == ""
    assert len(err.splitlines()) == 1 and err.startswith("gcs-alloc export: ")
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()
    if case == "no decision":
        assert "no decision" in err
    if case == "before the first":
        assert "before the log's first decision" in err


def test_a_log_cut_short_exports_what_it_holds(routes, tmp_path):
    path, _ = routes
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) * 6 // 10])  # no summary, no footer: as after a SIGKILL
    code, out, err = _cli("export", str(cut), "--format", "geojson", "--out", str(tmp_path / "o"))
    assert code == 0, err
    assert "was cut short" in err and "plan.geojson" in out


def test_unreadable_output_directory_is_exit_2(routes, tmp_path):
    path, _ = routes
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = _cli("export", str(path), "--format", "kml", "--out", str(blocker / "sub"))
    assert code == 2 and err.startswith("gcs-alloc export: cannot write into")
