"""Real-data survey world: ESRI ASCII reader, CRM seabed, XCTD water column, contacts, casts."""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import eigenrays
from graphslam.plots.world import plot_seabed
from graphslam.scenarios.blake_plateau import GROUP, BlakePlateauWorld
from graphslam.scenarios.grids import AsciiGrid, read_ascii_grid

DATA = Path(__file__).resolve().parents[1] / "scenarios" / "data"
GRID = DATA / "crm_blake_plateau_29.4N_79.9W.asc"
SEED = 29


@pytest.fixture(scope="module")
def world() -> BlakePlateauWorld:
    # The XCTD reader logs the rows it drops; that is covered by test_casts.
    logging.getLogger("graphslam.acoustics.casts").setLevel(logging.ERROR)
    return BlakePlateauWorld.build(np.random.default_rng(SEED))


@pytest.fixture(scope="module")
def grid() -> AsciiGrid:
    return read_ascii_grid(GRID)


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "broken.asc"
    path.write_text(text)
    return path


def _header(**override) -> str:
    fields = {
        "ncols": "3",
        "nrows": "2",
        "xllcorner": "-80.0",
        "yllcorner": "29.0",
        "cellsize": "0.5",
        "NODATA_value": "-9999",
    }
    fields.update(override)
    return "".join(f"{k} {v}\n" for k, v in fields.items())


# -- reader ---------------------------------------------------------------------


def test_reads_the_real_crm_grid(grid):
    assert grid.values.shape == (241, 241)
    # DATA README: 622-771 m deep, 29.40-29.60 N, 79.90-79.70 W.
    assert_allclose(-grid.values.max(), 622.0, atol=0.5)
    assert_allclose(-grid.values.min(), 771.0, atol=0.5)
    assert_allclose(grid.extent, (-79.90, -79.70, 29.40, 29.60), atol=1e-6)
    assert_allclose(grid.cellsize, 3.0 / 3600.0, rtol=1e-8)
    assert not np.isnan(grid.values).any()
    # Row 0 is the south: the file's first data line is its last row.
    first_line = GRID.read_text().splitlines()[6].split()
    assert_allclose(grid.values[-1, :3], [float(v) for v in first_line[:3]])


def test_bilinear_is_exact_at_nodes_and_linear_between(grid):
    rng = np.random.default_rng(1)
    i = rng.integers(0, grid.nrows, 50)
    j = rng.integers(0, grid.ncols, 50)
    assert_allclose(grid.interpolate(grid.x[j], grid.y[i]), grid.values[i, j], atol=1e-9)
    i, j = i.clip(0, grid.nrows - 2), j.clip(0, grid.ncols - 2)
    centre = grid.interpolate(grid.x[j] + 0.5 * grid.cellsize, grid.y[i] + 0.5 * grid.cellsize)
    mean4 = 0.25 * (
        grid.values[i, j]
        + grid.values[i + 1, j]
        + grid.values[i, j + 1]
        + grid.values[i + 1, j + 1]
    )
    assert_allclose(centre, mean4, atol=1e-9)
    with pytest.raises(ValueError, match="outside the grid"):
        grid.interpolate(-79.95, 29.5)


def test_reader_small_file_with_nodata(tmp_path):
    path = _write(tmp_path, _header() + "1 2 3\n4 -9999 6\n")
    grid = read_ascii_grid(path)
    assert_allclose(grid.x, [-79.75, -79.25, -78.75])
    assert_allclose(grid.y, [29.25, 29.75])
    assert np.isnan(grid.values[0, 1])
    assert_allclose(grid.values[1], [1.0, 2.0, 3.0])
    assert np.isnan(grid.interpolate(-79.5, 29.5))
    assert_allclose(grid.interpolate(-79.0, 29.75), 2.5)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (
            "ncols 3\nnrows 2\nxllcorner -80.0\n",
            r"broken\.asc line 4: field 'yllcorner' .*end of file",
        ),
        (
            _header(cellsize="0.5x") + "1 2 3\n4 5 6\n",
            r"broken\.asc line 5: field 'cellsize' value '0\.5x' is not a number",
        ),
        (_header(ncols="2.5") + "1 2 3\n4 5 6\n", r"line 1: field 'ncols' .*integer"),
        (_header(cellsize="-1") + "1 2 3\n4 5 6\n", r"line 5: field 'cellsize' .*> 0"),
        (_header() + "1 2 3\n4 five 6\n", r"broken\.asc line 8: field 'value \(column 2\)' 'five'"),
        (_header() + "1 2 3\n", r"broken\.asc line 7: field 'nrows' is 2 but the file has 1"),
        (_header() + "1 2 3\n4 5 6\n7 8 9\n", r"line 9: field 'nrows' is 2 but a data line"),
        (_header() + "1 2 3\n4 5\n", r"line 8: field 'ncols' is 3 but data row 2 has 2"),
        ("ncols 3\nnrowz 2\n", r"line 2: field 'nrowz' is not an ESRI ASCII grid header"),
        ("ncols 3\nncols 3\n", r"line 2: field 'ncols' repeats line 1"),
        (_header() + "1 2 3\n4 inf 6\n", r"line 8: field 'value \(column 2\)' 'inf' is not finite"),
    ],
    ids=[
        "truncated-header",
        "bad-header-number",
        "non-integer-ncols",
        "negative-cellsize",
        "bad-value",
        "too-few-rows",
        "too-many-rows",
        "short-row",
        "unknown-key",
        "repeated-key",
        "infinite-value",
    ],
)
def test_reader_errors_name_file_line_field(tmp_path, text, pattern):
    with pytest.raises(ValueError, match=pattern):
        read_ascii_grid(_write(tmp_path, text))


# -- the world --------------------------------------------------------------------


def test_frame_and_seabed_at_grid_nodes(world, grid):
    assert_allclose(world.origin_latitude_deg, 29.5, atol=1e-9)
    assert_allclose(world.origin_longitude_deg, -79.8, atol=1e-9)
    e0, e1, n0, n1 = world.extent_m
    # 0.2 deg: 22.24 km north-south, 19.36 km east-west at 29.5 N.
    assert_allclose(n1 - n0, 22_239.0, atol=2.0)
    assert_allclose(e1 - e0, 19_356.0, atol=2.0)
    i = np.array([0, 17, 120, 240, 240])
    j = np.array([0, 200, 120, 3, 240])
    east, north = world.local_from_geographic(grid.y[i], grid.x[j])
    assert_allclose(world.seabed_depth_m(east, north), -grid.values[i, j], atol=1e-6)
    lat, lon = world.geographic_from_local(east, north)
    assert_allclose(lat, grid.y[i], atol=1e-12)
    assert_allclose(lon, grid.x[j], atol=1e-12)
    with pytest.raises(ValueError, match="outside the grid"):
        world.seabed_depth_m(e1 + 50.0, 0.0)


def test_contacts_on_the_seabed(world):
    contacts = world.contacts()
    assert len(contacts) == 12
    assert np.array_equal(contacts.contact_id, np.arange(12))
    e0, e1, n0, n1 = world.extent_m
    assert contacts.east_m.min() >= e0 + 1000.0
    assert contacts.east_m.max() <= e1 - 1000.0
    assert contacts.north_m.min() >= n0 + 1000.0
    assert contacts.north_m.max() <= n1 - 1000.0
    assert_allclose(contacts.depth_m, world.seabed_depth_m(contacts.east_m, contacts.north_m))
    assert contacts.depth_m.min() >= 622.0
    assert contacts.depth_m.max() <= 771.0
    extra = BlakePlateauWorld.build(
        np.random.default_rng(SEED), n_contacts=2, extra_contacts=[(100.0, -200.0)]
    ).contacts()
    assert_allclose([extra.east_m[0], extra.north_m[0]], [100.0, -200.0])
    assert len(extra) == 3


def test_xctd_profile_covers_the_deepest_seabed(world, grid):
    profile = world.sound_speed_profile(0.0, 0.0, 0.0)
    deepest = float(-grid.values.min())
    assert profile.top_m == 0.0
    assert profile.bottom_m >= deepest + 50.0
    assert profile.n_nodes <= 80
    assert_allclose(profile.depth_m, world.truth_depth_grid_m())
    # The thinned profile keeps the XCTD's shape.
    raw = world.cast.profile
    z = raw.depth_m[raw.depth_m <= profile.bottom_m]
    residual = profile.speed(z) - raw.speed(z)
    assert np.sqrt(np.mean(residual**2)) < 0.5
    assert np.abs(residual).max() < 2.5
    # Sargasso summer water: ~1540+ m/s at the surface, the SOFAR axis near 850 m.
    assert 1538.0 < profile.speed_mps[0] < 1548.0
    assert 1480.0 < float(profile.speed(850.0)) < 1495.0


def test_truth_constant_in_time_by_default_heave_optional(world):
    still = [world.sound_speed_profile(1000.0, -2000.0, t).speed_mps for t in (0.0, 7200.0)]
    assert np.array_equal(still[0], still[1])
    assert np.array_equal(still[0], world.speed_mps)
    heaved = BlakePlateauWorld.build(np.random.default_rng(SEED), internal_wave_rms_m=3.0)
    again = BlakePlateauWorld.build(np.random.default_rng(SEED), internal_wave_rms_m=3.0)
    times = np.arange(0.0, 6 * 3600.0 + 1.0, 900.0)
    speeds = np.array([heaved.sound_speed_profile(1000.0, -2000.0, t).speed_mps for t in times])
    rms = float(np.sqrt(np.mean((speeds - speeds.mean(axis=0)) ** 2)))
    assert 0.01 < rms < 2.0
    assert np.array_equal(speeds[3], again.sound_speed_profile(1000.0, -2000.0, times[3]).speed_mps)


def test_historical_casts(world):
    casts = world.historical_casts()
    assert len(casts) == 5
    assert {c.group for c in casts} == {GROUP}
    assert np.array_equal(casts[0].profile.speed_mps, world.speed_mps)
    for cast in casts[1:]:
        assert -30 * 86400.0 <= cast.time_s <= -86400.0
        assert np.abs(cast.profile.speed_mps - world.speed_mps).max() > 0.05
        assert_allclose(cast.profile.depth_m, world.depth_grid_m)
        world.seabed_depth_m(cast.east_m, cast.north_m)  # inside the grid
    assert world.region(0.0, 0.0) == GROUP


def test_eigenrays_to_a_contact(world):
    contacts = world.contacts()
    profile = world.sound_speed_profile(0.0, 0.0, 0.0)
    depth = float(contacts.depth_m[0])
    rays = eigenrays(
        profile, source_depth_m=50.0, target_depth_m=depth, range_m=1000.0, bottom_depth_m=depth
    )
    assert len(rays) >= 1
    assert rays[0].launch_elevation_rad < 0.0  # the direct path, downward
    assert_allclose(rays[0].travel_time_s, np.hypot(1000.0, depth - 50.0) / 1515.0, rtol=0.02)


def test_plot_seabed(world):
    plt.switch_backend("Agg")
    ax = plot_seabed(world)
    contacts = world.contacts()
    (marks,) = [line for line in ax.lines if line.get_label() == "contacts"]
    assert_allclose(marks.get_xdata(), contacts.east_m / 1e3)
    assert len(ax.texts) == len(contacts)
    plt.close(ax.figure)
