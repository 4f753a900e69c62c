"""The calibrated confidence (alloc/confidence.py): the events it estimates and how.

Probabilities are checked against closed forms where a problem has one (a vehicle between two
tasks picks the nearer: Φ(μ/σ)); the kernel against one Hungarian solve per draw, draw by draw.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_alloc.alloc import Problem, Task, Vehicle, confidence, solve
from gcs_alloc.alloc.allocators import hungarian
from gcs_alloc.alloc.confidence import ConfidenceParams, plan_confidence
from gcs_alloc.alloc.costs import DistanceCost, TravelTimeCost
from gcs_alloc.alloc.expected import expected_cost_sigma, sample_positions
from gcs_alloc.alloc.policies import PolicyConfig
from gcs_alloc.errors import InputError


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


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


CASES = [
    {"m": 30, "n": 30}, {"m": 26, "n": 40}, {"m": 40, "n": 26}, {"m": 30, "n": 30, "d": 3, "uncertain": True},
    {"m": 30, "n": 30, "forbid": 0.3}, {"m": 6, "n": 9, "forbid": 0.5}, {"m": 5, "n": 5, "sigma": 30.0},
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}{v}" for k, v in c.items()))
@pytest.mark.parametrize("travel_time", [False, True], ids=["distance", "travel_time"])
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "candidates"])
def test_the_kernel_finds_the_same_optimum_as_hungarian_in_every_draw(case, travel_time, sparse,
                                                                      monkeypatch):
    monkeypatch.setattr(confidence, "SPARSE_MAX_SHARE", 1.0 if sparse else 0.0)
    p = _random_problem(np.random.default_rng(7), **case)
    cost = TravelTimeCost(np.array(p.speed_m_s)) if travel_time else DistanceCost()
    moments = expected_cost_sigma(p, cost)
    plan = hungarian(moments.mean)
    cfg = ConfidenceParams(samples=48, seed=3)
    a = plan_confidence(p, cost, plan, moments.mean, cfg, method="hungarian")
    b = plan_confidence(p, cost, plan, moments.mean, cfg, method="kernel")
    assert a is not None and b is not None
    assert b.method == "kernel" and a.method == "hungarian"
    np.testing.assert_array_equal(a.draw_optima, b.draw_optima)
    np.testing.assert_array_equal(a.pair_optimal, b.pair_optimal)
    known = ~np.isnan(b.cost_over)  # the kernel leaves pairs far from optimal unestimated
    np.testing.assert_array_equal(a.cost_over[known], b.cost_over[known])
    assert not np.isnan(b.cost_over_probability(plan)[plan >= 0]).any()
    assert a.p_plan_optimal == b.p_plan_optimal
    # Not a trivially agreeing case: the draws disagree with the plan somewhere.
    assert (a.draw_optima != plan[None, :]).any()


def test_a_vehicle_between_two_tasks_takes_the_nearer_with_the_normal_probability():
    # One vehicle at x = 1 with σ = 2 along x, tasks at x = -5 and +5: it takes the right one
    # exactly when its true x > 0, so P = Φ(1/2) = 0.691.
    p = Problem.build([Vehicle(id="a", position_m=[1.0, 0.0], covariance_m2=np.diag([4.0, 0.0]))],
                      [Task(id="left", position_m=[-5.0, 0.0]), Task(id="right", position_m=[5.0, 0.0])])
    d = solve(p, config=PolicyConfig(confidence=ConfidenceParams(samples=20_000, seed=1)))
    assert d.assignment == {"a": "right"}
    (o,) = d.vehicles
    se = math.sqrt(0.69 * 0.31 / 20_000)
    assert o.p_pair_optimal == pytest.approx(_phi(0.5), abs=4 * se)
    assert d.p_plan_optimal == o.p_pair_optimal
    assert d.confidence is not None
    assert d.confidence.pair_optimal[0].sum() == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["hungarian", "kernel"])
def test_an_event_that_turns_on_one_coordinate_is_within_one_draw_of_its_probability(method):
    # The same vehicle between two tasks, at the default 128 hypercube draws: its x takes one draw
    # from each of 128 equally likely strata, so the draws with x > 0 number 128 Φ(1/2) = 88.4
    # rounded down or up, for every seed: |p − Φ(1/2)| < 1/128. Independent draws' standard
    # error is 0.041; some of these 12 seeds would be 0.02 off.
    p = Problem.build([Vehicle(id="a", position_m=[1.0, 0.0], covariance_m2=np.diag([4.0, 1.0]))],
                      [Task(id="left", position_m=[-5.0, 0.0]), Task(id="right", position_m=[5.0, 0.0])])
    expected = np.array([[5.0, 5.0]])  # a stand-in: only the thresholds depend on it
    errors = {}
    for sampling in ("latin-hypercube", "independent"):
        errors[sampling] = [
            abs(plan_confidence(p, DistanceCost(), np.array([1]), expected,
                                ConfidenceParams(seed=seed, sampling=sampling),
                                method=method).p_plan_optimal - _phi(0.5))
            for seed in range(12)]
    assert max(errors["latin-hypercube"]) < 1 / 128
    assert max(errors["independent"]) > 2 / 128


def test_a_latin_hypercube_puts_one_draw_of_every_coordinate_in_every_stratum():
    from statistics import NormalDist

    vs = [Vehicle(id=f"v{i}", position_m=[10.0 * i, 0.0, 5.0], covariance_m2=np.eye(3) * 4.0)
          for i in range(3)]
    ts = [Task(id="t0", position_m=[0.0, 0.0, 0.0], covariance_m2=np.eye(3) * 9.0),
          Task(id="t1", position_m=[5.0, 5.0, 0.0])]
    p = Problem.build(vs, ts)
    veh, task = sample_positions(p, np.random.default_rng(4), 50, sampling="latin-hypercube")
    cdf = np.vectorize(NormalDist().cdf)
    z = np.concatenate([(veh - p.vehicle_mean_m) / 2.0, (task[:, :1] - p.task_mean_m[:1]) / 3.0],
                       axis=1)  # (50, 4, 3)
    strata = np.floor(cdf(z) * 50).astype(int).reshape(50, -1)
    assert (np.sort(strata, axis=0) == np.arange(50)[:, None]).all()
    assert (task[:, 1] == p.task_mean_m[1]).all()  # a certain task never moves
    # and not in the same order twice: the strata are shuffled per coordinate
    assert len({tuple(col) for col in strata.T}) == strata.shape[1]
    again, _ = sample_positions(p, np.random.default_rng(4), 50, sampling="latin-hypercube")
    assert again.tobytes() == veh.tobytes()


def test_the_normal_quantile_is_the_standard_librarys_to_the_bit():
    from statistics import NormalDist

    from gcs_alloc.alloc.expected import normal_quantile

    rng = np.random.default_rng(8)
    p = np.concatenate([rng.random(2000), 10.0 ** -rng.uniform(0, 300, 300),
                        1.0 - 10.0 ** -rng.uniform(1, 16, 300), [2.0**-53, 0.075, 0.5, 0.925]])
    ref = np.array([NormalDist().inv_cdf(x) for x in p])
    assert normal_quantile(p).tobytes() == ref.tobytes()


def test_an_unknown_sampling_is_refused_by_name():
    with pytest.raises(InputError, match="confidence.sampling: expected one of latin-hypercube, "
                                         "independent, got 'sobol'"):
        ConfidenceParams(sampling="sobol")
    p = _random_problem(np.random.default_rng(1), 3, 3)
    with pytest.raises(InputError, match="sampling: expected one of"):
        sample_positions(p, np.random.default_rng(0), 4, sampling="halton")


def test_independent_draws_are_logged_as_before_the_hypercube():
    # A log without "sampling" was decided from independent draws; a decision from them writes
    # the parameters such a log holds, and the hypercube is named.
    assert ConfidenceParams(samples=256, sampling="independent").to_dict() == {
        "samples": 256, "seed": 0, "cost_margin": 0.2}
    assert ConfidenceParams().to_dict()["sampling"] == "latin-hypercube"


def test_two_vehicles_for_one_task_the_unplanned_one_has_the_probability_of_no_task():
    # a at x = -3, b at x = +4 (σ = 2 each, along x); task at 0. The optimum gives the task to
    # whoever is nearer; a is planned. b gets no task unless it is nearer.
    p = Problem.build([Vehicle(id="a", position_m=[-3.0, 0.0], covariance_m2=np.diag([4.0, 0.0])),
                       Vehicle(id="b", position_m=[4.0, 0.0], covariance_m2=np.diag([4.0, 0.0]))],
                      [Task(id="t", position_m=[0.0, 0.0])])
    d = solve(p, config=PolicyConfig(confidence=ConfidenceParams(samples=20_000, seed=2)))
    a, b = d.vehicles
    assert a.task_id == "t" and b.task_id is None
    assert b.p_pair_optimal == pytest.approx(a.p_pair_optimal)
    assert b.p_cost_over is None and b.cost_threshold is None
    rng = np.random.default_rng(0)
    xa = -3.0 + 2.0 * rng.standard_normal(400_000)
    xb = 4.0 + 2.0 * rng.standard_normal(400_000)
    truth = float((np.abs(xa) < np.abs(xb)).mean())
    assert a.p_pair_optimal == pytest.approx(truth, abs=0.015)


def test_the_cost_over_probability_is_that_of_the_true_distance():
    # Vehicle 10 m from the task, σ = 2 along the line: cost ≈ |10 + 2z|; the threshold is
    # 1.2 × E[cost], so P(over) ≈ P(z > 0.2 · E/2) for the sign that moves away.
    p = Problem.build([Vehicle(id="a", position_m=[0.0, 0.0], covariance_m2=np.diag([4.0, 0.0]))],
                      [Task(id="t", position_m=[10.0, 0.0])])
    d = solve(p, config=PolicyConfig(confidence=ConfidenceParams(samples=20_000, seed=4)))
    (o,) = d.vehicles
    assert o.cost_threshold == pytest.approx(1.2 * o.expected_cost)
    z = (o.cost_threshold - 10.0) / 2.0
    assert o.p_cost_over == pytest.approx(1.0 - _phi(z), abs=0.01)
    # A larger margin makes it rarer.
    d2 = solve(p, config=PolicyConfig(
        confidence=ConfidenceParams(samples=20_000, seed=4, cost_margin=0.5)))
    assert d2.vehicles[0].p_cost_over < o.p_cost_over


def test_the_same_seed_gives_the_same_bits_and_another_seed_other_draws():
    p = _random_problem(np.random.default_rng(3), 8, 8, sigma=15.0)
    one = solve(p, config=PolicyConfig(confidence=ConfidenceParams(seed=11)))
    two = solve(p, config=PolicyConfig(confidence=ConfidenceParams(seed=11)))
    other = solve(p, config=PolicyConfig(confidence=ConfidenceParams(seed=12)))
    assert one.confidence is not None and two.confidence is not None
    assert other.confidence is not None
    assert one.confidence.pair_optimal.tobytes() == two.confidence.pair_optimal.tobytes()
    assert one.confidence.cost_over.tobytes() == two.confidence.cost_over.tobytes()
    assert not np.array_equal(one.confidence.pair_optimal, other.confidence.pair_optimal)
    assert one.params["confidence"] == {"samples": 128, "seed": 11, "cost_margin": 0.2,
                                        "sampling": "latin-hypercube"}


def test_forbidden_pairs_are_never_optimal_and_a_vehicle_with_none_left_is_sure_of_no_task():
    vs = [Vehicle(id=f"v{i}", position_m=[10.0 * i, 0.0], covariance_m2=np.eye(2) * 25.0)
          for i in range(3)]
    ts = [Task(id=f"t{j}", position_m=[10.0 * j, 5.0]) for j in range(3)]
    p = Problem.build(vs, ts, forbidden=[("v0", "t0"), ("v0", "t1"), ("v0", "t2"), ("v1", "t1")])
    d = solve(p)
    assert d.confidence is not None
    assert d.assignment["v0"] is None
    assert d.vehicles[0].p_pair_optimal == 1.0
    assert (d.confidence.pair_optimal[p.forbidden] == 0.0).all()
    assert np.isnan(d.confidence.cost_over[p.forbidden]).all()


def test_plan_probability_of_the_decided_plan_and_of_another():
    p = _random_problem(np.random.default_rng(5), 4, 4, sigma=20.0)
    d = solve(p)
    c = d.confidence
    assert c is not None
    assert c.plan_probability(d.task_of_vehicle) == d.p_plan_optimal
    # Every draw's optimum is some plan: the probabilities of the distinct ones sum to 1.
    plans = {tuple(row) for row in c.draw_optima.tolist()}
    assert sum(c.plan_probability(np.array(pl)) for pl in plans) == pytest.approx(1.0)


def test_no_samples_turns_the_estimate_off_and_bad_parameters_are_named():
    p = _random_problem(np.random.default_rng(5), 3, 3)
    d = solve(p, config=PolicyConfig(confidence=ConfidenceParams(samples=0)))
    assert d.confidence is None and d.p_plan_optimal is None
    assert all(o.p_pair_optimal is None and o.p_cost_over is None for o in d.vehicles)
    with pytest.raises(InputError, match="confidence.samples"):
        ConfidenceParams(samples=-1)
    with pytest.raises(InputError, match="confidence.cost_margin"):
        ConfidenceParams(cost_margin=float("nan"))
    moments = expected_cost_sigma(p, DistanceCost())
    with pytest.raises(InputError, match="plan: expected shape"):
        plan_confidence(p, DistanceCost(), np.array([0, 1]), moments.mean)


@pytest.mark.parametrize(("sigma", "k", "route"), [(1.5, 32, 0), (3.0, 8, 1), (12.0, 6, 2)],
                         ids=["certified", "rows-made-wide", "dense-fallback"])
def test_the_candidate_edges_kernel_is_exact_however_its_draws_are_certified(sigma, k, route,
                                                                             monkeypatch):
    # 60 × 60 at 13 m spacing: with σ = 1.5 m every draw is certified on its 32 candidate
    # columns per row; with σ = 3 m and 8 candidates, draws need a few rows given all their edges;
    # with σ = 12 m and only 6, more than the kernel widens, and draws go to the dense kernel.
    from gcs_alloc.alloc.confidence import _optima_kernel

    monkeypatch.setattr(confidence, "SPARSE_MAX_SHARE", 1.0)
    rng = np.random.default_rng(9)
    p = _random_problem(rng, 60, 60, sigma=sigma)
    cost = DistanceCost()
    moments = expected_cost_sigma(p, cost)
    veh, task = sample_positions(p, np.random.default_rng(1), 32)
    thr = 1.2 * moments.mean
    sparse, over_s, how = _optima_kernel(p, np.ones(60), moments.mean, veh, task, thr,
                                         candidates=k, adapt=False)
    monkeypatch.setattr(confidence, "SPARSE_MAX_SHARE", 0.0)
    full, over_d, how_d = _optima_kernel(p, np.ones(60), moments.mean, veh, task, thr)
    assert how_d.tolist() == [0, 0, 32] and how.sum() == 32
    np.testing.assert_array_equal(sparse, full)
    known = ~np.isnan(over_s)
    np.testing.assert_array_equal(over_s[known], over_d[known])
    # The route under test is the one most draws took.
    assert how.argmax() == route
    if route < 2:
        assert how[route + 1:].sum() == 0
    assert (full != hungarian(moments.mean)[None, :]).any()
    costs = np.linalg.norm(veh[:, :, None, :] - task[:, None, :, :], axis=-1)
    for s in range(32):
        np.testing.assert_array_equal(sparse[s], hungarian(costs[s]))


def test_an_uncertain_task_close_to_its_vehicle_has_a_cost_spread_not_zero():
    # κ = 3 − 4 makes the centre weight negative: the weighted variance came out negative and
    # was clipped to 0 (std 0 where Monte Carlo gives ~3 m).
    from gcs_alloc.alloc.expected import expected_cost_monte_carlo

    p = Problem.build([Vehicle(id="a", position_m=[0.0, 0.0], covariance_m2=np.eye(2) * 16.0)],
                      [Task(id="t", position_m=[0.5, 0.3], covariance_m2=np.eye(2) * 9.0)])
    sigma = expected_cost_sigma(p, DistanceCost()).std[0, 0]
    mc = expected_cost_monte_carlo(p, DistanceCost(), 100_000, np.random.default_rng(0)).std[0, 0]
    assert 0.5 * mc < sigma < 1.5 * mc


def test_the_plan_solved_with_its_duals_is_hungarians_also_among_tied_optima():
    # The expected policy takes its plan from the same solve as the kernel's warm start where it
    # can; it must be the plan hungarian() would have chosen, ties included.
    from gcs_alloc.alloc.confidence import optimum_with_duals

    rng = np.random.default_rng(11)
    p = _random_problem(rng, 30, 30)
    for trial in range(200):
        n = 30
        cost = (rng.integers(0, 3, size=(n, n)).astype(float) if trial % 2
                else rng.uniform(0, 50, size=(n, n)))
        duals = optimum_with_duals(DistanceCost(), cost)
        assert duals is not None
        col4row, u, v = duals
        np.testing.assert_array_equal(col4row, hungarian(cost))
        assert (cost - u[:, None] - v[None, :] >= -1e-9).all()
        assert np.allclose(cost[np.arange(n), col4row], u + v[col4row])
    # Where the kernel would not run on E[c] itself, the allocator decides alone.
    assert optimum_with_duals(DistanceCost(), np.ones((30, 31))) is None
    assert optimum_with_duals(DistanceCost(), np.where(np.eye(30) > 0, np.inf, 1.0)) is None
    assert optimum_with_duals(DistanceCost(), np.ones((5, 5))) is None
    for policy in ("expected", "mean"):
        d = solve(p, policy)
        assert d.task_of_vehicle.tolist() == hungarian(
            d.expected_cost if policy == "expected" else
            np.linalg.norm(p.vehicle_mean_m[:, None] - p.task_mean_m[None], axis=-1)).tolist()


@pytest.mark.parametrize("shape", [(1, 1), (1, 3), (3, 1), (2, 5), (7, 2)])
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "candidates"])
def test_the_kernel_handles_the_smallest_and_thinnest_problems(shape, sparse, monkeypatch):
    # One vehicle, one task, or far more of one than the other: the candidate path must not ask
    # for more candidates than a row has columns.
    monkeypatch.setattr(confidence, "SPARSE_MAX_SHARE", 1.0 if sparse else 0.0)
    m, n = shape
    rng = np.random.default_rng(m * 10 + n)
    p = Problem.build([Vehicle(id=f"v{i}", position_m=rng.uniform(0, 20, 2),
                               covariance_m2=np.eye(2) * 9.0) for i in range(m)],
                      [Task(id=f"t{j}", position_m=rng.uniform(0, 20, 2)) for j in range(n)])
    moments = expected_cost_sigma(p, DistanceCost())
    plan = hungarian(moments.mean)
    cfg = ConfidenceParams(samples=64, seed=5)
    a = plan_confidence(p, DistanceCost(), plan, moments.mean, cfg, method="hungarian")
    b = plan_confidence(p, DistanceCost(), plan, moments.mean, cfg, method="kernel")
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.draw_optima, b.draw_optima)
    assert a.p_plan_optimal == b.p_plan_optimal
