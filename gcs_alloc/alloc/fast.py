"""The paper's framework at fleet scale: re-solve each sigma point from the mean solution.

With independent vehicles (block-diagonal joint covariance) a sigma point moves one vehicle, so
it changes one row of the cost matrix (one column, for an uncertain task). Let σ be the optimal
assignment of the mean problem with duals (u, v) and reduced costs c̄ = c − u − v ≥ 0. For vehicle
i, one Dijkstra over the columns from σ(i) — the edge c → j weighs c̄[σ⁻¹(j), c], the row now on j
moving to c — gives d(j), the cheapest way to free column j for vehicle i. A sigma point that gives
row i the costs c′ is then solved exactly by j* = argmin_j (c′_j − v_j + d(j)), and its assignment
is σ changed along the Dijkstra path to j*. So the 2L+1 full solves become one shortest-path tree
per vehicle, cut short as soon as no column left can beat the best found for any of its points.

Rectangular problems are padded to square with zero-cost dummy rows or columns (a vehicle on a
dummy column has no task). Forbidden pairs (+inf) are not handled here: the caller falls back to
the naive loop. The kernels are compiled with numba: a Python loop over ~10⁹ steps would not do.

Why our own LSAP: SciPy's ``linear_sum_assignment`` returns no dual potentials, and this method
needs them. :func:`lsap_with_duals` is the same shortest-augmenting-path algorithm (Crouse 2016,
the one SciPy uses), returning u and v as well.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from gcs_alloc.alloc.problem import FloatArray

IntArray = NDArray[np.int64]


@njit(cache=True, inline="always")
def flip_path(cur: int, sink: int, path: np.ndarray, col4row: np.ndarray,
              row4col: np.ndarray) -> None:  # pragma: no cover - jit
    """Augment along the shortest path found from free row ``cur`` to free column ``sink``
    (``path[j]``: the row that reached column j): each row on it moves to the next column."""
    j = sink
    while True:
        r = path[j]
        row4col[j] = r
        nxt = col4row[r]
        col4row[r] = j
        j = nxt
        if r == cur:
            break


@njit(cache=True)
def _lsap(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - jit
    n = cost.shape[0]
    u = np.zeros(n)
    v = np.zeros(n)
    spc = np.empty(n)
    path = np.full(n, -1, np.int64)
    col4row = np.full(n, -1, np.int64)
    row4col = np.full(n, -1, np.int64)
    sr = np.zeros(n, np.bool_)
    sc = np.zeros(n, np.bool_)
    remaining = np.empty(n, np.int64)
    for cur in range(n):
        min_val = 0.0
        num_rem = n
        for it in range(n):
            remaining[it] = n - it - 1
        sr[:] = False
        sc[:] = False
        spc[:] = np.inf
        sink = -1
        i = cur
        while sink == -1:
            index = -1
            lowest = np.inf
            sr[i] = True
            for it in range(num_rem):
                j = remaining[it]
                r = min_val + cost[i, j] - u[i] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val == np.inf:
                return col4row, u, v  # infeasible; not reachable with finite costs
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            sc[j] = True
            num_rem -= 1
            remaining[index] = remaining[num_rem]
        u[cur] += min_val
        for r in range(n):
            if sr[r] and r != cur:
                u[r] += min_val - spc[col4row[r]]
        for j in range(n):
            if sc[j]:
                v[j] -= min_val - spc[j]
        flip_path(cur, sink, path, col4row, row4col)
    return col4row, u, v


def lsap_with_duals(cost: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
    """Optimal assignment of a square finite cost matrix, with dual potentials.

    Returns ``col4row`` (n,), ``u`` (n,), ``v`` (n,) with ``cost − u[:, None] − v[None, :] ≥ 0``
    (to rounding) and equality on the assigned pairs.
    """
    c = np.ascontiguousarray(cost, dtype=np.float64)
    return _lsap(c)


@njit(cache=True)
def _reduced_transposed(cost: np.ndarray, u: np.ndarray, v: np.ndarray,
                        row4col: np.ndarray) -> np.ndarray:  # pragma: no cover - jit
    """rt[c, j] = c̄[σ⁻¹(j), c] (clipped at 0): the edge c → j, contiguous along j."""
    n = cost.shape[0]
    rt = np.empty((n, n))
    for j in range(n):
        r = row4col[j]
        for c in range(n):
            w = cost[r, c] - u[r] - v[c]
            rt[c, j] = max(0.0, w)  # ≥ 0 in exact arithmetic
    return rt


@njit(cache=True)
def _floor(row: np.ndarray, v: np.ndarray, done: np.ndarray,
           skip_done: bool) -> tuple[float, int]:  # pragma: no cover - jit
    """min_j (row[j] − v[j]) and its column, over the unsettled columns when ``skip_done``: the
    bound below which no column can still beat a point's best."""
    lo = np.inf
    at = -1
    for j in range(row.shape[0]):
        if skip_done and done[j]:
            continue
        val = row[j] - v[j]
        if val < lo:
            lo = val
            at = j
    return lo, at


@njit(cache=True)
def _repair_group(g: int, rt: np.ndarray, v: np.ndarray, col4row: np.ndarray,
                  row4col: np.ndarray, owners: np.ndarray, new_rows: np.ndarray,
                  point_index: np.ndarray, out: np.ndarray, m_out: int,
                  n_real: int) -> int:  # pragma: no cover - jit
    """Group g: row ``owners[g]`` replaced by each of ``new_rows[g, k]``; write the optimal column
    of rows 0..m_out-1 into ``out[point_index[g, k]]`` (columns ≥ n_real as -1). Returns the
    number of Dijkstra steps taken. Allocates its own buffers, so groups can run on threads."""
    n = rt.shape[0]
    kp = new_rows.shape[1]
    dist = np.empty(n)
    pred = np.empty(n, np.int64)
    done = np.zeros(n, np.bool_)
    best = np.empty(kp)
    arg = np.empty(kp, np.int64)
    low = np.empty(kp)
    low_at = np.empty(kp, np.int64)
    remaining = np.empty(n, np.int64)
    g_steps = 0
    i = owners[g]
    s = col4row[i]
    for k in range(kp):
        best[k] = new_rows[g, k, s] - v[s]
        arg[k] = s
        low[k], low_at[k] = _floor(new_rows[g, k], v, done, False)
    for j in range(n):
        dist[j] = np.inf
        done[j] = False
        remaining[j] = j
    num_rem = n
    at = s  # where c sits in remaining
    dist[s] = 0.0
    pred[s] = -1
    c = s
    d_c = 0.0
    while c != -1:
        # Every column not yet settled is at least d_c away: stop when none can win.
        go_on = False
        for k in range(kp):
            if low[k] + d_c < best[k]:
                go_on = True
                break
        if not go_on:
            break
        done[c] = True
        g_steps += 1
        for k in range(kp):
            val = new_rows[g, k, c] - v[c] + d_c
            if val < best[k]:
                best[k] = val
                arg[k] = c
            if low_at[k] == c:
                # The bound's column is settled: tighten it over the columns left.
                low[k], low_at[k] = _floor(new_rows[g, k], v, done, True)
        # Relax the edges out of c and find the next closest column in the same pass, over
        # the columns not yet settled only (swap-removed from ``remaining``). Ties go to the
        # lowest column, as a scan in column order would give.
        num_rem -= 1
        remaining[at] = remaining[num_rem]
        nxt = -1
        d_next = np.inf
        row = rt[c]
        for it in range(num_rem):
            j = remaining[it]
            nd = d_c + row[j]
            dj = dist[j]
            if nd < dj:
                dist[j] = nd
                pred[j] = c
                dj = nd
            if dj < d_next or (dj == d_next and j < nxt):
                d_next = dj
                nxt = j
                at = it
        c = nxt
        d_c = d_next
    for k in range(kp):
        p = point_index[g, k]
        for r in range(m_out):
            col = col4row[r]
            out[p, r] = col if col < n_real else -1
        j = arg[k]
        if i < m_out:
            out[p, i] = j if j < n_real else -1
        while j != s:
            c = pred[j]
            r = row4col[j]
            if r < m_out:
                out[p, r] = c if c < n_real else -1
            j = c
    return g_steps


# Two loops over the groups, one threaded: threads pay off from a few hundred rows; below that
# their start-up costs more than the work. (Two module-level functions, not one body jitted
# twice: numba's cache keys on the Python function, so the second dispatcher of one function
# loads whichever compilation was cached first, and the parallel one silently ran serial.)
@njit(cache=True, parallel=True)
def _repair_parallel(rt: np.ndarray, v: np.ndarray, col4row: np.ndarray, row4col: np.ndarray,
                     owners: np.ndarray, new_rows: np.ndarray, point_index: np.ndarray,
                     out: np.ndarray, m_out: int, n_real: int) -> int:  # pragma: no cover - jit
    steps = 0
    for g in prange(new_rows.shape[0]):
        steps += _repair_group(g, rt, v, col4row, row4col, owners, new_rows, point_index, out,
                               m_out, n_real)
    return steps


@njit(cache=True)
def _repair_serial(rt: np.ndarray, v: np.ndarray, col4row: np.ndarray, row4col: np.ndarray,
                   owners: np.ndarray, new_rows: np.ndarray, point_index: np.ndarray,
                   out: np.ndarray, m_out: int, n_real: int) -> int:  # pragma: no cover - jit
    steps = 0
    for g in range(new_rows.shape[0]):
        steps += _repair_group(g, rt, v, col4row, row4col, owners, new_rows, point_index, out,
                               m_out, n_real)
    return steps


#: Below this many (groups × columns) the serial kernel is used.
PARALLEL_MIN_WORK = 50_000


class RowRepair:
    """Re-solves of a square finite cost matrix with one row replaced, from its optimum.

    ``cost`` is (n, n) with optimal ``col4row`` and duals ``u``, ``v`` (from
    :func:`lsap_with_duals`). Building it computes the reduced costs once (one n×n array); each
    :meth:`rows` call then repairs any number of replaced rows against them.
    """

    __slots__ = ("_col4row", "_row4col", "_rt", "_v")

    def __init__(self, cost: FloatArray, u: FloatArray, v: FloatArray, col4row: IntArray) -> None:
        n = cost.shape[0]
        self._col4row = np.ascontiguousarray(col4row, dtype=np.int64)
        self._row4col = np.empty(n, np.int64)
        self._row4col[self._col4row] = np.arange(n)
        self._v = np.ascontiguousarray(v, dtype=np.float64)
        self._rt = _reduced_transposed(np.ascontiguousarray(cost, dtype=np.float64),
                                       np.ascontiguousarray(u, dtype=np.float64), self._v,
                                       self._row4col)

    def rows(self, owners: IntArray, new_rows: FloatArray, point_index: IntArray,
             out: NDArray[np.intp], m_out: int, n_real: int) -> int:
        """Optimal assignments when row ``owners[g]`` is replaced by ``new_rows[g, k]``.

        ``new_rows`` is (G, K, n). Writes the column of rows ``0..m_out-1`` for replacement
        (g, k) into ``out[point_index[g, k]]``, with columns ``≥ n_real`` (padding) as -1.
        Returns the number of Dijkstra steps taken (a measure of the work).
        """
        n = self._rt.shape[0]
        args = (self._rt, self._v, self._col4row, self._row4col,
                np.ascontiguousarray(owners, dtype=np.int64),
                np.ascontiguousarray(new_rows, dtype=np.float64),
                np.ascontiguousarray(point_index, dtype=np.int64), out, m_out, n_real)
        if len(owners) * n < PARALLEL_MIN_WORK:
            return int(_repair_serial(*args))
        # One vehicle at a time to whichever thread is free: their trees differ a lot in size,
        # and equal static shares left one thread waiting (0.93 -> 0.87 s at m = 1000, 3-D).
        with numba.parallel_chunksize(1):
            return int(_repair_parallel(*args))
