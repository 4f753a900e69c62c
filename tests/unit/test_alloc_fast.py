"""The fast path of the framework gives the naive loop's answers, sigma point by sigma point."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from gcs_alloc.alloc import Problem, SigmaKind, SigmaParams, Task, Vehicle
from gcs_alloc.alloc.costs import DistanceCost
from gcs_alloc.alloc.fast import lsap_with_duals
from gcs_alloc.alloc.framework import cost_at, propagate_allocation
from gcs_alloc.alloc.sigma import stacked_sigma_points
from gcs_alloc.errors import InputError


@dataclass(frozen=True)
class RoundedDistance:
    """Distance rounded to whole metres: plenty of ties between assignments."""

    @property
    def name(self) -> str:
        return "rounded"

    def __call__(self, vp, tp):
        return np.round(DistanceCost()(vp, tp))


def random_problem(rng: np.random.Generator, m: int, n: int, d: int, uncertain: bool,
                   grid: bool = False) -> Problem:
    def pos() -> np.ndarray:
        p = rng.uniform(0, 30, d)
        return np.round(p / 3) * 3 if grid else p

    vs = []
    for i in range(m):
        a = rng.normal(size=(d, d)) * rng.uniform(0.3, 3)
        vs.append(Vehicle(id=f"v{i}", position_m=pos(), covariance_m2=a @ a.T))
    ts = [Task(id=f"t{j}", position_m=pos(),
               covariance_m2=np.eye(d) * rng.uniform(0.5, 4) if uncertain and rng.random() < 0.5 else None)
          for j in range(n)]
    return Problem.build(vs, ts)


def point_costs(prob: Problem, cost_model, params: SigmaParams, assignments: np.ndarray) -> np.ndarray:
    pts = stacked_sigma_points(prob, params)
    c = cost_at(cost_model, prob, pts.vehicle_pos_m, pts.task_pos_m)
    out = np.empty(len(c))
    for k in range(len(c)):
        a = assignments[k]
        rows = np.flatnonzero(a >= 0)
        out[k] = c[k, rows, a[rows]].sum()
    return out


def test_lsap_with_duals_is_optimal_and_dual_feasible():
    rng = np.random.default_rng(5)
    for size in (1, 2, 7, 40):
        c = rng.uniform(0, 100, (size, size))
        col4row, u, v = lsap_with_duals(c)
        r, s = linear_sum_assignment(c)
        assert c[np.arange(size), col4row].sum() == pytest.approx(c[r, s].sum())
        reduced = c - u[:, None] - v[None, :]
        assert reduced.min() > -1e-9
        np.testing.assert_allclose(reduced[np.arange(size), col4row], 0.0, atol=1e-9)
        assert sorted(col4row.tolist()) == list(range(size))


@pytest.mark.parametrize("seed", range(40))
def test_fast_path_matches_naive_loop_per_sigma_point(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 9))
    n = int(rng.integers(1, 9))
    d = int(rng.choice([2, 3]))
    grid = seed % 3 == 0  # ties, through a lattice of positions and rounded costs
    prob = random_problem(rng, m, n, d, uncertain=seed % 2 == 1, grid=grid)
    cost = RoundedDistance() if grid else DistanceCost()
    params = [SigmaParams(), SigmaParams(kind=SigmaKind.JULIER, kappa=1.0),
              SigmaParams(kind=SigmaKind.MERWE, alpha=0.5, beta=2.0, kappa=0.0)][seed % 3]
    naive = propagate_allocation(prob, cost, params, method="naive")
    fast = propagate_allocation(prob, cost, params, method="fast")
    assert fast.point_assignments.shape == naive.point_assignments.shape
    for a in fast.point_assignments:  # each point's assignment is one-to-one
        used = a[a >= 0]
        assert len(used) == len(set(used.tolist())) == min(m, n)
    # Same optimal cost at every sigma point; identical assignments wherever there are no ties.
    np.testing.assert_allclose(point_costs(prob, cost, params, fast.point_assignments),
                               point_costs(prob, cost, params, naive.point_assignments),
                               rtol=1e-12, atol=1e-9)
    if not grid:
        np.testing.assert_array_equal(fast.point_assignments, naive.point_assignments)
        np.testing.assert_allclose(fast.gamma_s, naive.gamma_s, atol=1e-12)
        np.testing.assert_allclose(fast.sigma_s, naive.sigma_s, atol=1e-12)


def test_fast_path_at_a_size_where_rows_move_far():
    # Dense, overlapping fleet: many sigma points change the assignment along long paths.
    rng = np.random.default_rng(99)
    prob = Problem.build(
        [Vehicle(id=f"v{i}", position_m=rng.uniform(0, 10, 2), covariance_m2=np.eye(2) * 6.0)
         for i in range(40)],
        [Task(id=f"t{j}", position_m=rng.uniform(0, 10, 2)) for j in range(35)],
    )
    naive = propagate_allocation(prob, DistanceCost(), SigmaParams(), method="naive")
    fast = propagate_allocation(prob, DistanceCost(), SigmaParams(), method="fast")
    changed = (naive.point_assignments != naive.point_assignments[0]).sum(axis=1)
    assert changed.max() >= 4  # the test really exercises multi-row repairs
    np.testing.assert_array_equal(fast.point_assignments, naive.point_assignments)


def test_auto_takes_the_naive_path_where_the_fast_one_does_not_apply():
    prob = Problem.build(
        [Vehicle(id="a", position_m=np.array([0.0, 0.0]), covariance_m2=np.eye(2)),
         Vehicle(id="b", position_m=np.array([5.0, 0.0]), covariance_m2=np.eye(2))],
        [Task(id="x", position_m=np.array([1.0, 0.0])), Task(id="y", position_m=np.array([4.0, 0.0]))],
        forbidden=[("a", "x")],
    )
    res = propagate_allocation(prob, DistanceCost(), SigmaParams())
    assert (res.point_assignments[:, 0] == 1).all()  # a never gets x
    with pytest.raises(InputError, match="fast"):
        propagate_allocation(prob, DistanceCost(), SigmaParams(), method="fast")


def test_parallel_kernel_gives_the_serial_kernels_answers(monkeypatch):
    from gcs_alloc.alloc import fast

    rng = np.random.default_rng(7)
    prob = random_problem(rng, 30, 25, 3, uncertain=True)
    monkeypatch.setattr(fast, "PARALLEL_MIN_WORK", 10**12)
    serial = propagate_allocation(prob, DistanceCost(), SigmaParams(), method="fast")
    monkeypatch.setattr(fast, "PARALLEL_MIN_WORK", 0)
    parallel = propagate_allocation(prob, DistanceCost(), SigmaParams(), method="fast")
    np.testing.assert_array_equal(serial.point_assignments, parallel.point_assignments)
    # The threaded kernel really ran on threads: numba starts its threading layer on the first
    # parallel region. (One Python function jitted twice with cache=True shares one cache entry,
    # so the "parallel" dispatcher loaded the serial compilation and never started it.)
    import numba

    assert numba.threading_layer() in ("omp", "tbb", "workqueue")


# --- correlated vehicles: the general path ---------------------------------------------------

def correlated_problem(rho: float) -> Problem:
    """Two vehicles between two tasks whose east errors are correlated with coefficient rho."""
    var = 4.0
    cov = np.diag([var, 0.25])
    joint = np.zeros((4, 4))
    joint[:2, :2] = cov
    joint[2:, 2:] = cov
    joint[0, 2] = joint[2, 0] = rho * var
    return Problem.build(
        [Vehicle(id="a", position_m=np.array([0.0, 0.0]), covariance_m2=cov),
         Vehicle(id="b", position_m=np.array([3.0, 0.0]), covariance_m2=cov)],
        [Task(id="x", position_m=np.array([-1.0, 0.0])), Task(id="y", position_m=np.array([4.5, 0.0]))],
        joint_covariance_m2=joint,
    )


def test_correlated_sigma_points_reproduce_the_joint_covariance():
    from filterpy.kalman import unscented_transform

    prob = correlated_problem(0.9)
    pts = stacked_sigma_points(prob, SigmaParams())
    x = pts.vehicle_pos_m.reshape(len(pts.wm), -1)
    mean, cov = unscented_transform(x, pts.wm, pts.wc)
    np.testing.assert_allclose(mean, prob.vehicle_mean_m.ravel(), atol=1e-12)
    np.testing.assert_allclose(cov, prob.joint_cov_m2, atol=1e-9)


def test_correlated_samples_follow_the_joint_covariance():
    from gcs_alloc.alloc.expected import sample_positions

    prob = correlated_problem(0.9)
    veh, _ = sample_positions(prob, np.random.default_rng(0), 200_000)
    emp = np.cov(veh.reshape(len(veh), -1).T)
    np.testing.assert_allclose(emp, prob.joint_cov_m2, atol=0.05)


def test_correlated_problems_take_the_general_path_and_every_policy_works():
    from gcs_alloc.alloc import POLICIES, PolicyConfig, solve

    prob = correlated_problem(0.95)
    with pytest.raises(InputError, match="independent vehicles"):
        propagate_allocation(prob, DistanceCost(), SigmaParams(), method="fast")
    joint = propagate_allocation(prob, DistanceCost(), SigmaParams())  # auto: naive
    indep = propagate_allocation(
        Problem.build([Vehicle(id=v, position_m=prob.vehicle_mean_m[i], covariance_m2=prob.vehicle_cov_m2[i])
                       for i, v in enumerate(prob.vehicle_ids)],
                      [Task(id=t, position_m=prob.task_mean_m[j]) for j, t in enumerate(prob.task_ids)]),
        DistanceCost(), SigmaParams())
    # Correlation moves the vehicles together at the sigma points: the votes differ.
    assert not np.allclose(joint.gamma_s, indep.gamma_s)
    for policy in POLICIES:
        d = solve(prob, policy, config=PolicyConfig(samples=2000))
        assert sorted(d.assignment.values()) == ["x", "y"]


def test_joint_covariance_must_agree_with_the_vehicles():
    cov = np.eye(2)
    vs = [Vehicle(id="a", position_m=np.zeros(2), covariance_m2=cov),
          Vehicle(id="b", position_m=np.ones(2), covariance_m2=cov)]
    ts = [Task(id="x", position_m=np.zeros(2))]
    with pytest.raises(InputError, match="diagonal block of vehicle 'b'"):
        Problem.build(vs, ts, joint_covariance_m2=np.diag([1, 1, 2, 1.0]))
    with pytest.raises(InputError, match="joint_covariance_m2.*shape"):
        Problem.build(vs, ts, joint_covariance_m2=np.eye(3))
    bad = np.eye(4)
    bad[0, 2] = bad[2, 0] = 1.5  # correlation above 1: not PSD
    with pytest.raises(InputError, match="joint_covariance_m2.*positive semi-definite"):
        Problem.build(vs, ts, joint_covariance_m2=bad)
