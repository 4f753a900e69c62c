"""Our mission client against a vehicle-side implementation we did not write: MAVSDK 4.

MAVSDK-Python 4 is a native binding (libcmavsdk.so, no mavsdk_server). As a vehicle it is an
AUTOPILOT-type Mavsdk with ``server_component()``, ``MissionRawServer`` (the vehicle side of the
mission protocol) and ``TelemetryServer``. Our side: the UDP link adapter and the mission driver
with a real clock, over loopback. Known MAVSDK vehicle quirks (ARCHITECTURE.md): it freezes on an
upload after an empty one (we never send one: clear is MISSION_CLEAR_ALL), ignores legacy
MISSION_ITEM, needs exactly one current item, and calls itself MAV_AUTOPILOT_GENERIC.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import pytest

from gcs_alloc.links import (
    MavlinkLink,
    clear_mission,
    download_mission,
    open_link,
    upload_and_verify,
    upload_mission,
)
from gcs_alloc.mission import (
    ClearSucceeded,
    DownloadSucceeded,
    GeoPoint,
    MavAutopilot,
    MissionItem,
    MissionTemplate,
    UploadSucceeded,
    compare_missions,
    plan_task_mission,
)

pytestmark = pytest.mark.integration

VEHICLE_SYSTEM = 42
GCS_SYSTEM, GCS_COMPONENT = 250, 190
HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594


def _load_mavsdk() -> Any:
    """Import MAVSDK and make one native instance, or skip saying exactly why not."""
    try:
        import mavsdk
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    except (ImportError, OSError) as exc:  # OSError: libcmavsdk.so cannot be loaded
        pytest.skip(f"MAVSDK cannot be imported here: {type(exc).__name__}: {exc}")
    try:
        probe = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        probe.destroy()
    except (OSError, RuntimeError, AttributeError) as exc:
        pytest.skip(
            f"MAVSDK {mavsdk.__version__} imported but cannot run: {type(exc).__name__}: {exc}"
        )
    return mavsdk


@dataclass
class MavsdkVehicle:
    sdk: Any
    missions: asyncio.Queue[tuple[Any, Any]]
    clears: asyncio.Queue[int]
    telemetry: Any
    heartbeat: asyncio.Future[Any] | None = None


async def _start_vehicle(connection_url: str) -> tuple[MavsdkVehicle, list[asyncio.Task[None]]]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
    from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync

    config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
    config.system_id = VEHICLE_SYSTEM
    sdk = Mavsdk(config)
    await sdk.add_any_connection(connection_url)
    server = await sdk.server_component()
    mission_server = MissionRawServerAsync(server)
    telemetry = TelemetryServerAsync(server)
    missions: asyncio.Queue[tuple[Any, Any]] = asyncio.Queue()
    clears: asyncio.Queue[int] = asyncio.Queue()

    async def watch_missions() -> None:
        async for result, plan in mission_server.subscribe_incoming_mission():
            await missions.put((result, plan))

    async def watch_clears() -> None:
        async for value in mission_server.subscribe_clear_all():
            await clears.put(value)

    tasks = [asyncio.create_task(watch_missions()), asyncio.create_task(watch_clears())]
    await asyncio.sleep(0)  # let the subscriptions register before anything arrives
    return MavsdkVehicle(sdk=sdk, missions=missions, clears=clears, telemetry=telemetry), tasks


async def _stop(vehicle: MavsdkVehicle, tasks: list[asyncio.Task[None]], link: MavlinkLink) -> None:
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    vehicle.sdk.destroy()
    await link.close()


@contextlib.asynccontextmanager
async def vehicle_and_link() -> AsyncIterator[tuple[MavsdkVehicle, MavlinkLink]]:
    """MAVSDK vehicle sending to our ``udpin`` link (the way PX4 SITL talks to a GCS)."""
    link = await open_link(
        "udpin:127.0.0.1:0", source_system=GCS_SYSTEM, source_component=GCS_COMPONENT
    )
    address = link.local_address
    assert address is not None
    heartbeat: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

    def catch_heartbeat(received: Any) -> None:  # MAVSDK sends its first one at once, then 1 Hz
        msg = received.msg
        if (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcSystem() == VEHICLE_SYSTEM
            and not heartbeat.done()
        ):
            heartbeat.set_result(msg)

    link.add_callback(catch_heartbeat)
    vehicle, tasks = await _start_vehicle(f"udpout://127.0.0.1:{address[1]}")
    vehicle.heartbeat = heartbeat
    try:
        yield vehicle, link
    finally:
        await _stop(vehicle, tasks, link)


def run_with_vehicle(scenario: Callable[[MavsdkVehicle, MavlinkLink], Awaitable[None]]) -> None:
    """Skip (saying why) if MAVSDK cannot run; else run ``scenario`` against a fresh vehicle."""
    _load_mavsdk()

    async def main() -> None:
        async with vehicle_and_link() as (vehicle, link):
            await asyncio.wait_for(scenario(vehicle, link), 30.0)

    asyncio.run(main())


async def _first(link: MavlinkLink, kind: str, timeout_s: float = 5.0) -> Any:
    queue = link.subscribe()
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            received = await asyncio.wait_for(queue.get(), max(0.0, deadline - time.monotonic()))
            msg = received.msg
            if (
                msg.get_type() == kind
                and msg.get_srcSystem() == VEHICLE_SYSTEM
                and msg.get_srcComponent() == 1
            ):
                return msg
    finally:
        link.unsubscribe(queue)


def _as_tuple(item: Any) -> tuple[Any, ...]:
    """MAVSDK's or our item as comparable fields (NaN made comparable)."""
    fields = (
        "seq",
        "frame",
        "command",
        "current",
        "autocontinue",
        "param1",
        "param2",
        "param3",
        "param4",
        "x",
        "y",
        "z",
        "mission_type",
    )
    values = []
    for name in fields:
        value = getattr(item, name)
        if isinstance(value, float) and math.isnan(value):
            value = "nan"
        elif isinstance(value, int):  # bools and IntEnums too
            value = int(value)
        values.append(value)
    return tuple(values)


async def _plan_from_vehicle(vehicle: MavsdkVehicle, link: MavlinkLink) -> tuple[MissionItem, ...]:
    """Plan from what the vehicle says: its autopilot (HEARTBEAT) and position (telemetry)."""
    from mavsdk.plugins.telemetry_server import Heading, Position, VelocityNed

    assert vehicle.heartbeat is not None
    heartbeat = await asyncio.wait_for(vehicle.heartbeat, 5.0)
    assert heartbeat.get_srcComponent() == 1
    waiting = asyncio.create_task(_first(link, "GLOBAL_POSITION_INT"))
    await asyncio.sleep(0)
    await vehicle.telemetry.publish_position(
        Position(
            latitude_deg=HOME_LAT_DEG,
            longitude_deg=HOME_LON_DEG,
            absolute_altitude_m=488.0,
            relative_altitude_m=0.0,
        ),
        VelocityNed(0.0, 0.0, 0.0),
        Heading(90.0),
    )
    position = await waiting
    start = GeoPoint(
        lat_deg=position.lat * 1e-7,
        lon_deg=position.lon * 1e-7,
        alt_rel_m=position.relative_alt * 1e-3,
    )
    assert heartbeat.autopilot == MavAutopilot.GENERIC  # MAVSDK's vehicle: no ArduPilot home item
    planned = plan_task_mission(
        task=GeoPoint(lat_deg=HOME_LAT_DEG + 0.0009, lon_deg=HOME_LON_DEG - 0.0004, alt_rel_m=30.0),
        start=start,
        template=MissionTemplate(
            takeoff_alt_rel_m=15.0, acceptance_radius_m=3.0, loiter_time_s=4.0
        ),
        autopilot=heartbeat.autopilot,
    )
    assert planned.items[0].x == round(HOME_LAT_DEG * 1e7)
    return planned.items


def test_upload_to_mavsdk_vehicle_arrives_exactly_as_sent() -> None:
    run_with_vehicle(_upload_to_mavsdk_vehicle_arrives_exactly_as_sent)


async def _upload_to_mavsdk_vehicle_arrives_exactly_as_sent(
    vehicle: MavsdkVehicle, link: MavlinkLink
) -> None:
    items = await _plan_from_vehicle(vehicle, link)
    event = await upload_mission(link, VEHICLE_SYSTEM, items)
    assert isinstance(event, UploadSucceeded), event
    assert event.item_count == len(items) and event.attempts == 1
    result, plan = await asyncio.wait_for(vehicle.missions.get(), 5.0)
    assert result.name == "SUCCESS"
    assert [_as_tuple(i) for i in plan.mission_items] == [_as_tuple(i) for i in items]
    assert link.stats.bad_packets == 0


def test_download_from_mavsdk_vehicle_matches_the_upload() -> None:
    run_with_vehicle(_download_from_mavsdk_vehicle_matches_the_upload)


async def _download_from_mavsdk_vehicle_matches_the_upload(
    vehicle: MavsdkVehicle, link: MavlinkLink
) -> None:
    items = await _plan_from_vehicle(vehicle, link)
    assert isinstance(await upload_mission(link, VEHICLE_SYSTEM, items), UploadSucceeded)
    event = await download_mission(link, VEHICLE_SYSTEM)
    assert isinstance(event, DownloadSucceeded), event
    assert compare_missions(items, event.items) == []
    assert [_as_tuple(i) for i in event.items] == [_as_tuple(i) for i in items]
    verified = await upload_and_verify(link, VEHICLE_SYSTEM, items)
    assert verified.verified and isinstance(verified.upload, UploadSucceeded)


def test_clear_then_upload_again_does_not_freeze_mavsdk() -> None:
    run_with_vehicle(_clear_then_upload_again_does_not_freeze_mavsdk)


async def _clear_then_upload_again_does_not_freeze_mavsdk(
    vehicle: MavsdkVehicle, link: MavlinkLink
) -> None:
    items = await _plan_from_vehicle(vehicle, link)
    assert isinstance(await upload_mission(link, VEHICLE_SYSTEM, items), UploadSucceeded)
    assert isinstance(await clear_mission(link, VEHICLE_SYSTEM), ClearSucceeded)
    await asyncio.wait_for(vehicle.clears.get(), 5.0)
    empty = await download_mission(link, VEHICLE_SYSTEM)
    assert isinstance(empty, DownloadSucceeded) and empty.items == ()
    second = await upload_mission(link, VEHICLE_SYSTEM, items[:2])
    assert isinstance(second, UploadSucceeded), second
    back = await download_mission(link, VEHICLE_SYSTEM)
    assert isinstance(back, DownloadSucceeded) and compare_missions(items[:2], back.items) == []


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def test_our_udpout_link_to_a_listening_mavsdk_vehicle() -> None:
    """The other direction: MAVSDK listens (udpin), we send first from an ephemeral port."""
    _load_mavsdk()
    asyncio.run(asyncio.wait_for(_udpout_scenario(), 30.0))


async def _udpout_scenario() -> None:
    port = _free_udp_port()
    vehicle, tasks = await _start_vehicle(f"udpin://127.0.0.1:{port}")
    link = await open_link(
        f"udpout:127.0.0.1:{port}", source_system=GCS_SYSTEM, source_component=GCS_COMPONENT
    )
    try:
        items = plan_task_mission(
            task=GeoPoint(lat_deg=HOME_LAT_DEG, lon_deg=HOME_LON_DEG, alt_rel_m=20.0),
            start=GeoPoint(lat_deg=HOME_LAT_DEG, lon_deg=HOME_LON_DEG),
            template=MissionTemplate(),
            autopilot=MavAutopilot.GENERIC,
        ).items
        event = await upload_mission(link, VEHICLE_SYSTEM, items)
        assert isinstance(event, UploadSucceeded), event
        _, plan = await asyncio.wait_for(vehicle.missions.get(), 5.0)
        assert [_as_tuple(i) for i in plan.mission_items] == [_as_tuple(i) for i in items]
    finally:
        await _stop(vehicle, tasks, link)
