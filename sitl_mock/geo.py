"""Geodetic <-> local ENU around a home point, for the mock's kinematics.

The mock flies within a few kilometres of home, so a local tangent plane with the WGS-84 radii of
curvature at home is exact to well below the reported noise (error ~ d^2 / R: 1 cm at 10 km).
It is deliberately independent of gcs_alloc's geo module: a bug the two shared would cancel out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoPosition:
    """A WGS-84 position; ``alt_msl_m`` is height above mean sea level (the mock has no geoid)."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"lat_deg must be in [-90, 90], got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"lon_deg must be in [-180, 180], got {self.lon_deg}")
        if not math.isfinite(self.alt_msl_m):
            raise ValueError(f"alt_msl_m must be finite, got {self.alt_msl_m}")


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """A local East-North-Up tangent frame at ``origin``."""

    origin: GeoPosition

    @property
    def _radii_m(self) -> tuple[float, float]:
        lat = math.radians(self.origin.lat_deg)
        s2 = math.sin(lat) ** 2
        n_m = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * s2)  # prime vertical
        m_m = _WGS84_A_M * (1.0 - _WGS84_E2) / (1.0 - _WGS84_E2 * s2) ** 1.5  # meridional
        return m_m, n_m * math.cos(lat)

    def to_geo(self, east_m: float, north_m: float, up_m: float) -> GeoPosition:
        """The geodetic point ``(east_m, north_m, up_m)`` from the origin."""
        m_m, p_m = self._radii_m
        return GeoPosition(
            lat_deg=self.origin.lat_deg + math.degrees(north_m / m_m),
            lon_deg=self.origin.lon_deg + math.degrees(east_m / p_m),
            alt_msl_m=self.origin.alt_msl_m + up_m,
        )

    def to_enu(self, lat_deg: float, lon_deg: float, alt_msl_m: float) -> tuple[float, float, float]:
        """``(east_m, north_m, up_m)`` of a geodetic point."""
        m_m, p_m = self._radii_m
        return (
            math.radians(lon_deg - self.origin.lon_deg) * p_m,
            math.radians(lat_deg - self.origin.lat_deg) * m_m,
            alt_msl_m - self.origin.alt_msl_m,
        )
