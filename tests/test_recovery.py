"""Solver failures: the online smoother detects them, recovers, logs what it did and carries on.

Each case first shows the failure (or the degenerate system) with plain
GTSAM or the raw model, so the test drives a real failure, then checks that
:func:`smooth_online` with the same configuration completes with a sane
estimate and records the recovery.
"""

import dataclasses
import logging

import gtsam
import numpy as np
import pytest
from test_journal import SUMMER, WINTER, mission

from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.graph import (
    GraphBuilder,
    SmootherConfig,
    build_ssp_model,
    relinearization_thresholds,
    smooth_online,
)
from graphslam.backend.online import WEAK_PRIOR_SIGMA, _merged, _RecoveringSolver
from graphslam.factors import linear
from graphslam.factors.keys import B, L, X
from graphslam.missionlog import DepthTable
from graphslam.missionlog.pings import displacement_sigmas
from graphslam.scenarios.world import HistoricalCast


def _plain_isam2(config: SmootherConfig, eof_modes=()) -> gtsam.ISAM2:
    """The solver smooth_online starts with, built here from GTSAM alone."""
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearization_thresholds(config, eof_modes))
    params.relinearizeSkip = 1
    params.setFactorization(config.isam2.factorization)
    if config.isam2.optimizer == "dogleg":
        params.setOptimizationParams(gtsam.ISAM2DoglegParams())
    return gtsam.ISAM2(params)


def _first_failure(log, config) -> tuple[int, str]:
    """Feed the builder's factors, ping by ping, to a plain iSAM2: where does it fail?"""
    builder = GraphBuilder(log.without_truth(), config)
    isam = _plain_isam2(config, builder.eof_modes())
    lin_point = isam.getLinearizationPoint()  # noqa: F841 (as smooth_online does)
    current = gtsam.Values()
    for k in range(len(log.pings)):
        graph, values = builder.ping(k, current.atVector)
        try:
            isam.update(graph, values)
        except RuntimeError as exc:
            return k, str(exc)
        current = isam.calculateEstimate()
    return -1, ""


def _dr_positions(log) -> np.ndarray:
    dr = dead_reckoning(log.without_truth())
    return np.column_stack(dr.at(log.pings.time_s))


@pytest.fixture(scope="module")
def long_stretch():
    """520 s (347 pings) of dead reckoning after one fix, no contact: a long weak chain."""
    return mission(520.0)


def test_long_contact_free_stretch_fails_with_cholesky_and_recovers(long_stretch, caplog):
    """GTSAM's own ordering (every variable of the update's factors at the root, the
    frozen factors' old poses among them) fails Cholesky on this chain; the solver
    recovers by a QR rebuild."""
    config = SmootherConfig().with_options(
        factorization="CHOLESKY",
        fixed_profile=True,
        marginals=False,
        **{"isam2.ping_keys_last": False},
    )
    k_fail, error = _first_failure(long_stretch, config)
    assert 0 < k_fail < len(long_stretch.pings) - 1
    assert "Indeterminate linear system" in error
    with caplog.at_level(logging.WARNING, logger="graphslam.backend.graph"):
        est = smooth_online(long_stretch, config)
    (rec,) = est.info["recoveries"]
    assert rec["ping"] == k_fail
    assert rec["remedy"] == "qr-rebuild"
    assert "Indeterminate linear system" in rec["error"]
    assert est.info["factorization"] == "QR"
    assert any(f"ping {k_fail}: recovered by qr-rebuild" in m for m in caplog.messages)
    # Sane: finite, and without contacts the smoother is dead reckoning from the fix.
    assert np.isfinite(est.position_m).all()
    assert np.isfinite(est.bias_mps).all()
    dr = _dr_positions(long_stretch)
    horizontal = np.hypot(*(est.position_m[:, :2] - dr[:, :2]).T)
    assert horizontal.max() < 0.05, horizontal.max()
    # Past the recovery it keeps tracking the truth as well as DR does (0.8 km run).
    truth = long_stretch.truth.track
    true_xy = np.column_stack(
        [np.interp(est.time_s, truth.time_s, c) for c in (truth.east_m, truth.north_m)]
    )
    err = np.hypot(*(est.position_m[:, :2] - true_xy).T)
    err_dr = np.hypot(*(dr[:, :2] - true_xy).T)
    assert err[-1] < err_dr[-1] + 0.05


def test_an_unobservable_depth_gets_a_weak_prior(long_stretch):
    # No depth sensor and a known profile: nothing constrains the depth of X(0).
    log = dataclasses.replace(long_stretch, depth=DepthTable.empty())
    log = dataclasses.replace(log, pings=log.pings.select(np.arange(len(log.pings)) < 20))
    config = SmootherConfig().with_options(fixed_profile=True)  # QR already
    k_fail, error = _first_failure(log, config)
    assert k_fail == 0
    assert "Indeterminate" in error
    assert "x0" in error
    est = smooth_online(log, config)
    (rec,) = est.info["recoveries"]
    assert (rec["ping"], rec["remedy"], rec["n_weak_priors"]) == (0, "weak-prior", 2)
    assert np.isfinite(est.position_m).all()
    # The depth is as uncertain as the weak prior says; the horizontal track is DR's.
    var_z = est.position_cov_m2[:, 2, 2]
    np.testing.assert_allclose(var_z, WEAK_PRIOR_SIGMA["x"] ** 2, rtol=1e-3)
    dr = _dr_positions(log)
    np.testing.assert_allclose(est.position_m[:, :2], dr[:, :2], atol=0.05)


@pytest.mark.parametrize("factorization", ["CHOLESKY", "QR"])
def test_a_degenerate_eof_mode_does_not_crash(factorization):
    # Two of three casts identical: the second EOF mode has zero historical spread,
    # and without a velocimeter nothing but its prior sees either coefficient.
    casts = (
        HistoricalCast(time_s=0.0, east_m=0.0, north_m=0.0, group="a", profile=WINTER),
        HistoricalCast(time_s=1.0, east_m=0.0, north_m=0.0, group="a", profile=SUMMER),
        HistoricalCast(time_s=2.0, east_m=0.0, north_m=0.0, group="a", profile=WINTER),
    )
    log = mission(30.0, casts=casts)
    config = SmootherConfig().with_options(factorization=factorization, use_velocimeter=False)
    model, _ = build_ssp_model(log, config, 0.0, 0.0)
    assert model.n_coefficients == 2
    assert model.basis.prior_variance[1] < 1e-20 * model.basis.prior_variance[0]
    est = smooth_online(log, config)
    assert np.isfinite(est.position_m).all()
    assert np.isfinite(est.ssp_speed_mps).all()
    # Unobserved: the coefficients stay at their prior mean, the regional mean profile.
    np.testing.assert_allclose(est.eof_coefficients, 0.0, atol=1e-9)
    np.testing.assert_allclose(est.ssp_speed_mps[0], model.basis.mean_mps, atol=1e-9)
    np.testing.assert_allclose(est.eof_cov[0, 0, 0], model.basis.prior_variance[0], rtol=1e-6)


@pytest.mark.parametrize("factorization", ["CHOLESKY", "QR"])
def test_a_contact_seen_once_does_not_crash(factorization):
    log = mission(30.0, contacts=[(0.0, 400.0)])
    first = np.arange(len(log.detections)) == 0
    log = dataclasses.replace(log, detections=log.detections.select(first))
    est = smooth_online(log, SmootherConfig().with_options(factorization=factorization))
    assert est.contact_id.size == 1
    assert np.isfinite(est.contact_m).all()
    assert np.isfinite(est.contact_cov_m2).all()
    truth = log.truth.contacts
    offset = est.contact_m[0] - np.array([truth.east_m[0], truth.north_m[0], truth.depth_m[0]])
    # One return pins it (3 measurements, 3 unknowns): far inside its 300 m prior.
    sigma = np.sqrt(np.diag(est.contact_cov_m2[0]))
    assert (sigma < 30.0).all(), sigma
    assert (np.abs(offset) < 4.0 * sigma + 1.0).all(), (offset, sigma)


def _chain_ping(k, current, *, extra=None):
    """Ping k of a 1 m/s eastward chain: odometry, bias walk, depth; a fix at ping 0."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    if k == 0:
        values.insert(X(0), np.array([0.0, 0.0, 50.0]))
        values.insert(B(0), np.zeros(2))
        graph.add(linear.bias_prior(0, np.zeros(2), 0.05))
        graph.add(linear.nav_fix(0, 0.0, 0.0, 5.0))
    else:
        sig = displacement_sigmas(
            1.0, sigma_velocity_mps=0.01, sample_interval_s=1.0, sigma_rw=0.01
        )
        graph.add(linear.ins_odometry(k - 1, 1.0, np.array([1.0, 0.0, 0.0]), sig))
        graph.add(linear.bias_random_walk(k - 1, 1.0, 0.01))
        values.insert(X(k), current.atVector(X(k - 1)) + np.array([1.0, 0.0, 0.0]))
        values.insert(B(k), current.atVector(B(k - 1)))
    graph.add(linear.depth_measurement(k, 50.0, 0.1))
    if extra is not None:
        extra(graph, values)
    return graph, values


def _run_chain(lag, n, k_bad, extra):
    """Drive _RecoveringSolver as smooth_online does (time stamps, frozen keys)."""
    solver = _RecoveringSolver(SmootherConfig().with_options(fixed_lag_s=lag))
    current, frozen, last_seen = gtsam.Values(), gtsam.Values(), {}
    for k in range(n):
        graph, values = _chain_ping(k, current, extra=extra if k == k_bad else None)
        stamps, known = {}, current
        if lag is not None:
            keys = list(values.keys()) + list(graph.keyVector())
            stamps = {int(key): float(k) for key in keys if not frozen.exists(key)}
            last_seen.update(stamps)
            for key, seen in list(last_seen.items()):
                if seen < k - lag:
                    frozen.insert(key, current.atVector(key))
                    del last_seen[key]
            known = _merged(frozen, current)
        current = solver.update(k, graph, values, stamps, lambda known=known: known)
    return solver, (_merged(frozen, current) if lag is not None else current), current


def _contact_without_depth(graph, values):
    # A contact placed 5 m east and north of X(20) with no constraint on its depth.
    values.insert(L(0), np.array([25.0, 5.0, 100.0]))
    graph.add(
        linear._linear([(L(0), np.eye(3)[:2]), (X(20), -np.eye(3)[:2])], [5.0, 5.0], [1.0, 1.0])
    )


def _nan_odometry(graph, values):
    # A NaN displacement (a faulty measurement that got through).
    graph.add(linear._linear([(X(20), np.eye(3)), (X(19), -np.eye(3))], [np.nan, 0, 0], [1, 1, 1]))


@pytest.mark.parametrize("lag", [None, 5.0], ids=["isam2", "fixed-lag"])
def test_a_variable_nothing_constrains_mid_run_gets_a_weak_prior(lag):
    # Plain GTSAM on the same pings fails at ping 20 ...
    isam = _plain_isam2(SmootherConfig())
    current = gtsam.Values()
    for k in range(20):
        isam.update(*_chain_ping(k, current))
        current = isam.calculateEstimate()
    graph, values = _chain_ping(20, current, extra=_contact_without_depth)
    with pytest.raises(RuntimeError, match="(?s)Indeterminate.*l0"):
        isam.update(graph, values)
    # ... the recovering solver (with fixed-lag: 15 poses already marginalized) does not.
    solver, everything, live = _run_chain(lag, 40, 20, _contact_without_depth)
    (rec,) = solver.recoveries
    assert (rec["ping"], rec["remedy"], rec["n_weak_priors"]) == (20, "weak-prior", 3)
    np.testing.assert_allclose(everything.atVector(L(0)), [25.0, 5.0, 100.0], atol=1e-4)
    np.testing.assert_allclose(everything.atVector(X(39)), [39.0, 0.0, 50.0], atol=1e-4)
    if lag is not None:
        assert not live.exists(X(0))  # the window really moved on
        assert live.exists(X(39))


def test_a_ping_that_no_remedy_can_solve_is_dropped_and_logged(caplog):
    with caplog.at_level(logging.WARNING, logger="graphslam.backend.graph"):
        solver, estimate, _ = _run_chain(None, 30, 20, _nan_odometry)
    remedies = [r["remedy"] for r in solver.recoveries]
    assert remedies == ["drop-ping"]
    assert solver.recoveries[0]["dropped_factors"] == 4  # odometry, walk, depth, the NaN one
    assert any("remedy weak-prior-all failed too" in m for m in caplog.messages)
    # X(20) keeps its dead-reckoned guess; the chain carries on from it.
    np.testing.assert_allclose(estimate.atVector(X(20)), [20.0, 0.0, 50.0], atol=1e-6)
    np.testing.assert_allclose(estimate.atVector(X(29)), [29.0, 0.0, 50.0], atol=1e-6)
    assert np.isfinite(estimate.atVector(B(29))).all()


def test_batch_lm_rejects_a_step_into_values_a_factor_refuses():
    """A factor that raises at the trial values (as an EOF step to a profile outside the
    physical speeds does) makes LM reject the step and shrink it, not crash."""
    from graphslam.backend.graph import levenberg_marquardt

    def refuses_beyond_five(this, values, H):
        x = values.atVector(this.keys()[0])
        if x[0] > 5.0:
            raise ValueError(f"x(0) = {x[0]:.3f} is outside the physical range")
        if H is not None:
            H[0] = np.eye(1)
        return x - 10.0  # pulls toward 10, beyond what the factor accepts

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [X(0)], refuses_beyond_five))
    values = gtsam.Values()
    values.insert(X(0), np.zeros(1))
    result, summary = levenberg_marquardt(graph, values, max_iterations=20)
    x = float(result.atVector(X(0))[0])
    assert 4.0 < x <= 5.0  # as far as it may go
    assert summary["batch_error"] < summary["batch_initial_error"]


def test_the_pings_own_keys_at_the_root_keep_cholesky_on_the_long_stretch(long_stretch):
    """The default ordering (``isam2.ping_keys_last``: the ping's own variables at the
    root) eliminates the same chain by Cholesky to the end, with the QR-recovered
    solution of GTSAM's ordering."""
    config = SmootherConfig().with_options(
        factorization="CHOLESKY", fixed_profile=True, marginals=False
    )
    est = smooth_online(long_stretch, config)
    assert est.info["recoveries"] == []
    assert est.info["factorization"] == "CHOLESKY"
    dr = _dr_positions(long_stretch)
    assert np.hypot(*(est.position_m[:, :2] - dr[:, :2]).T).max() < 0.05
    gtsam_order = smooth_online(
        long_stretch, config.with_options(**{"isam2.ping_keys_last": False})
    )
    assert gtsam_order.info["factorization"] == "QR"
    np.testing.assert_allclose(est.position_m, gtsam_order.position_m, atol=1e-3)
    np.testing.assert_allclose(est.bias_mps, gtsam_order.bias_mps, atol=1e-5)
