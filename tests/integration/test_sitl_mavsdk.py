"""The mock checked against a real MAVLink implementation: MAVSDK (native binding, no server).

MAVSDK connects with ``udpin://127.0.0.1:PORT``, finds the vehicle by its HEARTBEAT from
component 1, reads its position, uploads a mission with ``mission_raw`` and downloads it back, for
both flavours. If MAVSDK cannot run here the tests skip and say exactly why.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Awaitable, Callable
from typing import Any

import pytest

from sitl_mock import DEFAULT_HOME, Flavour, Fleet, FlightMode, LocalFrame, default_fleet
from sitl_mock.mavlink_vocab import MissionState

pytestmark = pytest.mark.integration

try:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    _MAVSDK_PROBLEM: str | None = None
except ImportError as exc:  # the package is missing
    _MAVSDK_PROBLEM = f"mavsdk is not importable: {exc!r}"
except OSError as exc:  # the native library does not load (libc, arch)
    _MAVSDK_PROBLEM = f"mavsdk's native library does not load: {exc!r}"

needs_mavsdk = pytest.mark.skipif(_MAVSDK_PROBLEM is not None, reason=_MAVSDK_PROBLEM or "")


def _free_udp_port() -> int:
    # MAVSDK binds the port itself (udpin), so we can only find one that is free now.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 40.0) -> None:
    async def main() -> None:
        await asyncio.wait_for(coro_fn(), timeout_s)
    asyncio.run(main())


async def _connect(sdk: Any, port: int) -> Any:
    await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await sdk.first_autopilot(10.0)
    assert system is not None, "MAVSDK found no autopilot (HEARTBEAT from component 1)"
    return system


def _mission(n: int) -> list[Any]:
    frame = LocalFrame(DEFAULT_HOME)
    items = []
    for seq in range(n):
        g = frame.to_geo(15.0 * seq, 10.0 * seq, 0.0)
        items.append(RawItem(
            seq=seq, frame=6, command=22 if seq == 0 else 16, current=int(seq == 0),
            autocontinue=1, param1=0.0, param2=1.5, param3=0.0, param4=0.0,
            x=round(g.lat_deg * 1e7), y=round(g.lon_deg * 1e7), z=10.0 + seq, mission_type=0))
    return items


def _key(i: Any) -> tuple[Any, ...]:
    return (i.seq, i.frame, i.command, i.autocontinue, i.param1, i.param2, i.param3, i.param4,
            i.x, i.y, i.z, i.mission_type)


@needs_mavsdk
@pytest.mark.parametrize("flavour", list(Flavour))
def test_mavsdk_connects_reads_position_and_round_trips_a_mission(flavour):
    port = _free_udp_port()
    cfg = default_fleet(1, base_port=port, flavour=flavour, boot_time_s=0.0, seed=21,
                        cov_enu_m2=((0.25, 0, 0), (0, 0.25, 0), (0, 0, 1.0)))

    async def scenario() -> None:
        with Fleet.start(cfg) as fleet:
            sdk_cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(sdk_cfg) as sdk:
                system = await _connect(sdk, port)
                tel = TelemetryAsync(system)
                if flavour is Flavour.ARDUPILOT:
                    # ArduPilot streams nothing until asked: MAVSDK's rate setter asks with
                    # MAV_CMD_SET_MESSAGE_INTERVAL, as with a real ArduPilot.
                    await tel.set_rate_position(5.0)
                pos = await anext(tel.subscribe_position())
                truth = fleet.vehicle(1).truth().position
                frame = LocalFrame(truth)
                e, n, u = frame.to_enu(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)
                assert math.hypot(e, n) < 3.0  # sigma 0.5 m per axis: 6 sigma
                assert abs(u) < 6.0
                mission = MissionRawAsync(system)
                items = _mission(4)
                await mission.upload_mission(items)
                back = await mission.download_mission()
        assert len(back) == len(items)
        if flavour is Flavour.PX4:
            # As sent, but the takeoff's params 1-3: PX4 keeps only its yaw (param4;
            # mavlink_mission.cpp, parse_mavlink_mission_item's NAV_TAKEOFF), they read back 0.
            sent = [_key(i) for i in items]
            sent[0] = sent[0][:4] + (0.0, 0.0, 0.0) + sent[0][7:]
            assert [_key(b) for b in back] == sent
        else:
            # ArduCopter's rules (AP_Mission, and real SITL's read-back in
            # tests/data/transcripts): seq 0 is home (frame GLOBAL, MSL), items come back in the
            # plain frame (6 -> 3) and NAV_WAYPOINT keeps param1 only (param2 reads back 0).
            home = fleet.vehicle(1).truth().position
            assert (back[0].frame, back[0].x, back[0].y) == (
                0, round(home.lat_deg * 1e7), round(home.lon_deg * 1e7))
            assert back[0].z == pytest.approx(home.alt_msl_m)
            for b, i in zip(back[1:], items[1:]):
                assert b.frame == 3 and b.seq == i.seq and b.param2 == 0.0
                expected = list(_key(i))
                expected[5] = 0.0  # param2
                assert list(_key(b))[2:] == expected[2:]

    _run(scenario)


@needs_mavsdk
def test_mavsdk_px4_clear_and_mission_progress_in_flight():
    port = _free_udp_port()
    cfg = default_fleet(1, base_port=port, boot_time_s=0.0, speedup=20.0)

    async def scenario() -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        with Fleet.start(cfg) as fleet:
            sdk_cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(sdk_cfg) as sdk:
                system = await _connect(sdk, port)
                mission = MissionRawAsync(system)
                await mission.upload_mission(_mission(3))
                await ActionAsync(system).arm()
                await mission.start_mission()  # PX4: DO_SET_MODE AUTO.MISSION
                async for progress in mission.subscribe_mission_progress():
                    if progress.current == progress.total:
                        break
                truth = fleet.vehicle(1).truth()
                assert truth.mission_state is MissionState.COMPLETE
                assert truth.mode is FlightMode.LOITER  # PX4 holds after the last item
                assert math.dist(truth.enu_m, (30.0, 20.0, 12.0)) < 1.6  # last waypoint
                await mission.clear_mission()
                assert await mission.download_mission() == []

    _run(scenario)
