"""Pieces every baseline filter shares: the SSP model, the acoustic model in bulk, the updates.

The ABE EKF, the IMM and FastSLAM read the mission log as the smoother's
builder does (:func:`graphslam.missionlog.pings.ping_stream`, after
:func:`graphslam.backend.screening.screen`). This module sets up the SSP /
EOF model exactly as the smoother does
(:func:`graphslam.backend.ssp_model.build_ssp_model`), evaluates the
acoustic factor's own prediction at many points at once
(:func:`acoustic_errors`, row for row
:func:`graphslam.acoustics.model.acoustic_error`: one model and one branch
choice for all estimators), holds the linear algebra of a Kalman update
(Joseph form, NIS, Gaussian log-likelihood), and makes the fault report
and the SSP products of an :class:`~graphslam.backend.estimate.Estimate`.
Where a contact starts is :mod:`graphslam.backend.contact_start`'s;
estimating anything is the filters' business.
"""

from __future__ import annotations

import copy
import math
from dataclasses import fields

import numpy as np

from graphslam.acoustics.measurement import fls_many
from graphslam.acoustics.model import (
    FlsArrival,
    SspModel,
    acoustic_error,
    representation_covariance,
)
from graphslam.backend.config import SspModelConfig
from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.ssp_model import build_ssp_model
from graphslam.missionlog import MissionLog
from graphslam.units import wrap_pi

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



def acoustic_errors(
    arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None, *, representation=True
):
    """:func:`~graphslam.acoustics.model.acoustic_error` of one arrival at M points at once.

    Row i is ``acoustic_error(arrival, model, sonar[i], contact[i],
    coefficients)`` — the smoother's acoustic factor: the eigenray on the
    branch nearest the measured (τ, θ), rays no deeper than the deeper of
    sonar and contact (a bottom contact), the profile continued at its last
    speed below its last node — in one compiled call
    (:func:`~graphslam.acoustics.measurement.fls_many`). Rows it cannot take
    (a point above the profile, zero range), and every row of an arrival
    whose sonar sits away from the reference point or moves during the
    travel time, go through ``acoustic_error`` itself. A bottom limit shared
    by all rows (the deepest contact's, as
    :func:`~graphslam.acoustics.measurement.predict_fls` takes it) would let
    rays pass under the shallower contacts and choose branches the factor
    never sees.

    Parameters
    ----------
    arrival : FlsArrival
    model : SspModel
    sonar : array_like, shape (M, 3) or (3,)
    contact : array_like, shape (M, 3)
    coefficients : ndarray, shape (k,), or None
    representation : bool
        Also return the EOF representation error's covariance in (τ, θ, φ)
        [True].

    Returns
    -------
    err : ndarray, shape (M, 3)
        Predicted − measured (τ s, θ rad, φ rad wrapped); zero where not ``ok``.
    h_sonar, h_contact : ndarray, shape (M, 3, 3)
    h_coeff : ndarray, shape (M, 3, k)
    representation_cov : ndarray, shape (M, 3, 3)
        :func:`~graphslam.acoustics.model.representation_covariance` of each
        row (zeros without a basis, without an eigenray, or when not asked).
    ok : ndarray of bool, shape (M,)
        An eigenray was found.
    """
    contact = np.asarray(contact, dtype=float).reshape(-1, 3)
    m = contact.shape[0]
    sonar = np.broadcast_to(np.asarray(sonar, dtype=float), (m, 3))
    k = model.n_coefficients
    extra = np.zeros((m, 3, 3))
    want_extra = representation and model.basis is not None
    ssp, z0, c0, speed_jac = model.nodes(coefficients)
    deepest = float(np.max(np.maximum(sonar[:, 2], contact[:, 2]), initial=-np.inf))
    if _offset_sonar(arrival):
        up = np.full(m, -2)  # the factor's own path for every row
        err, h_sonar, h_contact = np.zeros((m, 3)), np.zeros((m, 3, 3)), np.zeros((m, 3, 3))
        h_coeff = np.zeros((m, 3, k))
    else:
        if deepest > z0[-1]:
            z0 = np.append(z0, deepest + 1.0)
            c0 = np.append(c0, c0[-1])
            speed_jac = np.vstack([speed_jac, speed_jac[-1:]])
        up, _, meas, h_sonar, h_contact, d_speed = fls_many(
            z0[None, :],
            c0[None, :],
            np.array([z0.size]),
            np.zeros(m, dtype=np.int64),
            sonar,
            arrival.heading_rad,
            contact,
            np.maximum(sonar[:, 2], contact[:, 2]),
            arrival.elevation_rad,
            arrival.two_way_time_s,
            arrival.sigma_time_s,
            arrival.sigma_elevation_rad,
        )
        measured = np.array([arrival.two_way_time_s, arrival.elevation_rad, arrival.bearing_rad])
        err = meas - measured
        err[:, 2] = wrap_pi(err[:, 2])
        h_coeff = d_speed @ speed_jac if k else np.zeros((m, 3, 0))
        if want_extra:
            extra = representation_cov(model, d_speed)
    ok = up >= 0
    for i in np.flatnonzero(up == -2):
        e, hs, hc, ha, good = acoustic_error(arrival, model, sonar[i], contact[i], coefficients)
        err[i], h_sonar[i], h_contact[i], h_coeff[i], ok[i] = e, hs, hc, ha, good
        if good and want_extra:
            cov = representation_covariance(arrival, model, sonar[i], contact[i], coefficients)
            extra[i] = 0.0 if cov is None else cov
    bad = ~ok
    err[bad], h_sonar[bad], h_contact[bad], h_coeff[bad], extra[bad] = 0.0, 0.0, 0.0, 0.0, 0.0
    return err, h_sonar, h_contact, h_coeff, extra, ok


def _offset_sonar(arrival) -> bool:
    """Whether the arrival's sonar sits away from the reference point or moves (two legs)."""
    for name in ("transmit_offset_m", "receive_offset_m"):
        offset = getattr(arrival, name, None)
        if offset is not None and any(float(v) != 0.0 for v in offset):
            return True
    return False


def filter_faults(
    report,
    log: MissionLog,
    *,
    no_eigenray_rows=(),
    rejected_rows=(),
    rejected_nis=(),
    n_unassociated: int = 0,
    **unassociated_info,
) -> dict:
    """A filter's ``Estimate.info["faults"]``: the screening report plus what its run saw.

    As the smoother's (:func:`graphslam.backend.screening.runtime_faults`),
    in the same form (:meth:`~graphslam.backend.screening.FaultReport.as_dict`):
    ``no_eigenray`` the detections (rows of ``log``, the screened log) that
    no update could use for want of an eigenray at the estimate or whose
    contact never started; ``outlier_rejected`` those whose NIS exceeded
    the filter's ``outlier_nis`` (the filter's counterpart of the
    smoother's Huber kernel, which down-weights instead); and
    ``unassociated_detection`` the count of unlabelled detections in no
    update, with ``unassociated_info`` beside it. Rows are reported as rows
    of the log given to the screening. ``report`` is not changed.
    """
    out = copy.deepcopy(report)
    det = log.detections
    source = out.source_rows.get("detections", np.arange(len(det)))
    rows = np.asarray(sorted(no_eigenray_rows), dtype=int)
    out.add("no_eigenray", "detections", source[rows], "two_way_time_s", det.two_way_time_s[rows])
    rows = np.asarray(rejected_rows, dtype=int)
    out.add(
        "outlier_rejected",
        "detections",
        source[rows],
        "nis",
        np.asarray(rejected_nis, dtype=float),
        action="detection not used (NIS above the filter's outlier_nis)",
    )
    out.add_count("unassociated_detection", "detections", int(n_unassociated), **unassociated_info)
    return out.as_dict()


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
