"""`gcs-alloc run` against a mixed real fleet: ArduCopter, ArduPlane and Rover SITL in one
allocation (`make test-sitl`; skipped, saying what to build, without their binaries).

Each vehicle's kind comes from its HEARTBEAT; a pad only a copter may take, a ground task only the
rover may, the far task the plane's. Every task reached, every upload verified, each start with
its firmware's own GUIDED number and no refusal that is not transient; the plane circles on in AUTO
after its task. The PX4 fixed-wing and tailsitter of the issue are not here: their SIH models do
not fly in PX4 v1.15.2 (docs/vehicle-types-firmware.md).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fleet import HOME, DaemonProcess, Operator, Task, distance_m, kinds, offset, write_config
from vehicle_types_sitl import ArduPilotVehicleSitl, find_ardupilot_vehicle

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(900)]

#: kind, home east/north of HOME (m); instance k is system id k + 1
VEHICLES = [("copter", (0.0, 0.0)), ("plane", (30.0, 0.0)), ("rover", (-30.0, 0.0))]
TASKS = [
    (Task("PAD", -40.0, 60.0, 15.0), ["copter", "vtol"]),
    (Task("GROUND", -70.0, -40.0, 5.0), ["rover"]),
    (Task("FAR", 30.0, 600.0, 50.0), []),
]


def report(name: str, figures: dict[str, Any]) -> None:
    print(f"\nSITL FIGURES {name}: " + ", ".join(f"{k}={v}" for k, v in figures.items()))


def test_copter_plane_and_rover_each_fly_their_own_task(tmp_path: Path) -> None:
    for kind, _ in VEHICLES:
        if find_ardupilot_vehicle(kind) is None:
            pytest.skip(f"no Ardu{kind} SITL build: run SITL_VEHICLES='copter plane rover' "
                        "ARDUPILOT_SRC=... scripts/sitl/build-ardupilot.sh (make sitl-ardupilot)")
    instances = []
    for k, (kind, (east, north)) in enumerate(VEHICLES):
        lat, lon = offset(east, north)
        wd = tmp_path / f"{kind}-{k}"
        wd.mkdir()
        instances.append(ArduPilotVehicleSitl(kind, k, home=(lat, lon, HOME[2], 0.0),
                                              workdir=wd))
    try:
        for inst in instances:
            inst.start()
        t0 = time.monotonic()
        fleet = SimpleNamespace(links=[i.endpoint for i in instances], instances=instances)
        cfg = write_config(tmp_path / "daemon.toml", fleet, [],  # type: ignore[arg-type]
                           extra="[cost]\nturn_radius_m = 60.0")
        text = cfg.read_text().replace("takeoff_alt_rel_m = 10.0", "takeoff_alt_rel_m = 30.0")
        for task, types in TASKS:
            lat, lon = task.lat_lon
            text += (f'[[tasks]]\nid = "{task.id}"\nlat_deg = {lat:.9f}\nlon_deg = {lon:.9f}\n'
                     f"alt_rel_m = {task.alt_rel_m}\n"
                     f"vehicle_types = [{', '.join(repr(t) for t in types)}]\n".replace("'", '"'))
        cfg.write_text(text)
        with DaemonProcess(cfg) as daemon:
            st = daemon.wait_for("every task done", lambda s: sorted(s.get("tasks_done", []))
                                 == sorted(t.id for t, _ in TASKS), 420.0)
            elapsed = time.monotonic() - t0
            time.sleep(8.0)  # the plane circles on; the rover and the copter hold
            st = daemon.status()
            events = daemon.events()
            # The operator's own link, opened now: Rover's and Plane's defaults stream on it from
            # boot, and a link opened early would read its first positions from then.
            ops = [Operator(f"tcp:127.0.0.1:{5762 + 10 * k}", k + 1)
                   for k in range(len(instances))]
            positions = {k + 1: ops[k].position(10.0) for k in range(len(instances))}
            speeds = {}
            for k in range(len(instances)):
                msg = ops[k].recv(["GLOBAL_POSITION_INT"], 5.0)
                speeds[k + 1] = (None if msg is None
                                 else math.hypot(msg.vx, msg.vy) / 100.0)
        for op in ops:
            op.close()
    finally:
        for inst in instances:
            inst.stop()
    flown = {int(k): u["task"] for k, u in st["uploads"].items() if u.get("task")}
    assert flown == {1: "PAD", 2: "FAR", 3: "GROUND"}, flown
    assert st["vehicle_types"] == {"1": "copter", "2": "plane", "3": "rover"}, st["vehicle_types"]
    for sysid, up in st["uploads"].items():
        assert up["verified"] and up["differences"] == [], (sysid, up)
        assert up["start"] == "started", (sysid, up)
    assert not kinds(events, "upload_failed") and not kinds(events, "start_failed")
    started = {e["details"]["sysid"]: e["message"] for e in events
               if e["kind"] == "mission_started"}
    assert all("set mode GUIDED, arm, start mission" in m for m in started.values()), started
    by_task = {t.id: t for t, _ in TASKS}
    assert distance_m(positions[1], by_task["PAD"].lat_lon) < 5.0, positions
    assert distance_m(positions[3], by_task["GROUND"].lat_lon) < 5.0, positions
    # The plane passed its task and circles it (WP_LOITER_RAD-ish), at its cruise speed.
    plane_off = distance_m(positions[2], by_task["FAR"].lat_lon)
    assert 20.0 < plane_off < 200.0 and speeds[2] is not None and speeds[2] > 10.0, \
        (plane_off, speeds)
    assert st["modes"]["2"]["mode"] == "AUTO" and st["modes"]["2"]["armed"]
    refused = kinds(events, "start_refused")
    report("mixed ardupilot", {"start_to_all_reached_s": f"{elapsed:.0f}",
                               "uploads": st["stats"]["uploads_started"],
                               "upload_retries": st["stats"]["upload_retries"],
                               "start_refusals": len(refused),
                               "plane_from_task_m": f"{plane_off:.0f}",
                               "plane_speed_m_s": f"{speeds[2]:.1f}"})
