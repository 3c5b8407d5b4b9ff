"""Eigenrays against analytic answers, finite differences and the design's checked case."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile
from graphslam.acoustics.eigenray import eigenrays, eigenrays_many
from graphslam.acoustics.raytrace import invert

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)


def test_design_three_eigenray_case():
    """DESIGN.md: three reflection-free eigenrays, all launched upward (checked with BELLHOP)."""
    rays = eigenrays(SUMMER, source_depth_m=60.0, target_depth_m=207.6, range_m=1852.0)
    assert len(rays) == 3
    assert_allclose([r.travel_time_s for r in rays], [1.234036, 1.237134, 1.237263], atol=5e-7)
    launch_deg = np.degrees([r.launch_elevation_rad for r in rays])
    # Quoted to the digits given: 11.52, 0.0056 and 5.58 degrees.
    assert_allclose(launch_deg[[0, 2]], [11.52, 5.58], rtol=0, atol=5e-3)
    assert round(launch_deg[1], 4) == 0.0056
    assert all(r.launched_up and r.kind == "turning-above" for r in rays)
    # All arrive going down at the bottom point.
    assert all(r.arrival_elevation_rad < 0 for r in rays)


def test_fan_of_0_to_minus_30_misses_the_main_eigenray():
    """The seed's fan (0 to -30 deg) contains none of the case's eigenrays."""
    rays = eigenrays(SUMMER, source_depth_m=60.0, target_depth_m=207.6, range_m=1852.0)
    assert not any(-np.radians(30) <= r.launch_elevation_rad <= 0 for r in rays)


# -- analytic media ---------------------------------------------------------


def _layers(c0, g, bottom=1200.0, n=13):
    z = np.linspace(0.0, bottom, n)
    return SoundSpeedProfile(depth_m=z, speed_mps=c0 + g * z)


@pytest.mark.parametrize(
    ("zs", "zt", "r"),
    [(50.0, 200.0, 1000.0), (300.0, 40.0, 2500.0), (100.0, 100.5, 800.0), (10.0, 900.0, 300.0)],
    ids=["down", "up", "nearly-level", "steep"],
)
def test_isovelocity_straight_line(zs, zt, r):
    ssp = SoundSpeedProfile(depth_m=[0.0, 500.0, 1200.0], speed_mps=[1500.0, 1500.0, 1500.0])
    (ray,) = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r, derivatives=True)
    slant = np.hypot(r, zt - zs)
    assert_allclose(ray.travel_time_s, slant / 1500.0, rtol=0, atol=1e-9)
    assert_allclose(ray.launch_elevation_rad, -np.arctan2(zt - zs, r), rtol=0, atol=1e-9)
    assert_allclose(ray.arrival_elevation_rad, -np.arctan2(zt - zs, r), rtol=0, atol=1e-9)
    assert ray.kind == "direct"
    assert_allclose(ray.d_time_d_range, r / slant / 1500.0, rtol=1e-9)
    assert_allclose(ray.d_time_d_target_depth, (zt - zs) / slant / 1500.0, rtol=1e-9, atol=1e-15)
    # Fermat: dT/dc for a uniform increase of speed is -T/c.
    assert_allclose(ray.d_time_d_speed.sum(), -ray.travel_time_s / 1500.0, rtol=1e-9)


def _circle_eigenray(c0, g, zs, zt, r):
    """The unique eigenray in c = c0 + g z: an arc centred on the depth z0 where c = 0.

    Factored so that it stays exact for tiny g: sines come from the geometry
    (|sin θ| = horizontal distance to the centre / radius), not from 1 - p²c².
    """
    z0 = -c0 / g
    xc = (r * r + (zt - zs) * (zt + zs - 2 * z0)) / (2 * r)
    radius = np.hypot(xc, zs - z0)
    s_s = abs(xc) / radius
    s_t = abs(r - xc) / radius
    turns = 0.0 < xc < r
    if turns:
        time = (np.arctanh(s_s) + np.arctanh(s_t)) / abs(g)
    else:
        time = abs(np.arctanh(s_s) - np.arctanh(s_t)) / abs(g)
    launch = -np.sign(g) * np.arctan2(xc, abs(zs - z0))
    return time, launch, turns


@pytest.mark.parametrize("g", [0.017, -0.05, 0.2, -0.15, 1e-3, -1e-4], ids=lambda g: f"g={g}")
@pytest.mark.parametrize(
    ("zs", "zt", "r"),
    [(60.0, 210.0, 1852.0), (400.0, 100.0, 2000.0), (100.0, 300.0, 400.0)],
    ids=["down-1nmi", "up-2km", "down-short"],
)
def test_constant_gradient_circular_arcs(g, zs, zt, r):
    c0 = 1480.0 if g > 0 else 1620.0
    ssp = _layers(c0, g, bottom=600.0)
    time, launch, turns = _circle_eigenray(c0, g, zs, zt, r)
    rays = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)
    # Exactly one circle through both points is centred on the line c = 0.
    assert len(rays) == 1
    assert_allclose(rays[0].travel_time_s, time, rtol=0, atol=1e-9)
    assert_allclose(rays[0].launch_elevation_rad, launch, rtol=0, atol=1e-9)
    assert (rays[0].n_turns == 1) == turns


@pytest.mark.parametrize("g", [1.0, -1.0], ids=["g=+1", "g=-1"])
def test_strong_thermocline_gradient(g):
    """|g| = 1 /s over 100 m: rays of radius ~1.5 km, several layers crossed."""
    c0 = 1480.0 if g > 0 else 1620.0
    ssp = _layers(c0, g, bottom=100.0, n=7)
    zs, zt, r = 20.0, 90.0, 300.0
    time, launch, turns = _circle_eigenray(c0, g, zs, zt, r)
    rays = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)
    assert len(rays) == 1
    assert_allclose(rays[0].travel_time_s, time, rtol=0, atol=1e-9)
    assert_allclose(rays[0].launch_elevation_rad, launch, rtol=0, atol=1e-9)


@pytest.mark.parametrize("g", [0.0, 1e-14, 1e-11, 1e-8, 1e-6, -1e-7], ids=lambda g: f"g={g:g}")
def test_vanishing_gradient_is_stable(g):
    """As g -> 0 the closed forms must tend to the straight line without cancellation.

    Reference: the straight ray plus Fermat's first-order correction
    -∫ δc / c0² ds, exact to O(g²) (≈ 1e-17 s here).
    """
    c0, zs, zt, r = 1500.0, 50.0, 250.0, 1500.0
    ssp = _layers(c0, g, bottom=400.0, n=9)
    (ray,) = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)
    slant = np.hypot(r, zt - zs)
    mean_dc = g * 0.5 * (zs + zt)
    expected = slant / c0 - slant * mean_dc / c0**2
    assert_allclose(ray.travel_time_s, expected, rtol=0, atol=1e-12)
    launch = -np.arctan2(zt - zs, r) if g == 0 else _circle_eigenray(c0, g, zs, zt, r)[1]
    assert_allclose(ray.launch_elevation_rad, launch, rtol=0, atol=1e-12)


def test_nearly_horizontal_ray_in_constant_gradient():
    """A target almost level with the source: the eigenray is nearly horizontal at launch."""
    c0, g = 1500.0, 0.02
    ssp = _layers(c0, g)
    zs, zt, r = 300.0, 300.0 - 1e-3, 50.0
    time, launch, _ = _circle_eigenray(c0, g, zs, zt, r)
    (ray,) = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)
    assert_allclose(ray.travel_time_s, time, rtol=0, atol=1e-12)
    assert_allclose(ray.launch_elevation_rad, launch, rtol=0, atol=1e-9)


def test_shadow_zone_returns_no_eigenray():
    """Downward refraction with the sonar at the fastest depth: far bottom points are
    reachable by no reflection-free ray when the profile stops at the bottom."""
    ssp = SoundSpeedProfile(depth_m=[0.0, 30.0, 60.0], speed_mps=[1500.0, 1540.0, 1500.0])
    rays = eigenrays(
        ssp, source_depth_m=30.0, target_depth_m=30.5, range_m=4000.0, bottom_depth_m=30.5
    )
    assert rays == []


# -- inversion round trip -----------------------------------------------------


def _random_profile(rng, n=12, bottom=400.0):
    z = np.concatenate([[0.0], np.sort(rng.uniform(5.0, bottom - 5.0, n - 2)), [bottom]])
    c = 1500.0 + np.cumsum(rng.normal(0.0, 4.0, n))
    return SoundSpeedProfile(depth_m=z, speed_mps=c)


@pytest.mark.parametrize("seed", range(6), ids=lambda s: f"seed{s}")
def test_inversion_round_trip_to_1mm(seed):
    rng = np.random.default_rng(seed)
    ssp = _random_profile(rng)
    zs = rng.uniform(20.0, 80.0)
    zt = rng.uniform(100.0, 380.0, 40)
    r = rng.uniform(300.0, 3000.0, 40)
    tab = eigenrays_many(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)
    assert len(tab) >= 10
    rr, zz = invert(
        ssp,
        source_depth_m=zs,
        two_way_time_s=2 * tab.travel_time_s,
        elevation_rad=tab.launch_elevation_rad,
    )
    assert_allclose(rr, r[tab.target_index], rtol=0, atol=1e-3)
    assert_allclose(zz, zt[tab.target_index], rtol=0, atol=1e-3)


def test_many_targets_match_one_at_a_time():
    rng = np.random.default_rng(7)
    ssp = _random_profile(rng)
    zt = rng.uniform(100.0, 380.0, 15)
    r = rng.uniform(300.0, 3000.0, 15)
    tab = eigenrays_many(ssp, source_depth_m=40.0, target_depth_m=zt, range_m=r)
    for i in range(15):
        single = eigenrays(ssp, source_depth_m=40.0, target_depth_m=zt[i], range_m=r[i])
        assert_allclose(
            [ray.travel_time_s for ray in single],
            tab.travel_time_s[tab.target_index == i],
            rtol=0,
            atol=1e-12,
        )


# -- derivatives against central finite differences -------------------------


def _match(rays, ref):
    same = [r for r in rays if r.branch == ref.branch]
    return min(same, key=lambda r: abs(r.launch_elevation_rad - ref.launch_elevation_rad))


def _fd(fun, x, h):
    return (fun(x + h) - fun(x - h)) / (2 * h)


@pytest.mark.parametrize("seed", range(8), ids=lambda s: f"seed{s}")
def test_derivatives_match_finite_differences(seed):
    rng = np.random.default_rng(100 + seed)
    ssp = _random_profile(rng)
    zs = float(rng.uniform(20.0, 80.0))
    zt = float(rng.uniform(120.0, 380.0))
    r = float(rng.uniform(300.0, 3000.0))

    def solve(ssp=ssp, zs=zs, zt=zt, r=r):
        return eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r)

    base = eigenrays(ssp, source_depth_m=zs, target_depth_m=zt, range_m=r, derivatives=True)
    if not base:
        pytest.skip("no eigenray for this draw")
    for ray in base:

        def time_of(ray=ray, **kw):
            return _match(solve(**kw), ray).travel_time_s

        def elev_of(ray=ray, **kw):
            return _match(solve(**kw), ray).launch_elevation_rad

        for name, x, h, dt, de in [
            ("r", r, 1e-2, ray.d_time_d_range, ray.d_elevation_d_range),
            ("zs", zs, 1e-2, ray.d_time_d_source_depth, ray.d_elevation_d_source_depth),
            ("zt", zt, 1e-2, ray.d_time_d_target_depth, ray.d_elevation_d_target_depth),
        ]:
            fd_t = _fd(lambda v, name=name: time_of(**{name: v}), x, h)
            fd_e = _fd(lambda v, name=name: elev_of(**{name: v}), x, h)
            # Steps of 1 cm and 0.01 m/s: the solver's 1e-10 m convergence makes
            # smaller steps noise-limited, larger ones cross branch breakpoints.
            assert_allclose(dt, fd_t, rtol=1e-5, atol=1e-10, err_msg=f"dT/d{name} {ray.branch}")
            assert_allclose(de, fd_e, rtol=1e-4, atol=1e-8, err_msg=f"dθ/d{name} {ray.branch}")
        for i in range(ssp.n_nodes):

            def with_speed(v, i=i):
                c = ssp.speed_mps.copy()
                c[i] = v
                return ssp.replace_speeds(c)

            c_i = ssp.speed_mps[i]
            fd_t = _fd(lambda v: time_of(ssp=with_speed(v)), c_i, 1e-2)
            fd_e = _fd(lambda v: elev_of(ssp=with_speed(v)), c_i, 1e-2)
            assert_allclose(
                ray.d_time_d_speed[i],
                fd_t,
                rtol=1e-4,
                atol=1e-10,
                err_msg=f"dT/dc[{i}] {ray.branch}",
            )
            assert_allclose(
                ray.d_elevation_d_speed[i],
                fd_e,
                rtol=1e-4,
                atol=1e-8,
                err_msg=f"dθ/dc[{i}] {ray.branch}",
            )


def test_table_derivative_shapes():
    tab = eigenrays_many(
        SUMMER,
        source_depth_m=60.0,
        target_depth_m=[207.6, 150.0],
        range_m=[1852.0, 900.0],
        derivatives=True,
    )
    k = len(tab)
    assert tab.d_time_d_speed.shape == (k, SUMMER.n_nodes)
    assert tab.d_elevation_d_speed.shape == (k, SUMMER.n_nodes)
    for name in (
        "d_time_d_range",
        "d_time_d_source_depth",
        "d_time_d_target_depth",
        "d_elevation_d_range",
        "d_elevation_d_source_depth",
        "d_elevation_d_target_depth",
    ):
        assert getattr(tab, name).shape == (k,)
    # dT/dr = p exactly (τ-p identity).
    assert_allclose(tab.d_time_d_range, tab.ray_parameter, rtol=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"source_depth_m": 300.0, "target_depth_m": 100.0, "range_m": 10.0}, "source depth"),
        ({"source_depth_m": 60.0, "target_depth_m": 260.0, "range_m": 10.0}, "target_depth_m"),
        ({"source_depth_m": 60.0, "target_depth_m": 100.0, "range_m": -1.0}, "range_m"),
        ({"source_depth_m": 60.0, "target_depth_m": 100.0, "range_m": np.nan}, "range_m"),
    ],
    ids=["source-outside", "target-outside", "negative-range", "nan-range"],
)
def test_bad_geometry_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        eigenrays(SUMMER, **kwargs)


@pytest.mark.parametrize("where", ["bottom", "top"])
def test_source_on_the_last_node(where):
    """A source on the medium's top or bottom node (e.g. a contact iterate shallower than the
    sonar makes the sonar depth the ray floor) has no node on that side: no crash, and in an
    isovelocity layer the straight-line answer."""
    ssp = SoundSpeedProfile(depth_m=[0.0, 50.0], speed_mps=[1500.0, 1500.0])
    src, tgt = (50.0, 30.0) if where == "bottom" else (0.0, 30.0)
    tab = eigenrays_many(ssp, source_depth_m=src, target_depth_m=[tgt], range_m=[400.0])
    assert len(tab) == 1
    assert_allclose(tab.travel_time_s, np.hypot(400.0, tgt - src) / 1500.0, rtol=1e-12)
    assert_allclose(tab.launch_elevation_rad, np.arctan2(src - tgt, 400.0), atol=1e-12)
