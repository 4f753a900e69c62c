"""Churn (issue 23): how often the daemon turns a flying vehicle round, and what that costs.

On PX4 SITL (4 vehicles, 3 tasks, one spare) the first decision came as vehicle 4's first
position appeared with its estimator's initial σ (~158 m): the plan gave it nothing; once it had
converged (σ 0.2 m) the next decision moved every flying vehicle onto another task. This runs
that story and its neighbours end to end, the way tests/integration runs a daemon: the daemon in
this process against a seeded sitl_mock fleet over loopback UDP whose estimators converge and
degrade as the firmware's do (``sitl_mock.uncertainty``), once per policy, and measures each run.

Scenarios, 4 vehicles and 3 tasks in the issue's layout (``VEHICLES_ENU``, ``TASKS_ENU``:
converged, vehicle 4 is the best for task 1, and giving it task 1 moves every other vehicle one
task along), jittered and turned per seed:

* ``late-px4`` (the issue's): PX4 firmware boots (GPS fused at 35 s); vehicle 4 powers on 0-3 s
  late (silent, its milestones later), so that when the others have their positions its σ is
  still growing (~150-170 m per axis when GPS is fused, then 0.9 m, 0.2 m within ~5 s), and its
  first position falls within the first decision's wait (and completes the fleet).
* ``outage-px4``: PX4 vehicles, short boots (GPS fused at power-on: 0.9 m, 0.2 m within 5 s);
  vehicle 4 has no GPS for its first 8-14 s (it dead-reckons: σ 14-33 m per axis when the GPS
  is back, then reset onto it): the first decision is made without it, and it comes in while
  the others fly.
* ``late-ardupilot``: ``late-px4`` with ArduCopter's boot (position at 10 s, armable only at
  42 s; no estimator covariance sent: σ is the receiver's 0.3 m throughout), vehicle 4 3-8 s
  late.
* ``steady``: the control: short boots, fixed covariances, every vehicle there from the start:
  nothing converges.

Time. The mock runs ``--speedup`` (k, 4) times faster than wall time. Its boot and estimator
timelines are in wall seconds, so they are compressed by k here (every milestone and delay
divided by k, each growth law's rate scaled so that σ at a simulated time is the firmware's); so
are the daemon's allocation clocks (replan period, dwell, the first decision's wait, staleness,
the pauses before another upload or start attempt, the release's waits), and the telemetry both
sides stream is k times faster, so that per simulated second the daemon hears what it would from
the firmware (a HEARTBEAT-confirmed start takes simulated, not wall, seconds). The wire's own
timeouts stay in wall seconds, as the mock keeps them. Batteries decide nothing (they learn per
wall second; no flight here comes near a reserve). "Today" is the daemon as the issue ran it
(tests/sitl/fleet.py: replan every 5 s, dwell 5 s, 5 % improvement; the rest the defaults).
Times below are simulated seconds from power-on. At k = 4 the daemon keeps up (the loop's lag,
per run, mostly under 30 ms wall) and the figures are k = 2's; from k = 8 on, on 2 shared CPUs,
uploads and starts fall behind and runs stall.

Per run, from the daemon's MCAP log (``read_stream``: ``/alloc/decision``, ``/alloc/input``,
``/mission/upload``, ``/daemon/events``) and the fleet's truth (every vehicle sampled at 20 Hz
wall):

* ``retasked``: in-flight re-taskings: an upload of a mission for task B to a vehicle that is
  airborne (truth: > 1 m above home) and holds the mission of task A ≠ B (its last accepted
  upload), not yet reached;
* ``stopped``: a release (hold) of a vehicle airborne on the mission of a task not yet reached;
* ``abandoned m``: metres flown (horizontally, truth) toward a task (the waypoint its mission
  flies it to) that the vehicle then did not reach: it turned away or was stopped;
* ``flown m``: every vehicle's horizontal path, power-on to the last task done;
* ``done s``: power-on to every task done;
* ``regret m``: the mean over the uploads of the expected regret (``expected_regret``) of the
  decision whose plan each carried (the last that gave the vehicle that task): what committing
  was expected to cost over allocating with the true positions;
* ``uploads``: missions uploaded (with a task; clears not counted);
* ``σ max m``, the cause: the largest horizontal σ (per axis) of a vehicle in a decision.

Vehicle 4's σ when first decided. Its first GLOBAL_POSITION_INT completes the fleet and the
daemon decides on it at once, with the latest ODOMETRY: if that is the one from before GPS was
fused, the decision sees σ ~150 m (the issue); if the first fused one came in first, 0.8 m.
PX4 runs each stream on its own schedule, so either order happens; the mock sends both in one
instant (GLOBAL_POSITION_INT first), and the order the daemon reads them in is then a race of
its event loop and the machine's load (on this machine, one run in six went the issue's way).
``late-px4`` and ``outage-px4`` relay vehicle 4's ODOMETRY 30-90 % of its period behind
(:class:`OdometryLag`, ``--no-odometry-lag`` to leave the mock's order): the issue's order,
every run. Each run says what σ vehicle 4 had when first decided.

Policies: ``today`` (the daemon as it is) and ``commit`` (the commit-or-wait rule:
``DaemonSettings.commit = CommitPolicy(enabled=True)``, when
``gcs_alloc.supervisor.policy.CommitPolicy`` exists; otherwise one line says so and only
``today`` runs). One markdown table per scenario (policy × metric: the mean over its seeds and
the worst), one pooled over every scenario, and a line per run before them.

    python benchmarks/churn.py                      # 4 scenarios × 3 seeds (~2.5 min a policy)
    python benchmarks/churn.py --quick              # late-px4 and steady, 1 seed (~30 s a policy)
    python benchmarks/churn.py --policy today --scenario late-px4 --seeds 10
    python benchmarks/churn.py --speedup 2          # the same at another k (twice as long)
    python benchmarks/churn.py --no-odometry-lag    # the mock's own stream order (a race)

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import itertools
import math
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.mission.planner import MissionTemplate
from gcs_alloc.mission.start import StartConfig
from gcs_alloc.supervisor import policy as policies
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import (
    DEFAULT_MESSAGE_RATES_HZ,
    EnergyPolicy,
    ReleasePolicy,
    StartPolicy,
    StartupPolicy,
    StreamPolicy,
    UploadPolicy,
)
from gcs_alloc.telemetry.propagate import PropagationConfig
from sitl_mock import (
    EstimatorProfile,
    Flavour,
    Fleet,
    GpsOutage,
    LinkFaults,
    MockFleetConfig,
    SilenceWindow,
    VehicleConfig,
    VehicleFaults,
)
from sitl_mock.config import BootProfile
from sitl_mock.uncertainty import SITL_SIGMA_ENU_M, Convergence, Growth

#: Simulated seconds per wall second (see the module docstring).
SPEEDUP = 4.0
#: Above home, m: airborne (truth).
AIRBORNE_M = 1.0
#: Task waypoints' altitude above home, m, and their acceptance radius.
TASK_ALT_M = 10.0
ACCEPTANCE_M = 2.0
#: Truth sampling period, wall s.
SAMPLE_S = 0.05
#: A run that has not done every task after this many simulated seconds is cut.
TIMEOUT_SIM_S = 400.0

METRICS = (
    ("retasked", "retasked", "{:.2f}"),
    ("stopped", "stopped", "{:.2f}"),
    ("abandoned_m", "abandoned m", "{:.1f}"),
    ("flown_m", "flown m", "{:.0f}"),
    ("done_s", "done s", "{:.1f}"),
    ("regret_m", "regret m", "{:.2f}"),
    ("uploads", "uploads", "{:.2f}"),
    ("sigma_max_m", "σ max m", "{:.3g}"),
)


# --- time compression ---------------------------------------------------------------------------

def compressed_boot(boot: BootProfile, k: float, late_s: float = 0.0) -> BootProfile:
    """``boot`` in simulated seconds at speedup ``k`` (the mock's milestones are wall
    seconds), every milestone ``late_s`` (simulated) later."""
    return BootProfile(**{f.name: (getattr(boot, f.name) + late_s) / k for f in fields(boot)})


def compressed_estimator(p: EstimatorProfile, k: float) -> EstimatorProfile:
    """``p`` in simulated seconds at speedup ``k``: σ at wall time t/k is the firmware's at t.
    ``Growth`` d0 + r·t^e becomes r·k^e; ``Convergence`` (1 + t/τ)^-e becomes τ/k; delays /k."""
    def grow(g: Growth | None) -> Growth | None:
        return None if g is None else Growth(rate_m=g.rate_m * k ** g.exponent,
                                             exponent=g.exponent)

    def conv(c: Convergence) -> Convergence:
        return replace(c, time_constant_s=c.time_constant_s / k)

    return replace(
        p, boot_h=grow(p.boot_h), boot_v=None if p.boot_v is None else conv(p.boot_v),
        aided_h=conv(p.aided_h), aided_v=conv(p.aided_v),
        dead_reckoning_h=grow(p.dead_reckoning_h),
        dead_reckoning_v=None if p.dead_reckoning_v is None else conv(p.dead_reckoning_v),
        refusion_delay_s=p.refusion_delay_s / k, reset_fusion_delay_s=p.reset_fusion_delay_s / k,
        position_timeout_s=None if p.position_timeout_s is None else p.position_timeout_s / k,
        aiding_timeout_s=p.aiding_timeout_s / k,
        hold_after_s=None if p.hold_after_s is None else p.hold_after_s / k)


# --- scenarios ----------------------------------------------------------------------------------

#: The issue's layout (ENU m): tasks in a row; vehicles 1-3 a row below, each nearest the next
#: task along; vehicle 4 by task 1. Without vehicle 4 the best plan is 1→T1, 2→T2, 3→T3; with
#: it, 4→T1, 1→T2, 2→T3 (3 spare), 40 % cheaper. Vehicle 4 at σ 150 m expects ~190 m to T1,
#: more than vehicle 1's 117 m: the plan gives it nothing.
TASKS_ENU = ((0.0, 100.0), (60.0, 100.0), (120.0, 100.0))
VEHICLES_ENU = ((60.0, 0.0), (120.0, 0.0), (180.0, 0.0), (0.0, 90.0))
LATE = 4


@dataclass(frozen=True, slots=True, kw_only=True)
class Layout:
    vehicles_enu_m: tuple[tuple[float, float], ...]
    tasks_enu_m: tuple[tuple[float, float], ...]


def layout(rng: np.random.Generator, jitter_m: float = 8.0) -> Layout:
    """The issue's layout, each point moved up to ``jitter_m`` and the whole turned about its
    centre by a random angle (distances, and so the story, kept)."""
    pts = np.array(VEHICLES_ENU + TASKS_ENU)
    pts = pts + rng.uniform(-jitter_m, jitter_m, pts.shape)
    centre = pts.mean(axis=0)
    a = rng.uniform(0.0, 2.0 * math.pi)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    pts = (pts - centre) @ rot.T
    n = len(VEHICLES_ENU)
    return Layout(vehicles_enu_m=tuple((float(e), float(n_)) for e, n_ in pts[:n]),
                  tasks_enu_m=tuple((float(e), float(n_)) for e, n_ in pts[n:]))


def _sigma_cov(flavour: Flavour) -> tuple[tuple[float, float, float], ...]:
    """The SITL binary's converged covariance (diagonal, ENU m²)."""
    e, n, u = SITL_SIGMA_ENU_M[flavour]
    return ((e * e, 0.0, 0.0), (0.0, n * n, 0.0), (0.0, 0.0, u * u))


def _vehicle(sysid: int, flavour: Flavour, at: tuple[float, float], **kw: Any) -> VehicleConfig:
    return VehicleConfig(system_id=sysid, flavour=flavour, start_enu_m=(at[0], at[1], 0.0),
                         cov_enu_m2=_sigma_cov(flavour), **kw)


def _late(flavour: Flavour, k: float, late_s: float) -> dict[str, Any]:
    """A vehicle powered on ``late_s`` (simulated) after the others: silent until then and its
    boot milestones that much later (its estimator dead-reckons from the fleet's start, so a
    PX4's σ when GPS is fused is a little larger than at an on-time boot: 146-166 m per axis
    for 0-3 s late, within the spread of the firmware's boots, 146-171 m)."""
    quiet = LinkFaults(silences=(SilenceWindow(start_s=0.0, end_s=late_s / k),))
    return {"boot": compressed_boot(BootProfile.firmware_like(flavour), k, late_s),
            "faults": VehicleFaults(uplink=quiet, downlink=quiet)}


#: A scenario's fleet: (the seed's generator, the speedup) -> (vehicles, layout, a note on the
#: seed's draw).
Builder = Callable[[np.random.Generator, float], tuple[tuple[VehicleConfig, ...], Layout, str]]


def fleet_late(flavour: Flavour, late_range_s: tuple[float, float]) -> Builder:
    """Firmware boots; vehicle 4 ``late_range_s`` (simulated, drawn per seed) late."""
    def build(rng: np.random.Generator, k: float
              ) -> tuple[tuple[VehicleConfig, ...], Layout, str]:
        lay = layout(rng)
        late_s = float(rng.uniform(*late_range_s))
        est = compressed_estimator(EstimatorProfile.firmware_like(flavour), k)
        boot = compressed_boot(BootProfile.firmware_like(flavour), k)
        vs = []
        for i, at in enumerate(lay.vehicles_enu_m, start=1):
            kw: dict[str, Any] = {"boot": boot, "estimator": est}
            if i == LATE:
                kw.update(_late(flavour, k, late_s))
            vs.append(_vehicle(i, flavour, at, **kw))
        return tuple(vs), lay, f"vehicle {LATE} {late_s:.1f} s late"
    return build


def fleet_outage(rng: np.random.Generator, k: float
                 ) -> tuple[tuple[VehicleConfig, ...], Layout, str]:
    """PX4 vehicles, short boots; vehicle 4 has no GPS for its first 8-14 s: its estimator
    dead-reckons from power-on (σ 14-33 m per axis when the GPS comes back, then reset onto it),
    the first decision is made without it, and it comes in while the others fly."""
    lay = layout(rng)
    length_s = float(rng.uniform(8.0, 14.0))
    est = compressed_estimator(EstimatorProfile.firmware_like(Flavour.PX4), k)
    vs = []
    for i, at in enumerate(lay.vehicles_enu_m, start=1):
        faults = VehicleFaults()
        if i == LATE:
            faults = VehicleFaults(gps_outages=(GpsOutage(start_s=0.0, end_s=length_s / k),))
        vs.append(_vehicle(i, Flavour.PX4, at, boot_time_s=1.0 / k, estimator=est,
                           faults=faults))
    return tuple(vs), lay, f"vehicle {LATE} without GPS for {length_s:.1f} s"


def fleet_steady(rng: np.random.Generator, k: float
                 ) -> tuple[tuple[VehicleConfig, ...], Layout, str]:
    """The control: PX4 vehicles, short boots, the SITL's converged σ throughout."""
    lay = layout(rng)
    return (tuple(_vehicle(i, Flavour.PX4, at, boot_time_s=1.0 / k)
                  for i, at in enumerate(lay.vehicles_enu_m, start=1)), lay, "")


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """A fleet builder and how many seeds a full run gives it."""

    name: str
    build: Builder
    seeds: int = 3
    #: Vehicle 4's ODOMETRY a seeded fraction of its period behind its GLOBAL_POSITION_INT, as
    #: PX4's streams may be (:class:`OdometryLag`).
    odometry_lag: bool = False


SCENARIOS = {s.name: s for s in (
    Scenario(name="late-px4", build=fleet_late(Flavour.PX4, (0.0, 3.0)), odometry_lag=True),
    Scenario(name="outage-px4", build=fleet_outage, odometry_lag=True),
    Scenario(name="late-ardupilot", build=fleet_late(Flavour.ARDUPILOT, (3.0, 8.0))),
    Scenario(name="steady", build=fleet_steady),
)}
QUICK = ("late-px4", "steady")


# --- the daemon ---------------------------------------------------------------------------------

def commit_policy() -> Any | None:
    """``CommitPolicy`` if the daemon has it yet (the lead adds it), else None."""
    return getattr(policies, "CommitPolicy", None)


def settings_for(cfg: MockFleetConfig, tasks: tuple[GeoTask, ...], log_dir: Path,
                 policy: str, ports: Mapping[int, int] | None = None) -> DaemonSettings:
    """Today's daemon as the issue ran it (tests/sitl/fleet.py), in simulated time (its clocks
    divided by the speedup, the telemetry it asks for multiplied by it); ``commit``: the same
    with the commit-or-wait rule on. Batteries decide nothing (their rates are learned per
    wall second; nothing here comes near a reserve). ``ports``: where the daemon listens for a
    vehicle, where not at the fleet's port for it (a relay between)."""
    k = cfg.speedup
    home = cfg.home
    rel = ReleasePolicy()
    ports = ports or {}
    settings = DaemonSettings(
        links=tuple(f"udpin:127.0.0.1:{ports.get(v.system_id, cfg.port_of(v.system_id))}"
                    for v in cfg.vehicles),
        tasks=tasks, log_dir=log_dir, origin=(home.lat_deg, home.lon_deg, home.alt_msl_m),
        fleet=frozenset(v.system_id for v in cfg.vehicles), tick_s=0.1 / k,
        engine=EngineConfig(replan_period_s=5.0 / k, min_dwell_s=5.0 / k, min_improvement=0.05,
                            acceptance_radius_m=ACCEPTANCE_M),
        template=MissionTemplate(takeoff_alt_rel_m=TASK_ALT_M, acceptance_radius_m=ACCEPTANCE_M),
        startup=StartupPolicy(max_wait_s=5.0 / k, settle_s=1.0 / k),
        propagation=PropagationConfig(staleness_timeout_s=5.0 / k),
        streams=StreamPolicy(
            message_rates_hz={m: hz * k for m, hz in DEFAULT_MESSAGE_RATES_HZ.items()},
            data_stream_rate_hz=round(StreamPolicy().data_stream_rate_hz * k),
            rerequest_s=3.0 / k),
        start=StartPolicy(auto=True, exchange=StartConfig(retry_s=2.0 / k)),
        uploads=UploadPolicy(retry_s=2.0 / k, refusal_hold_s=60.0 / k),
        release=ReleasePolicy(settle_s=rel.settle_s / k, keep_s=rel.keep_s / k,
                              silent_s=None if rel.silent_s is None else rel.silent_s / k),
        energy=EnergyPolicy(enabled=False),
        status_path=log_dir / "status.json")
    cls = commit_policy()
    if policy == "commit":
        assert cls is not None
        # The gate's horizons and waits in the daemon's (scaled) seconds; its forecaster runs
        # on the wall clock, so a speedup other than 1 misjudges when a fix comes (use 1).
        settings = replace(settings, commit=cls(
            enabled=True, max_wait_s=20.0 / k, horizons_s=tuple(h / k for h in (2.0, 5.0, 10.0,
                                                                               20.0)),
            wait_cost_s_per_s=0.2 * k))
    elif cls is not None:  # today: the daemon as it was before issue 23
        settings = replace(settings, commit=cls(enabled=False),
                           engine=replace(settings.engine, switch_cost=False))
    return settings


def scaled_rates(v: VehicleConfig, k: float) -> VehicleConfig:
    """``v`` streaming its flavour's default telemetry ``k`` times faster (per simulated
    second as the firmware does per second)."""
    return replace(v, rates_hz={m.name: hz * k for m, hz in v.default_rates_hz().items()})


def free_udp_base(count: int) -> int:
    """``count`` consecutive UDP ports free on 127.0.0.1, below the ephemeral range (the mock's
    own sockets bind port 0)."""
    rng = np.random.default_rng()
    for _ in range(200):
        base = int(rng.integers(10000, 30000 - count))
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


def geo_tasks(cfg: MockFleetConfig, enu: Sequence[tuple[float, float]]) -> tuple[GeoTask, ...]:
    frame = LocalFrame(lat_deg=cfg.home.lat_deg, lon_deg=cfg.home.lon_deg, alt_m=cfg.home.alt_msl_m)
    out = []
    for j, (e, n) in enumerate(enu, start=1):
        lat, lon, _ = frame.to_geodetic(np.array([e, n, 0.0]))
        out.append(GeoTask(id=f"T{j}", lat_deg=float(lat), lon_deg=float(lon),
                           alt_rel_m=TASK_ALT_M))
    return tuple(out)


# --- PX4's stream phases -------------------------------------------------------------------------

#: MAVLink 2 magic and ODOMETRY's message id.
_MAVLINK2 = 0xFD
_ODOMETRY = 331


class OdometryLag:
    """A loopback relay between one mock vehicle and the daemon that delivers the vehicle's
    ODOMETRY ``lag_s`` (wall) after it was sent, everything else at once, both ways.

    Why: PX4 runs each stream on its own schedule, so its ODOMETRY comes anywhere within a
    period of its GLOBAL_POSITION_INT; on the issue's SITL run the first GLOBAL_POSITION_INT
    after GPS fusion came before the first fused ODOMETRY, and the daemon, which decides as the
    last vehicle's first position comes in, paired it with the σ ~150 m of the one before. The
    mock sends every stream of a rate at one instant (GLOBAL_POSITION_INT first), and which of
    the two the daemon has read when it decides is then a race of its event loop (about one
    run in six here). A lag of a fraction of ODOMETRY's period is the issue's order, every run.
    """

    def __init__(self, daemon_port: int, lag_s: float) -> None:
        self.daemon = ("127.0.0.1", daemon_port)
        self.lag_s = lag_s
        self.vehicle: tuple[str, int] | None = None
        self.up: asyncio.DatagramTransport | None = None  # the vehicle's side
        self.down: asyncio.DatagramTransport | None = None  # the daemon's side

    @classmethod
    async def open(cls, vehicle_port: int, daemon_port: int, lag_s: float) -> OdometryLag:
        """Listen where the vehicle sends (``vehicle_port``), pass on to the daemon's
        ``udpin`` at ``daemon_port`` from a port of its own (where the daemon answers)."""
        loop = asyncio.get_running_loop()
        relay = cls(daemon_port, lag_s)
        relay.up, _ = await loop.create_datagram_endpoint(
            lambda: _Side(relay.from_vehicle), local_addr=("127.0.0.1", vehicle_port))
        relay.down, _ = await loop.create_datagram_endpoint(
            lambda: _Side(relay.from_daemon), local_addr=("127.0.0.1", 0))
        return relay

    def from_vehicle(self, data: bytes, addr: tuple[str, int]) -> None:
        self.vehicle = addr
        assert self.down is not None
        msgid = data[7] | data[8] << 8 | data[9] << 16 if len(data) > 9 else -1
        if data[:1] == bytes([_MAVLINK2]) and msgid == _ODOMETRY:
            asyncio.get_running_loop().call_later(self.lag_s, self._to_daemon, data)
        else:
            self._to_daemon(data)

    def _to_daemon(self, data: bytes) -> None:
        if self.down is not None and not self.down.is_closing():  # closed: the run is over
            self.down.sendto(data, self.daemon)

    def from_daemon(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.vehicle is not None and self.up is not None:
            self.up.sendto(data, self.vehicle)

    def close(self) -> None:
        for t in (self.up, self.down):
            if t is not None:
                t.close()


class _Side(asyncio.DatagramProtocol):
    def __init__(self, received: Callable[[bytes, tuple[str, int]], None]) -> None:
        self.received = received

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.received(data, (str(addr[0]), int(addr[1])))


# --- one run ------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Sample:
    """One vehicle's truth at one time: wall (monotonic) s, ENU m, up m above home, and the
    task its mission flies it to (None: none, or not a task)."""

    t_s: float
    e_m: float
    n_m: float
    alt_m: float
    target: str | None


@dataclass(frozen=True, slots=True, kw_only=True)
class Flight:
    """What one run left: the fleet's truth, the log's records, the clocks."""

    track: Mapping[int, Sequence[Sample]]
    records: Mapping[str, Sequence[Mapping[str, Any]]]
    done_at_s: Mapping[str, float]
    power_on_s: float
    speedup: float
    #: The event loop's lateness (the sampler's sleeps past their time), 95th percentile,
    #: wall ms: a daemon that keeps up answers within a tick.
    lag_p95_ms: float = 0.0


def _task_of(target: tuple[float, float, float] | None,
             tasks: Mapping[str, tuple[float, float]]) -> str | None:
    if target is None:
        return None
    for tid, (e, n) in tasks.items():
        if math.hypot(target[0] - e, target[1] - n) < 1.0:
            return tid
    return None


async def _fly(cfg: MockFleetConfig, daemon: Daemon, tasks_enu: Mapping[str, tuple[float, float]],
               timeout_s: float, relays: Mapping[int, tuple[int, float]]
               ) -> tuple[dict[int, list[Sample]], float, list[float]]:
    """Start the daemon, then (once it listens) the relays (vehicle -> (the daemon's port for
    it, ODOMETRY's lag s)), then power the fleet on; run until every task is done (or the
    timeout), sampling the fleet's truth. Returns the samples, the power-on and the loop's
    lateness at each sample (s)."""
    track: dict[int, list[Sample]] = {v.system_id: [] for v in cfg.vehicles}
    lags: list[float] = []
    opened: list[OdometryLag] = []
    power_on_s = math.nan
    stop = asyncio.Event()
    runner = asyncio.create_task(daemon.run(stop))
    try:
        while daemon.log_path is None and not runner.done():  # its links open: it listens
            await asyncio.sleep(0.01)
        for sysid, (port, lag_s) in relays.items():
            opened.append(await OdometryLag.open(cfg.port_of(sysid), port, lag_s))
        with Fleet.start(cfg) as fleet:
            power_on_s = time.monotonic()
            t_end = power_on_s + timeout_s
            while time.monotonic() < t_end and not runner.done():
                for h in fleet:
                    tr = h.truth()
                    track[h.system_id].append(Sample(
                        time.monotonic(), tr.enu_m[0], tr.enu_m[1], tr.alt_rel_m,
                        _task_of(tr.mission_target_enu_m, tasks_enu)))
                if len(daemon.engine.done_tasks) == len(tasks_enu):
                    break
                t_sleep = time.monotonic()
                await asyncio.sleep(SAMPLE_S)
                lags.append(time.monotonic() - t_sleep - SAMPLE_S)
    finally:
        stop.set()
        await asyncio.wait_for(runner, 10.0)
        for relay in opened:
            relay.close()
    return track, power_on_s, lags


def fly(scenario: Scenario, seed: int, policy: str, k: float, odometry_lag: bool = True
        ) -> tuple[Flight, str, dict[str, tuple[float, float]]]:
    """One run of ``scenario`` (``seed``) under ``policy`` at speedup ``k`` (``odometry_lag``
    False: no relay, whatever the scenario says)."""
    rng = np.random.default_rng([23, seed])
    vehicles, lay, note = scenario.build(rng, k)
    n = len(vehicles)
    base = free_udp_base(n + 1)  # one more: the daemon's side of vehicle 4's relay
    cfg = MockFleetConfig(vehicles=tuple(scaled_rates(v, k) for v in vehicles),
                          base_port=base, speedup=k, seed=seed)
    relays: dict[int, tuple[int, float]] = {}
    if scenario.odometry_lag and odometry_lag:
        # 30-90 % of ODOMETRY's period (5 Hz): behind GLOBAL_POSITION_INT, ahead of the next.
        lag_s = float(rng.uniform(0.3, 0.9)) * 0.2 / k
        relays[LATE] = (base + n, lag_s)
        note += f", ODOMETRY {lag_s * k * 1000:.0f} ms behind"
    tasks = geo_tasks(cfg, lay.tasks_enu_m)
    tasks_enu = {t.id: p for t, p in zip(tasks, lay.tasks_enu_m, strict=True)}
    with tempfile.TemporaryDirectory() as td:
        daemon = Daemon(settings_for(cfg, tasks, Path(td), policy,
                                     {s: port for s, (port, _) in relays.items()}))
        track, power_on_s, lags = asyncio.run(_fly(cfg, daemon, tasks_enu, TIMEOUT_SIM_S / k,
                                                   relays))
        assert daemon.log_path is not None
        messages, _ = read_stream(daemon.log_path, topics=(
            "/alloc/decision", "/alloc/input", "/mission/upload", "/daemon/events"))
    records: dict[str, list[Mapping[str, Any]]] = {}
    for m in messages:
        records.setdefault(m.topic, []).append(m.data)
    return Flight(track=track, records=records, done_at_s=daemon.engine.done_tasks,
                  power_on_s=power_on_s, speedup=k,
                  lag_p95_ms=1000.0 * float(np.percentile(lags, 95)) if lags else 0.0
                  ), note, tasks_enu


@dataclass(frozen=True, slots=True, kw_only=True)
class RunFigures:
    scenario: str
    policy: str
    seed: int
    note: str
    all_done: bool
    retasked: int
    stopped: int
    abandoned_m: float
    flown_m: float
    done_s: float
    regret_m: float
    uploads: int
    #: Why: the largest horizontal σ (per axis, m) of a vehicle in a decision; vehicle 4's in
    #: the first decision it was in (None: never in one), and when (simulated s).
    sigma_max_m: float = math.nan
    first_sigma4: tuple[float, float] | None = None
    decisions: int = 0
    #: Keeping up: the loop's lateness, 95th percentile, wall ms; the run's wall time.
    lag_p95_ms: float = 0.0
    wall_s: float = 0.0

    def value(self, name: str) -> float:
        return float(getattr(self, name))


def _before(track: Sequence[Sample], t_s: float) -> list[Sample]:
    return [s for s in track if s.t_s <= t_s]


def _turned_from(track: Sequence[Sample], missions: Sequence[tuple[float, str | None]],
                 t_s: float, tasks_enu: Mapping[str, tuple[float, float]],
                 new_task: str | None) -> str | None:
    """The task whose mission a vehicle flies at ``t_s`` (the last one it accepted:
    ``missions``, (end time, task or None for a clear)), if it is airborne, has not reached that
    task and it is not ``new_task``; else None."""
    past = _before(track, t_s)
    if not past or past[-1].alt_m <= AIRBORNE_M:
        return None
    held = [tid for end_s, tid in missions if end_s <= t_s]
    last = held[-1] if held else None
    if last is None or last == new_task:
        return None
    e, n = tasks_enu[last]
    if any(math.hypot(s.e_m - e, s.n_m - n) <= ACCEPTANCE_M + 1.0 for s in past):
        return None  # it got there: what comes next is a new task, not a turn
    return last


def _distances(flight: Flight, tasks_enu: Mapping[str, tuple[float, float]],
               end_s: float) -> tuple[float, float]:
    """(every vehicle's horizontal path, the part of it flown toward a task the vehicle then
    did not reach), m, up to ``end_s`` (wall)."""
    flown = abandoned = 0.0
    reach = ACCEPTANCE_M + 1.0
    for samples in flight.track.values():
        leg: str | None = None
        leg_m, reached = 0.0, False
        for a, b in itertools.pairwise(samples):
            if a.t_s > end_s:
                break
            step = math.hypot(b.e_m - a.e_m, b.n_m - a.n_m)
            flown += step
            if a.target is not None and a.target != leg:  # a new leg (None: a pause, bridged)
                if leg is not None and not reached:
                    abandoned += leg_m
                leg, leg_m, reached = a.target, 0.0, False
            if leg is not None and a.target == leg:
                leg_m += step
                e, n = tasks_enu[leg]
                reached = reached or math.hypot(b.e_m - e, b.n_m - n) <= reach
        if leg is not None and not reached:
            abandoned += leg_m
    return flown, abandoned


def measure(scenario: str, policy: str, seed: int, note: str, flight: Flight,
            tasks_enu: Mapping[str, tuple[float, float]]) -> RunFigures:
    """The figures of one run (see the module docstring)."""
    k, t0 = flight.speedup, flight.power_on_s
    decisions = list(flight.records.get("/alloc/decision", []))
    events = flight.records.get("/daemon/events", [])
    ended = flight.records.get("/mission/upload", [])
    uploads = [u for u in ended if u.get("task_id")]
    # What each vehicle holds: the task of every upload (or clear) it accepted, by end time.
    missions: dict[int, list[tuple[float, str | None]]] = {}
    for u in ended:
        if u["result"] in ("UploadSucceeded", "ClearSucceeded"):
            missions.setdefault(int(u["sysid"]), []).append((float(u["monotonic_s"]),
                                                             u.get("task_id")))
    retasked = 0
    regrets = []
    for u in uploads:
        sysid = int(u["sysid"])
        at_s = float(u["monotonic_s"]) - float(u["duration_s"])  # when it began
        if _turned_from(flight.track[sysid], missions.get(sysid, []), at_s, tasks_enu,
                        u["task_id"]) is not None:
            retasked += 1
        # The decision whose plan this upload carries: the last, by then, that gave it this
        # task (or, for a retry after a hold or a failure, that still did).
        before = [d for d in decisions if d["decision_monotonic_s"] <= at_s]
        gave = [d for d in before if (d["changes"].get(str(sysid)) or (None, None))[1]
                == u["task_id"]] or [d for d in before
                                     if d["assignment"].get(str(sysid)) == u["task_id"]]
        if gave and gave[-1].get("expected_regret") is not None:
            regrets.append(float(gave[-1]["expected_regret"]))
    stopped = sum(
        1 for e in events if e["kind"] == "release_started"
        and _turned_from(flight.track[int(e["details"]["sysid"])],
                         missions.get(int(e["details"]["sysid"]), []), float(e["monotonic_s"]),
                         tasks_enu, None) is not None)
    all_done = len(flight.done_at_s) == len(tasks_enu)
    end_s = max(flight.done_at_s.values()) if all_done else math.inf
    flown, abandoned = _distances(flight, tasks_enu, end_s)
    sigmas: list[float] = []
    first4: tuple[float, float] | None = None
    for rec in flight.records.get("/alloc/input", []):
        for v in rec["vehicles"]:
            c = v["covariance_m2"]
            sigma = math.sqrt((c[0][0] + c[1][1]) / 2.0)
            sigmas.append(sigma)
            if v.get("sysid") == LATE and first4 is None:
                first4 = ((float(rec["decision_monotonic_s"]) - t0) * k, sigma)
    return RunFigures(
        scenario=scenario, policy=policy, seed=seed, note=note, all_done=all_done,
        retasked=retasked, stopped=stopped, abandoned_m=abandoned, flown_m=flown,
        done_s=(end_s - t0) * k if all_done else math.nan,
        regret_m=float(np.mean(regrets)) if regrets else math.nan, uploads=len(uploads),
        sigma_max_m=max(sigmas, default=math.nan), first_sigma4=first4,
        decisions=len(decisions), lag_p95_ms=flight.lag_p95_ms)


def run_one(scenario: Scenario, seed: int, policy: str, k: float,
            odometry_lag: bool = True) -> RunFigures:
    wall0 = time.monotonic()
    flight, note, tasks_enu = fly(scenario, seed, policy, k, odometry_lag)
    return replace(measure(scenario.name, policy, seed, note, flight, tasks_enu),
                   wall_s=time.monotonic() - wall0)


# --- tables -------------------------------------------------------------------------------------

#: Vehicle 4 first decided above this σ (per axis): the issue's first decision.
STORY_SIGMA_M = 10.0


def _cells(runs: Sequence[RunFigures]) -> str:
    cells = []
    for name, _, fmt in METRICS:
        v = np.array([r.value(name) for r in runs])
        ok = v[np.isfinite(v)]
        if not len(ok):
            cells.append("-")
            continue
        # Worst: the largest (each is a cost, or the cause); a run that did not finish is
        # worse than any time.
        worst = "∞" if name == "done_s" and len(ok) < len(v) else fmt.format(ok.max())
        cells.append(f"{fmt.format(ok.mean())} / {worst}")
    return " | ".join(cells)


def table(title: str, runs: Sequence[RunFigures], policies_run: Sequence[str],
          split: bool = True) -> None:
    """One markdown table under the line ``title``: a row per policy (and, with ``split``, per
    kind of first decision of vehicle 4 when the runs had both)."""
    print(f"\n{title}")
    print("| policy | runs | all done | " + " | ".join(
        f"{label} mean / worst" for _, label, _ in METRICS) + " |")
    print("|---|---|---|" + "---|" * len(METRICS))
    for pol in policies_run:
        rs = [r for r in runs if r.policy == pol]
        if not rs:
            continue
        print(f"| {pol} | {len(rs)} | {sum(r.all_done for r in rs)} | {_cells(rs)} |")
        story = [r for r in rs if r.first_sigma4 is not None
                 and r.first_sigma4[1] > STORY_SIGMA_M]
        if split and story and len(story) < len(rs):
            rest = [r for r in rs if r not in story]
            for label, group in ((f"σ₄ > {STORY_SIGMA_M:g} m", story),
                                 (f"σ₄ ≤ {STORY_SIGMA_M:g} m", rest)):
                print(f"| {pol}, first {label} | {len(group)} | "
                      f"{sum(r.all_done for r in group)} | {_cells(group)} |")


def run_line(r: RunFigures) -> str:
    first = ("-" if r.first_sigma4 is None
             else f"{r.first_sigma4[1]:.3g} m at {r.first_sigma4[0]:.0f} s")
    return (f"| {r.scenario} | {r.policy} | {r.seed} | {r.note or '-'} | "
            f"{'yes' if r.all_done else 'NO'} | {r.retasked} | {r.stopped} | "
            f"{r.abandoned_m:.1f} | {r.flown_m:.0f} | {r.done_s:.1f} | {r.regret_m:.2f} | "
            f"{r.uploads} | {first} | {r.decisions} | {r.lag_p95_ms:.0f} | {r.wall_s:.0f} |")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"1 seed, scenarios {', '.join(QUICK)}")
    ap.add_argument("--policy", choices=("today", "commit", "both"), default="both")
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), action="append")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scenario (3; --quick 1)")
    ap.add_argument("--speedup", type=float, default=SPEEDUP)
    ap.add_argument("--no-odometry-lag", action="store_true",
                    help="no relay: the mock's own order of GLOBAL_POSITION_INT and ODOMETRY")
    args = ap.parse_args(argv)
    names = args.scenario or (list(QUICK) if args.quick else list(SCENARIOS))

    def seeds_of(name: str) -> int:
        if args.seeds is not None:
            return int(args.seeds)
        return 1 if args.quick else SCENARIOS[name].seeds

    wanted = ["today", "commit"] if args.policy == "both" else [args.policy]
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, check=False, cwd=Path(__file__).parent).stdout.strip()
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M")
    given = " ".join(sys.argv[1:] if argv is None else argv)
    print(f"benchmarks/churn.py{' ' + given if given else ''} "
          f"({stamp} UTC, commit {rev or '?'}; speedup {args.speedup:g})")
    if "commit" in wanted and commit_policy() is None:
        print("policy commit: not available (gcs_alloc.supervisor.policy has no CommitPolicy "
              "yet); running today only")
        wanted = [p for p in wanted if p != "commit"]
    if not wanted:
        return 0
    t_start = time.monotonic()
    runs: list[RunFigures] = []
    print("\nEvery run:")
    print("| scenario | policy | seed | setting | all done | retasked | stopped | "
          "abandoned m | flown m | done s | regret m | uploads | vehicle 4's σ when first "
          "decided | decisions | loop lag p95 ms | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        for seed in range(seeds_of(name)):
            for pol in wanted:
                r = run_one(SCENARIOS[name], seed, pol, args.speedup,
                            odometry_lag=not args.no_odometry_lag)
                runs.append(r)
                print(run_line(r), flush=True)
    for name in names:
        table(f"{name}, {seeds_of(name)} seed(s):", [r for r in runs if r.scenario == name],
              wanted)
    if len(names) > 1:
        table("pooled, every scenario:", runs, wanted, split=False)
    print(f"\n{len(runs)} runs in {time.monotonic() - t_start:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
