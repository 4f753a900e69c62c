"""The daemon: its settings (``settings``), its configuration file (``config``), and the shell
that runs it (``runner``).

``gcs_alloc.daemon.config`` parses a TOML file into a :class:`LoadedConfig` (the runner's
:class:`DaemonSettings` and the file's own facts); its entry points are re-exported here.
"""

from gcs_alloc.daemon.config import (
    FleetConfig,
    FleetMode,
    FrameConfig,
    FrameOrigin,
    LinkConfig,
    LoadedConfig,
    SigningConfig,
    TaskChange,
    TaskDiff,
    diff_tasks,
    load_config,
    load_tasks,
    reload_tasks,
)
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask

__all__ = [
    "DaemonSettings",
    "FleetConfig",
    "FleetMode",
    "FrameConfig",
    "FrameOrigin",
    "GeoTask",
    "LinkConfig",
    "LoadedConfig",
    "SigningConfig",
    "TaskChange",
    "TaskDiff",
    "diff_tasks",
    "load_config",
    "load_tasks",
    "reload_tasks",
]
