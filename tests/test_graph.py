"""The factor-graph smoother end to end on a small simulated log with a known water column."""

import gtsam
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.graph import SmootherConfig, smooth_batch, smooth_online
from graphslam.backend.online import _compressed
from graphslam.factors.keys import A, L, S, X
from graphslam.scenarios.config import parse_scenario

TOML = """
[scenario]
name = "uniform-summer"
seed = 5
[world]
kind = "uniform"
depth_m = [0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250]
speed_mps = [1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499]
seabed_m = 200.0
contacts_east_m = [500.0, 800.0]
contacts_north_m = [-150.0, 80.0]
[trajectory]
kind = "straight"
heading_deg = 90.0
duration_s = 21.0
depth_m = 60.0
[sensors.fls]
false_alarm_rate_per_ping = 0.0
[sensors.ins]
initial_bias_east_mps = 0.05
initial_bias_north_mps = -0.05
"""
# The casts of a uniform world are its true profile: a fixed profile is exact here.
CONFIG = SmootherConfig().with_options(
    fixed_profile=True, fix_resets_bias=False, initial_bias_sigma_mps=0.2
)


@pytest.fixture(scope="module")
def log():
    return parse_scenario(TOML, source="uniform.toml").simulate()


@pytest.fixture(scope="module")
def online(log):
    return smooth_online(log, CONFIG)


@pytest.fixture(scope="module")
def batch(log):
    return smooth_batch(log, CONFIG)


def _true_positions(log, est):
    tr = log.truth.track
    return np.stack(
        [
            np.interp(est.time_s, tr.time_s, getattr(tr, c))
            for c in ("east_m", "north_m", "depth_m")
        ],
        axis=1,
    )


def test_online_and_batch_agree(online, batch):
    """Same factors both ways: estimates agree far inside their uncertainty.

    iSAM2 relinearizes a variable only when its update exceeds the threshold
    (``RELINEARIZE_THRESHOLDS``: 1 m for positions, 0.5 m for contacts), so online
    and batch stop at linearization points up to that far apart; over such a
    distance the factors are nearly linear, and the estimates differ by a few
    hundredths of their own σ (0.012 σ for positions, 0.039 σ for contacts and
    0.10 σ for the bias measured on this log; 5 cm at most). Tolerance: 0.1 σ per
    component of positions and contacts, 0.2 σ for the bias.
    """

    def sigmas(cov):
        return np.sqrt(np.einsum("kii->ki", cov))

    for field, cov, tol in (
        ("position_m", "position_cov_m2", 0.1),
        ("contact_m", "contact_cov_m2", 0.1),
        ("bias_mps", "bias_cov", 0.2),
    ):
        diff = np.abs(getattr(online, field) - getattr(batch, field))
        assert np.all(diff <= tol * sigmas(getattr(online, cov))), field


def test_frozen_factors_keep_online_as_close_to_batch(log, online, batch):
    """Freezing the ray-traced factors of pings older than 3 s (their linearization as
    iSAM2 holds it, ``isam2.freeze_after_s``; 60 s by default, longer than this log):
    28 factors frozen, the eigenray evaluations of the run more than halved (72 against
    163 measured), and the estimates as close to the batch smoother's as the unfrozen
    run's (measured: contacts 0.033 σ both, positions 0.008 against 0.011 σ, bias 0.10
    against 0.09 σ), so :func:`test_online_and_batch_agree`'s tolerances hold."""
    frozen = smooth_online(log, CONFIG.with_options(**{"isam2.freeze_after_s": 3.0}))
    # 21 s of log: nothing is 60 s old; only the seabed factors are frozen (after 0 s)
    assert online.info["frozen_factors"] == online.info["frozen_seabed_factors"]
    assert frozen.info["frozen_factors"] >= 20, frozen.info["frozen_factors"]
    assert frozen.info["acoustic_evaluations"] < 0.7 * online.info["acoustic_evaluations"]
    for field, cov, tol in (
        ("position_m", "position_cov_m2", 0.1),
        ("contact_m", "contact_cov_m2", 0.1),
        ("bias_mps", "bias_cov", 0.2),
    ):
        sig = np.sqrt(np.einsum("kii->ki", getattr(frozen, cov)))
        assert np.all(np.abs(getattr(frozen, field) - getattr(batch, field)) <= tol * sig), field


def _fail_update_at_ping(monkeypatch, ping):
    """The online solver's update raises once, at ``ping`` (one update per ping)."""
    from graphslam.backend import online as online_module

    real, calls = online_module._RecoveringSolver._apply, []

    def failing(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == ping + 1:
            raise RuntimeError("Indeterminate linear system (injected)")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(online_module._RecoveringSolver, "_apply", failing)


def test_a_rebuild_keeps_the_frozen_factors(log, batch, monkeypatch):
    """A failed update (injected at ping 10 of a CHOLESKY run, after the factors of
    pings 0-7 are frozen) rebuilds a fresh QR solver from the failed one's own factor
    list before the update: what was frozen stays frozen, and every later factor is
    frozen in its turn, as in the run that did not fail (the same count), so the rest
    of the run keeps its cheap relinearizations; the estimate stays within
    :func:`test_online_and_batch_agree`'s tolerances."""
    cfg = CONFIG.with_options(
        **{"isam2.freeze_after_s": 3.0, "isam2.factorization": "CHOLESKY"}
    )
    smooth = smooth_online(log, cfg)
    _fail_update_at_ping(monkeypatch, 10)
    est = smooth_online(log, cfg)
    (rec,) = est.info["recoveries"]
    assert (rec["ping"], rec["remedy"], est.info["factorization"]) == (10, "qr-rebuild", "QR")
    assert smooth.info["frozen_factors"] >= 20
    assert est.info["frozen_factors"] == smooth.info["frozen_factors"]
    for field, cov, tol in (
        ("position_m", "position_cov_m2", 0.1),
        ("contact_m", "contact_cov_m2", 0.1),
        ("bias_mps", "bias_cov", 0.2),
    ):
        sig = np.sqrt(np.einsum("kii->ki", getattr(est, cov)))
        assert np.all(np.abs(getattr(est, field) - getattr(batch, field)) <= tol * sig), field


def test_a_fixed_lag_rebuild_starts_from_its_window(log, monkeypatch):
    """A failed fixed-lag update (injected at ping 10 of a 3 s window) rebuilds a fresh
    QR smoother from its window as it stood before the update (the marginals of what
    left included), not from every factor of the mission: the rebuilt graph is a few
    pings' worth and the run ends near where the run that did not fail ends: the
    fresh smoother relinearizes the window's factors at the current estimate, which
    moved the positions by up to 0.13 sigma and the contacts' depth by 0.72 sigma (2.5
    cm) here (limits 0.2 and 1 sigma). Rebuilt from every factor as it came, a 2-hour
    transit's fixed lag spent 4-8 s on that ping and ended 2.5 km off
    (docs/performance.md)."""
    cfg = CONFIG.with_options(fixed_lag_s=3.0, **{"isam2.factorization": "CHOLESKY"})
    smooth = smooth_online(log, cfg)
    _fail_update_at_ping(monkeypatch, 10)
    est = smooth_online(log, cfg)
    (rec,) = est.info["recoveries"]
    assert (rec["ping"], rec["remedy"]) == (10, "qr-rebuild")
    assert rec["rebuilt_from_factors"] < 60, rec["rebuilt_from_factors"]
    for field, cov, tol in (
        ("position_m", "position_cov_m2", 0.2),
        ("contact_m", "contact_cov_m2", 1.0),
    ):
        sig = np.sqrt(np.einsum("kii->ki", getattr(smooth, cov)))
        assert np.all(np.abs(getattr(est, field) - getattr(smooth, field)) <= tol * sig), field


def test_seabed_factors_frozen_at_once_keep_online_as_close_to_batch(log, online, batch):
    """``isam2.seabed_freeze_after_s`` (0 s by default): each seabed factor is frozen at
    the update after the one that added it, so no later relinearization of its pose or
    patch re-inverts its returns. On this log 7 of its 8 seabed factors are frozen (the
    last ping's stays live) and the estimates stay as close to the batch smoother's as
    with them live for 60 s (measured: contacts 0.034 against 0.033 σ, positions 0.011
    σ both, bias 0.09 σ both), within :func:`test_online_and_batch_agree`'s tolerances."""
    live = smooth_online(log, CONFIG.with_options(**{"isam2.seabed_freeze_after_s": None}))
    assert live.info["frozen_factors"] == 0
    assert online.info["frozen_seabed_factors"] >= 5, online.info["frozen_seabed_factors"]
    for field, cov, tol in (
        ("position_m", "position_cov_m2", 0.1),
        ("contact_m", "contact_cov_m2", 0.1),
        ("bias_mps", "bias_cov", 0.2),
    ):
        for est in (online, live):
            sig = np.sqrt(np.einsum("kii->ki", getattr(est, cov)))
            assert np.all(np.abs(getattr(est, field) - getattr(batch, field)) <= tol * sig), field


def test_frozen_factor_compressed_to_its_unknowns_is_the_same_system():
    """A frozen factor with more rows than unknowns (a seabed factor: 32 returns on
    pose, patch and EOF coefficients) is handed to iSAM2 as the R of its QR: the same
    information matrix and vector, the same error up to a constant, 11 rows."""
    rng = np.random.default_rng(3)
    keys = [X(1), S(0), A(0)]
    dims = [3, 3, 5]
    blocks = [rng.normal(size=(32, d)) for d in dims]
    b = rng.normal(size=32)
    full = gtsam.JacobianFactor(
        keys[0], blocks[0], keys[1], blocks[1], keys[2], blocks[2], b,
        gtsam.noiseModel.Unit.Create(32),
    )
    point = gtsam.Values()
    for key, d in zip(keys, dims, strict=True):
        point.insert(key, rng.normal(size=d))
    small = _compressed(full, point)
    assert small.rows() == 11
    assert_allclose(small.augmentedInformation()[:11], full.augmentedInformation()[:11], atol=1e-10)
    steps = []
    for _ in range(3):
        step = gtsam.VectorValues()
        for key, d in zip(keys, dims, strict=True):
            step.insert(key, rng.normal(size=d))
        steps.append(full.error(step) - small.error(step))
    assert_allclose(steps, steps[0], atol=1e-9)  # the discarded constant only
    short = gtsam.JacobianFactor(keys[0], blocks[0][:3], b[:3], gtsam.noiseModel.Unit.Create(3))
    assert _compressed(short, point) is short  # nothing to gain: kept as it is


def test_estimates_are_consistent_with_their_covariance(log, online):
    err = online.position_m - _true_positions(log, online)
    d2 = np.einsum("ki,kij,kj->k", err, np.linalg.inv(online.position_cov_m2), err)
    # Errors are dominated by the one 4 m fix (all pings move together): check
    # each ping against a 3-dof chi-square bound rather than an average.
    assert np.all(d2 < 16.3)  # 99.9 % of chi2(3)
    truth = log.truth.contacts
    for j, cid in enumerate(online.contact_id):
        i = int(np.flatnonzero(truth.contact_id == cid)[0])
        e = online.contact_m[j] - [truth.east_m[i], truth.north_m[i], truth.depth_m[i]]
        assert e @ np.linalg.solve(online.contact_cov_m2[j], e) < 16.3
        # The depth of a bottom contact is resolved to about a metre.
        assert abs(e[2]) < 3.0


def test_smoother_knows_its_position_relative_to_the_contacts(log, online):
    """The fix fixes the gauge; contacts tie the track to the seabed: the error of
    (sonar - contact) is far below the 4 m fix error (bearing σ 0.3° at ~470 m is
    2.5 m cross-range per ping, averaged over 15 pings: ~0.7 m 1σ)."""
    truth = log.truth.contacts
    true_pos = _true_positions(log, online)
    i = int(np.flatnonzero(truth.contact_id == online.contact_id[0])[0])
    rel_est = online.position_m[-1, :2] - online.contact_m[0, :2]
    rel_true = true_pos[-1, :2] - np.array([truth.east_m[i], truth.north_m[i]])
    assert np.linalg.norm(rel_est - rel_true) < 2.5


def test_no_truth_is_read(log):
    """The smoother takes the log without truth even when handed one with it."""
    est = smooth_batch(log, CONFIG)
    assert est.info["skipped_unlabelled_detections"] == 0
    assert len(est.contact_id) == 2


def test_dead_reckoning_starts_at_the_fix(log):
    dr = dead_reckoning(log)
    assert_allclose([dr.east_m[0], dr.north_m[0]], [log.navfix.east_m[0], log.navfix.north_m[0]])
    assert dr.east_m[-1] > dr.east_m[0] + 40.0  # heading east at 2.5 m/s for 21 s


def test_fixed_lag_stays_close_to_full_isam2(log, online):
    """Marginalizing poses older than 6 s: poses that left the window keep the estimate
    they had then (within a fraction of their 4 m σ of the full smoother's), contacts
    stay in the window and agree closely."""
    import dataclasses

    lagged = smooth_online(log, dataclasses.replace(CONFIG, fixed_lag_s=6.0))
    assert lagged.method == "fixed-lag"
    sig = np.sqrt(online.position_cov_m2[:, 0, 0])
    assert np.all(np.abs(lagged.position_m - online.position_m)[:, 0] < 0.5 * sig)
    assert_allclose(lagged.contact_m, online.contact_m, rtol=0, atol=0.5)
    assert np.all(np.isfinite(lagged.position_cov_m2))


def test_fixed_lag_freezes_seabed_factors_as_isam2_does(log):
    """The fixed lag freezes each seabed factor at the update after the one that added
    it (``isam2.seabed_freeze_after_s``, 0 s), as plain iSAM2 does; a frozen factor whose
    pose leaves the 3 s window is marginalized with it (no refresh of a removed factor,
    no crash on a marginalized EOF or patch key). The estimates stay where the same
    window with every seabed factor live puts them: within 0.1 sigma."""
    cfg = CONFIG.with_options(fixed_lag_s=3.0)
    frozen = smooth_online(log, cfg)
    live = smooth_online(log, cfg.with_options(**{"isam2.seabed_freeze_after_s": None}))
    assert live.info["frozen_seabed_factors"] == 0
    assert frozen.info["frozen_seabed_factors"] >= 5, frozen.info["frozen_seabed_factors"]
    for field, cov in (("position_m", "position_cov_m2"), ("contact_m", "contact_cov_m2")):
        sig = np.sqrt(np.einsum("kii->ki", getattr(live, cov)))
        assert np.all(np.abs(getattr(frozen, field) - getattr(live, field)) <= 0.1 * sig), field
    assert np.all(np.isfinite(frozen.position_cov_m2))


def _gapped(log, gap_fan):
    """The log with no detection (and, with ``gap_fan``, no fan) in pings 4..10 (9 s)."""
    import dataclasses

    det, fan = log.detections, log.fan
    quiet = np.arange(4, 11)  # pings 4..10: 9 s at 1.5 s per ping
    return dataclasses.replace(
        log.without_truth(),
        detections=det.select(~np.isin(det.ping_index, quiet)),
        fan=fan.select(~np.isin(fan.ping_index, quiet)) if gap_fan else fan,
    )


@pytest.mark.parametrize("gap_fan", [False, True], ids=["contacts", "contacts-and-seabed"])
def test_fixed_lag_contact_seen_again_after_it_left_the_window(log, gap_fan):
    """A revisit under a fixed lag: both contacts (and, second case, the seabed fan)
    go unseen for 9 s, three times the 3 s lag and the 3 s map lag, so their
    variables leave the window; their next detections start them again as new variables
    (no crash on a factor to a marginalized key) and the restarted contacts are still
    where the truth is."""
    det = log.detections
    gapped = _gapped(log, gap_fan)
    est = smooth_online(gapped, CONFIG.with_options(fixed_lag_s=3.0, fixed_lag_map_s=3.0))
    assert est.info["contacts_restarted"] == 2
    assert (est.info["seabed_patches_retired"] >= 1) == gap_fan
    assert sorted(est.contact_id.tolist()) == sorted(set(det.detection_id.tolist()))
    truth = log.truth.contacts
    for j, cid in enumerate(est.contact_id):
        i = int(np.flatnonzero(truth.contact_id == cid)[0])
        e = est.contact_m[j] - [truth.east_m[i], truth.north_m[i], truth.depth_m[i]]
        assert e @ np.linalg.solve(est.contact_cov_m2[j], e) < 16.3  # 99.9 % of chi2(3)
    assert np.all(np.isfinite(est.position_m))


def test_fixed_lag_keeps_contacts_for_the_map_lag(log):
    """The same 9 s gap with the default map lag (1800 s): the poses leave the 3 s
    window but the contacts stay, held by the poses' marginal, so their next detections
    join the same variables (nothing restarted: the revisit closes the loop) and the
    contacts end where plain iSAM2 on the same log puts them (measured: within 0.05
    sigma; restarted after a 3 s map lag, up to 1.3 sigma away)."""
    gapped = _gapped(log, False)
    full = smooth_online(gapped, CONFIG)
    est = smooth_online(gapped, CONFIG.with_options(fixed_lag_s=3.0))
    assert est.info["contacts_restarted"] == 0
    assert est.contact_id.tolist() == full.contact_id.tolist()
    sig = np.sqrt(np.einsum("kii->ki", est.contact_cov_m2))
    assert np.all(np.abs(est.contact_m - full.contact_m) <= 0.1 * sig)


def test_data_association_without_track_ids():
    """No track ids and 0.5 false alarms per ping: gating associates the detections,
    repeated hits start exactly the two real contacts, false alarms die as tentatives."""
    text = TOML.replace(
        "false_alarm_rate_per_ping = 0.0",
        "false_alarm_rate_per_ping = 0.5\nreports_track_ids = false",
    )
    log = parse_scenario(text, source="unlabelled.toml").simulate()
    assert np.all(log.detections.detection_id == -1)
    n_false = int(np.sum(log.truth.association.contact_id < 0))
    assert n_false > 0
    est = smooth_batch(log, CONFIG)
    assert est.info["contacts_started_by_association"] == 2
    assert len(est.contact_id) == 2
    truth = log.truth.contacts
    true_xy = np.column_stack([truth.east_m, truth.north_m])
    for pos in est.contact_m:
        # Within the 4 m fix error plus a few metres of the nearest true contact.
        assert np.min(np.linalg.norm(true_xy - pos[:2], axis=1)) < 10.0
    real = len(log.detections) - n_false
    assert est.info["associated_detections"] + 2 * 2 >= real - 2


def test_metrics_match_association_contacts_by_position():
    from graphslam.backend.metrics import metrics

    text = TOML.replace(
        "false_alarm_rate_per_ping = 0.0",
        "false_alarm_rate_per_ping = 0.5\nreports_track_ids = false",
    )
    log = parse_scenario(text, source="unlabelled.toml").simulate()
    m = metrics(log, smooth_batch(log, CONFIG))
    assert m["contact_n_matched_by_position"] == 2
    assert m["contact_n_unmatched"] == 0
    assert m["contact_n_missed"] == 0
    assert m["contact_horizontal_rmse_m"] < 10.0


def test_confirming_a_tentative_contact_among_others():
    """Two tentative contacts open; confirming the second removes it alone (the tentatives
    hold arrays: removal must go by identity, not ==)."""
    import gtsam

    from graphslam.acoustics.model import FlsArrival
    from graphslam.backend.graph import NEW_CONTACT_ID, GraphBuilder
    from graphslam.scenarios.config import load_scenario

    log = load_scenario("seed-4.1-nav-correction").simulate(seed=41).without_truth()
    b = GraphBuilder(
        log, SmootherConfig().with_options(seabed=False, contact_init_delay_pings=0, confirm_hits=2)
    )
    values = gtsam.Values()
    for k in range(2):
        graph, new = b.ping(k, values.atVector)
        values.insert(new)
    det = log.detections
    arrival = FlsArrival(
        two_way_time_s=float(det.two_way_time_s[0]),
        elevation_rad=float(det.elevation_rad[0]),
        bearing_rad=float(det.bearing_rad[0]),
        sigma_time_s=2e-4,
        sigma_elevation_rad=5e-3,
        sigma_bearing_rad=5e-3,
        heading_rad=b.heading_at(float(log.pings.time_s[1])),
    )
    sonar = values.atVector(X(1))
    point = b._initial_contact(arrival, sonar, values.atVector, 0, gtsam.Values())
    assert point is not None
    far = point + np.array([500.0, 500.0, 0.0])
    graph, new = gtsam.NonlinearFactorGraph(), gtsam.Values()
    b._tentative_hit(graph, new, 1, arrival, far, sonar, values.atVector)
    b._tentative_hit(graph, new, 1, arrival, point, sonar, values.atVector)
    assert len(b.tentative) == 2
    b._tentative_hit(graph, new, 1, arrival, point + 1.0, sonar, values.atVector)
    assert len(b.tentative) == 1
    assert_allclose(b.tentative.items[0].point_m, far)
    assert NEW_CONTACT_ID in b.contacts_seen


def test_batch_with_the_acoustic_block_is_lm_on_the_whole_graph(log):
    """The acoustic factors evaluated as one block give the very LM run of the graph
    holding them as GTSAM factors: the same errors at every accepted step."""
    from graphslam.backend.graph import (
        GraphBuilder,
        batch_ordering,
        build_batch,
        levenberg_marquardt,
        with_acoustic,
    )
    from graphslam.factors.acoustic import AcousticBlock

    whole_graph, values, terms = build_batch(GraphBuilder(log.without_truth(), CONFIG))
    rest, values_rest, terms_rest = build_batch(
        GraphBuilder(log.without_truth(), CONFIG, acoustic_factors=False)
    )
    assert len(terms) == len(terms_rest) > 0
    assert rest.size() + len(terms) == whole_graph.size()
    assert with_acoustic(rest, terms_rest).size() == whole_graph.size()
    ordering = batch_ordering(rest, terms_rest)
    assert ordering.size() == values.size()
    whole, ref = levenberg_marquardt(whole_graph, values, max_iterations=10)
    split, got = levenberg_marquardt(
        rest, values_rest, block=AcousticBlock(terms_rest), ordering=ordering, max_iterations=10
    )
    assert got["batch_iterations"] == ref["batch_iterations"]
    assert_allclose(got["batch_errors"], ref["batch_errors"], rtol=1e-9)
    for key in values.keys():
        assert_allclose(split.atVector(key), whole.atVector(key), rtol=0, atol=1e-7)


def test_contact_prior_is_relative_to_the_sonar(log):
    """A new contact's weak prior ties it to the sonar pose it was inverted from,
    not to an absolute point: that point comes from the pose estimate of then
    (dead reckoning in the batch, ~1 km off after an hour of sab-transit), and
    an absolute prior there pulled the whole track towards dead reckoning."""
    import gtsam

    from graphslam.backend.graph import GraphBuilder, build_batch

    graph, values, _ = build_batch(
        GraphBuilder(log.without_truth(), CONFIG, acoustic_factors=False)
    )
    chr_l, chr_x = gtsam.Symbol(L(0)).chr(), gtsam.Symbol(X(0)).chr()
    priors = []
    for i in range(graph.size()):
        chars = {gtsam.Symbol(key).chr() for key in graph.at(i).keys()}
        assert chars != {chr_l}, "an absolute prior on a contact"
        if chars == {chr_l, chr_x}:
            priors.append(graph.at(i))
    assert priors
    shifted = gtsam.Values()
    for key in values.keys():
        v = values.atVector(key)
        if gtsam.Symbol(key).chr() in (chr_l, chr_x):
            v = v + np.array([700.0, -300.0, 0.0])
        shifted.insert(key, v)
    for factor in priors:  # a common translation of sonar and contact costs nothing
        assert factor.error(shifted) == pytest.approx(factor.error(values), abs=1e-9)


def test_the_lazy_estimate_is_the_whole_estimate(log, online, monkeypatch):
    """Plain iSAM2 reads only the keys a ping needs (online._LazyEstimate), not the whole
    estimate at every update: the very same numbers as with the whole estimate."""
    from graphslam.backend import online as online_module

    lazy = online_module._LazyEstimate

    class Whole(lazy):
        def __new__(cls, isam):
            return isam.calculateEstimate()

    monkeypatch.setattr(online_module, "_LazyEstimate", Whole)
    whole = smooth_online(log, CONFIG)
    for name in ("position_m", "bias_mps", "contact_m", "position_cov_m2", "contact_cov_m2"):
        np.testing.assert_array_equal(getattr(whole, name), getattr(online, name), err_msg=name)


def _offset_factor(first, second, offset, sigma=0.5):
    """A CustomFactor second - first = offset (linear, as ray-traced factors are not)."""

    def error(this, values, H):
        if H is not None:
            H[0], H[1] = -np.eye(3), np.eye(3)
        return values.atVector(second) - values.atVector(first) - offset

    noise = gtsam.noiseModel.Isotropic.Sigma(3, sigma)
    return gtsam.CustomFactor(noise, [first, second], error)


def test_variables_settle_once_their_last_traced_factor_is_frozen():
    """Plain iSAM2 with ``isam2.freeze_after_s`` 1 s: a pose settles (noRelinKeys) when
    its ping's custom factors are frozen, a contact or a closed epoch's coefficients
    when the last one on them is; a new custom factor on a settled contact frees it
    before its update. All factors here are linear, so the estimate is the
    least-squares solution throughout."""
    from graphslam.backend.online import _RecoveringSolver

    cfg = SmootherConfig().with_options(**{"isam2.freeze_after_s": 1.0})
    state = _RecoveringSolver(cfg, eof_modes=(3,))  # A(e): 3 "coefficients"
    unit = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
    offsets = {0: [100.0, 5.0, 50.0], 1: [99.0, 4.0, 51.0], 4: [96.5, 5.5, 49.0]}
    times = [0.0, 0.8, 1.5, 2.5, 3.5]
    everything = gtsam.NonlinearFactorGraph()
    settled_after = []
    estimate = None
    for k, t in enumerate(times):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        values.insert(X(k), np.array([float(k), 0.0, 0.0]))
        if k == 0:
            graph.add(gtsam.PriorFactorVector(X(0), np.zeros(3), unit))
            values.insert(L(0), np.array([100.0, 0.0, 50.0]))
        else:
            graph.add(gtsam.BetweenFactorVector(X(k - 1), X(k), np.array([1.0, 0.0, 0.0]), unit))
        if k in offsets:
            graph.add(_offset_factor(X(k), L(0), np.array(offsets[k])))
        # An "epoch" variable per pings 0-1 and 2-4, each seen by every ping of it.
        epoch = 0 if k < 2 else 1
        if k in (0, 2):
            values.insert(A(epoch), np.zeros(3))
        graph.add(_offset_factor(X(k), A(epoch), np.array([1.0, 2.0, 3.0]) - float(k)))
        if k == 4:
            assert L(0) in state.settled_keys
        everything.push_back(graph)
        estimate = state.update(k, graph, values, {}, gtsam.Values, time_s=t)
        settled_after.append(set(state.settled_keys))
    assert settled_after[1] == set()
    assert settled_after[2] == {X(0)}  # L(0) still has ping 1's factor live
    assert settled_after[3] == {X(0), X(1), L(0), A(0)}  # epoch 0 closed with ping 1
    # L(0) freed by ping 4's factor; X(2) settles with its ping; epoch 1 still seen
    assert settled_after[4] == {X(0), X(1), X(2), A(0)}
    assert state.n_frozen == 5
    initial = gtsam.Values()
    for key in estimate.values().keys():
        initial.insert(key, np.zeros(3))
    exact = gtsam.LevenbergMarquardtOptimizer(everything, initial).optimize()
    for key in exact.keys():
        assert_allclose(estimate.atVector(key), exact.atVector(key), atol=1e-6)
