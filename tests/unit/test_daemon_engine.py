"""The daemon's decision logic, with a clock advanced by hand."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.supervisor.engine import AllocationEngine, EngineConfig, TaskSpec, VehicleInput

COV = np.eye(3) * 1.0


def veh(sysid: int, x: float, y: float, cov: np.ndarray = COV) -> VehicleInput:
    return VehicleInput(sysid=sysid, mean_enu_m=np.array([x, y, 0.0]), cov_enu_m2=cov,
                        covariance_source="gps_raw_int_accuracy")


def task(tid: str, x: float, y: float) -> TaskSpec:
    return TaskSpec(id=tid, name=tid, enu_m=np.array([x, y, 0.0]))


TASKS = [task("A", 0, 10), task("B", 50, 10)]


def engine(**kw) -> AllocationEngine:
    cfg = EngineConfig(**{"min_dwell_s": 0.0, "min_improvement": 0.1, "replan_period_s": 5.0, **kw})
    return AllocationEngine(cfg, TASKS)


def test_first_decision_assigns_the_nearest_and_reports_changes():
    e = engine()
    fleet = [veh(1, 0, 0), veh(2, 50, 0)]
    assert e.replan_reason(0.0, [1, 2]) is not None
    out = e.decide(0.0, fleet, "first")
    assert out.plan == {1: "A", 2: "B"}
    assert out.changes == {1: (None, "A"), 2: (None, "B")}
    assert "gps_raw_int_accuracy" in out.table() and " A " in out.table()
    assert e.replan_reason(1.0, [1, 2]) is None
    assert e.replan_reason(5.0, [1, 2]) == "period"


def test_hysteresis_keeps_the_plan_unless_the_gain_is_large_enough():
    e = engine(min_improvement=0.5)
    e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0)], "first")
    # The vehicles drift so that swapping would save a little: kept.
    out = e.decide(10.0, [veh(1, 22, 0), veh(2, 28, 0)], "period")
    assert out.kept_incumbent and out.plan == {1: "A", 2: "B"} and out.changes == {}
    # Now swapping saves most of the cost: taken.
    out = e.decide(20.0, [veh(1, 50, 0), veh(2, 0, 0)], "period")
    assert not out.kept_incumbent
    assert out.plan == {1: "B", 2: "A"}
    assert out.incumbent_cost > out.candidate_cost


def test_dwell_time_pins_a_recently_changed_vehicle():
    e = engine(min_dwell_s=30.0, min_improvement=0.0)
    e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0)], "first")
    out = e.decide(10.0, [veh(1, 50, 0), veh(2, 0, 0)], "period")
    assert out.plan == {1: "A", 2: "B"}  # both pinned: changed 10 s ago
    assert all(r.pinned for r in out.rows)
    out = e.decide(31.0, [veh(1, 50, 0), veh(2, 0, 0)], "period")
    assert out.plan == {1: "B", 2: "A"}


def test_a_vehicle_that_leaves_has_its_task_reallocated_and_returns_later():
    e = engine(min_dwell_s=100.0)
    e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0), veh(3, 45, 0)], "first")
    assert e.plan == {1: "A", 2: "B"}
    assert e.replan_reason(1.0, [1, 3]) == "vehicle(s) left: [2]"
    out = e.decide(1.0, [veh(1, 0, 0), veh(3, 45, 0)], "left")
    assert out.plan == {1: "A", 3: "B"}
    assert out.changes == {2: ("B", None), 3: (None, "B")}
    assert e.replan_reason(2.0, [1, 2, 3]) == "vehicle(s) joined: [2]"
    out = e.decide(2.0, [veh(1, 0, 0), veh(2, 50, 0), veh(3, 45, 0)], "joined")
    assert out.plan == {1: "A", 3: "B"}  # both pinned by dwell; 2 waits, nothing free


def test_events_sooner_than_min_interval_after_a_decision_are_decided_together_then():
    e = engine(min_interval_s=1.0)
    assert e.replan_reason(0.0, [1]) is not None  # the first waits for nothing
    e.decide(0.0, [veh(1, 0, 0)], "first")
    # Within the interval nothing asks: a join, a leave, a task done, a tasks reload.
    assert e.replan_reason(0.3, [1, 2]) is None
    e.request_replan("vehicle 2's wait for a fix is over")
    assert e.replan_reason(0.6, [2]) is None
    assert e.replan_reason(0.99, [1, 2, 3]) is None
    # At the interval, one decision for all of it, the oldest reason first.
    assert e.replan_reason(1.0, [1, 2, 3]) == "vehicle 2's wait for a fix is over"
    out = e.decide(1.0, [veh(1, 0, 0), veh(2, 50, 0), veh(3, 45, 0)], "gathered")
    assert set(out.plan) == {1, 2}
    assert e.replan_reason(1.5, [1, 3]) is None
    assert e.replan_reason(2.0, [1, 3]) == "vehicle(s) left: [2]"


def test_min_interval_zero_decides_each_event_at_once():
    e = engine(min_interval_s=0.0)
    e.decide(0.0, [veh(1, 0, 0)], "first")
    assert e.replan_reason(0.1, [1, 2]) == "vehicle(s) joined: [2]"


@pytest.mark.parametrize("bad", [-0.1, float("nan"), 6.0, "1"])
def test_min_interval_must_be_a_number_within_the_period(bad):
    with pytest.raises(InputError, match="min_interval_s"):
        EngineConfig(replan_period_s=5.0, min_interval_s=bad)


def test_task_done_by_arrival_frees_the_vehicle_and_asks_for_a_replan():
    e = engine()
    e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0)], "first")
    assert e.check_arrivals({v.sysid: v.mean_enu_m for v in [veh(1, 0, 9.0), veh(2, 50, 0)]},
                            3.0) == ["A"]
    assert e.plan == {2: "B"}
    assert e.replan_reason(3.0, [1, 2]) == "task A done"
    out = e.decide(3.0, [veh(1, 0, 9.0), veh(2, 50, 0)], "done")
    assert out.plan == {2: "B"} and 1 not in out.plan
    assert not e.task_done("A", 4.0)  # idempotent
    assert [t.id for t in e.open_tasks()] == ["B"]


def test_reloading_tasks_drops_removed_ones_and_replans():
    e = engine()
    e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0)], "first")
    changed = e.set_tasks([task("A", 0, 10), task("C", 55, 5)])
    assert changed == ["B", "C"]
    assert e.plan == {1: "A"}
    assert e.replan_reason(1.0, [1, 2]) == "tasks changed"
    out = e.decide(1.0, [veh(1, 0, 0), veh(2, 50, 0)], "tasks changed")
    assert out.plan == {1: "A", 2: "C"}


def test_more_vehicles_than_tasks_leaves_the_far_one_idle():
    e = engine()
    out = e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0), veh(3, 500, 500)], "first")
    assert out.plan == {1: "A", 2: "B"}
    row3 = next(r for r in out.rows if r.sysid == 3)
    assert row3.task_id is None and row3.expected_cost is None


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="min_improvement"):
        EngineConfig(min_improvement=1.5)


def test_a_decision_summary_keeps_what_an_operator_reads_and_drops_the_matrices():
    import pickle

    rng = np.random.default_rng(3)
    tasks = [task(f"T{j}", *rng.uniform(-200, 200, 2)) for j in range(40)]
    e = AllocationEngine(EngineConfig(min_dwell_s=0.0), tasks)
    out = e.decide(0.0, [veh(i + 1, *rng.uniform(-200, 200, 2)) for i in range(40)], "first")
    s = out.summary()
    assert out.decision is not None and out.problem is not None and not out.summarised
    assert s.summarised and s.decision is None and s.problem is None and s.solved_vehicles == ()
    assert (s.plan, s.changes, s.candidate_cost, s.table()) == (out.plan, out.changes,
                                                               out.candidate_cost, out.table())
    # The whole point: a history of summaries does not grow with vehicles × tasks.
    assert len(pickle.dumps(s)) * 5 < len(pickle.dumps(out))


@pytest.mark.parametrize("kw", [{}, {"policy": "paper"},
                                {"cost": "travel_time", "default_speed_m_s": 5.0},
                                {"horizontal": False}])
def test_warm_up_loads_the_kernels_and_leaves_the_engine_as_it_was(kw):
    """The daemon warms the core before it listens (its first decision held the loop ~3 s on
    a fresh install while numba compiled): the confidence kernels (both paths) and, for the
    paper's policy, the framework's repair kernels are loaded, and nothing of the engine's own
    changes — the same first decision follows."""
    from gcs_alloc.alloc import confidence_kernel, fast

    e = engine(**kw)
    e.warm_up()
    assert confidence_kernel.sample_optima.signatures
    assert confidence_kernel.sparse_optima.signatures
    if kw.get("policy") == "paper":
        assert fast._repair_serial.signatures and fast._repair_parallel.signatures
    assert e.plan == {} and e.replan_reason(0.0, [1, 2]) is not None
    out = e.decide(0.0, [veh(1, 0, 0), veh(2, 50, 0)], "first")
    assert out.plan == {1: "A", 2: "B"}


def test_a_freed_vehicle_does_not_take_a_flying_vehicles_task_on_a_near_tie():
    # The mixed-fleet SITL scene: vehicle 2 finishes its task and is free, 583 m from the task
    # vehicle 4 is flying to from 600 m. Its candidate is compared with the incumbent like any
    # other: 3 % cheaper is not the 5 % asked, with vehicle 4's 90 m flown on top.
    e = AllocationEngine(EngineConfig(min_dwell_s=0.0, min_improvement=0.05,
                                      replan_period_s=5.0),
                         [task("FAR", 0, 600), task("WEST", -500, 300)])
    e.decide(0.0, [veh(2, 0, 300), veh(4, -500, -390)], "first")
    assert e.plan == {2: "FAR", 4: "WEST"}
    assert e.check_arrivals({2: np.array([0.0, 600.0, 0.0])}, 30.0) == ["FAR"]
    near = [veh(2, 0, 600), veh(4, -500, -300)]
    out = e.decide(30.0, near, "task FAR done", switch_cost={4: 90.0})
    assert out.kept_incumbent and out.plan == {4: "WEST"} and out.changes == {}
    assert out.candidate_cost < out.incumbent_cost < out.candidate_cost * 1.05 + 90.0
    # Without the flown metres a clear gain does move it: the rule is the hysteresis, not a pin.
    far = [veh(2, 0, 600), veh(4, -500, -800)]
    out = e.decide(40.0, far, "period")
    assert not out.kept_incumbent and out.plan == {2: "WEST"}
