"""The turn-limited travel cost (gcs_alloc.alloc.turning) against an independent reference.

The reference solves the *full* Dubins problem (fixed final heading; Dubins 1957: the shortest
path is one of LSL, RSR, LSR, RSL, LRL, RLR) by constructing each word's circles and tangents
geometrically, keeps only the candidates whose forward-simulated end pose is the target, and
minimises over a dense grid of final headings, refined by golden section. It shares no formula
with the module (which uses Bui et al.'s CS/CC synthesis for a free final heading).
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs_alloc.alloc.costs import COST_UNITS, TravelTimeCost
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.alloc.turning import (
    TurningTimeCost,
    course_enu_rad,
    enu_heading_rad,
    turn_penalty_length_m,
    turning_path_length_m,
)
from gcs_alloc.errors import InputError

TWO_PI = 2.0 * np.pi


# --- the reference ---------------------------------------------------------------------------

def _normal(theta: FloatArray) -> FloatArray:
    """Left unit normal of heading theta, (..., 2)."""
    return np.stack([-np.sin(theta), np.cos(theta)], axis=-1)


def _arc(turn: int, start: FloatArray, end: FloatArray) -> FloatArray:
    """Angle turned from heading start to end, turning left (+1) or right (-1)."""
    out: FloatArray = np.mod(turn * (end - start), TWO_PI)
    return out


def _simulate(p0: FloatArray, th0: FloatArray, r: FloatArray,
              segments: list[tuple[int, FloatArray]]) -> tuple[FloatArray, FloatArray]:
    """End pose after segments (kind, amount): kind +1/-1 an arc of that many radians left/right,
    0 a straight of that many metres."""
    p, th = p0.copy(), th0.copy()
    for kind, amount in segments:
        if kind == 0:
            p = p + amount[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
        else:
            new = th + kind * amount
            # A circle of centre p + kind·r·n(th): the position turns about it.
            c = p + (kind * r)[..., None] * _normal(th)
            p = c - (kind * r)[..., None] * _normal(new)
            th = new
    return p, th


def full_dubins(target: FloatArray, psi0: FloatArray, r: FloatArray,
                psi1: FloatArray) -> FloatArray:
    """Shortest Dubins path length from (0, 0, psi0) to (target, psi1); broadcasts (shapes (...,)
    for angles and r, (..., 2) for target). Every candidate is checked by simulation."""
    shape = np.broadcast_shapes(target.shape[:-1], psi0.shape, r.shape, psi1.shape)
    target = np.broadcast_to(target, (*shape, 2))
    psi0, r, psi1 = (np.broadcast_to(a, shape) for a in (psi0, r, psi1))
    origin = np.zeros((*shape, 2))
    best = np.full(shape, np.inf)
    tol = 1e-6 * (1.0 + r + np.linalg.norm(target, axis=-1))
    for s0 in (1, -1):  # first arc: left (+1), right (-1)
        c0 = origin + (s0 * r)[..., None] * _normal(psi0)
        for s1 in (1, -1):
            c1 = target + (s1 * r)[..., None] * _normal(psi1)
            dc = c1 - c0
            dist = np.linalg.norm(dc, axis=-1)
            ang = np.arctan2(dc[..., 1], dc[..., 0])
            # CSC: the straight joins the tangent points; with a circle at c - s·r·n(theta)...
            # position on a circle of turn s at heading theta is c - s·r·n(theta), so
            # c1 - c0 = L·e(theta) + (s1 - s0)·r·n(theta).
            delta = (s1 - s0) * r
            with np.errstate(invalid="ignore"):
                straight = np.sqrt(dist**2 - delta**2)
            theta = ang - np.arctan2(delta, straight)
            a1, a2 = _arc(s0, psi0, theta), _arc(s1, theta, psi1)
            candidates = [(r * (a1 + a2) + straight,
                           [(s0, a1), (0, straight), (s1, a2)])]
            if s0 == s1:  # CCC: a middle circle of the other turn touching both
                with np.errstate(invalid="ignore"):
                    h = np.sqrt(4.0 * r**2 - (dist / 2.0) ** 2)
                for side in (1.0, -1.0):
                    mid = (c0 + c1) / 2.0 + (side * h / np.maximum(dist, 1e-300))[..., None] * \
                        np.stack([-dc[..., 1], dc[..., 0]], axis=-1)
                    # Contact of c0's circle and the middle one: their midpoint, where
                    # c0 - s0·r·n(theta_a) = (c0 + mid)/2.
                    ua = (mid - c0) / (-s0 * 2.0 * r)[..., None]
                    theta_a = np.arctan2(ua[..., 1], ua[..., 0]) - np.pi / 2.0
                    ub = (mid - c1) / (-s1 * 2.0 * r)[..., None]
                    theta_b = np.arctan2(ub[..., 1], ub[..., 0]) - np.pi / 2.0
                    b1 = _arc(s0, psi0, theta_a)
                    b2 = _arc(-s0, theta_a, theta_b)
                    b3 = _arc(s1, theta_b, psi1)
                    candidates.append((r * (b1 + b2 + b3), [(s0, b1), (-s0, b2), (s1, b3)]))
            for length, segments in candidates:
                p, th = _simulate(origin, psi0, r, segments)
                ok = np.isfinite(length)
                ok &= np.linalg.norm(p - target, axis=-1) < tol
                ok &= np.abs(np.angle(np.exp(1j * (th - psi1)))) < 1e-6
                best = np.where(ok & (length < best), length, best)
    return best


def relaxed_reference(x: FloatArray, y: FloatArray, psi: FloatArray, r: FloatArray,
                      headings: int = 720) -> FloatArray:
    """min over the final heading of :func:`full_dubins`, (N,) poses: the best of a grid of
    ``headings``, then golden-section search in the grid steps either side of it."""
    target = np.stack([x, y], axis=-1)
    grid = np.linspace(0.0, TWO_PI, headings, endpoint=False)
    lengths = full_dubins(target[:, None, :], psi[:, None], r[:, None], grid[None, :])
    k = np.argmin(lengths, axis=1)
    best = lengths[np.arange(len(x)), k]

    def at(h: FloatArray) -> FloatArray:
        return full_dubins(target, psi, r, h)

    step = TWO_PI / headings
    lo, hi = grid[k] - step, grid[k] + step
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = at(c), at(d)
    for _ in range(40):  # bracket 2 steps · 0.618^40 ≈ 4e-11 rad
        left = fc < fd
        hi, lo = np.where(left, d, hi), np.where(left, lo, c)
        d_new = np.where(left, c, lo + g * (hi - lo))
        c_new = np.where(left, hi - g * (hi - lo), d)
        f_new = at(np.where(left, c_new, d_new))
        fc, fd = np.where(left, f_new, fd), np.where(left, fc, f_new)
        c, d = c_new, d_new
        best = np.minimum(best, np.minimum(fc, fd))
    out: FloatArray = best
    return out


def _poses(rng: np.random.Generator, n: int, spread: float) -> tuple[FloatArray, ...]:
    r = rng.uniform(20.0, 150.0, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    x = rng.uniform(-spread, spread, n) * r
    y = rng.uniform(-spread, spread, n) * r
    return x, y, psi, r


def _left_centre_distance(x: FloatArray, y: FloatArray, psi: FloatArray,
                          r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Distances (in r) from the point to the vehicle's left and right turning centres."""
    cl = np.stack([-np.sin(psi), np.cos(psi)]) * r
    p = np.stack([x, y])
    return np.linalg.norm(p - cl, axis=0) / r, np.linalg.norm(p + cl, axis=0) / r


# --- the exact length against the reference --------------------------------------------------

def test_the_reference_itself_on_hand_cases() -> None:
    # A quarter circle left, a straight line, a U-turn: lengths that need no formula.
    r = np.array([50.0])
    z = np.array([0.0])
    assert full_dubins(np.array([[50.0, 50.0]]), z, r, np.array([np.pi / 2]))[0] == \
        pytest.approx(np.pi / 2 * 50.0)
    assert full_dubins(np.array([[300.0, 0.0]]), z, r, z)[0] == pytest.approx(300.0)
    assert full_dubins(np.array([[0.0, 100.0]]), z, r, np.array([np.pi]))[0] == \
        pytest.approx(np.pi * 50.0)


@pytest.mark.parametrize("spread", [0.6, 1.5, 4.0, 20.0])
def test_exact_length_matches_the_brute_force_reference(spread: float) -> None:
    x, y, psi, r = _poses(np.random.default_rng(int(spread * 10)), 150, spread)
    got = turning_path_length_m(x, y, psi, r)
    want = relaxed_reference(x, y, psi, r)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * r.max())


def test_points_inside_the_turning_circles_match_the_reference() -> None:
    # Points inside the left or right circle: CC paths or a loop; sampled in the disks.
    rng = np.random.default_rng(7)
    n = 200
    r = rng.uniform(20.0, 150.0, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    side = rng.choice([-1.0, 1.0], n)
    rad = r * np.sqrt(rng.uniform(0.0, 1.0, n)) * 0.999
    ang = rng.uniform(-np.pi, np.pi, n)
    centre = side * r * np.stack([-np.sin(psi), np.cos(psi)])
    x = centre[0] + rad * np.cos(ang)
    y = centre[1] + rad * np.sin(ang)
    dl, dr = _left_centre_distance(x, y, psi, r)
    assert np.all(np.minimum(dl, dr) < 1.0)
    got = turning_path_length_m(x, y, psi, r)
    np.testing.assert_allclose(got, relaxed_reference(x, y, psi, r), rtol=0, atol=1e-6 * r.max())
    # Inside a circle the point is never reached by a plain turn-then-straight (≥ π r or so
    # in these samples is not a theorem; > the straight distance is).
    assert np.all(got > np.hypot(x, y))


def test_behind_and_straight_ahead() -> None:
    r = 60.0
    for dist in (10.0, 60.0, 180.0, 1000.0):
        # Straight ahead: the straight line, whatever the radius.
        assert turning_path_length_m(0.0, dist, np.pi / 2, r) == pytest.approx(dist, abs=1e-9)
        # Straight behind, outside both circles: a half turn and a bit, then straight:
        # r (π + 2 atan(r/D)) + D (the tangent from the circle through the point).
        want = r * (np.pi + 2.0 * np.arctan(r / dist)) + dist
        assert turning_path_length_m(-dist, 0.0, 0.0, r) == pytest.approx(want, abs=1e-9)
    # Straight ahead at any heading: rounding must not turn "no turn" into a full loop.
    rng = np.random.default_rng(2)
    psi = rng.uniform(-np.pi, np.pi, 100000)
    d = rng.uniform(0.01, 3000.0, 100000)
    got = turning_path_length_m(d * np.cos(psi), d * np.sin(psi), psi, rng.uniform(20, 150, 100000))
    np.testing.assert_allclose(got, d, rtol=1e-9)
    # Behind: the reference agrees on random far-behind points.
    rng = np.random.default_rng(3)
    psi = rng.uniform(-np.pi, np.pi, 100)
    rr = rng.uniform(20.0, 150.0, 100)
    back = psi + np.pi + rng.uniform(-0.3, 0.3, 100)
    d = rr * rng.uniform(0.1, 10.0, 100)
    x, y = d * np.cos(back), d * np.sin(back)
    np.testing.assert_allclose(turning_path_length_m(x, y, psi, rr),
                               relaxed_reference(x, y, psi, rr), atol=1e-6 * rr.max())


def test_points_on_the_circle_are_reached_by_the_arc_alone() -> None:
    r = 40.0
    for turn in (0.3, np.pi / 2, 2.5, np.pi, 4.0, 6.0):
        # Heading north; the left circle's centre is (−r, 0): a left turn by `turn`.
        x = -r + r * np.cos(turn)
        y = r * np.sin(turn)
        assert turning_path_length_m(x, y, np.pi / 2, r) == pytest.approx(r * turn, abs=1e-6)


def test_radius_zero_is_the_straight_distance_exactly() -> None:
    rng = np.random.default_rng(11)
    x, y = rng.normal(0.0, 300.0, (2, 1000))
    psi = rng.uniform(-np.pi, np.pi, 1000)
    np.testing.assert_array_equal(turning_path_length_m(x, y, psi, 0.0), np.hypot(x, y))
    np.testing.assert_array_equal(turn_penalty_length_m(x, y, psi, 0.0), np.hypot(x, y))


def test_length_grows_with_the_radius_and_never_beats_the_straight_line() -> None:
    x, y, psi, _ = _poses(np.random.default_rng(5), 500, 3.0)
    radii = np.array([0.0, 10.0, 40.0, 80.0, 160.0])
    lengths = np.stack([turning_path_length_m(x * 50, y * 50, psi, r) for r in radii])
    assert np.all(lengths[0] <= lengths[1:] + 1e-9)
    # Bigger circles are never shorter for points outside all of them (inside, a point can
    # flip from a loop to a plain arc as the circle grows through it: that is not monotone).
    d = np.hypot(x * 50, y * 50)
    far = d > 2.5 * radii[-1]
    assert np.all(np.diff(lengths[:, far], axis=0) >= -1e-9)


# --- symmetry and continuity -----------------------------------------------------------------

def test_mirror_and_rotation_symmetry() -> None:
    x, y, psi, r = _poses(np.random.default_rng(13), 2000, 3.0)
    base = turning_path_length_m(x, y, psi, r)
    # Mirror the scene in the east axis: headings and turns mirror, lengths do not change.
    np.testing.assert_allclose(turning_path_length_m(x, -y, -psi, r), base, rtol=1e-12)
    # Mirror in the vehicle's own heading line: the point changes side, the length does not.
    c, s = np.cos(psi), np.sin(psi)
    fwd, left = c * x + s * y, -s * x + c * y
    mx, my = c * fwd + s * left, s * fwd - c * left
    np.testing.assert_allclose(turning_path_length_m(mx, my, psi, r), base, rtol=1e-9,
                               atol=1e-9)
    # Rotate the whole scene about the vehicle.
    beta = 0.7
    cb, sb = np.cos(beta), np.sin(beta)
    got = turning_path_length_m(cb * x - sb * y, sb * x + cb * y, psi + beta, r)
    dl, dr = _left_centre_distance(x, y, psi, r)
    clear = np.minimum(np.abs(dl - 1.0), np.abs(dr - 1.0)) > 1e-6  # off the discontinuities
    np.testing.assert_allclose(got[clear], base[clear], rtol=1e-9, atol=1e-8)


def test_continuous_away_from_the_circles_and_the_vehicle() -> None:
    x, y, psi, r = _poses(np.random.default_rng(17), 5000, 3.0)
    dl, dr = _left_centre_distance(x, y, psi, r)
    clear = (np.minimum(np.abs(dl - 1.0), np.abs(dr - 1.0)) > 0.01) & (np.hypot(x, y) > 0.01 * r)
    x, y, psi, r = x[clear], y[clear], psi[clear], r[clear]
    base = turning_path_length_m(x, y, psi, r)
    eps = 1e-6
    for dx, dy, dpsi in ((eps, 0.0, 0.0), (0.0, eps, 0.0), (0.0, 0.0, 1e-9)):
        moved = turning_path_length_m(x + dx, y + dy, psi + dpsi, r)
        assert np.max(np.abs(moved - base)) < 1e-3


def test_across_the_circle_rear_continuous_front_a_loop() -> None:
    r = 50.0
    # Heading east; the left circle's centre is (0, r). Rear half: x < 0 on the circle.
    for ang in (np.pi * 0.6, np.pi * 0.9, np.pi * 1.2):  # rear half of the left circle
        px, py = r * np.cos(ang), r + r * np.sin(ang)
        out = turning_path_length_m(px * 1.0001, r + (py - r) * 1.0001, 0.0, r)
        inn = turning_path_length_m(px * 0.9999, r + (py - r) * 0.9999, 0.0, r)
        assert abs(out - inn) < 0.1
    for ang in (-np.pi * 0.3, 0.0, np.pi * 0.3):  # front half: just inside needs a loop
        px, py = r * np.cos(ang), r + r * np.sin(ang)
        arc = float(turning_path_length_m(px * 1.0001, r + (py - r) * 1.0001, 0.0, r))
        loop = float(turning_path_length_m(px * 0.9999, r + (py - r) * 0.9999, 0.0, r))
        assert arc == pytest.approx(r * (ang + np.pi / 2), abs=0.1)
        # The jump is ~2πr next to the vehicle and vanishes at the circle's top (abeam, 2r).
        assert loop > arc + r


# --- the approximation -----------------------------------------------------------------------

def test_turn_penalty_is_a_lower_bound_that_converges_far_away() -> None:
    x, y, psi, r = _poses(np.random.default_rng(19), 20000, 40.0)
    exact = turning_path_length_m(x, y, psi, r)
    approx = turn_penalty_length_m(x, y, psi, r)
    assert np.all(approx <= exact + 1e-9)
    far = np.hypot(x, y) > 20.0 * r
    assert np.max((exact - approx)[far] / exact[far]) < 0.01


# --- the cost model --------------------------------------------------------------------------

def _fleet(rng: np.random.Generator, m: int, zero: bool = False) -> TurningTimeCost:
    radius = np.zeros(m) if zero else rng.uniform(40.0, 150.0, m)
    return TurningTimeCost(rng.uniform(-np.pi, np.pi, m), radius, rng.uniform(15.0, 25.0, m))


@pytest.mark.parametrize("d", [2, 3])
def test_cost_at_radius_zero_is_travel_time_bit_for_bit(d: int) -> None:
    rng = np.random.default_rng(23)
    cost = _fleet(rng, 6, zero=True)
    v = rng.uniform(0, 1000, (32, 6, d))
    t = rng.uniform(0, 1000, (8, d))
    np.testing.assert_array_equal(cost(v, t), TravelTimeCost(cost.speed_m_s)(v, t))
    # Mixed fleet: the multicopters' rows are travel time, the aircraft's are longer.
    radius = np.where(np.arange(6) % 2 == 0, 0.0, 80.0)
    mixed = TurningTimeCost(cost.heading_rad, radius, cost.speed_m_s)
    got, straight = mixed(v, t), TravelTimeCost(cost.speed_m_s)(v, t)
    np.testing.assert_array_equal(got[:, ::2], straight[:, ::2])
    assert np.all(got[:, 1::2] >= straight[:, 1::2] - 1e-12)
    assert np.any(got[:, 1::2] > straight[:, 1::2] + 1.0)


def test_cost_is_path_length_over_speed_and_climbs_along_the_path() -> None:
    rng = np.random.default_rng(29)
    m, n = 5, 7
    cost = _fleet(rng, m)
    v = rng.uniform(0, 800, (m, 3))
    t = rng.uniform(0, 800, (n, 3))
    horiz = turning_path_length_m(t[None, :, 0] - v[:, None, 0], t[None, :, 1] - v[:, None, 1],
                                  cost.heading_rad[:, None], cost.radius_m[:, None])
    np.testing.assert_allclose(cost(v[:, :2], t[:, :2]), horiz / cost.speed_m_s[:, None],
                               rtol=1e-13)
    dz = t[None, :, 2] - v[:, None, 2]
    np.testing.assert_allclose(cost(v, t), np.hypot(horiz, dz) / cost.speed_m_s[:, None],
                               rtol=1e-13)
    np.testing.assert_allclose(cost.length_m(v, t), np.hypot(horiz, dz), rtol=1e-13)
    assert cost.name == "travel_time" and COST_UNITS[cost.name] == "s"


def test_cost_broadcasts_leading_axes_like_the_costs_module() -> None:
    rng = np.random.default_rng(31)
    m, n, k = 4, 6, 9
    cost = _fleet(rng, m)
    v = rng.uniform(0, 500, (k, m, 2))
    t = rng.uniform(0, 500, (k, n, 2))
    single = np.stack([cost(v[i], t[i]) for i in range(k)])
    assert cost(v[0], t[0]).shape == (m, n)
    np.testing.assert_array_equal(cost(v, t), single)
    # Tasks shared by every draw, and two leading axes.
    np.testing.assert_array_equal(cost(v, t[0]), np.stack([cost(v[i], t[0]) for i in range(k)]))
    both = cost(np.stack([v, v + 10.0]), t)
    assert both.shape == (2, k, m, n)
    np.testing.assert_array_equal(both[1], cost(v + 10.0, t))
    # The straight-line model broadcasts the same way.
    assert TravelTimeCost(cost.speed_m_s)(np.stack([v, v]), t).shape == both.shape


def test_exact_and_turn_penalty_methods_differ_only_by_the_length() -> None:
    rng = np.random.default_rng(37)
    exact = _fleet(rng, 3)
    approx = TurningTimeCost(exact.heading_rad, exact.radius_m, exact.speed_m_s,
                             method="turn_penalty")
    v = rng.uniform(0, 2000, (3, 2))
    t = rng.uniform(0, 2000, (5, 2))
    assert np.all(approx(v, t) <= exact(v, t) + 1e-12)


# --- headings --------------------------------------------------------------------------------

def test_compass_headings_to_enu() -> None:
    compass = np.array([0.0, 90.0, 180.0, 270.0, 360.0, 45.0, 359.99])
    want = np.array([np.pi / 2, 0.0, -np.pi / 2, np.pi, np.pi / 2, np.pi / 4,
                     np.pi / 2 + np.radians(0.01)])
    np.testing.assert_allclose(enu_heading_rad(compass), want, atol=1e-12)
    # A vehicle heading compass 90° (east) reaches a point 1 km east in a straight line.
    psi = float(enu_heading_rad(90.0))
    assert turning_path_length_m(1000.0, 0.0, psi, 100.0) == pytest.approx(1000.0, abs=1e-9)


def test_course_from_ned_velocity() -> None:
    assert course_enu_rad([0.0, 10.0, 0.0]) == pytest.approx(0.0)  # east
    assert course_enu_rad([10.0, 0.0]) == pytest.approx(np.pi / 2)  # north
    assert course_enu_rad([-5.0, -5.0, 1.0]) == pytest.approx(-3 * np.pi / 4)  # south-west
    assert course_enu_rad([0.3, 0.3, 0.0]) is None
    assert course_enu_rad([0.3, 0.3, 0.0], min_speed_m_s=0.1) is not None
    # Compass and course agree for a vehicle flying where it points.
    for hdg in (10.0, 100.0, 200.0, 300.0):
        vel = 20.0 * np.array([np.cos(np.radians(hdg)), np.sin(np.radians(hdg)), 0.0])
        assert course_enu_rad(vel) == pytest.approx(float(enu_heading_rad(hdg)))
    # The registry's ENU velocity: (east, north, up).
    assert course_enu_rad([0.0, 10.0, 0.0], frame="enu") == pytest.approx(np.pi / 2)
    assert course_enu_rad([-3.0, 0.0], frame="enu") == pytest.approx(np.pi)
    with pytest.raises(InputError, match="velocity_m_s"):
        course_enu_rad([np.nan, 1.0, 0.0])
    with pytest.raises(InputError, match="unknown frame 'ecef'"):
        course_enu_rad([1.0, 1.0], frame="ecef")  # type: ignore[arg-type]


# --- bad input -------------------------------------------------------------------------------

@pytest.mark.parametrize(("kwargs", "match"), [
    ({"radius_m": [50.0, -1.0]}, "radius_m of vehicle 1"),
    ({"radius_m": [np.nan, 50.0]}, "radius_m of vehicle 0"),
    ({"heading_rad": [0.0, np.nan]}, "heading_rad of vehicle 1"),
    ({"heading_rad": [0.0, np.inf]}, "heading_rad of vehicle 1"),
    ({"speed_m_s": [20.0, 0.0]}, "speed_m_s of vehicle 1"),
    ({"speed_m_s": [20.0, 20.0, 20.0]}, "one entry per vehicle"),
    ({"heading_rad": [[0.0, 1.0]]}, "heading_rad must be a non-empty 1-D"),
    ({"radius_m": ["a", 1.0]}, "radius_m is not a list of numbers"),
    ({"method": "fast"}, "unknown method 'fast'"),
])
def test_bad_parameters_name_the_field(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"heading_rad": [0.0, 1.0], "radius_m": [50.0, 60.0],
                               "speed_m_s": [20.0, 18.0]}
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        TurningTimeCost(**args)  # type: ignore[arg-type]


def test_bad_positions_name_the_problem() -> None:
    cost = TurningTimeCost(np.zeros(2), np.full(2, 50.0), np.full(2, 20.0))
    with pytest.raises(InputError, match="3 vehicle positions for a model of 2"):
        cost(np.zeros((3, 2)), np.ones((4, 2)))
    with pytest.raises(InputError, match="2-D and tasks 3-D"):
        cost(np.zeros((2, 2)), np.ones((4, 3)))
    with pytest.raises(InputError, match="positions must be"):
        cost(np.zeros(2), np.ones((4, 2)))
