"""Small synthetic decision logs for tests and demos: the real engine, the real writer.

What this is for: :func:`write_synthetic_log` moves a seeded little fleet through a few replans
with :class:`gcs_alloc.supervisor.engine.AllocationEngine`, and logs each one as the daemon does —
``/alloc/input`` (built by :func:`gcs_alloc.mcaplog.records.allocation_input_record` from the
problem the engine solved) then ``/alloc/decision`` — plus a few upload results and daemon events,
through :class:`~gcs_alloc.mcaplog.writer.McapLogWriter`. :func:`write_synthetic_telemetry_log`
adds the raw telemetry: mock vehicles' MAVLink packets go through the real registry and
propagation before the engine, as in the daemon. Replay and report tests read these logs; the
time is a hand-advanced clock.

What it must not do: open sockets, read clocks, or be used by the daemon.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.alloc import PolicyConfig
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog import topics as T
from gcs_alloc.mcaplog.messages import DaemonEventRecord, UploadItemRecord, UploadResultRecord
from gcs_alloc.mcaplog.records import (
    PIPELINE_DETAILS_KEY,
    PipelineSettings,
    allocation_input_record,
    decision_record_from,
    pipeline_details,
)
from gcs_alloc.mcaplog.writer import McapLogWriter
from gcs_alloc.supervisor.engine import (
    AllocationEngine,
    EngineConfig,
    EngineDecision,
    TaskSpec,
    VehicleInput,
)
from gcs_alloc.telemetry.registry import VehicleRegistry

__all__ = ["SyntheticLog", "write_synthetic_log", "write_synthetic_telemetry_log"]

FRAME = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
_NS = 1_000_000_000
_WALL0_NS = 1_765_000_000 * _NS


@dataclass(frozen=True, slots=True, kw_only=True)
class SyntheticLog:
    """What :func:`write_synthetic_log` wrote: the engine's decisions and their ids."""

    decisions: tuple[EngineDecision, ...]
    decision_ids: tuple[int, ...]
    solved: int  # decisions with a core decision (a problem was solved)


def write_synthetic_log(
    output: Path | str | IO[bytes],
    *,
    steps: int = 6,
    vehicles: int = 4,
    tasks: int = 5,
    seed: int = 0,
    policy: str = "expected",
    finish: bool = True,
    flush_each_step: bool = True,
    period_s: float = 10.0,
    sigma_range_m: tuple[float, float] = (0.5, 6.0),
    spread_m: float = 100.0,
    cost: str = "distance",
) -> SyntheticLog:
    """Write a log of ``steps`` replans of a seeded fleet; ``finish=False`` leaves it unfinished.

    Vehicles start scattered, fly towards their task at a few m/s with covariances that grow
    and shrink (1σ along the long axis drawn from ``sigma_range_m``; positions within
    ``spread_m`` of the origin); the engine runs with a short dwell and a 5 % hysteresis, so the
    log holds first decisions, kept incumbents and changes. ``cost="travel_time"`` costs
    seconds at 5 m/s instead of metres.
    """
    rng = np.random.default_rng(seed)
    cfg = EngineConfig(policy=policy, policy_config=PolicyConfig(samples=2000, seed=seed),
                       replan_period_s=period_s, min_improvement=0.05, min_dwell_s=15.0,
                       acceptance_radius_m=1.0, cost=cost,
                       default_speed_m_s=5.0 if cost == "travel_time" else None)
    task_specs = [
        TaskSpec(id=f"T{j + 1}", name=f"task {j + 1}",
                 enu_m=np.array([*rng.uniform(-0.8 * spread_m, 0.8 * spread_m, size=2), 10.0]),
                 cov_enu_m2=None if j % 2 == 0 else np.diag([4.0, 4.0, 1.0]))
        for j in range(tasks)
    ]
    engine = AllocationEngine(cfg, task_specs)
    pos = {k + 1: np.array([*rng.uniform(-spread_m, spread_m, size=2), 10.0])
           for k in range(vehicles)}
    sigma = {k + 1: float(rng.uniform(*sigma_range_m)) for k in range(vehicles)}
    w = McapLogWriter(output, software_version="synthetic",
                      flush_interval_s=1e9, flush_every_messages=10_000)
    w.start(now_s=0.0)
    w.register_all(T.STATIC_TOPICS)
    w.write(T.DAEMON_EVENTS, DaemonEventRecord(kind="start", message="synthetic", monotonic_s=0.0),
            log_time_ns=_WALL0_NS, publish_time_ns=_WALL0_NS, now_s=0.0)
    out: list[EngineDecision] = []
    ids: list[int] = []
    solved = 0
    for step in range(steps):
        now_s = 100.0 + period_s * step
        fleet = []
        for sysid in sorted(pos):
            s = float(np.clip(sigma[sysid] * rng.uniform(0.7, 1.4), *sigma_range_m))
            sigma[sysid] = s
            rot = float(rng.uniform(0, np.pi))
            c, sn = np.cos(rot), np.sin(rot)
            r = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            cov = r @ np.diag([s * s, (0.4 * s) ** 2, 1.0]) @ r.T
            fleet.append(VehicleInput(sysid=sysid, mean_enu_m=pos[sysid].copy(), cov_enu_m2=cov,
                                      covariance_source="gps_raw_int_accuracy"))
        previous_plan = engine.plan
        reason = engine.replan_reason(now_s, [v.sysid for v in fleet]) or "period"
        ed = engine.decide(now_s, fleet, reason)
        problem = ed.problem  # exactly what the engine solved
        decision_id = step + 1
        t_ns = _WALL0_NS + int(now_s * _NS)
        meta = {str(v.sysid): {"sysid": v.sysid, "compid": 1, "cov_source": v.covariance_source,
                               "fix_monotonic_s": now_s - 0.2, "age_s": 0.2}
                for v in fleet if problem is not None and str(v.sysid) in problem.vehicle_ids}
        w.write(T.ALLOCATION_INPUT, allocation_input_record(
            decision_id=decision_id, now_s=now_s, problem=problem, cost_name=cfg.cost,
            default_speed_m_s=cfg.default_speed_m_s, policy=cfg.policy,
            policy_config=cfg.policy_config, frame=FRAME, trigger=reason, vehicle_meta=meta,
            previous_plan=previous_plan, min_improvement=cfg.min_improvement,
            pinned=ed.pinned, fleet=[v.sysid for v in fleet], software_version="synthetic"),
            log_time_ns=t_ns, publish_time_ns=t_ns, now_s=now_s)
        w.write(T.DECISION, decision_record_from(decision_id, ed), log_time_ns=t_ns + 1000,
                publish_time_ns=t_ns, now_s=now_s)
        for sysid, (_, new) in sorted(ed.changes.items()):
            if new is None:
                continue
            retries = int(rng.integers(0, 3))
            upload = UploadResultRecord(
                vehicle_id=sysid, sysid=sysid, compid=1, decision_id=decision_id, task_id=new,
                items=(UploadItemRecord(seq=0), UploadItemRecord(seq=1)), attempts=1 + retries,
                retries=retries, result="accepted", mav_mission_result=0,
                duration_s=float(rng.uniform(0.05, 0.6)), verified=True,
                started_monotonic_s=now_s)
            w.write(T.UPLOAD_RESULT, upload, log_time_ns=t_ns + 2000, publish_time_ns=t_ns,
                    now_s=now_s)
        if flush_each_step:
            w.flush(now_s)
        out.append(ed)
        ids.append(decision_id)
        solved += ed.decision is not None
        # Fly: each vehicle moves up to 8 m towards its task.
        for sysid, tid in ed.plan.items():
            if tid is None:
                continue
            target = engine.tasks[tid].enu_m
            delta = target - pos[sysid]
            dist = float(np.linalg.norm(delta))
            if dist > 0:
                pos[sysid] = pos[sysid] + delta * min(1.0, 8.0 / dist)
    if finish:
        end_s = 100.0 + period_s * steps
        w.write(T.DAEMON_EVENTS, DaemonEventRecord(kind="stop", message="done", monotonic_s=end_s),
                log_time_ns=_WALL0_NS + int(end_s * _NS),
                publish_time_ns=_WALL0_NS + int(end_s * _NS), now_s=end_s)
        w.finish(end_s)
    else:
        w.close_unfinished()
    return SyntheticLog(decisions=tuple(out), decision_ids=tuple(ids), solved=solved)


def _position_packets(mav: Any, pos_enu_m: np.ndarray, vel_enu_m_s: np.ndarray, h_acc_mm: int,
                      time_boot_ms: int) -> list[bytes]:
    lat, lon, alt = FRAME.to_geodetic(pos_enu_m)
    gpi = mavlink2.MAVLink_global_position_int_message(
        time_boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
        round(pos_enu_m[2] * 1000), round(vel_enu_m_s[1] * 100),
        round(vel_enu_m_s[0] * 100), round(-vel_enu_m_s[2] * 100), 65535)
    gps = mavlink2.MAVLink_gps_raw_int_message(
        time_boot_ms * 1000, 3, round(lat * 1e7), round(lon * 1e7),
        round(alt * 1000), 90, 140, 65535, 65535, 12, round(alt * 1000), h_acc_mm,
        2 * h_acc_mm, 0, 0, 0)
    return [bytes(gpi.pack(mav)), bytes(gps.pack(mav))]


def write_synthetic_telemetry_log(
    output: Path | str | IO[bytes],
    *,
    vehicles: int = 3,
    tasks: int = 3,
    seconds: float = 40.0,
    rate_hz: float = 2.0,
    seed: int = 0,
    pipeline: PipelineSettings | None = None,
) -> SyntheticLog:
    """A log with raw telemetry: mock vehicles send GLOBAL_POSITION_INT and GPS_RAW_INT (h_acc),
    the daemon's pipeline (registry, propagation, :func:`eligible_vehicles`) and the engine turn
    them into decisions, logged with the pipeline's settings in the ``start`` event.

    One vehicle goes silent half way (it leaves on staleness) to exercise eligibility.
    """
    from gcs_alloc.replay.pipeline import DEFAULT_PIPELINE, eligible_vehicles

    settings = pipeline or DEFAULT_PIPELINE
    rng = np.random.default_rng(seed)
    cfg = EngineConfig(policy_config=PolicyConfig(seed=seed), replan_period_s=5.0,
                       min_improvement=0.05, min_dwell_s=8.0, acceptance_radius_m=1.0)
    task_specs = [TaskSpec(id=f"T{j + 1}", name=f"task {j + 1}",
                           enu_m=np.array([*rng.uniform(-150, 150, size=2), 20.0]))
                  for j in range(tasks)]
    engine = AllocationEngine(cfg, task_specs)
    registry = VehicleRegistry(settings.registry, FRAME)
    encoders = {k + 1: mavlink2.MAVLink(None, srcSystem=k + 1, srcComponent=1)
                for k in range(vehicles)}
    pos = {k + 1: np.array([*rng.uniform(-200, 200, size=2), 20.0]) for k in range(vehicles)}
    vel = {k + 1: np.array([*rng.uniform(-3, 3, size=2), 0.0]) for k in range(vehicles)}
    h_acc = {k + 1: int(rng.integers(300, 4000)) for k in range(vehicles)}
    silent_after_s = 100.0 + seconds / 2
    w = McapLogWriter(output, software_version="synthetic")
    w.start(now_s=100.0)
    w.register_all(T.STATIC_TOPICS)
    details = {PIPELINE_DETAILS_KEY: pipeline_details(
        registry=settings.registry, propagation=settings.propagation, fleet=settings.fleet,
        horizontal=cfg.horizontal if hasattr(cfg, "horizontal") else settings.horizontal,
        speeds_m_s=settings.speeds_m_s)}
    w.write(T.DAEMON_EVENTS, DaemonEventRecord(kind="start", message="synthetic",
                                               monotonic_s=100.0, details=details),
            log_time_ns=_WALL0_NS, publish_time_ns=_WALL0_NS, now_s=100.0)
    parser = mavlink2.MAVLink(None)
    out: list[EngineDecision] = []
    ids: list[int] = []
    solved = 0
    dt = 1.0 / rate_hz
    steps = int(seconds * rate_hz)
    for step in range(steps + 1):
        t = 100.0 + step * dt
        for sysid in sorted(pos):
            pos[sysid] = pos[sysid] + vel[sysid] * dt
            if sysid == vehicles and t > silent_after_s:
                continue
            # Packets of one vehicle arrive a few ms apart, after the period tick.
            for k, data in enumerate(_position_packets(
                    encoders[sysid], pos[sysid], vel[sysid], h_acc[sysid], int(t * 1000))):
                arrival = t + 0.001 * (3 * sysid + k) + float(rng.uniform(0, 0.0005))
                ns = _WALL0_NS + int(arrival * _NS)
                w.write_raw_telemetry(data, link="udpin:127.0.0.1:14540",
                                      arrival_monotonic_s=arrival, log_time_ns=ns, now_s=arrival)
                for msg in parser.parse_buffer(data) or []:
                    registry.ingest(msg, arrival)
        now = t + 0.05  # the daemon's tick, after this round of packets
        fleet = eligible_vehicles(registry, now, settings)
        reason = engine.replan_reason(now, [v.sysid for v in fleet])
        if reason is None or not fleet:
            continue
        previous_plan = engine.plan
        ed = engine.decide(now, fleet, reason)
        problem = ed.problem  # exactly what the engine solved
        decision_id = len(ids) + 1
        ns = _WALL0_NS + int(now * _NS)
        meta = {str(v.sysid): {"sysid": v.sysid, "compid": 1, "cov_source": v.covariance_source}
                for v in ed.solved_vehicles}
        w.write(T.ALLOCATION_INPUT, allocation_input_record(
            decision_id=decision_id, now_s=now, problem=problem, cost_name=cfg.cost,
            default_speed_m_s=cfg.default_speed_m_s, policy=cfg.policy,
            policy_config=cfg.policy_config, frame=FRAME, trigger=reason, vehicle_meta=meta,
            previous_plan=previous_plan, min_improvement=cfg.min_improvement, pinned=ed.pinned,
            fleet=[v.sysid for v in fleet], software_version="synthetic"),
            log_time_ns=ns, publish_time_ns=ns, now_s=now)
        w.write(T.DECISION, decision_record_from(decision_id, ed), log_time_ns=ns + 1000,
                publish_time_ns=ns, now_s=now)
        out.append(ed)
        ids.append(decision_id)
        solved += ed.decision is not None
    w.finish(100.0 + seconds + 1.0)
    return SyntheticLog(decisions=tuple(out), decision_ids=tuple(ids), solved=solved)
