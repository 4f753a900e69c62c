"""Routes (``gcs_alloc.routes``): leg costs from uncertain positions, and every solver checked
against the exact optimum — itself checked against brute force over every assignment and order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gcs_alloc.errors import InputError
from gcs_alloc.routes import (
    Objective,
    RouteTask,
    RouteVehicle,
    chain_one_at_a_time,
    leg_costs,
    plan_cost,
    route_cost,
    solve_exact,
    solve_ortools,
    solve_pyvrp,
)


def instance(seed: int, m: int = 3, n: int = 6, *, homes: bool = False, speeds: bool = False,
             prizes: bool = False, sigma_m: float = 2.0):
    rng = np.random.default_rng(seed)
    vs = [RouteVehicle(id=f"v{i}", position_m=rng.uniform(-100, 100, 2),
                       covariance_m2=np.eye(2) * sigma_m**2,
                       speed_m_s=float(rng.choice([4.0, 7.0])) if speeds else 5.0,
                       home_m=rng.uniform(-100, 100, 2) if homes and i % 2 == 0 else None)
          for i in range(m)]
    ts = [RouteTask(id=f"t{j}", position_m=rng.uniform(-100, 100, 2),
                    covariance_m2=np.eye(2) * 4.0 if j % 3 == 0 else None,
                    service_s=float(rng.uniform(0, 10)),
                    prize=float(rng.uniform(0, 60)) if prizes and j % 2 else None)
          for j in range(n)]
    return vs, ts


def brute_force(legs, objective=Objective.TOTAL):
    """Every assignment of tasks to vehicles (or left out, if optional), every order."""
    m, n = legs.m, legs.n
    best = np.inf
    owners = range(-1, m)
    for owner in itertools.product(owners, repeat=n):
        if any(o == -1 and np.isinf(legs.prize[j]) for j, o in enumerate(owner)):
            continue
        left = sum(legs.prize[j] for j, o in enumerate(owner) if o == -1)
        per = []
        for i in range(m):
            mine = [j for j, o in enumerate(owner) if o == i]
            per.append(min(route_cost(legs, i, list(p)) for p in itertools.permutations(mine)))
        value = (sum(per) if objective is Objective.TOTAL else max(per)) + left
        best = min(best, value)
    return best


def value(plan, objective):
    return plan.objective_total if objective is Objective.TOTAL else \
        plan.makespan + plan.prizes_left


# --- legs ---------------------------------------------------------------------------------------

def test_exact_positions_give_straight_lines_and_uncertainty_only_lengthens_them():
    vs = [RouteVehicle(id="a", position_m=np.array([0.0, 0.0]), covariance_m2=np.zeros((2, 2)),
                       home_m=np.array([0.0, -10.0]))]
    ts = [RouteTask(id="t1", position_m=np.array([30.0, 40.0])),
          RouteTask(id="t2", position_m=np.array([30.0, 0.0]))]
    legs = leg_costs(vs, ts)
    np.testing.assert_allclose(legs.first, [[50.0, 30.0]])
    np.testing.assert_allclose(legs.between, [[0.0, 40.0], [40.0, 0.0]])
    np.testing.assert_allclose(legs.home, [[np.hypot(30, 50), np.hypot(30, 10)]])
    assert route_cost(legs, 0, [1, 0]) == pytest.approx(30 + 40 + np.hypot(30, 50))
    noisy = leg_costs([RouteVehicle(id="a", position_m=np.zeros(2), covariance_m2=np.eye(2) * 25)],
                      ts)
    assert np.all(noisy.first > legs.first)  # Jensen: E|x - t| > |E x - t|
    # The sigma-point mean is close to Monte Carlo's for a vehicle 5 m (1σ) around its mean.
    rng = np.random.default_rng(0)
    draws = rng.multivariate_normal(np.zeros(2), np.eye(2) * 25, 200_000)
    mc = np.linalg.norm(draws - np.array([30.0, 0.0]), axis=1).mean()
    assert noisy.first[0, 1] == pytest.approx(mc, rel=2e-3)


def test_travel_time_divides_by_each_speed_and_adds_service():
    vs = [RouteVehicle(id=v, position_m=np.zeros(2), covariance_m2=np.zeros((2, 2)),
                       speed_m_s=s) for v, s in (("slow", 2.0), ("fast", 10.0))]
    ts = [RouteTask(id="t1", position_m=np.array([20.0, 0.0]), service_s=5.0),
          RouteTask(id="t2", position_m=np.array([20.0, 20.0]), service_s=1.0)]
    legs = leg_costs(vs, ts, cost="travel_time")
    assert legs.unit == "s"
    assert route_cost(legs, 0, [0, 1]) == pytest.approx(10 + 5 + 10 + 1)
    assert route_cost(legs, 1, [0, 1]) == pytest.approx(2 + 5 + 2 + 1)
    assert leg_costs(vs, ts).unit == "m" and np.all(leg_costs(vs, ts).service == 0)


@pytest.mark.parametrize(("change", "match"), [
    ({"cost": "energy"}, "cost: expected one of"),
    ({"cost": "travel_time", "speed": None}, "needs a speed"),
    ({"service_s": -1.0}, "service_s must be >= 0"),
    ({"prize": float("nan")}, "prize must be >= 0"),
    ({"position": [0.0, float("nan")]}, "not finite"),
    ({"dup": True}, "ids must be unique"),
])
def test_bad_input_is_named(change, match):
    v = RouteVehicle(id="a", position_m=np.zeros(2), covariance_m2=np.eye(2),
                     speed_m_s=change.get("speed", 5.0))
    t = RouteTask(id="t1", position_m=np.array(change.get("position", [1.0, 1.0])),
                  service_s=change.get("service_s", 0.0), prize=change.get("prize"))
    tasks = [t, t] if change.get("dup") else [t]
    with pytest.raises(InputError, match=match):
        leg_costs([v], tasks, cost=change.get("cost", "distance"))


# --- the solvers --------------------------------------------------------------------------------

@pytest.mark.parametrize("objective", [Objective.TOTAL, Objective.MAKESPAN])
@pytest.mark.parametrize("seed", range(4))
def test_the_exact_solver_is_the_brute_force_optimum(seed, objective):
    legs = leg_costs(*instance(seed, m=2, n=5, homes=True, speeds=True, prizes=True),
                     cost="travel_time")
    plan = solve_exact(legs, objective)
    assert value(plan, objective) == pytest.approx(brute_force(legs, objective), rel=1e-12)
    # Its figures are those of its routes, evaluated independently.
    index = {t: j for j, t in enumerate(legs.task_ids)}
    routes = {i: [index[t] for t in plan.routes[v]] for i, v in enumerate(legs.vehicle_ids)}
    assert (plan.total_cost, plan.makespan, plan.prizes_left) == pytest.approx(
        plan_cost(legs, routes))


@pytest.mark.parametrize("solver", [solve_pyvrp, solve_ortools], ids=["pyvrp", "ortools"])
@pytest.mark.parametrize("seed", range(4))
def test_pyvrp_and_ortools_find_the_optimum_of_small_problems(solver, seed):
    legs = leg_costs(*instance(seed, m=3, n=7, homes=seed % 2 == 0, speeds=seed > 1,
                               prizes=seed % 2 == 1), cost="travel_time")
    best = solve_exact(legs)
    plan = solver(legs, stop_s=0.2, seed=seed)
    assert plan.objective_total == pytest.approx(best.objective_total, rel=1e-3)
    planned = sorted(t for r in plan.routes.values() for t in r)
    assert sorted(planned + list(plan.left_out)) == sorted(legs.task_ids)
    assert all(legs.prize[legs.task_ids.index(t)] < np.inf for t in plan.left_out)


def test_ortools_makespan_is_within_its_optimum_and_below_the_total_plans():
    legs = leg_costs(*instance(7, m=3, n=7))
    best = solve_exact(legs, Objective.MAKESPAN)
    plan = solve_ortools(legs, Objective.MAKESPAN, stop_s=0.3)
    assert best.makespan <= plan.makespan <= best.makespan * 1.05
    assert plan.makespan <= solve_exact(legs).makespan + 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_pyvrp_makespan_by_bisection_finds_the_makespan_optimum_of_small_problems(seed):
    """Homes, two speeds, service times (travel time); the total-cost plan's makespan is far
    above the optimum on these, so a bisection that did nothing would fail."""
    legs = leg_costs(*instance(seed, m=3, n=8, homes=seed % 2 == 0, speeds=seed > 2),
                     cost="travel_time")
    best = solve_exact(legs, Objective.MAKESPAN)
    plan = solve_pyvrp(legs, Objective.MAKESPAN, iterations=200, seed=0)
    assert plan.makespan == pytest.approx(best.makespan, rel=1e-3)
    assert sorted(t for r in plan.routes.values() for t in r) == sorted(legs.task_ids)
    # The same legs and seed give the same plan (a count, not a time).
    again = solve_pyvrp(legs, Objective.MAKESPAN, iterations=200, seed=0)
    assert again.routes == plan.routes


def test_pyvrp_makespan_without_bisection_steps_is_the_total_plan():
    legs = leg_costs(*instance(3, m=3, n=8))
    total = solve_pyvrp(legs, iterations=200, seed=0)
    none = solve_pyvrp(legs, Objective.MAKESPAN, iterations=200, seed=0, steps=0)
    assert none.routes == total.routes
    span = solve_pyvrp(legs, Objective.MAKESPAN, iterations=200, seed=0)
    assert span.makespan < total.makespan * 0.99  # this instance: the bisection gains
    assert span.total_cost >= total.total_cost - 1e-6


@pytest.mark.parametrize(("seed", "factor"), [(0, 0.8), (2, 0.7), (5, 0.7), (5, 0.8)])
def test_pyvrp_makespan_keeps_a_battery_limit_and_finds_the_optimum_within_it(seed, factor):
    """Travel time at two speeds, a limit in metres that binds (the exact makespan optimum
    without it flies farther): PyVRP's makespan is the exact optimum within the limit."""
    vs, ts = instance(seed, m=3, n=7, speeds=True)
    legs, metres = leg_costs(vs, ts, cost="travel_time"), leg_costs(vs, ts)
    index = {t: j for j, t in enumerate(legs.task_ids)}

    def longest(plan):
        return max(route_cost(metres, i, [index[t] for t in plan.routes[v]])
                   for i, v in enumerate(legs.vehicle_ids))
    most = [factor * longest(solve_exact(legs, Objective.MAKESPAN))] * 3
    best = solve_exact(legs, Objective.MAKESPAN, limit=(metres, most))
    plan = solve_pyvrp(legs, Objective.MAKESPAN, iterations=200, seed=0, limit=(metres, most))
    assert longest(plan) <= most[0] + 1e-6
    assert plan.makespan == pytest.approx(best.makespan, rel=1e-3)


@pytest.mark.parametrize("seed", range(3, 6))
def test_pyvrp_makespan_with_optional_tasks_is_never_worse_than_the_total_plan(seed):
    """With prizes the bisection starts from the total plan's choice of what to leave out: its
    makespan plus prizes left is never above that plan's (and not far above the optimum's)."""
    legs = leg_costs(*instance(seed, m=2, n=7, prizes=True))
    total = solve_pyvrp(legs, iterations=200, seed=0)
    plan = solve_pyvrp(legs, Objective.MAKESPAN, iterations=200, seed=0)
    best = solve_exact(legs, Objective.MAKESPAN)
    assert plan.makespan + plan.prizes_left <= total.makespan + total.prizes_left + 1e-6
    assert plan.makespan + plan.prizes_left <= 1.1 * (best.makespan + best.prizes_left)
    assert all(legs.prize[index] < np.inf for index in
               (legs.task_ids.index(t) for t in plan.left_out))


def test_an_optional_task_far_away_with_a_small_prize_is_left_out_a_required_one_never():
    vs = [RouteVehicle(id="a", position_m=np.zeros(2), covariance_m2=np.zeros((2, 2)))]
    ts = [RouteTask(id="near", position_m=np.array([10.0, 0.0])),
          RouteTask(id="far", position_m=np.array([500.0, 0.0]), prize=50.0),
          RouteTask(id="worth", position_m=np.array([0.0, 60.0]), prize=1000.0)]
    legs = leg_costs(vs, ts)
    for plan in (solve_exact(legs), solve_pyvrp(legs, stop_s=0.1), solve_ortools(legs, stop_s=0.1)):
        assert plan.left_out == ("far",), plan
        assert plan.prizes_left == 50.0 and "near" in plan.routes["a"]


def test_one_at_a_time_covers_every_task_and_is_never_better_than_the_optimum():
    for seed in range(5):
        legs = leg_costs(*instance(seed, m=3, n=8))
        chain = chain_one_at_a_time(legs)
        assert sorted(t for r in chain.routes.values() for t in r) == sorted(legs.task_ids)
        assert chain.total_cost >= solve_exact(legs).total_cost - 1e-9
