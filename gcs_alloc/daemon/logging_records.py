"""The daemon's decision and upload records for the MCAP log (JSON-ready dicts).

The allocation input is logged exactly as the core received it — the vehicles and tasks that were
free to move, with their means and covariances as the float64 values the core used — so that
replay can re-derive the decision bit for bit. No I/O here.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from gcs_alloc import __version__
from gcs_alloc.daemon.engine import AllocationEngine, EngineDecision, VehicleInput
from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.topics import Topic


def _matrix(a: Any) -> list[list[float]]:
    return [[float(x) for x in row] for row in a]


def decision_messages(*, decision_id: int, now_s: float, out: EngineDecision,
                      vehicles: Sequence[VehicleInput], engine: AllocationEngine,
                      frame: LocalFrame | None, geo_tasks: Mapping[str, Any]) -> Iterator[tuple[Topic, dict[str, Any]]]:
    cfg = engine.config
    d = 2 if cfg.horizontal else 3  # what the core received (see EngineConfig.horizontal)
    frame_rec = {"lat_deg": frame.lat_deg, "lon_deg": frame.lon_deg, "alt_m": frame.alt_m} \
        if frame is not None else {"lat_deg": 0.0, "lon_deg": 0.0, "alt_m": 0.0}
    yield topics.ALLOCATION_INPUT, {
        "decision_id": decision_id,
        "decision_monotonic_s": now_s,
        "software_version": __version__,
        "policy": cfg.policy,
        "policy_params": cfg.policy_config.to_dict(),
        "cost": {"name": cfg.cost, "default_speed_m_s": cfg.default_speed_m_s},
        "seed": cfg.policy_config.seed,
        "frame": frame_rec,
        "trigger": out.reason,
        "vehicles": [{"id": str(v.sysid), "sysid": v.sysid, "position_m": [float(x) for x in v.mean_enu_m[:d]],
                      "covariance_m2": _matrix(v.cov_enu_m2[:d, :d]), "cov_source": v.covariance_source,
                      "speed_m_s": v.speed_m_s}
                     for v in out.solved_vehicles],
        "tasks": [{"id": t.id, "name": t.name, "position_m": [float(x) for x in t.enu_m[:d]],
                   **({"covariance_m2": _matrix(t.cov_enu_m2[:d, :d])} if t.cov_enu_m2 is not None else {}),
                   **({k: getattr(geo_tasks[t.id], k) for k in ("lat_deg", "lon_deg", "alt_rel_m")}
                      if t.id in geo_tasks else {})}
                  for t in out.solved_tasks],
        "forbidden": [],
        "pinned": {str(k): v for k, v in out.pinned.items()},
        "fleet": [v.sysid for v in vehicles],
        "hysteresis": {"min_improvement": cfg.min_improvement, "min_dwell_s": cfg.min_dwell_s},
    }
    yield topics.DECISION, {
        "decision_id": decision_id,
        "decision_monotonic_s": now_s,
        "policy": cfg.policy,
        "assignment": {str(k): v for k, v in sorted(out.plan.items())},
        "expected_cost": out.candidate_cost,
        "applied": not out.kept_incumbent,
        "kept_incumbent": out.kept_incumbent,
        "incumbent_cost": out.incumbent_cost,
        "candidate_cost": out.candidate_cost,
        "table": out.table(),
        "changes": {str(k): list(v) for k, v in sorted(out.changes.items())},
        "reason": out.reason,
        "core": out.decision.to_json() if out.decision is not None else None,
        "rows": [{"sysid": r.sysid, "task": r.task_id, "expected_cost": r.expected_cost,
                  "cost_std": r.cost_std, "confidence": r.confidence,
                  "cov_source": r.covariance_source, "pinned": r.pinned} for r in out.rows],
    }
    if frame is not None:
        features = []
        for tid, t in geo_tasks.items():
            features.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [t.lon_deg, t.lat_deg]},
                             "properties": {"name": t.name, "id": tid,
                                            "done": tid in engine.done_tasks}})
        yield topics.TASKS_GEOJSON, topics.geojson_message({"type": "FeatureCollection", "features": features})


def upload_message(*, sysid: int, task_id: str | None, items: Sequence[Any], result: Any,
                   attempt: int, duration_s: float, verified: bool, detail: str,
                   now_s: float) -> dict[str, Any]:
    mav_result = getattr(result, "result", None)
    reason = getattr(result, "reason", None)
    if mav_result is not None:
        outcome = str(getattr(mav_result, "name", mav_result))
    elif reason is not None:
        outcome = str(getattr(reason, "value", reason))  # timeout, cancelled, ...
    else:
        outcome = type(result).__name__
    if verified and type(result).__name__ == "TransferFailed":
        # The final ACK was lost, but the read-back shows the vehicle holds the mission.
        outcome = f"{outcome}; verified by read-back"
    return {
        "vehicle_id": str(sysid),
        "sysid": sysid,
        "task_id": task_id,
        "items": [{"seq": it.seq, "command": int(it.command), "frame": int(it.frame),
                   "x": it.x, "y": it.y, "z": it.z} for it in items],
        "attempts": attempt,
        "retries": int(getattr(result, "retries", 0)),
        "result": outcome,
        "transfer": type(result).__name__,
        "mav_mission_result": None if mav_result is None else int(mav_result),
        "duration_s": duration_s,
        "verified": verified,
        "detail": detail,
        "monotonic_s": now_s,
    }


def tasks_geojson(geo_tasks: Mapping[str, Any], done: Mapping[str, float]) -> dict[str, Any]:
    """The ``foxglove.GeoJSON`` message of the task set (done tasks flagged)."""
    features = [{"type": "Feature",
                 "geometry": {"type": "Point", "coordinates": [t.lon_deg, t.lat_deg]},
                 "properties": {"name": t.name, "id": tid, "done": tid in done}}
                for tid, t in geo_tasks.items()]
    return topics.geojson_message({"type": "FeatureCollection", "features": features})
