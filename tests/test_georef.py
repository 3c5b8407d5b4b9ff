"""The local frame on the Earth: the simulator's mapping, UTM zones, CRS checks, covariances."""

import math
import pickle

import numpy as np
import pyproj
import pytest
from numpy.testing import assert_allclose

from graphslam.backend import georef
from graphslam.scenarios.blake_plateau import BlakePlateauWorld
from graphslam.scenarios.transit import SabTransitWorld

EAST = np.array([0.0, 1000.0, -5000.0, 2500.0, -224_000.0])
NORTH = np.array([0.0, 2000.0, 300.0, -7000.0, 150.0])


def test_frame_is_the_mapping_the_blake_plateau_world_uses():
    world = BlakePlateauWorld.build(np.random.default_rng(0))
    frame = georef.LocalFrame(
        origin_latitude_deg=world.origin_latitude_deg,
        origin_longitude_deg=world.origin_longitude_deg,
    )
    lat_w, lon_w = world.geographic_from_local(EAST, NORTH)
    lat, lon = frame.geographic(EAST, NORTH)
    # 1e-11 degree is about 1 micrometre.
    assert_allclose(lat, lat_w, rtol=0, atol=1e-11)
    assert_allclose(lon, lon_w, rtol=0, atol=1e-11)
    e, n = frame.local(lat_w, lon_w)
    assert_allclose(e, EAST, rtol=0, atol=1e-6)
    assert_allclose(n, NORTH, rtol=0, atol=1e-6)


def test_frame_is_the_mapping_the_transit_world_uses():
    world = SabTransitWorld.build(np.random.default_rng(0))
    frame = georef.LocalFrame(
        origin_latitude_deg=world.origin_latitude_deg,
        origin_longitude_deg=world.origin_longitude_deg,
    )
    along = np.array([0.0, 1852.0 * 120.0, 1852.0 * 160.0])
    east, north = world.position_at(along)
    lat, lon = frame.geographic(east, north)
    assert_allclose(lon, world.longitude_at(along), rtol=0, atol=1e-11)
    assert_allclose(lat, world.origin_latitude_deg, rtol=0, atol=1e-12)


def test_frame_equals_proj_equirectangular_string():
    frame = georef.LocalFrame(origin_latitude_deg=32.8, origin_longitude_deg=-78.9)
    to_geo = pyproj.Transformer.from_crs(
        pyproj.CRS(frame.proj_string), georef.WGS84, always_xy=True
    )
    lon_p, lat_p = to_geo.transform(EAST, NORTH)
    lat, lon = frame.geographic(EAST, NORTH)
    assert_allclose(lat, lat_p, rtol=0, atol=1e-11)
    assert_allclose(lon, lon_p, rtol=0, atol=1e-11)
    # 1 degree of latitude is R pi / 180 = 111195.08 m in this mapping.
    assert_allclose(frame.metres_per_degree_latitude, 111_195.080_234, rtol=1e-10)


@pytest.mark.parametrize(
    ("lat", "lon", "epsg"),
    [
        (32.8, -78.9, 32617),
        (32.8, -76.52, 32618),
        (-33.9, 18.4, 32734),
        (0.0, -180.0, 32601),
        (10.0, 180.0, 32660),
        (60.0, 5.0, 32632),  # south-west Norway: 32V widened
        (78.0, 15.0, 32633),  # Svalbard
        (78.0, 8.0, 32631),
    ],
    ids=[
        "seed",
        "transit-start",
        "south",
        "antimeridian-west",
        "antimeridian-east",
        "norway",
        "svalbard-33",
        "svalbard-31",
    ],
)
def test_utm_zone_of_a_point(lat, lon, epsg):
    assert georef.utm_crs(lat, lon) == pyproj.CRS.from_epsg(epsg)


def test_resolve_crs_accepts_projected_metres_and_refuses_the_rest():
    frame = georef.LocalFrame(origin_latitude_deg=32.8, origin_longitude_deg=-78.9)
    assert georef.resolve_crs("utm", frame).to_epsg() == 32617
    assert georef.resolve_crs("EPSG:32618", frame).to_epsg() == 32618
    assert georef.resolve_crs(32618, frame).to_epsg() == 32618
    assert georef.resolve_crs("EPSG:32617+5831", frame).to_epsg() == 32617
    with pytest.raises(ValueError, match=r"'EPSG:4326' \(WGS 84\) is not a projected CRS"):
        georef.resolve_crs("EPSG:4326", frame)
    with pytest.raises(ValueError, match=r"axes in \['US survey foot'\], not metres"):
        georef.resolve_crs("EPSG:2236", frame)  # Florida East, US survey feet
    with pytest.raises(ValueError, match="'not-a-crs' is not a CRS pyproj can read"):
        georef.resolve_crs("not-a-crs", frame)
    with pytest.raises(ValueError, match="latitude 85.0 is outside UTM"):
        georef.utm_crs(85.0, 0.0)


def test_vertical_crs_defaults_to_the_sea_surface_and_reads_the_log():
    assert georef.vertical_crs({}).to_epsg() == 5831
    assert georef.vertical_crs({}).name == "Instantaneous Water Level depth"
    assert georef.vertical_crs({"vertical_crs": "EPSG:5866"}).name == "MLLW depth"
    with pytest.raises(ValueError, match=r"log.nc: meta\['vertical_crs'\] = 'EPSG:4326'"):
        georef.vertical_crs({"vertical_crs": "EPSG:4326"}, source="log.nc")


def test_frame_refuses_a_missing_or_bad_origin():
    with pytest.raises(ValueError, match="log.nc: meta has no 'origin_longitude_deg'"):
        georef.LocalFrame.from_meta({"origin_latitude_deg": 32.8}, source="log.nc")
    with pytest.raises(ValueError, match=r"log.nc: meta\['origin_latitude_deg'\] = 'north'"):
        georef.LocalFrame.from_meta(
            {"origin_latitude_deg": "north", "origin_longitude_deg": 0.0}, source="log.nc"
        )
    with pytest.raises(ValueError, match="origin_latitude_deg = 90.0 must be a finite latitude"):
        georef.LocalFrame(origin_latitude_deg=90.0, origin_longitude_deg=0.0)
    with pytest.raises(ValueError, match="origin_longitude_deg = 200.0"):
        georef.LocalFrame(origin_latitude_deg=0.0, origin_longitude_deg=200.0)


@pytest.fixture(scope="module")
def geo():
    return georef.Georeference.of({"origin_latitude_deg": 32.8, "origin_longitude_deg": -78.9})


def test_projected_positions_agree_with_pyproj_from_latitude_longitude(geo):
    lat = 32.8 + NORTH / (georef.EARTH_RADIUS_M * math.pi / 180.0)
    lon = -78.9 + EAST / (georef.EARTH_RADIUS_M * math.pi / 180.0 * math.cos(math.radians(32.8)))
    x_ref, y_ref = pyproj.Transformer.from_crs(4326, 32617, always_xy=True).transform(lon, lat)
    x, y = geo.projected(EAST, NORTH)
    assert_allclose(x, x_ref, rtol=0, atol=1e-6)
    assert_allclose(y, y_ref, rtol=0, atol=1e-6)
    e, n = geo.local_of_projected(x, y)
    assert_allclose(e, EAST, rtol=0, atol=1e-5)
    assert_allclose(n, NORTH, rtol=0, atol=1e-5)
    lat_b, lon_b = geo.geographic_of_projected(x, y)
    assert_allclose(lat_b, lat, rtol=0, atol=1e-10)
    assert_allclose(lon_b, lon, rtol=0, atol=1e-10)


def test_covariance_follows_the_mapping_to_first_order(geo):
    # A 1 cm step in each local axis moves the projected point by J times it.
    e, n = np.array([0.0, 2500.0]), np.array([0.0, -7000.0])
    jac = geo.jacobian(e, n)
    step = 0.01
    x0, y0 = geo.projected(e, n)
    xe, ye = geo.projected(e + step, n)
    xn, yn = geo.projected(e, n + step)
    assert_allclose(jac[:, :, 0], np.stack([xe - x0, ye - y0], -1) / step, rtol=0, atol=1e-6)
    assert_allclose(jac[:, :, 1], np.stack([xn - x0, yn - y0], -1) / step, rtol=0, atol=1e-6)
    # The sphere's metres are not WGS 84's: at 32.8 N a local north metre is 0.997 UTM m.
    assert 0.996 < jac[0, 1, 1] < 0.998
    cov = np.zeros((2, 3, 3))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2], cov[:, 0, 2] = 4.0, 1.0, 0.25, 0.3
    out = geo.covariance(e, n, cov)
    assert_allclose(out[:, :2, :2], jac @ cov[:, :2, :2] @ np.swapaxes(jac, 1, 2), rtol=1e-12)
    assert_allclose(out[:, 2, 2], 0.25)
    assert_allclose(out[:, :2, 2], np.einsum("nij,nj->ni", jac, cov[:, :2, 2]), rtol=1e-12)


def test_georeference_pickles(geo):
    back = pickle.loads(pickle.dumps(geo))
    assert back.crs == geo.crs
    assert back.vertical == geo.vertical
    assert_allclose(back.projected(EAST, NORTH), geo.projected(EAST, NORTH), rtol=0, atol=0)
