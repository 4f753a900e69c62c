"""Routes end to end on the mock fleet (issue 21): real MAVLink over loopback UDP, three vehicles
and nine scattered tasks. With ``[routes] enabled`` each vehicle gets one mission holding its
whole route and flies it; every task is marked done from the vehicle's own MISSION_ITEM_REACHED;
the distance the vehicles really flew (their true tracks, sampled 20 times a second) is within
1.15x of the shortest open routes from where they stood (the exact optimum); at no moment do two
vehicles fly to one task; and ``gcs-alloc replay`` re-derives every route decision bit for bit.

On real firmware: tests/sitl (3 ArduCopter and 3 PX4 vehicles).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from pathlib import Path

import daemon_harness as harness
import numpy as np
import pytest
from test_daemon_release import Watcher, fleet_config

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.replay.log import replay_log
from gcs_alloc.routes import RouteTask, RouteVehicle, leg_costs, solve_exact
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StartPolicy, StartupPolicy
from gcs_alloc.supervisor.routing import RoutePolicy
from sitl_mock import Flavour, Fleet

pytestmark = pytest.mark.integration

STARTS = [(0.0, 0.0), (15.0, 0.0), (30.0, 0.0)]


def scattered(seed: int, n: int = 9) -> list[tuple[float, float]]:
    rng = np.random.default_rng(seed)
    return [(float(e), float(n_)) for e, n_ in rng.uniform(-150.0, 150.0, (n, 2)) + (15.0, 150.0)]


class Tracks:
    """Each vehicle's horizontal distance flown, from its true position."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.last: dict[int, tuple[float, float]] = {}
        self.flown: dict[int, float] = {}

    def sample(self) -> None:
        for h in self.fleet:
            e, n = h.truth().enu_m[:2]
            prev = self.last.get(h.system_id)
            if prev is not None:
                self.flown[h.system_id] = self.flown.get(h.system_id, 0.0) + math.hypot(
                    e - prev[0], n - prev[1])
            self.last[h.system_id] = (e, n)


@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4], ids=["ardupilot", "px4"])
def test_three_vehicles_fly_nine_tasks_as_whole_routes(tmp_path: Path, flavour: Flavour) -> None:
    tasks_enu = scattered(seed=7)
    cfg = fleet_config(flavour, harness.free_udp_base(3), STARTS)
    cfg = dataclasses.replace(cfg, speedup=5.0)
    tasks = harness.tasks_at(cfg.home, tasks_enu)
    engine = EngineConfig(replan_period_s=1.0, min_dwell_s=5.0, min_improvement=0.05,
                          routes=RoutePolicy(enabled=True))
    settings = harness.settings_for(
        cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3}), engine=engine,
        start=StartPolicy(auto=True), startup=StartupPolicy(max_wait_s=1.0))
    daemon = Daemon(settings)
    ids = {f"T{k + 1}": p for k, p in enumerate(tasks_enu)}
    with Fleet.start(cfg) as fleet:
        tracks = Tracks(fleet)

        async def scenario() -> None:
            async with harness.Running(daemon) as run:
                with Watcher(fleet, ids) as watch:
                    async def sampling() -> None:
                        while True:
                            tracks.sample()
                            await asyncio.sleep(0.05)

                    sampler = asyncio.get_running_loop().create_task(sampling())
                    try:
                        ok = await run.until(lambda: len(daemon.engine.done_tasks) == 9, 150.0)
                    finally:
                        sampler.cancel()
                    assert ok, daemon.status()
                    assert not watch.shared, watch.shared

        t0 = time.monotonic()
        asyncio.run(scenario())
        elapsed = time.monotonic() - t0
    legs = leg_costs([RouteVehicle(id=str(k + 1), position_m=np.array(p), covariance_m2=np.zeros((2, 2)))
                      for k, p in enumerate(STARTS)],
                     [RouteTask(id=tid, position_m=np.array(p)) for tid, p in ids.items()])
    shortest = solve_exact(legs).total_cost
    flown = sum(tracks.flown.values())
    print(f"\n{flavour.value}: 3 vehicles x 9 tasks: flown {flown:.0f} m, shortest routes "
          f"{shortest:.0f} m ({flown / shortest:.3f}x), {elapsed:.0f} s at speedup 5")
    assert flown <= 1.15 * shortest, (flown, shortest, tracks.flown)
    events = harness.events(daemon.log_path)
    reached = [e["details"]["task_id"] for e in events if e["kind"] == "task_item_reached"]
    assert sorted(reached) == sorted(ids), "every task done by the vehicle's own word"
    uploads = [e for e in events if e["kind"] == "mission_started"]
    assert len(uploads) <= 3 + 2, [e["message"] for e in uploads]  # one route each, few re-plans
    report = replay_log(daemon.log_path)
    routed = [d for d in report.decisions if "route decision re-derived" in d.notes]
    assert routed and report.failures == 0, [d.differences for d in report.decisions
                                             if d.differences]
    # The what-if of the day: each route decision against one task at a time over its legs.
    what_if = replay_log(daemon.log_path, policy="one-at-a-time").what_if_totals()
    assert what_if is not None and what_if["decisions"] == len(routed)
    print(f"what-if one task at a time: {what_if['what_if_cost']:.0f} against the routes' "
          f"{what_if['logged_cost']:.0f} ({what_if['delta_pct']:+.1f} %)")
    assert what_if["what_if_cost"] > what_if["logged_cost"]
