"""``gcs-alloc check-config FILE``: validate a daemon config without running anything.

Success: a short summary on stdout, exit 0. A mistake: one line on stderr,
``gcs-alloc check-config: FILE: KEY: PROBLEM``, exit 2 — never a traceback. Nothing is opened
but the config, its tasks file and its key file; nothing is created.
"""

from __future__ import annotations

from typing import TextIO

from gcs_alloc.daemon.config import DaemonConfig, FleetMode, FrameOrigin, load_config
from gcs_alloc.errors import ConfigError

EXIT_BAD_CONFIG = 2


def summary(config: DaemonConfig) -> list[str]:
    """The lines printed on success (no key material: the key shows as its fingerprint)."""
    c = config
    links = ", ".join(
        link.connection + ("" if link.signing_mode.value == "off" else f" [{link.signing_mode}]")
        for link in c.links
    )
    if c.fleet.mode is FleetMode.ALLOWLIST:
        fleet = f"allowlist {list(c.fleet.system_ids)}"
    else:
        fleet = "discovery (any autopilot that sends a HEARTBEAT)"
    if c.frame.origin is FrameOrigin.HOME:
        frame = f"home {c.frame.lat_deg:.7f}, {c.frame.lon_deg:.7f}, {c.frame.alt_msl_m:g} m MSL"
    else:
        frame = "the first vehicle's home"
    ids = ", ".join(t.id for t in c.tasks[:8]) + (", ..." if len(c.tasks) > 8 else "")
    uncertain = sum(t.cov_enu_m2 is not None for t in c.tasks)
    cost = c.cost.type
    if c.cost.type == "travel_time":
        default = "none" if c.cost.default_speed_m_s is None else f"{c.cost.default_speed_m_s:g}"
        cost += f" (default speed {default} m/s, {len(c.cost.cruise_speed_m_s)} per vehicle)"
    m = c.mission
    if c.signing.key is None:
        signing = "off"
    else:
        signing = (f"key {c.signing.key.source} (fingerprint {c.signing.key.fingerprint}), "
                   f"default {c.signing.default_mode}, "
                   f"{'signing' if c.signing.sign_outgoing else 'not signing'} outgoing")
    return [
        f"{c.path}: ok",
        f"  mavlink:   system {c.system_id}, component {c.component_id}",
        f"  links:     {len(c.links)}: {links}",
        f"  fleet:     {fleet}",
        f"  tasks:     {len(c.tasks)} from {c.tasks_path.name}"
        + (f" ({ids}; {uncertain} with uncertainty)" if c.tasks else ""),
        f"  frame:     {frame}",
        f"  policy:    {c.policy.name} ({c.policy.config.allocator}), cost {cost}",
        (f"  mission:   takeoff {m.takeoff_alt_rel_m:g} m, acceptance {m.acceptance_radius_m:g} m, "
         f"loiter {m.loiter_time_s:g} s, then {m.end_action.value}"),
        (f"  replan:    every {c.replan.period_s:g} s; change only for > "
         f"{100 * c.replan.min_improvement:g}% and after {c.replan.min_dwell_s:g} s dwell"),
        (f"  telemetry: stale after {c.telemetry.staleness_timeout_s:g} s; "
         f"{len(c.telemetry.message_rates)} messages requested"),
        (f"  uploads:   verify {'on' if c.daemon.verify_after_upload else 'off'}, "
         f"auto_start {'on' if c.daemon.auto_start else 'off'}"),
        f"  logs:      {c.daemon.log_dir}"
        + (f"; status {c.daemon.status_file}" if c.daemon.status_file else ""),
        f"  signing:   {signing}",
    ]


def run_check_config(path: str, out: TextIO, err: TextIO) -> int:
    try:
        config = load_config(path)
    except ConfigError as exc:
        err.write(f"gcs-alloc check-config: {exc}\n")
        return EXIT_BAD_CONFIG
    out.write("\n".join(summary(config)) + "\n")
    return 0
