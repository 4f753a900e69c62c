"""The linear sum assignment problem for small matrices, in plain Python, as SciPy solves it.

``gcs-alloc solve`` on a handful of vehicles solves a few hundred 4 × 4 assignment problems
(Γ0, E[c], and one per confidence draw), and importing ``scipy.optimize`` for them costs ten
times more than solving them. :func:`linear_sum_assignment` here is SciPy's algorithm step for
step (Crouse's shortest augmenting path, ``scipy/optimize/rectangular_lsap/rectangular_lsap.cpp``
as of the pinned SciPy 1.17: the same order of floating-point operations, the same tie-breaks),
so it returns the same assignment as ``scipy.optimize.linear_sum_assignment``, ties included
(``tests/unit/test_alloc_lsap.py`` compares them). It runs in O(n³) Python steps, 10-30× slower
than SciPy's C++: :func:`gcs_alloc.alloc.allocators.hungarian` says when to use which.

It must not import SciPy (that is its reason to exist).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc.problem import FloatArray

IntArray = NDArray[np.intp]


def linear_sum_assignment(cost: FloatArray) -> tuple[IntArray, IntArray]:
    """Minimum-cost assignment of ``min(nr, nc)`` rows to distinct columns; SciPy's result.

    Parameters
    ----------
    cost : (nr, nc) array
        The cost of each (row, column) pair; ``+inf`` marks a forbidden pair.

    Returns
    -------
    row_ind, col_ind : (min(nr, nc),) int arrays
        Row ``row_ind[k]`` takes column ``col_ind[k]``; ``row_ind`` is sorted.

    Raises
    ------
    ValueError
        The matrix is not 2-D or contains NaN or -inf, or no assignment avoids every forbidden
        pair (the messages are SciPy's).

    Notes
    -----
    The matrix is transposed when it has more rows than columns, and solved row by row: each row's shortest augmenting path (Dijkstra on reduced costs) ends at the
    first free column, the dual potentials are updated and the path flipped. Among columns at the
    same path cost, a free one is preferred (the last free one in scan order), else the first; the
    columns are scanned in SciPy's order (from the last, with swap-removal), so a constant matrix
    gives the identity.

    References
    ----------
    D. F. Crouse, "On implementing 2D rectangular assignment algorithms," IEEE Transactions on
    Aerospace and Electronic Systems 52(4):1679-1696, 2016. doi:10.1109/TAES.2016.140952

    Examples
    --------
    >>> rows, cols = linear_sum_assignment(np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0]]))
    >>> rows.tolist(), cols.tolist()
    ([0, 1], [1, 0])
    """
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"expected a matrix (2-D array), got a {c.ndim}-D array")
    transpose = c.shape[1] < c.shape[0]
    if transpose:
        c = c.T
    nr, nc = c.shape
    if nr == 0 or nc == 0:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty.copy()
    lowest = float(c.min())  # NaN if any entry is NaN: one pass finds both
    if math.isnan(lowest) or lowest == -math.inf:
        raise ValueError("matrix contains invalid numeric entries")
    col4row = _solve(c.tolist(), nr, nc)
    if col4row is None:
        raise ValueError("cost matrix is infeasible")
    assigned = np.asarray(col4row, dtype=np.intp)
    if transpose:
        order = np.argsort(assigned)
        return assigned[order], order.astype(np.intp)
    return np.arange(nr, dtype=np.intp), assigned


def _solve(cost: list[list[float]], nr: int, nc: int) -> list[int] | None:
    """Column of each row (nr ≤ nc, no NaN or -inf), or None when infeasible."""
    inf = math.inf
    u = [0.0] * nr
    v = [0.0] * nc
    path = [-1] * nc
    col4row = [-1] * nr
    row4col = [-1] * nc
    for cur in range(nr):
        # One shortest augmenting path from row ``cur`` (SciPy's augmenting_path).
        min_val = 0.0
        remaining = list(range(nc - 1, -1, -1))
        spc = [inf] * nc
        rows_seen: list[int] = []
        cols_seen: list[int] = []
        i = cur
        sink = -1
        while sink == -1:
            index = -1
            lowest = inf
            rows_seen.append(i)
            row = cost[i]
            base = min_val
            ui = u[i]
            for it, j in enumerate(remaining):
                r = base + row[j] - ui - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                s = spc[j]
                if s < lowest or (s == lowest and row4col[j] == -1):
                    lowest = s
                    index = it
            min_val = lowest
            if min_val == inf:
                return None
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            cols_seen.append(j)
            last = remaining.pop()
            if index < len(remaining):
                remaining[index] = last
        # Dual update, then flip the path.
        u[cur] += min_val
        for i in rows_seen:
            if i != cur:
                u[i] += min_val - spc[col4row[i]]
        for j in cols_seen:
            v[j] -= min_val - spc[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    return col4row
