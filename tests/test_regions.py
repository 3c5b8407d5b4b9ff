"""Region archetypes: tables as in DESIGN.md, TEOS-10 speeds, profile shapes."""

from __future__ import annotations

import ast
from pathlib import Path

import gsw
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.scenarios import regions
from graphslam.scenarios.regions import REGIONS, region

NAMES = ["R1-offshore", "R2-gulf-stream", "R3-shelf-break", "R4-mid-shelf"]


def _gsw_speed(depth_m, temperature_c, salinity_psu, *, latitude_deg, longitude_deg):
    """Sound speed straight from gsw, m/s, independent of graphslam's wrapper."""
    pressure_dbar = gsw.p_from_z(-np.asarray(depth_m, dtype=float), latitude_deg)
    sa = gsw.SA_from_SP(salinity_psu, pressure_dbar, longitude_deg, latitude_deg)
    ct = gsw.CT_from_t(sa, temperature_c, pressure_dbar)
    return gsw.sound_speed(sa, ct, pressure_dbar)


def _mackenzie_1981(depth_m, temperature_c, salinity_psu):
    """Mackenzie (1981) nine-term sound speed, m/s (T 2-30 °C, S 25-40, D 0-8000 m)."""
    t, s, d = (np.asarray(x, dtype=float) for x in (temperature_c, salinity_psu, depth_m))
    return (
        1448.96
        + 4.591 * t
        - 5.304e-2 * t**2
        + 2.374e-4 * t**3
        + 1.340 * (s - 35.0)
        + 1.630e-2 * d
        + 1.675e-7 * d**2
        - 1.025e-2 * t * (s - 35.0)
        - 7.139e-13 * t * d**3
    )


def test_registry_holds_the_four_regions_in_transit_order():
    assert list(REGIONS) == NAMES
    assert_allclose(
        [REGIONS[n].longitude_deg for n in NAMES], [-77.0, -78.3, -78.9, -79.3], atol=0.0
    )
    assert_allclose([REGIONS[n].latitude_deg for n in NAMES], 32.8, atol=0.0)
    with pytest.raises(TypeError):
        REGIONS["R5"] = REGIONS["R1-offshore"]  # type: ignore[index]


@pytest.mark.parametrize(
    ("name", "depth_m", "temperature_c", "salinity_psu"),
    [
        ("R1-offshore", 0.0, 29.0, 36.3),
        ("R1-offshore", 25.0, 28.8, 36.4),  # S between 36.3 at 0 and 36.5 at 50
        ("R1-offshore", 200.0, 18.8, 36.6 - 0.2 / 3.0),  # between 36.6 at 100, 36.4 at 400
        ("R1-offshore", 600.0, 12.0, 35.5),
        ("R1-offshore", 1000.0, 5.5, 35.0),
        ("R2-gulf-stream", 50.0, 26.5, 36.4),
        ("R2-gulf-stream", 200.0, 17.5, 36.6 - 1.15 / 3.0),
        ("R2-gulf-stream", 400.0, 11.5, 35.45),
        ("R2-gulf-stream", 600.0, 8.0, 35.1),
        ("R3-shelf-break", 0.0, 28.8, 36.1),
        ("R3-shelf-break", 20.0, 28.8, 36.1),
        ("R3-shelf-break", 40.0, 25.0, 36.2),
        ("R3-shelf-break", 100.0, 18.0, 36.3 - 0.4 * 40.0 / 140.0),
        ("R3-shelf-break", 200.0, 15.0, 35.9),
        ("R4-mid-shelf", 10.0, 28.8, 35.8),
        ("R4-mid-shelf", 20.0, 27.0, 35.8 + 0.2 / 3.0),
        ("R4-mid-shelf", 40.0, 24.5, 36.0),
    ],
    ids=lambda v: str(v),
)
def test_tables_match_design_notes(name, depth_m, temperature_c, salinity_psu):
    archetype = region(name)
    (i,) = np.flatnonzero(archetype.depth_m == depth_m)
    assert_allclose(archetype.temperature_c[i], temperature_c, rtol=0.0, atol=1e-12)
    assert_allclose(archetype.salinity_psu[i], salinity_psu, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize(
    ("name", "n_nodes", "bottom_m"),
    [
        ("R1-offshore", 9, 1000.0),
        ("R2-gulf-stream", 6, 600.0),
        ("R3-shelf-break", 6, 200.0),
        ("R4-mid-shelf", 4, 40.0),
    ],
    ids=NAMES,
)
def test_node_depths(name, n_nodes, bottom_m):
    archetype = region(name)
    assert archetype.depth_m.size == n_nodes
    assert_allclose([archetype.depth_m[0], archetype.depth_m[-1]], [0.0, bottom_m], atol=0.0)


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_surface_speed_is_summer_teos10(name):
    archetype = region(name)
    expected = _gsw_speed(
        0.0,
        archetype.temperature_c[0],
        archetype.salinity_psu[0],
        latitude_deg=archetype.latitude_deg,
        longitude_deg=archetype.longitude_deg,
    )
    surface = archetype.profile().speed(0.0)
    # 28.8-29.0 °C, S 35.8-36.3: TEOS-10 gives 1543.6-1544.7 m/s.
    assert 1543.0 < expected < 1545.0
    assert 1535.0 < surface < 1550.0
    assert_allclose(surface, expected, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_speeds_match_gsw_and_mackenzie_at_every_node(name):
    archetype = region(name)
    speed = archetype.profile().speed_mps
    kwargs = {"latitude_deg": archetype.latitude_deg, "longitude_deg": archetype.longitude_deg}
    ts = (archetype.depth_m, archetype.temperature_c, archetype.salinity_psu)
    assert_allclose(speed, _gsw_speed(*ts, **kwargs), rtol=0.0, atol=1e-9)
    # An independent empirical formula: TEOS-10 and Mackenzie (1981) agree to
    # its quoted 0.07 m/s standard error; observed here within 0.08 m/s.
    assert_allclose(speed, _mackenzie_1981(*ts), rtol=0.0, atol=0.15)


# Bottoms below the archetype tables, within the regions' depth ranges.
BOTTOMS_M = {
    "R1-offshore": 1500.0,
    "R2-gulf-stream": 1000.0,
    "R3-shelf-break": 250.0,
    "R4-mid-shelf": 60.0,
}


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
@pytest.mark.parametrize("dz_m", [None, 5.0], ids=["nodes", "dz5"])
def test_speeds_are_physical(name, dz_m):
    speed = region(name).profile(bottom_m=BOTTOMS_M[name], dz_m=dz_m).speed_mps
    assert np.all(speed > 1485.0)
    assert np.all(speed < 1550.0)


@pytest.mark.parametrize("dz_m", [None, 1.0, 7.0], ids=["nodes", "dz1", "dz7"])
def test_shelf_break_speed_decreases_below_mixed_layer(dz_m):
    ssp = region("R3-shelf-break").profile(dz_m=dz_m)
    below = ssp.speed_mps[ssp.depth_m >= 20.0]
    assert np.all(np.diff(below) < 0.0)


def test_shelf_break_mixed_layer_rises_by_pressure_only():
    ssp = region("R3-shelf-break").profile()
    # Constant T/S over 0-20 m: only pressure acts, about +0.017 m/s per metre.
    assert_allclose(ssp.speed(20.0) - ssp.speed(0.0), 0.335, rtol=0.0, atol=0.01)


@pytest.mark.parametrize("dz_m", [None, 10.0], ids=["nodes", "dz10"])
def test_offshore_minimum_is_below_600_m(dz_m):
    ssp = region("R1-offshore").profile(dz_m=dz_m)
    deepest_minimum_m = ssp.depth_m[np.argmin(ssp.speed_mps)]
    assert deepest_minimum_m > 600.0
    assert_allclose(ssp.speed_mps.min(), 1489.13, rtol=0.0, atol=0.01)


def test_extension_keeps_temperature_salinity_constant():
    archetype = region("R4-mid-shelf")
    ssp = archetype.profile(bottom_m=55.0)
    assert_allclose(ssp.depth_m, [0.0, 10.0, 20.0, 40.0, 55.0], atol=0.0)
    expected = _gsw_speed(
        55.0,
        24.5,
        36.0,
        latitude_deg=archetype.latitude_deg,
        longitude_deg=archetype.longitude_deg,
    )
    assert_allclose(ssp.speed(55.0), expected, rtol=0.0, atol=1e-9)
    # Constant T/S: only pressure raises the speed below the last node.
    assert_allclose(ssp.speed(55.0) - ssp.speed(40.0), 15.0 * 0.0167, rtol=0.05)


def test_truncation_interpolates_temperature_salinity():
    archetype = region("R3-shelf-break")
    ssp = archetype.profile(bottom_m=150.0)
    assert_allclose(ssp.depth_m, [0.0, 20.0, 40.0, 60.0, 100.0, 150.0], atol=0.0)
    salinity = 36.3 - 0.4 * 90.0 / 140.0
    expected = _gsw_speed(
        150.0,
        16.5,
        salinity,
        latitude_deg=archetype.latitude_deg,
        longitude_deg=archetype.longitude_deg,
    )
    assert_allclose(ssp.speed(150.0), expected, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("bottom_m", "dz_m", "n_nodes", "last_step_m"),
    [(200.0, 10.0, 21, 10.0), (200.0, 30.0, 8, 20.0), (95.0, 1.0, 96, 1.0)],
    ids=["even", "remainder", "fine-truncated"],
)
def test_resampled_grid(bottom_m, dz_m, n_nodes, last_step_m):
    ssp = region("R3-shelf-break").profile(bottom_m=bottom_m, dz_m=dz_m)
    assert ssp.n_nodes == n_nodes
    assert_allclose(ssp.bottom_m, bottom_m, atol=0.0)
    assert_allclose(np.diff(ssp.depth_m)[:-1], dz_m, rtol=1e-12)
    assert_allclose(np.diff(ssp.depth_m)[-1], last_step_m, rtol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bottom_m": 0.0}, r"bottom_m = 0.0"),
        ({"bottom_m": float("nan")}, r"bottom_m = nan"),
        ({"dz_m": 0.0}, r"dz_m = 0.0"),
        ({"dz_m": -5.0}, r"dz_m = -5.0"),
    ],
    ids=["bottom-at-surface", "bottom-nan", "dz-zero", "dz-negative"],
)
def test_bad_profile_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        region("R2-gulf-stream").profile(**kwargs)


def test_unknown_region_lists_valid_names():
    with pytest.raises(ValueError, match=r"'R5'.*R1-offshore, R2-gulf-stream"):
        region("R5")


def test_imports_only_the_acoustics_layer():
    tree = ast.parse(Path(regions.__file__).read_text())
    modules = [node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)]
    modules += [
        a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names
    ]
    ours = [m for m in modules if m and m.split(".")[0] == "graphslam"]
    assert ours
    assert all(m.startswith("graphslam.acoustics") for m in ours)
