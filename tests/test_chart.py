"""The corrected chart: re-inverted soundings, propagated σ, gridding, NetCDF, errors vs truth."""

import dataclasses

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose, assert_array_equal

from graphslam.acoustics import SoundSpeedProfile
from graphslam.backend import chart, s44
from graphslam.backend.metrics import truth_estimate
from graphslam.missionlog import FanTable
from graphslam.scenarios.sensors import FlsModel, InsModel
from graphslam.scenarios.simulate import simulate_mission
from graphslam.scenarios.trajectory import straight
from graphslam.scenarios.world import UniformWorld

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
FLS_SIGMAS = {
    "sigma_time_s": 2e-4,
    "sigma_elevation_rad": float(np.radians(0.3)),
    "sigma_bearing_rad": float(np.radians(0.3)),
}


@pytest.fixture(scope="module")
def clean_log():
    """Noise-free sonar and heading over a flat 210 m seabed, heading 30° (pings on INS samples)."""
    fls = FlsModel(
        sigma_time_s=0.0,
        sigma_elevation_rad=0.0,
        sigma_bearing_rad=0.0,
        ping_interval_s=1.0,
        max_range_m=1000.0,
        fan_n_bearings=7,
        fan_n_ranges=10,
        false_alarm_rate_per_ping=0.0,
        # A level sonar at rest during each echo (format 1.0's): the fan's soundings are then
        # exact (the INS attitude's noise and what the chart does not model of a moving
        # sonar would not be: benchmarks/motion_effect.py --fan).
        motion_compensated=True,
        attitude_stabilized=True,
    )
    return simulate_mission(
        UniformWorld(profile=SUMMER, seabed_m=210.0),
        straight(duration_s=6.0, heading_rad=np.radians(30.0), depth_m=60.0),
        ins=InsModel(sigma_heading_rad=0.0),
        fls=fls,
        rng=np.random.default_rng(3),
    )


def _with_fls_sigmas(log):
    """The log without truth, its FLS metadata saying σ_τ = 0.2 ms, σ_θ = σ_φ = 0.3°."""
    sensors = {name: dict(meta) for name, meta in log.sensors.items()}
    sensors["fls"].update(FLS_SIGMAS)
    return dataclasses.replace(log.without_truth(), sensors=sensors)


def _shifted(est, *, d_position=(0.0, 0.0, 0.0), position_cov=None, ssp_sigma=None):
    changes = {"position_m": est.position_m + np.asarray(d_position)}
    if position_cov is not None:
        changes["position_cov_m2"] = np.broadcast_to(position_cov, est.position_cov_m2.shape)
    if ssp_sigma is not None:
        changes["ssp_sigma_mps"] = np.full_like(est.ssp_sigma_mps, ssp_sigma)
    return dataclasses.replace(est, **changes)


def _xyz(s):
    return np.stack([s.east_m, s.north_m, s.depth_m], axis=-1)


# -- soundings ----------------------------------------------------------------


def test_perfect_estimate_lands_on_the_true_fan_points(clean_log):
    est = truth_estimate(clean_log, position_sigma_m=0.0)
    s = chart.soundings(clean_log.without_truth(), est)
    err = chart.sounding_errors(clean_log, s)
    assert len(s) == len(clean_log.fan) == 490
    assert s.valid.all()
    assert np.max(err.horizontal_m) < 0.01
    assert np.max(np.abs(err.vertical_m)) < 0.01
    assert_array_equal(s.ping_index, clean_log.fan.ping_index)
    summary = chart.chart_error_summary(clean_log, s)
    assert summary["chart_n_valid"] == 490
    assert summary["chart_vertical_rms_m"] < 0.01
    assert summary["chart_fraction_within_tvu_special"] == 1.0


def test_measurement_sigma_matches_monte_carlo(clean_log):
    """First-order σ of (east, north, depth) from (τ, θ, φ) noise vs 1000 noisy replicas."""
    base = _with_fls_sigmas(clean_log)
    est = truth_estimate(clean_log, position_sigma_m=0.0)  # position cov 0, SSP σ 0
    nominal = chart.soundings(base, est)
    assert_allclose(nominal.cov_position_m2, 0.0, atol=0.0)
    assert_allclose(nominal.cov_ssp_m2, 0.0, atol=0.0)
    rows = np.flatnonzero(clean_log.fan.ping_index == 0)
    n_mc = 1000
    rep = np.repeat(rows, n_mc)
    noise = np.random.default_rng(11).standard_normal((rep.size, 3))
    fan = clean_log.fan
    noisy = FanTable(
        ping_index=fan.ping_index[rep],
        two_way_time_s=fan.two_way_time_s[rep] + FLS_SIGMAS["sigma_time_s"] * noise[:, 0],
        elevation_rad=fan.elevation_rad[rep] + FLS_SIGMAS["sigma_elevation_rad"] * noise[:, 1],
        bearing_rad=fan.bearing_rad[rep] + FLS_SIGMAS["sigma_bearing_rad"] * noise[:, 2],
    )
    mc = chart.soundings(dataclasses.replace(base, fan=noisy), est)
    samples = _xyz(mc).reshape(rows.size, n_mc, 3)
    assert np.isfinite(samples).all()
    mc_sigma = samples.std(axis=1, ddof=1)
    propagated = np.sqrt(np.diagonal(nominal.cov_m2[rows], axis1=1, axis2=2))
    ratio = mc_sigma / propagated
    assert_allclose(ratio, 1.0, atol=0.10)
    # The vertical σ is the one S-44 checks: it must not be biased either way.
    assert abs(np.mean(ratio[:, 2]) - 1.0) < 0.02


def test_position_covariance_propagates_through_the_sonar_depth(clean_log):
    """cov_position = J P Jᵀ: against a finite difference of soundings in the sonar depth."""
    log = clean_log.without_truth()
    est = truth_estimate(clean_log, position_sigma_m=0.0)
    s = chart.soundings(log, _shifted(est, position_cov=np.diag([0.0, 0.0, 1.0])))
    delta = 0.005
    up = chart.soundings(log, _shifted(est, d_position=(0.0, 0.0, delta)))
    down = chart.soundings(log, _shifted(est, d_position=(0.0, 0.0, -delta)))
    slope = (_xyz(up) - _xyz(down)) / (2.0 * delta)
    assert_allclose(s.cov_position_m2, slope[:, :, None] * slope[:, None, :], rtol=1e-3, atol=1e-8)
    # East and north enter with unit Jacobian.
    s_h = chart.soundings(log, _shifted(est, position_cov=np.diag([4.0, 9.0, 0.0])))
    assert_allclose(s_h.cov_position_m2[:, 0, 0], 4.0, rtol=1e-12)
    assert_allclose(s_h.cov_position_m2[:, 1, 1], 9.0, rtol=1e-12)
    assert_allclose(s_h.cov_position_m2[:, 2, 2], 0.0, atol=1e-12)


def test_ssp_sigma_term_is_the_shift_of_the_profile_plus_sigma(clean_log):
    log = clean_log.without_truth()
    est = truth_estimate(clean_log, position_sigma_m=0.0)
    s = chart.soundings(log, _shifted(est, ssp_sigma=0.5))
    faster = dataclasses.replace(est, ssp_speed_mps=est.ssp_speed_mps + 0.5)
    d = _xyz(chart.soundings(log, faster)) - _xyz(s)
    assert_allclose(s.cov_ssp_m2, d[:, :, None] * d[:, None, :], rtol=1e-9, atol=1e-12)
    # A faster profile stretches the ray: soundings come out deeper (depth σ of order dm).
    assert np.all(d[:, 2] > 0.0)
    assert 0.01 < np.median(np.sqrt(s.cov_ssp_m2[:, 2, 2])) < 1.0
    # Unknown SSP σ gives an unknown (NaN) total, not a zero.
    unknown = chart.soundings(log, _shifted(est, ssp_sigma=np.nan))
    assert np.isnan(unknown.cov_m2).all()
    assert np.isfinite(unknown.depth_m).all()


def test_estimate_shifted_east_shifts_the_chart_by_10_m(clean_log):
    log = clean_log.without_truth()
    est = truth_estimate(clean_log)
    s0 = chart.soundings(log, est)
    s1 = chart.soundings(log, _shifted(est, d_position=(10.0, 0.0, 0.0)))
    assert_allclose(s1.east_m - s0.east_m, 10.0, atol=1e-9)
    assert_allclose(s1.north_m, s0.north_m, atol=1e-9)
    assert_allclose(s1.depth_m, s0.depth_m, atol=1e-9)
    err = chart.sounding_errors(clean_log, s1)
    assert_allclose(err.east_m, 10.0, atol=0.01)
    # Gridded in the local frame: the same cells, 10 m further east.
    b = (-1000.0, 1000.0, -200.0, 1400.0)
    g0 = chart.grid_chart(s0, cell_m=10.0, bounds=b, crs=None)
    g1 = chart.grid_chart(
        s1, cell_m=10.0, bounds=(b[0] + 10.0, b[1] + 10.0, b[2], b[3]), crs=None
    )
    assert_allclose(g1.x.values - g0.x.values, 10.0)
    assert_array_equal(g1.n_soundings.values, g0.n_soundings.values)
    assert_allclose(g1.depth.values, g0.depth.values, atol=1e-9, equal_nan=True)


def test_soundings_refuse_an_estimate_of_the_wrong_length(clean_log):
    est = truth_estimate(clean_log)
    short = dataclasses.replace(
        est,
        **{
            name: getattr(est, name)[:3]
            for name in (
                "time_s", "position_m", "position_cov_m2", "bias_mps", "bias_cov",
                "ssp_epoch_of_ping", "latency_s",
            )
        },
    )
    with pytest.raises(ValueError, match="estimate.time_s has 3 rows, the log has 7 pings"):
        chart.soundings(clean_log, short)


# -- gridding -------------------------------------------------------------------


def _hand_soundings(east, north, depth, sigma_z, sigma_h=1.0):
    n = len(east)
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = sigma_h**2
    cov[:, 2, 2] = np.asarray(sigma_z, dtype=float) ** 2
    return chart.Soundings(
        fan_index=np.arange(n),
        ping_index=np.zeros(n, dtype=int),
        east_m=east,
        north_m=north,
        depth_m=depth,
        range_m=np.full(n, 100.0),
        cov_m2=cov,
        cov_position_m2=np.zeros((n, 3, 3)),
        cov_measurement_m2=cov,
        cov_ssp_m2=np.zeros((n, 3, 3)),
        method="hand",
    )


def test_cell_mean_uncertainty_and_order_by_hand():
    # Three soundings in cell (0, 0), one in cell (1, 0) of a 25 m grid.
    s = _hand_soundings(
        east=[5.0, 10.0, 20.0, 30.0],
        north=[5.0, 5.0, 20.0, 5.0],
        depth=[100.0, 101.0, 102.0, 50.0],
        sigma_z=[0.1, 0.2, 0.2, 0.1],
    )
    g = chart.grid_chart(s, cell_m=25.0, bounds=(0.0, 50.0, 0.0, 25.0))
    w = np.array([100.0, 25.0, 25.0])
    z = np.array([100.0, 101.0, 102.0])
    mean = np.sum(w * z) / w.sum()  # 100.5
    spread2 = np.sum(w * (z - mean) ** 2) / w.sum()  # 0.55
    sigma_corr = np.sum(w * [0.1, 0.2, 0.2]) / w.sum()  # 0.15
    assert_allclose(g.depth.values[0, 0], mean, rtol=1e-12)
    assert_allclose(g.depth_uncertainty.values[0, 0], np.sqrt(sigma_corr**2 + spread2), rtol=1e-12)
    assert_allclose(g.depth.values[0, 1], 50.0)
    assert_allclose(g.depth_uncertainty.values[0, 1], 0.1)
    assert_array_equal(g.n_soundings.values, [[3, 1]])
    assert_allclose(g.horizontal_uncertainty.values, 1.0)
    gi = chart.grid_chart(s, cell_m=25.0, bounds=(0.0, 50.0, 0.0, 25.0), errors_correlated=False)
    assert_allclose(
        gi.depth_uncertainty.values[0, 0], np.sqrt(1.0 / w.sum() + spread2), rtol=1e-12
    )
    # Cell (0, 0): 1.96 * 0.755 = 1.48 m > TVU_1a(100.5) = 1.40, <= TVU_2 = 2.52: order 2.
    # Cell (1, 0): 0.196 m <= TVU_special(50) = 0.45, 2.45 m > THU_special = 2 m: order 1a.
    meanings = g.s44_order.attrs["flag_meanings"].split()
    codes = dict(zip(meanings, g.s44_order.attrs["flag_values"].tolist(), strict=True))
    assert g.s44_order.values.tolist() == [[codes["order_2"], codes["order_1a"]]]
    assert meanings == ["no_soundings", "no_order_met", "order_2", "order_1a", "special"]


def test_gridding_conserves_soundings_and_labels_cells(clean_log):
    log = _with_fls_sigmas(clean_log)
    s = chart.soundings(log, truth_estimate(clean_log, position_sigma_m=1.0))
    g = chart.grid_chart(s, cell_m=25.0)
    assert int(g.n_soundings.sum()) == int(s.valid.sum()) == 490
    assert g.attrs["n_soundings_outside"] == 0
    assert np.all(np.diff(g.x.values) > 0)
    assert np.all(np.diff(g.y.values) > 0)
    assert g.depth.dims == ("y", "x")
    has = g.n_soundings.values > 0
    assert np.all(np.isfinite(g.depth.values[has]))
    assert np.all(np.isnan(g.depth.values[~has]))
    assert np.all(g.s44_order.values[~has] == 0)
    labels = s44.order_met(
        g.depth.values[has],
        g.depth_uncertainty.values[has],
        g.horizontal_uncertainty.values[has][:, None, None] ** 2 * np.eye(2),
    )
    meanings = g.s44_order.attrs["flag_meanings"].split()
    name_of = {"no_order_met": "none", "order_2": "2", "order_1a": "1a", "special": "special"}
    got = [name_of[meanings[c]] for c in g.s44_order.values[has]]
    assert got == labels.tolist()
    # Flat 210 m seabed: every cell's mean lies within a few σ of it.
    assert np.all(np.abs(g.depth.values[has] - 210.0) < 4.0 * g.depth_uncertainty.values[has])
    # A bounds box (local frame) holding part of the soundings: inside + outside = all.
    part = chart.grid_chart(s, cell_m=25.0, bounds=(-500.0, 200.0, 0.0, 600.0), crs=None)
    assert int(part.n_soundings.sum()) + part.attrs["n_soundings_outside"] == 490
    assert 0 < int(part.n_soundings.sum()) < 490


def test_grid_refuses_bad_arguments():
    s = _hand_soundings(east=[5.0], north=[5.0], depth=[10.0], sigma_z=[0.1])
    with pytest.raises(ValueError, match="cell_m = 0"):
        chart.grid_chart(s, cell_m=0.0)
    with pytest.raises(ValueError, match="bounds"):
        chart.grid_chart(s, bounds=(10.0, 0.0, 0.0, 10.0))


# -- NetCDF ---------------------------------------------------------------------


def test_netcdf_round_trip_with_cf_attributes(clean_log, tmp_path):
    s = chart.soundings(_with_fls_sigmas(clean_log), truth_estimate(clean_log))
    g = chart.grid_chart(s, cell_m=50.0, crs=None)  # local frame; UTM: tests/test_export.py
    path = chart.write_chart(g, tmp_path / "chart.nc")
    with xr.open_dataset(path, engine="h5netcdf") as back:
        back.load()
    assert back.attrs["Conventions"] == "CF-1.8"
    assert "title" in back.attrs
    assert "grid_chart" in back.attrs["history"]
    assert back.depth.dims == ("y", "x")
    assert back.depth.attrs["standard_name"] == "sea_floor_depth_below_sea_surface"
    assert back.depth.attrs["units"] == "m"
    assert back.depth.attrs["positive"] == "down"
    assert back.x.attrs["standard_name"] == "projection_x_coordinate"
    assert back.y.attrs["units"] == "m"
    assert back.lat.attrs["units"] == "degrees_north"
    assert back.lon.dims == ("x",)
    # Origin 32.8 N, 78.9 W (UniformWorld defaults); 1 m north = 1/111195 degree.
    assert_allclose(back.lat.values, 32.8 + g.y.values / 111194.93, rtol=0, atol=1e-7)
    assert_allclose(back.depth.values, g.depth.values, equal_nan=True)
    assert_allclose(back.depth_uncertainty.values, g.depth_uncertainty.values, equal_nan=True)
    assert_array_equal(back.n_soundings.values, g.n_soundings.values)
    assert back.s44_order.dtype == np.int8
    assert_array_equal(back.s44_order.values, g.s44_order.values)
    assert_array_equal(back.s44_order.attrs["flag_values"], [0, 1, 2, 3, 4])
    assert back.s44_order.attrs["flag_meanings"].split()[0] == "no_soundings"


def test_write_chart_refuses_what_gmt_would_misread(clean_log, tmp_path):
    s = chart.soundings(_with_fls_sigmas(clean_log), truth_estimate(clean_log))
    g = chart.grid_chart(s, cell_m=50.0)
    with pytest.raises(ValueError, match="coordinate 'x' does not increase"):
        chart.write_chart(g.isel(x=slice(None, None, -1)), tmp_path / "bad.nc")
    with pytest.raises(ValueError, match="variable 'depth' has dimensions"):
        chart.write_chart(g.transpose("x", "y", ...), tmp_path / "bad.nc")


# -- a real scenario ------------------------------------------------------------


def test_seed_scenario_errors_agree_with_the_propagated_sigma():
    """Seed §4.1 (summer shelf break, 2 km fan) with the truth as the estimate.

    Errors are then the sonar's own noise; the propagated σ must explain
    them: about 95 % within 1.96 σ vertically (the first-order σ is a little
    optimistic for rays grazing the surface) and at least 95 % within the
    conservative 2.45 √λ_max horizontally.
    """
    from graphslam.scenarios.config import load_scenario

    log = load_scenario("seed-4.1-nav-correction").simulate()
    s = chart.soundings(log.without_truth(), truth_estimate(log))
    err = chart.sounding_errors(log, s)
    ok = s.valid
    assert ok.mean() > 0.97  # a few steep upward rays reach the surface and are lost
    v_ratio = np.abs(err.vertical_m[ok]) / s.sigma_vertical_m[ok]
    assert np.mean(v_ratio <= 1.96) > 0.9
    h95 = s44.horizontal_95_m(s.horizontal_cov_m2[ok])
    assert np.mean(err.horizontal_m[ok] <= h95) > 0.95
    summary = chart.chart_error_summary(log, s)
    assert abs(summary["chart_vertical_bias_m"]) < 1.0
    assert summary["chart_fraction_within_thu_2"] == 1.0


def test_soundings_refuse_missing_noise_figures_and_bad_epochs(clean_log):
    est = truth_estimate(clean_log)
    sensors = {name: dict(meta) for name, meta in clean_log.sensors.items()}
    del sensors["fls"]["sigma_time_s"]
    with pytest.raises(ValueError, match=r"sensors\['fls'\] has no 'sigma_time_s'"):
        chart.soundings(dataclasses.replace(clean_log, sensors=sensors), est)
    wrong = dataclasses.replace(est, ssp_epoch_of_ping=est.ssp_epoch_of_ping + 100)
    with pytest.raises(ValueError, match=r"ssp_epoch_of_ping\[0\] = 100"):
        chart.soundings(clean_log, wrong)


# -- calibration ----------------------------------------------------------------


def test_calibration_counts_the_truth_inside_the_claimed_95_percent(clean_log):
    """Errors put by hand at known multiples of σ: the coverages are exact fractions."""
    log = _with_fls_sigmas(clean_log)
    s = chart.soundings(log, truth_estimate(clean_log, position_sigma_m=1.0))
    err = chart.sounding_errors(clean_log, s)
    assert np.max(np.abs(err.vertical_m)) < 1e-6  # noise-free log, exact estimate
    n = len(s)
    sigma_z = s.sigma_vertical_m
    # Every 5th sounding 2.5 σ too deep (outside 1.96 σ), the rest 1.5 σ (inside).
    k = np.where(np.arange(n) % 5 == 0, 2.5, 1.5)
    shifted = dataclasses.replace(s, depth_m=s.depth_m + k * sigma_z)
    cal = chart.chart_calibration(clean_log, shifted, crs=None)
    assert cal["chart_sounding_n_scored"] == n
    assert_allclose(cal["chart_sounding_tvu_coverage"], 1.0 - np.mean(k > 1.96), rtol=1e-12)
    assert cal["chart_sounding_thu_coverage"] == 1.0
    assert cal["chart_sounding_ellipse_coverage"] == 1.0
    # Every sounding 1 m east: radius 2.45 √λmax vs the ellipse's exact 95 % region.
    moved = dataclasses.replace(s, east_m=s.east_m + 1.0)
    cal = chart.chart_calibration(clean_log, moved, crs="utm")
    h95 = s44.horizontal_95_m(s.horizontal_cov_m2)
    assert np.all(h95 > 2.45)  # σ ≥ 1 m from the position alone: 1 m is always inside
    assert cal["chart_sounding_thu_coverage"] == 1.0
    assert cal["chart_cell_thu_coverage"] == 1.0
    # All soundings 10 σ too deep: no sounding and no cell is covered.
    deep = dataclasses.replace(s, depth_m=s.depth_m + 10.0 * sigma_z + 50.0)
    cal = chart.chart_calibration(clean_log, deep)
    assert cal["chart_sounding_tvu_coverage"] == 0.0
    assert cal["chart_cell_tvu_coverage"] == 0.0
    assert cal["chart_cell_n_scored"] > 10
    summary = chart.chart_error_summary(clean_log, deep)
    assert summary["chart_cell_tvu_coverage"] == 0.0
