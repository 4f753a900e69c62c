"""The daemon respects the operator (issue 4, "Beside a GCS"): a vehicle a pilot flies in a
manual mode, or whose mission someone else changed, is held out of the allocation — logged,
told, its mission left alone — until it is back in an automatic mode or released."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon, HoldReason
from gcs_alloc.supervisor.engine import ModeClass, classify_flight_mode
from gcs_alloc.supervisor.policy import HoldPolicy
from sitl_mock import Flavour, Fleet, FlightMode, MissionItem, default_fleet
from sitl_mock.mavlink_vocab import MavResult

PX4_AUTO, PX4_MISSION, PX4_LOITER = 4, 4, 3


def px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


# --- decoding the mode (pure) ----------------------------------------------------------------------

@pytest.mark.parametrize(("autopilot", "base_mode", "custom", "name", "cls"), [
    (3, 1, 0, "STABILIZE", ModeClass.MANUAL),
    (3, 1, 5, "LOITER", ModeClass.MANUAL),  # ArduCopter LOITER flies the pilot's sticks
    (3, 1, 16, "POSHOLD", ModeClass.MANUAL),
    (3, 1, 3, "AUTO", ModeClass.AUTOMATIC),
    (3, 1, 4, "GUIDED", ModeClass.AUTOMATIC),
    (3, 1, 6, "RTL", ModeClass.AUTOMATIC),
    (3, 1, 99, "MODE_99", ModeClass.UNKNOWN),
    (12, 1, px4(7), "STABILIZED", ModeClass.MANUAL),
    (12, 1, px4(3), "POSCTL", ModeClass.MANUAL),
    (12, 1, px4(1), "MANUAL", ModeClass.MANUAL),
    (12, 1, px4(PX4_AUTO, PX4_MISSION), "AUTO.MISSION", ModeClass.AUTOMATIC),
    (12, 1, px4(PX4_AUTO, PX4_LOITER), "AUTO.LOITER", ModeClass.AUTOMATIC),
    (12, 1, px4(6), "OFFBOARD", ModeClass.AUTOMATIC),
    # The same number means different things to different autopilots: 3 << 16 is POSCTL on
    # PX4; for ArduPilot it is no mode at all.
    (3, 1, px4(3), f"MODE_{px4(3)}", ModeClass.UNKNOWN),
    # Without CUSTOM_MODE_ENABLED, or for other autopilots, the standard flags decide.
    (12, 64, px4(PX4_AUTO, PX4_MISSION), "MANUAL", ModeClass.MANUAL),
    (0, 4, 0, "AUTO", ModeClass.AUTOMATIC),
    (0, 0, 0, "unknown", ModeClass.UNKNOWN),
])
def test_flight_modes_are_read_per_autopilot(autopilot, base_mode, custom, name, cls):
    info = classify_flight_mode(autopilot=autopilot, base_mode=base_mode, custom_mode=custom)
    assert (info.name, info.mode_class) == (name, cls)


# --- against the mock fleet ----------------------------------------------------------------------

def three_vehicles(flavour: Flavour = Flavour.PX4):
    """(-10,-10), (10,-10), (-10,10); T1 and T2 south of vehicles 1 and 2; vehicle 3 idle."""
    cfg = default_fleet(3, base_port=harness.free_udp_base(3), spacing_m=20.0, boot_time_s=0.0,
                        flavour=flavour)
    return cfg, harness.tasks_at(cfg.home, [(-10, -25), (10, -25)])


def everyone_holds_the_plan(fleet, daemon, tasks, skip=()) -> bool:
    return harness.holds_plan(fleet, daemon, tasks) and all(
        harness.task_of_mission(h.mission_items, tasks) == daemon.engine.plan.get(h.system_id)
        for h in fleet if h.system_id not in skip)


@pytest.mark.integration
@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_a_piloted_vehicle_is_held_until_it_is_back_in_an_automatic_mode(tmp_path, flavour):
    cfg, tasks = three_vehicles(flavour)

    async def scenario(fleet: Fleet) -> tuple[Daemon, list[str], dict]:
        gcs, gcs_port = await harness.GcsListener.open()
        daemon = Daemon(harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3}),
                                             extra_links=(f"udpout:127.0.0.1:{gcs_port}",),
                                             holds=HoldPolicy(manual_debounce_s=0.5)))
        try:
            async with harness.Running(daemon) as run:
                assert await run.until(lambda: everyone_holds_the_plan(fleet, daemon, tasks), 15.0)
                assert daemon.engine.plan == {1: "T1", 2: "T2"}
                v1 = fleet.vehicle(1)
                assert v1.arm() is MavResult.ACCEPTED
                v1.set_mode(FlightMode.STABILIZE)  # the pilot takes the sticks
                assert await run.until(lambda: HoldReason.MANUAL_MODE in daemon.holds.get(1, {}), 10.0)
                # Out of the allocation: T1 goes to vehicle 3; vehicle 1's mission is left alone.
                assert await run.until(lambda: daemon.engine.plan.get(3) == "T1" and
                                       harness.holds_plan(fleet, daemon, tasks, {3}), 10.0)
                await asyncio.sleep(0.5)
                assert 1 not in daemon.engine.plan
                assert harness.task_of_mission(v1.mission_items, tasks) == "T1"
                assert v1.counters()["mission_uploads_started"] == 1
                status_file = tmp_path / "status.json"  # rewritten every second
                assert await run.until(lambda: "manual_mode" in json.loads(
                    status_file.read_text()).get("held", {}).get("1", {}), 5.0)
                held_status = json.loads(status_file.read_text())
                # Back in an automatic mode: the hold ends and it rejoins the allocation.
                v1.set_mode(FlightMode.LOITER if flavour is Flavour.PX4 else FlightMode.GUIDED)
                assert await run.until(lambda: 1 not in daemon.holds, 10.0)
                assert await run.until(lambda: 1 in daemon.engine.plan and
                                       everyone_holds_the_plan(fleet, daemon, tasks), 15.0), \
                    daemon.status()
                await asyncio.sleep(0.2)
        finally:
            gcs.close()
        return daemon, gcs.statustexts(), held_status

    with Fleet.start(cfg) as fleet:
        daemon, told, held_status = asyncio.run(scenario(fleet))
    mode = "STABILIZED" if flavour is Flavour.PX4 else "STABILIZE"
    assert held_status["held"]["1"]["manual_mode"]["detail"] == f"{mode} armed"
    assert held_status["modes"]["1"] == {"mode": mode, "class": "manual", "armed": True}
    held = harness.events(daemon.log_path, "vehicle_held")
    assert [e["message"] for e in held] == [f"vehicle 1: manual_mode: {mode} armed"]
    assert len(harness.events(daemon.log_path, "hold_ended")) == 1
    # Told on the wire: the operator's GCS received STATUSTEXTs.
    assert any(t.startswith("gcs-alloc: veh 1 held (manual mode)") for t in told), told
    assert any(t.startswith("gcs-alloc: veh 1 back (manual mode over)") for t in told), told


def foreign_mission(cfg, same_count: bool) -> list[MissionItem]:
    """What another GCS uploads to vehicle 1: a survey point 60 m east of home (PX4: the same
    number of items as ours when ``same_count``, so that MISSION_CURRENT.total cannot tell)."""
    lat, lon = cfg.home.lat_deg, cfg.home.lon_deg + 0.0008
    wp = MissionItem(seq=0, frame=6, command=16, x_int=round(lat * 1e7), y_int=round(lon * 1e7),
                     z=30.0, current=1)
    items = [wp, MissionItem(seq=1, frame=6, command=16, x_int=wp.x_int + 100, y_int=wp.y_int, z=30.0)]
    if same_count:
        items.append(MissionItem(seq=2, frame=2, command=20))  # RTL
    return items


@pytest.mark.integration
@pytest.mark.parametrize("same_count", [False, True], ids=["count_changed", "same_count"])
def test_a_vehicle_whose_mission_someone_else_changed_is_held_until_released(tmp_path, same_count):
    cfg, tasks = three_vehicles()
    # Different count: MISSION_CURRENT.total tells (no periodic read-back at all). Same count:
    # only the periodic read-back can tell.
    period = 1.0 if same_count else None
    settings = harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3}),
                                    holds=HoldPolicy(mission_check_period_s=period))

    async def scenario(fleet: Fleet, daemon: Daemon) -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: everyone_holds_the_plan(fleet, daemon, tasks), 15.0)
            assert daemon.engine.plan == {1: "T1", 2: "T2"}
            await asyncio.sleep(0.6)  # past the daemon's guard time after its read-back
            v1 = fleet.vehicle(1)
            theirs = foreign_mission(cfg, same_count)
            v1.load_mission(theirs)
            assert await run.until(lambda: HoldReason.MISSION_CHANGED in daemon.holds.get(1, {}),
                                   10.0), daemon.status()
            assert await run.until(lambda: daemon.engine.plan.get(3) == "T1" and
                                   harness.holds_plan(fleet, daemon, tasks, {3}), 10.0)
            await asyncio.sleep(0.5)
            assert [it.x_int for it in v1.mission_items] == [it.x_int for it in theirs]  # left alone
            assert v1.counters()["mission_uploads_started"] == 1
            assert daemon.release(1)
            assert not daemon.release(1)
            # Released: back in the allocation, and its mission is the plan's again.
            assert await run.until(lambda: 1 in daemon.engine.plan and
                                   everyone_holds_the_plan(fleet, daemon, tasks), 15.0), daemon.status()

    with Fleet.start(cfg) as fleet:
        daemon = Daemon(settings)
        asyncio.run(scenario(fleet, daemon))
    held = harness.events(daemon.log_path, "vehicle_held")
    assert len(held) == 1 and held[0]["message"].startswith("vehicle 1: mission_changed")
    assert ("periodic check" if same_count else "MISSION_CURRENT.total 2, ours 3") in held[0]["message"]
    assert len(harness.events(daemon.log_path, "hold_released")) == 1
    assert daemon.stats.missions_changed == 1
    assert any(t.startswith("gcs-alloc: veh 1 held (mission changed)") for t in daemon.told)


def test_gcs_alloc_release_gives_a_held_vehicle_back(tmp_path):
    import subprocess

    cfg, tasks = three_vehicles()
    settings = harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2, 3}),
                                    holds=HoldPolicy(mission_check_period_s=None))
    status = settings.status_path
    exe = str(Path(sys.executable).with_name("gcs-alloc"))

    def release(sysid: int) -> subprocess.CompletedProcess:
        return subprocess.run([exe, "release", str(sysid), "--file", str(status)],
                              capture_output=True, text=True, timeout=30)

    async def scenario(fleet: Fleet, daemon: Daemon) -> None:
        async with harness.Running(daemon) as run:
            assert await run.until(lambda: everyone_holds_the_plan(fleet, daemon, tasks), 15.0)
            await asyncio.sleep(0.6)
            fleet.vehicle(1).load_mission(foreign_mission(cfg, False))
            assert await run.until(lambda: HoldReason.MISSION_CHANGED in daemon.holds.get(1, {}), 10.0)
            done = await asyncio.to_thread(release, 1)
            assert done.returncode == 0 and done.stdout.strip() == "vehicle 1: released", done
            again = await asyncio.to_thread(release, 1)
            assert again.returncode == 0 and again.stdout.strip() == "vehicle 1: was not held"
            assert await run.until(lambda: 1 in daemon.engine.plan and
                                   everyone_holds_the_plan(fleet, daemon, tasks), 15.0), daemon.status()

    with Fleet.start(cfg) as fleet:
        daemon = Daemon(settings)
        asyncio.run(scenario(fleet, daemon))
    missing = subprocess.run([exe, "release", "1", "--file", str(tmp_path / "nope.json")],
                             capture_output=True, text=True, timeout=30)
    assert missing.returncode == 2 and "no status file" in missing.stderr
