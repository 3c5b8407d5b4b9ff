"""The seabed factor: inverted bottom returns on a plane, its Jacobians and its noise."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from test_factors import MODEL, SUMMER, _check_jacobians, _values

from graphslam.acoustics import SoundSpeedProfile
from graphslam.acoustics.measurement import predict_fls
from graphslam.acoustics.model import SspModel
from graphslam.acoustics.raytrace import invert
from graphslam.factors import linear
from graphslam.factors.acoustic import FactorStats
from graphslam.factors.keys import A, S, X
from graphslam.factors.seabed import (
    FanReturns,
    _huber_rows,
    _invert,
    fit_plane,
    seabed_error,
    seabed_factor,
    seabed_points,
    seabed_sigmas,
)

HEADING = np.radians(275.0)
SONAR = np.array([100.0, -600.0, 47.3])  # between nodes: the depth derivative is one-sided at one
PLANE = np.array([222.0, 0.012, -0.004])  # depth at the origin, slopes east and north
ORIGIN = (-500.0, -600.0)
COEFF = np.array([0.5, -0.3, 0.2])


def _fan(ssp, plane=PLANE, sonar=SONAR, ranges=(250.0, 500.0, 800.0, 1100.0), n_bearings=5):
    """Returns measured from points on the plane through ``ssp``: the direct eigenray."""
    bearings = np.linspace(-0.6, 0.6, n_bearings)
    tau, theta, phi = [], [], []
    for r in ranges:
        for b in bearings:
            az = HEADING + b
            e, n = sonar[0] + r * np.sin(az), sonar[1] + r * np.cos(az)
            d = plane[0] + plane[1] * (e - ORIGIN[0]) + plane[2] * (n - ORIGIN[1])
            pred = predict_fls(
                ssp,
                sonar_east_m=sonar[0],
                sonar_north_m=sonar[1],
                sonar_depth_m=sonar[2],
                heading_rad=HEADING,
                contact_east_m=[e],
                contact_north_m=[n],
                contact_depth_m=[d],
                elevation_hint_rad=[-np.arctan2(d - sonar[2], r)],
                two_way_time_hint_s=[2 * np.hypot(r, d - sonar[2]) / 1500.0],
                hint_sigmas=(1.0, 0.05),
            )
            tau.append(pred.two_way_time_s[0])
            theta.append(pred.elevation_rad[0])
            phi.append(pred.bearing_rad[0])
    return FanReturns(
        two_way_time_s=tau,
        elevation_rad=theta,
        bearing_rad=phi,
        heading_rad=HEADING,
        sigma_time_s=2e-4,
        sigma_elevation_rad=5e-3,
        sigma_bearing_rad=5e-3,
        origin_m=ORIGIN,
    )


def test_isovelocity_inversion_is_straight_line_geometry():
    c = 1500.0
    ssp = SoundSpeedProfile(depth_m=[0.0, 400.0], speed_mps=[c, c])
    ret = _fan(ssp)
    model = SspModel.fixed(ssp)
    east, north, depth, ok = seabed_points(ret, model, SONAR)
    assert ok.all()
    slant = c * ret.two_way_time_s / 2
    r = slant * np.cos(ret.elevation_rad)
    az = HEADING + ret.bearing_rad
    assert_allclose(east, SONAR[0] + r * np.sin(az), atol=1e-6)
    assert_allclose(north, SONAR[1] + r * np.cos(az), atol=1e-6)
    assert_allclose(depth, SONAR[2] - slant * np.sin(ret.elevation_rad), atol=1e-6)
    # Made from the plane: every residual vanishes.
    err, *_, ok = seabed_error(ret, model, SONAR, PLANE)
    assert ok.all()
    assert_allclose(err, 0.0, atol=1e-6)


def test_the_true_profile_puts_the_returns_on_the_plane_and_a_wrong_one_bends_them():
    truth = MODEL.profile(COEFF)
    ret = _fan(truth, ranges=(250.0, 500.0, 800.0, 1100.0, 1500.0))
    err_true, *_, ok = seabed_error(ret, MODEL, SONAR, PLANE, COEFF)
    assert ok.all()
    assert_allclose(err_true, 0.0, atol=1e-5)
    # A gradient 0.05 s⁻¹ off below the thermocline curves the rays: the inverted seabed
    # is no plane (about 2.4 m RMS about its best plane). A uniform offset below it
    # would barely show: what the bottom sees is the curvature of the rays.
    z = truth.depth_m
    for g in (0.05, -0.05):
        wrong = SspModel.fixed(truth.replace_speeds(truth.speed_mps + g * np.maximum(z - 35, 0)))
        east, north, depth, ok = seabed_points(ret, wrong, SONAR)
        assert ok.all()
        plane = fit_plane(east, north, depth, ORIGIN)
        res = depth - (plane[0] + plane[1] * (east - ORIGIN[0]) + plane[2] * (north - ORIGIN[1]))
        assert np.sqrt(np.mean(res**2)) > 1.5


def test_seabed_factor_jacobians_against_numerical_derivatives():
    truth = MODEL.profile(COEFF)
    ret = _fan(truth)
    guess_plane = PLANE + np.array([3.0, 0.002, -0.001])
    sig = seabed_sigmas(ret, MODEL, SONAR, guess_plane, COEFF, roughness_m=2.0)
    stats = FactorStats()
    factor = seabed_factor(4, 2, ret, MODEL, sig, epoch=1, huber_k=None, stats=stats)
    values = _values(
        **{
            str(X(4)): SONAR + [2.0, -1.0, 0.4],
            str(S(2)): guess_plane,
            str(A(1)): COEFF + [0.3, 0.2, -0.1],
        }
    )
    _check_jacobians(factor, values, [X(4), S(2), A(1)], delta=1e-4, rtol=1e-4, atol=1e-6)
    assert stats.evaluations > 0
    assert factor.dim() == len(ret)


def test_seabed_factor_reuses_only_an_evaluation_at_the_same_point():
    """As the acoustic factor: the same point again costs no inversion; a move of the
    sonar, the plane or the coefficients is evaluated afresh."""
    ret = _fan(MODEL.profile(COEFF))
    sig = seabed_sigmas(ret, MODEL, SONAR, PLANE, COEFF, roughness_m=2.0)
    stats = FactorStats()
    factor = seabed_factor(0, 0, ret, MODEL, sig, huber_k=None, stats=stats)

    def at(sonar=SONAR, plane=PLANE, coeff=COEFF):
        return _values(**{str(X(0)): sonar, str(S(0)): plane, str(A(0)): coeff})

    first = factor.unwhitenedError(at())
    factor.linearize(at())
    assert stats.evaluations == 1
    moves = [at(sonar=SONAR + [0, 0, 0.5]), at(plane=PLANE + [1.0, 0, 0]), at(coeff=COEFF + 0.2)]
    for n, values in enumerate(moves, start=2):
        assert not np.allclose(factor.unwhitenedError(values), first)
        assert stats.evaluations == n
    fresh = seabed_factor(0, 0, ret, MODEL, sig, huber_k=None)
    assert_allclose(factor.unwhitenedError(at()), fresh.unwhitenedError(at()), rtol=0, atol=0)


def test_seabed_factor_jacobians_with_the_huber_kernel():
    truth = MODEL.profile(COEFF)
    ret = _fan(truth)
    sig = np.full(len(ret), 0.2)  # tight: several rows beyond the Huber threshold
    factor = seabed_factor(0, 0, ret, MODEL, sig, huber_k=1.0)
    values = _values(
        **{str(X(0)): SONAR, str(S(0)): PLANE + [1.5, 0.0, 0.0], str(A(0)): COEFF + 0.4}
    )
    u = -factor.linearize(values).jacobian()[1]
    assert np.any(np.abs(u) > 1.0)
    # Small steps: a slope step of 1e-4 moves a 1-km return by 0.5 σ here.
    _check_jacobians(factor, values, [X(0), S(0), A(0)], delta=1e-6, rtol=1e-4, atol=1e-5)


def test_huber_rows_match_the_huber_cost():
    u = np.linspace(-6, 6, 241)
    r, scale = _huber_rows(u, 1.5)
    k = 1.5
    rho = np.where(np.abs(u) <= k, 0.5 * u**2, k * np.abs(u) - 0.5 * k * k)
    assert_allclose(0.5 * r**2, rho, atol=1e-12)
    # Derivative of the square-root residual, d r/d u = scale.
    h = 1e-6
    rp, _ = _huber_rows(u + h, k)
    rm, _ = _huber_rows(u - h, k)
    away = np.abs(np.abs(u) - k) > 1e-3
    assert_allclose(((rp - rm) / (2 * h))[away], scale[away], rtol=1e-6)


def test_sigmas_carry_the_sonar_noise_through_the_inversion():
    """σ² - roughness² equals the finite-difference propagation of σ_τ, σ_θ through invert."""
    truth = MODEL.profile(COEFF)
    ret = _fan(truth)
    flat = np.array([PLANE[0], 0.0, 0.0])  # no slope: the residual's noise is the depth's
    sig = seabed_sigmas(ret, MODEL, SONAR, flat, COEFF, roughness_m=1.0)
    deep = truth.extended_to(11000.0)
    h_t, h_e = 1e-6, 1e-6
    _, z_tp = invert(
        deep,
        source_depth_m=SONAR[2],
        two_way_time_s=ret.two_way_time_s + h_t,
        elevation_rad=ret.elevation_rad,
    )
    _, z_tm = invert(
        deep,
        source_depth_m=SONAR[2],
        two_way_time_s=ret.two_way_time_s - h_t,
        elevation_rad=ret.elevation_rad,
    )
    _, z_ep = invert(
        deep,
        source_depth_m=SONAR[2],
        two_way_time_s=ret.two_way_time_s,
        elevation_rad=ret.elevation_rad + h_e,
    )
    _, z_em = invert(
        deep,
        source_depth_m=SONAR[2],
        two_way_time_s=ret.two_way_time_s,
        elevation_rad=ret.elevation_rad - h_e,
    )
    dz_dt = (z_tp - z_tm) / (2 * h_t)
    dz_de = (z_ep - z_em) / (2 * h_e)
    expected = np.sqrt(
        1.0 + (dz_dt * ret.sigma_time_s) ** 2 + (dz_de * ret.sigma_elevation_rad) ** 2
    )
    assert_allclose(sig, expected, rtol=1e-4)
    # Far returns are noisier than near ones (σ_z ≈ R σ_θ).
    assert sig[-1] > sig[0]


def test_fit_plane_survives_outliers():
    rng = np.random.default_rng(3)
    e = rng.uniform(-1000, 1000, 200)
    n = rng.uniform(-1000, 1000, 200)
    z = 200.0 + 0.01 * e - 0.02 * n + rng.normal(0, 0.5, 200)
    z[:15] += rng.uniform(30, 80, 15)
    coef = fit_plane(e, n, z, (0.0, 0.0))
    assert abs(coef[0] - 200.0) < 0.3
    assert_allclose(coef[1:], [0.01, -0.02], atol=5e-4)
    assert fit_plane([0.0, 1.0], [0.0, 1.0], [1.0, 2.0], (0.0, 0.0)) is None


def test_prior_and_bad_inputs():
    prior = linear.seabed_prior(3, PLANE, depth_sigma_m=50.0, slope_sigma=0.1)
    assert prior.keys() == [S(3)]
    with pytest.raises(ValueError, match="no return with a finite sigma"):
        seabed_factor(0, 0, _fan(SUMMER, ranges=(300.0,), n_bearings=2), MODEL, [np.nan, np.nan])
    with pytest.raises(ValueError, match="bearing_rad"):
        FanReturns(
            two_way_time_s=[0.5, 0.6],
            elevation_rad=[-0.3, -0.2],
            bearing_rad=[0.0],
            heading_rad=0.0,
            sigma_time_s=1e-4,
            sigma_elevation_rad=1e-3,
            sigma_bearing_rad=1e-3,
            origin_m=(0.0, 0.0),
        )


def test_a_return_launched_from_its_offset_is_the_return_of_a_sonar_there():
    """A return with ``sonar_offset_m`` o (the receive position of pings.level_fan) inverts
    as the same return of a sonar at X(k) + o; each return's own offset moves only its
    point, so a ping whose returns share the offset equals the moved sonar exactly."""
    truth = MODEL.profile(COEFF)
    ret = _fan(truth)
    m = len(ret)
    offset = np.array([-3.4, 1.2, 0.25])
    moved = dataclasses.replace(ret, sonar_offset_m=np.tile(offset, (m, 1)))
    east, north, depth, ok = seabed_points(moved, MODEL, SONAR, COEFF)
    e0, n0, z0, ok0 = seabed_points(ret, MODEL, SONAR + offset, COEFF)
    assert ok.all()
    assert ok0.all()
    assert_allclose(np.c_[east, north, depth], np.c_[e0, n0, z0], atol=1e-9)
    # The same residuals and Jacobians as the moved sonar's.
    got = seabed_error(moved, MODEL, SONAR, PLANE, COEFF)
    want = seabed_error(ret, MODEL, SONAR + offset, PLANE, COEFF)
    for g, w in zip(got, want, strict=True):
        assert_allclose(g, w, atol=1e-9)
    # Offsets differing by centimetres between returns: each point moves with its own.
    rng = np.random.default_rng(5)
    jitter = np.tile(offset, (m, 1)) + rng.normal(0.0, 0.02, (m, 3))
    east, north, depth, ok = seabed_points(
        dataclasses.replace(ret, sonar_offset_m=jitter), MODEL, SONAR, COEFF
    )
    # Every ray starts from the ping's mean source depth; a return's own horizontal and
    # vertical offsets from it move its point (first order: what millimetres of source
    # depth do to a ray itself stays under 1 cm to 1.1 km).
    source = SONAR + np.r_[offset[:2], jitter[:, 2].mean()]
    e_m, n_m, z_m, _ = seabed_points(ret, MODEL, source, COEFF)
    assert_allclose(east, e_m + jitter[:, 0] - offset[0], atol=1e-9)
    assert_allclose(north, n_m + jitter[:, 1] - offset[1], atol=1e-9)
    assert_allclose(depth, z_m + jitter[:, 2] - jitter[:, 2].mean(), atol=1e-9)
    assert_allclose(np.c_[e_m, n_m, z_m - (source[2] - SONAR[2] - offset[2])], np.c_[e0, n0, z0],
                    atol=1e-2)  # fmt: skip
    with pytest.raises(ValueError, match="sonar_offset_m"):
        dataclasses.replace(ret, sonar_offset_m=np.zeros((m, 2)))


def test_seabed_factor_jacobians_with_sonar_offsets():
    truth = MODEL.profile(COEFF)
    ret = _fan(truth)
    rng = np.random.default_rng(2)
    ret = dataclasses.replace(ret, sonar_offset_m=rng.normal(0.0, [3.0, 3.0, 0.05], (len(ret), 3)))
    sig = seabed_sigmas(ret, MODEL, SONAR, PLANE, COEFF, roughness_m=2.0)
    factor = seabed_factor(1, 0, ret, MODEL, sig, epoch=0, huber_k=None)
    values = _values(
        **{str(X(1)): SONAR + [1.0, 2.0, -0.3], str(S(0)): PLANE, str(A(0)): COEFF - 0.2}
    )
    _check_jacobians(factor, values, [X(1), S(0), A(0)], delta=1e-4, rtol=1e-4, atol=1e-6)


def test_residual_free_of_the_error_in_variables_bias():
    """5,000 noisy returns (200 fans to 1.5 km) at the truth: the gradient of the fit in the
    EOF coefficients, Σ H_aᵀ e / σ², is as large as the noise explains (its Mahalanobis size
    a χ² with 3 dof: 1.4-5.9 over four noise seeds). The depth difference of the points
    inverted from the noisy measurements, whose Jacobians move with the same noise, adds
    up a bias instead (240-340 here): the pull that made the smoother's profile follow
    the noise of thousands of returns."""
    truth = MODEL.profile(COEFF)
    ret = _fan(truth, ranges=(300.0, 600.0, 900.0, 1200.0, 1500.0))
    _, scale = seabed_sigmas(ret, MODEL, SONAR, PLANE, COEFF, roughness_m=0.0, with_scale=True)
    w = 1.0 / scale
    rng = np.random.default_rng(7)
    g = {"distance": np.zeros(3), "inverted": np.zeros(3)}
    h = {"distance": np.zeros((3, 3)), "inverted": np.zeros((3, 3))}
    for _ in range(200):
        noisy = dataclasses.replace(
            ret,
            two_way_time_s=ret.two_way_time_s + rng.normal(0.0, ret.sigma_time_s, len(ret)),
            elevation_rad=ret.elevation_rad + rng.normal(0.0, ret.sigma_elevation_rad, len(ret)),
        )
        err, _, _, h_a, ok = seabed_error(noisy, MODEL, SONAR, PLANE, COEFF, scale_m=scale)
        # The inverted point's depth difference and its Jacobian (implicit function).
        inv = _invert(noisy, MODEL, SONAR, COEFF)
        de, dn = inv.east - ORIGIN[0], inv.north - ORIGIN[1]
        plane_depth = PLANE[0] + PLANE[1] * de + PLANE[2] * dn
        along = PLANE[1] * inv.sin_az + PLANE[2] * inv.cos_az
        d_rz = inv.d_rz_d_speed
        j_inv = (d_rz[:, 1, :] - along[:, None] * d_rz[:, 0, :]) @ MODEL.speed_jacobian()
        for name, e, j, good in (
            ("distance", err, h_a, ok),
            ("inverted", inv.depth - plane_depth, j_inv, inv.ok),
        ):
            jw = j[good] * w[good, None]
            g[name] += jw.T @ (e[good] * w[good])
            h[name] += jw.T @ jw
    size = {name: g[name] @ np.linalg.solve(h[name], g[name]) for name in g}
    assert size["distance"] < 12.8  # χ²₃ at 99.5 %
    assert size["inverted"] > 10.0 * 12.8


def test_the_compiled_evaluation_is_the_step_by_step_one_bit_for_bit():
    """seabed_error (the inversion from node arrays, each return's Gauss–Newton in one
    compiled call) gives the residuals, Jacobians and active rows of the step-by-step numpy
    evaluation it replaced (factors/_seabed_reference.py), bit for bit: noisy returns with
    their own offsets, at the truth and at moved points, with the EOF model and a fixed
    profile, with returns that cannot be inverted and rays that miss a steep plane."""
    from graphslam.factors._seabed_reference import seabed_error_reference

    truth = MODEL.profile(COEFF)
    rng = np.random.default_rng(11)
    ret = _fan(truth)
    m = len(ret)
    tau = ret.two_way_time_s + rng.normal(0.0, 2e-4, m)
    tau[3] = 50.0  # leaves the column: not invertible
    ret = dataclasses.replace(
        ret,
        two_way_time_s=tau,
        elevation_rad=ret.elevation_rad + rng.normal(0.0, 5e-3, m),
        sonar_offset_m=rng.normal(0.0, [2.0, 2.0, 0.05], (m, 3)),
    )
    fixed = SspModel.fixed(truth)
    points = [
        (MODEL, SONAR, PLANE, COEFF),
        (MODEL, SONAR + [4.0, -3.0, 0.8], PLANE + [3.0, 0.004, -0.002], COEFF - 0.3),
        (MODEL, SONAR, PLANE + [-150.0, 0.3, 0.1], COEFF),  # shallow and steep: rays miss
        (fixed, SONAR + [1.0, 1.0, -0.5], PLANE, None),
    ]
    inactive = []
    for model, sonar, plane, coeff in points:
        for scale in (None, np.full(m, 0.7)):
            got = seabed_error(ret, model, sonar, plane, coeff, scale_m=scale)
            want = seabed_error_reference(ret, model, sonar, plane, coeff, scale_m=scale)
            assert got[4].any()
            inactive.append(int((~got[4]).sum()))
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w)
    assert min(inactive) >= 1  # the return that cannot be inverted
    assert max(inactive) > 3  # and, on the steep plane, rays that miss it
