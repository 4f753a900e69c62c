"""A hand-driven shell around ``FleetSupervisor``: fake vehicles, a clock, jobs answered by hand.

Not a test module. It plays the part of ``gcs_alloc.daemon.runner.Daemon`` (``_apply``,
``_run_job``, ``_work``) with no sockets, sleeps or asyncio: ``Shell.now`` only moves when a
test calls :meth:`Shell.advance`, a tick happens only when the test calls :meth:`Shell.tick`,
and a job ends only when the test answers it (:meth:`Shell.finish`, :meth:`Shell.answer`,
:meth:`Shell.settle`). A vehicle that is "lost" is one whose messages are not delivered.

The fake vehicles are the supervisor's peers: they send real pymavlink messages (packed with
their own system id and parsed back, as a link would), hold the mission they were last sent,
and answer each job with a result of the mission client's own types — by default as a good
vehicle would (the upload accepted and read back as sent, the download what it holds); a test
changes that per vehicle (``FakeVehicle.upload_answer`` ...).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.driver import VerifiedUpload
from gcs_alloc.mcaplog import topics
from gcs_alloc.mission.client import (
    ClearSucceeded,
    DownloadSucceeded,
    FailureReason,
    Fault,
    Operation,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.command import CommandExchange
from gcs_alloc.mission.items import MissionItem
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.supervisor import FleetSupervisor

ORIGIN = (47.397742, 8.545594, 488.0)
FRAME = LocalFrame(lat_deg=ORIGIN[0], lon_deg=ORIGIN[1], alt_m=ORIGIN[2])

# Wire values from pymavlink's own dialect, not the project's enums: a peer that shared a wrong
# constant with the daemon would hide it.
ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
PX4 = mavlink2.MAV_AUTOPILOT_PX4
GENERIC = mavlink2.MAV_AUTOPILOT_GENERIC  # MAVSDK's vehicle
MAV_STATE_BOOT = mavlink2.MAV_STATE_BOOT
MAV_STATE_STANDBY = mavlink2.MAV_STATE_STANDBY
PREARM_CHECK = mavlink2.MAV_SYS_STATUS_PREARM_CHECK  # SYS_STATUS: the vehicle could arm

# ArduCopter custom modes; PX4's packed main/sub modes (see engine.classify_flight_mode).
COPTER_STABILIZE, COPTER_AUTO, COPTER_GUIDED = 0, 3, 4


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


PX4_STABILIZED = px4_mode(7)
PX4_POSCTL = px4_mode(3)
PX4_AUTO_LOITER = px4_mode(4, 3)
PX4_AUTO_MISSION = px4_mode(4, 4)

# An engine that decides at once and changes a plan for a 5 % gain: what the loopback tests use.
#: ``min_interval_s=0``: these tests step the supervisor one event at a time and look at the
#: decision each makes; the interval that gathers a second's events into one decision has its
#: own tests (test_daemon_engine.py, test_supervisor_startup.py).
ENGINE = EngineConfig(replan_period_s=5.0, min_dwell_s=0.0, min_improvement=0.05,
                      min_interval_s=0.0)


def geo_task(tid: str, east_m: float, north_m: float, alt_rel_m: float = 10.0) -> GeoTask:
    """A task ``east_m``/``north_m`` from the origin, ``alt_rel_m`` above it."""
    lat, lon, _ = FRAME.to_geodetic((east_m, north_m, 0.0))
    return GeoTask(id=tid, name=f"task {tid}", lat_deg=lat, lon_deg=lon, alt_rel_m=alt_rel_m)


def settings(tasks: Iterable[GeoTask], **kw: Any) -> DaemonSettings:
    """Settings with no links and a log directory nobody writes (the shell here logs nothing)."""
    kw.setdefault("engine", ENGINE)
    return DaemonSettings(links=(), tasks=tuple(tasks), log_dir=Path("unused-log-dir"),
                          origin=ORIGIN, **kw)


_TX: dict[tuple[int, int], Any] = {}
_RX = mavlink2.MAVLink(None)


def wire(msg: Any, sysid: int, compid: int = 1) -> Any:
    """``msg`` as a link delivers it: packed by (``sysid``, ``compid``) and parsed back."""
    tx = _TX.setdefault((sysid, compid), mavlink2.MAVLink(None, srcSystem=sysid,
                                                         srcComponent=compid))
    [parsed] = _RX.parse_buffer(msg.pack(tx))
    return parsed


# --- job results, as the mission client and the driver return them ----------------------------

def upload_succeeded(items: Iterable[MissionItem]) -> UploadSucceeded:
    return UploadSucceeded(item_count=len(tuple(items)), attempts=1, retries=0, duration_s=0.2)


def downloaded(items: Iterable[MissionItem] = ()) -> DownloadSucceeded:
    return DownloadSucceeded(items=tuple(items), attempts=1, retries=0, duration_s=0.1)


def upload_timed_out(item_count: int = 3) -> TransferFailed:
    """No answer at all (a silent vehicle, or a link that lost everything)."""
    return TransferFailed(operation=Operation.UPLOAD, reason=FailureReason.TIMEOUT,
                          fault=Fault.REMOTE, result=None, detail="no MISSION_REQUEST",
                          attempts=6, retries=5, duration_s=9.0, items_sent=0,
                          item_count=item_count)


def upload_refused(result: int = mavlink2.MAV_MISSION_DENIED,
                   item_count: int = 3) -> TransferFailed:
    """The vehicle's error MISSION_ACK (``result``: MAV_MISSION_RESULT)."""
    name = mavlink2.enums["MAV_MISSION_RESULT"][result].name
    return TransferFailed(operation=Operation.UPLOAD, reason=FailureReason.ERROR_ACK,
                          fault=Fault.REMOTE, result=result, detail=f"MISSION_ACK {name}",
                          attempts=1, retries=0, duration_s=0.1, items_sent=0,
                          item_count=item_count)


def verified(items: Iterable[MissionItem]) -> VerifiedUpload:
    """``upload_and_verify`` for a vehicle that holds exactly what it was sent."""
    items = tuple(items)
    return VerifiedUpload(upload=upload_succeeded(items), download=downloaded(items),
                          differences=(), verified=True)


def failed_upload(failure: TransferFailed) -> VerifiedUpload:
    """``upload_and_verify`` after an upload that failed outright (nothing read back)."""
    return VerifiedUpload(upload=failure, download=None, differences=(), verified=False)


# --- the fleet ----------------------------------------------------------------------------------

@dataclass
class FakeVehicle:
    """One vehicle as the supervisor sees it on the wire. ``enu_m``: where it is in the
    origin's frame (up = metres above home). It holds ``mission``; the ``*_answer`` hooks
    replace its default answer to a job (None from a hook: the job is left running)."""

    sysid: int
    enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    autopilot: int = PX4
    armed: bool = False
    custom_mode: int | None = None
    system_status: int = MAV_STATE_STANDBY
    link: int = 0
    booted_at_s: float = -60.0
    mission: tuple[MissionItem, ...] = ()
    prearm_ok: bool = True
    battery_pct: int = -1  # SYS_STATUS battery_remaining (-1: it does not say)
    mav_type: int = mavlink2.MAV_TYPE_QUADROTOR  # HEARTBEAT type
    upload_answer: Callable[[act.Upload], Any] | None = None
    download_answer: Callable[[act.Download], Any] | None = None
    command_answer: Callable[[Any], int] | None = None  # COMMAND_LONG -> MAV_RESULT
    commands: list[Any] = field(default_factory=list)  # every COMMAND_LONG it got

    def __post_init__(self) -> None:
        if self.custom_mode is None:
            defaults = {PX4: PX4_AUTO_LOITER, ARDUPILOT: COPTER_GUIDED}
            self.custom_mode = defaults.get(self.autopilot, 0)

    def heartbeat(self) -> Any:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return wire(mavlink2.MAVLink_heartbeat_message(
            self.mav_type, self.autopilot, base, self.custom_mode or 0,
            self.system_status, 3), self.sysid)

    def position(self, now_s: float) -> Any:
        lat, lon, alt = FRAME.to_geodetic(self.enu_m)
        return wire(mavlink2.MAVLink_global_position_int_message(
            self.boot_ms(now_s), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round(self.enu_m[2] * 1000), 0, 0, 0, 65535), self.sysid)

    def gps(self, now_s: float, fix_type: int = 3) -> Any:
        lat, lon, alt = FRAME.to_geodetic(self.enu_m)
        return wire(mavlink2.MAVLink_gps_raw_int_message(
            self.boot_ms(now_s) * 1000, fix_type, round(lat * 1e7), round(lon * 1e7),
            round(alt * 1000), 120, 200, 0, 0, 10), self.sysid)

    def sys_status(self) -> Any:
        health = PREARM_CHECK if self.prearm_ok else 0
        return wire(mavlink2.MAVLink_sys_status_message(
            PREARM_CHECK, PREARM_CHECK, health,
            0, 12000, -1, self.battery_pct, 0, 0, 0, 0, 0, 0), self.sysid)

    def param_value(self, name: str, value: float) -> Any:
        """PARAM_VALUE of ``name`` as ArduPilot answers a read by name (index 65535, i.e. -1)."""
        return wire(mavlink2.MAVLink_param_value_message(
            name.encode(), value, mavlink2.MAV_PARAM_TYPE_INT8, 1, 65535), self.sysid)

    def mission_current(self, seq: int, total: int) -> Any:
        return wire(mavlink2.MAVLink_mission_current_message(seq, total), self.sysid)

    def item_reached(self, seq: int) -> Any:
        return wire(mavlink2.MAVLink_mission_item_reached_message(seq), self.sysid)

    def boot_ms(self, now_s: float) -> int:
        return int((now_s - self.booted_at_s) * 1000)

    # --- its side of the jobs -----------------------------------------------------------------

    def answer_upload(self, job: act.Upload) -> Any:
        if self.upload_answer is not None:
            return self.upload_answer(job)
        self.mission = job.items
        return verified(job.items) if job.verify else upload_succeeded(job.items)

    def answer_download(self, job: act.Download) -> Any:
        if self.download_answer is not None:
            return self.download_answer(job)
        return downloaded(self.mission)

    def answer_clear(self, job: act.Clear) -> Any:
        if self.autopilot == ARDUPILOT and self.armed and self.custom_mode == COPTER_AUTO:
            # AP_Mission::clear refuses while armed with the mission running: MAV_MISSION_ERROR.
            return TransferFailed(operation=Operation.CLEAR, reason=FailureReason.ERROR_ACK,
                                  fault=Fault.REMOTE, result=mavlink2.MAV_MISSION_ERROR,
                                  detail="MISSION_ACK MAV_MISSION_ERROR", attempts=1, retries=0,
                                  duration_s=0.1, items_sent=0, item_count=0)
        self.mission = ()
        return ClearSucceeded(attempts=1, retries=0, duration_s=0.1)

    def answer_command(self, msg: Any, gcs_system: int, gcs_component: int) -> Any:
        """COMMAND_ACK for one COMMAND_LONG, doing what an accepted command does."""
        self.commands.append(msg)
        command = int(msg.command)
        result = (mavlink2.MAV_RESULT_ACCEPTED if self.command_answer is None
                  else self.command_answer(msg))
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 == 1.0
            elif command == mavlink2.MAV_CMD_DO_SET_MODE:
                self.custom_mode = (int(msg.param2) if self.autopilot == ARDUPILOT
                                    else px4_mode(int(msg.param2), int(msg.param3)))
            elif command == mavlink2.MAV_CMD_MISSION_START:
                self.armed = True
                self.custom_mode = COPTER_AUTO if self.autopilot == ARDUPILOT else PX4_AUTO_MISSION
        return wire(mavlink2.MAVLink_command_ack_message(
            command, int(result), 0, 0, gcs_system, gcs_component), self.sysid)


class Shell:
    """The supervisor, the fleet and the clock. Every action the supervisor asked for is in
    ``log`` (in order); jobs it started and neither cancelled nor saw answered are in ``jobs``."""

    def __init__(self, settings: DaemonSettings, vehicles: Iterable[FakeVehicle] = ()) -> None:
        self.now = 0.0
        self.sup = FleetSupervisor(settings)
        self.vehicles = {v.sysid: v for v in vehicles}
        self.log: list[act.Action] = []
        self.jobs: dict[int, act.JobAction] = {}
        self.cancelled: list[int] = []

    # --- time and telemetry -------------------------------------------------------------------

    def advance(self, dt_s: float) -> None:
        self.now += dt_s

    def collect(self) -> list[act.Action]:
        new = self.sup.take_actions()
        for a in new:
            if isinstance(a, act.CancelJob):
                self.cancelled.append(a.job)
                self.jobs.pop(a.job, None)
            elif isinstance(a, tuple(act.JOB_ACTIONS)):
                self.jobs[a.job] = a
        self.log.extend(new)
        return new

    def receive(self, msg: Any, link: int | None = None) -> list[act.Action]:
        if link is None:
            link = self.vehicles[msg.get_srcSystem()].link
        self.sup.receive(msg, link, self.now)
        return self.collect()

    def telemetry(self, *sysids: int, heartbeat: bool = True, position: bool = True) -> None:
        """One round of each vehicle's telemetry (all vehicles by default)."""
        for sysid in sysids or sorted(self.vehicles):
            v = self.vehicles[sysid]
            if heartbeat:
                self.receive(v.heartbeat())
            if position:
                self.receive(v.position(self.now))

    def through_startup(self) -> None:
        """Telemetry from every vehicle, the startup reads answered (mission download, the
        interval exchange), telemetry again and a tick: the first decision made."""
        self.telemetry()
        self.answer(act.Download)
        self.answer(act.Exchange)
        self.telemetry()
        self.tick()

    def tick(self) -> list[act.Action]:
        self.sup.tick(self.now)
        return self.collect()

    def run(self, seconds: float, step_s: float = 0.5, *sysids: int) -> None:
        """``seconds`` of a fleet that answers every job at once: telemetry of ``sysids`` (all by
        default), answers and a tick every ``step_s``."""
        end = self.now + seconds - 1e-9
        while self.now < end:
            self.advance(step_s)
            self.telemetry(*sysids)
            self.settle()

    # --- jobs -----------------------------------------------------------------------------------

    def open_jobs(self, kind: type | None = None, sysid: int | None = None,
                  what: str | None = None) -> list[act.JobAction]:
        return [j for j in self.jobs.values()
                if (kind is None or isinstance(j, kind)) and (sysid is None or j.sysid == sysid)
                and (what is None or (isinstance(j, act.Exchange) and what in j.what))]

    def finish(self, job: int | act.JobAction, result: Any = None) -> list[act.Action]:
        """The shell's ``job_done``: ``result`` (default: what the vehicle answers)."""
        action = self.jobs.pop(job if isinstance(job, int) else job.job)
        if result is None:
            result = self._answer(action)
        self.sup.job_done(action.job, result, self.now)
        return self.collect()

    def fail(self, job: int | act.JobAction, error: str) -> list[act.Action]:
        """The shell's ``job_failed`` (the job raised: the link closed, ...)."""
        action = self.jobs.pop(job if isinstance(job, int) else job.job)
        self.sup.job_failed(action.job, error, self.now)
        return self.collect()

    def _answer(self, job: act.JobAction) -> Any:
        v = self.vehicles[job.sysid]
        if isinstance(job, act.Upload):
            return v.answer_upload(job)
        if isinstance(job, act.Download):
            return v.answer_download(job)
        if isinstance(job, act.Clear):
            return v.answer_clear(job)
        raise AssertionError(f"an exchange is driven, not answered: {job}")

    def answer(self, kind: type | None = None, sysid: int | None = None) -> int:
        """Answer every running Upload / Download / Clear (of ``kind``, ``sysid``) and every
        SET_MESSAGE_INTERVAL exchange as its vehicle does; mission starts are left to
        :meth:`drive`. A hook answering None leaves its job running. Returns how many ended."""
        ended = 0
        for job in list(self.open_jobs(kind, sysid)):
            if job.job not in self.jobs:
                continue  # cancelled by an answer before it
            if isinstance(job, act.Exchange):
                if not isinstance(job.machine, CommandExchange):
                    continue
                self.drive(job)
                ended += 1
                continue
            result = self._answer(job)
            if result is None:
                continue
            self.finish(job, result)
            ended += 1
        return ended

    def settle(self, max_rounds: int = 30) -> None:
        """Answer jobs and tick, at this instant, until no answerable job is left."""
        self.tick()
        for _ in range(max_rounds):
            if not self.answer():
                return
            self.tick()
        raise AssertionError(f"jobs still running after {max_rounds} rounds: {self.jobs}")

    def drive(self, job: act.Exchange, max_steps: int = 100) -> None:
        """Run an exchange against its vehicle as ``links.driver.pump`` does: each COMMAND_LONG
        it sends is answered (COMMAND_ACK), the vehicle's HEARTBEAT and SYS_STATUS reach it when
        it sends nothing, its timers fire at their deadlines (the clock moves to them);
        ``job_progress`` after each step and ``job_done`` once it is done."""
        v = self.vehicles[job.sysid]
        machine = job.machine
        gcs = (self.sup.settings.source_system, self.sup.settings.source_component)
        pending = machine.messages_to_send()
        for _ in range(max_steps):
            for msg in pending:
                if msg.get_type() == "COMMAND_LONG":
                    machine.receive_message(v.answer_command(msg, *gcs), self.now)
            self.sup.job_progress(job.job, self.now)
            self.collect()
            if machine.done:
                self.jobs.pop(job.job, None)
                self.sup.job_done(job.job, None, self.now)
                self.collect()
                return
            if job.job not in self.jobs:
                return  # cancelled
            pending = machine.messages_to_send()
            if pending:
                continue
            for msg in (v.heartbeat(), v.sys_status()):
                machine.receive_message(msg, self.now)
            pending = machine.messages_to_send()
            if pending or machine.done:
                continue
            deadline = machine.next_deadline()
            if deadline is not None and deadline > self.now:
                self.now = deadline
            machine.handle_timer(self.now)
            pending = machine.messages_to_send()
        raise AssertionError(f"{job.what} not done after {max_steps} steps")

    # --- what came out ------------------------------------------------------------------------

    def mark(self) -> int:
        """A place in ``log``: pass it as ``since`` to see only what came after."""
        return len(self.log)

    def actions(self, kind: type, since: int = 0) -> list[Any]:
        return [a for a in self.log[since:] if isinstance(a, kind)]

    def events(self, kind: str | None = None, since: int = 0) -> list[dict[str, Any]]:
        """The /daemon/events records (all, or of one kind)."""
        return [dict(a.message) for a in self.log[since:] if isinstance(a, act.Record)
                and a.topic.name == topics.DAEMON_EVENTS.name
                and (kind is None or a.message["kind"] == kind)]

    def kinds(self, since: int = 0) -> list[str]:
        return [e["kind"] for e in self.events(since=since)]

    def uploads(self, sysid: int | None = None, since: int = 0) -> list[act.Upload]:
        return [a for a in self.actions(act.Upload, since) if sysid is None or a.sysid == sysid]

    def decisions(self, since: int = 0) -> list[dict[str, Any]]:
        return [dict(a.message) for a in self.log[since:] if isinstance(a, act.Record)
                and a.topic.name == topics.DECISION.name]

    def sent(self, msg_type: str, since: int = 0, sysid: int | None = None) -> list[act.Send]:
        return [a for a in self.actions(act.Send, since) if a.message.get_type() == msg_type
                and (sysid is None or a.sysid == sysid)]

    def interval_requests(self, sysid: int, since: int = 0) -> list[str]:
        """The messages asked of ``sysid`` with SET_MESSAGE_INTERVAL, in order."""
        return [a.what.removeprefix("SET_MESSAGE_INTERVAL ")
                for a in self.actions(act.Exchange, since)
                if a.sysid == sysid and a.what.startswith("SET_MESSAGE_INTERVAL")]

    def phase(self, sysid: int) -> str:
        return self.sup.missions[sysid].phase.value

    def task_of(self, sysid: int) -> str | None:
        """The task whose waypoint the vehicle's mission holds (by coordinates)."""
        return task_of_items(self.vehicles[sysid].mission, self.sup.geo_tasks.values())


def task_of_items(items: Iterable[MissionItem], tasks: Iterable[GeoTask]) -> str | None:
    tasks = tuple(tasks)
    for it in items:
        if it.command != mavlink2.MAV_CMD_NAV_WAYPOINT:
            continue
        for t in tasks:
            if it.x == round(t.lat_deg * 1e7) and it.y == round(t.lon_deg * 1e7):
                return t.id
    return None


def waypoint_seq(items: Iterable[MissionItem], task: GeoTask) -> int:
    """The seq of ``task``'s waypoint in ``items``."""
    return next(it.seq for it in items if it.command == mavlink2.MAV_CMD_NAV_WAYPOINT
                and it.x == round(task.lat_deg * 1e7) and it.y == round(task.lon_deg * 1e7))
