"""Rally points through the log and out of ``gcs-alloc export`` (issue 22, "Plans out").

The daemon logs its rally points with each decision's ``/alloc/input`` (in latitude and
longitude); ``export`` writes them into every format — the tasks ``.plan``'s ``rallyPoints``,
GeoJSON Points of ``kind: "rally"``, a KML ``rally`` folder — and each file given back to
``gcs_alloc.sources`` gives the same rally points, not tasks. A log without them exports none.
"""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
from report_scenario import _StampedShell, write_log
from supervisor_shell import FRAME, PX4, FakeVehicle, geo_task, settings

from gcs_alloc.cli.main import main
from gcs_alloc.daemon.config import read_task_file
from gcs_alloc.daemon.settings import RallyPoint
from gcs_alloc.export import snapshot_at
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.mcaplog.records import read_allocation_input
from gcs_alloc.mission.planner import EndAction, GeoPoint, MissionTemplate

TASKS = (geo_task("T1", 0, 120), geo_task("T2", 40, 60))
FORMATS = [("geojson", "plan.geojson"), ("kml", "plan.kml"), ("plan", "tasks.plan")]


def _rally(east_m: float, north_m: float, alt_rel_m: float) -> RallyPoint:
    lat, lon, _ = FRAME.to_geodetic((east_m, north_m, 0.0))
    return RallyPoint(lat_deg=float(lat), lon_deg=float(lon), alt_rel_m=alt_rel_m)


# Full-precision places (more decimals than the exports' 1e-7 degree); one on the ground.
RALLY = (_rally(-33.3, 150.7, 12.0), _rally(81.9, 20.1, 0.0))


def _scenario(rally: tuple[RallyPoint, ...]) -> _StampedShell:
    end = EndAction.RALLY if rally else EndAction.HOLD
    sh = _StampedShell(settings(TASKS, fleet=frozenset({1}), rally=rally,
                                template=MissionTemplate(end_action=end)),
                       [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=PX4)])
    sh.through_startup()
    sh.run(2.0, 0.5)
    return sh


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("rally")
    out = {}
    for name, rally in (("rally", RALLY), ("none", ())):
        out[name] = folder / f"{name}.mcap"
        write_log(out[name], _scenario(rally))
    return out


def _export(log: Path, fmt: str, out: Path) -> str:
    stdout, stderr = io.StringIO(), io.StringIO()
    with redirect_stdout(stdout), redirect_stderr(stderr):
        code = main(["export", str(log), "--format", fmt, "--out", str(out)])
    assert code == 0, stderr.getvalue()
    return stdout.getvalue()


def _inputs(log: Path) -> list[dict]:
    return [m.data for m in read_stream(log)[0] if m.topic == topics.ALLOCATION_INPUT.name]


def test_each_decision_logs_the_rally_points_and_replay_reads_them(logs):
    inputs = _inputs(logs["rally"])
    assert inputs
    for raw in inputs:
        assert raw["rally"] == [{"lat_deg": r.lat_deg, "lon_deg": r.lon_deg,
                                 "alt_rel_m": r.alt_rel_m} for r in RALLY]
        assert read_allocation_input(raw).rally == tuple(
            GeoPoint(lat_deg=r.lat_deg, lon_deg=r.lon_deg, alt_rel_m=r.alt_rel_m)
            for r in RALLY)
    # Without rally points the field is not written (a log as before them), and reads as none.
    bare = _inputs(logs["none"])
    assert bare and all("rally" not in raw for raw in bare)
    assert read_allocation_input(bare[0]).rally == ()


def test_the_snapshot_has_them_exactly_as_logged(logs):
    assert snapshot_at(read_stream(logs["rally"])[0]).rally == RALLY
    assert snapshot_at(read_stream(logs["none"])[0]).rally == ()


def test_rally_points_that_cannot_be_read_are_said_and_not_exported(logs):
    messages = read_stream(logs["rally"])[0]
    bad = [m._replace(data={**m.data, "rally": [{"lat_deg": 95.0, "lon_deg": 8.5,
                                                 "alt_rel_m": 0.0}]})
           if m.topic == topics.ALLOCATION_INPUT.name else m for m in messages]
    snap = snapshot_at(bad)
    assert snap.rally == ()
    assert "the decision's rally points cannot be read (RallyPoint: (95, 8.5) is outside " \
           "[-90, 90] x [-180, 180]): none exported" in snap.notes, snap.notes


@pytest.mark.parametrize("fmt, name", FORMATS)
def test_each_format_read_back_gives_the_same_rally_points_not_tasks(logs, tmp_path, fmt, name):
    out = _export(logs["rally"], fmt, tmp_path)
    assert str(tmp_path / name) in out
    read = read_task_file(tmp_path / name)
    assert len(read.rally) == len(RALLY)
    for got, want in zip(read.rally, RALLY, strict=True):
        assert got.lat_deg == pytest.approx(want.lat_deg, abs=1e-7)
        assert got.lon_deg == pytest.approx(want.lon_deg, abs=1e-7)
        assert got.alt_rel_m == want.alt_rel_m
    assert len(read.tasks) == len(TASKS), "a rally point read back is no task"


def test_the_files_hold_them_in_each_formats_own_way(logs, tmp_path):
    _export(logs["rally"], "plan", tmp_path)
    plan = json.loads((tmp_path / "tasks.plan").read_text())
    assert plan["rallyPoints"] == {"version": 2, "points": [
        [r.lat_deg, r.lon_deg, r.alt_rel_m] for r in RALLY]}
    _export(logs["rally"], "geojson", tmp_path)
    doc = json.loads((tmp_path / "plan.geojson").read_text())
    assert [f["properties"] for f in doc["features"] if f["properties"]["kind"] == "rally"] == [
        {"kind": "rally", "name": "rally 1", "alt_rel_m": 12.0},
        {"kind": "rally", "name": "rally 2", "alt_rel_m": 0.0}]
    _export(logs["rally"], "kml", tmp_path)
    kml = (tmp_path / "plan.kml").read_text()
    assert "<name>rally</name>" in kml and "<name>rally 2</name>" in kml


@pytest.mark.parametrize("fmt, name", FORMATS)
def test_a_log_without_rally_points_exports_none(logs, tmp_path, fmt, name):
    _export(logs["none"], fmt, tmp_path)
    read = read_task_file(tmp_path / name)
    assert read.rally == () and len(read.tasks) == len(TASKS)
    text = (tmp_path / name).read_text()
    assert '"rally"' not in text and "<name>rally" not in text
