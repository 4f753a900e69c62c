"""A TCP link that drops and reconnects: the daemon asks its vehicle for telemetry again."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import DaemonSettings

pytestmark = pytest.mark.integration


def test_requests_are_sent_again_after_a_tcp_reconnect(tmp_path: Path):
    # A tiny TCP "autopilot" (as ArduPilot SITL serves MAVLink on TCP): it sends HEARTBEATs,
    # counts the stream requests it gets, and drops the first connection after a while.
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    requests_per_connection: list[int] = []
    t0 = 0.0

    async def vehicle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        count = 0
        requests_per_connection.append(0)
        me = len(requests_per_connection) - 1
        loop = asyncio.get_running_loop()
        t_end = loop.time() + (1.5 if me == 0 else 30.0)
        try:
            while loop.time() < t_end:
                hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3)
                writer.write(hb.pack(mav))
                # It keeps reporting its position across connections (no reboot: the boot clock
                # goes on), so only the reconnect itself can make the daemon ask again.
                boot_ms = int((loop.time() - t0) * 1000) + 1000
                pos = mavlink2.MAVLink_global_position_int_message(
                    boot_ms, 470000000, 80000000, 400000, 0, 0, 0, 0, 65535)
                writer.write(pos.pack(mav))
                await writer.drain()
                try:
                    data = await asyncio.wait_for(reader.read(4096), 0.2)
                except TimeoutError:
                    continue
                if not data:
                    break
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() in ("REQUEST_DATA_STREAM", "COMMAND_LONG"):
                        count += 1
                        requests_per_connection[me] = count
        finally:
            writer.close()

    async def scenario() -> None:
        nonlocal t0
        t0 = asyncio.get_running_loop().time()
        server = await asyncio.start_server(vehicle, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        settings = DaemonSettings(links=(f"tcp:127.0.0.1:{port}",), tasks=(), log_dir=tmp_path,
                                  origin=(47.0, 8.0, 400.0), fleet=frozenset({1}))
        daemon = Daemon(settings)
        stop = asyncio.Event()
        run = asyncio.create_task(daemon.run(stop))
        loop = asyncio.get_running_loop()
        t_end = loop.time() + 20.0
        while loop.time() < t_end and not (len(requests_per_connection) >= 2
                                            and requests_per_connection[1] > 0):
            await asyncio.sleep(0.1)
        stop.set()
        await asyncio.wait_for(run, 10.0)
        server.close()
        await server.wait_closed()

    asyncio.run(scenario())
    assert len(requests_per_connection) >= 2, requests_per_connection
    assert requests_per_connection[0] > 0 and requests_per_connection[1] > 0, requests_per_connection
