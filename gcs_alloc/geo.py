"""Geodetic <-> local ENU coordinates, and rotation of covariances into the local ENU frame.

What this is for: the allocation core works in one flat local East-North-Up (ENU) frame in metres.
Vehicles report WGS-84 latitude/longitude and an altitude; their uncertainty arrives in whatever
axis order the sender used (NED, or the lat/lon/alt order of GLOBAL_POSITION_INT_COV). This module
turns both into the frame of one :class:`LocalFrame` with pymap3d doing the geodesy.

What it must not do: read clocks, touch MAVLink wire integers (that is ``telemetry.codec``), or
decide which covariance source is trusted (that is ``telemetry.state``).

Heights: pymap3d treats heights as ellipsoidal. We pass the vehicles' altitude (MSL in MAVLink) and
the origin's altitude in the *same* datum, so the geoid undulation cancels except for its change
across the operating area (centimetres over kilometres). Keep origin and points in one datum.

Tangent planes: a covariance "in ENU" is, strictly, in the ENU tangent plane at the point where it
was measured. :meth:`LocalFrame.cov_enu_at_point_to_frame` rotates it into the frame's ENU axes
at the origin (a rotation by about distance / earth radius, ~1e-3 rad at 6 km); velocities alike.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

from gcs_alloc.errors import InputError

_WGS84_A_M: Final = 6_378_137.0
_WGS84_E2: Final = 6.694_379_990_14e-3

__all__ = [
    "NED_TO_ENU",
    "NEU_TO_ENU",
    "LocalFrame",
    "cov_ned_to_enu",
    "cov_neu_to_enu",
    "ecef_to_enu_rotation",
    "rotate_cov",
    "rotate_vec",
    "vec_ned_to_enu",
]

# Axis permutations. x_enu = T @ x_src; covariances transform as T @ C @ T.T.
NED_TO_ENU: Final[NDArray[np.float64]] = np.array(
    [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]
)
"""North-East-Down to East-North-Up (its own inverse)."""

NEU_TO_ENU: Final[NDArray[np.float64]] = np.array(
    [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
)
"""Geodetic axis order (lat, lon, alt) = (north, east, up) to East-North-Up."""

NED_TO_ENU.setflags(write=False)
NEU_TO_ENU.setflags(write=False)

_MAX_ABS_ALT_M: Final = 1.0e6  # beyond this an "altitude" is not a place near the earth


def _as_cov3(cov: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(cov, dtype=np.float64)
    if arr.shape != (3, 3):
        raise InputError(f"{name}: expected a 3x3 covariance, got shape {arr.shape}")
    if not np.isfinite(arr).all():  # the method: np.all() costs a wrapper per call
        raise InputError(f"{name}: covariance has a non-finite entry")
    return arr


def _as_vec3(vec: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(vec, dtype=np.float64)
    if arr.shape != (3,):
        raise InputError(f"{name}: expected a 3-vector, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name}: vector has a non-finite entry")
    return arr


def _symmetrize(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    # Rotations of a symmetric matrix are symmetric up to rounding; keep them exactly so.
    out: NDArray[np.float64] = 0.5 * (cov + cov.T)
    return out


def rotate_vec(rotation: NDArray[np.float64], vec: ArrayLike,
               name: str = "vec_enu") -> NDArray[np.float64]:
    """``rotation @ vec`` of a finite 3-vector (e.g. a rotation of
    :meth:`LocalFrame.point_to_frame_rotation`, computed once for several rotations)."""
    out: NDArray[np.float64] = rotation @ _as_vec3(vec, name)
    return out


def rotate_cov(rotation: NDArray[np.float64], cov: ArrayLike,
               name: str = "cov_enu_m2") -> NDArray[np.float64]:
    """``rotation @ cov @ rotation.T`` (symmetrised) of a finite 3x3 covariance."""
    c = _as_cov3(cov, name)
    return _symmetrize(rotation @ c @ rotation.T)


def cov_ned_to_enu(cov_ned_m2: ArrayLike) -> NDArray[np.float64]:
    """Re-express a 3x3 covariance given on (north, east, down) axes on (east, north, up) axes.

    Parameters
    ----------
    cov_ned_m2 : array_like, shape (3, 3)
        Covariance in m^2, rows/columns ordered north, east, down.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        The same covariance with rows/columns ordered east, north, up. Variances are permuted;
        the north-down and east-down cross terms change sign.

    Examples
    --------
    >>> cov_ned_to_enu([[4.0, 1.0, 0.5], [1.0, 9.0, 0.25], [0.5, 0.25, 16.0]]).tolist()
    [[9.0, 1.0, -0.25], [1.0, 4.0, -0.5], [-0.25, -0.5, 16.0]]
    """
    c = _as_cov3(cov_ned_m2, "cov_ned_m2")
    return _symmetrize(NED_TO_ENU @ c @ NED_TO_ENU.T)


def cov_neu_to_enu(cov_neu_m2: ArrayLike) -> NDArray[np.float64]:
    """Re-express a 3x3 covariance in geodetic axis order (lat, lon, alt) on (east, north, up).

    Parameters
    ----------
    cov_neu_m2 : array_like, shape (3, 3)
        Covariance in m^2 with rows/columns ordered north (latitude), east (longitude), up
        (altitude), as GLOBAL_POSITION_INT_COV orders its states.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        Rows/columns ordered east, north, up (the first two swapped).
    """
    c = _as_cov3(cov_neu_m2, "cov_neu_m2")
    return _symmetrize(NEU_TO_ENU @ c @ NEU_TO_ENU.T)


def vec_ned_to_enu(vec_ned: ArrayLike) -> NDArray[np.float64]:
    """Re-express a (north, east, down) vector as (east, north, up); units unchanged."""
    v = _as_vec3(vec_ned, "vec_ned")
    out: NDArray[np.float64] = NED_TO_ENU @ v
    return out


def ecef_to_enu_rotation(lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
    """The rotation R with x_enu = R @ x_ecef at geodetic latitude/longitude (degrees).

    Rows are the east, north and up unit vectors expressed in ECEF.
    """
    phi = math.radians(lat_deg)
    lam = math.radians(lon_deg)
    sp, cp = math.sin(phi), math.cos(phi)
    sl, cl = math.sin(lam), math.cos(lam)
    return np.array(
        [
            [-sl, cl, 0.0],
            [-sp * cl, -sp * sl, cp],
            [cp * cl, cp * sl, sp],
        ]
    )


def _check_geodetic(lat_deg: float, lon_deg: float, alt_m: float, what: str) -> None:
    for name, value in (("lat_deg", lat_deg), ("lon_deg", lon_deg), ("alt_m", alt_m)):
        if not math.isfinite(value):
            raise InputError(f"{what}: {name} must be finite, got {value!r}")
    if not -90.0 <= lat_deg <= 90.0:
        raise InputError(f"{what}: lat_deg must be within [-90, 90], got {lat_deg!r}")
    if not -180.0 <= lon_deg <= 360.0:
        raise InputError(f"{what}: lon_deg must be within [-180, 360], got {lon_deg!r}")
    if abs(alt_m) > _MAX_ABS_ALT_M:
        raise InputError(f"{what}: alt_m {alt_m!r} is beyond +-{_MAX_ABS_ALT_M:g} m")


@functools.lru_cache(maxsize=64)
def _origin_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    # A frame's origin in ECEF, once per frame instead of once per converted point (the daemon
    # converts every fix of every vehicle); pymap3d's own function, so the same numbers.
    x, y, z = pymap3d.geodetic2ecef(lat_deg, lon_deg, alt_m, deg=True)
    return float(x), float(y), float(z)


_ELLIPSOID: Final = pymap3d.Ellipsoid.from_name("wgs84")  # what pymap3d uses by default


def _geodetic2ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """``pymap3d.geodetic2ecef(lat_deg, lon_deg, alt_m, deg=True)``, bit for bit: its
    expressions, its numpy functions on the same scalars, without building its ellipsoid and
    dispatching on types for every point (the daemon converts every fix of every vehicle)."""
    lat = np.radians(lat_deg)
    lon = np.radians(lon_deg)
    a, b = _ELLIPSOID.semimajor_axis, _ELLIPSOID.semiminor_axis
    cos_lat = float(np.cos(lat))
    sin_lat = float(np.sin(lat))
    n = a**2 / float(np.hypot(a * cos_lat, b * sin_lat))
    x = (n + alt_m) * cos_lat * float(np.cos(lon))
    y = (n + alt_m) * cos_lat * float(np.sin(lon))
    z = (n * (b / a) ** 2 + alt_m) * sin_lat
    return x, y, z


@functools.lru_cache(maxsize=64)
def _uvw2enu_trig(lat0_deg: float, lon0_deg: float) -> tuple[float, float, float, float]:
    """cos, sin of an origin's longitude and latitude as ``pymap3d.uvw2enu`` computes them."""
    lat0 = np.radians(lat0_deg)
    lon0 = np.radians(lon0_deg)
    return (float(np.cos(lon0)), float(np.sin(lon0)), float(np.cos(lat0)),
            float(np.sin(lat0)))


@functools.lru_cache(maxsize=64)
def _enu_from_ecef(lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
    r = ecef_to_enu_rotation(lat_deg, lon_deg)
    r.setflags(write=False)
    return r


@dataclass(frozen=True, slots=True, kw_only=True)
class LocalFrame:
    """A local East-North-Up frame in metres, tangent to WGS-84 at its origin.

    Parameters
    ----------
    lat_deg, lon_deg : float
        Geodetic latitude and longitude of the origin in degrees.
    alt_m : float
        Altitude of the origin in metres, in the same datum as the altitudes later converted
        (MAVLink's MSL altitude in practice; see the module notes).

    Examples
    --------
    >>> frame = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
    >>> east_m, north_m, up_m = frame.to_enu_m(47.397742, 8.545594, 498.0)
    >>> round(float(up_m), 6)
    10.0
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        _check_geodetic(self.lat_deg, self.lon_deg, self.alt_m, "LocalFrame origin")

    @property
    def enu_from_ecef(self) -> NDArray[np.float64]:
        """Rotation from ECEF axes to this frame's ENU axes (3x3)."""
        return _enu_from_ecef(self.lat_deg, self.lon_deg)

    def to_enu_m(self, lat_deg: float, lon_deg: float, alt_m: float) -> NDArray[np.float64]:
        """Position of a geodetic point in this frame: array([east_m, north_m, up_m])."""
        _check_geodetic(lat_deg, lon_deg, alt_m, "point")
        # pymap3d.geodetic2enu's steps and arithmetic (bit for bit), with the origin's ECEF and
        # the trigonometry of uvw2enu computed once per frame, in plain floats.
        x1, y1, z1 = _geodetic2ecef(lat_deg, lon_deg, alt_m)
        x2, y2, z2 = _origin_ecef(self.lat_deg, self.lon_deg, self.alt_m)
        du, dv, dw = x1 - x2, y1 - y2, z1 - z2
        cos_lon0, sin_lon0, cos_lat0, sin_lat0 = _uvw2enu_trig(self.lat_deg, self.lon_deg)
        t = cos_lon0 * du + sin_lon0 * dv
        e = -sin_lon0 * du + cos_lon0 * dv
        u = cos_lat0 * t + sin_lat0 * dw
        n = -sin_lat0 * t + cos_lat0 * dw
        return np.array([e, n, u])

    def to_geodetic(self, enu_m: ArrayLike) -> tuple[float, float, float]:
        """The geodetic point of a position in this frame: (lat_deg, lon_deg, alt_m)."""
        v = _as_vec3(enu_m, "enu_m")
        lat, lon, alt = pymap3d.enu2geodetic(
            v[0], v[1], v[2], self.lat_deg, self.lon_deg, self.alt_m, deg=True
        )
        return float(lat), float(lon), float(alt)

    def to_geodetic_many(self, enu_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.float64]]:
        """:meth:`to_geodetic` of each row of ``enu_m`` (shape (n, 3)): arrays of lat_deg,
        lon_deg, alt_m."""
        v = np.asarray(enu_m, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
            raise InputError(f"enu_m must be a finite (n, 3) array, got shape {v.shape}")
        lat, lon, alt = pymap3d.enu2geodetic(
            v[:, 0], v[:, 1], v[:, 2], self.lat_deg, self.lon_deg, self.alt_m, deg=True
        )
        return (np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64),
                np.asarray(alt, dtype=np.float64))

    @staticmethod
    def offsets_to_geodetic(lat_deg: ArrayLike, lon_deg: ArrayLike, d_east_m: ArrayLike,
                            d_north_m: ArrayLike) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64]]:
        """(lat_deg, lon_deg) of points ``d_east_m``/``d_north_m`` away from (``lat_deg``,
        ``lon_deg``), on the WGS84 ellipsoid's local radii of curvature: a first-order step, for
        drawing small shapes (an ellipse around a vehicle) without a full conversion per point.
        The error grows with the square of the distance: ~1.6 mm at 100 m, ~16 cm at 1 km.
        Arguments broadcast (e.g. centres of shape (n, 1) with offsets of shape (n, p))."""
        phi = np.radians(np.asarray(lat_deg, dtype=np.float64))
        s2 = np.sin(phi) ** 2
        a, e2 = _WGS84_A_M, _WGS84_E2
        meridian = a * (1.0 - e2) / (1.0 - e2 * s2) ** 1.5
        normal = a / np.sqrt(1.0 - e2 * s2)
        lat = np.asarray(lat_deg) + np.degrees(np.asarray(d_north_m) / meridian)
        lon = np.asarray(lon_deg) + np.degrees(np.asarray(d_east_m) / (normal * np.cos(phi)))
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)

    def point_to_frame_rotation(self, lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
        """Rotation R with x_frame_enu = R @ x_enu_at_point, for the tangent plane at the point."""
        _check_geodetic(lat_deg, lon_deg, 0.0, "point")
        out: NDArray[np.float64] = self.enu_from_ecef @ ecef_to_enu_rotation(lat_deg, lon_deg).T
        return out

    def vec_enu_at_point_to_frame(
        self, vec_enu: ArrayLike, lat_deg: float, lon_deg: float
    ) -> NDArray[np.float64]:
        """Rotate a vector given on the ENU axes at (lat_deg, lon_deg) onto this frame's axes."""
        v = _as_vec3(vec_enu, "vec_enu")
        out: NDArray[np.float64] = self.point_to_frame_rotation(lat_deg, lon_deg) @ v
        return out

    def cov_enu_at_point_to_frame(
        self, cov_enu_m2: ArrayLike, lat_deg: float, lon_deg: float
    ) -> NDArray[np.float64]:
        """Rotate a 3x3 covariance (m^2) on the ENU axes at (lat_deg, lon_deg) onto this frame's.

        Returns ``R @ C @ R.T`` (symmetrised). Near the origin R is almost the identity; it matters
        far away, and it keeps the maths honest.
        """
        c = _as_cov3(cov_enu_m2, "cov_enu_m2")
        r = self.point_to_frame_rotation(lat_deg, lon_deg)
        return _symmetrize(r @ c @ r.T)

    def vec_and_cov_at_point_to_frame(
        self, vec_enu: ArrayLike, cov_enu_m2: ArrayLike, lat_deg: float, lon_deg: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`vec_enu_at_point_to_frame` and :meth:`cov_enu_at_point_to_frame` of one
        point, with its rotation computed once."""
        v = _as_vec3(vec_enu, "vec_enu")
        c = _as_cov3(cov_enu_m2, "cov_enu_m2")
        r = self.point_to_frame_rotation(lat_deg, lon_deg)
        out: NDArray[np.float64] = r @ v
        return out, _symmetrize(r @ c @ r.T)

    def cov_ned_at_point_to_frame(
        self, cov_ned_m2: ArrayLike, lat_deg: float, lon_deg: float
    ) -> NDArray[np.float64]:
        """A (north, east, down) covariance at a point, onto this frame's ENU axes."""
        return self.cov_enu_at_point_to_frame(cov_ned_to_enu(cov_ned_m2), lat_deg, lon_deg)

    def cov_neu_at_point_to_frame(
        self, cov_neu_m2: ArrayLike, lat_deg: float, lon_deg: float
    ) -> NDArray[np.float64]:
        """A (lat, lon, alt) = (north, east, up) covariance at a point, onto this frame's axes."""
        return self.cov_enu_at_point_to_frame(cov_neu_to_enu(cov_neu_m2), lat_deg, lon_deg)
