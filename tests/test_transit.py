"""The seed's transit world: frame, seabed, SSP field, perturbations, casts, contacts, plots."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import eigenrays
from graphslam.plots.world import plot_transit_profiles, plot_transit_section
from graphslam.scenarios.transit import (
    REGION_NAMES,
    SabTransitConfig,
    SabTransitWorld,
    draw_wave_field,
)
from graphslam.units import NAUTICAL_MILE_M

SEED = 20240801
QUIET = {
    "mesoscale_rms_c": 0.0,
    "internal_wave_rms_m": 0.0,
    "intrusion_probability": 0.0,
    "roughness_rms_m": 0.0,
}


@pytest.fixture(scope="module")
def world() -> SabTransitWorld:
    return SabTransitWorld.build(np.random.default_rng(SEED))


@pytest.fixture(scope="module")
def quiet() -> SabTransitWorld:
    return SabTransitWorld.build(np.random.default_rng(SEED), **QUIET)


def _at(world, along_nmi, cross_m=0.0):
    east, north = world.position_at(along_nmi * NAUTICAL_MILE_M, cross_m)
    return float(east), float(north)


def _water_jumps(world, along_nmi, time_s=0.0):
    """Largest |Δc| (m/s) in the water column between consecutive profiles."""
    largest = 0.0
    prev = None
    for s in along_nmi:
        east, north = _at(world, s)
        seabed = float(world.seabed_depth_m(east, north))
        speed = world.sound_speed_profile(east, north, time_s).speed_mps
        wet = world.truth_depth_grid_m() <= seabed
        if prev is not None:
            largest = max(largest, float(np.abs(speed - prev[0])[wet & prev[1]].max()))
        prev = (speed, wet)
    return largest


# -- frame and mapping ---------------------------------------------------------


@pytest.mark.parametrize(
    ("along_nmi", "longitude_deg"),
    [(0.0, -76.52), (24.0, -77.0), (90.0, -78.3), (120.0, -78.9), (142.0, -79.33)],
    ids=["start", "R1", "R2", "R3", "R4"],
)
def test_longitude_mapping(world, along_nmi, longitude_deg):
    assert_allclose(world.longitude_at(along_nmi * NAUTICAL_MILE_M), longitude_deg, atol=0.01)


def test_position_helpers_round_trip(world):
    along = np.array([0.0, 1000.0, 222_240.0])
    cross = np.array([-1500.0, 0.0, 700.0])
    east, north = world.position_at(along, cross)
    assert_allclose(east, -along)
    assert_allclose(world.along_track_m(east, north), along)
    assert_allclose(north, cross)
    # One degree of longitude at 32.8 N is 50.47 nmi.
    assert_allclose(world.metres_per_degree_longitude / NAUTICAL_MILE_M, 50.47, atol=0.01)


def test_regions_in_order_along_track(world):
    names = [world.region(*_at(world, s)) for s in np.arange(0.0, 160.5, 0.5)]
    index = [REGION_NAMES.index(n) for n in names]
    assert np.all(np.diff(index) >= 0)
    assert sorted(set(names), key=REGION_NAMES.index) == list(REGION_NAMES)
    for along, name in [
        (24.0, "R1-offshore"),
        (90.0, "R2-gulf-stream"),
        (120.0, "R3-shelf-break"),
        (142.0, "R4-mid-shelf"),
    ]:
        assert world.region(*_at(world, along)) == name


def test_region_weights_partition_unity(world):
    along = np.linspace(-10.0, 170.0, 721) * NAUTICAL_MILE_M
    w = world.region_weights(along)
    assert w.shape == (721, 4)
    assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    assert w.min() >= 0.0
    # Pure archetypes away from the boundaries, e.g. at the seed's 100 and 120 nmi.
    assert_allclose(world.region_weights(100.0 * NAUTICAL_MILE_M), [0, 1, 0, 0], atol=1e-12)
    assert_allclose(world.region_weights(120.0 * NAUTICAL_MILE_M), [0, 0, 1, 0], atol=1e-12)


# -- seabed ------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, SEED], ids=["seed0", "seed1", "seed-fixture"])
def test_seed_depths_at_120_and_121_nmi(seed):
    world = SabTransitWorld.build(np.random.default_rng(seed))
    d121 = float(world.seabed_depth_m(*_at(world, 121.0)))
    d120 = float(world.seabed_depth_m(*_at(world, 120.0)))
    assert 207.6 - 1e-9 <= d121 <= 212.0
    assert 230.0 <= d120 <= 260.0


def test_smooth_seabed_shape(world):
    along = np.arange(0.0, 160.01, 0.05)
    east, north = world.position_at(along * NAUTICAL_MILE_M)
    smooth = world.smooth_seabed_depth_m(east, north)
    inner = (along >= 100.0) & (along <= 140.0)
    assert np.all(np.diff(smooth[inner]) <= 0.0)
    plateau = (along >= 60.0) & (along <= 105.0)
    assert 500.0 <= smooth[plateau].min()
    assert smooth[plateau].max() <= 1000.0
    assert smooth[along >= 135.0].max() < 60.0
    # Upper slope: 600 m to 60 m within 30-50 km, near 78.9 W.
    s600 = np.interp(-600.0, -smooth, along)
    s60 = np.interp(-60.0, -smooth, along)
    assert 30e3 <= (s60 - s600) * NAUTICAL_MILE_M <= 50e3
    mid = world.longitude_at(0.5 * (s600 + s60) * NAUTICAL_MILE_M)
    assert abs(mid + 78.9) < 0.15


def test_seabed_roughness(world):
    along = np.arange(20.0, 100.0, 0.01) * NAUTICAL_MILE_M  # 18.52 m steps
    east, north = world.position_at(along)
    rough = world.seabed_depth_m(east, north) - world.smooth_seabed_depth_m(east, north)
    assert 1.0 <= rough.std() <= 3.5
    assert np.abs(rough).max() < 12.0
    assert np.abs(np.diff(rough)).max() < 3.0  # slopes under 10 degrees
    lag = 5  # 93 m
    corr = np.corrcoef(rough[:-lag], rough[lag:])[0, 1]
    assert corr > 0.5
    # Anchored at the seed's contact: exactly the smooth depth there.
    assert abs(float(world.roughness_m(*_at(world, 121.0)))) < 1e-9


def test_seabed_vectorized_and_cross_track_weak(world):
    east, north = world.position_at(
        np.full((3, 4), 115.0 * NAUTICAL_MILE_M), np.linspace(-1500.0, 1500.0, 4)
    )
    depth = world.smooth_seabed_depth_m(east, north)
    assert world.seabed_depth_m(east, north).shape == (3, 4)
    # 3 km across the track on the upper slope moves the depth by tens of m
    # at most, against ~370 m over 3 km along it.
    assert 0.0 < np.ptp(depth[0]) < 40.0


def test_queries_outside_domain_raise(world):
    with pytest.raises(ValueError, match="outside the world's domain"):
        world.seabed_depth_m(*_at(world, 175.0))
    with pytest.raises(ValueError, match="outside the world's domain"):
        world.sound_speed_profile(*_at(world, 50.0, 25_000.0), 0.0)
    with pytest.raises(ValueError, match="time_s"):
        world.sound_speed_profile(0.0, 0.0, float("nan"))


def test_build_rejects_bad_options():
    with pytest.raises(TypeError, match="unknown option"):
        SabTransitWorld.build(np.random.default_rng(0), n_contact=3)
    with pytest.raises(ValueError, match="region_boundaries_nmi"):
        SabTransitConfig(region_boundaries_nmi=(55.0, 60.0, 134.0))
    with pytest.raises(ValueError, match="intrusion_probability"):
        SabTransitConfig(intrusion_probability=1.5)
    with pytest.raises(ValueError, match="extra_contacts"):
        SabTransitConfig(extra_contacts=((200.0, 0.0),))


# -- sound speed field ---------------------------------------------------------------


def test_profiles_valid_and_cover_seabed(world):
    grid = world.truth_depth_grid_m()
    assert grid[0] == 0.0
    assert grid.size <= 60
    for s in np.arange(0.0, 161.0, 10.0):
        for cross in (-1500.0, 0.0, 1500.0):
            east, north = _at(world, s, cross)
            seabed = float(world.seabed_depth_m(east, north))
            profile = world.sound_speed_profile(east, north, 3600.0)
            assert_allclose(profile.depth_m, grid)
            assert profile.bottom_m >= max(250.0, seabed + 50.0)
            profile.check_covers(seabed)


def test_start_and_seed_profiles_differ(world):
    z = np.arange(0.0, 201.0, 5.0)
    c0 = world.sound_speed_profile(*_at(world, 0.0), 0.0).speed(z)
    c120 = world.sound_speed_profile(*_at(world, 120.0), 0.0).speed(z)
    assert np.abs(c0 - c120).max() > 8.0
    clim0 = world.climatology_profile(*_at(world, 0.0)).speed(z)
    clim120 = world.climatology_profile(*_at(world, 120.0)).speed(z)
    assert np.abs(clim0 - clim120).max() > 10.0
    # Shape: the shelf-break profile loses > 25 m/s over the upper 200 m.
    assert c120[0] - c120[-1] > 25.0
    assert (c120[0] - c120[-1]) - (c0[0] - c0[-1]) > 8.0


def test_transitions_are_smooth(world, quiet):
    along = np.arange(100.0, 116.0, 100.0 / NAUTICAL_MILE_M)  # 100 m apart across R2|R3
    assert _water_jumps(quiet, along) < 0.3
    assert _water_jumps(world, along) < 2.0
    along = np.arange(130.0, 138.0, 100.0 / NAUTICAL_MILE_M)  # across R3|R4
    assert _water_jumps(quiet, along) < 0.3


def test_blend_is_of_temperature_salinity(quiet):
    """Half way between R2 and R3 the profile is not the mean of the two speeds."""
    east, north = _at(quiet, 108.0)
    mid = quiet.climatology_profile(east, north).speed_mps
    ends = [quiet.climatology_profile(*_at(quiet, s)).speed_mps for s in (104.0, 112.0)]
    assert np.abs(mid - 0.5 * (ends[0] + ends[1])).max() > 0.0
    assert np.all(mid <= np.maximum(*ends) + 0.5)
    assert np.all(mid >= np.minimum(*ends) - 0.5)


def test_same_seed_same_field_different_seed_different(world):
    again = SabTransitWorld.build(np.random.default_rng(SEED))
    other = SabTransitWorld.build(np.random.default_rng(SEED + 1))
    east, north = _at(world, 120.0, 300.0)
    c = world.sound_speed_profile(east, north, 1234.0).speed_mps
    assert np.array_equal(c, again.sound_speed_profile(east, north, 1234.0).speed_mps)
    assert np.array_equal(c, world.sound_speed_profile(east, north, 1234.0).speed_mps)
    assert np.abs(c - other.sound_speed_profile(east, north, 1234.0).speed_mps).max() > 0.05
    assert np.array_equal(world.contacts().east_m, again.contacts().east_m)


def test_time_variation_is_small_but_nonzero(world, quiet):
    east, north = _at(world, 120.0)
    times = np.arange(0.0, 6 * 3600.0 + 1.0, 600.0)
    speeds = np.array([world.sound_speed_profile(east, north, t).speed_mps for t in times])
    rms = float(np.sqrt(np.mean((speeds - speeds.mean(axis=0)) ** 2)))
    assert 0.02 < rms < 2.0
    still = np.array([quiet.sound_speed_profile(east, north, t).speed_mps for t in times[:3]])
    assert np.ptp(still, axis=0).max() == 0.0


def test_perturbation_amplitudes(world):
    assert_allclose(world.mesoscale.rms, 0.7, rtol=1e-12)
    assert_allclose(world.internal_waves.rms, 3.0, rtol=1e-12)
    periods_h = 2 * np.pi / world.internal_waves.omega / 3600.0
    assert periods_h.min() >= 1.0
    assert periods_h.max() <= 12.42 + 1e-9
    wavelengths_km = 2 * np.pi / np.hypot(world.mesoscale.kx, world.mesoscale.ky) / 1e3
    assert wavelengths_km.min() >= 30.0
    assert wavelengths_km.max() <= 150.0


def test_gulf_stream_intrusion_cools_the_bottom():
    cold = SabTransitWorld.build(np.random.default_rng(3), intrusion_probability=1.0)
    warm = SabTransitWorld.build(np.random.default_rng(3), intrusion_probability=0.0)
    assert warm.intrusion is None
    east, north = cold.intrusion.east_m, cold.intrusion.north_m
    assert 122.0 <= -east / NAUTICAL_MILE_M <= 140.0
    seabed = float(cold.seabed_depth_m(east, north))
    c_cold = cold.sound_speed_profile(east, north, 0.0)
    c_warm = warm.sound_speed_profile(east, north, 0.0)
    drop = c_warm.speed(seabed) - c_cold.speed(seabed)
    assert 4.0 < float(drop) < 8.0  # 2 °C at ~2.5-3 m/s per °C
    assert abs(float(c_warm.speed(0.0) - c_cold.speed(0.0))) < 1e-9
    far = _at(cold, 60.0)
    assert np.array_equal(
        cold.sound_speed_profile(*far, 0.0).speed_mps, warm.sound_speed_profile(*far, 0.0).speed_mps
    )
    # About 30 % of worlds have one.
    share = np.mean(
        [
            SabTransitWorld.build(
                np.random.default_rng(s), n_contacts=0, casts_per_region=0
            ).intrusion
            is not None
            for s in range(40)
        ]
    )
    assert 0.15 <= share <= 0.45


def test_wave_field_statistics():
    field = draw_wave_field(
        np.random.default_rng(5),
        n_modes=64,
        rms=2.0,
        wavelength_m=(100.0, 1000.0),
        period_s=(60.0, 600.0),
    )
    x = np.random.default_rng(6).uniform(-1e5, 1e5, 20_000)
    values = field(x, -x, 30.0)
    assert_allclose(values.std(), 2.0, rtol=0.1)
    assert_allclose(field.covariance(0.0, 0.0), 4.0, rtol=1e-12)
    assert np.abs(values).max() <= field.bound
    assert (
        draw_wave_field(np.random.default_rng(0), n_modes=8, rms=0.0, wavelength_m=(1.0, 2.0))(
            1.0, 2.0
        )
        == 0.0
    )


# -- the seed's geometry -----------------------------------------------------------


def test_eigenrays_at_the_seed_geometry(world):
    """Sonar at 50 m at 120 nmi, contact on the seabed at 121 nmi (seed §4.1)."""
    east, north = _at(world, 120.0)
    depth = float(world.seabed_depth_m(*_at(world, 121.0)))
    profile = world.sound_speed_profile(east, north, 0.0)
    rays = eigenrays(
        profile,
        source_depth_m=50.0,
        target_depth_m=depth,
        range_m=NAUTICAL_MILE_M,
        bottom_depth_m=depth,
    )
    # Measured for this seed: one eigenray, launched upward, turning once
    # (downward-refracting summer profile: the direct path falls short).
    assert len(rays) == 1
    assert rays[0].branch == "up-1"
    assert 0.0 < rays[0].launch_elevation_rad < np.radians(15.0)
    assert_allclose(rays[0].travel_time_s, NAUTICAL_MILE_M / 1520.0, rtol=0.02)


def test_seed_geometry_is_a_shadow_zone_in_the_bare_climatology(quiet):
    """Without perturbations the R3 archetype refracts the 50 m sonar's rays short of 1 nmi.

    Reflection-free rays reach 207.6 m no farther than ~1815 m (the ray
    grazing the mixed layer), so the seed's contact is reached only when the
    perturbations move the thermocline; from 60 m it is always reached.
    """
    profile = quiet.climatology_profile(*_at(quiet, 120.0))
    depth = float(quiet.seabed_depth_m(*_at(quiet, 121.0)))
    for source_m, expected in ((50.0, 0), (60.0, 1)):
        rays = eigenrays(
            profile,
            source_depth_m=source_m,
            target_depth_m=depth,
            range_m=NAUTICAL_MILE_M,
            bottom_depth_m=depth,
        )
        assert len(rays) == expected


# -- casts and contacts --------------------------------------------------------------


def test_historical_casts(world):
    casts = world.historical_casts()
    assert [c.group for c in casts] == [name for name in REGION_NAMES for _ in range(6)]
    for cast in casts:
        along = -cast.east_m / NAUTICAL_MILE_M
        lo, hi = world.region_span_nmi(cast.group)
        assert lo <= along <= hi
        assert abs(cast.north_m) <= 5556.0
        assert -42 * 86400.0 <= cast.time_s <= -2 * 86400.0
        assert_allclose(cast.profile.depth_m, world.truth_depth_grid_m())
        seabed = float(world.seabed_depth_m(cast.east_m, cast.north_m))
        truth = world.sound_speed_profile(cast.east_m, cast.north_m, cast.time_s)
        wet = cast.profile.depth_m <= seabed
        assert np.abs(cast.profile.speed_mps - truth.speed_mps)[wet].max() > 0.05


def test_contacts_on_the_seabed_near_track(world):
    contacts = world.contacts()
    assert len(contacts) == 30
    assert np.array_equal(contacts.contact_id, np.arange(30))
    assert np.abs(contacts.north_m).max() <= 1500.0
    along = -contacts.east_m / NAUTICAL_MILE_M
    assert along.min() >= 0.0
    assert along.max() <= 160.0
    assert_allclose(contacts.depth_m, world.seabed_depth_m(contacts.east_m, contacts.north_m))


def test_extra_contact_at_the_seed_position():
    world = SabTransitWorld.build(
        np.random.default_rng(7), n_contacts=4, extra_contacts=[(121.0, 0.0)]
    )
    contacts = world.contacts()
    assert len(contacts) == 5
    assert contacts.contact_id[0] == 0
    assert_allclose(contacts.east_m[0], -121.0 * NAUTICAL_MILE_M)
    assert contacts.north_m[0] == 0.0
    assert 207.6 - 1e-9 <= contacts.depth_m[0] <= 212.0


# -- figures -------------------------------------------------------------------------------


def test_transit_figures(quiet):
    plt.switch_backend("Agg")
    ax = plot_transit_section(quiet, step_nmi=4.0)
    low, high = ax.get_ylim()
    assert low > high
    assert low >= 1000.0
    assert [t.get_text().split("\n")[0] for t in ax.texts] == ["R1", "R2", "R3", "R4"]
    plt.close(ax.figure)
    ax = plot_transit_profiles(quiet)
    lines = [line for line in ax.lines if line.get_linestyle() != "None"]
    assert len(lines) == 2
    assert_allclose(lines[1].get_ydata()[-1], quiet.seabed_depth_m(*_at(quiet, 120.0)))
    assert ax.get_ylim()[0] > ax.get_ylim()[1]
    plt.close(ax.figure)
