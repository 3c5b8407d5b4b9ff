"""Pieces every baseline filter shares: the log read ping by ping, the SSP model, the updates.

The ABE EKF, the IMM and FastSLAM read the mission log the same way the
factor-graph builder does (:mod:`graphslam.backend.graph`): INS samples,
the depth sensor and the velocimeter interpolated at the ping time, a NAV
fix within ``fix_window_s`` of a ping, the ping's FLS detections. This
module turns the log into a sequence of :class:`PingData` records, sets up
the SSP / EOF model exactly as the smoother does
(:func:`graphslam.backend.graph.build_ssp_model`), and holds the linear
algebra of a Kalman update (Joseph form, NIS, Gaussian log-likelihood),
the tentative-contact bookkeeping for detections without track ids, and
the SSP products of an :class:`~graphslam.backend.estimate.Estimate`.
The acoustic prediction itself is
:func:`graphslam.acoustics.model.acoustic_error` /
:func:`graphslam.acoustics.measurement.predict_fls` (one model for all
estimators); estimating anything is the filters' business.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from graphslam.acoustics.model import FlsArrival, SspModel
from graphslam.acoustics.raytrace import invert
from graphslam.backend.config import SspModelConfig
from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.ssp_model import build_ssp_model
from graphslam.missionlog import MissionLog

LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------
# the log
# ---------------------------------------------------------------------------


def check_log(log: MissionLog, who: str) -> None:
    """The minimum a filter needs: pings, INS samples, a NAV fix to start from."""
    if len(log.pings) == 0:
        raise ValueError(f"{who}: the mission log has no FLS pings")
    if len(log.ins) < 2:
        raise ValueError(f"{who}: the mission log has {len(log.ins)} INS samples, needs 2")
    if len(log.navfix) == 0:
        raise ValueError(f"{who}: the mission log has no NAV fix to start from")


def ssp_model(log: MissionLog, ssp: SspModelConfig) -> tuple[SspModel, str]:
    """The SSP model as the smoother builds it (same group choice, same basis)."""
    dr = dead_reckoning(log)
    e0, n0, _ = dr.at(log.pings.time_s[0])
    return build_ssp_model(log, ssp, float(e0), float(n0))


def profile_for(model: SspModel, coefficients, *depths):
    """The profile at ``coefficients``, extended below its last node to cover ``depths``.

    Returns ``(ssp, speed_jacobian)`` with the Jacobian extended the same
    way (the extra node moves with the last one, as in the acoustic factor).
    """
    ssp = model.profile(coefficients if model.n_coefficients else None)
    jac = model.speed_jacobian()
    deepest = max(float(d) for d in depths) if depths else ssp.bottom_m
    if deepest > ssp.bottom_m:
        ssp = ssp.extended_to(deepest + 1.0)
        jac = np.vstack([jac, jac[-1:]])
    return ssp, jac


def invert_arrival(model: SspModel, coefficients, sonar_depth_m: float, arrival: FlsArrival):
    """Contact position offset (east, north, depth) from the sonar by the sonar's own inversion.

    Returns an array (3,) whose first two entries are relative to the sonar's
    horizontal position and whose last is the absolute depth, or None when
    the ray does not reach (as ``GraphBuilder._initial_contact``).
    """
    ssp = model.profile(coefficients if model.n_coefficients else None)
    r, z = invert(
        ssp,
        source_depth_m=float(np.clip(sonar_depth_m, ssp.top_m, ssp.bottom_m)),
        two_way_time_s=arrival.two_way_time_s,
        elevation_rad=arrival.elevation_rad,
        reflect_surface=ssp.top_m == 0.0,
    )
    if not (np.isfinite(r) and np.isfinite(z)):
        return None
    az = arrival.heading_rad + arrival.bearing_rad
    return np.array([float(r) * math.sin(az), float(r) * math.cos(az), float(z)])


def measurement_cov(arrival: FlsArrival, sigma_heading_rad: float) -> np.ndarray:
    """Diagonal R of (τ, θ, φ); the heading error adds to the bearing (heading is not a state)."""
    s = arrival.noise_sigmas()
    return np.diag([s[0] ** 2, s[1] ** 2, s[2] ** 2 + sigma_heading_rad**2])


def representation_cov(model: SspModel, d_speed) -> np.ndarray:
    """J Σ_r Jᵀ for a batch of predictions, (M, 3, 3): the EOF representation error in (τ, θ, φ).

    ``d_speed`` (M, 3, n) from :func:`~graphslam.acoustics.measurement.predict_fls`
    on the basis grid, or one node longer when the profile was extended
    below its last node (that node repeats the last one, as in
    :func:`graphslam.acoustics.model.representation_covariance`). Zeros without a basis.
    """
    j = np.asarray(d_speed, dtype=float)
    if model.basis is None:
        return np.zeros(j.shape[:-1] + (3,))
    cov = model.basis.residual_cov_m2s2
    m = cov.shape[0]
    if j.shape[-1] > m:
        j = np.concatenate([j[..., : m - 1], j[..., m - 1 :].sum(axis=-1, keepdims=True)], axis=-1)
    return j @ cov @ np.swapaxes(j, -1, -2)


# ---------------------------------------------------------------------------
# Kalman algebra
# ---------------------------------------------------------------------------


def joseph_update(x, P, nu, H, R):
    """Kalman update with the Joseph-form covariance.

    P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ is algebraically the standard
    (I − K H) P, but it stays symmetric and positive semi-definite under
    rounding and for any gain (Bucy and Joseph 1968; Bar-Shalom, Li and
    Kirubarajan 2001, §5.2.3): with tight sensors (velocimeter 0.02 m/s,
    τ σ 0.2 ms) against loose priors the short form loses definiteness.

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    nu : ndarray, shape (m,)
        Innovation z − h(x).
    H : ndarray, shape (m, n)
    R : ndarray, shape (m, m)

    Returns
    -------
    x_new : ndarray, shape (n,)
    P_new : ndarray, shape (n, n)
    nis : float
        νᵀ S⁻¹ ν.
    log_likelihood : float
        log N(ν; 0, S).
    """
    PHt = P @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    chol = np.linalg.cholesky(S)
    K = np.linalg.solve(chol.T, np.linalg.solve(chol, PHt.T)).T
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    P_new = 0.5 * (P_new + P_new.T)
    y = np.linalg.solve(chol, nu)
    nis = float(y @ y)
    logdet = 2.0 * float(np.sum(np.log(np.diag(chol))))
    ll = -0.5 * (nis + logdet + nu.size * LOG_2PI)
    return x + K @ nu, P_new, nis, ll


def gaussian_log_likelihood(nu, S) -> tuple[float, float]:
    """(log N(ν; 0, S), νᵀ S⁻¹ ν) for one innovation."""
    chol = np.linalg.cholesky(0.5 * (S + S.T))
    y = np.linalg.solve(chol, nu)
    d2 = float(y @ y)
    return -0.5 * (d2 + 2.0 * float(np.sum(np.log(np.diag(chol)))) + nu.size * LOG_2PI), d2


# ---------------------------------------------------------------------------
# products
# ---------------------------------------------------------------------------


def ssp_products(model: SspModel, coefficients, coeff_cov) -> dict:
    """The SSP fields of an Estimate (one epoch) from coefficients and their covariance."""
    k = model.n_coefficients
    if k:
        a = np.asarray(coefficients, dtype=float).reshape(k)
        cov = np.asarray(coeff_cov, dtype=float).reshape(k, k)
        jac = model.speed_jacobian()
        sigma = np.sqrt(np.maximum(np.einsum("mk,kl,ml->m", jac, cov, jac), 0.0))
        return {
            "ssp_depth_m": model.basis.depth_m,
            "ssp_speed_mps": model.basis.speed(a)[None, :],
            "ssp_sigma_mps": sigma[None, :],
            "eof_coefficients": a[None, :],
            "eof_cov": cov[None, :, :],
        }
    prof = model.profile()
    return {
        "ssp_depth_m": prof.depth_m,
        "ssp_speed_mps": prof.speed_mps[None, :],
        "ssp_sigma_mps": np.full((1, prof.n_nodes), np.nan),
        "eof_coefficients": np.zeros((1, 0)),
        "eof_cov": np.zeros((1, 0, 0)),
    }


def config_dict(config) -> dict:
    """A config dataclass as a plain dict (for ``Estimate.info``)."""
    return {f.name: getattr(config, f.name) for f in fields(config)}
