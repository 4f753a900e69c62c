"""The energy model (``gcs_alloc.energy``): the online posterior is the exact Bayesian regression,
the chance of coming home is the normal tail of the predicted use, and the longest safe route is
where that chance is 1 − ε. (Calibration against Monte Carlo truth: benchmarks/energy_calibration.py.)"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np
import pytest

from gcs_alloc.energy import EnergyPrior, max_route_distance_m, route_energy
from gcs_alloc.errors import InputError


def test_the_online_update_is_the_batch_posterior_and_learns_the_truth():
    prior = EnergyPrior()
    rng = np.random.default_rng(3)
    truth = np.array([0.007, 0.08])
    model = prior.model()
    xs, ys, ws = [], [], []
    for _ in range(60):
        d, t = rng.uniform(20, 300), rng.uniform(10, 80)
        y = truth @ [d, t] + rng.normal(0, np.sqrt(prior.process_pct2_per_s * t))
        model = model.updated(d, t, y)
        xs.append([d, t])
        ys.append(y)
        ws.append(1.0 / (prior.process_pct2_per_s * t))
    # Batch: (Λ0 + Xᵀ W X)⁻¹ (Λ0 μ0 + Xᵀ W y).
    x, w, y = np.array(xs), np.diag(ws), np.array(ys)
    p0 = np.linalg.inv(prior.model().cov)
    cov = np.linalg.inv(p0 + x.T @ w @ x)
    mean = cov @ (p0 @ prior.model().mean + x.T @ w @ y)
    np.testing.assert_allclose(model.mean, mean, rtol=1e-9)
    np.testing.assert_allclose(model.cov, cov, rtol=1e-6)
    assert model.observations == 60 and model.flown_m == pytest.approx(x[:, 0].sum())
    assert np.all(np.abs(model.mean - truth) < 3 * np.sqrt(np.diag(model.cov)))
    assert np.all(np.diag(model.cov) < np.diag(prior.model().cov) / 10)
    assert model.updated(50.0, 0.0, 3.0) is model  # on the ground: nothing learned


def test_the_chance_of_coming_home_is_the_normal_tail_of_the_predicted_use():
    model = EnergyPrior().model()
    e = route_energy(model, remaining_pct=80.0, distance_m=1000.0, distance_var_m2=25.0,
                     speed_m_s=5.0, extra_s=60.0, reserve_pct=20.0)
    mean, var = model.predict(1000.0, 260.0, 25.0, 0.2)
    prior = EnergyPrior()
    assert e.used_pct == pytest.approx(prior.per_m_pct * 1000 + prior.per_s_pct * 260)
    assert e.used_pct == pytest.approx(mean) and e.used_sd_pct == pytest.approx(np.sqrt(var))
    assert e.end_pct == pytest.approx(80.0 - mean)
    assert e.p_return_with_reserve == pytest.approx(
        NormalDist().cdf((80.0 - 20.0 - mean) / np.sqrt(var)))
    # Each source of uncertainty widens it: the parameters, the disturbance, the distance.
    assert var > float(np.array([1000.0, 260.0]) @ model.cov @ [1000.0, 260.0])
    _, without = model.predict(1000.0, 260.0, 0.0, 0.2)
    assert without < var


def test_the_longest_safe_route_is_where_the_chance_is_one_minus_epsilon():
    model = EnergyPrior().model()
    d = max_route_distance_m(model, remaining_pct=90.0, speed_m_s=6.0, reserve_pct=20.0,
                             epsilon=0.01)
    p = route_energy(model, remaining_pct=90.0, distance_m=d, distance_var_m2=0.0,
                     speed_m_s=6.0, extra_s=0.0, reserve_pct=20.0).p_return_with_reserve
    assert p == pytest.approx(0.99, abs=1e-6) and 500 < d < 5000
    assert max_route_distance_m(model, remaining_pct=90.0, speed_m_s=6.0, reserve_pct=20.0,
                                epsilon=0.2) > d
    assert max_route_distance_m(model, remaining_pct=20.0, speed_m_s=6.0, reserve_pct=20.0,
                                epsilon=0.01) == 0.0  # at its reserve already: not even a hop


@pytest.mark.parametrize(("call", "match"), [
    (lambda: EnergyPrior(per_m_pct=-1.0), "EnergyPrior.per_m_pct"),
    (lambda: EnergyPrior(reserve_pct=float("nan")), "EnergyPrior.reserve_pct"),
    (lambda: EnergyPrior().model().updated(10.0, float("nan"), 1.0), "time_s must be a finite"),
    (lambda: EnergyPrior().model().updated(-1.0, 5.0, 1.0), "must be >= 0"),
    (lambda: max_route_distance_m(EnergyPrior().model(), remaining_pct=90.0, speed_m_s=5.0,
                                  reserve_pct=20.0, epsilon=1.0), "epsilon"),
])
def test_bad_values_are_named(call, match):
    with pytest.raises(InputError, match=match):
        call()
