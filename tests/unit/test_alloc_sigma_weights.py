"""Our sigma-point weights are filterpy's, bit for bit, and refuse what filterpy's setup refuses.

filterpy is the oracle (and still draws the framework's stacked points); the pairwise E[c] takes
its weights from sigma_weights() so that a decision does not import it.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs_alloc.alloc import SigmaKind, SigmaParams
from gcs_alloc.alloc.sigma import make_points, sigma_weights
from gcs_alloc.errors import InputError

PARAMS = [
    SigmaParams(kind=SigmaKind.JULIER),  # κ = 3 − L: W0 < 0 above L = 3
    SigmaParams(kind=SigmaKind.JULIER, kappa=1.0),
    SigmaParams(kind=SigmaKind.JULIER, kappa=0.0),
    SigmaParams(kind=SigmaKind.JULIER, kappa=0.37),
    SigmaParams(kind=SigmaKind.MERWE, alpha=1.0, beta=2.0, kappa=0.0),
    SigmaParams(kind=SigmaKind.MERWE, alpha=0.1, beta=2.0, kappa=0.0),
    SigmaParams(kind=SigmaKind.MERWE, alpha=0.5, beta=0.0, kappa=1.0),
    SigmaParams(kind=SigmaKind.MERWE, alpha=0.3, beta=3.5, kappa=None),
]


@pytest.mark.parametrize("params", PARAMS, ids=lambda p: str(p.to_dict()))
@pytest.mark.parametrize("dim", [1, 2, 3, 4, 6, 7, 12, 61])
def test_weights_equal_filterpys_exactly(params: SigmaParams, dim: int):
    try:
        pts = make_points(params, dim)
    except InputError:
        with pytest.raises(InputError):
            sigma_weights(params, dim)
        return
    wm, wc = sigma_weights(params, dim)
    assert wm.dtype == wc.dtype == np.float64
    assert wm.shape == wc.shape == (2 * dim + 1,)
    assert wm.tolist() == np.asarray(pts.Wm).tolist()
    assert wc.tolist() == np.asarray(pts.Wc).tolist()


@pytest.mark.parametrize("params, dim", [
    (SigmaParams(kind=SigmaKind.JULIER, kappa=-2.0), 2),
    (SigmaParams(kind=SigmaKind.MERWE, alpha=1.0, kappa=-5.0), 3),
])
def test_undefined_sets_are_refused_like_make_points(params: SigmaParams, dim: int):
    with pytest.raises(InputError, match="must be > 0"):
        make_points(params, dim)
    with pytest.raises(InputError, match="must be > 0"):
        sigma_weights(params, dim)
