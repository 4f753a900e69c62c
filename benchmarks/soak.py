"""Soak: the daemon against 50 faulty mock vehicles for a long time; memory and descriptors.

The daemon and the mock fleet run in this one process (the fleet in its own thread), on loopback
UDP. Every link has loss, jitter, reordering, duplicates and corrupted bytes; one vehicle refuses
every mission and one answers slowly; every ``--churn-s`` one more vehicle goes silent for 20 s
and comes back, and the tasks move (as a SIGHUP reload would), so decisions and uploads keep
coming for the whole run instead of settling once.

Every ``--every-s`` seconds it prints the process's resident memory (VmRSS from
/proc/self/status), its open file descriptors (len(os.listdir('/proc/self/fd'))), the Python
objects the garbage collector tracks, and the daemon's counters; at the end a table and the RSS
growth over the second half of the run (what a leak would show; the first half includes
warm-up: imports, numba, first allocations).

    python benchmarks/soak.py                 # 30 minutes
    python benchmarks/soak.py --minutes 5     # shorter

Prints figures; asserts nothing; not run in CI. ``make bench`` runs every script here, so the
Makefile should leave this one out (it takes 30 minutes by default).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import gc
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs_alloc.daemon.engine import EngineConfig  # noqa: E402
from gcs_alloc.daemon.runner import Daemon, DaemonSettings, GeoTask  # noqa: E402
from gcs_alloc.geo import LocalFrame  # noqa: E402
from gcs_alloc.mission.client import MissionProtocolConfig  # noqa: E402
from gcs_alloc.telemetry.propagate import PropagationConfig  # noqa: E402
from sitl_mock import (  # noqa: E402
    Fleet,
    Flavour,
    LinkFaults,
    MavMissionResult,
    VehicleFaults,
    default_fleet,
)

FAULTS = LinkFaults(loss_probability=0.1, jitter_s=0.2, reorder_probability=0.05,
                    reorder_delay_s=0.4, duplicate_probability=0.05, corrupt_probability=0.005)


def rss_kib() -> int:
    """VmRSS of this process, KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def free_udp_base(count: int, seed: int) -> int:
    import socket

    rng = np.random.default_rng(seed)
    for _ in range(200):
        base = int(rng.integers(20000, 60000 - count))
        socks = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError("no free UDP port range")


def make_fleet(n: int, seed: int) -> Any:
    cfg = default_fleet(n, base_port=free_udp_base(n, seed), boot_time_s=0.5, spacing_m=15.0,
                        seed=seed, item_timeout_s=0.6,
                        faults=VehicleFaults(uplink=FAULTS, downlink=FAULTS))
    special = {3: {"mission_reject": MavMissionResult.MAV_MISSION_DENIED},
               5: {"response_delay_s": 0.4}}
    vehicles = []
    for v in cfg.vehicles:
        faults = dataclasses.replace(v.faults, **special.get(v.system_id, {}))
        v = dataclasses.replace(v, faults=faults)
        if v.system_id % 3 == 0:
            v = dataclasses.replace(v, flavour=Flavour.ARDUPILOT)
        vehicles.append(v)
    return dataclasses.replace(cfg, vehicles=tuple(vehicles))


def make_tasks(home: Any, n: int, rng: np.random.Generator) -> tuple[GeoTask, ...]:
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    out = []
    for k, (e, north) in enumerate(rng.uniform(-150, 150, (n, 2))):
        lat, lon, _ = frame.to_geodetic(np.array([e, north, 0.0]))
        out.append(GeoTask(id=f"T{k + 1}", name=f"task {k + 1}", lat_deg=float(lat),
                           lon_deg=float(lon), alt_rel_m=10.0))
    return tuple(out)


async def soak(args: argparse.Namespace, fleet: Fleet, cfg: Any,
               log_dir: Path) -> list[dict[str, Any]]:
    rng = np.random.default_rng(args.seed)
    home = cfg.home
    tasks = make_tasks(home, args.tasks, rng)
    settings = DaemonSettings(
        links=tuple(f"udpin:127.0.0.1:{cfg.port_of(v.system_id)}" for v in cfg.vehicles),
        tasks=tasks, log_dir=log_dir, origin=(home.lat_deg, home.lon_deg, home.alt_msl_m),
        fleet=frozenset(v.system_id for v in cfg.vehicles),
        engine=EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05),
        propagation=PropagationConfig(staleness_timeout_s=2.0),
        mission_protocol=MissionProtocolConfig(timeout_s=1.5, item_timeout_s=0.8, max_retries=8),
        upload_failure_hold_s=120.0, upload_retry_s=1.0, status_path=log_dir / "status.json")
    daemon = Daemon(settings)
    stop = asyncio.Event()
    runner = asyncio.create_task(daemon.run(stop))
    samples: list[dict[str, Any]] = []
    t0 = time.monotonic()
    end = t0 + args.minutes * 60.0
    next_sample = t0
    next_churn = t0 + args.churn_s
    victim = 10
    header = (f"{'t_s':>7} {'rss_MiB':>8} {'fds':>5} {'gc_objs':>9} {'msgs':>9} {'decis':>6} "
              f"{'up_ok':>6} {'up_fail':>7} {'retries':>7} {'log_MiB':>8}")
    print(header, flush=True)
    while time.monotonic() < end and not runner.done():
        now = time.monotonic()
        if now >= next_sample:
            next_sample += args.every_s
            st = daemon.stats
            log = daemon.log_path
            row = {"t_s": now - t0, "rss_kib": rss_kib(), "fds": open_fds(),
                   "gc_objects": len(gc.get_objects()), "messages": st.messages,
                   "decisions": st.decisions, "uploads_ok": st.uploads_succeeded,
                   "uploads_failed": st.uploads_failed, "retries": st.upload_retries,
                   "log_bytes": log.stat().st_size if log is not None and log.exists() else 0}
            samples.append(row)
            print(f"{row['t_s']:7.0f} {row['rss_kib'] / 1024:8.1f} {row['fds']:5d} "
                  f"{row['gc_objects']:9d} {row['messages']:9d} {row['decisions']:6d} "
                  f"{row['uploads_ok']:6d} {row['uploads_failed']:7d} {row['retries']:7d} "
                  f"{row['log_bytes'] / 2**20:8.1f}", flush=True)
        if now >= next_churn:
            next_churn += args.churn_s
            victim = victim % len(cfg.vehicles) + 1
            if victim in (3, 5):
                victim += 1
            fleet.vehicle(victim).silence(duration_s=20.0)
            daemon.reload(make_tasks(home, args.tasks, rng))
        await asyncio.sleep(0.5)
    stop.set()
    await asyncio.wait_for(runner, 30.0)
    return samples


def report(samples: list[dict[str, Any]]) -> None:
    if len(samples) < 2:
        print("too few samples")
        return
    first, last = samples[0], samples[-1]
    half = [s for s in samples if s["t_s"] >= last["t_s"] / 2]
    t = np.array([s["t_s"] for s in half])
    rss = np.array([s["rss_kib"] / 1024 for s in half])
    slope = float(np.polyfit(t, rss, 1)[0]) * 3600 if len(half) >= 2 else float("nan")
    print()
    print("| figure | first sample | last sample | min | max |")
    print("|---|---|---|---|---|")
    for key, label, scale in (("rss_kib", "RSS (MiB)", 1 / 1024), ("fds", "open fds", 1),
                              ("gc_objects", "gc-tracked objects", 1)):
        vals = [s[key] * scale for s in samples]
        fmt = "{:.1f}" if scale != 1 else "{:d}"
        print(f"| {label} | {fmt.format(first[key] * scale)} | {fmt.format(last[key] * scale)} | "
              f"{fmt.format(min(vals))} | {fmt.format(max(vals))} |")
    print()
    print(f"duration {last['t_s']:.0f} s; RSS slope over the second half {slope:+.1f} MiB/h; "
          f"fds {first['fds']} -> {last['fds']}")
    print(f"messages {last['messages']}, decisions {last['decisions']}, uploads ok "
          f"{last['uploads_ok']}, failed {last['uploads_failed']}, retries {last['retries']}, "
          f"log {last['log_bytes'] / 2**20:.1f} MiB")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--every-s", type=float, default=30.0, help="sample period")
    ap.add_argument("--churn-s", type=float, default=30.0,
                    help="silence one more vehicle for 20 s and move the tasks this often")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep-log", action="store_true", help="keep the MCAP log (printed path)")
    args = ap.parse_args(argv)
    log_dir = Path(tempfile.mkdtemp(prefix="gcs-alloc-soak-"))
    cfg = make_fleet(args.vehicles, args.seed)
    print(f"soak: {args.vehicles} vehicles, {args.tasks} tasks, {args.minutes:g} min; "
          f"pid {os.getpid()}; log in {log_dir}", flush=True)
    try:
        with Fleet.start(cfg) as fleet:
            samples = asyncio.run(soak(args, fleet, cfg, log_dir))
        report(samples)
    finally:
        if not args.keep_log:
            shutil.rmtree(log_dir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
