"""Can any sigma-point spread reproduce the paper's printed Γs for scenario 2?

Scans the spread c = √(L+λ) (in standard deviations) of a symmetric sigma set over the paper's
scenario 2 (L = 8, weights W0 = 1 − L/c², Wi = 1/(2c²)) and prints the smallest largest difference
between our Γs, rounded to one decimal as the paper prints it, and the paper's. Prints figures only.
"""

from __future__ import annotations

import sys

import numpy as np

from gcs_alloc.alloc.allocators import hungarian
from gcs_alloc.paper import PRINTED_GAMMA_S, scenario_2


def gamma_s(spread: float) -> np.ndarray:
    prob = scenario_2()
    veh, task = prob.vehicle_mean_m, prob.task_mean_m
    m, d = veh.shape
    big_l = m * d
    w = 1.0 / (2.0 * spread**2)
    out = np.zeros((m, task.shape[0]))

    def vote(pos: np.ndarray, weight: float) -> None:
        a = hungarian(np.linalg.norm(pos[:, None, :] - task[None, :, :], axis=2))
        out[np.arange(m), a] += weight

    vote(veh, 1.0 - 2 * big_l * w)
    for i in range(m):
        for k in range(d):
            for sign in (1.0, -1.0):
                p = veh.copy()
                p[i] += sign * spread * prob.vehicle_sqrt_m[i][k]
                vote(p, w)
    return out


def main() -> int:
    spreads = np.linspace(0.3, 6.0, 2000)
    errs = np.array([np.abs(np.round(gamma_s(c), 1) - PRINTED_GAMMA_S).max() for c in spreads])
    best = int(np.argmin(errs))
    print(f"spreads scanned: {spreads[0]:.1f}σ to {spreads[-1]:.1f}σ ({spreads.size} values)")
    print(f"smallest max |round(Γs) − printed Γs| = {errs[best]:.2f} at spread {spreads[best]:.3f}σ")
    print(f"at √3 σ (Julier κ = 3 − L): {np.abs(np.round(gamma_s(np.sqrt(3.0)), 1) - PRINTED_GAMMA_S).max():.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
