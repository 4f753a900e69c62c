"""The mock fleet on real UDP sockets, talked to by pymavlink's codec as a plain GCS would.

The GCS binds its port first (port 0: no collisions with tests running alongside), then the
fleet is started to send there, as PX4 SITL sends to a GCS listening with udpin.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import (
    DEFAULT_HOME,
    Flavour,
    Fleet,
    LinkFaults,
    LocalFrame,
    VehicleFaults,
    default_fleet,
)

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]


class UdpGcs:
    """A GCS on one UDP socket: ``udpin:127.0.0.1:PORT`` with pymavlink's codec."""

    def __init__(self, sock: socket.socket | None = None) -> None:
        self.sock = sock or _bound()
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.peers: dict[int, tuple[str, int]] = {}

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any, sysid: int) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peers[sysid])

    def recv(self, timeout_s: float) -> Iterator[Any]:
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            r, _, _ = select.select([self.sock], [], [], left)
            if not r:
                return
            data, addr = self.sock.recvfrom(65535)
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                self.peers.setdefault(m.get_srcSystem(), addr)
                yield m

    def wait_for(self, pred: Callable[[Any], bool], timeout_s: float = 5.0) -> Any:
        for m in self.recv(timeout_s):
            if pred(m):
                return m
        raise AssertionError(f"nothing matching within {timeout_s} s")

    def collect(self, duration_s: float) -> list[Any]:
        return list(self.recv(duration_s))


def _bound() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _consecutive_sockets(n: int) -> list[socket.socket]:
    """n sockets bound to consecutive ports (for the per-vehicle port convention)."""
    for _ in range(50):
        first = _bound()
        base = first.getsockname()[1]
        socks = [first]
        try:
            for k in range(1, n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError("no run of free consecutive ports found")


def _upload(gcs: UdpGcs, sysid: int, items: list[Any], timeout_s: float = 1.0,
            tries: int = 10) -> int:
    """A GCS-side upload with re-sends on timeout; returns the MISSION_ACK result."""
    gcs.send(mavlink2.MAVLink_mission_count_message(sysid, 1, len(items), 0), sysid)
    last_sent: Any = None
    for _ in range(tries * (len(items) + 1)):
        got = None
        for m in gcs.recv(timeout_s):
            if m.get_srcSystem() == sysid and m.get_type() in (
                    "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"):
                got = m
                break
        if got is None:  # timeout: re-send what we sent last
            if last_sent is None:
                gcs.send(mavlink2.MAVLink_mission_count_message(sysid, 1, len(items), 0), sysid)
            else:
                gcs.send(last_sent, sysid)
            continue
        if got.get_type() == "MISSION_ACK":
            return int(got.type)
        last_sent = items[got.seq]
        gcs.send(last_sent, sysid)
    raise AssertionError("upload did not finish")


def _download(gcs: UdpGcs, sysid: int, legacy: bool = False) -> list[Any]:
    gcs.send(mavlink2.MAVLink_mission_request_list_message(sysid, 1, 0), sysid)
    cnt = gcs.wait_for(lambda m: m.get_type() == "MISSION_COUNT" and m.get_srcSystem() == sysid)
    out = []
    want = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
    for seq in range(cnt.count):
        req = (mavlink2.MAVLink_mission_request_message if legacy
               else mavlink2.MAVLink_mission_request_int_message)(sysid, 1, seq, 0)
        gcs.send(req, sysid)
        out.append(gcs.wait_for(lambda m: m.get_type() == want and m.seq == seq))
    gcs.send(mavlink2.MAVLink_mission_ack_message(sysid, 1, 0, 0), sysid)
    return out


def _items(sysid: int, n: int) -> list[Any]:
    frame = LocalFrame(DEFAULT_HOME)
    out = []
    for seq in range(n):
        g = frame.to_geo(10.0 * seq, 5.0 * seq, 0.0)
        out.append(mavlink2.MAVLink_mission_item_int_message(
            sysid, 1, seq, 6, 22 if seq == 0 else 16, int(seq == 0), 1, 0.0, 2.0, 0.0, 0.0,
            round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), 10.0 + seq, 0))
    return out


@pytest.fixture
def gcs() -> Iterator[UdpGcs]:
    g = UdpGcs()
    yield g
    g.close()


def test_px4_streams_and_mission_round_trip(gcs):
    with Fleet.start(default_fleet(1, base_port=gcs.port, boot_time_s=0.0, seed=3)) as fleet:
        hb = gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.autopilot, hb.type) == (1, 1, 12, 2)
        gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT")
        items = _items(1, 4)
        assert _upload(gcs, 1, items) == 0
        back = _download(gcs, 1)
        fields = ("seq", "frame", "command", "param1", "param2", "x", "y", "z")
        sent = [[getattr(m, f) for f in fields] for m in items]
        sent[0][4] = 0.0  # PX4 keeps no param2 of a takeoff (parse_mavlink_mission_item)
        assert [[getattr(m, f) for f in fields] for m in back] == sent
        assert len(fleet.vehicle(1).mission_items) == 4


def test_ardupilot_is_silent_until_asked_and_reads_back_by_its_rules(gcs):
    with Fleet.start(default_fleet(1, base_port=gcs.port, flavour=Flavour.ARDUPILOT,
                                   boot_time_s=0.0)):
        assert {m.get_type() for m in gcs.collect(1.2)} == {"HEARTBEAT"}
        gcs.send(mavlink2.MAVLink_request_data_stream_message(1, 1, 0, 4, 1), 1)  # ALL at 4 Hz
        got = gcs.collect(1.1)
        kinds = {m.get_type() for m in got}
        assert {"GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "EKF_STATUS_REPORT"} <= kinds
        assert "ODOMETRY" not in kinds
        items = _items(1, 3)
        assert _upload(gcs, 1, items) == 0
        back = _download(gcs, 1, legacy=True)
        assert back[0].x == pytest.approx(DEFAULT_HOME.lat_deg, abs=1e-5)  # seq 0 is home (float32)
        assert [m.frame for m in back[1:]] == [3, 3]  # 6 read back as 3
        assert [m.z for m in back[1:]] == [11.0, 12.0]


def test_ardupilot_no_space_while_booting(gcs):
    with Fleet.start(default_fleet(1, base_port=gcs.port, flavour=Flavour.ARDUPILOT,
                                   boot_time_s=30.0)):
        gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT")
        gcs.send(mavlink2.MAVLink_mission_count_message(1, 1, 2, 0), 1)
        ack = gcs.wait_for(lambda m: m.get_type() == "MISSION_ACK")
        assert ack.type == 4  # MAV_MISSION_NO_SPACE


def test_vehicle_k_sends_to_base_port_plus_k_minus_1():
    socks = _consecutive_sockets(3)
    gcss = [UdpGcs(s) for s in socks]
    try:
        with Fleet.start(default_fleet(3, base_port=gcss[0].port)):
            for k, g in enumerate(gcss, start=1):
                hb = g.wait_for(lambda m: m.get_type() == "HEARTBEAT")
                assert hb.get_srcSystem() == k
                assert all(m.get_srcSystem() == k for m in g.collect(0.3))
    finally:
        for g in gcss:
            g.close()


def test_router_mode_shares_one_port_and_routes_by_target_system(gcs):
    with Fleet.start(default_fleet(3, router_port=gcs.port)):
        seen = {m.get_srcSystem() for m in gcs.collect(1.2) if m.get_type() == "HEARTBEAT"}
        assert seen == {1, 2, 3}
        gcs.send(mavlink2.MAVLink_mission_request_list_message(2, 1, 0), 2)
        counts = [m for m in gcs.collect(0.5) if m.get_type() == "MISSION_COUNT"]
        assert [m.get_srcSystem() for m in counts] == [2]


def test_upload_survives_a_lossy_link_both_ways(gcs):
    lossy = LinkFaults(loss_probability=0.3)
    cfg = default_fleet(1, base_port=gcs.port, boot_time_s=0.0, seed=11,
                        faults=VehicleFaults(uplink=lossy, downlink=lossy))
    with Fleet.start(cfg) as fleet:
        gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s=10)
        items = _items(1, 6)
        assert _upload(gcs, 1, items, timeout_s=0.3, tries=40) == 0
        assert [i.z for i in fleet.vehicle(1).mission_items] == [m.z for m in items]
        c = fleet.vehicle(1).counters()
        assert c["downlink_dropped"] > 0 and c["uplink_dropped"] > 0


def test_downlink_loss_and_silence_through_the_api(gcs):
    cfg = default_fleet(1, base_port=gcs.port, seed=5, rates_hz={"GLOBAL_POSITION_INT": 100.0},
                        faults=VehicleFaults(downlink=LinkFaults(loss_probability=0.5)))
    with Fleet.start(cfg) as fleet:
        gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT")
        v = fleet.vehicle(1)
        before = v.counters()
        got = gcs.collect(1.0)
        after = v.counters()
        # ~100 sent at 100 Hz (fewer if a loaded machine makes the fleet skip periods), half lost:
        # judged against what the vehicle says it sent and dropped, not against the clock.
        sent = after["sent"] - before["sent"]  # datagrams that left the fault model
        dropped = after["downlink_dropped"] - before["downlink_dropped"]
        assert sent + dropped >= 40
        assert 0.3 <= dropped / (sent + dropped) <= 0.7
        assert abs(len(got) - sent) <= 5  # every one not dropped arrived (± those in flight)
        assert sum(1 for m in got if m.get_type() == "GLOBAL_POSITION_INT") >= 0.8 * sent
        v.set_faults(VehicleFaults())
        v.silence(duration_s=1.0)
        sent_then = v.counters()["sent"]
        gcs.collect(0.8)  # the window; what arrives in it left before (a loaded reader lags)
        # Judged by the vehicle's own count, not by arrival times: nothing left it while silent
        # (one datagram may have been on its way out as the silence began) ...
        assert v.counters()["sent"] - sent_then <= 1
        # ... and once the silence is over it speaks again.
        assert gcs.wait_for(lambda m: True, timeout_s=3.0) is not None
        assert gcs.wait_for(lambda m: v.counters()["sent"] > sent_then + 5, timeout_s=3.0)


def test_reported_positions_scatter_around_the_truth(gcs):
    cfg = default_fleet(1, base_port=gcs.port, seed=8, rates_hz={"GLOBAL_POSITION_INT": 200.0},
                        cov_enu_m2=((4.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)))
    with Fleet.start(cfg) as fleet:
        got = [m for m in gcs.collect(1.5) if m.get_type() == "GLOBAL_POSITION_INT"]
        truth = fleet.vehicle(1).truth()
    frame = LocalFrame(DEFAULT_HOME)
    enu = np.array([frame.to_enu(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3) for m in got])
    assert len(enu) > 100  # ~300 sent; fewer if a loaded machine makes the fleet skip periods
    assert np.allclose(enu.mean(axis=0), truth.enu_m, atol=0.4)
    assert enu[:, 0].var() == pytest.approx(4.0, rel=0.35)
    assert enu[:, 1].var() == pytest.approx(1.0, rel=0.35)


def test_speedup_flies_a_mission_faster_than_real_time(gcs):
    with Fleet.start(default_fleet(1, base_port=gcs.port, speedup=20.0, boot_time_s=0.0)) as fleet:
        gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT")
        assert _upload(gcs, 1, _items(1, 3)) == 0
        t0 = time.monotonic()
        gcs.send(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 1)
        gcs.send(mavlink2.MAVLink_command_long_message(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0), 1)
        # ~11 m climb + ~22 m at 5 m/s: ~10 simulated s, ~0.5 wall s at 20x.
        got: list[Any] = []
        for m in gcs.recv(10.0):
            got.append(m)
            if sum(1 for g in got if g.get_type() == "MISSION_ITEM_REACHED") == 3:
                break
        wall_s = time.monotonic() - t0
        acks = [(a.command, a.result) for a in got if a.get_type() == "COMMAND_ACK"]
        assert acks == [(400, 0), (300, 0)]
        reached = [m.seq for m in got if m.get_type() == "MISSION_ITEM_REACHED"]
        assert reached == [0, 1, 2], [m.get_type() for m in got]
        # The flight needs ~10 simulated seconds; at 20x it takes well under 5 wall seconds.
        assert wall_s < 5.0
        assert fleet.vehicle(1).truth().sim_time_s > 10.0


def test_a_seeded_fleet_replays_the_same_noise():
    def first_positions(seed: int) -> list[tuple[int, int, int]]:
        g = UdpGcs()
        try:
            with Fleet.start(default_fleet(1, base_port=g.port, seed=seed,
                                           rates_hz={"GLOBAL_POSITION_INT": 20.0})):
                got = [m for m in g.collect(0.8) if m.get_type() == "GLOBAL_POSITION_INT"]
        finally:
            g.close()
        return [(m.lat, m.lon, m.alt) for m in got[:10]]

    a, b, c = first_positions(42), first_positions(42), first_positions(43)
    assert len(a) == 10 and a == b and a != c


def _fleet_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "sitl-mock-fleet"]


def test_clean_shutdown_leaves_no_threads_or_sockets(gcs):
    fds_before = len(os.listdir("/proc/self/fd"))
    fleet = Fleet.start(default_fleet(5, router_port=gcs.port))
    assert len(_fleet_threads()) == 1 and fleet.running
    assert len(os.listdir("/proc/self/fd")) > fds_before
    fleet.stop()
    fleet.stop()  # idempotent
    assert _fleet_threads() == []
    assert len(os.listdir("/proc/self/fd")) == fds_before


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cli_prints_endpoints_serves_and_exits_0_on_signal(sig):
    socks = _consecutive_sockets(2)
    gcss = [UdpGcs(s) for s in socks]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock.cli", "--vehicles", "2", "--base-port",
         str(gcss[0].port), "--flavour", "ardupilot", "--seed", "4"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(2)]
        assert f"127.0.0.1:{gcss[0].port}" in lines[0] and "ardupilot" in lines[0]
        assert f"udpin:127.0.0.1:{gcss[1].port}" in lines[1]
        for k, g in enumerate(gcss, start=1):
            assert g.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5.0).get_srcSystem() == k
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for g in gcss:
            g.close()
