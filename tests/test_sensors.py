"""Sensor models: noise-free truth, noise statistics, field of view, multipath, INS drift."""

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.stats import chi2

from graphslam.acoustics import SoundSpeedProfile, eigenrays
from graphslam.scenarios.sensors import (
    FALSE_ALARM_BRANCH,
    DepthSensorModel,
    FlsModel,
    InsModel,
    NavFixModel,
    VelocimeterModel,
)
from graphslam.scenarios.trajectory import straight
from graphslam.scenarios.world import Contacts, UniformWorld
from graphslam.units import wrap_pi

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
SEABED_M = 210.0
SONAR_M = 60.0

# Contacts ahead of a northbound track from the origin, at 300-1900 m: beyond
# ~1400 m the summer profile gives three eigenrays to the seabed (DESIGN.md).
CONTACTS = np.array(
    [
        [0.0, 400.0],
        [-150.0, 700.0],
        [250.0, 1000.0],
        [-300.0, 1450.0],
        [100.0, 1600.0],
        [0.0, 1852.0],
        [560.0, 620.0],  # leaves the 90° sector as the vehicle closes in
        [-50.0, -300.0],  # behind
    ]
)


def _world(**kw):
    kw.setdefault("contact_positions", CONTACTS)
    kw.setdefault("seabed_m", SEABED_M)
    return UniformWorld(profile=SUMMER, **kw)


def _track(duration_s=30.0, speed_mps=2.5):
    return straight(duration_s=duration_s, heading_rad=0.0, speed_mps=speed_mps, depth_m=SONAR_M)


def _quiet(**kw):
    """An FLS without noise, misses or false alarms."""
    base = dict(
        sigma_time_s=0.0,
        sigma_elevation_rad=0.0,
        sigma_bearing_rad=0.0,
        detection_probability=1.0,
        false_alarm_rate_per_ping=0.0,
    )
    base.update(kw)
    return FlsModel(**base)


def _assert_chi2(z, what):
    """Mean of squares of normalized residuals inside the 99 % chi-square interval."""
    z = np.ravel(z)
    lo, hi = chi2.ppf([0.005, 0.995], z.size)
    assert lo <= np.sum(z**2) <= hi, f"{what}: sum of squares {np.sum(z**2):.1f} of {z.size}"


def _geometry(states, k, east, north):
    dx, dy = east - states.east_m[k], north - states.north_m[k]
    return np.hypot(dx, dy), wrap_pi(np.arctan2(dx, dy) - states.heading_rad[k])


# -- FLS ---------------------------------------------------------------------------


def test_noise_free_detections_are_the_true_eigenrays():
    world, tr = _world(), _track()
    # Keep every eigenray; the sonar at rest and level (the moving, tilted one is checked
    # against the model in tests/test_platform_motion.py).
    fls = _quiet(max_range_m=2000.0, pulse_length_s=0.0, motion_compensated=True,
                 attitude_stabilized=True)  # fmt: skip
    out = fls.simulate(world, tr, np.random.default_rng(1))
    states = tr.at(out.pings.time_s)
    det, assoc = out.detections, out.association
    n_checked = n_multipath = 0
    for k in range(len(out.pings)):
        for cid, (east, north) in enumerate(CONTACTS):
            r, b = _geometry(states, k, east, north)
            rows = np.flatnonzero((det.ping_index == k) & (assoc.contact_id == cid))
            visible = abs(b) <= np.pi / 4 and r <= 2000.0
            rays = (
                eigenrays(
                    SUMMER,
                    source_depth_m=states.depth_m[k],
                    target_depth_m=SEABED_M,
                    range_m=r,
                    bottom_depth_m=SEABED_M,
                )
                if visible
                else []
            )
            assert rows.size == len(rays), (k, cid)
            for row, ray in zip(rows, rays, strict=True):
                assert abs(det.two_way_time_s[row] - 2 * ray.travel_time_s) < 1e-9
                assert abs(det.elevation_rad[row] - ray.launch_elevation_rad) < 1e-9
                assert abs(det.bearing_rad[row] - b) < 1e-12
                assert assoc.branch[row] == ray.branch
                assert det.detection_id[row] == cid
            n_checked += rows.size
            n_multipath += rows.size if rows.size > 1 else 0
    assert n_checked == len(det)
    assert n_multipath > 30  # the multipath contacts really were checked
    # Fan: each cell's first arrival to its true seabed point.
    assert len(out.fan) == len(out.pings) * 9 * 16  # no shadow within 2 km here
    for i in range(0, len(out.fan), 37):
        k = out.fan.ping_index[i]
        r, b = _geometry(states, k, out.fan_east_m[i], out.fan_north_m[i])
        first = eigenrays(
            SUMMER,
            source_depth_m=SONAR_M,
            target_depth_m=out.fan_depth_m[i],
            range_m=r,
            bottom_depth_m=SEABED_M,
        )[0]
        assert abs(out.fan.two_way_time_s[i] - 2 * first.travel_time_s) < 1e-9
        assert abs(out.fan.elevation_rad[i] - first.launch_elevation_rad) < 1e-9
        assert abs(out.fan.bearing_rad[i] - b) < 1e-12
    assert_allclose(out.fan_depth_m, SEABED_M)


def test_fls_noise_matches_its_sigmas():
    world, tr = _world(), _track()
    noisy = FlsModel(max_range_m=2000.0, detection_probability=1.0, false_alarm_rate_per_ping=0.0)
    quiet = _quiet(max_range_m=2000.0)
    a = noisy.simulate(world, tr, np.random.default_rng(11))
    b = quiet.simulate(world, tr, np.random.default_rng(11))
    assert len(a.detections) == len(b.detections) > 100
    for table_a, table_b in ((a.detections, b.detections), (a.fan, b.fan)):
        _assert_chi2((table_a.two_way_time_s - table_b.two_way_time_s) / noisy.sigma_time_s, "tau")
        _assert_chi2(
            (table_a.elevation_rad - table_b.elevation_rad) / noisy.sigma_elevation_rad, "theta"
        )
        _assert_chi2(
            wrap_pi(table_a.bearing_rad - table_b.bearing_rad) / noisy.sigma_bearing_rad, "phi"
        )
    assert_allclose(a.detections.sigma_time_s, 2e-4)
    assert_allclose(a.detections.sigma_elevation_rad, np.radians(0.3))


def test_detections_only_in_sector_and_range_and_never_in_shadow():
    # A stationary sonar heading north; contacts at (range, bearing):
    layout = {
        "in view": (500.0, 30.0),
        "outside sector": (500.0, 60.0),
        "behind": (800.0, 180.0),
        "beyond max range": (3600.0, 0.0),
        "shadow zone": (3000.0, -10.0),
        "inside blanking": (5.0, 0.0),
    }
    pos = [(r * np.sin(np.radians(b)), r * np.cos(np.radians(b))) for r, b in layout.values()]
    world = _world(contact_positions=pos)
    # The summer profile has no reflection-free path to the seabed 3 km off: a shadow zone.
    assert (
        eigenrays(
            SUMMER,
            source_depth_m=SONAR_M,
            target_depth_m=SEABED_M,
            range_m=3000.0,
            bottom_depth_m=SEABED_M,
        )
        == []
    )
    fls = FlsModel(max_range_m=3500.0, detection_probability=1.0, false_alarm_rate_per_ping=3.0)
    out = fls.simulate(world, _track(duration_s=15.0, speed_mps=0.0), np.random.default_rng(2))
    ids = out.association.contact_id
    assert set(ids.tolist()) == {-1, 0}
    assert np.sum(ids == 0) == len(out.pings)  # one eigenray, every ping
    assert np.all(np.abs(out.detections.bearing_rad[ids == 0] - np.radians(30.0)) < 0.03)
    # False alarms fall inside the sector and the range window too.
    fa = ids == -1
    assert fa.sum() > 10
    assert np.all(np.abs(out.detections.bearing_rad[fa]) <= np.pi / 4)
    c_s = float(SUMMER.speed(SONAR_M))
    tau = out.detections.two_way_time_s[fa]
    tau_max = 2 * 3500.0 / (c_s * np.cos(np.radians(30.0)))
    assert np.all((tau >= 2 * 10.0 / c_s) & (tau <= tau_max))
    assert np.all(out.association.branch[fa] == FALSE_ALARM_BRANCH)
    # Fan cells beyond ~2.65 km lie in the shadow: dropped, not faked.
    fan_r = np.hypot(out.fan_east_m, out.fan_north_m)
    assert fan_r.max() < 2700.0
    assert len(out.fan) < len(out.pings) * 9 * 16


def test_moving_sonar_reports_every_visible_contact_and_nothing_else():
    world, tr = _world(), _track()
    fls = _quiet()  # 1000 m, 90°
    out = fls.simulate(world, tr, np.random.default_rng(3))
    states = tr.at(out.pings.time_s)
    for k in range(len(out.pings)):
        r, b = _geometry(states, k, CONTACTS[:, 0], CONTACTS[:, 1])
        visible = np.flatnonzero((np.abs(b) <= np.pi / 4) & (r <= 1000.0) & (r >= 10.0))
        seen = np.unique(out.association.contact_id[out.detections.ping_index == k])
        assert seen.tolist() == visible.tolist()
    # The contact at (560, 620) leaves the sector during the run: seen early, not late.
    seen6 = out.detections.ping_index[out.association.contact_id == 6]
    assert 0 < seen6.size < len(out.pings)


# An upward-refracting (winter-like) profile: rays launched down turn and come back up.
WINTER = SoundSpeedProfile(depth_m=[0, 50, 100, 300, 600], speed_mps=[1480, 1482, 1485, 1492, 1500])


@dataclass(frozen=True, kw_only=True, eq=False)
class _RidgeWorld(UniformWorld):
    """Deep water (600 m) with a 40 m pinnacle, a 100 m shelf to the north-east and a ridge."""

    def seabed_depth_m(self, east_m, north_m):
        e, n = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float))
        z = np.full(e.shape, 600.0)
        z = np.where(np.hypot(e + 1000.0, n - 2800.0) < 10.0, 40.0, z)  # pinnacle
        z = np.where((e > 500.0) & (n > 2500.0), 100.0, z)  # shelf
        return np.where((e > 300.0) & (n > 1400.0) & (n < 1600.0), 30.0, z)  # ridge

    def contacts(self):
        c = super().contacts()
        return Contacts(
            contact_id=c.contact_id,
            east_m=c.east_m,
            north_m=c.north_m,
            depth_m=self.seabed_depth_m(c.east_m, c.north_m),
        )


@pytest.mark.parametrize(
    ("step_m", "expected"), [(50.0, {0, 2}), (0.0, {0, 1, 2})], ids=["checked", "unchecked"]
)
def test_rays_may_not_pass_below_the_seabed(step_m, expected):
    """Only the seabed along each ray's path blocks it, not the target's own depth.

    Contact 0 sits on a pinnacle at 40 m, above the 50 m sonar; its only
    eigenray dips to ~90 m over 600 m of water and is kept. Contact 1 lies
    on the shelf behind a 30 m ridge that its only eigenray (down-1, at
    50-100 m) would cross: shadowed, unless the check is off. Contact 2
    lies on the deep seabed straight ahead.
    """
    world = _RidgeWorld(
        profile=WINTER,
        seabed_m=600.0,
        contact_positions=[(-1000.0, 2800.0), (1000.0, 2800.0), (0.0, 2000.0)],
    )
    rays = eigenrays(
        WINTER,
        source_depth_m=50.0,
        target_depth_m=40.0,
        range_m=np.hypot(1000.0, 2800.0),
        bottom_depth_m=600.0,
    )
    assert [r.branch for r in rays] == ["down-1"]
    tr = straight(duration_s=3.0, speed_mps=0.0, heading_rad=0.0, depth_m=50.0)
    fls = _quiet(max_range_m=3500.0, fan_n_bearings=0, seabed_check_step_m=step_m)
    out = fls.simulate(world, tr, np.random.default_rng(0))
    assert set(out.association.contact_id.tolist()) == expected
    first = out.detections.two_way_time_s[out.association.contact_id == 0][0]
    assert abs(first - 2 * rays[0].travel_time_s) < 1e-9


@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        ({}, 3),  # default: merge only if unresolved in BOTH time and elevation
        ({"merge_rule": "time_or_elevation"}, 2),
        ({"pulse_length_s": 0.0}, 3),
        ({"pulse_length_s": 10e-3, "elevation_beamwidth_rad": np.radians(15.0)}, 1),
    ],
    ids=["default", "time-or-elevation", "no-merging", "coarse-sonar"],
)
def test_seed_multipath_geometry(settings, expected):
    """DESIGN.md's case: sonar 60 m, contact at 1852 m on a 207.6 m seabed, 3 eigenrays.

    Two-way times 2.468072, 2.474268, 2.474526 s, launched 11.52°, 0.0056°,
    5.58° up. Arrivals 1-2 are 6.2 ms apart (> the 1 ms pulse): resolved.
    Arrivals 2-3 are only 0.26 ms apart (unresolved in time) but 5.58° apart
    in elevation (> the 2° beamwidth): the default rule resolves them, so all
    three are detections; the "either" rule merges 3 into 2 (2 rows); a 10 ms
    pulse with a 15° beam merges all into the first (1 row).
    """
    world = UniformWorld(profile=SUMMER, seabed_m=207.6, contact_positions=[(0.0, 1852.0)])
    tr = straight(duration_s=1.0, heading_rad=0.0, speed_mps=0.0, depth_m=SONAR_M)
    out = _quiet(max_range_m=2000.0, **settings).simulate(world, tr, np.random.default_rng(0))
    assert len(out.pings) == 1
    assert len(out.detections) == expected
    all_tau = 2 * np.array([1.234036, 1.237134, 1.237263])
    kept = {3: all_tau, 2: all_tau[:2], 1: all_tau[:1]}[expected]
    assert_allclose(out.detections.two_way_time_s, kept, atol=2e-6)
    assert np.all(out.association.branch == "up-1")


def test_detection_probability_false_alarms_and_track_ids():
    world = _world()
    tr = _track(duration_s=45.0, speed_mps=0.0)
    fls = FlsModel(
        detection_probability=0.7, false_alarm_rate_per_ping=4.0, reports_track_ids=False
    )
    out = fls.simulate(world, tr, np.random.default_rng(4))
    n_pings = len(out.pings)
    true_rows = out.association.contact_id >= 0
    # Stationary at the origin: contacts 0, 1, 6 visible, one eigenray each.
    n_arrivals = 3 * n_pings
    p_hat = true_rows.sum() / n_arrivals
    assert abs(p_hat - 0.7) < 4 * np.sqrt(0.7 * 0.3 / n_arrivals)
    n_fa = int((~true_rows).sum())
    assert abs(n_fa - 4.0 * n_pings) < 4 * np.sqrt(4.0 * n_pings)
    assert np.all(out.detections.detection_id == -1)  # no track ids reported
    assert set(out.association.contact_id[true_rows].tolist()) == {0, 1, 6}


def test_fls_validation_messages():
    with pytest.raises(ValueError, match="sigma_time_s = -0.001 must be finite and non-negative"):
        FlsModel(sigma_time_s=-1e-3)
    with pytest.raises(ValueError, match=r"detection_probability = 1.5 must lie in \[0, 1\]"):
        FlsModel(detection_probability=1.5)
    with pytest.raises(ValueError, match="sector_rad = .* exceeds 360°"):
        FlsModel(sector_rad=np.radians(400.0))
    with pytest.raises(ValueError, match="min_range_m = 1000.0 m must be less than"):
        FlsModel(min_range_m=1000.0)
    with pytest.raises(ValueError, match="merge_rule = 'loudest'"):
        FlsModel(merge_rule="loudest")
    with pytest.raises(ValueError, match="fan_n_bearings = -1"):
        FlsModel(fan_n_bearings=-1)
    with pytest.raises(ValueError, match="sigma_mps = -0.02"):
        VelocimeterModel(sigma_mps=-0.02)
    with pytest.raises(ValueError, match="sigma_fraction_of_full_scale = 0.5 is a fraction"):
        DepthSensorModel(sigma_fraction_of_full_scale=0.5)
    with pytest.raises(ValueError, match="bias_random_walk_mps_per_sqrt_s = -1.0"):
        InsModel(bias_random_walk_mps_per_sqrt_s=-1.0)
    with pytest.raises(ValueError, match="sigma_m = -4.0"):
        NavFixModel(sigma_m=-4.0)


# -- depth, velocimeter, NAV ----------------------------------------------------------


def test_depth_velocimeter_and_fix_noise_match_their_sigmas():
    tr = straight(duration_s=600.0, depth_m=40.0, depth_changes=[(10.0, 150.0)])
    depth = DepthSensorModel().simulate(tr, np.random.default_rng(5))
    assert DepthSensorModel().sigma_m == pytest.approx(0.1)
    _assert_chi2((depth.depth_m - tr.depth_m) / 0.1, "depth")
    vel = VelocimeterModel().simulate(_world(), tr, np.random.default_rng(6))
    _assert_chi2((vel.speed_mps - SUMMER.speed(tr.depth_m)) / 0.02, "velocimeter")
    every_5 = VelocimeterModel(interval_s=5.0).simulate(_world(), tr, np.random.default_rng(6))
    assert_allclose(np.diff(every_5.time_s), 5.0)
    times = np.arange(0.0, 600.0, 3.0)
    fixes = NavFixModel(fix_times_s=times, sigma_m=4.0).simulate(tr, np.random.default_rng(7))
    truth = tr.at(times)
    _assert_chi2(
        np.concatenate([fixes.east_m - truth.east_m, fixes.north_m - truth.north_m]) / 4.0, "fix"
    )
    assert_allclose(fixes.sigma_m, 4.0)


# -- INS --------------------------------------------------------------------------------


def test_ins_noise_matches_its_sigmas():
    ins = InsModel()
    tr = straight(duration_s=900.0, depth_changes=[(100.0, 120.0)], heading_rad=np.radians(359.9))
    out = ins.simulate(tr, np.random.default_rng(8), reset_times_s=[0.0, 400.0])
    t = out.table
    beta = np.column_stack([out.bias_east_mps, out.bias_north_mps])
    _assert_chi2(
        np.concatenate(
            [
                t.velocity_east_mps - tr.velocity_east_mps - beta[:, 0],
                t.velocity_north_mps - tr.velocity_north_mps - beta[:, 1],
                t.velocity_down_mps - tr.velocity_down_mps,
            ]
        )
        / ins.sigma_velocity_mps,
        "INS velocity",
    )
    steps = np.diff(beta, axis=0)
    steps = np.delete(steps, 399, axis=0)  # the reset at t = 400 s
    _assert_chi2(steps / ins.bias_random_walk_mps_per_sqrt_s, "bias random walk")
    _assert_chi2(wrap_pi(t.heading_rad - tr.heading_rad) / ins.sigma_heading_rad, "heading")
    _assert_chi2((t.pitch_rad - tr.pitch_rad) / ins.sigma_pitch_rad, "pitch")
    _assert_chi2(t.roll_rad / ins.sigma_roll_rad, "roll")
    assert t.heading_rad.min() >= 0.0
    assert t.heading_rad.max() < 2 * np.pi


def test_ins_bias_resets_at_fix_times():
    ins = InsModel(initial_bias_east_mps=0.3)
    tr = straight(duration_s=300.0)
    sigma = ins.bias_random_walk_mps_per_sqrt_s
    before, just_after, later, start = [], [], [], []
    for seed in range(150):
        out = ins.simulate(tr, np.random.default_rng(seed), reset_times_s=[100.0, 200.5])
        beta = np.column_stack([out.bias_east_mps, out.bias_north_mps])
        assert np.all(beta[100] == 0.0)  # a fix exactly at a sample sets beta = 0
        before.append(beta[99] - [0.3, 0.0])  # 99 s of walk from the initial bias
        just_after.append(beta[201])  # 0.5 s after the fix at 200.5 s
        later.append(beta[150])  # 50 s after the fix at 100 s
        start.append(beta[0])
    assert_allclose(start, [[0.3, 0.0]] * 150)
    _assert_chi2(np.array(before) / (sigma * np.sqrt(99.0)), "before reset")
    _assert_chi2(np.array(just_after) / (sigma * np.sqrt(0.5)), "just after reset")
    _assert_chi2(np.array(later) / (sigma * np.sqrt(50.0)), "after reset")
    # A fix at the first sample overrides the initial bias.
    out = ins.simulate(tr, np.random.default_rng(0), reset_times_s=[0.0])
    assert out.bias_east_mps[0] == 0.0


def test_dead_reckoning_drifts_about_one_nautical_mile_per_hour():
    ins = InsModel()
    tr = straight(duration_s=3600.0)
    errors = []
    for seed in range(40):
        t = ins.simulate(tr, np.random.default_rng(100 + seed), reset_times_s=[0.0]).table
        dt = np.diff(t.time_s)
        east = np.sum(0.5 * (t.velocity_east_mps[1:] + t.velocity_east_mps[:-1]) * dt)
        north = np.sum(0.5 * (t.velocity_north_mps[1:] + t.velocity_north_mps[:-1]) * dt)
        errors.append(np.hypot(east - tr.east_m[-1], north - tr.north_m[-1]))
    rms = np.sqrt(np.mean(np.square(errors)))
    assert 0.5 * 1852.0 < rms < 2.0 * 1852.0  # order of magnitude: 1 nmi/h
    assert rms == pytest.approx(ins.drift_rms_m(3600.0), rel=0.3)
    # Noise-free INS: trapezoidal dead reckoning reproduces the track exactly.
    exact = InsModel(sigma_velocity_mps=0.0, bias_random_walk_mps_per_sqrt_s=0.0)
    t = exact.simulate(tr, np.random.default_rng(0)).table
    dr = np.sum(0.5 * (t.velocity_east_mps[1:] + t.velocity_east_mps[:-1]))
    assert dr == pytest.approx(tr.east_m[-1] - tr.east_m[0], abs=1e-6)


def test_no_return_is_reported_past_the_vertical():
    """Cells and contacts almost under the sonar (a few metres of range, 150 m below) with
    20° of elevation noise: a measured elevation past -90° is not reported (the log format
    keeps elevations in [-pi/2, pi/2]; a 2-hour transit once wrote -1.5724 rad and its
    log could not be saved); the others are, with the noise they were drawn with."""
    contacts = np.array([[1.0, 2.0], [-2.0, 3.0], [0.0, 400.0]])
    world = _world(contact_positions=contacts)
    fls = FlsModel(
        max_range_m=40.0, min_range_m=1.0, sector_rad=np.radians(120.0), detection_probability=1.0,
        false_alarm_rate_per_ping=0.0, sigma_elevation_rad=np.radians(20.0),
    )  # fmt: skip
    out = fls.simulate(world, _track(duration_s=30.0, speed_mps=0.1), np.random.default_rng(3))
    quiet = _quiet(max_range_m=40.0, min_range_m=1.0, sector_rad=np.radians(120.0))
    ref = quiet.simulate(world, _track(duration_s=30.0, speed_mps=0.1), np.random.default_rng(3))
    for got, full in ((out.fan, ref.fan), (out.detections, ref.detections)):
        assert len(got) > 0
        assert np.all(np.abs(got.elevation_rad) <= 0.5 * np.pi)
        assert len(got) < len(full)  # some were past the vertical and dropped
