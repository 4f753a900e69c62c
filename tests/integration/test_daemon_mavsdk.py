"""The daemon gives its mission to a vehicle played by MAVSDK 4 (``MissionRawServer`` and
``TelemetryServer``): a vehicle-side implementation we did not write (issue 4, "Done means").

MAVSDK's vehicle calls itself MAV_AUTOPILOT_GENERIC (no ArduPilot home item), uses only the _INT
mission messages, and needs one item marked current — the planner does that.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from pathlib import Path
from typing import Any

import daemon_harness as harness
import pytest

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.mcaplog.reader import read_finished

pytestmark = pytest.mark.integration

SYSID = 42
HOME = (47.397742, 8.545594, 488.0)


def _mavsdk_or_skip() -> None:
    try:
        import mavsdk  # noqa: F401
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    except (ImportError, OSError) as exc:
        pytest.skip(f"MAVSDK cannot be imported here: {type(exc).__name__}: {exc}")
    try:
        Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT)).destroy()
    except (OSError, RuntimeError, AttributeError) as exc:
        pytest.skip(f"MAVSDK cannot run here: {type(exc).__name__}: {exc}")


def _fields(item: Any) -> tuple[Any, ...]:
    out = []
    for name in ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3",
                 "param4", "x", "y", "z"):
        v = getattr(item, name)
        out.append("nan" if isinstance(v, float) and math.isnan(v) else
                   round(float(v), 4) if isinstance(v, float) else int(v))
    return tuple(out)


async def _scenario(tmp_path: Path) -> tuple[Daemon, Any]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
    from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync
    from mavsdk.plugins.telemetry_server import Heading, Position, VelocityNed

    port = harness.free_udp_base(1)
    task = GeoTask(id="T1", name="north", lat_deg=HOME[0] + 0.0003, lon_deg=HOME[1] + 0.0002,
                   alt_rel_m=20.0)
    daemon = Daemon(DaemonSettings(links=(f"udpin:127.0.0.1:{port}",), tasks=(task,),
                                   log_dir=tmp_path, origin=HOME, fleet=frozenset({SYSID}),
                                   status_path=tmp_path / "status.json"))
    config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
    config.system_id = SYSID
    sdk = Mavsdk(config)
    missions: asyncio.Queue[Any] = asyncio.Queue()
    tasks: list[asyncio.Task[None]] = []
    try:
        await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        server = await sdk.server_component()
        mission_server = MissionRawServerAsync(server)
        telemetry = TelemetryServerAsync(server)

        async def watch() -> None:
            async for result, plan in mission_server.subscribe_incoming_mission():
                await missions.put((result, plan))

        async def publish() -> None:  # a vehicle standing at home, 5 Hz
            while True:
                await telemetry.publish_position(
                    Position(latitude_deg=HOME[0], longitude_deg=HOME[1],
                             absolute_altitude_m=HOME[2], relative_altitude_m=0.0),
                    VelocityNed(0.0, 0.0, 0.0), Heading(0.0))
                await asyncio.sleep(0.2)

        tasks = [asyncio.create_task(watch()), asyncio.create_task(publish())]
        await asyncio.sleep(0)
        async with harness.Running(daemon) as run:
            ok = await run.until(lambda: daemon.status()["uploads"].get(str(SYSID), {})
                                 .get("verified", False), 25.0)
            assert ok, (daemon.status(), daemon.stats)
            result, plan = await asyncio.wait_for(missions.get(), 5.0)
        return daemon, (result, plan)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        sdk.destroy()


def test_a_mavsdk_vehicle_receives_the_daemons_mission(tmp_path: Path) -> None:
    _mavsdk_or_skip()
    daemon, (result, plan) = asyncio.run(asyncio.wait_for(_scenario(tmp_path), 40.0))
    assert result.name == "SUCCESS"
    assert daemon.engine.plan == {SYSID: "T1"}
    uploads = [m.data for m in read_finished(daemon.log_path) if m.topic == "/mission/upload"]
    assert uploads[-1]["verified"] and uploads[-1]["sysid"] == SYSID
    sent = [(it["seq"], it["frame"], it["command"], round(it["x"]), round(it["y"]), round(it["z"], 4))
            for it in uploads[-1]["items"]]
    got = [_fields(i) for i in plan.mission_items]
    assert [(g[0], g[1], g[2], g[8], g[9], g[10]) for g in got] == sent
    # The task waypoint is where the task is.
    wp = next(g for g in got if g[2] == 16)
    assert (wp[8], wp[9]) == (round((HOME[0] + 0.0003) * 1e7), round((HOME[1] + 0.0002) * 1e7))
    assert sum(1 for i in plan.mission_items if i.current) == 1
