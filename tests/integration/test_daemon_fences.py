"""Fences end to end on the mock fleet (issue 22): real MAVLink over loopback UDP, two vehicles
south of an exclusion zone and three tasks north of it. Every task is reached, by the vehicles'
own MISSION_ITEM_REACHED, and no vehicle's true position (sampled 20 times a second) is ever
inside the zone; ``gcs-alloc replay`` re-derives every decision.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import daemon_harness as harness
import pytest
import shapely
from test_daemon_release import fleet_config

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import Fence, FencePolicy
from gcs_alloc.geo import LocalFrame
from gcs_alloc.replay.log import replay_log
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StartPolicy, StartupPolicy
from gcs_alloc.supervisor.routing import RoutePolicy
from sitl_mock import Flavour, Fleet

pytestmark = pytest.mark.integration

STARTS = [(0.0, 0.0), (15.0, 0.0)]
TASKS = [(0.0, 140.0), (25.0, 150.0), (-20.0, 135.0)]
WALL_EN = [(-60.0, 50.0), (70.0, 50.0), (70.0, 80.0), (-60.0, 80.0)]


def reached_in(log: Path) -> set[str]:
    """The tasks the log says a vehicle reached by its own MISSION_ITEM_REACHED."""
    try:
        return {e["details"]["task_id"] for e in harness.events(log)
                if e["kind"] == "task_item_reached"}
    except Exception:  # noqa: BLE001 - a log being written may not read yet
        return set()


def test_vehicles_fly_round_a_fence_between_them_and_their_tasks(tmp_path: Path) -> None:
    """One task per vehicle (routes are flown round a fence in test_daemon_tasks_live)."""
    cfg = dataclasses.replace(fleet_config(Flavour.PX4, harness.free_udp_base(2), STARTS),
                              speedup=5.0)
    home = cfg.home
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    wall = Fence(kind="exclusion", name="wall", source="test",
                 polygon=tuple(frame.to_geodetic((e, n, 0.0))[:2] for e, n in WALL_EN))
    engine = EngineConfig(replan_period_s=1.0, min_dwell_s=5.0, min_improvement=0.05,
                          routes=RoutePolicy(enabled=False))
    settings = harness.settings_for(
        cfg, harness.tasks_at(home, TASKS), tmp_path, fleet=frozenset({1, 2}), engine=engine,
        start=StartPolicy(auto=True), startup=StartupPolicy(max_wait_s=1.0),
        fences=(wall,), fence_policy=FencePolicy(margin_m=5.0))
    daemon = Daemon(settings)
    zone = shapely.Polygon(WALL_EN)
    inside: list[tuple[int, float, float]] = []
    with Fleet.start(cfg) as fleet:
        async def scenario() -> None:
            async with harness.Running(daemon) as run:
                sampler = asyncio.get_running_loop().create_task(
                    harness.watch_zone(fleet, zone, inside))
                try:
                    ok = await run.until(lambda: len(daemon.engine.done_tasks) == 3, 100.0)
                    # A task done by the position is said reached by its vehicle a moment later.
                    await run.until(lambda: len(reached_in(daemon.log_path)) == 3, 5.0)
                finally:
                    sampler.cancel()
                assert ok, daemon.status()

        asyncio.run(scenario())
    assert inside == [], inside[:5]
    events = harness.events(daemon.log_path)
    reached = [e["details"]["task_id"] for e in events if e["kind"] == "task_item_reached"]
    assert sorted(reached) == ["T1", "T2", "T3"], "every task done by the vehicle's own word"
    report = replay_log(daemon.log_path)
    assert report.failures == 0, [d.differences for d in report.decisions if d.differences]
