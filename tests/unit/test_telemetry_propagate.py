"""gcs_alloc.telemetry.propagate: constant velocity, growing covariance, staleness."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.telemetry.propagate import (
    PropagationConfig,
    is_stale,
    process_noise_cov,
    propagate,
    propagate_state,
    transition_matrix,
)
from gcs_alloc.telemetry.registry import VehicleRegistry
from gcs_alloc.telemetry.state import CovarianceSource, RegistryConfig, VehicleKey, VehicleState

CFG = PropagationConfig(
    accel_psd_horizontal_m2_s3=0.5,
    accel_psd_vertical_m2_s3=0.1,
    velocity_sigma_horizontal_m_s=0.5,
    velocity_sigma_vertical_m_s=0.3,
    staleness_timeout_s=5.0,
)


def make_state(
    *,
    time_s: float = 10.0,
    velocity: tuple[float, float, float] = (2.0, -1.0, 0.5),
    cov: np.ndarray | None = None,
    position: tuple[float, float, float] | None = (10.0, 20.0, 30.0),
) -> VehicleState:
    return VehicleState(
        key=VehicleKey(4, 1),
        time_s=time_s,
        time_boot_ms=0,
        lat_deg=47.0,
        lon_deg=8.0,
        alt_msl_m=500.0,
        alt_rel_m=30.0,
        heading_deg=None,
        position_enu_m=None if position is None else np.array(position),
        velocity_enu_m_s=np.array(velocity),
        cov_enu_m2=np.diag([4.0, 9.0, 16.0]) if cov is None else cov,
        cov_local_enu_m2=np.diag([4.0, 9.0, 16.0]) if cov is None else cov,
        cov_source=CovarianceSource.GPS_RAW_INT_ACCURACY,
        cov_time_s=time_s,
        heartbeat=None,
        heartbeat_time_s=None,
        mission_current=None,
        last_reached_seq=None,
        sysid_conflict=None,
    )


def test_mean_moves_with_velocity() -> None:
    p = propagate(make_state(), now_s=13.0, config=CFG)
    assert np.allclose(p.position_enu_m, [16.0, 17.0, 31.5])
    assert np.allclose(p.velocity_enu_m_s, [2.0, -1.0, 0.5])
    assert p.age_s == 3.0 and p.fix_time_s == 10.0 and p.time_s == 13.0
    assert p.cov_source is CovarianceSource.GPS_RAW_INT_ACCURACY


def test_position_variance_grows_by_the_documented_formula() -> None:
    dt = 3.0
    p = propagate(make_state(), now_s=10.0 + dt, config=CFG)
    q = np.array([0.5, 0.5, 0.1])
    sv2 = np.array([0.25, 0.25, 0.09])
    expected = np.array([4.0, 9.0, 16.0]) + sv2 * dt**2 + q * dt**3 / 3
    assert np.allclose(np.diag(p.cov_enu_m2), expected)
    assert np.allclose(np.diag(p.state_cov)[3:], sv2 + q * dt)
    assert np.allclose(p.cov_enu_m2, p.state_cov[:3, :3])
    # Off-diagonal position terms stay zero for independent axes.
    assert np.allclose(p.cov_enu_m2 - np.diag(np.diag(p.cov_enu_m2)), 0.0)


def test_zero_age_leaves_the_covariance_alone() -> None:
    cov = np.array([[4.0, 1.0, 0.0], [1.0, 9.0, 0.5], [0.0, 0.5, 16.0]])
    p = propagate(make_state(cov=cov), now_s=10.0, config=CFG)
    assert np.allclose(p.cov_enu_m2, cov)
    assert np.allclose(p.position_enu_m, [10.0, 20.0, 30.0])


def test_older_telemetry_means_larger_uncertainty() -> None:
    traces = [
        float(np.trace(propagate(make_state(), now_s=10.0 + dt, config=CFG).cov_enu_m2))
        for dt in (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)
    ]
    assert all(b > a for a, b in itertools.pairwise(traces))


def test_process_noise_matches_filterpy_white_noise_model() -> None:
    dt = 1.7
    q6 = process_noise_cov(dt, CFG)
    for axis, q in enumerate((0.5, 0.5, 0.1)):
        oracle = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q)
        idx = [axis, axis + 3]
        assert np.allclose(q6[np.ix_(idx, idx)], oracle)


def test_transition_matrix_is_constant_velocity() -> None:
    f = transition_matrix(2.0)
    x = np.array([1.0, 2.0, 3.0, 0.5, -0.5, 1.0])
    assert np.allclose(f @ x, [2.0, 1.0, 5.0, 0.5, -0.5, 1.0])


def test_monte_carlo_of_the_model_agrees_with_the_closed_form() -> None:
    # Simulate the continuous model with fine Euler steps: the sample covariance of the final
    # position must match the closed form within sampling error.
    rng = np.random.default_rng(1234)
    n, steps, dt = 20_000, 100, 2.0
    h = dt / steps
    q, sv = 0.5, 0.5
    p = rng.normal(0.0, 2.0, n)  # variance 4
    v = rng.normal(0.0, sv, n)
    for _ in range(steps):
        p += v * h
        v += rng.normal(0.0, math.sqrt(q * h), n)
    _, _, cov = propagate_state([0, 0, 0], [0, 0, 0], np.diag([4.0, 4.0, 4.0]), dt, CFG)
    assert float(np.var(p)) == pytest.approx(float(cov[0, 0]), rel=0.05)
    assert float(np.var(v)) == pytest.approx(float(cov[3, 3]), rel=0.05)


def test_staleness() -> None:
    s = make_state()
    assert not is_stale(s, 15.0, CFG)  # exactly the timeout: still in
    assert is_stale(s, 15.001, CFG)
    assert propagate(s, 16.0, CFG).stale
    assert not propagate(s, 14.0, CFG).stale


def test_decision_time_before_the_fix_is_a_clock_mix_up() -> None:
    with pytest.raises(InputError, match="before the fix"):
        propagate(make_state(), now_s=9.0, config=CFG)


def test_a_state_without_local_position_cannot_be_propagated() -> None:
    with pytest.raises(InputError, match="no local ENU position"):
        propagate(make_state(position=None), now_s=11.0, config=CFG)


@pytest.mark.parametrize(
    "bad",
    [
        {"staleness_timeout_s": 0.0},
        {"accel_psd_horizontal_m2_s3": -1.0},
        {"velocity_sigma_vertical_m_s": math.nan},
    ],
)
def test_config_is_validated(bad: dict[str, float]) -> None:
    with pytest.raises(InputError, match=f"PropagationConfig.{next(iter(bad))}"):
        PropagationConfig(**bad)


def test_from_registry_to_decision_time() -> None:
    """The whole path: telemetry in, state out, brought to a later decision time."""
    frame = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
    reg = VehicleRegistry(RegistryConfig(), frame)
    tx = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    gps = mavlink2.MAVLink_gps_raw_int_message(
        1, 3, 473977420, 85455940, 498000, 120, 200, 0, 0, 10, 0, 1000, 2000
    )
    pos = mavlink2.MAVLink_global_position_int_message(
        1000, 473977420, 85455940, 498000, 10000, 0, 300, 0, 65535
    )  # 3 m/s east
    for m in (gps, pos):
        [parsed] = rx.parse_buffer(m.pack(tx))
        reg.ingest(parsed, now_s=100.0)
    s = reg.state(VehicleKey(2, 1), now_s=102.0)
    assert s is not None
    p = propagate(s, now_s=102.0, config=CFG)
    assert p.position_enu_m[0] == pytest.approx(6.0, abs=1e-3)
    assert p.cov_enu_m2[0, 0] == pytest.approx(1.0 + 0.25 * 4 + 0.5 * 8 / 3, rel=1e-4)
    assert not p.stale
