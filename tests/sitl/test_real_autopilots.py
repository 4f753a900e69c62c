"""`gcs-alloc run` against real ArduCopter and PX4 SITL (built from their sources).

`make test-sitl` runs these (``-m sitl``); `make test` never does. Each test is skipped, saying
exactly what is missing and how to build it, when the binaries are absent
(``ARDUPILOT_SRC=... make sitl-ardupilot``, ``PX4_SRC=... make sitl-px4``).

They show, per autopilot: every task reached (MISSION_ITEM_REACHED and position) with every last
upload verified and no vehicle held; a vehicle killed mid-flight loses its task to another; a
daemon SIGKILLed and restarted uploads nothing already there and starts a kept mission the
vehicle is not flying; an operator's manual mode holds a vehicle and AUTO gives it back; an
operator's own mission holds it as not ours until `gcs-alloc release`; with routes, three
vehicles fly nine scattered tasks within 1.15x of the shortest routes from their homes.
"""

from __future__ import annotations

import itertools
import math
import re
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from fleet import (  # this folder is on sys.path (conftest.py)
    BIN,
    HOME,
    M_PER_DEG_LAT,
    DaemonProcess,
    Operator,
    RealFleet,
    Task,
    distance_m,
    kinds,
    offset,
    skip_reason,
    write_config,
)

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(900)]
AUTOPILOTS = ["ardupilot", "px4"]
# Three vehicles 8 m apart; tasks 40-80 m away.
HOMES = [(0.0, 0.0), (8.0, 0.0), (16.0, 0.0)]
TASKS = [Task("T1", 40.0, 30.0), Task("T2", -30.0, 50.0), Task("T3", 60.0, -45.0)]
REACH_S = 240.0  # boot (ArduCopter ~30 s, PX4 ~35 s to a position) + flight + margin

MANUAL = {"ardupilot": (5, 0), "px4": (3, 0)}  # LOITER; POSCTL
AUTO = {"ardupilot": (3, 0), "px4": (4, 4)}  # AUTO; AUTO.MISSION


def need(autopilot: str) -> None:
    why = skip_reason(autopilot)
    if why is not None:
        pytest.skip(why)


def all_done(tasks: list[Task]) -> Any:
    return lambda st: sorted(st.get("tasks_done", [])) == sorted(t.id for t in tasks)


def verified_plan(st: dict[str, Any]) -> dict[str, Any]:
    return {k: u for k, u in st.get("uploads", {}).items() if u.get("task")}


def wait_events(daemon: DaemonProcess, kind: str, needles: list[str], timeout_s: float
                ) -> list[dict[str, Any]]:
    """The log's events once every needle appears in an event of ``kind`` (the vehicle's
    MISSION_ITEM_REACHED can come a few seconds after the daemon saw it within the radius)."""
    deadline = time.monotonic() + timeout_s
    while True:
        events = daemon.events()
        texts = kinds(events, kind)
        missing = [n for n in needles if not any(n in t for t in texts)]
        if not missing or time.monotonic() > deadline:
            assert not missing, f"no {kind} event with {missing}; got {texts}"
            return events
        time.sleep(1.0)


def report(name: str, figures: dict[str, Any]) -> None:
    """Figures for docs/guide-daemon.md, "Real autopilots" (pytest -s shows them)."""
    print(f"\nSITL FIGURES {name}: " + ", ".join(f"{k}={v}" for k, v in figures.items()))


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_every_task_reached_every_upload_verified_none_held(autopilot: str, tmp_path: Path
                                                            ) -> None:
    need(autopilot)
    with RealFleet(autopilot, HOMES, tmp_path) as fleet:
        t0 = time.monotonic()
        cfg = write_config(tmp_path / "daemon.toml", fleet, TASKS)
        # The operator's own link to each vehicle.
        ops = [Operator(fleet.operator_endpoint(k + 1), k + 1) for k in range(3)]
        with DaemonProcess(cfg) as daemon:
            st = daemon.wait_for("every task done", all_done(TASKS), REACH_S)
            elapsed = time.monotonic() - t0
            # Who flew what (a done task leaves the plan; the uploads remember it).
            plan = {int(k): u["task"] for k, u in st["uploads"].items() if u.get("task")}
            # Reached as the vehicle says it (MISSION_ITEM_REACHED of the task item) ...
            events = wait_events(daemon, "task_item_reached",
                                 [f"vehicle {v} reached task {t}" for v, t in plan.items()], 30.0)
            st = daemon.status()
            by_task = {t.id: t for t in TASKS}
            positions = {}
            for sysid in plan:
                positions[sysid] = ops[sysid - 1].position(10.0)
        for op in ops:
            op.close()
    assert sorted(plan.values()) == ["T1", "T2", "T3"]
    for sysid, task_id in plan.items():
        up = st["uploads"][str(sysid)]
        assert up["verified"] and up["differences"] == [], up
        assert up["start"] == "started", up
        pos = positions[sysid]
        assert pos is not None, f"no position from vehicle {sysid}"
        assert distance_m(pos, by_task[task_id].lat_lon) < 5.0, (sysid, task_id, pos)
    # ... and where it is (above, from the operator's link).
    assert st.get("held", {}) == {}
    assert not kinds(events, "upload_failed") and not kinds(events, "start_failed")
    refused = kinds(events, "start_refused")
    report(f"{autopilot} reach", {"start_to_all_reached_s": f"{elapsed:.0f}",
                                  "uploads": st["stats"]["uploads_started"],
                                  "upload_retries": st["stats"]["upload_retries"],
                                  "start_refusals": len(refused),
                                  "intervals_refused": st.get("intervals_refused")})


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_instance_killed_mid_flight_loses_its_task_to_another(autopilot: str, tmp_path: Path
                                                              ) -> None:
    need(autopilot)
    tasks = TASKS[:2]  # three vehicles, two tasks: one waits
    with RealFleet(autopilot, HOMES, tmp_path) as fleet:
        cfg = write_config(tmp_path / "daemon.toml", fleet, tasks)
        with DaemonProcess(cfg) as daemon:
            st = daemon.wait_for(
                "both tasks started",
                lambda st: sum(1 for u in verified_plan(st).values()
                               if u.get("start") == "started") == 2, REACH_S)
            victim = int(next(k for k, v in st["plan"].items() if v == "T1"))
            fleet.instances[victim - 1].kill()
            killed_s = time.monotonic()
            left = re.compile(rf"vehicle\(s\) left: \[[^\]]*\b{victim}\b")
            deadline = killed_s + 60.0
            while not left.search(daemon.output()) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert left.search(daemon.output()), daemon.output()[-3000:]
            left_s = time.monotonic() - killed_s  # seen as gone (staleness_timeout_s = 5 s)
            # Given to another = started on another: the plan may name another vehicle sooner,
            # but no mission of T1 goes up while the victim may still be flying there
            # ([release] silent_s, 30 s).
            started = re.compile(r"mission_started: vehicle (\d+) flies task T1 ")
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not any(
                    int(m) != victim for m in started.findall(daemon.output())):
                time.sleep(0.2)
            moved_s = time.monotonic() - killed_s
            heirs = [int(m) for m in started.findall(daemon.output()) if int(m) != victim]
            assert heirs, daemon.output()[-3000:]
            heir = heirs[0]
            st = daemon.wait_for("T1 reached by its new vehicle", lambda st: "T1" in
                                 st.get("tasks_done", []), REACH_S)
            wait_events(daemon, "task_item_reached", [f"vehicle {heir} reached task T1"], 30.0)
    assert heir != victim
    report(f"{autopilot} kill", {"kill_to_left_s": f"{left_s:.1f}",
                                 "kill_to_reassigned_s": f"{moved_s:.1f}"})


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_daemon_sigkilled_and_restarted_reuploads_nothing_and_flies_kept_missions(
        autopilot: str, tmp_path: Path) -> None:
    need(autopilot)
    with RealFleet(autopilot, HOMES, tmp_path) as fleet:
        # 1. Upload only, then SIGKILL: the vehicles hold their missions but fly none.
        cfg = write_config(tmp_path / "daemon.toml", fleet, TASKS, auto_start=False)
        first = DaemonProcess(cfg)
        st = first.wait_for("three verified uploads",
                            lambda st: sum(1 for u in verified_plan(st).values()
                                           if u.get("verified")) == 3, REACH_S)
        first.kill()
        plan1 = st["plan"]
        # 2. Restart with auto_start: the kept missions are found, not uploaded, and started.
        write_config(cfg, fleet, TASKS, auto_start=True)
        second = DaemonProcess(cfg)
        st = second.wait_for("kept missions started",
                             lambda st: sum(1 for u in verified_plan(st).values()
                                            if u.get("start") == "started") == 3, REACH_S)
        assert st["stats"]["uploads_started"] == 0, st["stats"]
        assert st["stats"]["missions_already_held"] == 3
        assert st["plan"] == plan1
        # (events reach the file at the writer's next periodic flush)
        events2 = wait_events(second, "mission_started",
                              [f"vehicle {k} flies task" for k in (1, 2, 3)], 30.0)
        # 3. SIGKILL mid-flight, restart: still no upload, and vehicles flying their mission are
        #    left alone (no new start).
        second.kill()
        third = DaemonProcess(cfg)
        st = third.wait_for("every task done", all_done(TASKS), REACH_S)
        events3 = third.events()
        third.stop()
    assert len(kinds(events2, "mission_found")) == 3
    assert len(kinds(events2, "mission_started")) == 3
    assert st["stats"]["uploads_started"] == 0, st["stats"]
    assert st["stats"]["missions_already_held"] == 3
    flying = [m for m in kinds(events3, "mission_started")]
    assert len(flying) < 3, flying  # those still in AUTO were not started again


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_operator_own_mission_holds_until_release_manual_mode_holds_auto_releases(
        autopilot: str, tmp_path: Path) -> None:
    need(autopilot)
    tasks = TASKS[:1] + [Task("T2", 20.0, 60.0)]
    with RealFleet(autopilot, HOMES[:2], tmp_path) as fleet:
        cfg = write_config(tmp_path / "daemon.toml", fleet, tasks)
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("both started",
                            lambda st: sum(1 for u in verified_plan(st).values()
                                           if u.get("start") == "started") == 2, REACH_S)
            sysid = 1
            op = Operator(fleet.operator_endpoint(sysid), sysid)
            try:
                # The operator's own mission (one item fewer than ours): held as not ours ...
                lat, lon = fleet.homes[0]
                items = [(3, 22, lat, lon, 12.0), (3, 16, lat + 2e-4, lon, 12.0)]
                if autopilot == "ardupilot":
                    items.insert(0, (0, 16, lat, lon, 488.0))  # seq 0: home
                assert op.upload(items) == 0
                daemon.wait_for("vehicle 1 held (mission changed)", lambda st: "mission_changed"
                                in st.get("held", {}).get("1", {}), 60.0)
                time.sleep(5)
                st = daemon.status()
                assert "mission_changed" in st["held"]["1"]  # ... and stays so
                assert st["uploads"]["1"]["differences"], st["uploads"]["1"]
                # ... until released: then it gets the plan's mission again.
                subprocess.run([str(BIN / "gcs-alloc"), "release", "1", "--file",
                                str(daemon.status_path)], check=True, timeout=30)
                daemon.wait_for("vehicle 1 back with our mission",
                                lambda st: "1" not in st.get("held", {}) and
                                st["uploads"].get("1", {}).get("attempts", 0) > 0 and
                                st["uploads"]["1"].get("result") in ("verified",
                                                                      "ClearSucceeded"), 90.0)
                # A manual mode (armed): held after the debounce, out of the allocation.
                if autopilot == "px4":
                    op.start_sticks()  # PX4 refuses a manual mode in flight without sticks
                assert op.set_mode(*MANUAL[autopilot]) == 0
                daemon.wait_for("vehicle 1 held (manual)", lambda st: "manual_mode" in
                                st.get("held", {}).get("1", {}), 30.0)
                # Back to AUTO: released.
                assert op.set_mode(*AUTO[autopilot]) == 0
                op.stop_sticks()
                daemon.wait_for("vehicle 1 released", lambda st: "1" not in st.get("held", {}),
                                30.0)
            finally:
                op.close()
            events = daemon.events()
    assert any("manual_mode" in m for m in kinds(events, "vehicle_held"))
    assert any("mission_changed" in m for m in kinds(events, "vehicle_held"))
    assert kinds(events, "hold_released") and kinds(events, "hold_ended")


HOLD_MODE = {"ardupilot": "BRAKE", "px4": "AUTO.LOITER"}  # the default release action, "hold"


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_vehicle_whose_task_is_removed_mid_flight_holds_within_two_seconds(
        autopilot: str, tmp_path: Path) -> None:
    """Issue 21, first part, on the firmware: T1 removed (SIGHUP) while its vehicle flies there:
    the vehicle holds (ArduCopter BRAKE: it refuses to clear a running mission; PX4 AUTO.LOITER),
    seen in its own HEARTBEAT within 2 s of the reload, stays put, and its mission is cleared
    after; no task is started on a second vehicle while its first may still fly it (the
    daemon's claims, read from its events)."""
    need(autopilot)
    tasks = [Task("T1", 0.0, 110.0), Task("T2", 20.0, -90.0)]
    with RealFleet(autopilot, HOMES[:2], tmp_path) as fleet:
        path = tmp_path / "daemon.toml"
        cfg = write_config(path, fleet, tasks)
        with DaemonProcess(cfg) as daemon:
            st = daemon.wait_for(
                "both flying", lambda st: sum(1 for u in verified_plan(st).values()
                                              if u.get("start") == "started") == 2, REACH_S)
            flier = int(next(k for k, v in st["plan"].items() if v == "T1"))
            time.sleep(6.0)  # well on its way (110 m at 5-10 m/s)
            write_config(path, fleet, tasks[1:])  # T1 removed ...
            daemon.proc.send_signal(signal.SIGHUP)  # ... and the daemon told
            events = wait_events(daemon, "vehicle_released", [f"vehicle {flier}:"], 30.0)
            op = Operator(fleet.operator_endpoint(flier), flier)
            try:
                here = op.position()
                time.sleep(3.0)
                there = op.position()
            finally:
                op.close()
            st = daemon.wait_for("T1's vehicle cleared", lambda st: st["uploads"].get(
                str(flier), {}).get("task") is None and st["uploads"][str(flier)]["phase"] ==
                "held", 30.0)
            assert st["modes"][str(flier)]["mode"] in (HOLD_MODE[autopilot], "LAND"), st["modes"]
            events = daemon.events()
    reload_s = next(e["monotonic_s"] for e in events if e["kind"] == "config_reload")
    [released] = [e for e in events if e["kind"] == "vehicle_released"]
    assert released["details"]["mode"] == HOLD_MODE[autopilot]
    assert released["monotonic_s"] - reload_s <= 2.0, (reload_s, released)
    assert here is not None and there is not None and distance_m(here, there) < 3.0, \
        (here, there)
    # The invariant, over the whole run: every upload of a task went to a vehicle nobody else
    # claimed it for (claim_ended comes before another vehicle's upload of that task).
    holder: dict[str, int] = {}
    for e in events:
        d = e.get("details") or {}
        if e["kind"] == "claim_ended":
            holder.pop(d["task_id"], None)
        elif e["kind"] == "mission_started" and d.get("task_id"):
            assert holder.get(d["task_id"], d["sysid"]) == d["sysid"], (e, holder)
            holder[d["task_id"]] = d["sysid"]
    report(f"{autopilot} release", {
        "reload_to_released_s": f"{released['monotonic_s'] - reload_s:.2f}",
        "release_elapsed_s": f"{released['details']['elapsed_s']:.2f}",
        "moved_after_release_m": f"{distance_m(here, there):.2f}"})


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_vehicle_re_tasked_mid_flight_turns_to_its_new_task(autopilot: str,
                                                               tmp_path: Path) -> None:
    """T1 replaced by T3 (SIGHUP) while its vehicle flies to T1: the vehicle is given T3's
    mission and started on it (ArduCopter: DO_SET_MISSION_CURRENT, without which it flies
    on to T1's loaded waypoint), and reaches T3; its claim on T1 ends only once that start is
    confirmed. The reload comes just after a decision, so its own decision waits for
    ``[replan] min_interval_s`` (3 s here): meanwhile the vehicle is neither stopped nor its
    mission cleared (PX4 SITL: a clear made it loiter, "No valid mission available")."""
    need(autopilot)
    t1, t3 = Task("T1", 0.0, 120.0), Task("T3", -70.0, 40.0)
    interval = "min_interval_s = 3.0"
    with RealFleet(autopilot, HOMES[:1], tmp_path) as fleet:
        path = tmp_path / "daemon.toml"
        cfg = write_config(path, fleet, [t1], extra_replan=interval)
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("flying to T1", lambda st: verified_plan(st).get("1", {}).get(
                "start") == "started", REACH_S)
            time.sleep(4.0)
            n = daemon.status()["stats"]["decisions"]
            daemon.wait_for("the next decision", lambda st: st["stats"]["decisions"] > n,
                            15.0, poll_s=0.1)
            write_config(path, fleet, [t3], extra_replan=interval)
            daemon.proc.send_signal(signal.SIGHUP)
            wait_events(daemon, "task_item_reached", ["vehicle 1 reached task T3"], REACH_S)
            events = daemon.events()
    reload_s = next(e["monotonic_s"] for e in events if e["kind"] == "config_reload")
    started = [e for e in events if e["kind"] == "mission_started"
               and e["details"]["task_id"] == "T3"]
    ended = [e for e in events if e["kind"] == "claim_ended" and e["details"]["task_id"] == "T1"]
    assert started and ended, kinds(events, "claim_ended")
    assert ended[0]["details"]["why"] == "flies task T3 now"
    assert ended[0]["monotonic_s"] >= started[0]["monotonic_s"]
    assert not kinds(events, "release_started")  # re-tasked, not stopped
    assert not any("vehicle 1 reached task T1" in m for m in kinds(events, "task_item_reached"))
    uploads = daemon.topic("/mission/upload")
    assert [u["task_id"] for u in uploads] == ["T1", "T3"], uploads  # no clear between
    decided = [d["decision_monotonic_s"] for d in daemon.topic("/alloc/decision")]
    deferred_s = min(t for t in decided if t >= reload_s) - reload_s
    assert deferred_s > 0.5, deferred_s  # the reload's decision did wait
    report(f"{autopilot} re-task", {
        "reload_deferred_s": f"{deferred_s:.2f}",
        "reload_to_started_s": f"{started[0]['monotonic_s'] - reload_s:.2f}",
        "steps": "+".join(started[0]["details"]["steps"]) or "none"})


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_task_added_mid_flight_by_the_operator_is_flown(autopilot: str, tmp_path: Path) -> None:
    """Issue 22: while its vehicle flies to T1, the operator adds T2 (`gcs-alloc tasks add`):
    the daemon answers, tells the GCS, re-plans with reason 'tasks changed', and the vehicle
    flies T2 too (its route extended in flight), by its own MISSION_ITEM_REACHED."""
    need(autopilot)
    t1, t2 = Task("T1", 0.0, 120.0), Task("T2", -70.0, 140.0)
    with RealFleet(autopilot, HOMES[:1], tmp_path) as fleet:
        cfg = write_config(tmp_path / "daemon.toml", fleet, [t1], extra="[routes]\nenabled = true")
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("flying to T1", lambda st: verified_plan(st).get("1", {}).get(
                "start") == "started", REACH_S)
            time.sleep(4.0)
            lat, lon = t2.lat_lon
            added = subprocess.run(
                [str(BIN / "gcs-alloc"), "tasks", "--file", str(daemon.status_path), "add",
                 "T2", f"{lat:.9f}", f"{lon:.9f}", "10"], capture_output=True, text=True,
                timeout=30)
            t_added = time.monotonic()
            daemon.wait_for("both tasks done", all_done([t1, t2]), REACH_S)
            t_done = time.monotonic()
            # By the vehicle's own word too (its MISSION_ITEM_REACHED may follow the radius).
            events = wait_events(daemon, "task_item_reached",
                                 ["vehicle 1 reached task T1", "vehicle 1 reached task T2"], 30.0)
    assert added.returncode == 0 and added.stdout == "done: +T2\n", added
    reloads = [e for e in events if e["kind"] == "config_reload"]
    assert reloads and "(+T2)" in reloads[-1]["message"]
    report(f"{autopilot} task added mid-flight", {
        "added_to_done_s": f"{t_done - t_added:.0f}",
        "uploads": len(kinds(events, "mission_started"))})


# A wall across the way north (east/north m from HOME), with a 5 m margin.
WALL_EN = [(-40.0, 50.0), (40.0, 50.0), (40.0, 80.0), (-40.0, 80.0)]


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_vehicle_flies_round_a_no_fly_zone_to_its_task(autopilot: str, tmp_path: Path) -> None:
    """Issue 22, fences on the firmware: the task (a GeoJSON tasks_file) is behind an exclusion
    zone; the vehicle reaches it by its own MISSION_ITEM_REACHED, and no GLOBAL_POSITION_INT it
    sent in flight is inside the zone, nor nearer it than the 5 m margin less the 2 m acceptance
    radius within which the firmware turns for the next waypoint (ArduCopter: 4.6 m).
    """
    import json

    import shapely

    need(autopilot)
    t1 = Task("T1", 0.0, 130.0)
    site = tmp_path / "site.geojson"
    ring = [list(reversed(offset(e, n))) for e, n in WALL_EN]
    site.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"id": "T1", "alt_rel_m": 10.0},
         "geometry": {"type": "Point", "coordinates": list(reversed(t1.lat_lon))}},
        {"type": "Feature", "properties": {"name": "wall", "fence": "exclusion"},
         "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}}]}))
    with RealFleet(autopilot, HOMES[:1], tmp_path) as fleet:
        cfg = write_config(tmp_path / "daemon.toml", fleet, [], extra="[fences]\nmargin_m = 5.0")
        text = cfg.read_text()
        cfg.write_text(f'tasks_file = "{site}"\n' + text)
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("T1 done", all_done([t1]), REACH_S)
            events = wait_events(daemon, "task_item_reached", ["vehicle 1 reached task T1"], 30.0)
            tracks = daemon.tracks()
    zone = shapely.Polygon(WALL_EN)
    track = tracks.get(1, [])
    assert track, "the vehicle flew"
    en = [((lon - HOME[1]) * M_PER_DEG_LAT * math.cos(math.radians(HOME[0])),
           (lat - HOME[0]) * M_PER_DEG_LAT) for _, lat, lon in track]
    inside = [p for p in en if zone.contains(shapely.Point(p))]
    assert inside == [], inside[:5]
    clearance = min(zone.exterior.distance(shapely.Point(p)) for p in en)
    assert clearance >= 5.0 - 2.0, f"{clearance:.1f} m from the zone"
    flown = sum(math.dist(a, b) for a, b in itertools.pairwise(en))
    assert flown > math.hypot(t1.east_m, t1.north_m) + 10.0, "round the zone, not through"
    started = kinds(events, "mission_started")
    assert started, "a mission was started"
    report(f"{autopilot} fence", {
        "straight_m": f"{math.hypot(t1.east_m, t1.north_m):.0f}", "flown_m": f"{flown:.0f}",
        "closest_to_zone_m": f"{clearance:.1f}", "positions": len(en)})


def test_px4_a_late_vehicle_converging_turns_no_flying_vehicle_round(tmp_path: Path) -> None:
    """Issue 23 on PX4 SIH: four vehicles, three tasks; vehicle 4 boots 20 s after the others,
    so that its estimator is still converging (PX4 dead-reckons for ~35 s, its sigma growing to
    ~150 m, then fuses GPS: 0.2 m) while they are ready, and once settled it is the best placed
    for a task. Every task is reached, no vehicle is given a second task after its first mission
    went up (no flying vehicle turned round), and the log says whether and why the first
    decisions waited (commit_wait) and what the gate weighed."""
    need("px4")
    homes = [(0.0, 0.0), (8.0, 0.0), (16.0, 0.0), (-60.0, 90.0)]
    tasks = [Task("T1", -70.0, 110.0), Task("T2", 40.0, 60.0), Task("T3", 70.0, -30.0)]
    with RealFleet("px4", homes, tmp_path, start_after_s={4: 20.0}) as fleet:
        t0 = time.monotonic()
        cfg = write_config(tmp_path / "daemon.toml", fleet, tasks,
                           extra="[startup]\nmax_wait_s = 90.0")
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("every task done", all_done(tasks), REACH_S + 60.0)
            elapsed = time.monotonic() - t0
            events = wait_events(daemon, "task_item_reached",
                                 [f"reached task {t.id} " for t in tasks], 30.0)
            decisions = daemon.topic("/alloc/decision")
            inputs = daemon.topic("/alloc/input")
    # Vehicle 4's sigma (per axis) in the first decision that had it: its position comes once
    # EKF2 has fused, and the ODOMETRY of before (~150 m) is not paired with it.
    first4 = next((v for i in inputs for v in i.get("vehicles", []) if v.get("sysid") == 4), None)
    assert first4 is not None, "vehicle 4 was never in a decision"
    sigma4 = math.sqrt(max(first4["covariance_m2"][0][0], first4["covariance_m2"][1][1]))
    started: dict[int, list[str]] = {}
    for e in events:
        if e["kind"] == "mission_started":
            m = re.match(r"vehicle (\d+) flies task (\S+)", e["message"])
            if m:
                started.setdefault(int(m.group(1)), []).append(m.group(2))
    turned = {s: ts for s, ts in started.items() if len(set(ts)) > 1}
    waits = [e for e in events if e["kind"] == "commit_wait"]
    weighed = [d for d in decisions if d.get("commit")]
    report("px4 converging vehicle", {
        "start_to_all_reached_s": f"{elapsed:.0f}", "missions_started": sum(map(len,
                                                                                started.values())),
        "turned_round": len(turned), "commit_waits": len(waits),
        "decisions_weighed": len(weighed),
        "first_wait": waits[0]["message"] if waits else "none",
        "vehicle_4_first_sigma_m": f"{sigma4:.2f} ({first4.get('cov_source')})"})
    assert turned == {}, f"vehicles given another task after their first: {turned}"
    assert sigma4 < 5.0, f"vehicle 4 first decided at sigma {sigma4:.1f} m: {first4}"


# Nine tasks scattered over ~300 m x 300 m north of the homes (seeded; the scenario).
ROUTE_TASKS = [Task(f"R{k + 1}", e, n) for k, (e, n) in enumerate(
    [(-96.0, 212.0), (121.0, 37.0), (-140.0, 96.0), (38.0, 281.0), (130.0, 190.0),
     (-35.0, 58.0), (66.0, 128.0), (-118.0, 270.0), (10.0, 176.0)])]


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_three_vehicles_fly_nine_tasks_as_routes_near_the_shortest(autopilot: str,
                                                                   tmp_path: Path) -> None:
    """Issue 21, routes on the firmware: with [routes] enabled every task is reached (the
    vehicle's own MISSION_ITEM_REACHED), one route mission per vehicle, and the distance the
    vehicles flew (their GLOBAL_POSITION_INT in the daemon's log, airborne, until their last
    task) is at most 1.15x the shortest open routes from their homes (the exact optimum).
    Every route decision of the log replays bit for bit."""
    import numpy as np

    from gcs_alloc.routes import RouteTask, RouteVehicle, leg_costs, solve_exact

    need(autopilot)
    with RealFleet(autopilot, HOMES, tmp_path) as fleet:
        t0 = time.monotonic()
        cfg = write_config(tmp_path / "daemon.toml", fleet, ROUTE_TASKS,
                           extra="[routes]\nenabled = true")
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("every task done", all_done(ROUTE_TASKS), REACH_S + 240.0)
            elapsed = time.monotonic() - t0
            events = wait_events(daemon, "task_item_reached",
                                 [f"reached task {t.id} " for t in ROUTE_TASKS], 30.0)
            tracks = daemon.tracks()
            logs = sorted(daemon.log_dir.glob("*.mcap"))
    last = {}
    for e in events:
        if e["kind"] == "task_item_reached":
            last[e["details"]["sysid"]] = e["monotonic_s"]
    flown = {}
    for sysid, track in tracks.items():
        pts = [(lat, lon) for t, lat, lon in track if t <= last.get(sysid, -1.0)]
        flown[sysid] = sum(distance_m(a, b) for a, b in itertools.pairwise(pts))
    legs = leg_costs([RouteVehicle(id=str(k + 1), position_m=np.array(h),
                                   covariance_m2=np.zeros((2, 2))) for k, h in enumerate(HOMES)],
                     [RouteTask(id=t.id, position_m=np.array([t.east_m, t.north_m]))
                      for t in ROUTE_TASKS])
    best = solve_exact(legs)
    total = sum(flown.values())
    started = [e for e in events if e["kind"] == "mission_started"]
    replay = subprocess.run([str(BIN / "gcs-alloc"), "replay", *map(str, logs)],
                            capture_output=True, text=True, timeout=300)
    report(f"{autopilot} routes", {
        "flown_m": f"{total:.0f}", "shortest_m": f"{best.total_cost:.0f}",
        "ratio": f"{total / best.total_cost:.3f}", "start_to_all_reached_s": f"{elapsed:.0f}",
        "missions_started": len(started), "routes_first": " | ".join(
            "+".join(e["details"].get("route", [])) for e in started[:3])})
    assert total <= 1.15 * best.total_cost, (flown, best.routes)
    assert replay.returncode == 0, replay.stdout[-3000:] + replay.stderr[-2000:]


#: One vehicle's battery made small: ArduCopter's 800 mAh (~100 s of hover at SITL's ~29 A),
#: PX4 SIH's drained in 240 s down to 0 % (SIM_BAT_MIN_PCT 0; by default it stops at 50 %).
SMALL_BATTERY = {"ardupilot": {"BATT_CAPACITY": 800.0},
                 "px4": {"SIM_BAT_DRAIN": 240.0, "SIM_BAT_MIN_PCT": 0.0}}


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_routes_with_a_small_battery_come_home_above_the_reserve(autopilot: str,
                                                                 tmp_path: Path) -> None:
    """Issue 21, batteries on the firmware: the nine tasks as routes, ending in RTL, with vehicle
    1's battery made small. Every task is done; no vehicle lands below its reserve (20 %) by its
    own BATTERY_STATUS; vehicle 1 is sent home with a text saying why, or given only what it can
    fly. Printed: per vehicle the predicted charge at the end of its route (from the decision
    that gave it its last route) against what it reported once landed, with the z-score."""
    need(autopilot)
    with RealFleet(autopilot, HOMES, tmp_path,
                   vehicle_params={1: SMALL_BATTERY[autopilot]}) as fleet:
        cfg = write_config(tmp_path / "daemon.toml", fleet, ROUTE_TASKS, end_action="rtl",
                           extra="[routes]\nenabled = true")
        with DaemonProcess(cfg) as daemon:
            daemon.wait_for("every task done", all_done(ROUTE_TASKS), REACH_S + 300.0)
            # Every vehicle that flew lands (RTL) and disarms.
            daemon.wait_for("every vehicle landed", lambda st: not any(
                m["armed"] for m in st.get("modes", {}).values()), 240.0)
            time.sleep(3.0)
            events = daemon.events()
            batteries = daemon.batteries()
    # The charge at touchdown is the last reading while armed (PX4 SIH refills its simulated
    # battery once disarmed), and the lowest while armed is what the reserve is about.
    landed = {}
    for sysid, readings in batteries.items():
        armed = [r for _, r, a in readings if a]
        if armed:
            landed[sysid] = (armed[-1], min(armed))
    # Per vehicle: the last energy figures before its last mission started, against the landing.
    started = {}
    for e in events:
        if e["kind"] == "mission_started":
            started[e["details"]["sysid"]] = e["monotonic_s"]
    sent_home = [e for e in events if e["kind"] == "sent_home"]
    home_ids = {e["details"]["sysid"] for e in sent_home}
    # Two predictions per vehicle that flew its last route to the end: the one it was given
    # that route with (before takeoff: the prior's), and the first once it had learned from at
    # least 5 of its own readings in flight.
    predicted: dict[int, dict[str, Any]] = {}
    for e in events:
        if e["kind"] != "energy":
            continue
        for k, fig in e["details"]["vehicles"].items():
            sysid = int(k)
            if "end_pct" not in fig or "route" not in fig or sysid in home_ids:
                continue
            if e["monotonic_s"] <= started.get(sysid, 0):
                predicted.setdefault(sysid, {})["given"] = fig
            elif fig.get("learned_from", 0) >= 5 and "learned" not in predicted.get(sysid, {}):
                predicted.setdefault(sysid, {})["learned"] = fig
    rows = {}
    for sysid, (end, lowest) in sorted(landed.items()):
        row: dict[str, Any] = {"landed_pct": end, "lowest_pct": lowest}
        for when, fig in predicted.get(sysid, {}).items():
            sd = fig.get("end_sd_pct") or float("nan")
            row[when] = {"predicted_pct": round(fig["end_pct"], 1), "sd_pct": round(sd, 1),
                         "z": round((end - fig["end_pct"]) / sd, 2),
                         "learned_from": fig["learned_from"], "route": "+".join(fig["route"])}
        rows[sysid] = row
    report(f"{autopilot} small battery", {
        "vehicles": rows, "sent_home": [e["message"] for e in sent_home],
        "tasks_left_out": [e["message"] for e in events if e["kind"] == "route_left_out"]})
    assert landed, batteries.keys()
    for sysid, (end, lowest) in landed.items():
        assert lowest >= 20, (sysid, rows)
    assert 1 in landed, "vehicle 1 flew"
