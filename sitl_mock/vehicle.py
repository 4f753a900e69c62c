"""One emulated vehicle on the wire, sans-I/O: telemetry, commands, mission protocol, flight.

:class:`VehicleCore` is the whole vehicle minus its socket. Feed it decoded MAVLink messages with
:meth:`~VehicleCore.receive_message`, call :meth:`~VehicleCore.handle_timer` when
:meth:`~VehicleCore.next_deadline` has passed, and send what :meth:`~VehicleCore.messages_to_send`
returns. ``now_s`` is the caller's monotonic clock in wall seconds; simulated time (flight,
battery, ``time_boot_ms``) runs ``speedup`` times faster from ``start_s``. Message rates and
protocol timeouts stay in wall seconds, so a real GCS's timeouts keep their meaning.

What each flavour puts on the wire (units as MAVLink defines them):

* both: HEARTBEAT (MAV_TYPE_QUADROTOR), GLOBAL_POSITION_INT, GPS_RAW_INT (``h_acc`` = RMS of the
  East/North 1-sigma, ``v_acc`` = Up 1-sigma, mm; ``eph``/``epv`` = HDOP/VDOP x 100), SYS_STATUS
  (the flavour's present/enabled/health bits, :mod:`sitl_mock.sys_status`), MISSION_CURRENT,
  EXTENDED_SYS_STATE; HOME_POSITION and AUTOPILOT_VERSION on request; the parameter protocol
  over a few real parameters (:mod:`sitl_mock.params`).
* ``px4``: ODOMETRY (local NED of home, ``pose_covariance`` upper triangle, m^2: the diagonal
  given, NaN elsewhere, as PX4's streams/ODOMETRY.hpp sends it) and
  ESTIMATOR_STATUS (``pos_horiz_accuracy`` = sqrt(var_E + var_N), as PX4's EKF2 computes eph).
* ``ardupilot``: EKF_STATUS_REPORT (unitless test ratios); nothing but HEARTBEAT until a GCS asks
  with REQUEST_DATA_STREAM or MAV_CMD_SET_MESSAGE_INTERVAL; DENIED for messages it does not send.

Boot (:class:`~sitl_mock.config.BootProfile`, wall seconds after ``start_s``), as the firmware
shows it: before the GPS fix GPS_RAW_INT has fix_type 1 and lat = lon = 0; before the estimator
has a position ``ardupilot`` sends GLOBAL_POSITION_INT with lat = lon = 0 and ``px4`` sends none
(nor ODOMETRY); before home is set there is no HOME_POSITION (``ardupilot`` answers
MAV_CMD_GET_HOME_POSITION with FAILED) and ``ardupilot`` reads mission seq 0 back as (0, 0, 0).

Arming and starting, per flavour (the firmware's own code, see docs/sitl-mock-fidelity.md):

* ``ardupilot`` (ArduCopter ``AP_Arming::arm``, ``GCS_MAVLINK_Copter::handle_MAV_CMD_MISSION_START``,
  ``ModeAuto::init``): an arm refused is COMMAND_ACK FAILED with the reasons in STATUSTEXT
  ("Arm: EKF attitude is bad", "Arm: Gyros inconsistent", "Arm: AHRS: waiting for home",
  "Arm: Need Position Estimate", "Arm: Mode requires mission", "Arm: Auto mode not armable"); the pre-arm reasons of the current
  mode are repeated as "PreArm: ..." every 30 s, and SYS_STATUS carries
  MAV_SYS_STATUS_PREARM_CHECK healthy only once they pass. MISSION_START (param1 = param2 = 0, else
  DENIED) switches to AUTO: disarmed it is always ACCEPTED (and the vehicle then cannot arm);
  armed on the ground it needs a mission starting with NAV_TAKEOFF ("Auto: Missing Takeoff Cmd",
  FAILED). The working start is GUIDED -> arm -> MISSION_START.
* ``px4`` (Commander): an arm refused is TEMPORARILY_REJECTED; MISSION_START without a mission is
  DENIED ("Mission start denied! No valid mission"), else it switches to AUTO.MISSION *and arms*
  (TEMPORARILY_REJECTED if it cannot); it arms in AUTO.MISSION.
* both disarm on the ground ``disarm_delay_s`` after arming if they do not take off.
* optional (``send_global_position_int_cov``): GLOBAL_POSITION_INT_COV, covariance in m^2 over
  (north, east, up, v_north, v_east, v_down) of a local frame; the unused cross terms are 0.

The estimate reported is ``truth + error`` with the error drawn from the reported covariance
(:mod:`sitl_mock.estimator`); :meth:`VehicleCore.truth` gives the truth.

The reported uncertainty over time (:mod:`sitl_mock.uncertainty`: the ``estimator`` profile, GPS
outages and estimator resets), per flavour as the SITL binaries show it:

* ``px4``: ODOMETRY, ESTIMATOR_STATUS (and GLOBAL_POSITION_INT_COV) carry the estimator's
  covariance at each time; ESTIMATOR_STATUS flags 228 before GPS is fused, 895 with it, 229 once
  an outage outlasts the aiding timeout; ODOMETRY reset_counter counts position resets;
  GLOBAL_POSITION_INT only while the estimator gives a position. GPS_RAW_INT is the receiver:
  ``gps_ratio`` times the converged sigma in h_acc/v_acc, and in an outage fix_type 0, no
  satellites, eph = epv = 10000, h_acc = v_acc = vel_acc = 100 m (SIH's no-fix figures);
  "Preflight: GPS fix too low" when the fix goes while disarmed.
* ``ardupilot``: no covariance is sent: GPS_RAW_INT keeps the receiver's h_acc/v_acc even in an
  outage, with fix_type 1 and 3 satellites (so a GCS must not read h_acc as the estimate's sigma
  then); the estimate in GLOBAL_POSITION_INT drifts by the estimator's sigma, then holds still
  ("EKF3 IMU0 stopped aiding"); EKF_STATUS_REPORT flags 831 -> 39 ("EKF variance: position
  lost") -> 167, and "Need Position Estimate" for modes that need one; "EKF3 IMU0 is using GPS"
  when it fuses GPS again.

GPS_RAW_INT's position is the receiver's (truth + the steady error), not the estimate's.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from . import ap_mission
from .config import DEFAULT_RATES_HZ, VehicleConfig, VehicleFaults
from .constants import (
    Airframe,
    Flavour,
    FlightMode,
    Px4MainMode,
    custom_mode_of,
    mode_from_custom,
    px4_custom_mode,
)
from .estimator import HonestEstimator, sigma_h_axis_m, sigma_h_drms_m
from .flight import AutoDisarmed, Autopilot, CurrentChanged, ItemReached, Landed
from .geo import GeoPosition, LocalFrame
from .mavlink_vocab import (
    EkfStatusFlags,
    EstimatorStatusFlags,
    GpsFixType,
    MavAutopilot,
    MavCmd,
    MavDataStream,
    MavEstimatorType,
    MavFrame,
    MavLandedState,
    MavModeFlag,
    MavProtocolCapability,
    MavResult,
    MavSeverity,
    MavState,
    MavVtolState,
    MissionState,
    MsgId,
)
from .mission import (
    CurrentItemSet,
    MissionCleared,
    MissionItem,
    MissionServer,
    MissionUploaded,
)
from .params import ParameterServer, arduplane_params
from .sys_status import SensorState, sys_status_bits
from .uncertainty import EstimatorEvent, EstimatorPhase, EstimatorTimeline

_UERE_M = 1.5  # assumed user-equivalent range error: HDOP·UERE = sqrt(var_E + var_N), VDOP·UERE = sigma_U
_FLIGHT_TICK_S = 0.1  # wall seconds between flight updates while the vehicle moves
_ARM_FORCE_MAGIC = 21196
_PREARM_DISPLAY_PERIOD_S = 30.0  # AP_Arming PREARM_DISPLAY_PERIOD
_LOG_PERSIST_S = 15.0  # AP_Logger HAL_LOGGER_ARM_PERSIST: logs this long after a refusal/disarm
#: PX4 SIH's receiver without a fix (SensorGpsSim.cpp: eph = epv = 100 m, s_variance 100 m/s):
#: GPS_RAW_INT eph/epv (x100) and h_acc/v_acc/vel_acc (mm), px4-gps-outage.
_PX4_NO_FIX_EPH = 10000
_PX4_NO_FIX_ACC_MM = 100_000
#: ArduPilot SITL's u-blox without a lock reports 3 satellites (ardupilot-gps-outage).
_AP_NO_FIX_SATELLITES = 3


#: Messages ArduPilot has no ap_message for (``mavlink_id_to_ap_message_id`` gives MSG_LAST): a
#: SET_MESSAGE_INTERVAL for them is DENIED with "No ap_message for mavlink id (N)" (SITL builds).
ARDUPILOT_NO_AP_MESSAGE = frozenset({
    MsgId.GLOBAL_POSITION_INT_COV, MsgId.ESTIMATOR_STATUS, MsgId.ODOMETRY})

#: ArduCopter modes that need a position (``Mode::requires_position``), of those the mock has.
_AP_MODES_NEEDING_POSITION = frozenset({
    FlightMode.GUIDED, FlightMode.AUTO, FlightMode.LOITER, FlightMode.RTL, FlightMode.BRAKE})
#: ArduCopter modes that refuse to arm (``Mode::allows_arming``), with the name it prints.
_AP_MODES_NOT_ARMABLE = {FlightMode.AUTO: "Auto", FlightMode.RTL: "RTL", FlightMode.LAND: "Land"}
#: ArduPlane (``ModeRTL::_pre_arm_checks`` false; AUTO arms) and Rover (``ModeRTL``,
#: ``ModeSmartRTL``: ``allows_arming`` false) refuse fewer.
_AP_NOT_ARMABLE_BY_AIRFRAME = {Airframe.COPTER: _AP_MODES_NOT_ARMABLE,
                               Airframe.PLANE: {FlightMode.RTL: "RTL"},
                               Airframe.VTOL: {FlightMode.RTL: "RTL"},
                               Airframe.ROVER: {FlightMode.RTL: "RTL"}}

_ARDUPILOT_STREAMS: dict[MavDataStream, tuple[MsgId, ...]] = {
    MavDataStream.EXTENDED_STATUS: (
        MsgId.SYS_STATUS, MsgId.GPS_RAW_INT, MsgId.MISSION_CURRENT),
    MavDataStream.POSITION: (MsgId.GLOBAL_POSITION_INT,),
    MavDataStream.EXTRA3: (MsgId.EKF_STATUS_REPORT, MsgId.EXTENDED_SYS_STATE,
                           MsgId.BATTERY_STATUS),  # GCS_MAVLink_Parameters.cpp STREAM_EXTRA3
}


@dataclass(frozen=True, slots=True, kw_only=True)
class Truth:
    """A vehicle's true state (what its estimate is noisy about)."""

    position: GeoPosition
    enu_m: tuple[float, float, float]
    vel_enu_m_s: tuple[float, float, float]
    alt_rel_m: float
    armed: bool
    landed: bool
    mode: FlightMode
    mission_state: MissionState
    mission_current_seq: int
    sim_time_s: float
    #: Where its mission flies it now (AUTO: the waypoint it flies to or holds at), else None.
    mission_target_enu_m: tuple[float, float, float] | None = None


class VehicleCore:
    """One vehicle, sans-I/O (see the module docstring).

    Parameters
    ----------
    cfg : the vehicle.
    home : origin of the fleet's local ENU frame (``cfg.start_enu_m`` is relative to it).
    rng : its source of randomness (estimate errors).
    start_s : wall time it boots.
    speedup : simulated seconds per wall second.
    """

    def __init__(self, cfg: VehicleConfig, *, home: GeoPosition, rng: np.random.Generator,
                 start_s: float = 0.0, speedup: float = 1.0) -> None:
        self.cfg = cfg
        self.system_id = cfg.system_id
        self.flavour = cfg.flavour
        self.frame = LocalFrame(home)
        self.start_s = start_s
        self.speedup = speedup
        self.faults: VehicleFaults = cfg.faults
        self.boot = cfg.boot_profile
        self.booting_until_s = start_s + self.boot.mission_storage_s
        self.mission = MissionServer(
            system_id=cfg.system_id, flavour=cfg.flavour, home_item=self._home_item,
            capacity=cfg.mission_capacity, item_timeout_s=cfg.item_timeout_s,
            retries=cfg.retries, booting_until_s=self.booting_until_s,
            reject_result=cfg.faults.mission_reject, plane=cfg.airframe.is_arduplane)
        self.autopilot = Autopilot(cfg, frame=self.frame, mission=self.mission)
        self.mission.clear_refused = self._mission_running_armed
        self.params = ParameterServer(
            flavour=cfg.flavour, system_id=cfg.system_id,
            extra=arduplane_params(quadplane=cfg.airframe is Airframe.VTOL)
            if cfg.airframe.is_arduplane and cfg.flavour is Flavour.ARDUPILOT else ())
        self.estimator = HonestEstimator(
            cov_enu_m2=np.array(cfg.cov_enu_m2), vel_sigma_m_s=cfg.vel_sigma_m_s,
            error_scale=cfg.error_scale, correlation_time_s=cfg.noise_correlation_time_s, rng=rng,
            timeline=self._timeline(cfg.faults))
        # The receiver's accuracy over the converged estimate's (1 without an estimator profile).
        profile = cfg.estimator
        self._gps_ratio = (1.0, 1.0) if profile is None else (profile.gps_ratio_h,
                                                            profile.gps_ratio_v)
        self._estimator_seen_s = start_s  # estimator events up to here have been acted on
        self._held: tuple[int, GeoPosition, float] | None = None  # (segment, estimate, rel alt)
        self.home_geo = self.frame.to_geo(*cfg.start_enu_m)
        self._rates_hz: dict[MsgId, float] = cfg.default_rates_hz()
        self._next_due: dict[MsgId, float] = {}
        # Stagger each vehicle's streams a little so a fleet does not send in bursts.
        self._phase_s = (cfg.system_id * 0.0137) % 0.2
        for msg_id in self._rates_hz:
            self._schedule_from(msg_id, start_s)
        self._sim_s = 0.0
        self._now_s = start_s
        self._out: list[Any] = []
        self._delayed: list[tuple[float, int, Any]] = []
        self._order = itertools.count()
        self._gcs: tuple[int, int] = (255, 190)
        self._ekf_rng = np.random.default_rng(rng.integers(2**63))  # seeded from the same source
        self._home_announced = False
        self._mission_valid_from_s = start_s
        self._next_prearm_report_s = start_s + _PREARM_DISPLAY_PERIOD_S
        self._logging_until_s = -math.inf  # ArduPilot: logging while disarmed until then

    def _mission_running_armed(self) -> bool:
        """ArduPilot's ``AP_Mission`` state is MISSION_RUNNING and the vehicle armed: AUTO flies
        it (leaving AUTO stops it: ``ModeAuto::exit``)."""
        ap = self.autopilot
        return ap.armed and ap.mode is FlightMode.AUTO and ap.mission_state is MissionState.ACTIVE

    # ------------------------------------------------------------------ sans-I/O API

    def receive_message(self, msg: Any, now_s: float) -> None:
        """Handle one decoded message from a GCS."""
        self._advance(now_s)
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.mission.receive_message(msg, now_s):
            self._gcs = peer
            self._drain_mission(now_s)
        elif self.params.receive_message(msg):
            self._drain_params(now_s)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, self.system_id) and msg.target_component in (0, 1):
                self._gcs = peer
                self._on_command(msg, peer, now_s)
        elif kind == "REQUEST_DATA_STREAM":
            if msg.target_system in (0, self.system_id):
                self._on_request_data_stream(msg, now_s)
        elif kind == "SET_MODE":
            if msg.target_system == self.system_id:
                self._on_set_mode_message(msg, peer, now_s)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self._reply(mavlink2.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1), now_s)
        elif kind == "PING" and msg.target_system == 0:
            self._reply(mavlink2.MAVLink_ping_message(msg.time_usec, msg.seq, *peer), now_s)
        self._drain_flight()

    def handle_timer(self, now_s: float) -> None:
        """Do whatever was due by ``now_s``: telemetry, re-requests, delayed replies."""
        self._advance(now_s)
        self.mission.handle_timer(now_s)
        self._drain_mission(now_s)
        self._drain_flight()
        while self._delayed and self._delayed[0][0] <= now_s:
            self._out.append(heapq.heappop(self._delayed)[2])
        self._on_estimator_events(now_s)
        if not self._home_announced and self._reached("home_s", now_s):
            # Both autopilots send HOME_POSITION when home is set (AP_AHRS::set_home sends
            # MSG_HOME); a home set at start, before anyone listens, is not announced.
            self._home_announced = True
            if self.boot.home_s > 0:
                self._out.append(self._msg_home_position(now_s))
        if self.flavour is Flavour.ARDUPILOT and now_s >= self._next_prearm_report_s:
            # AP_Arming::update: the failing pre-arm checks every PREARM_DISPLAY_PERIOD.
            self._next_prearm_report_s = now_s + _PREARM_DISPLAY_PERIOD_S
            if not self.autopilot.armed:
                for reason in self._ardupilot_prearm_failures(self.autopilot.mode, now_s):
                    self._text(MavSeverity.CRITICAL, "PreArm: " + reason)
        for msg_id, due in self._next_due.items():
            if due <= now_s:
                # Built for its scheduled time, so the estimate's epochs (and with them the
                # noise a seeded vehicle draws) do not depend on how late the timer fired.
                msg = self._build(msg_id, due)
                if msg is not None:
                    self._out.append(msg)
                interval = 1.0 / self._rates_hz[msg_id]
                nxt = due + interval
                if nxt <= now_s:  # fell behind: skip whole periods, stay on the grid
                    nxt = due + interval * (math.floor((now_s - due) / interval) + 1)
                self._next_due[msg_id] = nxt

    def next_deadline(self) -> float | None:
        """The earliest wall time :meth:`handle_timer` has something to do."""
        candidates = list(self._next_due.values())
        d = self.mission.next_deadline()
        if d is not None:
            candidates.append(d)
        if self._delayed:
            candidates.append(self._delayed[0][0])
        if self.autopilot.active:
            candidates.append(self._now_s + _FLIGHT_TICK_S)
        elif self.autopilot.armed:  # idle on the ground: the disarm delay runs
            candidates.append(self._now_s + 1.0)
        if not self._home_announced:
            candidates.append(self.start_s + self.boot.home_s)
        if self.flavour is Flavour.ARDUPILOT:
            candidates.append(self._next_prearm_report_s)
        event = self.timeline.next_event_after(self._estimator_seen_s)
        if event is not None:
            candidates.append(event)
        return min(candidates) if candidates else None

    def messages_to_send(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    # ------------------------------------------------------------------ API for tests

    def truth(self, now_s: float | None = None) -> Truth:
        """The true state (advanced to ``now_s`` if given)."""
        if now_s is not None:
            self._advance(now_s)
            self._drain_flight()
        ap = self.autopilot
        e, n, u = ap.pos_enu_m
        return Truth(position=self.frame.to_geo(e, n, u), enu_m=(e, n, u),
                     vel_enu_m_s=ap.vel_enu_m_s, alt_rel_m=ap.alt_rel_m, armed=ap.armed,
                     landed=ap.landed, mode=ap.mode, mission_state=ap.mission_state,
                     mission_current_seq=self.mission.current_seq, sim_time_s=self._sim_s,
                     mission_target_enu_m=ap.mission_target_enu_m)

    def set_faults(self, faults: VehicleFaults) -> None:
        self.faults = faults
        self.mission.reject_result = faults.mission_reject
        outages = tuple((w.start_s, w.end_s) for w in faults.gps_outages)
        if (outages, faults.estimator_reset_at_s) != (self.timeline.outages,
                                                     self.timeline.resets_s):
            self.estimator.timeline = self._timeline(faults)
            self._held = None

    def _timeline(self, faults: VehicleFaults) -> EstimatorTimeline:
        """The estimator's phases for these faults (the boot milestones say when it fuses GPS)."""
        cfg, boot = self.cfg, self.boot
        cov = np.array(cfg.cov_enu_m2)
        fusion = boot.position_s if cfg.flavour is Flavour.PX4 else boot.ekf_gps_s
        return EstimatorTimeline(
            profile=cfg.estimator_profile, sigma_h_m=sigma_h_axis_m(cov),
            sigma_v_m=math.sqrt(cov[2, 2]), start_s=self.start_s,
            gps_fix_s=self.start_s + boot.gps_fix_s, fusion_s=self.start_s + fusion,
            converged_at_boot=cfg.estimator is None,
            outages=[(w.start_s, w.end_s) for w in faults.gps_outages],
            resets_s=faults.estimator_reset_at_s)

    @property
    def timeline(self) -> EstimatorTimeline:
        timeline = self.estimator.timeline
        assert timeline is not None  # always given by the core
        return timeline

    # The operator's hand: what a pilot with an RC transmitter, or another GCS the vehicle talks
    # to behind a router, does to the vehicle without the GCS under test seeing the exchange.

    def operator_set_mode(self, mode: FlightMode, now_s: float) -> MavResult:
        """The pilot flips the mode switch (the next HEARTBEAT reports the new mode)."""
        self._advance(now_s)
        result = self.autopilot.set_mode(mode)
        self._drain_flight()
        return result

    def operator_arm(self, now_s: float) -> MavResult:
        """The pilot arms the vehicle."""
        self._advance(now_s)
        result = self._arm(now_s, report=False)
        self._drain_flight()
        return result

    def operator_load_mission(self, items: list[MissionItem] | tuple[MissionItem, ...],
                              now_s: float) -> None:
        """Someone else uploads ``items`` (seq renumbered from 0; empty clears the mission)."""
        self._advance(now_s)
        self.mission.store(items)
        self._drain_mission(now_s)
        self._out.append(self._mission_current())

    @property
    def rates_hz(self) -> dict[MsgId, float]:
        """Current stream rates (Hz) of the messages it streams."""
        return {m: r for m, r in self._rates_hz.items() if m in self._next_due}

    def supported_messages(self) -> frozenset[MsgId]:
        common = {MsgId.HEARTBEAT, MsgId.SYS_STATUS, MsgId.GPS_RAW_INT, MsgId.GLOBAL_POSITION_INT,
                  MsgId.MISSION_CURRENT, MsgId.HOME_POSITION, MsgId.AUTOPILOT_VERSION,
                  MsgId.EXTENDED_SYS_STATE, MsgId.BATTERY_STATUS}
        if self.flavour is Flavour.PX4:
            common |= {MsgId.ODOMETRY, MsgId.ESTIMATOR_STATUS}
        else:
            common |= {MsgId.EKF_STATUS_REPORT}
        if self.cfg.send_global_position_int_cov:
            common.add(MsgId.GLOBAL_POSITION_INT_COV)
        return frozenset(common)

    # ------------------------------------------------------------------ time

    def _advance(self, now_s: float) -> None:
        if now_s <= self._now_s:
            return
        if (self.flavour is Flavour.ARDUPILOT and self._now_s < self.booting_until_s <= now_s
                and not self.autopilot.armed):
            # ArduCopter reads its flight-mode switch at the end of init ("ArduPilot Ready"):
            # SITL's is in the STABILIZE position, so a mode set while booting is undone
            # (transcript ardupilot-boot: GUIDED at 1.1 s, STABILIZE again at 2.5 s).
            self.autopilot.set_mode(FlightMode.STABILIZE)
        sim = (now_s - self.start_s) * self.speedup
        self.autopilot.advance(sim - self._sim_s)
        self._sim_s = sim
        self._now_s = now_s

    def _schedule_from(self, msg_id: MsgId, now_s: float) -> None:
        rate = self._rates_hz.get(msg_id, 0.0)
        if rate > 0:
            self._next_due[msg_id] = now_s + self._phase_s % (1.0 / rate)
        else:
            self._next_due.pop(msg_id, None)

    def _set_rate(self, msg_id: MsgId, rate_hz: float, now_s: float) -> None:
        old = self._rates_hz.get(msg_id, 0.0)
        self._rates_hz[msg_id] = rate_hz
        if rate_hz <= 0:
            self._next_due.pop(msg_id, None)
        elif old != rate_hz or msg_id not in self._next_due:
            self._next_due[msg_id] = now_s
        # otherwise keep the running schedule

    @property
    def _time_boot_ms(self) -> int:
        return int(self._sim_s * 1000) & 0xFFFFFFFF

    @property
    def _time_usec(self) -> int:
        return int(self._sim_s * 1e6)

    def _booting(self, now_s: float) -> bool:
        return now_s < self.booting_until_s

    def _reached(self, milestone: str, now_s: float | None = None) -> bool:
        """Has boot milestone ``milestone`` (a :class:`BootProfile` field) been reached?"""
        t = self._now_s if now_s is None else now_s
        return t - self.start_s >= float(getattr(self.boot, milestone))

    @property
    def home_set(self) -> bool:
        return self._reached("home_s")

    # ------------------------------------------------------------------ arming

    def _ardupilot_prearm_failures(self, mode: FlightMode, now_s: float) -> list[str]:
        """What ArduCopter's pre-arm checks say in ``mode`` at ``now_s`` (empty: they pass).

        The reasons and their phases as tests/data/transcripts/ardupilot-arming shows them: EKF
        not aligned, IMUs settling, then for a mode that needs a position AP_Arming::gps_checks
        (home) and AP_Arming_Copter::mandatory_position_checks ("Need Position Estimate"), and
        AP_Arming::mission_checks in AUTO without a mission.
        """
        reasons = []
        if not self._reached("imu_ok_s", now_s):
            # Before the EKF has aligned (ardupilot-arming, 4 s after start).
            reasons += ["Need Alt Estimate", "Accels inconsistent", "EKF attitude is bad"]
        elif not self._reached("home_s", now_s):
            reasons.append("Gyros inconsistent")  # seen at 14 s, gone by 30 s (ardupilot-arming)
        if mode in _AP_MODES_NEEDING_POSITION:
            # No "GPS 1: Bad fix" before the GPS is detected: there is no GPS instance to check.
            if not self._reached("home_s", now_s):
                reasons.append("AHRS: waiting for home")
            elif not self.timeline.state_at(now_s).horizontally_aided:
                # copter.position_ok() needs the EKF on GPS (ardupilot-start: refused until 42 s
                # although the SYS_STATUS pre-arm bit was set at 24 s; again in a GPS outage).
                reasons.append("Need Position Estimate")
        if mode is FlightMode.AUTO and self.mission.stored_count <= 1:
            reasons.append("Mode requires mission")  # AP_Arming::mission_checks
        return reasons

    def _prearm_ok(self, now_s: float) -> bool:
        """The SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK health bit.

        On ArduCopter it is the result of the checks for the mode it is in *now*: transcript
        ardupilot-start shows it healthy at 24 s in STABILIZE, unhealthy again in AUTO (25 s) and
        GUIDED (31 s, 37 s: "Need Position Estimate"), and healthy in GUIDED at 42 s, when the arm
        succeeds.
        """
        if self.autopilot.armed:
            return True
        if self.flavour is Flavour.ARDUPILOT:
            failures = self._ardupilot_prearm_failures(self.autopilot.mode, now_s)
            return self._reached("prearm_ok_s", now_s) and not failures
        # PX4's health report: can it arm in this mode? AUTO.MISSION needs a valid mission
        # (px4-arming: the bit drops when AUTO.MISSION is entered without one).
        if self.autopilot.mode is FlightMode.AUTO and not self._px4_mission_valid(now_s):
            return False
        # Without a position (an outage, an estimator reset) its checks fail (px4-gps-outage).
        return self._reached("prearm_ok_s", now_s) and self.timeline.state_at(now_s).position_valid

    def _arm(self, now_s: float, *, report: bool = True, forced: bool = False) -> MavResult:
        """Arm as the flavour's firmware does (see the module docstring)."""
        ap = self.autopilot
        if ap.armed:
            return MavResult.ACCEPTED
        if self.flavour is Flavour.ARDUPILOT:
            # AP_Arming::arm: pre_arm_checks() && arm_checks(); a forced arm skips both.
            reasons = [] if forced else self._ardupilot_prearm_failures(ap.mode, now_s)
            not_armable = _AP_NOT_ARMABLE_BY_AIRFRAME[self.cfg.airframe]
            if not reasons and not forced and ap.mode in not_armable:
                reasons = [f"{not_armable[ap.mode]} mode not armable"]
            if reasons:
                if report:
                    for reason in reasons:
                        self._text(MavSeverity.CRITICAL, "Arm: " + reason)
                self._logging_until_s = now_s + _LOG_PERSIST_S  # AP_Logger logs the refusal
                return MavResult.FAILED
            result = ap.arm(booting=False)
            if result is MavResult.ACCEPTED and report:
                self._text(MavSeverity.INFO, "Arming motors")  # SITL builds say so
            return result
        # PX4 Commander::arm: a refusal is TRANSITION_DENIED -> TEMPORARILY_REJECTED.
        # A mode's requirements are arming checks too: AUTO.MISSION needs a valid mission.
        no_mission = ap.mode is FlightMode.AUTO and not self._px4_mission_valid(now_s)
        ready = self._reached("prearm_ok_s", now_s) and self.timeline.state_at(now_s).position_valid
        if not forced and (no_mission or not ready):
            if report:
                self._text(MavSeverity.CRITICAL,
                           "Arming denied: Resolve system health failures first")
            return MavResult.TEMPORARILY_REJECTED
        return ap.arm(booting=False)

    def _start_mission(self, first: float, last: float, now_s: float) -> MavResult:
        """MAV_CMD_MISSION_START as the flavour's firmware handles it."""
        ap = self.autopilot
        if self.flavour is Flavour.ARDUPILOT:
            # GCS_MAVLINK_Copter::handle_MAV_CMD_MISSION_START, Copter::set_mode, ModeAuto::init.
            if first != 0 or last != 0:
                return MavResult.DENIED  # first/last item not supported
            if not ap.armed:
                ap.set_mode(FlightMode.AUTO)  # disarmed: any mode may be entered
                return MavResult.ACCEPTED
            if ap.mode is FlightMode.AUTO:
                return MavResult.ACCEPTED
            failure = None
            if not self._reached("prearm_ok_s", now_s):
                failure = "requires position"
            elif self.mission.stored_count <= ap.first_item_seq():
                failure = "init failed"
            elif (self.cfg.airframe is Airframe.COPTER and ap.landed
                  and self.mission.stored_item(ap.first_item_seq()).command
                  != MavCmd.NAV_TAKEOFF):  # ArduCopter's ModeAuto::init only
                self._text(MavSeverity.CRITICAL, "Auto: Missing Takeoff Cmd")
                failure = "init failed"
            if failure is not None:
                self._text(MavSeverity.WARNING,
                           f"Mode change to Auto failed: {failure}")
                return MavResult.FAILED
            return ap.start_mission(None)
        # PX4 Commander VEHICLE_CMD_MISSION_START: AUTO.MISSION and arm.
        if not self._px4_mission_valid(now_s):
            self._text(MavSeverity.CRITICAL, "Mission start denied! No valid mission")
            return MavResult.DENIED
        if not (math.isfinite(first) and -1 <= first < self.mission.stored_count):
            return MavResult.DENIED
        was_armed = ap.armed
        if self._arm(now_s, report=False) is not MavResult.ACCEPTED:
            return MavResult.TEMPORARILY_REJECTED
        if not was_armed:
            self._text(MavSeverity.INFO, "Armed by mission start")
        return ap.start_mission(int(first) if first > 0 else None)

    def _px4_mission_valid(self, now_s: float) -> bool:
        if self.cfg.airframe is Airframe.PLANE and not any(
                it.command in (MavCmd.NAV_LAND, MavCmd.NAV_VTOL_LAND)
                for it in self.mission.items):
            # rc.fw_defaults: MIS_TKO_LAND_REQ 2, "Landing waypoint/pattern required"
            return False
        return self.mission.stored_count > 0 and now_s >= self._mission_valid_from_s

    def _text(self, severity: MavSeverity, text: str) -> None:
        self._out.append(mavlink2.MAVLink_statustext_message(int(severity), text.encode()[:50]))

    # ------------------------------------------------------------------ replies

    def _reply(self, msg: Any, now_s: float) -> None:
        """Queue a protocol reply, late if the vehicle is a slow responder."""
        delay = self.faults.response_delay_s
        if delay > 0:
            heapq.heappush(self._delayed, (now_s + delay, next(self._order), msg))
        else:
            self._out.append(msg)

    def _drain_mission(self, now_s: float) -> None:
        for msg in self.mission.messages_to_send():
            self._reply(msg, now_s)
        while (event := self.mission.next_event()) is not None:
            if isinstance(event, (MissionUploaded, MissionCleared)):
                self.autopilot.on_mission_changed()
                # PX4's navigator checks a new mission asynchronously (BootProfile.mission_check_s;
                # transcript px4-start: DENIED 12 ms after the upload's ACK, accepted 3 s later).
                self._mission_valid_from_s = now_s + self.boot.mission_check_s
            elif isinstance(event, CurrentItemSet):
                self.autopilot.on_current_set(event.seq)
                self._reply(self._mission_current(), now_s)
        while (text := self.mission.next_text()) is not None:
            self._text(text.severity, text.text)

    def _drain_params(self, now_s: float) -> None:
        for msg in self.params.messages_to_send():
            self._reply(msg, now_s)
        while (text := self.params.next_text()) is not None:
            self._text(text.severity, text.text)

    def _drain_flight(self) -> None:
        while (event := self.autopilot.next_event()) is not None:
            if isinstance(event, ItemReached):
                self._out.append(mavlink2.MAVLink_mission_item_reached_message(event.seq))
            elif isinstance(event, CurrentChanged):
                self._out.append(self._mission_current())
            elif isinstance(event, AutoDisarmed):
                if self.flavour is Flavour.ARDUPILOT:
                    self._text(MavSeverity.INFO, "Disarming motors")
                    self._logging_until_s = self._now_s + _LOG_PERSIST_S
            elif isinstance(event, Landed):
                pass

    # ------------------------------------------------------------------ commands

    def _on_command(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        cmd = int(msg.command)
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [float(msg.x), float(msg.y), float(msg.z)]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        after: Any = None
        ap = self.autopilot
        if cmd == MavCmd.COMPONENT_ARM_DISARM:
            forced = math.isfinite(p[1]) and round(p[1]) == _ARM_FORCE_MAGIC  # NaN: not given
            if p[0] >= 0.5:
                result = self._arm(now_s, forced=forced)
            else:
                was_armed = ap.armed
                result = ap.disarm(force=forced)
                if (was_armed and not ap.armed and self.flavour is Flavour.ARDUPILOT):
                    self._text(MavSeverity.INFO, "Disarming motors")
                    self._logging_until_s = now_s + _LOG_PERSIST_S
        elif cmd == MavCmd.NAV_TAKEOFF:
            alt = p[6]
            if self.flavour is Flavour.PX4:  # PX4: param7 is AMSL, NaN means "default"
                alt = (self.params.value("MIS_TAKEOFF_ALT") if math.isnan(alt)
                       else alt - self.home_geo.alt_msl_m)
            result = ap.takeoff(0.0 if math.isnan(alt) else alt)
        elif cmd == MavCmd.MISSION_START:
            result = self._start_mission(p[0], p[1], now_s)
        elif cmd == MavCmd.DO_SET_MODE:
            result = self._set_mode_from(int(p[0]), int(p[1]), int(p[2]), packed=False)
        elif cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            result = ap.set_mode(FlightMode.RTL)
        elif cmd == MavCmd.NAV_LAND:
            result = ap.set_mode(FlightMode.LAND)
        elif cmd == MavCmd.DO_SET_MISSION_CURRENT:
            ok = self.mission.request_current(int(p[0]))
            result = MavResult.ACCEPTED if ok else MavResult.DENIED
            self._drain_mission(now_s)
        elif cmd == MavCmd.SET_MESSAGE_INTERVAL:
            result = self._on_set_message_interval(round(p[0]), p[1], p[2], now_s)
        elif cmd == MavCmd.REQUEST_MESSAGE:
            result, after = self._on_request_message(int(p[0]), now_s)
        elif cmd == MavCmd.REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = self._on_request_message(MsgId.AUTOPILOT_VERSION, now_s)
        elif cmd == MavCmd.GET_HOME_POSITION:
            result, after = self._on_request_message(MsgId.HOME_POSITION, now_s)
            if not self.home_set:
                result, after = MavResult.FAILED, None  # both: no home yet
        else:
            result = MavResult.UNSUPPORTED
        self._reply(mavlink2.MAVLink_command_ack_message(cmd, int(result), 0, 0, peer[0], peer[1]),
                    now_s)
        if after is not None:
            self._reply(after, now_s)
        self._drain_flight()

    def _set_mode_from(self, base_mode: int, custom: int, sub: int, *, packed: bool) -> MavResult:
        if not base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return MavResult.UNSUPPORTED  # only custom modes are supported
        if self.flavour is Flavour.PX4 and not packed:
            # DO_SET_MODE for PX4: param2 = main mode, param3 = sub mode (only for AUTO).
            if custom not in Px4MainMode._value2member_map_:
                return MavResult.DENIED
            custom = px4_custom_mode(Px4MainMode(custom), sub if custom == Px4MainMode.AUTO else 0)
        mode = mode_from_custom(self.flavour, custom, self.cfg.airframe)
        if mode is None:
            return MavResult.DENIED
        return self.autopilot.set_mode(mode)

    def _on_set_mode_message(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        result = self._set_mode_from(int(msg.base_mode), int(msg.custom_mode), 0, packed=True)
        if self.flavour is Flavour.ARDUPILOT:  # ArduPilot acks SET_MODE with COMMAND_ACK(11)
            self._reply(mavlink2.MAVLink_command_ack_message(
                mavlink2.MAVLINK_MSG_ID_SET_MODE, int(result), 0, 0, *peer), now_s)

    def _on_set_message_interval(self, msg_id: int, interval_us: float, param3: float,
                                 now_s: float) -> MavResult:
        known = msg_id in MsgId._value2member_map_ and MsgId(msg_id) in self.supported_messages()
        if self.flavour is Flavour.ARDUPILOT:
            # GCS_MAVLINK::handle_command_set_message_interval / set_message_interval.
            if param3 != 0:
                return MavResult.DENIED
            if not known:
                self._text(MavSeverity.INFO, f"No ap_message for mavlink id ({msg_id})")
                return MavResult.DENIED
        elif not known or msg_id == MsgId.HEARTBEAT:
            # MavlinkReceiver::set_message_interval: no such stream (or HEARTBEAT) -> FAILED.
            return MavResult.FAILED
        mid = MsgId(msg_id)
        if interval_us < 0:
            self._set_rate(mid, 0.0, now_s)
        elif interval_us == 0:
            # "Default rate": the rate PX4 streams it at by default, else 1 Hz.
            self._set_rate(mid, DEFAULT_RATES_HZ[Flavour.PX4].get(mid, 1.0), now_s)
        else:
            self._set_rate(mid, 1e6 / interval_us, now_s)
        return MavResult.ACCEPTED

    def _on_request_message(self, msg_id: int, now_s: float) -> tuple[MavResult, Any]:
        if msg_id not in MsgId._value2member_map_ or MsgId(msg_id) not in self.supported_messages():
            return MavResult.DENIED, None
        # Accepted; a message the vehicle cannot build yet (no home, no position) is not sent.
        return MavResult.ACCEPTED, self._build(MsgId(msg_id), now_s)

    def _on_request_data_stream(self, msg: Any, now_s: float) -> None:
        if self.flavour is not Flavour.ARDUPILOT:
            return  # PX4 ignores REQUEST_DATA_STREAM
        stream = int(msg.req_stream_id)
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        if stream == MavDataStream.ALL:
            groups = list(_ARDUPILOT_STREAMS.values())
        elif stream in MavDataStream._value2member_map_ and MavDataStream(stream) in _ARDUPILOT_STREAMS:
            groups = [_ARDUPILOT_STREAMS[MavDataStream(stream)]]
        else:
            return
        for group in groups:
            for mid in group:
                self._set_rate(mid, rate, now_s)

    # ------------------------------------------------------------------ messages

    def _home_item(self) -> MissionItem:
        """Seq 0 as ArduPilot reads it back: its home, (0, 0, 0) before home is set."""
        h = self.home_geo
        if not self.home_set:
            return MissionItem(seq=0, frame=int(MavFrame.GLOBAL),
                               command=int(MavCmd.NAV_WAYPOINT))
        return MissionItem(seq=0, frame=int(MavFrame.GLOBAL), command=int(MavCmd.NAV_WAYPOINT),
                           x_int=round(h.lat_deg * 1e7), y_int=round(h.lon_deg * 1e7),
                           z=ap_mission.home_z_m(round(h.alt_msl_m * 100.0)))

    def _mission_current(self) -> Any:
        total = self.mission.stored_count
        if self.flavour is Flavour.ARDUPILOT:
            total = max(0, total - 1)  # MISSION_CURRENT.total excludes home
        mode = 1 if self.autopilot.mode is FlightMode.AUTO else 2
        return mavlink2.MAVLink_mission_current_message(
            self.mission.current_seq, total, int(self.autopilot.mission_state), mode)

    def _estimate(self, now_s: float) -> tuple[GeoPosition, tuple[float, float, float], float]:
        """Estimated (position, velocity ENU, relative altitude) at wall time ``now_s``."""
        state = self.estimator.state_at(round(now_s, 6))
        if state is not None and state.phase is EstimatorPhase.HELD:
            # ArduPilot's constant-position mode: the estimate stays where it was, at rest.
            if self._held is None or self._held[0] != state.segment:
                pos, _, rel = self._estimate_from(self.estimator.errors_at(round(now_s, 6)))
                self._held = (state.segment, pos, rel)
            return self._held[1], (0.0, 0.0, 0.0), self._held[2]
        return self._estimate_from(self.estimator.errors_at(round(now_s, 6)))

    def _reading(self, now_s: float) -> tuple[GeoPosition, tuple[float, float, float], float]:
        """The GPS receiver's reading: truth + the steady error, whatever the estimator does."""
        return self._estimate_from(self.estimator.steady_errors_at(round(now_s, 6)))

    def _estimate_from(self, errors: tuple[np.ndarray, np.ndarray]
                       ) -> tuple[GeoPosition, tuple[float, float, float], float]:
        ap = self.autopilot
        dp, dv = errors
        e, n, u = (ap.pos_enu_m[0] + dp[0], ap.pos_enu_m[1] + dp[1], ap.pos_enu_m[2] + dp[2])
        vel = (ap.vel_enu_m_s[0] + dv[0], ap.vel_enu_m_s[1] + dv[1], ap.vel_enu_m_s[2] + dv[2])
        return self.frame.to_geo(e, n, u), vel, u - ap.home_enu_m[2]

    def _on_estimator_events(self, now_s: float) -> None:
        """What each firmware says when its estimator changes (the transcripts' texts)."""
        timeline = self.timeline
        for t, event in timeline.events_between(self._estimator_seen_s, now_s):
            if self.flavour is Flavour.ARDUPILOT:
                if event is EstimatorEvent.AIDING_LOST:
                    self._text(MavSeverity.CRITICAL, "EKF variance: position lost")  # ekf_check
                elif event is EstimatorEvent.HELD:
                    for imu in (0, 1):
                        self._text(MavSeverity.WARNING, f"EKF3 IMU{imu} stopped aiding")
                elif event is EstimatorEvent.FUSED:
                    for imu in (0, 1):
                        self._text(MavSeverity.INFO, f"EKF3 IMU{imu} is using GPS")
            elif event is EstimatorEvent.FIX_LOST and not self.autopilot.armed:
                self._text(MavSeverity.CRITICAL, "Preflight: GPS fix too low")
        self._estimator_seen_s = max(self._estimator_seen_s, now_s)

    def _build(self, msg_id: MsgId, now_s: float) -> Any:
        builder = getattr(self, "_msg_" + msg_id.name.lower(), None)
        return None if builder is None else builder(now_s)

    def _msg_heartbeat(self, now_s: float) -> Any:
        ap = self.autopilot
        base = MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.STABILIZE_ENABLED
        if ap.mode in (FlightMode.AUTO, FlightMode.GUIDED, FlightMode.RTL, FlightMode.LAND,
                       FlightMode.LOITER, FlightMode.TAKEOFF):
            base |= MavModeFlag.GUIDED_ENABLED
        if ap.mode is FlightMode.AUTO:
            base |= MavModeFlag.AUTO_ENABLED
        if ap.armed:
            base |= MavModeFlag.SAFETY_ARMED
        if self._booting(now_s):
            state = MavState.BOOT
        elif self.flavour is Flavour.PX4 and not self._reached("prearm_ok_s", now_s):
            state = MavState.UNINIT  # PX4 SITL: 0 until its checks first pass
        else:
            state = MavState.ACTIVE if ap.armed else MavState.STANDBY
        autopilot = (MavAutopilot.ARDUPILOTMEGA if self.flavour is Flavour.ARDUPILOT
                     else MavAutopilot.PX4)
        return mavlink2.MAVLink_heartbeat_message(
            self.cfg.airframe.mav_type, autopilot, int(base),
            custom_mode_of(self.flavour, ap.mode, self.cfg.airframe),
            int(state), 3)

    def _msg_global_position_int(self, now_s: float) -> Any:
        pos, vel, rel = self._estimate(now_s)
        if self.flavour is Flavour.PX4 and not self.timeline.state_at(now_s).position_valid:
            return None  # PX4 publishes no global position while its estimator has none
        if not self._reached("position_s", now_s):
            # ArduPilot: ahrs.get_location() fails, the message goes out with lat = lon = 0.
            return mavlink2.MAVLink_global_position_int_message(
                self._time_boot_ms, 0, 0, 0, round(self.autopilot.alt_rel_m * 1000), 0, 0, 0,
                round(self.autopilot.heading_deg * 100) % 36000)
        return mavlink2.MAVLink_global_position_int_message(
            self._time_boot_ms, round(pos.lat_deg * 1e7), round(pos.lon_deg * 1e7),
            round(pos.alt_msl_m * 1000), round(rel * 1000),
            _i16(vel[1] * 100), _i16(vel[0] * 100), _i16(-vel[2] * 100),
            round(self.autopilot.heading_deg * 100) % 36000)

    def _msg_gps_raw_int(self, now_s: float) -> Any:
        pos, vel, _ = self._reading(now_s)
        est = self.estimator
        sigma_h = est.sigma_h_axis_m * self._gps_ratio[0]
        sigma_v = est.sigma_v_m * self._gps_ratio[1]
        h_acc_mm = round(sigma_h * 1000)
        v_acc_mm = round(sigma_v * 1000)
        eph = min(65534, round(max(0.5, sigma_h * math.sqrt(2.0) / _UERE_M) * 100))
        epv = min(65534, round(max(0.5, sigma_v / _UERE_M) * 100))
        vel_acc_mm = round(self.cfg.vel_sigma_m_s * 1000)
        fix, satellites = GpsFixType.TYPE_3D_FIX, 14
        ground = math.hypot(vel[0], vel[1])
        cog = round(math.degrees(math.atan2(vel[0], vel[1])) % 360 * 100) if ground > 0.2 else 65535
        if not self._reached("gps_fix_s", now_s):
            # ArduPilot SITL: NO_GPS until its GPS is detected; PX4: no fix.
            fix = (GpsFixType.NO_GPS if self.flavour is Flavour.ARDUPILOT
                   else GpsFixType.NO_FIX)
            return mavlink2.MAVLink_gps_raw_int_message(
                self._time_usec, int(fix), 0, 0, 0, 65535, 65535, 0,
                65535, 0, 0, 0, 0, 0, 0, 0)
        if not self.timeline.gps_fix(now_s):  # a GPS outage
            if self.flavour is Flavour.ARDUPILOT:
                # The u-blox without a lock: NO_FIX, 3 satellites, its accuracies as they were.
                fix, satellites = GpsFixType.NO_FIX, _AP_NO_FIX_SATELLITES
            else:
                fix, satellites = GpsFixType.NO_GPS, 0  # SIH's sensor_gps_sim: fix_type 0
                eph = epv = _PX4_NO_FIX_EPH
                h_acc_mm = v_acc_mm = vel_acc_mm = _PX4_NO_FIX_ACC_MM
        return mavlink2.MAVLink_gps_raw_int_message(
            self._time_usec, int(fix), round(pos.lat_deg * 1e7), round(pos.lon_deg * 1e7),
            round(pos.alt_msl_m * 1000), eph, epv, min(65534, round(ground * 100)), cog,
            satellites, round(pos.alt_msl_m * 1000), h_acc_mm, v_acc_mm, vel_acc_mm, 0, 0)

    def _battery_used(self) -> float:
        """The fraction of the battery used: time armed and distance flown (VehicleConfig)."""
        ap, cfg = self.autopilot, self.cfg
        used = ap.flight_time_s / cfg.battery_endurance_s
        if cfg.battery_range_m is not None:
            used += ap.distance_m / cfg.battery_range_m
        return min(1.0, used)

    def _msg_battery_status(self, now_s: float) -> Any:
        """BATTERY_STATUS as each firmware's SITL sends it (recorded, tests/data/battery):
        the pack voltage in the first cell, the rest UINT16_MAX; ArduPilot: function and type
        unknown, current measured, consumed mAh and hJ counted; PX4 SIH: function ALL, type LIPO,
        current -1 A (sent as -100 cA), 0 mAh, energy -1. Temperature unknown, no time
        remaining, charge state OK."""
        used = self._battery_used()
        remaining = round(100 * (1 - used))
        voltage_mv = round(16800 - 2800 * used)
        cells = [voltage_mv] + [65535] * 9
        if self.flavour is Flavour.ARDUPILOT:
            mah = used * self.cfg.battery_capacity_mah
            current_ca = round(100 * self.cfg.battery_capacity_mah * 3.6
                               / self.cfg.battery_endurance_s) if self.autopilot.armed else 0
            fields = (0, 0, current_ca, round(mah), round(mah * voltage_mv / 1000 * 3.6 / 100))
        else:
            fields = (1, 1, -100, 0, -1)
        function, kind, current, consumed, energy = fields
        return mavlink2.MAVLink_battery_status_message(
            0, function, kind, 32767, cells, current, consumed, energy, remaining, 0, 1,
            [0, 0, 0, 0], 0, 0)

    def _msg_sys_status(self, now_s: float) -> Any:
        used = self._battery_used()
        remaining = round(100 * (1 - used))
        voltage_mv = round(16800 - 2800 * used)
        current_ca = 1500 if self.autopilot.armed else 50
        present, enabled, health = sys_status_bits(self.flavour, self._sensor_state(now_s))
        return mavlink2.MAVLink_sys_status_message(
            present, enabled, health, 250, voltage_mv, current_ca, remaining, 0, 0, 0, 0, 0, 0,
            0, 0, 0)

    def _sensor_state(self, now_s: float) -> SensorState:
        """What the SYS_STATUS bits are made of (:mod:`sitl_mock.sys_status`), from the boot
        milestones: the GPS is detected and has its fix at ``gps_fix_s``; ArduPilot's EKF has its
        origin at ``home_s``; PX4 reports its sensors from ``imu_ok_s`` and uses the GPS from
        ``position_s``."""
        ap = self.autopilot
        timeline = self.timeline
        return SensorState(
            sensors_reported=self._reached("imu_ok_s", now_s),
            gps_detected=self._reached("gps_fix_s", now_s),
            gps_fix=self._reached("gps_fix_s", now_s),
            gps_lost=timeline.in_outage(now_s),
            ekf_ok=self._reached("home_s", now_s),
            gps_in_use=timeline.state_at(now_s).horizontally_aided,
            prearm_ok=self._prearm_ok(now_s),
            mode=ap.mode,
            fence_enabled=self.params.value("FENCE_ENABLE") != 0
            if self.flavour is Flavour.ARDUPILOT else False,
            logging=ap.armed or now_s < self._logging_until_s)

    def _msg_mission_current(self, now_s: float) -> Any:
        return self._mission_current()

    def _msg_extended_sys_state(self, now_s: float) -> Any:
        ap = self.autopilot
        if ap.landed:
            landed_state = MavLandedState.ON_GROUND
        elif ap.vel_enu_m_s[2] > 0.3 and ap.alt_rel_m < 5:
            landed_state = MavLandedState.TAKEOFF
        elif ap.vel_enu_m_s[2] < -0.3 and ap.mode in (FlightMode.LAND, FlightMode.RTL):
            landed_state = MavLandedState.LANDING
        else:
            landed_state = MavLandedState.IN_AIR
        return mavlink2.MAVLink_extended_sys_state_message(int(MavVtolState.UNDEFINED),
                                                           int(landed_state))

    def _msg_home_position(self, now_s: float) -> Any:
        if not self._reached("home_s", now_s):
            return None  # GCS_MAVLINK::send_home_position sends nothing before home is set
        h = self.home_geo
        return mavlink2.MAVLink_home_position_message(
            round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_msl_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._time_usec)

    def _msg_autopilot_version(self, now_s: float) -> Any:
        P = MavProtocolCapability
        caps = P.MISSION_FLOAT | P.MISSION_INT | P.COMMAND_INT | P.MAVLINK2
        if self.flavour is Flavour.ARDUPILOT:
            version = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
            vendor, product = 0x1209, 0x5740
        else:
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 official
            vendor, product = 0x26AC, 0x0011
            # Mavlink::send_autopilot_capabilities: integers travel bytewise in param_value.
            caps |= P.PARAM_FLOAT | P.PARAM_ENCODE_BYTEWISE
        return mavlink2.MAVLink_autopilot_version_message(
            int(caps), version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, vendor, product,
            0x5349_544C_0000 + self.system_id, [0] * 18)

    def _msg_odometry(self, now_s: float) -> Any:
        # PX4 sends ODOMETRY (local position) from its first second, long before a global one.
        pos, vel, _ = self._estimate(now_s)
        e, n, u = self.frame.to_enu(pos.lat_deg, pos.lon_deg, pos.alt_msl_m)
        he, hn, hu = self.autopilot.home_enu_m
        c = self.estimator.cov_at(round(now_s, 6))
        # ENU -> NED: swap E/N, negate U.
        t = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        cn = t @ c @ t.T
        pose = np.zeros((6, 6))
        pose[:3, :3] = cn
        pose[3, 3] = pose[4, 4] = 0.0004  # roll, pitch: 0.02 rad
        pose[5, 5] = 0.0025  # yaw: 0.05 rad
        vcov = np.zeros((6, 6))
        vcov[:3, :3] = np.eye(3) * self.cfg.vel_sigma_m_s ** 2
        vcov[3:, 3:] = np.eye(3) * 1e-4
        # PX4's ODOMETRY stream (streams/ODOMETRY.hpp): every element NaN, then the diagonal of
        # the upper triangle set from the variances: the correlations are not given.
        off = ~np.eye(6, dtype=bool)
        pose[off] = math.nan
        vcov[off] = math.nan
        iu = np.triu_indices(6)
        yaw = math.radians(self.autopilot.heading_deg)
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        return mavlink2.MAVLink_odometry_message(
            self._time_usec, int(MavFrame.LOCAL_NED), int(MavFrame.BODY_FRD),
            n - hn, e - he, -(u - hu), q,
            vel[1], vel[0], -vel[2], 0.0, 0.0, 0.0,
            [float(x) for x in pose[iu]], [float(x) for x in vcov[iu]],
            self.timeline.state_at(now_s).reset_counter & 0xFF, int(MavEstimatorType.AUTOPILOT),
            100)

    def _msg_estimator_status(self, now_s: float) -> Any:
        c = self.estimator.cov_at(round(now_s, 6))
        state = self.timeline.state_at(now_s)
        E = EstimatorStatusFlags
        if state.horizontally_aided:  # 895 in px4-boot once GPS is fused
            flags = (E.ATTITUDE | E.VELOCITY_HORIZ | E.VELOCITY_VERT | E.POS_HORIZ_REL
                     | E.POS_HORIZ_ABS | E.POS_VERT_ABS | E.POS_VERT_AGL | E.PRED_POS_HORIZ_REL
                     | E.PRED_POS_HORIZ_ABS)
        else:  # 228 before GPS is fused, 229 when an outage has outlasted the aiding timeout
            flags = E.VELOCITY_VERT | E.POS_VERT_ABS | E.POS_VERT_AGL | E.CONST_POS_MODE
            if state.phase is not EstimatorPhase.UNAIDED:
                flags |= E.ATTITUDE
        return mavlink2.MAVLink_estimator_status_message(
            self._time_usec, int(flags), 0.1, 0.1, 0.1, 0.05, 0.0, 0.0,
            sigma_h_drms_m(c), math.sqrt(c[2, 2]))

    def _msg_ekf_status_report(self, now_s: float) -> Any:
        # Square roots of innovation test ratios: unitless, small when healthy.
        r = self._ekf_rng.uniform(0.02, 0.25, size=4)
        F = EkfStatusFlags
        state = self.timeline.state_at(now_s)
        if not self._reached("imu_ok_s", now_s):
            flags = F.UNINITIALIZED
        elif state.phase in (EstimatorPhase.UNAIDED, EstimatorPhase.HELD):
            # Aligned, not using GPS: constant-position mode (167 in ardupilot-boot, and once
            # EKF3 "stopped aiding" in ardupilot-gps-outage).
            flags = (F.ATTITUDE | F.VELOCITY_HORIZ | F.VELOCITY_VERT
                     | F.POS_VERT_ABS | F.CONST_POS_MODE)
        elif not state.horizontally_aided:  # "position lost" in an outage (39)
            flags = F.ATTITUDE | F.VELOCITY_HORIZ | F.VELOCITY_VERT | F.POS_VERT_ABS
        else:  # using GPS (831 in ardupilot-boot)
            flags = (F.ATTITUDE | F.VELOCITY_HORIZ | F.VELOCITY_VERT
                     | F.POS_HORIZ_REL | F.POS_HORIZ_ABS | F.POS_VERT_ABS
                     | F.PRED_POS_HORIZ_REL | F.PRED_POS_HORIZ_ABS)
        return mavlink2.MAVLink_ekf_status_report_message(
            int(flags), float(r[0]), float(r[1]), float(r[2]), float(r[3]), 0.0, 0.0)

    def _msg_global_position_int_cov(self, now_s: float) -> Any:
        pos, vel, rel = self._estimate(now_s)
        c = self.estimator.cov_at(round(now_s, 6))
        # Order (north, east, up, vn, ve, vd): swap E/N of the ENU covariance.
        cov = np.zeros((6, 6))
        perm = [1, 0, 2]
        cov[:3, :3] = c[np.ix_(perm, perm)]
        cov[3:, 3:] = np.eye(3) * self.cfg.vel_sigma_m_s ** 2
        return mavlink2.MAVLink_global_position_int_cov_message(
            self._time_usec, int(MavEstimatorType.GPS_INS),
            round(pos.lat_deg * 1e7), round(pos.lon_deg * 1e7), round(pos.alt_msl_m * 1000),
            round(rel * 1000), vel[1], vel[0], -vel[2], [float(x) for x in cov.ravel()])


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
