"""Issue 22, tasks changed while flying: ``gcs-alloc tasks`` against a running daemon and a mock
fleet over real sockets, round an exclusion zone. Each change is in the plan within a tick of its
answer, told to the GCS, logged, and the log replays identically; a refused change changes
nothing; no vehicle is given a task inside the zone or a way across it; an imported file's zone
is added to it."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import daemon_harness as harness
import pytest
import shapely
from test_daemon_release import fleet_config

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import Fence, FencePolicy, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.replay.log import replay_log
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StartPolicy, StartupPolicy
from gcs_alloc.supervisor.routing import RoutePolicy
from sitl_mock import Flavour, Fleet

pytestmark = pytest.mark.integration

EXE = str(Path(sys.executable).with_name("gcs-alloc"))


def _tasks(status: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, "tasks", "--file", str(status), *args], capture_output=True,
                          text=True, timeout=30)


def _planned(daemon: Daemon) -> set[str]:
    return {t for route in daemon.engine.routes.values() for t in route}


# A wall across the way north: every task is behind it, and one (T4, added live) inside it.
WALL_EN = [(-120.0, 40.0), (140.0, 40.0), (140.0, 70.0), (-120.0, 70.0)]
# A tower far from every way, imported live with a task (T5) inside it.
TOWER_EN = [(300.0, 300.0), (340.0, 300.0), (340.0, 340.0), (300.0, 340.0)]
MARGIN_M = 5.0


def _uploaded_legs(log_path: Path, frame: LocalFrame) -> list[list[tuple[float, float]]]:
    """Every mission upload the vehicles accepted, as its places in order (east, north): the
    takeoff spot (the vehicle's own), then each waypoint, pass-through ones included."""
    messages, _ = read_stream(log_path)
    out = []
    for m in messages:
        if m.topic != topics.UPLOAD_RESULT.name or not m.data.get("items"):
            continue
        points = []
        for it in m.data["items"]:
            if it["frame"] == 0 or (it["x"] == 0 and it["y"] == 0):
                continue  # ArduPilot's home item (seq 0), an item with no place
            e, n, _ = frame.to_enu_m(it["x"] * 1e-7, it["y"] * 1e-7, frame.alt_m)
            points.append((float(e), float(n)))
        out.append(points)
    return out


def test_tasks_changed_live_round_a_fence_reach_the_plan_and_replay(tmp_path: Path) -> None:
    """Issue 22's integration test: a mock fleet flies while tasks are added (one inside the
    exclusion zone), re-prioritised and removed through ``gcs-alloc tasks``. Each change is in
    the plan within a tick of its answer and told to the GCS; the task inside the zone is never
    planned; no uploaded mission has a leg across the zone and no vehicle's true position is
    ever inside it; the log replays identically."""
    cfg = dataclasses.replace(fleet_config(Flavour.ARDUPILOT, harness.free_udp_base(2),
                                           [(0.0, 0.0), (20.0, 0.0)]), speedup=3.0)
    home = cfg.home
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    wall = Fence(kind="exclusion", name="wall", source="test",
                 polygon=tuple(frame.to_geodetic((e, n, 0.0))[:2] for e, n in WALL_EN))
    tasks = harness.tasks_at(home, [(-60.0, 120.0), (80.0, 120.0)])
    far = harness.tasks_at(home, [(0.0, 200.0)])[0]
    walled = harness.tasks_at(home, [(10.0, 55.0)])[0]
    tower = [list(frame.to_geodetic((e, n, 0.0))[1::-1]) for e, n in TOWER_EN]
    in_tower = frame.to_geodetic((320.0, 320.0, 0.0))
    found = tmp_path / "found.geojson"
    found.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"fence": "exclusion", "name": "tower"},
         "geometry": {"type": "Polygon", "coordinates": [[*tower, tower[0]]]}},
        {"type": "Feature", "properties": {"id": "T5"}, "geometry": {
            "type": "Point", "coordinates": [in_tower[1], in_tower[0]]}}]}))
    engine = EngineConfig(replan_period_s=1.0, min_dwell_s=2.0, min_improvement=0.05,
                          routes=RoutePolicy(enabled=True))
    settings = harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2}),
                                    engine=engine, start=StartPolicy(auto=True),
                                    startup=StartupPolicy(max_wait_s=1.0), fences=(wall,),
                                    fence_policy=FencePolicy(margin_m=MARGIN_M))
    status = settings.status_path
    assert status is not None
    daemon = Daemon(settings)
    zone = shapely.Polygon(WALL_EN)
    inside: list[tuple[int, float, float]] = []
    planned_ever: set[str] = set()

    def where(t: GeoTask) -> tuple[str, str]:
        return f"{t.lat_deg:.8f}", f"{t.lon_deg:.8f}"

    async def scenario(fleet: Fleet) -> dict[str, subprocess.CompletedProcess[str]]:
        out = {}
        async with harness.Running(daemon) as run:
            sampler = asyncio.get_running_loop().create_task(harness.watch_zone(
                fleet, zone, inside, also=lambda: planned_ever.update(_planned(daemon))))
            try:
                assert await run.until(lambda: _planned(daemon) == {"T1", "T2"}
                                       and status.exists(), 20.0), daemon.status()
                out["add"] = await asyncio.to_thread(_tasks, status, "add", "T3", *where(far),
                                                     "10")
                # In the plan within one tick (0.1 s) of the answer.
                assert await run.until(lambda: "T3" in _planned(daemon), 1.5), daemon.status()
                out["walled"] = await asyncio.to_thread(_tasks, status, "add", "T4",
                                                        *where(walled), "10")
                out["dup"] = await asyncio.to_thread(_tasks, status, "add", "T3", *where(far),
                                                     "10")
                out["prio"] = await asyncio.to_thread(_tasks, status, "set-priority", "T3", "1")
                # A prize of 1 m does not pay for a 100 m detour: T3 is left out.
                assert await run.until(lambda: "T3" not in _planned(daemon), 3.0), \
                    daemon.status()
                out["remove"] = await asyncio.to_thread(_tasks, status, "remove", "T2")
                assert await run.until(lambda: "T2" not in _planned(daemon)
                                       and "T2" not in daemon.supervisor.geo_tasks, 1.5)
                out["list"] = await asyncio.to_thread(_tasks, status, "list")
                out["unknown"] = await asyncio.to_thread(_tasks, status, "remove", "NOPE")
                # On to T1, behind the wall: the way round is flown, never through.
                assert await run.until(lambda: "T1" in daemon.engine.done_tasks, 60.0), \
                    daemon.status()
                # A file's new zone, with a task in it: the zone is added to the wall.
                out["import"] = await asyncio.to_thread(_tasks, status, "import", str(found))
                assert [f.name for f in daemon.supervisor.settings.fences] == ["wall", "tower"]
            finally:
                sampler.cancel()
        return out

    with Fleet.start(cfg) as fleet:
        out = asyncio.run(scenario(fleet))
    assert out["add"].returncode == 0 and out["add"].stdout == "done: +T3\n", out["add"]
    assert out["walled"].returncode == 0 and out["walled"].stdout == (
        "done: +T4\nnote: T4 is refused by the fences (inside exclusion zone 'wall'): kept as "
        "a task, never planned\n"), out["walled"]
    assert out["dup"].returncode == 1 and \
        out["dup"].stderr == "gcs-alloc tasks: refused: add: task 'T3' is already a task\n"
    assert out["prio"].returncode == 0 and out["prio"].stdout == "done: ~T3(required,priority)\n"
    assert out["remove"].returncode == 0 and out["remove"].stdout == "done: -T2\n"
    assert [line.split("\t")[0] for line in out["list"].stdout.splitlines()] == ["T1", "T3", "T4"]
    assert "priority=1.0 required=False" in out["list"].stdout
    assert out["unknown"].returncode == 1 and "'NOPE' is not a task" in out["unknown"].stderr
    assert out["import"].returncode == 0 and out["import"].stdout.startswith(
        "done: +T5 fences +1\nnote: T5 is refused by the fences (inside exclusion zone "
        "'tower'): kept as a task, never planned; 1 fence(s) added to the 1 in force (now 2)"), \
        out["import"]
    assert [t for t in daemon.told if t.startswith("gcs-alloc: tasks changed")] == [
        "gcs-alloc: tasks changed: +T3", "gcs-alloc: tasks changed: +T4",
        "gcs-alloc: tasks changed: ~T3(required,priority)", "gcs-alloc: tasks changed: -T2",
        "gcs-alloc: tasks changed: +T5"]
    assert "gcs-alloc: T4 refused: inside exclusion zone 'wall'" in daemon.told
    assert "gcs-alloc: fences changed (1 -> 2): re-planning" in daemon.told
    reloads = harness.events(daemon.log_path, "config_reload")
    assert [e["message"].split(" (", 1)[1] for e in reloads][-5:] == [
        "+T3)", "+T4)", "~T3(required,priority))", "-T2)", "+T5)"]
    [changed] = harness.events(daemon.log_path, "fences_changed")
    assert changed["details"] == {"fences": ["wall", "tower"]}
    # The fences: T4 and T5 never planned, no leg of any upload across the wall, no vehicle in it.
    assert not {"T4", "T5"} & planned_ever and {"T1", "T2", "T3"} <= planned_ever
    legs = _uploaded_legs(daemon.log_path, frame)
    assert legs, "missions were uploaded"
    for points in legs:
        for a, b in itertools.pairwise(points):
            assert not zone.crosses(shapely.LineString([a, b])), (a, b, points)
    assert any(len(points) > 3 for points in legs), "some mission goes round by waypoints"
    assert inside == [], inside[:5]
    report = replay_log(daemon.log_path)
    assert report.decisions and report.failures == 0, [
        d.differences for d in report.decisions if d.differences]


def test_a_request_box_others_can_write_to_is_not_read(tmp_path: Path) -> None:
    cfg = fleet_config(Flavour.PX4, harness.free_udp_base(1), [(0.0, 0.0)])
    tasks = harness.tasks_at(cfg.home, [(0.0, 50.0)])
    settings = harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1}))
    status = settings.status_path
    assert status is not None
    box = status.with_name(status.name + ".requests")
    box.mkdir()
    os.chmod(box, 0o777)
    (box / "tasks-1-1").write_text(json.dumps({"op": "remove", "ids": ["T1"]}))
    daemon = Daemon(settings)

    async def scenario() -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: status.exists(), 10.0)
            await asyncio.sleep(1.5)  # a status period or more: the box was looked at

    with Fleet.start(cfg):
        asyncio.run(scenario())
    assert "T1" in daemon.supervisor.geo_tasks and (box / "tasks-1-1").exists()
    assert json.loads(status.read_text())["requests"] == {}
