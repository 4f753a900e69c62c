"""Bring a vehicle state from its fix time to decision time: constant velocity plus process noise.

What this is for: the paper's x_{k+1} = f(x_k) + w_k for each vehicle, so that old telemetry means a
larger covariance, and the staleness test that takes a silent vehicle out of the allocation.

What it must not do: read clocks (``now_s`` is passed in), look at MAVLink, or mutate the state.

Model (per ENU axis, independent axes), state x = [p, v] in (m, m/s):

    x(t + dt) = F x(t) + w,    F = [[1, dt], [0, 1]]
    Q = cov(w) = q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]

the continuous white-noise-acceleration (velocity random walk) model with spectral density ``q``
in m^2/s^3 (``accel_psd_*_m2_s3``): the velocity variance grows by ``q dt`` (m^2/s^2), the
position variance by ``q dt^3 / 3`` (m^2). The velocity reported by the vehicle is uncertain too
(``velocity_sigma_*_m_s``, 1 sigma at fix time, uncorrelated with the position), so overall

    P_pos(dt) = P_pos(0) + dt^2 * sigma_v^2 + q * dt^3 / 3        (per axis, m^2)

and the mean moves as p += v * dt. Horizontal (east, north) and vertical (up) axes have their own
parameters. :func:`propagate_state` returns the full 6x6 covariance as well as its position block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_alloc.errors import InputError
from gcs_alloc.telemetry.state import CovarianceSource, VehicleKey, VehicleState

__all__ = [
    "PropagatedState",
    "PropagationConfig",
    "age_s",
    "is_stale",
    "process_noise_cov",
    "propagate",
    "propagate_state",
    "transition_matrix",
]

_TIME_TOLERANCE_S: Final = 1e-6


@dataclass(frozen=True, slots=True, kw_only=True)
class PropagationConfig:
    """Process noise and staleness. Defaults suit small multirotors at a few m/s.

    Parameters
    ----------
    accel_psd_horizontal_m2_s3, accel_psd_vertical_m2_s3
        Spectral density q of the white acceleration noise, per axis (m^2/s^3). After dt seconds
        a velocity known exactly has variance q*dt and the position variance grew by q*dt^3/3.
    velocity_sigma_horizontal_m_s, velocity_sigma_vertical_m_s
        1-sigma uncertainty of the reported velocity at fix time, per axis (m/s).
    staleness_timeout_s
        A state whose fix is older than this is stale: its vehicle leaves the allocation.
    """

    accel_psd_horizontal_m2_s3: float = 0.5
    accel_psd_vertical_m2_s3: float = 0.1
    velocity_sigma_horizontal_m_s: float = 0.5
    velocity_sigma_vertical_m_s: float = 0.3
    staleness_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"PropagationConfig.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise InputError(
                    f"PropagationConfig.{f.name}: expected a finite number >= 0, got {value!r}"
                )
        if self.staleness_timeout_s <= 0:
            raise InputError(
                "PropagationConfig.staleness_timeout_s: expected > 0, "
                f"got {self.staleness_timeout_s!r}"
            )

    def accel_psd_m2_s3(self) -> NDArray[np.float64]:
        """q per ENU axis, shape (3,)."""
        h, v = self.accel_psd_horizontal_m2_s3, self.accel_psd_vertical_m2_s3
        return np.array([h, h, v])

    def velocity_var_m2_s2(self) -> NDArray[np.float64]:
        """sigma_v^2 per ENU axis, shape (3,)."""
        h, v = self.velocity_sigma_horizontal_m_s, self.velocity_sigma_vertical_m_s
        return np.array([h * h, h * h, v * v])


def _check_dt(dt_s: float) -> None:
    if not math.isfinite(dt_s) or dt_s < 0:
        raise InputError(f"dt_s must be finite and >= 0, got {dt_s!r}")


def transition_matrix(dt_s: float) -> NDArray[np.float64]:
    """F for the stacked state [p_e, p_n, p_u, v_e, v_n, v_u], shape (6, 6)."""
    _check_dt(dt_s)
    f = np.eye(6)
    f[0:3, 3:6] = dt_s * np.eye(3)
    return f


def process_noise_cov(dt_s: float, config: PropagationConfig) -> NDArray[np.float64]:
    """Q for the stacked state over ``dt_s`` seconds, shape (6, 6), units m^2, m^2/s, m^2/s^2."""
    _check_dt(dt_s)
    q = np.diag(config.accel_psd_m2_s3())
    out = np.zeros((6, 6))
    out[0:3, 0:3] = q * dt_s**3 / 3.0
    out[0:3, 3:6] = q * dt_s**2 / 2.0
    out[3:6, 0:3] = q * dt_s**2 / 2.0
    out[3:6, 3:6] = q * dt_s
    return out


def propagate_state(
    position_m: ArrayLike,
    velocity_m_s: ArrayLike,
    cov_pos_m2: ArrayLike,
    dt_s: float,
    config: PropagationConfig,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Propagate mean and covariance by ``dt_s`` seconds (the numeric core of :func:`propagate`).

    Parameters
    ----------
    position_m, velocity_m_s : array_like, shape (3,)
        ENU position (m) and velocity (m/s) at fix time.
    cov_pos_m2 : array_like, shape (3, 3)
        Position covariance at fix time (m^2).
    dt_s : float
        Seconds from fix to decision, >= 0.
    config : PropagationConfig

    Returns
    -------
    position_m : numpy.ndarray (3,)
    velocity_m_s : numpy.ndarray (3,)
    cov_m2 : numpy.ndarray (6, 6)
        Covariance of [p, v]; ``cov_m2[:3, :3]`` is the position block in m^2.

    Examples
    --------
    >>> cfg = PropagationConfig(accel_psd_horizontal_m2_s3=0.0, accel_psd_vertical_m2_s3=0.0,
    ...                         velocity_sigma_horizontal_m_s=1.0, velocity_sigma_vertical_m_s=0.0)
    >>> p, v, c = propagate_state([0, 0, 10], [2, 0, 0], 4 * np.eye(3), 3.0, cfg)
    >>> p.tolist(), float(c[0, 0]), float(c[2, 2])
    ([6.0, 0.0, 10.0], 13.0, 4.0)
    """
    p = np.asarray(position_m, dtype=np.float64)
    v = np.asarray(velocity_m_s, dtype=np.float64)
    c = np.asarray(cov_pos_m2, dtype=np.float64)
    if p.shape != (3,) or v.shape != (3,) or c.shape != (3, 3):
        raise InputError(
            f"expected position (3,), velocity (3,), covariance (3, 3); got {p.shape}, {v.shape}, "
            f"{c.shape}"
        )
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(c))):
        raise InputError("position, velocity and covariance must be finite")
    _check_dt(dt_s)
    p0 = np.zeros((6, 6))
    p0[0:3, 0:3] = c
    p0[3:6, 3:6] = np.diag(config.velocity_var_m2_s2())
    f = transition_matrix(dt_s)
    cov = f @ p0 @ f.T + process_noise_cov(dt_s, config)
    cov = 0.5 * (cov + cov.T)
    return p + v * dt_s, v.copy(), cov


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PropagatedState:
    """A vehicle's state brought to decision time ``time_s`` (arrays read-only)."""

    key: VehicleKey
    time_s: float
    fix_time_s: float
    age_s: float
    stale: bool
    position_enu_m: NDArray[np.float64]
    velocity_enu_m_s: NDArray[np.float64]
    cov_enu_m2: NDArray[np.float64]
    state_cov: NDArray[np.float64]
    cov_source: CovarianceSource

    def __post_init__(self) -> None:
        for name in ("position_enu_m", "velocity_enu_m_s", "cov_enu_m2", "state_cov"):
            arr = np.array(getattr(self, name), dtype=np.float64, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


def age_s(state: VehicleState, now_s: float) -> float:
    """Seconds since the state's fix; raises if ``now_s`` is before it (a clock mix-up)."""
    return fix_age_s(state.key, state.time_s, now_s)


def fix_age_s(key: VehicleKey, time_s: float, now_s: float) -> float:
    """:func:`age_s` of ``key``'s fix that arrived at ``time_s`` (``VehicleState.time_s``), for
    a caller that has the fix's time without the state."""
    if not math.isfinite(now_s):
        raise InputError(f"now_s must be finite, got {now_s!r}")
    dt = now_s - time_s
    if dt < -_TIME_TOLERANCE_S:
        raise InputError(
            f"now_s {now_s!r} is before the fix time {time_s!r} of vehicle {key}"
        )
    return max(0.0, dt)


def is_stale(state: VehicleState, now_s: float, config: PropagationConfig) -> bool:
    """True when the fix is older than ``config.staleness_timeout_s``."""
    return age_s(state, now_s) > config.staleness_timeout_s


def mean_at(state: VehicleState, now_s: float) -> NDArray[np.float64]:
    """The mean ENU position at ``now_s`` alone: :func:`propagate`'s ``position_enu_m`` without
    the covariance (constant velocity from the fix)."""
    if state.position_enu_m is None:
        raise InputError(f"vehicle {state.key}: no local ENU position (the registry has no frame)")
    return state.position_enu_m + state.velocity_enu_m_s * age_s(state, now_s)


def propagate(state: VehicleState, now_s: float, config: PropagationConfig) -> PropagatedState:
    """Bring ``state`` from its fix time to ``now_s`` (monotonic seconds, same clock).

    Raises
    ------
    InputError
        The state has no local ENU position (the registry had no frame), or ``now_s`` is before
        the fix.
    """
    if state.position_enu_m is None:
        raise InputError(f"vehicle {state.key}: no local ENU position (the registry has no frame)")
    dt = age_s(state, now_s)
    p, v, cov = propagate_state(
        state.position_enu_m, state.velocity_enu_m_s, state.cov_enu_m2, dt, config
    )
    return PropagatedState(
        key=state.key,
        time_s=now_s,
        fix_time_s=state.time_s,
        age_s=dt,
        stale=dt > config.staleness_timeout_s,
        position_enu_m=p,
        velocity_enu_m_s=v,
        cov_enu_m2=cov[0:3, 0:3],
        state_cov=cov,
        cov_source=state.cov_source,
    )
