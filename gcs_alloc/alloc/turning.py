"""Travel time of a vehicle that cannot turn on the spot: the shortest Dubins path to a point.

A fixed-wing aircraft at pose (x, y, heading ψ) with minimum turning radius r, flying forward
at constant speed, reaches a task point fastest along the shortest *relaxed* Dubins path: the
arrival heading is free. Bui, Souères, Boissonnat & Laumond (1994) show that this path is a
circular arc then a straight segment (CS), or, for some points inside a turning circle, two arcs
turning opposite ways (CC). :func:`turning_path_length_m` evaluates the length in closed form,
vectorised over any broadcast shape; :class:`TurningTimeCost` is the allocation's cost model
built on it (the same call as :class:`~gcs_alloc.alloc.costs.TravelTimeCost`). r = 0 gives the
straight-line distance bit for bit, so multicopters and rovers share the model with aircraft.

Conventions (the allocation's local ENU frame, metres): x east, y north; a heading ψ is the
direction of travel, in radians counter-clockwise from east (ψ = 0 east, π/2 north).
:func:`enu_heading_rad` converts MAVLink's compass heading (degrees clockwise from north, as the
telemetry codec gives GLOBAL_POSITION_INT.hdg) and :func:`course_enu_rad` the direction of a
velocity (north/east/down as MAVLink sends it, or the registry's east/north/up).

What it must not do: no clock, no I/O, no loop over pairs; the path's geometry only (no wind,
no acceleration limits). See docs/method-fixed-wing.md for the derivation and the measurements.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.errors import InputError

__all__ = [
    "TurningTimeCost",
    "course_enu_rad",
    "enu_heading_rad",
    "turn_penalty_length_m",
    "turning_path_length_m",
]

_TWO_PI: Final = 2.0 * np.pi

#: A turn angle that comes out of atan2 this little below 0 rad is rounding on the ray straight
#: ahead (0 rad), not a full loop (2π): the full loop's true values that close to 0 belong to
#: points within ~1e-12·r of the vehicle, where the length is discontinuous anyway. Defensive:
#: 3 million sampled points straight ahead never needed it (√(x·x) = |x| exactly in IEEE
#: arithmetic, so the tangent's atan2 gets a y of +0 there), but a 1e-16 slip would cost 2πr.
_ANGLE_TOL_RAD: Final = 1e-12

#: A squared tangent length this little below 0 (relative to x² + y² + r²) is a point on the
#: turning circle, reached by the arc alone, not a point inside it.
_TANGENT_RTOL: Final = 1e-12

Method = Literal["exact", "turn_penalty"]


def enu_heading_rad(compass_deg: ArrayLike) -> FloatArray:
    """ENU heading ψ (rad, counter-clockwise from east, in (−π, π]) from a compass heading.

    ``compass_deg`` is degrees clockwise from north: MAVLink GLOBAL_POSITION_INT ``hdg`` / 100,
    which the telemetry codec gives as ``heading_deg`` (None when the vehicle sends
    UINT16_MAX). ψ = π/2 − hdg. For a fixed-wing this is where the nose points; in wind the
    track over ground (:func:`course_enu_rad`) is the direction the path starts in.

    >>> float(enu_heading_rad(90.0))  # compass east
    0.0
    """
    psi = np.pi / 2.0 - np.radians(np.asarray(compass_deg, dtype=np.float64))
    out: FloatArray = np.pi - np.mod(np.pi - psi, _TWO_PI)  # wrapped to (−π, π]
    return out


def course_enu_rad(velocity_m_s: ArrayLike, *, frame: Literal["ned", "enu"] = "ned",
                   min_speed_m_s: float = 1.0) -> float | None:
    """ENU direction of travel ψ (rad, in (−π, π]) of a velocity; None when the horizontal
    speed is below ``min_speed_m_s`` (the direction of a vehicle at rest is noise).

    ``frame="ned"``: (north, east[, down]) m/s, as MAVLink GLOBAL_POSITION_INT (vx, vy, vz) / 100
    (``GlobalPosition.vel_ned_m_s``); ``frame="enu"``: (east, north[, up]), as
    ``VehicleState.velocity_enu_m_s``.

    >>> round(course_enu_rad([10.0, 0.0, 0.0]), 6)  # due north
    1.570796
    """
    v = np.asarray(velocity_m_s, dtype=np.float64)
    if v.shape not in ((2,), (3,)) or not np.all(np.isfinite(v)):
        raise InputError(f"course: velocity_m_s must be 2 or 3 finite numbers, got {v!r}")
    if frame == "ned":
        north, east = float(v[0]), float(v[1])
    elif frame == "enu":
        east, north = float(v[0]), float(v[1])
    else:
        raise InputError(f"course: unknown frame {frame!r} (expected 'ned' or 'enu')")
    if np.hypot(north, east) < min_speed_m_s:
        return None
    return float(np.arctan2(north, east))


def _turn_angle(a: FloatArray) -> FloatArray:
    """An atan2 angle in [−π, π] as a left turn in [0, 2π) (see :data:`_ANGLE_TOL_RAD`)."""
    out: FloatArray = np.where(a < -_ANGLE_TOL_RAD, a + _TWO_PI, np.maximum(a, 0.0))
    return out


def _left_straight(x: FloatArray, y: FloatArray,
                   r: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Length of the path 'turn left, then straight' to the body-frame point (x forward, y
    left), and where the point is inside the left turning circle (centre (0, r): no such path).

    The straight leaves the circle at the tangent point T; with C the centre and
    L = |PT| = √(|CP|² − r²), the turn is the angle of CP rotated by π/2 − atan2(L, r), i.e.
    atan2(x·r + (y − r)·L, x·L − (y − r)·r) in one atan2 (no difference of two angles to wrap).
    L² = x² + y² − 2yr is |CP|² − r² expanded, exact on the ray straight ahead (y = 0).
    """
    l2 = x * x + y * (y - 2.0 * r)
    inside = l2 < -_TANGENT_RTOL * (x * x + y * y + r * r)
    tangent = np.sqrt(np.maximum(l2, 0.0))
    turn = _turn_angle(np.arctan2(x * r + (y - r) * tangent, x * tangent - (y - r) * r))
    out: FloatArray = np.asarray(r * turn + tangent)  # an array even for 0-d inputs
    return out, inside


def _right_left(x: FloatArray, y: FloatArray, r: FloatArray) -> FloatArray:
    """Length of the path 'turn right by a, then left by b' ending on the body-frame point
    (x forward, y left), for a point inside the left turning circle (elsewhere: meaningless).

    After the right turn the left circle's centre is C'(a) = (2r sin a, 2r cos a − r); the point
    is on it when x sin a + (y + r) cos a = (ρ² + 3r²)/(4r), ρ = |P − (0, −r)|, i.e.
    cos(a − φ) = (ρ² + 3r²)/(4rρ) with φ = atan2(x, y + r). Inside the left circle
    r < ρ < 3r, so there are two roots; a = φ + acos(...) is the shorter path (the other root
    was never shorter at 6.8 million sampled points inside the circle; the tests check the
    result against a brute-force reference). The vehicle joins the left circle at angle atan2(−cos a, −sin a)
    about C' and turns left to P.
    """
    yr = y + r
    rho = np.sqrt(x * x + yr * yr)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = (rho * rho + 3.0 * r * r) / (4.0 * r * rho)
    a = np.mod(np.arctan2(x, yr) + np.arccos(np.clip(k, -1.0, 1.0)), _TWO_PI)
    sa, ca = np.sin(a), np.cos(a)
    cx, cy = 2.0 * r * sa, 2.0 * r * ca - r
    b = np.mod(np.arctan2(y - cy, x - cx) - np.arctan2(-ca, -sa), _TWO_PI)
    out: FloatArray = r * (a + b)
    return out


def _body_frame(offset_east_m: ArrayLike, offset_north_m: ArrayLike, heading_rad: ArrayLike,
                radius_m: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The point in the vehicle's frame: (forward, |left|, r), broadcast to one shape."""
    de = np.asarray(offset_east_m, dtype=np.float64)
    dn = np.asarray(offset_north_m, dtype=np.float64)
    psi = np.asarray(heading_rad, dtype=np.float64)
    r = np.asarray(radius_m, dtype=np.float64)
    c, s = np.cos(psi), np.sin(psi)
    fwd = c * de + s * dn
    # The length is symmetric in left/right (mirror the plane, swap the turn directions), so
    # every point is put on the left and only left-first paths and their mirror are needed.
    left = np.abs(c * dn - s * de)
    fwd, left, r = np.broadcast_arrays(fwd, left, r)
    return fwd, left, r


def turning_path_length_m(offset_east_m: ArrayLike, offset_north_m: ArrayLike,
                          heading_rad: ArrayLike, radius_m: ArrayLike) -> FloatArray:
    """Length (m) of the shortest forward path of bounded curvature to a point, any arrival
    heading (the relaxed Dubins problem).

    Parameters
    ----------
    offset_east_m, offset_north_m : array_like
        The point minus the vehicle's position, ENU metres.
    heading_rad : array_like
        The vehicle's direction of travel, radians counter-clockwise from east.
    radius_m : array_like
        Its minimum turning radius, ≥ 0 (0: a vehicle that turns on the spot).

    All four broadcast together; the result has their broadcast shape.

    Returns
    -------
    ndarray
        The path's length; ``hypot(offset_east_m, offset_north_m)`` where ``radius_m`` is 0.

    Notes
    -----
    In the vehicle's frame (x forward, y ≥ 0 to the side the point is on), the shortest path
    turns towards the point then flies straight (LS) when the point is outside that turning
    circle, and turns away then back along a circle through the point (RL) when it is inside
    (Bui et al. 1994: the optimum is a CS or a CC path; which one where, here, was checked
    against the full Dubins problem minimised over the arrival heading). The length is discontinuous on
    the front halves of the turning circles (a point just inside needs a loop) and at the
    vehicle itself; it is continuous elsewhere. Inputs are not validated here
    (:class:`TurningTimeCost` does).

    References
    ----------
    X.-N. Bui, J.-D. Boissonnat, P. Souères, J.-P. Laumond, "Shortest path synthesis for Dubins
    non-holonomic robot", Proc. IEEE ICRA 1994, pp. 2-7. L. E. Dubins, "On curves of minimal
    length with a constraint on average curvature...", Amer. J. Math. 79 (1957) 497-516.

    Examples
    --------
    Heading east, a point 100 m to the right, turning radius 25 m: turn right by
    π − atan2(√(75² − 25²), 25) = 1.9106 rad (47.77 m of arc), then 70.71 m straight:

    >>> round(float(turning_path_length_m(0.0, -100.0, 0.0, 25.0)), 2)
    118.48
    """
    x, y, r = _body_frame(offset_east_m, offset_north_m, heading_rad, radius_m)
    straight = np.hypot(offset_east_m, offset_north_m)  # not the rotated x, y: the same bits
    out: FloatArray = np.where(r == 0.0, straight, _exact_body(x, y, r))
    return out


def _exact_body(x: FloatArray, y: FloatArray, r: FloatArray) -> FloatArray:
    """Bui et al.'s synthesis for a body-frame point on the left (y ≥ 0), r > 0: outside the
    left turning circle turn towards the point then straight (LS); inside it turn away, then
    back along a circle through the point (RL, the second arc longer than π)."""
    out, inside = _left_straight(x, y, r)
    if inside.any():  # a few % of the pairs in a scene of a few km: only those pay for RL
        out[inside] = _right_left(x[inside], y[inside], r[inside])
    return out


def turn_penalty_length_m(offset_east_m: ArrayLike, offset_north_m: ArrayLike,
                          heading_rad: ArrayLike, radius_m: ArrayLike) -> FloatArray:
    """A cheap approximation of :func:`turning_path_length_m`: D + r·(α − sin α), with D the
    straight distance and α ∈ [0, π] the angle between the heading and the bearing to the point.

    The far-field limit of the turn-then-straight path (D ≫ r: the turn costs the arc r·α and
    shortens the straight by r·sin α); continuous everywhere, exact at r = 0 and straight
    ahead, too short near and inside the turning circles. Its error is measured in
    benchmarks/fixed_wing_cost.py.
    """
    x, y, r = _body_frame(offset_east_m, offset_north_m, heading_rad, radius_m)
    dist = np.hypot(offset_east_m, offset_north_m)
    alpha = np.arctan2(y, x)  # y ≥ 0: α in [0, π]
    with np.errstate(divide="ignore", invalid="ignore"):
        sin_alpha = np.where(dist > 0.0, y / dist, 0.0)  # sin α without a second sin()
    out: FloatArray = dist + r * (alpha - sin_alpha)
    return out


def _vector(raw: ArrayLike, what: str) -> FloatArray:
    try:
        a = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"turning cost: {what} is not a list of numbers ({exc})") from None
    if a.ndim != 1 or a.size == 0:
        raise InputError(f"turning cost: {what} must be a non-empty 1-D array (one per vehicle), "
                         f"got shape {a.shape}")
    a.setflags(write=False)
    return a


def _first(bad: NDArray[np.bool_]) -> int:
    return int(np.flatnonzero(bad)[0])


@dataclass(frozen=True, slots=True, eq=False)
class TurningTimeCost:
    """Travel time (s) along the shortest turn-limited path, at each vehicle's cruise speed.

    Parameters
    ----------
    heading_rad : (m,) array_like
        Each vehicle's direction of travel in the ENU frame (rad, counter-clockwise from east;
        :func:`enu_heading_rad`, :func:`course_enu_rad`); finite.
    radius_m : (m,) array_like
        Minimum turning radius, ≥ 0; 0 for a vehicle that turns on the spot (its costs are then
        :class:`~gcs_alloc.alloc.costs.TravelTimeCost`'s, bit for bit).
    speed_m_s : (m,) array_like
        Cruise speed along the path, > 0.
    method : "exact" or "turn_penalty"
        :func:`turning_path_length_m`, or its cheap approximation :func:`turn_penalty_length_m`.

    Called like every cost model: vehicle positions (..., m, d) and task positions (..., n, d),
    leading axes broadcast, d = 2 or 3, to seconds (..., m, n). The horizontal path is planned on
    (x, y); with d = 3 the vehicle climbs or descends at a constant angle along it, so the
    flown length is √(L_h² + Δz²) (a constant-gradient curve over a horizontal path of length
    L_h), which is the straight 3-D distance at r = 0. The climb angle this needs is not
    checked (see docs/method-fixed-wing.md).

    Raises
    ------
    InputError
        Mismatched lengths, a non-finite heading, a negative or non-finite radius, a speed that
        is not positive (naming the vehicle's index); on call, positions whose vehicle count is
        not ``m`` or whose d is not 2 or 3.
    """

    heading_rad: FloatArray
    radius_m: FloatArray
    speed_m_s: FloatArray
    method: Method = "exact"

    def __post_init__(self) -> None:
        heading = _vector(self.heading_rad, "heading_rad")
        radius = _vector(self.radius_m, "radius_m")
        speed = _vector(self.speed_m_s, "speed_m_s")
        if not heading.shape == radius.shape == speed.shape:
            raise InputError(f"turning cost: heading_rad {heading.shape}, radius_m {radius.shape} "
                             f"and speed_m_s {speed.shape} must have one entry per vehicle each")
        if not np.all(np.isfinite(heading)):
            raise InputError(f"turning cost: heading_rad of vehicle {_first(~np.isfinite(heading))}"
                             " is not a finite number")
        bad = ~(np.isfinite(radius) & (radius >= 0.0))
        if bad.any():
            i = _first(bad)
            raise InputError(f"turning cost: radius_m of vehicle {i} must be a finite number "
                             f">= 0, got {radius[i]}")
        bad = ~(np.isfinite(speed) & (speed > 0.0))
        if bad.any():
            i = _first(bad)
            raise InputError(f"turning cost: speed_m_s of vehicle {i} must be a positive number, "
                             f"got {speed[i]}")
        if self.method not in ("exact", "turn_penalty"):
            raise InputError(f"turning cost: unknown method {self.method!r} "
                             "(expected 'exact' or 'turn_penalty')")
        object.__setattr__(self, "heading_rad", heading)
        object.__setattr__(self, "radius_m", radius)
        object.__setattr__(self, "speed_m_s", speed)

    @property
    def name(self) -> str:
        return "travel_time"

    @property
    def m(self) -> int:
        return int(self.heading_rad.shape[0])

    def length_m(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
        """The flown lengths (..., m, n) in metres (the call's times times the speeds)."""
        v = np.asarray(vehicle_pos_m, dtype=np.float64)
        t = np.asarray(task_pos_m, dtype=np.float64)
        _check_positions(v, t, self.m)
        # As costs._distance: one coordinate at a time, vehicle − task, squared, summed in
        # order; at r = 0 the same bits (the path replaces only the horizontal square).
        dx = [v[..., :, None, k] - t[..., None, :, k] for k in range(v.shape[-1])]
        horizontal2 = dx[0] * dx[0]
        horizontal2 += dx[1] * dx[1]
        psi = self.heading_rad[:, None]
        r = self.radius_m[:, None]
        turning = r > 0.0
        if turning.any():
            x, y, rb = _body_frame(-dx[0], -dx[1], psi, r)
            if self.method == "exact":
                path = _exact_body(x, y, rb)
            else:
                path = turn_penalty_length_m(-dx[0], -dx[1], psi, r)
            path *= path
            horizontal2 = path if turning.all() else np.where(turning, path, horizontal2)
        if len(dx) == 3:
            horizontal2 += dx[2] * dx[2]
        out: FloatArray = np.sqrt(horizontal2)
        return out

    def __call__(self, vehicle_pos_m: FloatArray, task_pos_m: FloatArray) -> FloatArray:
        out: FloatArray = self.length_m(vehicle_pos_m, task_pos_m) / self.speed_m_s[:, None]
        return out


def _check_positions(v: FloatArray, t: FloatArray, m: int) -> None:
    if v.ndim < 2 or t.ndim < 2:
        raise InputError(f"turning cost: positions must be (..., m, d) and (..., n, d), got "
                         f"{v.shape} and {t.shape}")
    d = v.shape[-1]
    if d not in (2, 3) or t.shape[-1] != d:
        raise InputError(f"turning cost: vehicles are {d}-D and tasks {t.shape[-1]}-D; both must "
                         "be 2-D or both 3-D")
    if v.shape[-2] != m:
        raise InputError(f"turning cost: {v.shape[-2]} vehicle positions for a model of {m} "
                         "vehicles (headings, radii and speeds are per vehicle)")

