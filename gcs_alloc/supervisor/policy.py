"""The supervisor's tunables, one frozen type per concern, each with its defaults.

These are the only place a default lives: the configuration file is parsed straight into them
(``gcs_alloc.daemon.config``), tests build them directly, and the reference documentation is
generated from them. Each checks its own values and names the field it refuses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from gcs_alloc.energy import EnergyPrior
from gcs_alloc.errors import InputError
from gcs_alloc.mission.command import CommandConfig
from gcs_alloc.mission.release import ModeChangeConfig, ReleaseAction
from gcs_alloc.mission.start import StartConfig

__all__ = [
    "COVARIANCE_CARRIERS",
    "DEFAULT_MESSAGE_RATES_HZ",
    "MAX_MESSAGE_RATE_HZ",
    "POSITION_MESSAGE",
    "AdaptiveRatePolicy",
    "EnergyPolicy",
    "HoldPolicy",
    "OperatorPolicy",
    "ReleasePolicy",
    "StartPolicy",
    "StartupPolicy",
    "StreamPolicy",
    "UploadPolicy",
]

#: Telemetry asked of every vehicle, Hz (MAV_CMD_SET_MESSAGE_INTERVAL), in the order asked. PX4
#: sends the covariance sources (ODOMETRY, ESTIMATOR_STATUS, GLOBAL_POSITION_INT_COV); ArduPilot
#: refuses those, harmlessly (each refusal is logged once). SYS_STATUS carries the pre-arm bit a
#: mission start waits for.
DEFAULT_MESSAGE_RATES_HZ: Mapping[str, float] = MappingProxyType({
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 2.0,
    "GLOBAL_POSITION_INT_COV": 2.0,
    "ODOMETRY": 5.0,
    "ESTIMATOR_STATUS": 1.0,
    "EKF_STATUS_REPORT": 1.0,
    "MISSION_CURRENT": 1.0,
    "SYS_STATUS": 1.0,
})
#: The fastest rate a message may be asked for (SET_MESSAGE_INTERVAL takes an interval in µs).
MAX_MESSAGE_RATE_HZ = 1000.0
#: The message whose rate :class:`AdaptiveRatePolicy` sets with ``high_hz``/``low_hz``: the
#: position every decision, the staleness test and the arrival check read.
POSITION_MESSAGE = "GLOBAL_POSITION_INT"
#: The messages a covariance comes from (``gcs_alloc.telemetry.state``, best first): PX4 sends
#: GLOBAL_POSITION_INT_COV (if at all), ODOMETRY and ESTIMATOR_STATUS; ArduPilot only GPS_RAW_INT
#: (h_acc), which PX4 sends too. :class:`AdaptiveRatePolicy` sets them with ``covariance_*_hz``.
COVARIANCE_CARRIERS = ("GLOBAL_POSITION_INT_COV", "ODOMETRY", "GPS_RAW_INT", "ESTIMATOR_STATUS")


def _check(owner: object, *, at_least_zero: tuple[str, ...] = (),
           positive_or_none: tuple[str, ...] = (), at_least_one: tuple[str, ...] = ()) -> None:
    """Refuse a value that is not a finite number in range, naming ``Type.field``."""
    cls = type(owner).__name__
    for name in at_least_zero:
        value = getattr(owner, name)
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value) or value < 0:
            raise InputError(f"{cls}.{name}: expected a number >= 0, got {value!r}")
    for name in positive_or_none:
        value = getattr(owner, name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)
                                  or not math.isfinite(value) or value <= 0):
            raise InputError(f"{cls}.{name}: expected a number > 0 (or none), got {value!r}")
    for name in at_least_one:
        value = getattr(owner, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{cls}.{name}: expected an integer >= 1, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadPolicy:
    """How a vehicle is given the mission of its task."""

    verify: bool = True
    """Read the mission back after each upload and compare it, by meaning, with what was sent."""
    attempts: int = 6
    """Attempts per assignment for failures worth retrying (timeouts, NO_SPACE while booting,
    OPERATION_CANCELLED, MAV_MISSION_ERROR, a read-back that differs)."""
    retry_s: float = 2.0
    """Pause between attempts, and before an upload interrupted by silence is tried again."""
    refusal_hold_s: float = 60.0
    """A vehicle that refuses a mission (an error ACK) is held out this long so that its task
    goes to another; 0: never held."""

    def __post_init__(self) -> None:
        _check(self, at_least_zero=("retry_s", "refusal_hold_s"), at_least_one=("attempts",))


@dataclass(frozen=True, slots=True, kw_only=True)
class HoldPolicy:
    """When a vehicle is held out of the allocation because someone else is in charge of it."""

    manual_modes: bool = True
    """Hold a vehicle armed in a manual mode (a pilot flies it) until it is back in an
    automatic mode."""
    manual_when_disarmed: bool = False
    """... also when it is disarmed."""
    manual_debounce_s: float = 1.5
    """A manual mode holds once it has lasted this long (a mode switch passing through one
    does not)."""
    watch_missions: bool = True
    """Hold a vehicle whose mission someone else changed (MISSION_CURRENT.total, or a read-back
    that differs) until the operator releases it."""
    mission_check_period_s: float | None = 30.0
    """Read each of our missions back this often to see it is still ours (none: never)."""
    total_grace_s: float = 0.5
    """After an upload ends, MISSION_CURRENT.total is believed only this much later (a vehicle
    may still report the old count)."""

    def __post_init__(self) -> None:
        _check(self, at_least_zero=("manual_debounce_s", "total_grace_s"),
               positive_or_none=("mission_check_period_s",))


@dataclass(frozen=True, slots=True, kw_only=True)
class StartupPolicy:
    """The first decision, and what is read before it."""

    read_missions_first: bool = True
    """Read each vehicle's mission before its first decision: one already holding the mission of
    an open task keeps it and is not uploaded again (a restart costs no uploads)."""
    settle_s: float = 1.0
    """Discovering (no fleet configured): wait at least this long after the first vehicle is
    heard, and until those heard are read, before the first decision."""
    max_wait_s: float = 5.0
    """The first decision waits at most this long after the first vehicle had a position."""

    def __post_init__(self) -> None:
        _check(self, at_least_zero=("settle_s", "max_wait_s"))


@dataclass(frozen=True, slots=True, kw_only=True)
class AdaptiveRatePolicy:
    """Telemetry that follows the decision (``gcs_alloc.supervisor.rates``): after each decision
    a vehicle whose own uncertainty drives the expected regret is asked for its position and
    covariance at the high rates, a settled one at the low rates.

    Contested: its own expected regret (what knowing its position would save the decision,
    ``gcs_alloc.alloc.attribution``) at least ``regret_share`` of the fleet's and at least
    ``min_regret``, or its P(pair optimal) below ``p_raise``. Settled: its own regret below
    ``settle_fraction`` of that, its P(pair optimal) at least ``p_lower``, and raised at least
    ``hold_s`` ago. In between, or without figures (a vehicle within its dwell, route decisions,
    forbidden pairs), its rates stay as they are. Until its first figures a vehicle streams
    ``message_rates_hz``. A vehicle flying its mission keeps its position at least at cruise
    speed / (2 × acceptance radius), so that a fix falls inside the acceptance circle as it
    passes (capped at ``high_hz``). Only the messages of ``message_rates_hz`` (rate > 0) are
    governed, each never below its rate there when high and never above it when low; only a
    rate that changed is asked again."""

    enabled: bool = False
    """Follow the decision; off: every vehicle streams ``message_rates_hz`` throughout."""
    high_hz: float = 5.0
    """GLOBAL_POSITION_INT of a contested vehicle, Hz (at least its configured rate)."""
    low_hz: float = 1.0
    """GLOBAL_POSITION_INT of a settled vehicle, Hz (at most its configured rate; a vehicle is
    stale after ``staleness_timeout_s`` without one: at least two fixes per timeout)."""
    covariance_high_hz: float = 2.0
    """Each covariance carrier (GLOBAL_POSITION_INT_COV, ODOMETRY, GPS_RAW_INT,
    ESTIMATOR_STATUS) of a contested vehicle, Hz (at least its configured rate)."""
    covariance_low_hz: float = 1.0
    """... of a settled vehicle, Hz (at most its configured rate; a covariance counts only
    within ``freshness_s`` of its fix: at least two per ``freshness_s``)."""
    regret_share: float = 0.02
    """Contested when its own expected regret is at least this fraction of the fleet's ..."""
    min_regret: float = 0.5
    """... and at least this, in the cost's unit (metres for distance, seconds for travel
    time) ..."""
    p_raise: float = 0.0
    """... or when its P(pair optimal) is below this (0: never; in a large fleet it is low for
    nearly every vehicle, whatever its own uncertainty: ties and chains)."""
    settle_fraction: float = 0.5
    """Settled only when its own regret is below this fraction of what raises one ..."""
    p_lower: float = 0.0
    """... and its P(pair optimal) at least this ..."""
    hold_s: float = 30.0
    """... and it was raised at least this long ago, s."""

    def __post_init__(self) -> None:
        cls = type(self).__name__
        _check(self, at_least_zero=("min_regret", "hold_s"))
        for name in ("high_hz", "low_hz", "covariance_high_hz", "covariance_low_hz"):
            hz = getattr(self, name)
            if isinstance(hz, bool) or not isinstance(hz, int | float) \
                    or not math.isfinite(hz) or not 0 < hz <= MAX_MESSAGE_RATE_HZ:
                raise InputError(f"{cls}.{name}: expected a rate in (0, "
                                 f"{MAX_MESSAGE_RATE_HZ:g}] Hz, got {hz!r}")
        for low, high in (("low_hz", "high_hz"), ("covariance_low_hz", "covariance_high_hz")):
            if getattr(self, low) > getattr(self, high):
                raise InputError(f"{cls}.{low}: expected at most {high} "
                                 f"({getattr(self, high):g} Hz), got {getattr(self, low):g}")
        for name in ("p_raise", "p_lower", "regret_share", "settle_fraction"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not 0.0 <= value <= 1.0:
                raise InputError(f"{cls}.{name}: expected a number in [0, 1], got {value!r}")
        if self.p_lower < self.p_raise:
            raise InputError(f"{cls}.p_lower: expected at least p_raise ({self.p_raise:g}), "
                             f"got {self.p_lower:g}")


@dataclass(frozen=True, slots=True, kw_only=True)
class StreamPolicy:
    """The telemetry each vehicle is asked for."""

    message_rates_hz: Mapping[str, float] = field(default_factory=lambda: DEFAULT_MESSAGE_RATES_HZ)
    """Message name → rate (Hz) asked with MAV_CMD_SET_MESSAGE_INTERVAL, one at a time; a
    refusal is not asked again until the vehicle reboots. A rate of 0 asks nothing."""
    data_stream_rate_hz: int = 4
    """REQUEST_DATA_STREAM (MAV_DATA_STREAM_ALL) rate, for ArduPilot; 0: never sent."""
    rerequest_s: float = 3.0
    """A vehicle heard without a position is asked again this often."""
    interval_command: CommandConfig = field(
        default_factory=lambda: CommandConfig(ack_timeout_s=0.5, max_resends=1))
    """Patience of each SET_MESSAGE_INTERVAL exchange."""
    adaptive: AdaptiveRatePolicy = field(default_factory=AdaptiveRatePolicy)
    """Position and covariance rates that follow the decision."""

    def __post_init__(self) -> None:
        _check(self, positive_or_none=("rerequest_s",))
        rate = self.data_stream_rate_hz
        if isinstance(rate, bool) or not isinstance(rate, int) or not 0 <= rate <= 65535:
            raise InputError(f"StreamPolicy.data_stream_rate_hz: expected an integer in "
                             f"[0, 65535] (a MAVLink uint16), got {rate!r}")
        for name, hz in self.message_rates_hz.items():
            if isinstance(hz, bool) or not isinstance(hz, int | float) \
                    or not math.isfinite(hz) or not 0 <= hz <= MAX_MESSAGE_RATE_HZ:
                raise InputError(f"StreamPolicy.message_rates_hz[{name!r}]: expected a rate "
                                 f"in [0, {MAX_MESSAGE_RATE_HZ:g}] Hz, got {hz!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class StartPolicy:
    """Whether, and with what patience, a vehicle is made to fly the mission it was given."""

    auto: bool = False
    """Start the mission once uploaded and verified (or a kept mission found at startup that the
    vehicle is not flying), with the autopilot's own sequence; false: upload only."""
    exchange: StartConfig = field(default_factory=StartConfig)
    """The start exchange's patience (``gcs_alloc.mission.start``)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class OperatorPolicy:
    """What the operator's side sees, and how often."""

    heartbeat_period_s: float | None = 1.0
    """Our HEARTBEAT (MAV_TYPE_GCS) on every link, so routers and GCSs see us (none: never)."""
    status_period_s: float = 1.0
    """The status file is rewritten (and its request box read) this often."""
    location_log_period_s: float = 0.5
    """Each vehicle's position goes to the log at most this often."""

    def __post_init__(self) -> None:
        _check(self, at_least_zero=("status_period_s", "location_log_period_s"),
               positive_or_none=("heartbeat_period_s",))


@dataclass(frozen=True, slots=True, kw_only=True)
class ReleasePolicy:
    """A vehicle that loses a task it may be flying (a re-plan gave the task to another, or the
    task was removed): what it does, and when another vehicle may be sent there
    (``gcs_alloc.supervisor.claims``: never while the first may still be flying it)."""

    action: ReleaseAction = ReleaseAction.HOLD
    """What a flying vehicle left with no task does, by a mode change its firmware accepts in
    flight (ArduCopter refuses to clear a running mission): "hold" where it is (ArduCopter
    BRAKE, PX4 AUTO.LOITER), "rtl" (RTL, AUTO.RTL), or "land" where it is (LAND, AUTO.LAND).
    A vehicle re-tasked in flight is given its new mission at once (and started on it) unless
    another vehicle may still be flying to that task: then it holds until that one is released."""
    vehicle_actions: Mapping[int, ReleaseAction] = field(default_factory=dict)
    """Per system id, instead of ``action``."""
    settle_s: float = 1.5
    """A HEARTBEAT saying a vehicle is not flying its mission releases it only if it came this
    long after a start of ours last could have acted (one sent just before we cancelled it)."""
    silent_s: float | None = 30.0
    """A vehicle last seen flying its mission and silent this long is presumed lost: its task may
    go to another (it may still be flying there; none: only the operator's release frees it)."""
    keep_s: float = 30.0
    """A vehicle that could not be released keeps its task this long (or its dwell, if
    longer) before a re-plan may take the task from it again: a task never swings back and
    forth between a vehicle that cannot be stopped and another."""
    change: ModeChangeConfig = field(default_factory=ModeChangeConfig)
    """Patience of the mode change (``gcs_alloc.mission.release``)."""

    def __post_init__(self) -> None:
        _check(self, at_least_zero=("settle_s", "keep_s"), positive_or_none=("silent_s",))
        for name, value in (("action", self.action), *(
                (f"vehicle_actions[{k}]", v) for k, v in self.vehicle_actions.items())):
            if not isinstance(value, ReleaseAction):
                raise InputError(f"ReleasePolicy.{name}: expected one of "
                                 f"{[a.value for a in ReleaseAction]}, got {value!r}")

    def action_for(self, sysid: int) -> ReleaseAction:
        return self.vehicle_actions.get(sysid, self.action)


@dataclass(frozen=True, slots=True, kw_only=True)
class EnergyPolicy:
    """Batteries (``gcs_alloc.energy``): a vehicle is given only a task it can fly to and come
    home from with its reserve, with probability at least 1 − ``epsilon``, by its consumption
    learned from its own SYS_STATUS ``battery_remaining``; a flying vehicle that can do no task
    is sent home."""

    enabled: bool = True
    """Off: batteries are read and shown, and decide nothing."""
    epsilon: float = 0.01
    """The chance a task's flight may leave a vehicle home below its reserve."""
    extra_s: float = 20.0
    """Seconds airborne beyond the legs (takeoff, landing, the task's loiter), for a vehicle
    whose autopilot is neither of the two below."""
    ardupilot_extra_s: float = 40.0
    """The same for an ArduCopter: its RTL climbs to RTL_ALT (15 m) and lands at LAND_SPEED
    (0.5 m/s) for the last 10 m."""
    px4_extra_s: float = 100.0
    """The same for a PX4 vehicle: its RTL climbs to RTL_RETURN_ALT (60 m), descends to
    RTL_DESCEND_ALT (30 m) and lands at MPC_LAND_SPEED (0.7 m/s) near the ground. Measured on PX4
    1.15.2 SIH (issue 21): a vehicle sent home at 70 % landed at 12 % where 20 s allowed for
    all that predicted 50 %+."""
    visit_s: float = 5.0
    """Seconds each task visited adds to a flight beyond its legs at cruise (slowing down to
    reach it, speeding up after), for a vehicle whose autopilot is neither of the two below."""
    ardupilot_visit_s: float = 3.0
    """The same for an ArduCopter. Measured on ArduCopter 4.8.0-dev SITL (issue 21, 7 legs of
    60-130 m at 10 m/s, each leg's time against its straight length at cruise): 1.0-5.1 s,
    mean 2.6 s."""
    px4_visit_s: float = 7.0
    """The same for a PX4 vehicle. Measured on PX4 1.15.2 SIH (7 legs of 60-130 m at 5 m/s):
    2.6-9.1 s, mean 6.9 s."""
    visit_sd_s: float = 2.0
    """How unsure a visit's seconds are (one sigma, each visit apart; measured: 1.5 s on
    ArduCopter, 2.3 s on PX4)."""
    voltage_reading_sd_pct: float = 0.0
    """How far a charge the autopilot estimates from the voltage alone (no current measured:
    BATTERY_STATUS current -1 A, as PX4 SIH sends, or none) may be from the truth where it
    changes, one sigma; each increment learned from it is weighted so. 0 by default, and
    measured so: at 1 % a PX4 SIH vehicle with a 240 s battery learned its drain too slowly, was
    sent home at 62 % and landed at 14 %, below its 20 % reserve (issue 21); at 0 its fourth
    increment already predicts the landing at 10 % and it goes home at once. What 1 % buys, a
    slow-draining PX4 whose estimate gives up a percent 4 s after its full plateau not learning
    too fast a rate, errs on the safe side (it lands with more than predicted)."""
    speed_m_s: float = 5.0
    """The cruise speed of a vehicle whose speed the config does not give (the time airborne
    costs energy)."""
    airborne_alt_m: float = 1.0
    """Armed and at least this high above home: airborne (learning counts only flight)."""
    send_home: bool = True
    """Send a flying vehicle that can do no task home (RTL), with a GCS text saying why."""
    prior: EnergyPrior = field(default_factory=EnergyPrior)
    """What flying costs before a vehicle's own telemetry says (``gcs_alloc.energy``)."""
    vehicle_priors: Mapping[int, EnergyPrior] = field(default_factory=dict)
    """Per vehicle (system id), its own prior and reserve where it is not the fleet's: another
    battery, another airframe (the config's ``[energy.vehicle]``)."""

    def prior_of(self, sysid: int) -> EnergyPrior:
        """Vehicle ``sysid``'s prior: its own, else the fleet's."""
        return self.vehicle_priors.get(sysid, self.prior)

    def __post_init__(self) -> None:
        if not 0 < self.epsilon < 1:
            raise InputError(f"EnergyPolicy.epsilon: expected a number in (0, 1), got "
                             f"{self.epsilon!r}")
        _check(self, at_least_zero=("extra_s", "ardupilot_extra_s", "px4_extra_s",
                                    "visit_s", "ardupilot_visit_s", "px4_visit_s", "visit_sd_s",
                                    "voltage_reading_sd_pct",
                                    "airborne_alt_m"))
        if not self.speed_m_s > 0:
            raise InputError(f"EnergyPolicy.speed_m_s: expected a number > 0, got "
                             f"{self.speed_m_s!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class CommitPolicy:
    """Commit now or wait (issue 23, ``gcs_alloc.alloc.commit``): when a vehicle's estimator is
    converging (its covariance forecast to shrink: PX4 at boot, after a GPS outage or an
    estimator reset), the vehicles whose tasks depend on where it really is wait, on the
    ground or on the mission they fly, while the regret the coming fix removes is worth more
    than their time; every other vehicle is committed at once."""

    enabled: bool = True
    """Off: every decision is committed at once (as before)."""
    max_wait_s: float = 20.0
    """The longest a vehicle is held back for information (then it is committed whatever the
    forecast says)."""
    wait_cost_s_per_s: float = 0.2
    """What a second of a waiting vehicle costs, in seconds of its flying (with the distance
    cost, times its speed in metres): the price the regret removed must beat."""
    horizons_s: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0)
    """The waits weighed at each decision (within ``max_wait_s`` less what was waited)."""
    contested_share: float = 0.1
    """A vehicle whose task the coming fix changes in at least this share of the draws is
    contested: it waits."""
    samples: int = 64
    """Draws of the true positions the value of waiting is estimated from."""

    def __post_init__(self) -> None:
        _check(self, at_least_zero=("max_wait_s", "wait_cost_s_per_s"))
        if not 0.0 < self.contested_share <= 1.0:
            raise InputError(f"CommitPolicy.contested_share: expected a number in (0, 1], got "
                             f"{self.contested_share!r}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) \
                or self.samples < 2:
            raise InputError(f"CommitPolicy.samples: expected an int >= 2, got "
                             f"{self.samples!r}")
        hs = tuple(self.horizons_s)
        if not hs or any(not (isinstance(h, int | float) and math.isfinite(h) and h > 0)
                         for h in hs):
            raise InputError(f"CommitPolicy.horizons_s: expected numbers > 0, got {hs!r}")
        object.__setattr__(self, "horizons_s", tuple(sorted(float(h) for h in hs)))
