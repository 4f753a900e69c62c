"""The daemon: its configuration (``config``), and the shell that runs it.

``gcs_alloc.daemon.config`` turns a TOML file into a validated :class:`DaemonConfig`; it is
re-exported here. The loop and the CLI's ``run`` live in their own modules.
"""

from gcs_alloc.daemon.config import (
    CostConfig,
    DaemonConfig,
    DaemonSettings,
    FleetConfig,
    FleetMode,
    FrameConfig,
    FrameOrigin,
    LinkConfig,
    MessageRate,
    PolicySettings,
    ReplanConfig,
    SigningConfig,
    TaskChange,
    TaskConfig,
    TaskDiff,
    TelemetryConfig,
    diff_tasks,
    load_config,
    load_tasks,
    reload_tasks,
)

__all__ = [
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
