"""The linear factors: INS odometry with the bias, bias random walk, fixes, depth, EOF priors.

They are linear in vector-space variables, so they are built as native
GTSAM factors (a ``JacobianFactor`` wrapped by ``LinearContainerFactor``,
or GTSAM's own prior and between factors) rather than Python callbacks,
which cost 10-18x more to linearize (DESIGN.md, GTSAM facts). Each function
takes plain numbers and returns a factor; measurement bookkeeping is the
graph builder's.
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphslam.factors.keys import A, B, L, S, X

_ZERO = {3: np.zeros(3), 2: np.zeros(2)}


def _linear(keys_and_matrices, rhs, sigmas) -> gtsam.LinearContainerFactor:
    """||Σ A_i x_i - b||² / σ² as a nonlinear-graph factor (exact: the model is linear)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, dtype=float))
    args = []
    zero = gtsam.Values()
    for key, mat in keys_and_matrices:
        mat = np.asarray(mat, dtype=float)
        args.extend([key, mat])
        zero.insert(key, np.zeros(mat.shape[1]))
    factor = gtsam.JacobianFactor(*args, np.asarray(rhs, dtype=float), noise)
    return gtsam.LinearContainerFactor(factor, zero)


def ins_odometry(k: int, dt_s: float, displacement_m, sigmas_m) -> gtsam.LinearContainerFactor:
    """X(k+1) - X(k) + [B(k); 0] dt = d: the INS displacement corrected by the bias.

    ``displacement_m`` is the integral of the logged velocity (which
    contains β) between the two pings.
    """
    bias_map = np.zeros((3, 2))
    bias_map[0, 0] = bias_map[1, 1] = dt_s
    return _linear(
        [(X(k), -np.eye(3)), (X(k + 1), np.eye(3)), (B(k), bias_map)], displacement_m, sigmas_m
    )


def bias_random_walk(k: int, dt_s: float, sigma_rw_mps_per_sqrt_s: float) -> gtsam.NonlinearFactor:
    """B(k+1) - B(k) ~ N(0, σ_rw² dt)."""
    sigma = max(float(sigma_rw_mps_per_sqrt_s) * np.sqrt(dt_s), 1e-9)
    return gtsam.BetweenFactorVector(
        B(k), B(k + 1), _ZERO[2], gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    )


def bias_prior(k: int, bias_mps, sigma_mps: float) -> gtsam.NonlinearFactor:
    """A prior on β (the seed's NAV fix "resets β": a tight prior at 0)."""
    return gtsam.PriorFactorVector(
        B(k), np.asarray(bias_mps, dtype=float), gtsam.noiseModel.Isotropic.Sigma(2, sigma_mps)
    )


def nav_fix(
    k: int, east_m: float, north_m: float, sigma_m: float, *, lead_s: float = 0.0
) -> gtsam.LinearContainerFactor:
    """A horizontal position fix on X(k): X(k)[:2] + B(k) lead = fix.

    A fix taken ``lead_s`` before ping k (after it, negative) and carried to
    the ping time by the logged velocity (``east_m``, ``north_m`` include
    that displacement, which contains β lead): the bias term takes it out
    (:class:`graphslam.missionlog.pings.FixSample`).
    """
    pick = np.eye(3)[:2]
    if lead_s == 0.0:
        return _linear([(X(k), pick)], [east_m, north_m], [sigma_m, sigma_m])
    return _linear(
        [(X(k), pick), (B(k), np.eye(2) * float(lead_s))], [east_m, north_m], [sigma_m, sigma_m]
    )


def depth_measurement(k: int, depth_m: float, sigma_m: float) -> gtsam.LinearContainerFactor:
    """The depth sensor on X(k)."""
    return _linear([(X(k), np.eye(3)[2:])], [depth_m], [sigma_m])


def position_prior(k: int, position_m, sigmas_m) -> gtsam.NonlinearFactor:
    """A full prior on X(k) (used to initialize a contact-free start or a gauge)."""
    return gtsam.PriorFactorVector(
        X(k),
        np.asarray(position_m, dtype=float),
        gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas_m, dtype=float)),
    )


def contact_prior(j: int, position_m, sigmas_m) -> gtsam.NonlinearFactor:
    """A weak prior on a contact (keeps a once-seen contact's system determinate)."""
    return gtsam.PriorFactorVector(
        L(j),
        np.asarray(position_m, dtype=float),
        gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas_m, dtype=float)),
    )


def contact_offset_prior(k: int, j: int, offset_m, sigmas_m) -> gtsam.NonlinearFactor:
    """A weak prior on a contact relative to a sonar position: L(j) - X(k) ~ N(offset, diag σ²).

    It keeps a once-seen contact's system determinate as :func:`contact_prior`
    does, without its absolute information: a contact's first inversion is
    placed from the pose estimate of then (dead reckoning in the batch, 1 km
    off after an hour), so a prior at that point pulls the track to it.
    """
    return gtsam.BetweenFactorVector(
        X(k),
        L(j),
        np.asarray(offset_m, dtype=float),
        gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas_m, dtype=float)),
    )


def seabed_prior(
    p: int, plane, depth_sigma_m: float = 100.0, slope_sigma: float = 0.2
) -> gtsam.NonlinearFactor:
    """A weak prior on a seabed patch's plane (depth at its origin, slopes east/north)."""
    return gtsam.PriorFactorVector(
        S(p),
        np.asarray(plane, dtype=float),
        gtsam.noiseModel.Diagonal.Sigmas(np.array([depth_sigma_m, slope_sigma, slope_sigma])),
    )


def eof_prior(e: int, prior_variance, mean=None) -> gtsam.NonlinearFactor:
    """A(e) ~ N(mean, diag(s_k²/(n-1))): the historical spread of the coefficients."""
    var = np.asarray(prior_variance, dtype=float)
    mu = np.zeros(var.size) if mean is None else np.asarray(mean, dtype=float)
    return gtsam.PriorFactorVector(A(e), mu, gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(var)))


def eof_random_walk(e: int, sigmas) -> gtsam.NonlinearFactor:
    """A(e+1) - A(e) ~ N(0, diag σ²): the profile changes slowly along the track."""
    s = np.asarray(sigmas, dtype=float)
    return gtsam.BetweenFactorVector(
        A(e), A(e + 1), np.zeros(s.size), gtsam.noiseModel.Diagonal.Sigmas(s)
    )


def eof_crossing(e: int, transfer, offset, sigmas) -> gtsam.LinearContainerFactor:
    """A(e+1) - T A(e) - b ~ N(0, diag σ²): the profile carries over into a new EOF group.

    Epoch e+1 uses another group's basis (mean c̄', modes M') than epoch e
    (c̄, M). Its coefficients should describe the same water at the
    crossing: projected onto the new modes, c'(z) = c(z) gives
    a' = M' (W (c̄ + Mᵀ a) - c̄') = T a + b, with W the interpolation from
    the old grid onto the new one; ``transfer`` T = M' W Mᵀ (k', k) and
    ``offset`` b = M' (W c̄ - c̄') (k',). σ (k',) is the change allowed across
    the boundary.
    """
    t = np.asarray(transfer, dtype=float)
    return _linear(
        [(A(e), -t), (A(e + 1), np.eye(t.shape[0]))], np.asarray(offset, dtype=float), sigmas
    )
