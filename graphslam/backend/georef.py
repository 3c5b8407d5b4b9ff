"""Where the mission's local frame lies on the Earth: local metres <-> WGS 84 <-> a projected CRS.

The mission log's local level frame (x east, y north, m) is tied to the
Earth by its origin (``meta["origin_latitude_deg"]``,
``meta["origin_longitude_deg"]``, WGS 84) and one mapping, the contract
stated in ``docs/mission_log.md`` ("Frames") and used by the simulated
worlds: an equirectangular projection on a sphere of radius
:data:`EARTH_RADIUS_M` (the IUGG mean radius) whose scale is true along the
origin's parallel and meridian,

    latitude  = φ0 + north / (R π/180),
    longitude = λ0 + east / (R π/180 · cos φ0),

the PROJ ``+proj=eqc +lat_ts=φ0 +lat_0=φ0 +lon_0=λ0 +R=R`` with its
latitudes and longitudes read as WGS 84 ones (:attr:`LocalFrame.proj_string`).
The mapping itself is :mod:`graphslam.missionlog.geodesy`'s, the one copy
the log converters use too. This module ties it to a log's origin
(:class:`LocalFrame`), picks and checks the
projected CRS a chart is delivered in (:func:`utm_crs`, :func:`resolve_crs`;
the UTM zone of the origin by default), its vertical reference
(:func:`vertical_crs`; the instantaneous sea surface, EPSG:5831, unless the
log names another) and carries positions and covariances from the local
frame into it (:class:`Georeference`, through ``pyproj``). Gridding and
writing the chart are :mod:`graphslam.backend.chart`'s and
:mod:`graphslam.backend.export`'s business.

Examples
--------
>>> frame = LocalFrame(origin_latitude_deg=32.8, origin_longitude_deg=-78.9)
>>> lat, lon = frame.geographic(0.0, 111195.080234)
>>> round(float(lat), 6), round(float(lon), 6)
(33.8, -78.9)
>>> utm_crs(32.8, -78.9).to_epsg()
32617
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pyproj

from graphslam.missionlog import geodesy
from graphslam.missionlog.geodesy import EARTH_RADIUS_M

logger = logging.getLogger(__name__)


#: The geographic CRS of the log's origin and of every latitude/longitude written.
WGS84 = pyproj.CRS.from_epsg(4326)

#: Default vertical reference: depth below the instantaneous sea surface, the
#: datum of a pressure-depth sonar's soundings without tide reduction.
SEA_SURFACE_DEPTH_EPSG = 5831

#: Key of ``MissionLog.meta`` that may name another vertical CRS (anything
#: :meth:`pyproj.CRS.from_user_input` reads, e.g. "EPSG:5866" for MLLW depth).
VERTICAL_CRS_KEY = "vertical_crs"

# Step (m) of the central differences that give the local -> projected
# Jacobian: the mapping is smooth on the scale of the Earth, so the O(h²)
# truncation error at 1 m is ~1e-14 relative, and the rounding error of
# coordinates of ~1e6 m over 2 m is ~1e-10.
_JACOBIAN_STEP_M = 1.0


@dataclass(frozen=True, kw_only=True)
class LocalFrame:
    """The mission's local level frame: origin and the equirectangular mapping.

    Attributes
    ----------
    origin_latitude_deg, origin_longitude_deg : float
        Origin (degrees north, east; WGS 84). Latitude in (-90, 90),
        longitude in [-180, 180].
    source : str
        Where the origin came from, for error messages.
    """

    origin_latitude_deg: float
    origin_longitude_deg: float
    source: str = "local frame"

    def __post_init__(self) -> None:
        lat, lon = float(self.origin_latitude_deg), float(self.origin_longitude_deg)
        if not (math.isfinite(lat) and -90.0 < lat < 90.0):
            raise ValueError(
                f"{self.source}: origin_latitude_deg = {self.origin_latitude_deg!r} must be a "
                f"finite latitude strictly between -90 and 90 degrees"
            )
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ValueError(
                f"{self.source}: origin_longitude_deg = {self.origin_longitude_deg!r} must be a "
                f"finite longitude in [-180, 180] degrees"
            )
        object.__setattr__(self, "origin_latitude_deg", lat)
        object.__setattr__(self, "origin_longitude_deg", lon)

    @classmethod
    def from_meta(cls, meta: Mapping, *, source: str = "mission log") -> LocalFrame:
        """The frame of a log's ``meta`` (``origin_latitude_deg``, ``origin_longitude_deg``).

        Raises
        ------
        ValueError
            Naming ``source`` and the key when one is missing or not a number.
        """
        values = {}
        for key in ("origin_latitude_deg", "origin_longitude_deg"):
            if key not in meta:
                raise ValueError(
                    f"{source}: meta has no {key!r}: the chart cannot be georeferenced"
                )
            try:
                values[key] = float(meta[key])
            except (TypeError, ValueError):
                raise ValueError(
                    f"{source}: meta[{key!r}] = {meta[key]!r} is not a number"
                ) from None
        return cls(**values, source=source)

    @property
    def metres_per_degree_latitude(self) -> float:
        """Length of 1° along a meridian in the mapping (m)."""
        return EARTH_RADIUS_M * math.pi / 180.0

    @property
    def metres_per_degree_longitude(self) -> float:
        """Length of 1° along the origin's parallel in the mapping (m)."""
        return self.metres_per_degree_latitude * math.cos(math.radians(self.origin_latitude_deg))

    @property
    def proj_string(self) -> str:
        """The mapping as a PROJ string (its lat/lon taken as WGS 84's)."""
        return geodesy.proj_string(**self._origin)

    @property
    def _origin(self) -> dict:
        return {
            "origin_latitude_deg": self.origin_latitude_deg,
            "origin_longitude_deg": self.origin_longitude_deg,
        }

    def geographic(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) in degrees (WGS 84) of local positions (m)."""
        return geodesy.geodetic_from_local(east_m, north_m, **self._origin)

    def local(self, latitude_deg, longitude_deg) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) in m of geographic positions (degrees, WGS 84)."""
        return geodesy.local_from_geodetic(latitude_deg, longitude_deg, **self._origin)


def utm_crs(latitude_deg: float, longitude_deg: float) -> pyproj.CRS:
    """The WGS 84 / UTM CRS (EPSG 326zz north, 327zz south) of the zone holding a point.

    Zones are 6° wide from 180° W, with the two standard exceptions (zone
    32V widened over south-west Norway, zones 31X-37X over Svalbard).

    >>> utm_crs(-33.9, 18.4).to_epsg(), utm_crs(60.0, 5.0).to_epsg()
    (32734, 32632)
    """
    lat, lon = float(latitude_deg), float(longitude_deg)
    if not (math.isfinite(lat) and -80.0 <= lat <= 84.0):
        raise ValueError(
            f"utm_crs: latitude {latitude_deg!r} is outside UTM's 80 S to 84 N; "
            f"name a projected CRS instead (e.g. a polar stereographic one)"
        )
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"utm_crs: longitude {longitude_deg!r} is not in [-180, 180]")
    zone = min(int((lon + 180.0) // 6.0) + 1, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    elif lat >= 72.0 and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return pyproj.CRS.from_epsg((32600 if lat >= 0.0 else 32700) + zone)


def resolve_crs(spec, frame: LocalFrame) -> pyproj.CRS:
    """The projected CRS a chart is delivered in.

    Parameters
    ----------
    spec : "utm", pyproj.CRS, int or str
        "utm": the UTM zone of the frame's origin; otherwise anything
        :meth:`pyproj.CRS.from_user_input` reads ("EPSG:32618", 32618, a
        WKT or PROJ string). It must be a projected CRS in metres.
    frame : LocalFrame

    Raises
    ------
    ValueError
        For a CRS pyproj cannot read, one that is not projected, or one
        whose axes are not in metres.
    """
    if isinstance(spec, str) and spec.strip().lower() == "utm":
        return utm_crs(frame.origin_latitude_deg, frame.origin_longitude_deg)
    try:
        crs = pyproj.CRS.from_user_input(spec)
    except pyproj.exceptions.CRSError as err:
        raise ValueError(f"chart CRS {spec!r} is not a CRS pyproj can read ({err})") from None
    if crs.is_compound:
        crs = crs.sub_crs_list[0]
    if not crs.is_projected:
        raise ValueError(
            f"chart CRS {spec!r} ({crs.name}) is not a projected CRS: a chart grid needs "
            f"metres on the ground"
        )
    units = {a.unit_name for a in crs.axis_info}
    if units != {"metre"}:
        raise ValueError(f"chart CRS {spec!r} ({crs.name}) has axes in {sorted(units)}, not metres")
    return crs


def vertical_crs(meta: Mapping | None = None, *, source: str = "mission log") -> pyproj.CRS:
    """The vertical CRS of a log's depths: ``meta["vertical_crs"]`` or EPSG:5831.

    EPSG:5831 is "Instantaneous Water Level depth": depth positive down
    below the sea surface at the time of each sounding, which is what a
    sonar whose depth comes from a pressure sensor measures before any
    tide reduction.

    Raises
    ------
    ValueError
        When ``meta["vertical_crs"]`` is not a vertical CRS pyproj can read.
    """
    meta = meta or {}
    if VERTICAL_CRS_KEY not in meta:
        return pyproj.CRS.from_epsg(SEA_SURFACE_DEPTH_EPSG)
    value = meta[VERTICAL_CRS_KEY]
    try:
        crs = pyproj.CRS.from_user_input(value)
    except pyproj.exceptions.CRSError as err:
        raise ValueError(
            f"{source}: meta[{VERTICAL_CRS_KEY!r}] = {value!r} is not a CRS pyproj can read ({err})"
        ) from None
    if not crs.is_vertical:
        raise ValueError(
            f"{source}: meta[{VERTICAL_CRS_KEY!r}] = {value!r} ({crs.name}) is not a vertical CRS"
        )
    return crs


@dataclass(frozen=True, kw_only=True, eq=False)
class Georeference:
    """The local frame carried into a projected CRS.

    Attributes
    ----------
    frame : LocalFrame
    crs : pyproj.CRS
        Projected, in metres (:func:`resolve_crs`).
    vertical : pyproj.CRS
        Vertical CRS of the depths (:func:`vertical_crs`).
    """

    frame: LocalFrame
    crs: pyproj.CRS
    vertical: pyproj.CRS = field(default_factory=lambda: pyproj.CRS.from_epsg(5831))
    _forward: pyproj.Transformer = field(init=False, repr=False)

    def __post_init__(self) -> None:
        fwd = pyproj.Transformer.from_crs(WGS84, self.crs, always_xy=True)
        object.__setattr__(self, "_forward", fwd)

    @classmethod
    def of(cls, meta: Mapping, crs="utm", *, source: str = "mission log") -> Georeference:
        """From a log's ``meta`` and a CRS spec (:func:`resolve_crs`)."""
        frame = LocalFrame.from_meta(meta, source=source)
        return cls(
            frame=frame, crs=resolve_crs(crs, frame), vertical=vertical_crs(meta, source=source)
        )

    def __getstate__(self) -> dict:
        return {"frame": self.frame, "crs": self.crs.to_wkt(), "vertical": self.vertical.to_wkt()}

    def __setstate__(self, state: dict) -> None:
        object.__setattr__(self, "frame", state["frame"])
        object.__setattr__(self, "crs", pyproj.CRS.from_wkt(state["crs"]))
        object.__setattr__(self, "vertical", pyproj.CRS.from_wkt(state["vertical"]))
        self.__post_init__()

    @property
    def compound_crs(self) -> pyproj.CRS:
        """The projected and the vertical CRS together."""
        return pyproj.crs.CompoundCRS(
            name=f"{self.crs.name} + {self.vertical.name}", components=[self.crs, self.vertical]
        )

    def projected(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) in the CRS (m) of local positions (m); NaN stays NaN."""
        lat, lon = self.frame.geographic(east_m, north_m)
        x, y = self._forward.transform(lon, lat)
        return np.asarray(x, dtype=float), np.asarray(y, dtype=float)

    def geographic_of_projected(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) in degrees (WGS 84) of CRS positions (m)."""
        lon, lat = self._forward.transform(
            np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float), direction="INVERSE"
        )
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)

    def local_of_projected(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) in the local frame (m) of CRS positions (m)."""
        lat, lon = self.geographic_of_projected(x_m, y_m)
        return self.frame.local(lat, lon)

    def jacobian(self, east_m, north_m) -> np.ndarray:
        """∂(x, y)/∂(east, north) at local positions, shape (n, 2, 2), by central differences."""
        e = np.atleast_1d(np.asarray(east_m, dtype=float))
        n = np.atleast_1d(np.asarray(north_m, dtype=float))
        h = _JACOBIAN_STEP_M
        xs, ys = self.projected(
            np.concatenate([e + h, e - h, e, e]), np.concatenate([n, n, n + h, n - h])
        )
        xs, ys = xs.reshape(4, -1), ys.reshape(4, -1)
        jac = np.empty((e.size, 2, 2))
        jac[:, 0, 0] = (xs[0] - xs[1]) / (2.0 * h)
        jac[:, 1, 0] = (ys[0] - ys[1]) / (2.0 * h)
        jac[:, 0, 1] = (xs[2] - xs[3]) / (2.0 * h)
        jac[:, 1, 1] = (ys[2] - ys[3]) / (2.0 * h)
        return jac

    def covariance(self, east_m, north_m, cov_m2) -> np.ndarray:
        """Local (east, north[, depth]) covariances carried into the CRS: J C Jᵀ.

        Parameters
        ----------
        east_m, north_m : array_like, shape (n,)
            Where (local frame, m).
        cov_m2 : array_like, shape (n, 2, 2) or (n, 3, 3)
            Covariances whose first two axes are (east, north); a third
            (depth) axis is kept as it is.

        Returns
        -------
        ndarray, the shape of ``cov_m2``
        """
        cov = np.asarray(cov_m2, dtype=float)
        if cov.ndim != 3 or cov.shape[1] != cov.shape[2] or cov.shape[1] not in (2, 3):
            raise ValueError(f"cov_m2 has shape {cov.shape}, expected (n, 2, 2) or (n, 3, 3)")
        jac = np.zeros((cov.shape[0], cov.shape[1], cov.shape[1]))
        jac[:, :2, :2] = self.jacobian(east_m, north_m)
        if cov.shape[1] == 3:
            jac[:, 2, 2] = 1.0
        return jac @ cov @ np.swapaxes(jac, 1, 2)
