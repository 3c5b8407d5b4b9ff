"""The smoother's products: an :class:`~graphslam.backend.estimate.Estimate` from solved values.

Track, bias, contacts, SSP per epoch, each with its marginal covariance,
plus the run's counts and faults in ``info``; shared by the online and the
batch solvers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gtsam
import numpy as np

from graphslam.backend.estimate import Estimate
from graphslam.backend.screening import runtime_faults
from graphslam.factors.keys import A, B, L, X

if TYPE_CHECKING:
    from graphslam.backend.builder import GraphBuilder


def estimate_products(
    builder: GraphBuilder,
    result: gtsam.Values,
    marginal,
    method: str,
    latency: np.ndarray,
    run_time: float,
) -> Estimate:
    log = builder.log
    K = len(log.pings)
    pos = np.array([result.atVector(X(k)) for k in range(K)])
    bias = np.array([result.atVector(B(k)) for k in range(K)])
    nan3 = np.full((3, 3), np.nan)
    pos_cov = np.array([marginal(X(k), 3) if marginal else nan3 for k in range(K)])
    bias_cov = np.array(
        [marginal(B(k), 2) if marginal else np.full((2, 2), np.nan) for k in range(K)]
    )
    ids = np.array(sorted(builder.contacts_seen), dtype=int)
    # A contact restarted under a fixed lag reports its latest variable.
    keys = [L(builder.variable_of(int(j))) for j in ids]
    contact = np.array([result.atVector(key) for key in keys]).reshape(-1, 3)
    contact_cov = np.array([marginal(key, 3) if marginal else nan3 for key in keys]).reshape(
        -1, 3, 3
    )
    model = builder.model
    k_coeff = model.n_coefficients
    n_epochs = builder.n_epochs()
    if k_coeff:
        # Epochs may use different groups' bases (a crossing): profiles go onto
        # the first epoch's grid; coefficients are padded with NaN to the most modes.
        depth = model.basis.depth_m
        k_max = max(builder.model_of(e).n_coefficients for e in range(n_epochs))
        coeff = np.full((n_epochs, k_max), np.nan)
        coeff_cov = np.full((n_epochs, k_max, k_max), np.nan)
        speed = np.empty((n_epochs, depth.size))
        sigma = np.empty((n_epochs, depth.size))
        for e in range(n_epochs):
            basis = builder.model_of(e).basis
            k_e = basis.n_modes
            a = result.atVector(A(e))
            cov = marginal(A(e), k_e) if marginal else np.full((k_e, k_e), np.nan)
            coeff[e, :k_e] = a
            coeff_cov[e, :k_e, :k_e] = cov
            jac = basis.speed_jacobian()
            sig_e = np.sqrt(np.maximum(np.einsum("mk,kl,ml->m", jac, cov, jac), 0.0))
            speed[e] = np.interp(depth, basis.depth_m, basis.speed(a))
            sigma[e] = np.interp(depth, basis.depth_m, sig_e)
    else:
        prof = model.profile()
        coeff = np.zeros((n_epochs, 0))
        coeff_cov = np.zeros((n_epochs, 0, 0))
        depth = prof.depth_m
        speed = np.tile(prof.speed_mps, (n_epochs, 1))
        sigma = np.full_like(speed, np.nan)
    return Estimate(
        method=method,
        time_s=log.pings.time_s,
        position_m=pos,
        position_cov_m2=pos_cov,
        bias_mps=bias,
        bias_cov=bias_cov,
        contact_id=ids,
        contact_m=contact,
        contact_cov_m2=contact_cov,
        ssp_depth_m=depth,
        ssp_speed_mps=speed,
        ssp_sigma_mps=sigma,
        ssp_epoch_of_ping=np.array([builder.epoch_of(k) for k in range(K)]),
        eof_coefficients=coeff,
        eof_cov=coeff_cov,
        latency_s=latency,
        run_time_s=run_time,
        info={
            "eof_group": builder.eof_group,
            "eof_group_of_epoch": list(builder.epoch_group),
            "seabed_patches": builder.n_patches,
            "seabed_patches_retired": builder.n_retired_patches,
            "seabed_field_nodes": len(builder.field_nodes),
            "contacts_restarted": builder.n_restarted,
            "contacts_waiting": len(builder.pending),
            "n_eof_modes": k_coeff,
            "acoustic_evaluations": builder.stats.evaluations,
            "acoustic_inactive": builder.stats.inactive,
            "skipped_unlabelled_detections": builder.skipped_unlabelled,
            "associated_detections": builder.associated,
            "contacts_started_by_association": builder.n_new_contacts,
            "contacts_reacquired": builder.n_reacquired,
            "nav_fixes_applied": builder.n_fixes,
            "sensor_defaults_used": list(builder.figures.defaults_used),
            "tentative_contacts_left": len(builder.tentative),
            "faults": runtime_faults(builder.faults, builder.log, builder.run_counts(result)),
        },
    )


def marginal_function(solver, enabled: bool):
    if not enabled:
        return None

    def marginal(key, dim):
        return safe_marginal(solver, key, dim)

    return marginal


# Weak priors of the last remedy (1σ per variable kind): far wider than anything
# the data says, so they only remove directions that nothing else constrains.


def safe_marginal(solver, key, dim) -> np.ndarray:
    try:
        return np.asarray(solver.marginalCovariance(key))
    except RuntimeError:
        return np.full((dim, dim), np.nan)
