"""The fleet supervisor: everything the daemon decides about its vehicles, with no I/O.

Fed every MAVLink message (``receive``), the time (``tick``), and the results of the jobs it
asked for (``job_done``), it answers with actions (``gcs_alloc.supervisor.actions``) that its
shell carries out on sockets, files and the clock. Its jobs, in the daemon's words:

* every vehicle is asked for the telemetry the allocation needs when it first appears, again
  after a reboot or a reconnect, and again while no position has arrived — REQUEST_DATA_STREAM
  for ArduPilot and SET_MESSAGE_INTERVAL per message, one exchange at a time (an ACK does not
  say which message it answers); a refusal is remembered until the vehicle reboots;
* before a vehicle's first decision its current mission is read back (the *inventory*): one
  that already is the mission of an open task (compared by meaning with what the planner makes
  for that task) seeds the engine's plan and is not uploaded again — a restart costs no uploads.
  The first decision waits for the fleet's reads and positions (``StartupPolicy``);
* each tick brings the fleet to now, lets the engine check arrivals and replan, and brings
  every live vehicle's mission in line with the plan (*reconcile*): an upload or clear per
  vehicle whose mission is not the planned one, each a job of its own, so a slow vehicle never
  delays another. Failures worth retrying are tried again ``UploadPolicy.retry_s`` later (a
  deadline, not a sleep); a refusal is final and holds the vehicle out for
  ``refusal_hold_s`` so that its task goes to another;
* with ``StartPolicy.auto`` a vehicle that holds its mission is made to fly it
  (``gcs_alloc.mission.start``: the autopilot's own sequence);
* it respects the operator: a vehicle armed in a manual mode, or whose mission is no longer the
  one we uploaded (MISSION_CURRENT.total changed, or a periodic read-back differs), is *held*:
  out of the allocation, never uploaded to, logged and told, until it is back in an automatic
  mode (a manual hold) or :meth:`FleetSupervisor.release` is called;
* the log gets every decision, upload and event; the operator's GCS a STATUSTEXT for what
  matters and our 1 Hz HEARTBEAT.

Each vehicle's mission is a :class:`MissionJob` whose :class:`Phase` says where it is, with the
deadline of its next step. A tick is cheap when nothing is decided: states are the registry's
cached ones and only their means are brought to now; covariances are propagated for a decision.

Each concern is a small sans-I/O part of its own, with its own unit tests, that the supervisor
composes: ``claims`` (who may fly where), ``batteries``, ``holds`` (holds and flight modes),
``streams`` (telemetry requests), ``rates`` (telemetry rates that follow the decision),
``startup`` (the startup reads, the first decision's wait), ``missions`` (the mission job),
``watch`` (is our mission still the vehicle's), ``decision_log``.
They are told facts and answer; the supervisor keeps the glue: jobs, the log, the GCS.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc import __version__
from gcs_alloc.alloc.costs import COST_UNITS
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.geofence import FenceRules, FenceSet, to_shapes
from gcs_alloc.mavlink_vocab import (
    MavAutopilot,
    MavComponent,
    MavSeverity,
    MavState,
    MavType,
)
from gcs_alloc.mcaplog import daemon_records, records, topics
from gcs_alloc.mission.client import (
    DownloadSucceeded,
    RoundTripEstimate,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.items import (
    HomePolicy,
    ItemDifference,
    MavCmd,
    MissionItem,
)
from gcs_alloc.mission.planner import EndAction, GeoPoint, PlannedMission, plan_route_mission
from gcs_alloc.mission.release import (
    ModeChange,
    ReleaseAction,
    Released,
    ReleaseFailed,
    release_mode,
)
from gcs_alloc.mission.start import (
    MissionStarted,
    MissionStarter,
    StartFailed,
    StartRefused,
    flies_mission,
)
from gcs_alloc.mission.stored import (
    StorageModel,
    VerifiedUpload,
    storage_model_for,
    verify_readback,
)
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor import decision_log
from gcs_alloc.supervisor.batteries import FleetBatteries
from gcs_alloc.supervisor.claims import ClaimBook
from gcs_alloc.supervisor.commit import CommitGate, wait_cost_per_s
from gcs_alloc.supervisor.eligibility import mean_of, positioned_motion, vehicle_input
from gcs_alloc.supervisor.engine import AllocationEngine, EngineDecision, TaskSpec, VehicleInput
from gcs_alloc.supervisor.holds import Hold, HoldBook, HoldChange, HoldEnded, HoldReason
from gcs_alloc.supervisor.missions import MissionJob, Phase, differences_text
from gcs_alloc.supervisor.quadplane import QuadPlaneCheck
from gcs_alloc.supervisor.rates import RateGovernor, figures_of
from gcs_alloc.supervisor.startup import StartupGate, route_in
from gcs_alloc.supervisor.streams import IntervalAsk, StreamRequester
from gcs_alloc.supervisor.watch import MissionWatch
from gcs_alloc.telemetry.propagate import mean_at
from gcs_alloc.telemetry.registry import Motion, RegistryEventKind, VehicleRegistry
from gcs_alloc.telemetry.state import VehicleKey, VehicleState
from gcs_alloc.vehicle_types import VehicleType, vehicle_type_of

if TYPE_CHECKING:  # the shell's settings type composes the units' policies; no import at run time
    from gcs_alloc.daemon.settings import DaemonSettings, Fence, GeoTask, RallyPoint

__all__ = ["FleetSupervisor", "Hold", "HoldReason", "MissionJob", "Phase", "SupervisorStats"]

log = logging.getLogger(__name__)

@dataclass(slots=True)
class SupervisorStats:
    """Counters for the status file, the log and tests (the shell counts messages, log write
    errors and STATUSTEXTs here too)."""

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


class _JobKind(StrEnum):
    READ = "read"
    CHECK = "check"
    MISSION = "mission"
    START = "start"
    INTERVAL = "interval"
    RELEASE = "release"


@dataclass(slots=True)
class _Job:
    kind: _JobKind
    sysid: int
    mission: MissionJob | None = None
    machine: Any = None
    why: str = ""
    tasks: tuple[str, ...] = ()  # RELEASE: the tasks it may have flown to when it began


def _autopilot_key(sysid: int) -> VehicleKey:
    """The vehicle's autopilot (component 1): its HEARTBEAT, its missions."""
    return VehicleKey(sysid, MavComponent.AUTOPILOT1)


def _frame_at(fence: Fence) -> LocalFrame:
    """A local frame at ``fence`` (its first vertex, or its centre): where fences are checked
    before the daemon has its own frame."""
    lat, lon = fence.polygon[0] if fence.polygon else fence.center or (0.0, 0.0)
    return LocalFrame(lat_deg=lat, lon_deg=lon, alt_m=0.0)


class FleetSupervisor:
    """The daemon's decisions (see the module docstring); of ``settings`` only the units'
    policies, the fleet, the origin, the tasks and our MAVLink identity are read here."""

    def __init__(self, settings: DaemonSettings) -> None:
        self.settings = settings
        self.stats = SupervisorStats()
        self.registry = VehicleRegistry(settings.registry)
        self.engine = AllocationEngine(settings.engine, [])
        self.frame: LocalFrame | None = None
        self.geo_tasks: dict[str, GeoTask] = {t.id: t for t in settings.tasks}
        self.last_decision: EngineDecision | None = None
        self.decision_id = 0
        self._out: list[act.Action] = []
        self._jobs: dict[int, _Job] = {}
        self._next_job = 0
        self._routed: dict[int, int] = {}  # sysid -> link index
        self.missions: dict[int, MissionJob] = {}
        self._location_logged_at: dict[int, float] = {}
        # For the log's pictures: each task's place in the frame, the plan as of this tick.
        self._task_enu: dict[str, tuple[float, float, float]] = {}
        self._plan_logged: Mapping[int, str] = {}
        self._registered: set[str] = set()
        self._last_heartbeat_s = -math.inf
        # Set to tick at once (the eligible set may have grown); a deadline to tick at.
        self._kicked = False
        self._wake_at_s: float | None = None
        # The vehicles whose mission may wait for a retry (only MissionJob.failed starts a wait):
        # next_deadline looks at these, not at every mission.
        self._retry_waits: set[int] = set()
        self._eligible_ids: frozenset[int] = frozenset()
        # Startup: each vehicle's mission is read before its first decision.
        self.startup = StartupGate(settings.startup, settings.fleet)
        # The operator: holds and flight modes, suspected mission changes, mission checks.
        self.hold_book = HoldBook(settings.holds)
        self.watch = MissionWatch(settings.holds)
        self._round_trips: dict[int, RoundTripEstimate] = {}
        self._starts: dict[int, int] = {}  # sysid -> job
        self.streams = StreamRequester(settings.streams, own_system=settings.source_system,
                                       own_component=settings.source_component)
        # Which ArduPlanes are QuadPlanes (their HEARTBEAT says FIXED_WING either way).
        self.quadplanes = QuadPlaneCheck(own_system=settings.source_system,
                                         own_component=settings.source_component)
        # Position and covariance rates that follow each decision (None: off).
        adaptive = settings.streams.adaptive
        self.rates = RateGovernor(adaptive, settings.streams.message_rates_hz) \
            if adaptive.enabled else None
        # Who may be flying to which task; a vehicle's mode-change release job; uploads waiting
        # for another vehicle's release (sysid -> (task, claimant), said once).
        release = settings.release
        self.claims = ClaimBook(settle_s=release.settle_s, silent_s=release.silent_s)
        self.commit = CommitGate(settings.commit)
        # Where each vehicle was when its mission (that route) started: what it flew toward its
        # task since counts against turning it round (the hysteresis' switch cost).
        self._started_at: dict[int, tuple[tuple[str, ...], FloatArray]] = {}
        self._wait_told: set[int] = set()
        self._releases: dict[int, int] = {}  # sysid -> job
        self._waiting: dict[int, tuple[str, int]] = {}
        self._last_heard_s: dict[int, float] = {}
        # Batteries: each vehicle's charge, consumption and home (EnergyBook); the last
        # decision's figures per vehicle; the vehicles sent home.
        self.batteries = FleetBatteries(settings.energy, self.registry,
                                        horizontal=settings.engine.horizontal,
                                        default_speed_m_s=settings.engine.default_speed_m_s)
        self._sent_home: set[int] = set()
        #: Vehicles we stopped in the air (release action hold) and gave nothing since.
        self._holding: set[int] = set()
        self._left_out: tuple[str, ...] = ()  # tasks the last route decision could not plan
        # The fences, in the frame once it is set; the tasks they refuse (id -> why), told once.
        self.fences: FenceRules | None = None
        self.refused: dict[str, str] = {}
        self._refused_told: set[tuple[str, str]] = set()
        self._done = False
        if settings.origin is not None:
            self._set_frame(LocalFrame(lat_deg=settings.origin[0], lon_deg=settings.origin[1],
                                       alt_m=settings.origin[2]))

    # --- the shell's side ---------------------------------------------------------------------

    def take_actions(self) -> list[act.Action]:
        """What to do now, in order (and forget it)."""
        out, self._out = self._out, []
        return out

    def next_deadline(self) -> float | None:
        """When the next :meth:`tick` is needed at the latest beyond the shell's period (-inf:
        at once), or None."""
        if self._kicked:
            return -math.inf
        times = []
        for sysid in list(self._retry_waits):  # called for every message: not every mission
            m = self.missions.get(sysid)
            if m is None or m.phase is not Phase.RETRY_WAIT:
                self._retry_waits.discard(sysid)
            elif m.retry_at_s is not None:
                times.append(m.retry_at_s)
        if self._wake_at_s is not None:
            times.append(self._wake_at_s)
        return min(times) if times else None

    def route(self, sysid: int) -> int | None:
        """The index of the link ``sysid`` was last heard on."""
        return self._routed.get(sysid)

    def running_jobs(self) -> list[int]:
        return list(self._jobs)

    def stop_jobs(self) -> None:
        """The daemon stops: every job is cancelled (and said so in the status)."""
        for job_id, job in list(self._jobs.items()):
            if job.kind is _JobKind.START and job.mission is not None:
                job.mission.start_cancelled(None)
            self._out.append(act.CancelJob(job_id))
        self._jobs.clear()
        self._releases.clear()

    # --- lifecycle ----------------------------------------------------------------------------

    def started(self, links: Sequence[str], now_s: float) -> None:
        s = self.settings
        self._event("start", f"gcs-alloc {__version__}: links {', '.join(links)}; {len(s.tasks)} tasks; "
                             f"policy {s.engine.policy}", now_s,
                    details={records.PIPELINE_DETAILS_KEY: records.pipeline_details(
                        registry=s.registry, propagation=s.propagation, fleet=s.fleet,
                        horizontal=s.engine.horizontal, speeds_m_s=s.vehicle_speeds_m_s)})

    def reload(self, tasks: Sequence[GeoTask], now_s: float, *,
               told: str | None = None, fences: Sequence[Fence] | None = None,
               rally: Sequence[RallyPoint] | None = None) -> list[str]:
        """New task set (SIGHUP, or the operator's ``gcs-alloc tasks``): the engine replans on
        its next tick. Returns changed ids. ``told``: what changed, in words, also said to the
        GCS (a STATUSTEXT) and logged with the event. ``fences``: new fences (None: the same);
        then every mission is made again against them, from where its vehicle is (a task now
        inside an exclusion zone is refused, and the vehicle flying it ends its mission).
        ``rally``: new rally points (None: the same), for the missions made from now on.

        Raises
        ------
        InputError
            The new fences cannot be kept together (inclusion zones with no common area, one
            that leaves no room inside the margin): nothing changes.
        """
        rules: FenceRules | None = None
        if fences:  # checked before anything changes (before the frame: in one at a fence)
            rules = self._fence_rules(fences, self.frame or _frame_at(fences[0]))
        before = self.geo_tasks
        if rally is not None:
            self.settings = dataclasses.replace(self.settings, rally=tuple(rally))
        if fences is not None:
            was = len(self.settings.fences)
            self.settings = dataclasses.replace(self.settings, fences=tuple(fences))
            if self.frame is not None:
                self._set_fences(rules)
        self.geo_tasks = {t.id: t for t in tasks}
        changed = self.engine.set_tasks(self._task_specs()) if self.frame is not None else []
        self._event("config_reload", f"tasks reloaded; changed: {changed}"
                    + (f" ({told})" if told else ""), now_s)
        if told:
            self._tell(f"gcs-alloc: tasks changed: {told}")
        self._tell_refused(now_s)
        # A task that kept its id but moved: the vehicle given it holds the old place. Its
        # mission is made again at the next reconcile (if the plan still gives it that task).
        moved = {tid for tid, t in self.geo_tasks.items() if tid in before and
                 (before[tid].lat_deg, before[tid].lon_deg, before[tid].alt_rel_m,
                  self._service_s(before[tid]))
                 != (t.lat_deg, t.lon_deg, t.alt_rel_m, self._service_s(t))}
        if fences is not None:
            self._event("fences_changed", f"fences changed ({was} -> {len(fences)}): every "
                        "mission made again against them", now_s,
                        details={"fences": [f.name or f.kind for f in fences]})
            self._tell(f"gcs-alloc: fences changed ({was} -> {len(fences)}): re-planning",
                       MavSeverity.WARNING)
        for sysid, mission in self.missions.items():
            if (moved & set(mission.route)) or (fences is not None and mission.route):
                # Only a running mission has a job to cancel.
                why = "task changed" if moved & set(mission.route) else "fences changed"
                self._cancel_job(mission.give_up(-math.inf, f"{why}: to be uploaded again"))
                mission.verified = False
                self._cancel_start(sysid, why, now_s)
        return changed

    # --- the operator -------------------------------------------------------------------------

    @property
    def holds(self) -> dict[int, dict[HoldReason, Hold]]:
        """Vehicles held out of the allocation, with why (a copy)."""
        return self.hold_book.holds()

    def held(self, sysid: int) -> bool:
        return self.hold_book.held(sysid)

    @property
    def intervals_refused(self) -> dict[int, dict[str, str]]:
        """The telemetry each vehicle refused (a copy): ``{sysid: {message: MAV_RESULT}}``."""
        return self.streams.refused()

    def release(self, sysid: int, now_s: float) -> bool:
        """The operator gives ``sysid`` back: every hold ends, and it rejoins the allocation on
        the next tick (a manual mode it is in now no longer holds it; a new one will). Its
        mission is then made the planned one again. False if it was not held."""
        held = self.hold_book.release(sysid)
        if not held:
            return False  # nothing changes: a manual mode it is in may still hold it
        self.watch.released(sysid)
        mission = self.missions.get(sysid)
        if mission is not None and HoldReason.UPLOAD_FAILED in held and mission.final:
            mission.phase = Phase.GAVE_UP
        self._event("hold_released", f"vehicle {sysid}: released by the operator "
                                     f"(was held: {', '.join(held)})", now_s)
        self._tell(f"gcs-alloc: veh {sysid} released by the operator")
        return True

    def _hold(self, sysid: int, reason: HoldReason, detail: str, now: float,
              until_s: float | None = None) -> None:
        started = self.hold_book.hold(sysid, reason, detail, now, until_s)
        if started is not None:
            self._hold_changed(started, now)

    def _hold_changed(self, change: HoldChange, now: float) -> None:
        """React to a hold that started (hands off the vehicle) or ended."""
        sysid = change.sysid
        if isinstance(change, HoldEnded):
            mission = self.missions.get(sysid)
            if change.reason is HoldReason.UPLOAD_FAILED and mission is not None and mission.final:
                mission.phase = Phase.GAVE_UP  # tried again
            self._event("hold_ended", change.logged, now)
            self._tell(change.told)
            return
        reason = change.hold.reason
        self.stats.holds += 1
        # Hands off: no upload or check runs to a held vehicle.
        mission = self.missions.get(sysid)
        if mission is not None and mission.running and reason is not HoldReason.UPLOAD_FAILED:
            self._cancel_job(mission.give_up(now, "cancelled: vehicle held"))
        self._cancel_job(self.watch.stop(sysid))
        self._cancel_start(sysid, "vehicle held", now)
        if reason is not HoldReason.UPLOAD_FAILED:  # someone else is in charge: no mode fight
            self._cancel_job(self._releases.pop(sysid, None))
        self._event("vehicle_held", change.logged, now)
        self._tell(change.told, MavSeverity.WARNING)

    # --- ingest -------------------------------------------------------------------------------

    def receive(self, msg: Any, link: int, now: float) -> None:
        """Every message from every link (``link``: its index), at its arrival time."""
        sysid = msg.get_srcSystem()
        if self.settings.fleet is not None and sysid not in self.settings.fleet:
            self.stats.ignored_sysid += 1
            return
        self._routed[sysid] = link
        self.registry.ingest(msg, now)
        kind = msg.get_type()
        if msg.get_srcComponent() == MavComponent.AUTOPILOT1:
            self._last_heard_s[sysid] = now
            if kind in ("SYS_STATUS", "BATTERY_STATUS", "GLOBAL_POSITION_INT"):
                mode = self.hold_book.mode(sysid)
                self.batteries.observe(sysid, kind, now, armed=mode is not None and mode.armed)
        if kind == "MISSION_ITEM_REACHED":
            self._on_item_reached(sysid, msg, now)
        elif kind == "PARAM_VALUE" and msg.get_srcComponent() == MavComponent.AUTOPILOT1:
            if self.quadplanes.param_value(sysid, msg.param_id, float(msg.param_value)):
                found = self._vehicle_type(sysid).value
                self._event("vehicle_type", f"vehicle {sysid}: Q_ENABLE "
                            f"{float(msg.param_value):g}: {found}", now,
                            details={"sysid": sysid, "vehicle_type": found})
                self._kicked = True  # it may be allocated now
                self._read_if_new(_autopilot_key(sysid), now)  # its mission read, now for its kind
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == MavComponent.AUTOPILOT1 and \
                int(msg.autopilot) != MavAutopilot.INVALID:
            if sysid not in self.settings.vehicle_types:  # the config says: nothing to ask
                ask = self.quadplanes.heartbeat(sysid, autopilot=int(msg.autopilot),
                                                mav_type=int(msg.type), now_s=now)
                if ask is not None:
                    self._out.append(act.Send(ask, sysid))
            mode = self.hold_book.heartbeat(sysid, autopilot=int(msg.autopilot),
                                            base_mode=int(msg.base_mode),
                                            custom_mode=int(msg.custom_mode), now_s=now,
                                            vehicle_type=self._vehicle_type(sysid))
            if not mode.armed:
                self._sent_home.discard(sysid)  # landed: it may fly again (a new battery)
                self._holding.discard(sysid)
            self._read_if_new(_autopilot_key(sysid), now)
            name = mode.info.name
            self.claims.heartbeat(sysid, flying_mission=self._flying_it(sysid), now_s=now,
                                  mode=name if mode.armed else f"{name}, disarmed")
            self._claims_ended()
        elif (kind == "GLOBAL_POSITION_INT" and self.startup.is_ready(sysid)
              and sysid not in self._eligible_ids and not self.held(sysid)
              and self.registry.conflict(sysid, now) is None):
            self._kicked = True  # it may be eligible now (a first fix, or back from stale)
        elif kind == "MISSION_CURRENT":
            # MISSION_CURRENT.total is the cheap sign that someone else changed the mission.
            self.watch.mission_current(sysid, self.missions.get(sysid),
                                       int(getattr(msg, "total", 0)), now)
        for ev in self.registry.drain_events():
            self._event(ev.kind.value, f"{ev.key}: {ev.detail}", now)
            if ev.kind in (RegistryEventKind.VEHICLE_APPEARED, RegistryEventKind.VEHICLE_REBOOTED):
                if ev.kind is RegistryEventKind.VEHICLE_REBOOTED:
                    self.streams.rebooted(ev.key.sysid)  # new firmware, maybe
                    self.quadplanes.rebooted(ev.key.sysid)
                self._request_streams(ev.key.sysid, now)
                self.startup.heard(now)
        if self.frame is None and self.settings.origin is None and kind == "GLOBAL_POSITION_INT":
            state = self.registry.state(VehicleKey(sysid, msg.get_srcComponent()), now)
            if state is not None:
                self._set_frame(LocalFrame(lat_deg=state.lat_deg, lon_deg=state.lon_deg,
                                           alt_m=state.alt_msl_m - state.alt_rel_m), now)

    def link_reconnected(self, link: int, now: float) -> list[int]:
        """A link (re)connected: its vehicles are asked for their telemetry again — an autopilot
        may have forgotten the rates asked on the old connection. Returns those asked."""
        routed = sorted(sysid for sysid, lk in self._routed.items() if lk == link)
        for sysid in routed:
            self._request_streams(sysid, now)
        return routed

    def _on_item_reached(self, sysid: int, msg: Any, now: float) -> None:
        mission = self.missions.get(sysid)
        if mission is None or not mission.verified or mission.planned is None:
            return
        task_id = mission.planned.task_at(int(msg.seq))
        if task_id is None:
            return
        if self.engine.task_done(task_id, now):
            self.claims.task_done(task_id, now)
            self.stats.tasks_done += 1
            self._event("task_done", f"vehicle {sysid} reached task {task_id}", now)
        if task_id not in mission.reached:  # the vehicle's own word, even after the position's
            mission.reached.add(task_id)
            self._event("task_item_reached",
                        f"vehicle {sysid} reached task {task_id} "
                        f"(MISSION_ITEM_REACHED seq {msg.seq})", now,
                        details={"sysid": sysid, "task_id": task_id, "seq": msg.seq})

    def _set_frame(self, frame: LocalFrame, now: float = 0.0) -> None:
        self.frame = frame
        self.registry.set_frame(frame)
        self._set_fences(self._fence_rules(self.settings.fences, frame))
        self.engine.set_tasks(self._task_specs())
        self._tell_refused(now)
        for key in self.registry.keys():  # noqa: SIM118 - a VehicleRegistry, not a dict
            self._read_if_new(key, now)  # those heard before the frame: HEARTBEAT came early

    def _fence_rules(self, fences: Sequence[Fence], frame: LocalFrame) -> FenceRules | None:
        """``fences`` in ``frame``, kept with the configured margin and crossing (None: no
        fence). Raises InputError when they cannot be kept together."""
        if not fences:
            return None
        policy = self.settings.fence_policy
        return FenceRules(fences=FenceSet(to_shapes(frame, fences), margin_m=policy.margin_m),
                          crossing=policy.crossing)

    def _set_fences(self, rules: FenceRules | None) -> None:
        """The fences for the supervisor and the engine (none: no fence, and no task refused
        by one)."""
        self.fences = rules
        if rules is None:
            self.refused = {}
        self.engine.fences = rules

    def _task_specs(self) -> list[TaskSpec]:
        assert self.frame is not None
        out = []
        for t in self.geo_tasks.values():
            enu = self.frame.to_enu_m(t.lat_deg, t.lon_deg, self.frame.alt_m + t.alt_rel_m)
            cov: FloatArray | None
            if t.cov_enu_m2 is not None:
                cov = np.array(t.cov_enu_m2, dtype=float)
            else:
                cov = None if not t.sigma_m else np.eye(3) * t.sigma_m**2
            out.append(TaskSpec(id=t.id, name=t.name, enu_m=np.asarray(enu, dtype=float),
                                cov_enu_m2=cov, service_s=self._service_s(t),
                                prize=None if t.required else t.priority))
        self._task_enu = {t.id: (float(t.enu_m[0]), float(t.enu_m[1]), float(t.enu_m[2]))
                          for t in out}
        if self.fences is not None:  # a task the fences refuse is never planned
            self.refused = self.fences.refusals(
                [(t.id, float(t.enu_m[0]), float(t.enu_m[1])) for t in out])
            out = [t for t in out if t.id not in self.refused]
        return out

    def _tell_refused(self, now: float) -> None:
        """Each task the fences refuse, logged and told once (for each reason)."""
        for task_id, why in sorted(self.refused.items()):
            if (task_id, why) in self._refused_told:
                continue
            self._refused_told.add((task_id, why))
            self._event("task_refused", f"task {task_id} refused: {why}", now,
                        details={"task_id": task_id, "reason": why})
            self._tell(f"gcs-alloc: {task_id} refused: {why}", MavSeverity.WARNING)

    def _fence_cut(self, vehicles: Sequence[VehicleInput]) -> set[tuple[int, str]]:
        """The (vehicle, open task) pairs whose leg the fences do not allow, from the
        vehicles' means: no way round, or (``forbid``) a straight line that crosses."""
        tasks = self.engine.open_tasks()
        if self.fences is None or not vehicles or not tasks:
            return set()
        _, cut = self.fences.legs_m([np.asarray(v.mean_enu_m)[:2] for v in vehicles],
                                    [np.asarray(t.enu_m)[:2] for t in tasks])
        return {(v.sysid, tasks[j].id) for i, v in enumerate(vehicles)
                for j in np.flatnonzero(cut[i])}

    def _detours(self, points: Sequence[tuple[str, GeoPoint]], start: GeoPoint,
                 home: GeoPoint | None) -> tuple[dict[str, tuple[tuple[float, float], ...]],
                                                 tuple[tuple[float, float], ...]]:
        """The ways round the fences of a mission from ``start`` through ``points``: per task
        the (lat_deg, lon_deg) pass-through points before it, and those of the way ``home``
        (with RTL; with RALLY, ``home`` is the rally point). Empty without fences or with
        ``forbid`` (a crossing leg is not planned)."""
        rules, frame = self.fences, self.frame
        if rules is None or frame is None or rules.crossing != "around":
            return {}, ()

        def en(p: GeoPoint) -> FloatArray:
            return frame.to_enu_m(p.lat_deg, p.lon_deg, frame.alt_m)[:2]

        def geo(way: Sequence[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
            return tuple(frame.to_geodetic((e, n, 0.0))[:2] for e, n in way)

        via: dict[str, tuple[tuple[float, float], ...]] = {}
        here = en(start)
        for tid, point in points:
            there = en(point)
            if way := rules.path(here, there):
                via[tid] = geo(way)
            here = there
        home_via: tuple[tuple[float, float], ...] = ()
        if home is not None and self.settings.template.end_action in (EndAction.RTL,
                                                                      EndAction.RALLY):
            home_via = geo(rules.path(here, en(home)))
        return via, home_via

    # --- telemetry requests -------------------------------------------------------------------

    def _request_streams(self, sysid: int, now: float) -> None:
        if sysid not in self._routed:
            return
        self.stats.stream_requests += 1
        data_stream, ask = self.streams.request(sysid, now)
        self._out.append(act.Send(data_stream, sysid))
        self._ask_interval(ask)

    def _ask_interval(self, ask: IntervalAsk | None) -> None:
        if ask is not None:
            self._run(act.Exchange, _Job(_JobKind.INTERVAL, ask.sysid), machine=ask.exchange,
                      what=f"SET_MESSAGE_INTERVAL {ask.message}")

    def _interval_done(self, job: _Job, now: float) -> None:
        refusal, ask = self.streams.answered(job.sysid, now)
        if refusal is not None:
            self._event("interval_refused", refusal.logged, now, details=refusal.details)
        self._ask_interval(ask)

    def _follow_rates(self, out: EngineDecision, vehicles: Sequence[VehicleInput],
                      now: float) -> None:
        """The decision's vehicles' position and covariance rates (``rates``): each change
        logged, and each rate a vehicle has not accepted yet asked."""
        if self.rates is None:
            return
        engine = self.settings.engine
        figures = figures_of(out, vehicles, self.engine.last_cost_model,
                             flying={v.sysid for v in vehicles if self._flying_it(v.sysid)},
                             speed_m_s=engine.default_speed_m_s or self.settings.energy.speed_m_s,
                             acceptance_radius_m=engine.acceptance_radius_m)
        for change in self.rates.decided(figures, now, self.streams.refused()):
            self._event("telemetry_rates", change.logged, now, details=change.details)
        for v in vehicles:
            if v.sysid in self._routed:
                self._ask_interval(self.streams.set_rates(v.sysid, self.rates.rates_hz(v.sysid),
                                                          now))

    # --- the tick -----------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        """Bring everything to ``now``: holds, arrivals, a decision if one is due, each
        vehicle's mission, the checks of our missions, our HEARTBEAT."""
        self._kicked = False
        self._wake_at_s = None
        if self.frame is not None:
            self._plan_logged = self.engine.plan
            for change in self.hold_book.update(now):
                self._hold_changed(change, now)
            eligible = self._eligible(now)
            ids = [key.sysid for key, _ in eligible]
            self._eligible_ids = frozenset(ids)
            plan = self.engine.plan
            means = {key.sysid: mean_of(key, motion, now) for key, motion in eligible
                     if key.sysid in plan}
            for tid in self.engine.check_arrivals(means, now):
                self.claims.task_done(tid, now)
                self.stats.tasks_done += 1
                self._event("task_done", f"task {tid} reached (within acceptance radius)", now)
            self.claims.expire_silent(self._last_heard_s, now)
            self._claims_ended()
            for sysid in self.commit.expired(now):
                self.engine.request_replan(f"vehicle {sysid}'s wait for a fix is over")
            reason = self.engine.replan_reason(now, ids)
            if reason is not None and eligible and self._may_decide(now, self._eligible_ids):
                self._decide(now, [self._turning(vehicle_input(
                    self._state(key, now), now, self.settings.propagation,
                    self.settings.vehicle_speeds_m_s)) for key, _ in eligible], reason)
            self._retry_due(now, self._eligible_ids)
            if self.last_decision is not None:
                stale = self.engine.replan_deferred(now)  # a plan known to be stale
                if not stale:
                    self._follow_plan(now)
                self._reconcile(now, ids, stale=stale)
            self._watch_missions(now)
        self._heartbeat(now)
        if (self.settings.exit_when_done and not self._done and self.frame is not None
                and self.engine.tasks and not self.engine.open_tasks() and not self.uploading()
                and not self.claims.releasing() and not self._releases):
            self._done = True
            self._event("done", "every task is done", now)
            self._out.append(act.Stop("every task is done"))

    def _eligible(self, now: float) -> list[tuple[VehicleKey, Motion]]:
        """The vehicles that take part now (fresh, ready, not held, no conflict), with their
        motions; vehicles heard without a position are asked again, positions logged. Their
        states are built only where they are read (a location logged, a decision): most change
        between two ticks, and a tick needs only where each vehicle is."""
        out = []
        for key in self.registry.keys():  # noqa: SIM118 - a VehicleRegistry, not a dict
            if self.settings.fleet is not None and key.sysid not in self.settings.fleet:
                continue
            if self.registry.motion(key) is None:  # None exactly when its state is
                if self.streams.due(key.sysid, now):
                    self._request_streams(key.sysid, now)
                continue
            motion = positioned_motion(self.registry, key, now, self.settings.propagation)
            if motion is None:
                continue
            if self._location_due(key, now):
                self._log_location(key, self._state(key, now), now)
            if not self.startup.is_ready(key.sysid) or self.held(key.sysid):
                continue
            if not self.quadplanes.settled(key.sysid, now):  # plane or QuadPlane: not known yet
                continue
            out.append((key, motion))
        return out

    def _state(self, key: VehicleKey, now: float) -> VehicleState:
        """The state of a vehicle :func:`positioned_motion` has just let in."""
        state = self.registry.state(key, now)
        assert state is not None  # the motion was there: so is the state
        return state

    def _may_decide(self, now: float, eligible: frozenset[int]) -> bool:
        """The first decision waits for the fleet to be heard, its missions read and its
        positions in (a real autopilot gives its first position 30 s or more after its first
        HEARTBEAT: deciding on the first vehicle with a fix would hand out tasks one vehicle at
        a time) — at most ``StartupPolicy.max_wait_s`` after the first vehicle was eligible."""
        if self.last_decision is not None:
            return True
        verdict = self.startup.may_decide(now, eligible)
        self._wake_at_s = verdict.wake_at_s  # the deadline that may let it decide
        return verdict.decide

    def uploading(self) -> bool:
        return any(m.running for m in self.missions.values())

    def _decide(self, now: float, vehicles: Sequence[VehicleInput], reason: str) -> None:
        previous_plan = self.engine.plan
        previous_routes = self.engine.routes if self.engine.routing else {}
        # A task another vehicle (held, stale, silent) may still be flying to is handed to none;
        # one whose last HEARTBEAT says it flies no mission (disarmed, a pilot's mode) is free.
        inside = {v.sysid for v in vehicles}
        self.claims.follow_plan({k: r for k, r in self.engine.routes.items() if k in inside}, now)
        self._claims_ended()
        blocked = self.claims.blocked(inside)
        fliers = self.batteries.fliers(vehicles)
        batteries = self.batteries.assess(fliers, self.engine.open_tasks(), blocked, self.fences)
        forbidden = batteries.forbidden
        # The fences' forbidden pairs (the routes find their own, from where each route starts).
        cut = set() if self.engine.routing else self._fence_cut(vehicles)
        inside_ids = {v.sysid for v in vehicles}
        walled = sorted(t.id for t in self.engine.open_tasks() if t.id not in blocked
                        and inside_ids and all((s, t.id) in cut for s in inside_ids))
        kinds = self._type_cut(vehicles)
        banned = sorted(set(forbidden) | cut | kinds) if cut or kinds else forbidden
        out = self.engine.decide(now, vehicles, reason, blocked=blocked, forbidden=banned,
                                 limits=self.batteries.limits(fliers, self.engine.routing),
                                 switch_cost=self._switch_costs(vehicles))
        out = self._judge_commit(out, now)
        self.decision_id += 1
        self.stats.decisions += 1
        self.last_decision = out
        self.batteries.decided(fliers, batteries, out)
        self._log_decision(out, vehicles, now, previous_plan)
        self._follow_rates(out, vehicles, now)
        rows = {r.sysid: r for r in out.rows}
        unit = COST_UNITS.get(self.settings.engine.cost, "")
        if out.route_verdict is None:
            for sysid, (old, new) in sorted(out.changes.items()):
                self._tell(decision_log.change_text(sysid, old, new, rows.get(sysid), unit))
        else:  # a route changed: said whole, with its cost and its chance of coming home
            for sysid in sorted(set(previous_routes) | set(out.routes)):
                route = tuple(out.routes.get(sysid, ()))
                if route != previous_routes.get(sysid, ()):
                    self._tell(decision_log.route_text(sysid, route, rows.get(sysid), unit,
                                          self.batteries.figures.get(sysid)))
        left = tuple(walled) if out.route_verdict is None else out.route_verdict.left_out
        if out.route_verdict is not None and left and self.fences is not None:
            # With routes the fences' cut is the routes' own: a task left out that no vehicle
            # has a way to is the fences' doing, not the batteries'.
            cut = self._fence_cut(vehicles)
            walled = sorted(t for t in left if inside_ids
                            and all((s, t) in cut for s in inside_ids))
        if left != self._left_out:
            self._left_out = left
            optional = [t for t in left if t in self.geo_tasks and not self.geo_tasks[t].required]
            why, told = decision_log.left_out_texts(left, optional, walled)
            if left:
                self._event("route_left_out", f"decision {self.decision_id}: {why}", now,
                            details={"decision_id": self.decision_id, "tasks": list(left),
                                     "optional": optional})
            if told is not None:
                self._tell(told, MavSeverity.WARNING)
        figures = self.batteries.figures
        if figures:
            self._event("energy", f"decision {self.decision_id}: batteries: "
                                  + "; ".join(f"veh {k} {e['remaining_pct']:.0f} %"
                                              for k, e in sorted(figures.items())), now,
                        details={"decision_id": self.decision_id, "forbidden": [
                            [k, t] for k, t in forbidden], "vehicles": {
                            str(k): e for k, e in sorted(figures.items())}})
        self._send_home_if_stranded(vehicles, forbidden, now)
        self._end_when_done(now)
        self._tell_waits(now)

    def _switch_costs(self, vehicles: Sequence[VehicleInput]) -> dict[int, float]:
        """Per vehicle flying the mission of its planned task, the metres it has flown since the
        mission started (seconds at its speed with the travel-time cost): what giving it another
        task now throws away, which the hysteresis adds to the candidate's cost."""
        out: dict[int, float] = {}
        if not self.settings.engine.switch_cost:
            return out
        d = 2 if self.settings.engine.horizontal else 3
        for v in vehicles:
            started = self._started_at.get(v.sysid)
            mission = self.missions.get(v.sysid)
            planned = self.engine.plan.get(v.sysid)
            if (started is None or mission is None or tuple(mission.route) != started[0]
                    or planned is None or planned not in mission.route
                    or not self._flying_it(v.sysid)):
                continue
            flown = float(np.linalg.norm(np.asarray(v.mean_enu_m)[:d] - started[1][:d]))
            if self.settings.engine.cost == "travel_time":
                speed = v.speed_m_s or self.settings.engine.default_speed_m_s
                flown = flown / speed if speed else 0.0
            if flown > 0.0:
                out[v.sysid] = flown
        return out

    # --- commit now or wait ---------------------------------------------------------------------

    def _judge_commit(self, out: EngineDecision, now: float) -> EngineDecision:
        """The commit gate's verdict on a single-task decision (routes: committed at once); the
        verdict rides on the decision into the log (``commit``), where replay re-derives it."""
        decision, problem = out.decision, out.problem
        if decision is None or problem is None or out.route_verdict is not None:
            self.commit.clear()
            return out
        cfg = self.settings.engine
        d = problem.dim
        index, _ = decision.plan_index({vid: self.engine.plan.get(int(vid))
                                        for vid in decision.vehicle_ids})
        sysids = [int(v) for v in decision.vehicle_ids]

        # Each vehicle's covariance now, once (the gate asks it for every horizon).
        current = {s: self.registry.forecast(_autopilot_key(s), now, 0.0) for s in sysids}

        def forecast(sysid: int, dt_s: float) -> tuple[FloatArray, FloatArray] | None:
            now_f = current.get(sysid)
            then = None if now_f is None else self.registry.forecast(_autopilot_key(sysid),
                                                                     now, dt_s)
            if now_f is None or then is None:
                return None
            return now_f.cov_enu_m2[:d, :d], then.cov_enu_m2[:d, :d]

        def settle_text(sysid: int) -> str | None:
            est = self.registry.settle(_autopilot_key(sysid), now)
            return None if est is None else f"veh {sysid}: {est.describe()}"

        speed = cfg.default_speed_m_s or self.settings.energy.speed_m_s
        per_s = wait_cost_per_s(self.settings.commit, cfg.cost, self.settings.vehicle_speeds_m_s,
                                speed)
        cost = self.engine.last_cost_model  # the decision's own (its fences' detours built once)
        assert cost is not None
        record = self.commit.judge(now_s=now, problem=problem, cost_model=cost, plan=index,
                                   expected_cost=decision.expected_cost, sysids=sysids,
                                   forecast=forecast, settle_text=settle_text,
                                   wait_cost_per_s={s: per_s(s) for s in sysids})
        return out if record is None else dataclasses.replace(out, commit=record)

    def _tell_waits(self, now: float) -> None:
        """Each vehicle that starts waiting: an event and a GCS text, once per wait."""
        waits = self.commit.waits()
        for sysid, w in sorted(waits.items()):
            if sysid in self._wait_told:
                continue
            self._wait_told.add(sysid)
            self._event("commit_wait", f"vehicle {sysid}: {w.why}", now,
                        details={"sysid": sysid, "until_s": w.until_s, "since_s": w.since_s,
                                 "decision_id": self.decision_id})
            self._tell(f"gcs-alloc: veh {sysid} {w.why}"[:200])
        self._wait_told &= set(waits)

    def _reconcile(self, now: float, sysids: Sequence[int], *, stale: bool = False) -> None:
        """Bring each live, free vehicle's mission in line with the plan (a stale or held
        vehicle is left alone until it is back). A vehicle that lost its task to another is
        cleared; one whose task is done keeps its mission. ``stale``: a replan is asked for and
        held back (``AllocationEngine.replan_deferred``): no mission is cleared for a plan that
        the decision to come may change (a clear makes PX4 loiter: "No valid mission
        available, loitering", found on SITL when a reload came 0.3 s after a decision)."""
        for sysid in sysids:
            hb = self.registry.heartbeat(_autopilot_key(sysid))
            if hb is not None and hb.system_status == MavState.BOOT:
                continue  # ArduPilot refuses uploads (NO_SPACE) until its storage is up
            planned = self.engine.route_of(sysid)
            want = self._want(sysid)
            mission = self.missions.get(sysid)
            if self.claims.releasing_of(sysid) and self._must_stop(sysid, want, mission):
                self._begin_release(sysid, now)
                continue
            if sysid in self._releases:
                continue  # being stopped: nothing else is sent until it is (or cannot be)
            if len(want) < len(planned):  # a task of its route another may still be flying to
                self._wait_for(sysid, planned[len(want)], now)
                if not want:
                    continue
            else:
                self._waiting.pop(sysid, None)
            if self.commit.waiting(sysid, now) is not None and (
                    mission is None or self._remaining(mission) != want):
                continue  # its plan waits for a fix on its way (the commit gate)
            if mission is None:
                if want:
                    self._start_mission_job(sysid, want, now)
            elif (remaining := self._remaining(mission)) != want:
                if not want and not remaining:
                    continue  # its tasks are done: it finishes the mission (hold, RTL, land)
                if not want and stale:
                    continue  # the decision to come may give it a task: its clear waits
                self._start_mission_job(sysid, want, now)
            elif (mission.phase is Phase.GAVE_UP and mission.ended_s is not None
                  and now - mission.ended_s >= self.settings.uploads.retry_s):
                self._start_mission_job(sysid, want, now)  # e.g. it went silent during the last

    def _want(self, sysid: int) -> tuple[str, ...]:
        """What ``sysid``'s mission should hold now: its route as far as no other vehicle may
        still be flying to one of its tasks (the rest is uploaded once they are released)."""
        out = []
        for task_id in self.engine.route_of(sysid):
            if not self.claims.free_for(task_id, sysid):
                break
            out.append(task_id)
        return tuple(out)

    def _remaining(self, mission: MissionJob) -> tuple[str, ...]:
        """The tasks of ``mission`` still open, in order (a done one is flown)."""
        return tuple(t for t in mission.route if not self.engine.is_done(t))

    # --- batteries ----------------------------------------------------------------------------

    def _send_home_if_stranded(self, vehicles: Sequence[VehicleInput],
                               forbidden: Collection[tuple[int, str]], now: float) -> None:
        """A flying vehicle whose battery rules out every open task goes home (RTL), once."""
        if not self.settings.energy.send_home:
            return
        open_ids = {t.id for t in self.engine.open_tasks()}
        if not open_ids:
            return
        plan = self.engine.plan
        ruled_out: dict[int, set[str]] = {}
        for s, t in forbidden:
            ruled_out.setdefault(s, set()).add(t)
        for v in vehicles:
            out = self.batteries.figures.get(v.sysid)
            mode = self.hold_book.mode(v.sysid)
            if (out is None or v.sysid in self._sent_home or mode is None or not mode.armed
                    or plan.get(v.sysid) is not None
                    or not open_ids <= ruled_out.get(v.sysid, set())):
                continue
            if release_mode(self._autopilot(_autopilot_key(v.sysid)), ReleaseAction.RTL,
                            self._vehicle_type(v.sysid)) is None:
                continue  # a GENERIC autopilot: no RTL we know how to command
            best = float(out["best_p_return_with_reserve"])
            self._sent_home.add(v.sysid)
            self._event("sent_home", f"vehicle {v.sysid}: battery {out['remaining_pct']:.0f} %: "
                                     f"no task it can fly and come home from with "
                                     f"{out['reserve_pct']:.0f} % (best P {best:.2f})", now,
                        details={"sysid": v.sysid, "remaining_pct": out["remaining_pct"],
                                 "best_p_return_with_reserve": best})
            self._tell(f"gcs-alloc: veh {v.sysid} sent home: battery "
                       f"{out['remaining_pct']:.0f} %, no task it can do and come home from "
                       f"(P {best:.2f})", MavSeverity.WARNING)
            self._begin_release(v.sysid, now, action=ReleaseAction.RTL, why="sent home")

    def _end_when_done(self, now: float) -> None:
        """Every task done: a vehicle we stopped in the air (release action hold) and gave
        nothing since would hover until its battery ran out; it does what every mission ends
        with (``[mission] end_action``: RTL or land; hold leaves it holding; rally is RTL here,
        since a mode change cannot name the point)."""
        end = self.settings.template.end_action
        action = ReleaseAction.RTL if end is EndAction.RALLY else ReleaseAction(end.value)
        if self.engine.open_tasks() or not self._holding or action is ReleaseAction.HOLD:
            return
        for sysid in sorted(self._holding):
            mode = self.hold_book.mode(sysid)
            if mode is None or not mode.armed or self.held(sysid) or sysid in self._releases:
                continue
            self._holding.discard(sysid)
            self._event("work_done", f"vehicle {sysid}: every task done; it was holding where it "
                                     f"was stopped: {action.value}", now,
                        details={"sysid": sysid, "action": action.value})
            self._begin_release(sysid, now, action=action, why="every task done")

    # --- releasing a vehicle from a task it may be flying -------------------------------------

    def _follow_plan(self, now: float) -> None:
        """Claims whose task the plan took from their vehicle start releasing."""
        for claim in self.claims.follow_plan(self.engine.routes, now):
            self._event("release_due", f"vehicle {claim.sysid} may be flying to task "
                                       f"{claim.task_id}, which it no longer has: no other "
                                       "vehicle is sent there until it is released", now,
                        details={"sysid": claim.sysid, "task_id": claim.task_id})
        self._claims_ended()

    def _must_stop(self, sysid: int, want: tuple[str, ...], mission: MissionJob | None) -> bool:
        """Does ``sysid``, releasing a task, need the release action now? Only a vehicle flying
        its mission does (any other is released by its next HEARTBEAT, or by the clear of a
        GENERIC autopilot); it is spared only while its new task's mission goes up and is
        started, which releases it (``StartPolicy.auto``, a task nobody else may be flying to)."""
        if not self._flying_it(sysid):
            return False
        autopilot = self._autopilot(_autopilot_key(sysid))
        if release_mode(autopilot, self.settings.release.action_for(sysid),
                        self._vehicle_type(sysid)) is None:
            return False
        if not want or not self.settings.start.auto:
            return True
        if mission is None or self._remaining(mission) != want or mission.running:
            return False  # re-tasked in flight: its new mission goes up now
        return not (mission.ok and sysid in self._starts)

    def _begin_release(self, sysid: int, now: float, action: ReleaseAction | None = None,
                       why: str | None = None) -> None:
        """Command the vehicle's release action (a mode change its firmware takes in flight);
        ``action``: another than the configured one (RTL for a vehicle sent home)."""
        if sysid in self._releases or sysid not in self._routed:
            return
        mission = self.missions.get(sysid)
        if mission is not None and mission.running:
            self._cancel_job(mission.give_up(now, "cancelled: the vehicle is being stopped"))
        self._cancel_start(sysid, "the vehicle is being stopped", now)
        key = _autopilot_key(sysid)
        action = action or self.settings.release.action_for(sysid)
        vehicle_type = self._vehicle_type(sysid)
        target = release_mode(self._autopilot(key), action, vehicle_type)
        if target is None:  # a GENERIC autopilot: no mode we know (its clear releases it)
            return
        machine = ModeChange(own_system=self.settings.source_system,
                             own_component=self.settings.source_component, target_system=sysid,
                             autopilot=self._autopilot(key), target=target, now_s=now,
                             config=self.settings.release.change, vehicle_type=vehicle_type)
        tasks = [c.task_id for c in self.claims.of(sysid)]
        self._releases[sysid] = self._run(
            act.Exchange, _Job(_JobKind.RELEASE, sysid, machine=machine,
                               why=why or action.value, tasks=tuple(tasks)),
            machine=machine, what=f"release ({target.name})")
        flying_to = f"it may be flying to {', '.join(tasks)}" if tasks else "no task of ours"
        self._event("release_started", f"vehicle {sysid}: {why or action.value} "
                                       f"({target.name}): {flying_to}", now,
                    details={"sysid": sysid, "action": action.value, "mode": target.name,
                             "tasks": tasks})

    def _release_done(self, job: _Job, result: Any, now: float) -> None:
        sysid = job.sysid
        if self._releases.get(sysid) is not None:
            del self._releases[sysid]
        event = job.machine.next_event()
        tasks = list(job.tasks)
        if isinstance(event, Released):
            self.claims.released(sysid, event.mode, now)
            if job.why == ReleaseAction.HOLD.value:
                self._holding.add(sysid)
            self._event("vehicle_released",
                        f"vehicle {sysid}: {event.mode} after {event.elapsed_s:.1f} s "
                        f"({event.attempts} attempt(s)); released from "
                        f"{', '.join(tasks) or 'no task of ours'}", now,
                        details={"sysid": sysid, "mode": event.mode, "tasks": tasks,
                                 "elapsed_s": event.elapsed_s, "attempts": event.attempts})
            self._tell(f"gcs-alloc: veh {sysid} {job.why}: {event.mode} "
                       f"(was {', '.join(tasks) or 'its task'})")
            self._claims_ended()
            return
        detail = event.detail if isinstance(event, ReleaseFailed) else \
            getattr(result, "detail", "no answer")
        claims = sorted(self.claims.releasing_of(sysid), key=lambda c: c.since_s)
        kept = claims[0].task_id if claims else None
        losers: list[int] = []
        if kept is not None:
            self.claims.keep(sysid, kept)
            losers = self.engine.keep(sysid, kept, now, now + self.settings.release.keep_s)
        self._event("release_failed", f"vehicle {sysid}: {detail}; it keeps {kept} and the plan "
                                      f"is made around it", now,
                    details={"sysid": sysid, "detail": detail, "task_id": kept,
                             "losers": losers})
        self._tell(f"gcs-alloc: veh {sysid} not stopped, keeps {kept}: {detail}",
                   MavSeverity.WARNING)

    def _wait_for(self, sysid: int, task_id: str, now: float) -> None:
        claimant = self.claims.claimant(task_id)
        assert claimant is not None
        if self._waiting.get(sysid) == (task_id, claimant):
            return
        self._waiting[sysid] = (task_id, claimant)
        self._event("upload_waits", f"vehicle {sysid}: task {task_id} waits: vehicle {claimant} "
                                    "may still be flying to it", now,
                    details={"sysid": sysid, "task_id": task_id, "claimant": claimant})

    def _claims_ended(self) -> None:
        ended_claims = self.claims.drain_ended()
        if not ended_claims:
            return
        planned = {t for r in self.engine.routes.values() for t in r}
        open_ids = {t.id for t in self.engine.open_tasks()}
        for ended in ended_claims:
            claim = ended.claim
            self._event("claim_ended", f"vehicle {claim.sysid} no longer flies to task "
                                       f"{claim.task_id}: {ended.why}", ended.now_s,
                        details={"sysid": claim.sysid, "task_id": claim.task_id,
                                 "why": ended.why})
            if claim.task_id not in planned and claim.task_id in open_ids:
                self.engine.request_replan(f"task {claim.task_id} released")
            if "presumed lost" in ended.why:
                self._tell(f"gcs-alloc: veh {claim.sysid} {ended.why}; {claim.task_id} may "
                           "go to another", MavSeverity.WARNING)

    # --- startup: read what each vehicle holds ------------------------------------------------

    def _read_if_new(self, key: VehicleKey, now: float) -> None:
        """Start the startup read of ``key``'s mission, once, as soon as it can be done: on its
        first HEARTBEAT, or when the frame is set if that came later, or when an ArduPlane's
        kind is known (not on every tick)."""
        sysid = key.sysid
        if self.frame is None or self.registry.heartbeat(key) is None or sysid not in self._routed:
            return  # its autopilot decides what its missions look like
        if not self.quadplanes.settled(sysid, now):
            return  # and its kind (plane or QuadPlane): read once that is known
        read = self.startup.begin_read(sysid)
        if read:
            self._run(act.Download, _Job(_JobKind.READ, sysid))
        elif read is not None:  # ready at once: StartupPolicy.read_missions_first is off
            self._kicked = True

    def _read_done(self, job: _Job, got: Any, now: float) -> None:
        sysid = job.sysid
        key = _autopilot_key(sysid)
        self.startup.read_done(sysid)
        self._kicked = True
        if not isinstance(got, DownloadSucceeded):
            self._event("mission_read_failed",
                        f"vehicle {sysid}: {getattr(got, 'detail', got)}; treated as unknown", now)
            return
        self.stats.missions_read += 1
        found = self._task_held(key, got.items)
        if found is not None:
            route, planned = found
            task_id = route[0]
            seeded = self.engine.seed_route(sysid, route, now)
            for tid in route:
                if self.claims.free_for(tid, sysid):  # it may be flying it
                    self.claims.take(sysid, tid, now)
            # Known either way: if the plan gives that task to another, reconcile changes it.
            self.missions[sysid] = MissionJob(
                task_id=task_id, route=route, phase=Phase.HELD, planned=planned, verified=True,
                task_seq=planned.start_seq,
                last_result="already held" if seeded else "holds a task planned for another",
                items=planned.items, has_home=planned.has_home_item, ended_s=now, checked_s=now)
            if seeded:
                self.stats.missions_already_held += 1
            self._event("mission_found", f"vehicle {sysid} already holds the mission of task "
                                         f"{' > '.join(route)}: " + ("kept, not uploaded" if seeded else
                                                           "planned for another vehicle"), now)
            if seeded and self.settings.start.auto and not self._flying_it(sysid):
                # A kept mission must also be flown (e.g. the daemon restarted before the
                # vehicle was started, or after it landed disarmed).
                self._begin_start(sysid, self.missions[sysid], "kept mission", now)
            return
        real = len(got.items) - (1 if self._autopilot(key) == MavAutopilot.ARDUPILOTMEGA else 0)
        if real > 0:
            self._event("mission_found", f"vehicle {sysid} holds a mission of {len(got.items)} "
                                         "items that is none of our tasks", now)

    def _service_s(self, task: GeoTask) -> float:
        return self.settings.template.loiter_time_s if task.service_s is None else task.service_s

    def _plan_for(self, route: Sequence[str], autopilot: int, start: GeoPoint | None,
                  flying: bool = False, sysid: int | None = None) -> PlannedMission:
        """The mission of ``route`` (task ids in order); ``flying``: the vehicle is in the air
        and goes on from the first task (its takeoff item is not marked current). With fences
        (``around``) each leg that would cross one flies its way round, from ``start``, and so
        does the way home (to where ``sysid`` took off, or to ``start`` on the ground)."""
        points = [(tid, GeoPoint(lat_deg=t.lat_deg, lon_deg=t.lon_deg, alt_rel_m=t.alt_rel_m))
                  for tid in route for t in (self.geo_tasks[tid],)]
        if start is None:
            start = GeoPoint(lat_deg=points[0][1].lat_deg, lon_deg=points[0][1].lon_deg)
        home: GeoPoint | None = None if flying else start
        took_off = None if sysid is None else self.batteries.book.home_of(sysid)
        if took_off is not None and self.frame is not None:
            lat, lon, _ = self.frame.to_geodetic(took_off)
            home = GeoPoint(lat_deg=lat, lon_deg=lon)
        rally = self._rally_for(points[-1][1])
        via, home_via = self._detours(points, start, rally if rally is not None else home)
        return plan_route_mission(
            route=points, start=start, template=self.settings.template, autopilot=autopilot,
            home_alt_amsl_m=self.frame.alt_m if self.frame is not None else 0.0,
            from_first_task=flying,
            hold_s={tid: self._service_s(self.geo_tasks[tid]) for tid in route},
            via=via, home_via=home_via, rally=rally,
            vehicle_type=VehicleType.COPTER if sysid is None else self._vehicle_type(sysid))

    def _rally_for(self, last: GeoPoint) -> GeoPoint | None:
        """With ``end_action = "rally"``: the rally point nearest ``last`` (the last task), by
        the way round the fences where there are fences; None otherwise (or no rally point)."""
        points = self.settings.rally
        if self.settings.template.end_action is not EndAction.RALLY or not points:
            return None
        best = points[0]
        if len(points) > 1 and self.frame is not None:
            frame = self.frame
            here = frame.to_enu_m(last.lat_deg, last.lon_deg, frame.alt_m)[:2]
            there = np.array([frame.to_enu_m(r.lat_deg, r.lon_deg, frame.alt_m)[:2]
                              for r in points])
            length = (np.hypot(*(there - here).T) if self.fences is None
                      else self.fences.fences.lengths_between_m(here[None], there)[0])
            best = points[int(np.argmin(length))]
        return GeoPoint(lat_deg=best.lat_deg, lon_deg=best.lon_deg, alt_rel_m=best.alt_rel_m)

    def _round_trip(self, sysid: int) -> RoundTripEstimate:
        return self._round_trips.setdefault(sysid, RoundTripEstimate())

    def _autopilot(self, key: VehicleKey) -> int:
        hb = self.registry.heartbeat(key)
        return int(hb.autopilot) if hb is not None else 0

    def _turning(self, vehicle: VehicleInput) -> VehicleInput:
        """A fixed-wing (or VTOL, in forward flight) turns on ``[cost] turn_radius_m``: its
        cost is the path it can fly from where it heads (others turn on the spot). Replay
        takes the radius from the log (``turn_radius_m`` of the vehicle's entry)."""
        if self._vehicle_type(vehicle.sysid) not in (VehicleType.PLANE, VehicleType.VTOL):
            return vehicle
        return dataclasses.replace(vehicle, turn_radius_m=self.settings.engine.turn_radius_m)

    def _type_cut(self, vehicles: Sequence[VehicleInput]) -> set[tuple[int, str]]:
        """The (vehicle, task) pairs a task's ``vehicle_types`` rule out: a vehicle of another
        kind is never given it (it is not a battery's doing: nobody is sent home for it)."""
        out: set[tuple[int, str]] = set()
        kinds = {v.sysid: self._vehicle_type(v.sysid) for v in vehicles}
        for task in self.engine.open_tasks():
            geo = self.geo_tasks.get(task.id)
            if geo is None or not geo.vehicle_types:
                continue
            out.update((sysid, task.id) for sysid, kind in kinds.items()
                       if kind not in geo.vehicle_types)
        return out

    def _vehicle_type(self, sysid: int) -> VehicleType:
        """What ``sysid`` is: ``[fleet.vehicle_type]`` where the config says, else its latest
        HEARTBEAT's MAV_TYPE (the registry has it before :meth:`receive` reads the message) --
        an ArduPlane that answered ``Q_ENABLE`` 1 is a VTOL --, else a copter (a GENERIC
        system, MAVSDK's vehicle: what the daemon flew before it knew of types)."""
        configured = self.settings.vehicle_types.get(sysid)
        if configured is not None:
            return configured
        heartbeat = self.registry.heartbeat(_autopilot_key(sysid))
        found = None if heartbeat is None else vehicle_type_of(heartbeat.mav_type)
        if found is VehicleType.PLANE and self.quadplanes.is_quadplane(sysid):
            return VehicleType.VTOL  # an ArduPlane with Q_ENABLE 1 (it says FIXED_WING)
        return VehicleType.COPTER if found is None else found

    def _storage(self, key: VehicleKey) -> StorageModel:
        """What the vehicle's autopilot keeps of an item (its read-back is compared with that)."""
        hb = self.registry.heartbeat(key)
        if hb is None:
            return StorageModel.EXACT
        return storage_model_for(int(hb.autopilot), int(hb.mav_type))

    def _home_policy(self, key: VehicleKey) -> HomePolicy:
        return HomePolicy.VEHICLE_REPORTS if self._autopilot(key) == MavAutopilot.ARDUPILOTMEGA \
            else HomePolicy.COMPARE

    def _task_held(self, key: VehicleKey, items: Sequence[MissionItem]
                   ) -> tuple[tuple[str, ...], PlannedMission] | None:
        """The open tasks (a route of them with routes, else one) whose mission ``items`` are
        (by meaning; the takeoff item's place is the vehicle's own start, so the planner is
        given that), or None."""
        if not items:
            return None
        autopilot = self._autopilot(key)
        takeoff = next((it for it in items if it.command in (MavCmd.NAV_TAKEOFF,
                                                             MavCmd.NAV_VTOL_TAKEOFF)), None)
        start = None if takeoff is None else GeoPoint(lat_deg=takeoff.x * 1e-7,
                                                      lon_deg=takeoff.y * 1e-7)
        if self.engine.routing:
            open_ids = {t.id for t in self.engine.open_tasks()}
            candidates = [route_in(items, {tid: (t.lat_deg, t.lon_deg, t.alt_rel_m)
                                           for tid, t in self.geo_tasks.items() if tid in open_ids},
                                   home_first=autopilot == MavAutopilot.ARDUPILOTMEGA,
                                   passing=self.fences is not None)]
        else:
            candidates = [(t.id,) for t in self.engine.open_tasks()]
        for route in candidates:
            if not route or any(tid not in self.geo_tasks for tid in route):
                continue
            try:
                planned = self._plan_for(route, autopilot, start, sysid=key.sysid)
            except GcsAllocError as exc:  # e.g. a takeoff point the planner refuses
                log.debug("vehicle %s: task %s not planned for its mission check: %s",
                          key.sysid, route, exc)
                continue
            if not verify_readback(planned.items, items, model=self._storage(key),
                                   home=self._home_policy(key)):
                return route, planned
        return None

    # --- watching the missions we uploaded ----------------------------------------------------

    def _watch_missions(self, now: float) -> None:
        for sysid, mission, why in self.watch.due(self.missions, self.held, now):
            self.watch.checking(sysid, self._run(act.Download, _Job(_JobKind.CHECK, sysid,
                                                                    mission=mission, why=why)))

    def _check_done(self, job: _Job, got: Any, now: float) -> None:
        sysid = job.sysid
        mission = job.mission
        self.watch.check_ended(sysid)
        self.stats.mission_checks += 1
        if not isinstance(got, DownloadSucceeded) or self.missions.get(sysid) is not mission \
                or mission is None or mission.running:
            return  # no answer (a silent vehicle is the staleness test's job), or superseded
        home = HomePolicy.VEHICLE_REPORTS if mission.has_home else HomePolicy.COMPARE
        diffs = verify_readback(mission.items, got.items,
                                model=self._storage(_autopilot_key(sysid)), home=home)
        if not diffs:
            return
        self.stats.missions_changed += 1
        mission.give_up(now, "changed by someone else")
        mission.verified = False
        mission.differences = tuple(diffs)
        self._hold(sysid, HoldReason.MISSION_CHANGED,
                   f"not ours ({job.why}; {differences_text(diffs)})", now)

    def _heartbeat(self, now: float) -> None:
        period = self.settings.operator.heartbeat_period_s
        if period is None or now - self._last_heartbeat_s < period:
            return
        self._last_heartbeat_s = now
        self._out.append(act.Send(mavlink2.MAVLink_heartbeat_message(
            MavType.GCS, MavAutopilot.INVALID, 0, 0, MavState.ACTIVE, 3)))

    # --- uploads ------------------------------------------------------------------------------

    def _start_mission_job(self, sysid: int, route: tuple[str, ...], now: float) -> None:
        """Upload the mission of ``route`` (empty: clear the vehicle's mission)."""
        if route:
            self._holding.discard(sysid)
        prev = self.missions.get(sysid)
        if prev is not None and prev.running:
            self._cancel_job(prev.job)
        self._cancel_job(self.watch.stop(sysid))
        self._cancel_start(sysid, "new upload", now)
        task_id = route[0] if route else None
        mission = MissionJob(task_id=task_id, route=route)
        self.missions[sysid] = mission
        # SIM118 does not apply: VehicleRegistry.keys() is a sorted list, not a dict view
        key = next((k for k in self.registry.keys() if k.sysid == sysid), None)  # noqa: SIM118
        if sysid not in self._routed or key is None:
            mission.phase = Phase.GAVE_UP
            mission.ended_s = now
            return
        mission.attempt_started_s = now
        if task_id is None:
            mission.attempts = 1
            mission.job = self._run(act.Clear, _Job(_JobKind.MISSION, sysid, mission=mission))
            return
        state = self.registry.state(key, now)
        start = None if state is None else GeoPoint(lat_deg=state.lat_deg, lon_deg=state.lon_deg)
        planned = self._plan_for(route, self._autopilot(key), start,
                                 flying=self._flying_it(sysid), sysid=sysid)
        mission.planned = planned
        mission.task_seq = planned.start_seq
        mission.has_home = planned.has_home_item
        self.stats.uploads_started += 1
        for tid in route:
            self.claims.take(sysid, tid, now)  # reconcile asked free_for first
        self._attempt(sysid, mission, now)

    def _attempt(self, sysid: int, mission: MissionJob, now: float) -> None:
        assert mission.planned is not None
        key = _autopilot_key(sysid)
        mission.begin_attempt(now)
        mission.job = self._run(act.Upload, _Job(_JobKind.MISSION, sysid, mission=mission),
                                items=tuple(mission.planned.items),
                                verify=self.settings.uploads.verify,
                                home=self._home_policy(key), storage=self._storage(key))

    def _retry_due(self, now: float, eligible: frozenset[int]) -> None:
        """The next attempt of each upload whose retry deadline has come — only to a vehicle
        that still takes part and is still planned for that task: one that left (stale, held)
        or lost the task gives up, and reconcile deals with it when it is back."""
        decided = self.last_decision is not None
        for sysid, mission in self.missions.items():
            if mission.phase is not Phase.RETRY_WAIT or mission.retry_at_s is None \
                    or now < mission.retry_at_s:
                continue
            if decided and sysid in eligible and mission.route \
                    and self._want(sysid) == self._remaining(mission):
                self._attempt(sysid, mission, now)
                continue
            mission.give_up(now, f"{mission.last_result}; not retried: "
                            + ("vehicle left" if sysid not in eligible else "plan changed"))

    def _mission_done(self, job: _Job, result: Any, now: float) -> None:
        sysid = job.sysid
        mission = job.mission
        assert mission is not None
        mission.job = None
        mission.ended_s = now
        policy = self.settings.uploads
        if mission.task_id is None:  # a clear
            mission.last_result = type(result).__name__
            ok = not isinstance(result, TransferFailed)
            mission.phase = Phase.HELD if ok else Phase.GAVE_UP
            if ok:  # a vehicle with no mission flies none (ArduCopter refuses while it flies)
                self.claims.released(sysid, "mission cleared", now)
                self._claims_ended()
            self._log_upload(sysid, None, [], result, 1, mission.attempt_started_s, now,
                             verified=ok)
            return
        assert mission.planned is not None
        items = mission.planned.items
        differs = False
        if isinstance(result, VerifiedUpload):
            ok = result.verified
            final: Any = result.upload
            differs = bool(result.differences)
            mission.differences = result.differences
            detail = "" if ok else (
                differences_text(result.differences) if result.differences else
                "read-back failed" if isinstance(result.download, TransferFailed)
                else "not verified")
        else:
            final = result
            ok = isinstance(result, UploadSucceeded)
            detail = result.detail if isinstance(result, act.JobError) else ""
        self.stats.upload_retries += getattr(final, "retries", 0)
        self._log_upload(sysid, mission.task_id, items, final, mission.attempts,
                         mission.attempt_started_s, now, verified=ok, detail=detail,
                         differences=mission.differences)
        if ok:
            mission.succeeded(now, "verified" if policy.verify else "accepted")
            self.stats.uploads_succeeded += 1
            if self.settings.start.auto:
                self._begin_start(sysid, mission, "uploaded", now)
            return
        if not mission.failed(final, detail=detail, differs=differs, now_s=now, policy=policy):
            self._retry_waits.add(sysid)
            return  # the next attempt is due at retry_at_s
        self.stats.uploads_failed += 1
        self._event("upload_failed", f"vehicle {sysid}: task {mission.task_id}: "
                                     f"{mission.last_result} after {mission.attempts} attempt(s)",
                    now)
        self._tell(f"gcs-alloc: veh {sysid} upload failed: {mission.last_result}",
                   MavSeverity.WARNING)
        if mission.final and policy.refusal_hold_s > 0:
            self._hold(sysid, HoldReason.UPLOAD_FAILED, f"refused: {mission.last_result}", now,
                       until_s=now + policy.refusal_hold_s)
        elif mission.final:  # never held out: tried again like any failure, retry_s later
            mission.phase = Phase.GAVE_UP

    # --- starting missions (StartPolicy.auto) -------------------------------------------------

    def _flying_it(self, sysid: int) -> bool:
        """Armed in the mode that flies a mission (ArduPilot AUTO, PX4 AUTO.MISSION)."""
        mode = self.hold_book.mode(sysid)
        return mode is not None and flies_mission(
            autopilot=self._autopilot(_autopilot_key(sysid)), armed=mode.armed,
            custom_mode=mode.custom_mode, vehicle_type=self._vehicle_type(sysid))

    def _begin_start(self, sysid: int, mission: MissionJob, why: str, now: float) -> None:
        """Make the vehicle fly the mission it holds (a job of its own; a new upload or a hold
        cancels it)."""
        if sysid not in self._routed or mission.task_seq is None:
            return
        self._cancel_start(sysid, "superseded", now)
        mission.start_result = "starting"
        key = _autopilot_key(sysid)
        starter = MissionStarter(
            own_system=self.settings.source_system, own_component=self.settings.source_component,
            target_system=sysid, autopilot=self._autopilot(key), task_seq=mission.task_seq,
            now_s=now, config=self.settings.start.exchange,
            heartbeat=self.registry.heartbeat(key),  # a fresh one follows within a second
            vehicle_type=self._vehicle_type(sysid))
        self._starts[sysid] = self._run(
            act.Exchange, _Job(_JobKind.START, sysid, mission=mission, machine=starter, why=why),
            machine=starter, what="mission start")

    def _cancel_start(self, sysid: int, why: str, now: float) -> None:
        job_id = self._starts.pop(sysid, None)
        job = self._jobs.get(job_id) if job_id is not None else None
        if job is not None:
            self.claims.commanded(sysid, now)
        if job is not None and job.mission is not None:
            job.mission.start_cancelled(why)
        self._cancel_job(job_id)

    def _start_progress(self, job: _Job, now: float) -> None:
        mission = job.mission
        assert mission is not None
        sysid = job.sysid
        while (ev := job.machine.next_event()) is not None:
            if isinstance(ev, StartRefused):
                mission.start_result = f"refused, retrying: {ev.describe()}"
                self._event("start_refused", f"vehicle {sysid}: {ev.describe()}", now,
                            details={"sysid": sysid, "step": ev.step, "result": ev.result,
                                     "reasons": list(ev.reasons)})
            elif isinstance(ev, MissionStarted):
                mission.start_result = "started"
                state = self.registry.state(_autopilot_key(sysid), now)
                if state is not None and state.position_enu_m is not None:
                    self._started_at[sysid] = (tuple(mission.route),
                                               np.asarray(mean_at(state, now), dtype=float))
                if mission.route:
                    self.claims.started(sysid, mission.route, now)
                    self._claims_ended()
                self._event("mission_started",
                            f"vehicle {sysid} flies task {' > '.join(mission.route)} ({job.why}; "
                            f"{', '.join(ev.steps) or 'already flying it'}; "
                            f"{ev.elapsed_s:.1f} s, {ev.attempts} attempt(s))", now,
                            details={"sysid": sysid, "task_id": mission.task_id,
                                     "route": list(mission.route),
                                     "steps": list(ev.steps), "elapsed_s": ev.elapsed_s})
            elif isinstance(ev, StartFailed):
                mission.start_result = f"failed: {ev.detail}"
                self._event("start_failed", f"vehicle {sysid}: {ev.detail}", now,
                            details={"sysid": sysid, "step": ev.step, "result": ev.result,
                                     "reasons": list(ev.reasons)})
                self._tell(f"gcs-alloc: veh {sysid} not started: {ev.detail}",
                           MavSeverity.WARNING)

    # --- jobs ---------------------------------------------------------------------------------

    def _run(self, kind: type[act.JobAction], job: _Job, **work: Any) -> int:
        self._next_job += 1
        job_id = self._next_job
        self._jobs[job_id] = job
        if kind is act.Exchange:
            self._out.append(act.Exchange(job_id, job.sysid, **work))
        else:
            self._out.append(kind(job=job_id, sysid=job.sysid,  # type: ignore[call-arg]
                                  round_trip=self._round_trip(job.sysid), **work))
        return job_id

    def _cancel_job(self, job_id: int | None) -> None:
        if job_id is not None and self._jobs.pop(job_id, None) is not None:
            self._out.append(act.CancelJob(job_id))

    def job_progress(self, job_id: int, now: float) -> None:
        """An exchange took a step: its events are read as they happen."""
        job = self._jobs.get(job_id)
        if job is not None and job.kind is _JobKind.START:
            self._start_progress(job, now)

    def job_done(self, job_id: int, result: Any, now: float) -> None:
        """``job_id`` ended with ``result`` (see ``actions``); unknown jobs are ignored."""
        job = self._jobs.pop(job_id, None)
        if job is None:
            return
        if job.kind is _JobKind.READ:
            self._read_done(job, result, now)
        elif job.kind is _JobKind.CHECK:
            self._check_done(job, result, now)
        elif job.kind is _JobKind.MISSION:
            self._mission_done(job, result, now)
        elif job.kind is _JobKind.START:
            self._start_progress(job, now)
            self.claims.commanded(job.sysid, now)
            if self._starts.get(job.sysid) == job_id:
                del self._starts[job.sysid]
            if isinstance(result, act.JobError) and job.mission is not None:
                job.mission.start_result = f"failed: {result.detail}"
                self._event("start_failed", f"vehicle {job.sysid}: {result.detail}", now,
                            details={"sysid": job.sysid, "step": None, "result": None,
                                     "reasons": [result.detail]})
                self._tell(f"gcs-alloc: veh {job.sysid} not started: {result.detail}",
                           MavSeverity.WARNING)
        elif job.kind is _JobKind.INTERVAL:
            self._interval_done(job, now)
        elif job.kind is _JobKind.RELEASE:
            self._release_done(job, result, now)

    def job_failed(self, job_id: int, error: str, now: float) -> None:
        """A job ended without a result (the link closed, a local error): said, and treated
        as a vehicle that did not answer."""
        job = self._jobs.get(job_id)
        if job is None:
            return
        self._event("job_failed", f"vehicle {job.sysid}: {job.kind.value} job: {error}", now)
        self.job_done(job_id, act.JobError(error), now)

    # --- what the operator and the log get ----------------------------------------------------

    def _tell(self, text: str, severity: int = MavSeverity.INFO) -> None:
        """A STATUSTEXT for the operator's GCS. Most GCSs show one line of it, often only its
        first 50-byte chunk: so the vehicle and what happened come first ("gcs-alloc: veh 3
        held (mission changed): ..."), the details after."""
        self._out.append(act.Tell(text, severity))

    def _event(self, kind: str, message: str, now: float,
               details: Mapping[str, Any] | None = None) -> None:
        self._out.append(act.Record(topics.DAEMON_EVENTS, daemon_records.event_message(
            kind, message, now_s=now, details=details)))

    def _location_due(self, key: VehicleKey, now: float) -> bool:
        return now - self._location_logged_at.get(key.sysid, -math.inf) >= \
            self.settings.operator.location_log_period_s

    def _log_location(self, key: VehicleKey, state: VehicleState, now: float) -> None:
        """The vehicle's position (and its place in the 3D scene) and its decoded state; called
        when :meth:`_location_due` (at most every ``OperatorPolicy.location_log_period_s``)."""
        self._location_logged_at[key.sysid] = now
        task = self._plan_logged.get(key.sysid)
        enu = state.position_enu_m
        self._out.append(act.LogLocation(
            sysid=key.sysid, compid=key.compid, lat_deg=state.lat_deg, lon_deg=state.lon_deg,
            alt_msl_m=state.alt_msl_m, cov_enu_m2=state.cov_local_enu_m2,
            cov_source=state.cov_source.value,
            position_enu_m=None if enu is None else (float(enu[0]), float(enu[1]), float(enu[2])),
            task_enu_m=None if task is None else self._task_enu.get(task)))
        self._out.append(act.Record(topics.vehicle_state_topic(key.sysid, key.compid),
                                    self._vehicle_status(key, state, task, now)))

    def _vehicle_status(self, key: VehicleKey, state: VehicleState, task: str | None,
                        now: float) -> dict[str, Any]:
        """The ``gcs_alloc.VehicleStatus`` record of ``key`` (its mode, battery, fix, ...)."""
        sysid = key.sysid
        mode = self.hold_book.mode(sysid)
        battery = self.registry.sys_status(key) or self.registry.sys_status(_autopilot_key(sysid))
        gps = self.registry.gps_raw(key)
        mission = self.missions.get(sysid)
        h = state.cov_local_enu_m2[:2, :2]
        fix_type = None if gps is None else int(gps.fix_type)
        return daemon_records.vehicle_status_message(
            sysid=sysid, compid=key.compid, now_s=now, fix_age_s=max(0.0, now - state.time_s),
            mode=None if mode is None else mode.info.name,
            mode_class=None if mode is None else mode.info.mode_class.value,
            armed=None if mode is None else mode.armed,
            held=tuple(r.value for r in self.hold_book.reasons(sysid)), task=task,
            mission=None if mission is None else f"{mission.phase.value}: {mission.last_result}",
            battery=battery, gps=gps, fix_type=fix_type, cov_source=state.cov_source.value,
            horizontal_sigma_m=math.sqrt(max(0.0, float(np.linalg.eigvalsh(h)[-1]))),
            heartbeat=self.registry.heartbeat(key))

    def _log_decision(self, out: EngineDecision, vehicles: Sequence[VehicleInput], now: float,
                      previous_plan: Mapping[int, str]) -> None:
        """The decision's records (``decision_log``): what replay reads, then the pictures."""
        self._out.extend(decision_log.decision_actions(
            decision_id=self.decision_id, out=out, vehicles=vehicles, now_s=now,
            previous_plan=previous_plan, engine=self.settings.engine, frame=self.frame,
            geo_tasks=self.geo_tasks, tasks=self.engine.tasks, done=self.engine.done_tasks,
            energy=self.batteries.figures, fences=self.fences, rally=self.settings.rally))

    def _log_upload(self, sysid: int, task_id: str | None, items: Sequence[Any], result: Any,
                    attempt: int, t0: float, now: float, *, verified: bool = False,
                    detail: str = "", differences: Sequence[ItemDifference] = ()) -> None:
        message = daemon_records.upload_message(
            sysid=sysid, task_id=task_id, items=items, result=result, attempt=attempt,
            duration_s=now - t0, verified=verified, detail=detail, now_s=now,
            differences=[d.as_record() for d in differences])
        # What a vehicle was told is not lost either.
        self._out.append(act.Record(topics.UPLOAD_RESULT, message, flush=True))

    def status(self) -> dict[str, Any]:
        """The plan and every vehicle's state as JSON-ready data (the shell adds its own)."""
        plan = self.engine.plan
        return {
            "plan": {str(k): v for k, v in sorted(plan.items())},
            "tasks_open": [t.id for t in self.engine.open_tasks()],
            "tasks_done": sorted(self.engine.done_tasks),
            # Tasks the fences refuse (never planned), with why.
            "tasks_refused": dict(sorted(self.refused.items())),
            "routes": {str(k): list(v) for k, v in sorted(self.engine.routes.items())}
            if self.engine.routing else None,
            "uploads": {str(k): {"task": m.task_id, "route": list(m.route),
                                 "result": m.last_result,
                                 "attempts": m.attempts, "verified": m.verified,
                                 "final": m.final, "phase": m.phase.value,
                                 "differences": [d.as_record() for d in m.differences],
                                 "start": m.start_result}
                        for k, m in sorted(self.missions.items())},
            "held": {str(k): {r.value: {"detail": h.detail, "since_monotonic_s": h.since_s,
                                        "until_monotonic_s": h.until_s} for r, h in v.items()}
                     for k, v in sorted(self.hold_book.holds().items())},
            "modes": {str(k): {"mode": m.info.name, "class": m.info.mode_class.value,
                               "armed": m.armed}
                      for k, m in sorted(self.hold_book.modes().items())},
            # SIM118 does not apply: VehicleRegistry.keys() is a sorted list, not a dict view
            "vehicles_heard": sorted({k.sysid for k in self.registry.keys()}),  # noqa: SIM118
            # What each vehicle is ([fleet.vehicle_type], else its HEARTBEAT's MAV_TYPE).
            "vehicle_types": {str(k): self._vehicle_type(k).value for k in sorted(
                {k.sysid for k in self.registry.keys()})},  # noqa: SIM118
            # Heard, but no position the allocation may use, and why (no 3-D fix, (0, 0), ...).
            "no_position": {str(k.sysid): why for k in sorted(self.registry.keys())
                            if (why := self.registry.fix_problem(k)) is not None},
            "vehicles_ready": sorted(self.startup.ready),
            "stats": {f: getattr(self.stats, f) for f in self.stats.__dataclass_fields__},
            # Who may be flying to which task (no other vehicle is sent there), and who waits.
            "claims": {tid: {"sysid": c.sysid, "since_monotonic_s": c.since_s,
                             "releasing_since_monotonic_s": c.releasing_s}
                       for tid, c in sorted(self.claims.all().items())},
            "waiting": {str(k): {"task": t, "for_vehicle": c}
                        for k, (t, c) in sorted(self._waiting.items())},
            # Held back for a fix on its way (the commit gate), and each estimator's outlook.
            "commit_waits": self.commit.status(),
            # Batteries: charge, learned consumption, P(return with reserve) per open task.
            "energy": self.batteries.status(),
            "sent_home": sorted(self._sent_home),
            "intervals_refused": {str(k): v for k, v in sorted(self.streams.refused().items())},
            "last_decision": self._decision_status(),
        }

    def _decision_status(self) -> dict[str, Any] | None:
        return None if self.last_decision is None else decision_log.decision_status(
            self.decision_id, self.last_decision, COST_UNITS.get(self.settings.engine.cost))
