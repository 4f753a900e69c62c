"""The clairvoyant optimum of many draws, warm-started from one optimum (numba).

Called by :mod:`gcs_alloc.alloc.confidence`; kept apart so that importing the core does not
import numba. ``veh`` is (m, draws, d), vehicle first, as the draws are made (one matrix product
per vehicle), so that it needs no copy. For draw s, the costs are c_ij = scale_i ‖x_si − t_sj‖ over the square problem
padded with zero-cost rows or columns (``big`` for a forbidden pair). Starting from the column
potentials ``v0`` and assignment ``col0`` of the expected-cost problem:

1. each real row's potential u_i is its minimum of c_ij − v_j in the draw (so every reduced cost
   is ≥ 0); it keeps its column if that column attains the minimum, else it is free;
2. a padding row (all costs 0) keeps its column when that column's potential is the largest (to
   a relative 1e-12; the potentials of the columns padding rows hold are equal in exact
   arithmetic);
3. Jonker and Volgenant's augmenting row reduction settles most free rows: each bids for its
   cheapest column, lowering that column's potential until its second cheapest is as good, and
   pushes off the row that held it (an auction without ε, two passes, a bounded number of bids);
4. each row still free is routed by one shortest augmenting path (Dijkstra on reduced costs),
   the step of :func:`gcs_alloc.alloc.fast._lsap`.

The potentials stay feasible and every assigned pair tight throughout, so the result is an optimal
assignment of the draw. With scale.py's fleets (σ ≈ spacing/3) half the vehicles change task in a
draw, so this is most of a solve's work, but only from a start that is already nearly right.

numba passes an array to a called function with reference counting, tens of nanoseconds a call:
the loops that run per edge, per path step and per bid are written out where they run, and
the helpers below are called once per row or per path.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gcs_alloc.alloc.fast import flip_path

#: Most bids one draw's row reduction may make, per row of the problem, before it leaves the rest
#: to the augmenting paths. Without ε an auction can trade a column back and forth by small price
#: steps; at m = 100 (benchmarks/scale.py, 3-D, one lane) 2 bids per row took 22.5 ms for 256
#: draws, against 24.4 with none, 25.5 with 4 and 33.5 with 8.
_BIDS_PER_ROW = 2
#: Stands for "not reached" and "settled" in :func:`_route` (finite, unlike inf, so that the scan
#: may add it; far above any cost: forbidden pairs cost ``big`` ≈ size × the largest cost).
_FAR = 1e300
#: Rows of one draw that may take all their edges when the certificate finds one of their left-out
#: edges needed; a draw that needs more is solved by the dense kernel.
_WIDE_ROWS = 8


@njit(cache=True)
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


@njit(cache=True)
def _reduce(cost: np.ndarray, cc: np.ndarray, ptr: np.ndarray, cols: np.ndarray,
            lb: np.ndarray, u: np.ndarray, v: np.ndarray, col4row: np.ndarray,
            row4col: np.ndarray, free: np.ndarray, nfree: int) -> int:  # pragma: no cover - jit
    """Augmenting row reduction over the free rows ``free[:nfree]``; returns how many are still
    free (``free[:count]``).

    Dense when ``cost`` (size, size) has rows, else on the candidate edges: row i's are
    ``cols[ptr[i]:ptr[i + 1]]`` with costs ``cc``, and ``lb[i]`` bounds its reduced costs on the
    edges left out (it holds while potentials only fall, as they do here). A bid never raises
    u_i above that bound, so the potentials stay feasible on every edge, computed or not; a row
    whose bound does not clear its cheapest candidate is left to the augmenting paths.
    """
    size = v.shape[0]
    if size < 2:
        return nfree
    dense = cost.shape[0] > 0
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
            u1 = np.inf
            u2 = np.inf
            j1 = -1
            j2 = -1
            lo_t, hi_t = (0, size) if dense else (ptr[i], ptr[i + 1])
            for t in range(lo_t, hi_t):  # the row's two lowest reduced costs
                if dense:
                    j = t
                    h = cost[i, t] - v[t]
                else:
                    j = cols[t]
                    h = cc[t] - v[j]
                if h < u2:
                    if h >= u1:
                        u2 = h
                        j2 = j
                    else:
                        u2 = u1
                        j2 = j1
                        u1 = h
                        j1 = j
            if not dense:
                if j2 == -1 or lb[i] <= u1:
                    free[nfree] = i
                    nfree += 1
                    continue
                u2 = min(u2, lb[i])
            # Take j1, its price lowered until j2 is as good; on a tie with j1 held, take j2.
            strict = u1 < u2
            if strict:
                v[j1] -= u2 - u1
            elif row4col[j1] >= 0:
                j1 = j2
            i0 = row4col[j1]
            col4row[i] = j1
            row4col[j1] = i
            u[i] = u2
            if i0 >= 0:  # pushed off: bids again at once if the price fell, else next pass
                col4row[i0] = -1
                if strict:
                    k -= 1
                    free[k] = i0
                else:
                    free[nfree] = i0
                    nfree += 1
    return nfree


@njit(cache=True)
def _route(cur: int, cost: np.ndarray, u: np.ndarray, v: np.ndarray, col4row: np.ndarray,
           row4col: np.ndarray, spc: np.ndarray, shut: np.ndarray, path: np.ndarray,
           rows_seen: np.ndarray, cols_seen: np.ndarray) -> int:  # pragma: no cover - jit
    """One free row's shortest augmenting path on dense costs (Dijkstra on reduced costs, the
    step of :func:`gcs_alloc.alloc.fast._lsap`), then the augmentation. Returns its steps.

    Each step scans every column, a settled one masked by adding ``_FAR`` (``shut``) rather than
    skipped through an index list, so that the scan has no branches: 2.3 instead of 4 ns a
    column at m = 100. The distances are the same sums as the index-list form's; of tied
    columns the first free one, else the first, is taken.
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
    """Draw s on dense costs; returns its Dijkstra steps. ``task_t`` is (draws, d, n), so that a
    row's costs are computed a coordinate at a time along the tasks (loops the compiler
    vectorises: 4 ms instead of 20 for 256 draws of 100 × 100 in 3-D, the same bits); ``cost``
    (size, size) is the lane's buffer, its padding zero."""
    m = veh.shape[0]
    n = task_t.shape[2]
    size = v0.shape[0]
    dim = veh.shape[2]
    for i in range(m):
        row = cost[i]
        for j in range(n):
            row[j] = 0.0
        for k in range(dim):
            x = veh[i, s, k]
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

    none_f = np.empty(0)
    none_i = np.empty(0, np.int64)
    nfree = _reduce(cost, none_f, none_i, none_i, none_f, u, v, col4row, row4col, free, nfree)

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
    draws = veh.shape[1]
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
# over them. The rest is certified, not computed: for straight-line costs
# |c_sij − c0_ij| ≤ scale_i (e_si + F_s), with c0 the cost at the mean positions, e_si how far
# vehicle i's draw is from its mean and F_s the farthest any uncertain task's draw is from its
# mean. Column potentials only fall (v ≤ v0), so every left-out edge's reduced cost is at least
# R_i − scale_i (e_si + F_s) − u_i, with R_i = min over left-out real columns of c0_ij − v0_j,
# precomputed once (padding and forbidden columns do not move: their bound is exact). A row whose
# bound is not ≥ 0 has its left-out edges computed; if one of them is negative after all, the row
# takes all its edges ("wide"), its potential its true minimum, and is routed again, until every
# row is certified. Only a draw that needs more than _WIDE_ROWS such rows is solved again by the
# dense kernel. Every draw's result is therefore optimal; only the work differs.


@njit(cache=True)
def _cost_row(s: int, i: int, veh: np.ndarray, task: np.ndarray, scale: np.ndarray,
              forb: np.ndarray, big: float, row: np.ndarray) -> None:  # pragma: no cover - jit
    """Row i's costs in draw s over all (size,) columns into ``row``; the same sums, bit for bit,
    as the candidate edges' in :func:`_sparse_draw` and the dense kernel's."""
    m = veh.shape[0]
    n = task.shape[1]
    size = row.shape[0]
    if i >= m:
        row[:] = 0.0
        return
    x = veh[i, s]
    ts = task[s]
    frow = forb[i]
    sc = scale[i]
    for j in range(size):
        if j >= n:
            row[j] = 0.0
        elif frow[j]:
            row[j] = big
        else:
            y = ts[j]
            acc = 0.0
            for k in range(x.shape[0]):
                t = x[k] - y[k]
                acc += t * t
            row[j] = sc * np.sqrt(acc)


@njit(cache=True)
def _route_sparse(cur: int, s: int, veh: np.ndarray, task: np.ndarray, scale: np.ndarray,
                  forb: np.ndarray, big: float, cc: np.ndarray, ptr: np.ndarray, cols: np.ndarray,
                  wide: np.ndarray, u: np.ndarray, v: np.ndarray, col4row: np.ndarray,
                  row4col: np.ndarray, spc: np.ndarray, path: np.ndarray, sc: np.ndarray,
                  rows_seen: np.ndarray, cols_seen: np.ndarray, touched: np.ndarray,
                  front: np.ndarray, row: np.ndarray) -> bool:  # pragma: no cover - jit
    """One free row's shortest augmenting path over the candidate edges (a wide row's: all its
    edges, computed into ``row``), then the augmentation. False when there is no path over them.
    ``spc`` and ``sc`` are left reset either way.

    The columns reached and not yet settled are kept in an unordered list (``front``) and the
    nearest found by scanning it, preferring a free column among tied ones as the dense
    scan does. Against a binary heap, side by side (whole decisions, benchmarks/scale.py's
    fleets): m = 300 150 against 175 ms, m = 1000 964 against 1041 ms; the list stays short
    because the paths do."""
    size = v.shape[0]
    min_val = 0.0
    nrows = 0
    ncols = 0
    ntouch = 0
    nfront = 0
    sink = -1
    i = cur
    while sink == -1:
        rows_seen[nrows] = i
        nrows += 1
        base = min_val - u[i]
        is_wide = wide[i]
        if is_wide:
            _cost_row(s, i, veh, task, scale, forb, big, row)
            lo_t, hi_t = 0, size
        else:
            lo_t, hi_t = ptr[i], ptr[i + 1]
        for t in range(lo_t, hi_t):
            if is_wide:
                j = t
                c = row[t]
            else:
                j = cols[t]
                c = cc[t]
            if sc[j]:
                continue
            r = base + c - v[j]
            if r < spc[j]:
                if spc[j] == np.inf:
                    touched[ntouch] = j
                    ntouch += 1
                    front[nfront] = j
                    nfront += 1
                spc[j] = r
                path[j] = i
        j = -1  # the nearest column reached and not settled; of tied ones, a free one
        best = np.inf
        at = -1
        for q in range(nfront):
            jq = front[q]
            if spc[jq] < best or (spc[jq] == best and row4col[jq] == -1):
                best = spc[jq]
                at = q
        if at >= 0:
            j = front[at]
            nfront -= 1
            front[at] = front[nfront]
        if j == -1:
            break
        min_val = spc[j]
        sc[j] = True
        cols_seen[ncols] = j
        ncols += 1
        if row4col[j] == -1:
            sink = j
        else:
            i = row4col[j]
    if sink != -1:
        _augment(cur, sink, min_val, rows_seen, nrows, cols_seen, ncols, spc, path, u, v,
                 col4row, row4col)
    for t in range(ntouch):
        spc[touched[t]] = np.inf
    for t in range(ncols):
        sc[cols_seen[t]] = False
    return sink != -1


@njit(cache=True)
def _sparse_draw(s: int, veh: np.ndarray, task: np.ndarray, vmean: np.ndarray,
                 tmean: np.ndarray, t_unc: np.ndarray, scale: np.ndarray, forb: np.ndarray,
                 big: float, v0: np.ndarray, col0: np.ndarray, ptr: np.ndarray,
                 cols: np.ndarray, r_move: np.ndarray, r_fixed: np.ndarray, thr: np.ndarray,
                 out: np.ndarray, over: np.ndarray, cc: np.ndarray,
                 row: np.ndarray) -> int:  # pragma: no cover - jit
    """One draw on the candidate edges. Returns 0 (certified on them), 1 (certified after rows
    were made wide), or 2 when the draw needs the dense kernel (``over`` is then left untouched
    for this draw). ``row`` (size,) is scratch."""
    m = veh.shape[0]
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

    v = v0.copy()
    u = np.empty(size)
    lb = np.empty(size)
    col4row = np.full(size, -1, np.int64)
    row4col = np.full(size, -1, np.int64)
    free = np.empty(size, np.int64)
    nfree = 0
    ts = task[s]
    for i in range(size):
        j0 = col0[i]
        lo = np.inf
        at_j0 = np.inf
        if i < m:
            acc = 0.0
            x = veh[i, s]
            for k in range(dim):
                t = x[k] - vmean[i, k]
                acc += t * t
            lb[i] = min(r_move[i] - scale[i] * (np.sqrt(acc) + far), r_fixed[i])
            frow = forb[i]
            sc = scale[i]
            for t in range(ptr[i], ptr[i + 1]):
                j = cols[t]
                if j >= n:
                    c = 0.0
                elif frow[j]:
                    c = big
                else:
                    y = ts[j]
                    acc = 0.0
                    for k in range(dim):
                        d = x[k] - y[k]
                        acc += d * d
                    c = sc * np.sqrt(acc)
                cc[t] = c
                a = c - v[j]
                lo = min(lo, a)
                if j == j0:
                    at_j0 = a
        else:
            lb[i] = min(r_move[i], r_fixed[i])
            for t in range(ptr[i], ptr[i + 1]):
                j = cols[t]
                cc[t] = 0.0
                a = -v[j]
                lo = min(lo, a)
                if j == j0:
                    at_j0 = a
        if lo > lb[i]:  # a left-out column may be lower: this row's minimum over all of them
            _cost_row(s, i, veh, task, scale, forb, big, row)
            for j in range(size):
                lo = min(lo, row[j] - v[j])
        u[i] = lo
        if at_j0 <= lo:
            col4row[i] = j0
            row4col[j0] = i
        else:
            free[nfree] = i
            nfree += 1

    nfree = _reduce(np.empty((0, 0)), cc, ptr, cols, lb, u, v, col4row, row4col, free, nfree)

    spc = np.full(size, np.inf)
    path = np.full(size, -1, np.int64)
    sc_ = np.zeros(size, np.bool_)
    rows_seen = np.empty(size, np.int64)
    cols_seen = np.empty(size, np.int64)
    touched = np.empty(size, np.int64)
    front = np.empty(size, np.int64)
    wide = np.zeros(size, np.bool_)
    nwide = 0
    while True:
        for f in range(nfree):
            if not _route_sparse(free[f], s, veh, task, scale, forb, big, cc, ptr, cols, wide,
                                 u, v, col4row, row4col, spc, path, sc_, rows_seen, cols_seen,
                                 touched, front, row):
                return 2
        # Certificate: no left-out edge has a negative reduced cost (a candidate's is ≥ 0 to
        # rounding, which the tolerance allows). A row that has one is made wide.
        nfree = 0
        for i in range(size):
            if wide[i] or lb[i] - u[i] >= -1e-9 * (1.0 + abs(u[i])):
                continue
            _cost_row(s, i, veh, task, scale, forb, big, row)
            for j in range(size):
                if row[j] - u[i] - v[j] < -1e-9 * (1.0 + abs(u[i]) + abs(v[j])):
                    free[nfree] = i
                    nfree += 1
                    break
        if nfree == 0:
            break
        if nwide + nfree > _WIDE_ROWS:
            return 2
        for f in range(nfree):
            i = free[f]
            wide[i] = True
            nwide += 1
            _cost_row(s, i, veh, task, scale, forb, big, row)
            lo = np.inf
            for j in range(size):
                lo = min(lo, row[j] - v[j])
            u[i] = lo
            row4col[col4row[i]] = -1
            col4row[i] = -1

    for i in range(m):
        j = col4row[i]
        out[s, i] = j if (j < n and not forb[i, j]) else -1
        orow = over[i]
        trow = thr[i]
        for t in range(ptr[i], ptr[i + 1]):
            jj = cols[t]
            if jj < n and cc[t] > trow[jj]:
                orow[jj] += 1
    return 1 if nwide > 0 else 0


@njit(cache=True, nogil=True)
def sparse_optima(veh: np.ndarray, task: np.ndarray, task_t: np.ndarray, vmean: np.ndarray,
                  tmean: np.ndarray, t_unc: np.ndarray, scale: np.ndarray, forb: np.ndarray,
                  big: float, v0: np.ndarray, col0: np.ndarray, ptr: np.ndarray,
                  cols: np.ndarray, r_move: np.ndarray, r_fixed: np.ndarray, thr: np.ndarray,
                  out: np.ndarray, over: np.ndarray, how: np.ndarray, lane: int,
                  lanes: int) -> None:  # pragma: no cover - jit
    """:func:`sample_optima` on candidate edges (see above). ``over`` counts only the candidate
    edges' cost-over events (the caller counts the rest where it needs them); ``how[s]`` says how
    draw s was solved: 0 on its candidates, 1 with rows made wide, 2 by the dense kernel."""
    draws = veh.shape[1]
    size = v0.shape[0]
    cc = np.empty(cols.shape[0])
    row = np.empty(size)
    buf = np.empty((0, 0))
    for s in range(lane, draws, lanes):
        how[s] = _sparse_draw(s, veh, task, vmean, tmean, t_unc, scale, forb, big, v0, col0,
                              ptr, cols, r_move, r_fixed, thr, out, over[lane], cc, row)
        if how[s] == 2:
            if buf.shape[0] != size:
                buf = np.zeros((size, size))
            _one_draw(s, veh, task_t, scale, forb, big, v0, col0, thr, out, over[lane], buf)
