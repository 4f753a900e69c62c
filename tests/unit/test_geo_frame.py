"""gcs_alloc.geo: geodetic <-> local ENU, and covariance/vector rotation into the frame."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pymap3d
import pytest

from gcs_alloc.errors import GcsAllocError, InputError
from gcs_alloc.geo import (
    LocalFrame,
    cov_ned_to_enu,
    cov_neu_to_enu,
    ecef_to_enu_rotation,
    vec_ned_to_enu,
)

ZURICH = LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)


def test_origin_maps_to_zero_and_height_to_up() -> None:
    assert np.allclose(ZURICH.to_enu_m(47.397742, 8.545594, 488.0), [0.0, 0.0, 0.0], atol=1e-9)
    assert np.allclose(ZURICH.to_enu_m(47.397742, 8.545594, 498.0), [0.0, 0.0, 10.0], atol=1e-6)


def test_one_millidegree_of_longitude_on_the_equator_is_111_m_east() -> None:
    frame = LocalFrame(lat_deg=0.0, lon_deg=0.0, alt_m=0.0)
    east, north, up = frame.to_enu_m(0.0, 0.001, 0.0)
    # WGS-84 semi-major axis * pi/180 * 0.001 = 111.3195 m; the tangent plane drops ~1 mm.
    assert east == pytest.approx(6378137.0 * math.pi / 180 * 0.001, abs=0.01)
    assert abs(north) < 1e-6
    assert up == pytest.approx(-(111.3195**2) / (2 * 6378137.0), abs=1e-4)


def test_north_is_north() -> None:
    east, north, _ = ZURICH.to_enu_m(47.397742 + 0.001, 8.545594, 488.0)
    assert abs(east) < 1e-6
    assert 110.0 < north < 112.0


def test_round_trip_geodetic_enu_geodetic_is_exact_to_micrometres() -> None:
    rng = np.random.default_rng(42)
    for _ in range(50):
        enu = rng.uniform([-20_000, -20_000, -100], [20_000, 20_000, 1_000])
        lat, lon, alt = ZURICH.to_geodetic(enu)
        back = ZURICH.to_enu_m(lat, lon, alt)
        assert np.allclose(back, enu, atol=1e-6)


@pytest.mark.parametrize(
    ("lat", "lon", "alt"),
    [(91.0, 0.0, 0.0), (-90.5, 0.0, 0.0), (0.0, 400.0, 0.0), (math.nan, 0.0, 0.0), (0, 0, 2e6)],
)
def test_bad_origin_is_refused_with_the_field_named(lat: float, lon: float, alt: float) -> None:
    with pytest.raises(InputError) as exc:
        LocalFrame(lat_deg=lat, lon_deg=lon, alt_m=alt)
    assert isinstance(exc.value, GcsAllocError)
    assert "LocalFrame origin" in str(exc.value)


def test_local_frame_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        ZURICH.lat_deg = 0.0  # type: ignore[misc]


def test_ned_to_enu_covariance_permutes_and_flips_down_cross_terms() -> None:
    c_ned = np.array([[4.0, 1.0, 0.5], [1.0, 9.0, 0.25], [0.5, 0.25, 16.0]])
    c_enu = cov_ned_to_enu(c_ned)
    assert c_enu.tolist() == [[9.0, 1.0, -0.25], [1.0, 4.0, -0.5], [-0.25, -0.5, 16.0]]


def test_neu_to_enu_covariance_swaps_north_and_east_only() -> None:
    c_neu = np.array([[4.0, 1.0, 0.5], [1.0, 9.0, 0.25], [0.5, 0.25, 16.0]])
    c_enu = cov_neu_to_enu(c_neu)
    assert c_enu.tolist() == [[9.0, 1.0, 0.25], [1.0, 4.0, 0.5], [0.25, 0.5, 16.0]]


def test_covariance_conversion_matches_transforming_samples() -> None:
    # The covariance of the converted samples is the converted covariance.
    rng = np.random.default_rng(7)
    c_ned = np.array([[4.0, 1.5, 0.8], [1.5, 9.0, -1.0], [0.8, -1.0, 2.0]])
    samples_ned = rng.multivariate_normal([0, 0, 0], c_ned, size=20_000)
    samples_enu = np.array([vec_ned_to_enu(s) for s in samples_ned])
    emp = np.cov(samples_enu.T)
    assert np.allclose(emp, cov_ned_to_enu(c_ned), atol=0.4)
    assert emp[1, 2] == pytest.approx(-0.8, abs=0.15)  # north-up = -(north-down)


def test_covariance_shape_and_finiteness_are_checked() -> None:
    with pytest.raises(InputError, match="3x3"):
        cov_ned_to_enu(np.eye(2))
    with pytest.raises(InputError, match="non-finite"):
        cov_neu_to_enu([[1.0, 0.0, 0.0], [0.0, math.nan, 0.0], [0.0, 0.0, 1.0]])


def test_ecef_rotation_is_orthonormal_and_agrees_with_pymap3d() -> None:
    r = ecef_to_enu_rotation(47.4, 8.5)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    v = np.array([100.0, -50.0, 20.0])
    e, n, u = pymap3d.uvw2enu(*v, 47.4, 8.5)
    assert np.allclose(r @ v, [e, n, u], atol=1e-9)


def test_point_rotation_is_identity_at_origin_and_tilts_far_away() -> None:
    assert np.allclose(ZURICH.point_to_frame_rotation(ZURICH.lat_deg, ZURICH.lon_deg), np.eye(3))
    # 20 km east: local "up" there, seen from the origin's frame, leans east by ~20 km / R.
    lat, lon, _ = ZURICH.to_geodetic([20_000.0, 0.0, 0.0])
    up_there = ZURICH.vec_enu_at_point_to_frame([0.0, 0.0, 1.0], lat, lon)
    # Independent oracle: pymap3d's positions of two points 1 km apart on the local vertical.
    p0 = ZURICH.to_enu_m(lat, lon, 488.0)
    p1 = ZURICH.to_enu_m(lat, lon, 1488.0)
    assert np.allclose(up_there, (p1 - p0) / 1000.0, atol=1e-9)
    assert up_there[0] == pytest.approx(20_000.0 / 6_371_000.0, rel=0.01)


def test_covariance_rotation_into_frame_preserves_eigenvalues() -> None:
    lat, lon, _ = ZURICH.to_geodetic([30_000.0, -10_000.0, 0.0])
    c = np.diag([1.0, 4.0, 25.0])
    rotated = ZURICH.cov_enu_at_point_to_frame(c, lat, lon)
    assert np.allclose(np.linalg.eigvalsh(rotated), [1.0, 4.0, 25.0])
    assert np.allclose(rotated, rotated.T)
    assert not np.allclose(rotated, c)  # it did rotate
    # NED and NEU entry points agree with converting first
    assert np.allclose(
        ZURICH.cov_ned_at_point_to_frame(c, lat, lon),
        ZURICH.cov_enu_at_point_to_frame(cov_ned_to_enu(c), lat, lon),
    )
    assert np.allclose(
        ZURICH.cov_neu_at_point_to_frame(c, lat, lon),
        ZURICH.cov_enu_at_point_to_frame(cov_neu_to_enu(c), lat, lon),
    )
