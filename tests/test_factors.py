"""Every factor: residuals against hand formulas, Jacobians against numerical derivatives."""

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile, build_eof_basis
from graphslam.acoustics.model import FlsArrival, SspModel, acoustic_error
from graphslam.factors import linear
from graphslam.factors.acoustic import FactorStats, acoustic_factor, velocimeter_factor
from graphslam.factors.keys import A, B, L, X
from graphslam.missionlog.pings import displacement_sigmas

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)


def _basis(seed=0, n=6):
    rng = np.random.default_rng(seed)
    z = SUMMER.depth_m
    shapes = np.stack([np.exp(-z / 40.0), np.exp(-(((z - 60) / 30.0) ** 2)), z / 250.0])
    casts = [
        SUMMER.replace_speeds(SUMMER.speed_mps + rng.normal(0, 2.0, 3) @ shapes) for _ in range(n)
    ]
    return build_eof_basis(casts, n_modes=3)


MODEL = SspModel.eof(_basis())
SONAR = np.array([100.0, -600.0, 58.0])
CONTACT = np.array([-1650.0, -420.0, 205.0])


COEFF = np.array([0.5, -0.3, 0.2])


def _arrival(model=MODEL, coeff=COEFF, sonar=SONAR, contact=CONTACT):
    """A measurement made exactly from a nearby state, then offset a little."""
    from graphslam.acoustics.measurement import predict_fls

    pred = predict_fls(
        model.profile(coeff),
        sonar_east_m=sonar[0],
        sonar_north_m=sonar[1],
        sonar_depth_m=sonar[2],
        heading_rad=np.radians(275.0),
        contact_east_m=[contact[0]],
        contact_north_m=[contact[1]],
        contact_depth_m=[contact[2]],
        bottom_depth_m=contact[2],
    )
    assert np.isfinite(pred.two_way_time_s[0])
    return FlsArrival(
        two_way_time_s=pred.two_way_time_s[0] + 1e-4,
        elevation_rad=pred.elevation_rad[0] - 2e-3,
        bearing_rad=pred.bearing_rad[0] + 3e-3,
        sigma_time_s=2e-4,
        sigma_elevation_rad=5e-3,
        sigma_bearing_rad=5e-3,
        heading_rad=np.radians(275.0),
    )


def _values(**vectors):
    v = gtsam.Values()
    for key, vec in vectors.items():
        v.insert(int(key), np.asarray(vec, dtype=float))
    return v


def _check_jacobians(factor, values, keys, *, delta=1e-5, rtol=1e-5, atol=1e-7):
    """Whitened Jacobians of the linearized factor against central differences."""
    lin = factor.linearize(values)
    a_full, _ = lin.jacobian()
    col = 0
    for key in keys:
        x0 = values.atVector(key)
        dim = x0.size

        def h(x, key=key):
            v = gtsam.Values(values)
            v.update(key, x)
            # Linearized at v, a factor's whitened residual is -b (works for the
            # native linear containers too, which lack whitenedError).
            return -factor.linearize(v).jacobian()[1]

        numeric = numericalDerivative11(h, x0, delta)
        block = a_full[:, col : col + dim]
        assert block.shape == numeric.shape
        assert_allclose(
            block, numeric, rtol=rtol, atol=atol, err_msg=f"key {gtsam.DefaultKeyFormatter(key)}"
        )
        col += dim
    assert a_full.shape[1] == col


def test_acoustic_factor_jacobians_with_eof():
    arrival = _arrival()
    stats = FactorStats()
    factor = acoustic_factor(3, 7, arrival, MODEL, epoch=1, stats=stats)
    values = _values(**{str(X(3)): SONAR, str(L(7)): CONTACT, str(A(1)): [0.4, -0.2, 0.1]})
    _check_jacobians(factor, values, [X(3), L(7), A(1)], delta=1e-2)
    assert stats.evaluations > 0
    assert stats.inactive == 0


def test_acoustic_factor_residual_is_prediction_minus_measurement():
    arrival = _arrival()
    values = _values(**{str(X(0)): SONAR, str(L(0)): CONTACT, str(A(0)): [0.5, -0.3, 0.2]})
    factor = acoustic_factor(0, 0, arrival, MODEL)
    assert_allclose(factor.unwhitenedError(values), [-1e-4, 2e-3, -3e-3], rtol=1e-9, atol=1e-12)


def test_acoustic_factor_with_fixed_profile_has_two_keys():
    model = SspModel.fixed(SUMMER)
    arrival = _arrival(model=model, coeff=None)
    factor = acoustic_factor(0, 0, arrival, model)
    assert factor.keys() == [X(0), L(0)]
    values = _values(**{str(X(0)): SONAR + [2.0, -1.0, 0.5], str(L(0)): CONTACT})
    _check_jacobians(factor, values, [X(0), L(0)], delta=1e-2)


def test_acoustic_factor_inactive_in_shadow_zone():
    ssp = SoundSpeedProfile(depth_m=[0.0, 30.0, 60.0], speed_mps=[1500.0, 1540.0, 1500.0])
    model = SspModel.fixed(ssp)
    arrival = FlsArrival(
        two_way_time_s=5.0,
        elevation_rad=0.0,
        bearing_rad=0.0,
        sigma_time_s=1e-4,
        sigma_elevation_rad=1e-3,
        sigma_bearing_rad=1e-3,
        heading_rad=0.0,
    )
    stats = FactorStats()
    factor = acoustic_factor(0, 0, arrival, model, stats=stats)
    values = _values(**{str(X(0)): [0.0, 0.0, 30.0], str(L(0)): [0.0, 4000.0, 30.5]})
    assert factor.error(values) == 0.0
    assert stats.inactive == 1
    err, hs, hc, ha, ok = acoustic_error(arrival, model, [0, 0, 30.0], [0, 4000.0, 30.5])
    assert not ok
    assert hs.shape == (3, 3)
    assert hc.shape == (3, 3)
    assert ha.shape == (3, 0)


def test_acoustic_factor_reuses_only_an_evaluation_at_the_same_point():
    """The factor keeps its last evaluation: the same point again (a linearization where
    LM just evaluated the error) costs no eigenray; any other point is computed afresh,
    and the cached Jacobians are those of a fresh factor at that point."""
    arrival = _arrival()
    stats = FactorStats()
    factor = acoustic_factor(0, 0, arrival, MODEL, stats=stats)
    here = _values(**{str(X(0)): SONAR, str(L(0)): CONTACT, str(A(0)): COEFF})
    there = _values(**{str(X(0)): SONAR + [3.0, 0, 0], str(L(0)): CONTACT, str(A(0)): COEFF})
    e_here = factor.unwhitenedError(here)
    lin_here = factor.linearize(here)
    assert stats.evaluations == 1
    e_there = factor.unwhitenedError(there)
    assert stats.evaluations == 2
    assert not np.allclose(e_here, e_there)
    # Computed again (the eigenray continued from `there`: the same one, to round-off).
    assert_allclose(factor.unwhitenedError(here), e_here, rtol=0, atol=1e-11)
    assert stats.evaluations == 3
    fresh = acoustic_factor(0, 0, arrival, MODEL).linearize(here)
    assert_allclose(lin_here.jacobian()[0], fresh.jacobian()[0], rtol=0, atol=0)
    # A coefficient change alone is a new point too.
    moved = _values(**{str(X(0)): SONAR, str(L(0)): CONTACT, str(A(0)): COEFF + 0.1})
    assert not np.allclose(factor.unwhitenedError(moved), e_here)


def test_ssp_model_nodes_are_the_profile_and_its_jacobian():
    prof, z0, c0, jac = MODEL.nodes(COEFF)
    ref = MODEL.profile(COEFF)
    assert_allclose(z0, ref.depth_m, rtol=0, atol=0)
    assert_allclose(c0, ref.speed_mps, rtol=0, atol=0)
    assert_allclose(jac, MODEL.speed_jacobian(), rtol=0, atol=0)
    assert MODEL.nodes(np.array(COEFF)) is MODEL.nodes(COEFF)  # memoized by value
    assert_allclose(MODEL.nodes(COEFF + 1.0)[2], MODEL.profile(COEFF + 1.0).speed_mps)


def test_robust_acoustic_factor_downweights_outliers():
    arrival = _arrival()
    values = _values(
        **{str(X(0)): SONAR + [60.0, 0.0, 0.0], str(L(0)): CONTACT, str(A(0)): [0.5, -0.3, 0.2]}
    )
    plain = acoustic_factor(0, 0, arrival, MODEL)
    robust = acoustic_factor(0, 0, arrival, MODEL, huber_k=1.345)
    assert robust.error(values) < 0.1 * plain.error(values)


def test_velocimeter_factor():
    factor = velocimeter_factor(2, 1510.0, 0.02, MODEL, epoch=0)
    values = _values(**{str(X(2)): [0.0, 0.0, 47.0], str(A(0)): [0.3, 0.1, -0.2]})
    c = MODEL.profile([0.3, 0.1, -0.2]).speed(47.0)
    assert_allclose(factor.unwhitenedError(values), [c - 1510.0], rtol=1e-12)
    _check_jacobians(factor, values, [X(2), A(0)], delta=1e-3)
    with pytest.raises(ValueError, match="needs an EOF model"):
        velocimeter_factor(0, 1500.0, 0.02, SspModel.fixed(SUMMER))


def test_ins_odometry_is_the_bias_corrected_displacement():
    sig = displacement_sigmas(1.5, sigma_velocity_mps=0.01, sample_interval_s=1.0, sigma_rw=0.01)
    factor = linear.ins_odometry(4, 1.5, [3.0, -1.0, 0.2], sig)
    x4, x5, b4 = np.array([10.0, 20.0, 50.0]), np.array([13.3, 18.8, 50.25]), np.array([0.1, -0.2])
    values = _values(**{str(X(4)): x4, str(X(5)): x5, str(B(4)): b4})
    resid = (x5 - x4 + np.r_[b4 * 1.5, 0.0]) - [3.0, -1.0, 0.2]
    assert_allclose(factor.error(values), 0.5 * np.sum((resid / sig) ** 2), rtol=1e-10)
    _check_jacobians(factor, values, [X(4), X(5), B(4)])


def test_linear_priors():
    values = _values(
        **{
            str(X(0)): [5.0, 6.0, 48.0],
            str(B(0)): [0.02, 0.0],
            str(B(1)): [0.0, 0.0],
            str(A(0)): [1.0, 0.0, 0.0],
            str(A(1)): [1.5, 0.0, 0.0],
        }
    )
    fix = linear.nav_fix(0, 1.0, 2.0, 4.0)
    assert_allclose(fix.error(values), 0.5 * (16 + 16) / 16.0)
    depth = linear.depth_measurement(0, 50.0, 0.1)
    assert_allclose(depth.error(values), 0.5 * 4.0 / 0.01)
    walk = linear.bias_random_walk(0, 4.0, 0.01)
    assert_allclose(walk.error(values), 0.5 * 0.02**2 / (0.01**2 * 4.0))
    prior = linear.eof_prior(0, [4.0, 1.0, 0.25])
    assert_allclose(prior.error(values), 0.5 * 1.0 / 4.0)
    rw = linear.eof_random_walk(0, [0.5, 0.5, 0.5])
    assert_allclose(rw.error(values), 0.5 * 0.25 / 0.25)
    _check_jacobians(fix, values, [X(0)])


def test_odometry_sigmas_grow_with_interval():
    s1 = displacement_sigmas(1.0, sigma_velocity_mps=0.01, sample_interval_s=1.0, sigma_rw=0.01)
    s4 = displacement_sigmas(4.0, sigma_velocity_mps=0.01, sample_interval_s=1.0, sigma_rw=0.01)
    assert np.all(s4 > s1)
    assert_allclose(s1[2], 0.01)


def test_acoustic_factor_stays_active_below_the_modelled_column():
    """An iterate that puts the contact below the EOF grid still gets a prediction
    (c(z) continued at its last value), so the optimizer can pull it back."""
    arrival = _arrival()
    deep = CONTACT + [0.0, 0.0, 60.0]  # 265 m: the basis ends at 250 m
    err, hs, hc, ha, ok = acoustic_error(arrival, MODEL, SONAR, deep, COEFF)
    assert ok
    assert ha.shape == (3, 3)
    factor = acoustic_factor(0, 0, arrival, MODEL)
    values = _values(**{str(X(0)): SONAR, str(L(0)): deep, str(A(0)): COEFF})
    _check_jacobians(factor, values, [X(0), L(0), A(0)], delta=1e-2)


def test_multipath_branch_is_chosen_by_time_and_elevation():
    """Two eigenrays can be close in elevation but apart in time: the joint (τ, θ)
    distance picks the one the sonar measured."""
    from graphslam.acoustics.measurement import predict_fls

    kw = dict(
        sonar_east_m=0.0,
        sonar_north_m=0.0,
        sonar_depth_m=60.0,
        heading_rad=0.0,
        contact_east_m=[0.0],
        contact_north_m=[1852.0],
        contact_depth_m=[207.6],
        bottom_depth_m=207.6,
    )
    rays = predict_fls(SUMMER, **kw)
    assert rays.n_eigenrays[0] == 3
    # Measured: the 5.58 deg arrival's time, with an elevation between 0 and 5.58 deg
    # that is nearer the 0.0056 deg ray.
    tau = 2 * 1.237263
    by_angle = predict_fls(SUMMER, **kw, elevation_hint_rad=[np.radians(2.5)])
    joint = predict_fls(
        SUMMER,
        **kw,
        elevation_hint_rad=[np.radians(2.5)],
        two_way_time_hint_s=[tau],
        hint_sigmas=(1e-5, 0.05),
    )
    assert_allclose(np.degrees(by_angle.elevation_rad[0]), 0.0056, atol=1e-3)
    assert_allclose(np.degrees(joint.elevation_rad[0]), 5.58, atol=1e-2)


def test_odometry_noise_grows_over_an_ins_gap():
    """Across a gap in the INS data the builder widens the odometry noise with the gap."""
    from dataclasses import replace

    from graphslam.backend.graph import GraphBuilder, SmootherConfig
    from graphslam.scenarios.config import load_scenario

    log = load_scenario("seed-4.1-nav-correction").simulate(seed=41).without_truth()
    t = log.ins.time_s
    gapped = replace(log, ins=log.ins.select(~((t > 8.5) & (t < 16.5))))
    cfg = SmootherConfig().with_options(seabed=False, associate=False)

    def odometry_sigma(lg, k):
        b = GraphBuilder(lg, cfg)
        values = gtsam.Values()
        for kk in range(k + 1):
            graph, new = b.ping(kk, values.atVector)
            values.insert(new)
        for i in range(graph.size()):
            f = graph.at(i)
            if isinstance(f, gtsam.LinearContainerFactor) and len(f.keys()) == 3:
                return 1.0 / np.abs(np.diag(f.linearize(values).jacobian()[0][:, 3:6])).max()
        raise AssertionError("no odometry factor")

    k = int(np.searchsorted(log.pings.time_s, 12.0))  # a ping inside the 9 s gap
    ratio = odometry_sigma(gapped, k) / odometry_sigma(log, k)
    # sqrt(gap / sample interval) = sqrt(9 / 1) = 3 on the white part.
    assert 2.0 < ratio < 3.5


def test_scalar_wrap_is_wrap_pi():
    """The acoustic model's scalar bearing wrap is units.wrap_pi exactly."""
    from graphslam.units import wrap_pi, wrap_pi_float

    angles = np.r_[np.random.default_rng(3).uniform(-20, 20, 2000), np.pi, -np.pi, 0.0, 3 * np.pi]
    assert_allclose([wrap_pi_float(float(a)) for a in angles], wrap_pi(angles), rtol=0, atol=0)
    assert wrap_pi_float(-np.pi) == np.pi  # (-π, π]


def _block_case():
    """Terms of every kind the block must reproduce, with values where they evaluate:
    EOF and fixed models, robust (one an outlier past the Huber corner), a full noise
    covariance, a shadow zone (inactive) and a contact below the modelled column (the
    term's own path)."""
    from graphslam.factors.acoustic import acoustic_term

    fixed = SspModel.fixed(SUMMER)
    shadow_ssp = SoundSpeedProfile(depth_m=[0.0, 30.0, 60.0], speed_mps=[1500.0, 1540.0, 1500.0])
    shadow = FlsArrival(
        two_way_time_s=5.0, elevation_rad=0.0, bearing_rad=0.0, sigma_time_s=1e-4,
        sigma_elevation_rad=1e-3, sigma_bearing_rad=1e-3, heading_rad=0.0,
    )  # fmt: skip
    cov = np.array([[1e-8, 1e-7, 0.0], [1e-7, 4e-6, 1e-6], [0.0, 1e-6, 9e-6]])
    terms = [
        acoustic_term(0, 0, _arrival(), MODEL, epoch=0),
        acoustic_term(0, 1, _arrival(contact=CONTACT + [300.0, 200.0, 0.0]), MODEL, huber_k=1.345),
        acoustic_term(1, 0, _arrival(sonar=SONAR + [40.0, 0, 0]), MODEL, huber_k=1.345),
        acoustic_term(1, 1, _arrival(), MODEL, extra_cov=cov, huber_k=2.0),
        acoustic_term(2, 2, _arrival(model=fixed, coeff=None), fixed, epoch=0),
        acoustic_term(3, 3, shadow, SspModel.fixed(shadow_ssp)),
        acoustic_term(4, 4, _arrival(model=fixed, coeff=None), fixed),
        # A bearing logged a turn away: the residual wraps.
        acoustic_term(
            0, 2, replace(_arrival(), bearing_rad=_arrival().bearing_rad + 2 * np.pi), MODEL
        ),
    ]
    values = _values(
        **{
            str(X(0)): SONAR,
            str(X(1)): SONAR + [2.0, -3.0, 1.0],
            str(X(2)): SONAR + [1.0, 1.0, 0.0],
            str(X(3)): [0.0, 0.0, 30.0],
            str(X(4)): SONAR,
            str(L(0)): CONTACT,
            str(L(1)): CONTACT + [300.0, 200.0, 0.0] + [5.0, -4.0, 2.0],
            str(L(2)): CONTACT + [-3.0, 2.0, -1.0],
            str(L(3)): [0.0, 4000.0, 30.5],
            str(L(4)): CONTACT + [0.0, 0.0, 60.0],  # below SUMMER's last node (250 m)
            str(A(0)): COEFF,
        }
    )
    return terms, values


def test_acoustic_block_is_its_factors_evaluated_together():
    """Error and linearization of the block equal those of the terms' GTSAM factors,
    whitening, Huber reweighting, inactive and fallback rows included."""
    from graphslam.factors.acoustic import AcousticBlock

    terms, values = _block_case()
    graph = gtsam.NonlinearFactorGraph()
    for term in terms:
        graph.add(term.factor())
    block = AcousticBlock(terms)
    assert len(block) == len(terms)
    # The outlier is past the Huber corner: the kernel matters in the comparison.
    white = terms[2].sqrt_information @ terms[2].factor().unwhitenedError(values)
    assert np.linalg.norm(white) > 1.345
    assert_allclose(block.error(values), graph.error(values), rtol=1e-12)
    ordering = gtsam.Ordering()
    for key in values.keys():
        ordering.push_back(key)

    def dense(linear):
        # Every variable in both (the inactive term adds no rows).
        for key in values.keys():
            dim = values.atVector(key).size
            linear.push_back(gtsam.JacobianFactor(key, np.eye(dim), np.zeros(dim), unit[dim]))
        return linear.jacobian(ordering)

    unit = {d: gtsam.noiseModel.Unit.Create(d) for d in (3,)}
    a_ref, b_ref = dense(graph.linearize(values))
    a_blk, b_blk = dense(block.linearize(values))
    assert_allclose(a_blk.T @ a_blk, a_ref.T @ a_ref, rtol=1e-10, atol=1e-12)
    assert_allclose(a_blk.T @ b_blk, a_ref.T @ b_ref, rtol=1e-10, atol=1e-12)
    assert_allclose(b_blk @ b_blk, b_ref @ b_ref, rtol=1e-10)
    # The same point again is the stored evaluation; the store primes each term.
    assert block.evaluate(values) is block.evaluate(values)


def test_acoustic_block_primes_the_terms_with_its_evaluation():
    from graphslam.factors.acoustic import AcousticBlock, acoustic_term

    stats = FactorStats()
    terms = [acoustic_term(0, j, _arrival(), MODEL, stats=stats) for j in range(3)]
    values = _values(
        **{str(X(0)): SONAR, str(A(0)): COEFF}
        | {str(L(j)): CONTACT + [10.0 * j, 0.0, 0.0] for j in range(3)}
    )
    block = AcousticBlock(terms)
    block.store(values)
    assert stats.evaluations == 3  # one bulk pass; the terms then compute nothing
    for j, term in enumerate(terms):
        got = term.evaluation(values.atVector(X(0)), values.atVector(L(j)), COEFF)
        ref = acoustic_error(term.evaluation.arrival, MODEL, SONAR, values.atVector(L(j)), COEFF)
        for a, b in zip(got, ref, strict=True):
            assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert stats.evaluations == 3


def test_acoustic_block_raises_what_its_factor_raises():
    from graphslam.factors.acoustic import AcousticBlock, acoustic_term

    term = acoustic_term(0, 0, _arrival(), MODEL)
    values = _values(**{str(X(0)): SONAR, str(L(0)): SONAR, str(A(0)): COEFF})  # zero range
    graph = gtsam.NonlinearFactorGraph()
    graph.add(term.factor())
    with pytest.raises(ValueError, match="range_m") as ref:
        graph.error(values)
    with pytest.raises(ValueError, match="range_m") as got:
        AcousticBlock([term]).error(values)
    assert str(got.value) == str(ref.value)


class _KernelCalls:
    """Counts the Python-side calls of the full search and of the tracked kernel, and how
    many tracked calls continued their branch (count -1) rather than searching afresh."""

    def __init__(self, monkeypatch):
        from graphslam.acoustics import _fastray

        self.full = self.continued = self.lost = 0
        full, tracked = _fastray._fls_kernel, _fastray._fls_tracked

        def count_full(*args):
            self.full += 1
            return full(*args)

        def count_tracked(*args):
            out = tracked(*args)
            if out[0] == -1:
                self.continued += 1
            else:
                self.lost += 1
            return out

        monkeypatch.setattr(_fastray, "_fls_kernel", count_full)
        monkeypatch.setattr(_fastray, "_fls_tracked", count_tracked)


def _moving(arrival):
    """The arrival seen by a sonar that moved 3 m during the echo (two legs)."""
    return replace(arrival, transmit_offset_m=(0.4, -0.2, 0.1), receive_offset_m=(2.9, 1.1, 0.4))


def _assert_same(got, ref, atol=1e-9):
    assert got[4] == ref[4]
    for a, b in zip(got[:4], ref[:4], strict=True):
        assert_allclose(a, b, rtol=0, atol=atol)


@pytest.mark.parametrize("moving", [False, True], ids=["static", "moving"])
def test_tracked_evaluation_is_the_full_search_after_small_moves(monkeypatch, moving):
    """Continuing the last eigenray gives the full search's error and Jacobians (to 1e-9)
    along a solver-like sequence of small moves of sonar, contact and coefficients; after
    the first evaluation no full search runs (both legs of a moving sonar continued)."""
    from graphslam.factors.acoustic import AcousticEvaluation

    start = CONTACT + [300.0, 200.0, 0.0]  # its eigenray well inside a smooth stretch of R(θ)
    arrival = _arrival(contact=start)
    arrival = _moving(arrival) if moving else arrival
    assert arrival.moving == moving
    calls = _KernelCalls(monkeypatch)
    tracked = AcousticEvaluation(arrival, MODEL)
    rng = np.random.default_rng(3)
    sonar, contact, coeff = SONAR.copy(), start, COEFF.copy()
    for step in range(12):
        full = calls.full
        got = tracked(sonar, contact, coeff)
        # The first: the return leg's full search (the outbound leg continues it); then none.
        assert calls.full - full == (step == 0)
        ref = acoustic_error(arrival, MODEL, sonar, contact, coeff)
        assert ref[4]
        _assert_same(got, ref)
        sonar = sonar + rng.normal(0.0, 1.0, 3)
        contact = contact + rng.normal(0.0, 2.0, 3)
        coeff = coeff + rng.normal(0.0, 0.2, 3)
    assert calls.continued == 11 + 12 * moving
    assert calls.lost == 0
    # The full search at every point, as before: the reference, bit for bit.
    full = AcousticEvaluation(arrival, MODEL, track_branches=False)
    for a, b in zip(full(sonar, contact, coeff), acoustic_error(arrival, MODEL, sonar, contact,
                                                                coeff), strict=True):  # fmt: skip
        assert np.array_equal(a, b)


@pytest.mark.parametrize("moving", [False, True], ids=["static", "moving"])
def test_tracked_evaluation_falls_back_to_the_full_search(monkeypatch, moving):
    """A ray is lost where its branch no longer reaches the contact from the last launch
    angle: here the eigenray of the fixture grazes a node, and small moves take its root
    across that breakpoint of R(θ), out of the interval Newton keeps to; or a branch that
    cannot reach the contact at all. Each time the full search's eigenray, which the next
    evaluation continues; an evaluation without an eigenray leaves nothing to continue."""
    from graphslam.factors.acoustic import AcousticEvaluation

    arrival = _moving(_arrival()) if moving else _arrival()
    calls = _KernelCalls(monkeypatch)
    evaluation = AcousticEvaluation(arrival, MODEL)
    rng = np.random.default_rng(3)
    sonar, contact, coeff = SONAR.copy(), CONTACT.copy(), COEFF.copy()
    for _ in range(12):
        got = evaluation(sonar, contact, coeff)
        _assert_same(got, acoustic_error(arrival, MODEL, sonar, contact, coeff))
        sonar = sonar + rng.normal(0.0, 1.0, 3)
        contact = contact + rng.normal(0.0, 2.0, 3)
        coeff = coeff + rng.normal(0.0, 0.2, 3)
    assert calls.lost >= 3
    assert calls.continued >= 3
    # An up-going ray without a turn never reaches a contact below the sonar.
    lost = calls.lost
    ref = acoustic_error(arrival, MODEL, SONAR, CONTACT, COEFF)
    evaluation.prime(SONAR + 50.0, CONTACT, COEFF, ref, track=(1, 0, 0.3))
    _assert_same(evaluation(SONAR, CONTACT, COEFF), ref)
    assert calls.lost == lost + 1

    # Into a shadow zone and out again: inactive, then the full search afresh.
    shadow_ssp = SoundSpeedProfile(depth_m=[0.0, 30.0, 60.0], speed_mps=[1500.0, 1540.0, 1500.0])
    shadow = FlsArrival(
        two_way_time_s=5.0, elevation_rad=0.0, bearing_rad=0.0, sigma_time_s=1e-4,
        sigma_elevation_rad=1e-3, sigma_bearing_rad=1e-3, heading_rad=0.0,
    )  # fmt: skip
    model = SspModel.fixed(shadow_ssp)
    evaluation = AcousticEvaluation(shadow, model)
    seen, hidden = np.array([0.0, 200.0, 50.0]), np.array([0.0, 4000.0, 30.5])
    sonar = np.array([0.0, 0.0, 30.0])
    refs = {id(c): acoustic_error(shadow, model, sonar, c) for c in (seen, hidden)}
    assert refs[id(seen)][4]
    assert not refs[id(hidden)][4]
    for contact, full_searches in ((seen, 1), (hidden, 0), (seen, 1)):
        before = calls.full
        _assert_same(evaluation(sonar, contact), refs[id(contact)])
        assert calls.full - before == full_searches


def test_acoustic_block_store_leaves_its_eigenrays_to_continue(monkeypatch):
    """After the block's store each term's evaluation continues the block's eigenray (no
    full search at the next, nearby point), with the full search's result."""
    from graphslam.factors.acoustic import AcousticBlock, acoustic_term

    terms = [acoustic_term(0, j, _moving(_arrival()), MODEL) for j in range(2)]
    values = _values(
        **{str(X(0)): SONAR, str(A(0)): COEFF}
        | {str(L(j)): CONTACT + [10.0 * j, 0.0, 0.0] for j in range(2)}
    )
    AcousticBlock(terms).store(values)
    calls = _KernelCalls(monkeypatch)
    for j, term in enumerate(terms):
        contact = values.atVector(L(j)) + [2.0, -1.0, 0.5]
        got = term.evaluation(SONAR, contact, COEFF)
        _assert_same(got, acoustic_error(term.evaluation.arrival, MODEL, SONAR, contact, COEFF))
    assert (calls.continued, calls.lost) == (4, 0)
    assert calls.full == 4  # the references' own
