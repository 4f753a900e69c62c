"""A vehicle that becomes eligible is decided on at once, not at the next tick (or the one after).

The daemon here ticks every 600 s: far longer than the test may run, so the periodic tick can
decide nothing in it. A vehicle that joins starts its mission read on its first HEARTBEAT; the
read finishing (or the first position of a vehicle already read) makes the supervisor's next
deadline -inf and wakes the shell's loop, so the decision and the upload follow at once. The
first decision is woken the same way, at the startup policy's settle time. Had either waited
for a tick, the bounded waits below would run out.

How soon, exactly, is the supervisor's property, pinned with a hand-advanced clock in
tests/unit/test_supervisor_startup.py:
test_a_joining_vehicle_is_decided_on_at_the_tick_after_its_position and
test_discovering_the_first_decision_waits_settle_s_and_for_the_reads_of_those_heard. This test
holds the shell to it end to end, with no bound on wall-clock time but the test's own.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.supervisor.policy import StartupPolicy
from gcs_alloc.telemetry.state import VehicleKey
from sitl_mock import Fleet, default_fleet
from sitl_mock.config import LinkFaults, SilenceWindow, VehicleFaults

pytestmark = pytest.mark.integration

TICK_S = 600.0  # never reached: only deadlines and wake-ups can make this daemon decide
JOINER = 3
JOIN_AT_S = 2.5  # fleet seconds: the joiner's downlink is silent until then
BOUND_S = 30.0  # bounds the test run only, far below TICK_S


def test_first_decision_and_a_join_do_not_wait_for_the_tick(tmp_path: Path):
    base = harness.free_udp_base(3)
    cfg = default_fleet(3, base_port=base, boot_time_s=0.0, spacing_m=20.0)
    silent = VehicleFaults(downlink=LinkFaults(silences=(SilenceWindow(start_s=0.0, end_s=JOIN_AT_S),)))
    cfg = dataclasses.replace(cfg, vehicles=tuple(
        dataclasses.replace(v, faults=silent) if v.system_id == JOINER else v for v in cfg.vehicles))
    tasks = harness.tasks_at(cfg.home, [(-10, 30), (10, 30), (0, -30)])
    settings = dataclasses.replace(harness.settings_for(cfg, tasks, tmp_path), tick_s=TICK_S,
                                   startup=StartupPolicy(settle_s=0.5, max_wait_s=1.0))

    async def scenario() -> Daemon:
        daemon = Daemon(settings)
        async with harness.Running(daemon) as r:
            first_two = await r.until(lambda: harness.holds_plan(fleet, daemon, tasks, {1, 2}),
                                      BOUND_S)
            assert first_two, \
                f"first two: plan {daemon.engine.plan}, status {daemon.status()['uploads']}"
            heard = await r.until(lambda: VehicleKey(JOINER, 1) in daemon.registry.keys(), BOUND_S)  # noqa: SIM118 - not a dict
            assert heard, "the joiner was never heard"
            ok = await r.until(lambda: JOINER in daemon.engine.plan
                               and harness.holds_plan(fleet, daemon, tasks, {JOINER}), BOUND_S)
            assert ok, f"joiner: plan {daemon.engine.plan}, status {daemon.status()['uploads']}"
        return daemon

    with Fleet.start(cfg) as fleet:
        daemon = asyncio.run(scenario())
    # Each decision was taken at a wake-up (no tick period passed). Discovering, the first one
    # takes whoever was heard by the settle time; every vehicle heard later (the joiner, or on a
    # loaded machine vehicle 2 as well) came in by a "vehicle(s) joined" decision of its own.
    decisions = list(daemon.decisions)
    in_first = {r.sysid for r in decisions[0].rows}
    joined: set[int] = set()
    for d in decisions[1:]:
        if d.reason.startswith("vehicle(s) joined: "):
            joined |= {int(x) for x in d.reason.split(": ", 1)[1].strip("[]").split(",")}
    assert in_first, [d.reason for d in decisions]
    assert {1, 2, JOINER} <= in_first | joined, [d.reason for d in decisions]
