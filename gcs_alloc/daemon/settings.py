"""What the daemon is told: the shell's own settings and each unit's typed policy.

``gcs_alloc.daemon.config`` builds :class:`DaemonSettings` from TOML; tests and benchmarks build
it directly. Every default lives in the types named here (the unit that uses a tunable owns it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_alloc.errors import GcsAllocError
from gcs_alloc.mission.client import MissionProtocolConfig
from gcs_alloc.mission.planner import MissionTemplate
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import (
    HoldPolicy,
    OperatorPolicy,
    StartPolicy,
    StartupPolicy,
    StreamPolicy,
    UploadPolicy,
)
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig

__all__ = ["DaemonError", "DaemonSettings", "GeoTask"]


class DaemonError(GcsAllocError):
    """The daemon could not start (a port in use, an unwritable log directory, ...)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoTask:
    """A task as configured: geodetic, altitude above home; ``sigma_m`` 1σ per axis or None."""

    id: str
    name: str
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    sigma_m: float | None = None
    #: A full ENU covariance (m²) instead of ``sigma_m``.
    cov_enu_m2: Any = None


@dataclass(frozen=True, slots=True, kw_only=True)
class DaemonSettings:
    """Everything the daemon needs.

    The shell's own: ``links`` (connection strings), ``log_dir`` and rotation
    (``log_max_bytes`` / ``log_max_age_s``, None: never), ``status_path``, our MAVLink identity,
    ``link_signing`` per connection string, ``tick_s``, and ``exit_when_done`` (stop once every
    task is done and no upload runs; the demo uses it). ``origin`` (lat_deg, lon_deg, alt_msl_m)
    of the local ENU frame, None: the first vehicle's home. ``fleet`` None admits every vehicle
    heard; otherwise only those system ids.

    The units' own: the engine's, the telemetry registry's and propagation's, the mission
    template and protocol, and the supervisor's policies (``gcs_alloc.supervisor.policy``).
    """

    links: tuple[str, ...]
    tasks: tuple[GeoTask, ...]
    log_dir: Path
    source_system: int = 245
    source_component: int = 190
    fleet: frozenset[int] | None = None
    origin: tuple[float, float, float] | None = None
    status_path: Path | None = None
    tick_s: float = 0.1
    exit_when_done: bool = False
    #: MAVLink 2 signing per connection string (gcs_alloc.links.signing.LinkSigning); absent: off.
    link_signing: Mapping[str, Any] = field(default_factory=dict)
    log_max_bytes: int | None = None
    log_max_age_s: float | None = None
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
    operator: OperatorPolicy = field(default_factory=OperatorPolicy)
    #: Cruise speed per system id for the travel-time cost (others: the engine's default).
    vehicle_speeds_m_s: Mapping[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.tick_s, int | float) and math.isfinite(self.tick_s)
                and self.tick_s > 0):
            raise DaemonError(f"DaemonSettings.tick_s: expected a number > 0, got {self.tick_s!r}")
