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

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.supervisor.engine import EngineConfig


def _ephemeral_low(default: int = 32768) -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return default


def free_udp_base(count: int, start: int = 10000, stop: int | None = None) -> int:
    """A base port with ``count`` consecutive UDP ports free on 127.0.0.1 (none kept bound).

    Below the kernel's ephemeral range by default: the mock vehicles' own sockets bind port 0,
    and one of them could otherwise take a port of the range before the daemon binds it.
    """
    if stop is None:
        stop = max(start + 2 * count + 100, _ephemeral_low())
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


def settings_for(fleet_config: Any, tasks: tuple[GeoTask, ...], log_dir: Path, *,
                 extra_links: tuple[str, ...] = (), **kw: Any) -> DaemonSettings:
    """Settings for a daemon listening to every vehicle of ``fleet_config`` (one ``udpin`` link
    each, as to PX4 SITL instances), plus ``extra_links`` (e.g. a GCS)."""
    home = fleet_config.home
    engine = kw.pop("engine", EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05))
    return DaemonSettings(
        links=tuple(f"udpin:127.0.0.1:{fleet_config.port_of(v.system_id)}"
                    for v in fleet_config.vehicles) + extra_links,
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


def task_of_mission(items: Any, tasks: tuple[GeoTask, ...]) -> str | None:
    """Which task a vehicle's stored mission goes to (by the coordinates of its waypoints)."""
    for it in items:
        for t in tasks:
            if it.x_int == round(t.lat_deg * 1e7) and it.y_int == round(t.lon_deg * 1e7):
                return t.id
    return None


def holds_plan(fleet: Any, daemon: Daemon, tasks: tuple[GeoTask, ...],
               sysids: Any = None) -> bool:
    """Every planned vehicle (of ``sysids``, default all) holds its task's mission, read from the
    mock vehicle itself, and the daemon verified it by reading it back."""
    plan = daemon.engine.plan
    if daemon.last_decision is None or not plan:
        return False
    uploads = daemon.status()["uploads"]
    for handle in fleet:
        if sysids is not None and handle.system_id not in sysids:
            continue
        want = plan.get(handle.system_id)
        if want is None:
            continue
        if task_of_mission(handle.mission_items, tasks) != want:
            return False
        up = uploads.get(str(handle.system_id))
        if up is None or up["task"] != want or not up["verified"]:
            return False
    return True


class Running:
    """``async with Running(daemon) as r``: the daemon runs in the background; ``await
    r.until(cond, timeout_s)`` waits for ``cond()`` (polled every 0.05 s) and says if it held."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.stop = asyncio.Event()
        self.task: asyncio.Task[int] | None = None

    async def __aenter__(self) -> Running:
        self.task = asyncio.create_task(self.daemon.run(self.stop))
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.stop.set()
        assert self.task is not None
        await asyncio.wait_for(self.task, 10.0)

    async def until(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            assert self.task is not None
            if self.task.done():
                self.task.result()  # re-raise what stopped it
                return False
            if cond():
                return True
            await asyncio.sleep(0.05)
        return cond()


class GcsListener(asyncio.DatagramProtocol):
    """A stand-in for the operator's GCS: a UDP socket the daemon reaches with ``udpout:``;
    keeps every MAVLink message it receives."""

    def __init__(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.messages: list[Any] = []
        self.transport: asyncio.DatagramTransport | None = None

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.messages.extend(m for m in (self._parser.parse_buffer(data) or [])
                             if m.get_type() != "BAD_DATA")

    def statustexts(self) -> list[str]:
        """Every text received, a chunked one (MAVLink 2 ``id``/``chunk_seq``) reassembled as a
        GCS does: its chunks in order, complete at the first chunk shorter than 50 bytes."""
        out = []
        partial: dict[tuple[int, int], dict[int, str]] = {}
        for m in self.messages:
            if m.get_type() != "STATUSTEXT":
                continue
            text = m.text
            text = text.decode(errors="replace") if isinstance(text, bytes) else str(text)
            text_id = int(getattr(m, "id", 0) or 0)
            if text_id == 0:
                out.append(text)
                continue
            chunks = partial.setdefault((m.get_srcSystem(), text_id), {})
            chunks[int(m.chunk_seq)] = text
            if len(text.encode()) < 50:
                out.append("".join(chunks[k] for k in sorted(chunks)))
                del partial[(m.get_srcSystem(), text_id)]
        return out

    @classmethod
    async def open(cls) -> tuple[GcsListener, int]:
        loop = asyncio.get_running_loop()
        transport, proto = await loop.create_datagram_endpoint(cls, local_addr=("127.0.0.1", 0))
        proto.transport = transport
        return proto, int(transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


def events(log_path: Path, kind: str | None = None) -> list[dict[str, Any]]:
    """The daemon events of a finished log (all, or of one kind)."""
    from gcs_alloc.mcaplog.reader import read_finished

    return [m.data for m in read_finished(log_path) if m.topic == "/daemon/events"
            and (kind is None or m.data["kind"] == kind)]


def messages(log_path: Path, topic: str) -> list[dict[str, Any]]:
    """The records of one topic of a finished log."""
    from gcs_alloc.mcaplog.reader import read_finished

    return [m.data for m in read_finished(log_path) if m.topic == topic]


def mixed_fleet(n: int, *, loss: float, seed: int, spacing_m: float = 10.0) -> Any:
    """``n`` mock vehicles on a grid, odd system ids ArduPilot, even ones PX4, ``loss`` on both
    directions of every link (seeded per vehicle)."""
    import dataclasses

    from sitl_mock import Flavour, LinkFaults, VehicleFaults, default_fleet

    lossy = LinkFaults(loss_probability=loss)
    cfg = default_fleet(n, base_port=free_udp_base(n), boot_time_s=0.5, spacing_m=spacing_m,
                        seed=seed, faults=VehicleFaults(uplink=lossy, downlink=lossy))
    vehicles = tuple(dataclasses.replace(v, flavour=Flavour.ARDUPILOT) if v.system_id % 2 else v
                     for v in cfg.vehicles)
    return dataclasses.replace(cfg, vehicles=vehicles)


def measure(n: int, loss: float, seed: int, log_dir: Path, timeout_s: float = 60.0,
            **settings: Any) -> dict[str, Any]:
    """One run: seconds from the daemon's start to its first decision and to every vehicle
    holding its verified mission (read from the mock vehicles), and the daemon's counters."""
    from sitl_mock import Fleet

    cfg = mixed_fleet(n, loss=loss, seed=seed)
    rng = np.random.default_rng(seed)
    tasks = tasks_at(cfg.home, [(float(x), float(y)) for x, y in rng.uniform(-120, 120, (n, 2))])
    with Fleet.start(cfg) as fleet:
        daemon = Daemon(settings_for(cfg, tasks, log_dir, fleet=frozenset(range(1, n + 1)),
                                     **settings))
        t0 = time.monotonic()
        ok = asyncio.run(run_until(
            daemon, lambda: len(daemon.engine.plan) == n and holds_plan(fleet, daemon, tasks),
            timeout_s))
        t_all = time.monotonic() - t0
    first = daemon.decisions[0].now_s - t0 if daemon.decisions else None
    return {"vehicles": n, "loss": loss, "seed": seed, "ok": ok, "first_decision_s": first,
            "all_verified_s": t_all, "uploads": daemon.stats.uploads_started,
            "upload_retries": daemon.stats.upload_retries, "failed": daemon.stats.uploads_failed}


if __name__ == "__main__":  # figures for the notes: python tests/integration/daemon_harness.py
    import argparse
    import tempfile

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vehicles", type=int, default=20)
    parser.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.2])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--timeout", type=float, default=1.5, help="mission protocol timeout_s")
    parser.add_argument("--item-timeout", type=float, default=0.25, help="item_timeout_s")
    args = parser.parse_args()
    from gcs_alloc.mission.client import MissionProtocolConfig

    protocol = MissionProtocolConfig(timeout_s=args.timeout, item_timeout_s=args.item_timeout)
    for loss in args.loss:
        for seed in range(args.seeds):
            with tempfile.TemporaryDirectory() as td:
                r = measure(args.vehicles, loss, seed, Path(td), mission_protocol=protocol)
            print(" ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in r.items()))


async def watch_zone(fleet: Any, zone: Any, inside: list[tuple[int, float, float]], *,
                     every_s: float = 0.05, also: Callable[[], None] | None = None) -> None:
    """Until cancelled: every ``every_s``, each vehicle's true position (east, north) inside the
    shapely geometry ``zone`` appended to ``inside`` as (sysid, east_m, north_m); ``also`` is
    called each round (what else a test samples as often)."""
    import shapely

    while True:
        if also is not None:
            also()
        for h in fleet:
            e, n = (float(x) for x in h.truth().enu_m[:2])
            if zone.intersects(shapely.Point(e, n)):
                inside.append((h.system_id, e, n))
        await asyncio.sleep(every_s)
