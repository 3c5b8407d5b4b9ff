"""Chart deliverables reopened by GDAL, xarray + cf_xarray and pyproj: CRS, georeference, values.

The known grid: single soundings placed (through an independent pyproj
chain) on the centres of 25 m UTM zone 17N cells next to the log's origin
(32.8 N, 78.9 W), one cell left empty, so every cell's depth, TVU and
position are known in advance and each deliverable can be checked against
them to the centimetre.
"""

import csv
import json
import math

import cf_xarray  # noqa: F401  (registers the .cf accessor)
import numpy as np
import pyproj
import pytest
import rasterio
import xarray as xr
from numpy.testing import assert_allclose, assert_array_equal

from graphslam.backend import chart, export
from graphslam.cli import main

LAT0, LON0 = 32.8, -78.9
CELL_M = 25.0
NX, NY = 4, 3
EMPTY = (1, 1)  # (i, j) of the cell without a sounding
R = 6_371_008.8  # the local frame's sphere (docs/mission_log.md, Frames)
TO_UTM = pyproj.Transformer.from_crs(4326, 32617, always_xy=True)


def _local_of_latlon(lat, lon):
    """The mission log's frame contract, written out independently of the library."""
    k = R * math.pi / 180.0
    return (lon - LON0) * k * math.cos(math.radians(LAT0)), (lat - LAT0) * k


def _latlon_of_local(east, north):
    k = R * math.pi / 180.0
    return LAT0 + north / k, LON0 + east / (k * math.cos(math.radians(LAT0)))


# UTM of the origin and the corner of the cell that holds it.
E0, N0 = TO_UTM.transform(LON0, LAT0)
X0, Y0 = math.floor(E0 / CELL_M) * CELL_M, math.floor(N0 / CELL_M) * CELL_M


def _cells():
    """(i, j, x, y, depth, sigma_z) of the occupied cells, row-major from the south-west."""
    out = []
    for j in range(NY):
        for i in range(NX):
            if (i, j) != EMPTY:
                x, y = X0 + (i + 0.5) * CELL_M, Y0 + (j + 0.5) * CELL_M
                out.append((i, j, x, y, 100.0 + 10.0 * i + j, 0.1 * (1 + i + j)))
    return out


CELLS = _cells()


@pytest.fixture(scope="module")
def known():
    """The soundings of the known grid, its chart, and two contacts (one without covariance)."""
    x = np.array([c[2] for c in CELLS])
    y = np.array([c[3] for c in CELLS])
    lon, lat = TO_UTM.transform(x, y, direction="INVERSE")
    east, north = _local_of_latlon(np.asarray(lat), np.asarray(lon))
    n = len(CELLS)
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = 1.0
    cov[:, 2, 2] = np.array([c[5] for c in CELLS]) ** 2
    s = chart.Soundings(
        fan_index=np.arange(n),
        ping_index=np.repeat([0, 1], [5, n - 5]),
        east_m=east,
        north_m=north,
        depth_m=[c[4] for c in CELLS],
        range_m=np.full(n, 100.0),
        cov_m2=cov,
        cov_position_m2=np.zeros((n, 3, 3)),
        cov_measurement_m2=cov,
        cov_ssp_m2=np.zeros((n, 3, 3)),
        method="known",
        origin_latitude_deg=LAT0,
        origin_longitude_deg=LON0,
    )
    contact_cov = np.full((2, 3, 3), np.nan)
    contact_cov[0] = np.diag([9.0, 1.0, 0.25])
    contacts = chart.ContactPoints(
        contact_id=[7, 8],
        position_m=[[30.0, 40.0, 102.0], [-20.0, 10.0, 101.0]],
        cov_m2=contact_cov,
    )
    ds = chart.grid_chart(s, cell_m=CELL_M, contacts=contacts)
    return {"soundings": s, "chart": ds, "lat": np.asarray(lat), "lon": np.asarray(lon)}


@pytest.fixture(scope="module")
def files(known, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    nc = chart.write_chart(known["chart"], out / "known_chart.nc")
    written = export.export_chart(
        nc,
        bag=out / "known.bag",
        geotiff=out / "known.tif",
        soundings=out / "known.csv",
        contacts=out / "known.geojson",
    )
    return {"nc": nc, **written}


# -- the chart in memory ------------------------------------------------------


def test_chart_cells_are_the_known_utm_cells(known):
    ds = known["chart"]
    assert (ds.sizes["x"], ds.sizes["y"]) == (NX, NY)
    assert_allclose(ds.x.values, X0 + (np.arange(NX) + 0.5) * CELL_M, rtol=0, atol=1e-6)
    assert_allclose(ds.y.values, Y0 + (np.arange(NY) + 0.5) * CELL_M, rtol=0, atol=1e-6)
    for i, j, _, _, depth, sigma in CELLS:
        assert int(ds.n_soundings.values[j, i]) == 1
        assert_allclose(ds.depth.values[j, i], depth, rtol=1e-12)
        assert_allclose(ds.tvu_95.values[j, i], 1.96 * sigma, rtol=1e-12)
        # Unit local σ carried into UTM metres: within 0.4 % of 2.45 m (the sphere's scale).
        assert_allclose(ds.thu_95.values[j, i], 2.45, rtol=4e-3)
    assert np.isnan(ds.depth.values[EMPTY[1], EMPTY[0]])
    assert int(ds.n_soundings.values[EMPTY[1], EMPTY[0]]) == 0


# -- NetCDF: xarray + cf_xarray + pyproj, and GDAL ------------------------------


def test_netcdf_crs_recovered_by_cf_xarray_and_pyproj(files):
    with xr.open_dataset(files["nc"], engine="h5netcdf") as ds:
        ds.load()
    assert ds.cf.grid_mapping_names == {"transverse_mercator": ["crs"]}
    name = ds.depth.attrs["grid_mapping"]
    assert name == "crs"
    assert pyproj.CRS.from_cf(ds[name].attrs) == pyproj.CRS.from_epsg(32617)
    assert pyproj.CRS.from_wkt(ds[name].attrs["vertical_crs_wkt"]).to_epsg() == 5831
    assert ds.depth.attrs["standard_name"] == "sea_floor_depth_below_sea_surface"
    assert ds.depth.attrs["positive"] == "down"
    # Latitude / longitude auxiliary coordinates of the cell centres, by cf_xarray's names.
    lat = ds.depth.cf["latitude"]
    lon = ds.depth.cf["longitude"]
    assert lat.dims == ("y", "x")
    xx, yy = np.meshgrid(ds.x.values, ds.y.values)
    lon_ref, lat_ref = TO_UTM.transform(xx, yy, direction="INVERSE")
    assert_allclose(lat.values, lat_ref, rtol=0, atol=1e-10)
    assert_allclose(lon.values, lon_ref, rtol=0, atol=1e-10)
    assert ds.attrs["origin_latitude_deg"] == LAT0


def test_netcdf_georeference_read_by_gdal(files):
    with rasterio.open(f"netcdf:{files['nc']}:depth") as r:
        assert r.crs == rasterio.crs.CRS.from_epsg(32617)
        assert_allclose(r.transform[:6], [CELL_M, 0, X0, 0, -CELL_M, Y0 + NY * CELL_M], atol=0.01)


# -- GeoTIFF --------------------------------------------------------------------


def test_geotiff_crs_georeference_values_and_nodata(files):
    with rasterio.open(files["geotiff"]) as r:
        assert r.driver == "GTiff"
        assert r.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert r.crs == rasterio.crs.CRS.from_epsg(32617)
        assert r.count == len(export.GEOTIFF_BANDS)
        assert r.nodata == export.NODATA
        # Geotransform: upper-left corner of the grid, 25 m north-up cells, to 1 cm.
        assert_allclose(r.transform[:6], [CELL_M, 0, X0, 0, -CELL_M, Y0 + NY * CELL_M], atol=0.01)
        depth, tvu = r.read(1), r.read(2)
        # The log's origin, through an independent pyproj chain, falls in the cell (0, 0).
        row, col = r.index(E0, N0)
        assert (row, col) == (NY - 1, 0)
        assert_allclose(r.xy(row, col), (X0 + 12.5, Y0 + 12.5), rtol=0, atol=0.01)
        for i, j, x, y, d, sigma in CELLS:
            row, col = r.index(x, y)
            assert (row, col) == (NY - 1 - j, i)
            assert depth[row, col] == np.float32(d)
            assert_allclose(tvu[row, col], 1.96 * sigma, rtol=1e-6)
        row, col = NY - 1 - EMPTY[1], EMPTY[0]
        assert depth[row, col] == export.NODATA
        assert r.read_masks(1)[row, col] == 0
        assert r.tags()["VERTICAL_CRS"] == "Instantaneous Water Level depth"


def test_geotiff_round_trip_of_the_known_grid(known, files):
    ds = known["chart"]
    with rasterio.open(files["geotiff"]) as r:
        bands = r.read()
    empty = ds.n_soundings.values == 0
    for band, (name, _, _) in zip(bands, export.GEOTIFF_BANDS, strict=True):
        want = np.where(empty, export.NODATA, ds[name].values).astype(np.float32)[::-1]
        assert_array_equal(band, want)


# -- BAG ------------------------------------------------------------------------


def test_bag_layers_crs_and_metadata(known, files):
    ds = known["chart"]
    with rasterio.open(files["bag"]) as r:
        assert r.driver == "BAG"
        crs = pyproj.CRS.from_wkt(r.crs.to_wkt())
        assert crs.is_compound
        assert crs.sub_crs_list[0] == pyproj.CRS.from_epsg(32617)
        assert crs.sub_crs_list[1].name.lower() == "instantaneous water level height"
        assert_allclose(r.transform[:6], [CELL_M, 0, X0, 0, -CELL_M, Y0 + NY * CELL_M], atol=0.01)
        assert r.descriptions == ("elevation", "uncertainty")
        assert r.nodata == export.NODATA
        elevation, uncertainty = r.read(1), r.read(2)
        xml = r.tags(ns="xml:BAG")["xml:BAG"]
    empty = ds.n_soundings.values[::-1] == 0
    assert_array_equal(elevation[empty], export.NODATA)
    assert_array_equal(elevation[~empty], (-ds.depth.values[::-1][~empty]).astype(np.float32))
    assert_array_equal(uncertainty[~empty], ds.tvu_95.values[::-1][~empty].astype(np.float32))
    assert 'codeListValue="productUncert"' in xml
    assert "total vertical uncertainty at 95 % confidence" in xml


# -- soundings CSV and contacts GeoJSON -----------------------------------------


def test_soundings_csv_rows(known, files):
    with open(files["soundings"], newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [head for head, _, _ in export.SOUNDINGS_COLUMNS]
    assert len(rows) == len(CELLS)
    assert_allclose([float(r["latitude_deg"]) for r in rows], known["lat"], rtol=0, atol=1e-9)
    assert_allclose([float(r["longitude_deg"]) for r in rows], known["lon"], rtol=0, atol=1e-9)
    assert_allclose([float(r["depth_m"]) for r in rows], [c[4] for c in CELLS], atol=5e-5)
    assert_allclose([float(r["tvu_95_m"]) for r in rows], [1.96 * c[5] for c in CELLS], atol=5e-5)
    assert [int(r["ping"]) for r in rows] == [0] * 5 + [1] * (len(CELLS) - 5)
    assert [int(r["beam"]) for r in rows] == [0, 1, 2, 3, 4, *range(len(CELLS) - 5)]


def _ring_area(x, y):
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def test_contacts_geojson_points_and_95_ellipses(files):
    doc = json.loads(files["contacts"].read_text())
    assert doc["type"] == "FeatureCollection"
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds == ["contact", "uncertainty_ellipse_95", "contact"]
    first, ellipse, second = doc["features"]
    lat, lon = _latlon_of_local(30.0, 40.0)
    assert_allclose(first["geometry"]["coordinates"], [lon, lat], rtol=0, atol=1e-9)
    props = first["properties"]
    assert props["contact_id"] == 7
    assert_allclose(props["depth_m"], 102.0)
    assert_allclose(props["tvu_95_m"], 1.96 * 0.5, rtol=1e-12)
    # Local σ_east = 3 m, σ_north = 1 m carried into UTM by an independent Jacobian.
    x, y = TO_UTM.transform(lon, lat)
    h = 1.0
    cols = []
    for de, dn in ((h, 0.0), (0.0, h)):
        la_p, lo_p = _latlon_of_local(30.0 + de, 40.0 + dn)
        la_m, lo_m = _latlon_of_local(30.0 - de, 40.0 - dn)
        xp, yp = TO_UTM.transform(lo_p, la_p)
        xm, ym = TO_UTM.transform(lo_m, la_m)
        cols.append([(xp - xm) / (2 * h), (yp - ym) / (2 * h)])
    jac = np.array(cols).T
    lam, vec = np.linalg.eigh(jac @ np.diag([9.0, 1.0]) @ jac.T)
    assert_allclose(props["ellipse_semi_major_95_m"], 2.45 * math.sqrt(lam[1]), rtol=1e-6)
    assert_allclose(props["ellipse_semi_minor_95_m"], 2.45 * math.sqrt(lam[0]), rtol=1e-6)
    azimuth = math.degrees(math.atan2(vec[0, 1], vec[1, 1])) % 180.0
    assert_allclose(props["ellipse_azimuth_deg"], azimuth, atol=1e-6)
    assert 85.0 < azimuth < 95.0  # the major axis runs east-west, turned by the convergence
    ring = np.array(ellipse["geometry"]["coordinates"][0])
    assert ring.shape == (73, 2)
    assert_array_equal(ring[0], ring[-1])
    rx, ry = TO_UTM.transform(ring[:, 0], ring[:, 1])
    r = np.hypot(rx - x, ry - y)
    assert_allclose(r.max(), props["ellipse_semi_major_95_m"], rtol=0, atol=1e-3)  # 1e-9 deg
    assert_allclose(r.min(), props["ellipse_semi_minor_95_m"], rtol=2e-3)
    assert _ring_area(rx, ry) > 0  # counter-clockwise (RFC 7946 right-hand rule)
    assert second["properties"]["ellipse_semi_major_95_m"] is None


# -- other CRSs and bad input ---------------------------------------------------


def test_chart_crs_can_be_overridden_and_must_be_projected(known):
    s = known["soundings"]
    ds = chart.grid_chart(s, cell_m=CELL_M, crs="EPSG:32618")
    assert export.chart_crs(ds) == pyproj.CRS.from_epsg(32618)
    x18, _ = pyproj.Transformer.from_crs(4326, 32618, always_xy=True).transform(LON0, LAT0)
    assert ds.x.values[0] - 0.5 * CELL_M == math.floor(x18 / CELL_M) * CELL_M
    with pytest.raises(ValueError, match="is not a projected CRS"):
        chart.grid_chart(s, crs="EPSG:4326")


def test_without_origin_the_chart_stays_local_and_cannot_be_exported(known, caplog, tmp_path):
    import dataclasses

    s = dataclasses.replace(
        known["soundings"], origin_latitude_deg=math.nan, origin_longitude_deg=math.nan
    )
    with pytest.raises(ValueError, match="crs = 'EPSG:32617' asked for, but the log gives no"):
        chart.grid_chart(s, crs="EPSG:32617")
    ds = chart.grid_chart(s)
    assert "crs" not in ds.variables
    assert "stays in the local frame" in caplog.text
    with pytest.raises(ValueError, match="no grid mapping variable 'crs'"):
        export.export_chart(ds, geotiff=tmp_path / "x.tif")
    assert not (tmp_path / "x.tif").exists()


def test_read_chart_names_the_file(tmp_path):
    bad = tmp_path / "notes.nc"
    bad.write_text("not netcdf")
    with pytest.raises(ValueError, match="notes.nc: not a NetCDF-4 chart"):
        export.read_chart(bad)
    other = tmp_path / "other.nc"
    xr.Dataset({"speed": ("t", np.zeros(3))}).to_netcdf(other, engine="h5netcdf")
    with pytest.raises(ValueError, match="other.nc: no variable 'depth' on"):
        export.read_chart(other)


# -- CLI ------------------------------------------------------------------------


def test_cli_export_writes_what_gdal_opens(files, tmp_path, capsys):
    bag, tif, pts = tmp_path / "c.bag", tmp_path / "c.tif", tmp_path / "c.csv"
    argv = ["export", str(files["nc"]), "--bag", str(bag), "--geotiff", str(tif)]
    assert main([*argv, "--soundings", str(pts)]) == 0
    out = capsys.readouterr().out
    assert str(bag) in out
    assert str(tif) in out
    for path in (bag, tif):
        with rasterio.open(path) as r:
            crs = pyproj.CRS.from_wkt(r.crs.to_wkt())
            crs = crs.sub_crs_list[0] if crs.is_compound else crs
            assert crs == pyproj.CRS.from_epsg(32617)
            assert_allclose(r.transform.c, X0, atol=0.01)
    assert len(pts.read_text().splitlines()) == len(CELLS) + 1


def test_cli_export_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "missing.nc"
    assert main(["export", str(missing), "--geotiff", str(tmp_path / "x.tif")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0] == f"graphslam: error: {missing}: no such chart file"
    assert main(["export", str(missing)]) == 2  # nothing asked for
    assert "give at least one of" in capsys.readouterr().err


# -- run / smooth --export --------------------------------------------------------


def _horizontal(crs):
    crs = pyproj.CRS.from_wkt(crs.to_wkt())
    return crs.sub_crs_list[0] if crs.is_compound else crs


def _check_run_outputs(out, method, log, est):
    """The deliverables of one method against the log's origin, to the centimetre."""
    lat0, lon0 = log.meta["origin_latitude_deg"], log.meta["origin_longitude_deg"]
    zone = int((lon0 + 180.0) // 6.0) + 1
    utm = pyproj.CRS.from_epsg(32600 + zone)
    to_utm = pyproj.Transformer.from_crs(4326, utm, always_xy=True)
    # The soundings, placed independently: local frame -> lat/lon by the contract -> UTM.
    s = chart.soundings(log.without_truth(), est)
    ok = s.valid
    k = R * math.pi / 180.0
    lat = lat0 + s.north_m[ok] / k
    lon = lon0 + s.east_m[ok] / (k * math.cos(math.radians(lat0)))
    x, y = to_utm.transform(lon, lat)
    with open(out / f"{method}_soundings.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == int(ok.sum())
    assert_allclose([float(r["latitude_deg"]) for r in rows], lat, rtol=0, atol=1e-9)
    assert_allclose([float(r["longitude_deg"]) for r in rows], lon, rtol=0, atol=1e-9)
    x0 = math.floor(np.min(x) / 25.0) * 25.0
    y1 = math.ceil(np.max(y) / 25.0) * 25.0
    ds = export.read_chart(out / f"{method}_chart.nc")
    for name in (f"{method}_chart.tif", f"{method}_chart.bag"):
        with rasterio.open(out / name) as r:
            assert _horizontal(r.crs) == utm
            assert_allclose(r.transform[:6], [25.0, 0, x0, 0, -25.0, y1], rtol=0, atol=0.01)
            band = r.read(1)
            # The cell holding the first sounding, found from its independent UTM position.
            row, col = r.index(x[0], y[0])
            want = ds.depth.values[::-1][row, col]
            assert band[row, col] == np.float32(want if name.endswith(".tif") else -want)
            assert r.nodata == export.NODATA
            assert np.any(band == export.NODATA)
    doc = json.loads((out / f"{method}_contacts.geojson").read_text())
    points = [f for f in doc["features"] if f["properties"]["kind"] == "contact"]
    assert len(points) == est.contact_id.size


def test_run_methods_exports_deliverables_georeferenced_to_the_log_origin(tmp_path):
    from graphslam.scenarios.config import load_scenario
    from graphslam.studies.run import run_methods

    log = load_scenario("seed-4.1-nav-correction").simulate(seed=41)
    result = run_methods(log, ["dead-reckoning"], tmp_path, export=True, figures=False)
    for key in ("bag", "geotiff", "soundings", "contacts"):
        assert f"dead-reckoning_{key}" in result.files
    _check_run_outputs(tmp_path, "dead-reckoning", log, result.estimates["dead-reckoning"])
    metrics = json.loads((tmp_path / "metrics.json").read_text())["methods"]["dead-reckoning"]
    # Dead reckoning's SSP is a historical cast without σ: its soundings' uncertainty is
    # unknown, so none is scored and the coverages are null, not a number.
    assert metrics["chart_sounding_n_scored"] == 0
    assert metrics["chart_sounding_tvu_coverage"] is None
    assert metrics["chart_cell_tvu_coverage"] is None


def test_export_refuses_a_log_without_origin_before_running(tmp_path):
    import dataclasses

    from graphslam.scenarios.config import load_scenario
    from graphslam.studies.run import run_methods

    log = load_scenario("seed-4.1-nav-correction").simulate(seed=41)
    meta = {k: v for k, v in log.meta.items() if k != "origin_longitude_deg"}
    with pytest.raises(ValueError, match="meta has no 'origin_longitude_deg'"):
        run_methods(dataclasses.replace(log, meta=meta), ["batch"], tmp_path, export=True)
    assert not list(tmp_path.glob("*_estimate.npz"))


@pytest.mark.slow
def test_acceptance_run_seed_5_2_export_opens_in_gdal(tmp_path, capsys):
    """Issue 16: `graphslam run seed-5.2-revisit --export` (batch; about 1.5 min)."""
    from graphslam.backend.estimate import Estimate
    from graphslam.missionlog import read_log

    assert (
        main(["run", "seed-5.2-revisit", "--method", "batch", "--out", str(tmp_path), "--export"])
        == 0
    )
    log = read_log(tmp_path / "mission.nc", with_truth=True)
    with np.load(tmp_path / "batch_estimate.npz") as arrays:
        estimate = Estimate(method="batch", **{name: arrays[name] for name in arrays.files})
    assert estimate.time_s.size == len(log.pings)
    _check_run_outputs(tmp_path, "batch", log, estimate)
    metrics = json.loads((tmp_path / "metrics.json").read_text())["methods"]["batch"]
    assert 0.9 < metrics["chart_sounding_tvu_coverage"] <= 1.0
