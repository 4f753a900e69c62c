"""The daemon's configuration file: TOML parsed straight into the typed settings.

What this is for: :func:`load_config` reads a ``config/daemon-*.toml`` and returns a
:class:`LoadedConfig`: the runner's :class:`~gcs_alloc.daemon.settings.DaemonSettings` (built from
each unit's own types, so every default is theirs) and the few facts about the file the CLI needs
beside them (its path, the tasks file, the links' signing, the fleet mode, the frame). A task
reload (SIGHUP) re-reads only the tasks (:func:`reload_tasks`) and :func:`diff_tasks` says what
changed.

How: :data:`SCHEMA` lists the file's tables and, for every key, the field of the type it fills.
Each value is converted to that field's type by msgspec (``msgspec.convert``, strict: no string
for a number, no number for a boolean); the types' own ``__post_init__`` checks do the ranges;
what spans keys (a link needs a key file, a task far from home, our id among the vehicles') is a
second pass here. Every mistake is a :class:`~gcs_alloc.errors.ConfigError` naming the file, the
key path as written (``tasks[2].lat_deg``) and what was expected. Unknown keys are errors, with a
suggestion when one is close: a typo must not silently fall back to a default. The reference
(``docs/reference-configuration.md``) and ``config/daemon-example.toml`` are generated from
:data:`SCHEMA` and the fields' docstrings by ``scripts/gen_config_reference.py``.

Relative paths (key file, log directory, status file, tasks file) are relative to the directory
of the file that names them, so a config means the same wherever the daemon is started from.

What it must not do: open sockets, start anything, create directories or files, or show the
signing key (it is read here so that a bad key file fails at load, and kept in a
:class:`~gcs_alloc.links.signing.SigningKey`, which never shows its bytes).
"""

from __future__ import annotations

import difflib
import functools
import math
import os
import re
import tempfile
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, Final

import msgspec
import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.alloc.allocators import ALLOCATORS
from gcs_alloc.alloc.confidence import ConfidenceParams
from gcs_alloc.alloc.expected import SAMPLINGS
from gcs_alloc.alloc.policies import POLICIES, PolicyConfig
from gcs_alloc.alloc.sigma import SigmaParams
from gcs_alloc.daemon.settings import (
    DaemonSettings,
    Fence,
    FencePolicy,
    GeoTask,
    LiveSettings,
    RallyPoint,
)
from gcs_alloc.energy import EnergyPrior
from gcs_alloc.errors import ConfigError, GcsAllocError, InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links.endpoints import Endpoint, parse_connection_string
from gcs_alloc.links.signing import LinkSigning, SigningKey, SigningMode, load_key_file
from gcs_alloc.mission.client import MissionProtocolConfig
from gcs_alloc.mission.command import CommandConfig
from gcs_alloc.mission.planner import EndAction, MissionTemplate
from gcs_alloc.mission.release import ModeChangeConfig, ReleaseAction
from gcs_alloc.mission.start import StartConfig
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import (
    AdaptiveRatePolicy,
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
from gcs_alloc.supervisor.routing import RoutePolicy
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig
from gcs_alloc.vehicle_types import VehicleType

__all__ = [
    "COST_TYPES",
    "SCHEMA",
    "FleetConfig",
    "FleetMode",
    "FrameConfig",
    "FrameOrigin",
    "Key",
    "LinkConfig",
    "LoadedConfig",
    "SigningConfig",
    "Table",
    "TaskChange",
    "TaskDiff",
    "TaskFile",
    "TaskReload",
    "default_of",
    "diff_tasks",
    "load_config",
    "load_tasks",
    "read_task_file",
    "reload_tasks",
]

COST_TYPES: Final = ("distance", "travel_time")
_MESSAGE_IDS: Final[Mapping[str, int]] = {
    cls.msgname: msg_id for msg_id, cls in mavlink2.mavlink_map.items()
}
_NEVER_REQUEST: Final = frozenset({"SETUP_SIGNING"})
_SERIAL_HINT: Final = re.compile(r"^(serial:|/dev/|com\d+)", re.IGNORECASE)
#: How a file sets an optional value (a field that may be None) to None: TOML has no null.
NONE: Final = "none"


def _field_default(cls: type[Any], name: str) -> Any:
    f = cls.__dataclass_fields__[name]
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    raise KeyError(f"{cls.__name__}.{name} has no default")


# ================================================================== what the file says beside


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
class FleetConfig:
    """The ``[fleet]`` table: the systems that may take part (the settings' ``fleet``)."""

    mode: FleetMode = FleetMode.ALLOWLIST
    """Who takes part: "allowlist" only system_ids (packets from any other system are dropped
    and counted on every link), "discovery" any system that sends an autopilot HEARTBEAT."""
    system_ids: tuple[int, ...] = ()
    """The vehicles' MAVLink system ids (1..255), with mode = "allowlist"."""

    def __post_init__(self) -> None:
        if self.mode is FleetMode.DISCOVERY:
            if self.system_ids:
                raise InputError('FleetConfig.system_ids: not allowed with mode = '
                                    '"discovery" (use mode = "allowlist")')
            return
        if not self.system_ids:
            raise InputError('FleetConfig.system_ids: required with mode = "allowlist" (a '
                                'non-empty array of system ids), or set mode = "discovery"')
        seen: set[int] = set()
        for k, sysid in enumerate(self.system_ids):
            if not 1 <= sysid <= 255:
                raise InputError(f"FleetConfig.system_ids[{k}]: expected an integer in "
                                    f"[1, 255], got {sysid}")
            if sysid in seen:
                raise InputError(f"FleetConfig.system_ids[{k}]: {sysid} is listed twice")
            seen.add(sysid)
        object.__setattr__(self, "system_ids", tuple(sorted(seen)))

    @property
    def allowed_system_ids(self) -> frozenset[int] | None:
        """The settings' ``fleet``: None in discovery mode."""
        return frozenset(self.system_ids) if self.mode is FleetMode.ALLOWLIST else None


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameConfig:
    """The ``[frame]`` table: the local ENU frame's origin (the settings' ``origin``)."""

    origin: FrameOrigin | None = None
    """Where the frame is: "home" at lat_deg/lon_deg/alt_msl_m, or "first-vehicle-home" where
    the first vehicle heard is (give no lat/lon/alt then); none: "home" when lat_deg is
    given."""
    lat_deg: float | None = None
    """Latitude of home, WGS84 degrees (origin = "home")."""
    lon_deg: float | None = None
    """Longitude of home, WGS84 degrees (origin = "home")."""
    alt_msl_m: float | None = None
    """Altitude of home above mean sea level, metres (origin = "home")."""
    max_task_distance_m: float = 50_000.0
    """With origin = "home", a task farther than this from it is refused (lat/lon swapped, a
    sign lost)."""

    def __post_init__(self) -> None:
        given = [n for n in ("lat_deg", "lon_deg", "alt_msl_m") if getattr(self, n) is not None]
        origin = self.origin
        if origin is None:
            origin = FrameOrigin.HOME if self.lat_deg is not None else FrameOrigin.FIRST_VEHICLE_HOME
            object.__setattr__(self, "origin", origin)
        if not self.max_task_distance_m > 0:
            raise InputError(f"FrameConfig.max_task_distance_m: expected > 0, got "
                                f"{self.max_task_distance_m:g}")
        if origin is FrameOrigin.FIRST_VEHICLE_HOME:
            if given:
                raise InputError(f'FrameConfig.{given[0]}: not allowed with origin = '
                                    '"first-vehicle-home"')
            return
        for name, low, high in (("lat_deg", -90.0, 90.0), ("lon_deg", -180.0, 180.0),
                                ("alt_msl_m", -500.0, 10_000.0)):
            value = getattr(self, name)
            if value is None:
                raise InputError(f'FrameConfig.{name}: required (a number) with origin = '
                                    '"home"')
            if not low <= value <= high:
                raise InputError(f"FrameConfig.{name}: expected a number in [{low:g}, "
                                    f"{high:g}], got {value:g}")
        self.local_frame()

    @property
    def origin_lla(self) -> tuple[float, float, float] | None:
        """The settings' ``origin``: (lat_deg, lon_deg, alt_msl_m), or None."""
        if self.origin is not FrameOrigin.HOME:
            return None
        assert self.lat_deg is not None and self.lon_deg is not None and self.alt_msl_m is not None
        return (self.lat_deg, self.lon_deg, self.alt_msl_m)

    def local_frame(self) -> LocalFrame | None:
        """The frame for a given home; None when it is the first vehicle's home."""
        lla = self.origin_lla
        return None if lla is None else LocalFrame(lat_deg=lla[0], lon_deg=lla[1], alt_m=lla[2])


@dataclass(frozen=True, slots=True, kw_only=True)
class SigningConfig:
    """The ``[signing]`` table: MAVLink 2 signing, off without it."""

    key_file: Path
    """The 32-byte key: 32 raw bytes or 64 hex digits (e.g. ``python3 -c "import secrets;
    print(secrets.token_hex(32))"``, or the SHA-256 of a passphrase as MAVProxy's ``signing setup
    PASSPHRASE`` makes it); chmod 600 it."""
    accept_unsigned: bool = False
    """false: links default to "require" (unsigned and badly signed packets dropped and
    counted); true: to "accept-unsigned", for a transition (unsigned packets pass, counted; badly
    signed ones are still dropped)."""
    sign_outgoing: bool = _field_default(LinkSigning, "sign_outgoing")
    """Sign what we send on the links that check signatures."""
    key: SigningKey | None = field(default=None, compare=False)
    """The key read from ``key_file`` (never shows its bytes)."""

    @property
    def default_mode(self) -> SigningMode:
        """The links' mode unless they say: REQUIRE, or ACCEPT_UNSIGNED with accept_unsigned."""
        return SigningMode.ACCEPT_UNSIGNED if self.accept_unsigned else SigningMode.REQUIRE


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkConfig:
    """One of ``links``: where, and how it signs (a plain string is ``connection`` alone)."""

    connection: str
    """udpin:HOST:PORT (bind, answer whoever sends: PX4 SITL, a router's UDP client endpoint;
    udp: is an alias), udpout:HOST:PORT (send there, listen on an ephemeral port) or
    tcp:HOST:PORT (connect, reconnecting by itself: ArduPilot SITL :5760). Serial ports are not
    supported: put mavlink-routerd or MAVProxy on the radio and use UDP."""
    signing: SigningMode | None = None
    """What this link does about signatures: "off", "require" or "accept-unsigned"; none: off
    without [signing], else [signing]'s (after loading: always set)."""
    link_id: int | None = None
    """Our MAVLink 2 signing link id on this link (0..255, unique among our links); none: the
    link's index in links (after loading: always set)."""
    endpoint: Endpoint = field(init=False, repr=False, compare=False)
    """The parsed ``connection``."""

    def __post_init__(self) -> None:
        text = self.connection.strip()
        if _SERIAL_HINT.match(text):
            raise InputError(f"LinkConfig.connection: {self.connection!r}: serial links are "
                                "not supported yet; put a router (mavlink-routerd, MAVProxy) on "
                                "the serial port and use udpin/udpout/tcp")
        try:
            endpoint = parse_connection_string(text)
        except InputError as exc:
            raise InputError(f"LinkConfig.connection: {exc}") from None
        object.__setattr__(self, "endpoint", endpoint)
        if self.link_id is not None and not 0 <= self.link_id <= 255:
            raise InputError(f"LinkConfig.link_id: expected an integer in [0, 255], got "
                                f"{self.link_id}")

    @property
    def signing_mode(self) -> SigningMode:
        return SigningMode.OFF if self.signing is None else self.signing


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskFile:
    """One of ``tasks_file``'s files, as read: what it gave, for ``check-config``."""

    path: Path
    name: str
    """As the config names it (relative to the config's folder)."""
    format: str
    """``toml``, or a format of :mod:`gcs_alloc.sources` (``plan``, ``geojson``, ...)."""
    tasks: tuple[GeoTask, ...]
    fences: tuple[Fence, ...] = ()
    rally: tuple[RallyPoint, ...] = ()
    skipped: tuple[str, ...] = ()
    """One line per item it deliberately did not make a task."""


@dataclass(frozen=True, slots=True, kw_only=True)
class LoadedConfig:
    """A loaded daemon config file: the runner's settings, and what the CLI needs beside them.

    Build it with :func:`load_config`. Nothing here has a default of its own: the file's values
    are in ``settings`` (or in the small file-only types ``links``, ``fleet``, ``frame``,
    ``signing``, whose defaults are theirs).
    """

    path: Path
    """The file it was loaded from (absolute)."""
    settings: DaemonSettings
    tasks_path: Path
    """Where :func:`reload_tasks` reads the tasks again (this file, or its first
    ``tasks_file``)."""
    links: tuple[LinkConfig, ...]
    fleet: FleetConfig
    frame: FrameConfig
    signing: SigningConfig | None = None
    task_files: tuple[TaskFile, ...] = ()
    """Each ``tasks_file`` as read (empty: the tasks are this file's ``[[tasks]]``)."""

    @property
    def tasks(self) -> tuple[GeoTask, ...]:
        return self.settings.tasks

    def with_tasks(self, tasks: Sequence[GeoTask]) -> LoadedConfig:
        """The same config with other tasks (after a reload)."""
        return replace(self, settings=replace(self.settings, tasks=tuple(tasks)))

    def with_reload(self, reload: TaskReload) -> LoadedConfig:
        """The same config with what a reload read (tasks, fences, rally points, files)."""
        return replace(self, task_files=reload.task_files or self.task_files,
                       settings=replace(self.settings, tasks=reload.tasks,
                                        fences=reload.fences, rally=reload.rally))


# ================================================================================ task reload


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskChange:
    """A task whose id stayed but whose contents changed (``fields``: which ones)."""

    old: GeoTask
    new: GeoTask
    fields: tuple[str, ...]

    @property
    def moved(self) -> bool:
        """Position or uncertainty changed (a name change alone does not need a replan)."""
        return any(f != "name" for f in self.fields)


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskDiff:
    """What changed between two task sets, by task id (each part in the new file's order)."""

    added: tuple[GeoTask, ...] = ()
    removed: tuple[GeoTask, ...] = ()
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


def diff_tasks(old: Sequence[GeoTask], new: Sequence[GeoTask]) -> TaskDiff:
    """Compare two task sets by id.

    Examples
    --------
    >>> a = GeoTask(id="T1", name="a", lat_deg=47.0, lon_deg=8.0, alt_rel_m=10.0)
    >>> b = GeoTask(id="T2", name="b", lat_deg=47.0, lon_deg=8.1, alt_rel_m=10.0)
    >>> moved = GeoTask(id="T1", name="a", lat_deg=47.001, lon_deg=8.0, alt_rel_m=10.0)
    >>> diff_tasks([a, b], [moved]).summary()
    '-T2 ~T1(lat_deg)'
    """
    old_by_id = {t.id: t for t in old}
    new_ids = {t.id for t in new}
    added: list[GeoTask] = []
    changed: list[TaskChange] = []
    unchanged: list[str] = []
    for task in new:
        before = old_by_id.get(task.id)
        if before is None:
            added.append(task)
        elif before == task:
            unchanged.append(task.id)
        else:
            differing = tuple(f.name for f in fields(GeoTask)
                              if getattr(before, f.name) != getattr(task, f.name))
            changed.append(TaskChange(old=before, new=task, fields=differing))
    removed = tuple(t for t in old if t.id not in new_ids)
    return TaskDiff(added=tuple(added), removed=removed, changed=tuple(changed),
                    unchanged=tuple(unchanged))


# ================================================================================== the schema

_UNSET: Final[Any] = object()


@dataclass(frozen=True, slots=True, kw_only=True)
class Key:
    """One key of the file: it fills field ``field`` of ``owner``, the type at ``node``.

    ``node`` is where that instance sits: ``settings`` (the :class:`DaemonSettings`),
    ``settings.engine.policy_config``, ...; or a file-only type: ``fleet``, ``frame``,
    ``signing``, ``links[]``, ``tasks[]``. The default, the type and the docstring are the
    field's; ``doc`` is for the few fields whose owner (a type of another unit) has none, or whose
    meaning in the file differs (units, forms).
    """

    name: str
    node: str
    owner: type[Any]
    field: str
    doc: str = ""
    hint: Any = None
    """The file's type when it is not the field's (a file unit, another form)."""
    scale: float | None = None
    """The field's value is the file's times this (``log_max_mb`` → bytes)."""
    choices: tuple[str, ...] = ()
    low: float | None = None
    low_open: bool = False
    """Bounds the owner does not check itself."""
    alias_of: str = ""
    """An older name, still read, of the key at this path (``start.auto``)."""
    default: Any = _UNSET
    """The file's default when the field has none (``log_dir``: ``logs`` next to the file)."""
    example: Any = _UNSET
    """Shown in the generated example (commented out, unless required or ``needed``)."""
    needed: bool = False
    """The example must set it to load (``fleet.system_ids`` with the default allowlist)."""

    @property
    def has_example(self) -> bool:
        return self.example is not _UNSET


@dataclass(frozen=True, slots=True, kw_only=True)
class Table:
    """One table of the file (``path`` "": the top level) and its keys, in the file's order."""

    path: str
    doc: str
    keys: tuple[Key, ...] = ()
    array: bool = False
    """An array of tables (``[[links]]``, ``[[tasks]]``)."""
    mapping: Key | None = None
    """A table of free names (message names, system ids), each value filling ``mapping``."""
    required: str = ""
    """Why the file must have it, when it must."""
    optional: bool = False
    """Its presence changes the meaning (``[signing]``): the example shows it commented out."""


def _keys(owner: type[Any], node: str, names: str = "", *, skip: str = "",
          opts: Mapping[str, Mapping[str, Any]] | None = None,
          **extra: Mapping[str, Any]) -> tuple[Key, ...]:
    """Keys for fields of ``owner`` (``names``: "key=field ...", default all but ``skip``);
    ``opts`` and ``extra``: a key's other attributes, by its name."""
    extra = {**(opts or {}), **extra}
    if names:
        pairs = [(n.partition("=")[0], n.partition("=")[2] or n) for n in names.split()]
    else:
        pairs = [(f.name, f.name) for f in fields(owner) if f.init and f.name not in skip.split()]
    return tuple(Key(name=k, node=node, owner=owner, field=f, **extra.get(k, {}))
                 for k, f in pairs)


_SIGMA_DOCS: Final[Mapping[str, Mapping[str, Any]]] = {
    "kind": {"doc": 'The sigma-point family: "julier" (uses kappa) or "merwe" (alpha, beta, '
                    "kappa)."},
    "alpha": {"doc": "Spread of the merwe family (> 0; unused by julier).", "low": 0.0,
              "low_open": True},
    "beta": {"doc": "Prior-knowledge weight of the merwe family (2 suits Gaussians; unused by "
                    "julier)."},
    "kappa": {"doc": f'Secondary scaling ("{NONE}": 3 - L, which puts the points sqrt(3) '
                     "standard deviations out on every axis whatever the dimension L)."},
}
_COMMAND_DOCS: Final[Mapping[str, Mapping[str, Any]]] = {
    "ack_timeout_s": {"doc": "Wait this long for a COMMAND_ACK before sending the command "
                             "again, s."},
    "max_resends": {"doc": "Send it again at most this many times, then give up."},
    "in_progress_timeout_s": {"doc": "After an IN_PROGRESS ACK, wait this long for the final "
                                     "one (renewed by each further IN_PROGRESS), s."},
}

#: The file, table by table, in the order of the reference and the example.
SCHEMA: Final[tuple[Table, ...]] = (
    Table(path="", doc="Top-level keys (in TOML they must come before the first [table] header).",
          keys=(Key(name="tasks_file", node="file", owner=LoadedConfig, field="tasks_path",
                    hint=Path, default=None,
                    doc="Read the tasks from this file, or each file of a list, instead of "
                        "this one's [[tasks]], so that an operator can edit them and send "
                        "SIGHUP without touching the rest. Each file by its extension: .toml "
                        "(only [[tasks]] in it), a QGroundControl .plan, .geojson/.json, "
                        ".kml/.kmz, a QGC WPL 110 .waypoints/.txt, .csv "
                        "(docs/guide-tasks.md); their fences are kept ([fences]). A task id "
                        "twice across files is refused. Give tasks_file or [[tasks]], not "
                        "both.",
                    example="tasks.toml"),)),
    Table(path="links", array=True, required="at least one connection string (e.g. links = "
          '["udpin:0.0.0.0:14550"])',
          doc="The MAVLink links, any number: an array of connection strings "
              '(links = ["udpin:0.0.0.0:14551", "tcp:127.0.0.1:5760"]) or of tables ([[links]]).',
          keys=_keys(LinkConfig, "links[]", skip="endpoint",
                     connection={"example": "udpin:0.0.0.0:14551"},
                     signing={"example": "require"}, link_id={"example": 0})),
    Table(path="mavlink", doc="Our own address on the MAVLink network.",
          keys=_keys(DaemonSettings, "settings",
                     "system_id=source_system component_id=source_component")),
    Table(path="fleet", doc="The systems that take part.", keys=_keys(FleetConfig, "fleet",
          system_ids={"example": [1, 2, 3], "needed": True}),
          required='mode = "allowlist" with system_ids = [...], or mode = "discovery"'),
    Table(path="fleet.vehicle_type", doc="What a vehicle is, where its HEARTBEAT does not say "
          "(MAV_TYPE GENERIC, MAVSDK's vehicle) or says wrong: system id = \"copter\", "
          "\"plane\", \"vtol\" or \"rover\" (with an allowlist, ids of fleet.system_ids). "
          "The type gives the mission's shape, the start and release modes, and the cost "
          "(docs/vehicle-types-firmware.md); a vehicle not here is what its MAV_TYPE says, "
          "a copter if that says nothing.",
          mapping=Key(name="SYSTEM_ID", node="settings", owner=DaemonSettings,
                      field="vehicle_types", example={"3": "plane"})),
    Table(path="frame", doc="The local East-North-Up frame the allocation works in.",
          keys=_keys(FrameConfig, "frame", origin={"example": "home"},
                     lat_deg={"example": 47.397742},
                     lon_deg={"example": 8.545594}, alt_msl_m={"example": 488.0})),
    Table(path="daemon", doc="The daemon process: its logs, status file and loop.", keys=(
        *_keys(DaemonSettings, "settings", "log_dir status_file=status_path",
               log_dir={"default": "logs",
                        "doc": "Where each run writes its MCAP log, never overwriting one (it "
                               "is created if missing, and must be writable)."},
               status_file={"example": "logs/status.json"}),
        Key(name="log_max_mb", node="settings", owner=DaemonSettings, field="log_max_bytes",
            hint=float | None, scale=2.0**20, low=0.01, example=256,
            doc="Start a new numbered log part (<run>-part002.mcap, ...) once the current one "
                "is this large, MiB (none: never)."),
        Key(name="log_max_minutes", node="settings", owner=DaemonSettings,
            field="log_max_age_s", hint=float | None, scale=60.0, low=0.1, example=360,
            doc="... or once it is this old, minutes (none: never)."),
        Key(name="log_keep_days", node="settings", owner=DaemonSettings, field="log_keep_s",
            hint=float | None, scale=86400.0, low=0.001, example=30,
            doc="Remove the log directory's MCAP logs older than this, days, oldest first, "
                "never the part being written (none: keep every log)."),
        Key(name="log_keep_gb", node="settings", owner=DaemonSettings, field="log_keep_bytes",
            hint=float | None, scale=2.0**30, low=0.001, example=20,
            doc="... and the oldest while they together exceed this, GiB (none: no limit)."),
        *_keys(DaemonSettings, "settings", "tick_s exit_when_done"),
        Key(name="auto_start", node="settings.start", owner=StartPolicy, field="auto",
            alias_of="start.auto"),
        Key(name="start_timeout_s", node="settings.start.exchange", owner=StartConfig,
            field="give_up_s", alias_of="start.give_up_s"),
        Key(name="verify_after_upload", node="settings.uploads", owner=UploadPolicy,
            field="verify", alias_of="uploads.verify"),
    )),
    Table(path="policy", doc="The allocation: the core's policy and its parameters.", keys=(
        Key(name="name", node="settings.engine", owner=EngineConfig, field="policy",
            choices=POLICIES,
            doc='"mean" (the paper\'s Gamma_0, ignores uncertainty), "paper" (the paper\'s '
                'framework and interpretation policy), "expected" (minimum expected total '
                'cost), "monte-carlo" (a seeded reference).'),
        *_keys(PolicyConfig, "settings.engine.policy_config", "allocator samples seed",
               allocator={"choices": tuple(ALLOCATORS),
                          "doc": 'f_TA, the assignment solver: "hungarian" (optimal) or '
                                 '"greedy".'},
               samples={"low": 1.0, "doc": "Samples of the true positions, for monte-carlo."},
               seed={"low": 0.0, "doc": "Seed of monte-carlo's random generator."}),
        *_keys(PolicyConfig, "settings.engine.policy_config", "framework", framework={
            "doc": 'Also run the paper\'s framework for every decision, for its Gamma_s (the '
                   "sigma-point weight share of each pair, logged as weight_share: not a "
                   'probability); the "paper" policy always runs it, as it decides from it. It '
                   "costs more than the rest of a decision (0.69 s at 1000 vehicles)."}),
    )),
    Table(path="policy.confidence", doc="The calibrated probabilities every decision carries "
          "and the operator sees: P(optimal pair), that the best assignment had the true "
          "positions been known would give a vehicle its planned task; P(cost over), that its "
          "true cost exceeds its threshold; P(plan optimal), every pair at once. Each is the "
          "frequency over seeded draws of the true positions (standard error at most "
          "0.5/sqrt(samples - 1)).",
          keys=_keys(ConfidenceParams, "settings.engine.policy_config.confidence", opts={
              "samples": {"low": 0.0,
                          "doc": "Draws of the true positions, each solved exactly for its best "
                                 "assignment (128: standard error <= 0.044, measured rms error "
                                 "0.025 for P(optimal pair)); 0 turns the probabilities off (the "
                                 "operator then sees \"-\")."},
              "seed": {"low": 0.0,
                       "doc": "Seed of the draws: the same problem and seed give the same "
                              "probabilities bit for bit (replay re-derives them)."},
              "sampling": {"choices": SAMPLINGS,
                           "doc": 'How the draws are made: "latin-hypercube" (each coordinate of '
                                  "each vehicle takes one draw from each of samples equally "
                                  "likely strata: as accurate at 128 draws as 256 independent "
                                  'ones) or "independent" normals (what logs before it used).'},
              "cost_margin": {"low": 0.0,
                              "doc": "A vehicle's cost is \"over\" when its true cost exceeds "
                                     "(1 + cost_margin) times its expected cost (0.2: 20% "
                                     "more): the event of P(cost over)."},
          })),
    Table(path="policy.sigma", doc="Sigma points of the paper's framework (Gamma_s, Sigma_s: "
          'the "paper" policy, or any policy with framework = true).',
          keys=_keys(SigmaParams, "settings.engine.policy_config.sigma", opts=_SIGMA_DOCS)),
    Table(path="policy.pair_sigma", doc='Sigma points of each pair\'s expected cost, for '
          '"expected".',
          keys=_keys(SigmaParams, "settings.engine.policy_config.pair_sigma", opts=_SIGMA_DOCS)),
    Table(path="cost", doc="What a vehicle pays to reach a task.", keys=(
        Key(name="type", node="settings.engine", owner=EngineConfig, field="cost",
            choices=COST_TYPES,
            doc='"distance" (metres) or "travel_time" (seconds at each vehicle\'s cruise '
                "speed: every vehicle needs one, from [cost.cruise_speed_m_s] or "
                "default_speed_m_s)."),
        *_keys(EngineConfig, "settings.engine", "default_speed_m_s horizontal turn_radius_m",
               default_speed_m_s={"low": 0.0, "low_open": True, "example": 5.0,
                                  "doc": "The cruise speed of a vehicle not in "
                                         "[cost.cruise_speed_m_s], m/s (travel_time)."},
               turn_radius_m={"low": 0.0,
                              "doc": "The radius a fixed-wing (a plane, or a VTOL in forward "
                                     "flight) turns on, m: its cost (distance or time) is the "
                                     "shortest path it can fly from the way it is heading "
                                     "(docs/method-fixed-wing.md), not the straight line; 0: "
                                     "straight lines. About v^2 / (g tan(bank)): 49 m at 22 m/s "
                                     "and 45 degrees (ArduPlane ROLL_LIMIT_DEG, PX4 FW_R_LIM)."}),
    )),
    Table(path="cost.cruise_speed_m_s", doc="Cruise speed per vehicle: system id = m/s (with an "
          'allowlist, ids of fleet.system_ids).',
          mapping=Key(name="SYSTEM_ID", node="settings", owner=DaemonSettings,
                      field="vehicle_speeds_m_s", example={"1": 8.0, "2": 6.0})),
    Table(path="replan", doc="When to decide again, and the hysteresis that keeps missions "
          "from flapping.", keys=_keys(
              EngineConfig, "settings.engine",
              "period_s=replan_period_s min_interval_s min_improvement min_dwell_s switch_cost",
              period_s={"doc": "Decide again this often, s (and on events: a vehicle joins or "
                               "leaves, a task is done, the tasks are reloaded)."},
              min_interval_s={"doc": "... but never sooner than this after the last decision, "
                                     "s: the events of that time are decided together (a large "
                                     "fleet's come several a second); 0: each at once."},
              min_improvement={"doc": "A vehicle's mission changes only if the new plan is "
                                      "cheaper by more than this fraction (0.05 = 5%) ..."},
              min_dwell_s={"doc": "... and not within this long of its last change, s."},
              switch_cost={"doc": "... counting, against a plan that turns a flying vehicle "
                                  "round, the metres it flew toward its task since its "
                                  "mission started (off: as before issue 23)."})),
    Table(path="routes", doc="Routes: each vehicle flies an ordered route of tasks, all planned "
          "at once (one mission per vehicle holds its whole route; each task is done when the "
          "vehicle reaches it), instead of one task at a time.",
          keys=_keys(RoutePolicy, "settings.engine.routes",
                     objective={"choices": ("total", "makespan")})),
    Table(path="mission", doc="Every mission: (home at seq 0 for ArduPilot,) takeoff, each "
          "task's waypoint (one, or a route's), then the end action.",
          keys=_keys(MissionTemplate, "settings.template")),
    Table(path="mission_protocol", doc="Timeouts and retries of mission uploads and downloads "
          "(defaults from the MAVLink spec).",
          keys=_keys(MissionProtocolConfig, "settings.mission_protocol")),
    Table(path="uploads", doc="How a vehicle is given the mission of its task.",
          keys=_keys(UploadPolicy, "settings.uploads")),
    Table(path="start", doc="Whether, and with what patience, a vehicle is made to fly the "
          "mission it was given.", keys=(
              *_keys(StartPolicy, "settings.start", "auto"),
              *_keys(StartConfig, "settings.start.exchange", skip="command", give_up_s={
                  "doc": "The whole start may take this long, the wait for the vehicle to be "
                         "armable included (ArduCopter needs ~30 s after boot, PX4 ~35 s), s."},
                  retry_s={"doc": "After a transient refusal (not armable yet, no answer), "
                                  "start the sequence again this much later, s."},
                  confirm_s={"doc": "After the last command is accepted, a HEARTBEAT must show "
                                    "the vehicle armed in the mission's mode within this "
                                    "long, s (else it counts as transient)."},
                  status_wait_s={"doc": "Wait at most this long for a SYS_STATUS (the first, "
                                        "or one saying the vehicle can arm) before going on, s."},
                  recheck_s={"doc": "A step that needs the vehicle armable waits for a "
                                    "SYS_STATUS at least this long after the previous step "
                                    "(ArduPilot re-runs its pre-arm checks once a second), s."}),
          )),
    Table(path="start.command", doc="Patience of each command of a start (arm, mode, "
          "MISSION_START).",
          keys=_keys(CommandConfig, "settings.start.exchange.command", opts=_COMMAND_DOCS)),
    Table(path="release", doc="A vehicle that loses a task it may be flying: what it does, "
          "and when another vehicle may be sent there (never while the first may still be "
          "flying it).", keys=(
              *_keys(ReleasePolicy, "settings.release", "action settle_s silent_s keep_s"),
              *_keys(ModeChangeConfig, "settings.release.change", skip="command", confirm_s={
                  "doc": "After the mode command is accepted, a HEARTBEAT must show the vehicle "
                         "out of its mission's mode within this long, s (else it is sent "
                         "again)."},
                  retry_s={"doc": "After a refusal that may pass, or no confirmation, send the "
                                  "mode command again this much later, s."},
                  give_up_s={"doc": "A release not confirmed this long after it began has "
                                    "failed: the vehicle keeps its task and the plan is made "
                                    "around it, s."}),
          )),
    Table(path="release.command", doc="Patience of each mode command of a release.",
          keys=_keys(CommandConfig, "settings.release.change.command", opts=_COMMAND_DOCS)),
    Table(path="release.vehicle_action", doc="The release action per vehicle: system id = "
          '"hold", "rtl" or "land" (with an allowlist, ids of fleet.system_ids).',
          mapping=Key(name="SYSTEM_ID", node="settings.release", owner=ReleasePolicy,
                      field="vehicle_actions", example={"2": "rtl"})),
    Table(path="energy", doc="Batteries: a vehicle is given only a task it can fly to and come "
          "home from with its reserve (probability at least 1 - epsilon), by its consumption "
          "learned from its own telemetry; a flying vehicle that can do no task is sent home.",
          keys=_keys(EnergyPolicy, "settings.energy", skip="prior vehicle_priors")),
    Table(path="commit", doc="Commit now or wait: while a vehicle's estimator converges (its "
          "covariance forecast to shrink: a receiver after a cold start, an estimator recovering "
          "from a GPS outage or a reset), the "
          "vehicles whose tasks depend on where it is wait while the regret the coming fix "
          "removes is worth more than their time; the others are committed at once.",
          keys=_keys(CommitPolicy, "settings.commit")),
    Table(path="energy.prior", doc="What flying costs a vehicle before its own telemetry says, in "
          "% of its battery's capacity (each vehicle's model starts here and learns).",
          keys=_keys(EnergyPrior, "settings.energy.prior")),
    Table(path="energy.vehicle", doc="Per vehicle, system id = a table of [energy.prior]'s keys: "
          "its own prior and reserve (another battery, another airframe); what it leaves out is "
          "the fleet's [energy.prior]. With an allowlist, ids of fleet.system_ids.",
          mapping=Key(name="SYSTEM_ID", node="settings.energy", owner=EnergyPolicy,
                      field="vehicle_priors",
                      example={"2": {"per_s_pct": 0.25, "reserve_pct": 30.0}})),
    Table(path="holds", doc="When a vehicle is held out of the allocation because someone else "
          "is in charge of it.", keys=_keys(HoldPolicy, "settings.holds")),
    Table(path="startup", doc="The first decision, and what is read before it.",
          keys=_keys(StartupPolicy, "settings.startup")),
    Table(path="telemetry", doc="Ingest: what each vehicle is asked for, how its covariance is "
          "sourced, absurd fixes, and propagation to decision time.", keys=(
              *_keys(PropagationConfig, "settings.propagation", "staleness_timeout_s"),
              *_keys(RegistryConfig, "settings.registry"),
              *_keys(PropagationConfig, "settings.propagation", skip="staleness_timeout_s"),
              *_keys(StreamPolicy, "settings.streams", "data_stream_rate_hz rerequest_s"),
          )),
    Table(path="telemetry.message_rates_hz", doc="MAV_CMD_SET_MESSAGE_INTERVAL per message, "
          "asked of every vehicle (again after a reconnect or reboot), Hz. These are the "
          "defaults: an entry overrides one, 0 drops it, and any message of the ardupilotmega "
          "dialect may be added.",
          mapping=Key(name="MESSAGE_NAME", node="settings.streams", owner=StreamPolicy,
                      field="message_rates_hz")),
    Table(path="telemetry.interval_command", doc="Patience of each SET_MESSAGE_INTERVAL.",
          keys=_keys(CommandConfig, "settings.streams.interval_command", opts=_COMMAND_DOCS)),
    Table(path="telemetry.adaptive", doc="Telemetry that follows the decision: after each "
          "decision, the position (GLOBAL_POSITION_INT) and covariance carriers (GLOBAL_POSITION_"
          "INT_COV, ODOMETRY, GPS_RAW_INT, ESTIMATOR_STATUS: those of [telemetry.message_rates_hz]) "
          "of a vehicle whose own uncertainty drives the expected regret are asked at the high "
          "rates, those of a settled one at the low rates, with hysteresis; a vehicle flying its "
          "mission keeps its position at least at cruise speed / (2 x acceptance radius). Other "
          "messages keep their rates (docs/guide-daemon.md#telemetry-that-follows-the-decision).",
          keys=_keys(AdaptiveRatePolicy, "settings.streams.adaptive")),
    Table(path="operator", doc="What the operator's side sees, and how often.",
          keys=_keys(OperatorPolicy, "settings.operator")),
    Table(path="fences", doc="How the fences the task files give (a .plan's geoFence, GeoJSON "
          "and KML polygons) are kept.", keys=_keys(FencePolicy, "settings.fence_policy")),
    Table(path="live", doc="The live view: Foxglove connects to ws://BIND:PORT and sees the "
          "fleet, the plan and the daemon's events as the log gets them (docs/foxglove.md).",
          keys=_keys(LiveSettings, "settings.live")),
    Table(path="signing", optional=True, doc="MAVLink 2 signing (off without this table): links "
          'default to "require", or to "accept-unsigned" with accept_unsigned. Replayed packets '
          "(timestamp not increasing per link id, system id and component id) are always "
          "dropped.", keys=_keys(SigningConfig, "signing", "key_file accept_unsigned "
                                 "sign_outgoing", key_file={"example": "fleet.key"})),
    Table(path="tasks", array=True, doc="The tasks, reloaded on SIGHUP (here, or in tasks_file).",
          keys=_keys(GeoTask, "tasks[]", id={"example": "T1"}, name={"example": "north-east"},
                     lat_deg={"example": 47.3978},
                     lon_deg={"example": 8.5457}, alt_rel_m={"example": 15.0},
                     sigma_m={"hint": float | tuple[float, ...] | None, "example": 3.0,
                              "doc": "1-sigma position uncertainty, metres: a number (East and "
                                     "North alike, up exact) or [east, north(, up)]; read into "
                                     "cov_enu_m2. Give sigma_m or cov_enu_m2, not both."},
                     cov_enu_m2={"hint": tuple[tuple[float, ...], ...] | None,
                                 "example": [[4.0, 1.0], [1.0, 9.0]]})),
)

_TABLES: Final = {t.path: t for t in SCHEMA}
_TOP_KEYS: Final = tuple(dict.fromkeys(
    [k.name for k in _TABLES[""].keys] + [t.path.split(".")[0] for t in SCHEMA if t.path]))
_KEYS: Final = {(t.path + "." + k.name).lstrip("."): k for t in SCHEMA for k in t.keys}
#: (node, field) → the key path that fills it (not an alias).
_PRIMARY: Final = {(k.node, k.field): (t.path + "." + k.name).lstrip(".")
                   for t in SCHEMA for k in t.keys if not k.alias_of}


def _children(path: str) -> list[str]:
    """The names of the sub-tables of table ``path``."""
    depth = path.count(".") + 1 if path else 0
    return [t.path.split(".")[depth] for t in SCHEMA
            if t.path.startswith(path + "." if path else "") and t.path.count(".") == depth
            and t.path]


_HINTS: Final[dict[type[Any], dict[str, Any]]] = {}


def _hints(cls: type[Any]) -> dict[str, Any]:
    """The resolved field types of a dataclass (its annotations are strings)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _node_type(node: str) -> type[Any]:
    """The type of the instance at a settings node (``settings.engine.policy_config``)."""
    cls: type[Any] = DaemonSettings
    for name in node.split(".")[1:]:
        cls = _hints(cls)[name]
    return cls


def default_of(key: Key) -> Any:
    """The default of ``key`` in the file's terms (MISSING: required), from its owner's field
    as it sits in the settings (``telemetry.interval_command.ack_timeout_s`` is 0.5: that is
    StreamPolicy's default command, not CommandConfig's)."""
    if key.default is not _UNSET:
        return key.default
    if key.node.startswith("settings."):
        value: Any = _field_default(DaemonSettings, key.node.split(".")[1])
        for name in key.node.split(".")[2:]:
            value = getattr(value, name)
        value = getattr(value, key.field)
    else:
        f = key.owner.__dataclass_fields__[key.field]
        if f.default is MISSING and f.default_factory is MISSING:
            return MISSING
        value = _field_default(key.owner, key.field)
    if key.scale is not None and value is not None:
        value = value / key.scale
    return value


# ================================================================================= the reader


@dataclass(frozen=True, slots=True)
class _Source:
    """A file being read, and how errors name it (as the user wrote it)."""

    file: Path
    name: str

    @classmethod
    def of(cls, path: str | os.PathLike[str], name: str | None = None) -> _Source:
        return cls(Path(path).absolute(), os.fspath(path) if name is None else name)

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.name, key, problem)

    def path(self, value: str) -> Path:
        p = Path(os.path.expanduser(value))
        return Path(os.path.normpath(p if p.is_absolute() else self.file.parent / p))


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


def _table(src: _Source, raw: Any, key: str, allowed: Sequence[str]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise src.error(key or "file", f"expected a table, got {_kind(raw)}")
    for name in raw:
        if name not in allowed:
            raise src.error(_join(key, name), _unknown(name, allowed, nested=bool(key)))
    return raw


def _read_toml(src: _Source) -> dict[str, Any]:
    try:
        data = src.file.read_bytes()
    except FileNotFoundError:
        raise src.error("file", "no such file") from None
    except IsADirectoryError:
        raise src.error("file", "is a directory, expected a TOML file") from None
    except OSError as exc:
        raise src.error("file", f"cannot read ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise src.error("file", "not UTF-8 text (expected a TOML file)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        where, problem = "TOML syntax", str(exc)
        match = re.search(r"\(at line (\d+), column (\d+)\)", problem)
        if match:
            where = f"line {match.group(1)} column {match.group(2)}"
            problem = problem[: match.start()].strip()
        raise src.error(where, f"invalid TOML: {problem}") from None


# ------------------------------------------------------------------------- one value, typed

_NOUNS: Final = {"int": "an integer", "float": "a number", "bool": "true or false",
                 "str": "a string", "array": "an array", "object": "a table",
                 "null": f'"{NONE}"'}
_MSGSPEC_ERROR: Final = re.compile(
    r"^Expected `(?P<want>[^`]+)`(?: of length (?P<len>\d+))?, got `(?P<got>[^`]+)`.*?"
    r"(?: - at `\$(?P<at>[^`]*)`)?$")


def _optional(hint: Any) -> tuple[Any, bool]:
    """(the hint without None, whether None was allowed)."""
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) and type(None) in args:
        rest = tuple(a for a in args if a is not type(None))
        return (rest[0] if len(rest) == 1 else functools.reduce(lambda a, b: a | b, rest)), True
    return hint, False


def _walk_values(value: Any, at: str = "") -> Iterator[tuple[str, Any]]:
    yield at, value
    if isinstance(value, list):
        for i, v in enumerate(value):
            yield from _walk_values(v, f"{at}[{i}]")
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _walk_values(v, f"{at}.{k}")


def _at(value: Any, at: str) -> Any:
    for index in re.findall(r"\[(\d+)\]", at):
        value = value[int(index)]
    return value


def _enum_items(hint: Any) -> type[Enum] | None:
    """The enum of a ``tuple[SomeEnum, ...]`` hint, else None."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and len(args) == 2 and args[1] is Ellipsis \
            and isinstance(args[0], type) and issubclass(args[0], Enum):
        return args[0]
    return None


def _convert(src: _Source, path: str, raw: Any, key: Key) -> Any:
    """``raw`` (decoded TOML) as the key's type, or a ConfigError at ``path``."""
    hint = key.hint if key.hint is not None else _hints(key.owner)[key.field]
    base, optional = _optional(hint)
    if optional and raw == NONE:
        return None
    for at, v in _walk_values(raw):
        if isinstance(v, float) and not math.isfinite(v):
            raise src.error(path + at, f"expected a finite number, got {v!r}")
    if base is Path or base is str or key.choices:
        if not isinstance(raw, str):
            what = "a path (a string)" if base is Path else "a string"
            raise src.error(path, f"expected {what}, got {_kind(raw)}")
        if not raw.strip():
            raise src.error(path, "must not be empty")
        if key.choices and raw not in key.choices:
            raise src.error(path, f"expected one of {_quoted(key.choices)}, got {raw!r}")
        return src.path(raw) if base is Path else raw
    if isinstance(base, type) and issubclass(base, Enum):
        values = [e.value for e in base]
        if raw not in values:
            raise src.error(path, f"expected one of {_quoted(values)}, got {_kind(raw)}")
        return base(raw)
    item = _enum_items(base)
    if item is not None:  # a list of an enum's values (tasks' vehicle_types)
        if not isinstance(raw, list):
            raise src.error(path, f"expected an array of {_quoted([e.value for e in item])}, "
                                  f"got {_kind(raw)}")
        return tuple(_convert(src, f"{path}[{k}]", v, replace(key, hint=item))
                     for k, v in enumerate(raw))
    try:
        value = msgspec.convert(raw, base)
    except msgspec.ValidationError as exc:
        text = str(exc)
        m = _MSGSPEC_ERROR.match(text)
        if m is None:
            raise src.error(path, text[:1].lower() + text[1:]) from None
        at = m.group("at") or ""
        want = " or ".join(_NOUNS.get(w, w) for w in m.group("want").split(" | "))
        if optional and not at:
            want += f' or "{NONE}"'
        if m.group("len"):
            want = f"{want} of {m.group('len')}"
        raise src.error(path + at, f"expected {want}, got {_kind(_at(raw, at))}") from None
    if key.low is not None and (value <= key.low if key.low_open else value < key.low):
        raise src.error(path, f"expected {'>' if key.low_open else '>='} {key.low:g}, "
                              f"got {value:g}")
    if key.scale is not None:
        value = value * key.scale
        if _optional(_hints(key.owner)[key.field])[0] is int:
            value = round(value)
    return value


# -------------------------------------------------------------------- a table into its types

_TYPE_FIELD: Final = re.compile(
    r"^(?:(?P<type>[A-Z]\w*)[.: ])?(?P<field>[a-z_]\w*)(?P<sub>(?:\[[^\]]*\])*)"
    r"(?:=(?P<value>\S+))?:?\s+(?P<problem>.*)$", re.DOTALL)


class _Given:
    """Values read from the file, by node and field, and the key path each came from."""

    def __init__(self) -> None:
        self.values: dict[str, dict[str, Any]] = {}
        self.paths: dict[str, dict[str, str]] = {}

    def set(self, src: _Source, node: str, name: str, value: Any, path: str) -> None:
        before = self.paths.get(node, {}).get(name)
        if before is not None:
            raise src.error(path, f"also given as {before}: give one of them")
        self.put(node, name, value, path)

    def put(self, node: str, name: str, value: Any, path: str) -> None:
        """A value the loader derives (it may replace what the file said, at the same path)."""
        self.values.setdefault(node, {})[name] = value
        self.paths.setdefault(node, {}).setdefault(name, path)

    def path(self, node: str, name: str, fallback: str) -> str:
        return self.paths.get(node, {}).get(name) or _PRIMARY.get((node, name), fallback)


def _located(src: _Source, exc: Exception, cls: type[Any], node: str, given: _Given,
             fallback: str) -> ConfigError:
    """A type's refusal (``Type.field: problem``, ``field must be ...``) at the key path."""
    text = str(exc)
    m = _TYPE_FIELD.match(text)
    names = {f.name for f in fields(cls)}
    if m is None or m.group("field") not in names or m.group("type") not in (None, cls.__name__):
        return src.error(fallback, text.removeprefix(cls.__name__).lstrip(".: "))
    key = given.path(node, m.group("field"), fallback)
    sub = re.sub(r"\['([^']*)'\]", r".\1", m.group("sub") or "")
    problem, value = m.group("problem"), m.group("value")
    if value and problem.startswith(("is ", "not ")):
        problem = f"{value} {problem}"
    elif value and "got" not in problem:
        problem += f" (got {value})"
    return src.error(key + sub, problem)


def _build(src: _Source, cls: type[Any], node: str, given: _Given, fallback: str,
           default: Any = None, extra: Mapping[str, Any] | None = None) -> Any:
    kwargs = {**given.values.get(node, {}), **(extra or {})}
    try:
        return replace(default, **kwargs) if default is not None else cls(**kwargs)
    except (GcsAllocError, ValueError, TypeError) as exc:
        raise _located(src, exc, cls, node, given, fallback) from None


def _read_table(src: _Source, raw: Any, table: Table, path: str, given: _Given,
                node_of: Mapping[str, str] | None = None) -> None:
    """Check one table's keys and convert its values into ``given`` (``node_of``: the nodes of
    an array's item, ``links[]`` → ``links[2]``)."""
    keys = {k.name: k for k in table.keys}
    t = _table(src, raw, path, [*keys, *_children(table.path)])
    for name, value in t.items():
        key = keys.get(name)
        if key is None:
            continue  # a sub-table: read on its own
        node = (node_of or {}).get(key.node, key.node)
        given.set(src, node, key.field, _convert(src, _join(path, name), value, key),
                  _join(path, name))


def _required(src: _Source, cls: type[Any], node: str, given: _Given, path: str) -> None:
    have = given.values.get(node, {})
    for f in fields(cls):
        if f.init and f.default is MISSING and f.default_factory is MISSING \
                and f.name not in have:
            hint = _hints(cls)[f.name]
            noun = "a path" if hint is Path else _NOUNS.get(getattr(hint, "__name__", ""),
                                                              "a value")
            raise src.error(_join(path, f.name), f"required ({noun})")


# ================================================================================= sections


def _links(src: _Source, raw: Any, signing: SigningConfig | None) -> tuple[LinkConfig, ...]:
    table = _TABLES["links"]
    if raw is None:
        raise src.error("links", f"required: {table.required}")
    if not isinstance(raw, list) or not raw:
        raise src.error("links", "expected a non-empty array of connection strings or tables")
    out: list[LinkConfig] = []
    for k, item in enumerate(raw):
        path = _join("links", k)
        given = _Given()
        _read_table(src, {"connection": item} if isinstance(item, str) else item, table, path,
                    given, {"links[]": path})
        _required(src, LinkConfig, path, given, path)
        link = _build(src, LinkConfig, path, given, path)
        if link.signing is None:
            link = replace(link, signing=None if signing is None else signing.default_mode)
        elif link.signing is not SigningMode.OFF and signing is None:
            raise src.error(_join(path, "signing"),
                            f"{link.signing.value!r} needs a key: set signing.key_file")
        if link.link_id is None:
            link = replace(link, link_id=k)
        for j, other in enumerate(out):
            if other.endpoint == link.endpoint:
                raise src.error(_join(path, "connection"),
                                f"{link.connection!r} repeats links[{j}]")
            if other.link_id == link.link_id:
                raise src.error(_join(path, "link_id"),
                                f"{link.link_id} is also links[{j}]'s; each link needs its own "
                                "signing link id")
        out.append(link)
    return tuple(out)


def _tasks(src: _Source, raw: Any, frame: FrameConfig | None) -> tuple[GeoTask, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise src.error("tasks", "expected an array of tables ([[tasks]])")
    local = frame.local_frame() if frame is not None else None
    out: list[GeoTask] = []
    index_of: dict[str, int] = {}
    for k, item in enumerate(raw):
        path = _join("tasks", k)
        given = _Given()
        _read_table(src, item, _TABLES["tasks"], path, given, {"tasks[]": path})
        values = given.values.get(path, {})
        sigma = values.get("sigma_m")
        if sigma is not None:
            if values.get("cov_enu_m2") is not None:
                raise src.error(_join(path, "cov_enu_m2"), "give sigma_m or cov_enu_m2, not both")
            sig = (sigma, sigma) if isinstance(sigma, float) else sigma
            if len(sig) not in (2, 3):
                raise src.error(_join(path, "sigma_m"),
                                "expected a number or [east, north(, up)] 1-sigma metres")
            for i, s in enumerate(sig):
                if s < 0:
                    at = "" if isinstance(sigma, float) else f"[{i}]"
                    raise src.error(_join(path, "sigma_m") + at,
                                    f"expected a number >= 0 (1-sigma metres), got {s:g}")
            values["sigma_m"] = None  # the file's forms: a covariance, as the runner uses it
            values["cov_enu_m2"] = tuple(tuple(float(s * s) if i == j else 0.0
                                               for j in range(3))
                                         for i, s in enumerate([*sig, 0.0][:3]))
        _required(src, GeoTask, path, given, path)
        task: GeoTask = _build(src, GeoTask, path, given, path)
        if task.id in index_of:
            raise src.error(_join(path, "id"), f"{task.id!r} is also tasks[{index_of[task.id]}]'s id")
        index_of[task.id] = k
        _check_distance(src, path, task, frame, local)
        out.append(task)
    return tuple(out)


def _message_rates(src: _Source, raw: dict[str, Any], given: _Given) -> None:
    table = _TABLES["telemetry.message_rates_hz"]
    assert table.mapping is not None
    merged = dict(_field_default(StreamPolicy, "message_rates_hz"))
    for name, value in raw.items():
        path = _join(table.path, name)
        if name in _NEVER_REQUEST:
            raise src.error(path, "never requested (it carries a signing key)")
        if name not in _MESSAGE_IDS:
            close = difflib.get_close_matches(name, list(_MESSAGE_IDS), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise src.error(path, f"not a MAVLink message name{hint}")
        merged[name] = _convert(src, path, value, replace(table.mapping, hint=float))
    given.set(src, "settings.streams", "message_rates_hz",
              {name: hz for name, hz in merged.items() if hz > 0}, table.path)


def _free_table(src: _Source, doc: Mapping[str, Any], path: str) -> dict[str, Any] | None:
    """The table at ``path`` whose keys are free names (system ids), checked to be a table;
    None when the file has none."""
    raw = _lookup(doc, path)
    if raw is None:
        return None
    return _table(src, raw, path, list(raw) if isinstance(raw, dict) else ())


def _sysid_key(src: _Source, where: str, name: str, fleet: FleetConfig) -> int:
    """A per-vehicle table's key: a system id (of the allowlist, with one)."""
    if not re.fullmatch(r"\d{1,3}", name) or not 1 <= int(name) <= 255:
        raise src.error(where, "expected a system id in [1, 255] as the key")
    if fleet.mode is FleetMode.ALLOWLIST and int(name) not in fleet.system_ids:
        raise src.error(where, f"system id {name} is not in fleet.system_ids")
    return int(name)


def _per_vehicle(src: _Source, raw: dict[str, Any], fleet: FleetConfig, path: str,
                 key: Key) -> dict[int, Any]:
    """A table of system id = value (``[cost.cruise_speed_m_s]``, ``[release.vehicle_action]``):
    each key a system id (of the allowlist, with one), each value converted as ``key`` says."""
    out: dict[int, Any] = {}
    for name, value in raw.items():
        where = _join(path, name)
        out[_sysid_key(src, where, name, fleet)] = _convert(src, where, value, key)
    return out


def _vehicle_priors(src: _Source, raw: dict[str, Any], fleet: FleetConfig,
                    prior: EnergyPrior) -> dict[int, EnergyPrior]:
    """``[energy.vehicle]``: system id = a table of [energy.prior]'s keys, on top of ``prior``
    (the fleet's, as the file gave it)."""
    keys = {k.name: k for k in _TABLES["energy.prior"].keys}
    out: dict[int, EnergyPrior] = {}
    for name, value in raw.items():
        where = _join("energy.vehicle", name)
        sysid = _sysid_key(src, where, name, fleet)
        if not isinstance(value, dict):
            raise src.error(where, f"expected a table of [energy.prior]'s keys, got "
                            f"{_kind(value)}")
        given = {keys[k].field: _convert(src, _join(where, k), v, keys[k])
                 for k, v in _table(src, value, where, list(keys)).items()}
        try:
            out[sysid] = replace(prior, **given)
        except GcsAllocError as exc:
            raise src.error(where, str(exc)) from None
    return out


def _per_vehicle_table(src: _Source, doc: Mapping[str, Any], path: str, fleet: FleetConfig,
                       given: _Given, **key: Any) -> None:
    """A table of system id = value at ``path`` (``[cost.cruise_speed_m_s]``,
    ``[release.vehicle_action]``, ``[fleet.vehicle_type]``), if the file has one, into the
    field its mapping key names; ``key``: how each value is converted (its hint, bounds)."""
    raw = _free_table(src, doc, path)
    if raw is None:
        return
    mapping = _TABLES[path].mapping
    assert mapping is not None
    values = _per_vehicle(src, raw, fleet, path, replace(mapping, **key))
    given.set(src, mapping.node, mapping.field, values, path)


def _check_dir_writable(src: _Source, key: str, path: Path) -> None:
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe == path and not path.is_dir():
        raise src.error(key, f"{path} exists and is not a directory")
    if probe.is_dir() and not os.access(probe, os.W_OK | os.X_OK):
        what = "is" if probe == path else f"would be created in {probe}, which is"
        raise src.error(key, f"{path} {what} not writable")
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
        raise src.error(key, f"{path} is not writable ({exc.strerror or exc})") from None


def _lookup(doc: Mapping[str, Any], path: str) -> Any:
    value: Any = doc
    for name in path.split("."):
        if not isinstance(value, dict) or name not in value:
            return None
        value = value[name]
    return value


def _settings_node(src: _Source, node: str, given: _Given) -> Any:
    """The instance at ``node`` with what the file gave, on top of the default it sits on."""
    children = {n.split(".")[node.count(".") + 1] for n in given.values
                if n.startswith(node + ".")}
    built = {name: _settings_node(src, f"{node}.{name}", given) for name in sorted(children)}
    cls = _node_type(node)
    if node == "settings":
        return _build(src, cls, node, given, "file", extra=built)
    default: Any = _field_default(DaemonSettings, node.split(".")[1])
    for name in node.split(".")[2:]:
        default = getattr(default, name)
    table = next((t.path for t in SCHEMA for k in t.keys if k.node == node), node)
    return _build(src, cls, node, given, table, default=default, extra=built)


# ================================================================================ entry points


def load_config(path: str | os.PathLike[str]) -> LoadedConfig:
    """Read and validate a daemon config file.

    Cheap (a few milliseconds, no I/O besides reading the file, its tasks file and the key
    file), so it may also be called again on SIGHUP to validate an edited file before using it.

    Raises
    ------
    ConfigError
        The first problem found, naming the file, the key path and what was expected.
    """
    src = _Source.of(path)
    doc = _table(src, _read_toml(src), "", _TOP_KEYS)
    given = _Given()
    for table in SCHEMA:
        raw = _lookup(doc, table.path) if table.path else \
            {k: v for k, v in doc.items() if k != "tasks_file"}  # read with the tasks
        if raw is None or table.array:
            continue
        if table.mapping is None:
            _read_table(src, raw, table, table.path, given)
        elif table.path == "telemetry.message_rates_hz":
            _message_rates(src, _table(src, raw, table.path, list(raw) if isinstance(raw, dict)
                                       else ()), given)
    for table in SCHEMA:  # tables whose absence is a mistake
        if table.required and not table.array and table.path not in doc:
            raise src.error(table.path, f"required: {table.required}")

    fleet = _build(src, FleetConfig, "fleet", given, "fleet")
    frame = _build(src, FrameConfig, "frame", given, "frame")
    signing = None
    if "signing" in doc:
        _required(src, SigningConfig, "signing", given, "signing")
        signing = _build(src, SigningConfig, "signing", given, "signing")
        try:
            signing = replace(signing, key=load_key_file(signing.key_file))
        except GcsAllocError as exc:
            raise src.error(given.path("signing", "key_file", "signing"), str(exc)) from None
    links = _links(src, doc.get("links"), signing)
    _per_vehicle_table(src, doc, "cost.cruise_speed_m_s", fleet, given, hint=float, low=0.0,
                       low_open=True)
    _per_vehicle_table(src, doc, "release.vehicle_action", fleet, given, hint=ReleaseAction)
    _per_vehicle_table(src, doc, "fleet.vehicle_type", fleet, given, hint=VehicleType)
    tasks, tasks_path, task_files = _tasks_of_document(src, doc, frame)

    own = given.values.get("settings", {}).get("source_system",
                                               _field_default(DaemonSettings, "source_system"))
    for k, sysid in enumerate(doc.get("fleet", {}).get("system_ids", [])):
        if sysid == own:
            raise src.error(_join("fleet.system_ids", k), f"{sysid} is our own "
                            "mavlink.system_id: the daemon must not share a system id with a "
                            "vehicle")
    log_dir = given.values.get("settings", {}).get("log_dir") or src.path(
        default_of(_KEYS["daemon.log_dir"]))
    _check_dir_writable(src, "daemon.log_dir", log_dir)
    status = given.values.get("settings", {}).get("status_path")
    if status is not None and status.is_dir():
        raise src.error("daemon.status_file", f"{status} is a directory, expected a file name")
    radius = given.values.get("settings.template", {}).get("acceptance_radius_m")
    if radius is not None:  # the engine's "task done" radius is the mission's (> 0)
        given.put("settings.engine", "acceptance_radius_m", max(radius, 1e-3),
                  "mission.acceptance_radius_m")
    root = {"links": (tuple(link.connection for link in links), "links"),
            "tasks": (tasks, "tasks"), "log_dir": (log_dir, "daemon.log_dir"),
            "fleet": (fleet.allowed_system_ids, "fleet.system_ids"),
            "origin": (frame.origin_lla, "frame"),
            "link_signing": (_link_signing(links, signing), "signing"),
            "fences": (tuple(f for tf in task_files for f in tf.fences), "tasks_file"),
            "rally": (tuple(r for tf in task_files for r in tf.rally), "tasks_file")}
    for name, (value, key) in root.items():
        given.put("settings", name, value, key)
    settings: DaemonSettings = _settings_node(src, "settings", given)
    priors = _free_table(src, doc, "energy.vehicle")
    if priors is not None:
        energy = settings.energy
        settings = replace(settings, energy=replace(energy, vehicle_priors=_vehicle_priors(
            src, priors, fleet, energy.prior)))

    engine = settings.engine
    if engine.cost == "travel_time" and engine.default_speed_m_s is None:
        missing = [s for s in fleet.system_ids if s not in settings.vehicle_speeds_m_s]
        if fleet.mode is FleetMode.DISCOVERY or missing:
            who = ("discovered vehicles" if fleet.mode is FleetMode.DISCOVERY
                   else f"system id(s) {missing}")
            raise src.error("cost.default_speed_m_s",
                            f'required for type = "travel_time": {who} have no cruise_speed_m_s')
    if settings.template.end_action is EndAction.RALLY and not settings.rally:
        raise src.error("mission.end_action", '"rally" needs rally points: none of the tasks '
                        "files has any (a QGroundControl .plan's rallyPoints)")
    _check_adaptive_rates(src, settings)
    return LoadedConfig(path=src.file, settings=settings, tasks_path=tasks_path, links=links,
                        fleet=fleet, frame=frame, signing=signing, task_files=task_files)


def _check_adaptive_rates(src: _Source, settings: DaemonSettings) -> None:
    """The low rates of ``[telemetry.adaptive]`` must keep a settled vehicle in the allocation:
    two positions per staleness timeout, two covariances per freshness window (one may be
    lost)."""
    adaptive = settings.streams.adaptive
    if not adaptive.enabled:
        return
    stale_s = settings.propagation.staleness_timeout_s
    fresh_s = settings.registry.freshness_s
    if adaptive.low_hz * stale_s < 2.0:
        raise src.error("telemetry.adaptive.low_hz",
                        f"{adaptive.low_hz:g} Hz is a position every {1 / adaptive.low_hz:.3g} s; "
                        f"a vehicle is stale after telemetry.staleness_timeout_s = {stale_s:g} s: "
                        f"expected at least {2.0 / stale_s:.3g} Hz (two per timeout)")
    if adaptive.covariance_low_hz * fresh_s < 2.0:
        raise src.error("telemetry.adaptive.covariance_low_hz",
                        f"{adaptive.covariance_low_hz:g} Hz is a covariance every "
                        f"{1 / adaptive.covariance_low_hz:.3g} s; one counts only within "
                        f"telemetry.freshness_s = {fresh_s:g} s of its fix: expected at least "
                        f"{2.0 / fresh_s:.3g} Hz (two per window)")


def _link_signing(links: Sequence[LinkConfig],
                  signing: SigningConfig | None) -> dict[str, LinkSigning]:
    """Each link's signing as the link adapter takes it (OFF links too: their link id)."""
    out: dict[str, LinkSigning] = {}
    for link in links:
        assert link.link_id is not None
        if signing is None:
            out[link.connection] = LinkSigning(link_id=link.link_id)
            continue
        on = link.signing_mode is not SigningMode.OFF
        out[link.connection] = LinkSigning(mode=link.signing_mode, key=signing.key if on else None,
                                           sign_outgoing=signing.sign_outgoing,
                                           link_id=link.link_id)
    return out


def _tasks_of_document(src: _Source, doc: Mapping[str, Any], frame: FrameConfig | None
                       ) -> tuple[tuple[GeoTask, ...], Path, tuple[TaskFile, ...]]:
    if "tasks_file" not in doc:
        return _tasks(src, doc.get("tasks"), frame), src.file, ()
    if "tasks" in doc:
        raise src.error("tasks", "give tasks_file or [[tasks]], not both")
    raw = doc["tasks_file"]
    names = raw if isinstance(raw, list) else [raw]
    if not names:
        raise src.error("tasks_file", "an empty list: give at least one file")
    files: list[TaskFile] = []
    for k, name in enumerate(names):
        key = "tasks_file" if not isinstance(raw, list) else _join("tasks_file", k)
        given = _Given()
        _read_table(src, {"tasks_file": name}, _TABLES[""], "", given)
        path: Path = given.values["file"]["tasks_path"]
        if any(f.path == path for f in files):
            raise src.error(key, f"{name!r} is named twice")
        shown = os.path.normpath(name if Path(name).is_absolute()
                                 else os.path.join(os.path.dirname(src.name), name))
        files.append(_read_task_file(_Source(path, shown), frame))
    return _joined(files), files[0].path, tuple(files)


def _joined(files: Sequence[TaskFile]) -> tuple[GeoTask, ...]:
    """Every file's tasks in order; an id in two files is refused, naming both."""
    seen: dict[str, str] = {}
    for tf in files:
        for task in tf.tasks:
            if task.id in seen:
                raise ConfigError(tf.name, "tasks", f"task id {task.id!r} is also in "
                                  f"{seen[task.id]}: ids must be unique across tasks_file")
            seen[task.id] = tf.name
    return tuple(t for tf in files for t in tf.tasks)


def _read_task_file(src: _Source, frame: FrameConfig | None) -> TaskFile:
    """One tasks file: TOML (``[[tasks]]`` and nothing else) or a format of
    :mod:`gcs_alloc.sources` by its extension."""
    if src.file.suffix.lower() == ".toml":
        return TaskFile(path=src.file, name=src.name, format="toml",
                        tasks=_tasks_file(src, frame))
    from gcs_alloc import sources  # imports this package's settings: not at module level

    extensions = {ext for exts in sources.FORMATS.values() for ext in exts}
    if src.file.suffix.lower() not in extensions:
        known = ", ".join(sorted({".toml", *extensions}))
        raise src.error("file", f"unknown kind of tasks file {src.file.suffix or '(none)'!r}: "
                                f"expected one of {known}")
    contents = sources.read_source(src.file, name=src.name)
    local = frame.local_frame() if frame is not None else None
    for task, where in zip(contents.tasks, contents.task_sources, strict=True):
        _check_distance(src, where.split(": ", 1)[-1], task, frame, local)
    return TaskFile(path=src.file, name=src.name, format=contents.format, tasks=contents.tasks,
                    fences=contents.fences, rally=contents.rally, skipped=contents.skipped)


def read_task_file(path: str | os.PathLike[str], frame: FrameConfig | None = None) -> TaskFile:
    """One task file in any format ``tasks_file`` takes (``gcs-alloc tasks import``).

    Raises
    ------
    ConfigError
    """
    return _read_task_file(_Source.of(path), frame)


def _check_distance(src: _Source, where: str, task: GeoTask, frame: FrameConfig | None,
                    local: LocalFrame | None) -> None:
    """A task farther from the configured home than ``max_task_distance_m`` is refused
    (``local``: ``frame``'s local frame, made once by the caller; None: no home given)."""
    if frame is None or local is None:
        return
    enu = local.to_enu_m(task.lat_deg, task.lon_deg, local.alt_m + task.alt_rel_m)
    dist = float(np.hypot(enu[0], enu[1]))
    if dist > frame.max_task_distance_m:
        raise src.error(where, f"{dist / 1000:.1f} km from the home in [frame], beyond "
                               f"frame.max_task_distance_m = {frame.max_task_distance_m:g} m "
                               "(lat/lon swapped?)")


def _tasks_file(src: _Source, frame: FrameConfig | None) -> tuple[GeoTask, ...]:
    """A tasks file: ``[[tasks]]`` and nothing else."""
    doc = _table(src, _read_toml(src), "", ("tasks",))
    return _tasks(src, doc.get("tasks"), frame)


def load_tasks(path: str | os.PathLike[str],
               frame: FrameConfig | None = None) -> tuple[GeoTask, ...]:
    """Read only the tasks: from a tasks file (``[[tasks]]`` and nothing else), or from a full
    daemon config (following its ``tasks_file``). With ``frame`` (a given home), tasks too far
    from it are refused, as at load.

    Raises
    ------
    ConfigError
    """
    src = _Source.of(path)
    doc = _table(src, _read_toml(src), "", _TOP_KEYS)
    return _tasks_of_document(src, doc, frame)[0]


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskReload:
    """What :func:`reload_tasks` read: the tasks, how they differ from the running ones, and
    the files' fences and rally points now (those of the config when its tasks are its own
    ``[[tasks]]``)."""

    tasks: tuple[GeoTask, ...]
    diff: TaskDiff
    fences: tuple[Fence, ...]
    rally: tuple[RallyPoint, ...]
    task_files: tuple[TaskFile, ...]
    fences_changed: bool
    """The fences differ from the running ones (the daemon then applies them: every mission is
    made again against them)."""

    def summary(self) -> str:
        return self.diff.summary() + ("; fences changed" if self.fences_changed else "")


def reload_tasks(config: LoadedConfig, running: Sequence[Fence] | None = None) -> TaskReload:
    """The tasks and fences as the files say now, and how the tasks differ from
    ``config.tasks`` (SIGHUP). ``running``: the fences the daemon has now (those
    ``gcs-alloc tasks import`` added included; None: the config's), which the files' are
    compared with.

    On error the caller keeps its current tasks: nothing here has side effects.
    """
    settings = config.settings
    now = [f.shape for f in (settings.fences if running is None else running)]
    if not config.task_files:  # this file's own [[tasks]]
        tasks = load_tasks(config.path, config.frame)
        return TaskReload(tasks=tasks, diff=diff_tasks(config.tasks, tasks),
                          fences=settings.fences, rally=settings.rally, task_files=(),
                          fences_changed=[f.shape for f in settings.fences] != now)
    files = tuple(_read_task_file(_Source(tf.path, tf.name), config.frame)
                  for tf in config.task_files)
    tasks = _joined(files)
    fences = tuple(f for tf in files for f in tf.fences)
    rally = tuple(r for tf in files for r in tf.rally)
    if settings.template.end_action is EndAction.RALLY and not rally:
        raise ConfigError(files[0].name, "rally", 'no rally point left, and [mission] '
                          'end_action is "rally" (nothing reloaded)')
    return TaskReload(tasks=tasks, diff=diff_tasks(config.tasks, tasks), fences=fences,
                      rally=rally, task_files=files,
                      fences_changed=[f.shape for f in fences] != now)
