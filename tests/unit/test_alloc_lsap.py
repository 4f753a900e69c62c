"""The plain-Python LSAP gives SciPy's assignments, ties included; hungarian() the same either way.

SciPy stays the oracle: every matrix is solved by both and the results must be equal element for
element (not just equally cheap), because a decision must not change with the solver it ran on.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lsap_cases import matrices  # this folder is on sys.path (conftest.py); the child's too
from scipy.optimize import linear_sum_assignment as scipy_lsap

from gcs_alloc.alloc import hungarian
from gcs_alloc.alloc.lsap import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[2]


def solved(fn, c: np.ndarray) -> tuple[list[int], list[int]] | str:
    try:
        rows, cols = fn(c)
    except ValueError as exc:
        return str(exc)
    return np.asarray(rows).tolist(), np.asarray(cols).tolist()


def test_same_assignments_as_scipy_on_thousands_of_matrices():
    cases = matrices(seed=1, count=6000)
    differ = [c for c in cases if solved(linear_sum_assignment, c) != solved(scipy_lsap, c)]
    assert not differ, f"{len(differ)} of {len(cases)} differ, e.g. {differ[0].tolist()}"
    # The suite does exercise what it claims: ties, forbidden pairs, infeasible matrices.
    assert sum(isinstance(solved(scipy_lsap, c), str) for c in cases) > 10
    assert sum(len(np.unique(c)) < c.size for c in cases) > 2000


@pytest.mark.parametrize("cost", [
    np.zeros((3, 3)),  # constant: SciPy's identity
    np.array([[1.0, 1.0], [1.0, 1.0], [0.0, 0.0]]),  # tall with ties
    np.array([[np.inf, 1.0, np.inf], [np.inf, 2.0, 0.0]]),
    np.array([[np.inf, np.inf]]),  # nothing allowed: infeasible
    np.empty((0, 3)),
])
def test_edge_cases_match_scipy(cost):
    assert solved(linear_sum_assignment, cost) == solved(scipy_lsap, cost)


@pytest.mark.parametrize("cost, message", [
    (np.array([[1.0, np.nan]]), "invalid numeric entries"),
    (np.array([[1.0, -np.inf]]), "invalid numeric entries"),
    (np.ones(3), "2-D"),
])
def test_invalid_matrices_are_refused(cost, message):
    with pytest.raises(ValueError, match=message):
        linear_sum_assignment(cost)


_CHILD = """
import json, sys
import numpy as np
sys.path.insert(0, "tests/unit")
from lsap_cases import matrices
from gcs_alloc.alloc import hungarian
out = [hungarian(c).tolist() for c in matrices(seed=2, count=1500)]
assert "scipy" not in sys.modules, "hungarian imported SciPy for a small matrix"
print(json.dumps(out))
"""


def test_hungarian_without_scipy_loaded_gives_what_it_gives_with_scipy():
    # A child that never imports SciPy takes the plain-Python path for these (all ≤ 10 × 10, so
    # ≤ 10 × 20 padded, well within SMALL_LSAP_WORK); this process has SciPy loaded, so here
    # hungarian() uses SciPy's.
    assert "scipy.optimize" in sys.modules
    proc = subprocess.run([sys.executable, "-c", _CHILD], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    child = json.loads(proc.stdout)
    here = [hungarian(c).tolist() for c in matrices(seed=2, count=1500)]
    assert child == here


_BATCH = """
import json, sys
import numpy as np
from gcs_alloc.alloc import hungarian
rng = np.random.default_rng(3)
out, first_with_scipy = [], None
for k in range(2500):
    out.append(hungarian(rng.random((24, 24))).tolist())
    if first_with_scipy is None and "scipy.optimize" in sys.modules:
        first_with_scipy = k
print(json.dumps({"out": out, "first_with_scipy": first_with_scipy}))
"""


def test_a_long_batch_moves_to_scipy_once_the_import_has_paid_and_nothing_changes():
    proc = subprocess.run([sys.executable, "-c", _BATCH], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    child = json.loads(proc.stdout)
    # A 24 × 24 solve counts 592 entries: SMALL_LSAP_WORK (10⁶) lasts some 1700 of them.
    assert child["first_with_scipy"] is not None and 500 < child["first_with_scipy"] < 2500
    rng = np.random.default_rng(3)
    assert child["out"] == [hungarian(rng.random((24, 24))).tolist() for _ in range(2500)]
