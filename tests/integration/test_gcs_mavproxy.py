"""The operator's GCS is MAVProxy 1.8.75 (from PyPI): gcs-alloc beside it, as a user runs them.

::

    mock fleet (udp, one port) ──master──▶ MAVProxy ──out──▶ gcs-alloc  link 1 (udpin D)
                                           │   ▲     ──out──▶ operator GCS A (a socket the test reads)
                                           │   │     ──out──▶ operator GCS B
                                           └master (udpout G) ◀── gcs-alloc link 2 (udpin G)

MAVProxy sends what its masters send to every ``--out``, and what comes in on an ``--out`` only
to a master (``process_mavlink``: the master of the message's target, else the first): an
``--out`` never hears another ``--out``. So a component on an ``--out`` (gcs-alloc's link 1,
where it talks to the vehicles) is heard by the vehicles only; for the operator's GCS on another
``--out`` to hear gcs-alloc's HEARTBEAT and STATUSTEXT, gcs-alloc is also one of MAVProxy's masters
(link 2). MAVProxy does not print gcs-alloc's STATUSTEXT itself (it shows its target vehicle's
only); the GCSs on its outputs get them, chunks and all.

Checked: both operator sockets get gcs-alloc's HEARTBEAT (MAV_TYPE_GCS, its default ids) at ~1 Hz and
every STATUSTEXT it told, a long one in MAVLink 2 chunks reassembled; MAVProxy's own mission and
parameter fetches, sent again and again while gcs-alloc uploads and reads back, complete ("Received
7 parameters", the uploaded mission listed); gcs-alloc's uploads verify; MAVProxy reports no
fence breach for the ArduPilot vehicle it follows (sitl_mock's SYS_STATUS bits); what GCS A sends
into its output reaches neither B nor A again.

Run headless as an operator would script it: ``mavproxy.py --master=udpin:127.0.0.1:F
--master=udpout:127.0.0.1:G --out=udp:127.0.0.1:D --out=udp:127.0.0.1:A --out=udp:127.0.0.1:B
--target-system=1 --state-basedir=DIR`` with commands on stdin (``--daemon`` or
``--non-interactive`` would stop it reading them); no --map or --console, so no wxPython.
"""

from __future__ import annotations

import asyncio
import dataclasses
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

import daemon_harness as harness
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.daemon.runner import Daemon, HoldReason
from gcs_alloc.daemon.settings import DaemonSettings
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import HoldPolicy
from sitl_mock import Flavour, Fleet, MissionItem, default_fleet

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
OURS = (DaemonSettings.__dataclass_fields__["source_system"].default,
        DaemonSettings.__dataclass_fields__["source_component"].default)  # gcs-alloc's own ids
OTHER_GCS = 200  # operator GCS A's own system id


class MavProxy:
    """``mavproxy.py`` as a child process: commands on its stdin, every stdout line kept."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, str(MAVPROXY), *args], cwd=cwd,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, args=(self.proc.stdout,), daemon=True)
        self._reader.start()

    def _read(self, stream: IO[str] | None) -> None:
        assert stream is not None
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(command + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass  # it exited: the assertions on its output say so

    def said(self, pattern: str) -> list[str]:
        return [line for line in list(self.lines) if re.search(pattern, line)]

    def stop(self) -> str:
        """End of input ends MAVProxy's shell and MAVProxy with it; SIGTERM if it lingers."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._reader.join(timeout=5)
        return "\n".join(self.lines)


class TimedListener(harness.GcsListener):
    """An operator GCS socket that also keeps when each message came."""

    def __init__(self) -> None:
        super().__init__()
        self.times: list[float] = []
        self.mavproxy: tuple[str, int] | None = None  # where MAVProxy's output sends from
        self._codec = mavlink2.MAVLink(None, srcSystem=OTHER_GCS, srcComponent=190)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.mavproxy = (str(addr[0]), int(addr[1]))
        before = len(self.messages)
        super().datagram_received(data, addr)
        self.times.extend([time.monotonic()] * (len(self.messages) - before))

    def say(self, text: str) -> None:
        """Send a HEARTBEAT and a STATUSTEXT back into MAVProxy's output, as a GCS there would."""
        assert self.transport is not None and self.mavproxy is not None
        for msg in (mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
                    mavlink2.MAVLink_statustext_message(6, text.encode())):
            self.transport.sendto(msg.pack(self._codec), self.mavproxy)

    def from_system(self, sysid: int) -> list[Any]:
        return [m for m in self.messages if m.get_srcSystem() == sysid]

    def ours(self, kind: str, since_s: float = 0.0, until_s: float = float("inf")) -> list[Any]:
        return [m for t, m in zip(self.times, self.messages, strict=True)
                if since_s <= t < until_s and m.get_type() == kind
                and (m.get_srcSystem(), m.get_srcComponent()) == OURS]

    def our_texts(self) -> list[str]:
        keep = self.messages
        self.messages = [m for m in keep if (m.get_srcSystem(), m.get_srcComponent()) == OURS]
        try:
            return self.statustexts()
        finally:
            self.messages = keep


def someone_elses_mission(cfg: Any) -> list[MissionItem]:
    """Two waypoints 60 m east of home: another GCS's upload (the daemon's has more items)."""
    lat, lon = cfg.home.lat_deg, cfg.home.lon_deg + 0.0008
    wp = MissionItem(seq=0, frame=6, command=16, x_int=round(lat * 1e7), y_int=round(lon * 1e7),
                     z=30.0, current=1)
    return [wp, dataclasses.replace(wp, seq=1, x_int=wp.x_int + 100, current=0)]


def test_the_operators_gcs_hears_gcs_alloc_through_mavproxy_and_their_traffic_crosses(tmp_path):
    base = harness.free_udp_base(3)
    fleet_port, daemon_port, announce_port = base, base + 1, base + 2
    # Vehicle 1 (MAVProxy's target) ArduCopter, vehicle 2 PX4, behind one port as behind a router.
    cfg = default_fleet(2, router_port=fleet_port, flavour=Flavour.ARDUPILOT, boot_time_s=1.0,
                        spacing_m=20.0)
    cfg = dataclasses.replace(cfg, vehicles=(
        cfg.vehicles[0], dataclasses.replace(cfg.vehicles[1], flavour=Flavour.PX4)))
    tasks = harness.tasks_at(cfg.home, [(-10, -25), (10, -25)])
    home = cfg.home
    settings = DaemonSettings(
        links=(f"udpin:127.0.0.1:{daemon_port}", f"udpin:127.0.0.1:{announce_port}"),
        tasks=tasks, log_dir=tmp_path, fleet=frozenset({1, 2}),
        origin=(home.lat_deg, home.lon_deg, home.alt_msl_m), status_path=tmp_path / "status.json",
        engine=EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05),
        holds=HoldPolicy(mission_check_period_s=1.0))  # read-backs cross MAVProxy's lists
    state = tmp_path / "mavproxy"
    state.mkdir()

    async def scenario(fleet: Fleet) -> dict[str, Any]:
        gcs_a, port_a = await TimedListener.open()
        gcs_b, port_b = await TimedListener.open()
        daemon = Daemon(settings)
        mavproxy: MavProxy | None = None
        try:
            async with harness.Running(daemon) as run:
                # Headless: no --map/--console; stdin stays open for commands (so neither
                # --daemon nor --non-interactive, which stop MAVProxy reading it).
                mavproxy = MavProxy([
                    f"--master=udpin:127.0.0.1:{fleet_port}",
                    f"--master=udpout:127.0.0.1:{announce_port}",
                    f"--out=udp:127.0.0.1:{daemon_port}",
                    f"--out=udp:127.0.0.1:{port_a}", f"--out=udp:127.0.0.1:{port_b}",
                    "--target-system=1", f"--state-basedir={state}"], cwd=tmp_path)
                # MAVProxy's own fetches, again and again while the daemon uploads and verifies.
                # The daemon's link 2 knows MAVProxy once MAVProxy's 1 Hz HEARTBEAT arrives there:
                # what it tells before that reaches no one (UDP), so texts count from then on.
                told_before = None
                t_end = time.monotonic() + 40.0
                while time.monotonic() < t_end and not harness.holds_plan(fleet, daemon, tasks):
                    if told_before is None and gcs_a.ours("HEARTBEAT") and gcs_b.ours("HEARTBEAT"):
                        told_before = len(daemon.told)
                    mavproxy.send("wp list")
                    mavproxy.send("param fetch")
                    await asyncio.sleep(0.5)
                assert harness.holds_plan(fleet, daemon, tasks), (daemon.status(), mavproxy.lines)
                assert await run.until(lambda: bool(gcs_a.ours("HEARTBEAT")
                                                    and gcs_b.ours("HEARTBEAT")), 5.0)
                if told_before is None:
                    told_before = len(daemon.told)
                assert mavproxy.proc.poll() is None, mavproxy.lines
                # The daemon's HEARTBEAT at ~1 Hz, counted over a window at both operator GCSs;
                # meanwhile GCS A talks into its MAVProxy output (only a master may hear it).
                t0 = time.monotonic()
                for _ in range(6):
                    gcs_a.say("operator A here")
                    await asyncio.sleep(1.0)
                window = (t0, time.monotonic())
                # A long text: someone else's mission on vehicle 2 holds it ("... not ours ...").
                fleet.vehicle(2).load_mission(someone_elses_mission(cfg))
                assert await run.until(
                    lambda: HoldReason.MISSION_CHANGED in daemon.holds.get(2, {}), 15.0)
                # MAVProxy lists vehicle 1's mission now: the one gcs-alloc uploaded.
                n_saved = len(mavproxy.said(r"Saved \d+ waypoints"))
                mavproxy.send("wp list")
                assert await run.until(
                    lambda: len(mavproxy.said(r"Saved \d+ waypoints")) > n_saved, 10.0), \
                    mavproxy.lines
                # Its parameter fetch: MAVLink FTP first, which the mock does not serve (as a
                # vehicle without FTP), then PARAM_REQUEST_LIST after FTP's timeout.
                assert await run.until(lambda: bool(mavproxy.said("Received 7 parameters")),
                                       20.0), mavproxy.lines
                await asyncio.sleep(1.5)  # the last STATUSTEXTs on their way
        finally:
            out = mavproxy.stop() if mavproxy is not None else ""
            gcs_a.close()
            gcs_b.close()
        return {"daemon": daemon, "a": gcs_a, "b": gcs_b, "window": window, "out": out,
                "v1_items": len(fleet.vehicle(1).mission_items), "told_before": told_before}

    with Fleet.start(cfg) as fleet:
        got = asyncio.run(scenario(fleet))
    daemon, out = got["daemon"], got["out"]
    # gcs-alloc's uploads verified although MAVProxy's fetches crossed them.
    uploads = daemon.status()["uploads"]
    assert {k: (u["task"], u["verified"]) for k, u in uploads.items() if k == "1"} == \
        {"1": (daemon.engine.plan[1], True)}
    # MAVProxy's own fetches completed: parameters (sitl_mock's ArduCopter set) and the mission
    # gcs-alloc uploaded to vehicle 1 (all its items).
    assert re.search(r"Received 7 parameters", out), out
    saved = [int(n) for n in re.findall(r"Saved (\d+) waypoints", out)]
    assert saved and saved[-1] == got["v1_items"] > 1, out
    assert "fence breach" not in out and "fence present" in out, out
    told = daemon.told[got["told_before"]:]
    assert any(len(t.encode()) > 50 for t in told), told  # one long enough to be chunked
    for gcs in (got["a"], got["b"]):
        beats = gcs.ours("HEARTBEAT", *got["window"])
        seconds = got["window"][1] - got["window"][0]
        assert 0.6 * seconds <= len(beats) <= 1.4 * seconds + 1, len(beats)
        assert all(m.type == 6 for m in beats)  # MAV_TYPE_GCS
        heard = gcs.our_texts()
        missing = [t for t in told if t not in heard]
        assert not missing, f"missing {missing}; heard {heard}"
        assert any(m.id != 0 for m in gcs.ours("STATUSTEXT")), "no chunked STATUSTEXT"
        assert any(t.startswith("gcs-alloc: veh 2 held (mission changed): not ours (")
                   for t in heard), heard
        assert any(re.match(r"gcs-alloc: veh \d -> ", t) for t in heard), heard
        # MAVProxy routes an --out's messages to a master only: not to B, not back to A.
        assert gcs.from_system(OTHER_GCS) == []
    assert "operator A here" not in out and "gcs-alloc" not in out  # nor does it print them
