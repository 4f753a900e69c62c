"""The daemon's upload, event and task-map records for the MCAP log (JSON-ready dicts). No I/O.

Each is built through its type (``gcs_alloc.mcaplog.messages``), whose generated schema the
channel registers. The allocation input and the decision are written through
``gcs_alloc.mcaplog.records``, the one module replay reads them back with.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.messages import (
    DaemonEventRecord,
    ItemDifferenceRecord,
    UploadItemRecord,
    UploadResultRecord,
    VehicleStatusRecord,
)


def _params(item: Any) -> tuple[float | None, float | None, float | None, float | None] | None:
    """An item's param1..param4 with NaN as None (JSON has no NaN); None for an item without
    them."""
    try:
        raw = (item.param1, item.param2, item.param3, item.param4)
    except AttributeError:
        return None
    p1, p2, p3, p4 = (None if not math.isfinite(float(p)) else float(p) for p in raw)
    return p1, p2, p3, p4


def upload_record(*, sysid: int, task_id: str | None, items: Sequence[Any], result: Any,
                  attempt: int, duration_s: float, verified: bool, detail: str,
                  now_s: float, differences: Sequence[Mapping[str, Any]] = ()
                  ) -> UploadResultRecord:
    """The ``gcs_alloc.UploadResult`` record of one upload (``result`` is the mission client's
    outcome; ``differences`` are ``ItemDifference.as_record()`` dicts)."""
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
    return UploadResultRecord(
        vehicle_id=str(sysid),
        sysid=sysid,
        task_id=task_id,
        items=tuple(UploadItemRecord(seq=it.seq, command=int(it.command), frame=int(it.frame),
                                     x=it.x, y=it.y, z=it.z, params=_params(it),
                                     autocontinue=getattr(it, "autocontinue", None),
                                     current=getattr(it, "current", None)) for it in items),
        attempts=attempt,
        retries=int(getattr(result, "retries", 0)),
        result=outcome,
        transfer=type(result).__name__,
        mav_mission_result=None if mav_result is None else int(mav_result),
        duration_s=duration_s,
        verified=verified,
        detail=detail,
        differences=tuple(ItemDifferenceRecord.from_json(d, validate=False) for d in differences),
        monotonic_s=now_s,
    )


def upload_message(*, sysid: int, task_id: str | None, items: Sequence[Any], result: Any,
                   attempt: int, duration_s: float, verified: bool, detail: str,
                   now_s: float, differences: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """:func:`upload_record` as the JSON-ready dict the writer takes."""
    return upload_record(sysid=sysid, task_id=task_id, items=items, result=result,
                         attempt=attempt, duration_s=duration_s, verified=verified,
                         detail=detail, now_s=now_s, differences=differences).to_json()


def event_message(kind: str, message: str, *, now_s: float,
                  details: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``gcs_alloc.DaemonEvent`` message (``details`` left out when empty)."""
    return DaemonEventRecord(kind=kind, message=message, monotonic_s=now_s,
                             details=dict(details) if details else None).to_json()


def tasks_geojson(geo_tasks: Mapping[str, Any], done: Mapping[str, float]) -> dict[str, Any]:
    """The ``foxglove.GeoJSON`` message of the task set (done tasks flagged; a task's
    ``vehicle_types``, the kinds that may do it, only where it names some)."""
    features = [{"type": "Feature",
                 "geometry": {"type": "Point", "coordinates": [t.lon_deg, t.lat_deg]},
                 "properties": _task_properties(tid, t, tid in done)}
                for tid, t in geo_tasks.items()]
    return topics.geojson_message({"type": "FeatureCollection", "features": features})


def _task_properties(tid: str, t: Any, done: bool) -> dict[str, Any]:
    props = {"name": t.name, "id": tid, "done": done, "alt_rel_m": t.alt_rel_m,
             "service_s": t.service_s}
    if t.vehicle_types:
        props["vehicle_types"] = [k.value for k in t.vehicle_types]
    return props


def vehicle_status_message(*, sysid: int, compid: int, now_s: float, fix_age_s: float,
                           mode: str | None, mode_class: str | None, armed: bool | None,
                           held: tuple[str, ...], task: str | None, mission: str | None,
                           battery: Any, gps: Any, fix_type: int | None, cov_source: str,
                           horizontal_sigma_m: float, heartbeat: Any = None) -> dict[str, Any]:
    """The ``gcs_alloc.VehicleStatus`` message (``battery``: the codec's ``SysStatus`` or None;
    ``gps``: its ``GpsRaw`` or None; ``heartbeat``: its ``Heartbeat`` or None)."""
    fix_name = None
    if gps is not None:
        fix_name = getattr(gps.fix_type, "name", None) or str(int(gps.fix_type))
    return VehicleStatusRecord(
        sysid=sysid, compid=compid, monotonic_s=now_s, fix_age_s=fix_age_s, mode=mode,
        mode_class=mode_class, armed=armed, held=held, task=task, mission=mission,
        battery_remaining_pct=None if battery is None else battery.battery_remaining_pct,
        battery_voltage_v=None if battery is None else battery.battery_voltage_v,
        battery_current_a=None if battery is None else battery.battery_current_a,
        gps_fix_type=fix_type, gps_fix=fix_name,
        satellites_visible=None if gps is None else gps.satellites_visible,
        autopilot=None if heartbeat is None else int(heartbeat.autopilot),
        mav_type=None if heartbeat is None else int(heartbeat.mav_type),
        cov_source=cov_source, horizontal_sigma_m=horizontal_sigma_m,
    ).to_json()
