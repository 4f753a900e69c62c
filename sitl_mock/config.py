"""Configuration of mock vehicles and fleets: frozen dataclasses, validated when built.

A scenario TOML file (``config/sitl-*.toml``) is loaded once into a :class:`MockFleetConfig` by
:func:`load_scenario`; :func:`default_fleet` builds the CLI's ``--vehicles N`` fleet. This module
never opens a socket and never reads a clock.

Scenario TOML layout::

    [fleet]
    home = { lat_deg = 47.397742, lon_deg = 8.545594, alt_msl_m = 488.0 }
    base_port = 14540      # vehicle k talks to 127.0.0.1:(base_port + k - 1)
    seed = 1
    speedup = 1.0
    # router_port = 14550  # put the whole fleet behind one port instead

    [defaults]             # any [[vehicles]] key; applied to every vehicle that does not set it
    flavour = "px4"
    sigma_enu_m = [1.118, 1.118, 2.0]

    [[vehicles]]
    system_id = 1
    enu_m = [10.0, 15.0, 0.0]   # start position, metres East, North, Up of home
    boot = "firmware"           # boot, and report its uncertainty, as the firmware does
    [vehicles.faults]
    estimator_reset_at_s = [300.0]          # the estimator restarts (fleet seconds)
    [vehicles.faults.downlink]
    loss_probability = 0.1
    [[vehicles.faults.gps_outage]]          # or one [vehicles.faults.gps_outage] table
    start_s = 60.0
    duration_s = 40.0                       # or end_s; neither: for good
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .constants import Airframe, Flavour
from .errors import ConfigError
from .geo import GeoPosition
from .mavlink_vocab import MavMissionResult, MsgId
from .uncertainty import EstimatorProfile

#: Home of the default fleet: PX4 SITL's default home (Zurich), ground at 488 m MSL.
DEFAULT_HOME = GeoPosition(lat_deg=47.397742, lon_deg=8.545594, alt_msl_m=488.0)


def _check_probability(name: str, value: float) -> None:
    if not (0.0 <= value <= 1.0):
        raise ConfigError(f"{name} must be a probability in [0, 1], got {value!r}")


def _check_non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class SilenceWindow:
    """The link carries nothing from ``start_s`` to ``end_s`` (None: for good), fleet seconds."""

    start_s: float
    end_s: float | None = None

    def __post_init__(self) -> None:
        _check_non_negative("silence start_s", self.start_s)
        if self.end_s is not None and not self.end_s >= self.start_s:
            raise ConfigError(f"silence end_s ({self.end_s}) must be >= start_s ({self.start_s})")

    def covers(self, t_s: float) -> bool:
        return t_s >= self.start_s and (self.end_s is None or t_s < self.end_s)


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkFaults:
    """Impairments of one direction of one vehicle's link, applied to whole datagrams.

    Attributes
    ----------
    loss_probability : each datagram is dropped with this probability.
    latency_s, jitter_s : each datagram is delivered ``latency_s + U(0, jitter_s)`` later.
    duplicate_probability : a datagram is delivered twice (the copy re-drawn for delay).
    reorder_probability : a datagram is held back ``reorder_delay_s`` more, so later ones overtake it.
    corrupt_probability : one random byte of the datagram is flipped (the CRC then rejects it).
    silences : windows (fleet-relative seconds) in which nothing passes.
    """

    loss_probability: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate_probability: float = 0.0
    reorder_probability: float = 0.0
    reorder_delay_s: float = 0.05
    corrupt_probability: float = 0.0
    silences: tuple[SilenceWindow, ...] = ()

    def __post_init__(self) -> None:
        for name in ("loss_probability", "duplicate_probability", "reorder_probability",
                     "corrupt_probability"):
            _check_probability(name, getattr(self, name))
        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            _check_non_negative(name, getattr(self, name))

    @property
    def is_clean(self) -> bool:
        return self == LinkFaults()

    def with_silence(self, window: SilenceWindow, now_s: float) -> LinkFaults:
        """These faults plus ``window``; windows already over at ``now_s`` are dropped, so a
        link silenced again and again (a soak's churn) keeps only the windows that still matter."""
        kept = tuple(w for w in self.silences if w.end_s is None or w.end_s > now_s)
        return replace(self, silences=(*kept, window))


@dataclass(frozen=True, slots=True, kw_only=True)
class GpsOutage:
    """The vehicle's GPS has no fix from ``start_s`` to ``end_s`` (None: for good), fleet
    seconds, as when the SITL's simulated GPS is switched off (ArduPilot SIM_GPS1_ENABLE 0, PX4
    SIH SIM_GPS_USED 0): the fix drops, the estimator dead-reckons (see
    :mod:`sitl_mock.uncertainty` for what each flavour then reports)."""

    start_s: float
    end_s: float | None = None

    def __post_init__(self) -> None:
        _check_non_negative("gps_outage start_s", self.start_s)
        if self.end_s is not None and not (math.isfinite(self.end_s)
                                           and self.end_s > self.start_s):
            raise ConfigError(f"gps_outage end_s ({self.end_s}) must be > start_s "
                              f"({self.start_s})")

    def covers(self, t_s: float) -> bool:
        return t_s >= self.start_s and (self.end_s is None or t_s < self.end_s)


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleFaults:
    """Faults of one vehicle.

    ``uplink`` is GCS -> vehicle, ``downlink`` vehicle -> GCS. ``mission_reject`` makes every
    upload end with that MAV_MISSION_RESULT right after MISSION_COUNT. ``response_delay_s`` makes a
    slow responder: every mission-protocol and command reply leaves that much later.
    ``gps_outages`` are windows without a GPS fix; ``estimator_reset_at_s`` the (fleet) times its
    estimator restarts, as at boot (:mod:`sitl_mock.uncertainty`).
    """

    uplink: LinkFaults = LinkFaults()
    downlink: LinkFaults = LinkFaults()
    mission_reject: MavMissionResult | None = None
    response_delay_s: float = 0.0
    gps_outages: tuple[GpsOutage, ...] = ()
    estimator_reset_at_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        _check_non_negative("response_delay_s", self.response_delay_s)
        if self.mission_reject is MavMissionResult.ACCEPTED:
            raise ConfigError("mission_reject must be an error result, not MAV_MISSION_ACCEPTED")
        for t in self.estimator_reset_at_s:
            _check_non_negative("estimator_reset_at_s", t)


@dataclass(frozen=True, slots=True, kw_only=True)
class BootProfile:
    """When each boot milestone is reached, in (wall) seconds from the vehicle's start.

    A milestone at ``t`` is reached for ``now >= t``. Before it the vehicle says so on the wire as
    its firmware does (see :mod:`sitl_mock.vehicle`):

    mission_storage_s : ``ardupilot`` refuses uploads with NO_SPACE ("Only 0 items are supported")
        and reports MAV_STATE_BOOT before this.
    imu_ok_s : ``ardupilot``: "Gyros inconsistent" (its IMUs settle) before this; ``px4``: its
        first health report (SYS_STATUS shows no sensor present or enabled before this).
    gps_fix_s : GPS_RAW_INT has fix_type < 3 and lat = lon = 0 before this.
    position_s : the estimator has a position (EKF origin): before it ``ardupilot`` sends
        GLOBAL_POSITION_INT with lat = lon = 0, ``px4`` sends no GLOBAL_POSITION_INT at all.
    home_s : home is set (HOME_POSITION; ``ardupilot`` reads seq 0 back as home, (0, 0, 0) before).
    prearm_ok_s : pre-arm checks pass (arming allowed; SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK).
    ekf_gps_s : ``ardupilot`` only: the EKF uses GPS from this time (EKF_STATUS_REPORT leaves
        constant-position mode); before it a mode that needs a position refuses to arm with
        "Need Position Estimate" even though the SYS_STATUS pre-arm bit is already set.
    mission_check_s : ``px4`` only: for this long after an upload its navigator has not checked
        the new mission, and MISSION_START is DENIED ("No valid mission").

    :meth:`short` (every milestone at one time, the mock's fast default) and :meth:`firmware_like`
    (the milestones spread as the real SITL binaries reach them) are the two presets. The
    estimator fuses GPS at ``position_s`` (``px4``) or ``ekf_gps_s`` (``ardupilot``): what it
    reports before and after is :class:`~sitl_mock.uncertainty.EstimatorProfile`'s.
    """

    mission_storage_s: float = 0.0
    imu_ok_s: float = 0.0
    gps_fix_s: float = 0.0
    position_s: float = 0.0
    home_s: float = 0.0
    prearm_ok_s: float = 0.0
    ekf_gps_s: float = 0.0
    mission_check_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_non_negative(f"boot.{f.name}", getattr(self, f.name))
        if not self.gps_fix_s <= self.position_s <= self.prearm_ok_s:
            raise ConfigError("boot milestones must come in the order gps_fix_s <= position_s "
                              f"<= prearm_ok_s, got {self!r}")

    @classmethod
    def short(cls, t_s: float) -> BootProfile:
        """The mock's fast default (not what firmware does): position, fix and home from the
        start, storage, IMUs and pre-arm checks ready after ``t_s``, no mission-check delay."""
        return cls(mission_storage_s=t_s, imu_ok_s=t_s, gps_fix_s=0.0, position_s=0.0,
                   home_s=0.0, prearm_ok_s=t_s)

    @classmethod
    def firmware_like(cls, flavour: Flavour) -> BootProfile:
        """The milestones as the real SITL binaries reach them (tests/data/transcripts/*-boot)."""
        return FIRMWARE_BOOT[flavour]

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: Boot milestones of the real SITL binaries. PX4 v1.15.2 SIH: from tests/data/transcripts/px4-*
#: (GPS fix 0.8 s, first health report in SYS_STATUS 2.7-3.4 s, HOME_POSITION 2.8 s, GLOBAL_POSITION_INT 33-35 s, SYS_STATUS pre-arm bit
#: 35.6-37.5 s). ArduCopter V4.8.0-dev (64a9c787): tests/data/transcripts/ardupilot-boot (BOOT
#: until "ArduPilot Ready" 2.5 s, EKF aligned 6 s, GPS detected and GLOBAL_POSITION_INT non-zero
#: 10 s, home / EKF origin 20 s, SYS_STATUS pre-arm bit in GUIDED 24 s, "EKF3 IMU0 is using GPS"
#: 41.5 s, and only then an arm in GUIDED accepted (42.1-42.5 s; before: "Need Position Estimate").
FIRMWARE_BOOT: dict[Flavour, BootProfile] = {
    Flavour.ARDUPILOT: BootProfile(mission_storage_s=2.5, imu_ok_s=6.0, gps_fix_s=10.0,
                                   position_s=10.0, home_s=20.0, prearm_ok_s=24.0,
                                   ekf_gps_s=42.0),
    Flavour.PX4: BootProfile(mission_storage_s=0.0, imu_ok_s=3.0, gps_fix_s=1.0,
                             position_s=35.0, home_s=3.0, prearm_ok_s=37.0, mission_check_s=0.2),
}

#: Names accepted for ``boot`` in a scenario or on the command line.
BOOT_PRESETS = ("short", "firmware")
#: Names accepted for ``estimator``: the configured covariance throughout ("fixed", the default),
#: or as the firmware reports it over time ("firmware"). ``boot = "firmware"`` implies the latter
#: unless ``estimator`` is given.
ESTIMATOR_PRESETS = ("fixed", "firmware")


#: Default telemetry rates (Hz) per flavour. ArduPilot sends only HEARTBEAT until asked.
DEFAULT_RATES_HZ: dict[Flavour, dict[MsgId, float]] = {
    Flavour.PX4: {
        MsgId.HEARTBEAT: 1.0,
        MsgId.GLOBAL_POSITION_INT: 5.0,
        MsgId.GPS_RAW_INT: 1.0,
        MsgId.SYS_STATUS: 1.0,
        MsgId.ODOMETRY: 5.0,
        MsgId.ESTIMATOR_STATUS: 1.0,
        MsgId.MISSION_CURRENT: 1.0,
        MsgId.EXTENDED_SYS_STATE: 1.0,
        MsgId.BATTERY_STATUS: 0.5,  # PX4 1.15 SITL (recorded: 0.50 Hz)
    },
    Flavour.ARDUPILOT: {MsgId.HEARTBEAT: 1.0},
}


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleConfig:
    """One emulated vehicle.

    Attributes
    ----------
    system_id : MAVLink system id, 1..255 (component id is always 1).
    flavour : which autopilot it imitates on the wire.
    start_enu_m : start (and home) position, metres East/North/Up of the fleet home.
    cov_enu_m2 : the position covariance it *reports* (3x3, local ENU, m^2); with an
        ``estimator`` profile (or a GPS outage or estimator reset fault), the one its estimator
        converges to, and what it reports is this plus the profile's excess at each time.
    vel_sigma_m_s : 1-sigma of each velocity component it reports.
    error_scale : its actual errors are ``error_scale`` times the reported sigmas: > 1 makes an
        over-confident vehicle, < 1 an under-confident one, 1 an honest one.
    noise_correlation_time_s : correlation time of the (Gauss-Markov) estimate error; 0 draws an
        independent error at every report.
    rates_hz : overrides of the default telemetry rates, by message name; 0 disables.
    send_global_position_int_cov : also stream GLOBAL_POSITION_INT_COV (either flavour).
    boot_time_s : the short boot (the default): every boot milestone is reached this many seconds
        after start (see :class:`BootProfile`); ignored when ``boot`` is given.
    boot : the boot milestones one by one (:meth:`BootProfile.firmware_like` for the firmware's
        ~30 s); None: :meth:`BootProfile.short` of ``boot_time_s``.
    estimator : how its reported uncertainty moves over time, at boot and after resets
        (:meth:`EstimatorProfile.firmware_like`); None: ``cov_enu_m2`` throughout, except while a
        GPS outage or an estimator reset fault acts (which then follow the flavour's firmware
        profile).
    disarm_delay_s : disarm this long after arming if still on the ground and not taking off
        (ArduCopter DISARM_DELAY, PX4 COM_DISARM_PRFLT: 10 s by default); 0 never.
    mission_capacity : most items it stores; a larger MISSION_COUNT is refused with NO_SPACE.
    battery_endurance_s, battery_range_m : the battery is empty after this long armed, or this
        far flown (horizontally), the two summed as fractions: ``used = time / endurance +
        distance / range`` (range None: time only, as PX4 SIH's SIM_BAT_DRAIN drains by time;
        ArduPilot's SITL draws more current in forward flight).
    battery_capacity_mah : what its BATTERY_STATUS counts consumed against (ArduPilot's
        BATT_CAPACITY, 3300 mAh by default).
    airframe : what it is (copter, plane, rover, vtol): its HEARTBEAT type, its firmware's mode
        numbers (ArduCopter, ArduPlane, Rover; a vtol is ArduPlane's QuadPlane, ArduPilot
        only), how it moves. A vtol climbs and descends at ``climb_rate_m_s`` /
        ``descent_rate_m_s`` on its lift motors, flies as a plane at ``cruise_speed_m_s``.
    turn_radius_m : a plane's smallest turning radius, m (its heading turns at most
        ``cruise_speed_m_s / turn_radius_m`` rad/s).
    loiter_radius_m : the circle a plane flies where it holds, m, when the item gives none
        (ArduPlane's WP_LOITER_RAD, PX4's NAV_LOITER_RAD).
    vtol_speed_m_s : a vtol's horizontal speed in VTOL flight (hovering to a point, landing), m/s
        (ArduPlane SITL: 127 m back to its task in ~31 s after braking past it: ~4 m/s).
    transition_s : a vtol's transition to forward flight, s: it speeds up from
        ``vtol_speed_m_s`` to ``cruise_speed_m_s`` in this time (ArduPlane SITL: ground speed
        5.8, 16.3, 22.3, 25.5 m/s 2, 4, 6, 8 s after "Transition started"; "Transition done"
        at 9.5 s).
    """

    system_id: int
    flavour: Flavour = Flavour.PX4
    start_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cov_enu_m2: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 4.0))
    vel_sigma_m_s: float = 0.1
    error_scale: float = 1.0
    noise_correlation_time_s: float = 0.0
    rates_hz: Mapping[str, float] = field(default_factory=dict)
    send_global_position_int_cov: bool = False
    boot_time_s: float = 2.0
    boot: BootProfile | None = None
    estimator: EstimatorProfile | None = None
    disarm_delay_s: float = 10.0
    mission_capacity: int = 500
    cruise_speed_m_s: float = 5.0
    climb_rate_m_s: float = 2.5
    descent_rate_m_s: float = 1.5
    acceptance_radius_m: float = 2.0
    rtl_alt_m: float = 15.0
    battery_endurance_s: float = 1500.0
    battery_range_m: float | None = None
    battery_capacity_mah: float = 3300.0
    item_timeout_s: float = 0.25
    retries: int = 5
    faults: VehicleFaults = VehicleFaults()
    airframe: Airframe = Airframe.COPTER
    turn_radius_m: float = 50.0
    loiter_radius_m: float = 60.0
    vtol_speed_m_s: float = 4.0
    transition_s: float = 7.5

    def __post_init__(self) -> None:
        if not isinstance(self.airframe, Airframe):
            raise ConfigError(f"airframe must be one of {[a.value for a in Airframe]}, "
                              f"got {self.airframe!r}")
        if self.airframe is Airframe.VTOL and self.flavour is not Flavour.ARDUPILOT:
            raise ConfigError("airframe vtol is ArduPlane's QuadPlane: flavour must be "
                              "ardupilot (PX4's SIH tailsitter never flew to be followed)")
        if not (math.isfinite(self.transition_s) and self.transition_s >= 0):
            raise ConfigError(f"transition_s must be a finite number >= 0, got {self.transition_s!r}")
        for name in ("turn_radius_m", "loiter_radius_m", "vtol_speed_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.system_id, int) and 1 <= self.system_id <= 255):
            raise ConfigError(f"system_id must be an integer in 1..255, got {self.system_id!r}")
        if len(self.start_enu_m) != 3 or not all(math.isfinite(v) for v in self.start_enu_m):
            raise ConfigError(f"start_enu_m must be 3 finite numbers, got {self.start_enu_m!r}")
        cov = self.cov_enu_m2
        if len(cov) != 3 or any(len(row) != 3 for row in cov):
            raise ConfigError(f"cov_enu_m2 must be 3x3, got {cov!r}")
        for i in range(3):
            for j in range(3):
                if not math.isfinite(cov[i][j]) or abs(cov[i][j] - cov[j][i]) > 1e-12:
                    raise ConfigError(f"cov_enu_m2 must be finite and symmetric, got {cov!r}")
        # Positive definite: leading minors > 0.
        m1 = cov[0][0]
        m2 = cov[0][0] * cov[1][1] - cov[0][1] ** 2
        m3 = (cov[0][0] * (cov[1][1] * cov[2][2] - cov[1][2] * cov[2][1])
              - cov[0][1] * (cov[1][0] * cov[2][2] - cov[1][2] * cov[2][0])
              + cov[0][2] * (cov[1][0] * cov[2][1] - cov[1][1] * cov[2][0]))
        if not (m1 > 0 and m2 > 0 and m3 > 0):
            raise ConfigError(f"cov_enu_m2 must be positive definite, got {cov!r}")
        for name in ("vel_sigma_m_s", "noise_correlation_time_s", "boot_time_s",
                     "item_timeout_s", "rtl_alt_m", "disarm_delay_s"):
            _check_non_negative(name, getattr(self, name))
        for name in ("error_scale", "cruise_speed_m_s", "climb_rate_m_s", "descent_rate_m_s",
                     "acceptance_radius_m", "battery_endurance_s", "battery_capacity_mah"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
        if self.battery_range_m is not None and not (
                math.isfinite(self.battery_range_m) and self.battery_range_m > 0):
            raise ConfigError(f"battery_range_m must be a finite number > 0 (or none), got "
                              f"{self.battery_range_m!r}")
        if not (isinstance(self.mission_capacity, int) and self.mission_capacity >= 1):
            raise ConfigError(f"mission_capacity must be an integer >= 1, got {self.mission_capacity!r}")
        if not (isinstance(self.retries, int) and self.retries >= 0):
            raise ConfigError(f"retries must be an integer >= 0, got {self.retries!r}")
        for name, rate in self.rates_hz.items():
            if name not in MsgId.__members__:
                raise ConfigError(
                    f"rates_hz: unknown message {name!r}; known: {', '.join(MsgId.__members__)}")
            _check_non_negative(f"rates_hz.{name}", rate)

    @property
    def boot_profile(self) -> BootProfile:
        """The boot milestones in force (``boot``, else the short boot of ``boot_time_s``)."""
        return self.boot if self.boot is not None else BootProfile.short(self.boot_time_s)

    @property
    def estimator_profile(self) -> EstimatorProfile:
        """The estimator dynamics in force (``estimator``, else the flavour's firmware profile,
        which then acts only through faults)."""
        return self.estimator if self.estimator is not None else \
            EstimatorProfile.firmware_like(self.flavour)

    def default_rates_hz(self) -> dict[MsgId, float]:
        """The rates it streams at start (flavour defaults, then ``rates_hz`` overrides)."""
        rates = dict(DEFAULT_RATES_HZ[self.flavour])
        if self.send_global_position_int_cov:
            rates[MsgId.GLOBAL_POSITION_INT_COV] = 5.0
        for name, rate in self.rates_hz.items():
            rates[MsgId[name]] = rate
        return rates


@dataclass(frozen=True, slots=True, kw_only=True)
class MockFleetConfig:
    """A fleet: its home, its vehicles, how they reach the GCS, the clock and the seed.

    Attributes
    ----------
    home : origin of the local ENU frame the vehicles' start positions are given in.
    base_port : vehicle with system id k sends to ``host:(base_port + k - 1)``.
    router_port : if set, the whole fleet shares one socket sending to ``host:router_port``
        (as behind a MAVLink router); incoming messages are routed by ``target_system``.
    speedup : simulated time runs this many times faster than wall time (motion, loiter times,
        battery); message rates and protocol timeouts stay in wall seconds so a GCS's own
        timeouts keep their meaning.
    seed : seeds every vehicle's noise and faults (vehicle k uses the stream ``(seed, k)``).
    """

    home: GeoPosition = DEFAULT_HOME
    vehicles: tuple[VehicleConfig, ...]
    base_port: int = 14540
    router_port: int | None = None
    host: str = "127.0.0.1"
    speedup: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.vehicles:
            raise ConfigError("a fleet needs at least one vehicle")
        ids = [v.system_id for v in self.vehicles]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ConfigError(f"duplicate system_id(s) in the fleet: {dupes}")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ConfigError(f"speedup must be a finite number > 0, got {self.speedup!r}")
        if self.router_port is None:
            top = self.base_port + max(ids) - 1
            if not (1 <= self.base_port and top <= 65535):
                raise ConfigError(
                    f"base_port {self.base_port} with system ids up to {max(ids)} leaves 1..65535")
        elif not 1 <= self.router_port <= 65535:
            raise ConfigError(f"router_port must be in 1..65535, got {self.router_port}")

    def port_of(self, system_id: int) -> int:
        """The UDP port the GCS listens on for vehicle ``system_id``."""
        if self.router_port is not None:
            return self.router_port
        return self.base_port + system_id - 1


def default_fleet(
    n: int,
    *,
    flavour: Flavour = Flavour.PX4,
    home: GeoPosition = DEFAULT_HOME,
    base_port: int = 14540,
    router_port: int | None = None,
    speedup: float = 1.0,
    seed: int = 0,
    spacing_m: float = 5.0,
    **vehicle_overrides: Any,
) -> MockFleetConfig:
    """The ``--vehicles N`` fleet: N vehicles on a square grid ``spacing_m`` apart around home.

    Every vehicle reports 1 m (horizontal, per axis) and 2 m (vertical) 1-sigma; extra keyword
    arguments are passed to every :class:`VehicleConfig` (e.g. ``boot_time_s=0``).
    """
    if not (isinstance(n, int) and 1 <= n <= 255):
        raise ConfigError(f"number of vehicles must be in 1..255, got {n!r}")
    side = math.ceil(math.sqrt(n))
    vehicles = []
    for k in range(1, n + 1):
        row, col = divmod(k - 1, side)
        vehicles.append(VehicleConfig(
            system_id=k, flavour=flavour,
            start_enu_m=((col - (side - 1) / 2) * spacing_m, (row - (side - 1) / 2) * spacing_m, 0.0),
            **vehicle_overrides))
    return MockFleetConfig(home=home, vehicles=tuple(vehicles), base_port=base_port,
                           router_port=router_port, speedup=speedup, seed=seed)


# --------------------------------------------------------------------------- TOML loading

def _reject_unknown(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _link_faults(table: Mapping[str, Any], where: str) -> LinkFaults:
    allowed = {f.name for f in fields(LinkFaults)}
    _reject_unknown(table, allowed, where)
    kwargs = dict(table)
    if "silences" in kwargs:
        windows = []
        for i, w in enumerate(kwargs["silences"]):
            if isinstance(w, Mapping):
                _reject_unknown(w, {"start_s", "end_s"}, f"{where}.silences[{i}]")
                windows.append(SilenceWindow(start_s=float(w["start_s"]),
                                             end_s=None if w.get("end_s") is None else float(w["end_s"])))
            else:
                raise ConfigError(f"{where}.silences[{i}] must be a table {{start_s, end_s}}")
        kwargs["silences"] = tuple(windows)
    try:
        return LinkFaults(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number of seconds, got {value!r}")
    return float(value)


def _gps_outages(value: Any, where: str) -> tuple[GpsOutage, ...]:
    """One ``{start_s, duration_s | end_s}`` table or an array of them."""
    tables = [value] if isinstance(value, Mapping) else value
    if not isinstance(tables, list):
        raise ConfigError(f"{where} must be a table {{start_s, duration_s or end_s}} or an "
                          f"array of them, got {value!r}")
    out = []
    for i, w in enumerate(tables):
        at = where if isinstance(value, Mapping) else f"{where}[{i}]"
        if not isinstance(w, Mapping):
            raise ConfigError(f"{at} must be a table {{start_s, duration_s or end_s}}")
        _reject_unknown(w, {"start_s", "duration_s", "end_s"}, at)
        if "start_s" not in w:
            raise ConfigError(f"{at}: start_s is missing")
        if "duration_s" in w and "end_s" in w:
            raise ConfigError(f"{at}: give duration_s or end_s, not both")
        start = _number(w["start_s"], f"{at}.start_s")
        end = None
        if "duration_s" in w:
            duration = _number(w["duration_s"], f"{at}.duration_s")
            if not duration > 0:
                raise ConfigError(f"{at}.duration_s must be > 0, got {duration!r}")
            end = start + duration
        elif "end_s" in w:
            end = _number(w["end_s"], f"{at}.end_s")
        try:
            out.append(GpsOutage(start_s=start, end_s=end))
        except ConfigError as exc:
            raise ConfigError(f"{at}: {exc}") from None
    return tuple(out)


def _vehicle_faults(table: Mapping[str, Any], where: str) -> VehicleFaults:
    _reject_unknown(table, {"uplink", "downlink", "mission_reject", "response_delay_s",
                            "gps_outage", "estimator_reset_at_s"}, where)
    reject = table.get("mission_reject")
    if reject is not None:
        try:
            # The MAVLink name ("MAV_MISSION_DENIED") or the member's ("DENIED"), or the number.
            reject = (MavMissionResult[reject.removeprefix("MAV_MISSION_")]
                      if isinstance(reject, str) else MavMissionResult(int(reject)))
        except (KeyError, ValueError):
            raise ConfigError(f"{where}.mission_reject: not a MAV_MISSION_RESULT: {reject!r}") from None
    resets = table.get("estimator_reset_at_s", [])
    if not isinstance(resets, list):
        resets = [resets]
    try:
        return VehicleFaults(
            uplink=_link_faults(table.get("uplink", {}), f"{where}.uplink"),
            downlink=_link_faults(table.get("downlink", {}), f"{where}.downlink"),
            mission_reject=reject,
            response_delay_s=float(table.get("response_delay_s", 0.0)),
            gps_outages=_gps_outages(table.get("gps_outage", []), f"{where}.gps_outage"),
            estimator_reset_at_s=tuple(
                _number(t, f"{where}.estimator_reset_at_s[{i}]") for i, t in enumerate(resets)),
        )
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def boot_from_name(name: str, flavour: Flavour) -> BootProfile | None:
    """``"firmware"`` -> :meth:`BootProfile.firmware_like`, ``"short"`` -> None (the default)."""
    if name == "firmware":
        return BootProfile.firmware_like(flavour)
    if name == "short":
        return None
    raise ConfigError(f"boot must be one of {list(BOOT_PRESETS)} or a table, got {name!r}")


def estimator_from_name(name: str, flavour: Flavour) -> EstimatorProfile | None:
    """``"firmware"`` -> :meth:`EstimatorProfile.firmware_like`, ``"fixed"`` -> None (the
    default)."""
    if name == "firmware":
        return EstimatorProfile.firmware_like(flavour)
    if name == "fixed":
        return None
    raise ConfigError(f"estimator must be one of {list(ESTIMATOR_PRESETS)}, got {name!r}")


def _boot(value: Any, flavour: Flavour, where: str) -> BootProfile | None:
    if isinstance(value, str):
        try:
            return boot_from_name(value, flavour)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where} must be a preset name {list(BOOT_PRESETS)} or a table")
    _reject_unknown(value, {f.name for f in fields(BootProfile)}, where)
    try:
        return BootProfile(**{k: float(v) for k, v in value.items()})
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


_VEHICLE_KEYS = {f.name for f in fields(VehicleConfig)} - {"start_enu_m"} | {"enu_m", "sigma_enu_m"}


def _vehicle(table: Mapping[str, Any], where: str) -> VehicleConfig:
    _reject_unknown(table, _VEHICLE_KEYS, where)
    kwargs: dict[str, Any] = {}
    # A preset depends on the flavour; an unknown flavour is reported by its own key.
    flavour_name = table.get("flavour", Flavour.PX4.value)
    flavour = (Flavour(flavour_name) if flavour_name in Flavour._value2member_map_
               else Flavour.PX4)
    if table.get("boot") == "firmware" and "estimator" not in table:
        kwargs["estimator"] = EstimatorProfile.firmware_like(flavour)
    for key, value in table.items():
        if key == "enu_m":
            kwargs["start_enu_m"] = tuple(float(v) for v in value)
        elif key == "sigma_enu_m":
            if "cov_enu_m2" in table:
                raise ConfigError(f"{where}: give sigma_enu_m or cov_enu_m2, not both")
            s = [float(v) for v in value]
            if len(s) != 3:
                raise ConfigError(f"{where}.sigma_enu_m must have 3 entries, got {value!r}")
            kwargs["cov_enu_m2"] = tuple(
                tuple(s[i] ** 2 if i == j else 0.0 for j in range(3)) for i in range(3))
        elif key == "cov_enu_m2":
            kwargs["cov_enu_m2"] = tuple(tuple(float(v) for v in row) for row in value)
        elif key == "flavour":
            try:
                kwargs["flavour"] = Flavour(value)
            except ValueError:
                raise ConfigError(f"{where}.flavour must be 'ardupilot' or 'px4', got {value!r}") from None
        elif key == "airframe":
            try:
                kwargs["airframe"] = Airframe(value)
            except ValueError:
                raise ConfigError(f"{where}.airframe must be one of "
                                  f"{[a.value for a in Airframe]}, got {value!r}") from None
        elif key == "faults":
            kwargs["faults"] = _vehicle_faults(value, f"{where}.faults")
        elif key == "boot":
            kwargs["boot"] = _boot(value, flavour, f"{where}.boot")
        elif key == "estimator":
            if not isinstance(value, str):
                raise ConfigError(f"{where}.estimator must be one of {list(ESTIMATOR_PRESETS)}, "
                                  f"got {value!r}")
            try:
                kwargs["estimator"] = estimator_from_name(value, flavour)
            except ConfigError as exc:
                raise ConfigError(f"{where}.estimator: {exc}") from None
        elif key == "rates_hz":
            kwargs["rates_hz"] = {str(k): float(v) for k, v in value.items()}
        else:
            kwargs[key] = value
    try:
        return VehicleConfig(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def parse_scenario(data: Mapping[str, Any], *, source: str = "<scenario>") -> MockFleetConfig:
    """Build a :class:`MockFleetConfig` from a parsed scenario table (see the module docstring)."""
    _reject_unknown(data, {"fleet", "defaults", "vehicles", "description"}, source)
    fleet = data.get("fleet", {})
    _reject_unknown(fleet, {"home", "base_port", "router_port", "host", "speedup", "seed"},
                    f"{source}: [fleet]")
    defaults = data.get("defaults", {})
    vehicles_t = data.get("vehicles", [])
    if not vehicles_t:
        raise ConfigError(f"{source}: no [[vehicles]] given")
    vehicles = []
    for i, v in enumerate(vehicles_t):
        merged = {**defaults, **v}
        if "faults" in defaults and "faults" in v:
            merged["faults"] = {**defaults["faults"], **v["faults"]}
        vehicles.append(_vehicle(merged, f"{source}: vehicles[{i}]"))
    kwargs: dict[str, Any] = {}
    if "home" in fleet:
        home = fleet["home"]
        _reject_unknown(home, {"lat_deg", "lon_deg", "alt_msl_m"}, f"{source}: fleet.home")
        try:
            kwargs["home"] = GeoPosition(lat_deg=float(home["lat_deg"]),
                                         lon_deg=float(home["lon_deg"]),
                                         alt_msl_m=float(home.get("alt_msl_m", 0.0)))
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"{source}: fleet.home: {exc}") from None
    for key in ("base_port", "router_port", "seed"):
        if key in fleet:
            kwargs[key] = int(fleet[key])
    if "speedup" in fleet:
        kwargs["speedup"] = float(fleet["speedup"])
    if "host" in fleet:
        kwargs["host"] = str(fleet["host"])
    try:
        return MockFleetConfig(vehicles=tuple(vehicles), **kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_scenario(path: str | Path) -> MockFleetConfig:
    """Load a scenario TOML file; errors name the file and the key."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read scenario: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    return parse_scenario(data, source=str(p))
