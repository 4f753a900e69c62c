"""The live view against the mock fleet: a Foxglove WebSocket client (``foxglove.sdk.v1``)
sees the daemon's channels advertised and gets messages on each; a viewer that never reads
slows nothing down and loses only its own messages."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import struct
import time
from pathlib import Path
from typing import Any

import daemon_harness as harness
import pytest
import websockets

from gcs_alloc.daemon.live import LIVE_EXCLUDED_TOPICS
from gcs_alloc.daemon.runner import Daemon
from gcs_alloc.daemon.settings import LiveSettings
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.schema import schema_errors
from gcs_alloc.supervisor.engine import EngineConfig
from sitl_mock import Fleet, default_fleet

pytestmark = pytest.mark.integration

# foxglove-sdk 0.30 speaks the Foxglove WebSocket protocol (ws-protocol v1's messages) under the
# subprotocol name foxglove.sdk.v1, and refuses foxglove.websocket.v1 (HTTP 400).
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode: subscription id u32, log time u64, payload


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Viewer:
    """A Foxglove WebSocket client that subscribes to every channel advertised to it."""

    def __init__(self) -> None:
        self.channels: dict[int, dict[str, Any]] = {}
        self.by_subscription: dict[int, int] = {}
        self.messages: dict[str, list[dict[str, Any]]] = {}
        self.server_info: dict[str, Any] | None = None

    async def run(self, url: str, stop: asyncio.Event) -> None:
        async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    await self._control(ws, json.loads(frame))
                elif frame[0] == MESSAGE_DATA:
                    sub, _log_time_ns = struct.unpack_from("<IQ", frame, 1)
                    channel = self.channels[self.by_subscription[sub]]
                    self.messages.setdefault(channel["topic"], []).append(json.loads(frame[13:]))

    async def _control(self, ws: Any, msg: dict[str, Any]) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            subs = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                sub = len(self.by_subscription) + 1
                self.by_subscription[sub] = ch["id"]
                subs.append({"id": sub, "channelId": ch["id"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def advertised(self) -> dict[str, dict[str, Any]]:
        return {ch["topic"]: ch for ch in self.channels.values()}


def _recv_exactly(s: socket.socket, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = s.recv(n - len(out))
        assert chunk, "connection closed"
        out += chunk
    return out


def _read_frame(s: socket.socket) -> bytes:
    """One unmasked server frame's payload (no fragmentation: the SDK sends whole frames)."""
    _, length = _recv_exactly(s, 2)
    length &= 0x7F
    if length == 126:
        (length,) = struct.unpack(">H", _recv_exactly(s, 2))
    elif length == 127:
        (length,) = struct.unpack(">Q", _recv_exactly(s, 8))
    return _recv_exactly(s, length)


def _dead_viewer(port: int) -> socket.socket:
    """A viewer that connects, subscribes to the channels advertised to it first, and then never
    reads again (a frozen tab): a raw socket with a tiny receive buffer."""
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
               f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
               ).encode())
    s.settimeout(5.0)
    got = b""
    while b"\r\n\r\n" not in got:
        got += s.recv(1)
    assert b" 101 " in got.split(b"\r\n")[0]
    ids: list[int] = []
    while not ids:
        msg = json.loads(_read_frame(s))
        if msg.get("op") == "advertise":
            ids = [ch["id"] for ch in msg["channels"]]
    body = json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": k}
                                                             for k in ids]}).encode()
    mask = os.urandom(4)
    header = bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(body)) + mask
    s.sendall(header + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    return s


def _drain(s: socket.socket) -> int:
    """Data messages still readable on ``s`` (until the server's close or a quiet second)."""
    s.settimeout(1.0)
    count = 0
    try:
        while True:
            payload = _read_frame(s)
            if payload[:1] == bytes([MESSAGE_DATA]):
                count += 1
    except (TimeoutError, AssertionError, OSError, json.JSONDecodeError, ValueError):
        return count


def test_a_foxglove_client_gets_every_channel_the_daemon_streams(tmp_path: Path):
    base = harness.free_udp_base(3)
    cfg = default_fleet(3, base_port=base, boot_time_s=0.5, spacing_m=20.0)
    tasks = harness.tasks_at(cfg.home, [(-10, 25), (10, 25), (0, -25)])
    port = _free_tcp_port()
    settings = harness.settings_for(
        cfg, tasks, tmp_path, live=LiveSettings(enabled=True, port=port, backlog_messages=64),
        engine=EngineConfig(replan_period_s=1.0, min_dwell_s=0.0, min_improvement=0.05))
    viewer = Viewer()
    dead: list[socket.socket] = []
    tick_gaps: list[float] = []
    status: dict[str, Any] = {}

    async def scenario(daemon: Daemon) -> None:
        async with harness.Running(daemon) as running:
            assert await running.until(lambda: daemon._live is not None, 10.0)
            stop = asyncio.Event()
            client = asyncio.create_task(viewer.run(f"ws://127.0.0.1:{port}", stop))
            dead.append(_dead_viewer(port))
            wanted = {T.ALLOCATION_INPUT.name, T.DECISION.name, T.PLAN_GEOJSON.name,
                      T.SCENE.name, T.TRANSFORMS.name, T.TASKS_GEOJSON.name, T.LOG.name,
                      T.DAEMON_EVENTS.name, T.UPLOAD_RESULT.name}

            def every_channel_heard() -> bool:
                heard = set(viewer.messages)
                per_vehicle = {t for t in heard if t.startswith("/vehicle/")}
                return wanted <= heard and len(per_vehicle) >= 6 and \
                    set(viewer.advertised()) <= heard
            t_last = reloaded = time.monotonic()

            def watch() -> bool:
                nonlocal t_last, reloaded
                now = time.monotonic()
                tick_gaps.append(now - t_last)
                t_last = now
                if T.LOG.name not in viewer.messages and now - reloaded > 1.0:
                    # Events come in bursts (start, uploads) that a late viewer may miss: a
                    # task reload (SIGHUP's work) makes one now.
                    reloaded = now
                    daemon.reload(tasks)
                return every_channel_heard()
            ok = await running.until(watch, 40.0)
            assert ok, (f"heard {sorted(viewer.messages)}; advertised "
                        f"{sorted(viewer.advertised())}")
            # A few more seconds with the dead viewer connected: its backlog overflows.
            t_end = time.monotonic() + 4.0
            await running.until(lambda: watch() and time.monotonic() > t_end, 10.0)
            status.update(daemon.status()["live"])
            stop.set()
            await client

    with Fleet.start(cfg):
        daemon = Daemon(settings)
        asyncio.run(scenario(daemon))
    assert status["running"] and status["clients"] == 2
    assert status["messages_published"] > 0 and status["messages_dropped"] == 0
    # What the dead viewer got: its backlog and what the sockets held, of all it was offered.
    offered = min(c["messages_offered"] for c in status["per_client"].values())
    received = _drain(dead[0])
    dead[0].close()
    print(f"dead viewer: offered {offered}, still readable after the stop {received} "
          f"(backlog {status['backlog_messages_per_client']}); longest loop gap "
          f"{max(tick_gaps):.3f} s")
    assert offered > 0 and received <= offered
    assert viewer.server_info is not None and viewer.server_info["name"] == "gcs-alloc"
    advertised = viewer.advertised()
    assert not LIVE_EXCLUDED_TOPICS & set(advertised)  # raw packets: logged, not streamed
    for topic, ch in advertised.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        known = T.topic_for(topic)
        assert known is not None and ch["schemaName"] == known.schema_name
        for msg in viewer.messages.get(topic, [])[:5]:
            assert schema_errors(msg, json.loads(ch["schema"])) == [], topic
    # The viewer that never read slowed nothing: the loop kept polling (every 0.05 s) on time.
    assert max(tick_gaps) < 1.0, max(tick_gaps)

