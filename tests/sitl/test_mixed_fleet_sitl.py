"""`gcs-alloc run` against a mixed real fleet: ArduCopter, ArduPlane and Rover SITL in one
allocation (`make test-sitl`; skipped, saying what to build, without their binaries).

Each vehicle's kind comes from its HEARTBEAT; a pad only a copter may take, a ground task only the
rover may, the far task the plane's. Every task reached, every upload verified, each start with
its firmware's own GUIDED number and no refusal that is not transient; the plane circles on in AUTO
after its task. The second test adds a PX4 fixed-wing: PX4 v1.15.2's SIH airplane does not fly as
released, so it runs on the build patched with scripts/sitl/px4-sih-fw-fix.patch
(``PX4_SIH_FW_FIX=1 scripts/sitl/build-px4.sh``), and is skipped, saying so, without it. (The SIH
tailsitter does not climb even patched: docs/vehicle-types-firmware.md.) The third flies an
ArduPlane QuadPlane (``--model quadplane``, HEARTBEAT FIXED_WING: the daemon asks its Q_ENABLE)
beside an ArduCopter, an ArduPlane and a Rover: its pad reached, hovered on and landed on.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fleet import HOME, DaemonProcess, Operator, Task, distance_m, kinds, offset, write_config
from vehicle_types_sitl import (
    ArduPilotVehicleSitl,
    Px4SihSitl,
    find_ardupilot_vehicle,
    find_px4_fw_build,
)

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


def _need_ardupilot() -> None:
    for kind, _ in VEHICLES:
        if find_ardupilot_vehicle(kind) is None:
            pytest.skip(f"no Ardu{kind} SITL build: run SITL_VEHICLES='copter plane rover' "
                        "ARDUPILOT_SRC=... scripts/sitl/build-ardupilot.sh (make sitl-ardupilot)")


def _fly(tmp_path: Path, px4_plane: bool) -> dict[str, Any]:
    """Start the fleet (and a PX4 airplane, sysid 4, when ``px4_plane``), run the daemon until
    every task is done; the figures the tests check."""
    tasks = list(TASKS) + ([(Task("WEST", -500.0, 300.0, 50.0), [])] if px4_plane else [])
    instances: list[Any] = []
    for k, (kind, (east, north)) in enumerate(VEHICLES):
        lat, lon = offset(east, north)
        wd = tmp_path / f"{kind}-{k}"
        wd.mkdir()
        instances.append(ArduPilotVehicleSitl(kind, k, home=(lat, lon, HOME[2], 0.0),
                                              workdir=wd))
    if px4_plane:
        lat, lon = offset(0.0, -40.0)
        wd = tmp_path / "px4-airplane-3"
        wd.mkdir()
        instances.append(Px4SihSitl("airplane", 3, home=(lat, lon, HOME[2]), workdir=wd,
                                    sih_fw_fix=True, params={"SIM_BAT_DRAIN": 1200.0}))
    try:
        for inst in instances:
            inst.start()
        t0 = time.monotonic()
        fleet = SimpleNamespace(links=[i.endpoint for i in instances], instances=instances)
        cfg = write_config(tmp_path / "daemon.toml", fleet, [],  # type: ignore[arg-type]
                           # batteries off: a copter whose battery cannot take it to the far
                           # task another flies would be sent home, as it should; not this test
                           extra="[cost]\nturn_radius_m = 60.0\n[energy]\nenabled = false")
        text = cfg.read_text().replace("takeoff_alt_rel_m = 10.0", "takeoff_alt_rel_m = 30.0")
        for task, types in tasks:
            lat, lon = task.lat_lon
            text += (f'[[tasks]]\nid = "{task.id}"\nlat_deg = {lat:.9f}\nlon_deg = {lon:.9f}\n'
                     f"alt_rel_m = {task.alt_rel_m}\n"
                     f"vehicle_types = [{', '.join(repr(t) for t in types)}]\n".replace("'", '"'))
        cfg.write_text(text)
        with DaemonProcess(cfg) as daemon:
            st = daemon.wait_for("every task done", lambda s: sorted(s.get("tasks_done", []))
                                 == sorted(t.id for t, _ in tasks), 480.0)
            elapsed = time.monotonic() - t0
            time.sleep(8.0)  # the planes circle on; the rover and the copter hold
            st = daemon.status()
            events = daemon.events()
            # The operator's own link to the ArduPilot vehicles, opened now: Rover's and Plane's
            # defaults stream on it from boot, and a link opened early would read its first
            # positions from then.
            ops = [Operator(f"tcp:127.0.0.1:{5762 + 10 * k}", k + 1) for k in range(3)]
            positions = {k + 1: ops[k].position(10.0) for k in range(3)}
            speeds = {}
            for k in range(3):
                msg = ops[k].recv(["GLOBAL_POSITION_INT"], 5.0)
                speeds[k + 1] = (None if msg is None else math.hypot(msg.vx, msg.vy) / 100.0)
            tracks = daemon.tracks()
        for op in ops:
            op.close()
    finally:
        for inst in instances:
            inst.stop()
    return {"st": st, "events": events, "positions": positions, "speeds": speeds,
            "elapsed": elapsed, "tasks": tasks, "tracks": tracks}


def _check_ardupilot_part(r: dict[str, Any]) -> dict[str, Any]:
    st, events, positions, speeds = r["st"], r["events"], r["positions"], r["speeds"]
    flown = {int(k): u["task"] for k, u in st["uploads"].items() if u.get("task")}
    assert flown[1] == "PAD" and flown[3] == "GROUND", flown
    for sysid, up in st["uploads"].items():
        assert up["verified"] and up["differences"] == [], (sysid, up)
        assert up["start"] == "started", (sysid, up)
    assert not kinds(events, "upload_failed") and not kinds(events, "start_failed")
    by_task = {t.id: t for t, _ in r["tasks"]}
    assert distance_m(positions[1], by_task["PAD"].lat_lon) < 5.0, positions
    assert distance_m(positions[3], by_task["GROUND"].lat_lon) < 5.0, positions
    # The plane passed its task and circles it (WP_LOITER_RAD-ish), at its cruise speed.
    plane_off = distance_m(positions[2], by_task[flown[2]].lat_lon)
    assert 20.0 < plane_off < 200.0 and speeds[2] is not None and speeds[2] > 10.0, \
        (plane_off, speeds)
    assert st["modes"]["2"]["mode"] == "AUTO" and st["modes"]["2"]["armed"]
    return flown


def test_copter_plane_and_rover_each_fly_their_own_task(tmp_path: Path) -> None:
    _need_ardupilot()
    r = _fly(tmp_path, px4_plane=False)
    st, events = r["st"], r["events"]
    flown = _check_ardupilot_part(r)
    assert flown == {1: "PAD", 2: "FAR", 3: "GROUND"}, flown
    assert st["vehicle_types"] == {"1": "copter", "2": "plane", "3": "rover"}, st["vehicle_types"]
    started = {e["details"]["sysid"]: e["message"] for e in events
               if e["kind"] == "mission_started"}
    assert all("set mode GUIDED, arm, start mission" in m for m in started.values()), started
    by_task = {t.id: t for t, _ in r["tasks"]}
    report("mixed ardupilot", {"start_to_all_reached_s": f"{r['elapsed']:.0f}",
                               "uploads": st["stats"]["uploads_started"],
                               "upload_retries": st["stats"]["upload_retries"],
                               "start_refusals": len(kinds(events, "start_refused")),
                               "plane_from_task_m": "{:.0f}".format(distance_m(
                                   r["positions"][2], by_task["FAR"].lat_lon)),
                               "plane_speed_m_s": f"{r['speeds'][2]:.1f}"})


def test_a_px4_fixed_wing_beside_them_flies_its_task_and_circles(tmp_path: Path) -> None:
    _need_ardupilot()
    if find_px4_fw_build() is None:
        pytest.skip("no PX4 build with the SIH airplane fix (PX4 v1.15.2's SIH airplane fails "
                    "on arming as released): PX4_SIH_FW_FIX=1 PX4_SRC=<a copy of v1.15.2> "
                    "scripts/sitl/build-px4.sh")
    r = _fly(tmp_path, px4_plane=True)
    st, events = r["st"], r["events"]
    flown = _check_ardupilot_part(r)
    assert {flown[2], flown[4]} == {"FAR", "WEST"}, flown
    assert st["vehicle_types"] == {"1": "copter", "2": "plane", "3": "rover", "4": "plane"}
    started = {e["details"]["sysid"]: e["message"] for e in events
               if e["kind"] == "mission_started"}
    assert "start mission" in started[4] and "arm" not in started[4], started  # PX4: one command
    by_task = {t.id: t for t, _ in r["tasks"]}
    # After its task the PX4 plane circles it (NAV_LOITER_RAD, 80 m) in AUTO.MISSION, armed.
    last = r["tracks"].get(4, [])[-20:]
    assert last, "no track of the PX4 plane"
    off = [distance_m((lat, lon), by_task[flown[4]].lat_lon) for _t, lat, lon in last]
    assert all(40.0 < d < 160.0 for d in off), off
    assert st["modes"]["4"]["mode"] == "AUTO.MISSION" and st["modes"]["4"]["armed"]
    reached = {e["details"]["task_id"]: e["monotonic_s"] for e in events
               if e["kind"] == "task_item_reached"}
    report("mixed ardupilot + px4 plane", {
        "start_to_all_reached_s": f"{r['elapsed']:.0f}",
        "uploads": st["stats"]["uploads_started"],
        "upload_retries": st["stats"]["upload_retries"],
        "start_refusals": len(kinds(events, "start_refused")),
        "px4_plane_task": flown[4],
        "px4_plane_from_task_m": f"{min(off):.0f}-{max(off):.0f}",
        "tasks_reached": sorted(reached)})


#: The QuadPlane fleet: ArduCopter, an ArduPlane QuadPlane, ArduPlane and Rover (sysid k + 1).
QUAD_FLEET = [("copter", (0.0, 0.0)), ("quadplane", (30.0, 0.0)), ("plane", (60.0, 0.0)),
              ("rover", (-30.0, 0.0))]
QUAD_TASKS = [
    (Task("PAD", -40.0, 60.0, 15.0), ["copter"]),
    (Task("VPAD", 30.0, -400.0, 40.0), ["vtol"]),  # a landing pad far behind: the QuadPlane's
    (Task("FAR", 60.0, 600.0, 50.0), ["plane"]),
    (Task("GROUND", -70.0, -40.0, 5.0), ["rover"]),
]
#: Each task's hold: a QuadPlane's counts from its waypoint, its braking overshoot (~127 m, back
#: on the point ~40 s later on SITL) included: 60 s leave it ~20 s of hovering on its pad.
HOLD_S = 60.0


def test_a_quadplane_beside_them_hovers_at_its_pad_and_lands_on_it(tmp_path: Path) -> None:
    """ArduPlane's QuadPlane says FIXED_WING: the daemon asks its Q_ENABLE and flies it as a
    VTOL -- vertical take-off, forward flight to a pad 400 m behind it, a hover there for the
    hold (DO_VTOL_TRANSITION), NAV_VTOL_LAND on it -- beside a copter, a plane and a rover."""
    for kind, _ in QUAD_FLEET:
        if find_ardupilot_vehicle(kind) is None:
            pytest.skip(f"no {kind} SITL build: SITL_VEHICLES='copter plane rover' "
                        "ARDUPILOT_SRC=... scripts/sitl/build-ardupilot.sh")
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    instances = []
    for k, (kind, (east, north)) in enumerate(QUAD_FLEET):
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
                           end_action="land",
                           extra="[cost]\nturn_radius_m = 60.0\n[energy]\nenabled = false")
        text = cfg.read_text().replace("takeoff_alt_rel_m = 10.0",
                                       f"takeoff_alt_rel_m = 30.0\nloiter_time_s = {HOLD_S}")
        for task, types in QUAD_TASKS:
            lat, lon = task.lat_lon
            text += (f'[[tasks]]\nid = "{task.id}"\nlat_deg = {lat:.9f}\nlon_deg = {lon:.9f}\n'
                     f"alt_rel_m = {task.alt_rel_m}\n"
                     f"vehicle_types = [{', '.join(repr(t) for t in types)}]\n".replace("'", '"'))
        cfg.write_text(text)
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("every task done", lambda s: sorted(s.get("tasks_done", []))
                            == sorted(t.id for t, _ in QUAD_TASKS), 600.0)
            elapsed = time.monotonic() - t0
            # the QuadPlane hovers out its hold, then lands on the pad and disarms
            st = daemon.wait_for("the QuadPlane landed", lambda s: s.get("modes", {}).get(
                "2", {}).get("armed") is False, 300.0)
            landed_s = time.monotonic() - t0
            events = daemon.events()
            tracks = daemon.tracks()
            load_after = Path("/proc/loadavg").read_text().split()[:3]
            op = Operator(f"tcp:127.0.0.1:{5762 + 10 * 1}", 2)
            at_rest = op.position(10.0)
            op.close()
    finally:
        for inst in instances:
            inst.stop()
    by_task = {t.id: t for t, _ in QUAD_TASKS}
    assert st["vehicle_types"] == {"1": "copter", "2": "vtol", "3": "plane", "4": "rover"}, \
        st["vehicle_types"]
    asked = {e["details"]["sysid"]: e["details"]["vehicle_type"] for e in events
             if e["kind"] == "vehicle_type"}
    assert asked == {2: "vtol", 3: "plane"}, asked  # the two ArduPlanes, by their Q_ENABLE
    flown = {int(k): u["task"] for k, u in st["uploads"].items() if u.get("task")}
    assert flown == {1: "PAD", 2: "VPAD", 3: "FAR", 4: "GROUND"}, flown
    for sysid, up in st["uploads"].items():
        assert up["verified"] and up["differences"] == [], (sysid, up)
        assert up["start"] == "started", (sysid, up)
    assert not kinds(events, "upload_failed") and not kinds(events, "start_failed")
    refusals = kinds(events, "start_refused")
    assert not refusals, refusals
    # The QuadPlane's task was reached by its own word: the transition after the waypoint.
    reached = {e["details"]["task_id"]: e for e in events if e["kind"] == "task_item_reached"}
    assert set(reached) == {"PAD", "VPAD", "FAR", "GROUND"}, sorted(reached)
    vtol_reached_s = reached["VPAD"]["monotonic_s"]
    # It braked past the pad, came back and hovered on it to the end of its hold (ArduPlane's
    # loiter timer runs from the waypoint), then came down on it: no circle round the pad.
    pad = by_task["VPAD"].lat_lon
    track = tracks.get(2, [])
    hold = [distance_m((lat, lon), pad) for t, lat, lon in track
            if vtol_reached_s <= t <= vtol_reached_s + HOLD_S]
    last_10_s = [distance_m((lat, lon), pad) for t, lat, lon in track
                 if vtol_reached_s + HOLD_S - 10.0 <= t <= vtol_reached_s + HOLD_S]
    after = [distance_m((lat, lon), pad) for t, lat, lon in track if t > vtol_reached_s + HOLD_S]
    assert hold and last_10_s and after, "no track of the QuadPlane at its pad"
    assert max(hold) > 30.0, max(hold)  # the overshoot of its braking from cruise speed
    assert max(last_10_s) < 5.0, last_10_s  # hovering on the pad
    assert max(after) < 5.0, max(after)  # and straight down there
    off_pad_m = distance_m(at_rest, pad)
    assert off_pad_m < 5.0, off_pad_m
    report("quadplane mixed ardupilot", {
        "start_to_all_reached_s": f"{elapsed:.0f}",
        "start_to_quadplane_landed_s": f"{landed_s:.0f}",
        "uploads": st["stats"]["uploads_started"],
        "upload_retries": st["stats"]["upload_retries"],
        "start_refusals": len(refusals),
        "quadplane_reached_seq": reached["VPAD"]["details"]["seq"],
        "quadplane_hold_off_pad_m": f"{min(hold):.0f}-{max(hold):.0f}",
        "quadplane_last_10_s_of_hold_off_pad_m": f"{max(last_10_s):.1f}",
        "quadplane_back_within_5m_after_reached_s": next(
            (round(t - vtol_reached_s, 1) for t, lat, lon in track
             if t >= vtol_reached_s + 5.0 and distance_m((lat, lon), pad) < 5.0), None),
        "quadplane_landing_off_pad_m": f"{max(after):.1f}",
        "quadplane_at_rest_off_pad_m": f"{off_pad_m:.1f}",
        "task_reached_s_after_start": {k: round(e["monotonic_s"] - t0) for k, e in
                                       sorted(reached.items())},
        "load_before": "/".join(load_before), "load_after": "/".join(load_after)})
