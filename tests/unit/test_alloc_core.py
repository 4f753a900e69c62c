"""The allocation core: sigma points, framework, policies, allocators, validation."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints, unscented_transform

from gcs_alloc.alloc import (
    POLICIES,
    PolicyConfig,
    Problem,
    SigmaKind,
    SigmaParams,
    Task,
    Vehicle,
    greedy,
    hungarian,
    make_cost,
    solve,
)
from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.expected import expected_cost_monte_carlo, expected_cost_sigma
from gcs_alloc.alloc.framework import (
    assignment_covariance,
    interpretation_matrix,
    propagate_allocation,
)
from gcs_alloc.alloc.sigma import stacked_sigma_points
from gcs_alloc.errors import InputError

PAPER_COV = np.eye(2) * 1.25


def paper_problem(tasks: list[tuple[float, float]], drones: list[tuple[float, float]]) -> Problem:
    return Problem.build(
        [Vehicle(id=f"D{i + 1}", position_m=np.array(p), covariance_m2=PAPER_COV)
         for i, p in enumerate(drones)],
        [Task(id=f"T{i + 1}", position_m=np.array(p)) for i, p in enumerate(tasks)],
    )


SCENARIO_1 = paper_problem([(9, 14), (1, 1), (0, 38), (18, 3)],
                           [(10, 15), (2, 2), (0, 40), (20, 4)])
SCENARIO_2 = paper_problem([(5, 5), (2.5, 10), (10, 5), (5, 3)],
                           [(1, 5), (2, 2), (9, 9), (8, 4)])


def vehicles(points: list[list[float]], cov: np.ndarray | None = None) -> list[Vehicle]:
    c = np.eye(len(points[0])) if cov is None else cov
    return [Vehicle(id=f"v{i}", position_m=np.array(p, float), covariance_m2=c)
            for i, p in enumerate(points)]


def tasks(points: list[list[float]]) -> list[Task]:
    return [Task(id=f"t{j}", position_m=np.array(p, float)) for j, p in enumerate(points)]


# --- sigma points -------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [
    SigmaParams(),
    SigmaParams(kind=SigmaKind.JULIER, kappa=1.0),
    SigmaParams(kind=SigmaKind.MERWE, alpha=1.0, beta=2.0, kappa=0.0),
    SigmaParams(kind=SigmaKind.MERWE, alpha=0.3, beta=2.0, kappa=0.0),
])
def test_sigma_points_of_a_linear_function_reproduce_mean_and_covariance(params):
    rng = np.random.default_rng(3)
    covs = []
    for _ in range(3):
        a = rng.normal(size=(2, 2))
        covs.append(a @ a.T + 0.1 * np.eye(2))
    prob = Problem.build(
        [Vehicle(id=f"v{i}", position_m=rng.normal(size=2) * 10, covariance_m2=c)
         for i, c in enumerate(covs)],
        [Task(id="t", position_m=np.zeros(2), covariance_m2=np.diag([2.0, 0.5]))],
    )
    pts = stacked_sigma_points(prob, params)
    # A linear map of the stacked state: y = A x.
    x = np.concatenate([pts.vehicle_pos_m.reshape(len(pts.wm), -1), pts.task_pos_m[:, 0, :]], axis=1)
    a = rng.normal(size=(4, x.shape[1]))
    y = x @ a.T
    mean, cov = unscented_transform(y, pts.wm, pts.wc)
    true_mean = a @ np.concatenate([prob.vehicle_mean_m.ravel(), prob.task_mean_m[0]])
    big = np.zeros((8, 8))
    for i, c in enumerate(covs):
        big[2 * i:2 * i + 2, 2 * i:2 * i + 2] = c
    big[6:, 6:] = np.diag([2.0, 0.5])
    np.testing.assert_allclose(mean, true_mean, atol=1e-9)
    # Merwe's beta only changes the centre's covariance weight, which multiplies a zero deviation
    # for a linear function, so the covariance is exact for every family.
    np.testing.assert_allclose(cov, a @ big @ a.T, rtol=1e-9, atol=1e-9)


def test_stacked_sigma_points_equal_filterpy_on_the_full_covariance():
    prob = SCENARIO_2
    pts = stacked_sigma_points(prob, SigmaParams())
    ref = JulierSigmaPoints(8, kappa=-5.0)
    sig = ref.sigma_points(prob.vehicle_mean_m.ravel(), np.kron(np.eye(4), PAPER_COV))
    np.testing.assert_allclose(pts.vehicle_pos_m.reshape(17, 8), sig)
    np.testing.assert_allclose(pts.wm, ref.Wm)
    merwe = stacked_sigma_points(prob, SigmaParams(kind=SigmaKind.MERWE, alpha=0.5, kappa=1.0))
    refm = MerweScaledSigmaPoints(8, alpha=0.5, beta=2.0, kappa=1.0)
    np.testing.assert_allclose(merwe.vehicle_pos_m.reshape(17, 8),
                               refm.sigma_points(prob.vehicle_mean_m.ravel(),
                                                 np.kron(np.eye(4), PAPER_COV)))
    np.testing.assert_allclose(merwe.wc, refm.Wc)


def test_singular_covariance_works_with_every_policy():
    # One vehicle known exactly, one known exactly on one axis: Cholesky would fail on both.
    prob = Problem.build(
        [Vehicle(id="a", position_m=np.array([0.0, 0.0]), covariance_m2=np.zeros((2, 2))),
         Vehicle(id="b", position_m=np.array([10.0, 0.0]), covariance_m2=np.diag([4.0, 0.0])),
         Vehicle(id="c", position_m=np.array([0.0, 10.0]), covariance_m2=np.array([[1, 1], [1, 1.0]]))],
        tasks([[1, 0], [9, 0], [0, 9]]),
    )
    for policy in POLICIES:
        d = solve(prob, policy, config=PolicyConfig(samples=2000))
        assert d.assignment == {"a": "t0", "b": "t1", "c": "t2"}, policy
    # The exactly known vehicle has zero cost spread.
    d = solve(prob, "expected")
    assert d.cost_std[0, 0] == pytest.approx(0.0, abs=1e-12)


# --- the framework -------------------------------------------------------------------------------

def test_gamma_s_is_doubly_stochastic_with_nonnegative_weights():
    params = SigmaParams(kind=SigmaKind.JULIER, kappa=1.0)  # W0 = 1/(L+1) > 0
    res = propagate_allocation(SCENARIO_2, DistanceCost(), params)
    assert np.all(res.wm >= 0)
    np.testing.assert_allclose(res.gamma_s.sum(axis=0), 1.0)
    np.testing.assert_allclose(res.gamma_s.sum(axis=1), 1.0)
    # With non-negative weights summing to 1, Σs = Γs(1 − Γs) exactly.
    np.testing.assert_allclose(res.sigma_s, res.gamma_s * (1 - res.gamma_s), atol=1e-12)
    q = interpretation_matrix(res.gamma_s, res.sigma_s)
    supported = res.gamma_s > 1e-9
    np.testing.assert_allclose(q[supported], 1 - res.gamma_s[supported])


def test_sigma_s_is_the_diagonal_of_the_full_covariance_in_paper_order():
    res = propagate_allocation(SCENARIO_2, DistanceCost(), SigmaParams())
    p = assignment_covariance(res)
    diag = np.diag(p).reshape(4, 4, order="F")
    np.testing.assert_allclose(diag, res.sigma_s, atol=1e-12)
    np.testing.assert_allclose(p, p.T)


def test_paper_gamma0_of_scenario_2():
    d = solve(SCENARIO_2, "mean")
    expected = np.array([[0, 1, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0], [1, 0, 0, 0]], float)
    np.testing.assert_array_equal(d.gamma0, expected)
    assert d.assignment == {"D1": "T2", "D2": "T4", "D3": "T3", "D4": "T1"}


@pytest.mark.parametrize("policy", POLICIES)
def test_scenario_1_every_policy_sends_vehicle_i_to_task_i(policy):
    d = solve(SCENARIO_1, policy, config=PolicyConfig(samples=5000))
    assert d.assignment == {f"D{i}": f"T{i}" for i in range(1, 5)}


def test_interpretation_rule_gives_the_papers_gamma_f_from_its_printed_matrices():
    gamma_s = np.array([[1, -0.2, 0, 0.2], [0.7, 0, 0, 0.3], [0.2, 1.2, -0.3, 0],
                        [-0.8, 0, 1.3, 0.5]])
    sigma_s = np.array([[0.8, 1.0, 0, 0.1], [0.4, 0, 0, 0.4], [0.1, 1.0, 1.1, 0],
                        [1.4, 0, 1.1, 0.3]])
    q = interpretation_matrix(gamma_s, sigma_s)
    assert np.all(np.isfinite(q)) and np.all(q >= 0)
    chosen = hungarian(q)
    # Paper: D1→T4, D2→T1, D3→T2, D4→T3.
    assert chosen.tolist() == [3, 0, 1, 2]


def test_interpretation_uses_unsupported_pairs_only_when_nothing_else_works():
    # Row 1 has support only where row 0 has it: one vehicle must take an unsupported pair.
    gamma_s = np.array([[1.0, 0.0], [1.0, 0.0]])
    sigma_s = np.zeros((2, 2))
    q = interpretation_matrix(gamma_s, sigma_s)
    assert q[0, 1] > q[0, 0] and q[1, 1] > q[1, 0]
    assert sorted(hungarian(q).tolist()) == [0, 1]
    # Negative variance (a negative weight's artefact) is taken as zero, never as a bonus.
    q2 = interpretation_matrix(np.array([[0.5, 0.5], [0.5, 0.5]]),
                               np.array([[-3.0, 0.1], [0.1, 0.1]]))
    assert q2[0, 0] == 0.0


def test_framework_is_allocator_agnostic():
    res_h = propagate_allocation(SCENARIO_2, DistanceCost(), SigmaParams(), hungarian)
    res_g = propagate_allocation(SCENARIO_2, DistanceCost(), SigmaParams(), greedy)
    # Greedy solves every sigma point too, and its Γs differs from Hungarian's on this scenario.
    assert res_g.point_assignments.shape == res_h.point_assignments.shape
    np.testing.assert_allclose(res_g.gamma_s.sum(axis=1), res_g.wm.sum())
    assert not np.allclose(res_g.gamma_s, res_h.gamma_s)
    d = solve(SCENARIO_2, "paper", config=PolicyConfig(allocator="greedy"))
    assert sorted(d.assignment.values()) == ["T1", "T2", "T3", "T4"]
    # Any callable will do as f_TA: here one that counts its calls.
    calls = []

    def counting(cost):
        calls.append(cost.shape)
        return hungarian(cost)

    d = solve(SCENARIO_2, "expected", allocator=counting)
    assert d.params["allocator"] == "custom"
    assert len(calls) == 1 + 1  # Γ0 and the expected-cost solve: no framework unless asked
    assert d.gamma_s is None and d.sigma_s is None
    calls.clear()
    d = solve(SCENARIO_2, "expected", allocator=counting, config=PolicyConfig(framework=True))
    assert len(calls) == 1 + 17 + 1  # Γ0, the 2L+1 sigma points (L = 8), the expected-cost solve
    assert d.gamma_s is not None and d.params["framework"] is True


# --- allocators ----------------------------------------------------------------------------------

def test_greedy_is_not_optimal_but_valid():
    c = np.array([[1.0, 2.0], [2.0, 100.0]])
    assert greedy(c).tolist() == [0, 1]
    assert hungarian(c).tolist() == [1, 0]


def test_rectangular_more_tasks_than_vehicles():
    prob = Problem.build(vehicles([[0, 0], [10, 0]]), tasks([[9, 0], [50, 50], [1, 0]]))
    for policy in POLICIES:
        d = solve(prob, policy, config=PolicyConfig(samples=1000, framework=True))
        assert d.assignment == {"v0": "t2", "v1": "t0"}
        assert d.gamma_s is not None and d.gamma_s.shape == (2, 3)
        assert d.confidence is not None and d.confidence.pair_optimal.shape == (2, 3)
        assert d.confidence.cost_over.shape == (2, 3)
        # A vehicle's row sums to P(the optimum gives it a task): 1 with more tasks than vehicles.
        np.testing.assert_allclose(d.confidence.pair_optimal.sum(axis=1), 1.0)


def test_rectangular_more_vehicles_than_tasks():
    prob = Problem.build(vehicles([[0, 0], [10, 0], [100, 100]]), tasks([[9, 0], [1, 0]]))
    for policy in POLICIES:
        d = solve(prob, policy, config=PolicyConfig(samples=1000))
        assert d.assignment == {"v0": "t1", "v1": "t0", "v2": None}
        assert d.total_expected_cost == pytest.approx(
            d.expected_cost[0, 1] + d.expected_cost[1, 0])


def test_forbidden_pairs_are_never_assigned():
    prob = Problem.build(vehicles([[0, 0], [10, 0]]), tasks([[1, 0], [9, 0]]),
                         forbidden=[("v0", "t0")])
    for policy in POLICIES:
        d = solve(prob, policy, config=PolicyConfig(samples=1000))
        assert d.assignment == {"v0": "t1", "v1": "t0"}, policy


def test_a_vehicle_with_every_task_forbidden_gets_none_and_blocks_nobody():
    prob = Problem.build(vehicles([[0, 0], [10, 0]]), tasks([[1, 0], [9, 0]]),
                         forbidden=[("v0", "t0"), ("v0", "t1")])
    for policy in POLICIES:
        d = solve(prob, policy, config=PolicyConfig(samples=1000))
        assert d.assignment == {"v0": None, "v1": "t1"}, policy


def test_3d_problem():
    prob = Problem.build(vehicles([[0, 0, 0], [0, 0, 50]], cov=np.diag([1, 1, 4.0])),
                         tasks([[0, 0, 45], [1, 1, 1]]))
    for policy in POLICIES:
        assert solve(prob, policy, config=PolicyConfig(samples=1000)).assignment == {
            "v0": "t1", "v1": "t0"}


def test_travel_time_cost_uses_each_vehicles_speed():
    vs = [Vehicle(id="slow", position_m=np.array([0.0, 0.0]), covariance_m2=np.eye(2), speed_m_s=1.0),
          Vehicle(id="fast", position_m=np.array([1.0, 0.0]), covariance_m2=np.eye(2), speed_m_s=20.0)]
    prob = Problem.build(vs, tasks([[0, 2], [100, 0]]))
    # By distance, "fast" (closer to the far task) goes far; by time, fast goes far anyway, but
    # the expected cost is in seconds.
    d = solve(prob, "expected", cost=make_cost("travel_time", prob))
    assert d.params["cost"] == "travel_time"
    assert d.assignment == {"slow": "t0", "fast": "t1"}
    assert d.expected_cost[1, 1] == pytest.approx(99 / 20, rel=0.01)
    with pytest.raises(InputError, match="no speed_m_s"):
        make_cost("travel_time", Problem.build(vehicles([[0, 0]]), tasks([[1, 1]])))


# --- expected cost --------------------------------------------------------------------------------

def test_sigma_expected_cost_is_close_to_monte_carlo():
    rng = np.random.default_rng(11)
    prob = Problem.build(
        [Vehicle(id=f"v{i}", position_m=rng.uniform(0, 20, 2), covariance_m2=np.diag(rng.uniform(0.5, 6, 2)))
         for i in range(5)],
        [Task(id=f"t{j}", position_m=rng.uniform(0, 20, 2),
              covariance_m2=np.eye(2) * 2.0 if j % 2 else None) for j in range(5)],
    )
    ut = expected_cost_sigma(prob, DistanceCost())
    mc = expected_cost_monte_carlo(prob, DistanceCost(), 200_000, np.random.default_rng(0))
    np.testing.assert_allclose(ut.mean, mc.mean, rtol=0.05, atol=0.1)
    np.testing.assert_allclose(ut.std, mc.std, rtol=0.25, atol=0.2)


def test_monte_carlo_policy_is_reproducible_from_its_seed():
    cfg = PolicyConfig(samples=3000, seed=42)
    a = solve(SCENARIO_2, "monte-carlo", config=cfg)
    b = solve(SCENARIO_2, "monte-carlo", config=cfg)
    np.testing.assert_array_equal(a.expected_cost, b.expected_cost)
    c = solve(SCENARIO_2, "monte-carlo", config=PolicyConfig(samples=3000, seed=43))
    assert not np.array_equal(a.expected_cost, c.expected_cost)


def test_decision_reports_confidence_and_costs():
    d = solve(SCENARIO_1, "expected")
    out = d.to_json()
    assert out["policy"] == "expected"
    for row in out["vehicles"]:
        assert 0.0 <= row["p_pair_optimal"] <= 1.0 and 0.0 <= row["p_cost_over"] <= 1.0
        assert row["cost_threshold"] == pytest.approx(1.2 * row["expected_cost"])
        assert row["expected_cost"] > 0 and row["cost_std"] > 0
        assert row["weight_share"] is None  # Γs only where the framework ran
    assert out["gamma_s"] is None and out["sigma_s"] is None
    # Scenario 1 is unambiguous: the clairvoyant optimum is the plan in every draw.
    assert all(o.p_pair_optimal == 1.0 for o in d.vehicles) and out["p_plan_optimal"] == 1.0
    # Its costs still vary: each runs over its threshold in some draws, not in most.
    assert all(0.0 < o.p_cost_over < 0.5 for o in d.vehicles)  # type: ignore[operator]
    assert out["total_expected_cost"] == pytest.approx(sum(r["expected_cost"] for r in out["vehicles"]))
    # Where the framework ran, its Γs agrees too (every sigma point), reported as weight_share.
    f = solve(SCENARIO_1, "expected", config=PolicyConfig(framework=True))
    assert all(o.weight_share == pytest.approx(1.0) for o in f.vehicles)
    assert f.assignment == d.assignment
    # The paper policy decides from Γs, so it always runs the framework.
    assert solve(SCENARIO_1, "paper").gamma_s is not None


# --- validation -----------------------------------------------------------------------------------

@pytest.mark.parametrize("build, message", [
    (lambda: Problem.build([], tasks([[0, 0]])), "fleet is empty"),
    (lambda: Problem.build(vehicles([[0, 0]]), []), "task list is empty"),
    (lambda: Problem.build(vehicles([[np.nan, 0]]), tasks([[0, 0]])), "v0.*NaN or inf"),
    (lambda: Problem.build(vehicles([[0, 0]]), tasks([[np.inf, 0]])), "t0.*NaN or inf"),
    (lambda: Problem.build(vehicles([[0, 0]], cov=np.array([[1, 0.5], [0, 1.0]])), tasks([[0, 0]])),
     "v0.*not symmetric"),
    (lambda: Problem.build(vehicles([[0, 0]], cov=np.array([[1, 2], [2, 1.0]])), tasks([[0, 0]])),
     "v0.*not positive semi-definite"),
    (lambda: Problem.build(vehicles([[0, 0]], cov=np.eye(3)), tasks([[0, 0]])), "v0.*shape"),
    (lambda: Problem.build(vehicles([[0, 0]]), tasks([[0, 0, 0]])), "t0.*3-D"),
    (lambda: Problem.build(vehicles([[0, 0], [1, 1, 1]]), tasks([[0, 0]])), "v1.*3-D"),
    (lambda: Problem.build(vehicles([[0, 0], [1, 1]]) + vehicles([[2, 2]]), tasks([[0, 0]])),
     "duplicate vehicle id 'v0'"),
    (lambda: Problem.build(vehicles([[0, 0]]), tasks([[0, 0], [1, 1]]) + tasks([[2, 2]])),
     "duplicate task id 't0'"),
    (lambda: Problem.build(vehicles([[0, 0]], cov=np.array([[np.nan, 0], [0, 1]])), tasks([[0, 0]])),
     "v0.*NaN"),
    (lambda: Problem.build(vehicles([[0, 0]]), tasks([[0, 0]]), forbidden=[("x", "t0")]),
     "unknown vehicle id 'x'"),
    (lambda: solve(SCENARIO_1, "bogus"), "unknown policy 'bogus'"),
])
def test_bad_input_is_refused_with_an_error_naming_the_item(build, message):
    with pytest.raises(InputError, match=message):
        build()


def test_covariance_psd_within_tolerance_is_accepted_and_clipped():
    tiny = -1e-12
    prob = Problem.build(vehicles([[0, 0]], cov=np.diag([1.0, tiny])), tasks([[1, 1]]))
    assert np.linalg.eigvalsh(prob.vehicle_cov_m2[0]).min() >= 0.0


def test_results_are_bit_for_bit_reproducible():
    a = solve(SCENARIO_2, "paper").to_json()
    b = solve(SCENARIO_2, "paper").to_json()
    assert a == b
