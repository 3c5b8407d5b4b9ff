"""EOF basis: span recovery, exact reconstruction of few casts, prior variance, errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics.eof import EOFBasis, build_eof_basis
from graphslam.acoustics.ssp import SoundSpeedProfile

DEPTH_M = np.linspace(0.0, 200.0, 41)


def _mean_speed(depth_m: np.ndarray) -> np.ndarray:
    """A summer-like profile, m/s: warm mixed layer over a thermocline."""
    return 1500.0 + 40.0 * np.exp(-depth_m / 50.0)


def _orthogonal_shapes(depth_m: np.ndarray) -> np.ndarray:
    """Two smooth shapes made exactly orthonormal on the grid nodes, shape (2, m)."""
    raw = np.vstack([np.exp(-(((depth_m - 40.0) / 30.0) ** 2)), np.sin(np.pi * depth_m / 200.0)])
    q, _ = np.linalg.qr(raw.T)
    return q.T


def _synthetic_casts(seed: int, n: int, scale_mps=(4.0, 1.5)) -> list[SoundSpeedProfile]:
    rng = np.random.default_rng(seed)
    shapes = _orthogonal_shapes(DEPTH_M)
    coefficients = rng.normal(size=(n, 2)) * np.asarray(scale_mps)
    speeds = _mean_speed(DEPTH_M) + coefficients @ shapes
    return [
        SoundSpeedProfile(depth_m=DEPTH_M, speed_mps=c, source=f"synthetic {i}")
        for i, c in enumerate(speeds)
    ]


def _random_casts(seed: int, n: int) -> list[SoundSpeedProfile]:
    """Casts with independent random anomalies at every node (full rank)."""
    rng = np.random.default_rng(seed)
    speeds = _mean_speed(DEPTH_M) + rng.normal(scale=3.0, size=(n, DEPTH_M.size))
    return [
        SoundSpeedProfile(depth_m=DEPTH_M, speed_mps=c, source=f"cast {i}")
        for i, c in enumerate(speeds)
    ]


@pytest.mark.parametrize(("seed", "n"), [(1, 6), (2, 12), (3, 40)], ids=["n6", "n12", "n40"])
def test_recovers_span_of_two_shapes(seed, n):
    casts = _synthetic_casts(seed, n)
    basis = build_eof_basis(casts, variance_threshold=0.999)

    assert basis.n_modes == 2
    assert_allclose(basis.modes @ basis.modes.T, np.eye(2), rtol=0.0, atol=1e-12)
    assert_allclose(np.sum(basis.explained_variance_ratio), 1.0, rtol=0.0, atol=1e-12)
    # The kept modes span the generating shapes: projecting the shapes onto
    # the modes loses nothing.
    shapes = _orthogonal_shapes(DEPTH_M)
    assert_allclose(shapes @ basis.modes.T @ basis.modes, shapes, rtol=0.0, atol=1e-12)
    for cast in casts:
        reconstructed = basis.speed(basis.project(cast))
        assert_allclose(reconstructed, cast.speed_mps, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("seed", [4, 5, 6], ids=["seed4", "seed5", "seed6"])
def test_four_casts_mean_plus_three_eofs_reconstruct_exactly(seed):
    casts = _random_casts(seed, 4)
    basis = build_eof_basis(casts, variance_threshold=1.0)

    assert basis.n_modes == 3
    assert_allclose(np.sum(basis.explained_variance_ratio), 1.0, rtol=0.0, atol=1e-12)
    coefficients = np.vstack([basis.project(cast) for cast in casts])
    speeds = np.vstack([cast.speed_mps for cast in casts])
    assert_allclose(basis.speed(coefficients), speeds, rtol=0.0, atol=1e-9)
    # The historical prior is the spread of the casts' own coefficients.
    assert_allclose(coefficients.mean(axis=0), 0.0, rtol=0.0, atol=1e-9)
    assert_allclose(basis.prior_variance, coefficients.var(axis=0, ddof=1), rtol=1e-9)


def test_four_casts_cap_modes_at_three():
    casts = _random_casts(7, 4)
    basis = build_eof_basis(casts, variance_threshold=1.0)
    assert basis.n_modes == 3
    with pytest.raises(ValueError, match=r"n_modes = 4"):
        build_eof_basis(casts, n_modes=4)


@pytest.mark.parametrize(
    ("threshold", "expected_modes"),
    [(0.5, 1), (0.999, 2), (1.0, 2)],
    ids=["half", "999", "one"],
)
def test_threshold_picks_smallest_k(threshold, expected_modes):
    # Scales 4 and 1.5 m/s: the first mode carries ~88 % of the variance.
    casts = _synthetic_casts(8, 30)
    basis = build_eof_basis(casts, variance_threshold=threshold)
    cumulative = np.cumsum(build_eof_basis(casts, n_modes=5).explained_variance_ratio)
    assert basis.n_modes == expected_modes
    assert cumulative[expected_modes - 1] >= threshold - 1e-12
    if expected_modes > 1:
        assert cumulative[expected_modes - 2] < threshold


@pytest.mark.parametrize("n_modes", [1, 2, 3], ids=["k1", "k2", "k3"])
def test_project_inverts_profile(n_modes):
    casts = _random_casts(9, 10)
    basis = build_eof_basis(casts, n_modes=n_modes)
    rng = np.random.default_rng(10)
    a = rng.normal(scale=np.sqrt(basis.prior_variance))
    assert_allclose(basis.project(basis.profile(a)), a, rtol=0.0, atol=1e-9)
    assert_allclose(basis.speed_jacobian(), basis.modes.T, rtol=0.0, atol=0.0)


def test_speed_is_linear_with_jacobian():
    basis = build_eof_basis(_random_casts(11, 8), n_modes=3)
    rng = np.random.default_rng(12)
    a = rng.normal(size=3)
    da = rng.normal(size=3)
    assert_allclose(
        basis.speed(a + da) - basis.speed(a), basis.speed_jacobian() @ da, rtol=0.0, atol=1e-9
    )
    batch = rng.normal(size=(5, 3))
    assert_allclose(basis.speed(batch), np.vstack([basis.speed(b) for b in batch]), atol=1e-12)


def test_project_resamples_finer_profile():
    # A cast with more nodes than the grid: projection uses its values at the grid nodes.
    casts = _synthetic_casts(13, 6)
    basis = build_eof_basis(casts, depth_m=DEPTH_M[::2])
    fine = casts[0].with_nodes(np.linspace(0.0, 200.0, 401))
    assert_allclose(basis.project(fine), basis.project(casts[0]), rtol=0.0, atol=1e-9)


def test_default_grid_is_union_of_nodes_in_common_range():
    a = SoundSpeedProfile(depth_m=[0.0, 10.0, 50.0, 120.0], speed_mps=[1540, 1530, 1510, 1500])
    b = SoundSpeedProfile(depth_m=[5.0, 30.0, 100.0], speed_mps=[1538, 1520, 1502])
    c = SoundSpeedProfile(depth_m=[2.0, 40.0, 110.0], speed_mps=[1541, 1516, 1503])
    basis = build_eof_basis([a, b, c], n_modes=2)
    assert_allclose(basis.depth_m, [5.0, 10.0, 30.0, 40.0, 50.0, 100.0], rtol=0.0, atol=0.0)
    assert_allclose(basis.mean_mps[0], np.mean([a.speed(5.0), 1538.0, c.speed(5.0)]), atol=1e-12)


def test_sign_is_deterministic_under_reordering():
    casts = _random_casts(14, 9)
    forward = build_eof_basis(casts, n_modes=5)
    backward = build_eof_basis(casts[::-1], n_modes=5)
    assert_allclose(backward.modes, forward.modes, rtol=0.0, atol=1e-10)
    assert_allclose(backward.mean_mps, forward.mean_mps, rtol=0.0, atol=1e-10)
    assert_allclose(backward.singular_values, forward.singular_values, rtol=1e-12)
    pivots = np.argmax(np.abs(forward.modes), axis=1)
    assert np.all(forward.modes[np.arange(5), pivots] > 0.0)


@pytest.mark.parametrize(
    ("kwargs", "n_casts", "message"),
    [
        ({}, 1, r"profiles: .*at least 2 casts, got 1"),
        ({"n_modes": 6}, 6, r"n_modes = 6 exceeds n_casts - 1 = 5"),
        ({"n_modes": 0}, 6, r"n_modes = 0"),
        ({"variance_threshold": 0.0}, 6, r"variance_threshold = 0.0"),
        ({"variance_threshold": 1.5}, 6, r"variance_threshold = 1.5"),
        ({"variance_threshold": float("nan")}, 6, r"variance_threshold = nan"),
        ({"depth_m": [0.0, 250.0]}, 6, r"profiles\[0\] \(synthetic 0\)"),
        ({"depth_m": [0.0, 100.0, 50.0]}, 6, r"depth_m\[2\] = 50.0"),
    ],
    ids=[
        "one-cast",
        "too-many-modes",
        "zero-modes",
        "threshold-zero",
        "threshold-above-one",
        "threshold-nan",
        "grid-not-covered",
        "grid-not-increasing",
    ],
)
def test_bad_arguments_raise(kwargs, n_casts, message):
    casts = _synthetic_casts(15, n_casts)
    with pytest.raises(ValueError, match=message):
        build_eof_basis(casts, **kwargs)


def test_no_common_depth_raises():
    shallow = SoundSpeedProfile(depth_m=[0.0, 50.0], speed_mps=[1540.0, 1520.0])
    deep = SoundSpeedProfile(depth_m=[60.0, 500.0], speed_mps=[1515.0, 1495.0])
    with pytest.raises(ValueError, match=r"no common depth range"):
        build_eof_basis([shallow, deep])


def test_identical_casts_raise():
    cast = _synthetic_casts(16, 1)[0]
    with pytest.raises(ValueError, match=r"identical"):
        build_eof_basis([cast, cast, cast])


def test_wrong_coefficient_shape_raises():
    basis = build_eof_basis(_random_casts(17, 5), n_modes=2)
    with pytest.raises(ValueError, match=r"coefficients has shape \(3,\), expected \(2,\)"):
        basis.speed([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"expected \(2,\)$"):
        basis.profile([[1.0, 2.0]])


def test_project_refuses_short_profile():
    basis = build_eof_basis(_random_casts(18, 5), n_modes=2)
    short = SoundSpeedProfile(depth_m=[0.0, 100.0], speed_mps=[1540.0, 1500.0])
    with pytest.raises(ValueError, match=r"EOF grid depth 105.0 m"):
        basis.project(short)


def test_basis_refuses_non_orthonormal_modes():
    with pytest.raises(ValueError, match=r"not orthonormal"):
        EOFBasis(
            depth_m=[0.0, 10.0],
            mean_mps=[1500.0, 1499.0],
            modes=[[1.0, 1.0]],
            singular_values=[1.0],
            explained_variance_ratio=[1.0],
            n_casts=3,
        )


@pytest.mark.parametrize("n_modes", [1, 2, 4])
def test_representation_error_is_the_leave_one_out_misfit(n_modes):
    """Σ_r equals each cast's misfit by the basis of the others, recomputed independently."""
    casts = _random_casts(11, 7)
    basis = build_eof_basis(casts, n_modes=n_modes)
    misfits = []
    for i, cast in enumerate(casts):
        others = build_eof_basis(casts[:i] + casts[i + 1 :], n_modes=min(n_modes, 5))
        c = cast.speed(basis.depth_m)
        misfits.append(c - others.speed(others.project(cast)))
    misfits = np.array(misfits)
    assert_allclose(basis.residual_cov_m2s2, misfits.T @ misfits / len(casts), atol=1e-9)
    assert_allclose(basis.residual_sigma_mps, np.sqrt(np.mean(misfits**2, axis=0)), atol=1e-9)
    assert basis.residual_sigma_mps.max() > 0.1  # random casts: a new one is never spanned


def test_representation_error_vanishes_when_the_casts_share_one_shape():
    casts = _synthetic_casts(3, 6, scale_mps=(4.0, 0.0))
    basis = build_eof_basis(casts, n_modes=1)
    assert basis.residual_sigma_mps.max() < 1e-9
    two = build_eof_basis(casts[:2], n_modes=1)
    assert not np.any(two.residual_cov_m2s2)  # two casts: nothing to leave out


def test_residual_covariance_is_validated():
    with pytest.raises(ValueError, match="residual_cov_m2s2 has shape"):
        EOFBasis(
            depth_m=[0.0, 100.0],
            mean_mps=[1500.0, 1490.0],
            modes=[[1.0, 0.0]],
            singular_values=[2.0],
            explained_variance_ratio=[1.0],
            n_casts=5,
            residual_cov_m2s2=np.eye(3),
        )


def test_prior_floor_adds_to_every_mode_and_is_checked():
    basis = build_eof_basis(_random_casts(11, 8), n_modes=3)
    assert basis.prior_floor_m2s2 == 0.0
    floored = dataclasses.replace(basis, prior_floor_m2s2=2.5)
    assert_allclose(floored.prior_variance, basis.prior_variance + 2.5)
    with pytest.raises(ValueError, match=r"prior_floor_m2s2 = -1.0"):
        dataclasses.replace(basis, prior_floor_m2s2=-1.0)
