"""Task allocators f_TA: a cost matrix in, an assignment out.

The paper's framework treats the allocator as a black box, so any callable
``(m, n) cost -> (m,) task index per vehicle`` works (``-1``: the vehicle gets no task). ``+inf``
marks a forbidden pair. Two ship here: the optimal :func:`hungarian` (SciPy's
``linear_sum_assignment``) and :func:`greedy`, the cheapest-pair-first heuristic, to show that the
framework does not depend on which one it wraps.

:func:`hungarian` solves small matrices with :mod:`gcs_alloc.alloc.lsap`, SciPy's algorithm in
plain Python with SciPy's results, so that a small decision never pays the 0.7 s of importing
``scipy.optimize``; a process that has loaded SciPy anyway (the daemon: its engine uses it), or
has done as much work in plain Python as the import would have cost (a long batch), gets SciPy's
speed. Which solver ran never shows in a result.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc import lsap
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.errors import InputError

IntArray = NDArray[np.intp]
Allocator = Callable[[FloatArray], IntArray]
UNASSIGNED = -1


def _checked(cost: FloatArray) -> FloatArray:
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] == 0 or c.shape[1] == 0:
        raise InputError(f"cost matrix must be a non-empty 2-D array, got shape {c.shape}")
    lowest = c.min()  # NaN if any entry is NaN
    if np.isnan(lowest) or lowest == -np.inf:
        raise InputError("cost matrix contains NaN or -inf")
    return c


#: Up to this many rows or columns (the larger side) the plain-Python solver may take a matrix:
#: up to 24 a decision makes ~258 solves (Γ0, E[c], each confidence draw), 0.15 s at most
#: against 0.7 s of import; from 25 the draws go to the numba kernel and two solves remain
#: (benchmarks/lsap.py).
SMALL_LSAP_SIZE = 32
#: How much work the plain-Python solver does in one process before SciPy is imported instead, in
#: matrix entries (a call counts rows × columns + 16 for its fixed cost, 0.5-1 µs each here): about
#: the 0.7 s of the import. A one-off decision never pays for SciPy; a long batch pays at most
#: about twice what it would have with SciPy from the start (the ski-rental rule).
SMALL_LSAP_WORK = 1_000_000


class _SmallLsapWork:
    """Entries the plain-Python solver has done in this process (a cost account, not a result)."""

    done = 0


def _linear_sum_assignment(c: FloatArray) -> tuple[IntArray, IntArray]:
    """SciPy's ``linear_sum_assignment`` of ``c``, by whichever costs less here: the same result.

    SciPy solves 10-30× faster but takes 0.7 s to import: our copy takes the small matrices of a
    process that has not loaded SciPy, until it has spent about what the import costs.
    """
    if (max(c.shape) <= SMALL_LSAP_SIZE and _SmallLsapWork.done < SMALL_LSAP_WORK
            and "scipy.optimize" not in sys.modules):
        _SmallLsapWork.done += c.shape[0] * c.shape[1] + 16
        return lsap.linear_sum_assignment(c)
    # SciPy ships no type information and the project does not depend on scipy-stubs.
    from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

    rows, cols = linear_sum_assignment(c)
    return rows, cols


def hungarian(cost: FloatArray) -> IntArray:
    """Minimum-cost assignment of ``min(m, n)`` pairs, avoiding ``+inf`` (forbidden) pairs.

    When forbidden pairs make a full assignment impossible, the largest number of vehicles that can
    be assigned is assigned (at least cost among such), and the rest get ``-1``: one unassignable
    vehicle never blocks the others.

    Examples
    --------
    >>> hungarian(np.array([[4.0, 1.0], [2.0, 3.0]])).tolist()
    [1, 0]
    """
    c = _checked(cost)
    m, n = c.shape
    out = np.full(m, UNASSIGNED, dtype=np.intp)
    forbidden = np.isinf(c)
    if not forbidden.any():
        rows, cols = _linear_sum_assignment(c)
        out[rows] = cols
        return out
    # Each vehicle may fall back to a private dummy column whose cost exceeds any sum of real
    # costs, so the solver first maximises the number of real pairs, then minimises their cost.
    finite = c[~forbidden]
    big = (float(np.abs(finite).sum()) + 1.0) * 2.0 if finite.size else 1.0
    padded = np.full((m, n + m), np.inf)
    padded[:, :n] = c
    padded[np.arange(m), n + np.arange(m)] = big
    rows, cols = _linear_sum_assignment(padded)
    real = cols < n
    out[rows[real]] = cols[real]
    return out


def greedy(cost: FloatArray) -> IntArray:
    """Cheapest remaining pair first, until vehicles or tasks run out; never optimal in general.

    Ties are broken by row-major order, so the result is deterministic.
    """
    c = _checked(cost)
    m, n = c.shape
    out = np.full(m, UNASSIGNED, dtype=np.intp)
    row_free = np.ones(m, dtype=bool)
    col_free = np.ones(n, dtype=bool)
    left = min(m, n)
    for flat in np.argsort(c, axis=None, kind="stable"):
        i, j = divmod(int(flat), n)
        if np.isinf(c[i, j]):
            break
        if row_free[i] and col_free[j]:
            out[i] = j
            row_free[i] = col_free[j] = False
            left -= 1
            if left == 0:
                break
    return out


ALLOCATORS: dict[str, Allocator] = {"hungarian": hungarian, "greedy": greedy}


def assignment_matrix(task_of_vehicle: IntArray, n: int) -> FloatArray:
    """Binary (m, n) matrix Γ with Γ[i, j] = 1 where vehicle i takes task j."""
    m = task_of_vehicle.shape[0]
    g = np.zeros((m, n))
    rows = np.flatnonzero(task_of_vehicle >= 0)
    g[rows, task_of_vehicle[rows]] = 1.0
    return g


def assignment_cost(cost: FloatArray, task_of_vehicle: IntArray) -> float:
    """Total of ``cost[i, task_of_vehicle[i]]`` over assigned vehicles."""
    rows = np.flatnonzero(task_of_vehicle >= 0)
    return float(cost[rows, task_of_vehicle[rows]].sum())
