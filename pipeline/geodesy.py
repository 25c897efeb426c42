"""WGS84 local plane coordinates and path lengths (pure numpy).

``to_local`` maps latitude/longitude to east/north metres about an origin with the meridian
radius M and the prime-vertical radius N of the origin's latitude:
``east = N cos(lat0) dlon``, ``north = M dlat``. It is a linear map, so ``to_latlon`` inverts it
exactly. Distances along the axes from the origin are right to centimetres within a few km
(at 45 deg, 5 km north: 2 cm). The east scale is the origin's, so off the axes the error grows
with ``north * east / R``: a point 2 km north and 2 km east of the origin at 45 deg is 0.2 m off
in distance from it. Between fixes tens of metres apart, distances stay right to 0.1 mm
anywhere within a few km, which is what interpolation needs.
"""

from __future__ import annotations

import numpy as np

#: WGS84 semi-major axis (m) and flattening.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


def radii(lat_deg) -> tuple[np.ndarray, np.ndarray]:
    """Meridian radius M and prime-vertical radius N (m) at ``lat_deg``."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    w = np.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A * (1.0 - WGS84_E2) / w**3, WGS84_A / w


def _wrap_deg(dlon):
    return (np.asarray(dlon, dtype=float) + 180.0) % 360.0 - 180.0


def to_local(lat, lon, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    """(east_m, north_m) of ``lat``, ``lon`` (deg) about the origin ``lat0``, ``lon0`` (deg)."""
    m, n = radii(lat0)
    dlat = np.radians(np.asarray(lat, dtype=float) - lat0)
    dlon = np.radians(_wrap_deg(np.asarray(lon, dtype=float) - lon0))  # across the antimeridian too
    return n * np.cos(np.radians(lat0)) * dlon, m * dlat


def to_latlon(east_m, north_m, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) in deg of local ``east_m``, ``north_m`` about ``lat0``, ``lon0``: the inverse of ``to_local``."""
    m, n = radii(lat0)
    lat = lat0 + np.degrees(np.asarray(north_m, dtype=float) / m)
    lon = lon0 + np.degrees(np.asarray(east_m, dtype=float) / (n * np.cos(np.radians(lat0))))
    return lat, _wrap_deg(lon)


def path_length_m(lat, lon) -> np.ndarray:
    """Cumulative distance (m) along the polyline ``lat``, ``lon`` (deg), starting at 0. Each
    segment is measured in the local plane of its mid-latitude, so long tracks stay accurate."""
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    if lat.shape != lon.shape or lat.ndim != 1:
        raise ValueError(f"lat and lon must be 1-D arrays of one length, got {lat.shape} and {lon.shape}")
    if lat.size < 2:
        return np.zeros(lat.size)
    mid = 0.5 * (lat[1:] + lat[:-1])
    m, n = radii(mid)
    de = n * np.cos(np.radians(mid)) * np.radians(_wrap_deg(np.diff(lon)))
    dn = m * np.radians(np.diff(lat))
    return np.concatenate([[0.0], np.cumsum(np.hypot(de, dn))])
