"""Launched rays (to a time, range or depth; sampled paths) against analytic media."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile
from graphslam.acoustics.raytrace import (
    atanh_ratio,
    invert,
    ray_path,
    segment_range_time,
    sinh_ratio,
    trace_to_depth,
    trace_to_range,
    trace_to_time,
    vertical_sine,
)

ISO = SoundSpeedProfile(depth_m=[0.0, 100.0, 700.0], speed_mps=[1500.0, 1500.0, 1500.0])


def _gradient_profile(c0, g, bottom=1000.0, n=11):
    z = np.linspace(0.0, bottom, n)
    return SoundSpeedProfile(depth_m=z, speed_mps=c0 + g * z)


def _arc(c0, g, zs, theta, z):
    """Analytic range and time from depth zs to z on the arc launched at theta (no turn)."""
    p = np.cos(theta) / (c0 + g * zs)
    s_a = np.sqrt(1 - (p * (c0 + g * zs)) ** 2)
    s_b = np.sqrt(1 - (p * (c0 + g * z)) ** 2)
    return (s_a - s_b) / (p * g), (np.arctanh(s_a) - np.arctanh(s_b)) / g


def test_isovelocity_straight_lines():
    theta = np.radians([-60.0, -30.0, -5.0, 5.0, 30.0])
    t = 0.05
    pt = trace_to_time(ISO, source_depth_m=300.0, elevation_rad=theta, time_s=t)
    assert_allclose(pt.range_m, 1500 * t * np.cos(theta), rtol=0, atol=1e-9)
    assert_allclose(pt.depth_m, 300.0 - 1500 * t * np.sin(theta), rtol=0, atol=1e-9)
    assert_allclose(pt.elevation_rad, theta, rtol=0, atol=1e-12)
    back = trace_to_range(ISO, source_depth_m=300.0, elevation_rad=theta, range_m=pt.range_m)
    assert_allclose(back.time_s, t, rtol=0, atol=1e-12)
    down = trace_to_depth(ISO, source_depth_m=300.0, elevation_rad=theta, depth_m=pt.depth_m)
    assert_allclose(down.range_m, pt.range_m, rtol=0, atol=1e-9)


@pytest.mark.parametrize("g", [0.05, -0.03, 1e-3, 0.5], ids=lambda g: f"g={g}")
def test_constant_gradient_to_depth_time_and_range_agree(g):
    c0, zs, theta = 1500.0, 100.0, np.radians(-40.0)
    ssp = _gradient_profile(c0, g, bottom=400.0 if abs(g) > 0.1 else 1000.0)
    z = 350.0
    r_exp, t_exp = _arc(c0, g, zs, theta, z)
    pt = trace_to_depth(ssp, source_depth_m=zs, elevation_rad=theta, depth_m=z)
    assert_allclose(pt.range_m, r_exp, rtol=1e-12)
    assert_allclose(pt.time_s, t_exp, rtol=1e-12)
    by_time = trace_to_time(ssp, source_depth_m=zs, elevation_rad=theta, time_s=t_exp)
    assert_allclose(by_time.depth_m, z, rtol=0, atol=1e-9)
    assert_allclose(by_time.range_m, r_exp, rtol=1e-12)
    by_range = trace_to_range(ssp, source_depth_m=zs, elevation_rad=theta, range_m=r_exp)
    assert_allclose(by_range.depth_m, z, rtol=0, atol=1e-9)
    assert_allclose(by_range.time_s, t_exp, rtol=1e-12)


def test_turning_ray_passes_its_vertex_and_returns():
    """c increases with depth: a downward ray turns at c = 1/p and climbs back symmetrically."""
    c0, g, zs, theta = 1500.0, 0.05, 100.0, -0.2
    ssp = _gradient_profile(c0, g)
    p = np.cos(theta) / (c0 + g * zs)
    z_vertex = (1 / p - c0) / g
    r_vertex = np.sin(-theta) / (p * g)
    at_vertex = trace_to_range(ssp, source_depth_m=zs, elevation_rad=theta, range_m=r_vertex)
    assert_allclose(at_vertex.depth_m, z_vertex, rtol=0, atol=1e-9)
    assert_allclose(at_vertex.elevation_rad, 0.0, rtol=0, atol=1e-12)
    back = trace_to_range(ssp, source_depth_m=zs, elevation_rad=theta, range_m=2 * r_vertex)
    assert_allclose(back.depth_m, zs, rtol=0, atol=1e-9)
    assert_allclose(back.elevation_rad, -theta, rtol=0, atol=1e-12)
    # The time to climb back equals the time to descend.
    t_half = at_vertex.time_s
    again = trace_to_time(ssp, source_depth_m=zs, elevation_rad=theta, time_s=2 * t_half)
    assert_allclose(again.range_m, 2 * r_vertex, rtol=1e-12)


def test_horizontal_launch_bends_toward_the_slower_side():
    """c increasing with depth bends a level ray up: after range r it has risen r²/(2R)."""
    c0, g, zs = 1500.0, 0.05, 300.0
    ssp = _gradient_profile(c0, g)
    radius = (c0 + g * zs) / g
    r = 500.0
    pt = trace_to_range(ssp, source_depth_m=zs, elevation_rad=0.0, range_m=r)
    rise = radius - np.sqrt(radius**2 - r**2)
    assert_allclose(pt.depth_m, zs - rise, rtol=0, atol=1e-9)


@pytest.mark.parametrize("g", [1e-13, 1e-10, -1e-8], ids=lambda g: f"g={g:g}")
def test_vanishing_gradient_walker_is_straight(g):
    ssp = _gradient_profile(1500.0, g, bottom=700.0, n=8)
    theta = np.radians(-20.0)
    pt = trace_to_time(ssp, source_depth_m=50.0, elevation_rad=theta, time_s=0.3)
    # First-order effect of g on the position is below 1 µm for these g.
    assert_allclose(pt.range_m, 450.0 * np.cos(theta), rtol=0, atol=1e-5)
    assert_allclose(pt.depth_m, 50.0 + 450.0 * np.sin(-theta), rtol=0, atol=1e-5)


def test_ray_leaving_the_profile_is_nan():
    pt = trace_to_time(ISO, source_depth_m=600.0, elevation_rad=np.radians(-45.0), time_s=1.0)
    assert np.isnan(pt.range_m)
    assert np.isnan(pt.depth_m)
    up = trace_to_depth(ISO, source_depth_m=50.0, elevation_rad=np.radians(-10.0), depth_m=10.0)
    assert np.isnan(up.range_m)


def test_inputs_broadcast_and_keep_shape():
    theta = np.radians(np.linspace(-30, 0, 31))[:, None]
    times = np.array([0.1, 0.2, 0.4])[None, :]
    r, z = invert(ISO, source_depth_m=60.0, two_way_time_s=2 * times, elevation_rad=theta)
    assert r.shape == z.shape == (31, 3)
    ok = np.isfinite(r)
    assert ok.sum() > 80
    assert_allclose(np.hypot(r, z - 60.0)[ok], (1500 * times + 0 * theta)[ok], rtol=1e-12)


def test_ray_path_lies_on_its_circle():
    c0, g, zs, theta = 1500.0, -0.04, 80.0, np.radians(2.0)
    ssp = _gradient_profile(c0, g)
    path = ray_path(ssp, source_depth_m=zs, elevation_rad=theta, max_range_m=3000.0, n_points=50)
    p = np.cos(theta) / (c0 + g * zs)
    radius = 1 / (p * abs(g))
    # Centre on the depth where c = 0 (far below for g < 0), under the vertex.
    z0 = -c0 / g
    x_c = np.sin(theta) / (p * abs(g))
    assert_allclose(np.hypot(path.range_m - x_c, path.depth_m - z0), radius, rtol=1e-12)
    assert path.range_m[-1] == pytest.approx(3000.0, abs=1e-6)
    assert not path.left_profile


def test_ray_path_stops_where_the_ray_leaves():
    path = ray_path(ISO, source_depth_m=600.0, elevation_rad=np.radians(-45.0), max_time_s=1.0)
    assert path.left_profile
    assert_allclose(path.depth_m[-1], 700.0, atol=1e-6)


def test_ray_path_needs_one_limit():
    with pytest.raises(ValueError, match="exactly one"):
        ray_path(ISO, source_depth_m=10.0, elevation_rad=0.1)


# -- kernels --------------------------------------------------------------------


def test_ratio_helpers_are_exact_near_zero():
    x = np.array([0.0, 1e-12, 1e-5, 9.9e-5, 1.01e-4, 0.3, 0.9])
    safe = np.where(x == 0, 0.5, x)
    assert_allclose(atanh_ratio(x), np.where(x == 0, 1.0, np.arctanh(safe) / safe), rtol=1e-15)
    assert_allclose(sinh_ratio(x), np.where(x == 0, 1.0, np.sinh(safe) / safe), rtol=1e-15)


@pytest.mark.parametrize("g", [0.0, 1e-12, 1e-6, 1e-3, 0.1, 2.0], ids=lambda g: f"g={g:g}")
def test_segment_kernel_matches_quadrature(g):
    """Closed forms for one layer against scipy quadrature of Snell's integrals."""
    from scipy.integrate import quad

    p, c_a, dz = 1 / 1560.0, 1500.0, 25.0
    c_b = c_a + g * dz

    def s(z):
        return np.sqrt(1 - (p * (c_a + g * z)) ** 2)

    r_q = quad(lambda z: p * (c_a + g * z) / s(z), 0, dz, epsabs=0, epsrel=2e-14)[0]
    t_q = quad(lambda z: 1 / ((c_a + g * z) * s(z)), 0, dz, epsabs=0, epsrel=2e-14)[0]
    dp_q = quad(lambda z: (c_a + g * z) / s(z) ** 3, 0, dz, epsabs=0, epsrel=2e-14)[0]
    r, t, dp = segment_range_time(p, c_a, c_b, vertical_sine(p, c_a), vertical_sine(p, c_b), dz)
    assert_allclose([r, t, dp], [r_q, t_q, dp_q], rtol=1e-12)


def test_surface_reflection_mirrors_the_ray():
    """Isovelocity: the reflected ray is the straight line to the mirror image of the point."""
    theta = np.radians(20.0)
    zs, t = 50.0, 0.2
    pt = trace_to_time(ISO, source_depth_m=zs, elevation_rad=theta, time_s=t,
                       reflect_surface=True)
    path = 1500.0 * t
    assert_allclose(pt.range_m, path * np.cos(theta), rtol=1e-12)
    # Unfolded depth zs - path sin θ is negative: its mirror is the real depth.
    assert_allclose(pt.depth_m, abs(zs - path * np.sin(theta)), rtol=1e-12)
    assert pt.elevation_rad < 0
    lost = trace_to_time(ISO, source_depth_m=zs, elevation_rad=theta, time_s=t)
    assert np.isnan(lost.range_m)


def test_surface_reflection_needs_a_surface():
    ssp = SoundSpeedProfile(depth_m=[5.0, 100.0], speed_mps=[1500.0, 1500.0])
    with pytest.raises(ValueError, match="starting at the surface"):
        trace_to_time(ssp, source_depth_m=50.0, elevation_rad=0.1, time_s=0.1,
                      reflect_surface=True)
