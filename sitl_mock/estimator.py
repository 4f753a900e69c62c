"""Honest position/velocity estimate errors: drawn from the covariance the vehicle reports.

The reported estimate is ``truth + error``; the error is a stationary Gauss-Markov process whose
covariance is ``error_scale**2`` times the reported one (``error_scale == 1``: honest). With a zero
correlation time every query at a new time draws an independent error. Querying twice at the same
time returns the same error, so all messages of one epoch agree. Pure numpy, seeded through the
``Generator`` it is given; no clock.
"""

from __future__ import annotations

import math

import numpy as np


class HonestEstimator:
    """Errors of one vehicle's estimate, in local ENU.

    Parameters
    ----------
    cov_enu_m2 : reported 3x3 position covariance, m^2 (ENU).
    vel_sigma_m_s : reported 1-sigma of each velocity component.
    error_scale : actual sigma / reported sigma.
    correlation_time_s : Gauss-Markov correlation time (0: white).
    rng : the source of randomness.
    """

    def __init__(self, *, cov_enu_m2: np.ndarray, vel_sigma_m_s: float, error_scale: float,
                 correlation_time_s: float, rng: np.random.Generator) -> None:
        self.cov_enu_m2 = np.array(cov_enu_m2, dtype=float)
        self.vel_sigma_m_s = float(vel_sigma_m_s)
        self.error_scale = float(error_scale)
        self.correlation_time_s = float(correlation_time_s)
        self._rng = rng
        self._chol = np.linalg.cholesky(self.cov_enu_m2) * self.error_scale
        self._t_s: float | None = None
        self._pos_err = np.zeros(3)
        self._vel_err = np.zeros(3)

    def _draw(self) -> tuple[np.ndarray, np.ndarray]:
        z = self._rng.standard_normal(6)
        return self._chol @ z[:3], z[3:] * (self.vel_sigma_m_s * self.error_scale)

    def errors_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position error ENU m, velocity error ENU m/s) at time ``t_s``."""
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

    # Reported accuracies -------------------------------------------------------------

    @property
    def sigma_h_axis_m(self) -> float:
        """RMS of the East and North 1-sigma (what GPS_RAW_INT.h_acc carries)."""
        return math.sqrt((self.cov_enu_m2[0, 0] + self.cov_enu_m2[1, 1]) / 2.0)

    @property
    def sigma_h_drms_m(self) -> float:
        """sqrt(var_E + var_N): PX4's ``eph`` (ESTIMATOR_STATUS.pos_horiz_accuracy)."""
        return math.sqrt(self.cov_enu_m2[0, 0] + self.cov_enu_m2[1, 1])

    @property
    def sigma_v_m(self) -> float:
        return math.sqrt(self.cov_enu_m2[2, 2])
