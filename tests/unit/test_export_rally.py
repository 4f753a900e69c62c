"""Rally points through the log (issue 22, "Plans out").

The daemon logs its rally points with each decision's ``/alloc/input`` (in latitude and
longitude); replay and the export's snapshot read them back. A log without them has none.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from report_scenario import _StampedShell, write_log
from supervisor_shell import FRAME, PX4, FakeVehicle, geo_task, settings

from gcs_alloc.daemon.settings import RallyPoint
from gcs_alloc.export import snapshot_at
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.mcaplog.records import read_allocation_input
from gcs_alloc.mission.planner import EndAction, GeoPoint, MissionTemplate

TASKS = (geo_task("T1", 0, 120), geo_task("T2", 40, 60))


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
