"""Concurrent mission uploads under loss: 100 vehicles at once vs one upload alone.

``--vehicles`` (100) mock PX4 vehicles behind one router port, ``--loss`` (10%) of the datagrams
lost in each direction of every vehicle's link (sitl_mock ``LinkFaults``, seeded per run). One
``udpin`` link in this process (the fleet runs in a child process pinned to its own CPU);
``gcs_alloc.links.driver.upload_mission`` uploads ``--items`` (10) NAV_WAYPOINT items.

An upload *job* is what a GCS without read-back does: ``upload_mission`` until it returns
UploadSucceeded, up to ``--attempts`` times, the next attempt at once (a lost final ACK, which
the daemon settles by reading the mission back, is retried here). For each seed:

* *alone*: ``--singles`` jobs one after another, each to a different vehicle, nothing else
  running: their median and largest time;
* *concurrent*: a job to every vehicle at once: the time until the last one ends (the total),
  and the median and p95 of the jobs' own times.

``ratio`` = total of the concurrent jobs / median of the jobs alone (the issue's target: <= 5);
``ratio vs max alone`` compares with the slowest of the single jobs, since the total of the
concurrent ones is a maximum over ``--vehicles`` lossy transfers and would be well above the
median one even without any contention. ``retries`` are the mission client's (every resend and
every silent period waited out), per job. ``--telemetry px4`` keeps the vehicles streaming
PX4's default telemetry (about 16 messages/s each) during the uploads, as real ones do;
``heartbeat`` leaves only HEARTBEAT, to show what the streams cost.

``--waits`` compares the mission client's waits for a reply side by side: ``adaptive`` (the
default: each vehicle's measured round trip, SRTT + 4·RTTVAR within [0.2 s, 1.5 s], doubled per
resend) and ``spec`` (the fixed 1.5 s of the MAVLink spec). As the daemon does, every vehicle's
mission is read once before the timed jobs (the daemon's startup read), which times its round
trip; each vehicle keeps one ``RoundTripEstimate`` for all its transfers.

    python benchmarks/uploads.py                               # 100 × 10 items, seeds 0-2
    python benchmarks/uploads.py --vehicles 5 --singles 2 --seeds 0 --telemetry heartbeat

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import os
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daemon_load import FleetProcess, free_udp_port, kernel_udp_drops, split_cpus

from gcs_alloc.links.driver import download_mission, upload_mission
from gcs_alloc.links.mavlink_link import MavlinkLink, Received, open_link
from gcs_alloc.mission.client import (
    MissionProtocolConfig,
    RoundTripEstimate,
    UploadSucceeded,
)
from gcs_alloc.mission.items import MavCmd, MavFrame, MissionItem
from sitl_mock import Flavour, LinkFaults, MockFleetConfig, VehicleFaults, default_fleet

TELEMETRY = {
    "px4": {},  # the flavour's defaults
    "heartbeat": {"GLOBAL_POSITION_INT": 0.0, "GPS_RAW_INT": 0.0, "SYS_STATUS": 0.0,
                  "ODOMETRY": 0.0, "ESTIMATOR_STATUS": 0.0, "MISSION_CURRENT": 0.0,
                  "EXTENDED_SYS_STATE": 0.0},
}


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Job:
    sysid: int
    duration_s: float
    attempts: int
    retries: int
    ok: bool


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class SeedResult:
    seed: int
    telemetry: str
    waits: str
    singles: list[Job]
    concurrent: list[Job]
    total_s: float
    loop_cpu: float
    accepted: int
    dropped_fraction: float
    kernel_drops: int | None


def mission(n: int, home_lat_deg: float, home_lon_deg: float,
            alt_m: float = 20.0) -> list[MissionItem]:
    """``n`` waypoints on a small circle around home, ``alt_m`` above it."""
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        out.append(MissionItem(
            seq=k, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT, command=MavCmd.NAV_WAYPOINT,
            current=k == 0, autocontinue=True, param2=2.0,
            x=round((home_lat_deg + 2e-4 * math.sin(a)) * 1e7),
            y=round((home_lon_deg + 3e-4 * math.cos(a)) * 1e7), z=alt_m))
    return out


def fleet_config(n: int, port: int, loss: float, telemetry: str, seed: int) -> MockFleetConfig:
    lossy = LinkFaults(loss_probability=loss)
    return default_fleet(n, router_port=port, flavour=Flavour.PX4, seed=seed, boot_time_s=0.0,
                         rates_hz=TELEMETRY[telemetry],
                         faults=VehicleFaults(uplink=lossy, downlink=lossy))


WAITS = {"adaptive": MissionProtocolConfig(), "spec": MissionProtocolConfig(min_timeout_s=1.5)}


async def job(link: MavlinkLink, sysid: int, items: Sequence[MissionItem], attempts: int,
              config: MissionProtocolConfig, round_trip: RoundTripEstimate) -> Job:
    t0 = time.monotonic()
    retries = 0
    for attempt in range(1, attempts + 1):
        result = await upload_mission(link, sysid, items, config=config, round_trip=round_trip)
        retries += result.retries
        if isinstance(result, UploadSucceeded):
            return Job(sysid=sysid, duration_s=time.monotonic() - t0, attempts=attempt,
                       retries=retries, ok=True)
    return Job(sysid=sysid, duration_s=time.monotonic() - t0, attempts=attempts, retries=retries,
               ok=False)


async def run_seed(*, vehicles: int, items: int, loss: float, seed: int, singles: int,
                   attempts: int, telemetry: str, waits: str) -> SeedResult:
    port = free_udp_port()
    cfg = fleet_config(vehicles, port, loss, telemetry, seed)
    plan = mission(items, cfg.home.lat_deg, cfg.home.lon_deg)
    fleet_cpu, own = split_cpus()
    if own is not None:
        os.sched_setaffinity(0, own)
    link = await open_link(f"udpin:127.0.0.1:{port}", source_system=246, source_component=190)
    heard: set[int] = set()

    def on_msg(rec: Received) -> None:
        heard.add(int(rec.msg.get_srcSystem()))

    link.add_callback(on_msg)
    fleet = FleetProcess(cfg, fleet_cpu)
    try:
        await asyncio.to_thread(fleet.start)
        t_end = time.monotonic() + 30.0
        while len(heard) < vehicles and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        if len(heard) < vehicles:
            raise RuntimeError(f"heard only {len(heard)} of {vehicles} vehicles")
        config = WAITS[waits]
        trips = {s: RoundTripEstimate() for s in range(1, vehicles + 1)}
        # The daemon's startup read (untimed): it also times each vehicle's round trip.
        await asyncio.gather(*(download_mission(link, s, config=config, round_trip=trips[s])
                               for s in range(1, vehicles + 1)))
        before, _, _ = fleet.counters()
        alone = [await job(link, sysid, plan, attempts, config, trips[sysid])
                 for sysid in range(1, singles + 1)]
        l0, w0 = time.thread_time(), time.monotonic()
        together = await asyncio.gather(*(job(link, s, plan, attempts, config, trips[s])
                                          for s in range(1, vehicles + 1)))
        l1, w1 = time.thread_time(), time.monotonic()
        after, _, _ = await asyncio.to_thread(fleet.stop)
        drops = kernel_udp_drops(port)
    finally:
        fleet.kill()
        await link.close()
    accepted = sum(after[s]["mission_uploads_accepted"] - before[s]["mission_uploads_accepted"]
                   for s in after)
    dropped = sum(c["uplink_dropped"] + c["downlink_dropped"] for c in after.values())
    carried = sum(c["sent"] + c["received_messages"] for c in after.values())
    return SeedResult(seed=seed, telemetry=telemetry, waits=waits, singles=alone, concurrent=list(together),
                      total_s=w1 - w0, loop_cpu=(l1 - l0) / (w1 - w0), accepted=accepted,
                      dropped_fraction=dropped / max(1, dropped + carried), kernel_drops=drops)


def _p(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def print_table(results: Sequence[SeedResult]) -> None:
    print()
    print(f"{'telemetry':>9} {'waits':>8} {'seed':>4} {'alone med s':>11} {'alone max s':>11} {'total s':>7} "
          f"{'ratio':>5} {'ratio vs max alone':>18} {'conc med s':>10} {'conc p95 s':>10} "
          f"{'retries alone':>13} {'retries conc':>12} {'>1 attempt':>10} {'failed':>6} "
          f"{'accepted':>8} {'loss seen':>9} {'loop CPU':>8} {'kernel drops':>12}")
    for r in results:
        a = [j.duration_s for j in r.singles]
        c = [j.duration_s for j in r.concurrent]
        med_a = statistics.median(a)
        ratio = r.total_s / med_a
        kd = "n/a" if r.kernel_drops is None else str(r.kernel_drops)
        print(f"{r.telemetry:>9} {r.waits:>8} {r.seed:>4} {med_a:>11.3f} {max(a):>11.3f} {r.total_s:>7.3f} "
              f"{ratio:>5.1f} {r.total_s / max(a):>18.1f} {statistics.median(c):>10.3f} "
              f"{_p(c, 95):>10.3f} {statistics.mean(j.retries for j in r.singles):>13.1f} "
              f"{statistics.mean(j.retries for j in r.concurrent):>12.1f} "
              f"{sum(j.attempts > 1 for j in r.concurrent):>10} "
              f"{sum(not j.ok for j in r.concurrent):>6} {r.accepted:>8} "
              f"{100 * r.dropped_fraction:>8.1f}% {100 * r.loop_cpu:>7.0f}% {kd:>12}")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--items", type=int, default=10)
    p.add_argument("--loss", type=float, default=0.1, help="loss probability, each direction")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--singles", type=int, default=20, help="uploads alone, one after another")
    p.add_argument("--attempts", type=int, default=5, help="upload_mission calls per job at most")
    p.add_argument("--telemetry", default="px4,heartbeat",
                   help=f"comma-separated, of {', '.join(TELEMETRY)}")
    p.add_argument("--waits", default="adaptive,spec",
                   help=f"comma-separated, of {', '.join(WAITS)}")
    args = p.parse_args(argv)
    if not 1 <= args.vehicles <= 255:
        p.error("--vehicles must be in 1..255 (8-bit system ids)")
    if not 1 <= args.singles <= args.vehicles:
        p.error("--singles must be in 1..vehicles")
    kinds = args.telemetry.split(",")
    for k in kinds:
        if k not in TELEMETRY:
            p.error(f"--telemetry: unknown {k!r}; known: {', '.join(TELEMETRY)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    fleet_cpu, own = split_cpus()
    where = (f"fleet on CPU {fleet_cpu}, uploader on CPU(s) {sorted(own)}" if own is not None
             else "fleet and uploader share the one CPU")
    print(f"uploads: {args.vehicles} mock PX4 vehicles x {args.items} items, "
          f"{100 * args.loss:.0f}% loss each way; {args.singles} uploads alone, then all "
          f"{args.vehicles} at once; up to {args.attempts} attempts per job; "
          f"{os.cpu_count()} CPUs, {where}", flush=True)
    waits = args.waits.split(",")
    for w in waits:
        if w not in WAITS:
            p.error(f"--waits: unknown {w!r}; known: {', '.join(WAITS)}")
    results = []
    for kind in kinds:
        for w in waits:
            for seed in seeds:
                r = asyncio.run(run_seed(vehicles=args.vehicles, items=args.items, loss=args.loss,
                                         seed=seed, singles=args.singles, attempts=args.attempts,
                                         telemetry=kind, waits=w))
                results.append(r)
                print(f"telemetry {kind}, waits {w}, seed {seed}: total {r.total_s:.3f} s",
                      flush=True)
    print_table(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
