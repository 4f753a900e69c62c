"""What the daemon is told: the shell's own settings and each unit's typed policy.

``gcs_alloc.daemon.config`` parses the TOML file straight into :class:`DaemonSettings`; tests and
benchmarks build it directly. Every default lives in the types named here (the unit that uses a
tunable owns it), and each type checks its own values, naming ``Type.field`` in the
:class:`~gcs_alloc.errors.InputError` it raises; the file's reference
(``docs/reference-configuration.md``) is generated from these fields and their docstrings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gcs_alloc.errors import GcsAllocError, InputError
from gcs_alloc.links.signing import LinkSigning
from gcs_alloc.mission.client import MissionProtocolConfig
from gcs_alloc.mission.planner import MissionTemplate
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import (
    CommitPolicy,
    EnergyPolicy,
    HoldPolicy,
    OperatorPolicy,
    ReleasePolicy,
    StartPolicy,
    StartupPolicy,
    StreamPolicy,
    UploadPolicy,
)
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig
from gcs_alloc.vehicle_types import VehicleType

__all__ = ["DISCOVERY_MIN_SOURCE_SYSTEM", "DaemonError", "DaemonSettings", "Fence", "FencePolicy",
           "GeoTask", "LatLon", "LiveSettings", "RallyPoint"]

#: MAV_COMP_ID_AUTOPILOT1: a vehicle's autopilot. The daemon never calls itself that.
_AUTOPILOT_COMPONENT = 1
#: With no fleet configured any system may turn out to be a vehicle, so our own system id must be
#: at least this (the conventional GCS range; vehicles number themselves from 1).
DISCOVERY_MIN_SOURCE_SYSTEM = 200

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


class DaemonError(GcsAllocError):
    """The daemon could not start (a port in use, an unwritable log directory, ...)."""


def _number(owner: str, name: str, value: object, *, low: float | None = None,
            high: float | None = None, low_open: bool = False) -> float:
    """``value`` as a float, or an InputError naming ``owner.name``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{owner}.{name}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise InputError(f"{owner}.{name}: expected a finite number, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise InputError(f"{owner}.{name}: expected {'>' if low_open else '>='} {low:g}, "
                         f"got {value:g}")
    if high is not None and value > high:
        raise InputError(f"{owner}.{name}: expected <= {high:g}, got {value:g}")
    return float(value)


def _covariance(raw: object) -> Matrix3 | None:
    """A 2x2 or 3x3 symmetric PSD matrix (m², ENU) as a 3x3 tuple (a 2x2 is the horizontal block;
    up is then exact); None when every entry is 0 (an exact position)."""
    where = "GeoTask.cov_enu_m2"
    if not isinstance(raw, Sequence) or isinstance(raw, str) or len(raw) not in (2, 3):
        raise InputError(f"{where}: expected a 2x2 or 3x3 array of numbers (m^2, ENU)")
    n = len(raw)
    full = np.zeros((3, 3))
    for i, row in enumerate(raw):
        if not isinstance(row, Sequence) or isinstance(row, str) or len(row) != n:
            raise InputError(f"{where}[{i}]: expected {n} numbers (a {n}x{n} matrix)")
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(f"{where}[{i}][{j}]: expected a finite number, got {v!r}")
            full[i, j] = float(v)
    m = full[:n, :n]
    if not np.allclose(m, m.T, rtol=1e-9, atol=1e-12):
        raise InputError(f"{where}: must be symmetric")
    eig = np.linalg.eigvalsh(m)
    if eig.min() < -1e-9 * max(1.0, float(np.abs(eig).max())):
        raise InputError(f"{where}: must be positive semi-definite (smallest eigenvalue "
                         f"{eig.min():g})")
    if not full.any():
        return None
    r0, r1, r2 = (tuple(float(x) for x in row) for row in full)
    return ((r0[0], r0[1], r0[2]), (r1[0], r1[1], r1[2]), (r2[0], r2[1], r2[2]))


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoTask:
    """A task as configured: where (WGS84, altitude above home) and how uncertain that is.

    The one configured-task type: the file's ``[[tasks]]`` are read into it, the runner turns it
    into the engine's local :class:`~gcs_alloc.supervisor.engine.TaskSpec`, and a task reload
    (SIGHUP) compares two sets of it (:func:`gcs_alloc.daemon.config.diff_tasks`). Checked at
    construction: a bad value raises :class:`~gcs_alloc.errors.InputError` naming the field.
    """

    id: str
    """Unique among the tasks; the name the log, the status file and the plan use."""
    name: str = ""
    """A label for people (empty: the id)."""
    lat_deg: float
    """Latitude, WGS84 degrees."""
    lon_deg: float
    """Longitude, WGS84 degrees."""
    alt_rel_m: float
    """Altitude above home, metres (> 0)."""
    sigma_m: float | None = None
    """1-sigma position uncertainty, metres, the same on every axis (none: exact, or see
    ``cov_enu_m2``)."""
    cov_enu_m2: Matrix3 | None = None
    """Position covariance in the local ENU frame, m²: a 3x3 (or 2x2, the horizontal block)
    symmetric positive semi-definite matrix, kept as 3x3 (none: exact, or see ``sigma_m``)."""
    service_s: float | None = None
    """Time to hold at the task, s: its waypoint's hold time, and (travel_time cost, routes) part
    of the route's cost (none: [mission] loiter_time_s)."""
    required: bool = True
    """With routes: the task must be planned (or is reported as not plannable, with why). False:
    it is optional, flown only when that costs less than its ``priority``."""
    priority: float | None = None
    """For an optional task (required = false): what leaving it out costs the plan, in the cost's
    unit (m for distance, s for travel_time); the tasks left out are those whose flight would
    cost more than this."""
    vehicle_types: tuple[VehicleType, ...] = ()
    """The kinds of vehicle that may do it ("copter", "plane", "vtol", "rover"; e.g. a landing
    pad only for copters and VTOLs); empty: any. Another kind is never given it."""

    def __post_init__(self) -> None:
        kinds = self.vehicle_types
        if not isinstance(kinds, tuple) or not all(isinstance(k, VehicleType) for k in kinds):
            raise InputError(f"GeoTask.vehicle_types: expected a list of "
                             f"{[t.value for t in VehicleType]}, got {kinds!r}")
        if len(set(kinds)) != len(kinds):
            raise InputError(f"GeoTask.vehicle_types: a type twice in {[k.value for k in kinds]}")
        if not isinstance(self.id, str) or not self.id.strip():
            raise InputError(f"GeoTask.id: must not be empty, got {self.id!r}")
        if not isinstance(self.name, str):
            raise InputError(f"GeoTask.name: expected a string, got {self.name!r}")
        if not self.name.strip():
            object.__setattr__(self, "name", self.id)
        object.__setattr__(self, "lat_deg",
                           _number("GeoTask", "lat_deg", self.lat_deg, low=-90.0, high=90.0))
        object.__setattr__(self, "lon_deg",
                           _number("GeoTask", "lon_deg", self.lon_deg, low=-180.0, high=180.0))
        object.__setattr__(self, "alt_rel_m", _number("GeoTask", "alt_rel_m", self.alt_rel_m,
                                                      low=0.0, low_open=True, high=10_000.0))
        if self.sigma_m is not None:
            if self.cov_enu_m2 is not None:
                raise InputError("GeoTask.cov_enu_m2: give sigma_m or cov_enu_m2, not both")
            object.__setattr__(self, "sigma_m",
                               _number("GeoTask", "sigma_m", self.sigma_m, low=0.0))
        if self.cov_enu_m2 is not None:
            object.__setattr__(self, "cov_enu_m2", _covariance(self.cov_enu_m2))
        if self.service_s is not None:
            object.__setattr__(self, "service_s", _number("GeoTask", "service_s", self.service_s,
                                                          low=0.0, high=86_400.0))
        if not isinstance(self.required, bool):
            raise InputError(f"GeoTask.required: expected true or false, got {self.required!r}")
        if self.priority is not None:
            if self.required:
                raise InputError(f"GeoTask.priority: task {self.id} is required; a priority is "
                                 "what leaving out an optional one costs (set required = false)")
            object.__setattr__(self, "priority", _number("GeoTask", "priority", self.priority,
                                                         low=0.0))
        elif not self.required:
            raise InputError(f"GeoTask.priority: task {self.id} is optional (required = false) "
                             "and needs a priority: what leaving it out costs, in the cost's unit")

    def cov_enu_m2_array(self, dim: int = 3) -> np.ndarray[Any, np.dtype[np.float64]] | None:
        """The covariance as a (dim, dim) array (dim 2: the horizontal block), or None when the
        position is exact. ``sigma_m`` gives sigma_m² on the diagonal."""
        if self.cov_enu_m2 is not None:
            return np.array(self.cov_enu_m2, dtype=np.float64)[:dim, :dim]
        if self.sigma_m:
            return np.eye(dim) * self.sigma_m**2
        return None


LatLon = tuple[float, float]


def _lat_lon(owner: str, value: object) -> LatLon:
    if not (isinstance(value, tuple) and len(value) == 2
            and all(isinstance(v, float) and math.isfinite(v) for v in value)):
        raise InputError(f"{owner}: expected (lat_deg, lon_deg) as two finite floats, "
                         f"got {value!r}")
    lat, lon = value
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise InputError(f"{owner}: ({lat:g}, {lon:g}) is outside [-90, 90] x [-180, 180]")
    return (lat, lon)


@dataclass(frozen=True, slots=True, kw_only=True)
class Fence:
    """A geofence: a polygon or a circle the vehicles must stay in (inclusion) or out of
    (exclusion). Exactly one of ``polygon`` and (``center``, ``radius_m``) is given."""

    kind: Literal["exclusion", "inclusion"]
    """Inclusion: stay inside; exclusion: stay outside."""
    polygon: tuple[LatLon, ...] = ()
    """The vertices, (lat_deg, lon_deg), at least 3 distinct, the first NOT repeated at the end;
    empty for a circle."""
    center: LatLon | None = None
    """A circle's centre, (lat_deg, lon_deg)."""
    radius_m: float | None = None
    """A circle's radius, metres (> 0)."""
    name: str = ""
    """The file's name for it, if it has one."""
    source: str = ""
    """Where it came from, ``FILE: where`` (``site.plan: geoFence.polygons[0]``), for messages."""

    def __post_init__(self) -> None:
        if self.kind not in ("exclusion", "inclusion"):
            raise InputError(f"Fence.kind: expected 'exclusion' or 'inclusion', got "
                             f"{self.kind!r}")
        if self.polygon:
            if self.center is not None or self.radius_m is not None:
                raise InputError("Fence: give a polygon or a circle (center, radius_m), not both")
            vertices = tuple(_lat_lon("Fence.polygon", v) for v in self.polygon)
            if len(set(vertices)) < 3:
                raise InputError(f"Fence.polygon: needs at least 3 distinct vertices, got "
                                 f"{len(set(vertices))}")
            if vertices[0] == vertices[-1]:
                raise InputError("Fence.polygon: the first vertex must not be repeated at the end")
            object.__setattr__(self, "polygon", vertices)
        else:
            if self.center is None or self.radius_m is None:
                raise InputError("Fence: give a polygon, or a circle's center and radius_m")
            object.__setattr__(self, "center", _lat_lon("Fence.center", self.center))
            r = self.radius_m
            if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) \
                    or r <= 0:
                raise InputError(f"Fence.radius_m: expected a number > 0, got {r!r}")
            object.__setattr__(self, "radius_m", float(r))

    @property
    def shape(self) -> tuple[object, ...]:
        """What makes it this fence (kind, geometry, name), not where it was read from: two
        fences of one ``shape`` are the same fence."""
        return (self.kind, self.polygon, self.center, self.radius_m, self.name)


@dataclass(frozen=True, slots=True, kw_only=True)
class RallyPoint:
    """A rally (safe) point: where a vehicle may go instead of home."""

    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    """Metres above home."""

    def __post_init__(self) -> None:
        _lat_lon("RallyPoint", (self.lat_deg, self.lon_deg))
        if not math.isfinite(self.alt_rel_m):
            raise InputError(f"RallyPoint.alt_rel_m: expected a finite number, got "
                             f"{self.alt_rel_m!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class FencePolicy:
    """How the fences the task files give are kept (``[fences]``)."""

    margin_m: float = 5.0
    """Keep at least this far from an exclusion zone's edge and inside an inclusion zone's,
    metres: a task closer is refused, a leg closer is flown around (or forbidden)."""
    crossing: Literal["around", "forbid"] = "around"
    """A leg whose straight line would cross a fence: flown ``around`` it through waypoints
    that keep the margin (``benchmarks/fences.py``: forbidding loses 24-47 % of the pairs of
    its scenes, flying round lengthens those by 3-26 % on average), or ``forbid``: that
    vehicle-task pair and that leg are not planned."""

    def __post_init__(self) -> None:
        _number("FencePolicy", "margin_m", self.margin_m, low=0.0)
        if self.crossing not in ("around", "forbid"):
            raise InputError(f"FencePolicy.crossing: expected 'around' or 'forbid', got "
                             f"{self.crossing!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class LiveSettings:
    """The live view: Foxglove connects to the daemon (``ws://BIND:PORT``) and sees what the log
    gets, as it happens."""

    enabled: bool = False
    """Start foxglove-sdk's WebSocket server inside the daemon (off: nothing is imported)."""
    bind: str = "127.0.0.1"
    """The address it listens on (0.0.0.0: every interface; it has no authentication)."""
    port: int = 8765
    """The TCP port it listens on (0: any free one; the status file says which)."""
    backlog_messages: int = 1024
    """Messages queued per viewer; a viewer that falls further behind loses its oldest ones
    (the daemon never waits for a viewer)."""

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int) or \
                not 0 <= self.port <= 65535:
            raise InputError(f"LiveSettings.port: expected an integer in [0, 65535], got "
                             f"{self.port!r}")
        if not isinstance(self.bind, str) or not self.bind.strip():
            raise InputError(f"LiveSettings.bind: expected an address, got {self.bind!r}")
        if isinstance(self.backlog_messages, bool) or not isinstance(self.backlog_messages, int) \
                or self.backlog_messages < 1:
            raise InputError("LiveSettings.backlog_messages: expected an integer >= 1, got "
                             f"{self.backlog_messages!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class DaemonSettings:
    """Everything the daemon needs: the shell's own settings and each unit's.

    The units' own are the engine's, the telemetry registry's and propagation's, the mission
    template and protocol, and the supervisor's policies (``gcs_alloc.supervisor.policy``).
    """

    links: tuple[str, ...]
    """The MAVLink connection strings to open (``udpin:HOST:PORT``, ``udpout:...``, ``tcp:...``)."""
    tasks: tuple[GeoTask, ...]
    """The tasks to allocate."""
    log_dir: Path
    """Where each run writes its MCAP log (created if missing)."""
    source_system: int = 246
    """Our MAVLink system id. Not 255 (QGroundControl, Mission Planner, MAVProxy) and not 245
    (MAVSDK), so we never share an id with the operator's GCS; with no fleet configured it must
    be >= 200, above the ids vehicles number themselves with."""
    source_component: int = 190
    """Our MAVLink component id: MAV_COMP_ID_MISSIONPLANNER, what a GCS that uploads missions
    calls itself; 1 (an autopilot) is refused: we never pose as a vehicle."""
    fleet: frozenset[int] | None = None
    """The system ids that take part (packets from others are dropped and counted on every
    link); None admits any system that sends an autopilot HEARTBEAT."""
    origin: tuple[float, float, float] | None = None
    """The local ENU frame's origin (lat_deg, lon_deg, alt_msl_m); None: the first vehicle's
    home."""
    status_path: Path | None = None
    """A JSON file kept up to date with the current plan, what ``gcs-alloc status`` reads (and
    its request box, what ``gcs-alloc release`` writes)."""
    tick_s: float = 0.1
    """The daemon loop's longest sleep between two looks at its timers, seconds."""
    exit_when_done: bool = False
    """Stop once every task is done and no upload runs (the demo does)."""
    link_signing: Mapping[str, LinkSigning] = field(default_factory=dict)
    """MAVLink 2 signing per connection string; a link not named here is unsigned."""
    log_max_bytes: int | None = None
    """Start a new numbered log part once the current one is this large (None: never)."""
    log_max_age_s: float | None = None
    """Start a new numbered log part once the current one is this old (None: never)."""
    log_keep_s: float | None = None
    """Remove MCAP logs of the log directory older than this, oldest first (None: keep all);
    never the part being written."""
    log_keep_bytes: int | None = None
    """Remove the oldest MCAP logs while the directory's together exceed this (None: no
    limit); never the part being written."""
    engine: EngineConfig = field(default_factory=EngineConfig)
    registry: RegistryConfig = field(default_factory=RegistryConfig)
    propagation: PropagationConfig = field(default_factory=PropagationConfig)
    template: MissionTemplate = field(default_factory=MissionTemplate)
    mission_protocol: MissionProtocolConfig = field(default_factory=MissionProtocolConfig)
    uploads: UploadPolicy = field(default_factory=UploadPolicy)
    holds: HoldPolicy = field(default_factory=HoldPolicy)
    startup: StartupPolicy = field(default_factory=StartupPolicy)
    streams: StreamPolicy = field(default_factory=StreamPolicy)
    start: StartPolicy = field(default_factory=StartPolicy)
    release: ReleasePolicy = field(default_factory=ReleasePolicy)
    energy: EnergyPolicy = field(default_factory=EnergyPolicy)
    commit: CommitPolicy = field(default_factory=CommitPolicy)
    operator: OperatorPolicy = field(default_factory=OperatorPolicy)
    live: LiveSettings = field(default_factory=LiveSettings)
    vehicle_speeds_m_s: Mapping[int, float] = field(default_factory=dict)
    """Cruise speed per system id for the travel-time cost, m/s (others: the engine's
    ``default_speed_m_s``)."""
    vehicle_types: Mapping[int, VehicleType] = field(default_factory=dict)
    """What each system id is, where its HEARTBEAT's MAV_TYPE does not say or says wrong
    (others: from MAV_TYPE; a GENERIC one is a copter)."""
    fences: tuple[Fence, ...] = ()
    """The geofences the task files give (a QGC plan's geoFence, GeoJSON and KML polygons)."""
    rally: tuple[RallyPoint, ...] = ()
    """The rally points the task files give (kept; not flown to yet)."""
    fence_policy: FencePolicy = field(default_factory=FencePolicy)

    def __post_init__(self) -> None:
        _number("DaemonSettings", "tick_s", self.tick_s, low=0.0, low_open=True)
        for name in ("source_system", "source_component"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise InputError(f"DaemonSettings.{name}: expected an integer in [1, 255], "
                                 f"got {value!r}")
        if self.source_component == _AUTOPILOT_COMPONENT:
            raise InputError("DaemonSettings.source_component: 1 is MAV_COMP_ID_AUTOPILOT1, a "
                             "vehicle's autopilot; the daemon must not pose as a vehicle "
                             "(default 190)")
        if self.fleet is None:
            if self.source_system < DISCOVERY_MIN_SOURCE_SYSTEM:
                raise InputError(f"DaemonSettings.source_system: {self.source_system} could be "
                                 "a vehicle's: with no fleet (discovery) it must be >= "
                                 f"{DISCOVERY_MIN_SOURCE_SYSTEM}")
        elif self.source_system in self.fleet:
            raise InputError(f"DaemonSettings.fleet: {self.source_system} is our own "
                             "source_system: the daemon must not share a system id with a vehicle")
        if self.log_max_bytes is not None and (isinstance(self.log_max_bytes, bool)
                                               or not isinstance(self.log_max_bytes, int)
                                               or self.log_max_bytes <= 0):
            raise InputError(f"DaemonSettings.log_max_bytes: expected an integer > 0 (or "
                             f"None), got {self.log_max_bytes!r}")
        if self.log_max_age_s is not None:
            _number("DaemonSettings", "log_max_age_s", self.log_max_age_s, low=0.0,
                    low_open=True)
        if self.log_keep_s is not None:
            _number("DaemonSettings", "log_keep_s", self.log_keep_s, low=0.0, low_open=True)
        if self.log_keep_bytes is not None and (isinstance(self.log_keep_bytes, bool)
                                                or not isinstance(self.log_keep_bytes, int)
                                                or self.log_keep_bytes <= 0):
            raise InputError(f"DaemonSettings.log_keep_bytes: expected an integer > 0 (or "
                             f"None), got {self.log_keep_bytes!r}")
        for sysid, kind in self.vehicle_types.items():
            if not isinstance(kind, VehicleType):
                raise InputError(f"DaemonSettings.vehicle_types[{sysid}]: expected one of "
                                 f"{[t.value for t in VehicleType]}, got {kind!r}")
        for sysid, speed in self.vehicle_speeds_m_s.items():
            _number("DaemonSettings", f"vehicle_speeds_m_s[{sysid}]", speed, low=0.0,
                    low_open=True)
        optional = [t.id for t in self.tasks if not t.required]
        if optional and not self.engine.routes.enabled:
            raise InputError(f"GeoTask.required: {', '.join(optional)} optional, which only "
                             "routes plan ([routes] enabled = true): one task at a time plans "
                             "every task")
