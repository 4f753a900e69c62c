"""The clairvoyant optimum of many draws, warm-started from one optimum (numba).

Called by :mod:`gcs_alloc.alloc.confidence`; kept apart so that importing the core does not
import numba. For draw s, the costs are c_ij = scale_i ‖x_si − t_sj‖ over the square problem
padded with zero-cost rows or columns (``big`` for a forbidden pair). Starting from the column
potentials ``v0`` and assignment ``col0`` of the expected-cost problem:

1. each real row's potential u_i is its minimum of c_ij − v_j in the draw (so every reduced cost
   is ≥ 0); it keeps its column if that column attains the minimum, else it is free;
2. a padding row (all costs 0) keeps its column when that column's potential is the largest (to
   a relative 1e-12; the potentials of the columns padding rows hold are equal in exact
   arithmetic);
3. each free row is routed by one shortest augmenting path (Dijkstra on reduced costs), exactly
   the step of :func:`gcs_alloc.alloc.fast._lsap`.

The result is an optimal assignment of the draw: the potentials stay feasible and every assigned
pair tight. Most rows keep their column, so a draw costs one pass over its m × n costs plus a few
short paths, instead of a full solve.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _c(veh: np.ndarray, task: np.ndarray, scale: np.ndarray, forb: np.ndarray, big: float,
       s: int, i: int, j: int, m: int, n: int) -> float:  # pragma: no cover - jit
    if i >= m or j >= n:
        return 0.0
    if forb[i, j]:
        return big
    acc = 0.0
    for k in range(veh.shape[2]):
        t = veh[s, i, k] - task[s, j, k]
        acc += t * t
    return scale[i] * np.sqrt(acc)


@njit(cache=True)
def _one_draw(s: int, veh: np.ndarray, task: np.ndarray, scale: np.ndarray, forb: np.ndarray,
              big: float, v0: np.ndarray, col0: np.ndarray, thr: np.ndarray, out: np.ndarray,
              over: np.ndarray, cost: np.ndarray) -> int:  # pragma: no cover - jit
    m = veh.shape[1]
    n = task.shape[1]
    size = v0.shape[0]
    cost[:, :] = 0.0
    dim = veh.shape[2]
    for i in range(m):
        row = cost[i]
        for j in range(n):
            acc = 0.0
            for k in range(dim):
                t = veh[s, i, k] - task[s, j, k]
                acc += t * t
            row[j] = scale[i] * np.sqrt(acc)
        orow = over[i]
        trow = thr[i]
        for j in range(n):
            if row[j] > trow[j]:
                orow[j] += 1
        for j in range(n):
            if forb[i, j]:
                row[j] = big
    v = v0.copy()
    u = np.empty(size)
    col4row = np.full(size, -1, np.int64)
    row4col = np.full(size, -1, np.int64)
    free = np.empty(size, np.int64)
    nfree = 0
    vmax = -np.inf
    for j in range(size):
        if v[j] > vmax:
            vmax = v[j]
    tol = 1e-12 * (1.0 + abs(vmax))
    for i in range(size):
        j0 = col0[i]
        if i >= m:
            if v[j0] >= vmax - tol:
                u[i] = -v[j0]
                col4row[i] = j0
                row4col[j0] = i
            else:
                u[i] = -vmax
                free[nfree] = i
                nfree += 1
            continue
        lo = np.inf
        row = cost[i]
        for j in range(size):
            a = row[j] - v[j]
            if a < lo:
                lo = a
        u[i] = lo
        if row[j0] - v[j0] <= lo:
            col4row[i] = j0
            row4col[j0] = i
        else:
            free[nfree] = i
            nfree += 1

    spc = np.empty(size)
    path = np.full(size, -1, np.int64)
    sr = np.zeros(size, np.bool_)
    sc = np.zeros(size, np.bool_)
    remaining = np.empty(size, np.int64)
    steps = 0
    for f in range(nfree):
        cur = free[f]
        min_val = 0.0
        num_rem = size
        for it in range(size):
            remaining[it] = size - it - 1
        sr[:] = False
        sc[:] = False
        spc[:] = np.inf
        sink = -1
        i = cur
        while sink == -1:
            steps += 1
            index = -1
            lowest = np.inf
            sr[i] = True
            row = cost[i]
            base = min_val - u[i]
            for it in range(num_rem):
                j = remaining[it]
                r = base + row[j] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            sc[j] = True
            num_rem -= 1
            remaining[index] = remaining[num_rem]
        u[cur] += min_val
        for r in range(size):
            if sr[r] and r != cur:
                u[r] += min_val - spc[col4row[r]]
        for j in range(size):
            if sc[j]:
                v[j] -= min_val - spc[j]
        j = sink
        while True:
            r = path[j]
            row4col[j] = r
            nxt = col4row[r]
            col4row[r] = j
            j = nxt
            if r == cur:
                break

    for i in range(m):
        j = col4row[i]
        out[s, i] = j if (j < n and not forb[i, j]) else -1
    return steps


@njit(cache=True, parallel=True)
def sample_optima(veh: np.ndarray, task: np.ndarray, scale: np.ndarray, forb: np.ndarray,
                  big: float, v0: np.ndarray, col0: np.ndarray, thr: np.ndarray,
                  out: np.ndarray, over: np.ndarray, lanes: int) -> int:  # pragma: no cover - jit
    """Optimum of every draw into ``out`` (draws, m) (-1: no task), on ``lanes`` threads; into
    ``over[lane]`` (lanes, m, n) the count of draws in which c_ij > ``thr[i, j]``. Returns the
    number of Dijkstra steps taken."""
    draws = veh.shape[0]
    size = v0.shape[0]
    steps = 0
    for lane in prange(lanes):
        cost = np.empty((size, size))  # one draw's costs at a time, reused by the lane
        for s in range(lane, draws, lanes):
            steps += _one_draw(s, veh, task, scale, forb, big, v0, col0, thr, out, over[lane],
                               cost)
    return steps
