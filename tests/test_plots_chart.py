"""The chart figure in geographic coordinates: corners, degree-minute ticks, scale bar, ellipses."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyproj  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import QuadMesh  # noqa: E402
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # noqa: E402
from numpy.testing import assert_allclose, assert_array_equal  # noqa: E402

from graphslam.backend import chart, export  # noqa: E402
from graphslam.plots import products  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def geo_chart():
    """Four soundings 1 km apart around the origin (32.8 N, 78.9 W) and one contact."""
    east = np.array([0.0, 1000.0, 0.0, 1000.0])
    north = np.array([0.0, 0.0, 1000.0, 1000.0])
    n = east.size
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = 1.0
    cov[:, 2, 2] = 0.04
    s = chart.Soundings(
        fan_index=np.arange(n),
        ping_index=np.zeros(n, dtype=int),
        east_m=east,
        north_m=north,
        depth_m=[100.0, 110.0, 120.0, 130.0],
        range_m=np.full(n, 100.0),
        cov_m2=cov,
        cov_position_m2=np.zeros((n, 3, 3)),
        cov_measurement_m2=cov,
        cov_ssp_m2=np.zeros((n, 3, 3)),
        method="hand",
        origin_latitude_deg=32.8,
        origin_longitude_deg=-78.9,
    )
    contacts = chart.ContactPoints(
        contact_id=[3], position_m=[[500.0, 500.0, 105.0]], cov_m2=[np.diag([400.0, 25.0, 1.0])]
    )
    return chart.grid_chart(s, cell_m=100.0, contacts=contacts)


def test_cell_corners_bound_the_cell_centres(geo_chart):
    lat, lon = export.cell_corners_geographic(geo_chart)
    ny, nx = geo_chart.depth.shape
    assert lat.shape == lon.shape == (ny + 1, nx + 1)
    # The centre of each cell lies between its south-west and north-east corners.
    assert np.all(lat[:-1, :-1] < geo_chart.lat.values)
    assert np.all(geo_chart.lat.values < lat[1:, 1:])
    assert np.all(lon[:-1, :-1] < geo_chart.lon.values)
    assert np.all(geo_chart.lon.values < lon[1:, 1:])
    # Corner (0, 0) is the grid's south-west corner in UTM zone 17N.
    x, y = pyproj.Transformer.from_crs(4326, 32617, always_xy=True).transform(lon[0, 0], lat[0, 0])
    assert_allclose([x, y], [geo_chart.x.values[0] - 50.0, geo_chart.y.values[0] - 50.0], atol=1e-6)


def test_geographic_chart_has_degree_ticks_scale_bar_and_contact_ellipse(geo_chart):
    ax_d, ax_o = products.plot_chart(geo_chart, title="hand")
    (mesh,) = [c for c in ax_d.collections if isinstance(c, QuadMesh)]
    depth = np.ma.getdata(mesh.get_array()).reshape(geo_chart.depth.shape)
    mask = np.ma.getmaskarray(mesh.get_array()).reshape(geo_chart.depth.shape)
    assert_array_equal(mask, np.isnan(geo_chart.depth.values))
    assert_allclose(depth[~mask], geo_chart.depth.values[~mask])
    ax_d.figure.canvas.draw()
    assert ax_d.get_xlabel() == "longitude"
    assert ax_d.get_ylabel() == "latitude"
    xticks = [t.get_text() for t in ax_d.get_xticklabels() if t.get_text()]
    yticks = [t.get_text() for t in ax_d.get_yticklabels() if t.get_text()]
    assert xticks
    assert all(t.startswith("78°5") and t.endswith("′W") for t in xticks)
    assert all(t.startswith("32°4") and t.endswith("′N") for t in yticks)
    # Aspect: a degree of longitude drawn cos(latitude) as long as one of latitude.
    assert_allclose(ax_d.get_aspect(), 1.0 / math.cos(math.radians(32.8045)), rtol=1e-3)
    bars = [a for a in ax_d.artists if isinstance(a, AnchoredSizeBar)]
    assert len(bars) == 1
    # The contact's ellipse: 2.45 × 20 m east-west half-width, drawn in longitude.
    rings = export.contact_ellipses(geo_chart)
    lines = [ln for ln in ax_d.get_lines() if len(ln.get_xdata()) == rings.shape[1]]
    assert len(lines) == 1
    assert_allclose(lines[0].get_xdata(), rings[0, :, 0])
    geod = pyproj.Geod(ellps="WGS84")
    lat_c = float(geo_chart.contact_lat.values[0])
    half_width_m = geod.inv(rings[0, :, 0].min(), lat_c, rings[0, :, 0].max(), lat_c)[2] / 2
    assert_allclose(half_width_m, 2.45 * 20.0, rtol=5e-3)  # the sphere's 0.2 % east scale


def test_scale_bar_length_is_a_round_fifth_of_the_width():
    fig, ax = plt.subplots()
    ax.set_xlim(-79.0, -78.9)  # 0.1 degree at 32.8 N: 9.37 km
    ax.set_ylim(32.75, 32.85)
    length = products.add_scale_bar(ax, 32.8)
    assert length == 1000.0
    assert [a for a in ax.artists if isinstance(a, AnchoredSizeBar)]
