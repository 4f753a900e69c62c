"""own_regret: each vehicle's own expected regret, against a brute force (one SciPy solve per
draw of each vehicle, the others at their expected costs)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from gcs_alloc.alloc.attribution import own_regret
from gcs_alloc.alloc.costs import DetourCost, DistanceCost, TravelTimeCost
from gcs_alloc.alloc.expected import expected_cost_sigma
from gcs_alloc.alloc.problem import Problem, Task, Vehicle
from gcs_alloc.errors import InputError


def problem(m: int, n: int, seed: int, speeds: bool = False) -> Problem:
    rng = np.random.default_rng(seed)
    return Problem.build(
        [Vehicle(id=f"v{i}", position_m=rng.uniform(-20, 20, 2),
                 covariance_m2=np.diag(rng.choice([0.01, 1.0, 16.0], 2)),
                 speed_m_s=float(rng.uniform(2, 8)) if speeds else None) for i in range(m)],
        [Task(id=f"t{j}", position_m=rng.uniform(-20, 20, 2)) for j in range(n)])


def brute(p: Problem, model, e: np.ndarray, draws: int, seed: int) -> np.ndarray:
    """The module docstring's R_i, solved draw by draw."""
    m, n = e.shape
    size = max(m, n)
    square = np.zeros((size, size))
    square[:m, :n] = e
    _, plan = linear_sum_assignment(square)
    z = np.random.default_rng(seed).standard_normal((draws, 2))
    out = np.zeros(m)
    for i in range(m):
        points = p.vehicle_mean_m[i] + z @ p.vehicle_sqrt_m[i].T
        for pt in points:
            c = square.copy()
            full = model(np.repeat(pt[None], m, axis=0), p.task_mean_m)
            c[i, :n] = full[i]
            r, col = linear_sum_assignment(c)
            out[i] += c[np.arange(size), plan].sum() - c[r, col].sum()
    return np.maximum(out / draws, 0.0)


def expected(p: Problem, model) -> np.ndarray:
    """E[c_ij] as the "expected" policy has it (sigma points of each pair)."""
    return np.asarray(expected_cost_sigma(p, model).mean)


@pytest.mark.parametrize(("m", "n", "seed"), [(6, 6, 0), (5, 9, 1), (9, 5, 2), (30, 34, 3)])
def test_own_regret_is_the_brute_forces(m: int, n: int, seed: int) -> None:
    p = problem(m, n, seed)
    model = DistanceCost()
    e = expected(p, model)
    got = own_regret(p, model, e, draws=12, seed=4)
    assert got is not None and got.shape == (m,)
    np.testing.assert_allclose(got, brute(p, model, e, 12, 4), atol=1e-9)
    assert (got >= 0).all()


def test_travel_time_and_detours_are_the_models_rows() -> None:
    p = problem(7, 8, 5, speeds=True)
    model = TravelTimeCost(speed_m_s=np.asarray(p.speed_m_s))
    e = expected(p, model)
    got = own_regret(p, model, e, draws=8, seed=1)
    assert got is not None
    np.testing.assert_allclose(got, brute(p, model, e, 8, 1), atol=1e-9)
    extra = np.random.default_rng(2).uniform(0, 5, (7, 8))
    detour = DetourCost(base=DistanceCost(), extra=extra)
    e = expected(p, DistanceCost()) + extra
    got = own_regret(p, detour, e, draws=8, seed=1)
    assert got is not None
    np.testing.assert_allclose(got, brute(p, detour, e, 8, 1), atol=1e-9)


def test_a_well_known_vehicle_costs_nothing_and_an_uncertain_one_between_two_tasks_does() -> None:
    p = Problem.build([Vehicle(id="a", position_m=[0.0, 30.0], covariance_m2=np.eye(2) * 1e-4),
                       Vehicle(id="b", position_m=[0.0, 0.0], covariance_m2=np.eye(2) * 25.0)],
                      [Task(id="t1", position_m=[0.0, 32.0]), Task(id="t2", position_m=[-5.0, 0.0]),
                       Task(id="t3", position_m=[5.0, 0.0])])
    e = expected(p, DistanceCost())
    got = own_regret(p, DistanceCost(), e, draws=64, seed=0)
    assert got is not None and got[0] == 0.0 and got[1] > 1.0


def test_what_it_does_not_compute_is_none_and_bad_input_is_refused() -> None:
    p = problem(4, 4, 0)
    e = expected(p, DistanceCost())
    forbidden = Problem.build(
        [Vehicle(id="a", position_m=[0.0, 0.0], covariance_m2=np.eye(2))],
        [Task(id="t", position_m=[1.0, 0.0]), Task(id="u", position_m=[2.0, 0.0])], [("a", "t")])
    assert own_regret(forbidden, DistanceCost(), expected(forbidden, DistanceCost())) is None
    assert own_regret(p, lambda v, t: DistanceCost()(v, t), e) is None  # type: ignore[arg-type]
    with pytest.raises(InputError, match="draws"):
        own_regret(p, DistanceCost(), e, draws=0)
    with pytest.raises(InputError, match="expected_cost"):
        own_regret(p, DistanceCost(), e[:, :3])


def test_blocks_of_a_few_vehicles_give_the_same_figures(monkeypatch: pytest.MonkeyPatch) -> None:
    from gcs_alloc.alloc import attribution

    p = problem(12, 10, 7)
    model = DistanceCost()
    e = expected(p, model)
    whole = own_regret(p, model, e, draws=6, seed=3)
    monkeypatch.setattr(attribution, "_BLOCK_ENTRIES", 6 * 12 * 3)  # 3 vehicles a block
    assert whole is not None
    np.testing.assert_array_equal(own_regret(p, model, e, draws=6, seed=3), whole)
