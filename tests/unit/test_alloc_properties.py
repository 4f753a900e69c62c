"""Property tests: every policy returns a valid one-to-one assignment for any valid input."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_alloc.alloc import POLICIES, PolicyConfig, Problem, Task, Vehicle, greedy, hungarian, solve

coord = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)


@st.composite
def covariance(draw: st.DrawFn, dim: int) -> np.ndarray:
    # A @ A.T is PSD, and rank-deficient when A has a zero column: singular covariances included.
    entries = draw(st.lists(st.floats(min_value=-30, max_value=30), min_size=dim * dim,
                            max_size=dim * dim))
    a = np.array(entries).reshape(dim, dim)
    if draw(st.booleans()):
        a[:, 0] = 0.0
    return a @ a.T


@st.composite
def problems(draw: st.DrawFn) -> Problem:
    dim = draw(st.sampled_from([2, 3]))
    m = draw(st.integers(1, 5))
    n = draw(st.integers(1, 5))
    vs = [Vehicle(id=f"v{i}", position_m=np.array(draw(st.lists(coord, min_size=dim, max_size=dim))),
                  covariance_m2=draw(covariance(dim))) for i in range(m)]
    ts = [Task(id=f"t{j}", position_m=np.array(draw(st.lists(coord, min_size=dim, max_size=dim))),
               covariance_m2=draw(st.none() | covariance(dim))) for j in range(n)]
    forbidden = draw(st.lists(st.tuples(st.integers(0, m - 1), st.integers(0, n - 1)), max_size=4))
    return Problem.build(vs, ts, forbidden=[(f"v{i}", f"t{j}") for i, j in forbidden])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(), st.sampled_from(POLICIES), st.sampled_from(["hungarian", "greedy"]))
def test_every_policy_returns_a_valid_one_to_one_assignment(prob, policy, allocator):
    d = solve(prob, policy, config=PolicyConfig(samples=200, allocator=allocator))
    chosen = [t for t in d.assignment.values() if t is not None]
    assert len(chosen) == len(set(chosen)), "a task was given twice"
    assert set(d.assignment) == set(prob.vehicle_ids)
    for i, vid in enumerate(prob.vehicle_ids):
        tid = d.assignment[vid]
        if tid is not None:
            assert not prob.forbidden[i, prob.task_ids.index(tid)], "forbidden pair assigned"
    # As many vehicles are busy as the forbidden pairs allow (the optimal allocator's count).
    allowed = np.where(prob.forbidden, np.inf, 1.0)
    most = int((hungarian(allowed) >= 0).sum())
    # Greedy may stop short of the maximum; the paper's interpretation always uses Hungarian.
    if allocator == "hungarian" or policy == "paper":
        assert len(chosen) == most
    assert len(chosen) <= min(prob.m, prob.n)
    assert np.isfinite(d.total_expected_cost)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_hungarian_is_never_worse_than_greedy(m, n, seed):
    c = np.random.default_rng(seed).uniform(0, 10, (m, n))
    h, g = hungarian(c), greedy(c)
    cost = lambda a: c[np.flatnonzero(a >= 0), a[a >= 0]].sum()
    assert cost(h) <= cost(g) + 1e-9
    assert (h >= 0).sum() == (g >= 0).sum() == min(m, n)
