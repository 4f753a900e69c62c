"""The daemon shell: links in, registry, engine, uploads out, everything into the MCAP log.

This is the one place where the parts meet a real clock and real sockets. It owns no policy of its
own: telemetry decoding and covariance selection are the registry's, deciding is the engine's,
the mission protocol is the client's. What it adds is wiring and lifecycle:

* every message from every link goes to the registry and, raw, to the log;
* each vehicle is asked for the telemetry the daemon needs when it first appears and again after
  a reboot, and again while no position has arrived (real autopilots send little unless asked);
* on each tick it propagates the fleet to now, lets the engine check arrivals and replan, and for
  each changed assignment starts (or replaces) an upload to that vehicle — uploads run
  concurrently, one task per vehicle, so a slow or dead vehicle never delays another;
* the status file and STATUSTEXT tell the operator; SIGHUP reloads tasks (through ``reload``).

Teardown mirrors setup: uploads are cancelled (bounded wait), the log is finished, links closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc import __version__
from gcs_alloc.daemon.engine import AllocationEngine, EngineConfig, EngineDecision, TaskSpec, VehicleInput
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.driver import clear_mission, upload_and_verify, upload_mission
from gcs_alloc.links.mavlink_link import MavlinkLink, Received, open_link
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.writer import McapLogWriter, default_run_name
from gcs_alloc.mission.client import MissionProtocolConfig, TransferFailed, UploadSucceeded
from gcs_alloc.mission.items import HomePolicy
from gcs_alloc.mission.planner import GeoPoint, MissionTemplate, plan_task_mission
from gcs_alloc.telemetry.enums import MavAutopilot
from gcs_alloc.telemetry.propagate import PropagationConfig, propagate
from gcs_alloc.telemetry.registry import RegistryEventKind, VehicleRegistry
from gcs_alloc.telemetry.state import RegistryConfig, VehicleKey

log = logging.getLogger(__name__)

#: Telemetry the daemon asks every vehicle for, in Hz (MAV_CMD_SET_MESSAGE_INTERVAL).
DEFAULT_MESSAGE_RATES_HZ: Mapping[str, float] = {
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 2.0,
    "GLOBAL_POSITION_INT_COV": 2.0,
    "ODOMETRY": 2.0,
    "ESTIMATOR_STATUS": 1.0,
    "MISSION_CURRENT": 1.0,
    "HOME_POSITION": 0.2,
}
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_DATA_STREAM_ALL = 0


class DaemonError(GcsAllocError):
    """The daemon could not start (a port in use, an unwritable log directory, ...)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoTask:
    """A task as configured: geodetic, altitude above home; ``sigma_m`` 1σ per axis or None."""

    id: str
    name: str
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    sigma_m: float | None = None
    #: A full ENU covariance (m²) instead of ``sigma_m``.
    cov_enu_m2: Any = None


@dataclass(frozen=True, slots=True, kw_only=True)
class DaemonSettings:
    """Everything the shell needs; ``gcs_alloc.daemon.config`` builds it from TOML.

    ``origin`` (lat_deg, lon_deg, alt_msl_m) of the local ENU frame; None takes the first
    vehicle's home (its position minus its relative altitude). ``fleet`` None admits every
    vehicle heard; otherwise only those system ids. ``exit_when_done`` stops the daemon once every
    task is done and no upload is running (the demo uses it).
    """

    links: tuple[str, ...]
    tasks: tuple[GeoTask, ...]
    log_dir: Path
    source_system: int = 245
    source_component: int = 190
    fleet: frozenset[int] | None = None
    origin: tuple[float, float, float] | None = None
    engine: EngineConfig = field(default_factory=EngineConfig)
    registry: RegistryConfig = field(default_factory=RegistryConfig)
    propagation: PropagationConfig = field(default_factory=PropagationConfig)
    template: MissionTemplate = field(default_factory=MissionTemplate)
    mission_protocol: MissionProtocolConfig = field(default_factory=MissionProtocolConfig)
    auto_start: bool = False
    verify_uploads: bool = True
    upload_attempts: int = 6
    upload_retry_s: float = 2.0
    status_path: Path | None = None
    message_rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_MESSAGE_RATES_HZ))
    tick_s: float = 0.1
    location_log_period_s: float = 0.5
    exit_when_done: bool = False
    #: MAVLink 2 signing per connection string (gcs_alloc.links.signing.LinkSigning); absent: off.
    link_signing: Mapping[str, Any] = field(default_factory=dict)
    data_stream_rate_hz: int = 4
    #: Cruise speed per system id for the travel-time cost (others: the engine's default).
    vehicle_speeds_m_s: Mapping[int, float] = field(default_factory=dict)


@dataclass(slots=True)
class _UploadState:
    task_id: str | None
    task: asyncio.Task[None] | None = None
    verified: bool = False
    task_seq: int | None = None
    attempts: int = 0
    last_result: str = "pending"


@dataclass(slots=True)
class DaemonStats:
    """Counters for the status file, the log and tests."""

    messages: int = 0
    ignored_sysid: int = 0
    decisions: int = 0
    uploads_started: int = 0
    uploads_succeeded: int = 0
    uploads_failed: int = 0
    upload_retries: int = 0
    stream_requests: int = 0
    tasks_done: int = 0


def _wall_ns(wall_clock: Callable[[], float]) -> int:
    return int(wall_clock() * 1e9)


class Daemon:
    """One running daemon. ``await Daemon(settings).run(stop_event)`` returns an exit status."""

    def __init__(self, settings: DaemonSettings, *, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.settings = settings
        self._clock = clock
        self._wall = wall_clock
        self.stats = DaemonStats()
        self.registry = VehicleRegistry(settings.registry)
        self.frame: LocalFrame | None = None
        self.engine = AllocationEngine(settings.engine, [])
        self._geo_tasks: dict[str, GeoTask] = {t.id: t for t in settings.tasks}
        self._links: list[MavlinkLink] = []
        self._route: dict[int, MavlinkLink] = {}
        self._uploads: dict[int, _UploadState] = {}
        self._requested_at: dict[int, float] = {}
        self._location_logged_at: dict[int, float] = {}
        self._writer: McapLogWriter | None = None
        self._registered: set[str] = set()
        self._decision_id = 0
        self._last_status_s = -math.inf
        self.last_decision: EngineDecision | None = None
        self.decisions: list[EngineDecision] = []
        self._stop: asyncio.Event | None = None
        if settings.origin is not None:
            self._set_frame(LocalFrame(lat_deg=settings.origin[0], lon_deg=settings.origin[1],
                                       alt_m=settings.origin[2]))

    # --- lifecycle ----------------------------------------------------------------------------

    @property
    def log_path(self) -> Path | None:
        return None if self._writer is None else self._writer.path

    async def run(self, stop: asyncio.Event) -> int:
        """Run until ``stop`` is set (or, with ``exit_when_done``, until every task is done)."""
        self._stop = stop
        await self._start()
        try:
            while not stop.is_set():
                self._tick()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), self.settings.tick_s)
        finally:
            await self._teardown()
        return 0

    async def _start(self) -> None:
        # Links first, then the log: a port in use or a bad link leaves nothing behind.
        s = self.settings
        opened: list[MavlinkLink] = []
        try:
            for conn in s.links:
                opened.append(await open_link(conn, source_system=s.source_system,
                                              source_component=s.source_component,
                                              clock=self._clock, signing=s.link_signing.get(conn),
                                              allowed_system_ids=s.fleet))
        except (OSError, GcsAllocError) as exc:
            for link in opened:
                await link.close()
            raise DaemonError(f"link {conn}: {exc}") from None
        try:
            s.log_dir.mkdir(parents=True, exist_ok=True)
            self._writer = McapLogWriter.create_in_dir(
                s.log_dir, default_run_name(datetime.now(UTC)), software_version=__version__)
        except OSError as exc:
            for link in opened:
                await link.close()
            raise DaemonError(f"log directory {s.log_dir}: cannot create a log file ({exc})") from None
        self._writer.start(now_s=self._clock())
        self._writer.register_all(topics.STATIC_TOPICS)
        for link in opened:
            link.add_callback(lambda rec, link=link: self._on_received(link, rec))
            self._links.append(link)
        self._event("start", f"gcs-alloc {__version__}: links {', '.join(s.links)}; "
                             f"{len(s.tasks)} tasks; policy {s.engine.policy}")

    async def _teardown(self) -> None:
        pending = [u.task for u in self._uploads.values() if u.task is not None and not u.task.done()]
        for t in pending:
            t.cancel()
        if pending:
            await asyncio.wait(pending, timeout=2.0)
        for link in self._links:
            await link.close()
        self._write_status(self._clock(), force=True)
        if self._writer is not None:
            self._event("stop", f"stopped after {self.stats.decisions} decisions")
            self._writer.finish(now_s=self._clock())

    def reload(self, tasks: Sequence[GeoTask]) -> list[str]:
        """New task set (SIGHUP): the engine replans on its next tick. Returns changed ids."""
        self._geo_tasks = {t.id: t for t in tasks}
        changed = self.engine.set_tasks(self._task_specs()) if self.frame is not None else []
        self._event("config_reload", f"tasks reloaded; changed: {changed}")
        return changed

    # --- ingest -------------------------------------------------------------------------------

    def _on_received(self, link: MavlinkLink, rec: Received) -> None:
        msg = rec.msg
        now = rec.arrival_s
        self.stats.messages += 1
        if self._writer is not None:
            with contextlib.suppress(GcsAllocError):
                self._writer.write_raw_telemetry(data=bytes(msg.get_msgbuf()), link=str(link.endpoint),
                                                 arrival_monotonic_s=now, msg_name=msg.get_type(),
                                                 log_time_ns=_wall_ns(self._wall), now_s=now)
        sysid = msg.get_srcSystem()
        if self.settings.fleet is not None and sysid not in self.settings.fleet:
            self.stats.ignored_sysid += 1
            return
        self._route[sysid] = link
        self.registry.ingest(msg, now)
        if msg.get_type() == "MISSION_ITEM_REACHED":
            up = self._uploads.get(sysid)
            if up is not None and up.verified and up.task_id is not None and msg.seq == up.task_seq:
                if self.engine.task_done(up.task_id, now):
                    self.stats.tasks_done += 1
                    self._event("task_done", f"vehicle {sysid} reached task {up.task_id}")
        for ev in self.registry.drain_events():
            self._event(ev.kind.value, f"{ev.key}: {ev.detail}")
            if ev.kind in (RegistryEventKind.VEHICLE_APPEARED, RegistryEventKind.VEHICLE_REBOOTED):
                self._request_streams(ev.key.sysid, now)
        if self.frame is None and self.settings.origin is None:
            state = self.registry.state(VehicleKey(sysid, msg.get_srcComponent()), now) \
                if msg.get_type() == "GLOBAL_POSITION_INT" else None
            if state is not None:
                self._set_frame(LocalFrame(lat_deg=state.lat_deg, lon_deg=state.lon_deg,
                                           alt_m=state.alt_msl_m - state.alt_rel_m))

    def _set_frame(self, frame: LocalFrame) -> None:
        self.frame = frame
        self.registry.set_frame(frame)
        self.engine.set_tasks(self._task_specs())

    def _task_specs(self) -> list[TaskSpec]:
        assert self.frame is not None
        out = []
        for t in self._geo_tasks.values():
            enu = self.frame.to_enu_m(t.lat_deg, t.lon_deg, self.frame.alt_m + t.alt_rel_m)
            if t.cov_enu_m2 is not None:
                cov = np.array(t.cov_enu_m2, dtype=float)
            else:
                cov = None if not t.sigma_m else np.eye(3) * t.sigma_m**2
            out.append(TaskSpec(id=t.id, name=t.name, enu_m=np.asarray(enu, dtype=float), cov_enu_m2=cov))
        return out

    def _request_streams(self, sysid: int, now: float) -> None:
        link = self._route.get(sysid)
        if link is None:
            return
        self._requested_at[sysid] = now
        self.stats.stream_requests += 1
        # ArduPilot listens to REQUEST_DATA_STREAM; PX4 and ArduPilot both to SET_MESSAGE_INTERVAL.
        link.send(mavlink2.MAVLink_request_data_stream_message(
            sysid, 1, MAV_DATA_STREAM_ALL, self.settings.data_stream_rate_hz, 1))
        for name, rate in self.settings.message_rates_hz.items():
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
            if msgid is None or rate <= 0:
                continue
            link.send(mavlink2.MAVLink_command_long_message(
                sysid, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msgid), 1e6 / rate, 0, 0, 0, 0, 0))

    # --- the tick -----------------------------------------------------------------------------

    def _eligible(self, now: float) -> list[VehicleInput]:
        out = []
        for key in self.registry.keys():
            if self.settings.fleet is not None and key.sysid not in self.settings.fleet:
                continue
            state = self.registry.state(key, now)
            if state is None:
                # Heard but no position: ask again every few seconds.
                if now - self._requested_at.get(key.sysid, -math.inf) > 3.0:
                    self._request_streams(key.sysid, now)
                continue
            if state.position_enu_m is None or state.sysid_conflict is not None:
                continue
            p = propagate(state, now, self.settings.propagation)
            if p.stale:
                continue
            self._log_location(key, state, now)
            out.append(VehicleInput(sysid=key.sysid, mean_enu_m=np.array(p.position_enu_m),
                                    cov_enu_m2=np.array(p.cov_enu_m2),
                                    covariance_source=p.cov_source.value,
                                    speed_m_s=self.settings.vehicle_speeds_m_s.get(key.sysid)))
        return out

    def _tick(self) -> None:
        now = self._clock()
        if self.frame is not None:
            vehicles = self._eligible(now)
            for tid in self.engine.check_arrivals(vehicles, now):
                self.stats.tasks_done += 1
                self._event("task_done", f"task {tid} reached (within acceptance radius)")
            reason = self.engine.replan_reason(now, [v.sysid for v in vehicles])
            if reason is not None and vehicles:
                self._decide(now, vehicles, reason)
        if self._writer is not None:
            self._writer.poll(now)
        self._write_status(now)
        if (self.settings.exit_when_done and self._stop is not None and self.frame is not None
                and self.engine.tasks and not self.engine.open_tasks() and not self._uploading()):
            self._event("done", "every task is done")
            self._stop.set()

    def _uploading(self) -> bool:
        return any(u.task is not None and not u.task.done() for u in self._uploads.values())

    def _decide(self, now: float, vehicles: Sequence[VehicleInput], reason: str) -> None:
        out = self.engine.decide(now, vehicles, reason)
        self._decision_id += 1
        self.stats.decisions += 1
        self.last_decision = out
        self.decisions.append(out)
        self._log_decision(out, vehicles, now)
        log.info("decision %d (%s):\n%s", self._decision_id, reason, out.table())
        for sysid, (old, new) in sorted(out.changes.items()):
            self._statustext(f"gcs-alloc: vehicle {sysid} -> {new or 'none'} (was {old or 'none'})")
            self._start_upload(sysid, new)

    # --- uploads ------------------------------------------------------------------------------

    def _start_upload(self, sysid: int, task_id: str | None) -> None:
        prev = self._uploads.get(sysid)
        if prev is not None and prev.task is not None and not prev.task.done():
            prev.task.cancel()
        state = _UploadState(task_id=task_id)
        self._uploads[sysid] = state
        state.task = asyncio.get_running_loop().create_task(
            self._upload(sysid, state), name=f"upload {sysid}")

    async def _upload(self, sysid: int, up: _UploadState) -> None:
        s = self.settings
        link = self._route.get(sysid)
        key = next((k for k in self.registry.keys() if k.sysid == sysid), None)
        if link is None or key is None:
            return
        hb = self.registry.heartbeat(key)
        autopilot = int(hb.autopilot) if hb is not None else 0
        ardupilot = autopilot == MavAutopilot.ARDUPILOTMEGA
        t0 = self._clock()
        if up.task_id is None:
            result = await clear_mission(link, sysid, config=s.mission_protocol, clock=self._clock)
            up.last_result = type(result).__name__
            self._log_upload(sysid, None, [], result, 1, t0)
            return
        task = self._geo_tasks[up.task_id]
        state = self.registry.state(key, t0)
        start = GeoPoint(lat_deg=task.lat_deg, lon_deg=task.lon_deg) if state is None else \
            GeoPoint(lat_deg=state.lat_deg, lon_deg=state.lon_deg)
        planned = plan_task_mission(
            task=GeoPoint(lat_deg=task.lat_deg, lon_deg=task.lon_deg, alt_rel_m=task.alt_rel_m),
            start=start, template=s.template, autopilot=autopilot,
            home_alt_amsl_m=self.frame.alt_m if self.frame is not None else 0.0)
        up.task_seq = planned.task_seq
        self.stats.uploads_started += 1
        for attempt in range(1, s.upload_attempts + 1):
            up.attempts = attempt
            if s.verify_uploads:
                res = await upload_and_verify(
                    link, sysid, planned.items,
                    home=HomePolicy.VEHICLE_REPORTS if ardupilot else HomePolicy.COMPARE,
                    config=s.mission_protocol, clock=self._clock)
                ok = res.verified
                final: Any = res.upload if not ok or res.download is None else res.upload
                detail = "" if ok else (
                    f"{len(res.differences)} differences" if res.differences else "not verified")
            else:
                final = await upload_mission(link, sysid, planned.items, config=s.mission_protocol,
                                             clock=self._clock)
                ok = isinstance(final, UploadSucceeded)
                detail = ""
            self.stats.upload_retries += getattr(final, "retries", 0)
            self._log_upload(sysid, up.task_id, planned.items, final, attempt, t0, verified=ok,
                             detail=detail)
            if ok:
                up.verified = True
                up.last_result = "verified" if s.verify_uploads else "accepted"
                self.stats.uploads_succeeded += 1
                if s.auto_start:
                    await self._start_mission(link, sysid)
                return
            retry = isinstance(final, TransferFailed) and final.retry_later or not isinstance(
                final, TransferFailed)
            up.last_result = getattr(getattr(final, "result", None), "name", None) or \
                getattr(getattr(final, "reason", None), "value", "failed")
            if not retry:
                break
            await asyncio.sleep(s.upload_retry_s)
        self.stats.uploads_failed += 1
        self._event("upload_failed", f"vehicle {sysid}: task {up.task_id}: {up.last_result} "
                                     f"after {up.attempts} attempt(s)")
        self._statustext(f"gcs-alloc: upload to {sysid} failed: {up.last_result}")

    async def _start_mission(self, link: MavlinkLink, sysid: int, attempts: int = 10,
                             every_s: float = 1.0) -> bool:
        """Arm and MISSION_START until the vehicle's HEARTBEAT says armed (an autopilot that is
        still booting refuses to arm with TEMPORARILY_REJECTED, so one try is not enough)."""
        key = VehicleKey(sysid, 1)
        for attempt in range(attempts):
            hb = self.registry.heartbeat(key)
            if attempt > 0 and hb is not None and hb.armed:
                return True
            link.send(mavlink2.MAVLink_command_long_message(
                sysid, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
            link.send(mavlink2.MAVLink_command_long_message(
                sysid, 1, MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(every_s)
        hb = self.registry.heartbeat(key)
        if hb is not None and hb.armed:
            return True
        self._event("start_failed", f"vehicle {sysid} did not arm after {attempts} tries")
        return False

    def _statustext(self, text: str) -> None:
        for link in self._links:
            link.send(mavlink2.MAVLink_statustext_message(6, text[:50].encode()))  # MAV_SEVERITY_INFO

    # --- the log and the status file ----------------------------------------------------------

    def _event(self, kind: str, message: str) -> None:
        log.info("%s: %s", kind, message)
        if self._writer is None:
            return
        now = self._clock()
        ns = _wall_ns(self._wall)
        with contextlib.suppress(GcsAllocError):
            self._writer.write(topics.DAEMON_EVENTS, {"kind": kind, "message": message,
                                                      "monotonic_s": now},
                               log_time_ns=ns, publish_time_ns=ns, now_s=now)

    def _log_location(self, key: VehicleKey, state: Any, now: float) -> None:
        if self._writer is None:
            return
        if now - self._location_logged_at.get(key.sysid, -math.inf) < self.settings.location_log_period_s:
            return
        self._location_logged_at[key.sysid] = now
        ns = _wall_ns(self._wall)
        msg = topics.location_fix_message(
            timestamp_ns=ns, frame_id=f"vehicle_{key.sysid}", lat_deg=state.lat_deg,
            lon_deg=state.lon_deg, alt_m=state.alt_msl_m, cov_enu_m2=state.cov_local_enu_m2)
        topic = topics.vehicle_location_topic(key.sysid, key.compid)
        if topic.name not in self._registered:
            self._writer.register(topic)
            self._registered.add(topic.name)
        self._writer.write(topic, msg, log_time_ns=ns, publish_time_ns=ns, now_s=now)

    def _log_decision(self, out: EngineDecision, vehicles: Sequence[VehicleInput], now: float) -> None:
        if self._writer is None:
            return
        from gcs_alloc.daemon import logging_records

        ns = _wall_ns(self._wall)
        for topic, message in logging_records.decision_messages(
                decision_id=self._decision_id, now_s=now, out=out, vehicles=vehicles,
                engine=self.engine, frame=self.frame, geo_tasks=self._geo_tasks):
            self._writer.write(topic, message, log_time_ns=ns, publish_time_ns=ns, now_s=now)

    def _log_upload(self, sysid: int, task_id: str | None, items: Sequence[Any], result: Any,
                    attempt: int, t0: float, *, verified: bool = False, detail: str = "") -> None:
        if self._writer is None:
            return
        from gcs_alloc.daemon import logging_records

        now = self._clock()
        ns = _wall_ns(self._wall)
        message = logging_records.upload_message(
            sysid=sysid, task_id=task_id, items=items, result=result, attempt=attempt,
            duration_s=now - t0, verified=verified, detail=detail, now_s=now)
        self._writer.write(topics.UPLOAD_RESULT, message, log_time_ns=ns, publish_time_ns=ns,
                           now_s=now)

    def status(self) -> dict[str, Any]:
        """The current plan as JSON-ready data (what the status file holds)."""
        plan = self.engine.plan
        return {
            "software_version": __version__,
            "updated_unix_s": self._wall(),
            "log_file": str(self.log_path) if self.log_path else None,
            "plan": {str(k): v for k, v in sorted(plan.items())},
            "tasks_open": [t.id for t in self.engine.open_tasks()],
            "tasks_done": sorted(self.engine.done_tasks),
            "uploads": {str(k): {"task": u.task_id, "result": u.last_result, "attempts": u.attempts,
                                 "verified": u.verified} for k, u in sorted(self._uploads.items())},
            "vehicles_heard": sorted({k.sysid for k in self.registry.keys()}),
            "stats": {f: getattr(self.stats, f) for f in self.stats.__dataclass_fields__},
        }

    def _write_status(self, now: float, force: bool = False) -> None:
        path = self.settings.status_path
        if path is None or (not force and now - self._last_status_s < 1.0):
            return
        self._last_status_s = now
        tmp = path.with_suffix(path.suffix + ".tmp")
        try:
            tmp.write_text(json.dumps(self.status(), indent=1))
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("status file %s: %s", path, exc)
