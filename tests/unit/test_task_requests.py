"""The operator's task requests (``gcs-alloc tasks``) applied to a task set: what changes, the
answer, and one-line refusals that change nothing; and carried out by the supervisor as the daemon
does (``carry_out``): an import's fences added and applied as a SIGHUP reload applies them, and
the log replayed."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from report_scenario import _StampedShell, write_log
from supervisor_shell import FRAME, PX4, FakeVehicle, Shell, geo_task, settings
from test_supervisor_fences import AIRPORT_EN, MARGIN_M, T1, WALL_EN, enu, fence, grown_wall

from gcs_alloc.daemon.config import read_task_file
from gcs_alloc.daemon.settings import Fence, FencePolicy, GeoTask, RallyPoint
from gcs_alloc.daemon.task_requests import RequestRefused, apply_request, carry_out
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.replay.log import replay_log
from gcs_alloc.supervisor import actions as act

DATA = Path(__file__).resolve().parents[1] / "data" / "sources"
A = GeoTask(id="A", lat_deg=47.0, lon_deg=8.0, alt_rel_m=10.0)
B = GeoTask(id="B", lat_deg=47.001, lon_deg=8.0, alt_rel_m=10.0, service_s=5.0)
FIELD = Fence(kind="inclusion", name="field", source="test",
              polygon=((47.39, 8.53), (47.39, 8.56), (47.41, 8.56), (47.41, 8.53)))
HOME = RallyPoint(lat_deg=47.3977, lon_deg=8.5456, alt_rel_m=0.0)


def test_list_changes_nothing_and_shows_every_set_field() -> None:
    new, answer = apply_request((A, B), {"op": "list"})
    assert new is None
    assert answer == {"ok": True, "tasks": [
        {"id": "A", "name": "A", "lat_deg": 47.0, "lon_deg": 8.0, "alt_rel_m": 10.0},
        {"id": "B", "name": "B", "lat_deg": 47.001, "lon_deg": 8.0, "alt_rel_m": 10.0,
         "service_s": 5.0}]}


def test_add_remove_and_set_priority() -> None:
    new, answer = apply_request((A,), {"op": "add", "tasks": [
        {"id": "C", "lat_deg": 47, "lon_deg": 8.002, "alt_rel_m": 12, "priority": 30}]})
    assert answer == {"ok": True, "added": ["C"]} and new is not None
    assert new.fences is None and new.rally is None  # only an import brings those
    c = new.tasks[1]
    assert (c.id, c.lat_deg, c.required, c.priority) == ("C", 47.0, False, 30.0)
    new, answer = apply_request(new.tasks, {"op": "set-priority", "id": "C", "priority": None})
    assert new is not None and new.tasks[1].required and new.tasks[1].priority is None
    new, answer = apply_request(new.tasks, {"op": "remove", "ids": ["A"]})
    assert new is not None and [t.id for t in new.tasks] == ["C"]
    assert answer["removed"] == ["A"]


def test_import_adds_a_files_tasks_fences_and_rally_points_to_those_in_force() -> None:
    plan = read_task_file(DATA / "site.plan")
    assert plan.fences and plan.rally
    new, answer = apply_request((A,), {"op": "import", "path": str(DATA / "site.plan")},
                                read_file=read_task_file, fences=(FIELD,), rally=(HOME,))
    assert new is not None and new.tasks == (A, *plan.tasks)
    assert new.fences == (FIELD, *plan.fences) and new.rally == (HOME, *plan.rally)
    assert answer["added"] == [t.id for t in plan.tasks]
    assert (answer["fences_added"], answer["rally_added"]) == (len(plan.fences),
                                                               len(plan.rally))
    n = len(plan.fences)
    assert answer["note"] == (
        f"{n} fence(s) added to the 1 in force (now {n + 1}): every mission made again against "
        f"them; {len(plan.rally)} rally point(s) added (now {len(plan.rally) + 1}); until a "
        "SIGHUP or a restart, which go back to the tasks_file files' (add this file there to "
        "keep them)")


def test_fences_and_rally_points_in_force_are_not_added_twice(tmp_path: Path) -> None:
    plan = read_task_file(DATA / "site.plan")
    new, answer = apply_request((A,), {"op": "import", "path": str(DATA / "site.plan")},
                                read_file=read_task_file, fences=plan.fences, rally=plan.rally)
    assert new is not None and new.tasks == (A, *plan.tasks)
    assert new.fences is None and new.rally is None, "nothing new: unchanged"
    assert answer["note"] == "those already in force not added twice"
    # A file of fences only, all in force: nothing to do, said in one line.
    zone = tmp_path / "zone.geojson"
    zone.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"fence": "exclusion", "name": "Tower"},
         "geometry": {"type": "Polygon", "coordinates": [[[8.5430, 47.3980], [8.5436, 47.3980],
                                                          [8.5436, 47.3984], [8.5430, 47.3980]]]}}
    ]}))
    fences = read_task_file(zone).fences
    with pytest.raises(RequestRefused) as info:
        apply_request((A,), {"op": "import", "path": str(zone)}, read_file=read_task_file,
                      fences=fences)
    assert str(info.value) == (f"import {zone}: nothing to add: no task, and its fences and "
                               "rally points are in force already")


@pytest.mark.parametrize(("request_", "error"), [
    ({"op": "fly"}, ("unknown request 'fly': expected one of list, add, remove, set-priority, "
                     "import")),
    ([], "unknown request None: expected one of list, add, remove, set-priority, import"),
    ({"op": "add", "tasks": []}, "add: expected a non-empty list of tasks"),
    ({"op": "add", "tasks": [{"id": "A", "lat_deg": 47.0, "lon_deg": 8.0, "alt_rel_m": 5}]},
     "add: task 'A' is already a task"),
    ({"op": "add", "tasks": [{"id": "C", "lat_deg": 95.0, "lon_deg": 8.0, "alt_rel_m": 5}]},
     "add: tasks[0]: GeoTask.lat_deg: expected <= 90, got 95"),
    ({"op": "add", "tasks": [{"id": "C", "lat_deg": 47.0}]},
     "add: tasks[0]: missing alt_rel_m, lon_deg"),
    ({"op": "add", "tasks": [{"id": "C", "lat": 47.0}]}, "add: tasks[0]: unknown key 'lat'"),
    ({"op": "remove", "ids": ["A", "Z"]}, "remove: 'Z' is not a task"),
    ({"op": "set-priority", "id": "A", "priority": -1},
     "set-priority: A: expected a number >= 0 or null, got -1"),
    ({"op": "import", "path": "/nonexistent/x.csv"},
     "import: /nonexistent/x.csv: file: no such file"),
])
def test_a_bad_request_is_refused_in_one_line(request_: object, error: str) -> None:
    with pytest.raises(RequestRefused) as info:
        apply_request((A, B), request_, read_file=read_task_file)
    assert str(info.value) == error


# ============================================== carried out by the supervisor, as the daemon does


def _geojson(path: Path, *features: dict) -> Path:
    path.write_text(json.dumps({"type": "FeatureCollection", "features": list(features)}))
    return path


def _zone(name: str, kind: str, vertices_en: list[tuple[float, float]]) -> dict:
    ring = [FRAME.to_geodetic((e, n, 0.0))[1::-1] for e, n in vertices_en]
    return {"type": "Feature", "properties": {"fence": kind, "name": name},
            "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}}


def _point(east_m: float, north_m: float, **properties: object) -> dict:
    lat, lon, _ = FRAME.to_geodetic((east_m, north_m, 0.0))
    return {"type": "Feature", "properties": properties,
            "geometry": {"type": "Point", "coordinates": [lon, lat]}}


AIRPORT = fence("airport", AIRPORT_EN)


def _flying_north(sh: Shell) -> None:
    """Vehicle 1 uploaded its straight way to T1 and is on it, the wall's place ahead."""
    sh.run(12.0, 0.5, 1)
    sh.answer(act.Upload)
    v1 = sh.vehicles[1]
    assert [it for it in v1.mission if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT][-1:]
    v1.enu_m, v1.armed = (0.0, 30.0, 10.0), True


def test_an_imported_files_fences_are_added_and_applied_as_a_reload_applies_them(tmp_path):
    """``tasks import`` of a file with a new no-fly zone across the way a vehicle flies, a task
    inside it, a task clear of it and a rally point: the zone is added to the configured one
    (which stays), a ``fences_changed`` event is logged and told, the vehicle's mission is made
    again round the zone, the task inside it is refused, and the answer says all of it."""
    sh = Shell(settings((T1,), fleet=frozenset({1}), fences=(AIRPORT,),
                        fence_policy=FencePolicy(margin_m=MARGIN_M)),
               [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=PX4)])
    sh.through_startup()
    _flying_north(sh)
    mark = sh.mark()
    path = _geojson(tmp_path / "found.geojson", _zone("wall", "exclusion", WALL_EN),
                    _point(0, 100, id="T5"), _point(150, 150, id="T6"),
                    _point(100, 0, kind="rally", alt_rel_m=20))
    answer = carry_out(sh.sup, {"op": "import", "path": str(path)}, sh.now,
                       read_file=read_task_file)
    sh.collect()
    assert answer["ok"] and answer["added"] == ["T5", "T6"], answer
    assert answer["summary"] == "+T5 +T6 fences +1 rally points +1"
    assert answer["note"].startswith(
        "T5 is refused by the fences (inside exclusion zone 'wall'): kept as a task, never "
        "planned; 1 fence(s) added to the 1 in force (now 2): every mission made again against "
        "them; 1 rally point(s) added (now 1); until a SIGHUP or a restart"), answer["note"]
    assert [f.name for f in sh.sup.settings.fences] == ["airport", "wall"]
    assert [r.alt_rel_m for r in sh.sup.settings.rally] == [20.0]
    sh.run(12.0, 0.5, 1)
    [ev] = sh.events("fences_changed", mark)
    assert ev["details"] == {"fences": ["airport", "wall"]}
    told = [a.text for a in sh.actions(act.Tell, mark)]
    assert "gcs-alloc: fences changed (1 -> 2): re-planning" in told
    assert "gcs-alloc: tasks changed: +T5 +T6" in told
    assert sh.sup.status()["tasks_refused"] == {"T5": "inside exclusion zone 'wall'"}
    assert "T5" not in sh.sup.engine.plan.values()
    ups = sh.uploads(1, since=mark)
    assert ups, "the mission was made again"
    points = [(0.0, 30.0)] + [enu(it) for it in ups[-1].items
                              if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT]
    wall = grown_wall()
    assert all(not wall.crosses(a, b) for a, b in itertools.pairwise(points)), points


def test_a_log_with_an_import_that_brings_a_fence_replays_without_a_failure(tmp_path):
    sh = _StampedShell(settings((T1, geo_task("T2", 120, 30)), fleet=frozenset({1, 2}),
                                fence_policy=FencePolicy(margin_m=MARGIN_M)),
                       [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=PX4),
                        FakeVehicle(2, (150.0, 0.0, 0.0), autopilot=PX4)])
    sh.through_startup()
    sh.run(6.0, 0.5)
    path = _geojson(tmp_path / "wall.geojson", _zone("wall", "exclusion", WALL_EN),
                    _point(-60, 150, id="T7"))
    answer = carry_out(sh.sup, {"op": "import", "path": str(path)}, sh.now,
                       read_file=read_task_file)
    assert answer["ok"] and answer["fences_added"] == 1, answer
    sh.collect()
    sh.run(12.0, 0.5)
    log = write_log(tmp_path / "import.mcap", sh)
    walled = [m.data for m in read_stream(tmp_path / "import.mcap")[0]
              if m.topic == topics.ALLOCATION_INPUT.name and m.data.get("fences")]
    assert walled and walled[-1]["fences"]["shapes"][0]["name"] == "wall"
    assert {t["id"] for t in walled[-1]["tasks"]} >= {"T7"}
    report = replay_log(tmp_path / "import.mcap")
    assert len(report.decisions) == log.sup.decision_id
    assert report.failures == 0, [d.differences for d in report.decisions if d.differences]


def test_an_import_whose_fences_cannot_be_kept_together_changes_nothing(tmp_path):
    sh = Shell(settings((T1,), fleet=frozenset({1}), fences=(AIRPORT,)),
               [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=PX4)])
    sh.through_startup()
    mark = sh.mark()
    path = _geojson(tmp_path / "apart.geojson", _point(10, 10, id="T8"),
                    _zone("west", "inclusion", [(-500, -50), (-400, -50), (-400, 50), (-500, 50)]),
                    _zone("east", "inclusion", [(400, -50), (500, -50), (500, 50), (400, 50)]))
    answer = carry_out(sh.sup, {"op": "import", "path": str(path)}, sh.now,
                       read_file=read_task_file)
    assert answer == {"ok": False, "error": (
        f"import {path}: the inclusion zones 'west', 'east' have no common area inside a "
        "5 m margin")}
    sh.collect()
    assert list(sh.sup.geo_tasks) == ["T1"] and sh.sup.settings.fences == (AIRPORT,)
    assert sh.events("fences_changed", mark) == [] and sh.events("config_reload", mark) == []
