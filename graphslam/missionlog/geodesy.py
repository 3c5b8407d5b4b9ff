"""The mission log's local frame on the Earth: local metres <-> WGS 84 latitude and longitude.

A log's local level frame (x east, y north, m) is tied to the Earth by its
origin, the root attributes ``origin_latitude_deg`` and
``origin_longitude_deg`` (WGS 84), and by one mapping, the one the simulated
worlds use (``scenarios/blake_plateau.py``, ``scenarios/transit.py``): an
equirectangular projection on a sphere of radius :data:`EARTH_RADIUS_M` (the
IUGG mean radius) whose scale is true along the origin's parallel and
meridian,

    east  = R · (λ − λ0) · cos φ0,    north = R · (φ − φ0)    (angles in radians),

which is PROJ's ``+proj=eqc +lat_ts=φ0 +lat_0=φ0 +lon_0=λ0 +R=R``
(:func:`proj_string`, for ``pyproj``), with the latitudes and longitudes
taken as WGS 84 ones (no datum shift). The two functions below compute it
in closed form, in the simulator's own arithmetic (degrees times metres per
degree): a position survives the trip through latitude and longitude to
1e-9 m over ±20 km (the spacing of float64 degrees there is 7e-15°, 0.8 nm),
and ``pyproj`` with :func:`proj_string` agrees within 2e-9 m
(``tests/test_import.py``). Over a mission's few kilometres the scale error of
the sphere and of the fixed parallel is below 0.1 %; a chart that must be
exact in a projected CRS carries positions through latitude and longitude
with these two functions. The converters (:mod:`graphslam.missionlog.bundle`,
:mod:`graphslam.missionlog.rosbag`) use them for GNSS fixes and cast
positions; choosing a projected CRS for delivery is left to the chart code.

Examples
--------
>>> east, north = local_from_geodetic(33.8, -78.9, origin_latitude_deg=32.8,
...                                   origin_longitude_deg=-78.9)
>>> round(float(east), 6), round(float(north), 2)
(0.0, 111195.08)
>>> lat, lon = geodetic_from_local(east, north, origin_latitude_deg=32.8,
...                                origin_longitude_deg=-78.9)
>>> round(float(lat), 9), round(float(lon), 9)
(33.8, -78.9)
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["EARTH_RADIUS_M", "geodetic_from_local", "local_from_geodetic", "proj_string"]

#: Sphere radius (m) of the local frame's mapping: the IUGG mean Earth radius,
#: the number the simulated worlds use.
EARTH_RADIUS_M = 6_371_008.8


def _checked_origin(origin_latitude_deg, origin_longitude_deg) -> tuple[float, float]:
    lat, lon = float(origin_latitude_deg), float(origin_longitude_deg)
    if not (math.isfinite(lat) and -90.0 < lat < 90.0):
        raise ValueError(
            f"origin_latitude_deg = {origin_latitude_deg!r} is not a latitude strictly "
            "between -90 and 90 degrees"
        )
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(
            f"origin_longitude_deg = {origin_longitude_deg!r} is not a longitude in "
            "[-180, 180] degrees"
        )
    return lat, lon


def proj_string(*, origin_latitude_deg: float, origin_longitude_deg: float) -> str:
    """The PROJ definition of the local frame with this origin (x east, y north, m)."""
    lat, lon = _checked_origin(origin_latitude_deg, origin_longitude_deg)
    return (
        f"+proj=eqc +lat_ts={lat!r} +lat_0={lat!r} +lon_0={lon!r} "
        f"+R={EARTH_RADIUS_M!r} +units=m +no_defs"
    )


def _metres_per_degree(lat0: float) -> tuple[float, float]:
    """(east, north) metres per degree of longitude and latitude at the origin."""
    north = EARTH_RADIUS_M * math.radians(1.0)
    return north * math.cos(math.radians(lat0)), north


def local_from_geodetic(
    latitude_deg, longitude_deg, *, origin_latitude_deg: float, origin_longitude_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """(east, north) in m of WGS 84 positions (degrees north, east) in the local frame.

    Longitude differences are taken as they come (no wrapping at 180°),
    exactly as the simulated worlds compute them.

    Raises
    ------
    ValueError
        On an origin off the Earth, or a latitude outside [-90, 90] degrees.
    """
    lat0, lon0 = _checked_origin(origin_latitude_deg, origin_longitude_deg)
    lat = np.asarray(latitude_deg, dtype=float)
    lon = np.asarray(longitude_deg, dtype=float)
    bad = np.flatnonzero(~(np.abs(lat) <= 90.0) | ~np.isfinite(lon))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"position {float(lat.ravel()[i])!r}, {float(lon.ravel()[i])!r} deg is not a "
            "latitude in [-90, 90] and a finite longitude"
        )
    kx, ky = _metres_per_degree(lat0)
    return (lon - lon0) * kx, (lat - lat0) * ky


def geodetic_from_local(
    east_m, north_m, *, origin_latitude_deg: float, origin_longitude_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """(latitude, longitude) in degrees (WGS 84) of local-frame positions (m)."""
    lat0, lon0 = _checked_origin(origin_latitude_deg, origin_longitude_deg)
    kx, ky = _metres_per_degree(lat0)
    return (
        lat0 + np.asarray(north_m, dtype=float) / ky,
        lon0 + np.asarray(east_m, dtype=float) / kx,
    )
