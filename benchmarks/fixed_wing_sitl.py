"""The fixed-wing cost on real ArduPlane SITL: the flight time a turning radius saves.

Two ArduPlane SITL aircraft (V4.8.0-dev, built by ``SITL_VEHICLES=plane
scripts/sitl/build-ardupilot.sh``) on the ground, both facing north, 300 m apart east-west and
300 m north-south; two tasks, one 150 m behind the first aircraft, one 600 m ahead of the
second. The straight line gives each aircraft the task nearest it (the one behind the first, a
turn round); the turning path (``[cost] turn_radius_m``) gives the first the task ahead and to
its right, the second the one to its left. Each variant is a fresh pair of SITL processes and a
fresh ``gcs-alloc run`` (the same config but for ``turn_radius_m``), and is timed from each
aircraft's mission start (the daemon's ``mission_started``) to its task reached
(``task_item_reached``, the aircraft's MISSION_ITEM_REACHED); the track flown is the length of
its GLOBAL_POSITION_INT positions in the log between the two.

    python benchmarks/fixed_wing_sitl.py              # straight, then turning: ~4 min
    python benchmarks/fixed_wing_sitl.py --radius 60 --repeats 2

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "sitl"))

import itertools

from fleet import HOME, DaemonProcess, Task, offset, write_config
from vehicle_types_sitl import ArduPilotVehicleSitl, find_ardupilot_vehicle

PLANES = [(0.0, 0.0), (300.0, -300.0)]  # east, north of HOME; both face north
TASKS = [Task("BEHIND", 0.0, -150.0, 50.0), Task("AHEAD", 300.0, 300.0, 50.0)]


def _stamp(e: dict[str, Any]) -> float:
    return float(e["monotonic_s"])


def run(radius_m: float, workdir: Path) -> dict[str, Any]:
    instances = []
    for k, (east, north) in enumerate(PLANES):
        lat, lon = offset(east, north)
        wd = workdir / f"plane-{k}"
        wd.mkdir(parents=True)
        instances.append(ArduPilotVehicleSitl("plane", k, home=(lat, lon, HOME[2], 0.0),
                                              workdir=wd))
    try:
        for inst in instances:
            inst.start()
        fleet = SimpleNamespace(links=[i.endpoint for i in instances], instances=instances)
        cfg = write_config(workdir / "daemon.toml", fleet, TASKS,  # type: ignore[arg-type]
                           extra=f"[cost]\nturn_radius_m = {radius_m}")
        cfg.write_text(cfg.read_text().replace("takeoff_alt_rel_m = 10.0",
                                               "takeoff_alt_rel_m = 50.0"))
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("every task done", lambda s: sorted(s.get("tasks_done", []))
                            == sorted(t.id for t in TASKS), 420.0)
            time.sleep(3.0)
            events = daemon.events()
            tracks = daemon.tracks(min_rel_alt_m=-1000.0)
    finally:
        for inst in instances:
            inst.stop()
    started = {e["details"]["sysid"]: (e["details"]["task_id"], _stamp(e))
               for e in events if e["kind"] == "mission_started"}
    reached: dict[int, float] = {}
    for e in events:
        if e["kind"] == "task_item_reached":
            sysid = int(e["message"].split()[1])
            reached.setdefault(sysid, _stamp(e))
    out: dict[str, Any] = {"radius_m": radius_m, "plan": {}, "flight_s": {}, "track_m": {}}
    for sysid, (task, t0) in sorted(started.items()):
        t1 = reached.get(sysid)
        out["plan"][sysid] = task
        out["flight_s"][sysid] = None if t1 is None else t1 - t0
        out["track_m"][sysid] = _track_m(tracks.get(sysid, []), t0, t1)
    return out


def _track_m(track: list[tuple[float, float, float]], t0: float, t1: float | None) -> float:
    pts = [(lat, lon) for t, lat, lon in track if t >= t0 and (t1 is None or t <= t1)]
    total = 0.0
    for (a, b), (c, d) in itertools.pairwise(pts):
        total += math.hypot((c - a) * 111_320.0, (d - b) * 111_320.0 * math.cos(math.radians(a)))
    return total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--radius", type=float, default=60.0, help="turn_radius_m of the turning run")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    if find_ardupilot_vehicle("plane") is None:
        print("no ArduPlane SITL build: SITL_VEHICLES=plane ARDUPILOT_SRC=... "
              "scripts/sitl/build-ardupilot.sh")
        return 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="fw-sitl-") as tmp:
        for rep in range(args.repeats):
            for radius in (0.0, args.radius):
                t = time.monotonic()
                res = run(radius, Path(tmp) / f"r{radius:g}-{rep}")
                res["wall_s"] = time.monotonic() - t
                rows.append(res)
                print(f"radius {radius:g} m: {res}", flush=True)
    print("\n| cost | plan (vehicle: task) | flight s (each) | sum s | makespan s | "
          "track m (each) | sum m |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        fl = [v for v in r["flight_s"].values() if v is not None]
        tr = list(r["track_m"].values())
        name = "straight" if r["radius_m"] == 0 else f"turning r={r['radius_m']:g} m"
        plan = ", ".join(f"{k}: {v}" for k, v in sorted(r["plan"].items()))
        print(f"| {name} | {plan} | {' / '.join(f'{v:.1f}' for v in fl)} | {sum(fl):.1f} | "
              f"{max(fl, default=float('nan')):.1f} | {' / '.join(f'{v:.0f}' for v in tr)} | "
              f"{sum(tr):.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
