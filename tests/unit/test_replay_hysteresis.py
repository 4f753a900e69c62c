"""Replay re-derives the hysteresis with the engine's own rule, extension included.

When a vehicle that held a task leaves and an idle one could take it, the incumbent has fewer
pairs than the candidate; the engine extends it at least expected cost and compares that. Replay
used to skip the extension and call such decisions "not kept": 6 of 43 decisions of a 3-minute
soak log (all "vehicle(s) left") disagreed with the log.
"""

from __future__ import annotations

import json

import numpy as np

from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog.records import (
    allocation_input_record,
    decision_record_from,
    read_allocation_input,
    read_decision_record,
)
from gcs_alloc.replay.compare import Status, replay_decision
from gcs_alloc.supervisor.engine import AllocationEngine, EngineConfig, TaskSpec, VehicleInput

COV = np.diag([4.0, 4.0, 9.0])


def veh(sysid: int, x: float, y: float) -> VehicleInput:
    return VehicleInput(sysid=sysid, mean_enu_m=np.array([x, y, 10.0]), cov_enu_m2=COV,
                        covariance_source="default")


def test_a_kept_incumbent_after_a_vehicle_left_replays_identically():
    cfg = EngineConfig(min_dwell_s=0.0, min_improvement=0.5)  # a large hysteresis: keep
    tasks = [TaskSpec(id=t, name=t, enu_m=np.array([x, 0.0, 0.0]))
             for t, x in (("A", 0.0), ("B", 100.0), ("C", 200.0))]
    engine = AllocationEngine(cfg, tasks)
    engine.decide(0.0, [veh(1, 0, 5), veh(2, 100, 5), veh(3, 150, 0)], "first")
    assert engine.plan == {1: "A", 2: "B", 3: "C"}
    # Vehicle 4 joins next to C: the hysteresis keeps the (complete) plan, 4 stays idle.
    joined = engine.decide(1.0, [veh(1, 0, 5), veh(2, 100, 5), veh(3, 150, 0), veh(4, 200, 30)],
                           "joined")
    assert joined.kept_incumbent and 4 not in engine.plan
    previous = engine.plan
    # Vehicle 2 leaves. Candidate: 3 -> B, 4 -> C. Incumbent {1: A, 3: C}, extended with 4 -> B
    # (the only pair left), is within 50 % of it: kept, through the extension.
    left = [veh(1, 0, 5), veh(3, 150, 0), veh(4, 200, 30)]
    reason = engine.replan_reason(2.0, [v.sysid for v in left])
    assert reason is not None and "left" in reason
    out = engine.decide(2.0, left, reason)
    assert out.kept_incumbent and engine.plan == {1: "A", 3: "C", 4: "B"}

    inp = read_allocation_input(json.loads(json.dumps(allocation_input_record(
        decision_id=3, now_s=2.0, problem=out.problem, cost_name=cfg.cost,
        default_speed_m_s=cfg.default_speed_m_s, policy=cfg.policy,
        policy_config=cfg.policy_config, frame=LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=400.0),
        trigger=reason, vehicle_meta={}, previous_plan=previous,
        min_improvement=cfg.min_improvement, pinned=out.pinned, fleet=[1, 3, 4],
        software_version="test"))))
    logged = read_decision_record(json.loads(json.dumps(decision_record_from(3, out))))
    got = replay_decision(inp, logged)
    assert got.status is Status.IDENTICAL, got.differences
    # The decision's figures are those of the plan applied (the kept incumbent), drawn from the
    # same draws as the candidate's: here the clairvoyant optimum is the candidate, always.
    assert logged.decision is not None and logged.decision.p_plan_optimal == 1.0
    assert logged.p_plan_optimal == 0.0
    vi = {vid: i for i, vid in enumerate(logged.decision.vehicle_ids)}
    pair = logged.decision.confidence.pair_optimal  # type: ignore[union-attr]
    tj = {tid: j for j, tid in enumerate(logged.decision.task_ids)}
    assert logged.p_pair_optimal_min == min(
        float(pair[vi[str(s)], tj[t]]) for s, t in engine.plan.items())
    # And its expected regret: the candidate, the optimum in every draw, regrets nothing; the
    # incumbent kept costs what it is dearer by, draw by draw (re-derived by the replay above).
    assert out.decision is not None and out.decision.confidence is not None
    assert out.decision.expected_regret == 0.0
    conf = out.decision.confidence
    assert conf.draw_costs is not None and conf.draw_optimum_cost is not None
    index = np.array([tj[engine.plan[int(v)]] for v in logged.decision.vehicle_ids])
    per_draw = conf.draw_costs.pair_cost(index).sum(axis=1) - conf.draw_optimum_cost
    assert logged.expected_regret == float(per_draw.mean()) > 0.0
    assert logged.regret_unit == "m"


def test_a_flying_vehicle_is_not_turned_round_unless_the_switch_pays_for_what_it_flew():
    """Issue 23: vehicle 1 flew 60 m toward A; B appears behind it and the candidate gives it
    B (and A to vehicle 2): 50 m against the incumbent's 107 m. Without the switch cost it turns
    round; counting the 60 m it flew (110 m), the candidate is no longer cheaper: kept. The switch cost
    is logged with the incumbent and replay re-derives the verdict (a changed one is caught)."""
    cfg = EngineConfig(min_dwell_s=0.0, min_improvement=0.05)
    tasks = [TaskSpec(id="A", name="A", enu_m=np.array([0.0, 100.0, 0.0]))]
    engine = AllocationEngine(cfg, tasks)
    engine.decide(0.0, [veh(1, 0, 0)], "first")
    assert engine.plan == {1: "A"}
    b = TaskSpec(id="B", name="B", enu_m=np.array([0.0, 40.0, 0.0]))
    engine.set_tasks([*tasks, b])
    flying = [veh(1, 0, 60), veh(2, 30, 100)]  # vehicle 1 60 m along; vehicle 2 by A

    def decide(switch_cost):
        e = AllocationEngine(cfg, tasks)
        e.decide(0.0, [veh(1, 0, 0)], "first")
        e.set_tasks([*tasks, b])
        prev = e.plan
        return e, prev, e.decide(10.0, flying, "tasks changed", switch_cost=switch_cost)

    e, _, plain = decide(None)
    assert e.plan[1] == "B", "without the switch cost it turns round"
    e, previous, out = decide({1: 60.0})
    assert out.switch_cost == {"1": 60.0}
    assert e.plan[1] == "A", "the 60 m it flew toward A count against the switch"
    assert plain.candidate_cost == out.candidate_cost

    def logged_input(switch_cost):
        return read_allocation_input(json.loads(json.dumps(allocation_input_record(
            decision_id=2, now_s=10.0, problem=out.problem, cost_name=cfg.cost,
            default_speed_m_s=cfg.default_speed_m_s, policy=cfg.policy,
            policy_config=cfg.policy_config,
            frame=LocalFrame(lat_deg=47.0, lon_deg=8.0, alt_m=400.0), trigger=out.reason,
            vehicle_meta={}, previous_plan=previous, min_improvement=cfg.min_improvement,
            pinned=out.pinned, fleet=[1, 2], software_version="test",
            switch_cost=switch_cost))))

    logged = read_decision_record(json.loads(json.dumps(decision_record_from(2, out))))
    assert replay_decision(logged_input(out.switch_cost), logged).status is Status.IDENTICAL
    assert replay_decision(logged_input({}), logged).status is Status.DIFFERENT
