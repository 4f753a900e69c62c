"""The daemon shell: links in, registry, engine, uploads out, everything into the MCAP log.

This is the one place where the parts meet a real clock and real sockets. It owns no policy of its
own: telemetry decoding and covariance selection are the registry's, deciding is the engine's,
the mission protocol is the client's. What it adds is wiring and lifecycle:

* every message from every link goes to the registry and, raw, to the log;
* each vehicle is asked for the telemetry the daemon needs when it first appears and again after
  a reboot, and again while no position has arrived (real autopilots send little unless asked);
* before a vehicle's first decision its current mission is read back (the *inventory*): one that
  already is the mission of an open task (compared by meaning with what the planner makes for
  that task) seeds the engine's plan and is not uploaded again — a restart costs no uploads;
* on each tick it brings the fleet to now, lets the engine check arrivals and replan, and
  brings every live vehicle's mission in line with the plan (*reconcile*): an upload (or clear)
  per vehicle whose mission is not the planned one — uploads run concurrently, one asyncio task
  per vehicle, so a slow or dead vehicle never delays another. Timeouts and a vehicle giving up
  mid-upload (OPERATION_CANCELLED, ArduPilot's item timeout) are retried; a refusal (an error
  ACK) is final: reported, and the vehicle is held out for ``upload_failure_hold_s`` so that its
  task goes to another;
* it respects the operator: a vehicle that is armed in a manual mode (HEARTBEAT, decoded per
  autopilot by ``engine.classify_flight_mode``), or whose mission is no longer the one we
  uploaded (MISSION_CURRENT.total changed, or a periodic read-back differs), is *held*: out of
  the allocation, never uploaded to, logged and told, until it is back in an automatic mode (a
  manual hold) or :meth:`Daemon.release` is called;
* the status file and STATUSTEXT tell the operator; a 1 Hz HEARTBEAT (MAV_TYPE_GCS) lets routers
  and GCSs see us; SIGHUP reloads tasks (through ``reload``).

Ticks come every ``tick_s`` and also at once when the set of eligible vehicles may have grown
(a vehicle's startup read finished, or a fix arrived from a vehicle that was not eligible): a
joining vehicle is decided on within one tick's work of the telemetry that made it eligible, not
one or two tick periods later. A tick is cheap when nothing is decided: states are the
registry's cached ones and only their means are brought to now; the covariances are propagated
for a decision only.

Teardown mirrors setup: uploads are cancelled (bounded wait), the log is finished, links closed.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import gc
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc import __version__
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.daemon.settings import DaemonError, DaemonSettings, GeoTask
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.driver import (
    clear_mission,
    download_mission,
    pump,
    run_command,
    upload_and_verify,
    upload_mission,
)
from gcs_alloc.links.mavlink_link import MavlinkLink, Received, open_link
from gcs_alloc.links.statustext import statustext_messages
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.rotating import RotatingLogWriter
from gcs_alloc.mcaplog.writer import default_run_name
from gcs_alloc.mission.client import (
    DownloadSucceeded,
    FailureReason,
    RoundTripEstimate,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.command import CommandAcked, result_name
from gcs_alloc.mission.items import (
    HomePolicy,
    ItemDifference,
    MavCmd,
    MavMissionResult,
    MissionItem,
)
from gcs_alloc.mission.planner import GeoPoint, PlannedMission, plan_task_mission
from gcs_alloc.mission.start import (
    MissionStarted,
    MissionStarter,
    StartFailed,
    StartRefused,
    flies_mission,
)
from gcs_alloc.mission.stored import StorageModel, storage_model_for, verify_readback
from gcs_alloc.supervisor.engine import (
    AllocationEngine,
    EngineDecision,
    FlightModeInfo,
    TaskSpec,
    VehicleInput,
    classify_flight_mode,
)
from gcs_alloc.telemetry.enums import MavAutopilot
from gcs_alloc.telemetry.propagate import is_stale, mean_at, propagate
from gcs_alloc.telemetry.registry import RegistryEventKind, VehicleRegistry
from gcs_alloc.telemetry.state import VehicleKey, VehicleState

log = logging.getLogger(__name__)

MAV_DATA_STREAM_ALL = 0
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_BOOT = 1
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6
UINT16_MAX = 65535


class HoldReason(StrEnum):
    """Why a vehicle is held out of the allocation. Values appear in logs: keep them stable."""

    MANUAL_MODE = "manual_mode"
    """A pilot flies it; ends when it is back in an automatic mode (or on release)."""
    MISSION_CHANGED = "mission_changed"
    """Its mission is no longer the one we uploaded; ends on release."""
    UPLOAD_FAILED = "upload_failed"
    """It refused our mission; ends after ``upload_failure_hold_s`` (or on release)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Hold:
    """One reason a vehicle is out of the allocation; ``until_s`` None: until released."""

    reason: HoldReason
    since_s: float
    detail: str
    until_s: float | None = None


@dataclass(slots=True)
class _UploadState:
    """What we last asked a vehicle to hold (``task_id`` None: an empty mission), and how it went.

    ``items`` are what the vehicle holds once ``ok`` (the mission verified, or cleared);
    ``final`` marks a refusal not to retry; ``ended_s`` when the job ended.
    """

    task_id: str | None
    task: asyncio.Task[None] | None = None
    verified: bool = False
    task_seq: int | None = None
    attempts: int = 0
    last_result: str = "pending"
    items: tuple[MissionItem, ...] = ()
    has_home: bool = False
    ok: bool = False
    final: bool = False
    ended_s: float | None = None
    total_seen: bool = False
    checked_s: float | None = None
    differences: tuple[ItemDifference, ...] = ()
    start_result: str | None = None
    item_reached: bool = False

    @property
    def running(self) -> bool:
        return self.task is not None and not self.task.done()

    @property
    def expected_total(self) -> int:
        """MISSION_CURRENT.total for our mission (it excludes an ArduPilot home item)."""
        return len(self.items) - (1 if self.has_home else 0)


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
    missions_read: int = 0
    missions_already_held: int = 0
    mission_checks: int = 0
    missions_changed: int = 0
    holds: int = 0
    statustexts: int = 0
    log_write_errors: int = 0


def _freeze_heap() -> None:
    """Move every object alive now out of the cyclic garbage collector's reach.

    The daemon's long-lived objects (modules, numba's and scipy's state, the config) are ~10⁵
    objects; a full collection walks them all — about 50 ms on the 2-core test machine, at a
    moment the collector picks, such as in the middle of a decision. Frozen, they are skipped;
    reference counting still frees whatever of them is released later (only a frozen *cycle*
    would stay, and these are created once).
    """
    gc.collect()
    gc.freeze()


def _link_stats(link: MavlinkLink) -> dict[str, Any]:
    """A link's counters as JSON: what it received, garbled, and dropped by reason."""
    st = link.stats
    out: dict[str, Any] = {}
    for name in ("datagrams_received", "bytes_received", "messages_received", "bad_packets",
                 "unknown_messages", "messages_sent", "send_failures", "dropped_no_peer",
                 "queue_overflows", "connects", "unsigned_accepted"):
        if hasattr(st, name):
            out[name] = getattr(st, name)
    rejected = getattr(st, "rejected", None)
    if rejected:
        out["rejected"] = {str(getattr(k, "value", k)): v for k, v in dict(rejected).items()}
    return out


def _wall_ns(wall_clock: Callable[[], float]) -> int:
    return int(wall_clock() * 1e9)


def _retryable(final: Any, verified_differs: bool) -> bool:
    """Is a failed upload worth another attempt? Timeouts, NO_SPACE (ArduPilot booting),
    OPERATION_CANCELLED (the vehicle's own item timeout: a lossy link), a read-back that
    differs. An error ACK that refuses the mission is final."""
    if not isinstance(final, TransferFailed):
        return True  # accepted, but the read-back failed or differed
    if final.retry_later or final.reason is FailureReason.TIMEOUT:
        return True
    return final.result == MavMissionResult.OPERATION_CANCELLED or verified_differs


def _differences_text(diffs: Sequence[ItemDifference], shown: int = 4) -> str:
    """``2 differences: seq 2 param2: sent 2, expected 0, got 5; ...`` for logs and operators."""
    head = "; ".join(d.describe() for d in diffs[:shown])
    more = f"; and {len(diffs) - shown} more" if len(diffs) > shown else ""
    return f"{len(diffs)} difference{'s' if len(diffs) != 1 else ''}: {head}{more}"


def _result_name(final: Any) -> str:
    """MAV_MISSION_RESULT name of a failure's ACK, else its reason (``timeout``, ...)."""
    result = getattr(final, "result", None)
    if result is not None:
        try:
            return MavMissionResult(int(result)).name
        except ValueError:
            return str(result)
    reason = getattr(final, "reason", None)
    return str(getattr(reason, "value", None) or type(final).__name__)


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
        self._writer: RotatingLogWriter | None = None
        self._registered: set[str] = set()
        self._finished_log: Path | None = None
        self._answers: dict[str, str] = {}
        self._connects_seen: dict[int, int] = {}
        self._decision_id = 0
        self._last_status_s = -math.inf
        self._last_heartbeat_s = -math.inf
        self.last_decision: EngineDecision | None = None
        #: The most recent decisions as summaries (``EngineDecision.summary``: no matrices; the
        #: log has them all in full, ``last_decision`` is the latest in full): bounded in number
        #: and in size, so a daemon that runs for days does not grow with every decision (256
        #: full ones were ~27 MiB at 48 vehicles × 40 tasks, ~400 MiB at 200 × 200).
        self.decisions: collections.deque[EngineDecision] = collections.deque(maxlen=256)
        self._stop: asyncio.Event | None = None
        # Set to tick at once (see the module docstring); the vehicles eligible at the last tick.
        self._wake = asyncio.Event()
        self._wake_at_s: float | None = None
        self._eligible_ids: frozenset[int] = frozenset()
        # Startup: each vehicle's mission is read before its first decision.
        self._first_heard_s: float | None = None
        self._first_eligible_s: float | None = None
        self._reading: dict[int, asyncio.Task[None]] = {}
        self._ready: set[int] = set()
        # The operator: holds, flight modes, suspected mission changes, mission checks.
        self._holds: dict[int, dict[HoldReason, Hold]] = {}
        self._modes: dict[int, tuple[FlightModeInfo, bool, int]] = {}
        self._manual_since: dict[int, float] = {}
        self._released_mode: dict[int, int] = {}
        self._suspect: dict[int, str] = {}
        self._checks: dict[int, asyncio.Task[None]] = {}
        # Each vehicle's mission-protocol round trip, shared by all its transfers.
        self._round_trips: dict[int, RoundTripEstimate] = {}
        # Mission starts (auto_start) running, one per vehicle.
        self._starts: dict[int, asyncio.Task[None]] = {}
        # SET_MESSAGE_INTERVAL: one exchange at a time per vehicle (an ACK does not say which
        # message it answers); what a vehicle refused is not asked again until it reboots.
        self._interval_jobs: dict[int, asyncio.Task[None]] = {}
        self._intervals_refused: dict[int, dict[str, str]] = {}
        self.told: list[str] = []
        self._statustext_id = 0
        self._log_error_said_s = -math.inf
        if settings.origin is not None:
            self._set_frame(LocalFrame(lat_deg=settings.origin[0], lon_deg=settings.origin[1],
                                       alt_m=settings.origin[2]))

    # --- lifecycle ----------------------------------------------------------------------------

    @property
    def log_path(self) -> Path | None:
        return self._finished_log if self._writer is None else self._writer.path

    async def run(self, stop: asyncio.Event) -> int:
        """Run until ``stop`` is set (or, with ``exit_when_done``, until every task is done)."""
        self._stop = stop
        await self._start()
        _freeze_heap()
        stopper = asyncio.get_running_loop().create_task(self._wake_on(stop), name="stop watch")
        try:
            while not stop.is_set():
                self._wake.clear()
                self._wake_at_s = None
                self._tick()
                wait_s = self.settings.tick_s
                if self._wake_at_s is not None:
                    wait_s = min(wait_s, max(0.0, self._wake_at_s - self._clock()))
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), wait_s)
        finally:
            stopper.cancel()
            await self._teardown()
        return 0

    async def _wake_on(self, stop: asyncio.Event) -> None:
        await stop.wait()
        self._wake.set()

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
            self._writer = RotatingLogWriter(
                s.log_dir, default_run_name(datetime.now(UTC)), software_version=__version__,
                max_bytes=s.log_max_bytes, max_age_s=s.log_max_age_s)
            self._writer.start(now_s=self._clock())
        except OSError as exc:
            for link in opened:
                await link.close()
            raise DaemonError(f"log directory {s.log_dir}: cannot create a log file ({exc})") from None
        self._writer.register_all(topics.STATIC_TOPICS)
        for link in opened:
            link.add_callback(functools.partial(self._on_received, link))
            self._links.append(link)
        from gcs_alloc.mcaplog import records

        self._event("start", f"gcs-alloc {__version__}: links {', '.join(s.links)}; "
                             f"{len(s.tasks)} tasks; policy {s.engine.policy}",
                    details={records.PIPELINE_DETAILS_KEY: records.pipeline_details(
                        registry=s.registry, propagation=s.propagation, fleet=s.fleet,
                        horizontal=s.engine.horizontal, speeds_m_s=s.vehicle_speeds_m_s)})

    def _jobs(self) -> list[asyncio.Task[None]]:
        jobs = [u.task for u in self._uploads.values() if u.task is not None]
        jobs += list(self._reading.values()) + list(self._checks.values())
        jobs += list(self._starts.values()) + list(self._interval_jobs.values())
        return [t for t in jobs if not t.done()]

    async def _teardown(self) -> None:
        pending = self._jobs()
        for t in pending:
            t.cancel()
        if pending:
            await asyncio.wait(pending, timeout=2.0)
        for link in self._links:
            await link.close()
        self._write_status(self._clock(), force=True)
        if self._writer is not None:
            self._event("stop", f"stopped after {self.stats.decisions} decisions")
            writer, self._writer = self._writer, None  # a job still unwinding logs nothing more
            writer.finish(now_s=self._clock())
            self._finished_log = writer.path

    def reload(self, tasks: Sequence[GeoTask]) -> list[str]:
        """New task set (SIGHUP): the engine replans on its next tick. Returns changed ids."""
        self._geo_tasks = {t.id: t for t in tasks}
        changed = self.engine.set_tasks(self._task_specs()) if self.frame is not None else []
        self._event("config_reload", f"tasks reloaded; changed: {changed}")
        return changed

    # --- the operator -------------------------------------------------------------------------

    @property
    def holds(self) -> dict[int, dict[HoldReason, Hold]]:
        """Vehicles held out of the allocation, with why (a copy)."""
        return {k: dict(v) for k, v in self._holds.items() if v}

    def release(self, sysid: int) -> bool:
        """The operator gives ``sysid`` back: every hold ends, and it rejoins the allocation on
        the next tick (a manual mode it is in now no longer holds it; a new one will). Its
        mission is then made the planned one again. False if it was not held."""
        held = self._holds.pop(sysid, {})
        mode = self._modes.get(sysid)
        if mode is not None:
            self._released_mode[sysid] = mode[2]
        self._manual_since.pop(sysid, None)
        self._suspect.pop(sysid, None)
        up = self._uploads.get(sysid)
        if up is not None and HoldReason.UPLOAD_FAILED in held:
            up.final = False
        if not held:
            return False
        self._event("hold_released", f"vehicle {sysid}: released by the operator "
                                     f"(was held: {', '.join(sorted(held))})")
        self._statustext(f"gcs-alloc: vehicle {sysid} released")
        return True

    def _hold(self, sysid: int, reason: HoldReason, detail: str, now: float,
              until_s: float | None = None) -> None:
        holds = self._holds.setdefault(sysid, {})
        if reason in holds:
            return
        holds[reason] = Hold(reason=reason, since_s=now, detail=detail, until_s=until_s)
        self.stats.holds += 1
        # Hands off: no upload or check runs to a held vehicle.
        up = self._uploads.get(sysid)
        if up is not None and up.running and reason is not HoldReason.UPLOAD_FAILED:
            assert up.task is not None
            up.task.cancel()
            up.ok = False
            up.last_result = "cancelled: vehicle held"
        check = self._checks.pop(sysid, None)
        if check is not None:
            check.cancel()
        self._cancel_start(sysid, "vehicle held")
        self._event("vehicle_held", f"vehicle {sysid}: {reason.value}: {detail}")
        self._statustext(f"gcs-alloc: {sysid} held: {reason.value} {detail}", MAV_SEVERITY_WARNING)

    def _unhold(self, sysid: int, reason: HoldReason, why: str) -> None:
        holds = self._holds.get(sysid, {})
        if holds.pop(reason, None) is None:
            return
        self._event("hold_ended", f"vehicle {sysid}: {reason.value}: {why}")
        self._statustext(f"gcs-alloc: {sysid} back: {why}")
        if not holds:
            self._holds.pop(sysid, None)

    def _held(self, sysid: int) -> bool:
        return bool(self._holds.get(sysid))

    def _on_heartbeat(self, sysid: int, msg: Any, now: float) -> None:
        info = classify_flight_mode(autopilot=int(msg.autopilot), base_mode=int(msg.base_mode),
                                    custom_mode=int(msg.custom_mode))
        armed = bool(int(msg.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)
        custom = int(msg.custom_mode)
        self._modes[sysid] = (info, armed, custom)
        if self._released_mode.get(sysid, custom) != custom:
            del self._released_mode[sysid]  # the mode changed since the release
        piloted = info.manual and (armed or self.settings.holds.manual_when_disarmed)
        if piloted:
            self._manual_since.setdefault(sysid, now)
        else:
            self._manual_since.pop(sysid, None)

    def _update_holds(self, now: float) -> None:
        s = self.settings
        for sysid, holds in list(self._holds.items()):
            hold = holds.get(HoldReason.MANUAL_MODE)
            if hold is not None and sysid not in self._manual_since:
                info = self._modes[sysid][0]
                self._unhold(sysid, HoldReason.MANUAL_MODE, f"in {info.name}")
            hold = holds.get(HoldReason.UPLOAD_FAILED)
            if hold is not None and hold.until_s is not None and now >= hold.until_s:
                up = self._uploads.get(sysid)
                if up is not None:
                    up.final = False
                self._unhold(sysid, HoldReason.UPLOAD_FAILED, "hold time over, trying again")
        if not s.holds.manual_modes:
            return
        for sysid, since in self._manual_since.items():
            if now - since < s.holds.manual_debounce_s or sysid in self._released_mode:
                continue
            if HoldReason.MANUAL_MODE not in self._holds.get(sysid, {}):
                info, armed, _ = self._modes[sysid]
                self._hold(sysid, HoldReason.MANUAL_MODE,
                           f"{info.name}{' armed' if armed else ''}", now)

    # --- ingest -------------------------------------------------------------------------------

    def _on_received(self, link: MavlinkLink, rec: Received) -> None:
        msg = rec.msg
        now = rec.arrival_s
        self.stats.messages += 1
        if self._writer is not None:
            try:
                self._writer.write_raw_telemetry(data=bytes(msg.get_msgbuf()), link=str(link.endpoint),
                                                 arrival_monotonic_s=now, msg_name=msg.get_type(),
                                                 log_time_ns=_wall_ns(self._wall), now_s=now)
            except GcsAllocError as exc:
                self._log_write_failed("raw telemetry", exc, now)
        sysid = msg.get_srcSystem()
        if self.settings.fleet is not None and sysid not in self.settings.fleet:
            self.stats.ignored_sysid += 1
            return
        self._route[sysid] = link
        self.registry.ingest(msg, now)
        kind = msg.get_type()
        if kind == "MISSION_ITEM_REACHED":
            up = self._uploads.get(sysid)
            if up is not None and up.verified and up.task_id is not None and msg.seq == up.task_seq:
                if self.engine.task_done(up.task_id, now):
                    self.stats.tasks_done += 1
                    self._event("task_done", f"vehicle {sysid} reached task {up.task_id}")
                if not up.item_reached:  # the vehicle's own word, even after the position's
                    up.item_reached = True
                    self._event("task_item_reached",
                                f"vehicle {sysid} reached task {up.task_id} "
                                f"(MISSION_ITEM_REACHED seq {msg.seq})",
                                details={"sysid": sysid, "task_id": up.task_id, "seq": msg.seq})
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and \
                int(msg.autopilot) != MAV_AUTOPILOT_INVALID:
            self._on_heartbeat(sysid, msg, now)
            self._read_if_new(VehicleKey(sysid, 1))
        elif (kind == "GLOBAL_POSITION_INT" and sysid in self._ready
              and sysid not in self._eligible_ids and not self._held(sysid)
              and self.registry.conflict(sysid, now) is None):
            self._kick()  # it may be eligible now (a first fix, or back from stale)
        elif kind == "MISSION_CURRENT":
            self._on_mission_current(sysid, msg, now)
        for ev in self.registry.drain_events():
            self._event(ev.kind.value, f"{ev.key}: {ev.detail}")
            if ev.kind in (RegistryEventKind.VEHICLE_APPEARED, RegistryEventKind.VEHICLE_REBOOTED):
                if ev.kind is RegistryEventKind.VEHICLE_REBOOTED:
                    self._intervals_refused.pop(ev.key.sysid, None)  # new firmware, maybe
                self._request_streams(ev.key.sysid, now)
                if self._first_heard_s is None:
                    self._first_heard_s = now
        if self.frame is None and self.settings.origin is None:
            state = self.registry.state(VehicleKey(sysid, msg.get_srcComponent()), now) \
                if kind == "GLOBAL_POSITION_INT" else None
            if state is not None:
                self._set_frame(LocalFrame(lat_deg=state.lat_deg, lon_deg=state.lon_deg,
                                           alt_m=state.alt_msl_m - state.alt_rel_m))

    def _on_mission_current(self, sysid: int, msg: Any, now: float) -> None:
        """MISSION_CURRENT.total is the cheap sign that someone else changed the mission."""
        up = self._uploads.get(sysid)
        if (not self.settings.holds.watch_missions or up is None or not up.ok or up.task_id is None
                or up.running or up.ended_s is None
                or now < up.ended_s + self.settings.holds.total_grace_s):
            return
        total = int(getattr(msg, "total", 0))
        if total == up.expected_total:
            up.total_seen = True
        elif (total not in (0, UINT16_MAX) or up.total_seen) and sysid not in self._suspect:
            # 0 / UINT16_MAX: no mission, or a vehicle that does not fill the field in; only
            # believed from one that has shown our count before.
            self._suspect[sysid] = f"MISSION_CURRENT.total {total}, ours {up.expected_total}"

    def _set_frame(self, frame: LocalFrame) -> None:
        self.frame = frame
        self.registry.set_frame(frame)
        self.engine.set_tasks(self._task_specs())
        self._read_new_vehicles()  # those heard before the frame: their HEARTBEAT came too early

    def _task_specs(self) -> list[TaskSpec]:
        assert self.frame is not None
        out = []
        for t in self._geo_tasks.values():
            enu = self.frame.to_enu_m(t.lat_deg, t.lon_deg, self.frame.alt_m + t.alt_rel_m)
            cov: FloatArray | None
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
            sysid, 1, MAV_DATA_STREAM_ALL, self.settings.streams.data_stream_rate_hz, 1))
        job = self._interval_jobs.get(sysid)
        if job is None or job.done():
            self._interval_jobs[sysid] = asyncio.get_running_loop().create_task(
                self._ask_intervals(sysid, link), name=f"message intervals {sysid}")

    async def _ask_intervals(self, sysid: int, link: MavlinkLink) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each message, one at a time, reading each ACK. A
        refusal (ArduPilot: DENIED for what it never sends; PX4: FAILED) is logged once and not
        asked again; an unanswered one is asked again next time."""
        refused = self._intervals_refused.setdefault(sysid, {})
        config = self.settings.streams.interval_command
        for name, rate in self.settings.streams.message_rates_hz.items():
            msgid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
            if msgid is None or rate <= 0 or name in refused:
                continue
            verdict = await run_command(link, sysid, MavCmd.SET_MESSAGE_INTERVAL,
                                        (float(msgid), 1e6 / rate), config=config,
                                        clock=self._clock)
            if isinstance(verdict, CommandAcked) and not verdict.accepted:
                refused[name] = result_name(verdict.result)
                self._event("interval_refused",
                            f"vehicle {sysid}: SET_MESSAGE_INTERVAL {name} ({msgid}): "
                            f"{result_name(verdict.result)}; not asked again",
                            details={"sysid": sysid, "message": name, "msgid": msgid,
                                     "result": int(verdict.result)})

    # --- the tick -----------------------------------------------------------------------------

    def _eligible(self, now: float) -> list[VehicleState]:
        """The states of the vehicles that take part now (fresh, ready, not held, no conflict)."""
        out = []
        for key in self.registry.keys():  # noqa: SIM118 - a VehicleRegistry, not a dict
            if self.settings.fleet is not None and key.sysid not in self.settings.fleet:
                continue
            state = self.registry.state(key, now)
            if state is None:
                # Heard but no position: ask again every few seconds.
                if now - self._requested_at.get(key.sysid, -math.inf) > self.settings.streams.rerequest_s:
                    self._request_streams(key.sysid, now)
                continue
            if state.position_enu_m is None or state.sysid_conflict is not None:
                continue
            if is_stale(state, now, self.settings.propagation):
                continue
            self._log_location(key, state, now)
            if key.sysid not in self._ready or self._held(key.sysid):
                continue
            out.append(state)
        return out

    def _inputs(self, states: Sequence[VehicleState], now: float) -> list[VehicleInput]:
        """The allocation's input: each state propagated to ``now``, covariance included."""
        out = []
        for state in states:
            p = propagate(state, now, self.settings.propagation)
            out.append(VehicleInput(sysid=state.key.sysid, mean_enu_m=np.array(p.position_enu_m),
                                    cov_enu_m2=np.array(p.cov_enu_m2),
                                    covariance_source=p.cov_source.value,
                                    speed_m_s=self.settings.vehicle_speeds_m_s.get(state.key.sysid)))
        return out

    def _kick(self) -> None:
        """Tick at once: the eligible set may have grown."""
        self._wake.set()

    def _check_reconnects(self, now: float) -> None:
        """A link that (re)connected: ask its vehicles for their telemetry again — an autopilot
        may have forgotten the rates asked on the old connection."""
        for link in self._links:
            seen = self._connects_seen.get(id(link), 0)
            if link.stats.connects > seen:
                self._connects_seen[id(link)] = link.stats.connects
                if seen > 0:
                    routed = sorted(sysid for sysid, lk in self._route.items() if lk is link)
                    self._event("link_reconnected", f"{link.endpoint}: asking {routed} again")
                    for sysid in routed:
                        self._request_streams(sysid, now)

    def _tick(self) -> None:
        now = self._clock()
        self._check_reconnects(now)
        if self.frame is not None:
            self._update_holds(now)
            states = self._eligible(now)
            ids = [st.key.sysid for st in states]
            self._eligible_ids = frozenset(ids)
            plan = self.engine.plan
            means = {st.key.sysid: mean_at(st, now) for st in states if st.key.sysid in plan}
            for tid in self.engine.check_arrivals(means, now):
                self.stats.tasks_done += 1
                self._event("task_done", f"task {tid} reached (within acceptance radius)")
            reason = self.engine.replan_reason(now, ids)
            if reason is not None and states and self._may_decide(now, self._eligible_ids):
                self._decide(now, self._inputs(states, now), reason)
            if self.last_decision is not None:
                self._reconcile(now, ids)
            self._watch_missions(now)
        self._send_heartbeat(now)
        if self._writer is not None:
            self._writer.poll(now)
        self._write_status(now)
        if (self.settings.exit_when_done and self._stop is not None and self.frame is not None
                and self.engine.tasks and not self.engine.open_tasks() and not self._uploading()):
            self._event("done", "every task is done")
            self._stop.set()

    def _may_decide(self, now: float, eligible: frozenset[int]) -> bool:
        """The first decision waits for the fleet to be heard, its missions read and its
        positions in (a real autopilot gives its first position 30 s or more after its first
        HEARTBEAT: deciding on the first vehicle with a fix would hand out tasks one vehicle at
        a time) — at most ``startup_max_wait_s`` after the first vehicle was eligible."""
        if self.last_decision is not None:
            return True
        first = self._first_heard_s
        if first is None:
            return False
        if self._first_eligible_s is None:
            self._first_eligible_s = now
        deadline = max(first, self._first_eligible_s) + self.settings.startup.max_wait_s
        if now >= deadline:
            return True
        # Tick at the deadline that may let it decide (reads finishing kick on their own).
        self._wake_at_s = deadline
        if self.settings.fleet is not None:  # a configured fleet: every member
            return self.settings.fleet <= self._ready and self.settings.fleet <= eligible
        if now - first < self.settings.startup.settle_s:
            self._wake_at_s = first + self.settings.startup.settle_s
            return False
        if any(not t.done() for t in self._reading.values()):
            return False
        return self._ready <= eligible

    def _uploading(self) -> bool:
        return any(u.running for u in self._uploads.values())

    def _decide(self, now: float, vehicles: Sequence[VehicleInput], reason: str) -> None:
        previous_plan = self.engine.plan
        out = self.engine.decide(now, vehicles, reason)
        self._decision_id += 1
        if self._decision_id == 1:
            _freeze_heap()  # what the first decision loaded (compiled kernels, caches) stays
        self.stats.decisions += 1
        self.last_decision = out
        self.decisions.append(out.summary())
        self._log_decision(out, vehicles, now, previous_plan)
        log.info("decision %d (%s):\n%s", self._decision_id, reason, out.table())
        for sysid, (old, new) in sorted(out.changes.items()):
            self._statustext(f"gcs-alloc: vehicle {sysid} -> {new or 'none'} (was {old or 'none'})")

    def _reconcile(self, now: float, sysids: Sequence[int]) -> None:
        """Bring each live, free vehicle's mission in line with the plan (uploads run
        concurrently; a stale or held vehicle is left alone until it is back). A vehicle that
        lost its task to another is cleared; one whose task is done keeps its mission."""
        plan = self.engine.plan
        done = self.engine.done_tasks
        for sysid in sysids:
            hb = self.registry.heartbeat(VehicleKey(sysid, 1))
            if hb is not None and hb.system_status == MAV_STATE_BOOT:
                continue  # ArduPilot refuses uploads (NO_SPACE) until its storage is up
            want = plan.get(sysid)
            up = self._uploads.get(sysid)
            if up is None:
                if want is not None:
                    self._start_upload(sysid, want)
            elif up.task_id != want:
                if want is None and up.task_id in done:
                    continue  # its task is done: it finishes the mission (hold, RTL, land)
                self._start_upload(sysid, want)
            elif (not up.running and not up.ok and not up.final and up.ended_s is not None
                  and now - up.ended_s >= self.settings.uploads.retry_s):
                self._start_upload(sysid, want)  # e.g. it went silent during the last one

    # --- startup: read what each vehicle holds ------------------------------------------------

    def _read_new_vehicles(self) -> None:
        for key in self.registry.keys():  # noqa: SIM118 - a VehicleRegistry, not a dict
            self._read_if_new(key)

    def _read_if_new(self, key: VehicleKey) -> None:
        """Start the startup read of ``key``'s mission, once, as soon as it can be done: on its
        first HEARTBEAT, or when the frame is set if that came later (not on every tick)."""
        sysid = key.sysid
        if sysid in self._ready or sysid in self._reading or self.frame is None:
            return
        if self.settings.fleet is not None and sysid not in self.settings.fleet:
            return
        if self.registry.heartbeat(key) is None or sysid not in self._route:
            return  # its autopilot decides what its missions look like
        if not self.settings.startup.read_missions_first:
            self._ready.add(sysid)
            self._kick()
            return
        self._reading[sysid] = asyncio.get_running_loop().create_task(
            self._read_mission(sysid, key), name=f"read mission {sysid}")

    def _plan_for(self, task_id: str, autopilot: int,
                  start: GeoPoint | None) -> PlannedMission:
        task = self._geo_tasks[task_id]
        if start is None:
            start = GeoPoint(lat_deg=task.lat_deg, lon_deg=task.lon_deg)
        return plan_task_mission(
            task=GeoPoint(lat_deg=task.lat_deg, lon_deg=task.lon_deg, alt_rel_m=task.alt_rel_m),
            start=start, template=self.settings.template, autopilot=autopilot,
            home_alt_amsl_m=self.frame.alt_m if self.frame is not None else 0.0)

    def _round_trip(self, sysid: int) -> RoundTripEstimate:
        return self._round_trips.setdefault(sysid, RoundTripEstimate())

    def _autopilot(self, key: VehicleKey) -> int:
        hb = self.registry.heartbeat(key)
        return int(hb.autopilot) if hb is not None else 0

    def _storage(self, key: VehicleKey) -> StorageModel:
        """What the vehicle's autopilot keeps of an item (its read-back is compared with that)."""
        hb = self.registry.heartbeat(key)
        if hb is None:
            return StorageModel.EXACT
        return storage_model_for(int(hb.autopilot), int(hb.mav_type))

    def _task_held(self, key: VehicleKey,
                   items: Sequence[MissionItem]) -> tuple[str, PlannedMission] | None:
        """The open task whose mission ``items`` are (by meaning; the takeoff item's place is the
        vehicle's own start, so the planner is given that), or None."""
        if not items:
            return None
        autopilot = self._autopilot(key)
        home = HomePolicy.VEHICLE_REPORTS if autopilot == MavAutopilot.ARDUPILOTMEGA else \
            HomePolicy.COMPARE
        takeoff = next((it for it in items if it.command == MavCmd.NAV_TAKEOFF), None)
        start = None if takeoff is None else GeoPoint(lat_deg=takeoff.x * 1e-7,
                                                      lon_deg=takeoff.y * 1e-7)
        for t in self.engine.open_tasks():
            if t.id not in self._geo_tasks:
                continue
            try:
                planned = self._plan_for(t.id, autopilot, start)
            except GcsAllocError as exc:  # e.g. a takeoff point the planner refuses
                log.debug("vehicle %s: task %s not planned for its mission check: %s",
                          key.sysid, t.id, exc)
                continue
            if not verify_readback(planned.items, items, model=self._storage(key), home=home):
                return t.id, planned
        return None

    async def _read_mission(self, sysid: int, key: VehicleKey) -> None:
        s = self.settings
        try:
            link = self._route[sysid]
            got = await download_mission(link, sysid, config=s.mission_protocol, clock=self._clock,
                                         round_trip=self._round_trip(sysid))
            now = self._clock()
            if not isinstance(got, DownloadSucceeded):
                self._event("mission_read_failed",
                            f"vehicle {sysid}: {got.detail}; treated as unknown")
                return
            self.stats.missions_read += 1
            held = self._task_held(key, got.items)
            if held is not None:
                task_id, planned = held
                seeded = self.engine.seed(sysid, task_id, now)
                # Known either way: if the plan gives that task to another, reconcile changes it.
                self._uploads[sysid] = _UploadState(
                    task_id=task_id, verified=True, task_seq=planned.task_seq,
                    last_result="already held" if seeded else "holds a task planned for another",
                    items=planned.items, has_home=planned.has_home_item, ok=True, ended_s=now,
                    checked_s=now)
                if seeded:
                    self.stats.missions_already_held += 1
                self._event("mission_found", f"vehicle {sysid} already holds the mission of task "
                                             f"{task_id}: " + ("kept, not uploaded" if seeded else
                                                               "planned for another vehicle"))
                if seeded and s.start.auto and not self._flying_it(sysid):
                    # A kept mission must also be flown (e.g. the daemon restarted before the
                    # vehicle was started, or after it landed disarmed).
                    self._begin_start(sysid, self._uploads[sysid], "kept mission")
                return
            real = len(got.items) - (1 if self._autopilot(key) == MavAutopilot.ARDUPILOTMEGA else 0)
            if real > 0:
                self._event("mission_found", f"vehicle {sysid} holds a mission of {len(got.items)} "
                                             "items that is none of our tasks")
        finally:
            self._ready.add(sysid)
            self._kick()

    # --- watching the missions we uploaded ----------------------------------------------------

    def _watch_missions(self, now: float) -> None:
        s = self.settings
        if not s.holds.watch_missions:
            return
        for sysid, up in self._uploads.items():
            if (not up.ok or up.task_id is None or up.running or self._held(sysid)
                    or sysid in self._checks or up.checked_s is None):
                continue
            why = self._suspect.pop(sysid, None)
            if why is None and s.holds.mission_check_period_s is not None and \
                    now - up.checked_s >= s.holds.mission_check_period_s:
                why = "periodic check"
            if why is None:
                continue
            up.checked_s = now
            self._checks[sysid] = asyncio.get_running_loop().create_task(
                self._check_mission(sysid, up, why), name=f"check mission {sysid}")

    async def _check_mission(self, sysid: int, up: _UploadState, why: str) -> None:
        try:
            link = self._route[sysid]
            got = await download_mission(link, sysid, config=self.settings.mission_protocol,
                                         clock=self._clock, round_trip=self._round_trip(sysid))
            now = self._clock()
            self.stats.mission_checks += 1
            if not isinstance(got, DownloadSucceeded) or self._uploads.get(sysid) is not up \
                    or up.running:
                return  # no answer (a silent vehicle is the staleness test's job), or superseded
            home = HomePolicy.VEHICLE_REPORTS if up.has_home else HomePolicy.COMPARE
            diffs = verify_readback(up.items, got.items, model=self._storage(VehicleKey(sysid, 1)),
                                    home=home)
            if not diffs:
                return
            self.stats.missions_changed += 1
            up.ok = up.verified = False
            up.last_result = "changed by someone else"
            up.ended_s = now
            up.differences = tuple(diffs)
            self._hold(sysid, HoldReason.MISSION_CHANGED,
                       f"not ours ({why}; {_differences_text(diffs)})", now)
        finally:
            self._checks.pop(sysid, None)

    def _send_heartbeat(self, now: float) -> None:
        period = self.settings.operator.heartbeat_period_s
        if period is None or now - self._last_heartbeat_s < period:
            return
        self._last_heartbeat_s = now
        for link in self._links:
            link.send(mavlink2.MAVLink_heartbeat_message(
                MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))

    # --- uploads ------------------------------------------------------------------------------

    def _start_upload(self, sysid: int, task_id: str | None) -> None:
        prev = self._uploads.get(sysid)
        if prev is not None and prev.running:
            assert prev.task is not None
            prev.task.cancel()
        check = self._checks.pop(sysid, None)
        if check is not None:
            check.cancel()
        self._cancel_start(sysid, "new upload")
        state = _UploadState(task_id=task_id)
        self._uploads[sysid] = state
        state.task = asyncio.get_running_loop().create_task(
            self._upload(sysid, state), name=f"upload {sysid}")

    async def _upload(self, sysid: int, up: _UploadState) -> None:
        try:
            await self._upload_attempts(sysid, up)
        finally:
            up.ended_s = self._clock()

    async def _upload_attempts(self, sysid: int, up: _UploadState) -> None:
        s = self.settings
        link = self._route.get(sysid)
        # SIM118 does not apply: VehicleRegistry.keys() is a sorted list, not a dict view
        key = next((k for k in self.registry.keys() if k.sysid == sysid), None)  # noqa: SIM118
        if link is None or key is None:
            return
        autopilot = self._autopilot(key)
        ardupilot = autopilot == MavAutopilot.ARDUPILOTMEGA
        storage = self._storage(key)
        t0 = self._clock()
        if up.task_id is None:
            result = await clear_mission(link, sysid, config=s.mission_protocol, clock=self._clock,
                                         round_trip=self._round_trip(sysid))
            up.last_result = type(result).__name__
            up.ok = not isinstance(result, TransferFailed)
            self._log_upload(sysid, None, [], result, 1, t0, verified=up.ok)
            return
        state = self.registry.state(key, t0)
        start = None if state is None else GeoPoint(lat_deg=state.lat_deg, lon_deg=state.lon_deg)
        planned = self._plan_for(up.task_id, autopilot, start)
        up.task_seq = planned.task_seq
        up.has_home = planned.has_home_item
        self.stats.uploads_started += 1
        for attempt in range(1, s.uploads.attempts + 1):
            up.attempts = attempt
            differs = False
            if s.uploads.verify:
                res = await upload_and_verify(
                    link, sysid, planned.items,
                    home=HomePolicy.VEHICLE_REPORTS if ardupilot else HomePolicy.COMPARE,
                    storage=storage, config=s.mission_protocol, clock=self._clock,
                    round_trip=self._round_trip(sysid))
                ok = res.verified
                final: Any = res.upload
                differs = bool(res.differences)
                up.differences = res.differences
                detail = "" if ok else (
                    _differences_text(res.differences) if res.differences else
                    "read-back failed" if isinstance(res.download, TransferFailed)
                    else "not verified")
            else:
                final = await upload_mission(link, sysid, planned.items, config=s.mission_protocol,
                                             clock=self._clock, round_trip=self._round_trip(sysid))
                ok = isinstance(final, UploadSucceeded)
                detail = ""
            self.stats.upload_retries += getattr(final, "retries", 0)
            self._log_upload(sysid, up.task_id, planned.items, final, attempt, t0, verified=ok,
                             detail=detail, differences=up.differences)
            if ok:
                up.verified = up.ok = True
                up.items = planned.items
                up.checked_s = self._clock()
                up.last_result = "verified" if s.uploads.verify else "accepted"
                self.stats.uploads_succeeded += 1
                if s.start.auto:
                    self._begin_start(sysid, up, "uploaded")
                return
            up.last_result = _result_name(final) if isinstance(final, TransferFailed) else detail
            if not _retryable(final, differs):
                up.final = True
                break
            if attempt < s.uploads.attempts:
                await asyncio.sleep(s.uploads.retry_s)
        self.stats.uploads_failed += 1
        self._event("upload_failed", f"vehicle {sysid}: task {up.task_id}: {up.last_result} "
                                     f"after {up.attempts} attempt(s)")
        self._statustext(f"gcs-alloc: upload to {sysid} failed: {up.last_result}",
                         MAV_SEVERITY_WARNING)
        if up.final and s.uploads.refusal_hold_s > 0:
            now = self._clock()
            self._hold(sysid, HoldReason.UPLOAD_FAILED, f"refused: {up.last_result}", now,
                       until_s=now + s.uploads.refusal_hold_s)

    # --- starting missions (auto_start) -------------------------------------------------------

    def _flying_it(self, sysid: int) -> bool:
        """Armed in the mode that flies a mission (ArduPilot AUTO, PX4 AUTO.MISSION)."""
        mode = self._modes.get(sysid)
        return mode is not None and flies_mission(
            autopilot=self._autopilot(VehicleKey(sysid, 1)), armed=mode[1], custom_mode=mode[2])

    def _begin_start(self, sysid: int, up: _UploadState, why: str) -> None:
        """Make the vehicle fly the mission ``up`` it holds (a task of its own; a new upload or
        a hold cancels it)."""
        link = self._route.get(sysid)
        if link is None or up.task_seq is None:
            return
        self._cancel_start(sysid, "superseded")
        up.start_result = "starting"
        self._starts[sysid] = asyncio.get_running_loop().create_task(
            self._start_mission(link, sysid, up, why), name=f"start mission {sysid}")

    def _cancel_start(self, sysid: int, why: str) -> None:
        job = self._starts.pop(sysid, None)
        if job is not None and not job.done():
            job.cancel()
            up = self._uploads.get(sysid)
            if up is not None and up.start_result == "starting":
                up.start_result = f"cancelled: {why}"

    async def _start_mission(self, link: MavlinkLink, sysid: int, up: _UploadState,
                             why: str) -> None:
        key = VehicleKey(sysid, 1)
        hb = self.registry.heartbeat(key)
        assert up.task_seq is not None
        starter = MissionStarter(
            own_system=link.source_system, own_component=link.source_component,
            target_system=sysid, autopilot=self._autopilot(key), task_seq=up.task_seq,
            now_s=self._clock(), config=self.settings.start.exchange,
            heartbeat=hb)  # what the last HEARTBEAT said; a fresh one follows within a second

        def report() -> None:
            while (ev := starter.next_event()) is not None:
                if isinstance(ev, StartRefused):
                    up.start_result = f"refused, retrying: {ev.describe()}"
                    self._event("start_refused", f"vehicle {sysid}: {ev.describe()}",
                                details={"sysid": sysid, "step": ev.step, "result": ev.result,
                                         "reasons": list(ev.reasons)})
                elif isinstance(ev, MissionStarted):
                    up.start_result = "started"
                    self._event("mission_started",
                                f"vehicle {sysid} flies task {up.task_id} ({why}; "
                                f"{', '.join(ev.steps) or 'already flying it'}; "
                                f"{ev.elapsed_s:.1f} s, "
                                f"{ev.attempts} attempt(s))",
                                details={"sysid": sysid, "task_id": up.task_id,
                                         "steps": list(ev.steps), "elapsed_s": ev.elapsed_s})
                elif isinstance(ev, StartFailed):
                    up.start_result = f"failed: {ev.detail}"
                    self._event("start_failed", f"vehicle {sysid}: {ev.detail}",
                                details={"sysid": sysid, "step": ev.step, "result": ev.result,
                                         "reasons": list(ev.reasons)})
                    self._statustext(f"gcs-alloc: {sysid} not started: {ev.detail}",
                                     MAV_SEVERITY_WARNING)

        try:
            await pump(link, starter, sysid, clock=self._clock, on_progress=report)
        except asyncio.CancelledError:
            if up.start_result is not None and up.start_result.startswith(("starting", "refused")):
                up.start_result = "cancelled"  # a new upload, a hold, or the daemon stopping
            raise
        finally:
            if self._starts.get(sysid) is asyncio.current_task():
                del self._starts[sysid]

    def _statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        self.stats.statustexts += 1
        self.told.append(text)
        del self.told[:-100]
        # Longer than 50 bytes: MAVLink 2 chunks (id, chunk_seq) that GCSs reassemble.
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        for msg in statustext_messages(text, severity, self._statustext_id):
            for link in self._links:
                link.send(msg)

    # --- the log and the status file ----------------------------------------------------------

    def _event(self, kind: str, message: str, details: Mapping[str, Any] | None = None) -> None:
        log.info("%s: %s", kind, message)
        if self._writer is None:
            return
        now = self._clock()
        ns = _wall_ns(self._wall)
        record: dict[str, Any] = {"kind": kind, "message": message, "monotonic_s": now}
        if details:
            record["details"] = dict(details)
        try:
            self._writer.write(topics.DAEMON_EVENTS, record,
                               log_time_ns=ns, publish_time_ns=ns, now_s=now)
        except GcsAllocError as exc:
            self._log_write_failed(f"event {kind}", exc, now)

    def _log_write_failed(self, what: str, exc: GcsAllocError, now: float) -> None:
        """A write to the MCAP log failed (disk full, ...): counted, and said on stderr at most
        every 10 s — the daemon keeps flying the fleet either way."""
        self.stats.log_write_errors += 1
        if now - self._log_error_said_s >= 10.0:
            self._log_error_said_s = now
            log.error("MCAP log: %s not written (%d failed writes so far): %s", what,
                      self.stats.log_write_errors, exc)

    def _log_location(self, key: VehicleKey, state: Any, now: float) -> None:
        if self._writer is None:
            return
        if now - self._location_logged_at.get(key.sysid, -math.inf) < self.settings.operator.location_log_period_s:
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

    def _log_decision(self, out: EngineDecision, vehicles: Sequence[VehicleInput], now: float,
                      previous_plan: Mapping[int, str]) -> None:
        """The allocation input exactly as the core received it, and the decision in full
        (``gcs_alloc.mcaplog.records``: what replay reads), then the tasks for the map."""
        if self._writer is None:
            return
        from gcs_alloc.daemon import logging_records
        from gcs_alloc.mcaplog import records

        cfg = self.settings.engine
        ns = _wall_ns(self._wall)
        inp = records.allocation_input_record(
            decision_id=self._decision_id, now_s=now, problem=out.problem, cost_name=cfg.cost,
            default_speed_m_s=cfg.default_speed_m_s, policy=cfg.policy,
            policy_config=cfg.policy_config, frame=self.frame, trigger=out.reason,
            vehicle_meta={str(v.sysid): {"sysid": v.sysid, "cov_source": v.covariance_source}
                          for v in out.solved_vehicles},
            previous_plan=previous_plan, min_improvement=cfg.min_improvement,
            pinned=out.pinned, fleet=[v.sysid for v in vehicles])
        self._writer.write(topics.ALLOCATION_INPUT, inp, log_time_ns=ns, publish_time_ns=ns,
                           now_s=now)
        self._writer.write(topics.DECISION, records.decision_record_from(self._decision_id, out),
                           log_time_ns=ns, publish_time_ns=ns, now_s=now)
        # A decision is never lost: it goes to disk now, not at the next periodic flush.
        self._writer.flush(now)
        if self.frame is not None:
            self._writer.write(topics.TASKS_GEOJSON,
                               logging_records.tasks_geojson(self._geo_tasks, self.engine.done_tasks),
                               log_time_ns=ns, publish_time_ns=ns, now_s=now)

    def _log_upload(self, sysid: int, task_id: str | None, items: Sequence[Any], result: Any,
                    attempt: int, t0: float, *, verified: bool = False, detail: str = "",
                    differences: Sequence[ItemDifference] = ()) -> None:
        if self._writer is None:
            return
        from gcs_alloc.daemon import logging_records

        now = self._clock()
        ns = _wall_ns(self._wall)
        message = logging_records.upload_message(
            sysid=sysid, task_id=task_id, items=items, result=result, attempt=attempt,
            duration_s=now - t0, verified=verified, detail=detail, now_s=now,
            differences=[d.as_record() for d in differences])
        self._writer.write(topics.UPLOAD_RESULT, message, log_time_ns=ns, publish_time_ns=ns,
                           now_s=now)
        self._writer.flush(now)  # what a vehicle was told is not lost either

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
                                 "verified": u.verified, "final": u.final,
                                 "differences": [d.as_record() for d in u.differences],
                                 "start": u.start_result}
                        for k, u in sorted(self._uploads.items())},
            "held": {str(k): {r.value: {"detail": h.detail, "since_monotonic_s": h.since_s,
                                        "until_monotonic_s": h.until_s} for r, h in v.items()}
                     for k, v in sorted(self._holds.items()) if v},
            "modes": {str(k): {"mode": m[0].name, "class": m[0].mode_class.value, "armed": m[1]}
                      for k, m in sorted(self._modes.items())},
            # SIM118 does not apply: VehicleRegistry.keys() is a sorted list, not a dict view
            "vehicles_heard": sorted({k.sysid for k in self.registry.keys()}),  # noqa: SIM118
            # Heard, but no position the allocation may use, and why (no 3-D fix, (0, 0), ...).
            "no_position": {str(k.sysid): why for k in sorted(self.registry.keys())
                            if (why := self.registry.fix_problem(k)) is not None},
            "vehicles_ready": sorted(self._ready),
            "stats": {f: getattr(self.stats, f) for f in self.stats.__dataclass_fields__},
            "links": {str(link.endpoint): _link_stats(link) for link in self._links},
            "requests": dict(self._answers),
            "intervals_refused": {str(k): dict(v) for k, v in sorted(self._intervals_refused.items())
                                  if v},
        }

    def _take_requests(self) -> None:
        """Operator requests dropped next to the status file (``gcs-alloc release``): one file
        per request in ``<status_file>.requests/``, named ``release-<sysid>-<id>``; each is
        carried out, answered in the status file under ``requests``, and removed."""
        path = self.settings.status_path
        if path is None:
            return
        box = path.with_name(path.name + ".requests")
        try:
            names = sorted(os.listdir(box))
        except OSError:
            return
        for name in names:
            parts = name.split("-")
            answer = "unknown request"
            if len(parts) >= 3 and parts[0] == "release" and parts[1].isdigit():
                answer = "released" if self.release(int(parts[1])) else "was not held"
            self._answers[name] = answer
            with contextlib.suppress(OSError):
                os.remove(box / name)
        while len(self._answers) > 50:
            self._answers.pop(next(iter(self._answers)))

    def _write_status(self, now: float, force: bool = False) -> None:
        path = self.settings.status_path
        if path is None or (not force and
                            now - self._last_status_s < self.settings.operator.status_period_s):
            return
        self._last_status_s = now
        self._take_requests()
        tmp = path.with_suffix(path.suffix + ".tmp")
        try:
            tmp.write_text(json.dumps(self.status(), indent=1))
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("status file %s: %s", path, exc)
