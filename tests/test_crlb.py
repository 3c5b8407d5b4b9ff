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

import gtsam
import numpy as np
import pytest
from scipy import sparse

from graphslam.backend import crlb
from graphslam.backend.config import SmootherConfig
from graphslam.backend.crlb import (
    PULL_QUANTITIES,
    SeabedField,
    TrueNoise,
    posterior_crb,
    truth_pull,
)
from graphslam.backend.graph import FIX_RESET_SIGMA_MPS, smooth_batch
from graphslam.backend.screening import screen
from graphslam.factors.keys import S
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


# ---------------------------------------------------------------------------
# the seabed roughness as a correlated surface (SeabedField, "true_correlated")
# ---------------------------------------------------------------------------

SHORT = {"trajectory": {"duration_s": 15.0}}


@pytest.fixture(scope="module")
def contact_world():
    """The world that made contact_log (seed-4.1's default seed)."""
    return scenario_with_overrides("seed-4.1-nav-correction", SHORT).world_for()


@pytest.fixture(scope="module")
def correlated_bounds(contact_log, contact_world):
    return posterior_crb(
        contact_log,
        GAUSSIAN,
        noise=("true", "true_correlated", "true_correlated_unanchored"),
        world=contact_world,
    )


def _system(log, white_m: float):
    """The correlated bound's whitened system of a log (its seabed white σ ``white_m``)."""
    log = screen(log)[0]
    builder, rest, values, terms = crlb._build(log, crlb._true_config(GAUSSIAN, white_m))
    truth = crlb.truth_values(builder, log, values, terms)[0]
    sigma_heading = builder.figures.sigma_heading_rad

    def root(term):
        a = term.evaluation.arrival
        sig = [a.sigma_time_s, a.sigma_elevation_rad, np.hypot(a.sigma_bearing_rad, sigma_heading)]
        return np.diag(1.0 / np.array(sig))

    return crlb.whitened_system(rest, terms, truth, builder, root), truth


def test_the_field_is_the_worlds_roughness(contact_log, contact_world, correlated_bounds):
    info = correlated_bounds.info
    # The true seabed of every fan cell is the smooth seabed plus basis(x) η of the world's
    # own phases, conditioned at its anchor: the field is the simulator's.
    assert info["seabed_field_mismatch_m"] < 1e-9
    assert info["n_seabed_nuisance"] == 2 * contact_world.roughness.amplitude.size
    # Its covariance is the WaveField's, less the conditioning at the anchor (seed-4.1's
    # contact is the anchor: no roughness there, its full variance a few km away).
    field_ = SeabedField.from_world(contact_world)
    free = SeabedField.from_world(contact_world, anchors=False)
    e = np.array([0.0, 500.0, -1200.0]) + contact_world.roughness_anchors_m()[0, 0]
    n = np.array([0.0, 300.0, 40.0])
    np.testing.assert_allclose(
        free.covariance(e, n),
        contact_world.roughness.covariance(e[:, None] - e, n[:, None] - n),
        rtol=1e-10, atol=1e-10,
    )  # fmt: skip
    cond = field_.covariance(e, n)
    assert cond[0, 0] < 1e-12
    np.testing.assert_allclose(contact_world.roughness.rms, 2.0, rtol=1e-12)  # 2 m RMS
    assert np.all(np.diag(cond)[1:] <= np.diag(free.covariance(e, n))[1:] + 1e-12)


def test_without_roughness_the_correlated_bound_is_the_white_one(contact_log, contact_world):
    """A world of zero roughness: the correlated bound (its own sparse solver, every factor's
    rows assembled by whitened_system) is GTSAM's white bound with the same white σ."""
    smooth = {"trajectory": {"duration_s": 15.0}, "world": {"roughness_rms_m": 0.0}}
    scenario = scenario_with_overrides("seed-4.1-nav-correction", smooth)
    log, world = scenario.simulate(), scenario.world_for()
    assert world.roughness.amplitude.size == 0
    result = posterior_crb(log, GAUSSIAN, noise=("true", "true_correlated"), world=world)
    # The white σ of both: the smooth seabed's misfit about the patch plane.
    np.testing.assert_allclose(
        result.info["seabed_smooth_misfit_m"], result.info["seabed_roughness_m"], rtol=1e-12
    )
    white, corr = result.bounds["true"], result.bounds["true_correlated"]
    np.testing.assert_allclose(corr.position_cov_m2, white.position_cov_m2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(corr.contact_cov_m2, white.contact_cov_m2, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(corr.eof_cov[0], white.eof_cov[0], rtol=1e-6, atol=1e-9)
    for q, v in white.sqrt_crb.items():
        np.testing.assert_allclose(corr.sqrt_crb[q], v, rtol=1e-6, err_msg=q)


def test_nuisance_and_full_covariance_formulas_agree(contact_log, contact_world):
    system, truth = _system(contact_log, 0.2)
    assert system.seabed_rows.size > 100
    field_ = SeabedField.from_world(contact_world)
    nuisance = crlb.correlated_marginals(system, field_)
    full = crlb.correlated_marginals(system, field_, full_covariance=True)
    keys = [k for k in truth.keys() if chr(gtsam.Symbol(k).chr()) in "xla"]
    for key in keys:
        np.testing.assert_allclose(nuisance(key), full(key), rtol=1e-6, atol=1e-9)


def test_a_constant_seabed_offset_is_a_looser_plane_prior(contact_log):
    """One wave of wavenumber zero is a common offset of the whole seabed, variance v: with one
    patch it adds to the plane's depth, so the bound is the white one with the plane's depth
    prior loosened from 100 m to sqrt(100² + v) (factors/linear.seabed_prior)."""
    system, truth = _system(contact_log, 0.2)
    v = 150.0**2
    offset = crlb.SeabedField(kx=[0.0], ky=[0.0], variance=[v])
    corr = crlb.correlated_marginals(system, offset)
    jac = system.jacobian.toarray()
    col = system.offset[S(0)]
    only = (jac[:, col] != 0.0) & (np.count_nonzero(jac, axis=1) == 1)
    prior_rows = np.flatnonzero(only)
    assert prior_rows.size == 1  # the plane prior's depth row, whitened by its 100 m
    np.testing.assert_allclose(jac[prior_rows[0], col], 1.0 / 100.0, rtol=1e-12)
    jac[prior_rows[0], col] = 1.0 / np.sqrt(100.0**2 + v)
    looser = dataclasses.replace(system, jacobian=sparse.csr_matrix(jac))
    white = crlb.correlated_marginals(looser, crlb.SeabedField(kx=[], ky=[], variance=[]))
    for key in truth.keys():
        if chr(gtsam.Symbol(key).chr()) in "xlab":
            np.testing.assert_allclose(corr(key), white(key), rtol=1e-6, atol=1e-9)
    assert not np.allclose(  # and it is not the white bound of the 100 m prior
        corr(S(0)), crlb.correlated_marginals(system, crlb.SeabedField(kx=[], ky=[],
                                                                       variance=[]))(S(0))
    )  # fmt: skip


def test_correlated_roughness_loosens_what_the_seabed_informs(contact_log, correlated_bounds):
    white = correlated_bounds.bounds["true"].sqrt_crb
    for name in ("true_correlated", "true_correlated_unanchored"):
        corr = correlated_bounds.bounds[name].sqrt_crb
        for q in ("contact_depth_rmse_m", "ssp_rms_mps"):
            assert corr[q] > white[q], (name, q, corr[q], white[q])
        # The horizontal track is the fix and the INS in every bound.
        np.testing.assert_allclose(
            corr["position_final_horizontal_error_m"],
            white["position_final_horizontal_error_m"],
            rtol=0.02,
        )
    with pytest.raises(ValueError, match="needs the world"):
        posterior_crb(contact_log, noise=("true_correlated",))


def test_eof_truth_leaves_a_mode_the_column_does_not_see_at_the_mean():
    """A mode combination that vanishes on the scored column gets 0, not thousands of m/s.

    Two modes on 10 nodes; the second lives above the column (nodes 0-3) but for
    a 1e-6 leak into it. Plain least squares divides the truth's small misfit by
    that leak; the truth projection must keep the fit and a physical profile.
    """
    z = np.linspace(0.0, 90.0, 10)
    m1 = np.ones(10) / np.sqrt(10.0)
    m2 = np.where(z < 35.0, 0.5, 1e-6 * (z - 65.0))
    modes = np.vstack([m1, m2])
    basis = type("Basis", (), {"modes": modes, "mean_mps": np.full(10, 1500.0)})()
    model = type("Model", (), {"n_coefficients": 2, "basis": basis})()
    builder = type("Builder", (), {"n_epochs": lambda self: 1, "model_of": lambda self, e: model})()
    col = z >= 40.0
    rng = np.random.default_rng(3)
    c_true = 1500.0 + 3.0 * m1 + rng.normal(0.0, 0.3, 10)
    a = crlb._eof_truth(builder, [(0, basis, col, c_true)])[0]
    plain = np.linalg.lstsq(modes.T[col], (c_true - 1500.0)[col], rcond=None)[0]
    assert abs(plain[1]) > 1e4  # the failure this guards against
    assert abs(a[1]) < 1.0
    rhs = (c_true - 1500.0)[col]
    one_mode = np.linalg.lstsq(modes.T[col][:, :1], rhs, rcond=None)[0]
    ours = np.sqrt(np.mean((modes.T[col] @ a - rhs) ** 2))
    assert ours <= np.sqrt(np.mean((modes.T[col][:, :1] @ one_mode - rhs) ** 2)) + 1e-9
    assert a[0] == pytest.approx(3.0, abs=0.5)
