"""Starting missions as the firmware wants it, against mock vehicles that boot as the firmware
does (a compressed copy of the real SITL timeline; `make test-sitl` runs the real thing).

ArduCopter: no position for a while ((0, 0) before the EKF origin), arming in GUIDED refused with
"Need Position Estimate" until the EKF uses GPS, never in AUTO, SET_MESSAGE_INTERVAL DENIED for
what it does not send. PX4: no GLOBAL_POSITION_INT until its estimator has a position, a new
mission not startable for a moment. The daemon must start every mission, ask no refused interval
twice, report a vehicle that never becomes armable with why, and fly a mission it finds kept.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.mission.start import StartConfig
from gcs_alloc.supervisor.policy import StartPolicy, StartupPolicy, StreamPolicy
from gcs_alloc.telemetry.codec import RejectReason
from sitl_mock import Flavour, Fleet, default_fleet
from sitl_mock.config import BootProfile
from sitl_mock.constants import FlightMode

pytestmark = pytest.mark.integration
TASKS_ENU = [(-12.0, 20.0), (12.0, 20.0)]
# The real ArduCopter timeline (fix 10 s, home 20 s, pre-arm 24 s, EKF on GPS 42 s), compressed;
# the fix late enough for the daemon to ask for the streams again while it waits (the test asks
# every second: the daemon warms its core before it listens, so it hears the fleet a little late).
ARDUPILOT_BOOT = BootProfile(mission_storage_s=0.5, imu_ok_s=1.0, gps_fix_s=4.0, position_s=4.0,
                             home_s=4.5, prearm_ok_s=5.0, ekf_gps_s=8.0)
# PX4's (GLOBAL_POSITION_INT ~35 s, pre-arm ~36 s, mission checked within 3 s of an upload) / 6.
PX4_BOOT = BootProfile(gps_fix_s=0.2, position_s=5.8, home_s=0.5, prearm_ok_s=6.0,
                       mission_check_s=0.5)


def fleet_config(flavour: Flavour, boot: BootProfile, base: int):
    return default_fleet(2, flavour=flavour, base_port=base, speedup=4.0, seed=3, spacing_m=6.0,
                         boot=boot)


@pytest.mark.parametrize(("flavour", "boot", "steps"), [
    (Flavour.ARDUPILOT, ARDUPILOT_BOOT, "set mode GUIDED, arm, start mission"),
    (Flavour.PX4, PX4_BOOT, "start mission"),
])
def test_every_mission_is_started_with_the_autopilots_sequence(tmp_path: Path, flavour, boot,
                                                               steps) -> None:
    cfg = fleet_config(flavour, boot, harness.free_udp_base(2))
    tasks = harness.tasks_at(cfg.home, TASKS_ENU)
    with Fleet.start(cfg) as fleet:
        daemon = Daemon(harness.settings_for(cfg, tasks, tmp_path, fleet=frozenset({1, 2}),
                                             start=StartPolicy(auto=True),
                                             startup=StartupPolicy(max_wait_s=15.0),
                                             streams=StreamPolicy(rerequest_s=1.0)))

        async def go() -> None:
            async with harness.Running(daemon) as run:
                assert await run.until(lambda: len(daemon.engine.done_tasks) == 2, 60.0), \
                    daemon.status()

        asyncio.run(go())
        truths = [h.truth() for h in fleet]
    status = daemon.status()
    assert all(u["verified"] and u["start"] == "started" for u in status["uploads"].values()), \
        status["uploads"]
    assert all(t.armed and t.mode is FlightMode.AUTO for t in truths)
    started = harness.events(daemon.log_path, "mission_started")
    assert len(started) == 2 and all(steps in e["message"] for e in started), started
    assert not harness.events(daemon.log_path, "start_failed")
    if flavour is Flavour.ARDUPILOT:
        # Asked again while no position came, but a refused interval only once.
        refused = [e["details"] for e in harness.events(daemon.log_path, "interval_refused")]
        pairs = [(d["sysid"], d["message"]) for d in refused]
        assert sorted(pairs) == sorted((s, m) for s in (1, 2) for m in (
            "GLOBAL_POSITION_INT_COV", "ODOMETRY", "ESTIMATOR_STATUS"))
        assert all(d["result"] == 2 for d in refused)  # DENIED
        assert daemon.stats.stream_requests >= 4
        assert status["intervals_refused"]["1"]["ODOMETRY"] == "DENIED"
        # ... and the (0, 0) reports before the fix never became a position.
        counts = daemon.registry.rejection_counts()
        assert counts.get(RejectReason.NO_POSITION, 0) > 0


def test_a_vehicle_that_never_becomes_armable_is_reported_with_why(tmp_path: Path) -> None:
    never = BootProfile(mission_storage_s=0.3, imu_ok_s=0.3, home_s=0.3, prearm_ok_s=0.3,
                        ekf_gps_s=10_000.0)  # STABILIZE is fine, GUIDED never is
    cfg = fleet_config(Flavour.ARDUPILOT, never, harness.free_udp_base(2))
    tasks = harness.tasks_at(cfg.home, TASKS_ENU)
    with Fleet.start(cfg) as fleet:

        async def go() -> tuple[Daemon, list[str]]:
            gcs, gcs_port = await harness.GcsListener.open()  # the operator's GCS
            daemon = Daemon(harness.settings_for(
                cfg, tasks, tmp_path, fleet=frozenset({1, 2}),
                start=StartPolicy(auto=True, exchange=StartConfig(give_up_s=4.0)),
                extra_links=(f"udpout:127.0.0.1:{gcs_port}",)))
            try:
                async with harness.Running(daemon) as run:
                    assert await run.until(
                        lambda: all((u.get("start") or "").startswith("failed")
                                    for u in daemon.status()["uploads"].values())
                        and len(daemon.status()["uploads"]) == 2, 30.0), daemon.status()
                    await asyncio.sleep(0.3)
            finally:
                gcs.close()
            return daemon, gcs.statustexts()

        daemon, heard = asyncio.run(go())
        truths = [h.truth() for h in fleet]
    assert not any(t.armed for t in truths)  # never sent an arm it would refuse
    failed = harness.events(daemon.log_path, "start_failed")
    assert len(failed) == 2
    for e in failed:
        assert "not started after 4 s" in e["message"] and "pre-arm" in e["message"], e
    told = [t for t in daemon.told if "not started" in t]
    assert len(told) == 2 and all(len(t) > 50 for t in told)
    # The operator's GCS gets the whole reason, in MAVLink 2 chunks, not its first 50 bytes.
    assert sorted(t for t in heard if "not started" in t) == sorted(told)


def test_a_kept_mission_the_vehicle_is_not_flying_is_started_after_a_restart(
        tmp_path: Path) -> None:
    cfg = fleet_config(Flavour.ARDUPILOT, BootProfile.short(0.5), harness.free_udp_base(2))
    tasks = harness.tasks_at(cfg.home, TASKS_ENU)
    with Fleet.start(cfg) as fleet:
        first = Daemon(harness.settings_for(cfg, tasks, tmp_path / "1", fleet=frozenset({1, 2}),
                                            start=StartPolicy(auto=False)))

        async def upload_only() -> None:
            async with harness.Running(first) as run:
                assert await run.until(lambda: harness.holds_plan(fleet, first, tasks), 20.0)

        asyncio.run(upload_only())
        assert not any(h.truth().armed for h in fleet)
        second = Daemon(harness.settings_for(cfg, tasks, tmp_path / "2", fleet=frozenset({1, 2}),
                                             start=StartPolicy(auto=True)))

        async def restart() -> None:
            async with harness.Running(second) as run:
                assert await run.until(lambda: len(second.engine.done_tasks) == 2, 40.0), \
                    second.status()

        asyncio.run(restart())
    assert second.stats.uploads_started == 0 and second.stats.missions_already_held == 2
    started = harness.events(second.log_path, "mission_started")
    assert len(started) == 2 and all("kept mission" in e["message"] for e in started)
