"""Closed-form eigenrays against the independent ODE reference on random profiles.

The reference (``tests/reference_raytrace.py``) integrates the ray equations
with scipy's DOP853 and shares no code with the package. The fast tests
shoot the reference at each launch angle the closed forms found and check
that it lands on the target; the slow ones run the reference's own full
angle scan and compare the NUMBER of eigenrays and every ray.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile, eigenrays

sys.path.insert(0, str(Path(__file__).parent))
import reference_raytrace as ref  # noqa: E402


def _thermocline_profile(rng, bottom=400.0):
    """Summer-like profiles with random mixed layer, thermocline and ducts."""
    n = int(rng.integers(8, 16))
    z = np.concatenate([[0.0], np.sort(rng.uniform(3.0, bottom - 3.0, n - 2)), [bottom]])
    c = 1500.0 + np.cumsum(rng.normal(0.0, 4.0, n))
    return SoundSpeedProfile(depth_m=z, speed_mps=c)


def _cases(seed, n_targets):
    rng = np.random.default_rng(seed)
    ssp = _thermocline_profile(rng)
    zs = float(rng.uniform(20.0, 80.0))
    zt = rng.uniform(30.0, 390.0, n_targets)
    r = rng.uniform(300.0, 3000.0, n_targets)
    return ssp, zs, zt, r


@pytest.mark.parametrize("seed", range(5), ids=lambda s: f"seed{s}")
def test_reference_rays_land_on_the_target(seed):
    ssp, zs, zt, r = _cases(seed, 6)
    n_rays = 0
    for z_t, r_t in zip(zt, r, strict=True):
        for ray in eigenrays(ssp, source_depth_m=zs, target_depth_m=z_t, range_m=r_t):
            crossings = ref.crossings_ode(ssp.depth_m, ssp.speed_mps, zs,
                                          ray.launch_elevation_rad, z_t, max_range_m=r_t + 50)
            hit = min(crossings, key=lambda c: abs(c.range_m - r_t))
            # 1 mm in range is well under 1 µrad in launch angle here (dR/dθ > 1 km/rad).
            assert abs(hit.range_m - r_t) < 1e-3
            assert abs(hit.time_s - ray.travel_time_s) < 1e-7
            assert abs(hit.arrival_elevation_rad - ray.arrival_elevation_rad) < 1e-6
            n_rays += 1
    assert n_rays >= 3


def _compare_with_scan(ssp, zs, zt, r):
    mine = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)
    theirs = ref.eigenrays_ode(ssp.depth_m, ssp.speed_mps, zs, zt, r)
    assert len(mine) == len(theirs), (
        f"closed forms {[round(np.degrees(m.launch_elevation_rad), 4) for m in mine]} deg vs "
        f"reference {[round(np.degrees(t['launch_elevation_rad']), 4) for t in theirs]} deg"
    )
    mine = sorted(mine, key=lambda m: m.launch_elevation_rad)
    theirs = sorted(theirs, key=lambda t: t["launch_elevation_rad"])
    assert_allclose([m.travel_time_s for m in mine], [t["travel_time_s"] for t in theirs],
                    rtol=0, atol=1e-7)
    assert_allclose([m.launch_elevation_rad for m in mine],
                    [t["launch_elevation_rad"] for t in theirs], rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8), ids=lambda s: f"seed{s}")
def test_same_eigenrays_as_the_reference_scan(seed):
    ssp, zs, zt, r = _cases(100 + seed, 2)
    for z_t, r_t in zip(zt, r, strict=True):
        _compare_with_scan(ssp, zs, float(z_t), float(r_t))


@pytest.mark.slow
def test_design_case_count_matches_reference_scan():
    ssp = SoundSpeedProfile(
        depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
        speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
    )
    _compare_with_scan(ssp, 60.0, 207.6, 1852.0)
