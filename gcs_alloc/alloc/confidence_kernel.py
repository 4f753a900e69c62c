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
from numba import njit

from gcs_alloc.alloc.fast import flip_path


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
    return float(scale[i] * np.sqrt(acc))


@njit(cache=True, inline="always")
def _augment(cur: int, sink: int, min_val: float, rows_seen: np.ndarray, nrows: int,
             cols_seen: np.ndarray, ncols: int, spc: np.ndarray, path: np.ndarray, u: np.ndarray,
             v: np.ndarray, col4row: np.ndarray, row4col: np.ndarray) -> None:  # pragma: no cover
    """End of one free row's shortest path (length ``min_val``): the potentials of the rows and
    columns it settled move by their slack, then the assignment flips along the path."""
    u[cur] += min_val
    for t in range(nrows):
        r = rows_seen[t]
        if r != cur:
            u[r] += min_val - spc[col4row[r]]
    for t in range(ncols):
        j = cols_seen[t]
        v[j] -= min_val - spc[j]
    flip_path(cur, sink, path, col4row, row4col)


#: Most bids one draw's row reduction may make, per row of the problem, before it leaves the
#: rest to the augmenting paths (a chain of bids that each lower a price by a rounding error could
#: otherwise run long).
_BIDS_PER_ROW = 2


@njit(cache=True, inline="always")
def _bid(i: int, j1: int, u1: float, j2: int, u2: float, u: np.ndarray, v: np.ndarray,
         col4row: np.ndarray, row4col: np.ndarray) -> tuple[int, bool]:  # pragma: no cover
    """Free row i, whose two lowest reduced costs are u1 (column j1) and u2 (j2), takes j1 and
    lowers its price until j2 is as good (or, on a tie with j1 held, takes j2 as it is). Returns
    the row it pushed off (-1: none) and whether the price fell."""
    strict = u1 < u2
    if strict:
        v[j1] -= u2 - u1
    elif row4col[j1] >= 0:
        j1 = j2
    i0 = row4col[j1]
    if i0 >= 0:
        col4row[i0] = -1
    col4row[i] = j1
    row4col[j1] = i
    u[i] = u2
    return i0, strict


@njit(cache=True, inline="always")
def _requeue(free: np.ndarray, k: int, nfree: int, i0: int, strict: bool) -> tuple[int, int]:
    # pragma: no cover - jit
    """Where the row a bid pushed off goes: bid again at once if the price fell, else next pass."""
    if i0 >= 0:
        if strict:
            k -= 1
            free[k] = i0
        else:
            free[nfree] = i0
            nfree += 1
    return k, nfree


@njit(cache=True)
def _reduce_dense(cost: np.ndarray, u: np.ndarray, v: np.ndarray, col4row: np.ndarray,
                  row4col: np.ndarray, free: np.ndarray, nfree: int) -> int:  # pragma: no cover
    """Jonker and Volgenant's augmenting row reduction (two passes over the free rows): each free
    row bids for its cheapest column as in an auction without ε. The potentials stay feasible
    and every assigned pair tight, so the augmenting paths that follow still end optimal; most
    free rows are settled here by one scan of their row instead of a shortest-path search.
    Returns how many rows are still free (``free[:count]``)."""
    size = v.shape[0]
    if size < 2:
        return nfree
    budget = _BIDS_PER_ROW * size
    for _ in range(2):
        k = 0
        prv = nfree
        nfree = 0
        while k < prv:
            if budget == 0:  # the rest, unprocessed, joins those for the next step
                for t in range(k, prv):
                    free[nfree] = free[t]
                    nfree += 1
                return nfree
            budget -= 1
            i = free[k]
            k += 1
            row = cost[i]
            u1 = np.inf
            u2 = np.inf
            j1 = -1
            j2 = -1
            for j in range(size):
                h = row[j] - v[j]
                if h < u2:
                    if h >= u1:
                        u2 = h
                        j2 = j
                    else:
                        u2 = u1
                        j2 = j1
                        u1 = h
                        j1 = j
            i0, strict = _bid(i, j1, u1, j2, u2, u, v, col4row, row4col)
            k, nfree = _requeue(free, k, nfree, i0, strict)
    return nfree


#: Stands for "not reached" and "settled" in :func:`_route` (finite, unlike inf, so that the scan
#: may add it; far above any cost: forbidden pairs cost ``big`` ≈ size × the largest cost).
_FAR = 1e300


@njit(cache=True)
def _route(cur: int, cost: np.ndarray, u: np.ndarray, v: np.ndarray, col4row: np.ndarray,
           row4col: np.ndarray, spc: np.ndarray, shut: np.ndarray, path: np.ndarray,
           rows_seen: np.ndarray, cols_seen: np.ndarray) -> int:  # pragma: no cover - jit
    """One free row's shortest augmenting path on dense costs (Dijkstra on reduced costs, the
    step of :func:`gcs_alloc.alloc.fast._lsap`), then the augmentation. Returns its steps.

    Each step scans every column, a settled one masked by adding ``_FAR`` (``shut``) rather than
    skipped through an index list, so that the scan and the minimum are branch-free loops the
    compiler vectorises: 4-5 times faster per step at 100 columns. The distances are the same
    sums as the index-list form's; of tied columns the first free one, else the first, is taken.
    """
    size = v.shape[0]
    for j in range(size):
        spc[j] = _FAR
        shut[j] = 0.0
    min_val = 0.0
    nrows = 0
    ncols = 0
    steps = 0
    i = cur
    while True:
        steps += 1
        rows_seen[nrows] = i
        nrows += 1
        row = cost[i]
        base = min_val - u[i]
        for j in range(size):
            r = base + row[j] - v[j] + shut[j]
            better = r < spc[j]
            spc[j] = r if better else spc[j]
            path[j] = i if better else path[j]
        lowest = _FAR
        for j in range(size):
            lowest = min(lowest, spc[j] + shut[j])
        pick = -1
        for j in range(size):
            if shut[j] == 0.0 and spc[j] == lowest:
                if pick == -1:
                    pick = j
                if row4col[j] == -1:
                    pick = j
                    break
        min_val = lowest
        cols_seen[ncols] = pick
        ncols += 1
        shut[pick] = _FAR
        if row4col[pick] == -1:
            break
        i = row4col[pick]
    _augment(cur, pick, min_val, rows_seen, nrows, cols_seen, ncols, spc, path, u, v, col4row,
             row4col)
    return steps


@njit(cache=True)
def _one_draw(s: int, veh: np.ndarray, task_t: np.ndarray, scale: np.ndarray, forb: np.ndarray,
              big: float, v0: np.ndarray, col0: np.ndarray, thr: np.ndarray, out: np.ndarray,
              over: np.ndarray, cost: np.ndarray) -> int:  # pragma: no cover - jit
    """Draw s. ``task_t`` is (draws, d, n), so that a row's costs are computed a coordinate at a
    time along the tasks (loops the compiler vectorises: 4 ms instead of 20 for 256 draws of
    100 × 100 in 3-D, the same bits); ``cost`` (size, size) is the lane's buffer, its padding
    zero."""
    m = veh.shape[1]
    n = task_t.shape[2]
    size = v0.shape[0]
    dim = veh.shape[2]
    for i in range(m):
        row = cost[i]
        for j in range(n):
            row[j] = 0.0
        for k in range(dim):
            x = veh[s, i, k]
            tk = task_t[s, k]
            for j in range(n):
                t = x - tk[j]
                row[j] += t * t
        sc = scale[i]
        orow = over[i]
        trow = thr[i]
        frow = forb[i]
        for j in range(n):
            c = sc * np.sqrt(row[j])
            orow[j] += c > trow[j]
            row[j] = big if frow[j] else c
    v = v0.copy()
    u = np.empty(size)
    col4row = np.full(size, -1, np.int64)
    row4col = np.full(size, -1, np.int64)
    free = np.empty(size, np.int64)
    nfree = 0
    vmax = -np.inf
    for j in range(size):
        vmax = max(vmax, v[j])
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
            lo = min(lo, a)
        u[i] = lo
        if row[j0] - v[j0] <= lo:
            col4row[i] = j0
            row4col[j0] = i
        else:
            free[nfree] = i
            nfree += 1

    nfree = _reduce_dense(cost, u, v, col4row, row4col, free, nfree)

    spc = np.empty(size)
    shut = np.empty(size)
    path = np.full(size, -1, np.int64)
    rows_seen = np.empty(size, np.int64)
    cols_seen = np.empty(size, np.int64)
    steps = 0
    for f in range(nfree):
        steps += _route(free[f], cost, u, v, col4row, row4col, spc, shut, path, rows_seen,
                        cols_seen)

    for i in range(m):
        j = col4row[i]
        out[s, i] = j if (j < n and not forb[i, j]) else -1
    return steps


# The kernels below take one lane of the draws (s = lane, lane + lanes, ...) and release the GIL;
# the caller runs the lanes on threads of its own. numba's prange over the lanes was slower: at
# m = 100 (3-D, 256 draws) 31.6 ms on 2 cores against 24.3 ms for two threads each running the
# serial kernel (46.6 ms on one), the same optima.


@njit(cache=True, nogil=True)
def sample_optima(veh: np.ndarray, task_t: np.ndarray, scale: np.ndarray, forb: np.ndarray,
                  big: float, v0: np.ndarray, col0: np.ndarray, thr: np.ndarray,
                  out: np.ndarray, over: np.ndarray, lane: int,
                  lanes: int) -> int:  # pragma: no cover - jit
    """Optimum of the lane's draws into ``out`` (draws, m) (-1: no task); into ``over[lane]``
    (lanes, m, n) the count of its draws in which c_ij > ``thr[i, j]``. Returns the number of
    Dijkstra steps taken."""
    draws = veh.shape[0]
    size = v0.shape[0]
    steps = 0
    cost = np.zeros((size, size))  # one draw's costs at a time, reused by the lane
    for s in range(lane, draws, lanes):
        steps += _one_draw(s, veh, task_t, scale, forb, big, v0, col0, thr, out, over[lane], cost)
    return steps


# --- the sparse kernel: candidate edges only, certified against the rest ------------------------
#
# Most pairs are never optimal in any draw: their reduced cost in the expected-cost problem is far
# above what a draw can move it. Each row keeps its k cheapest columns by that reduced cost (its
# planned one among them); a draw computes the costs of those edges only, and routes its free rows
# over them with a heap. The rest is certified, not computed: for straight-line costs
# |c_sij − c0_ij| ≤ scale_i (e_si + F_s), with c0 the cost at the mean positions, e_si how far
# vehicle i's draw is from its mean and F_s the farthest any uncertain task's draw is from its
# mean. Column potentials only fall during augmentation (v ≤ v0), so every left-out edge's reduced
# cost is at least R_i − scale_i (e_si + F_s) − u_i, with R_i = min over left-out real columns of
# c0_ij − v0_j, precomputed once (padding and forbidden columns do not move: their bound is
# exact). A row whose bound is not ≥ 0 has its left-out edges computed; if one of them is
# negative after all, the draw is solved again by the dense kernel above. Every draw's result is
# therefore optimal; only the work differs.


@njit(cache=True, inline="always")
def _heap_push(hk: np.ndarray, hv: np.ndarray, size: int, key: float,
               val: int) -> int:  # pragma: no cover - jit
    pos = size
    hk[pos] = key
    hv[pos] = val
    while pos > 0:
        parent = (pos - 1) >> 1
        if hk[parent] <= hk[pos]:
            break
        hk[parent], hk[pos] = hk[pos], hk[parent]
        hv[parent], hv[pos] = hv[pos], hv[parent]
        pos = parent
    return size + 1


@njit(cache=True, inline="always")
def _heap_pop(hk: np.ndarray, hv: np.ndarray, size: int) -> int:  # pragma: no cover - jit
    """Remove the root (read hk[0], hv[0] before calling); returns the new size."""
    size -= 1
    hk[0] = hk[size]
    hv[0] = hv[size]
    pos = 0
    while True:
        left = 2 * pos + 1
        if left >= size:
            break
        small = left
        if left + 1 < size and hk[left + 1] < hk[left]:
            small = left + 1
        if hk[pos] <= hk[small]:
            break
        hk[small], hk[pos] = hk[pos], hk[small]
        hv[small], hv[pos] = hv[pos], hv[small]
        pos = small
    return size


@njit(cache=True)
def _sparse_draw(s: int, veh: np.ndarray, task: np.ndarray, vmean: np.ndarray,
                 tmean: np.ndarray, t_unc: np.ndarray, scale: np.ndarray, forb: np.ndarray,
                 big: float, v0: np.ndarray, col0: np.ndarray, ptr: np.ndarray,
                 cols: np.ndarray, r_move: np.ndarray, r_fixed: np.ndarray, thr: np.ndarray,
                 out: np.ndarray, over: np.ndarray, cc: np.ndarray,
                 mark: np.ndarray) -> int:  # pragma: no cover - jit
    """One draw on the candidate edges. Returns 0, or 1 when the draw needs the dense kernel
    (``over`` is then left untouched for this draw)."""
    m = veh.shape[1]
    n = task.shape[1]
    dim = veh.shape[2]
    size = v0.shape[0]
    # How far this draw moved each vehicle, and the farthest uncertain task.
    far = 0.0
    for j in range(n):
        if t_unc[j]:
            acc = 0.0
            for k in range(dim):
                t = task[s, j, k] - tmean[j, k]
                acc += t * t
            far = max(far, np.sqrt(acc))
    slack = np.empty(size)
    for i in range(size):
        if i >= m:
            slack[i] = 0.0
            continue
        acc = 0.0
        for k in range(dim):
            t = veh[s, i, k] - vmean[i, k]
            acc += t * t
        slack[i] = scale[i] * (np.sqrt(acc) + far)

    v = v0.copy()
    u = np.empty(size)
    col4row = np.full(size, -1, np.int64)
    row4col = np.full(size, -1, np.int64)
    free = np.empty(size, np.int64)
    nfree = 0
    for i in range(size):
        lo = np.inf
        for t in range(ptr[i], ptr[i + 1]):
            j = cols[t]
            c = _c(veh, task, scale, forb, big, s, i, j, m, n)
            cc[t] = c
            lo = min(lo, c - v[j])
        floor = min(r_move[i] - slack[i], r_fixed[i])
        if lo > floor:  # a left-out column may be lower: this row's minimum over all of them
            for t in range(ptr[i], ptr[i + 1]):
                mark[cols[t]] = True
            for j in range(size):
                if not mark[j]:
                    a = _c(veh, task, scale, forb, big, s, i, j, m, n) - v[j]
                    lo = min(lo, a)
            for t in range(ptr[i], ptr[i + 1]):
                mark[cols[t]] = False
        u[i] = lo
        j0 = col0[i]
        tight = False
        for t in range(ptr[i], ptr[i + 1]):
            if cols[t] == j0:
                tight = cc[t] - v[j0] <= lo
                break
        if tight:
            col4row[i] = j0
            row4col[j0] = i
        else:
            free[nfree] = i
            nfree += 1

    spc = np.full(size, np.inf)
    path = np.full(size, -1, np.int64)
    sr = np.zeros(size, np.bool_)
    sc = np.zeros(size, np.bool_)
    rows_seen = np.empty(size, np.int64)
    cols_seen = np.empty(size, np.int64)
    touched = np.empty(size, np.int64)
    cap = cols.shape[0] + size
    hk = np.empty(cap)
    hv = np.empty(cap, np.int64)
    for f in range(nfree):
        cur = free[f]
        min_val = 0.0
        nrows = 0
        ncols = 0
        ntouch = 0
        hsize = 0
        sink = -1
        i = cur
        while sink == -1:
            sr[i] = True
            rows_seen[nrows] = i
            nrows += 1
            base = min_val - u[i]
            for t in range(ptr[i], ptr[i + 1]):
                j = cols[t]
                if sc[j]:
                    continue
                r = base + cc[t] - v[j]
                if r < spc[j]:
                    if spc[j] == np.inf:
                        touched[ntouch] = j
                        ntouch += 1
                    spc[j] = r
                    path[j] = i
                    hsize = _heap_push(hk, hv, hsize, r, j)
            j = -1
            while hsize > 0:
                key = hk[0]
                cand = hv[0]
                hsize = _heap_pop(hk, hv, hsize)
                if not sc[cand] and key == spc[cand]:
                    j = cand
                    break
            if j == -1:  # no augmenting path over the candidate edges
                for t in range(ntouch):
                    spc[touched[t]] = np.inf
                for t in range(nrows):
                    sr[rows_seen[t]] = False
                for t in range(ncols):
                    sc[cols_seen[t]] = False
                return 1
            min_val = spc[j]
            sc[j] = True
            cols_seen[ncols] = j
            ncols += 1
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
        _augment(cur, sink, min_val, rows_seen, nrows, cols_seen, ncols, spc, path, u, v,
                 col4row, row4col)
        for t in range(ntouch):
            spc[touched[t]] = np.inf
        for t in range(nrows):
            sr[rows_seen[t]] = False
        for t in range(ncols):
            sc[cols_seen[t]] = False

    # Certificate: no left-out edge has a negative reduced cost.
    for i in range(size):
        floor = min(r_move[i] - slack[i], r_fixed[i]) - u[i]
        if floor >= -1e-9 * (1.0 + abs(u[i])):
            continue
        for t in range(ptr[i], ptr[i + 1]):
            mark[cols[t]] = True
        bad = False
        for j in range(size):
            if not mark[j]:
                red = _c(veh, task, scale, forb, big, s, i, j, m, n) - u[i] - v[j]
                if red < -1e-9 * (1.0 + abs(u[i]) + abs(v[j])):
                    bad = True
                    break
        for t in range(ptr[i], ptr[i + 1]):
            mark[cols[t]] = False
        if bad:
            return 1

    for i in range(m):
        j = col4row[i]
        out[s, i] = j if (j < n and not forb[i, j]) else -1
        orow = over[i]
        trow = thr[i]
        for t in range(ptr[i], ptr[i + 1]):
            jj = cols[t]
            if jj < n and cc[t] > trow[jj]:
                orow[jj] += 1
    return 0


@njit(cache=True, nogil=True)
def sparse_optima(veh: np.ndarray, task: np.ndarray, task_t: np.ndarray, vmean: np.ndarray,
                  tmean: np.ndarray, t_unc: np.ndarray, scale: np.ndarray, forb: np.ndarray,
                  big: float,
                  v0: np.ndarray, col0: np.ndarray, ptr: np.ndarray, cols: np.ndarray,
                  r_move: np.ndarray, r_fixed: np.ndarray, thr: np.ndarray, out: np.ndarray,
                  over: np.ndarray, dense: np.ndarray, lane: int,
                  lanes: int) -> None:  # pragma: no cover - jit
    """:func:`sample_optima` on candidate edges (see above). ``over`` counts only the candidate
    edges' cost-over events (the caller counts the rest where it needs them); ``dense[s]`` is set
    for each draw that the dense kernel had to solve."""
    draws = veh.shape[0]
    size = v0.shape[0]
    cc = np.empty(cols.shape[0])
    mark = np.zeros(size, np.bool_)
    buf = np.empty((0, 0))
    for s in range(lane, draws, lanes):
        if _sparse_draw(s, veh, task, vmean, tmean, t_unc, scale, forb, big, v0, col0, ptr,
                        cols, r_move, r_fixed, thr, out, over[lane], cc, mark):
            dense[s] = True
            if buf.shape[0] != size:
                buf = np.zeros((size, size))
            _one_draw(s, veh, task_t, scale, forb, big, v0, col0, thr, out, over[lane], buf)
