"""Commit or wait (issue 23): the value of waiting for a converging estimator, its cost, and who
waits. Checked against a brute-force loop, and on the issue's scene (a vehicle at sigma 158 m
beside three settled ones)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gcs_alloc.alloc import Problem, Task, Vehicle, make_cost, solve
from gcs_alloc.alloc.commit import reveal_fraction, value_of_waiting, verdict_from_json
from gcs_alloc.alloc.expected import sample_positions
from gcs_alloc.errors import InputError

SETTLED = np.eye(2) * 0.3**2


def _problem(vehicles: list[tuple[float, float, float]], tasks: list[tuple[float, float]]
             ) -> Problem:
    return Problem.build(
        [Vehicle(id=str(k + 1), position_m=np.array(p[:2]), covariance_m2=np.eye(2) * p[2] ** 2)
         for k, p in enumerate(vehicles)],
        [Task(id=f"T{k + 1}", position_m=np.array(t)) for k, t in enumerate(tasks)])


def _verdict(problem: Problem, reveal: list[float], wait_cost: float = 0.0, **kw):
    cost = make_cost("distance", problem)
    decision = solve(problem, "expected", cost=cost)
    kw.setdefault("samples", 64)
    kw.setdefault("seed", 7)
    return decision, value_of_waiting(
        problem, cost, decision.task_of_vehicle, decision.expected_cost, np.array(reveal),
        horizon_s=5.0, wait_cost_per_s=np.full(problem.m, wait_cost), **kw)


# The issue's scene: vehicle 4 somewhere within ~158 m of its (wrong-looking) mean, three settled
# vehicles, three tasks; a fifth vehicle far east whose task nobody else can take.
ISSUE = [(0.0, 0.0, 0.3), (20.0, 0.0, 0.3), (40.0, 0.0, 0.3), (10.0, 60.0, 158.0),
         (900.0, 0.0, 0.3)]
ISSUE_TASKS = [(-40.0, 80.0), (30.0, 90.0), (80.0, 70.0), (900.0, 60.0)]


def test_a_converging_vehicle_makes_its_neighbours_wait_and_no_one_else() -> None:
    problem = _problem(ISSUE, ISSUE_TASKS)
    _, v = _verdict(problem, [0.0, 0.0, 0.0, 1.0, 0.0])
    assert v.wait and v.value > 1.0, v
    assert 3 in v.contested and 4 not in v.contested, "the far vehicle is committed now"
    assert v.switch_share[4] == 0.0 and v.cost == 0.0
    # Nothing on its way: nothing to wait for.
    _, none = _verdict(problem, [0.0] * 5)
    assert not none.wait and none.value == 0.0 and none.contested == ()


def test_waiting_is_refused_when_it_costs_more_than_it_saves() -> None:
    problem = _problem(ISSUE, ISSUE_TASKS)
    decision, cheap = _verdict(problem, [0.0, 0.0, 0.0, 1.0, 0.0], wait_cost=0.01,
                               contested_share=0.05)
    assert cheap.wait
    working = [i for i in cheap.contested if decision.task_of_vehicle[i] >= 0]
    assert working
    dear = cheap.value / (5.0 * len(working)) * 1.01  # just above break-even
    _, refused = _verdict(problem, [0.0, 0.0, 0.0, 1.0, 0.0], wait_cost=dear,
                          contested_share=0.05)
    assert not refused.wait and refused.cost > refused.value and refused.contested


def test_a_contested_vehicle_without_a_task_waits_for_nothing() -> None:
    """Vehicle 4 has no task in today's plan (nothing to send it yet): its wait is free; only
    the working contested vehicles' time is counted."""
    problem = _problem(ISSUE, ISSUE_TASKS)
    decision, v = _verdict(problem, [0.0, 0.0, 0.0, 1.0, 0.0], wait_cost=1.0)
    idle = [i for i in v.contested if decision.task_of_vehicle[i] < 0]
    working = [i for i in v.contested if decision.task_of_vehicle[i] >= 0]
    assert idle, "the scene has an idle contested vehicle"
    assert v.cost == pytest.approx(5.0 * len(working))


def test_a_settled_fleet_has_nothing_to_wait_for() -> None:
    problem = _problem([(0.0, 0.0, 0.3), (50.0, 0.0, 0.3)], [(0.0, 40.0), (50.0, 40.0)])
    _, v = _verdict(problem, [1.0, 1.0])
    assert not v.wait and v.contested == () and abs(v.value) < 1e-9


def test_the_value_is_the_brute_force_value_of_knowing_where_the_vehicle_is() -> None:
    """rho = 1: the mean over the draws of C(plan now) - C(best plan knowing vehicle 4's true
    place, the others planned from their expected costs), by an independent loop over every
    permutation."""
    problem = _problem([(0.0, 0.0, 0.3), (30.0, 0.0, 0.3), (15.0, 30.0, 60.0)],
                       [(-20.0, 50.0), (40.0, 50.0), (15.0, 80.0)])
    cost = make_cost("distance", problem)
    decision, v = _verdict(problem, [0.0, 0.0, 1.0], samples=48, seed=3)
    veh, task = sample_positions(problem, np.random.default_rng(3), 48,
                                 sampling="latin-hypercube")
    plan = decision.task_of_vehicle
    gains = []
    for s in range(48):
        true = np.linalg.norm(veh[s][:, None, :] - task[s][None, :, :], axis=2)
        known = decision.expected_cost.copy()
        known[2] = true[2]
        best = min(itertools.permutations(range(3)),
                   key=lambda p: sum(known[i, p[i]] for i in range(3)))
        gains.append(sum(true[i, plan[i]] for i in range(3))
                     - sum(true[i, best[i]] for i in range(3)))
    assert v.value == pytest.approx(float(np.mean(gains)), rel=1e-9, abs=1e-9)
    assert v.value >= 0.0 and cost is not None


def test_the_same_inputs_give_the_same_verdict_bit_for_bit_and_it_reads_back() -> None:
    problem = _problem(ISSUE, ISSUE_TASKS)
    _, a = _verdict(problem, [0.0, 0.0, 0.0, 0.9, 0.0])
    _, b = _verdict(problem, [0.0, 0.0, 0.0, 0.9, 0.0])
    assert a == b
    assert verdict_from_json(a.to_json()) == a
    with pytest.raises(InputError, match="commit verdict"):
        verdict_from_json({"wait": True})


def test_reveal_fraction() -> None:
    assert reveal_fraction(np.eye(2) * 158.0**2, SETTLED) == pytest.approx(1.0, abs=1e-5)
    assert reveal_fraction(np.eye(2) * 4.0, np.eye(2) * 1.0) == pytest.approx(np.sqrt(0.75))
    assert reveal_fraction(SETTLED, np.eye(2) * 9.0) == 0.0, "growing: nothing revealed"
    assert reveal_fraction(np.zeros((2, 2)), np.zeros((2, 2))) == 0.0


def test_bad_input_names_what_is_wrong() -> None:
    problem = _problem(ISSUE, ISSUE_TASKS)
    with pytest.raises(InputError, match=r"must be \(5,\)"):
        _verdict(problem, [1.0])
    with pytest.raises(InputError, match=r"reveal must be in \[0, 1\]"):
        _verdict(problem, [0.0, 0.0, 0.0, 2.0, 0.0])
