"""Hydrographic deliverables of a chart: BAG, Cloud-Optimized GeoTIFF, soundings CSV, GeoJSON.

A chart from :func:`graphslam.backend.chart.grid_chart` (in memory, or the
``<method>_chart.nc`` it was written to) is georeferenced in a projected
CRS with a CF grid mapping; this module writes it in the formats that
hydrographic and GIS software read, all through GDAL (``rasterio``) or the
standard library:

- BAG (Bathymetric Attributed Grid, ONS BAG 1.6, GDAL's BAG driver):
  ``elevation`` = −depth (BAG heights are positive up) and ``uncertainty``
  = the 95 % total vertical uncertainty, with the horizontal and vertical
  CRS and ISO 19115 metadata;
- a Cloud-Optimized GeoTIFF (GDAL's COG driver): depth (positive down),
  TVU and THU at 95 %, sounding count and S-44 order code, one band each;
- the soundings as CSV (latitude, longitude, depth, TVU, THU, ping, beam);
- the contacts as RFC 7946 GeoJSON: a point per contact and its 95 %
  horizontal error ellipse as a polygon.

Empty cells are :data:`NODATA` (BAG's fill value, 1 000 000) in both
rasters. Which CRS the chart is in and how the local frame maps to WGS 84
is :mod:`graphslam.backend.georef`'s; this module only reads it back from
the chart (the ``crs`` variable's ``crs_wkt``).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pyproj
import rasterio
import rasterio.shutil
import xarray as xr
from affine import Affine
from rasterio.io import MemoryFile

from graphslam.backend.chart import GRID_MAPPING

logger = logging.getLogger(__name__)

#: Fill value of empty cells in the BAG and the GeoTIFF (the BAG format's own).
NODATA = 1.0e6

#: GeoTIFF bands: (chart variable, band description, unit).
GEOTIFF_BANDS = (
    ("depth", "depth (m, positive down)", "m"),
    ("tvu_95", "total vertical uncertainty, 95 % (m)", "m"),
    ("thu_95", "total horizontal uncertainty, 95 % (m)", "m"),
    ("n_soundings", "number of soundings", "1"),
    ("s44_order", "IHO S-44 order code (see S44_FLAG_MEANINGS)", "1"),
)

#: Columns of the soundings CSV: (header, chart variable, format).
SOUNDINGS_COLUMNS = (
    ("latitude_deg", "sounding_lat", "{:.9f}"),
    ("longitude_deg", "sounding_lon", "{:.9f}"),
    ("depth_m", "sounding_depth", "{:.4f}"),
    ("tvu_95_m", "sounding_tvu_95", "{:.4f}"),
    ("thu_95_m", "sounding_thu_95", "{:.4f}"),
    ("ping", "sounding_ping", "{:d}"),
    ("beam", "sounding_beam", "{:d}"),
)

# Vertices of each ellipse polygon in the GeoJSON (closing vertex not counted).
_ELLIPSE_VERTICES = 72

WGS84_EPSG = 4326


# ---------------------------------------------------------------------------
# reading the chart back
# ---------------------------------------------------------------------------


def _where(ds: xr.Dataset) -> str:
    return str(ds.encoding.get("source") or ds.attrs.get("title") or "chart")


def read_chart(path) -> xr.Dataset:
    """Open a ``<method>_chart.nc`` (loaded into memory, the file closed).

    Raises
    ------
    ValueError
        When the file does not exist, is not NetCDF-4, or is not a chart of
        :func:`grid_chart` (no ``depth`` (y, x) variable), naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such chart file")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
    except Exception as err:  # h5py raises OSError, h5netcdf and xarray their own types
        raise ValueError(f"{path}: not a NetCDF-4 chart ({type(err).__name__}: {err})") from None
    ds.encoding["source"] = str(path)
    if "depth" not in ds or ds["depth"].dims != ("y", "x"):
        raise ValueError(f"{path}: no variable 'depth' on (y, x): not a chart of grid_chart")
    return ds


def _require(ds: xr.Dataset, names, what: str) -> None:
    for name in names:
        if name not in ds.variables:
            raise ValueError(f"{_where(ds)}: no variable {name!r}, needed for the {what}")


def chart_crs(ds: xr.Dataset) -> pyproj.CRS:
    """The chart's projected CRS, from its CF grid mapping (``crs:crs_wkt``).

    Raises
    ------
    ValueError
        When the chart has no grid mapping (it is in the local frame: its
        log gave no origin) or its WKT does not parse.
    """
    if GRID_MAPPING not in ds.variables:
        raise ValueError(
            f"{_where(ds)}: no grid mapping variable {GRID_MAPPING!r}: the chart is in the "
            f"mission's local frame (its log gives no origin) and cannot be georeferenced"
        )
    attrs = ds[GRID_MAPPING].attrs
    try:
        return pyproj.CRS.from_cf(dict(attrs))
    except pyproj.exceptions.CRSError as err:
        raise ValueError(
            f"{_where(ds)}: variable {GRID_MAPPING!r} crs_wkt = "
            f"{str(attrs.get('crs_wkt', ''))[:60]!r}... is not a CRS ({err})"
        ) from None


def chart_vertical_crs(ds: xr.Dataset) -> pyproj.CRS:
    """The vertical CRS of the chart's depths (``crs:vertical_crs_wkt``; EPSG:5831 if absent)."""
    wkt = ds[GRID_MAPPING].attrs.get("vertical_crs_wkt") if GRID_MAPPING in ds else None
    if not wkt:
        return pyproj.CRS.from_epsg(5831)
    try:
        return pyproj.CRS.from_wkt(str(wkt))
    except pyproj.exceptions.CRSError as err:
        raise ValueError(f"{_where(ds)}: crs:vertical_crs_wkt is not a CRS ({err})") from None


def chart_transform(ds: xr.Dataset) -> Affine:
    """GDAL geotransform of the chart, north up: upper-left cell corner, square cells.

    Raises
    ------
    ValueError
        When the cell centres are not evenly spaced by one cell size in x
        and y.
    """
    x = np.asarray(ds["x"].values, dtype=float)
    y = np.asarray(ds["y"].values, dtype=float)
    cell = float(ds.attrs.get("cell_size_m", math.nan))
    for name, c in (("x", x), ("y", y)):
        steps = np.diff(c)
        if steps.size and not math.isfinite(cell):
            cell = float(steps[0])
        if not (math.isfinite(cell) and cell > 0.0):
            raise ValueError(f"{_where(ds)}: attribute cell_size_m = {cell} is not a cell size")
        if steps.size and not np.allclose(steps, cell, rtol=0.0, atol=1e-6 * cell):
            raise ValueError(
                f"{_where(ds)}: coordinate {name!r} is not evenly spaced by cell_size_m = "
                f"{cell:g} m (steps {steps.min():g} to {steps.max():g} m)"
            )
    return Affine(cell, 0.0, x[0] - 0.5 * cell, 0.0, -cell, y[-1] + 0.5 * cell)


def is_georeferenced(ds: xr.Dataset) -> bool:
    """Whether the chart carries a grid mapping (a projected CRS) rather than the local frame."""
    return GRID_MAPPING in ds.variables


def cell_corners_geographic(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """(latitude, longitude) of the cell corners (WGS 84, degrees), each shape (ny + 1, nx + 1).

    The cells are squares in the chart's CRS; their corners in latitude
    and longitude make the quadrilaterals to draw them on a geographic map.
    Rows run south to north and columns west to east, as the chart's ``y``
    and ``x``: corner [j, i] is the south-west corner of cell [j, i].
    """
    t = chart_transform(ds)
    ny, nx = ds["depth"].shape
    cols, rows = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    x = t.c + cols * t.a
    y = (t.f + ny * t.e) - rows * t.e  # south edge, then northwards
    to_wgs84 = pyproj.Transformer.from_crs(chart_crs(ds), WGS84_EPSG, always_xy=True)
    lon, lat = to_wgs84.transform(x, y)
    return np.asarray(lat), np.asarray(lon)


def contact_ellipses(ds: xr.Dataset, *, n_vertices: int = 72) -> np.ndarray:
    """The contacts' 95 % horizontal error ellipses as closed rings (lon, lat), degrees.

    Each ellipse is drawn in the chart's CRS (semi-axes and azimuth of the
    ``contact_ellipse_*`` variables) and its vertices mapped to WGS 84; the
    ring turns counter-clockwise (RFC 7946) and repeats its first vertex.

    Returns
    -------
    ndarray, shape (J, n_vertices + 1, 2)
        NaN for a contact whose covariance is unknown.
    """
    _require(
        ds,
        [
            "contact_x",
            "contact_y",
            "contact_ellipse_major_95",
            "contact_ellipse_minor_95",
            "contact_ellipse_azimuth",
        ],
        "contact ellipses",
    )
    x = np.asarray(ds["contact_x"].values, dtype=float)[:, None]
    y = np.asarray(ds["contact_y"].values, dtype=float)[:, None]
    major = np.asarray(ds["contact_ellipse_major_95"].values, dtype=float)[:, None]
    minor = np.asarray(ds["contact_ellipse_minor_95"].values, dtype=float)[:, None]
    az = np.radians(np.asarray(ds["contact_ellipse_azimuth"].values, dtype=float))[:, None]
    t = np.linspace(0.0, 2.0 * math.pi, n_vertices, endpoint=False)[None, :]
    t = np.concatenate([t, t[:, :1]], axis=1)
    # Major axis u = (sin az, cos az) in (x, y); minor v = (-cos az, sin az): u × v = +1,
    # so increasing t runs counter-clockwise.
    px = x + major * np.cos(t) * np.sin(az) - minor * np.sin(t) * np.cos(az)
    py = y + major * np.cos(t) * np.cos(az) + minor * np.sin(t) * np.sin(az)
    to_wgs84 = pyproj.Transformer.from_crs(chart_crs(ds), WGS84_EPSG, always_xy=True)
    lon, lat = to_wgs84.transform(px, py)
    rings = np.stack([np.asarray(lon), np.asarray(lat)], axis=-1)
    rings[~np.isfinite(rings).all(axis=(1, 2))] = np.nan
    return rings


def _north_up(ds: xr.Dataset, name: str) -> np.ndarray:
    """A cell variable as float32, first row northernmost, NaN and empty cells as NODATA."""
    values = np.asarray(ds[name].values, dtype=float)[::-1]
    empty = np.asarray(ds["n_soundings"].values)[::-1] == 0 if "n_soundings" in ds else False
    out = np.where(np.isfinite(values) & ~empty, values, NODATA).astype(np.float32)
    return out


# ---------------------------------------------------------------------------
# rasters
# ---------------------------------------------------------------------------


def _profile(ds: xr.Dataset, count: int) -> dict:
    ny, nx = ds["depth"].shape
    return {
        "driver": "GTiff",
        "width": nx,
        "height": ny,
        "count": count,
        "dtype": "float32",
        "crs": rasterio.crs.CRS.from_wkt(chart_crs(ds).to_wkt()),
        "transform": chart_transform(ds),
        "nodata": NODATA,
    }


def write_geotiff(ds: xr.Dataset, path) -> Path:
    """Write the chart as a Cloud-Optimized GeoTIFF (GDAL COG driver, DEFLATE).

    Bands (float32, :data:`NODATA` in empty cells): :data:`GEOTIFF_BANDS`.
    The CRS is the chart's projected one; the vertical reference of the
    depths is in the dataset tags ``VERTICAL_CRS`` (name) and
    ``VERTICAL_CRS_WKT``, the S-44 codes in ``S44_FLAG_MEANINGS``.
    Overviews use nearest-neighbour resampling (no invented depths).

    Returns
    -------
    pathlib.Path
    """
    _require(ds, [name for name, _, _ in GEOTIFF_BANDS], "GeoTIFF")
    path = Path(path)
    vertical = chart_vertical_crs(ds)
    order = ds["s44_order"].attrs
    tags = {
        "TIFFTAG_IMAGEDESCRIPTION": str(ds.attrs.get("title", "bathymetric chart")),
        "TIFFTAG_SOFTWARE": "graphslam",
        "TIFFTAG_DATETIME": datetime.now(UTC).strftime("%Y:%m:%d %H:%M:%S"),
        "VERTICAL_CRS": vertical.name,
        "VERTICAL_CRS_WKT": vertical.to_wkt(),
        "DEPTH_POSITIVE": "down",
        "S44_FLAG_VALUES": " ".join(str(int(v)) for v in np.ravel(order.get("flag_values", []))),
        "S44_FLAG_MEANINGS": str(order.get("flag_meanings", "")),
        "HISTORY": str(ds.attrs.get("history", "")),
    }
    with MemoryFile() as mem:
        with mem.open(**_profile(ds, len(GEOTIFF_BANDS))) as dst:
            for band, (name, description, unit) in enumerate(GEOTIFF_BANDS, start=1):
                dst.write(_north_up(ds, name), band)
                dst.set_band_description(band, description)
                dst.set_band_unit(band, unit)
            dst.update_tags(**tags)
        with mem.open() as src:
            rasterio.shutil.copy(
                src,
                path,
                driver="COG",
                COMPRESS="DEFLATE",
                PREDICTOR="YES",
                RESAMPLING="NEAREST",
                BLOCKSIZE=256,
            )
    logger.info("GeoTIFF (COG) written to %s", path)
    return path


def _height_crs(vertical: pyproj.CRS) -> pyproj.CRS:
    """The gravity-related height CRS (axis up) on the datum of a depth CRS (axis down)."""
    axis = vertical.axis_info[0] if vertical.axis_info else None
    if axis is None or axis.direction != "down":
        return vertical
    if vertical.to_epsg() == 5831:
        return pyproj.CRS.from_epsg(5829)  # Instantaneous Water Level height
    name = vertical.name.replace(" depth", " height")
    return pyproj.crs.VerticalCRS(
        name=name if name != vertical.name else f"{vertical.name} (height)",
        datum=vertical.datum,
        vertical_cs=pyproj.crs.coordinate_system.VerticalCS(
            axis=pyproj.crs.enums.VerticalCSAxis.GRAVITY_HEIGHT
        ),
    )


def write_bag(ds: xr.Dataset, path, *, organisation: str = "graphslam") -> Path:
    """Write the chart as a BAG 1.6 file through GDAL's BAG driver.

    Layers: ``elevation`` = −depth (m, positive up from the vertical
    datum, as BAG requires) and ``uncertainty`` = the cell's TVU at 95 %
    (m; ``verticalUncertaintyType`` "productUncert"), :data:`NODATA` in
    empty cells. Metadata: the horizontal CRS (from the chart), the
    vertical datum as the height CRS of the chart's depth datum (e.g.
    EPSG:5829 "Instantaneous Water Level height" for the default sea
    surface), an abstract stating the layers' meaning and the processing
    history.

    Returns
    -------
    pathlib.Path
    """
    _require(ds, ["depth", "tvu_95", "n_soundings"], "BAG")
    path = Path(path)
    depth = _north_up(ds, "depth")
    elevation = np.where(depth == NODATA, NODATA, -depth).astype(np.float32)
    uncertainty = _north_up(ds, "tvu_95")
    vertical = chart_vertical_crs(ds)
    height = _height_crs(vertical)
    n = int(np.asarray(ds["n_soundings"].values).sum())
    abstract = (
        f"{ds.attrs.get('title', 'Bathymetric chart')}: {n} soundings in "
        f"{float(ds.attrs.get('cell_size_m', math.nan)):g} m cells. Elevation = -depth below "
        f"{vertical.name} (positive up); uncertainty = total vertical uncertainty at 95 % "
        f"confidence (1.96 sigma, IHO S-44 6th ed.), propagated from the sonar position, "
        f"measurement and sound speed uncertainties plus the within-cell spread."
    )
    options = {
        "VAR_ABSTRACT": abstract,
        "VAR_INDIVIDUAL_NAME": organisation,
        "VAR_ORGANISATION_NAME": organisation,
        "VAR_POSITION_NAME": "automated processing",
        "VAR_DATE": datetime.now(UTC).strftime("%Y-%m-%d"),
        "VAR_VERT_WKT": height.to_wkt("WKT1_GDAL"),
        "VAR_VERTICAL_UNCERT_CODE": "productUncert",
        "VAR_PROCESS_STEP_DESCRIPTION": str(ds.attrs.get("history", "graphslam grid_chart")),
        "VAR_RESTRICTION_CODE": "otherRestrictions",
        "VAR_RESTRICTION_OTHER_CONSTRAINTS": "unknown",
        "VAR_CLASSIFICATION": "unclassified",
    }
    # Create(), not CreateCopy(): rasterio upper-cases the values of CreateCopy's
    # options, which would shout the abstract and break the BAG code list values.
    with rasterio.open(path, "w", **{**_profile(ds, 2), "driver": "BAG"}, **options) as dst:
        dst.write(elevation, 1)
        dst.write(uncertainty, 2)
    logger.info("BAG written to %s", path)
    return path


# ---------------------------------------------------------------------------
# points
# ---------------------------------------------------------------------------


def write_soundings_csv(ds: xr.Dataset, path) -> Path:
    """Write the chart's soundings as CSV, one row per sounding: :data:`SOUNDINGS_COLUMNS`.

    Latitude and longitude in degrees (WGS 84, 1e-9° ≈ 0.1 mm), depth (m,
    positive down, the chart's vertical datum), TVU and THU at 95 % (m),
    the ping index and the beam (the cell's position among its ping's fan
    cells).

    Raises
    ------
    ValueError
        When the chart holds no sounding table (``grid_chart(...,
        with_soundings=False)``) or no latitudes (not georeferenced).
    """
    _require(ds, [var for _, var, _ in SOUNDINGS_COLUMNS], "soundings CSV")
    path = Path(path)
    columns = [(head, np.asarray(ds[var].values), fmt) for head, var, fmt in SOUNDINGS_COLUMNS]
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow([head for head, _, _ in columns])
        for i in range(ds.sizes.get("sounding", 0)):
            writer.writerow(
                [fmt.format(int(v[i]) if "d" in fmt else float(v[i])) for _, v, fmt in columns]
            )
    logger.info("soundings CSV written to %s", path)
    return path


def _number(value) -> float | None:
    v = float(value)
    return v if math.isfinite(v) else None


def write_contacts_geojson(ds: xr.Dataset, path) -> Path:
    """Write the chart's contacts as an RFC 7946 GeoJSON FeatureCollection (WGS 84 lon, lat).

    Per contact a ``Point`` feature (``kind`` "contact": id, depth, TVU 95 %,
    the ellipse's semi-axes and azimuth, the CRS position) and, when its
    covariance is known, a ``Polygon`` feature (``kind``
    "uncertainty_ellipse_95") tracing its 95 % horizontal error ellipse,
    drawn in the chart's CRS and mapped to WGS 84.

    Raises
    ------
    ValueError
        When the chart holds no contact table or is not georeferenced.
    """
    names = (
        "contact_id",
        "contact_x",
        "contact_y",
        "contact_lat",
        "contact_lon",
        "contact_depth",
        "contact_tvu_95",
        "contact_ellipse_major_95",
        "contact_ellipse_minor_95",
        "contact_ellipse_azimuth",
    )
    _require(ds, names, "contacts GeoJSON")
    crs = chart_crs(ds)
    rings = contact_ellipses(ds, n_vertices=_ELLIPSE_VERTICES)
    col = {name: np.asarray(ds[name].values) for name in names}
    features = []
    for j in range(col["contact_id"].size):
        cid = int(col["contact_id"][j])
        major = float(col["contact_ellipse_major_95"][j])
        minor = float(col["contact_ellipse_minor_95"][j])
        azimuth = float(col["contact_ellipse_azimuth"][j])
        props = {
            "kind": "contact",
            "contact_id": cid,
            "depth_m": _number(col["contact_depth"][j]),
            "tvu_95_m": _number(col["contact_tvu_95"][j]),
            "ellipse_semi_major_95_m": _number(major),
            "ellipse_semi_minor_95_m": _number(minor),
            "ellipse_azimuth_deg": _number(azimuth),
            "ellipse_azimuth_reference": f"clockwise from grid north of {crs.name}",
            "easting_m": _number(col["contact_x"][j]),
            "northing_m": _number(col["contact_y"][j]),
        }
        lon, lat = float(col["contact_lon"][j]), float(col["contact_lat"][j])
        features.append(
            {
                "type": "Feature",
                "id": f"contact-{cid}",
                "geometry": {"type": "Point", "coordinates": [round(lon, 9), round(lat, 9)]},
                "properties": props,
            }
        )
        if np.isfinite(rings[j]).all():
            ring = [[round(float(a), 9), round(float(b), 9)] for a, b in rings[j]]
            features.append(
                {
                    "type": "Feature",
                    "id": f"contact-{cid}-ellipse",
                    "geometry": {"type": "Polygon", "coordinates": [ring]},
                    "properties": {"kind": "uncertainty_ellipse_95", "contact_id": cid},
                }
            )
    doc = {
        "type": "FeatureCollection",
        "name": f"contacts ({ds.attrs.get('method', 'chart')})",
        "features": features,
    }
    path = Path(path)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    logger.info("contacts GeoJSON written to %s", path)
    return path


def export_chart(
    chart,
    *,
    bag=None,
    geotiff=None,
    soundings=None,
    contacts=None,
) -> dict[str, Path]:
    """Write any of the deliverables of a chart (a Dataset or the path of its NetCDF).

    Parameters
    ----------
    chart : xarray.Dataset or path
    bag, geotiff, soundings, contacts : path, optional
        Where to write the BAG, the COG, the soundings CSV and the contacts
        GeoJSON; None skips that one.

    Returns
    -------
    dict
        ``{"bag": path, "geotiff": path, "soundings": path, "contacts": path}``
        for those written.
    """
    ds = chart if isinstance(chart, xr.Dataset) else read_chart(chart)
    chart_crs(ds)  # every deliverable needs the georeference: fail before writing any
    writers = {
        "bag": (bag, write_bag),
        "geotiff": (geotiff, write_geotiff),
        "soundings": (soundings, write_soundings_csv),
        "contacts": (contacts, write_contacts_geojson),
    }
    return {key: write(ds, path) for key, (path, write) in writers.items() if path is not None}
