"""The SSP-mismatch study (seed §3.3, Fig. 8): seabed returns, round trip, perceived errors."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics.raytrace import invert
from graphslam.acoustics.ssp import SoundSpeedProfile
from graphslam.plots.rays import plot_mismatch, plot_profiles, plot_rays
from graphslam.studies.mismatch import MismatchConfig, perceived_depth_at, run_mismatch

NMI_M = 1852.0


@pytest.fixture(scope="module")
def result():
    return run_mismatch()


@pytest.fixture(scope="module")
def result_no_reflection():
    return run_mismatch(MismatchConfig(reflect_surface=False))


@pytest.fixture(scope="module")
def result_70m():
    return run_mismatch(MismatchConfig(source_depth_m=70.0, reflect_surface=False))


def _turning_elevation_deg(ssp: SoundSpeedProfile, source_depth_m: float) -> float:
    """Steepest upward launch that turns below the surface: cos θ = c_s / max c above."""
    above = np.append(ssp.depth_m[ssp.depth_m < source_depth_m], source_depth_m)
    c_max = float(np.max(ssp.speed(above)))
    return float(np.degrees(np.arccos(float(ssp.speed(source_depth_m)) / c_max)))


def test_hit_points_lie_on_the_seabed(result):
    cfg = result.config
    assert_allclose(result.hit_depth_m, cfg.bottom_depth_m(result.hit_range_m), rtol=0, atol=1e-3)
    assert np.all((result.hit_range_m > 0.0) & (result.hit_range_m <= cfg.max_range_m))


def test_fan_keeps_every_downward_ray_and_the_upward_rays_that_turn(result):
    """Upward rays steeper than the turning angle reach the surface and give no return."""
    cfg = result.config
    launched = np.degrees(result.launch_elevation_rad)
    theta_turn = _turning_elevation_deg(result.true_profile, cfg.source_depth_m)
    up_expected = [a for a in cfg.fan_up_deg if a < theta_turn]
    assert_allclose(launched[launched <= 0.0], cfg.fan_down_deg, rtol=0, atol=1e-12)
    assert_allclose(launched[launched > 0.0], up_expected, rtol=0, atol=1e-12)
    assert len(up_expected) < len(cfg.fan_up_deg)  # some rays do reach the surface


def test_returns_inverted_with_the_true_profile_come_back_to_the_hit_points(result):
    r, z = invert(
        result.true_profile,
        source_depth_m=result.config.source_depth_m,
        two_way_time_s=result.two_way_time_s,
        elevation_rad=result.launch_elevation_rad,
    )
    assert_allclose(r, result.hit_range_m, rtol=0, atol=1e-3)
    assert_allclose(z, result.hit_depth_m, rtol=0, atol=1e-3)


def test_true_depth_one_mile_ahead(result):
    assert result.target_range_m == NMI_M
    assert_allclose(result.true_depth_at_target_m, 234.0 - 0.013 * NMI_M, rtol=0, atol=1e-9)


def test_eigenray_to_the_one_mile_point_is_consistent_with_the_fan(result):
    """One eigenray (up-1, measured 8.331 deg up), between the 8.0 and 8.5 deg fan rays."""
    (ray,) = result.eigenrays
    assert ray.branch == "up-1"
    launched = np.degrees(result.launch_elevation_rad)
    lo = result.hit_range_m[np.isclose(launched, 8.0)][0]
    hi = result.hit_range_m[np.isclose(launched, 8.5)][0]
    assert lo < NMI_M < hi
    assert 8.0 < np.degrees(ray.launch_elevation_rad) < 8.5


def test_without_surface_reflection_the_perceived_bottom_stops_short(result_no_reflection):
    """With the 60 m sonar the outdated R1 profile cannot place the 1-nmi return at all
    unless its inversion reflects rays at the surface.

    Measured: the farthest perceived fan point is the horizontal ray's, at
    1706.4 m, so the perceived depth at 1 nmi is NaN; the only eigenray
    (8.33 deg up) is steeper than R1's turning angle at 60 m, so traced with
    R1 it leaves through the surface (perceived NaN). Upward rays turn
    higher under R1 too: every upward return is perceived shallower than
    the true seabed.
    """
    result = result_no_reflection
    cfg = result.config
    assert np.isnan(result.perceived_depth_at_target_m)
    farthest = np.nanmax(result.perceived_range_m)
    # Regression guard around the measured 1706.4 m, not a physical constant.
    assert 1650.0 < farthest < NMI_M
    theta_old = _turning_elevation_deg(result.outdated_profile, cfg.source_depth_m)
    assert np.degrees(result.eigenrays[0].launch_elevation_rad) > theta_old
    assert np.all(np.isnan(result.eigenray_perceived_depth_m))
    up = result.launch_elevation_rad > 0.0
    ok = up & np.isfinite(result.perceived_depth_m)
    assert ok.sum() >= 5
    error = result.perceived_depth_m[ok] - cfg.bottom_depth_m(result.perceived_range_m[ok])
    assert np.all(error < -20.0)


def test_default_perceived_bottom_is_too_shallow(result):
    """Perceived bottom 1500 m ahead: 199.5 m against the true 214.5 m (measured, -15.0 m)."""
    cfg = result.config
    perceived = perceived_depth_at(result.perceived_range_m, result.perceived_depth_m, 1500.0)
    error = perceived - float(cfg.bottom_depth_m(1500.0))
    # Regression guard: within 15 % of the measured -15.0 m, not a physical constant.
    assert -15.0 * 1.15 < error < -15.0 * 0.85


def test_perceived_depth_one_mile_ahead_from_70_m(result_70m):
    """70 m sonar: perceived bottom 1 nmi ahead at 128.0 m, true 209.9 m (measured, -82.0 m).

    Three eigenrays (7.95, 1.40, 3.45 deg up); the steepest leaves R1
    through the surface, the others are perceived at 182.8 m and 128.9 m.
    """
    r = result_70m
    error = r.perceived_depth_at_target_m - r.true_depth_at_target_m
    assert abs(error) > 5.0
    # Regression guard: within 15 % of the measured -81.95 m, not a physical constant.
    assert -81.95 * 1.15 < error < -81.95 * 0.85
    assert error == pytest.approx(r.depth_error_at_target_m)
    assert len(r.eigenrays) == 3
    seen = r.eigenray_perceived_depth_m
    assert np.isnan(seen[0])
    assert_allclose(seen[1:], [182.81, 128.92], rtol=0.15)  # regression guard, as above


def test_surface_reflected_inversion_reaches_one_mile(result):
    """Default (the sonar's tracer reflects at the surface), measured: perceived 208.55 m
    against 209.92 m at 1 nmi, the eigenray perceived at 214.77 m (1857.6 m), but the
    single-ping chart over the fan is off by up to 186 m (median 4.6 m) where the
    perceived bottom folds back between 1.6 and 1.8 km.
    """
    assert np.isfinite(result.perceived_depth_at_target_m)
    # Regression guards around the measured values, not physical constants.
    assert result.depth_error_at_target_m == pytest.approx(-1.37, abs=1.5)
    assert_allclose(result.eigenray_perceived_depth_m, [214.77], atol=2.0)
    err = np.abs(result.fan_depth_error_m)
    assert np.nanmax(err) > 100.0
    assert 2.0 < np.nanmedian(err) < 8.0


def test_perceived_depth_at_interpolates_sorted_points():
    assert perceived_depth_at([300.0, 100.0, 200.0], [30.0, 10.0, 50.0], 250.0) == 40.0
    assert np.isnan(perceived_depth_at([np.nan, 100.0], [1.0, 10.0], 150.0))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"source_depth_m": 250.0}, "not below the sonar"),
        ({"max_range_m": 1000.0}, "beyond max_range_m"),
        ({"fan_down_deg": (), "fan_up_deg": ()}, "fan is empty"),
        (
            {"true_profile": SoundSpeedProfile(depth_m=[0.0, 200.0], speed_mps=[1520.0, 1510.0])},
            "deepest seabed",
        ),
    ],
    ids=["sonar-below-seabed", "target-beyond-search", "empty-fan", "profile-above-seabed"],
)
def test_config_rejects_bad_geometry(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MismatchConfig(**kwargs)


def test_plot_mismatch_draws_both_panels(result, tmp_path):
    plt.switch_backend("Agg")
    axes = plot_mismatch(result)
    n, k = result.two_way_time_s.size, len(result.eigenrays)
    assert len(axes) == 2
    assert len(axes[0].lines) == n + k + 2
    assert len(axes[1].lines) == n + 5
    for ax in axes:
        bottom, top = ax.get_ylim()
        # Depth points down, the surface at the top.
        assert top == 0.0
        assert bottom > 200.0
    path = tmp_path / "mismatch.png"
    axes[0].figure.savefig(path, dpi=50)
    plt.close(axes[0].figure)
    assert path.stat().st_size > 1000


def test_plot_profiles_and_rays(result, tmp_path):
    plt.switch_backend("Agg")
    ax = plot_profiles({"true": result.true_profile, "outdated": result.outdated_profile})
    assert len(ax.lines) == 2
    assert ax.get_ylim() == (1000.0, 0.0)
    ax = plot_rays(result.true_profile, 60.0, np.radians([-10.0, 0.0, 5.0, 15.0]), 2000.0, lw=1)
    assert len(ax.lines) == 4
    # The 15 deg ray reaches the surface before 2000 m and is drawn only that far.
    assert ax.lines[3].get_xdata().max() < 2000.0
    assert_allclose(ax.lines[1].get_xdata().max(), 2000.0, rtol=1e-9)
    ax.figure.savefig(tmp_path / "rays.png", dpi=50)
    plt.close("all")
