"""sitl-mock: run a fleet of emulated MAVLink vehicles until SIGINT/SIGTERM.

    sitl-mock --vehicles N [--base-port 14540] [--flavour ardupilot|px4] [--seed S]
              [--speedup X] [--home LAT,LON,ALT] [--router-port P] [--boot-time-s T]
              [--boot short|firmware] [--estimator fixed|firmware]
    sitl-mock --scenario config/sitl-paper-scenario-2.toml [--base-port ...] [...]

Vehicle k (system id k) sends to UDP 127.0.0.1:(base_port + k - 1) and answers whoever talks to it
there; a GCS listens with ``udpin:127.0.0.1:PORT``. It prints where each vehicle is reachable, runs
until SIGINT or SIGTERM, then exits 0. Bad options or scenario: exit 2 with one line on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
from types import FrameType
from typing import Any

from .config import (
    BOOT_PRESETS,
    DEFAULT_HOME,
    ESTIMATOR_PRESETS,
    MockFleetConfig,
    boot_from_name,
    default_fleet,
    estimator_from_name,
    load_scenario,
)
from .constants import Flavour
from .errors import SitlMockError
from .fleet import Fleet
from .geo import GeoPosition


def _home(text: str) -> GeoPosition:
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--home wants LAT,LON[,ALT], got {text!r}")
    try:
        values = [float(p) for p in parts]
        return GeoPosition(lat_deg=values[0], lon_deg=values[1],
                           alt_msl_m=values[2] if len(values) == 3 else 0.0)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--home {text!r}: {exc}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-mock", description=(__doc__ or "").split("\n\n")[0].removeprefix("sitl-mock: "))
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--vehicles", type=int, metavar="N", help="number of vehicles (1..255)")
    src.add_argument("--scenario", metavar="FILE", help="scenario TOML (see config/sitl-*.toml)")
    p.add_argument("--base-port", type=int, help="port of vehicle 1 (default 14540)")
    p.add_argument("--router-port", type=int,
                   help="put the whole fleet behind this one port, routed by target_system")
    p.add_argument("--flavour", choices=[f.value for f in Flavour],
                   help="autopilot flavour of every vehicle (default px4)")
    p.add_argument("--seed", type=int, help="seed of noise and faults (default 0)")
    p.add_argument("--speedup", type=float, help="simulated seconds per wall second (default 1)")
    p.add_argument("--home", type=_home, help="LAT,LON,ALT of home (default PX4 SITL's Zurich)")
    p.add_argument("--boot-time-s", type=float,
                   help="short boot: every boot milestone this many seconds after start (default 2)")
    p.add_argument("--boot", choices=BOOT_PRESETS,
                   help="boot milestones: 'short' (default, fast) or 'firmware' (~30-37 s, as the "
                        "real SITL binaries; implies --estimator firmware)")
    p.add_argument("--estimator", choices=ESTIMATOR_PRESETS,
                   help="reported uncertainty over time: 'fixed' (default: the configured "
                        "covariance) or 'firmware' (as the SITL binaries report it at boot, "
                        "after resets and in GPS outages)")
    return p


def _estimator_name(args: argparse.Namespace) -> str | None:
    """--estimator, else 'firmware' if --boot firmware (the firmware boots so), else None."""
    if args.estimator is not None:
        return str(args.estimator)
    return "firmware" if args.boot == "firmware" else None


def build_config(args: argparse.Namespace) -> MockFleetConfig:
    """The fleet the options describe (scenario or ``--vehicles``, then overrides)."""
    if args.scenario is not None:
        cfg = load_scenario(args.scenario)
        overrides: dict[str, object] = {}
        if args.base_port is not None:
            overrides["base_port"] = args.base_port
        if args.router_port is not None:
            overrides["router_port"] = args.router_port
        if args.seed is not None:
            overrides["seed"] = args.seed
        if args.speedup is not None:
            overrides["speedup"] = args.speedup
        if args.home is not None:
            overrides["home"] = args.home
        vehicles = cfg.vehicles
        if args.flavour is not None:
            vehicles = tuple(dataclasses.replace(v, flavour=Flavour(args.flavour)) for v in vehicles)
        if args.boot_time_s is not None:
            vehicles = tuple(dataclasses.replace(v, boot_time_s=args.boot_time_s) for v in vehicles)
        if args.boot is not None:
            vehicles = tuple(dataclasses.replace(v, boot=boot_from_name(args.boot, v.flavour))
                             for v in vehicles)
        if (name := _estimator_name(args)) is not None:
            vehicles = tuple(dataclasses.replace(v, estimator=estimator_from_name(name, v.flavour))
                             for v in vehicles)
        return dataclasses.replace(cfg, vehicles=vehicles, **overrides)  # type: ignore[arg-type]
    extra: dict[str, Any] = {} if args.boot_time_s is None else {"boot_time_s": args.boot_time_s}
    flavour = Flavour(args.flavour) if args.flavour else Flavour.PX4
    if args.boot is not None:
        extra["boot"] = boot_from_name(args.boot, flavour)
    if (name := _estimator_name(args)) is not None:
        extra["estimator"] = estimator_from_name(name, flavour)
    return default_fleet(
        args.vehicles,
        flavour=flavour,
        home=args.home or DEFAULT_HOME,
        base_port=args.base_port if args.base_port is not None else 14540,
        router_port=args.router_port,
        speedup=args.speedup if args.speedup is not None else 1.0,
        seed=args.seed if args.seed is not None else 0,
        **extra,
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = build_config(args)
        fleet = Fleet.start(cfg)
    except (SitlMockError, OSError) as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for sysid, flavour, host, port in fleet.endpoints():
            print(f"vehicle {sysid} ({flavour.value}): udp {host}:{port}  "
                  f"(GCS: udpin:{host}:{port}, MAVSDK: udpin://{host}:{port})", flush=True)
        print(f"sitl-mock: {len(fleet)} vehicle(s) running, speedup {cfg.speedup}, "
              f"seed {cfg.seed}; Ctrl-C to stop", flush=True)
        while not stop.wait(0.5):
            if not fleet.running:
                break
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        stop_error: SitlMockError | None = None
        try:
            fleet.stop()
        except SitlMockError as exc:
            stop_error = exc
    if stop_error is not None:
        print(f"sitl-mock: {stop_error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
