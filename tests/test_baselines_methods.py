"""Method-specific checks of the baselines: EKF algebra, IMM mixing and modes, FastSLAM weights.

Each test compares with an independent computation (the standard Kalman
form, batch least squares, a hand-worked mixing step, resampling counts
against N·w) or with the truth of a simulated preset.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from test_graph import TOML as GRAPH_TOML

from graphslam.acoustics import SoundSpeedProfile
from graphslam.acoustics.measurement import predict_fls
from graphslam.acoustics.model import (
    FlsArrival,
    SspModel,
    acoustic_error,
    representation_covariance,
)
from graphslam.backend.config import SspModelConfig, with_options
from graphslam.backend.contact_start import inversion_candidates, start_point
from graphslam.backend.dead_reckoning import dead_reckoning_estimate
from graphslam.backend.metrics import anees_bounds, nees
from graphslam.backend.screening import screen
from graphslam.baselines.common import acoustic_errors, joseph_update, ssp_model
from graphslam.baselines.ekf import (
    N_PLATFORM,
    AbeEkf,
    EkfConfig,
    FilterState,
    predict_state,
    transition,
)
from graphslam.baselines.fastslam import (
    FastSlam,
    FastSlamConfig,
    _Particles,
    consider_update,
    effective_sample_size,
    low_variance_resample,
    mixture_moments,
    normalize_log_weights,
    proposal_update,
)
from graphslam.baselines.imm import Imm, ImmConfig, mixing_probabilities
from graphslam.scenarios.config import PRESET_DIR, parse_scenario

NO_FAN = "[sensors.fls]\nfan_n_bearings = 0\nfan_n_ranges = 0\n"


def _random_spd(rng, n, scale=1.0):
    a = rng.standard_normal((n, n))
    return scale * (a @ a.T + n * np.eye(n))


# ---------------------------------------------------------------------------
# EKF
# ---------------------------------------------------------------------------


def test_joseph_form_equals_the_standard_form_on_a_small_problem():
    rng = np.random.default_rng(1)
    P = _random_spd(rng, 4)
    H = rng.standard_normal((2, 4))
    R = _random_spd(rng, 2, 0.1)
    x = rng.standard_normal(4)
    nu = rng.standard_normal(2)
    x_j, P_j, nis, ll = joseph_update(x, P, nu, H, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    assert_allclose(x_j, x + K @ nu, rtol=1e-12, atol=1e-12)
    assert_allclose(P_j, (np.eye(4) - K @ H) @ P, rtol=1e-10, atol=1e-12)
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-12)
    expected_ll = -0.5 * (nis + np.log(np.linalg.det(2 * np.pi * S)))
    assert ll == pytest.approx(expected_ll, rel=1e-12)


def test_joseph_form_keeps_the_covariance_psd_under_ill_conditioning():
    """Loose prior (1e4 m σ) against a sensor a million times tighter, updated 200 times."""
    rng = np.random.default_rng(2)
    n = 6
    P = np.diag([1e8, 1e8, 1.0, 1e-2, 1e4, 1e-4])
    x = np.zeros(n)
    for _ in range(200):
        H = rng.standard_normal((1, n)) * np.array([1, 1e-3, 1, 1e2, 1, 1e3])
        x, P, _, _ = joseph_update(x, P, np.array([0.1]), H, np.array([[1e-8]]))
        assert_allclose(P, P.T, rtol=0, atol=0)
        assert np.linalg.eigvalsh(P).min() >= -1e-9 * np.abs(P).max()


def test_filter_equals_batch_least_squares_on_a_linear_gaussian_toy():
    """The ABE prediction (constant turn, white acceleration, β walk) and Joseph updates
    with INS-like (v + β) and position measurements: the filter's final mean and
    covariance equal the batch least-squares solution over the whole trajectory."""
    rng = np.random.default_rng(3)
    n, steps, dt, w = N_PLATFORM, 12, 1.5, np.radians(1.5)
    q, qv, rw = 0.05, 0.02, 0.01
    x0 = np.array([10.0, -5.0, 40.0, 1.0, 2.0, 0.0, 0.03, -0.02])
    P0 = np.diag([16.0, 16.0, 0.01, 0.25, 0.25, 0.25, 0.0025, 0.0025])
    # The process noise the filter adds, read back from predict_state on a zero covariance.
    probe = FilterState(np.zeros(n), np.zeros((n, n)), 0, [])
    predict_state(
        probe, dt, w, accel_noise_mps2=q, vertical_accel_noise_mps2=qv, bias_random_walk=rw
    )
    Q = probe.P.copy()
    F = transition(dt, w)
    H_ins = np.zeros((3, n))
    H_ins[:, 3:6] = np.eye(3)
    H_ins[0, 6] = H_ins[1, 7] = 1.0
    H_pos = np.eye(n)[:3]
    R_ins, R_pos = np.eye(3) * 1e-4, np.diag([4.0, 4.0, 0.01])
    # Simulate and filter.
    truth = x0 + rng.multivariate_normal(np.zeros(n), P0)
    state = FilterState(x0.copy(), P0.copy(), 0, [])
    meas = []
    for _k in range(steps):
        truth = F @ truth + rng.multivariate_normal(np.zeros(n), Q)
        predict_state(
            state, dt, w, accel_noise_mps2=q, vertical_accel_noise_mps2=qv, bias_random_walk=rw
        )
        z_ins = H_ins @ truth + rng.multivariate_normal(np.zeros(3), R_ins)
        z_pos = H_pos @ truth + rng.multivariate_normal(np.zeros(3), R_pos)
        state.x, state.P, _, _ = joseph_update(
            state.x, state.P, z_ins - H_ins @ state.x, H_ins, R_ins
        )
        state.x, state.P, _, _ = joseph_update(
            state.x, state.P, z_pos - H_pos @ state.x, H_pos, R_pos
        )
        meas.append((z_ins, z_pos))
    # Batch least squares over x_0 .. x_steps (information form, whitened rows).
    m = (steps + 1) * n
    rows, rhs = [], []

    def add(blocks, b, cov):
        w_ = np.linalg.inv(np.linalg.cholesky(cov))
        row = np.zeros((cov.shape[0], m))
        for i, a in blocks:
            row[:, i * n : (i + 1) * n] = a
        rows.append(w_ @ row)
        rhs.append(w_ @ b)

    add([(0, np.eye(n))], x0, P0)
    for k, (z_ins, z_pos) in enumerate(meas, start=1):
        add([(k, np.eye(n)), (k - 1, -F)], np.zeros(n), Q + 1e-12 * np.eye(n))
        add([(k, H_ins)], z_ins, R_ins)
        add([(k, H_pos)], z_pos, R_pos)
    A, b = np.vstack(rows), np.concatenate(rhs)
    info = A.T @ A
    sol = np.linalg.solve(info, A.T @ b)
    cov = np.linalg.inv(info)
    last = slice(steps * n, (steps + 1) * n)
    assert_allclose(state.x, sol[last], rtol=0, atol=1e-6)
    assert_allclose(state.P, cov[last, last], rtol=1e-5, atol=1e-10)


def test_transition_follows_the_turn_exactly():
    """Velocity (east, north) of 2.5 m/s heading north, turning right at 1.5 deg/s for 60 s:
    heading 90°, the arc's chord puts the vehicle at (R, R) with R = v/ω."""
    w = np.radians(1.5)
    F = transition(60.0, w)
    x = F @ np.array([0, 0, 0, 0.0, 2.5, 0, 0, 0])
    r = 2.5 / w
    assert_allclose(x[:2], [r, r], rtol=1e-12)
    assert_allclose(x[3:5], [2.5, 0.0], atol=1e-12)
    assert_allclose(transition(2.0, 0.0)[0, 3], 2.0)


# ---------------------------------------------------------------------------
# IMM
# ---------------------------------------------------------------------------


def test_transition_matrix_is_row_stochastic_from_now_to_next():
    T = ImmConfig(stay_probability=0.9).transition_matrix()
    assert_allclose(T.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    # Convention: all mass in model 1 now -> next-step probabilities are row 1.
    c_bar, _ = mixing_probabilities(T, np.array([0.0, 1.0, 0.0]))
    assert_allclose(c_bar, T[1], rtol=0, atol=1e-15)
    assert_allclose(c_bar, [0.05, 0.9, 0.05], rtol=0, atol=1e-15)
    # A column-stochastic matrix whose rows do not sum to 1 is refused.
    cols = ((0.9, 0.5), (0.1, 0.5))
    with pytest.raises(ValueError, match="transition rows sum"):
        ImmConfig(turn_rates_deg_s=(0.0, 1.5), transition=cols)


def test_mixing_probabilities_against_a_hand_computation():
    T = np.array([[0.9, 0.1], [0.3, 0.7]])
    mu = np.array([0.6, 0.4])
    c_bar, mix = mixing_probabilities(T, mu)
    # c̄_0 = 0.9·0.6 + 0.3·0.4 = 0.66; c̄_1 = 0.1·0.6 + 0.7·0.4 = 0.34.
    assert_allclose(c_bar, [0.66, 0.34], rtol=1e-14)
    # μ_{i|j} = T[i, j] μ_i / c̄_j: 0.54/0.66, 0.12/0.66; 0.06/0.34, 0.28/0.34.
    assert_allclose(mix, [[0.54 / 0.66, 0.06 / 0.34], [0.12 / 0.66, 0.28 / 0.34]], rtol=1e-14)
    assert_allclose(mix.sum(axis=0), 1.0, rtol=1e-15)


@pytest.fixture(scope="module")
def manoeuvre_log():
    """seed-5.1-manoeuvre with its legs shortened to 30 s: straight, right 90°, straight,
    left 120°, straight at 1.5 deg/s (the preset's turns, 154 pings)."""
    text = (PRESET_DIR / "seed-5.1-manoeuvre.toml").read_text()
    text = text.replace(
        "leg_durations_s = [150.0, 150.0, 150.0]", "leg_durations_s = [30.0, 30.0, 30.0]"
    )
    text = text.replace("[sensors.navfix]", NO_FAN + "\n[sensors.navfix]")
    return parse_scenario(text, source="seed-5.1-short.toml").simulate()


def test_imm_mode_probability_follows_the_turns(manoeuvre_log):
    log = manoeuvre_log
    est = Imm(ImmConfig(ekf=EkfConfig(use_sonar=False, accel_noise_mps2=0.01))).estimate(log)
    mu = est.info["mode_probability"]
    assert est.info["models"] == ["straight", "left 1.5 deg/s", "right 1.5 deg/s"]
    assert_allclose(mu.sum(axis=1), 1.0, rtol=1e-12)
    tr = log.truth.track
    rate = np.degrees(np.gradient(np.unwrap(tr.heading_rad), tr.time_s))
    # Pings in the middle of a turn / of a straight leg (true rate steady for ±6 s).
    t = est.time_s
    window = [np.interp(t + s, tr.time_s, rate) for s in (-6.0, -3.0, 0.0)]
    right = np.all(np.array(window) > 1.3, axis=0)
    left = np.all(np.array(window) < -1.3, axis=0)
    straight = np.all(np.abs(np.array(window)) < 0.1, axis=0) & (t > 10.0)
    assert right.sum() > 20
    assert left.sum() > 30
    assert straight.sum() > 40
    assert np.mean(mu[right, 2] > 0.9) > 0.95
    assert np.mean(mu[left, 1] > 0.9) > 0.95
    assert np.mean(mu[straight, 0] > 0.9) > 0.95


def test_imm_beats_the_tight_straight_model_through_the_turns(manoeuvre_log):
    """The seed's reason for the IMM: one constant-velocity EKF tuned for straight legs
    lags in a turn and puts the manoeuvre into β; the IMM with the same tuning does not."""
    log = manoeuvre_log
    cfg = EkfConfig(use_sonar=False, accel_noise_mps2=0.01)
    ekf = AbeEkf(cfg).estimate(log)
    imm = Imm(ImmConfig(ekf=cfg)).estimate(log)
    tr = log.truth.track

    def rmse(est):
        e = est.position_m[:, :2] - np.column_stack(
            [
                np.interp(est.time_s, tr.time_s, tr.east_m),
                np.interp(est.time_s, tr.time_s, tr.north_m),
            ]
        )
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    assert rmse(imm) < 0.2 * rmse(ekf)


# ---------------------------------------------------------------------------
# FastSLAM
# ---------------------------------------------------------------------------


def test_low_variance_resampling_gives_floor_or_ceil_of_n_w_copies():
    rng = np.random.default_rng(4)
    n = 50
    for _ in range(200):
        w = rng.dirichlet(np.full(n, 0.3))
        idx = low_variance_resample(np.log(w), rng)
        counts = np.bincount(idx, minlength=n)
        assert counts.sum() == n
        assert np.all(np.abs(counts - n * w) < 1.0 + 1e-9)
    # Over many draws the mean count is N w_i (unbiased).
    w = rng.dirichlet(np.ones(8))
    mean = np.mean(
        [np.bincount(low_variance_resample(np.log(w), rng), minlength=8) for _ in range(4000)],
        axis=0,
    )
    assert_allclose(mean, 8 * w, rtol=0, atol=0.03)


def test_log_weight_normalisation_with_extreme_values():
    lw = normalize_log_weights([-1e6, 0.0, -1e6 - 3.0, 700.0])
    assert np.all(np.isfinite(lw))
    assert np.exp(lw).sum() == pytest.approx(1.0, abs=1e-15)
    assert np.exp(lw)[3] == pytest.approx(1.0, abs=1e-15)
    big = normalize_log_weights([1e308, 1e308])
    assert_allclose(np.exp(big), [0.5, 0.5], rtol=1e-15)
    assert_allclose(np.exp(normalize_log_weights([-np.inf, -np.inf])), [0.5, 0.5])
    mixed = normalize_log_weights([-np.inf, np.log(3.0), np.log(1.0)])
    assert_allclose(np.exp(mixed), [0.0, 0.75, 0.25], rtol=1e-14)


def test_effective_sample_size():
    assert effective_sample_size(np.zeros(40)) == pytest.approx(40.0, rel=1e-14)
    assert effective_sample_size([0.0, -1e9, -1e9]) == pytest.approx(1.0, rel=1e-14)
    # w = (1/2, 1/4, 1/4): 1 / (1/4 + 1/16 + 1/16) = 8/3.
    assert effective_sample_size(np.log([0.5, 0.25, 0.25])) == pytest.approx(8 / 3, rel=1e-14)


@pytest.fixture(scope="module")
def revisit_log():
    text = (PRESET_DIR / "seed-5.2-revisit.toml").read_text() + "\n" + NO_FAN
    return parse_scenario(text, source="seed-5.2-nofan.toml").simulate()


def _final_horizontal_error(log, position_m, t):
    tr = log.truth.track
    e = position_m[-1, 0] - np.interp(t[-1], tr.time_s, tr.east_m)
    n = position_m[-1, 1] - np.interp(t[-1], tr.time_s, tr.north_m)
    return float(np.hypot(e, n))


def test_fastslam_corrects_the_drift_on_the_revisit(revisit_log):
    """seed-5.2 acceptance: after the loop back over the 12 contacts the end-of-run position
    error of FastSLAM (20 particles, seed 0) is well below dead reckoning's."""
    log = revisit_log
    est = FastSlam(FastSlamConfig(n_particles=20, seed=0)).estimate(log)
    dr = dead_reckoning_estimate(log.without_truth())
    err_fs = _final_horizontal_error(log, est.position_m, est.time_s)
    err_path = _final_horizontal_error(log, est.info["best_path_m"], est.time_s)
    err_dr = _final_horizontal_error(log, dr.position_m, dr.time_s)
    assert err_dr > 25.0  # the drift is there to correct
    assert err_fs < 0.5 * err_dr
    assert err_path < 0.5 * err_dr
    assert sorted(est.contact_id.tolist()) == list(range(12))  # false alarms pruned
    assert est.info["resamplings"] > 0


@pytest.fixture(scope="module")
def nav_log():
    text = (PRESET_DIR / "seed-4.1-nav-correction.toml").read_text()
    text = text.replace("[sensors.fls]", NO_FAN)
    return parse_scenario(text, source="seed-4.1-nofan.toml").simulate()


def test_ekf_contact_history_is_the_online_estimate(nav_log):
    """The contact after ping n in ``info`` equals the final contact of a run on the first n
    pings (what the pings-to-Order-1a benchmark relies on)."""
    import dataclasses

    log = nav_log
    full = AbeEkf().estimate(log)
    n = 12
    short = dataclasses.replace(
        log,
        pings=log.pings.select(np.arange(n)),
        detections=log.detections.select(log.detections.ping_index < n),
        fan=log.fan.select(log.fan.ping_index < n),
    )
    part = AbeEkf().estimate(short)
    assert_allclose(full.info["contact_history_m"][n - 1, 0], part.contact_m[0], rtol=0, atol=1e-9)
    assert_allclose(
        full.info["contact_history_sigma_m"][n - 1, 0],
        np.sqrt(np.diag(part.contact_cov_m2[0])),
        rtol=1e-9,
    )
    assert_allclose(full.position_m[:n], part.position_m, rtol=0, atol=1e-9)
    # NIS is reported for every sonar update; its mean is of the order of its 3 dof.
    assert full.info["nis"].size == full.info["sonar_updates"] + full.info["sonar_rejected"]
    assert 0.3 < np.mean(full.info["nis"]) < 10.0


def test_fastslam2_proposal_step_is_the_kalman_posterior_of_the_pose():
    """One proposal step from the motion prior equals the Kalman update of the pose offset,
    its weight the predictive likelihood; two steps equal one stacked update."""
    rng = np.random.default_rng(5)
    m = 4
    sm = np.array([_random_spd(rng, 2, 0.01) for _ in range(m)])
    hx = rng.standard_normal((m, 3, 2))
    S = np.array([_random_spd(rng, 3, 0.1) for _ in range(m)])
    nu = rng.standard_normal((m, 3))
    info, vec, ll, _ = proposal_update(np.linalg.inv(sm), np.zeros((m, 2)), hx, S, nu)
    for i in range(m):
        st = hx[i] @ sm[i] @ hx[i].T + S[i]
        gain = sm[i] @ hx[i].T @ np.linalg.inv(st)
        assert_allclose(np.linalg.solve(info[i], vec[i]), gain @ nu[i], rtol=1e-10)
        assert_allclose(np.linalg.inv(info[i]), (np.eye(2) - gain @ hx[i]) @ sm[i], rtol=1e-10)
        expected = -0.5 * (
            nu[i] @ np.linalg.solve(st, nu[i]) + np.log(np.linalg.det(2 * np.pi * st))
        )
        assert ll[i] == pytest.approx(expected, rel=1e-10)
    # A second detection: sequential = stacked (6 rows, block-diagonal noise).
    hx2, S2, nu2 = (
        rng.standard_normal((m, 3, 2)),
        np.array([_random_spd(rng, 3) for _ in range(m)]),
        rng.standard_normal((m, 3)),
    )
    info2, vec2, ll2, _ = proposal_update(info, vec, hx2, S2, nu2)
    for i in range(m):
        h = np.vstack([hx[i], hx2[i]])
        big = np.zeros((6, 6))
        big[:3, :3], big[3:, 3:] = S[i], S2[i]
        z = np.concatenate([nu[i], nu2[i]])
        st = h @ sm[i] @ h.T + big
        gain = sm[i] @ h.T @ np.linalg.inv(st)
        assert_allclose(np.linalg.solve(info2[i], vec2[i]), gain @ z, rtol=1e-9)
        joint = -0.5 * (z @ np.linalg.solve(st, z) + np.log(np.linalg.det(2 * np.pi * st)))
        assert ll[i] + ll2[i] == pytest.approx(joint, rel=1e-9)


def test_fastslam2_runs_within_its_uncertainty(nav_log):
    log = nav_log
    two = FastSlam(FastSlamConfig(n_particles=100, seed=1, proposal="fastslam2")).estimate(log)
    assert two.info["proposal"] == "fastslam2"
    tr = log.truth.track
    true = np.column_stack(
        [np.interp(two.time_s, tr.time_s, c) for c in (tr.east_m, tr.north_m, tr.depth_m)]
    )
    err = two.position_m - true
    d2 = np.einsum("ki,kij,kj->k", err, np.linalg.inv(two.position_cov_m2), err)
    assert np.all(d2 < 16.27)


@pytest.mark.slow
def test_imm_on_the_full_manoeuvre_preset_with_sonar():
    """seed-5.1-manoeuvre as shipped (150 s legs, 20 contacts, false alarms): the turn models
    carry the turns and the IMM beats dead reckoning at the end."""
    text = (PRESET_DIR / "seed-5.1-manoeuvre.toml").read_text()
    text = text.replace("[sensors.navfix]", NO_FAN + "\n[sensors.navfix]")
    log = parse_scenario(text, source="seed-5.1-nofan.toml").simulate()
    est = Imm().estimate(log)
    mu = est.info["mode_probability"]
    tr = log.truth.track
    rate = np.degrees(np.gradient(np.unwrap(tr.heading_rad), tr.time_s))
    window = np.array([np.interp(est.time_s + s, tr.time_s, rate) for s in (-6.0, -3.0, 0.0)])
    right = np.all(window > 1.3, axis=0)
    left = np.all(window < -1.3, axis=0)
    assert np.mean(mu[right, 2] > 0.9) > 0.9
    assert np.mean(mu[left, 1] > 0.9) > 0.9
    dr = dead_reckoning_estimate(log.without_truth())
    assert _final_horizontal_error(log, est.position_m, est.time_s) < _final_horizontal_error(
        log, dr.position_m, dr.time_s
    )


@pytest.mark.slow
def test_fastslam2_corrects_the_drift_on_the_revisit(revisit_log):
    log = revisit_log
    est = FastSlam(FastSlamConfig(n_particles=50, seed=0, proposal="fastslam2")).estimate(log)
    dr = dead_reckoning_estimate(log.without_truth())
    err_dr = _final_horizontal_error(log, dr.position_m, dr.time_s)
    assert _final_horizontal_error(log, est.position_m, est.time_s) < 0.5 * err_dr


# test_graph's uniform world, with a sonar that reports no track ids and has false alarms.
UNLABELLED = GRAPH_TOML.replace(
    'name = "uniform-summer"', 'name = "uniform-summer-unlabelled"'
).replace(
    "false_alarm_rate_per_ping = 0.0",
    "false_alarm_rate_per_ping = 0.5\nreports_track_ids = false\n"
    "fan_n_bearings = 0\nfan_n_ranges = 0",
)


@pytest.mark.parametrize(
    "estimator",
    [
        pytest.param(
            lambda: AbeEkf(
                with_options(
                    EkfConfig(),
                    fixed_profile=True,
                    fix_resets_bias=False,
                    initial_bias_sigma_mps=0.2,
                )
            ),
            id="abe-ekf",
        ),
        pytest.param(
            lambda: FastSlam(
                with_options(
                    FastSlamConfig(),
                    n_particles=50,
                    fixed_profile=True,
                    fix_resets_bias=False,
                    initial_bias_sigma_mps=0.2,
                )
            ),
            id="fastslam",
        ),
    ],
)
def test_association_without_track_ids_starts_exactly_the_real_contacts(estimator):
    """No track ids, 0.5 false alarms per ping, the true profile: gating associates the
    detections, and only the two real contacts survive (false alarms are not confirmed)."""
    from graphslam.backend.association import NEW_CONTACT_ID

    log = parse_scenario(UNLABELLED, source="unlabelled.toml").simulate()
    assert np.all(log.detections.detection_id == -1)
    assert np.sum(log.truth.association.contact_id < 0) > 0
    est = estimator().estimate(log)
    assert len(est.contact_id) == 2
    assert np.all(est.contact_id >= NEW_CONTACT_ID)
    truth = log.truth.contacts
    true_xy = np.column_stack([truth.east_m, truth.north_m])
    for pos in est.contact_m:
        assert np.min(np.linalg.norm(true_xy - pos[:2], axis=1)) < 10.0


def test_tentative_contacts_confirm_on_the_second_hit_and_forget_stale_ones():
    from graphslam.backend.association import AssociationConfig, TentativeContacts

    t = TentativeContacts(AssociationConfig(radius_m=40.0, hits=2, window_pings=3))
    assert t.hit(0, np.array([500.0, 0.0, 100.0])) is None
    assert t.hit(0, np.array([0.0, 0.0, 100.0])) is None  # another place
    confirmed = t.hit(1, np.array([10.0, 5.0, 101.0]))  # confirms the second one
    assert confirmed is not None
    assert_allclose(confirmed.point_m, [5.0, 2.5, 100.5])
    assert len(t.items) == 1
    assert t.hit(9, np.array([505.0, 0.0, 100.0])) is None  # the first went stale: starts anew
    assert len(t.items) == 1


def test_reacquisitions_need_hits_on_distinct_pings_in_a_window():
    from graphslam.backend.association import AssociationConfig, Reacquisitions

    r = Reacquisitions(AssociationConfig(hits=3, window_pings=3, reacquire_after_pings=10))
    assert not r.stale(5, 100)  # never seen: not a stale contact
    r.seen(5, 0)
    assert not r.stale(5, 10)
    assert r.stale(5, 11)
    assert r.hold(5, 20, "a") is None
    assert r.hold(5, 20, "b") is None  # one ping twice counts once
    assert r.hold(5, 21, "c") is None
    assert r.hold(5, 30, "d") is None  # 9 pings after the last: the chain starts again
    assert r.hold(5, 31, "e") is None
    assert r.hold(5, 33, "f") == [(30, "d"), (31, "e"), (33, "f")]
    assert not r.stale(5, 40)
    assert not r.held
    r.hold(5, 60, "g")
    r.forget_before(61)
    assert not r.held


def test_the_reach_test_changes_no_association(monkeypatch):
    """The smoother ray traces only the contacts an arrival's time can reach
    (association.in_reach); with every contact traced instead, the same associations
    and the same estimate, bit for bit (no track ids, 0.5 false alarms per ping)."""
    from test_graph import CONFIG

    from graphslam.backend import builder as builder_module
    from graphslam.backend.association import in_reach
    from graphslam.backend.batch import smooth_batch

    toml = UNIFORM_90S.replace(
        "false_alarm_rate_per_ping = 0.0",
        "false_alarm_rate_per_ping = 0.5\nreports_track_ids = false",
    )
    log = parse_scenario(toml, source="uniform-90s-unlabelled.toml").simulate()
    calls = {"reached": 0, "all": 0}

    def counted(ssp, sonar_m, arrival, contacts_m, spread_m):
        mask = in_reach(ssp, sonar_m, arrival, contacts_m, spread_m)
        calls["reached"] += int(mask.sum())
        calls["all"] += mask.size
        return mask

    monkeypatch.setattr(builder_module, "in_reach", counted)
    reached = smooth_batch(log, CONFIG)
    monkeypatch.setattr(
        builder_module, "in_reach", lambda ssp, s, a, contacts_m, r: np.ones(len(contacts_m), bool)
    )
    every = smooth_batch(log, CONFIG)
    assert calls["reached"] < calls["all"]  # some contacts were out of reach
    for key in ("associated_detections", "contacts_started_by_association"):
        assert reached.info[key] == every.info[key]
    np.testing.assert_array_equal(reached.position_m, every.position_m)
    np.testing.assert_array_equal(reached.contact_m, every.contact_m)


def test_a_lone_detection_does_not_join_a_contact_last_seen_long_before():
    """One contact seen over pings 0-12, then once at ping 40 (or at 40-42), no track
    ids: alone, the late detection is held and joins nothing (smoother and EKF); three in
    a row re-acquire the contact (the smoother adds all three, the EKF the last)."""
    from test_graph import CONFIG

    from graphslam.backend.batch import smooth_batch

    toml = UNIFORM_90S.replace(
        "false_alarm_rate_per_ping = 0.0",
        "false_alarm_rate_per_ping = 0.0\nreports_track_ids = false",
    )
    log = parse_scenario(toml, source="uniform-90s-unlabelled.toml").simulate()
    det, cid = log.detections, log.truth.association.contact_id
    seen = det.ping_index[cid == 1]
    assert set(seen) >= {12, 40, 41, 42}
    assert np.sum(seen <= 12) >= 8

    def run(late, after):
        keep = (cid != 1) | np.isin(det.ping_index, [*range(13), *late])
        cut = dataclasses.replace(
            log,
            detections=det.select(keep),
            truth=dataclasses.replace(
                log.truth, association=log.truth.association.select(keep)
            ),
        )
        cfg = CONFIG.with_options({"association.reacquire_after_pings": after})
        smoother = smooth_batch(cut, cfg).info
        ekf = AbeEkf(
            with_options(
                EkfConfig(),
                fixed_profile=True,
                fix_resets_bias=False,
                initial_bias_sigma_mps=0.2,
                association=cfg.association,
            )
        ).estimate(cut).info
        return smoother, ekf

    free_s, free_e = run([40], None)
    lone_s, lone_e = run([40], 10)
    three_s, three_e = run([40, 41, 42], 10)
    assert lone_s["associated_detections"] == free_s["associated_detections"] - 1
    assert lone_e["associated_detections"] == free_e["associated_detections"] - 1
    assert lone_s["contacts_reacquired"] == 0
    assert lone_e["contacts_reacquired"] == 0
    assert three_s["associated_detections"] == free_s["associated_detections"] + 2
    assert three_e["associated_detections"] == free_e["associated_detections"]
    assert three_s["contacts_reacquired"] == 1
    assert three_e["contacts_reacquired"] == 1
    for info in (free_s, lone_s, three_s, free_e, lone_e, three_e):
        assert info["contacts_started_by_association"] == 2


# ---------------------------------------------------------------------------
# FastSLAM reports its particle mixture
# ---------------------------------------------------------------------------


def test_mixture_moments_of_a_known_particle_set():
    """Σ w_i μ_i and Σ w_i (P_i + (μ_i − μ̄)(μ_i − μ̄)ᵀ), against the sums written out."""
    rng = np.random.default_rng(11)
    w = np.array([0.5, 0.3, 0.2])
    means = rng.normal(0.0, 10.0, (3, 3))
    covs = np.array([_random_spd(rng, 3) for _ in range(3)])
    mean, cov = mixture_moments(w, means, covs)
    expected_mean = 0.5 * means[0] + 0.3 * means[1] + 0.2 * means[2]
    expected_cov = sum(
        w[i] * (covs[i] + np.outer(means[i] - expected_mean, means[i] - expected_mean))
        for i in range(3)
    )
    assert_allclose(mean, expected_mean, rtol=1e-14)
    assert_allclose(cov, expected_cov, rtol=1e-12)
    # Equal weights at 0 and 2 with variances 1 and 3: mean 1, variance 2 + 1.
    m, P = mixture_moments([0.5, 0.5], [[0.0], [2.0]], [[[1.0]], [[3.0]]])
    assert_allclose([m[0], P[0, 0]], [1.0, 3.0], rtol=1e-15)
    # Point masses: the cloud's own spread.
    m, P = mixture_moments([0.25, 0.75], [[0.0, 0.0], [4.0, 0.0]])
    assert_allclose(P, [[3.0, 0.0], [0.0, 0.0]], rtol=1e-15)


def test_fastslam_contact_is_the_mixture_over_the_particles_that_hold_it():
    """Three particles, two holding the contact: its mean and covariance are the moments of
    their mixture (weights renormalised), each particle's contact covariance and the
    covariance of its path-and-map offset included — not one particle's covariance."""
    parts = _Particles(3)
    parts.add_slot()
    parts.cm[:, 0] = [[100.0, 0.0, 200.0], [104.0, 2.0, 190.0], [50.0, 50.0, 50.0]]
    parts.cP[:, 0] = [np.diag([4.0, 1.0, 25.0]), np.diag([9.0, 4.0, 16.0]), np.eye(3)]
    parts.active[:, 0] = [True, True, False]
    parts.hits[:, 0] = 5
    parts.g_mean = np.array([[1.0, -1.0], [3.0, 1.0], [0.0, 0.0]])
    parts.g_cov = np.diag([4.0, 9.0])
    w = np.array([0.2, 0.6, 0.2])
    ids, mean, cov = FastSlam._contacts(parts, w, [7], [False], FastSlamConfig())
    assert ids.tolist() == [7]
    # By hand: weights 0.25 and 0.75; absolute means (101, -1, 200) and (107, 3, 190).
    m0, m1 = np.array([101.0, -1.0, 200.0]), np.array([107.0, 3.0, 190.0])
    expected_mean = 0.25 * m0 + 0.75 * m1
    offset = np.diag([4.0, 9.0, 0.0])
    expected_cov = 0.25 * (np.diag([4.0, 1.0, 25.0]) + offset) + 0.75 * (
        np.diag([9.0, 4.0, 16.0]) + offset
    )
    for m in (m0, m1):
        weight = 0.25 if m is m0 else 0.75
        expected_cov = expected_cov + weight * np.outer(m - expected_mean, m - expected_mean)
    assert_allclose(mean[0], expected_mean, rtol=1e-14)
    assert_allclose(cov[0], expected_cov, rtol=1e-12)
    assert cov[0][2, 2] > max(25.0, 16.0)  # wider than either particle's own


# test_graph's uniform summer world run for 90 s (61 pings, 2 contacts ahead), its casts
# the true profile: FastSLAM's consistency apart from any SSP error.
UNIFORM_90S = GRAPH_TOML.replace("duration_s = 21.0", "duration_s = 90.0").replace(
    "false_alarm_rate_per_ping = 0.0",
    "false_alarm_rate_per_ping = 0.0\nfan_n_bearings = 0\nfan_n_ranges = 0",
)


@pytest.fixture(scope="module")
def uniform_fastslam():
    """FastSLAM (100 particles, the default) on six seeds of the uniform world, with the
    true profile, β not reset by the fix and its prior 0.2 m/s (18 m of drift over the run
    for the particles to carry)."""
    scenario = parse_scenario(UNIFORM_90S, source="uniform-90s.toml")
    runs = []
    for seed in range(1, 7):
        log = scenario.simulate(seed=seed)
        config = with_options(
            FastSlamConfig(),
            seed=seed,
            fixed_profile=True,
            fix_resets_bias=False,
            initial_bias_sigma_mps=0.2,
        )
        runs.append((log, FastSlam(config).estimate(log)))
    return runs


def test_fastslam_position_and_contact_anees_inside_chi2_bounds(uniform_fastslam):
    """Over six seeds the position ANEES (all pings) and the contact ANEES lie inside their
    95 % χ² intervals (measured 0.92 in [0.46, 1.75] and 1.34 in [0.59, 1.51]). Sampled, the
    start fix's uncertainty is lost to resampling within a few pings (every particle then
    descends from one or two of the first): on these logs the position ANEES was 5,422 and
    the contact ANEES 31,113 over ten seeds (30 particles)."""
    pos, contacts = [], []
    for log, est in uniform_fastslam:
        err = est.position_m - _true_track(log, est.time_s)
        pos.append(nees(err, est.position_cov_m2) / 3.0)
        truth = log.truth.contacts
        where = {int(c): i for i, c in enumerate(truth.contact_id)}
        assert sorted(est.contact_id.tolist()) == [0, 1]
        for j, cid in enumerate(est.contact_id):
            i = where[int(cid)]
            e = est.contact_m[j] - [truth.east_m[i], truth.north_m[i], truth.depth_m[i]]
            contacts.append(float(nees(e[None], est.contact_cov_m2[j][None])[0]) / 3.0)
    lo, hi = anees_bounds(len(pos), 3)
    assert lo < float(np.mean(pos)) < hi, (np.mean(pos), lo, hi)
    lo, hi = anees_bounds(len(contacts), 3)
    assert lo < float(np.mean(contacts)) < hi, (np.mean(contacts), lo, hi)


def _true_track(log, t):
    tr = log.truth.track
    return np.stack(
        [np.interp(t, tr.time_s, getattr(tr, c)) for c in ("east_m", "north_m", "depth_m")], 1
    )


def test_consider_update_equals_the_joint_update_marginal_with_a_held_back():
    """The Schmidt update of a contact that shares the EOF coefficients a: its mean,
    covariance and cross-covariance equal those of the Kalman update of the joint (L, a)
    with the gain's a rows set to zero, computed here in the plain form."""
    rng = np.random.default_rng(12)
    m, k = 4, 2
    P = np.array([_random_spd(rng, 3, 10.0) for _ in range(m)])
    a_cov = _random_spd(rng, k)
    C = 0.1 * rng.standard_normal((m, 3, k))
    hl = rng.standard_normal((m, 3, 3))
    ha = rng.standard_normal((m, 3, k))
    R = np.array([_random_spd(rng, 3, 0.1) for _ in range(m)])
    nu = rng.standard_normal((m, 3))
    mean0 = rng.standard_normal((m, 3))
    mean, P1, C1, ll, d2 = consider_update(mean0, P, C, nu, hl, ha, a_cov, R)
    for i in range(m):
        joint = np.block([[P[i], C[i]], [C[i].T, a_cov]])
        H = np.hstack([hl[i], ha[i]])
        S = H @ joint @ H.T + R[i]
        K = joint @ H.T @ np.linalg.inv(S)
        K[3:] = 0.0  # a is not updated
        new = (np.eye(3 + k) - K @ H) @ joint @ (np.eye(3 + k) - K @ H).T + K @ R[i] @ K.T
        assert_allclose(mean[i], mean0[i] + K[:3] @ nu[i], rtol=1e-10)
        assert_allclose(P1[i], new[:3, :3], rtol=1e-9, atol=1e-12)
        assert_allclose(C1[i], new[:3, 3:], rtol=1e-9, atol=1e-12)
        assert d2[i] == pytest.approx(nu[i] @ np.linalg.solve(S, nu[i]), rel=1e-10)
        # The optimal joint update gives the contact the same gain, hence the same P.
        K_opt = joint @ H.T @ np.linalg.inv(S)
        assert_allclose(K_opt[:3], K[:3], rtol=1e-12)


# ---------------------------------------------------------------------------
# One acoustic model and one contact start for every estimator
# ---------------------------------------------------------------------------

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)


def _arrival(sonar, contact, elevation_hint_deg):
    """The noise-free arrival from ``contact`` on the branch nearest the hint (DESIGN's
    summer shelf-break profile), with the sonar's σ (0.2 ms, 0.3°)."""
    pred = predict_fls(
        SUMMER,
        sonar_east_m=sonar[0],
        sonar_north_m=sonar[1],
        sonar_depth_m=sonar[2],
        heading_rad=0.0,
        contact_east_m=[contact[0]],
        contact_north_m=[contact[1]],
        contact_depth_m=[contact[2]],
        elevation_hint_rad=[np.radians(elevation_hint_deg)],
    )
    return FlsArrival(
        two_way_time_s=float(pred.two_way_time_s[0]),
        elevation_rad=float(pred.elevation_rad[0]),
        bearing_rad=float(pred.bearing_rad[0]),
        sigma_time_s=2e-4,
        sigma_elevation_rad=np.radians(0.3),
        sigma_bearing_rad=np.radians(0.3),
        heading_rad=0.0,
    )


def test_acoustic_errors_is_the_acoustic_factor_row_by_row(nav_log):
    """The filters' bulk prediction equals acoustic_error (the smoother's factor) at each
    point: same branch, residual and Jacobians, each ray bounded by its own contact — above
    the surface and below the profile included."""
    model = SspModel.fixed(SUMMER)
    rng = np.random.default_rng(13)
    arrival = _arrival((0.0, 0.0, 60.0), (0.0, 1852.0, 207.6), 5.58)
    contacts = np.column_stack(
        [rng.normal(0, 30, 120), 1852 + rng.normal(0, 30, 120), rng.uniform(-5, 270, 120)]
    )
    err, hs, hc, ha, _, ok = acoustic_errors(arrival, model, [0.0, 0.0, 60.0], contacts)
    # and with an EOF basis and coefficients, the representation error as the factor's
    eof = ssp_model(nav_log, SspModelConfig())[0]
    coeff = 0.5 * np.sqrt(eof.basis.prior_variance)
    sonar = np.array([-222240.0, 0.0, 50.0])
    e_arr = dataclasses.replace(arrival, heading_rad=-0.5 * np.pi)
    points = sonar + np.column_stack(
        [-1850.0 + rng.normal(0, 20, 30), rng.normal(0, 20, 30), rng.uniform(100, 260, 30)]
    )
    points[:, 2] -= sonar[2]
    eof_err, _, _, eof_ha, eof_extra, eof_ok = acoustic_errors(e_arr, eof, sonar, points, coeff)
    assert eof_ok.sum() > 10
    for i, point in enumerate(points):
        e, _, _, h_a, good = acoustic_error(e_arr, eof, sonar, point, coeff)
        assert good == eof_ok[i]
        assert_allclose(eof_err[i], e, rtol=1e-9, atol=1e-12)
        assert_allclose(eof_ha[i], h_a, rtol=1e-9, atol=1e-12)
        if good:
            expected = representation_covariance(e_arr, eof, sonar, point, coeff)
            assert_allclose(eof_extra[i], expected, rtol=1e-9, atol=1e-18)
    assert 60 < ok.sum() < 120  # some points have no eigenray (above the surface, shadow)
    for i, point in enumerate(contacts):
        e, s_, c_, _, good = acoustic_error(arrival, model, [0.0, 0.0, 60.0], point)
        assert good == ok[i]
        assert_allclose(err[i], e, rtol=1e-9, atol=1e-12)
        assert_allclose(hs[i], s_, rtol=1e-9, atol=1e-12)
        assert_allclose(hc[i], c_, rtol=1e-9, atol=1e-12)


def test_start_point_takes_the_inversion_that_fits_every_stored_detection():
    """Two detections 3.75 m apart of a contact 1852 m ahead at 207.6 m, on the branch
    launched 11.5° up that turns near the surface. Noise-free, the latest one's inversion is
    the contact. With 0.1° of elevation error the latest one's inversion lands 117 m too
    shallow (a grazing ray); the earlier one's fits both within their noise, and starts."""
    model = SspModel.fixed(SUMMER)
    contact = np.array([0.0, 1852.0, 207.6])
    sonars = [np.array([0.0, -3.75, 60.0]), np.array([0.0, 0.0, 60.0])]
    hits = [(s, _arrival(s, contact, 11.52)) for s in sonars]
    assert np.degrees(hits[1][1].elevation_rad) == pytest.approx(11.52, abs=0.01)
    assert_allclose(start_point(model, None, hits), contact, atol=1e-6)
    latest = hits[1][1]
    noisy = dataclasses.replace(latest, elevation_rad=latest.elevation_rad + np.radians(0.1))
    own = inversion_candidates(model, None, sonars[1], noisy)
    assert min(abs(p[2] - contact[2]) for p in own) > 100.0
    assert_allclose(start_point(model, None, [hits[0], (sonars[1], noisy)]), contact, atol=1e-6)
    with pytest.raises(ValueError, match="no detections"):
        start_point(model, None, [])


@pytest.fixture(scope="module")
def upward_log():
    """seed-4.1 with the sonar at 60 m (the DESIGN's summer shelf-break geometry): the
    contact 207.6 m deep one mile ahead is seen only through rays launched 7-9° up that turn
    near the surface; the profile in use is a cast 20 nmi back. Seed 3: inverted through
    that profile the first return lands 170 m too shallow."""
    text = (PRESET_DIR / "seed-4.1-nav-correction.toml").read_text()
    text = text.replace("depth_m = 50.0", "depth_m = 60.0").replace("[sensors.fls]", NO_FAN)
    return parse_scenario(text, source="seed-4.1-60m.toml").simulate(seed=3)


@pytest.mark.parametrize(
    "estimator",
    [
        pytest.param(lambda: AbeEkf(), id="abe-ekf"),
        pytest.param(lambda: Imm(), id="imm"),
        pytest.param(lambda: FastSlam(FastSlamConfig(seed=3)), id="fastslam"),
    ],
)
def test_contact_seen_only_through_an_upward_turning_ray(upward_log, estimator):
    """Started as the smoother starts it (after two pings, at the inversion that fits its
    stored detections, weak prior, iterated update), the contact ends within 40 m and 3σ of
    its true depth (measured: 23-29 m shallow, σ 9-19 m; the online smoother 19.9 m
    shallow, σ 18.5 m). Started at its first inversion with that inversion's first-order
    covariance, as before, the EKF and the IMM put it 359 m shallow (above the surface)
    and FastSLAM 190 m shallow at 26σ."""
    log = upward_log
    assert set(log.truth.association.branch.tolist()) == {"up-1"}
    est = estimator().estimate(log)
    assert est.contact_id.tolist() == [0]
    truth = log.truth.contacts
    err = est.contact_m[0] - [truth.east_m[0], truth.north_m[0], truth.depth_m[0]]
    sigma = np.sqrt(np.diag(est.contact_cov_m2[0]))
    assert abs(err[2]) < 40.0, (err, sigma)
    assert abs(err[2]) < 3.0 * sigma[2], (err, sigma)
    # and the whole error inside the 99.9 % χ²(3) bound of its covariance
    assert float(err @ np.linalg.solve(est.contact_cov_m2[0], err)) < 16.27, (err, sigma)


@pytest.mark.parametrize(
    "estimator",
    [
        pytest.param(lambda: AbeEkf(), id="abe-ekf"),
        pytest.param(lambda: Imm(), id="imm"),
        pytest.param(lambda: FastSlam(FastSlamConfig(n_particles=20, seed=1)), id="fastslam"),
    ],
)
def test_filters_screen_the_log_and_report_faults_as_the_smoother(nav_log, estimator):
    """A NaN INS velocity and an impossible elevation: each filter drops the rows the
    smoother's screening drops, reports them under the same fault types in
    ``info["faults"]``, and estimates exactly what it estimates on the screened log."""
    log = nav_log
    ins_col = log.ins.velocity_east_mps.copy()
    ins_col[5] = np.nan
    elev = log.detections.elevation_rad.copy()
    elev[3] = 2.0  # beyond π/2
    faulty = dataclasses.replace(
        log,
        ins=dataclasses.replace(log.ins, velocity_east_mps=ins_col),
        detections=dataclasses.replace(log.detections, elevation_rad=elev),
    )
    screened, report = screen(faulty)
    assert report.counts == {"non_finite": 1, "elevation_out_of_range": 1}
    est = estimator().estimate(faulty)
    faults = est.info["faults"]["faults"]
    for fault, count in report.counts.items():
        assert faults[fault]["count"] == count, (fault, faults)
    assert faults["non_finite"]["examples"][0]["table"] == "ins"
    assert faults["non_finite"]["examples"][0]["row"] == 5
    assert np.all(np.isfinite(est.position_m))
    again = estimator().estimate(screened)
    assert_allclose(est.position_m, again.position_m, rtol=0, atol=1e-9)
    assert_allclose(est.contact_m, again.contact_m, rtol=0, atol=1e-9)
