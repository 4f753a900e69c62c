"""Helpers for daemon tests against the mock fleet: free ports, task placement, running a daemon.

Not a test module. The mock fleet is driven through its public API (sitl_mock), the daemon through
its own; the two meet only on loopback UDP.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs_alloc.daemon.engine import EngineConfig
from gcs_alloc.daemon.runner import Daemon, DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame


def free_udp_base(count: int, start: int = 20000, stop: int = 60000) -> int:
    """A base port with ``count`` consecutive UDP ports free on 127.0.0.1 (none kept bound)."""
    rng = np.random.default_rng()
    for _ in range(200):
        base = int(rng.integers(start, stop - count))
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


def tasks_at(home: Any, enu_points: list[tuple[float, float]], alt_rel_m: float = 10.0) -> tuple[GeoTask, ...]:
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    out = []
    for k, (e, n) in enumerate(enu_points):
        lat, lon, _ = frame.to_geodetic(np.array([e, n, 0.0]))
        out.append(GeoTask(id=f"T{k + 1}", name=f"task {k + 1}", lat_deg=float(lat), lon_deg=float(lon),
                           alt_rel_m=alt_rel_m))
    return tuple(out)


def settings_for(fleet_config: Any, tasks: tuple[GeoTask, ...], log_dir: Path, **kw: Any) -> DaemonSettings:
    base = fleet_config.base_port
    n = len(fleet_config.vehicles)
    home = fleet_config.home
    engine = kw.pop("engine", EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05))
    return DaemonSettings(
        links=tuple(f"udpin:127.0.0.1:{base + k}" for k in range(n)),
        tasks=tasks, log_dir=log_dir, origin=(home.lat_deg, home.lon_deg, home.alt_msl_m),
        engine=engine, status_path=log_dir / "status.json", **kw)


async def run_until(daemon: Daemon, done: Callable[[], bool], timeout_s: float) -> bool:
    """Run ``daemon`` until ``done()`` holds (checked every 0.1 s) or the timeout; then stop it."""
    stop = asyncio.Event()
    runner = asyncio.create_task(daemon.run(stop))
    ok = False
    t_end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < t_end:
            if runner.done():
                break
            if done():
                ok = True
                break
            await asyncio.sleep(0.1)
    finally:
        stop.set()
        await asyncio.wait_for(runner, 10.0)
    return ok
