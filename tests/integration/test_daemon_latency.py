"""A vehicle that becomes eligible is decided on at once, not at the next tick (or the one after).

The daemon here ticks every 4 s. A vehicle that joins starts its mission read on its first
HEARTBEAT, and the read finishing wakes the loop, so the decision and the upload follow within
the work of one tick. Before, the read waited for a tick and the decision for the next: at least
one tick period (4 s here) from a join to the first MISSION_COUNT.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.supervisor.policy import StartupPolicy
from gcs_alloc.telemetry.state import VehicleKey
from sitl_mock import Fleet, default_fleet
from sitl_mock.config import LinkFaults, SilenceWindow, VehicleFaults

pytestmark = pytest.mark.integration

TICK_S = 4.0
JOINER = 3
JOIN_AT_S = 2.5  # fleet seconds: the joiner's downlink is silent until then


def test_first_decision_and_a_join_do_not_wait_for_the_tick(tmp_path: Path):
    base = harness.free_udp_base(3)
    cfg = default_fleet(3, base_port=base, boot_time_s=0.0, spacing_m=20.0)
    silent = VehicleFaults(downlink=LinkFaults(silences=(SilenceWindow(start_s=0.0, end_s=JOIN_AT_S),)))
    cfg = dataclasses.replace(cfg, vehicles=tuple(
        dataclasses.replace(v, faults=silent) if v.system_id == JOINER else v for v in cfg.vehicles))
    tasks = harness.tasks_at(cfg.home, [(-10, 30), (10, 30), (0, -30)])
    settings = dataclasses.replace(harness.settings_for(cfg, tasks, tmp_path), tick_s=TICK_S,
                                   startup=StartupPolicy(settle_s=0.5, max_wait_s=1.0))

    async def scenario() -> tuple[float, float, float]:
        daemon = Daemon(settings)
        async with harness.Running(daemon) as r:
            t0 = time.monotonic()
            assert await r.until(lambda: harness.holds_plan(fleet, daemon, tasks, {1, 2}), 3.0), \
                f"first two: plan {daemon.engine.plan}, status {daemon.status()['uploads']}"
            t_first = time.monotonic() - t0
            heard = await r.until(lambda: VehicleKey(JOINER, 1) in daemon.registry.keys(), 10.0)  # noqa: SIM118 - not a dict
            assert heard, "the joiner was never heard"
            t_heard = time.monotonic()
            ok = await r.until(lambda: JOINER in daemon.engine.plan
                               and harness.holds_plan(fleet, daemon, tasks, {JOINER}), 10.0)
            assert ok, f"joiner: plan {daemon.engine.plan}, status {daemon.status()['uploads']}"
            t_join = time.monotonic() - t_heard
            return t_first, t_join, float(daemon.stats.decisions)

    with Fleet.start(cfg) as fleet:
        t_first, t_join, decisions = asyncio.run(scenario())
    # Discovering: the first decision comes at the settle time (0.5 s) after the first vehicle
    # was heard, the upload and its read-back after it; the joiner's read, decision, upload and
    # read-back within well under one tick period of its first message.
    assert t_first < TICK_S / 2, f"first two held their missions {t_first:.2f} s after start"
    assert t_join < TICK_S / 2, f"the joiner held its mission {t_join:.2f} s after it was heard"
    assert decisions >= 2
