"""The expected regret of a decision (alloc/confidence.py): E[C(plan) − C(clairvoyant optimum)].

Checked draw by draw against a brute force on the same draws (each draw's true cost matrix formed
in full and solved by SciPy's ``linear_sum_assignment``), against independent draws of its own,
against a closed form (a vehicle between two tasks), and between the two solve paths.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from gcs_alloc.alloc import DetourCost, Problem, Task, Vehicle, confidence, solve
from gcs_alloc.alloc.allocators import hungarian
from gcs_alloc.alloc.confidence import ConfidenceParams, draw_pair_cost, plan_confidence
from gcs_alloc.alloc.costs import DistanceCost, TravelTimeCost
from gcs_alloc.alloc.expected import expected_cost_sigma, sample_positions
from gcs_alloc.alloc.framework import cost_at
from gcs_alloc.alloc.policies import PolicyConfig
from gcs_alloc.errors import InputError


def _random_problem(rng: np.random.Generator, m: int, n: int, d: int = 2, sigma: float = 6.0,
                    uncertain: bool = False, forbid: float = 0.0) -> Problem:
    vs = [Vehicle(id=f"v{i}", position_m=rng.uniform(0, 100, d),
                  covariance_m2=np.diag(rng.uniform(0.1, 1.0, d)) * sigma**2,
                  speed_m_s=float(rng.uniform(1, 3))) for i in range(m)]
    ts = [Task(id=f"t{j}", position_m=rng.uniform(0, 100, d),
               covariance_m2=np.eye(d) * sigma**2 if uncertain and j % 2 else None)
          for j in range(n)]
    fb = [(f"v{i}", f"t{j}") for i in range(m) for j in range(n) if rng.random() < forbid]
    return Problem.build(vs, ts, forbidden=fb)


def _brute_force(p: Problem, veh: np.ndarray, task: np.ndarray, speed: np.ndarray | None,
                 plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per draw, C(plan) − C* (draws,) and per vehicle c_i,plan(i) − c_i,opt(i) (draws, m): each
    draw's whole cost matrix, its optimum by linear_sum_assignment with a private dummy column
    per vehicle (dearer than any real assignment: the most pairs first, as hungarian())."""
    m, n = p.m, p.n
    cost = np.linalg.norm(veh[:, :, None, :] - task[:, None, :, :], axis=-1)
    if speed is not None:
        cost = cost / speed[None, :, None]
    rows = np.arange(m)
    has = plan >= 0
    total = np.empty(veh.shape[0])
    per = np.zeros((veh.shape[0], m))
    for s in range(veh.shape[0]):
        c = cost[s]
        big = 2.0 * (c.sum() + 1.0)
        padded = np.full((m, n + m), np.inf)
        padded[:, :n] = np.where(p.forbidden, np.inf, c)
        padded[rows, n + rows] = big
        r, k = linear_sum_assignment(padded)
        opt_row = np.zeros(m)
        real = k < n
        opt_row[r[real]] = c[r[real], k[real]]
        plan_row = np.where(has, c[rows, np.where(has, plan, 0)], 0.0)
        total[s] = plan_row.sum() - opt_row.sum()
        per[s] = plan_row - opt_row
    return total, per


CASES = [
    {"m": 8, "n": 8}, {"m": 6, "n": 10}, {"m": 10, "n": 6}, {"m": 7, "n": 7, "d": 3, "uncertain": True},
    {"m": 8, "n": 8, "forbid": 0.3}, {"m": 30, "n": 30, "sigma": 10.0}, {"m": 26, "n": 34, "forbid": 0.2},
]


def _ids(case: dict[str, float]) -> str:
    return "-".join(f"{k}{v}" for k, v in case.items())


@pytest.mark.parametrize("case", CASES, ids=_ids)
@pytest.mark.parametrize("travel_time", [False, True], ids=["distance", "travel_time"])
@pytest.mark.parametrize("sampling", ["independent", "latin-hypercube"])
def test_the_regret_is_the_brute_force_of_the_same_draws(case, travel_time, sampling):
    p = _random_problem(np.random.default_rng(21), **case)
    speed = np.array(p.speed_m_s) if travel_time else None
    cost = TravelTimeCost(speed) if speed is not None else DistanceCost()
    moments = expected_cost_sigma(p, cost)
    plan = hungarian(moments.mean)
    cfg = ConfidenceParams(samples=64, seed=4, sampling=sampling)
    c = plan_confidence(p, cost, plan, moments.mean, cfg)
    assert c is not None and c.regret is not None and c.vehicle_regret is not None
    assert c.draw_plan_cost is not None and c.draw_optimum_cost is not None
    veh, task = sample_positions(p, np.random.default_rng(4), 64, sampling=sampling)
    total, per = _brute_force(p, veh, task, speed, plan)
    np.testing.assert_allclose(c.draw_plan_cost - c.draw_optimum_cost, total, rtol=1e-9,
                               atol=1e-9)
    assert c.regret == pytest.approx(float(total.mean()), rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(c.vehicle_regret, per.mean(axis=0), rtol=1e-9, atol=1e-9)
    # Never negative, a draw at a time (to rounding); the shares sum to the total.
    assert (c.draw_plan_cost - c.draw_optimum_cost >= -1e-9).all()
    assert c.regret > 0.0  # these problems are contested somewhere
    assert c.vehicle_regret.sum() == pytest.approx(c.regret, rel=1e-12, abs=1e-12)
    assert c.cost_unit == ("s" if travel_time else "m")
    spread = float(total.std(ddof=1))
    assert c.regret_se == pytest.approx(
        spread / math.sqrt(63 if sampling == "latin-hypercube" else 64), rel=1e-9)


def test_the_regret_of_correlated_vehicles_is_the_brute_force_of_their_joint_draws():
    # A shared error (a joint covariance): the draws come as (samples, m, d), not vehicle first.
    rng = np.random.default_rng(3)
    m = 6
    vs = [Vehicle(id=f"v{i}", position_m=rng.uniform(0, 60, 2), covariance_m2=np.eye(2) * 30.0)
          for i in range(m)]
    ts = [Task(id=f"t{j}", position_m=rng.uniform(0, 60, 2)) for j in range(m)]
    joint = np.kron(np.full((m, m), 20.0) + np.eye(m) * 10.0, np.eye(2))
    p = Problem.build(vs, ts, joint_covariance_m2=joint)
    d = solve(p)
    c = d.confidence
    assert c is not None and c.regret is not None and c.vehicle_regret is not None
    veh, task = sample_positions(p, np.random.default_rng(0), 128, sampling="latin-hypercube")
    total, per = _brute_force(p, veh, task, None, d.task_of_vehicle)
    assert c.regret > 0.0
    assert c.regret == pytest.approx(float(total.mean()), rel=1e-9)
    np.testing.assert_allclose(c.vehicle_regret, per.mean(axis=0), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("case", CASES[:5], ids=_ids)
def test_the_regret_is_within_its_standard_error_of_independent_draws(case):
    # The truth from 4,000 independent draws of its own (its own sampler and seed).
    p = _random_problem(np.random.default_rng(22), **case)
    cost = DistanceCost()
    moments = expected_cost_sigma(p, cost)
    plan = hungarian(moments.mean)
    c = plan_confidence(p, cost, plan, moments.mean, ConfidenceParams(samples=256, seed=1))
    assert c is not None and c.regret is not None and c.regret_se is not None
    rng = np.random.default_rng(99)
    count = 4000
    z = rng.standard_normal((count, p.m, p.dim))
    veh = p.vehicle_mean_m + np.einsum("ide,kie->kid", p.vehicle_sqrt_m, z)
    zt = rng.standard_normal((count, p.n, p.dim))
    task = p.task_mean_m + np.einsum("jde,kje->kjd", p.task_sqrt_m, zt)
    total, _ = _brute_force(p, veh, task, None, plan)
    truth_se = float(total.std(ddof=1)) / math.sqrt(count)
    assert abs(c.regret - float(total.mean())) < 4.0 * math.hypot(c.regret_se, truth_se)


@pytest.mark.parametrize("case", [{"m": 30, "n": 30}, {"m": 26, "n": 40}, {"m": 40, "n": 26},
                                  {"m": 30, "n": 30, "d": 3, "uncertain": True},
                                  {"m": 30, "n": 30, "forbid": 0.3}, {"m": 6, "n": 9, "forbid": 0.5}],
                         ids=_ids)
@pytest.mark.parametrize("travel_time", [False, True], ids=["distance", "travel_time"])
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "candidates"])
def test_the_kernel_and_hungarian_paths_give_the_same_regret(case, travel_time, sparse,
                                                              monkeypatch):
    monkeypatch.setattr(confidence, "SPARSE_MAX_SHARE", 1.0 if sparse else 0.0)
    p = _random_problem(np.random.default_rng(7), **case)
    cost = TravelTimeCost(np.array(p.speed_m_s)) if travel_time else DistanceCost()
    moments = expected_cost_sigma(p, cost)
    plan = hungarian(moments.mean)
    cfg = ConfidenceParams(samples=48, seed=3)
    a = plan_confidence(p, cost, plan, moments.mean, cfg, method="hungarian")
    b = plan_confidence(p, cost, plan, moments.mean, cfg, method="kernel")
    assert a is not None and b is not None and b.method == "kernel"
    assert a.regret is not None and b.regret is not None and a.regret > 0.0
    # The same optima, costed the same way from the same draws: the same bits.
    np.testing.assert_array_equal(a.draw_optima, b.draw_optima)
    np.testing.assert_array_equal(a.draw_plan_cost, b.draw_plan_cost)
    np.testing.assert_array_equal(a.draw_optimum_cost, b.draw_optimum_cost)
    assert a.regret == b.regret and a.regret_se == b.regret_se
    np.testing.assert_array_equal(a.vehicle_regret, b.vehicle_regret)


@pytest.mark.parametrize("method", ["hungarian", "kernel"])
@pytest.mark.parametrize("uncertain_task", [False, True])
def test_the_regret_is_zero_when_every_position_is_certain(method, uncertain_task):
    rng = np.random.default_rng(5)
    vs = [Vehicle(id=f"v{i}", position_m=rng.uniform(0, 100, 2), covariance_m2=np.zeros((2, 2)))
          for i in range(9)]
    ts = [Task(id=f"t{j}", position_m=rng.uniform(0, 100, 2),
               covariance_m2=np.zeros((2, 2)) if uncertain_task else None) for j in range(7)]
    p = Problem.build(vs, ts)
    moments = expected_cost_sigma(p, DistanceCost())
    c = plan_confidence(p, DistanceCost(), hungarian(moments.mean), moments.mean,
                        method=method)
    assert c is not None and c.vehicle_regret is not None
    assert c.p_plan_optimal == 1.0
    assert c.regret == 0.0 and c.regret_se == 0.0
    assert (c.vehicle_regret == 0.0).all()


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def _pdf(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def _positive_part_mean(mu: float, sigma: float) -> float:
    """E[X⁺] for X ~ N(mu, sigma²)."""
    return sigma * _pdf(mu / sigma) + mu * _phi(mu / sigma)


@pytest.mark.parametrize("method", ["hungarian", "kernel"])
def test_a_vehicle_between_two_tasks_regrets_what_the_normal_says(method):
    # One vehicle at x = 1 (σ = 2 along x), tasks at x = ±5; the plan is the right one. The
    # optimum takes the left when x < 0, saving |x − 5| − |x + 5| = −2x (10 beyond x = −5):
    # regret = 2 E[(−x)⁺] − 2 E[(−x − 5)⁺] = 0.7897 m.
    p = Problem.build([Vehicle(id="a", position_m=[1.0, 0.0], covariance_m2=np.diag([4.0, 0.0]))],
                      [Task(id="left", position_m=[-5.0, 0.0]),
                       Task(id="right", position_m=[5.0, 0.0])])
    truth = 2.0 * _positive_part_mean(-1.0, 2.0) - 2.0 * _positive_part_mean(-6.0, 2.0)
    c = plan_confidence(p, DistanceCost(), np.array([1]), np.array([[5.0, 5.0]]),
                        ConfidenceParams(samples=20_000, seed=2), method=method)
    assert c is not None and c.regret is not None and c.regret_se is not None
    assert c.regret == pytest.approx(truth, abs=4.0 * c.regret_se)
    assert c.regret_se < 0.02
    # The other plan, from the same draws: it regrets whenever x > 0, 2x (10 beyond x = 5).
    other = 2.0 * _positive_part_mean(1.0, 2.0) - 2.0 * _positive_part_mean(-4.0, 2.0)
    r = c.plan_regret(np.array([0]))
    assert r.standard_error is not None and r.unit == "m"
    assert r.total == pytest.approx(other, abs=4.0 * r.standard_error)
    assert c.plan_regret(np.array([1])).total == c.regret


def test_the_regret_grows_with_the_contested_vehicles_uncertainty():
    # Four vehicles in a row under four tasks; the second's σ grows, the others' stays small.
    tasks = [Task(id=f"t{j}", position_m=[10.0 * j + 4.0, 3.0]) for j in range(4)]
    totals, shares = [], []
    for sigma in (0.5, 2.0, 4.0, 8.0):
        vs = [Vehicle(id=f"v{i}", position_m=[10.0 * i, 0.0],
                      covariance_m2=np.eye(2) * (sigma**2 if i == 1 else 0.25)) for i in range(4)]
        d = solve(Problem.build(vs, tasks))
        assert d.confidence is not None and d.confidence.vehicle_regret is not None
        totals.append(d.expected_regret)
        shares.append(float(d.confidence.vehicle_regret[1]))
    assert totals == sorted(totals) and totals[0] < 0.1 * totals[-1]
    assert shares == sorted(shares)


def test_a_vehicle_the_plan_leaves_without_a_task_has_a_share_of_no_more_than_zero():
    # a at x = -3, b at x = +4 (σ = 2 along x), one task at 0: a is planned. Where b is nearer
    # the optimum gives it the task: a's share is what a's leg costs then, b's minus b's leg.
    p = Problem.build([Vehicle(id="a", position_m=[-3.0, 0.0], covariance_m2=np.diag([4.0, 0.0])),
                       Vehicle(id="b", position_m=[4.0, 0.0], covariance_m2=np.diag([4.0, 0.0]))],
                      [Task(id="t", position_m=[0.0, 0.0])])
    d = solve(p, config=PolicyConfig(confidence=ConfidenceParams(samples=4000, seed=2)))
    c = d.confidence
    assert c is not None and c.vehicle_regret is not None and c.regret is not None
    assert d.assignment == {"a": "t", "b": None}
    assert c.vehicle_regret[0] > 0.0 > c.vehicle_regret[1]
    assert c.vehicle_regret.sum() == pytest.approx(c.regret)
    veh, _ = sample_positions(p, np.random.default_rng(2), 4000, sampling="latin-hypercube")
    xa, xb = np.abs(veh[:, 0, 0]), np.abs(veh[:, 1, 0])
    b_wins = xb < xa
    assert c.vehicle_regret[0] == pytest.approx(float((xa * b_wins).mean()), rel=1e-9)
    assert c.vehicle_regret[1] == pytest.approx(float((-xb * b_wins).mean()), rel=1e-9)
    assert [o.regret for o in d.vehicles] == c.vehicle_regret.tolist()


def test_a_vehicle_whose_every_pair_is_forbidden_regrets_nothing():
    vs = [Vehicle(id=f"v{i}", position_m=[10.0 * i, 0.0], covariance_m2=np.eye(2) * 25.0)
          for i in range(3)]
    ts = [Task(id=f"t{j}", position_m=[10.0 * j, 5.0]) for j in range(3)]
    p = Problem.build(vs, ts, forbidden=[("v0", "t0"), ("v0", "t1"), ("v0", "t2"), ("v1", "t1")])
    d = solve(p)
    c = d.confidence
    assert c is not None and c.vehicle_regret is not None and c.regret is not None
    assert d.assignment["v0"] is None and c.vehicle_regret[0] == 0.0
    veh, task = sample_positions(p, np.random.default_rng(0), 128, sampling="latin-hypercube")
    total, _ = _brute_force(p, veh, task, None, d.task_of_vehicle)
    assert c.regret == pytest.approx(float(total.mean()), rel=1e-9, abs=1e-12)
    # A plan with a forbidden pair costs +inf: said so, not a number.
    r = c.plan_regret(np.array([0, 0, 2]))
    assert r.total == math.inf and r.standard_error is None
    assert d.to_json()["expected_regret"] == c.regret


class _Manhattan:
    """A cost model of ours the regret knows nothing about (the generic path)."""

    name = "manhattan"

    def __call__(self, vehicle_pos_m: np.ndarray, task_pos_m: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.abs(vehicle_pos_m[..., :, None, :] - task_pos_m[..., None, :, :]).sum(-1)
        return out


@pytest.mark.parametrize("model", ["distance", "travel_time", "detour", "other"])
@pytest.mark.parametrize("uncertain", [True, False], ids=["uncertain-tasks", "tasks-known"])
@pytest.mark.parametrize("sampling", ["independent", "latin-hypercube"])
def test_the_draws_pair_costs_are_the_cost_models_own_bits(model, uncertain, sampling):
    p = _random_problem(np.random.default_rng(3), 9, 11, uncertain=uncertain, forbid=0.1)
    speed = np.array(p.speed_m_s)
    base = TravelTimeCost(speed) if model == "travel_time" else DistanceCost()
    cost = {"detour": DetourCost(base, np.random.default_rng(1).uniform(0, 30, (9, 11))),
            "other": _Manhattan()}.get(model, base)
    veh, task = sample_positions(p, np.random.default_rng(8), 40, sampling=sampling)
    full = cost_at(cost, p, veh, task)  # (40, 9, 11), +inf forbidden
    plans = np.random.default_rng(2).integers(-1, 11, (3, 40, 9))
    want = np.where(plans >= 0, np.take_along_axis(
        full[None], np.maximum(plans, 0)[..., None], axis=3)[..., 0], 0.0)
    # Tasks known exactly are passed once, (n, d), as plan_confidence keeps them.
    at = task if uncertain else p.task_mean_m
    np.testing.assert_array_equal(draw_pair_cost(p, cost, veh, at, plans), want)
    np.testing.assert_array_equal(draw_pair_cost(p, cost, veh, at, plans[1]), want[1])
    np.testing.assert_array_equal(draw_pair_cost(p, cost, veh, at, plans[0, 5]),
                                  np.where(plans[0, 5] >= 0, np.take_along_axis(
                                      full, np.maximum(plans[0, 5], 0)[None, :, None],
                                      axis=2)[..., 0], 0.0))
    moments = expected_cost_sigma(p, cost)
    c = plan_confidence(p, cost, hungarian(moments.mean), moments.mean,
                        ConfidenceParams(samples=32))
    assert c is not None and c.regret is not None and c.regret >= 0.0
    assert c.cost_unit == {"travel_time": "s", "other": None}.get(model, "m")


def test_the_regret_in_the_decisions_json_and_when_the_estimate_is_off():
    p = _random_problem(np.random.default_rng(5), 5, 5, sigma=20.0)
    d = solve(p)
    c = d.confidence
    assert c is not None
    out = d.to_json(matrices=False)
    assert out["expected_regret"] == c.regret == d.expected_regret
    assert out["expected_regret_se"] == c.regret_se and out["regret_unit"] == "m"
    assert [v["regret"] for v in out["vehicles"]] == c.vehicle_regret.tolist()
    # Another plan's per-vehicle figures, from the same draws.
    other = d.task_of_vehicle[::-1].copy()
    r = d.regret_of(other)
    assert r is not None and r.total > c.regret  # the plan reversed is far dearer
    assert [o.regret for o in d.outcomes(other)] == r.per_vehicle.tolist()
    off = solve(p, config=PolicyConfig(confidence=ConfidenceParams(samples=0)))
    assert off.expected_regret is None and off.regret_of(other) is None
    j = off.to_json(matrices=False)
    assert j["expected_regret"] is None and j["regret_unit"] is None
    assert all(v["regret"] is None for v in j["vehicles"])
    with pytest.raises(InputError, match="task indices"):
        c.plan_regret(np.array([0, 1, 2, 3, 5]))
