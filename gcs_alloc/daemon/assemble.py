"""From a loaded :class:`~gcs_alloc.daemon.config.DaemonConfig` to the runner's settings.

Kept apart from both: the config module validates what a user wrote, the runner knows nothing of
TOML, and this is the one mapping between them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from gcs_alloc.daemon.config import DaemonConfig, FleetMode, TaskConfig
from gcs_alloc.daemon.settings import DaemonSettings, GeoTask
from gcs_alloc.mission.start import StartConfig
from gcs_alloc.supervisor.engine import EngineConfig
from gcs_alloc.supervisor.policy import StartPolicy, StreamPolicy, UploadPolicy


def geo_tasks(tasks: Sequence[TaskConfig]) -> tuple[GeoTask, ...]:
    return tuple(GeoTask(id=t.id, name=t.name, lat_deg=t.lat_deg, lon_deg=t.lon_deg,
                         alt_rel_m=t.alt_rel_m, cov_enu_m2=t.cov_enu_m2) for t in tasks)


def settings_from_config(cfg: DaemonConfig, *, exit_when_done: bool = False) -> DaemonSettings:
    frame = cfg.frame.local_frame()
    origin = None if frame is None else (frame.lat_deg, frame.lon_deg, frame.alt_m)
    fleet = frozenset(cfg.fleet.system_ids) if cfg.fleet.mode is FleetMode.ALLOWLIST else None
    engine = EngineConfig(
        policy=cfg.policy.name,
        policy_config=cfg.policy.config,
        cost=cfg.cost.type,
        default_speed_m_s=cfg.cost.default_speed_m_s,
        replan_period_s=cfg.replan.period_s,
        min_improvement=cfg.replan.min_improvement,
        min_dwell_s=cfg.replan.min_dwell_s,
        acceptance_radius_m=max(cfg.mission.acceptance_radius_m, 1e-3),
    )
    rates = {r.name: r.rate_hz for r in cfg.telemetry.message_rates}
    settings = DaemonSettings(
        links=tuple(link.connection for link in cfg.links),
        tasks=geo_tasks(cfg.tasks),
        log_dir=cfg.daemon.log_dir,
        source_system=cfg.system_id,
        source_component=cfg.component_id,
        fleet=fleet,
        origin=origin,
        engine=engine,
        registry=cfg.telemetry.registry,
        propagation=cfg.telemetry.propagation,
        template=cfg.mission,
        start=StartPolicy(auto=cfg.daemon.auto_start,
                          exchange=StartConfig(give_up_s=cfg.daemon.start_timeout_s)),
        uploads=UploadPolicy(verify=cfg.daemon.verify_after_upload),
        status_path=cfg.daemon.status_file,
        exit_when_done=exit_when_done,
        link_signing={link.connection: cfg.link_signing(link) for link in cfg.links},
        vehicle_speeds_m_s=dict(cfg.cost.cruise_speed_m_s),
        log_max_bytes=None if cfg.daemon.log_max_mb is None else int(cfg.daemon.log_max_mb * 2**20),
        log_max_age_s=None if cfg.daemon.log_max_minutes is None else cfg.daemon.log_max_minutes * 60.0,
    )
    streams = StreamPolicy(data_stream_rate_hz=cfg.telemetry.data_stream_rate_hz)
    if rates:
        streams = replace(streams, message_rates_hz=rates)
    settings = replace(settings, streams=streams)
    return settings
