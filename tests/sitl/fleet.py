"""Real autopilot fleets and a real `gcs-alloc run` process, for the `sitl` tests.

A :class:`RealFleet` is N instances of one autopilot's SITL (ArduCopter: TCP 5760 + 10·i, sysid
i + 1; PX4 SIH: the daemon listens on UDP 14540 + i, sysid i + 1), each with its own home.
:class:`Operator` is a second GCS (pymavlink), as a person at QGroundControl or MAVProxy would be:
on ArduPilot it takes the instance's SERIAL1 (TCP 5762 + 10·i), on PX4 the instance's GCS link
(UDP 18570 + i). :class:`DaemonProcess` runs `gcs-alloc run --config` as a user does
and reads its status file and MCAP log (also after a SIGKILL: the log is read as a stream).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import ardupilot_sitl
import px4_sitl

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
HOME = (47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = 111_320.0


def offset(east_m: float, north_m: float, base: tuple[float, float, float] = HOME
           ) -> tuple[float, float]:
    """(lat, lon) ``east_m``/``north_m`` from ``base`` (flat earth: fine over 100 m)."""
    lat = base[0] + north_m / M_PER_DEG_LAT
    lon = base[1] + east_m / (M_PER_DEG_LAT * math.cos(math.radians(base[0])))
    return lat, lon


def distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    north = (a[0] - b[0]) * M_PER_DEG_LAT
    east = (a[1] - b[1]) * M_PER_DEG_LAT * math.cos(math.radians(a[0]))
    return math.hypot(north, east)


def skip_reason(autopilot: str) -> str | None:
    return ardupilot_sitl.skip_reason() if autopilot == "ardupilot" else px4_sitl.skip_reason()


PX4_BATTERY = {"SIM_BAT_DRAIN": 1200.0}


class RealFleet:
    """``n`` instances of ``autopilot``'s SITL, vehicle k (sysid k) ``homes[k-1]`` east/north
    of :data:`HOME` in metres."""

    def __init__(self, autopilot: str, homes_en_m: Sequence[tuple[float, float]],
                 workdir: Path, px4_params: dict[str, float] | None = None,
                 vehicle_params: dict[int, dict[str, float]] | None = None,
                 start_after_s: dict[int, float] | None = None) -> None:
        """``vehicle_params``: more parameters of one vehicle, by system id (either autopilot);
        ``start_after_s``: a vehicle (by system id) started that long after the others (it
        boots while they are ready)."""
        self.autopilot = autopilot
        self.start_after_s = dict(start_after_s or {})
        self._timers: list[Any] = []
        self.homes = [offset(e, n) for e, n in homes_en_m]
        self.instances: list[Any] = []
        for i, (lat, lon) in enumerate(self.homes):
            wd = workdir / f"{autopilot}-{i}"
            wd.mkdir(parents=True, exist_ok=True)
            if autopilot == "ardupilot":
                self.instances.append(ardupilot_sitl.ArduCopterSitl(
                    i, home=(lat, lon, HOME[2], 0.0), workdir=wd,
                    params=(vehicle_params or {}).get(i + 1)))
            else:
                # SIH's default battery is empty in a minute (SIM_BAT_DRAIN 60 s down to
                # SIM_BAT_MIN_PCT 50 %); gcs-alloc learns that and sends vehicles home, as it
                # should. Test fleets fly a 20-minute battery unless a test says otherwise.
                self.instances.append(px4_sitl.Px4Sitl(
                    i, home=(lat, lon, HOME[2]), workdir=wd,
                    params={**PX4_BATTERY, **(px4_params or {}),
                            **(vehicle_params or {}).get(i + 1, {})}))

    def __enter__(self) -> RealFleet:
        import threading

        try:
            for k, inst in enumerate(self.instances, start=1):
                if k in self.start_after_s:
                    timer = threading.Timer(self.start_after_s[k], inst.start)
                    timer.daemon = True
                    timer.start()
                    self._timers.append(timer)
                else:
                    inst.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        for timer in self._timers:
            timer.cancel()
            timer.join()
        for inst in self.instances:
            inst.stop()

    @property
    def links(self) -> list[str]:
        return [inst.endpoint for inst in self.instances]

    def operator_endpoint(self, sysid: int) -> str:
        if self.autopilot == "ardupilot":
            return f"tcp:127.0.0.1:{5762 + 10 * (sysid - 1)}"
        # PX4's GCS link listens on 18570 + i (and sends to 14550 until a GCS talks to it).
        return f"udpout:127.0.0.1:{18570 + self.instances[sysid - 1].instance}"

    def log_tails(self) -> str:
        return "\n".join(f"--- {inst!r}\n{inst.log_tail(15)}" for inst in self.instances)


@dataclass(frozen=True)
class Task:
    id: str
    east_m: float
    north_m: float
    alt_rel_m: float = 10.0

    @property
    def lat_lon(self) -> tuple[float, float]:
        return offset(self.east_m, self.north_m)


def write_config(path: Path, fleet: RealFleet, tasks: Iterable[Task], *, auto_start: bool = True,
                 extra_daemon: str = "", extra: str = "", end_action: str = "hold",
                 extra_replan: str = "") -> Path:
    """A daemon config for ``fleet``: allowlist of its sysids, origin at :data:`HOME`;
    ``extra``: more tables (TOML) before the tasks; ``extra_*``: more keys of that table."""
    logs = path.parent / "logs"
    logs.mkdir(exist_ok=True)
    lines = [
        "links = [" + ", ".join(f'"{e}"' for e in fleet.links) + "]",
        "[daemon]",
        f"auto_start = {'true' if auto_start else 'false'}",
        "start_timeout_s = 150.0",
        "verify_after_upload = true",
        f'log_dir = "{logs}"',
        f'status_file = "{path.parent / "status.json"}"',
        extra_daemon,
        "[fleet]",
        'mode = "allowlist"',
        "system_ids = [" + ", ".join(str(i + 1) for i in range(len(fleet.instances))) + "]",
        "[frame]",
        'origin = "home"',
        f"lat_deg = {HOME[0]}", f"lon_deg = {HOME[1]}", f"alt_msl_m = {HOME[2]}",
        "[mission]",
        "takeoff_alt_rel_m = 10.0",
        "acceptance_radius_m = 2.0",
        f'end_action = "{end_action}"',
        "[replan]",
        "period_s = 5.0",
        "min_improvement = 0.05",
        "min_dwell_s = 5.0",
        extra_replan,
        "[telemetry]",
        "staleness_timeout_s = 5.0",
        extra,
    ]
    for t in tasks:
        lat, lon = t.lat_lon
        lines += ["[[tasks]]", f'id = "{t.id}"', f"lat_deg = {lat:.9f}", f"lon_deg = {lon:.9f}",
                  f"alt_rel_m = {t.alt_rel_m}"]
    path.write_text("\n".join(lines) + "\n")
    return path


class DaemonProcess:
    """`gcs-alloc run --config FILE` as a child process."""

    def __init__(self, config: Path) -> None:
        self.config = config
        self.status_path = config.parent / "status.json"
        self.log_dir = config.parent / "logs"
        self.started_s = time.monotonic()
        self._old_logs = set(self.log_dir.glob("*.mcap")) if self.log_dir.exists() else set()
        self._out = open(config.parent / f"daemon-{int(time.time() * 1000)}.out", "w")
        self.proc = subprocess.Popen(
            [str(BIN / "gcs-alloc"), "run", "--config", str(config), "--log-level", "info"],
            stdout=self._out, stderr=subprocess.STDOUT)
        self.output_path = Path(self._out.name)

    def status(self) -> dict[str, Any]:
        try:
            return json.loads(self.status_path.read_text())
        except (OSError, ValueError):
            return {}

    def wait_for(self, what: str, cond: Callable[[dict[str, Any]], bool], timeout_s: float,
                 poll_s: float = 1.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"the daemon exited ({self.proc.returncode}) while waiting "
                                     f"for {what}:\n{self.output()[-3000:]}")
            st = self.status()
            if st and cond(st):
                return st
            time.sleep(poll_s)
        raise AssertionError(f"no {what} within {timeout_s:g} s; status:\n"
                             f"{json.dumps(self.status(), indent=1)[:4000]}\n"
                             f"daemon output tail:\n{self.output()[-3000:]}")

    def output(self) -> str:
        self._out.flush()
        return self.output_path.read_text(errors="replace")

    def events(self) -> list[dict[str, Any]]:
        """Every /daemon/events record of this run's log(s), in order (stream reader: works
        after SIGKILL)."""
        return self.topic("/daemon/events")

    def topic(self, name: str) -> list[dict[str, Any]]:
        """Every record of topic ``name`` in this run's log(s), in order (stream reader: works
        after SIGKILL)."""
        from mcap.records import Channel, Message
        from mcap.stream_reader import StreamReader  # the real mcap library

        out: list[dict[str, Any]] = []
        for log in sorted(set(self.log_dir.glob("*.mcap")) - self._old_logs):
            channels: dict[int, str] = {}
            with open(log, "rb") as fh:
                try:
                    for rec in StreamReader(fh, skip_magic=False).records:
                        if isinstance(rec, Channel):
                            channels[rec.id] = rec.topic
                        elif isinstance(rec, Message) and channels.get(rec.channel_id) == name:
                            out.append(json.loads(rec.data))
                except Exception:  # noqa: BLE001 - a killed writer's last chunk is cut short
                    pass
        return out

    def tracks(self, min_rel_alt_m: float = 2.0) -> dict[int, list[tuple[float, float, float]]]:
        """Each vehicle's (monotonic s, lat, lon) from every GLOBAL_POSITION_INT the daemon
        logged (/telemetry/raw) while it was at least ``min_rel_alt_m`` above home: its flight."""
        import base64

        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        out: dict[int, list[tuple[float, float, float]]] = {}
        for rec in self.topic("/telemetry/raw"):
            if rec.get("msg_name") != "GLOBAL_POSITION_INT":
                continue
            for msg in parser.parse_buffer(base64.b64decode(rec["data_b64"])) or []:
                if msg.get_type() == "GLOBAL_POSITION_INT" and \
                        msg.relative_alt >= min_rel_alt_m * 1000:
                    out.setdefault(msg.get_srcSystem(), []).append(
                        (float(rec["arrival_monotonic_s"]), msg.lat * 1e-7, msg.lon * 1e-7))
        return out

    def batteries(self) -> dict[int, list[tuple[float, int, bool]]]:
        """Each vehicle's BATTERY_STATUS percentage over time from the daemon's log: (monotonic
        s, battery_remaining, armed by its latest HEARTBEAT)."""
        import base64

        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        armed: dict[int, bool] = {}
        out: dict[int, list[tuple[float, int, bool]]] = {}
        for rec in self.topic("/telemetry/raw"):
            if rec.get("msg_name") not in ("BATTERY_STATUS", "HEARTBEAT"):
                continue
            for msg in parser.parse_buffer(base64.b64decode(rec["data_b64"])) or []:
                sysid = msg.get_srcSystem()
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1 \
                        and msg.autopilot != 8:
                    armed[sysid] = bool(msg.base_mode & 128)
                elif msg.get_type() == "BATTERY_STATUS" and msg.id == 0 \
                        and 0 <= msg.battery_remaining <= 100:
                    out.setdefault(sysid, []).append((float(rec["arrival_monotonic_s"]),
                                                      int(msg.battery_remaining),
                                                      armed.get(sysid, False)))
        return out

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._out.close()
        return self.proc.returncode

    def __enter__(self) -> DaemonProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def kinds(events: Sequence[dict[str, Any]], kind: str) -> list[str]:
    return [e["message"] for e in events if e.get("kind") == kind]


class Operator:
    """A second GCS on one vehicle (pymavlink), as the operator's QGC or MAVProxy would be."""

    def __init__(self, endpoint: str, sysid: int) -> None:
        from pymavlink import mavutil

        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(endpoint, source_system=255, source_component=190)
        self.mav = self.conn.mav

    def close(self) -> None:
        self.stop_sticks()
        self.conn.close()

    def start_sticks(self) -> None:
        """MANUAL_CONTROL at 20 Hz, sticks centred (a joystick in QGC): PX4 refuses a manual
        mode in flight without a manual control source."""
        import threading

        if getattr(self, "_sticks", None) is not None:
            return
        stop = threading.Event()

        def run() -> None:
            k = 0
            while not stop.is_set():
                self.mav.manual_control_send(self.sysid, 0, 0, 500, 0, 0)
                if k % 20 == 0:
                    self.heartbeat()
                k += 1
                stop.wait(0.05)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        self._sticks = (stop, thread)
        time.sleep(1.0)

    def stop_sticks(self) -> None:
        sticks = getattr(self, "_sticks", None)
        if sticks is not None:
            sticks[0].set()
            sticks[1].join(2)
            self._sticks = None

    def recv(self, types: Sequence[str], timeout_s: float,
             cond: Callable[[Any], bool] = lambda m: True) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=list(types), blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == self.sysid and cond(m):
                return m
        return None

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(6, 8, 0, 0, 4)

    def set_mode(self, custom_mode: int, sub_mode: int = 0) -> int | None:
        """MAV_CMD_DO_SET_MODE with a custom mode (ArduPilot: the number; PX4: main, sub)."""
        for confirmation in range(3):  # resent as the command protocol says
            self.heartbeat()
            self.mav.command_long_send(self.sysid, 1, 176, confirmation, 1, custom_mode, sub_mode,
                                       0, 0, 0, 0)
            ack = self.recv(["COMMAND_ACK"], 3.0,
                            lambda m: m.command == 176 and m.target_system in (0, 255))
            if ack is not None:
                return int(ack.result)
        return None

    def position(self, timeout_s: float = 5.0) -> tuple[float, float] | None:
        self.heartbeat()  # a UDP GCS link sends to whoever talked to it last
        # ArduPilot streams nothing on a link until a GCS asks (MAV_DATA_STREAM_POSITION, 4 Hz).
        self.mav.request_data_stream_send(self.sysid, 1, 6, 4, 1)
        m = self.recv(["GLOBAL_POSITION_INT"], timeout_s, lambda m: m.lat != 0)
        return None if m is None else (m.lat * 1e-7, m.lon * 1e-7)

    def upload(self, items: Sequence[tuple[int, int, float, float, float]],
               timeout_s: float = 20.0) -> int | None:
        """Upload (frame, command, lat, lon, alt) items with the mission protocol; the ACK type."""
        self.heartbeat()
        self.mav.mission_count_send(self.sysid, 1, len(items), 0)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 2.0,
                          lambda m: getattr(m, "target_system", 255) == 255)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                return int(m.type)
            frame, command, lat, lon, alt = items[m.seq]
            self.mav.mission_item_int_send(self.sysid, 1, m.seq, frame, command, int(m.seq == 0),
                                           1, 0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), alt, 0)
        return None
