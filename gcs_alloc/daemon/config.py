"""The daemon's configuration: one TOML file, loaded once into validated frozen dataclasses.

What this is for: :func:`load_config` reads ``config/daemon-*.toml`` (``tomllib``) and returns a
:class:`DaemonConfig` whose every value has been checked; :func:`load_tasks` / :func:`reload_tasks`
re-read only the tasks (SIGHUP) and :func:`diff_tasks` says what changed. Every mistake is a
:class:`~gcs_alloc.errors.ConfigError` naming the file, the key path (``tasks[2].lat_deg``) and
what was expected. Unknown keys are errors, with a suggestion when one is close: a typo must not
silently fall back to a default.

What it must not do: open sockets, start anything, create directories or files, or log the
signing key (it is read here so that a bad key file fails at load, and kept in a
:class:`~gcs_alloc.links.signing.SigningKey`, which never shows its bytes).

Where names come from: the policy, sigma-point, allocator and cost names are the allocation
core's (``gcs_alloc.alloc``); ``[mission]`` maps onto the planner's :class:`MissionTemplate`;
``[telemetry]`` keys are the field names of the telemetry package's :class:`RegistryConfig` and
:class:`PropagationConfig`, read from those classes, so the two cannot drift apart. Relative
paths (key file, log directory, status file, tasks file) are relative to the directory of the
file that names them, not to the working directory, so a config means the same wherever the
daemon is started from.
"""

from __future__ import annotations

import difflib
import functools
import math
import os
import re
import tempfile
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.alloc.allocators import ALLOCATORS
from gcs_alloc.alloc.expected import PAIR_SIGMA
from gcs_alloc.alloc.policies import DEFAULT_POLICY, FRAMEWORK_SIGMA, POLICIES, PolicyConfig
from gcs_alloc.alloc.sigma import SigmaParams
from gcs_alloc.errors import ConfigError, InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.endpoints import Endpoint, parse_connection_string
from gcs_alloc.links.signing import LinkSigning, SigningKey, SigningMode, load_key_file
from gcs_alloc.mission.planner import EndAction, MissionTemplate
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig

__all__ = [
    "COST_TYPES",
    "DEFAULT_COMPONENT_ID",
    "DEFAULT_MESSAGE_RATES_HZ",
    "DEFAULT_SYSTEM_ID",
    "DISCOVERY_MIN_OWN_SYSTEM_ID",
    "CostConfig",
    "DaemonConfig",
    "DaemonSettings",
    "FleetConfig",
    "FleetMode",
    "FrameConfig",
    "FrameOrigin",
    "LinkConfig",
    "MessageRate",
    "PolicySettings",
    "ReplanConfig",
    "SigningConfig",
    "TaskChange",
    "TaskConfig",
    "TaskDiff",
    "TelemetryConfig",
    "diff_tasks",
    "load_config",
    "load_tasks",
    "reload_tasks",
]

#: Our MAVLink system id unless configured. Not 255 (QGroundControl, Mission Planner and MAVProxy
#: use it) and not 245 (MAVSDK's default), so the daemon never shares an id with the operator's
#: GCS; above the range autopilots and SITL instances number themselves from (1, 2, ...).
DEFAULT_SYSTEM_ID: Final = 246
#: Our component id unless configured: MAV_COMP_ID_MISSIONPLANNER (190), what a GCS that uploads
#: missions calls itself. Component 1 (MAV_COMP_ID_AUTOPILOT1) is refused: we never pose as a
#: vehicle.
DEFAULT_COMPONENT_ID: Final = mavlink2.MAV_COMP_ID_MISSIONPLANNER
#: In discovery mode any system may turn out to be a vehicle, so our own id must be at least this
#: (the conventional GCS range; vehicles number themselves from 1).
DISCOVERY_MIN_OWN_SYSTEM_ID: Final = 200
#: Messages asked of every vehicle (MAV_CMD_SET_MESSAGE_INTERVAL), Hz; ``[telemetry.
#: message_rates_hz]`` overrides single entries, 0 drops one. PX4 sends the covariance sources
#: (ODOMETRY, ESTIMATOR_STATUS, GLOBAL_POSITION_INT_COV); ArduPilot refuses those, harmlessly.
DEFAULT_MESSAGE_RATES_HZ: Final[Mapping[str, float]] = {
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 2.0,
    "GLOBAL_POSITION_INT_COV": 2.0,
    "ODOMETRY": 5.0,
    "ESTIMATOR_STATUS": 1.0,
    "EKF_STATUS_REPORT": 1.0,
    "MISSION_CURRENT": 1.0,
    "SYS_STATUS": 1.0,
}
COST_TYPES: Final = ("distance", "travel_time")
_MESSAGE_IDS: Final[Mapping[str, int]] = {
    cls.msgname: msg_id for msg_id, cls in mavlink2.mavlink_map.items()
}
_NEVER_REQUEST: Final = frozenset({"SETUP_SIGNING"})
_MAX_RATE_HZ: Final = 1000.0


# ================================================================================= value types


class FleetMode(StrEnum):
    """Which systems may take part."""

    ALLOWLIST = "allowlist"
    """Only ``fleet.system_ids``; packets from any other system id are dropped and counted."""
    DISCOVERY = "discovery"
    """Any system that sends an autopilot HEARTBEAT joins (no allowlist on the links)."""


class FrameOrigin(StrEnum):
    """Where the local ENU frame is anchored."""

    HOME = "home"
    """The configured ``frame.lat_deg``/``lon_deg``/``alt_msl_m``."""
    FIRST_VEHICLE_HOME = "first-vehicle-home"
    """The first vehicle heard's position (its home) when the daemon first hears it."""


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkConfig:
    """One MAVLink link: where, and how it signs."""

    connection: str
    """The connection string as written (e.g. ``udpin:0.0.0.0:14550``)."""
    endpoint: Endpoint
    signing_mode: SigningMode
    link_id: int
    """Our MAVLink 2 signing link id on this link (0..255, unique among our links)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class FleetConfig:
    """The systems that may take part."""

    mode: FleetMode
    system_ids: tuple[int, ...] = ()
    """Sorted; empty in discovery mode."""

    @property
    def allowed_system_ids(self) -> frozenset[int] | None:
        """For the links' allowlist: None in discovery mode."""
        return frozenset(self.system_ids) if self.mode is FleetMode.ALLOWLIST else None


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskConfig:
    """A task: where (WGS84, altitude above home) and, optionally, how uncertain that is."""

    id: str
    name: str
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    cov_enu_m2: tuple[tuple[float, float, float], ...] | None = None
    """3x3 ENU covariance, m^2 (row-major), or None when the position is exact."""

    def cov_enu_m2_array(self, dim: int = 3) -> np.ndarray[Any, np.dtype[np.float64]] | None:
        """The covariance as a (dim, dim) array (dim 2: the horizontal block), or None."""
        if self.cov_enu_m2 is None:
            return None
        return np.array(self.cov_enu_m2, dtype=np.float64)[:dim, :dim]


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameConfig:
    """The local ENU frame's origin."""

    origin: FrameOrigin
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_msl_m: float | None = None
    max_task_distance_m: float = 50_000.0
    """With a given home, a task farther than this is refused (lat/lon swapped, a sign lost)."""

    def local_frame(self) -> LocalFrame | None:
        """The frame for a given home; None when it is the first vehicle's home."""
        if self.origin is not FrameOrigin.HOME:
            return None
        assert self.lat_deg is not None and self.lon_deg is not None and self.alt_msl_m is not None
        return LocalFrame(lat_deg=self.lat_deg, lon_deg=self.lon_deg, alt_m=self.alt_msl_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class PolicySettings:
    """The allocation policy by the core's name, and the core's parameters."""

    name: str = DEFAULT_POLICY
    config: PolicyConfig = field(default_factory=PolicyConfig)


@dataclass(frozen=True, slots=True, kw_only=True)
class CostConfig:
    """The cost: the core's ``distance`` (m) or ``travel_time`` (s, per-vehicle cruise speeds)."""

    type: str = "distance"
    default_speed_m_s: float | None = None
    cruise_speed_m_s: tuple[tuple[int, float], ...] = ()
    """(system id, m/s) pairs, sorted by system id."""

    def speed_m_s(self, system_id: int) -> float | None:
        """The cruise speed of a vehicle: its own, else the default (None if neither)."""
        for sysid, speed in self.cruise_speed_m_s:
            if sysid == system_id:
                return speed
        return self.default_speed_m_s


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplanConfig:
    """When to decide again, and the hysteresis that keeps missions from flapping."""

    period_s: float = 10.0
    min_improvement: float = 0.05
    """A vehicle's mission changes only if the new plan is cheaper by more than this fraction."""
    min_dwell_s: float = 20.0
    """... and not within this long of its last change."""


@dataclass(frozen=True, slots=True, kw_only=True)
class MessageRate:
    """A message to request from every vehicle, at ``rate_hz``."""

    name: str
    msg_id: int
    rate_hz: float


@dataclass(frozen=True, slots=True, kw_only=True)
class TelemetryConfig:
    """Ingest settings: what to ask for, and the registry's and propagation's parameters."""

    registry: RegistryConfig = field(default_factory=RegistryConfig)
    propagation: PropagationConfig = field(default_factory=PropagationConfig)
    message_rates: tuple[MessageRate, ...] = ()
    data_stream_rate_hz: int = 4
    """REQUEST_DATA_STREAM (MAV_DATA_STREAM_ALL) rate for autopilots that need it; 0: never."""

    @property
    def staleness_timeout_s(self) -> float:
        return self.propagation.staleness_timeout_s


@dataclass(frozen=True, slots=True, kw_only=True)
class SigningConfig:
    """The ``[signing]`` table: the key, and the default mode of the links."""

    key_file: Path | None = None
    key: SigningKey | None = None
    accept_unsigned: bool = False
    sign_outgoing: bool = True

    @property
    def default_mode(self) -> SigningMode:
        """OFF without a key; else REQUIRE, or ACCEPT_UNSIGNED when ``accept_unsigned``."""
        if self.key is None:
            return SigningMode.OFF
        return SigningMode.ACCEPT_UNSIGNED if self.accept_unsigned else SigningMode.REQUIRE

    def for_link(self, link: LinkConfig) -> LinkSigning:
        """The link adapter's signing settings for ``link``."""
        key = self.key if link.signing_mode is not SigningMode.OFF else None
        return LinkSigning(
            mode=link.signing_mode, key=key, sign_outgoing=self.sign_outgoing,
            link_id=link.link_id,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class DaemonSettings:
    """The ``[daemon]`` table."""

    auto_start: bool = False
    """False: upload only. True: after a verified upload (or a kept mission found at startup
    that the vehicle is not flying) also start it, with the autopilot's own sequence."""
    start_timeout_s: float = 120.0
    """How long a start may wait for the vehicle to be armable and accept it."""
    verify_after_upload: bool = True
    log_dir: Path = Path("logs")
    status_file: Path | None = None
    log_max_mb: float | None = None
    """Start a new numbered log part once the current one passes this size (None: never)."""
    log_max_minutes: float | None = None
    """Start a new numbered log part once the current one is this old (None: never)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class DaemonConfig:
    """Everything the daemon is told, validated. Build it with :func:`load_config`."""

    path: Path
    """The file it was loaded from (absolute)."""
    system_id: int = DEFAULT_SYSTEM_ID
    component_id: int = DEFAULT_COMPONENT_ID
    links: tuple[LinkConfig, ...]
    fleet: FleetConfig
    tasks: tuple[TaskConfig, ...]
    tasks_path: Path
    """Where :func:`reload_tasks` reads the tasks again (this file, or its ``tasks_file``)."""
    frame: FrameConfig
    policy: PolicySettings = field(default_factory=PolicySettings)
    cost: CostConfig = field(default_factory=CostConfig)
    mission: MissionTemplate = field(default_factory=MissionTemplate)
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    signing: SigningConfig = field(default_factory=SigningConfig)
    daemon: DaemonSettings = field(default_factory=DaemonSettings)

    def link_signing(self, link: LinkConfig) -> LinkSigning:
        """``open_link(..., signing=config.link_signing(link))``."""
        return self.signing.for_link(link)


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskChange:
    """A task whose id stayed but whose contents changed (``fields``: which ones)."""

    old: TaskConfig
    new: TaskConfig
    fields: tuple[str, ...]

    @property
    def moved(self) -> bool:
        """Position or uncertainty changed (a name change alone does not need a replan)."""
        return any(f != "name" for f in self.fields)


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskDiff:
    """What changed between two task sets, by task id (each part in the new file's order)."""

    added: tuple[TaskConfig, ...] = ()
    removed: tuple[TaskConfig, ...] = ()
    changed: tuple[TaskChange, ...] = ()
    unchanged: tuple[str, ...] = ()

    @property
    def empty(self) -> bool:
        return not (self.added or self.removed or self.changed)

    @property
    def needs_replan(self) -> bool:
        """Tasks came or went, or one moved (renames alone do not count)."""
        return bool(self.added or self.removed or any(c.moved for c in self.changed))

    def summary(self) -> str:
        """One line for the log: ``+T5 -T2 ~T1(lat_deg,lon_deg)``, or ``no change``."""
        parts = [f"+{t.id}" for t in self.added] + [f"-{t.id}" for t in self.removed]
        parts += [f"~{c.new.id}({','.join(c.fields)})" for c in self.changed]
        return " ".join(parts) if parts else "no change"


def diff_tasks(old: Sequence[TaskConfig], new: Sequence[TaskConfig]) -> TaskDiff:
    """Compare two task sets by id.

    Examples
    --------
    >>> a = TaskConfig(id="T1", name="a", lat_deg=47.0, lon_deg=8.0, alt_rel_m=10.0)
    >>> b = TaskConfig(id="T2", name="b", lat_deg=47.0, lon_deg=8.1, alt_rel_m=10.0)
    >>> moved = TaskConfig(id="T1", name="a", lat_deg=47.001, lon_deg=8.0, alt_rel_m=10.0)
    >>> diff_tasks([a, b], [moved]).summary()
    '-T2 ~T1(lat_deg)'
    """
    old_by_id = {t.id: t for t in old}
    new_ids = {t.id for t in new}
    added: list[TaskConfig] = []
    changed: list[TaskChange] = []
    unchanged: list[str] = []
    for task in new:
        before = old_by_id.get(task.id)
        if before is None:
            added.append(task)
        elif before == task:
            unchanged.append(task.id)
        else:
            differing = tuple(
                f.name for f in fields(TaskConfig)
                if getattr(before, f.name) != getattr(task, f.name)
            )
            changed.append(TaskChange(old=before, new=task, fields=differing))
    removed = tuple(t for t in old if t.id not in new_ids)
    return TaskDiff(added=tuple(added), removed=removed, changed=tuple(changed),
                    unchanged=tuple(unchanged))


# ================================================================================= the reader

_T = TypeVar("_T")
_MISSING: Final = object()


class _Reader:
    """Typed access to decoded TOML with errors that name the file and the key path."""

    def __init__(self, file: Path, name: str | None = None) -> None:
        self.file = file.absolute()
        self.name = name if name is not None else str(file)
        """How errors name the file: as the user wrote it."""

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.name, key, problem)

    def table(self, raw: Any, key: str, allowed: Sequence[str]) -> dict[str, Any]:
        if not isinstance(raw, dict):
            raise self.error(key, f"expected a table, got {_kind(raw)}")
        for name in raw:
            if name not in allowed:
                raise self.error(_join(key, name), _unknown(name, allowed, nested=bool(key)))
        return raw

    def number(self, raw: Mapping[str, Any], key: str, name: str, default: Any = _MISSING, *,
               low: float | None = None, high: float | None = None,
               low_open: bool = False) -> Any:
        path = _join(key, name)
        if name not in raw:
            if default is _MISSING:
                raise self.error(path, "required (a number)")
            return default
        value = raw[name]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(path, f"expected a number, got {_kind(value)}")
        if not math.isfinite(value):
            raise self.error(path, f"expected a finite number, got {value!r}")
        _check_range(self, path, float(value), low, high, low_open)
        return float(value)

    def integer(self, raw: Mapping[str, Any], key: str, name: str, default: Any = _MISSING, *,
                low: int | None = None, high: int | None = None) -> Any:
        path = _join(key, name)
        if name not in raw:
            if default is _MISSING:
                raise self.error(path, "required (an integer)")
            return default
        value = raw[name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(path, f"expected an integer, got {_kind(value)}")
        _check_range(self, path, value, low, high, False)
        return value

    def boolean(self, raw: Mapping[str, Any], key: str, name: str, default: bool) -> bool:
        if name not in raw:
            return default
        value = raw[name]
        if not isinstance(value, bool):
            raise self.error(_join(key, name), f"expected true or false, got {_kind(value)}")
        return value

    def string(self, raw: Mapping[str, Any], key: str, name: str, default: Any = _MISSING) -> Any:
        path = _join(key, name)
        if name not in raw:
            if default is _MISSING:
                raise self.error(path, "required (a string)")
            return default
        value = raw[name]
        if not isinstance(value, str):
            raise self.error(path, f"expected a string, got {_kind(value)}")
        if not value.strip():
            raise self.error(path, "must not be empty")
        return value

    def choice(self, raw: Mapping[str, Any], key: str, name: str, options: Sequence[str],
               default: Any = _MISSING) -> Any:
        path = _join(key, name)
        if name not in raw and default is not _MISSING:
            return default
        value = self.string(raw, key, name)
        if value not in options:
            raise self.error(path, f"expected one of {_quoted(options)}, got {value!r}")
        return value

    def enum(self, raw: Mapping[str, Any], key: str, name: str, cls: type[_E],
             default: Any = _MISSING) -> Any:
        options = [e.value for e in cls]
        value = self.choice(raw, key, name, options, default)
        return value if isinstance(value, cls) else cls(value)

    def path(self, raw: Mapping[str, Any], key: str, name: str, base: Path,
             default: Any = _MISSING) -> Any:
        value = self.string(raw, key, name, default)
        if value is None or isinstance(value, Path):
            return value
        p = Path(os.path.expanduser(value))
        return Path(os.path.normpath(p if p.is_absolute() else base / p))

    def wrap(self, key: str, call: Callable[[], _T]) -> _T:
        """Run a library validator; turn its InputError into a ConfigError at ``key``."""
        try:
            return call()
        except InputError as exc:
            raise self.error(key, str(exc)) from None


_E = TypeVar("_E", bound=Enum)


def _check_range(reader: _Reader, path: str, value: float, low: float | None,
                 high: float | None, low_open: bool) -> None:
    if low is not None and (value <= low if low_open else value < low):
        raise reader.error(path, f"expected {'>' if low_open else '>='} {low:g}, got {value:g}")
    if high is not None and value > high:
        raise reader.error(path, f"expected <= {high:g}, got {value:g}")


def _join(key: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{key}[{name}]"
    return f"{key}.{name}" if key else name


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, int | float):
        return f"a number ({value!r})"
    return type(value).__name__


def _quoted(options: Sequence[str]) -> str:
    return ", ".join(repr(o) for o in options)


def _unknown(name: str, allowed: Sequence[str], *, nested: bool = False) -> str:
    close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    if not close and nested and name in _TOP_KEYS:
        hint = (f"; {name!r} is a top-level key: in TOML it must come before the first "
                "[table] header, or be written as its own table")
    return f"unknown key{hint} (expected one of {', '.join(sorted(allowed))})"


# ================================================================================= sections

_TOP_KEYS: Final = (
    "tasks_file", "daemon", "mavlink", "links", "fleet", "frame", "tasks", "policy", "cost",
    "mission", "replan", "telemetry", "signing",
)
_TASK_KEYS: Final = ("id", "name", "lat_deg", "lon_deg", "alt_rel_m", "sigma_m", "cov_enu_m2")


def _read_toml(r: _Reader) -> dict[str, Any]:
    path = r.file
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise r.error("file", "no such file") from None
    except IsADirectoryError:
        raise r.error("file", "is a directory, expected a TOML file") from None
    except OSError as exc:
        raise r.error("file", f"cannot read ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise r.error("file", "not UTF-8 text (expected a TOML file)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        where, problem = "TOML syntax", str(exc)
        match = re.search(r"\(at line (\d+), column (\d+)\)", problem)
        if match:
            where = f"line {match.group(1)} column {match.group(2)}"
            problem = problem[: match.start()].strip()
        raise r.error(where, f"invalid TOML: {problem}") from None


def _mavlink(r: _Reader, raw: Any) -> tuple[int, int]:
    t = r.table(raw, "mavlink", ("system_id", "component_id"))
    sysid = r.integer(t, "mavlink", "system_id", DEFAULT_SYSTEM_ID, low=1, high=255)
    compid = r.integer(t, "mavlink", "component_id", DEFAULT_COMPONENT_ID, low=1, high=255)
    if compid == mavlink2.MAV_COMP_ID_AUTOPILOT1:
        raise r.error("mavlink.component_id",
                      "1 is MAV_COMP_ID_AUTOPILOT1, a vehicle's autopilot; the daemon must not "
                      f"pose as a vehicle (default {DEFAULT_COMPONENT_ID})")
    return sysid, compid


_SERIAL_HINT: Final = re.compile(r"^(serial:|/dev/|com\d+)", re.IGNORECASE)


def _links(r: _Reader, raw: Any, default_mode: SigningMode,
           have_key: bool) -> tuple[LinkConfig, ...]:
    if raw is _MISSING:
        raise r.error("links", "required: at least one connection string (e.g. "
                               "links = [\"udpin:0.0.0.0:14550\"])")
    if not isinstance(raw, list) or not raw:
        raise r.error("links", "expected a non-empty array of connection strings or tables")
    modes = [m.value for m in SigningMode]
    links: list[LinkConfig] = []
    for k, item in enumerate(raw):
        key = _join("links", k)
        if isinstance(item, str):
            item = {"connection": item}
        t = r.table(item, key, ("connection", "signing", "link_id"))
        text = r.string(t, key, "connection")
        if _SERIAL_HINT.match(text.strip()):
            raise r.error(_join(key, "connection"),
                          f"{text!r}: serial links are not supported yet; put a router "
                          "(mavlink-routerd, MAVProxy) on the serial port and use udpin/udpout/tcp")
        endpoint = r.wrap(_join(key, "connection"), functools.partial(parse_connection_string, text))
        mode = SigningMode(r.choice(t, key, "signing", modes, default_mode.value))
        if mode is not SigningMode.OFF and not have_key:
            raise r.error(_join(key, "signing"),
                          f"{mode.value!r} needs a key: set signing.key_file")
        link_id = r.integer(t, key, "link_id", k, low=0, high=255)
        for other in links:
            if other.endpoint == endpoint:
                raise r.error(_join(key, "connection"),
                              f"{text!r} repeats links[{links.index(other)}]")
            if other.link_id == link_id:
                raise r.error(_join(key, "link_id"),
                              f"{link_id} is also links[{links.index(other)}]'s; each link needs "
                              "its own signing link id")
        links.append(LinkConfig(connection=text, endpoint=endpoint, signing_mode=mode,
                                link_id=link_id))
    return tuple(links)


def _fleet(r: _Reader, raw: Any, own_sysid: int) -> FleetConfig:
    if raw is _MISSING:
        raise r.error("fleet", "required: mode = \"allowlist\" with system_ids = [...], or "
                               "mode = \"discovery\"")
    t = r.table(raw, "fleet", ("mode", "system_ids"))
    mode = r.enum(t, "fleet", "mode", FleetMode, FleetMode.ALLOWLIST)
    if mode is FleetMode.DISCOVERY:
        if "system_ids" in t:
            raise r.error("fleet.system_ids",
                          "not allowed with mode = \"discovery\" (use mode = \"allowlist\")")
        if own_sysid < DISCOVERY_MIN_OWN_SYSTEM_ID:
            raise r.error("mavlink.system_id",
                          f"{own_sysid} could be a vehicle's: with fleet.mode = \"discovery\" "
                          f"it must be >= {DISCOVERY_MIN_OWN_SYSTEM_ID}")
        return FleetConfig(mode=mode)
    if "system_ids" not in t:
        raise r.error("fleet.system_ids",
                      "required with mode = \"allowlist\" (or set mode = \"discovery\")")
    ids = t["system_ids"]
    if not isinstance(ids, list) or not ids:
        raise r.error("fleet.system_ids", "expected a non-empty array of integers in [1, 255]")
    seen: set[int] = set()
    for k, value in enumerate(ids):
        key = _join("fleet.system_ids", k)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
            raise r.error(key, f"expected an integer in [1, 255], got {_kind(value)}")
        if value in seen:
            raise r.error(key, f"{value} is listed twice")
        if value == own_sysid:
            raise r.error(key, f"{value} is our own mavlink.system_id: the daemon must not "
                               "share a system id with a vehicle")
        seen.add(value)
    return FleetConfig(mode=mode, system_ids=tuple(sorted(seen)))


def _frame(r: _Reader, raw: Any) -> FrameConfig:
    if raw is _MISSING:
        return FrameConfig(origin=FrameOrigin.FIRST_VEHICLE_HOME)
    t = r.table(raw, "frame", ("origin", "lat_deg", "lon_deg", "alt_msl_m",
                               "max_task_distance_m"))
    origin = r.enum(t, "frame", "origin", FrameOrigin,
                    FrameOrigin.HOME if "lat_deg" in t else FrameOrigin.FIRST_VEHICLE_HOME)
    max_dist = r.number(t, "frame", "max_task_distance_m", 50_000.0, low=0.0, low_open=True)
    if origin is FrameOrigin.FIRST_VEHICLE_HOME:
        for name in ("lat_deg", "lon_deg", "alt_msl_m"):
            if name in t:
                raise r.error(_join("frame", name),
                              "not allowed with origin = \"first-vehicle-home\"")
        return FrameConfig(origin=origin, max_task_distance_m=max_dist)
    lat = r.number(t, "frame", "lat_deg", low=-90.0, high=90.0)
    lon = r.number(t, "frame", "lon_deg", low=-180.0, high=180.0)
    alt = r.number(t, "frame", "alt_msl_m", low=-500.0, high=10_000.0)
    frame = FrameConfig(origin=origin, lat_deg=lat, lon_deg=lon, alt_msl_m=alt,
                        max_task_distance_m=max_dist)
    r.wrap("frame", frame.local_frame)
    return frame


def _matrix(r: _Reader, raw: Any, key: str) -> np.ndarray[Any, np.dtype[np.float64]]:
    if not isinstance(raw, list) or len(raw) not in (2, 3):
        raise r.error(key, "expected a 2x2 or 3x3 array of numbers (m^2, ENU)")
    n = len(raw)
    rows: list[list[float]] = []
    for i, row in enumerate(raw):
        if not isinstance(row, list) or len(row) != n:
            raise r.error(_join(key, i), f"expected {n} numbers (a {n}x{n} matrix)")
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise r.error(f"{key}[{i}][{j}]", f"expected a finite number, got {_kind(v)}")
        rows.append([float(v) for v in row])
    m = np.array(rows)
    if not np.allclose(m, m.T, rtol=1e-9, atol=1e-12):
        raise r.error(key, "must be symmetric")
    eig = np.linalg.eigvalsh(m)
    if eig.min() < -1e-9 * max(1.0, float(np.abs(eig).max())):
        raise r.error(key, f"must be positive semi-definite (smallest eigenvalue {eig.min():g})")
    return m


def _task_cov(r: _Reader, t: Mapping[str, Any],
              key: str) -> tuple[tuple[float, float, float], ...] | None:
    if "sigma_m" in t and "cov_enu_m2" in t:
        raise r.error(_join(key, "cov_enu_m2"), "give sigma_m or cov_enu_m2, not both")
    full = np.zeros((3, 3))
    if "sigma_m" in t:
        raw = t["sigma_m"]
        path = _join(key, "sigma_m")
        if isinstance(raw, list):
            if len(raw) not in (2, 3):
                raise r.error(path, "expected a number or [east, north(, up)] 1-sigma metres")
            sig = []
            for i, v in enumerate(raw):
                if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v >= 0
                ):
                    raise r.error(_join(path, i), f"expected a finite number >= 0 (1-sigma "
                                                  f"metres), got {_kind(v)}")
                sig.append(float(v))
        else:
            if isinstance(raw, bool) or not isinstance(raw, int | float):
                raise r.error(path, f"expected a number (1-sigma metres, horizontal) or "
                                    f"[east, north(, up)], got {_kind(raw)}")
            s = r.number(t, key, "sigma_m", low=0.0)
            sig = [s, s]
        for i, s in enumerate(sig):
            full[i, i] = s * s
    elif "cov_enu_m2" in t:
        m = _matrix(r, t["cov_enu_m2"], _join(key, "cov_enu_m2"))
        full[: m.shape[0], : m.shape[1]] = m
    else:
        return None
    if not full.any():
        return None
    return tuple(tuple(float(x) for x in row) for row in full)  # type: ignore[misc]


def _tasks(r: _Reader, raw: Any, key: str, frame: FrameConfig | None) -> tuple[TaskConfig, ...]:
    if raw is _MISSING:
        return ()
    if not isinstance(raw, list):
        raise r.error(key, "expected an array of tables ([[tasks]])")
    local = frame.local_frame() if frame is not None else None
    out: list[TaskConfig] = []
    index_of: dict[str, int] = {}
    for k, item in enumerate(raw):
        tk = _join(key, k)
        t = r.table(item, tk, _TASK_KEYS)
        task_id = r.string(t, tk, "id")
        if task_id in index_of:
            raise r.error(_join(tk, "id"), f"{task_id!r} is also {key}[{index_of[task_id]}]'s id")
        index_of[task_id] = k
        name = r.string(t, tk, "name", task_id)
        lat = r.number(t, tk, "lat_deg", low=-90.0, high=90.0)
        lon = r.number(t, tk, "lon_deg", low=-180.0, high=180.0)
        alt = r.number(t, tk, "alt_rel_m", low=0.0, high=10_000.0, low_open=True)
        cov = _task_cov(r, t, tk)
        if local is not None and frame is not None:
            enu = local.to_enu_m(lat, lon, local.alt_m + alt)
            dist = float(np.hypot(enu[0], enu[1]))
            if dist > frame.max_task_distance_m:
                raise r.error(tk, f"{dist / 1000:.1f} km from the home in [frame], beyond "
                                  f"frame.max_task_distance_m = {frame.max_task_distance_m:g} m "
                                  "(lat/lon swapped?)")
        out.append(TaskConfig(id=task_id, name=name, lat_deg=lat, lon_deg=lon, alt_rel_m=alt,
                              cov_enu_m2=cov))
    return tuple(out)


_SIGMA_KEYS: Final = ("kind", "alpha", "beta", "kappa")


def _policy(r: _Reader, raw: Any) -> PolicySettings:
    if raw is _MISSING:
        return PolicySettings()
    t = r.table(raw, "policy", ("name", "allocator", "samples", "seed", "sigma", "pair_sigma"))
    name = r.choice(t, "policy", "name", POLICIES, DEFAULT_POLICY)
    allocator = r.choice(t, "policy", "allocator", tuple(ALLOCATORS), "hungarian")
    samples = r.integer(t, "policy", "samples", 20_000, low=1)
    seed = r.integer(t, "policy", "seed", 0, low=0)
    sigmas: dict[str, SigmaParams] = {}
    for sub, default in (("sigma", FRAMEWORK_SIGMA), ("pair_sigma", PAIR_SIGMA)):
        key = _join("policy", sub)
        if sub not in t:
            sigmas[sub] = default
            continue
        st = r.table(t[sub], key, _SIGMA_KEYS)
        sigmas[sub] = _core_call(r, key, functools.partial(SigmaParams.from_dict, st, key))
    return PolicySettings(name=name, config=PolicyConfig(
        sigma=sigmas["sigma"], pair_sigma=sigmas["pair_sigma"], samples=samples, seed=seed,
        allocator=allocator))


def _core_call(r: _Reader, key: str, call: Callable[[], _T]) -> _T:
    """The core's messages read ``key.sub: problem``: split them into key and problem."""
    try:
        return call()
    except InputError as exc:
        text = str(exc)
        where, sep, problem = text.partition(": ")
        if sep and where.startswith(key):
            raise r.error(where, problem) from None
        raise r.error(key, text) from None


def _cost(r: _Reader, raw: Any, fleet: FleetConfig) -> CostConfig:
    if raw is _MISSING:
        return CostConfig()
    t = r.table(raw, "cost", ("type", "default_speed_m_s", "cruise_speed_m_s"))
    kind = r.choice(t, "cost", "type", COST_TYPES, "distance")
    default = r.number(t, "cost", "default_speed_m_s", None, low=0.0, low_open=True)
    speeds: dict[int, float] = {}
    if "cruise_speed_m_s" in t:
        key = "cost.cruise_speed_m_s"
        st = t["cruise_speed_m_s"]
        if not isinstance(st, dict):
            raise r.error(key, "expected a table of system id = speed in m/s (e.g. 1 = 8.0)")
        for name in st:
            if not re.fullmatch(r"\d{1,3}", name) or not 1 <= int(name) <= 255:
                raise r.error(_join(key, name), "expected a system id in [1, 255] as the key")
            sysid = int(name)
            if fleet.mode is FleetMode.ALLOWLIST and sysid not in fleet.system_ids:
                raise r.error(_join(key, name), f"system id {sysid} is not in fleet.system_ids")
            speeds[sysid] = r.number(st, key, name, low=0.0, low_open=True)
    if kind == "travel_time" and default is None:
        missing = [s for s in fleet.system_ids if s not in speeds]
        if fleet.mode is FleetMode.DISCOVERY or missing:
            who = ("discovered vehicles" if fleet.mode is FleetMode.DISCOVERY
                   else f"system id(s) {missing}")
            raise r.error("cost.default_speed_m_s",
                          f"required for type = \"travel_time\": {who} have no cruise_speed_m_s")
    return CostConfig(type=kind, default_speed_m_s=default,
                      cruise_speed_m_s=tuple(sorted(speeds.items())))


def _mission(r: _Reader, raw: Any) -> MissionTemplate:
    if raw is _MISSING:
        return MissionTemplate()
    t = r.table(raw, "mission", ("takeoff_alt_rel_m", "acceptance_radius_m", "loiter_time_s",
                                 "end_action", "include_takeoff"))
    d = MissionTemplate()
    return r.wrap("mission", lambda: MissionTemplate(
        takeoff_alt_rel_m=r.number(t, "mission", "takeoff_alt_rel_m", d.takeoff_alt_rel_m,
                                   low=0.0, low_open=True),
        acceptance_radius_m=r.number(t, "mission", "acceptance_radius_m",
                                     d.acceptance_radius_m, low=0.0, low_open=True),
        loiter_time_s=r.number(t, "mission", "loiter_time_s", d.loiter_time_s, low=0.0),
        end_action=r.enum(t, "mission", "end_action", EndAction, d.end_action),
        include_takeoff=r.boolean(t, "mission", "include_takeoff", d.include_takeoff),
    ))


def _replan(r: _Reader, raw: Any) -> ReplanConfig:
    if raw is _MISSING:
        return ReplanConfig()
    t = r.table(raw, "replan", ("period_s", "min_improvement", "min_dwell_s"))
    d = ReplanConfig()
    improvement = r.number(t, "replan", "min_improvement", d.min_improvement, low=0.0)
    if improvement >= 1.0:
        raise r.error("replan.min_improvement",
                      f"expected a fraction in [0, 1) (0.05 = 5%), got {improvement:g}")
    return ReplanConfig(
        period_s=r.number(t, "replan", "period_s", d.period_s, low=0.0, low_open=True),
        min_improvement=improvement,
        min_dwell_s=r.number(t, "replan", "min_dwell_s", d.min_dwell_s, low=0.0),
    )


def _dataclass_fields(cls: type[Any]) -> dict[str, Any]:
    return {f.name: f for f in fields(cls)}


_REGISTRY_FIELDS: Final = _dataclass_fields(RegistryConfig)
_PROPAGATION_FIELDS: Final = _dataclass_fields(PropagationConfig)
_CLASS_FIELD: Final = re.compile(r"^(?:RegistryConfig|PropagationConfig)\.(\w+)[:= ]\s*(.*)$")


def _telemetry(r: _Reader, raw: Any) -> TelemetryConfig:
    defaults_rates = _message_rates(r, {}, "telemetry.message_rates_hz")
    if raw is _MISSING:
        return TelemetryConfig(message_rates=defaults_rates)
    allowed = (*_REGISTRY_FIELDS, *_PROPAGATION_FIELDS, "message_rates_hz", "data_stream_rate_hz")
    t = r.table(raw, "telemetry", allowed)
    parts: dict[str, dict[str, Any]] = {"registry": {}, "propagation": {}}
    for name in t:
        if name in ("message_rates_hz", "data_stream_rate_hz"):
            continue
        f = _REGISTRY_FIELDS.get(name) or _PROPAGATION_FIELDS[name]
        target = parts["registry" if name in _REGISTRY_FIELDS else "propagation"]
        is_int = f.type in ("int", int)
        if is_int:
            target[name] = r.integer(t, "telemetry", name, low=0)
        else:
            target[name] = r.number(t, "telemetry", name, low=0.0)

    def build(cls: Callable[..., _T], kwargs: dict[str, Any]) -> _T:
        try:
            return cls(**kwargs)
        except InputError as exc:
            m = _CLASS_FIELD.match(str(exc))
            if m:
                raise r.error(_join("telemetry", m.group(1)), m.group(2)) from None
            raise r.error("telemetry", str(exc)) from None

    registry = build(RegistryConfig, parts["registry"])
    propagation = build(PropagationConfig, parts["propagation"])
    rates_raw = t.get("message_rates_hz", {})
    if not isinstance(rates_raw, dict):
        raise r.error("telemetry.message_rates_hz",
                      "expected a table of MESSAGE_NAME = rate in Hz (0: do not request)")
    rates = _message_rates(r, rates_raw, "telemetry.message_rates_hz")
    stream_hz = r.integer(t, "telemetry", "data_stream_rate_hz", 4, low=0, high=65535)
    return TelemetryConfig(registry=registry, propagation=propagation, message_rates=rates,
                           data_stream_rate_hz=stream_hz)


def _message_rates(r: _Reader, raw: Mapping[str, Any], key: str) -> tuple[MessageRate, ...]:
    merged: dict[str, float] = dict(DEFAULT_MESSAGE_RATES_HZ)
    for name in raw:
        path = _join(key, name)
        if name in _NEVER_REQUEST:
            raise r.error(path, "never requested (it carries a signing key)")
        if name not in _MESSAGE_IDS:
            close = difflib.get_close_matches(name, list(_MESSAGE_IDS), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise r.error(path, f"not a MAVLink message name{hint}")
        merged[name] = r.number(raw, key, name, low=0.0, high=_MAX_RATE_HZ)
    return tuple(
        MessageRate(name=name, msg_id=_MESSAGE_IDS[name], rate_hz=hz)
        for name, hz in sorted(merged.items(), key=lambda kv: _MESSAGE_IDS[kv[0]])
        if hz > 0
    )


def _signing(r: _Reader, raw: Any, base: Path) -> SigningConfig:
    if raw is _MISSING:
        return SigningConfig()
    t = r.table(raw, "signing", ("key_file", "accept_unsigned", "sign_outgoing"))
    key_file = r.path(t, "signing", "key_file", base)
    key = r.wrap("signing.key_file", lambda: load_key_file(key_file))
    return SigningConfig(
        key_file=key_file,
        key=key,
        accept_unsigned=r.boolean(t, "signing", "accept_unsigned", False),
        sign_outgoing=r.boolean(t, "signing", "sign_outgoing", True),
    )


def _check_dir_writable(r: _Reader, key: str, path: Path) -> None:
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe == path and not path.is_dir():
        raise r.error(key, f"{path} exists and is not a directory")
    if probe.is_dir() and not os.access(probe, os.W_OK | os.X_OK):
        what = "is" if probe == path else f"would be created in {probe}, which is"
        raise r.error(key, f"{path} {what} not writable")
    # os.access says yes to root everywhere; only trying tells (e.g. /proc, a read-only mount).
    # The probe leaves nothing behind.
    try:
        if probe == path:
            with tempfile.TemporaryFile(dir=path):
                pass
        else:
            first = path
            while first.parent != probe:
                first = first.parent
            first.mkdir()
            first.rmdir()
    except OSError as exc:
        raise r.error(key, f"{path} is not writable ({exc.strerror or exc})") from None


def _daemon(r: _Reader, raw: Any, base: Path) -> DaemonSettings:
    t = {} if raw is _MISSING else r.table(
        raw, "daemon", ("auto_start", "start_timeout_s", "verify_after_upload", "log_dir",
                        "status_file", "log_max_mb", "log_max_minutes"))
    log_dir = r.path(t, "daemon", "log_dir", base, Path(os.path.normpath(base / "logs")))
    _check_dir_writable(r, "daemon.log_dir", log_dir)
    status = r.path(t, "daemon", "status_file", base, None)
    if status is not None and status.is_dir():
        raise r.error("daemon.status_file", f"{status} is a directory, expected a file name")
    return DaemonSettings(
        auto_start=r.boolean(t, "daemon", "auto_start", False),
        start_timeout_s=r.number(t, "daemon", "start_timeout_s", 120.0, low=1.0),
        verify_after_upload=r.boolean(t, "daemon", "verify_after_upload", True),
        log_dir=log_dir,
        status_file=status,
        log_max_mb=r.number(t, "daemon", "log_max_mb", None, low=0.01),
        log_max_minutes=r.number(t, "daemon", "log_max_minutes", None, low=0.1),
    )


# ================================================================================= entry points


def load_config(path: str | os.PathLike[str]) -> DaemonConfig:
    """Read and validate a daemon config file.

    Cheap (a few milliseconds, no I/O besides reading the file, its tasks file and the key
    file), so it may also be called again on SIGHUP to validate an edited file before using it.

    Raises
    ------
    ConfigError
        The first problem found, naming the file, the key path and what was expected.
    """
    r = _Reader(Path(path), os.fspath(path))
    file = r.file
    doc = r.table(_read_toml(r), "", _TOP_KEYS)
    base = file.parent
    get = doc.get
    system_id, component_id = _mavlink(r, get("mavlink", {}))
    signing = _signing(r, get("signing", _MISSING), base)
    links = _links(r, get("links", _MISSING), signing.default_mode, signing.key is not None)
    fleet = _fleet(r, get("fleet", _MISSING), system_id)
    frame = _frame(r, get("frame", _MISSING))
    tasks, tasks_path = _tasks_of_document(r, doc, frame)
    return DaemonConfig(
        path=file,
        system_id=system_id,
        component_id=component_id,
        links=links,
        fleet=fleet,
        tasks=tasks,
        tasks_path=tasks_path,
        frame=frame,
        policy=_policy(r, get("policy", _MISSING)),
        cost=_cost(r, get("cost", _MISSING), fleet),
        mission=_mission(r, get("mission", _MISSING)),
        replan=_replan(r, get("replan", _MISSING)),
        telemetry=_telemetry(r, get("telemetry", _MISSING)),
        signing=signing,
        daemon=_daemon(r, get("daemon", _MISSING), base),
    )


def _tasks_of_document(r: _Reader, doc: Mapping[str, Any],
                       frame: FrameConfig | None) -> tuple[tuple[TaskConfig, ...], Path]:
    if "tasks_file" not in doc:
        return _tasks(r, doc.get("tasks", _MISSING), "tasks", frame), r.file
    if "tasks" in doc:
        raise r.error("tasks", "give tasks_file or [[tasks]], not both")
    tasks_path = r.path(doc, "", "tasks_file", r.file.parent)
    name = doc["tasks_file"]
    shown = name if Path(name).is_absolute() else os.path.join(os.path.dirname(r.name), name)
    tr = _Reader(tasks_path, os.path.normpath(shown))
    tdoc = tr.table(_read_toml(tr), "", ("tasks",))
    return _tasks(tr, tdoc.get("tasks", _MISSING), "tasks", frame), tr.file


def load_tasks(path: str | os.PathLike[str],
               frame: FrameConfig | None = None) -> tuple[TaskConfig, ...]:
    """Read only the tasks: from a tasks file (``[[tasks]]`` and nothing else), or from a full
    daemon config (following its ``tasks_file``). With ``frame`` (a given home), tasks too far
    from it are refused, as at load.

    Raises
    ------
    ConfigError
    """
    r = _Reader(Path(path), os.fspath(path))
    doc = r.table(_read_toml(r), "", _TOP_KEYS)
    return _tasks_of_document(r, doc, frame)[0]


def reload_tasks(config: DaemonConfig) -> tuple[tuple[TaskConfig, ...], TaskDiff]:
    """The tasks as the files say now, and how they differ from ``config.tasks`` (SIGHUP).

    On error the caller keeps its current tasks: nothing here has side effects.
    """
    if config.tasks_path == config.path:
        tasks = load_tasks(config.path, config.frame)
    else:  # a tasks file: only [[tasks]] in it, as at load
        r = _Reader(config.tasks_path)
        doc = r.table(_read_toml(r), "", ("tasks",))
        tasks = _tasks(r, doc.get("tasks", _MISSING), "tasks", config.frame)
    return tasks, diff_tasks(config.tasks, tasks)
