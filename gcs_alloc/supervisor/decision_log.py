"""A decision in the log, the status file and the GCS: the records replay reads, the pictures,
the table, the operator's texts.

What this is for: each decision of the supervisor goes to the MCAP log as its allocation input
exactly as the core received it, its route decision (with routes), the decision in full, the
tasks for the map and the plan as pictures (``/plan``, ``/scene``); and to the status file as
its table (per vehicle its task, E[cost] and the calibrated probabilities). These are pure
functions of the decision: the supervisor composes them into its actions.

What it must not do: no I/O, no state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs_alloc.geo import LocalFrame
from gcs_alloc.geofence import FenceRules
from gcs_alloc.mcaplog import daemon_records, foxglove, records, topics
from gcs_alloc.supervisor import actions as act
from gcs_alloc.supervisor import route_log

if TYPE_CHECKING:
    from gcs_alloc.daemon.settings import GeoTask, RallyPoint
    from gcs_alloc.supervisor.engine import (
        EngineConfig,
        EngineDecision,
        PlanRow,
        TaskSpec,
        VehicleInput,
    )

__all__ = ["change_text", "decision_actions", "decision_status", "left_out_texts", "route_text"]


def _triple(v: Any) -> tuple[float, float, float]:
    """A 2- or 3-vector as an (east, north, up) tuple of floats (up 0 when absent)."""
    a = np.asarray(v, dtype=float).reshape(-1)
    return float(a[0]), float(a[1]), float(a[2]) if a.size > 2 else 0.0


def _matrix3(m: Any) -> tuple[tuple[float, ...], ...]:
    """A 2x2 or 3x3 covariance as a 3x3 tuple (a 2x2 gets an exact up axis)."""
    a = np.asarray(m, dtype=float)
    full = np.zeros((3, 3))
    n = min(3, a.shape[0])
    full[:n, :n] = a[:n, :n]
    return tuple(tuple(float(x) for x in row) for row in full)


def _finite(x: float | None) -> float | None:
    """``x``, or None when it is None or not finite (the status file is strict JSON)."""
    return x if x is not None and math.isfinite(x) else None


def _energy_of(fig: Mapping[str, Any] | None) -> dict[str, float | None]:
    """A vehicle's battery figures for its picture (none without a battery reading)."""
    if not fig:
        return {}
    return {"battery_pct": _finite(fig.get("remaining_pct")),
            "p_return_with_reserve": _finite(fig.get("p_return_with_reserve")),
            "end_pct": _finite(fig.get("end_pct"))}


def decision_actions(*, decision_id: int, out: EngineDecision, vehicles: Sequence[VehicleInput],
                     now_s: float, previous_plan: Mapping[int, str], engine: EngineConfig,
                     frame: LocalFrame | None, geo_tasks: Mapping[str, GeoTask],
                     tasks: Mapping[str, TaskSpec], done: Mapping[str, float],
                     energy: Mapping[int, Mapping[str, Any]] | None = None,
                     fences: FenceRules | None = None,
                     rally: Sequence[RallyPoint] = ()) -> list[act.Action]:
    """The allocation input exactly as the core received it (with the fences it kept clear of,
    and the rally points the missions end at), the route decision (with routes), the decision in
    full (flushed: a decision is never lost), then the tasks for the map and the plan as
    pictures (with ``energy``, each vehicle's battery figures on them)."""
    inp = records.allocation_input_record(
        decision_id=decision_id, now_s=now_s, problem=out.problem, cost_name=engine.cost,
        default_speed_m_s=engine.default_speed_m_s, policy=engine.policy,
        policy_config=engine.policy_config, frame=frame, trigger=out.reason,
        vehicle_meta={str(v.sysid): {"sysid": v.sysid, "cov_source": v.covariance_source}
                      for v in out.solved_vehicles},
        previous_plan=previous_plan, min_improvement=engine.min_improvement,
        pinned=out.pinned, fleet=[v.sysid for v in vehicles], fences=fences,
        switch_cost=out.switch_cost, rally=rally)
    actions: list[act.Action] = [act.Record(topics.ALLOCATION_INPUT, inp)]
    if out.route_input is not None and out.route_verdict is not None:
        actions.append(act.Record(topics.ROUTES, route_log.route_record(
            decision_id=decision_id, now_s=now_s, trigger=out.reason, inp=out.route_input,
            verdict=out.route_verdict)))
    actions.append(act.Record(topics.DECISION, records.decision_record_from(decision_id, out),
                              flush=True))
    if frame is None:
        return actions
    actions.append(act.Record(topics.TASKS_GEOJSON, daemon_records.tasks_geojson(geo_tasks, done)))
    rows = {r.sysid: r for r in out.rows}
    fleet = tuple(foxglove.PlanVehicle(
        sysid=v.sysid, enu_m=_triple(v.mean_enu_m), cov_enu_m2=_matrix3(v.cov_enu_m2),
        task_id=out.plan.get(v.sysid), cov_source=v.covariance_source,
        expected_cost=None if v.sysid not in rows else rows[v.sysid].expected_cost,
        p_pair_optimal=None if v.sysid not in rows else rows[v.sysid].p_pair_optimal,
        p_cost_over=None if v.sysid not in rows else rows[v.sysid].p_cost_over,
        route=tuple(out.routes.get(v.sysid, ())),
        **_energy_of((energy or {}).get(v.sysid)))
        for v in vehicles)
    pictured = tuple(foxglove.PlanTask(
        id=t.id, name=t.name, enu_m=_triple(t.enu_m),
        cov_enu_m2=None if t.cov_enu_m2 is None else _matrix3(t.cov_enu_m2),
        done=t.id in done) for t in tasks.values())
    actions.append(act.LogPlan(decision_id=decision_id, frame=frame, vehicles=fleet,
                               tasks=pictured))
    return actions


def decision_status(decision_id: int, out: EngineDecision, cost_unit: str | None
                    ) -> dict[str, Any]:
    """The decision's table as data: per vehicle its task (and route), E[cost], the calibrated
    P(optimal pair) and P(cost over its threshold) of the pair as applied and its share of the
    expected regret; for the free vehicles' plan as applied, P(optimal plan) and its expected
    regret (E[its cost − the clairvoyant optimum's], in ``cost_unit``) with its standard error,
    as the log's ``/alloc/decision`` has them."""
    vehicles = {str(r.sysid): {
        "task": r.task_id, "expected_cost": _finite(r.expected_cost),
        "cost_std": _finite(r.cost_std), "p_pair_optimal": _finite(r.p_pair_optimal),
        "p_cost_over": _finite(r.p_cost_over), "cost_threshold": _finite(r.cost_threshold),
        "regret": _finite(r.regret), "cov_source": r.covariance_source, "dwell": r.pinned,
        **({"route": list(out.routes.get(r.sysid, ()))} if out.routes else {})}
        for r in out.rows}
    pairs = [p for r in out.rows if r.task_id is not None
             and (p := _finite(r.p_pair_optimal)) is not None]
    p_plan = regret = None
    if out.decision is not None:
        plan = {str(k): v for k, v in out.plan.items()}
        p_plan = records.applied_confidence(out.decision, plan)[1]
        regret = records.applied_regret(out.decision, plan)
    total = None if regret is None else _finite(regret.total)
    return {"decision_id": decision_id, "monotonic_s": out.now_s, "reason": out.reason,
            "cost_unit": cost_unit, "cost_margin": out.cost_margin,
            "p_pair_optimal_min": min(pairs) if pairs else None, "p_plan_optimal": p_plan,
            "expected_regret": total,
            "expected_regret_se": None if regret is None or total is None
            else _finite(regret.standard_error),
            "vehicles": vehicles}


def change_text(sysid: int, old: str | None, new: str | None, row: PlanRow | None,
                unit: str = "") -> str:
    """The STATUSTEXT of a vehicle's new task: banner first (``gcs-alloc: veh 3 -> T2 (was
    T1)``), then the calibrated figures of its pair where the decision has them: ``P(opt)``,
    the chance that the best assignment for the true positions gives it this task (or, for
    "no task", none), and P(cost > its threshold).

    >>> change_text(3, "T1", "T2", None)
    'gcs-alloc: veh 3 -> T2 (was T1)'
    """
    was = "" if old is None else f" (was {old})"
    text = f"gcs-alloc: veh {sysid} -> {new or 'no task'}{was}"
    if row is None or row.task_id != new or _finite(row.p_pair_optimal) is None:
        return text
    assert row.p_pair_optimal is not None
    text += f": P(opt) {row.p_pair_optimal:.2f}"
    over, threshold = _finite(row.p_cost_over), _finite(row.cost_threshold)
    if over is not None and threshold is not None:
        limit = f"{threshold:.0f}" if abs(threshold) >= 100 else f"{threshold:.1f}"
        text += f", P(cost > {limit}{' ' + unit if unit else ''}) {over:.2f}"
    return text


def route_text(sysid: int, route: Sequence[str], row: PlanRow | None, unit: str = "",
               energy: Mapping[str, Any] | None = None) -> str:
    """The STATUSTEXT of a vehicle's new route: ``gcs-alloc: veh 2 route T4 > T1 > T7 (310 m,
    home with 20 %: P 0.99)``; ``no route`` when it has none."""
    if not route:
        return f"gcs-alloc: veh {sysid}: no route"
    text = f"gcs-alloc: veh {sysid} route {' > '.join(route)}"
    parts = []
    cost = None if row is None else _finite(row.expected_cost)
    if cost is not None:
        parts.append(f"{cost:.0f}{' ' + unit if unit else ''}")
    if energy is not None and "p_return_with_reserve" in energy:
        parts.append(f"home with {energy['reserve_pct']:.0f} %: "
                     f"P {energy['p_return_with_reserve']:.2f}")
    return text + (f" ({', '.join(parts)})" if parts else "")


def left_out_texts(left: Sequence[str], optional: Sequence[str],
                   fenced: Sequence[str] = ()) -> tuple[str, str | None]:
    """Why a decision left ``left`` out (its log event's words) and what the GCS is told (None:
    nothing, only optional tasks not worth their priority): a required task left out is one no
    battery reaches, or (``fenced``) one no vehicle has a way to that keeps clear of the fences."""
    walled = [t for t in left if t in fenced and t not in optional]
    needed = [t for t in left if t not in optional and t not in walled]
    why = "; ".join(part for part in (
        f"no vehicle can fly {', '.join(needed)} and come home with its reserve" if needed
        else "", f"no vehicle's way to {', '.join(walled)} keeps clear of the fences" if walled
        else "", f"optional {', '.join(optional)} cost more than their priority"
        if optional else "") if part)
    told = "; ".join(part for part in (
        f"gcs-alloc: {', '.join(needed)} left out: no vehicle can fly there and home with its "
        "reserve" if needed else "",
        f"gcs-alloc: {', '.join(walled)} left out: no way there keeps clear of the fences"
        if walled else "") if part) or None
    return why, told
