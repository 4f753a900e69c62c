"""Problem.build validates covariances as one batch: same numbers, same first error."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_alloc.alloc import Problem, Task, Vehicle
from gcs_alloc.alloc.problem import _check_covariance, psd_sqrt
from gcs_alloc.errors import InputError


def _fleet(rng: np.random.Generator, m: int, d: int) -> list[Vehicle]:
    out = []
    for i in range(m):
        a = rng.normal(size=(d, d)) * rng.uniform(0.1, 20.0)
        cov = a @ a.T
        if i % 7 == 3:
            cov = np.diag([4.0] + [0.0] * (d - 1))  # singular: one axis known exactly
        if i % 11 == 5:
            w, v = np.linalg.eigh(cov)
            w[0] = -1e-12 * max(1.0, float(np.abs(w).max()))  # slightly negative: clipped
            cov = (v * w) @ v.T
            cov = 0.5 * (cov + cov.T)
        out.append(Vehicle(id=f"v{i}", position_m=rng.uniform(0, 100, d), covariance_m2=cov))
    return out


@pytest.mark.parametrize("d", [2, 3])
def test_batched_build_gives_the_per_matrix_numbers_bit_for_bit(d: int):
    rng = np.random.default_rng(d)
    vehicles = _fleet(rng, 60, d)
    tasks = [Task(id=f"t{j}", position_m=rng.uniform(0, 100, d),
                  covariance_m2=None if j % 2 else np.eye(d) * (j + 1)) for j in range(40)]
    p = Problem.build(vehicles, tasks)
    for i, v in enumerate(vehicles):
        cov = _check_covariance(v.covariance_m2, d, v.id)
        assert np.array_equal(p.vehicle_cov_m2[i], cov)
        assert np.array_equal(p.vehicle_sqrt_m[i], psd_sqrt(cov))
    for j, t in enumerate(tasks):
        cov = np.zeros((d, d)) if t.covariance_m2 is None else _check_covariance(t.covariance_m2, d, t.id)
        assert np.array_equal(p.task_cov_m2[j], cov)
        assert np.array_equal(p.task_sqrt_m[j], psd_sqrt(cov))


@pytest.mark.parametrize(("bad_at", "bad", "message"), [
    (4, np.array([[1.0, 0.5], [0.0, 1.0]]), "vehicle 'v4': covariance_m2 is not symmetric"),
    (4, np.array([[1.0, np.nan], [np.nan, 1.0]]), "vehicle 'v4': covariance_m2 contains NaN"),
    (4, np.array([[1.0, 0.0], [0.0, -2.0]]), "vehicle 'v4': covariance_m2 is not positive"),
    (4, np.eye(3), r"vehicle 'v4': covariance_m2 has shape \(3, 3\)"),
    (4, "not a matrix", "vehicle 'v4': covariance_m2 is not a numeric matrix"),
])
def test_the_first_bad_covariance_is_named(bad_at: int, bad, message: str):
    rng = np.random.default_rng(0)
    vehicles = _fleet(rng, 10, 2)
    vehicles[bad_at] = Vehicle(id=f"v{bad_at}", position_m=np.zeros(2), covariance_m2=bad)
    # A later vehicle is bad too, in another way: the first one is the one reported.
    vehicles[8] = Vehicle(id="v8", position_m=np.zeros(2), covariance_m2=np.eye(4))
    with pytest.raises(InputError, match=message):
        Problem.build(vehicles, [Task(id="t", position_m=np.zeros(2))])
