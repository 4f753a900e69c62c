"""The daemon under load: a mock fleet on loopback, messages sent vs decoded, CPU, replan latency.

``--vehicles`` (200) mock PX4 vehicles stream GLOBAL_POSITION_INT at 10 Hz, GPS_RAW_INT at 5 Hz,
MISSION_CURRENT and HEARTBEAT at 1 Hz (every other stream off), and the daemon asks for exactly
those rates (``DaemonSettings.message_rates_hz``). The fleet runs in a child process (``spawn``)
pinned to one CPU, behind one router port; the daemon runs in this process (pinned to the other
CPUs), so this process's CPU time is the daemon's. ``--joiners`` (20) more vehicles are silent on
their downlink from the start and join one at a time after the steady window, each bringing the
allocation to more than ``--vehicles`` vehicles; there are more tasks than vehicles, so each
joiner gets a task and an upload.

Phases of one run (one per ``--tick-s`` value): warm-up (the first decision and every upload of
it verified), a steady window of ``--duration-s`` (throughput and CPU), the joins (latency), then
the fleet stops, the daemon drains for a moment and stops.

Figures:

* messages the fleet sent (its per-vehicle ``sent`` counters: datagrams, one message each) vs
  datagrams the daemon's link read and messages it decoded, accepted and handed to the daemon, over
  the whole run; and the kernel's drop count for the daemon's socket (``/proc/net/udp``);
* CPU share of the daemon over the steady window and over the join phase: this process's CPU time
  (``time.process_time``, every thread; the fleet is elsewhere) and the event loop thread's
  (``time.thread_time``) over wall time; the fleet child's share alongside;
* per joiner, from the first GLOBAL_POSITION_INT the registry accepted (``fix``), the first
  HEARTBEAT (``hb``; the daemon allocates no vehicle before it, its autopilot decides the
  mission's form), and the end of the startup read of its mission (``ready``), to the first
  MISSION_COUNT sent to it; ``trigger`` = max(fix, hb), the telemetry that made it eligible. Times
  are the daemon's receive time (the link's arrival stamp) and the time ``send`` was called, on
  one monotonic clock. ``decide`` and ``tick`` are the engine's decision and the runner's whole
  tick (perf_counter), over the join phase.

The measurements wrap objects of this run (the link's ``send`` at class level, the registry's
``ingest``, the engine's ``decide``, the daemon's tick and its set of ready vehicles); nothing in
gcs_alloc is changed.

    python benchmarks/daemon_load.py                        # 200 + 20 vehicles, ticks 0.1 and 0.02
    python benchmarks/daemon_load.py --vehicles 5 --joiners 2 --duration-s 1 --tick-s 0.1

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import math
import multiprocessing as mp
import os
import socket
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.mavlink_link import MavlinkLink
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StreamPolicy
from gcs_alloc.telemetry.registry import IngestStatus
from sitl_mock import (
    Flavour,
    Fleet,
    LinkFaults,
    MockFleetConfig,
    SilenceWindow,
    VehicleFaults,
    default_fleet,
)

#: What every mock vehicle streams from the start (the flavour's other defaults off).
FLEET_RATES_HZ = {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0,
                  "MISSION_CURRENT": 1.0, "SYS_STATUS": 0.0, "ODOMETRY": 0.0,
                  "ESTIMATOR_STATUS": 0.0, "EXTENDED_SYS_STATE": 0.0}
#: What the daemon asks every vehicle for (MAV_CMD_SET_MESSAGE_INTERVAL).
DAEMON_RATES_HZ = {"GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0, "MISSION_CURRENT": 1.0}


# --------------------------------------------------------------------------- the fleet process

def _fleet_child(config: MockFleetConfig, cpu: int | None, conn: Any) -> None:
    """Run ``config`` until told to stop; answer commands on ``conn``."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    fleet = Fleet.start(config)
    c0, w0 = time.process_time(), time.monotonic()
    conn.send(("started", None))
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "unsilence":
                for sysid in arg:
                    h = fleet.vehicle(sysid)
                    f = h.faults
                    h.set_faults(dataclasses.replace(
                        f, uplink=dataclasses.replace(f.uplink, silences=()),
                        downlink=dataclasses.replace(f.downlink, silences=())))
            elif cmd == "counters":
                conn.send(({h.system_id: h.counters() for h in fleet},
                           time.process_time() - c0, time.monotonic() - w0))
            elif cmd == "stop":
                break
    finally:
        fleet.stop()
        conn.send(({h.system_id: h.counters() for h in fleet},
                   time.process_time() - c0, time.monotonic() - w0))


class FleetProcess:
    """A mock fleet in a child process, pinned to ``cpu``, driven over a pipe.

    ``counters()`` returns (per-vehicle counters, child CPU s, child wall s since the fleet
    started); ``stop()`` the same, final. ``unsilence`` lifts every silence window of vehicles.
    """

    def __init__(self, config: MockFleetConfig, cpu: int | None) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_fleet_child, args=(config, cpu, child), daemon=True)

    def start(self, timeout_s: float = 60.0) -> None:
        self._proc.start()
        if not self._conn.poll(timeout_s):
            raise RuntimeError("the fleet process did not start")
        self._conn.recv()

    def unsilence(self, sysids: Iterable[int]) -> None:
        self._conn.send(("unsilence", list(sysids)))

    def counters(self) -> tuple[dict[int, dict[str, int]], float, float]:
        self._conn.send(("counters", None))
        return self._conn.recv()  # type: ignore[no-any-return]

    def stop(self) -> tuple[dict[int, dict[str, int]], float, float]:
        self._conn.send(("stop", None))
        out = self._conn.recv()
        self._proc.join(10.0)
        return out  # type: ignore[no-any-return]

    def kill(self) -> None:
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)


def split_cpus() -> tuple[int | None, set[int] | None]:
    """(CPU for the fleet, CPUs for this process), or (None, None) on a single CPU."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None, None
    return cpus[0], set(cpus[1:])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def kernel_udp_drops(port: int) -> int | None:
    """Datagrams the kernel dropped on the 127.0.0.1:``port`` socket (its receive buffer was
    full), from /proc/net/udp; None where that is not available."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    want = f"0100007F:{port:04X}"
    for line in lines:
        parts = line.split()
        if len(parts) > 12 and parts[1] == want:
            return int(parts[-1])
    return None


def _sysctl(name: str) -> str:
    try:
        return Path(f"/proc/sys/net/core/{name}").read_text().strip()
    except OSError:
        return "n/a"


def pct(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan


def ms(values: Sequence[float], q: float) -> str:
    v = pct(values, q)
    return "-" if math.isnan(v) else f"{1000 * v:.0f}"


# --------------------------------------------------------------------------- probes

class _TimedSet(set):  # type: ignore[type-arg]
    """A set that remembers when each element was first added (the daemon's ready vehicles)."""

    def __init__(self, items: Iterable[int], clock: Callable[[], float]) -> None:
        super().__init__(items)
        self.added_at: dict[int, float] = {}
        self._clock = clock

    def add(self, item: int) -> None:
        self.added_at.setdefault(item, self._clock())
        super().add(item)


#: Parts timed per call: the shell's ``_on_received``, the rest the supervisor's (inside a tick).
PARTS = ("_on_received", "_eligible", "_decide", "_log_decision", "_reconcile", "_watch_missions")


class Probe:
    """Timestamps taken around one daemon (see the module docstring)."""

    def _time_method(self, obj: Any, name: str) -> None:
        inner = getattr(obj, name)
        bucket = self.parts[name]

        def timed(*a: Any, **kw: Any) -> Any:
            if not self.timing:
                return inner(*a, **kw)
            t0 = time.perf_counter()
            try:
                return inner(*a, **kw)
            finally:
                bucket.append(time.perf_counter() - t0)

        setattr(obj, name, timed)

    def __init__(self, daemon: Daemon, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.first_fix: dict[int, float] = {}
        self.first_hb: dict[int, float] = {}
        self.first_count: dict[int, float] = {}
        self.by_type: Counter[str] = Counter()
        self.decide_s: list[float] = []
        self.tick_s: list[float] = []
        self.timing = False
        ingest = daemon.registry.ingest

        def timed_ingest(msg: Any, now_s: float) -> Any:
            out = ingest(msg, now_s)
            name = out.message_name
            self.by_type[name] += 1
            if out.status is IngestStatus.ACCEPTED:
                sysid = out.key.sysid
                if name == "GLOBAL_POSITION_INT":
                    self.first_fix.setdefault(sysid, now_s)
                elif name == "HEARTBEAT":
                    self.first_hb.setdefault(sysid, now_s)
            return out

        daemon.registry.ingest = timed_ingest  # type: ignore[method-assign]
        decide = daemon.engine.decide

        def timed_decide(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return decide(*a, **kw)
            finally:
                if self.timing:
                    self.decide_s.append(time.perf_counter() - t0)

        daemon.engine.decide = timed_decide  # type: ignore[method-assign]
        tick = daemon._tick

        def timed_tick() -> None:
            t0 = time.perf_counter()
            try:
                tick()
            finally:
                if self.timing:
                    self.tick_s.append(time.perf_counter() - t0)

        daemon._tick = timed_tick  # type: ignore[method-assign]
        #: Where a tick's time goes: seconds per call of each part, during the joins.
        self.parts: dict[str, list[float]] = {name: [] for name in PARTS}
        for name in PARTS:
            self._time_method(daemon if name == "_on_received" else daemon.supervisor, name)
        gate = daemon.supervisor.startup  # the startup part keeps the ready vehicles
        self.ready = _TimedSet(gate._ready, clock)
        gate._ready = self.ready


_SEND_HOOKS: list[Callable[[Any], None]] = []
_original_send = MavlinkLink.send


def _hooked_send(self: MavlinkLink, msg: Any) -> bool:
    for hook in _SEND_HOOKS:
        hook(msg)
    return _original_send(self, msg)


MavlinkLink.send = _hooked_send  # type: ignore[method-assign]


# --------------------------------------------------------------------------- one run

class WarmupFailed(RuntimeError):
    """The daemon did not reach its first full plan, verified, within the warm-up timeout."""


@dataclasses.dataclass(slots=True, kw_only=True)
class LoadResult:
    tick_s: float
    vehicles: int
    joiners: int
    tasks: int
    warmup_s: float
    fleet_sent: int
    link_datagrams: int
    link_messages: int
    daemon_messages: int
    bad: int
    queue_overflows: int
    kernel_drops: int | None
    steady_kernel_drops: int | None
    steady_sent: int
    steady_received: int
    steady_wall_s: float
    steady_msgs_per_s: float
    steady_cpu: float
    steady_loop_cpu: float
    steady_fleet_cpu: float
    join_cpu: float
    join_loop_cpu: float
    fix_to_count: list[float]
    trigger_to_count: list[float]
    ready_to_count: list[float]
    fix_to_ready: list[float]
    joined: int
    warmup_stats: Any
    final_stats: Any
    checks_in_joins: int
    decide_s: list[float]
    tick_durations_s: list[float]
    parts: dict[str, list[float]]
    join_wall_s: float
    by_type: dict[str, int]


def make_tasks(home: Any, count: int, half_side_m: float, seed: int) -> tuple[GeoTask, ...]:
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    rng = np.random.default_rng(seed)
    out = []
    for k, (e, n) in enumerate(rng.uniform(-half_side_m, half_side_m, (count, 2))):
        lat, lon, _ = frame.to_geodetic(np.array([e, n, 0.0]))
        out.append(GeoTask(id=f"T{k + 1}", name=f"task {k + 1}", lat_deg=float(lat),
                           lon_deg=float(lon), alt_rel_m=10.0))
    return tuple(out)


def fleet_config(vehicles: int, joiners: int, port: int, seed: int) -> MockFleetConfig:
    """Every vehicle starts silent on its downlink; the run lifts the silences."""
    silent = VehicleFaults(downlink=LinkFaults(silences=(SilenceWindow(start_s=0.0),)))
    return default_fleet(vehicles + joiners, router_port=port, flavour=Flavour.PX4,
                         rates_hz=FLEET_RATES_HZ, seed=seed, boot_time_s=0.0, faults=silent)


async def _wait(cond: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        await asyncio.sleep(poll_s)
    return cond()


async def run_once(*, vehicles: int, joiners: int, tasks: int, duration_s: float,
                   join_interval_s: float, tick_s: float, warmup_tick_s: float | None, seed: int,
                   warmup_timeout_s: float, start_batch: int, start_interval_s: float,
                   log_dir: Path, rcvbuf_bytes: int | None = None,
                   decision_log: bool = True) -> LoadResult:
    port = free_udp_port()
    cfg = fleet_config(vehicles, joiners, port, seed)
    side_m = 5.0 * math.ceil(math.sqrt(vehicles + joiners))
    geo_tasks = make_tasks(cfg.home, tasks, side_m, seed)
    home = cfg.home
    settings = DaemonSettings(
        links=(f"udpin:127.0.0.1:{port}",), tasks=geo_tasks, log_dir=log_dir,
        origin=(home.lat_deg, home.lon_deg, home.alt_msl_m),
        engine=EngineConfig(),  # the defaults: replan every 10 s, dwell 20 s, 5% improvement
        streams=StreamPolicy(message_rates_hz=dict(DAEMON_RATES_HZ)),
        tick_s=tick_s if warmup_tick_s is None else warmup_tick_s)
    daemon = Daemon(settings)
    if not decision_log:  # what-if: the decision's MCAP records cost nothing
        daemon.supervisor._log_decision = lambda *a, **kw: None  # type: ignore[method-assign]
    probe = Probe(daemon)
    joiner_ids = list(range(vehicles + 1, vehicles + joiners + 1))

    def on_send(msg: Any) -> None:
        if msg.get_type() == "MISSION_COUNT":
            probe.first_count.setdefault(int(msg.target_system), time.monotonic())

    _SEND_HOOKS[:] = [on_send]
    fleet_cpu, own_cpus = split_cpus()
    if own_cpus is not None:
        os.sched_setaffinity(0, own_cpus)
    stop = asyncio.Event()
    runner = asyncio.create_task(daemon.run(stop))
    fleet = FleetProcess(cfg, fleet_cpu)
    try:
        # The link is open once the daemon's start-up has bound it (read-only peek).
        if not await _wait(lambda: bool(daemon._links) or runner.done(), 10.0, 0.01):
            raise RuntimeError("the daemon did not open its link")
        link = daemon._links[0]
        if rcvbuf_bytes is not None:  # what-if: a larger socket receive buffer
            sock = link._transport.get_extra_info("socket")  # type: ignore[union-attr]
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        await asyncio.to_thread(fleet.start)
        t_start = time.monotonic()
        # Cold start: the first `vehicles` come up `start_batch` at a time.
        for k in range(1, vehicles + 1, start_batch):
            fleet.unsilence(range(k, min(vehicles, k + start_batch - 1) + 1))
            if k + start_batch <= vehicles:
                await asyncio.sleep(start_interval_s)

        def warmed() -> bool:
            plan = daemon.engine.plan
            if daemon.last_decision is None or len(plan) < min(vehicles, tasks):
                return False
            ups = daemon.status()["uploads"]
            return all(ups.get(str(s), {}).get("verified") for s in plan)

        if not await _wait(warmed, warmup_timeout_s, 0.2):
            sent = sum(c["sent"] for c in fleet.counters()[0].values())
            raise WarmupFailed(f"warm-up (tick_s {settings.tick_s}) did not finish in "
                               f"{warmup_timeout_s} s: {len(daemon.engine.plan)} of "
                               f"{min(vehicles, tasks)} planned; fleet sent {sent}, daemon got "
                               f"{daemon.stats.messages}, kernel drops {kernel_udp_drops(port)}; "
                               f"{daemon.stats}")
        warmup_s = time.monotonic() - t_start
        warmup_stats = dataclasses.replace(daemon.stats)
        # The runner reads its tick from its settings on every round: measure at `tick_s`.
        daemon.settings = dataclasses.replace(daemon.settings, tick_s=tick_s)

        # Steady window: exactly `vehicles` vehicles streaming, nothing to decide.
        cn0, fc0, fw0 = fleet.counters()
        m0 = daemon.stats.messages
        kd0 = kernel_udp_drops(port)
        c0, l0, w0 = time.process_time(), time.thread_time(), time.monotonic()
        await asyncio.sleep(duration_s)
        c1, l1, w1 = time.process_time(), time.thread_time(), time.monotonic()
        m1 = daemon.stats.messages
        kd1 = kernel_udp_drops(port)
        cn1, fc1, fw1 = fleet.counters()
        steady_sent = sum(c["sent"] for c in cn1.values()) - sum(c["sent"] for c in cn0.values())

        # Joins, one at a time.
        probe.timing = True
        c2, l2, w2 = time.process_time(), time.thread_time(), time.monotonic()
        for sysid in joiner_ids:
            t_join = time.monotonic()
            fleet.unsilence([sysid])
            await _wait(lambda s=sysid: s in probe.first_count, 10.0, 0.01)
            await asyncio.sleep(max(0.0, t_join + join_interval_s - time.monotonic()))
        c3, l3, w3 = time.process_time(), time.thread_time(), time.monotonic()
        probe.timing = False
        checks_in_joins = daemon.stats.mission_checks - warmup_stats.mission_checks
        # Let the joiners' uploads end before stopping (teardown would cancel them).
        await _wait(lambda: all(u.get("verified") or u.get("final") for u in
                                daemon.status()["uploads"].values()), 10.0, 0.1)

        counters, _, _ = await asyncio.to_thread(fleet.stop)
        # Whatever is in flight or queued in the socket reaches the daemon (up to 5 s).
        t_drain, last = time.monotonic() + 5.0, -1
        while link.stats.datagrams_received != last and time.monotonic() < t_drain:
            last = link.stats.datagrams_received
            await asyncio.sleep(0.3)
        drops = kernel_udp_drops(port)
        stats = link.stats
        result_link = (stats.datagrams_received, stats.messages_received, stats.bad_packets
                       + stats.unknown_messages, stats.queue_overflows)
        daemon_messages = daemon.stats.messages
    finally:
        stop.set()
        with contextlib.suppress(BaseException):
            await asyncio.wait_for(runner, 15.0)
        fleet.kill()
        _SEND_HOOKS.clear()
    fix, trig, ready, f2r = [], [], [], []
    for s in joiner_ids:
        t_count = probe.first_count.get(s)
        t_fix = probe.first_fix.get(s)
        t_hb = probe.first_hb.get(s)
        t_ready = probe.ready.added_at.get(s)
        if t_count is None or t_fix is None or t_hb is None or t_ready is None:
            continue
        fix.append(t_count - t_fix)
        trig.append(t_count - max(t_fix, t_hb))
        ready.append(t_count - t_ready)
        f2r.append(t_ready - t_fix)
    return LoadResult(
        tick_s=tick_s, vehicles=vehicles, joiners=joiners, tasks=tasks, warmup_s=warmup_s,
        fleet_sent=sum(c["sent"] for c in counters.values()),
        link_datagrams=result_link[0], link_messages=result_link[1],
        daemon_messages=daemon_messages, bad=result_link[2],
        queue_overflows=result_link[3], kernel_drops=drops,
        steady_kernel_drops=None if kd0 is None or kd1 is None else kd1 - kd0,
        steady_sent=steady_sent, steady_received=m1 - m0,
        steady_wall_s=w1 - w0, steady_msgs_per_s=(m1 - m0) / (w1 - w0),
        steady_cpu=(c1 - c0) / (w1 - w0), steady_loop_cpu=(l1 - l0) / (w1 - w0),
        steady_fleet_cpu=(fc1 - fc0) / (fw1 - fw0),
        join_cpu=(c3 - c2) / (w3 - w2), join_loop_cpu=(l3 - l2) / (w3 - w2),
        fix_to_count=fix, trigger_to_count=trig, ready_to_count=ready, fix_to_ready=f2r,
        joined=len(fix), warmup_stats=warmup_stats, final_stats=dataclasses.replace(daemon.stats),
        checks_in_joins=checks_in_joins, decide_s=probe.decide_s, tick_durations_s=probe.tick_s,
        parts=probe.parts, join_wall_s=w3 - w2,
        by_type=dict(probe.by_type))


# --------------------------------------------------------------------------- printing

def print_tables(results: Sequence[LoadResult]) -> None:
    print()
    print("messages: the whole run (cold start included) and the steady window; CPU: the daemon "
          "(this process; its event-loop thread) and the fleet (a child process on its own CPU)")
    print(f"{'tick_s':>6} {'fleet sent':>10} {'link read':>10} {'decoded':>10} {'to daemon':>10} "
          f"{'lost':>6} {'bad':>4} {'kernel drops':>12} | {'steady sent':>11} {'received':>9} "
          f"{'drops':>5} {'msg/s':>6} {'daemon CPU':>10} {'loop CPU':>8} {'fleet CPU':>9} | "
          f"{'CPU in joins':>12} {'cold start s':>12}")
    for r in results:
        lost = r.fleet_sent - r.daemon_messages
        kd = "n/a" if r.kernel_drops is None else str(r.kernel_drops)
        skd = "n/a" if r.steady_kernel_drops is None else str(r.steady_kernel_drops)
        print(f"{r.tick_s:>6.2f} {r.fleet_sent:>10} {r.link_datagrams:>10} {r.link_messages:>10} "
              f"{r.daemon_messages:>10} {lost:>6} {r.bad:>4} {kd:>12} | {r.steady_sent:>11} "
              f"{r.steady_received:>9} {skd:>5} {r.steady_msgs_per_s:>6.0f} "
              f"{100 * r.steady_cpu:>9.0f}% {100 * r.steady_loop_cpu:>7.0f}% "
              f"{100 * r.steady_fleet_cpu:>8.0f}% | {100 * r.join_cpu:>11.0f}% {r.warmup_s:>12.1f}")
    print()
    print("replan latency per joining vehicle, ms (to the first MISSION_COUNT sent to it); "
          "p99 of n < 100 samples is about the largest")
    print(f"{'tick_s':>6} {'m':>9} {'n':>3} {'fix p50':>7} {'fix p99':>7} {'trigger p50':>11} "
          f"{'trigger p99':>11} {'ready p50':>9} {'ready p99':>9} {'fix->ready p50':>14} "
          f"{'decide p50':>10} {'decide p99':>10} {'tick p50':>8} {'tick p99':>8}")
    for r in results:
        m = f"{r.vehicles + 1}-{r.vehicles + r.joiners}"
        print(f"{r.tick_s:>6.2f} {m:>9} {r.joined:>3} {ms(r.fix_to_count, 50):>7} "
              f"{ms(r.fix_to_count, 99):>7} {ms(r.trigger_to_count, 50):>11} "
              f"{ms(r.trigger_to_count, 99):>11} {ms(r.ready_to_count, 50):>9} "
              f"{ms(r.ready_to_count, 99):>9} {ms(r.fix_to_ready, 50):>14} "
              f"{ms(r.decide_s, 50):>10} {ms(r.decide_s, 99):>10} {ms(r.tick_durations_s, 50):>8} "
              f"{ms(r.tick_durations_s, 99):>8}")
    print()
    print("where the daemon's time goes during the joins: ms per call (p50 / p99 / largest) and "
          "share of wall time; _decide = engine.decide + _log_decision + STATUSTEXTs")
    print(f"{'tick_s':>6} {'part':<16} {'calls':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'share':>6}")
    for r in results:
        for name in ("tick", *PARTS):
            v = r.tick_durations_s if name == "tick" else r.parts[name]
            if not v:
                continue
            digits = 3 if name == "_on_received" else 1
            print(f"{r.tick_s:>6.2f} {name:<16} {len(v):>7} {1000 * pct(v, 50):>8.{digits}f} "
                  f"{1000 * pct(v, 99):>8.{digits}f} {1000 * max(v):>8.{digits}f} "
                  f"{100 * sum(v) / r.join_wall_s:>5.0f}%")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=200, help="vehicles streaming from the start")
    p.add_argument("--joiners", type=int, default=20, help="vehicles that join one at a time")
    p.add_argument("--tasks", type=int, default=None,
                   help="tasks (default: vehicles + joiners + 10, more than vehicles)")
    p.add_argument("--duration-s", type=float, default=20.0, help="steady window")
    p.add_argument("--join-interval-s", type=float, default=1.0)
    p.add_argument("--tick-s", default="0.1,0.02", help="runner ticks to compare, comma-separated")
    p.add_argument("--warmup-tick-s", type=float, default=0.1,
                   help="tick during the cold start (the first plan and its uploads); "
                        "0 = the measured tick")
    p.add_argument("--start-batch", type=int, default=10,
                   help="cold start: vehicles that come up together (0 = all at once)")
    p.add_argument("--start-interval-s", type=float, default=2.0,
                   help="cold start: seconds between batches")
    p.add_argument("--rcvbuf-bytes", type=int, default=None,
                   help="what-if: set SO_RCVBUF of the daemon's socket (capped by rmem_max)")
    p.add_argument("--no-decision-log", action="store_true",
                   help="what-if: skip writing each decision's MCAP records")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-timeout-s", type=float, default=180.0)
    args = p.parse_args(argv)
    if args.vehicles < 1 or args.joiners < 1 or args.vehicles + args.joiners > 255:
        p.error("need vehicles >= 1, joiners >= 1, vehicles + joiners <= 255 (8-bit system ids)")
    tasks = args.tasks if args.tasks is not None else args.vehicles + args.joiners + 10
    if tasks < args.vehicles + args.joiners:
        p.error("--tasks must be at least vehicles + joiners, so that every joiner gets a task")
    ticks = [float(t) for t in args.tick_s.split(",")]
    fleet_cpu, own = split_cpus()
    where = (f"fleet on CPU {fleet_cpu}, daemon on CPU(s) {sorted(own)}" if own is not None
             else "fleet and daemon share the one CPU")
    print(f"daemon_load: {args.vehicles} mock PX4 vehicles (GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT "
          f"5 Hz, MISSION_CURRENT 1 Hz, HEARTBEAT 1 Hz) + {args.joiners} joining one every "
          f"{args.join_interval_s} s; {tasks} tasks; policy expected; steady window "
          f"{args.duration_s} s; cold start {args.start_batch or args.vehicles} vehicles every "
          f"{args.start_interval_s} s at tick_s "
          f"{args.warmup_tick_s or 'as measured'}; {os.cpu_count()} CPUs, {where}; "
          f"socket receive buffer {args.rcvbuf_bytes or 'default'} (rmem_default "
          f"{_sysctl('rmem_default')}, rmem_max {_sysctl('rmem_max')})"
          f"{'; WHAT-IF: decisions not logged' if args.no_decision_log else ''}", flush=True)
    results = []
    for tick in ticks:
        with tempfile.TemporaryDirectory(prefix="daemon_load_") as tmp:
            try:
                r = asyncio.run(run_once(
                    vehicles=args.vehicles, joiners=args.joiners, tasks=tasks,
                    duration_s=args.duration_s, join_interval_s=args.join_interval_s,
                    tick_s=tick, warmup_tick_s=args.warmup_tick_s or None, seed=args.seed,
                    warmup_timeout_s=args.warmup_timeout_s,
                    start_batch=args.start_batch or args.vehicles,
                    start_interval_s=args.start_interval_s, log_dir=Path(tmp),
                    rcvbuf_bytes=args.rcvbuf_bytes, decision_log=not args.no_decision_log))
            except WarmupFailed as exc:
                print(f"tick_s {tick}: FAILED: {exc}", flush=True)
                continue
        results.append(r)
        w, f = r.warmup_stats, r.final_stats
        print(f"tick_s {tick}: cold start {r.warmup_s:.1f} s ({w.missions_read} missions read, "
              f"{w.decisions} decisions, {w.uploads_started} uploads started, "
              f"{w.uploads_succeeded} verified, {w.uploads_failed} failed, {w.upload_retries} "
              f"retries); whole run: {f.uploads_started} uploads, {f.uploads_failed} failed, "
              f"{f.mission_checks} mission checks ({r.checks_in_joins} during the joins); "
              f"{r.joined}/{r.joiners} joiners measured; messages decoded per type "
              f"{dict(sorted(r.by_type.items()))}", flush=True)
    print_tables(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
