"""``gcs-alloc export`` of a fenced plan, and ``--live`` (issue 22, "Plans out").

The fences are written into every format (GeoJSON and KML Polygons marked as fences, the tasks
``.plan``'s geoFence), the routes drawn by the ways round them that the vehicles were uploaded,
and each file given back to ``gcs_alloc.sources`` (as a ``tasks_file``) gives the same tasks and
fences. ``--live`` reads the log the running daemon writes, every part of its run, named by its
status file: the same plan as the finished log's.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import shapely
from report_scenario import WALL0_NS, _StampedShell, records, write_log
from supervisor_shell import FRAME, PX4, FakeVehicle, geo_task, settings

from gcs_alloc.cli.main import main
from gcs_alloc.daemon.config import read_task_file
from gcs_alloc.daemon.settings import Fence, FencePolicy, GeoTask
from gcs_alloc.export import snapshot_at
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.mcaplog.rotating import RotatingLogWriter
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.routing import RoutePolicy

WALL_EN = [(-40.0, 80.0), (40.0, 80.0), (40.0, 120.0), (-40.0, 120.0)]
CIRCLE_EN, CIRCLE_R_M = (300.0, 300.0), 40.0
TASKS = (geo_task("T1", 0, 200), geo_task("T2", 0, 40), geo_task("T4", 60, 200))
HOLD_S = 7.0


def _wall() -> Fence:
    return Fence(kind="exclusion", name="wall", source="test", polygon=tuple(
        tuple(FRAME.to_geodetic((e, n, 0.0))[:2]) for e, n in WALL_EN))


def _circle() -> Fence:
    return Fence(kind="exclusion", name="mast", source="test", radius_m=CIRCLE_R_M,
                 center=tuple(FRAME.to_geodetic((*CIRCLE_EN, 0.0))[:2]))


def _scenario() -> _StampedShell:
    """One PX4 vehicle south of a wall, a route of three tasks, two of them behind it."""
    engine = EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05,
                          routes=RoutePolicy(enabled=True))
    tasks = (dataclasses.replace(TASKS[0], service_s=HOLD_S), *TASKS[1:])
    sh = _StampedShell(settings(tasks, fleet=frozenset({1}), engine=engine,
                                fences=(_wall(), _circle()),
                                fence_policy=FencePolicy(margin_m=5.0)),
                       [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=PX4)])
    sh.through_startup()
    sh.run(2.0, 0.5)
    return sh


@pytest.fixture(scope="module")
def fenced(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, _StampedShell]:
    path = tmp_path_factory.mktemp("fenced") / "fenced.mcap"
    return path, write_log(path, _scenario())


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _export(*argv: str) -> tuple[str, str]:
    code, out, err = _cli("export", *argv)
    assert code == 0, err
    return out, err


def _en(lat: float, lon: float) -> tuple[float, float]:
    e, n, _ = FRAME.to_enu_m(lat, lon, FRAME.alt_m)
    return float(e), float(n)


def _same_fences(read: tuple[Fence, ...], *, plan: bool = False) -> None:
    """``read`` is the wall (its vertices to 1e-7 degree) and the mast circle: a circle in a
    ``.plan`` (whose geoFence has circles, and no names), else a polygon round it (no smaller:
    every point of the circle inside, and at most 1 % more radius)."""
    assert [f.kind for f in read] == ["exclusion", "exclusion"]
    assert [f.name for f in read] == (["", ""] if plan else ["wall", "mast"])
    wall, mast = read
    assert np.allclose(wall.polygon, _wall().polygon, atol=1.5e-7)
    if plan:
        assert mast.center is not None
        assert np.allclose(mast.center, _circle().center, atol=1.5e-7)
        assert mast.radius_m == CIRCLE_R_M
        return
    ring = shapely.Polygon([_en(*v) for v in mast.polygon])
    assert ring.contains(shapely.Point(CIRCLE_EN).buffer(CIRCLE_R_M - 0.05, quad_segs=64))
    assert not ring.intersects(
        shapely.Point(CIRCLE_EN).buffer(CIRCLE_R_M * 1.01, quad_segs=64).exterior)


def _same_tasks(read: tuple[GeoTask, ...], *, ids: bool = True) -> None:
    """The same tasks; by id where the format keeps ids (KML lists them in route order)."""
    assert len(read) == len(TASKS)
    if ids:
        read = tuple(sorted(read, key=lambda t: t.id))
        assert [t.id for t in read] == [t.id for t in TASKS]
    for got, want in zip(read, TASKS, strict=True):
        assert got.lat_deg == pytest.approx(want.lat_deg, abs=1.5e-7)
        assert got.lon_deg == pytest.approx(want.lon_deg, abs=1.5e-7)
        assert got.alt_rel_m == pytest.approx(want.alt_rel_m)
    assert read[0].service_s == HOLD_S


def test_the_route_is_drawn_round_the_wall_as_uploaded(fenced, tmp_path):
    path, _ = fenced
    snap = snapshot_at(read_stream(path)[0])
    vehicle = snap.vehicle(1)
    assert vehicle.mission is not None and set(vehicle.route) == {"T1", "T2", "T4"}
    ways = vehicle.mission.ways()
    assert any(ways.values()), "the mission goes round the wall by pass-through waypoints"
    _export(str(path), "--format", "geojson", "--out", str(tmp_path))
    doc = json.loads((tmp_path / "plan.geojson").read_text())
    [route] = [f for f in doc["features"] if f["properties"]["kind"] == "route"]
    line = [_en(lat, lon) for lon, lat in route["geometry"]["coordinates"]]
    wall = shapely.Polygon(WALL_EN)
    assert all(not wall.crosses(shapely.LineString([a, b]))
               for a, b in itertools.pairwise(line)), line
    # The straight line through the tasks would cross it: the drawing is the way round.
    tasks = {t.id: _en(t.lat_deg, t.lon_deg) for t in snap.tasks}
    straight = [line[0]] + [tasks[t] for t in vehicle.route]
    assert any(wall.crosses(shapely.LineString([a, b])) for a, b in itertools.pairwise(straight))
    fences = [f for f in doc["features"] if f["properties"]["kind"] == "fence"]
    assert [f["properties"]["fence"] for f in fences] == ["exclusion", "exclusion"]


@pytest.mark.parametrize("fmt, name", [("geojson", "plan.geojson"), ("kml", "plan.kml"),
                                       ("plan", "tasks.plan")])
def test_each_format_read_back_gives_the_same_tasks_and_fences(fenced, tmp_path, fmt, name):
    path, _ = fenced
    out, _ = _export(str(path), "--format", fmt, "--out", str(tmp_path))
    assert str(tmp_path / name) in out
    read = read_task_file(tmp_path / name)
    _same_fences(read.fences, plan=fmt == "plan")
    # A .plan has no task ids: its tasks are numbered (M1, M2, ...) in order.
    _same_tasks(read.tasks, ids=fmt != "plan")


def _write_in_parts(path: Path, sh: _StampedShell, max_bytes: int) -> list[Path]:
    """The scenario's records as the daemon writes them, rotated into parts of ``max_bytes``."""
    w = RotatingLogWriter(path.parent, path.stem, software_version="scenario",
                          max_bytes=max_bytes)
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    registered = {t.name for t in topics.STATIC_TOPICS}
    for t, topic, message in records(sh):
        if topic.name not in registered:
            w.register(topic)
            registered.add(topic.name)
        ns = WALL0_NS + int(t * 1e9)
        w.write(topic, message, log_time_ns=ns, publish_time_ns=ns, now_s=t)
        w.poll(t)
    w.flush(sh.now)  # the part being written stays open: the daemon is still running
    assert w.path is not None
    parts = sorted(path.parent.glob(f"{path.stem}-part*.mcap"))
    assert parts[-1] == w.path
    return [path, *parts]


def _status(path: Path, log_file: Path, age_s: float = 0.0) -> Path:
    path.write_text(json.dumps({"log_file": str(log_file),
                                "updated_unix_s": time.time() - age_s}))
    return path


def test_live_reads_every_part_of_the_run_and_gives_the_finished_logs_plan(fenced, tmp_path):
    path, sh = fenced
    run = tmp_path / "run" / "gcs-alloc-live.mcap"
    run.parent.mkdir()
    parts = _write_in_parts(run, sh, max_bytes=4096)
    assert len(parts) >= 3, parts
    status = _status(tmp_path / "status.json", parts[-1])
    _export("--live", "--file", str(status), "--format", "geojson", "--out", str(tmp_path / "a"))
    _export(str(path), "--format", "geojson", "--out", str(tmp_path / "b"))
    live = json.loads((tmp_path / "a" / "plan.geojson").read_text())
    done = json.loads((tmp_path / "b" / "plan.geojson").read_text())
    assert live == done
    # Only the parts of the run there are: the first part gone, what the others hold.
    parts[0].unlink()
    _, err = _export("--live", "--file", str(status), "--format", "geojson",
                     "--out", str(tmp_path / "c"))
    assert "1 earlier part(s) of the run are gone" in err


def test_live_says_when_the_status_file_is_old(fenced, tmp_path):
    path, _ = fenced
    status = _status(tmp_path / "status.json", path, age_s=600.0)
    out, err = _export("--live", "--file", str(status), "--format", "plan",
                       "--out", str(tmp_path / "o"))
    assert "the daemon may have stopped" in err and "veh1.plan" in out


@pytest.mark.parametrize("case", ["both", "neither", "no status", "no log named", "log gone"])
def test_live_bad_input_is_one_line_and_exit_2(fenced, tmp_path, case):
    path, _ = fenced
    status = tmp_path / "status.json"
    argv = {"both": [str(path), "--live", "--file", str(status)], "neither": [],
            "no status": ["--live", "--file", str(tmp_path / "none.json")],
            "no log named": ["--live", "--file", str(status)],
            "log gone": ["--live", "--file", str(status)]}[case]
    if case == "no log named":
        status.write_text(json.dumps({"log_file": None}))
    else:
        _status(status, tmp_path / "gone.mcap" if case == "log gone" else path)
    code, out, err = _cli("export", *argv, "--format", "kml", "--out", str(tmp_path / "o"))
    assert (code, out) == (2, "")
    assert len(err.splitlines()) == 1 and err.startswith("gcs-alloc export: "), err
    assert not (tmp_path / "o").exists()
    expected = {"both": "one of them", "neither": "one of them", "no status": "no status file",
                "no log named": "names no log file", "log gone": "does not exist"}[case]
    assert expected in err
