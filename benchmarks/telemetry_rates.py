"""Telemetry that follows the decision: the link bandwidth ``[telemetry.adaptive]`` saves on a
mock fleet, and the decisions made meanwhile, adaptive rates off vs on side by side.

The fleet: ``--vehicles`` mock vehicles on a 5 m grid, ``--ardupilot-share`` (25 %) of them
ArduPilot, the rest PX4, behind one router port, in a child process (``spawn``) pinned to one
CPU; the daemon runs in this process on the other (``benchmarks/daemon_load.py``'s split), with
its default settings (``--rates`` changes its message rates, in both variants). The vehicles
come up 10 every 2 s (daemon_load's cold start). Every estimator reports as its firmware does
(``estimator = "firmware"``: converging after GPS fusion; ArduPilot sends GPS_RAW_INT h_acc);
``--firmware-boot`` (20 %) of them also boot as the firmware does (PX4 has no position for
~35 s), each boot up to ``--stagger-s`` (40 s) late. Each converges to its own 1-sigma: 0.3 m for
60 % of the fleet, 1 m for 25 %, 3 m for 15 % (an error correlated over 5 s). ``--outages``
(10 %) lose their GPS for 30 s in the window (PX4 then dead-reckons, stops its position after
6 s and leaves the allocation until the GPS is back; ArduPilot's h_acc does not move). No
vehicle flies (no ``auto_start``): each is given its mission and stays where it is, so the true
cost of every decision is known. 10 more tasks than vehicles, at random over a square twice the
fleet's side.

Each variant (``--variants``, default ``off,on``) is one run with its own daemon and fleet, seeded
alike: a warm-up until every vehicle is planned (and at least until fleet time
``--window-start-s``), then a window of ``--window-s`` (120 s) that is measured:

* what the daemon's link received: bytes/s and messages/s (``LinkStats``), per message type
  (each message's wire length, counted as the registry ingests it), and the SET_MESSAGE_INTERVAL
  commands the daemon sent (what changing rates costs the uplink);
* the window's decisions: the daemon's own expected-regret figure (of the vehicles free to move),
  each plan's expected cost (256 fixed draws of each vehicle from the decision's own means and
  covariances), its *true* cost and *true regret* (its cost at the true positions minus the best
  assignment's there, the same vehicles and open tasks), and the *fresh regret*: the true regret
  of an expected-cost decision made afresh from the same telemetry, without the daemon's dwell
  and hysteresis (what the telemetry is worth to a decision, whatever the plan's history);
* the plans every 10 s: between variants, the share of vehicles with another task at the same
  instant, and the true-cost difference. Two runs are never the same run (each vehicle's noise
  follows its message times; the plans follow their history): ``--variants off,on,off`` measures
  what two runs of one variant differ by;
* with adaptive rates on: the rate changes (``telemetry_rates`` events) in the window and each
  level's vehicles at its end.

Why 60 vehicles and not 200: on the 2-core machine of issue 23 the daemon took 0.6-0.8 ms of CPU
per message received (daemon_load at 40 vehicles: 700 msg/s at 55 % CPU), so one core ingested
~1,200-1,600 messages/s; 200 vehicles at the default rates send ~3,600/s and the run collapses
(kernel drops from the first minute, vehicles going stale, a decision at every tick, uploads
failing). In the replay of ``benchmarks/ingest_cpu.py`` a message now costs ~0.24-0.26 ms and
the 10 Hz tick ~0.15 ms per vehicle (2026-12-24, load ~1: docs/benchmarks.md), and live
the event loop, the sockets and the uploads come on top (20 vehicles: ~350 msg/s at 25 % of a
core, all included). 200 vehicles need more than that core: the cold start's ~3,700 msg/s took
95 % of it and the run collapsed again, adaptive rates off or on (on: 2,733 msg/s read at 49 s,
with drops, the cold start's traffic not yet brought down); on the same shared machine (load
1-6) so did 120 and, in four of five runs (the code before included), 90; 60 held.
With decisions at most one a second (``[replan] min_interval_s``) 200 still collapsed on a
quiet machine (2026-12-24 21:26, load 1-2), at the default rates and with lower ones asked
(``--rates``): the cold start is the firmware's default streams, sent before the daemon's
rates land (docs/benchmarks.md#200-vehicles). ``--vehicles 200`` runs where the daemon keeps up:
on a faster 2-core machine (2026-12-24 23:04) it held with adaptive rates in 3 runs of 3 and
without in 3 of 5, 3.5 min a run (docs/benchmarks.md#200-vehicles-measured).

    python benchmarks/telemetry_rates.py                 # 60 vehicles, off and on, ~9 min
    python benchmarks/telemetry_rates.py --quick         # 30 vehicles, a 40 s window, ~4 min

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import math
import os
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daemon_load import FleetProcess, free_udp_port, kernel_udp_drops, make_tasks, split_cpus

from gcs_alloc.alloc import PolicyConfig, Problem, Task, Vehicle, solve
from gcs_alloc.alloc.confidence import ConfidenceParams
from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.mavlink_link import MavlinkLink
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import (
    DEFAULT_MESSAGE_RATES_HZ,
    AdaptiveRatePolicy,
    StreamPolicy,
)
from sitl_mock import Flavour, MockFleetConfig
from sitl_mock.config import (
    DEFAULT_HOME,
    BootProfile,
    GpsOutage,
    LinkFaults,
    SilenceWindow,
    VehicleConfig,
    VehicleFaults,
)
from sitl_mock.uncertainty import EstimatorProfile

SPACING_M = 5.0
SIGMAS_M = ((0.3, 0.60), (1.0, 0.25), (3.0, 0.15))  # converged 1-sigma per axis, share
OUTAGE_S = 30.0
START_BATCH, START_INTERVAL_S = 10, 2.0  # daemon_load's cold start
SAMPLE_EVERY_S = 10.0
DRAWS = 256


# --------------------------------------------------------------------------- the fleet

def _shifted(boot: BootProfile, delay_s: float) -> BootProfile:
    return BootProfile(**{k: v + delay_s for k, v in boot.as_dict().items()})


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Fleet:
    config: MockFleetConfig
    truth_enu_m: dict[int, tuple[float, float]]
    sigma_m: dict[int, float]
    outages: dict[int, float]  # sysid -> fleet time its GPS goes


def make_fleet(n: int, port: int, seed: int, ardupilot_share: float, firmware_share: float,
               stagger_s: float, outage_share: float, window_start_s: float,
               window_s: float) -> Fleet:
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    sigmas = rng.choice([s for s, _ in SIGMAS_M], size=n, p=[p for _, p in SIGMAS_M])
    flavours = [Flavour.ARDUPILOT if u < ardupilot_share else Flavour.PX4
                for u in rng.uniform(size=n)]
    delays = rng.uniform(0.0, stagger_s, size=n)
    firmware = rng.uniform(size=n) < firmware_share
    out_ids = set(rng.choice(np.arange(1, n + 1), size=round(outage_share * n), replace=False)
                  .tolist()) if outage_share > 0 else set()
    latest = max(window_start_s + 10.0, window_start_s + window_s - OUTAGE_S - 10.0)
    vehicles, truth, outages = [], {}, {}
    for k in range(1, n + 1):
        row, col = divmod(k - 1, side)
        e, nn = (col - (side - 1) / 2) * SPACING_M, (row - (side - 1) / 2) * SPACING_M
        truth[k] = (e, nn)
        s = float(sigmas[k - 1])
        flavour = flavours[k - 1]
        outage: tuple[GpsOutage, ...] = ()
        if k in out_ids:
            start = float(rng.uniform(window_start_s + 10.0, latest))
            outages[k] = start
            outage = (GpsOutage(start_s=start, end_s=start + OUTAGE_S),)
        # Silent until the run lets it speak (a cold start a batch at a time).
        faults = VehicleFaults(downlink=LinkFaults(silences=(SilenceWindow(start_s=0.0),)),
                               gps_outages=outage)
        vehicles.append(VehicleConfig(
            system_id=k, flavour=flavour, start_enu_m=(e, nn, 0.0),
            cov_enu_m2=((s * s, 0.0, 0.0), (0.0, s * s, 0.0), (0.0, 0.0, 4 * s * s)),
            noise_correlation_time_s=5.0,
            boot=_shifted(BootProfile.firmware_like(flavour), float(delays[k - 1]))
            if firmware[k - 1] else None,
            estimator=EstimatorProfile.firmware_like(flavour), faults=faults))
    config = MockFleetConfig(home=DEFAULT_HOME, vehicles=tuple(vehicles), router_port=port,
                             seed=seed)
    return Fleet(config=config, truth_enu_m=truth,
                 sigma_m={k: float(sigmas[k - 1]) for k in truth}, outages=outages)


# --------------------------------------------------------------------------- probes

@dataclasses.dataclass(slots=True)
class DecisionRecord:
    t_s: float
    reason: str
    sysids: tuple[int, ...]
    plan: dict[int, str]
    blocked: frozenset[str]
    means_enu_m: np.ndarray  # (n, 2)
    covs_enu_m2: np.ndarray  # (n, 2, 2)
    daemon_regret: float | None


class Probe:
    """What a run measures (see the module docstring), by wrapping objects of the run."""

    def __init__(self, daemon: Daemon) -> None:
        self.window = False
        self.bytes_by_type: Counter[str] = Counter()
        self.count_by_type: Counter[str] = Counter()
        self.decisions: list[DecisionRecord] = []
        self.rate_events: list[dict[str, Any]] = []
        self.interval_commands = 0
        self.interval_commands_window = 0
        ingest = daemon.registry.ingest

        def counted_ingest(msg: Any, now_s: float) -> Any:
            out = ingest(msg, now_s)
            if self.window:
                name = msg.get_type()
                self.count_by_type[name] += 1
                self.bytes_by_type[name] += len(msg.get_msgbuf())
            return out

        daemon.registry.ingest = counted_ingest  # type: ignore[method-assign]
        decide = daemon.engine.decide

        def recorded_decide(now_s: float, vehicles: Sequence[Any], reason: str,
                            *a: Any, **kw: Any) -> Any:
            out = decide(now_s, vehicles, reason, *a, **kw)
            confidence = None if out.decision is None else out.decision.confidence
            self.decisions.append(DecisionRecord(
                t_s=now_s, reason=reason, sysids=tuple(v.sysid for v in vehicles),
                plan={k: t for k, t in out.plan.items() if t is not None},
                blocked=frozenset(kw.get("blocked", ())),
                means_enu_m=np.array([np.asarray(v.mean_enu_m)[:2] for v in vehicles]),
                covs_enu_m2=np.array([np.asarray(v.cov_enu_m2)[:2, :2] for v in vehicles]),
                daemon_regret=None if confidence is None else confidence.regret))
            return out

        daemon.engine.decide = recorded_decide  # type: ignore[method-assign]
        sup = daemon.supervisor
        event = sup._event

        def recorded_event(kind: str, message: str, now: float,
                           details: Any = None) -> None:
            if kind == "telemetry_rates" and self.window:
                self.rate_events.append(dict(details or {}))
            event(kind, message, now, details)

        sup._event = recorded_event  # type: ignore[method-assign]
        original_send = MavlinkLink.send
        probe = self

        def counted_send(link: MavlinkLink, msg: Any) -> bool:
            if msg.get_type() == "COMMAND_LONG" and int(msg.command) == 511:
                probe.interval_commands += 1
                probe.interval_commands_window += probe.window
            return original_send(link, msg)

        self._restore = lambda: setattr(MavlinkLink, "send", original_send)
        MavlinkLink.send = counted_send  # type: ignore[method-assign]

    def close(self) -> None:
        self._restore()


# --------------------------------------------------------------------------- one run

@dataclasses.dataclass(slots=True, kw_only=True)
class RunResult:
    variant: str
    vehicles: int
    warmup_s: float
    verified: int
    window_s: float
    fleet_sent_per_s: float
    uploads: int
    bytes_per_s: float
    messages_per_s: float
    bytes_by_type_per_s: dict[str, float]
    count_by_type_per_s: dict[str, float]
    interval_commands: int
    interval_commands_window: int
    daemon_cpu: float
    kernel_drops: int | None
    decisions: list[DecisionRecord]
    samples: list[dict[int, str]]
    rate_events: list[dict[str, Any]]
    levels: dict[str, int]
    task_enu_m: dict[str, tuple[float, float]]


async def _wait(cond: Any, timeout_s: float, poll_s: float = 0.2) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        await asyncio.sleep(poll_s)
    return bool(cond())


def daemon_settings(variant: str, fleet: Fleet, port: int, tasks: int, seed: int,
                    log_dir: Path, rates_hz: dict[str, float]) -> DaemonSettings:
    """The daemon's settings of one variant (``benchmarks/ingest_cpu.py`` makes them again)."""
    n = len(fleet.config.vehicles)
    home = fleet.config.home
    side_m = SPACING_M * math.ceil(math.sqrt(n))
    adaptive = AdaptiveRatePolicy(enabled=variant == "on")
    return DaemonSettings(
        links=(f"udpin:127.0.0.1:{port}",), tasks=make_tasks(home, tasks, side_m, seed),
        log_dir=log_dir, origin=(home.lat_deg, home.lon_deg, home.alt_msl_m),
        fleet=frozenset(range(1, n + 1)), engine=EngineConfig(),
        streams=StreamPolicy(message_rates_hz={**DEFAULT_MESSAGE_RATES_HZ, **rates_hz},
                             adaptive=adaptive))


async def run_variant(variant: str, fleet: Fleet, port: int, tasks: int, seed: int,
                      window_start_s: float, window_s: float, log_dir: Path,
                      warmup_timeout_s: float, rates_hz: dict[str, float],
                      verbose: bool = False) -> RunResult:
    n = len(fleet.config.vehicles)
    home = fleet.config.home
    settings = daemon_settings(variant, fleet, port, tasks, seed, log_dir, rates_hz)
    frame = LocalFrame(lat_deg=home.lat_deg, lon_deg=home.lon_deg, alt_m=home.alt_msl_m)
    task_enu = {t.id: tuple(float(x) for x in frame.to_enu_m(t.lat_deg, t.lon_deg,
                                                            home.alt_msl_m)[:2])
                for t in settings.tasks}
    daemon = Daemon(settings)
    probe = Probe(daemon)
    fleet_cpu, own_cpus = split_cpus()
    if own_cpus is not None:
        os.sched_setaffinity(0, own_cpus)
    stop = asyncio.Event()
    runner = asyncio.create_task(daemon.run(stop))
    proc = FleetProcess(fleet.config, fleet_cpu)
    samples: list[dict[int, str]] = []
    try:
        if not await _wait(lambda: bool(daemon._links) or runner.done(), 10.0, 0.01):
            raise RuntimeError("the daemon did not open its link")
        link = daemon._links[0]
        await asyncio.to_thread(proc.start)
        t0 = time.monotonic()
        for k in range(1, n + 1, START_BATCH):  # cold start: a batch of vehicles at a time
            proc.unsilence(range(k, min(n, k + START_BATCH - 1) + 1))
            if k + START_BATCH <= n:
                await asyncio.sleep(START_INTERVAL_S)

        def warmed() -> bool:
            return daemon.last_decision is not None and len(daemon.engine.plan) >= n

        async def progress() -> None:
            last = (time.monotonic(), 0, time.process_time())
            while True:
                await asyncio.sleep(10.0)
                now, msgs, cpu = time.monotonic(), daemon.stats.messages, time.process_time()
                st = daemon.stats
                print(f"  {variant} t={now - t0:5.0f} s: planned {len(daemon.engine.plan)}, "
                      f"ready {len(daemon.supervisor.startup.ready)}, read {st.missions_read}, "
                      f"decisions {st.decisions}, uploads {st.uploads_succeeded}/"
                      f"{st.uploads_started}, {(msgs - last[1]) / (now - last[0]):.0f} msg/s, "
                      f"CPU {100 * (cpu - last[2]) / (now - last[0]):.0f}%, kernel drops "
                      f"{kernel_udp_drops(port)}", flush=True)
                last = (now, msgs, cpu)

        ticker = asyncio.create_task(progress()) if verbose else None
        warm = await _wait(warmed, warmup_timeout_s)
        if ticker is not None:
            ticker.cancel()
        if not warm:
            raise RuntimeError(f"{variant}: warm-up did not end in {warmup_timeout_s} s: "
                               f"{len(daemon.engine.plan)} of {n} planned")
        warmup_s = time.monotonic() - t0
        await asyncio.sleep(max(0.0, t0 + window_start_s - time.monotonic()))
        ups = daemon.status()["uploads"]
        verified = sum(bool(u.get("verified")) for u in ups.values())
        uploads0 = daemon.stats.uploads_started
        probe.window = True
        sent0 = sum(c["sent"] for c in (await asyncio.to_thread(proc.counters))[0].values())
        b0, m0 = link.stats.bytes_received, link.stats.messages_received
        drops0 = kernel_udp_drops(port)
        c0, w0 = time.process_time(), time.monotonic()
        first = len(probe.decisions)
        next_sample = w0
        while (now := time.monotonic()) < w0 + window_s:
            if now >= next_sample:
                samples.append(dict(daemon.engine.plan))
                next_sample += SAMPLE_EVERY_S
            await asyncio.sleep(min(0.5, max(0.0, next_sample - now)))
        c1, w1 = time.process_time(), time.monotonic()
        b1, m1 = link.stats.bytes_received, link.stats.messages_received
        probe.window = False
        sent1 = sum(c["sent"] for c in (await asyncio.to_thread(proc.counters))[0].values())
        uploads = daemon.stats.uploads_started - uploads0
        decisions = probe.decisions[first:]
        rates = daemon.supervisor.rates
        levels = Counter(rates.level(s).value for s in range(1, n + 1)) if rates else Counter()
        drops = kernel_udp_drops(port)
        drops = None if drops is None or drops0 is None else drops - drops0
        await asyncio.to_thread(proc.stop)
    finally:
        stop.set()
        with contextlib.suppress(BaseException):
            await asyncio.wait_for(runner, 15.0)
        proc.kill()
        probe.close()
    span = w1 - w0
    return RunResult(
        variant=variant, vehicles=n, warmup_s=warmup_s, verified=verified, window_s=span,
        fleet_sent_per_s=(sent1 - sent0) / span, uploads=uploads,
        bytes_per_s=(b1 - b0) / span, messages_per_s=(m1 - m0) / span,
        bytes_by_type_per_s={k: v / span for k, v in probe.bytes_by_type.items()},
        count_by_type_per_s={k: v / span for k, v in probe.count_by_type.items()},
        interval_commands=probe.interval_commands,
        interval_commands_window=probe.interval_commands_window,
        daemon_cpu=(c1 - c0) / span, kernel_drops=drops, decisions=decisions, samples=samples,
        rate_events=probe.rate_events, levels=dict(levels), task_enu_m=task_enu)


# --------------------------------------------------------------------------- quality

@dataclasses.dataclass(slots=True, kw_only=True)
class Quality:
    true_cost: float
    true_optimum: float
    expected_cost: float
    daemon_regret: float | None
    fresh_true_cost: float  # a fresh expected-cost decision from the same inputs, at the truth


_FRESH = PolicyConfig(confidence=ConfidenceParams(samples=0))


def _true_costs(sysids: Sequence[int], task_ids: Sequence[str], fleet: Fleet,
                task_enu: dict[str, tuple[float, float]]) -> np.ndarray:
    v = np.array([fleet.truth_enu_m[s] for s in sysids])
    t = np.array([task_enu[j] for j in task_ids])
    return np.asarray(np.linalg.norm(v[:, None, :] - t[None, :, :], axis=2))


def decision_quality(d: DecisionRecord, fleet: Fleet, task_enu: dict[str, tuple[float, float]],
                     z: np.ndarray) -> Quality:
    """``d``'s plan at the true positions against the best assignment there, and its expected
    cost over the fixed standard-normal draws ``z`` (DRAWS, 2)."""
    task_ids = [j for j in task_enu if j not in d.blocked]
    col = {j: c for c, j in enumerate(task_ids)}
    cost = _true_costs(d.sysids, task_ids, fleet, task_enu)
    planned = [(i, col[d.plan[s]]) for i, s in enumerate(d.sysids) if d.plan.get(s) in col]
    true_cost = float(sum(cost[i, c] for i, c in planned))
    # The best assignment of the same vehicles (those the plan gives a task) to the open tasks.
    sub = cost[[i for i, _ in planned]]
    rows, cols = linear_sum_assignment(sub)
    optimum = float(sub[rows, cols].sum())
    expected = 0.0
    for i, c in planned:
        chol = np.linalg.cholesky(d.covs_enu_m2[i] + 1e-12 * np.eye(2))
        draws = d.means_enu_m[i] + z @ chol.T
        expected += float(np.linalg.norm(draws - np.array(task_enu[task_ids[c]]), axis=1).mean())
    # What the same telemetry decides afresh (no dwell, no hysteresis): the information's worth.
    rows_planned = [i for i, _ in planned]
    fresh = solve(Problem.build(
        [Vehicle(id=str(i), position_m=d.means_enu_m[i], covariance_m2=d.covs_enu_m2[i])
         for i in rows_planned],
        [Task(id=j, position_m=np.array(task_enu[j])) for j in task_ids]), "expected",
        config=_FRESH)
    fresh_cost = float(sum(sub[k, c] for k, c in enumerate(fresh.task_of_vehicle) if c >= 0))
    return Quality(true_cost=true_cost, true_optimum=optimum, expected_cost=expected,
                   daemon_regret=d.daemon_regret, fresh_true_cost=fresh_cost)


# --------------------------------------------------------------------------- printing

def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def print_results(results: Sequence[RunResult], fleet: Fleet) -> None:
    z = np.random.default_rng(12345).standard_normal((DRAWS, 2))
    quality = {id(r): [decision_quality(d, fleet, r.task_enu_m, z) for d in r.decisions]
               for r in results}
    print()
    print("link (daemon side, over the window) and the window's decisions; true regret = the "
          "plan's cost at the true positions - the best assignment's there (m)")
    print(f"{'variant':>7} {'sent msg/s':>10} {'bytes/s':>8} {'msgs/s':>7} {'B/s/veh':>7} "
          f"{'SET_MSG_INT':>11} {'changes':>7} {'uploads':>7} {'decisions':>9} "
          f"{'true cost':>9} {'true regret':>11} {'fresh regret':>12} {'E[cost]':>8} "
          f"{'daemon E[regret]':>16} {'CPU':>4} {'drops':>5}")
    for r in results:
        q = quality[id(r)]
        regrets = [x.daemon_regret for x in q if x.daemon_regret is not None]
        drops = "-" if r.kernel_drops is None else str(r.kernel_drops)
        print(f"{r.variant:>7} {r.fleet_sent_per_s:>10.0f} {r.bytes_per_s:>8.0f} "
              f"{r.messages_per_s:>7.0f} {r.bytes_per_s / r.vehicles:>7.0f} "
              f"{f'{r.interval_commands_window}/{r.interval_commands}':>11} "
              f"{len(r.rate_events):>7} {r.uploads:>7} {len(r.decisions):>9} "
              f"{_mean([x.true_cost for x in q]):>9.1f} "
              f"{_mean([x.true_cost - x.true_optimum for x in q]):>11.2f} "
              f"{_mean([x.fresh_true_cost - x.true_optimum for x in q]):>12.2f} "
              f"{_mean([x.expected_cost for x in q]):>8.1f} {_mean(regrets):>16.2f} "
              f"{100 * r.daemon_cpu:>3.0f}% {drops:>5}")
    print("(sent msg/s: what the fleet sent, by its own counters; bytes/s, msgs/s: what the "
          "daemon's link received; drops: the kernel's, on the daemon's socket, in the window. "
          "Means over the window's decisions. SET_MSG_INT: SET_MESSAGE_INTERVAL commands sent in "
          "the window / in the whole run; changes: telemetry_rates events in the window; "
          "uploads: started in the window; fresh "
          "regret: the true regret of an expected-cost decision made afresh from the same "
          "telemetry, without the daemon's dwell and hysteresis; daemon E[regret]: its own "
          "figure, of the vehicles free to move)")
    for r in results:
        reasons = Counter(d.reason.split(":")[0] for d in r.decisions)
        print(f"{r.variant}: decisions by reason {dict(reasons.most_common())}")
    base = results[0]
    for r in results[1:]:
        diffs, dcost = [], []
        for a, b in zip(base.samples, r.samples, strict=False):
            common = set(a) & set(b)
            if not common:
                continue
            diffs.append(sum(a[s] != b[s] for s in common) / len(common))
            ca = sum(float(np.hypot(*np.subtract(fleet.truth_enu_m[s], base.task_enu_m[a[s]])))
                     for s in common)
            cb = sum(float(np.hypot(*np.subtract(fleet.truth_enu_m[s], r.task_enu_m[b[s]])))
                     for s in common)
            dcost.append(cb - ca)
        print(f"plans every {SAMPLE_EVERY_S:g} s, {r.variant} vs {base.variant}: "
              f"{len(diffs)} instants, vehicles with another task {100 * _mean(diffs):.1f} % "
              f"(max {100 * max(diffs, default=math.nan):.1f} %), true cost "
              f"{r.variant} - {base.variant} {_mean(dcost):+.1f} m (mean)")
    print()
    types = sorted({k for r in results for k in r.bytes_by_type_per_s},
                   key=lambda k: -max(r.bytes_by_type_per_s.get(k, 0.0) for r in results))
    print("per message type, over the window: messages/s and bytes/s received")
    print(f"{'message':<24}" + "".join(f" {r.variant + ' msg/s':>12} {r.variant + ' B/s':>10}"
                                        for r in results))
    for k in types:
        print(f"{k:<24}" + "".join(f" {r.count_by_type_per_s.get(k, 0.0):>12.1f} "
                                   f"{r.bytes_by_type_per_s.get(k, 0.0):>10.0f}" for r in results))
    for r in results:
        if r.levels:
            why = Counter(e.get("level", "?") for e in r.rate_events)
            print(f"{r.variant}: levels at the end of the window {dict(sorted(r.levels.items()))}; "
                  f"changes in the window by new level {dict(sorted(why.items()))}")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=None,
                   help="default 60 (--quick: 30); see the module docstring for 200")
    p.add_argument("--window-s", type=float, default=None, help="default 120 (--quick: 40)")
    p.add_argument("--window-start-s", type=float, default=90.0,
                   help="the window starts at this fleet time at the earliest")
    p.add_argument("--variants", default="off,on",
                   help="comma-separated: off (configured rates) or on ([telemetry.adaptive])")
    p.add_argument("--ardupilot-share", type=float, default=0.25)
    p.add_argument("--firmware-boot", type=float, default=0.2,
                   help="share of vehicles that boot as their firmware does, staggered")
    p.add_argument("--stagger-s", type=float, default=40.0,
                   help="their boots start up to this late")
    p.add_argument("--outages", type=float, default=0.1, help="share of vehicles losing GPS")
    p.add_argument("--rates", default="",
                   help="the daemon's [telemetry.message_rates_hz] beside its defaults, in both "
                        "variants (NAME=HZ,..., e.g. ODOMETRY=2; default: its defaults)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-timeout-s", type=float, default=240.0)
    p.add_argument("--quick", action="store_true", help="30 vehicles, a 40 s window")
    p.add_argument("--verbose", action="store_true", help="the warm-up's progress every 10 s")
    p.add_argument("--keep-logs", type=Path, default=None, metavar="DIR",
                   help="keep each variant's MCAP log in DIR/VARIANT-K (e.g. for "
                        "benchmarks/ingest_cpu.py); default: a temporary directory")
    args = p.parse_args(argv)
    n = args.vehicles or (30 if args.quick else 60)
    window_s = args.window_s or (40.0 if args.quick else 120.0)
    if not 1 <= n <= 250:
        p.error("--vehicles: 1..250 (8-bit system ids, ours is 246)")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    if not variants or any(v not in ("off", "on") for v in variants):
        p.error("--variants: off and/or on, comma-separated")
    try:
        rates = {k.strip(): float(v) for k, v in (x.split("=") for x in args.rates.split(",")
                                                  if x.strip())}
    except ValueError:
        p.error("--rates: NAME=HZ,...")
    port = free_udp_port()
    fleet = make_fleet(n, port, args.seed, args.ardupilot_share, args.firmware_boot,
                       args.stagger_s, args.outages, args.window_start_s, window_s)
    flavours = Counter(v.flavour.value for v in fleet.config.vehicles)
    sigmas = Counter(fleet.sigma_m.values())
    print(f"telemetry_rates: {n} vehicles {dict(flavours)}, converged 1-sigma "
          f"{ {k: sigmas[k] for k in sorted(sigmas)} } m, "
          f"{sum(v.boot is not None for v in fleet.config.vehicles)} booting as the firmware "
          f"does, staggered over {args.stagger_s:g} s, {len(fleet.outages)} GPS outages of "
          f"{OUTAGE_S:g} s in the "
          f"window; {n + 10} tasks; configured rates beside the defaults {rates}; window "
          f"{window_s:g} s from fleet time "
          f">= {args.window_start_s:g} s; variants {variants}; seed {args.seed}; "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}", flush=True)
    results = []
    for k, variant in enumerate(variants):
        with contextlib.ExitStack() as stack:
            if args.keep_logs is None:
                log_dir = Path(stack.enter_context(
                    tempfile.TemporaryDirectory(prefix="telemetry_rates_")))
            else:
                log_dir = args.keep_logs / f"{variant}-{k}"
            t = time.monotonic()
            r = asyncio.run(run_variant(variant, fleet, port, n + 10, args.seed,
                                        args.window_start_s, window_s, log_dir,
                                        args.warmup_timeout_s, rates, args.verbose))
        results.append(r)
        print(f"{variant}: every vehicle planned after {r.warmup_s:.0f} s, {r.verified} uploads "
              f"verified at the window's start; {len(r.decisions)} decisions in the window; fleet "
              f"sent {r.fleet_sent_per_s:.0f} messages/s; run {time.monotonic() - t:.0f} s; load "
              f"{os.getloadavg()[0]:.2f}", flush=True)
    print_results(results, fleet)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
