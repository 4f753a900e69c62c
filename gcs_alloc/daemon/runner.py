"""The daemon shell: sockets, files and the clock around the fleet supervisor.

Everything the daemon *decides* is the supervisor's (``gcs_alloc.supervisor.supervisor``: the
telemetry it asks for, the startup inventory, holds, decisions, uploads and their retries,
mission starts, what to log and to tell). This module owns only what touches the world:

* the links: every message from every link goes, raw, to the log and then to the supervisor;
  HEARTBEAT and STATUSTEXT go out on every link, everything else on the link its vehicle was
  last heard on;
* the jobs: each upload, download, clear or command exchange the supervisor asks for runs as an
  asyncio task of its own (``gcs_alloc.links.driver``), so a slow or dead vehicle never delays
  another; its result goes back to the supervisor, a cancel stops it;
* the clock: a tick every ``tick_s``, and at once when the supervisor's next deadline has come
  (a vehicle may have become eligible, a retry is due);
* the MCAP log (records stamped with the wall time, a decision and an upload flushed at once; a
  failed write counted and said at most every 10 s, never fatal), the status file and its
  request box (``gcs-alloc release``), SIGHUP reloads (``reload``).

Teardown mirrors setup: jobs are cancelled (bounded wait), the log is finished, links closed.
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
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs_alloc import __version__
from gcs_alloc.daemon.notify import Notifier
from gcs_alloc.daemon.retention import prune_logs
from gcs_alloc.daemon.settings import DaemonError, DaemonSettings, Fence, GeoTask, RallyPoint
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.driver import (
    clear_mission,
    download_mission,
    pump,
    upload_and_verify,
    upload_mission,
)
from gcs_alloc.links.mavlink_link import MavlinkLink, Received, open_link
from gcs_alloc.links.statustext import statustext_messages
from gcs_alloc.mcaplog import daemon_records, foxglove, topics
from gcs_alloc.mcaplog.rotating import RotatingLogWriter
from gcs_alloc.mcaplog.writer import default_run_name
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.engine import AllocationEngine, EngineDecision
from gcs_alloc.supervisor.supervisor import (
    FleetSupervisor,
    Hold,
    HoldReason,
    SupervisorStats,
)
from gcs_alloc.telemetry.registry import VehicleRegistry

__all__ = ["Daemon", "DaemonError", "DaemonSettings", "GeoTask", "Hold", "HoldReason"]

if TYPE_CHECKING:
    from gcs_alloc.daemon.live import LiveView

log = logging.getLogger(__name__)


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


class Daemon:
    """One running daemon. ``await Daemon(settings).run(stop_event)`` returns an exit status."""

    def __init__(self, settings: DaemonSettings, *, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.settings = settings
        self._clock = clock
        self._wall = wall_clock
        self.supervisor = FleetSupervisor(settings)
        self._links: list[MavlinkLink] = []
        self._link_names: list[str] = []  # str(endpoint) of each link, for every raw record
        self._jobs: dict[int, asyncio.Task[None]] = {}
        self._writer: RotatingLogWriter | None = None
        self._registered: set[str] = set()
        self._finished_log: Path | None = None
        self._answers: dict[str, Any] = {}
        self._box_refused = False  # warned once that the request box is not only ours
        self._notifier = Notifier.from_env()  # systemd's Type=notify, where it asks for it
        self._last_prune_s: float | None = None
        self._connects_seen: dict[int, int] = {}
        self._decisions_seen = 0
        self._last_status_s = -math.inf
        #: The most recent decisions as summaries (``EngineDecision.summary``: no matrices; the
        #: log has them all in full, ``last_decision`` is the latest in full): bounded in number
        #: and in size, so a daemon that runs for days does not grow with every decision (256
        #: full ones were ~27 MiB at 48 vehicles × 40 tasks, ~400 MiB at 200 × 200).
        self.decisions: collections.deque[EngineDecision] = collections.deque(maxlen=256)
        self._stop: asyncio.Event | None = None
        self._wake = asyncio.Event()
        self.told: list[str] = []
        self._statustext_id = 0
        self._log_error_said_s = -math.inf
        #: The live view (``[live]``), when it runs.
        self._live: LiveView | None = None
        #: Decisions whose plans are still to be drawn (``_write_plans``).
        self._plans: list[act.LogPlan] = []
        self._plans_scheduled = False
        #: Vehicles whose position was logged in this ``_apply``: their transforms and lines.
        self._moved: dict[int, tuple[tuple[float, float, float],
                                     tuple[float, float, float] | None]] = {}

    # --- what tests and the CLI read ----------------------------------------------------------

    @property
    def stats(self) -> SupervisorStats:
        return self.supervisor.stats

    @property
    def engine(self) -> AllocationEngine:
        return self.supervisor.engine

    @property
    def registry(self) -> VehicleRegistry:
        return self.supervisor.registry

    @property
    def frame(self) -> LocalFrame | None:
        return self.supervisor.frame

    @property
    def last_decision(self) -> EngineDecision | None:
        return self.supervisor.last_decision

    @property
    def holds(self) -> dict[int, dict[HoldReason, Hold]]:
        """Vehicles held out of the allocation, with why (a copy)."""
        return self.supervisor.holds

    @property
    def log_path(self) -> Path | None:
        return self._finished_log if self._writer is None else self._writer.path

    # --- lifecycle ----------------------------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> int:
        """Run until ``stop`` is set (or, with ``exit_when_done``, until every task is done)."""
        self._stop = stop
        await self._start()
        _freeze_heap()
        stopper = asyncio.get_running_loop().create_task(self._wake_on(stop), name="stop watch")
        try:
            while not stop.is_set():
                self._wake.clear()
                self._tick()
                now = self._clock()
                self._notifier.watchdog(now)
                self._prune_logs(now)
                wait_s = self.settings.tick_s
                deadline = self.supervisor.next_deadline()
                if deadline is not None:
                    wait_s = min(wait_s, max(0.0, deadline - self._clock()))
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), wait_s)
        finally:
            stopper.cancel()
            self._notifier.send("STOPPING=1")
            await self._teardown()
            self._notifier.close()
        return 0

    def _prune_logs(self, now: float) -> None:
        """The retention policy (``[daemon] log_keep_days``, ``log_keep_gb``): at start, then
        every minute."""
        s = self.settings
        if (s.log_keep_s is None and s.log_keep_bytes is None) or (
                self._last_prune_s is not None and now - self._last_prune_s < 60.0):
            return
        self._last_prune_s = now
        for path in prune_logs(s.log_dir, keep_s=s.log_keep_s, keep_bytes=s.log_keep_bytes,
                               current=self.log_path, now_wall_s=self._wall()):
            log.info("log retention: removed %s", path)

    async def _wake_on(self, stop: asyncio.Event) -> None:
        await stop.wait()
        self._wake.set()

    async def _start(self) -> None:
        # The core's compiled kernels first (seconds on a fresh install), while nothing listens:
        # not in the first decision, with the fleet's telemetry queueing behind it.
        t0 = time.perf_counter()
        self.engine.warm_up()
        log.info("allocation core ready in %.2f s", time.perf_counter() - t0)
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
        self._writer.register_all(self._static_topics())
        self._registered.update(t.name for t in self._static_topics())
        if s.live.enabled:
            try:
                self._start_live()
            except DaemonError:
                for link in opened:
                    await link.close()
                self._writer.finish(now_s=self._clock())
                raise
        for index, link in enumerate(opened):
            link.add_callback(functools.partial(self._on_received, index))
            self._links.append(link)
            self._link_names.append(str(link.endpoint))
        self.supervisor.started(s.links, self._clock())
        self._apply()
        self._prune_logs(self._clock())
        self._notifier.send("READY=1", f"STATUS=gcs-alloc {__version__}: {len(s.links)} links "
                            f"open, logging to {self.log_path}")

    def _start_live(self) -> None:
        from gcs_alloc.daemon.live import LiveView  # imports foxglove-sdk: only with [live]

        live = LiveView(self.settings.live)
        live.start(self._static_topics())
        self._live = live

    def _static_topics(self) -> tuple[topics.Topic, ...]:
        """The fixed topics this run writes: /alloc/routes only with routes."""
        routing = self.settings.engine.routes.enabled
        return tuple(t for t in topics.STATIC_TOPICS if routing or t is not topics.ROUTES)

    def _stop_live(self) -> None:
        live, self._live = self._live, None
        if live is not None:
            live.stop()

    async def _teardown(self) -> None:
        self.supervisor.stop_jobs()
        self._apply()
        pending = [t for t in self._jobs.values() if not t.done()]
        if pending:
            await asyncio.wait(pending, timeout=2.0)
        for link in self._links:
            await link.close()
        now = self._clock()
        self._write_status(now, force=True)
        self._write_plans()
        if self._writer is not None:
            self._write_event("stop", f"stopped after {self.stats.decisions} decisions", now)
            writer, self._writer = self._writer, None  # a job still unwinding logs nothing more
            writer.finish(now_s=now)
            self._finished_log = writer.path
        self._stop_live()

    def reload(self, tasks: Sequence[GeoTask], told: str | None = None,
               fences: Sequence[Fence] | None = None,
               rally: Sequence[RallyPoint] | None = None) -> list[str]:
        """New task set (SIGHUP, ``gcs-alloc tasks``): the engine replans on its next tick.
        Returns changed ids; ``told`` is said to the GCS; ``fences``, ``rally``: new fences
        and rally points (None: the same)."""
        changed = self.supervisor.reload(tasks, self._clock(), told=told, fences=fences,
                                         rally=rally)
        self._apply()
        return changed

    def release(self, sysid: int) -> bool:
        """The operator gives ``sysid`` back (``FleetSupervisor.release``)."""
        released = self.supervisor.release(sysid, self._clock())
        self._apply()
        return released

    # --- in and out ---------------------------------------------------------------------------

    def _on_received(self, index: int, rec: Received) -> None:
        msg = rec.msg
        now = rec.arrival_s
        self.stats.messages += 1
        if self._writer is not None:
            try:
                self._writer.write_raw_telemetry(
                    data=bytes(msg.get_msgbuf()), link=self._link_names[index],
                    arrival_monotonic_s=now, msg_name=msg.get_type(),
                    log_time_ns=int(self._wall() * 1e9), now_s=now)
            except GcsAllocError as exc:
                self._log_write_failed("raw telemetry", exc, now)
        self.supervisor.receive(msg, index, now)
        self._apply()

    def _tick(self) -> None:
        now = self._clock()
        self._check_reconnects(now)
        self.supervisor.tick(now)
        self._note_decision()
        self._apply()
        if self._writer is not None:
            self._writer.poll(now)
        self._write_status(now)

    def _note_decision(self) -> None:
        sup = self.supervisor
        if sup.decision_id == self._decisions_seen or sup.last_decision is None:
            return
        if self._decisions_seen == 0:
            _freeze_heap()  # what the first decision loaded (compiled kernels, caches) stays
        self._decisions_seen = sup.decision_id
        out = sup.last_decision
        self.decisions.append(out.summary())
        log.info("decision %d (%s):\n%s", sup.decision_id, out.reason, out.table())

    def _check_reconnects(self, now: float) -> None:
        """A link that (re)connected: the supervisor asks its vehicles again."""
        for index, link in enumerate(self._links):
            seen = self._connects_seen.get(index, 0)
            if link.stats.connects > seen:
                self._connects_seen[index] = link.stats.connects
                if seen > 0:
                    asked = self.supervisor.link_reconnected(index, now)
                    self._write_event("link_reconnected", f"{link.endpoint}: asking {asked} again",
                                      now)

    def _apply(self) -> None:
        """Carry out what the supervisor asked for, in order."""
        for action in self.supervisor.take_actions():
            if isinstance(action, act.Record):
                self._write_record(action.topic, action.message, flush=action.flush)
            elif isinstance(action, act.Send):
                self._send(action.message, action.sysid)
            elif isinstance(action, act.Tell):
                self._statustext(action.text, action.severity)
            elif isinstance(action, act.LogLocation):
                self._log_location(action)
            elif isinstance(action, act.LogPlan):
                self._plans.append(action)
            elif isinstance(action, act.CancelJob):
                task = self._jobs.pop(action.job, None)
                if task is not None:
                    task.cancel()
            elif isinstance(action, act.Stop):
                if self._stop is not None:
                    self._stop.set()
            else:
                self._spawn(action)
        self._write_scene_moves()
        if self._plans:
            self._schedule_plans()
        deadline = self.supervisor.next_deadline()
        if deadline is not None and deadline <= self._clock():
            self._wake.set()

    def _send(self, message: Any, sysid: int | None) -> None:
        if sysid is None:
            for link in self._links:
                link.send(message)
            return
        index = self.supervisor.route(sysid)
        if index is not None:
            self._links[index].send(message)

    def _spawn(self, job: act.JobAction) -> None:
        self._jobs[job.job] = asyncio.get_running_loop().create_task(
            self._run_job(job), name=f"{type(job).__name__.lower()} {job.sysid} (job {job.job})")

    async def _run_job(self, job: act.JobAction) -> None:
        try:
            index = self.supervisor.route(job.sysid)
            if index is None:
                raise DaemonError(f"no link to vehicle {job.sysid}")
            result = await self._work(self._links[index], job)
        except asyncio.CancelledError:
            raise
        except (GcsAllocError, OSError) as exc:
            self._jobs.pop(job.job, None)
            self.supervisor.job_failed(job.job, f"{type(exc).__name__}: {exc}", self._clock())
        else:
            self._jobs.pop(job.job, None)
            self.supervisor.job_done(job.job, result, self._clock())
        self._note_decision()
        self._apply()

    async def _work(self, link: MavlinkLink, job: act.JobAction) -> Any:
        cfg = self.settings.mission_protocol
        if isinstance(job, act.Upload):
            if job.verify:
                return await upload_and_verify(
                    link, job.sysid, job.items, home=job.home, storage=job.storage, config=cfg,
                    clock=self._clock, round_trip=job.round_trip)
            return await upload_mission(link, job.sysid, job.items, config=cfg,
                                        clock=self._clock, round_trip=job.round_trip)
        if isinstance(job, act.Clear):
            return await clear_mission(link, job.sysid, config=cfg, clock=self._clock,
                                       round_trip=job.round_trip)
        if isinstance(job, act.Download):
            return await download_mission(link, job.sysid, config=cfg, clock=self._clock,
                                          round_trip=job.round_trip)

        def progress() -> None:
            self.supervisor.job_progress(job.job, self._clock())
            self._apply()

        await pump(link, job.machine, job.sysid, clock=self._clock, on_progress=progress)
        return None

    def _statustext(self, text: str, severity: int) -> None:
        self.stats.statustexts += 1
        self.told.append(text)
        del self.told[:-100]
        # Longer than 50 bytes: MAVLink 2 chunks (id, chunk_seq) that GCSs reassemble.
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        for msg in statustext_messages(text, severity, self._statustext_id):
            for link in self._links:
                link.send(msg)

    # --- the log and the status file ----------------------------------------------------------

    def _write_record(self, topic: topics.Topic, message: Mapping[str, Any], *,
                      flush: bool = False) -> None:
        now = self._clock()
        if self._writer is None:
            if topic.name == topics.DAEMON_EVENTS.name:
                log.info("%s: %s", message.get("kind"), message.get("message"))
            return
        ns = int(self._wall() * 1e9)
        if topic.name == topics.DAEMON_EVENTS.name:
            kind, text = str(message.get("kind")), str(message.get("message"))
            log.info("%s: %s", kind, text)
            # The same event for Foxglove's Log panel.
            self._write_record(topics.LOG, foxglove.log_message(timestamp_ns=ns, kind=kind,
                                                                message=text))
        try:
            if topic.name not in self._registered:
                self._writer.register(topic)
                self._registered.add(topic.name)
            data = self._writer.write(topic, message, log_time_ns=ns, publish_time_ns=ns,
                                      now_s=now)
            if self._live is not None:
                self._live.publish(topic, data, ns)
            if flush:
                self._writer.flush(now)
        except GcsAllocError as exc:
            self._log_write_failed(f"{topic.name} record", exc, now)

    def _write_event(self, kind: str, message: str, now: float) -> None:
        self._write_record(topics.DAEMON_EVENTS, daemon_records.event_message(kind, message,
                                                                           now_s=now))

    def _log_location(self, fix: act.LogLocation) -> None:
        msg = topics.location_fix_message(
            timestamp_ns=int(self._wall() * 1e9), frame_id=foxglove.vehicle_frame_id(fix.sysid),
            lat_deg=fix.lat_deg, lon_deg=fix.lon_deg, alt_m=fix.alt_msl_m,
            cov_enu_m2=fix.cov_enu_m2,
            cov_type=foxglove.covariance_type(fix.cov_source, fix.cov_enu_m2))
        self._write_record(topics.vehicle_location_topic(fix.sysid, fix.compid), msg)
        if fix.position_enu_m is not None:
            self._moved[fix.sysid] = (fix.position_enu_m, fix.task_enu_m)

    def _schedule_plans(self) -> None:
        """Draw the decisions' plans once the loop has let their jobs start (the pictures cost
        ~10 ms at 20 vehicles; the first MISSION_COUNT should not wait for them); at once when
        no loop runs."""
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            self._write_plans()
            return
        if not self._plans_scheduled:
            self._plans_scheduled = True
            loop.call_soon(self._write_plans)

    def _write_plans(self) -> None:
        """``/plan`` (the Map panel) and ``/scene`` (the 3D panel) of each decision logged."""
        self._plans_scheduled = False
        plans, self._plans = self._plans, []
        for plan in plans:
            self._write_record(topics.PLAN_GEOJSON, foxglove.plan_geojson(
                plan.frame, plan.vehicles, plan.tasks, decision_id=plan.decision_id))
            self._write_record(topics.SCENE, foxglove.scene_update(
                timestamp_ns=int(self._wall() * 1e9), vehicles=plan.vehicles, tasks=plan.tasks))

    def _write_scene_moves(self) -> None:
        """The vehicles whose positions were logged since the last call, in two messages: one
        ``/tf`` with their transforms, one ``/scene`` that redraws their assignment lines."""
        if not self._moved:
            return
        moved, self._moved = self._moved, {}
        ns = int(self._wall() * 1e9)
        self._write_record(topics.TRANSFORMS, foxglove.frame_transforms(
            timestamp_ns=ns, positions_enu_m={s: p for s, (p, _) in moved.items()}))
        lines = [foxglove.assignment_line_update(timestamp_ns=ns, sysid=s, from_enu_m=p,
                                                 to_enu_m=t) for s, (p, t) in moved.items()]
        self._write_record(topics.SCENE, {
            "deletions": [d for m in lines for d in m["deletions"]],
            "entities": [e for m in lines for e in m["entities"]]})

    def _log_write_failed(self, what: str, exc: GcsAllocError, now: float) -> None:
        """A write to the MCAP log failed (disk full, ...): counted, and said on stderr at most
        every 10 s — the daemon keeps flying the fleet either way."""
        self.stats.log_write_errors += 1
        if now - self._log_error_said_s >= 10.0:
            self._log_error_said_s = now
            log.error("MCAP log: %s not written (%d failed writes so far): %s", what,
                      self.stats.log_write_errors, exc)

    def status(self) -> dict[str, Any]:
        """The current plan as JSON-ready data (what the status file holds)."""
        return {
            "software_version": __version__,
            "updated_unix_s": self._wall(),
            "log_file": str(self.log_path) if self.log_path else None,
            **self.supervisor.status(),
            "links": {str(link.endpoint): _link_stats(link) for link in self._links},
            "requests": dict(self._answers),
            "live": None if self._live is None else self._live.status(),
        }

    def _take_requests(self) -> None:
        """Operator requests dropped next to the status file: one file per request in
        ``<status_file>.requests/``, ``release-<sysid>-<id>`` (``gcs-alloc release``) or
        ``tasks-<id>`` holding a JSON request (``gcs-alloc tasks``, :mod:`task_requests`);
        each is carried out, answered in the status file under ``requests``, and removed. A
        box another user could write to is not read (its requests are not the operator's)."""
        path = self.settings.status_path
        if path is None:
            return
        box = path.with_name(path.name + ".requests")
        try:
            st = os.stat(box)
            names = sorted(os.listdir(box))
        except OSError:
            return
        if st.st_uid != os.getuid() or st.st_mode & 0o022:
            if not self._box_refused:
                log.warning("request box %s: writable by others or not ours: not read", box)
                self._box_refused = True
            return
        for name in names:
            if name.endswith(".tmp"):
                continue  # still being written
            parts = name.split("-")
            answer: Any = "unknown request"
            if len(parts) >= 3 and parts[0] == "release" and parts[1].isdigit():
                answer = "released" if self.release(int(parts[1])) else "was not held"
            elif parts[0] == "tasks":
                answer = self._tasks_request(box / name)
            self._answers[name] = answer
            with contextlib.suppress(OSError):
                os.remove(box / name)
        while len(self._answers) > 50:
            self._answers.pop(next(iter(self._answers)))

    def _tasks_request(self, file: Path) -> dict[str, Any]:
        """Carry out one ``gcs-alloc tasks`` request; the answer the CLI prints."""
        from gcs_alloc.daemon.config import read_task_file
        from gcs_alloc.daemon.task_requests import carry_out

        try:
            with open(file, "rb") as f:
                request = json.loads(f.read(1 << 20))
        except (OSError, ValueError) as exc:
            return {"ok": False, "error": f"unreadable request: {exc}"}
        answer = carry_out(self.supervisor, request, self._clock(), read_file=read_task_file)
        self._apply()
        return answer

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
