"""Crossing from one EOF group (region) to the next along the track."""

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile, build_eof_basis
from graphslam.backend.graph import GraphBuilder, SmootherConfig, eof_transfer, smooth_online
from graphslam.factors.keys import A
from graphslam.scenarios.config import load_scenario

BOUNDARY_EAST_M = -222300.0  # halfway between the moved R3 and R4 casts


@pytest.fixture(scope="module")
def crossing_log():
    """seed-4.1 (heading west from -222240 m) with the R3 casts moved behind the start and
    the R4 casts ahead, so that the nearest historical cast changes group at -222300 m."""
    log = load_scenario("seed-4.1-nav-correction").simulate(seed=41)
    casts = log.casts
    east = casts.east_m.copy()
    north = casts.north_m.copy()
    east[casts.group == "R3-shelf-break"] = BOUNDARY_EAST_M + 200.0
    east[casts.group == "R4-mid-shelf"] = BOUNDARY_EAST_M - 200.0
    north[:] = 0.0
    return replace(log, casts=replace(casts, east_m=east, north_m=north))


def test_transfer_projects_the_old_profile_onto_the_new_basis():
    rng = np.random.default_rng(5)
    z_old = np.array([0, 10, 25, 50, 80, 120, 200, 300.0])
    z_new = np.array([0, 5, 20, 40, 60, 100, 150, 250.0])

    def casts(z, base):
        shapes = np.stack([np.exp(-z / 50), np.exp(-(((z - 80) / 40) ** 2)), z / 300])
        return [
            SoundSpeedProfile(depth_m=z, speed_mps=base - 0.05 * z + rng.normal(0, 3, 3) @ shapes)
            for _ in range(6)
        ]

    old = build_eof_basis(casts(z_old, 1530.0), n_modes=4)
    new = build_eof_basis(casts(z_new, 1520.0), n_modes=3)
    transfer, offset = eof_transfer(old, new)
    assert transfer.shape == (3, 4)
    assert offset.shape == (3,)
    a = rng.normal(0, 2, 4)
    assert_allclose(transfer @ a + offset, new.project(old.profile(a)), atol=1e-9)


def test_epochs_follow_the_groups_along_the_track(crossing_log):
    builder = GraphBuilder(crossing_log.without_truth(), SmootherConfig())
    assert builder.epoch_group == ["R3-shelf-break", "R4-mid-shelf"]
    east = np.array([builder.dr.at(t)[0] for t in crossing_log.pings.time_s])
    epochs = np.array([builder.epoch_of(k) for k in range(len(crossing_log.pings))])
    assert_allclose(epochs, (east < BOUNDARY_EAST_M).astype(int))
    assert builder.model_of(1).basis.group == "R4-mid-shelf"
    # Switched off, or with a group named: one basis for the whole log.
    for cfg in (
        SmootherConfig().with_options(eof_crossing=False),
        SmootherConfig().with_options(eof_group="R3-shelf-break"),
    ):
        assert GraphBuilder(crossing_log.without_truth(), cfg).epoch_group == ["R3-shelf-break"]


def test_a_crossing_factor_ties_the_two_epochs(crossing_log):
    builder = GraphBuilder(
        crossing_log.without_truth(), SmootherConfig().with_options(seabed=False)
    )
    values = gtsam.Values()
    crossing = None
    for k in range(len(crossing_log.pings)):
        graph, new = builder.ping(k, values.atVector)
        values.insert(new)
        for i in range(graph.size()):
            f = graph.at(i)
            if set(f.keys()) == {A(0), A(1)}:
                crossing = f
    assert crossing is not None
    transfer, offset = eof_transfer(builder.model_of(0).basis, builder.model_of(1).basis)
    # Initialized as the old profile carried over: the factor's error is zero there.
    assert_allclose(values.atVector(A(1)), transfer @ values.atVector(A(0)) + offset, atol=1e-9)
    assert crossing.error(values) < 1e-12


def test_smoothing_across_the_crossing(crossing_log):
    est = smooth_online(crossing_log, SmootherConfig().with_options(seabed=False))
    k1 = GraphBuilder(crossing_log.without_truth(), SmootherConfig()).model_of(1).n_coefficients
    assert est.eof_coefficients.shape[0] == 2
    assert np.all(np.isfinite(est.eof_coefficients[1, :k1]))
    assert np.all(np.isfinite(est.ssp_speed_mps))
    assert np.all(np.isfinite(est.ssp_sigma_mps))
    assert est.info["eof_group_of_epoch"] == ["R3-shelf-break", "R4-mid-shelf"]
    assert set(np.unique(est.ssp_epoch_of_ping)) == {0, 1}


@pytest.fixture(scope="module")
def still_water_log():
    """seed-4.1 stretched to 4 min at constant depth (50 m)."""
    from graphslam.scenarios.config import scenario_with_overrides

    return scenario_with_overrides(
        "seed-4.1-nav-correction", {"trajectory": {"duration_s": 240.0}}
    ).simulate()


def _epoch_starts_s(log, **epochs):
    from graphslam.backend.config import EpochConfig

    config = SmootherConfig(epochs=EpochConfig(**epochs))
    builder = GraphBuilder(log.without_truth(), config)
    ep = builder._epoch_of_ping
    return log.pings.time_s[np.flatnonzero(np.diff(ep)) + 1]


def test_a_new_epoch_where_the_velocimeter_says_the_water_changed(still_water_log):
    """The velocimeter less the basis' mean at the array depth, averaged over 30 s: a step of
    1 m/s at 100 s starts an epoch once the average has moved 0.5 m/s (half the window
    past the step, 115 s); still water (the readings held at their mean, with the
    sensor's 0.05 m/s noise), or a step of 0.3 m/s, none; an epoch is at least
    min_epoch_s long."""
    log = still_water_log
    vel = log.velocimeter
    rng = np.random.default_rng(4)
    still = np.full(vel.time_s.size, vel.speed_mps.mean()) + rng.normal(0.0, 0.05, vel.time_s.size)

    def stepped(size_mps, at_s=100.0):
        speed = still + np.where(vel.time_s >= at_s, size_mps, 0.0)
        return replace(log, velocimeter=replace(vel, speed_mps=speed))

    assert _epoch_starts_s(stepped(0.0)).size == 0
    # The simulated water itself changes by more than 0.5 m/s in these 4 minutes.
    assert _epoch_starts_s(log).size >= 1

    starts = _epoch_starts_s(stepped(1.0))
    assert starts.size == 1
    assert 112.0 <= starts[0] <= 118.0
    assert _epoch_starts_s(stepped(0.3)).size == 0
    assert _epoch_starts_s(stepped(-1.0)).size == 1
    # A step at 20 s: the epoch waits for min_epoch_s (60 s).
    early = _epoch_starts_s(stepped(1.0, at_s=20.0))
    np.testing.assert_allclose(early, [log.pings.time_s[np.searchsorted(log.pings.time_s, 60.0)]])
    # Off: no epoch from the water.
    assert _epoch_starts_s(stepped(1.0), water_change_mps=None).size == 0
