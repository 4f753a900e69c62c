"""The kinds of vehicle a task allows, through the log and out of ``gcs-alloc export`` (issue 24).

A task file may say which kinds may do a task (``vehicle_types = ["copter"]``: a landing pad).
The daemon's ``/tasks`` map carries them, and ``export`` writes them into the GeoJSON
(a list property) and the KML (``ExtendedData`` ``copter;vtol``) it makes, so the file given back
to ``gcs_alloc.sources`` gives the same rule. A task that names none is written as before.
"""

from __future__ import annotations

import dataclasses
import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
from report_scenario import _StampedShell, write_log
from supervisor_shell import PX4, FakeVehicle, geo_task, settings

from gcs_alloc.cli.main import main
from gcs_alloc.daemon.config import read_task_file
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.vehicle_types import VehicleType

PAD = dataclasses.replace(geo_task("PAD", 0, 120), vehicle_types=(VehicleType.COPTER,))
FIELD = dataclasses.replace(geo_task("FIELD", 40, 60),
                            vehicle_types=(VehicleType.COPTER, VehicleType.VTOL))
ANY = geo_task("ANY", -30, 20)


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sh = _StampedShell(settings((PAD, FIELD, ANY), fleet=frozenset({1})),
                       [FakeVehicle(1, (0.0, 0.0, 0.0), autopilot=PX4)])
    sh.through_startup()
    sh.run(2.0, 0.5)
    path = tmp_path_factory.mktemp("kinds") / "kinds.mcap"
    write_log(path, sh)
    return path


def test_the_task_map_in_the_log_names_each_tasks_kinds_and_only_where_it_has_some(log):
    maps = [json.loads(m.data["geojson"]) for m in read_stream(log)[0]
            if m.topic == topics.TASKS_GEOJSON.name]
    assert maps
    props = {f["properties"]["id"]: f["properties"] for f in maps[-1]["features"]}
    assert props["PAD"]["vehicle_types"] == ["copter"]
    assert props["FIELD"]["vehicle_types"] == ["copter", "vtol"]
    assert "vehicle_types" not in props["ANY"]


@pytest.mark.parametrize(("fmt", "name"), [("geojson", "plan.geojson"), ("kml", "plan.kml")])
def test_an_exported_plan_read_back_as_a_task_file_keeps_each_tasks_kinds(log, tmp_path, fmt,
                                                                          name):
    stderr = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(stderr):
        assert main(["export", str(log), "--format", fmt, "--out", str(tmp_path)]) == 0, \
            stderr.getvalue()
    back = {t.id: t for t in read_task_file(tmp_path / name).tasks}
    assert back["PAD"].vehicle_types == (VehicleType.COPTER,)
    assert back["FIELD"].vehicle_types == (VehicleType.COPTER, VehicleType.VTOL)
    assert back["ANY"].vehicle_types == ()
