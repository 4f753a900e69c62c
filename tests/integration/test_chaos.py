"""A chaos fleet (issue 7, "Faults survived"), sized for CI: 30 mock vehicles on loopback UDP with
20% loss both ways, up to 300 ms jitter, reordering, duplicates and corrupted bytes; 3 of them go
silent for good once the fleet is allocated, 1 refuses every mission, 1 answers slowly.

What must hold at the end:

* every live vehicle holds, read back from the mock itself, the mission of the last decision
  (its task's waypoints, or none when the decision leaves it without a task);
* every decision the daemon took is in the MCAP log, in order, and the last logged assignment
  is the plan;
* the daemon's figures agree with what the mock injected and saw: one failed upload per refusal
  and none for a live vehicle that accepts missions, retries > 0 but no more than the datagrams
  the links dropped or duplicated, one bad packet per corrupted datagram the daemon received,
  and every upload the daemon counts as verified was accepted by that vehicle.

Set ``GCS_CHAOS_COUNTS=path.json`` to have the injected faults and the daemon's figures written
there (nothing is printed). Daemon knobs used: a 1.5 s staleness timeout (so silent vehicles drop out quickly), mission
protocol timeouts above the worst round trip (2 x 300 ms jitter + 0.4 s slowness), the
refusing vehicle held out for the whole test.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import time
from collections import Counter
from pathlib import Path

import daemon_harness as harness
import numpy as np
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mcaplog.reader import read_finished
from gcs_alloc.mission.client import MissionProtocolConfig
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StartupPolicy, UploadPolicy
from gcs_alloc.telemetry.propagate import PropagationConfig
from sitl_mock import Flavour, Fleet, LinkFaults, MavMissionResult, VehicleFaults, default_fleet

pytestmark = pytest.mark.integration

N = 30
N_TASKS = 24
REFUSER = 7
SLOW = 12
CHAOS = LinkFaults(loss_probability=0.2, jitter_s=0.3, reorder_probability=0.05,
                   reorder_delay_s=0.5, duplicate_probability=0.05, corrupt_probability=0.01)


def chaos_fleet(seed: int):
    cfg = default_fleet(N, base_port=harness.free_udp_base(N), boot_time_s=0.5, spacing_m=15.0,
                        seed=seed, item_timeout_s=0.8,
                        faults=VehicleFaults(uplink=CHAOS, downlink=CHAOS))
    special = {REFUSER: {"mission_reject": MavMissionResult.DENIED},
               SLOW: {"response_delay_s": 0.4}}
    vehicles = []
    for v in cfg.vehicles:
        faults = dataclasses.replace(v.faults, **special.get(v.system_id, {}))
        v = dataclasses.replace(v, faults=faults)
        if v.system_id % 3 == 0:
            v = dataclasses.replace(v, flavour=Flavour.ARDUPILOT)
        vehicles.append(v)
    return dataclasses.replace(cfg, vehicles=tuple(vehicles))


def fleet_counters(fleet: Fleet) -> Counter[str]:
    total: Counter[str] = Counter()
    for h in fleet:
        total.update(h.counters())
    return total


@pytest.mark.timeout(240)  # phases are bounded at 60 s and 50 s; typically the whole test takes 30-50 s
def test_chaos_fleet_ends_with_the_missions_of_the_last_logged_decision(tmp_path: Path) -> None:
    t_start = time.monotonic()
    cfg = chaos_fleet(seed=3)
    rng = np.random.default_rng(5)
    places = [(float(x), float(y)) for x, y in rng.uniform(-90, 90, (N_TASKS, 2))]
    tasks = harness.tasks_at(cfg.home, places)
    settings = harness.settings_for(
        cfg, tasks, tmp_path, fleet=frozenset(range(1, N + 1)),
        propagation=PropagationConfig(staleness_timeout_s=1.5),
        mission_protocol=MissionProtocolConfig(timeout_s=1.5, item_timeout_s=0.8, max_retries=8),
        uploads=UploadPolicy(refusal_hold_s=600.0, retry_s=0.5),
        startup=StartupPolicy(max_wait_s=6.0),
        engine=EngineConfig(replan_period_s=3.0, min_dwell_s=0.0, min_improvement=0.05))
    silent: list[int] = []
    at_open: Counter[str] = Counter()
    bad_seen: list[int] = []  # bad + unknown frames on the daemon's links, at open and at end
    took_s: dict[str, float] = {}

    def bad_now(daemon: Daemon) -> int:
        # The daemon keeps no public per-link figures; its links' counters are what it saw.
        return sum(lk.stats.bad_packets + lk.stats.unknown_messages for lk in daemon._links)

    def live(h) -> bool:
        return h.system_id not in silent

    def settled(fleet: Fleet, daemon: Daemon) -> bool:
        plan = daemon.engine.plan
        if daemon.last_decision is None or len(plan) != N_TASKS:
            return False
        if any(s in plan for s in silent):
            return False
        if not harness.holds_plan(fleet, daemon, tasks, {h.system_id for h in fleet if live(h)}):
            return False
        # Live vehicles without a task hold no task's mission either.
        return all(harness.task_of_mission(h.mission_items, tasks) is None
                   for h in fleet if live(h) and h.system_id not in plan)

    def why_not(fleet: Fleet, daemon: Daemon) -> str:
        plan = daemon.engine.plan
        uploads = daemon.status()["uploads"]
        lines = [(f"plan has {len(plan)} of {N_TASKS}; silent {silent}; "
                 f"holds {sorted(daemon.holds)}")]
        for h in fleet:
            if not live(h):
                continue
            want, got = plan.get(h.system_id), harness.task_of_mission(h.mission_items, tasks)
            up = uploads.get(str(h.system_id))
            if want != got or (want is not None and not (up and up["verified"])):
                lines.append(f"  {h.system_id}: wants {want}, holds {got}, upload {up}")
        return "\n".join(lines)

    async def scenario(fleet: Fleet, daemon: Daemon) -> Counter[str]:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: daemon.log_path is not None, 5.0)
            at_open.update(fleet_counters(fleet))
            bad_seen.append(bad_now(daemon))
            t0 = time.monotonic()
            assert await run.until(lambda: settled(fleet, daemon), 60.0), why_not(fleet, daemon)
            took_s["allocated"] = time.monotonic() - t0
            # Three vehicles that hold a task go silent for good, both directions.
            plan = daemon.engine.plan
            silent.extend(sorted(s for s in plan if s not in (REFUSER, SLOW))[:3])
            for s in silent:
                fleet.vehicle(s).silence()
            t1 = time.monotonic()
            assert await run.until(lambda: settled(fleet, daemon), 50.0), why_not(fleet, daemon)
            took_s["reallocated"] = time.monotonic() - t1
            end = fleet_counters(fleet)
            bad_seen.append(bad_now(daemon))
        return end

    with Fleet.start(cfg) as fleet:
        daemon = Daemon(settings)
        at_end = asyncio.run(scenario(fleet, daemon))
        held = {h.system_id: harness.task_of_mission(h.mission_items, tasks) for h in fleet}
        per_vehicle = {h.system_id: h.counters() for h in fleet}
        final = fleet_counters(fleet)
    elapsed_s = time.monotonic() - t_start

    plan = daemon.engine.plan
    # --- every live vehicle holds the mission of the last decision
    for sysid, task in held.items():
        if sysid not in silent:
            assert task == plan.get(sysid), (sysid, task, plan.get(sysid))
    assert sorted(plan.values()) == sorted(t.id for t in tasks)
    assert not set(silent) & set(plan) and REFUSER not in plan
    assert held[REFUSER] is None and per_vehicle[REFUSER]["mission_uploads_accepted"] == 0

    # --- every decision is in the log, in order; the last one is the plan
    msgs = list(read_finished(daemon.log_path))
    logged = [m.data for m in msgs if m.topic == "/alloc/decision"]
    assert [d["decision_id"] for d in logged] == list(range(1, len(daemon.decisions) + 1))
    assert [d["assignment"] for d in logged] == [
        {str(k): v for k, v in sorted(d.plan.items())} for d in daemon.decisions]
    assert logged[-1]["assignment"] == {str(k): v for k, v in sorted(plan.items())}
    assert any(f"left: [{silent[0]}" in d["reason"] or str(silent[0]) in d["reason"]
               for d in logged[1:]), [d["reason"] for d in logged]

    # --- the daemon's figures against what the mock injected
    uploads = [m.data for m in msgs if m.topic == "/mission/upload"]
    task_uploads = [u for u in uploads if u["task_id"] is not None]
    failed_events = harness.events(daemon.log_path, "upload_failed")
    failed_vehicles = [int(e["message"].split(":")[0].removeprefix("vehicle "))
                       for e in failed_events]
    stats = daemon.stats
    assert stats.uploads_failed == len(failed_events)
    assert REFUSER in failed_vehicles
    assert set(failed_vehicles) <= {REFUSER, *silent}, failed_events  # no live vehicle gave up
    refused = [u for u in task_uploads if u["sysid"] == REFUSER]
    denied = int(MavMissionResult.DENIED)
    assert refused and all(u["mav_mission_result"] == denied and u["attempts"] == 1
                           for u in refused), refused
    assert failed_vehicles.count(REFUSER) == len(refused)  # one refusal, one failure, no retry
    assert stats.uploads_succeeded == sum(u["verified"] for u in task_uploads)
    for sysid in range(1, N + 1):
        verified = sum(u["verified"] for u in task_uploads if u["sysid"] == sysid)
        assert per_vehicle[sysid]["mission_uploads_accepted"] >= verified, sysid
    assert stats.upload_retries == sum(u["retries"] for u in task_uploads)
    dropped_or_doubled = (final["uplink_dropped"] + final["downlink_dropped"]
                          + final["downlink_duplicated"])
    assert 0 < stats.upload_retries <= dropped_or_doubled
    # One bad packet (or one unverifiable "unknown" frame) per corrupted datagram received, over
    # the same window; a few are in flight (jitter, reordering) at either end of it.
    bad = bad_seen[1] - bad_seen[0]
    corrupted = at_end["downlink_corrupted"] - at_open["downlink_corrupted"]
    assert corrupted > 20
    assert abs(bad - corrupted) <= max(5, 0.1 * corrupted), (bad, corrupted, took_s, elapsed_s)
    if os.environ.get("GCS_CHAOS_COUNTS"):
        Path(os.environ["GCS_CHAOS_COUNTS"]).write_text(json.dumps({
            "mock": dict(final), "silent": silent, "took_s": took_s, "elapsed_s": elapsed_s,
            "daemon": {f: getattr(stats, f) for f in stats.__dataclass_fields__},
            "decisions": len(logged), "upload_records": len(uploads),
            "bad_or_unknown_frames": bad, "corrupted_in_window": corrupted,
            "refused_uploads": len(refused)}, indent=1))
