"""Honest position/velocity estimate errors: drawn from the covariance the vehicle reports.

The reported estimate is ``truth + error``. The error has two independent parts:

* the *steady* part, a stationary Gauss-Markov process whose covariance is ``error_scale**2``
  times the configured (converged) one. With a zero correlation time every query at a new time
  draws an independent error. This is all there is unless the estimator has an excess.
* the *drift*, ``error_scale * (excess_h * w_E, excess_h * w_N, excess_v * w_U)`` with the excess
  sigmas of :mod:`sitl_mock.uncertainty` at that time and ``w ~ N(0, I)`` drawn once per phase
  segment: an estimate that dead-reckons drifts away smoothly and jumps back when GPS is fused.

So the error at any one time is distributed as ``N(0, error_scale**2 * cov_at(t))``, with
``cov_at(t) = C + diag(excess_h**2, excess_h**2, excess_v**2)``: honest to what is reported at
that time. Querying twice at the same time returns the same error, so all messages of one epoch
agree. Pure numpy, seeded through the ``Generator`` it is given (the drift from a child spawned
when first needed, so a vehicle without excess draws exactly what it always drew); no clock.
"""

from __future__ import annotations

import math

import numpy as np

from .uncertainty import EstimatorState, EstimatorTimeline


class HonestEstimator:
    """Errors of one vehicle's estimate, in local ENU.

    Parameters
    ----------
    cov_enu_m2 : the converged 3x3 position covariance, m^2 (ENU).
    vel_sigma_m_s : reported 1-sigma of each velocity component.
    error_scale : actual sigma / reported sigma.
    correlation_time_s : Gauss-Markov correlation time of the steady part (0: white).
    rng : the source of randomness.
    timeline : the estimator's phases (None: no excess ever, the covariance is ``cov_enu_m2``).
    """

    def __init__(self, *, cov_enu_m2: np.ndarray, vel_sigma_m_s: float, error_scale: float,
                 correlation_time_s: float, rng: np.random.Generator,
                 timeline: EstimatorTimeline | None = None) -> None:
        self.cov_enu_m2 = np.array(cov_enu_m2, dtype=float)
        self.vel_sigma_m_s = float(vel_sigma_m_s)
        self.error_scale = float(error_scale)
        self.correlation_time_s = float(correlation_time_s)
        self._rng = rng
        self._chol = np.linalg.cholesky(self.cov_enu_m2) * self.error_scale
        self._t_s: float | None = None
        self._pos_err = np.zeros(3)
        self._vel_err = np.zeros(3)
        self._timeline = timeline
        self._drift_rng: np.random.Generator | None = None
        self._drift: dict[int, np.ndarray] = {}

    @property
    def timeline(self) -> EstimatorTimeline | None:
        return self._timeline

    @timeline.setter
    def timeline(self, timeline: EstimatorTimeline | None) -> None:
        """A new timeline (new faults): its segments are new, so are their drift directions."""
        self._timeline = timeline
        self._drift.clear()

    def _draw(self) -> tuple[np.ndarray, np.ndarray]:
        z = self._rng.standard_normal(6)
        return self._chol @ z[:3], z[3:] * (self.vel_sigma_m_s * self.error_scale)

    def steady_errors_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The steady part alone (position ENU m, velocity ENU m/s): what a GPS receiver's
        reading is off by, whatever the estimator does."""
        if self._t_s is not None and t_s == self._t_s:
            return self._pos_err, self._vel_err
        dp, dv = self._draw()
        if self._t_s is None or self.correlation_time_s == 0.0:
            self._pos_err, self._vel_err = dp, dv
        else:
            a = math.exp(-max(0.0, t_s - self._t_s) / self.correlation_time_s)
            b = math.sqrt(max(0.0, 1.0 - a * a))
            self._pos_err = a * self._pos_err + b * dp
            self._vel_err = a * self._vel_err + b * dv
        self._t_s = t_s
        return self._pos_err, self._vel_err

    def errors_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position error ENU m, velocity error ENU m/s) at time ``t_s``: steady part + drift."""
        dp, dv = self.steady_errors_at(t_s)
        state = self.state_at(t_s)
        if state is None or (state.excess_h_m == 0.0 and state.excess_v_m == 0.0):
            return dp, dv
        w = self._drift.get(state.segment)
        if w is None:
            if self._drift_rng is None:
                self._drift_rng = self._rng.spawn(1)[0]
            w = self._drift[state.segment] = self._drift_rng.standard_normal(3)
        sigma = np.array([state.excess_h_m, state.excess_h_m, state.excess_v_m])
        return dp + self.error_scale * sigma * w, dv

    def state_at(self, t_s: float) -> EstimatorState | None:
        return None if self._timeline is None else self._timeline.state_at(t_s)

    # Reported accuracies -------------------------------------------------------------

    def cov_at(self, t_s: float) -> np.ndarray:
        """The position covariance reported at ``t_s`` (ENU, m^2)."""
        state = self.state_at(t_s)
        if state is None:
            return self.cov_enu_m2
        return self.cov_enu_m2 + np.diag([state.excess_h_m ** 2, state.excess_h_m ** 2,
                                          state.excess_v_m ** 2])

    @property
    def sigma_h_axis_m(self) -> float:
        """RMS of the converged East and North 1-sigma (what GPS_RAW_INT.h_acc carries)."""
        return sigma_h_axis_m(self.cov_enu_m2)

    @property
    def sigma_v_m(self) -> float:
        """The converged Up 1-sigma."""
        return math.sqrt(self.cov_enu_m2[2, 2])


def sigma_h_axis_m(cov_enu_m2: np.ndarray) -> float:
    """RMS of the East and North 1-sigma of a covariance."""
    return math.sqrt((cov_enu_m2[0, 0] + cov_enu_m2[1, 1]) / 2.0)


def sigma_h_drms_m(cov_enu_m2: np.ndarray) -> float:
    """sqrt(var_E + var_N): PX4's ``eph`` (ESTIMATOR_STATUS.pos_horiz_accuracy)."""
    return math.sqrt(cov_enu_m2[0, 0] + cov_enu_m2[1, 1])
