"""Checks of the numerical reference tracer against analytic ray theory.

The analytic answers are written out here, independent of both the reference
module and the package: straight lines in isovelocity water, circular arcs in
a constant gradient c = c0 + g z (centre at the depth where c = 0, radius
1/(p |g|)), and the three-eigenray shelf-break case of DESIGN.md (a BELLHOP
result).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import reference_raytrace as rr
from numpy.testing import assert_allclose

from graphslam.acoustics.ssp import SoundSpeedProfile

C_ISO = 1500.0
ISO_DEPTHS = [0.0, 50.0, 120.0, 300.0, 500.0]


def _iso():
    return ISO_DEPTHS, [C_ISO] * len(ISO_DEPTHS)


def _gradient_profile(c0, g, depths=(0.0, 150.0, 400.0, 1000.0, 2000.0)):
    """c = c0 + g z sampled at a few nodes (the kinks are fictitious: restarts are tested)."""
    z = np.asarray(depths, dtype=float)
    return z, c0 + g * z


def _one_minus_pc(c0, g, zs, theta, zz):
    """1 - p c(z) with p = cos(theta)/c(zs), without cancellation for small theta."""
    cs = c0 + g * zs
    cz = c0 + g * zz
    return (-g * (zz - zs) + 2.0 * math.sin(0.5 * theta) ** 2 * cz) / cs


def _gradient_crossings(c0, g, zs, theta, zt, z_top, z_bot):
    """Analytic crossings of depth zt by a ray in c = c0 + g z.

    The ray is an arc of radius R = 1/(p |g|) about a centre at the depth where
    c = 0. Measure position along it by sigma = sin(phi), phi being the angle
    from the vertex as seen from the centre (negative before the vertex): the
    horizontal offset from the vertex is R sigma, |sin theta| = |sigma|, and
    dt = R dphi / c = dphi / (|g| cos phi) integrates to t = atanh(sigma) / |g|.
    The elevation is asin(sigma) when g > 0 (vertex is the deepest point) and
    -asin(sigma) when g < 0 (vertex is the shallowest).
    """
    cs = c0 + g * zs
    p = math.cos(theta) / cs
    big_r = 1.0 / (p * abs(g))

    def s_at(zz):
        w = _one_minus_pc(c0, g, zs, theta, zz)
        return math.sqrt(max(w, 0.0) * (2.0 - w))

    toward_vertex = (g > 0.0) == (theta < 0.0)
    sig_s = -s_at(zs) if toward_vertex else s_at(zs)
    z_vertex = (1.0 / p - c0) / g
    out = []
    for sig in sorted({-s_at(zt), s_at(zt)}):
        if sig <= sig_s:
            continue  # behind the source
        if sig > 0.0 and sig_s < 0.0 and not z_top < z_vertex < z_bot:
            continue  # would need a vertex outside the profile
        rng = big_r * (sig - sig_s)
        tim = (math.atanh(sig) - math.atanh(sig_s)) / abs(g)
        elev = math.asin(sig) if g > 0.0 else -math.asin(sig)
        out.append((rng, tim, elev))
    return out, z_vertex, big_r * (0.0 - sig_s)


def _gradient_eigenray(c0, g, zs, zt, r):
    """The single arc through source (0, zs) and target (r, zt) with its centre where c = 0."""
    zc = -c0 / g
    rc = (r**2 + (zt - zc) ** 2 - (zs - zc) ** 2) / (2.0 * r)
    big_r = math.hypot(rc, zs - zc)
    sig_s, sig_t = -rc / big_r, (r - rc) / big_r
    sign = 1.0 if g > 0.0 else -1.0
    return {
        "travel_time_s": (math.atanh(sig_t) - math.atanh(sig_s)) / abs(g),
        "launch_elevation_rad": sign * math.asin(sig_s),
        "arrival_elevation_rad": sign * math.asin(sig_t),
        "vertex_depth_m": zc + sign * big_r,
        "turns": 0.0 < rc < r,
    }


# -- isovelocity ------------------------------------------------------------


@pytest.mark.parametrize(
    ("theta_deg", "zt"),
    [
        (-60.0, 450.0),
        (-10.0, 450.0),
        (-0.5, 210.0),
        (30.0, 20.0),
        (5.0, 120.0),
        (-20.0, 500.0),
        (40.0, 0.0),
    ],
    ids=["steep-down", "down", "grazing-down", "up", "up-to-node", "to-bottom", "to-surface"],
)
def test_isovelocity_crossing_is_straight_line(theta_deg, zt):
    z, c = _iso()
    zs, th = 200.0, math.radians(theta_deg)
    (cr,) = rr.crossings_ode(z, c, zs, th, zt, max_range_m=1.0e5)
    dz = abs(zt - zs)
    assert_allclose(cr.range_m, dz / math.tan(abs(th)), rtol=0.0, atol=1e-6)
    assert_allclose(cr.time_s, math.hypot(dz, dz / math.tan(abs(th))) / C_ISO, rtol=1e-10)
    assert_allclose(cr.arrival_elevation_rad, th, rtol=0.0, atol=1e-12)


def test_isovelocity_path_is_a_line_and_stops_at_surface():
    z, c = _iso()
    zs, th = 200.0, math.radians(12.0)
    ray = rr.trace_ode(z, c, zs, th)
    assert ray.exit == "surface"
    assert_allclose(ray.depth_m, zs - ray.range_m * math.tan(th), rtol=0.0, atol=1e-8)
    assert_allclose(ray.range_m[-1], zs / math.tan(th), rtol=0.0, atol=1e-6)
    assert_allclose(ray.time_s[-1], zs / math.sin(th) / C_ISO, rtol=1e-10)
    assert ray.turning_points.shape == (0, 3)


def test_isovelocity_horizontal_ray_on_a_node_runs_to_max_range():
    z, c = _iso()
    ray = rr.trace_ode(z, c, 120.0, 0.0, max_range_m=3000.0)
    assert ray.exit == "max_range"
    assert_allclose(ray.depth_m, 120.0, rtol=0.0, atol=0.0)
    assert_allclose(ray.range_m[-1], 3000.0, rtol=0.0, atol=1e-9)
    assert_allclose(ray.time_s[-1], 2.0, rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"source_depth_m": 600.0, "elevation_rad": 0.1}, "source_depth_m 600.0 m is outside"),
        ({"source_depth_m": 100.0, "elevation_rad": 0.5 * math.pi}, "strictly within"),
    ],
    ids=["source-below-profile", "vertical"],
)
def test_trace_rejects_bad_input(kwargs, match):
    z, c = _iso()
    with pytest.raises(ValueError, match=match):
        rr.trace_ode(z, c, **kwargs)


def test_horizontal_ray_at_a_speed_minimum_node_is_trapped():
    ray = rr.trace_ode(
        [0.0, 100.0, 200.0], [1510.0, 1490.0, 1500.0], 100.0, 0.0, max_range_m=1000.0
    )
    assert ray.exit == "trapped"
    assert_allclose(ray.depth_m, 100.0, rtol=0.0, atol=0.0)


# -- constant gradient ------------------------------------------------------

GRADIENT_CASES = {
    # name: (c0 m/s, g 1/s, source m, launch elevation rad, target m)
    "g+down-turns": (1500.0, 0.05, 200.0, math.radians(-10.0), 400.0),
    "g+down-turns-target-above": (1500.0, 0.05, 300.0, math.radians(-3.0), 250.0),
    "g+up-monotone": (1500.0, 0.05, 900.0, math.radians(20.0), 100.0),
    "g-up-turns": (1600.0, -0.05, 500.0, math.radians(10.0), 300.0),
    "g-down-monotone": (1600.0, -0.05, 100.0, math.radians(-25.0), 1900.0),
    "g-shallow-down": (1600.0, -0.05, 50.0, math.radians(-2.0), 1200.0),
    "g-small": (1500.0, 1.0e-4, 100.0, math.radians(-1.0), 1500.0),
    "g+near-horizontal": (1500.0, 0.05, 500.0, -1.0e-4, 500.0001),
    "g-near-horizontal-up": (1600.0, -0.05, 150.0, 1.0e-4, 150.0),
}


@pytest.mark.parametrize("case", list(GRADIENT_CASES.values()), ids=list(GRADIENT_CASES))
def test_constant_gradient_crossings_match_circular_arcs(case):
    c0, g, zs, th, zt = case
    z, c = _gradient_profile(c0, g)
    expected, _, _ = _gradient_crossings(c0, g, zs, th, zt, z[0], z[-1])
    got = rr.crossings_ode(z, c, zs, th, zt, max_range_m=1.0e5)
    assert len(got) == len(expected)
    assert len(got) >= 1
    for cr, (rng, tim, elev) in zip(got, expected, strict=True):
        assert_allclose(cr.range_m, rng, rtol=0.0, atol=1e-6)
        assert_allclose(cr.time_s, tim, rtol=1e-9)
        assert_allclose(cr.arrival_elevation_rad, elev, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("c0", "g", "zs", "theta_deg"),
    [(1500.0, 0.05, 200.0, -10.0), (1600.0, -0.05, 500.0, 10.0)],
    ids=["g+", "g-"],
)
def test_constant_gradient_path_lies_on_circle(c0, g, zs, theta_deg):
    z, c = _gradient_profile(c0, g)
    th = math.radians(theta_deg)
    ray = rr.trace_ode(z, c, zs, th, max_range_m=8000.0)
    assert ray.exit == "max_range"
    _, z_vertex, r_vertex = _gradient_crossings(c0, g, zs, th, zs, z[0], z[-1])
    p = math.cos(th) / (c0 + g * zs)
    radius, zc = 1.0 / (p * abs(g)), -c0 / g
    dist = np.hypot(ray.range_m - r_vertex, ray.depth_m - zc)
    assert_allclose(dist, radius, rtol=0.0, atol=1e-6)
    assert ray.turning_points.shape == (1, 3)
    assert_allclose(ray.turning_points[0, :2], [r_vertex, z_vertex], rtol=0.0, atol=1e-6)
    assert ray.invariant_error < 1e-11
    assert_allclose(ray.ray_parameter_spm, p, rtol=1e-15)


# -- quadrature cross-checks ------------------------------------------------


@pytest.mark.parametrize(
    ("c0", "g", "zs", "theta_deg", "zt"),
    [
        (1500.0, 0.05, 200.0, -10.0, 400.0),
        (1600.0, -0.05, 100.0, -25.0, 1900.0),
        (1500.0, 1.0e-6, 100.0, -0.3, 1500.0),
    ],
    ids=["g+", "g-", "g-tiny"],
)
def test_quadrature_matches_gradient_formulas(c0, g, zs, theta_deg, zt):
    z, c = _gradient_profile(c0, g)
    th = math.radians(theta_deg)
    crossings, _, _ = _gradient_crossings(c0, g, zs, th, zt, z[0], z[-1])
    rng, tim, _ = crossings[0]
    got = rr.range_time_quad(z, c, math.cos(th) / (c0 + g * zs), zs, zt)
    assert_allclose(got, (rng, tim), rtol=1e-11)


def test_quadrature_to_a_vertex_matches_gradient_formulas():
    c0, g, zs, th = 1500.0, 0.05, 200.0, math.radians(-10.0)
    z, c = _gradient_profile(c0, g)
    _, z_vertex, r_vertex = _gradient_crossings(c0, g, zs, th, zs, z[0], z[-1])
    p = math.cos(th) / (c0 + g * zs)
    sig_s = math.sin(th)
    rng, tim = rr.range_time_quad(z, c, p, zs, z_vertex, to_vertex=True)
    assert_allclose(rng, r_vertex, rtol=1e-11)
    assert_allclose(tim, -math.atanh(sig_s) / g, rtol=1e-11)


def _random_profile(rng, *, increasing):
    depths = np.concatenate([[0.0], np.sort(rng.uniform(5.0, 395.0, 8)), [400.0]])
    if increasing:
        speeds = 1480.0 + np.concatenate([[0.0], np.cumsum(rng.uniform(0.5, 6.0, 9))])
    else:
        speeds = rng.uniform(1480.0, 1540.0, depths.size)
    return depths, speeds


def test_ode_matches_quadrature_on_random_profile():
    depths, speeds = _random_profile(np.random.default_rng(20240611), increasing=False)
    zs, zt, th = 20.0, 380.0, math.radians(-35.0)
    p = math.cos(th) / np.interp(zs, depths, speeds)
    (cr,) = rr.crossings_ode(depths, speeds, zs, th, zt, max_range_m=1.0e4)
    rng, tim = rr.range_time_quad(depths, speeds, p, zs, zt)
    assert_allclose(cr.range_m, rng, rtol=0.0, atol=1e-6)
    assert_allclose(cr.time_s, tim, rtol=1e-10)
    ct = np.interp(zt, depths, speeds)
    assert_allclose(cr.arrival_elevation_rad, -math.acos(p * ct), rtol=0.0, atol=1e-9)


def test_ode_matches_quadrature_through_a_vertex_on_random_profile():
    depths, speeds = _random_profile(np.random.default_rng(7), increasing=True)
    zs, zt, th = 10.0, 60.0, math.radians(-7.0)
    p = math.cos(th) / np.interp(zs, depths, speeds)
    z_vertex = float(np.interp(1.0 / p, speeds, depths))  # c increases with depth
    assert zt < z_vertex < depths[-1]
    got = rr.crossings_ode(depths, speeds, zs, th, zt, max_range_m=1.0e5)
    r1, t1 = rr.range_time_quad(depths, speeds, p, zs, zt)
    rv, tv = rr.range_time_quad(depths, speeds, p, zs, z_vertex, to_vertex=True)
    rb, tb = rr.range_time_quad(depths, speeds, p, zt, z_vertex, to_vertex=True)
    assert len(got) == 2
    assert_allclose([got[0].range_m, got[1].range_m], [r1, rv + rb], rtol=0.0, atol=1e-6)
    assert_allclose([got[0].time_s, got[1].time_s], [t1, tv + tb], rtol=1e-10)
    ray = rr.trace_ode(depths, speeds, zs, th, max_range_m=got[1].range_m)
    assert_allclose(ray.turning_points[0, :2], [rv, z_vertex], rtol=0.0, atol=1e-6)


def test_quadrature_refuses_a_turning_leg():
    with pytest.raises(ValueError, match="turns inside the leg"):
        rr.range_time_quad([0.0, 100.0], [1500.0, 1510.0], 1.0 / 1505.0, 0.0, 100.0)


# -- eigenrays ----------------------------------------------------------------


def test_eigenray_isovelocity_is_the_straight_line():
    z, c = _iso()
    zs, zt, r = 100.0, 400.0, 900.0
    rays = rr.eigenrays_ode(z, c, zs, zt, r, n_angles=91, n_near_horizontal=3)
    assert len(rays) == 1
    (ray,) = rays
    assert_allclose(ray["launch_elevation_rad"], -math.atan2(zt - zs, r), rtol=0.0, atol=1e-11)
    assert_allclose(ray["travel_time_s"], math.hypot(zt - zs, r) / C_ISO, rtol=1e-10)
    assert ray["crossing_index"] == 0


@pytest.mark.parametrize(
    ("c0", "g", "zs", "zt", "r"),
    [
        (1500.0, 0.05, 200.0, 300.0, 4000.0),
        (1600.0, -0.05, 800.0, 600.0, 5000.0),
        (1500.0, 0.05, 200.0, 900.0, 1500.0),
    ],
    ids=["g+turning", "g-turning", "g+direct"],
)
def test_eigenray_constant_gradient_is_the_unique_arc(c0, g, zs, zt, r):
    z, c = _gradient_profile(c0, g)
    want = _gradient_eigenray(c0, g, zs, zt, r)
    if want["turns"]:
        assert z[0] < want["vertex_depth_m"] < z[-1]
    rays = rr.eigenrays_ode(z, c, zs, zt, r, n_angles=91, n_near_horizontal=3)
    assert len(rays) == 1
    (ray,) = rays
    assert_allclose(ray["launch_elevation_rad"], want["launch_elevation_rad"], rtol=0.0, atol=1e-9)
    assert_allclose(
        ray["arrival_elevation_rad"], want["arrival_elevation_rad"], rtol=0.0, atol=1e-9
    )
    assert_allclose(ray["travel_time_s"], want["travel_time_s"], rtol=1e-9)


# DESIGN.md test profile (summer, shelf break), checked against BELLHOP.
SHELF = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
    source="DESIGN.md summer shelf break",
)
SHELF_SOURCE_M, SHELF_TARGET_M, SHELF_RANGE_M = 60.0, 207.6, 1852.0
# (one-way time s, launch elevation deg, tolerance on the angle deg), by travel time.
SHELF_EIGENRAYS = [(1.234036, 11.52, 0.01), (1.237134, 0.0056, 0.0005), (1.237263, 5.58, 0.01)]


def _check_shelf(rays):
    assert len(rays) == 3
    for ray, (t_want, deg_want, deg_tol) in zip(rays, SHELF_EIGENRAYS, strict=True):
        assert_allclose(ray["travel_time_s"], t_want, rtol=0.0, atol=1e-6)
        assert_allclose(math.degrees(ray["launch_elevation_rad"]), deg_want, rtol=0.0, atol=deg_tol)
        assert ray["crossing_index"] == 0
        assert ray["n_turns"] == 1
        # Independent check by quadrature: up from the source to the vertex, down to the target.
        p = math.cos(ray["launch_elevation_rad"]) / float(SHELF.speed(SHELF_SOURCE_M))
        z_vertex = float(np.interp(1.0 / p, SHELF.speed_mps[::-1], SHELF.depth_m[::-1]))
        r_up, t_up = rr.range_time_quad(
            SHELF.depth_m, SHELF.speed_mps, p, SHELF_SOURCE_M, z_vertex, to_vertex=True
        )
        r_dn, t_dn = rr.range_time_quad(
            SHELF.depth_m, SHELF.speed_mps, p, SHELF_TARGET_M, z_vertex, to_vertex=True
        )
        assert_allclose(r_up + r_dn, SHELF_RANGE_M, rtol=0.0, atol=1e-6)
        assert_allclose(t_up + t_dn, ray["travel_time_s"], rtol=1e-10)


def test_shelf_break_three_eigenrays_in_known_windows():
    windows = [
        np.radians(np.linspace(a, b, 6)) for a, b in [(0.0, 0.25), (5.5, 5.75), (11.5, 11.7)]
    ]
    rays = rr.eigenrays_ode(
        SHELF.depth_m,
        SHELF.speed_mps,
        SHELF_SOURCE_M,
        SHELF_TARGET_M,
        SHELF_RANGE_M,
        launch_angles_rad=np.concatenate(windows),
    )
    _check_shelf(rays)


@pytest.mark.slow
def test_shelf_break_full_scan_finds_exactly_three_eigenrays():
    t0 = time.perf_counter()
    rays = rr.eigenrays_ode(
        SHELF.depth_m, SHELF.speed_mps, SHELF_SOURCE_M, SHELF_TARGET_M, SHELF_RANGE_M
    )
    assert time.perf_counter() - t0 < 120.0
    _check_shelf(rays)
