"""The posterior CRB (graphslam.backend.crlb) against an analytic bound and the smoother.

Pure INS from one fix is linear-Gaussian: the bound on the last ping's
horizontal position is the Kalman filter's covariance of the same model,
computed here from the log's figures and the dead-reckoning σ of
:func:`graphslam.missionlog.pings.displacement_sigmas`. With a contact the
model's bound at the truth must agree with the smoother's own covariance at
its estimate (the same model linearized elsewhere), and the true-noise bound
on contact depth must be the tighter one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphslam.backend.config import SmootherConfig
from graphslam.backend.crlb import PULL_QUANTITIES, TrueNoise, posterior_crb, truth_pull
from graphslam.backend.graph import FIX_RESET_SIGMA_MPS, smooth_batch
from graphslam.missionlog.pings import SensorFigures, displacement_sigmas
from graphslam.scenarios.config import scenario_with_overrides

GAUSSIAN = SmootherConfig(huber_k=None)


@pytest.fixture(scope="module")
def ins_only_log():
    """seed-4.1 for 2 min with no contact and no bottom fan: fix, INS, depth, velocimeter."""
    overrides = {
        "trajectory": {"duration_s": 120.0},
        "world": {"extra_contacts": []},
        "sensors": {"fls": {"fan_n_bearings": 0}},
    }
    log = scenario_with_overrides("seed-4.1-nav-correction", overrides).simulate()
    assert len(log.detections) == 0
    assert len(log.fan) == 0
    return log


@pytest.fixture(scope="module")
def contact_log():
    """seed-4.1 for 15 s: its one seabed contact, the fan, one fix."""
    overrides = {"trajectory": {"duration_s": 15.0}}
    return scenario_with_overrides("seed-4.1-nav-correction", overrides).simulate()


def _dead_reckoning_variance(log, config: SmootherConfig) -> float:
    """Kalman filter of (x, β) on one horizontal axis: variance of x at the last ping (m²)."""
    fig = SensorFigures.from_log(log)
    t = log.pings.time_s
    fix_sigma = float(log.navfix.sigma_m[0])
    assert log.navfix.time_s[0] == t[0]  # the fix is at the first ping: no lead
    # β at the first ping: the initial prior and the fix's reset, both at 0.
    bias_var = 1.0 / (1.0 / config.initial_bias_sigma_mps**2 + 1.0 / FIX_RESET_SIGMA_MPS**2)
    p = np.diag([fix_sigma**2, bias_var])
    for dt in np.diff(t):
        sig = displacement_sigmas(
            dt,
            sigma_velocity_mps=fig.sigma_velocity_mps,
            sample_interval_s=fig.ins_interval_s,
            sigma_rw=fig.bias_random_walk_mps_per_sqrt_s,
        )
        f = np.array([[1.0, -dt], [0.0, 1.0]])  # x' = x - β dt + d
        q = np.diag([sig[0] ** 2, fig.bias_random_walk_mps_per_sqrt_s**2 * dt])
        p = f @ p @ f.T + q
    return float(p[0, 0])


def test_pure_ins_bound_is_the_dead_reckoning_growth(ins_only_log):
    result = posterior_crb(ins_only_log, GAUSSIAN)
    expected = _dead_reckoning_variance(ins_only_log, GAUSSIAN)
    assert expected > 2.0 * float(ins_only_log.navfix.sigma_m[0]) ** 2  # it did grow
    for name in ("model", "true"):
        cov = result.bounds[name].position_cov_m2
        np.testing.assert_allclose(cov[-1, 0, 0], expected, rtol=1e-6)
        np.testing.assert_allclose(cov[-1, 1, 1], expected, rtol=1e-6)
        # The first ping is the fix itself.
        np.testing.assert_allclose(
            cov[0, 0, 0], float(ins_only_log.navfix.sigma_m[0]) ** 2, rtol=1e-6
        )
        final = result.bounds[name].sqrt_crb["position_final_horizontal_error_m"]
        np.testing.assert_allclose(final, np.sqrt(2.0 * expected), rtol=1e-6)
    # No acoustic, no seabed: nothing in which the two noise choices differ horizontally.
    assert result.info["n_acoustic"] == 0
    assert result.info["n_patches"] == 0


@pytest.fixture(scope="module")
def contact_bounds(contact_log):
    return posterior_crb(contact_log, GAUSSIAN)


def test_model_bound_agrees_with_the_smoothers_covariance(contact_log, contact_bounds):
    """Same model and factors; only the linearization point differs (truth vs estimate)."""
    est = smooth_batch(contact_log, GAUSSIAN)
    bound = contact_bounds.bounds["model"]
    np.testing.assert_array_equal(bound.contact_id, est.contact_id)  # contact 0, by association
    pairs = {
        "final position": (bound.position_cov_m2[-1], est.position_cov_m2[-1]),
        "final drift": (bound.bias_cov[-1], est.bias_cov[-1]),
        "contact": (bound.contact_cov_m2[0], est.contact_cov_m2[0]),
        "EOF": (bound.eof_cov[0], est.eof_cov[0]),
    }
    for what, (crb, own) in pairs.items():
        ratio = np.sqrt(np.diag(crb) / np.diag(own))
        # The weakest EOF modes' information is that of the seabed returns' nearest
        # points, which move with the profile the rays are traced through (1.26 measured
        # for mode 5 with the seabed factor's measurement-space residual).
        high = 1.3 if what == "EOF" else 1.15
        assert np.all((ratio > 0.7) & (ratio < high)), (what, ratio)


def test_true_noise_bound_is_tighter_on_contact_depth(contact_bounds):
    model, true = contact_bounds.bounds["model"], contact_bounds.bounds["true"]
    info = contact_bounds.info
    # The simulator's seabed deviates from one plane by about its 2 m roughness.
    assert 0.5 < info["seabed_roughness_m"] < 4.0
    assert info["n_acoustic_inactive"] == {"model": 0, "true": 0}
    assert true.sqrt_crb["contact_depth_rmse_m"] < 0.5 * model.sqrt_crb["contact_depth_rmse_m"]
    # The horizontal track is the fix and the INS in both.
    np.testing.assert_allclose(
        true.sqrt_crb["position_final_horizontal_error_m"],
        model.sqrt_crb["position_final_horizontal_error_m"],
        rtol=0.02,
    )
    # The SSP bound never drops below the basis' misfit of the true profile.
    for b in (model, true):
        assert b.sqrt_crb["ssp_rms_mps"] >= info["ssp_representation_rms_mps"]


def test_true_noise_with_the_models_roughness_loosens_the_bound(contact_log, contact_bounds):
    rough = posterior_crb(
        contact_log, GAUSSIAN, noise=("true",), true_noise=TrueNoise(seabed_roughness_m=10.0)
    )
    tight = contact_bounds.bounds["true"].sqrt_crb["contact_depth_rmse_m"]
    assert rough.bounds["true"].sqrt_crb["contact_depth_rmse_m"] > 1.5 * tight
    assert rough.info["seabed_roughness_m"] == 10.0


def test_needs_truth(contact_log):
    with pytest.raises(ValueError, match="no truth"):
        posterior_crb(contact_log.without_truth())
    with pytest.raises(ValueError, match="unknown"):
        posterior_crb(contact_log, noise=("exact",))


def test_sparse_marginals_match_the_dense_inverse(contact_log, contact_bounds):
    dense = posterior_crb(contact_log, GAUSSIAN, noise=("model",), dense=True).bounds["model"]
    sparse = contact_bounds.bounds["model"]
    np.testing.assert_allclose(dense.position_cov_m2, sparse.position_cov_m2, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(dense.contact_cov_m2, sparse.contact_cov_m2, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(dense.eof_cov[0], sparse.eof_cov[0], rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def contact_pull(contact_log):
    return truth_pull(contact_log, GAUSSIAN)


def test_truth_pull_rests_on_the_bounds_information(contact_pull, contact_bounds):
    """Its own bound (the inverse of the same information) is posterior_crb's model bound."""
    model = contact_bounds.bounds["model"].sqrt_crb
    np.testing.assert_allclose(
        contact_pull.sqrt_crb["contact_depth_rmse_m"], model["contact_depth_rmse_m"], rtol=1e-6
    )
    # posterior_crb's SSP bound adds the basis' misfit of the true profile in quadrature.
    floor = contact_bounds.info["ssp_representation_rms_mps"]
    np.testing.assert_allclose(
        np.hypot(contact_pull.sqrt_crb["ssp_rms_mps"], floor), model["ssp_rms_mps"], rtol=1e-6
    )
    assert contact_pull.eof_dof == contact_bounds.bounds["model"].eof_cov[0].shape[0]
    expected = {"ins_odometry", "fix_and_depth", "velocimeter", "seabed", "acoustic", "eof_prior"}
    assert expected <= set(contact_pull.groups)
    for sizes in [contact_pull.total, *contact_pull.groups.values()]:
        assert set(sizes) == set(PULL_QUANTITIES)


def test_a_biased_sensor_is_the_group_that_pulls(contact_log, contact_pull):
    """A velocimeter reading 10 m/s fast pulls the profile from the truth far beyond the bound
    (its σ is the sensor's and the EOF representation error at the array, about 1.7 m/s
    here): its group ranks first, its Mahalanobis size grows a hundredfold."""
    vel = contact_log.velocimeter
    biased = dataclasses.replace(
        contact_log, velocimeter=dataclasses.replace(vel, speed_mps=vel.speed_mps + 10.0)
    )
    pull = truth_pull(biased, GAUSSIAN)
    ranking = sorted(pull.group_eof_mahalanobis, key=pull.group_eof_mahalanobis.get)
    assert ranking[-1] == "velocimeter"
    before = contact_pull.group_eof_mahalanobis["velocimeter"]
    assert pull.group_eof_mahalanobis["velocimeter"] > 100.0 * max(before, 0.01)
    assert pull.eof_mahalanobis > 10.0 * pull.eof_dof
    # Nothing else in the log changed: the other groups pull as before.
    np.testing.assert_allclose(
        pull.groups["ins_odometry"]["position_rmse_m"],
        contact_pull.groups["ins_odometry"]["position_rmse_m"],
        rtol=1e-4,
    )
    with pytest.raises(ValueError, match="no truth"):
        truth_pull(contact_log.without_truth())
