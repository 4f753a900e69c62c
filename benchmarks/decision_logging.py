"""What logging costs the daemon's loop: one decision's records, one round of vehicle positions.

A daemon shell (``gcs_alloc.daemon.runner.Daemon``, no links) with its real rotating MCAP writer
in a temporary directory; ``--vehicles`` vehicles and ``--tasks`` tasks fed as synthetic
telemetry (HEARTBEAT, GLOBAL_POSITION_INT, GPS_RAW_INT, SYS_STATUS) straight into its supervisor,
ticked until the first decision. Then, ``--repeat`` times each (perf_counter, median and 90th
percentile):

* ``decision``: ``FleetSupervisor._log_decision`` for that decision plus the shell carrying out
  the records it asked for (``Daemon._apply``: encode, write, the decision's flush), on the
  decision's path, and the live view's hand-over when ``--live``;
* ``pictures``: the decision's Foxglove pictures (``/plan`` GeoJSON, ``/scene``), which the
  shell draws once the loop has let the decision's jobs start (revisions that have them);
* ``locations``: one round of every vehicle's position logging (``_log_location`` per vehicle,
  then ``_apply``) — what each ``location_log_period_s`` costs.

``--live`` starts the live view (``[live]``) on a free loopback port, with no viewer connected:
the cost of offering each message to the server.

    python benchmarks/decision_logging.py --vehicles 20 --tasks 20

Prints figures; asserts nothing about time. Runs against any revision whose ``Daemon`` and
``FleetSupervisor`` have these methods (run it with ``PYTHONPATH`` at an older checkout to
compare).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc import __version__
from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.rotating import RotatingLogWriter
from gcs_alloc.mcaplog.writer import default_run_name
from gcs_alloc.supervisor.eligibility import vehicle_input
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StartupPolicy
from gcs_alloc.telemetry.state import VehicleKey

ORIGIN = (47.397742, 8.545594, 488.0)
FRAME = LocalFrame(lat_deg=ORIGIN[0], lon_deg=ORIGIN[1], alt_m=ORIGIN[2])
_RX = mavlink2.MAVLink(None)


def _wire(msg: Any, sysid: int) -> Any:
    [parsed] = _RX.parse_buffer(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)))
    return parsed


def _telemetry(sysid: int, enu_m: tuple[float, float, float], now_s: float) -> list[Any]:
    lat, lon, alt = FRAME.to_geodetic(enu_m)
    boot_ms = int((now_s + 60.0) * 1000)
    return [
        _wire(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (3 << 24),
            mavlink2.MAV_STATE_STANDBY, 3), sysid),
        _wire(mavlink2.MAVLink_gps_raw_int_message(
            boot_ms * 1000, 3, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 120, 200,
            0, 0, 10, h_acc=900 + 100 * sysid, v_acc=1500), sysid),
        _wire(mavlink2.MAVLink_global_position_int_message(
            boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round(enu_m[2] * 1000), 0, 0, 0, 65535), sysid),
        _wire(mavlink2.MAVLink_sys_status_message(
            0, 0, 0, 0, 12000, -1, 80, 0, 0, 0, 0, 0, 0), sysid),
    ]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _settings(vehicles: int, tasks: int, log_dir: Path, live: bool) -> DaemonSettings:
    geo = []
    for k in range(tasks):
        angle = 2 * math.pi * k / tasks
        lat, lon, _ = FRAME.to_geodetic((300 * math.cos(angle), 300 * math.sin(angle), 0.0))
        geo.append(GeoTask(id=f"T{k + 1}", name=f"task {k + 1}", lat_deg=lat, lon_deg=lon,
                           alt_rel_m=10.0, sigma_m=3.0))
    kw: dict[str, Any] = {}
    if live:
        from gcs_alloc.daemon.settings import LiveSettings

        kw["live"] = LiveSettings(enabled=True, port=_free_port())
    return DaemonSettings(
        links=(), tasks=tuple(geo), log_dir=log_dir, origin=ORIGIN,
        fleet=frozenset(range(1, vehicles + 1)),
        engine=EngineConfig(policy="expected", replan_period_s=5.0, min_dwell_s=0.0),
        startup=dataclasses.replace(StartupPolicy(), read_missions_first=False), **kw)


def _figures(name: str, samples_s: list[float]) -> str:
    ms = sorted(1e3 * s for s in samples_s)
    p90 = ms[min(len(ms) - 1, int(0.9 * len(ms)))]
    return f"{name:10s} median {statistics.median(ms):7.3f} ms   p90 {p90:7.3f} ms   (n={len(ms)})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--tasks", type=int, default=20)
    p.add_argument("--repeat", type=int, default=200)
    p.add_argument("--live", action="store_true", help="with the live view's server started")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        daemon = Daemon(_settings(args.vehicles, args.tasks, Path(tmp), args.live))
        sup = daemon.supervisor
        writer = RotatingLogWriter(Path(tmp), default_run_name(datetime.now(UTC)),
                                   software_version=__version__)
        writer.start(now_s=0.0)
        writer.register_all(topics.STATIC_TOPICS)
        daemon._writer = writer
        daemon._registered.update(t.name for t in topics.STATIC_TOPICS)
        if args.live:
            daemon._start_live()  # type: ignore[attr-defined]
        now = 0.0
        positions = {s: (40.0 * (s % 5) - 80.0, 40.0 * (s // 5) - 80.0, 10.0)
                     for s in range(1, args.vehicles + 1)}
        while sup.last_decision is None and now < 30.0:
            now += 0.5
            for sysid, enu in positions.items():
                for msg in _telemetry(sysid, enu, now):
                    sup.receive(msg, 0, now)
            sup.tick(now)
            sup.take_actions()  # uploads and the like: nobody answers them here
        out = sup.last_decision
        if out is None:
            print("no decision was made", file=sys.stderr)
            return 1
        print(f"{args.vehicles} vehicles, {args.tasks} tasks, policy "
              f"{sup.settings.engine.policy}; live view: {'on' if args.live else 'off'}")
        states = [sup.registry.state(VehicleKey(s, 1), now) for s in positions]
        inputs = [vehicle_input(st, now, sup.settings.propagation, {})
                  for st in states if st is not None]
        decision_s, location_s, pictures_s = [], [], []
        deferred = hasattr(daemon, "_write_plans")  # the plan's pictures wait for the jobs
        if deferred:
            daemon._schedule_plans = lambda: None  # type: ignore[method-assign]
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            sup._log_decision(out, inputs, now, sup.engine.plan)
            daemon._apply()
            decision_s.append(time.perf_counter() - t0)
            if deferred:
                t0 = time.perf_counter()
                daemon._write_plans()
                pictures_s.append(time.perf_counter() - t0)
            now += 1.0
            sup._location_logged_at.clear()
            t0 = time.perf_counter()
            for st in states:
                assert st is not None
                sup._log_location(st.key, st, now)
            daemon._apply()
            location_s.append(time.perf_counter() - t0)
        print(_figures("decision", decision_s))
        if pictures_s:
            print(_figures("pictures", pictures_s) + "  (after the jobs started)")
        print(_figures("locations", location_s))
        writer.finish(now_s=now)
        if args.live:
            daemon._stop_live()  # type: ignore[attr-defined]
    return 0


if __name__ == "__main__":
    sys.exit(main())
