"""Seeded cost matrices for the LSAP tests (no SciPy here: a child process imports this)."""

from __future__ import annotations

import numpy as np


def matrices(seed: int, count: int) -> list[np.ndarray]:
    """Square and rectangular both ways; continuous, tied (small integers, constant), negative,
    large; some with +inf (forbidden) entries, a few of them infeasible."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        m, n = (int(x) for x in rng.integers(1, 11, size=2))
        kind = k % 6
        if kind == 0:
            c = rng.random((m, n))
        elif kind == 1:
            c = rng.integers(0, 3, (m, n)).astype(np.float64)
        elif kind == 2:
            c = np.full((m, n), float(rng.integers(-2, 3)))
        elif kind == 3:
            c = rng.integers(-5, 5, (m, n)) * 0.1 + 1e3
        elif kind == 4:
            c = rng.integers(0, 4, (m, n)).astype(np.float64)
            c[rng.random((m, n)) < rng.uniform(0.1, 0.6)] = np.inf
        else:
            c = rng.normal(size=(m, n)) * 1e6
            c[rng.random((m, n)) < 0.2] = np.inf
        out.append(c)
    return out
