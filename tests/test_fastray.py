"""The compiled single-target eigenray solver against the numpy reference and finite differences.

The compiled path (:mod:`graphslam.acoustics._fastray`) must find the same
eigenrays as :func:`graphslam.acoustics.eigenray.eigenrays_many` - the same
count and branches, "none" in the same shadow zones - with times and
angles to 1e-9 and derivatives to 1e-7 relative, and choose the same
arrival for a measurement hint as :func:`predict_fls` always did.
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile
from graphslam.acoustics._fastray import eigenrays_table, nearest_eigenray
from graphslam.acoustics._fastray import invert as fast_invert
from graphslam.acoustics._fastray import trace_to_time as fast_trace_to_time
from graphslam.acoustics.eigenray import eigenrays_many
from graphslam.acoustics.measurement import predict_fls, predict_fls_single
from graphslam.acoustics.raytrace import invert, trace_to_time

ISO = SoundSpeedProfile(depth_m=[0.0, 100.0, 700.0], speed_mps=[1500.0, 1500.0, 1500.0])

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)

DERIVATIVES = (
    "d_time_d_range",
    "d_time_d_source_depth",
    "d_time_d_target_depth",
    "d_time_d_speed",
    "d_elevation_d_range",
    "d_elevation_d_source_depth",
    "d_elevation_d_target_depth",
    "d_elevation_d_speed",
)


def _random_profile(rng):
    """Random piecewise-linear column: 3-30 nodes, random-walk speeds, sometimes a repeat."""
    n = int(rng.integers(3, 30))
    inner = np.sort(rng.choice(np.arange(1, 400), n - 2, replace=False)).astype(float)
    z = np.concatenate([[0.0], inner, [400.0]])
    c = 1500.0 + np.cumsum(rng.normal(0.0, 3.0, z.size))
    if rng.random() < 0.3:  # a layer of zero gradient
        k = int(rng.integers(0, z.size - 1))
        c[k + 1] = c[k]
    return SoundSpeedProfile(depth_m=z, speed_mps=c)


def _assert_same_table(ref, fast):
    assert len(fast) == len(ref)
    assert np.array_equal(fast.target_index, ref.target_index)
    assert np.array_equal(fast.n_turns, ref.n_turns)
    assert np.array_equal(fast.launched_up, ref.launched_up)
    assert_allclose(fast.travel_time_s, ref.travel_time_s, rtol=0, atol=1e-9)
    assert_allclose(fast.launch_elevation_rad, ref.launch_elevation_rad, rtol=0, atol=1e-9)
    assert_allclose(fast.arrival_elevation_rad, ref.arrival_elevation_rad, rtol=0, atol=1e-9)
    assert_allclose(fast.ray_parameter, ref.ray_parameter, rtol=1e-12)
    for name in DERIVATIVES:
        a, b = getattr(ref, name), getattr(fast, name)
        scale = np.max(np.abs(a)) if a.size else 1.0
        assert_allclose(b, a, rtol=1e-7, atol=1e-7 * scale, err_msg=name)


@pytest.mark.parametrize("seed", range(12), ids=lambda s: f"seed{s}")
def test_same_eigenrays_as_numpy_on_random_columns(seed):
    """Random profiles, sources (some on a node), targets above, below, at the source
    depth and on the bottom limit, 50 m - 4 km: same rays, or none, per target."""
    rng = np.random.default_rng(seed)
    counts = []
    for _ in range(4):
        ssp = _random_profile(rng)
        zs = float(ssp.depth_m[rng.integers(1, ssp.n_nodes - 1)]) if rng.random() < 0.3 else (
            float(rng.uniform(1.0, 300.0))
        )
        bottom = float(rng.uniform(zs, 400.0))
        zt = np.concatenate([rng.uniform(0.0, bottom, 5), [bottom, zs]])
        r = rng.uniform(50.0, 4000.0, zt.size)
        for i in range(zt.size):
            kw = dict(
                source_depth_m=zs,
                target_depth_m=[zt[i]],
                range_m=[r[i]],
                derivatives=True,
                bottom_depth_m=bottom,
            )
            ref = eigenrays_many(ssp, **kw)
            _assert_same_table(ref, eigenrays_table(ssp, **kw))
            counts.append(len(ref))
    # Not a sample of shadow zones only (the design case and the caustic sweep
    # below cover multipath; the cmp over all seeds holds every kind).
    assert max(counts) >= 1


def test_design_case_three_branches_and_the_hint():
    """DESIGN.md's three eigenrays to one bottom point; the hint picks each in turn."""
    kw = dict(source_depth_m=60.0, target_depth_m=207.6, range_m=1852.0)
    ref = eigenrays_many(SUMMER, **{**kw, "target_depth_m": [207.6], "range_m": [1852.0]})
    assert len(ref) == 3
    for i in range(3):
        ray = nearest_eigenray(
            SUMMER,
            **kw,
            elevation_hint_rad=ref.launch_elevation_rad[i],
            two_way_time_hint_s=2 * ref.travel_time_s[i],
            hint_sigmas=(1e-4, 1e-3),
        )
        assert ray.n_eigenrays == 3
        assert ray.branch == "up-1"
        assert_allclose(ray.travel_time_s, ref.travel_time_s[i], rtol=0, atol=1e-9)
        assert_allclose(ray.launch_elevation_rad, ref.launch_elevation_rad[i], rtol=0, atol=1e-9)
    first = nearest_eigenray(SUMMER, **kw)  # no hint: the first arrival
    assert_allclose(first.travel_time_s, ref.travel_time_s[0], rtol=0, atol=1e-9)


def test_near_caustics_and_turning_points():
    """Ranges swept through the fold where two up-1 arrivals merge and vanish (a caustic)
    and targets at a node depth: the same arrivals as numpy on every side of it."""
    r = np.linspace(1700.0, 2300.0, 61)
    zt = np.full(r.size, 207.6)
    for z_target in (207.6, 200.0, 150.0):
        zt[:] = z_target
        kw = dict(source_depth_m=60.0, target_depth_m=zt, range_m=r, derivatives=True,
                  bottom_depth_m=250.0)
        ref = eigenrays_many(SUMMER, **kw)
        fast = eigenrays_table(SUMMER, **kw)
        # Per target (the numpy solver abandons a branch family for all targets at once).
        for t in range(r.size):
            one = dict(kw, target_depth_m=[zt[t]], range_m=[r[t]])
            _assert_same_table(eigenrays_many(SUMMER, **one), eigenrays_table(SUMMER, **one))
        counts = fast.count_per_target(r.size)
        assert np.array_equal(counts, ref.count_per_target(r.size))
        if z_target == 207.6:
            assert counts.max() == 3
            assert counts.min() <= 1


def test_shadow_zone_both_say_none():
    """Downward refraction: a target far ahead near the source depth is unreachable."""
    ssp = SoundSpeedProfile(depth_m=[0.0, 100.0, 300.0], speed_mps=[1530.0, 1500.0, 1490.0])
    kw = dict(source_depth_m=20.0, target_depth_m=[25.0], range_m=[5000.0], bottom_depth_m=300.0)
    assert len(eigenrays_many(ssp, **kw)) == 0
    ray = nearest_eigenray(ssp, source_depth_m=20.0, target_depth_m=25.0, range_m=5000.0,
                           bottom_depth_m=300.0, elevation_hint_rad=0.0)
    assert ray.n_eigenrays == 0
    assert not ray.found
    assert ray.branch == ""
    assert np.all(np.isnan(ray.d_time_d_speed))


def test_forced_branch():
    ray = nearest_eigenray(SUMMER, source_depth_m=60.0, target_depth_m=100.0, range_m=300.0,
                           branch="down-0")
    ref = eigenrays_many(SUMMER, source_depth_m=60.0, target_depth_m=[100.0], range_m=[300.0])
    k = int(np.flatnonzero(~ref.launched_up & (ref.n_turns == 0))[0])
    assert ray.branch == "down-0"
    assert_allclose(ray.travel_time_s, ref.travel_time_s[k], rtol=0, atol=1e-9)
    missing = nearest_eigenray(SUMMER, source_depth_m=60.0, target_depth_m=100.0,
                               range_m=300.0, branch="up-3")
    assert not missing.found
    with pytest.raises(ValueError, match="branch 'sideways'"):
        nearest_eigenray(SUMMER, source_depth_m=60.0, target_depth_m=100.0, range_m=300.0,
                         branch="sideways")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(source_depth_m=300.0, target_depth_m=100.0, range_m=500.0), "source depth"),
        (dict(source_depth_m=60.0, target_depth_m=260.0, range_m=500.0), "target_depth_m"),
        (dict(source_depth_m=60.0, target_depth_m=100.0, range_m=0.0), "range_m"),
        (dict(source_depth_m=60.0, target_depth_m=100.0, range_m=500.0, bottom_depth_m=40.0),
         "above the source"),
    ],
    ids=["source-outside", "target-outside", "zero-range", "bottom-above-source"],
)
def test_bad_geometry_raises_like_the_reference(kwargs, match):
    with pytest.raises(ValueError, match=match):
        nearest_eigenray(SUMMER, **kwargs)
    many = dict(kwargs, target_depth_m=[kwargs["target_depth_m"]], range_m=[kwargs["range_m"]])
    with pytest.raises(ValueError, match=match):
        eigenrays_many(SUMMER, **many)


def _fls(solver, rng, n=6):
    east = rng.uniform(-1500.0, 1500.0, n)
    north = rng.uniform(200.0, 2000.0, n)
    depth = rng.uniform(150.0, 205.0, n)
    hint_el = rng.uniform(-0.3, 0.2, n)
    hint_t = rng.uniform(0.3, 3.0, n)
    return predict_fls(
        SUMMER,
        sonar_east_m=5.0,
        sonar_north_m=-20.0,
        sonar_depth_m=58.0,
        heading_rad=0.3,
        contact_east_m=east,
        contact_north_m=north,
        contact_depth_m=depth,
        elevation_hint_rad=hint_el,
        two_way_time_hint_s=hint_t,
        hint_sigmas=(5e-4, 5e-3),
        bottom_depth_m=210.0,
        solver=solver,
    )


@pytest.mark.parametrize("seed", range(3), ids=lambda s: f"seed{s}")
def test_predict_fls_compiled_matches_numpy(seed):
    """Many contacts with random hints: same branch, prediction and Jacobians."""
    ref = _fls("numpy", np.random.default_rng(seed))
    fast = _fls("compiled", np.random.default_rng(seed))
    assert np.array_equal(fast.branch, ref.branch)
    assert np.array_equal(fast.n_eigenrays, ref.n_eigenrays)
    assert np.isfinite(ref.two_way_time_s).any()
    assert_allclose(fast.measurement(), ref.measurement(), rtol=0, atol=1e-9)
    for name in ("d_sonar", "d_heading", "d_contact", "d_speed"):
        a, b = getattr(ref, name), getattr(fast, name)
        assert_allclose(b, a, rtol=1e-7, atol=1e-7 * np.nanmax(np.abs(a)), err_msg=name)


def test_single_contact_path_matches_predict_fls():
    kw = dict(sonar_east_m=0.0, sonar_north_m=0.0, sonar_depth_m=60.0, heading_rad=0.0)
    ref = predict_fls(SUMMER, **kw, contact_east_m=[0.0], contact_north_m=[1852.0],
                      contact_depth_m=[207.6], elevation_hint_rad=[0.1],
                      two_way_time_hint_s=[2.4741], solver="numpy")
    one = predict_fls_single(SUMMER, sonar=(0.0, 0.0, 60.0), heading_rad=0.0,
                             contact=(0.0, 1852.0, 207.6), elevation_hint_rad=0.1,
                             two_way_time_hint_s=2.4741)
    assert one.branch[0] == ref.branch[0]
    assert one.n_eigenrays[0] == 3
    assert_allclose(one.measurement(), ref.measurement(), rtol=0, atol=1e-9)
    assert_allclose(one.d_speed, ref.d_speed, rtol=1e-7, atol=1e-12)


def test_derivatives_match_finite_differences_of_the_compiled_path():
    """Independent of the numpy path: central differences of the compiled solver itself."""
    # Off the nodes: at a node the depth derivatives are one-sided.
    kw = dict(source_depth_m=58.0, target_depth_m=207.6, range_m=1852.0,
              elevation_hint_rad=np.radians(5.6), bottom_depth_m=250.0)
    ray = nearest_eigenray(SUMMER, **kw)
    assert ray.n_eigenrays >= 2

    def f(ssp=SUMMER, **change):
        out = nearest_eigenray(ssp, **{**kw, **change})
        assert out.branch == ray.branch
        return np.array([out.travel_time_s, out.launch_elevation_rad])

    for name, step, suffix in (("range_m", 0.05, "range"), ("source_depth_m", 0.01,
                               "source_depth"), ("target_depth_m", 0.01, "target_depth")):
        fd = (f(**{name: kw[name] + step}) - f(**{name: kw[name] - step})) / (2 * step)
        analytic = [getattr(ray, f"d_time_d_{suffix}"), getattr(ray, f"d_elevation_d_{suffix}")]
        assert_allclose(analytic, fd, rtol=2e-4, atol=1e-9, err_msg=name)
    for i in (3, 6, 8):
        up, dn = SUMMER.speed_mps.copy(), SUMMER.speed_mps.copy()
        up[i] += 0.01
        dn[i] -= 0.01
        fd = (f(SUMMER.replace_speeds(up)) - f(SUMMER.replace_speeds(dn))) / 0.02
        analytic = [ray.d_time_d_speed[i], ray.d_elevation_d_speed[i]]
        assert_allclose(analytic, fd, rtol=2e-4, atol=1e-9, err_msg=f"node {i}")


@pytest.mark.parametrize("where", ["bottom", "top"])
def test_source_on_the_first_or_last_node(where):
    """No node on one side of the source: same ray and derivatives as the reference."""
    ssp = SoundSpeedProfile(depth_m=[0.0, 50.0], speed_mps=[1500.0, 1500.0])
    src = 50.0 if where == "bottom" else 0.0
    kw = dict(source_depth_m=src, target_depth_m=[30.0], range_m=[400.0], derivatives=True)
    fast = eigenrays_table(ssp, **kw)
    assert len(fast) == 1
    assert_allclose(fast.travel_time_s, np.hypot(400.0, 30.0 - src) / 1500.0, rtol=1e-12)
    _assert_same_table(eigenrays_many(ssp, **kw), fast)


# ---------------------------------------------------------------------------
# the compiled time walk (seabed inversion) against raytrace.trace_to_time / invert
# ---------------------------------------------------------------------------


def _walk_profile(rng, kind):
    """A column from the surface: a surface minimum (duct), a deep channel or strong gradients."""
    bottom = float(rng.uniform(500.0, 4000.0))
    n = int(rng.integers(4, 40))
    z = np.concatenate([[0.0], np.sort(rng.uniform(1.0, bottom - 1.0, n - 2)), [bottom]])
    z = np.unique(np.round(z, 3))
    if kind == "surface-minimum":
        c = 1490.0 + rng.uniform(0.005, 0.06) * z + rng.normal(0.0, 0.2, z.size)
    elif kind == "deep-channel":
        axis = rng.uniform(0.2, 0.8) * bottom
        eta = 2.0 * (z - axis) / 1300.0
        c = 1490.0 * (1.0 + 0.00737 * (eta - 1.0 + np.exp(-eta))) + rng.normal(0.0, 0.1, z.size)
    else:  # strong, alternating gradients and sometimes a layer of zero gradient
        c = 1500.0 + np.cumsum(rng.normal(0.0, 12.0, z.size))
        if rng.random() < 0.5:
            k = int(rng.integers(0, z.size - 1))
            c[k + 1] = c[k]
    return SoundSpeedProfile(depth_m=z, speed_mps=np.clip(c, 1420.0, 1600.0))


def _walk_rays(rng, ssp, zs):
    """Elevations up and down, flat, vertical and grazing a node; times from 0 to far beyond."""
    c_s = float(np.interp(zs, ssp.depth_m, ssp.speed_mps))
    ratio = c_s / ssp.speed_mps
    # The launch angle whose ray turns exactly at a faster node (and just either side of it).
    graze = np.arccos(ratio[ratio < 1.0])[:4]
    graze = np.concatenate([graze, graze * (1 + 1e-9), graze * (1 - 1e-9)])
    graze = np.concatenate([graze, -graze])
    special = np.array([0.0, -0.0, 1e-12, -1e-12, np.pi / 2, -np.pi / 2, 2.0, -2.0])
    theta = np.concatenate([rng.uniform(-np.pi / 2, np.pi / 2, 30), rng.normal(0.0, 0.05, 20),
                            graze, special])  # fmt: skip
    span = 2.0 * ssp.bottom_m / 1500.0
    t = rng.uniform(0.0, 3.0 * span, theta.size)
    t[::7] = rng.uniform(0.0, 0.1 * span, t[::7].size)  # short: mostly still in the column
    t[:4] = [0.0, np.nan, -1.0, np.inf]  # a zero-length path and three invalid targets
    return theta, t


def _assert_same_point(ref, fast):
    for name in ("range_m", "depth_m", "time_s", "elevation_rad"):
        a, b = getattr(ref, name), getattr(fast, name)
        assert a.shape == b.shape, name
        assert np.array_equal(np.isnan(a), np.isnan(b)), name
    assert_allclose(fast.range_m, ref.range_m, rtol=1e-9, atol=1e-6)
    assert_allclose(fast.depth_m, ref.depth_m, rtol=1e-9, atol=1e-6)
    assert_allclose(fast.time_s, ref.time_s, rtol=0, atol=0)
    assert_allclose(fast.elevation_rad, ref.elevation_rad, rtol=0, atol=1e-9)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("kind", ["surface-minimum", "deep-channel", "strong-gradients"])
@pytest.mark.parametrize("seed", range(4), ids=lambda s: f"seed{s}")
def test_time_walk_matches_numpy_on_random_columns(kind, seed):
    """Same bottom point (or NaN) as the numpy walker, with and without surface reflection,
    for rays that turn, reach the surface, leave through the bottom or stay in the column."""
    rng = np.random.default_rng(100 + seed)
    seen = dict(finite=0, nan=0, turned=0, reflected=0, left=0)
    for _ in range(3):
        ssp = _walk_profile(rng, kind)
        where = rng.random()
        if where < 0.15:
            zs = 0.0
        elif where < 0.4:
            zs = float(ssp.depth_m[rng.integers(1, ssp.n_nodes)])  # on a node (or the bottom)
        else:
            zs = float(rng.uniform(0.0, ssp.bottom_m))
        theta, t = _walk_rays(rng, ssp, zs)
        kw = dict(source_depth_m=zs, elevation_rad=theta, time_s=t)
        pts = {}
        for reflect in (False, True):
            ref = trace_to_time(ssp, **kw, reflect_surface=reflect)
            fast = fast_trace_to_time(ssp, **kw, reflect_surface=reflect)
            _assert_same_point(ref, fast)
            r, z = fast_invert(ssp, source_depth_m=zs, two_way_time_s=2.0 * t,
                               elevation_rad=theta, reflect_surface=reflect)  # fmt: skip
            r_ref, z_ref = invert(ssp, source_depth_m=zs, two_way_time_s=2.0 * t,
                                  elevation_rad=theta, reflect_surface=reflect)  # fmt: skip
            assert np.array_equal(np.isnan(r), np.isnan(r_ref))
            assert_allclose(r, r_ref, rtol=1e-9, atol=1e-6)
            assert_allclose(z, z_ref, rtol=1e-9, atol=1e-6)
            pts[reflect] = fast
        ok = np.isfinite(pts[False].range_m)
        seen["finite"] += int(ok.sum())
        seen["nan"] += int((~ok).sum())
        launched_up = np.clip(theta, -1.5, 1.5) > 0
        seen["turned"] += int((ok & ((pts[False].elevation_rad > 0) != launched_up)).sum())
        seen["reflected"] += int((~ok & np.isfinite(pts[True].range_m)).sum())
        seen["left"] += int((~ok & np.isfinite(t) & (t >= 0)).sum())
    assert min(seen.values()) > 0, seen


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_time_walk_trapped_rays_and_the_step_bound():
    """Rays trapped in a channel for a long time: the numpy walker gives up after its step
    bound (NaN) and so does the compiled one, at the same times."""
    z = np.linspace(0.0, 2000.0, 21)
    ssp = SoundSpeedProfile(depth_m=z, speed_mps=1480.0 + 0.03 * np.abs(z - 1000.0))
    theta = np.radians(np.repeat([-3.0, -1.0, 0.0, 2.0, 4.0], 40))
    t = np.tile(np.geomspace(1.0, 3000.0, 40), 5)
    kw = dict(source_depth_m=950.0, elevation_rad=theta, time_s=t)
    ref = trace_to_time(ssp, **kw)
    fast = fast_trace_to_time(ssp, **kw)
    _assert_same_point(ref, fast)
    ok = np.isfinite(fast.range_m)
    assert ok.any()  # both sides of the bound
    assert not ok.all()
    assert np.all(np.abs(fast.depth_m[ok] - 1000.0) < 1000.0)


def test_time_walk_isovelocity_straight_lines_and_surface_image():
    """c t along a line, the horizontal launch included; reflected: the mirror image."""
    theta = np.radians([-89.0, -60.0, -30.0, -5.0, 0.0, 5.0, 30.0, 60.0, 89.0])
    t = 0.05
    pt = fast_trace_to_time(ISO, source_depth_m=30.0, elevation_rad=theta, time_s=t)
    depth = 30.0 - 1500.0 * t * np.sin(theta)
    up = depth < 0.0  # these reached the surface first
    assert up.sum() == 3
    assert np.all(np.isnan(pt.range_m[up]))
    assert_allclose(pt.range_m[~up], 1500.0 * t * np.cos(theta[~up]), rtol=0, atol=1e-9)
    assert_allclose(pt.depth_m[~up], depth[~up], rtol=0, atol=1e-9)
    assert_allclose(pt.elevation_rad[~up], theta[~up], rtol=0, atol=1e-9)
    refl = fast_trace_to_time(ISO, source_depth_m=30.0, elevation_rad=theta, time_s=t,
                              reflect_surface=True)  # fmt: skip
    assert_allclose(refl.range_m, 1500.0 * t * np.cos(theta), rtol=0, atol=1e-9)
    assert_allclose(refl.depth_m, np.abs(depth), rtol=0, atol=1e-9)
    r, z = fast_invert(ISO, source_depth_m=300.0, two_way_time_s=2 * t, elevation_rad=theta)
    assert_allclose(r, 1500.0 * t * np.cos(theta), rtol=0, atol=1e-9)
    assert_allclose(z, 300.0 - 1500.0 * t * np.sin(theta), rtol=0, atol=1e-9)
    assert np.isnan(fast_invert(ISO, source_depth_m=300.0, two_way_time_s=2.0,
                                elevation_rad=-0.5)[0])  # fmt: skip
    # Vertical rays (clipped to 1e-9 rad off 90 deg): exact depth; the walkers clip the
    # vertical sine at 1 - 1e-16, which leaves ~1e-6 m of range, the same in both.
    vert = np.array([-np.pi / 2, np.pi / 2])
    kw = dict(source_depth_m=300.0, elevation_rad=vert, time_s=t, reflect_surface=True)
    pt = fast_trace_to_time(ISO, **kw)
    _assert_same_point(trace_to_time(ISO, **kw), pt)
    assert_allclose(pt.depth_m, [375.0, 225.0], rtol=0, atol=1e-9)
    assert np.all(np.abs(pt.range_m) < 1e-5)


def test_time_walk_shapes_and_errors_like_numpy():
    ssp = SoundSpeedProfile(depth_m=[10.0, 100.0, 300.0], speed_mps=[1500.0, 1490.0, 1495.0])
    kw = dict(source_depth_m=50.0, elevation_rad=np.array([[-0.2], [0.1]]), time_s=[0.05, 0.1, 0.2])
    ref, fast = trace_to_time(ssp, **kw), fast_trace_to_time(ssp, **kw)
    assert fast.range_m.shape == (2, 3)
    _assert_same_point(ref, fast)
    one = fast_trace_to_time(ssp, source_depth_m=50.0, elevation_rad=-0.2, time_s=0.05)
    assert one.range_m.shape == ()
    _assert_same_point(trace_to_time(ssp, source_depth_m=50.0, elevation_rad=-0.2, time_s=0.05),
                       one)  # fmt: skip
    for bad, match in ((dict(source_depth_m=400.0), "source depth"),
                       (dict(reflect_surface=True), "surface reflection")):  # fmt: skip
        args = {"source_depth_m": 50.0, "elevation_rad": 0.0, "time_s": 0.1, **bad}
        with pytest.raises(ValueError, match=match):
            trace_to_time(ssp, **args)
        with pytest.raises(ValueError, match=match):
            fast_trace_to_time(ssp, **args)


def test_fls_many_is_fls_single_row_by_row():
    """The threaded batch kernel returns, row by row, exactly what fls_single returns, over
    profiles of different node counts; rows fls_single would refuse are marked -2."""
    from graphslam.acoustics.measurement import fls_many, fls_single

    rng = np.random.default_rng(11)
    profiles = [_random_profile(rng) for _ in range(3)] + [SUMMER]
    width = max(p.n_nodes for p in profiles)
    depth = np.zeros((len(profiles), width))
    speed = np.zeros((len(profiles), width))
    for i, p in enumerate(profiles):
        depth[i, : p.n_nodes], speed[i, : p.n_nodes] = p.depth_m, p.speed_mps
    n = 300
    which = rng.integers(0, len(profiles), n)
    sonar = np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(5, 120, n)])
    contact = np.column_stack([rng.uniform(-900, 900, (n, 2)), rng.uniform(100, 240, n)])
    contact[:3, :2] = sonar[:3, :2]  # zero range: refused
    bottom = np.maximum(sonar[:, 2], contact[:, 2])
    bottom[3] = contact[3, 2] - 1.0  # a contact below the bottom: refused
    heading = rng.uniform(-np.pi, np.pi, n)
    hint_theta, hint_tau = rng.uniform(-0.5, 0.5, n), rng.uniform(0.1, 1.5, n)
    up, turns, meas, d_sonar, d_contact, d_speed = fls_many(
        depth, speed, [p.n_nodes for p in profiles], which, sonar, heading, contact, bottom,
        hint_theta, hint_tau, 1e-3, 1e-2,
    )  # fmt: skip
    assert np.all(up[:4] == -2)
    found = 0
    for i in range(n):
        ssp = profiles[which[i]]
        args = (ssp, sonar[i], heading[i], contact[i], hint_theta[i], hint_tau[i], (1e-3, 1e-2))
        if up[i] == -2:
            with pytest.raises(ValueError, match="range_m|depth"):
                fls_single(*args, bottom[i])
            continue
        _, ref_up, ref_turns, ref_meas, ref_s, ref_c, ref_v = fls_single(*args, bottom[i])
        assert up[i] == ref_up
        assert turns[i] == ref_turns
        if ref_up < 0:
            assert np.all(np.isnan(meas[i]))
            continue
        found += 1
        assert np.array_equal(meas[i], ref_meas)
        assert np.array_equal(d_sonar[i], ref_s)
        assert np.array_equal(d_contact[i], ref_c)
        assert np.array_equal(d_speed[i, :, : ssp.n_nodes], ref_v)
        assert not np.any(d_speed[i, :, ssp.n_nodes :])
    assert found > n // 2


def test_fls_many_continues_each_branch_from_the_last_launch_angle():
    """Tracked from the eigenrays at nearby points, fls_many finds the very eigenrays the
    full search finds (same branch, times and Jacobians to 1e-12); a NaN or lost start
    falls back to the full search."""
    from graphslam.acoustics.measurement import fls_many

    rng = np.random.default_rng(5)
    n = 200
    depth, speed = np.asarray(SUMMER.depth_m, float)[None], np.asarray(SUMMER.speed_mps, float)
    speed = speed[None]
    sonar = np.column_stack([rng.uniform(-20, 20, (n, 2)), rng.uniform(20, 100, n)])
    contact = np.column_stack([rng.uniform(-800, 800, (n, 2)), rng.uniform(150, 240, n)])
    heading = rng.uniform(-np.pi, np.pi, n)

    def run(s, c, track=None):
        return fls_many(
            depth, speed, [SUMMER.n_nodes], np.zeros(n, int), s, heading, c,
            np.maximum(s[:, 2], c[:, 2]), 0.2, 0.8, 1e-3, 1e-2, track=track,
        )  # fmt: skip

    first = run(sonar, contact)
    moved_s = sonar + rng.normal(0.0, 2.0, sonar.shape)
    moved_c = contact + rng.normal(0.0, 2.0, contact.shape)
    full = run(moved_s, moved_c)
    launch = np.abs(first[2][:, 1])
    launch[:5] = np.nan  # no start: the full search
    launch[5:10] = 1.5  # a start on no ray to the contact: lost, the full search
    tracked = run(moved_s, moved_c, track=(first[0], first[1], launch))
    found = full[0] >= 0
    assert found.sum() > n // 2
    assert np.array_equal(tracked[0], full[0])
    assert np.array_equal(tracked[1], full[1])
    for a, b in zip(tracked[2:], full[2:], strict=True):
        assert_allclose(a[found], b[found], rtol=1e-12, atol=1e-12)
