"""The posterior Cramér–Rao bound of a simulated log: how well the smoother's graph could do.

:func:`posterior_crb` builds the batch smoother's graph of a log
(:class:`~graphslam.backend.builder.GraphBuilder`, the factors
:func:`~graphslam.backend.batch.smooth_batch` solves), sets every variable to
its truth, linearizes there and inverts the information (GTSAM marginals of
the linear graph). The truth of each variable: the track and the INS bias
interpolated at the ping times; each contact variable the true contact its
detections came from (by the log's association truth, so contacts started by
data association are covered); each SSP epoch's EOF coefficients the
least-squares projection of the true profiles of its pings over the
insonified column; each seabed patch the plane fitted to the true seabed of
the fan cells that fall in it. The square roots of the bound are reported
per quantity under the names of :func:`graphslam.backend.metrics.metrics`,
so an RMSE and its bound sit side by side (``benchmarks/crlb.py``).

Two noise choices for the same graph:

- ``"model"``: the noise the smoother's factors assume (its configuration's
  seabed roughness, representation error, on-seabed σ, …);
- ``"true"``: the noise the simulator draws, where that can be written as a
  factor's noise (:data:`TRUE_NOISE_NOTES` says, factor by factor, what is
  replaced and what stays the model's).

Robust kernels are left out of both (``huber_k=None``): the bound is that of
the Gaussian noise models, not of a data-dependent reweighting. The module
reads the truth part of a log, like :mod:`~graphslam.backend.metrics`; it
estimates nothing, and it builds no scenario (the benchmark does).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np

from graphslam.backend.batch import build_batch
from graphslam.backend.builder import GraphBuilder
from graphslam.backend.config import SmootherConfig
from graphslam.backend.screening import screen
from graphslam.factors.keys import A, B, L, S, X
from graphslam.missionlog.records import MissionLog

log_ = logging.getLogger(__name__)

#: Smallest seabed roughness (m) the true-noise graph takes (the factor needs σ > 0).
MIN_ROUGHNESS_M = 1e-3

#: How the true-noise bound treats each noise source (printed by the benchmark).
TRUE_NOISE_NOTES: Mapping[str, str] = {
    "ins": "INS odometry and bias random walk: the log's sensor figures, which are the "
    "simulator's (white velocity noise and bias random walk) - the same in both bounds",
    "fix_depth_velocimeter": "NAV fix, β reset at the fix, depth sensor, velocimeter: the "
    "simulator's σ in both (the velocimeter's representation error is dropped in 'true')",
    "fls": "FLS τ, θ, φ: the simulator's σ; 'true' adds the INS heading noise to the bearing "
    "(the factors take the INS heading as known) and drops the EOF representation error",
    "representation": "EOF representation error: not noise in the simulator but one fixed "
    "misfit of the true profile by the basis; 'true' has none in any factor, and the SSP "
    "bounds of both add the projection residual of the true profile over the column "
    "(ssp_representation_rms_mps; zero when the true profile lies in the basis)",
    "seabed": "seabed roughness: in the simulator a fixed surface correlated over hundreds "
    "of metres, not noise; 'true' counts its RMS about each patch's fitted plane "
    "(seabed_roughness_m) as white noise per return and on the contacts' on-seabed factor "
    "- its correlation is ignored, which makes the bound optimistic where the seabed "
    "informs (SSP, contact depth)",
    "priors": "priors with no simulator counterpart stay the model's in both: first-ping "
    "bias, EOF prior (historical spread) and epoch random walk or crossing, weak contact "
    "and seabed-plane priors",
}


@dataclass(frozen=True, kw_only=True)
class TrueNoise:
    """The simulator's noise where it differs from the smoother's model (defaults in brackets).

    Parameters
    ----------
    seabed_roughness_m : float or None
        White σ (m) of the seabed about its patch plane in the true-noise
        graph [None: the RMS of the true seabed about the planes fitted to
        it, over the fan cells of the log].
    heading_in_bearing : bool
        Add the INS heading σ to each FLS bearing σ [True].
    """

    seabed_roughness_m: float | None = None
    heading_in_bearing: bool = True

    def __post_init__(self) -> None:
        r = self.seabed_roughness_m
        if r is not None and not (np.isfinite(r) and r >= 0.0):
            raise ValueError(f"TrueNoise.seabed_roughness_m = {r!r}: a finite number >= 0 or None")


@dataclass(frozen=True, kw_only=True, eq=False)
class PosteriorBound:
    """The posterior CRB of one noise choice.

    Attributes
    ----------
    noise : str
        "model" or "true".
    position_cov_m2 : ndarray, shape (K, 3, 3)
        Bound on the covariance of X(k) at every ping (m²).
    bias_cov : ndarray, shape (K, 2, 2)
        Bound on that of B(k) ((m/s)²).
    contact_id : ndarray of int, shape (J,)
        True contact id of each contact variable with a truth.
    contact_cov_m2 : ndarray, shape (J, 3, 3)
    eof_cov : list of ndarray, one (k_e, k_e) per epoch
    ssp_sigma_mps : list of ndarray, one per ping
        1σ bound of c(z) at the basis nodes of the ping's column (m/s).
    sqrt_crb : dict
        √CRB per quantity, keyed like :func:`~graphslam.backend.metrics.metrics`
        (``position_rmse_m``, ``position_final_error_m``, ``bias_final_error_mps``,
        ``contact_depth_rmse_m``, ``ssp_rms_mps``, …).
    """

    noise: str
    position_cov_m2: np.ndarray
    bias_cov: np.ndarray
    contact_id: np.ndarray
    contact_cov_m2: np.ndarray
    eof_cov: list
    ssp_sigma_mps: list
    sqrt_crb: dict


@dataclass(frozen=True, kw_only=True, eq=False)
class CrbResult:
    """:func:`posterior_crb`'s answer: the bounds by noise choice, and what they rest on.

    ``info``: ``seabed_roughness_m`` (what the true-noise graph used),
    ``ssp_representation_rms_mps``, ``n_acoustic`` and ``n_acoustic_inactive``
    (factors without an eigenray at the truth, left out), ``contacts_without_truth``
    (contact variables whose detections are false alarms, linearized at their
    initial guess and not counted), ``n_variables``, ``n_patches``.
    """

    bounds: dict[str, PosteriorBound]
    truth: gtsam.Values
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------
# the truth of every variable
# ---------------------------------------------------------------------------


def _track_truth(log: MissionLog) -> tuple[np.ndarray, np.ndarray]:
    t = log.pings.time_s
    tr = log.truth.track
    cols = ("east_m", "north_m", "depth_m")
    pos = np.stack([np.interp(t, tr.time_s, getattr(tr, c)) for c in cols], axis=1)
    bias = np.stack(
        [np.interp(t, tr.time_s, tr.bias_east_mps), np.interp(t, tr.time_s, tr.bias_north_mps)],
        axis=1,
    )
    return pos, bias


def ssp_column_bottom_m(log: MissionLog, sonar_depth_m: np.ndarray) -> float:
    """The bottom of the column the SSP metric scores (as :func:`metrics.metrics`)."""
    truth = log.truth
    parts = [
        np.asarray(truth.contacts.depth_m, float).ravel(),
        np.asarray(truth.fan_depth_m, float).ravel(),
    ]
    candidates = np.concatenate(parts)
    candidates = candidates[np.isfinite(candidates)]
    return float(candidates.max()) if candidates.size else float(np.nanmax(sonar_depth_m))


def _true_speed(log: MissionLog, k: int, depth_m: np.ndarray) -> np.ndarray:
    truth = log.truth
    return np.interp(depth_m, truth.ssp_depth_m, truth.ssp_speed_mps[k], left=np.nan, right=np.nan)


def _columns(builder: GraphBuilder, log: MissionLog, sonar_depth_m: np.ndarray):
    """Per ping: (epoch, basis, node mask of the scored column, true speed there)."""
    bottom = ssp_column_bottom_m(log, sonar_depth_m)
    out = []
    for k in range(len(log.pings)):
        e = builder.epoch_of(k)
        basis = builder.model_of(e).basis
        if basis is None:
            out.append((e, None, None, None))
            continue
        z = basis.depth_m
        c_true = _true_speed(log, k, z)
        col = (z >= sonar_depth_m[k]) & (z <= bottom) & np.isfinite(c_true)
        out.append((e, basis, col, c_true))
    return out


def _eof_truth(builder: GraphBuilder, columns) -> dict[int, np.ndarray]:
    """Least-squares EOF coefficients of the true profiles of each epoch's pings."""
    rows: dict[int, list] = {}
    for e, basis, col, c_true in columns:
        if basis is None or not col.any():
            continue
        rows.setdefault(e, []).append((basis.modes.T[col], (c_true - basis.mean_mps)[col]))
    out = {}
    for e in range(builder.n_epochs()):
        n = builder.model_of(e).n_coefficients
        if not n:
            continue
        if e not in rows:
            out[e] = np.zeros(n)
            continue
        mat = np.concatenate([m for m, _ in rows[e]])
        rhs = np.concatenate([r for _, r in rows[e]])
        out[e] = np.linalg.lstsq(mat, rhs, rcond=None)[0]
    return out


def _seabed_truth(builder: GraphBuilder, log: MissionLog):
    """Plane (d0, g_e, g_n) of each patch fitted to the true fan cells in it, and residuals."""
    truth = log.truth
    e, n, z = (
        np.asarray(v, dtype=float) for v in (truth.fan_east_m, truth.fan_north_m, truth.fan_depth_m)
    )
    planes, residuals = {}, []
    if not builder.patches or builder.patch_anchor is None:
        return planes, np.zeros(0)
    ok = np.isfinite(e) & np.isfinite(n) & np.isfinite(z)
    ce, cn = builder._cells(e, n)
    for cell, p in builder.patches.items():
        sel = ok & (ce == cell[0]) & (cn == cell[1])
        origin = builder._cell_origin(cell)
        if sel.sum() < 3:
            continue
        mat = np.stack([np.ones(sel.sum()), e[sel] - origin[0], n[sel] - origin[1]], axis=1)
        coef = np.linalg.lstsq(mat, z[sel], rcond=None)[0]
        planes[p] = coef
        residuals.append(z[sel] - mat @ coef)
    return planes, np.concatenate(residuals) if residuals else np.zeros(0)


def _contact_truth(builder: GraphBuilder, log: MissionLog, terms) -> dict[int, int]:
    """Index j of L(j) -> row of the true contact its detections came from (majority)."""
    truth = log.truth
    tc = truth.contacts
    row_of_id = {int(c): i for i, c in enumerate(tc.contact_id)}
    assoc = truth.association.contact_id
    votes: dict[int, list[int]] = {}
    chr_l = gtsam.Symbol(L(0)).chr()
    for term in terms:
        sym = gtsam.Symbol(int(term.keys[1]))
        if sym.chr() != chr_l:
            continue
        row = term.evaluation.arrival.row
        cid = int(assoc[row]) if 0 <= row < assoc.size else -1
        votes.setdefault(int(sym.index()), []).append(cid)
    out = {}
    for j, ids in votes.items():
        real = [c for c in ids if c in row_of_id]
        if real:
            best = max(set(real), key=real.count)
            out[j] = row_of_id[best]
    return out


def truth_values(builder: GraphBuilder, log: MissionLog, values: gtsam.Values, terms):
    """The truth of every variable of the built graph (``values``: its initial guesses).

    Returns ``(truth Values, contact rows {j: truth row}, planes {p: plane},
    seabed residuals (m), per-ping columns)``. Variables without a truth (a
    contact made of false alarms, a patch without a true fan cell) keep their
    initial guess.
    """
    pos, bias = _track_truth(log)
    columns = _columns(builder, log, pos[:, 2])
    eof = _eof_truth(builder, columns)
    planes, residuals = _seabed_truth(builder, log)
    contacts = _contact_truth(builder, log, terms)
    tc = log.truth.contacts
    out = gtsam.Values()
    chars = {gtsam.Symbol(f(0)).chr(): f for f in (X, B, L, A, S)}
    for key in values.keys():
        sym = gtsam.Symbol(key)
        kind, i = chars.get(sym.chr()), int(sym.index())
        guess = values.atVector(key)
        if kind is X:
            v = pos[i]
        elif kind is B:
            v = bias[i]
        elif kind is L and i in contacts:
            r = contacts[i]
            v = np.array([tc.east_m[r], tc.north_m[r], tc.depth_m[r]], dtype=float)
        elif kind is A and i in eof:
            v = eof[i]
        elif kind is S and i in planes:
            v = planes[i]
        else:
            v = guess
        out.insert(key, np.asarray(v, dtype=float).copy())
    return out, contacts, planes, residuals, columns


# ---------------------------------------------------------------------------
# linearize and invert
# ---------------------------------------------------------------------------


def _term_at(term, values: gtsam.Values):
    """An acoustic term evaluated at ``values``: ``(keys, error, [H per key], ok)``."""
    keys = list(term.keys)
    sonar, contact = values.atVector(keys[0]), values.atVector(keys[1])
    coeff = values.atVector(keys[2]) if len(keys) == 3 else None
    err, hs, hc, ha, ok = term.evaluation(sonar, contact, coeff)
    return keys, err, [hs, hc] + ([ha] if coeff is not None else []), ok


def information_graph(
    rest: gtsam.NonlinearFactorGraph, terms, truth: gtsam.Values, acoustic_sqrt_information=None
):
    """The graph linearized at ``truth``: ``(GaussianFactorGraph, n inactive acoustic)``.

    ``rest`` is linearized by GTSAM; each acoustic term becomes a whitened
    Jacobian factor R H at the truth, with R its own square-root information
    or ``acoustic_sqrt_information(term)`` (3, 3). Terms without an eigenray
    at the truth are left out (counted).
    """
    linear = rest.linearize(truth)
    inactive = 0
    unit = gtsam.noiseModel.Unit.Create(3)
    for term in terms:
        keys, _, blocks, ok = _term_at(term, truth)
        if not ok:
            inactive += 1
            continue
        root = (
            term.sqrt_information
            if acoustic_sqrt_information is None
            else (acoustic_sqrt_information(term))
        )
        args = []
        for key, h in zip(keys, blocks, strict=True):
            args.extend([key, root @ np.asarray(h, dtype=float)])
        linear.push_back(gtsam.JacobianFactor(*args, np.zeros(3), unit))
    return linear, inactive


def _marginal_function(linear: gtsam.GaussianFactorGraph, truth: gtsam.Values, dense: bool):
    """key -> marginal covariance: GTSAM's sparse marginals, or the dense inverse of the Hessian.

    The dense inverse (pseudo-inverse) is also the fallback where the sparse
    Cholesky fails.
    """
    if not dense:
        try:
            marginals = gtsam.Marginals(linear, truth)
            return lambda key: np.asarray(marginals.marginalCovariance(key))
        except RuntimeError as exc:
            log_.warning("posterior_crb: sparse marginals failed (%s); dense inverse", exc)
    keys = list(truth.keys())
    ordering = gtsam.Ordering()
    for key in keys:
        ordering.push_back(key)
    info, _ = linear.hessian(ordering)
    cov = np.linalg.pinv(info)
    start, offsets = 0, {}
    for key in keys:
        dim = truth.atVector(key).size
        offsets[key] = (start, start + dim)
        start += dim
    return lambda key: cov[slice(*offsets[key]), slice(*offsets[key])]


def _summary(pos_cov, bias_cov, contact_cov, ssp_var, ssp_floor) -> dict:
    k = pos_cov.shape[0]

    def root(x):
        return float(np.sqrt(x)) if np.isfinite(x) else float("nan")

    tr_pos = np.trace(pos_cov, axis1=1, axis2=2)
    horiz = pos_cov[:, 0, 0] + pos_cov[:, 1, 1]
    tr_bias = np.trace(bias_cov, axis1=1, axis2=2)
    out = {
        "position_rmse_m": root(np.mean(tr_pos)),
        "position_horizontal_rmse_m": root(np.mean(horiz)),
        "position_depth_rmse_m": root(np.mean(pos_cov[:, 2, 2])),
        "position_final_error_m": root(tr_pos[k - 1]),
        "position_final_horizontal_error_m": root(horiz[k - 1]),
        "bias_rmse_mps": root(np.mean(tr_bias)),
        "bias_final_error_mps": root(tr_bias[k - 1]),
    }
    if contact_cov.shape[0]:
        out["contact_horizontal_rmse_m"] = root(
            np.mean(contact_cov[:, 0, 0] + contact_cov[:, 1, 1])
        )
        out["contact_depth_rmse_m"] = root(np.mean(contact_cov[:, 2, 2]))
    else:
        out["contact_horizontal_rmse_m"] = out["contact_depth_rmse_m"] = float("nan")
    every_var = np.concatenate(ssp_var) if ssp_var else np.zeros(0)
    every_floor = np.concatenate(ssp_floor) if ssp_floor else np.zeros(0)
    if every_var.size:
        out["ssp_rms_mps"] = root(np.mean(every_var + every_floor**2))
        last = ssp_var[-1].size and np.mean(ssp_var[-1] + ssp_floor[-1] ** 2)
        out["ssp_final_rms_mps"] = root(last) if ssp_var[-1].size else float("nan")
    else:
        out["ssp_rms_mps"] = out["ssp_final_rms_mps"] = float("nan")
    return out


def _bound(name, linear, truth, log, contacts, columns, eof_truth_of, dense) -> PosteriorBound:
    marginal = _marginal_function(linear, truth, dense)
    n_ping = len(log.pings)
    pos_cov = np.array([marginal(X(k)) for k in range(n_ping)])
    bias_cov = np.array([marginal(B(k)) for k in range(n_ping)])
    js = sorted(contacts)
    tc = log.truth.contacts
    contact_id = np.array([int(tc.contact_id[contacts[j]]) for j in js], dtype=int)
    contact_cov = np.array([marginal(L(j)) for j in js]).reshape(-1, 3, 3)
    eof_cov = {}
    for e in eof_truth_of:
        eof_cov[e] = marginal(A(e))
    ssp_var, ssp_floor, ssp_sigma = [], [], []
    for e, basis, col, c_true in columns:
        if basis is None or e not in eof_cov:
            ssp_sigma.append(np.zeros(0))
            continue
        jac = basis.speed_jacobian()[col]
        var = np.maximum(np.einsum("mk,kl,ml->m", jac, eof_cov[e], jac), 0.0)
        floor = (basis.speed(eof_truth_of[e]) - c_true)[col]
        ssp_var.append(var)
        ssp_floor.append(floor)
        ssp_sigma.append(np.sqrt(var))
    summary = _summary(pos_cov, bias_cov, contact_cov, ssp_var, ssp_floor)
    return PosteriorBound(
        noise=name,
        position_cov_m2=pos_cov,
        bias_cov=bias_cov,
        contact_id=contact_id,
        contact_cov_m2=contact_cov,
        eof_cov=[eof_cov[e] for e in sorted(eof_cov)],
        ssp_sigma_mps=ssp_sigma,
        sqrt_crb=summary,
    )


def _gaussian(config: SmootherConfig) -> SmootherConfig:
    return dataclasses.replace(config, huber_k=None)


def _true_config(config: SmootherConfig, roughness_m: float) -> SmootherConfig:
    seabed = dataclasses.replace(
        config.seabed,
        roughness_m=roughness_m,
        contact_sigma_m=None if config.seabed.contact_sigma_m is None else roughness_m,
    )
    ssp = dataclasses.replace(config.ssp, representation_error=False)
    return dataclasses.replace(config, huber_k=None, seabed=seabed, ssp=ssp)


def _build(log: MissionLog, config: SmootherConfig):
    builder = GraphBuilder(log.without_truth(), config, acoustic_factors=False)
    rest, values, terms = build_batch(builder)
    return builder, rest, values, terms


def posterior_crb(
    log_with_truth: MissionLog,
    config: SmootherConfig | None = None,
    *,
    noise: tuple[str, ...] = ("model", "true"),
    true_noise: TrueNoise | None = None,
    dense: bool = False,
) -> CrbResult:
    """The posterior CRB of the batch smoother's graph of a simulated log, at the truth.

    Parameters
    ----------
    log_with_truth : MissionLog
        A simulated log (with ``truth``); it is screened as the smoother
        screens it, the truth realigned.
    config : SmootherConfig, optional
        The smoother's configuration whose graph is bounded [defaults].
    noise : tuple of str
        Which bounds: "model" (the factors' own noise) and/or "true" (the
        simulator's, :data:`TRUE_NOISE_NOTES`).
    true_noise : TrueNoise, optional
        Options of the true-noise graph [defaults].
    dense : bool
        Invert the dense Hessian instead of GTSAM's sparse marginals (small
        graphs; a check of the sparse path) [False].

    Returns
    -------
    CrbResult
        ``bounds[name].sqrt_crb`` holds √CRB per quantity, keyed like
        :func:`~graphslam.backend.metrics.metrics`.

    Raises
    ------
    ValueError
        Without truth, or for an unknown noise name.
    """
    if log_with_truth.truth is None:
        raise ValueError("posterior_crb: the log has no truth (log_with_truth.truth is None)")
    bad = sorted(set(noise) - {"model", "true"})
    if bad:
        raise ValueError(f"posterior_crb: noise {bad[0]!r} is unknown (model, true)")
    config = config or SmootherConfig()
    true_noise = true_noise or TrueNoise()
    log = screen(log_with_truth)[0]  # the rows the builder keeps, the truth realigned
    builder, rest, values, terms = _build(log, _gaussian(config))
    truth, contacts, planes, residuals, columns = truth_values(builder, log, values, terms)
    roughness = true_noise.seabed_roughness_m
    if roughness is None:
        roughness = float(np.sqrt(np.mean(residuals**2))) if residuals.size else 0.0
    roughness = max(float(roughness), MIN_ROUGHNESS_M)
    eof_truth_of = {
        e: truth.atVector(A(e))
        for e in range(builder.n_epochs())
        if builder.model_of(e).n_coefficients
    }
    bounds: dict[str, PosteriorBound] = {}
    inactive = {}
    if "model" in noise:
        linear, inactive["model"] = information_graph(rest, terms, truth)
        bounds["model"] = _bound(
            "model", linear, truth, log, contacts, columns, eof_truth_of, dense
        )
    if "true" in noise:
        t_builder, t_rest, t_values, t_terms = _build(log, _true_config(config, roughness))
        if set(t_values.keys()) != set(values.keys()) or len(t_terms) != len(terms):
            raise RuntimeError(
                "posterior_crb: the true-noise graph has other variables or factors than the "
                "model's (the builder is expected to be deterministic)"
            )
        sigma_heading = builder.figures.sigma_heading_rad if true_noise.heading_in_bearing else 0.0

        def true_root(term):
            a = term.evaluation.arrival
            sig = np.array(
                [
                    a.sigma_time_s,
                    a.sigma_elevation_rad,
                    np.hypot(a.sigma_bearing_rad, sigma_heading),
                ]
            )
            return np.diag(1.0 / sig)

        linear, inactive["true"] = information_graph(t_rest, t_terms, truth, true_root)
        bounds["true"] = _bound("true", linear, truth, log, contacts, columns, eof_truth_of, dense)
    floors = [
        (basis.speed(eof_truth_of[e]) - c_true)[col]
        for e, basis, col, c_true in columns
        if basis is not None and e in eof_truth_of
    ]
    floor = np.concatenate(floors) if floors else np.zeros(0)
    chr_l = gtsam.Symbol(L(0)).chr()
    n_contact_vars = sum(1 for key in values.keys() if gtsam.Symbol(key).chr() == chr_l)
    info = {
        "seabed_roughness_m": roughness,
        "seabed_residual_max_m": float(np.abs(residuals).max()) if residuals.size else 0.0,
        "ssp_representation_rms_mps": float(np.sqrt(np.mean(floor**2))) if floor.size else 0.0,
        "n_acoustic": len(terms),
        "n_acoustic_inactive": inactive,
        "contacts_without_truth": n_contact_vars - len(contacts),
        "n_variables": int(values.size()),
        "n_patches": len(planes),
        "n_epochs": builder.n_epochs(),
    }
    return CrbResult(bounds=bounds, truth=truth, info=info)


# ---------------------------------------------------------------------------
# which factors pull the estimate away from the truth
# ---------------------------------------------------------------------------

#: Factor groups of :func:`truth_pull`, by factor class and the letters of its variables.
FACTOR_GROUPS: Mapping[str, str] = {
    "LinearContainerFactor:xxb": "ins_odometry",
    "BetweenFactorVector:bb": "bias_walk",
    "PriorFactorVector:b": "bias_prior",
    "LinearContainerFactor:x": "fix_and_depth",
    "CustomFactor:xa": "velocimeter",
    "CustomFactor:x": "velocimeter",
    "CustomFactor:xsa": "seabed",
    "CustomFactor:xs": "seabed",
    "CustomFactor:ls": "on_seabed",
    "BetweenFactorVector:xl": "contact_prior",
    "PriorFactorVector:a": "eof_prior",
    "BetweenFactorVector:aa": "eof_walk",
    "LinearContainerFactor:aa": "eof_crossing",
    "PriorFactorVector:s": "seabed_prior",
}

#: The quantities a pull is measured in (names of :func:`metrics.metrics`).
PULL_QUANTITIES = ("ssp_rms_mps", "contact_depth_rmse_m", "position_rmse_m")


@dataclass(frozen=True, kw_only=True, eq=False)
class TruthPull:
    """:func:`truth_pull`'s answer.

    Attributes
    ----------
    groups : dict
        Per factor group (:data:`FACTOR_GROUPS`' names, "acoustic", or
        "Class:letters" for others), the size of its part of the step, per
        quantity of :data:`PULL_QUANTITIES`.
    total : dict
        The same for the whole step.
    sqrt_crb : dict
        The model's √CRB of the same quantities (the size the step has, on
        average, when every factor's noise is what it says).
    eof_mahalanobis : float
        δaᵀ P⁻¹ δa of the step's EOF part summed over epochs, P the bound of
        the coefficients; its expectation is ``eof_dof`` when the model holds.
    eof_dof : int
    group_eof_mahalanobis : dict
        The same of each group's part alone (not additive: the parts are
        correlated), a ranking of which factors pull the profile.
    """

    groups: dict
    total: dict
    sqrt_crb: dict
    eof_mahalanobis: float
    eof_dof: int
    group_eof_mahalanobis: dict


def _group_name(factor) -> str:
    letters = "".join(chr(gtsam.Symbol(k).chr()) for k in factor.keys())
    name = f"{type(factor).__name__}:{letters}"
    return FACTOR_GROUPS.get(name, name)


def truth_pull(log_with_truth: MissionLog, config: SmootherConfig | None = None) -> TruthPull:
    """The Gauss–Newton step from the truth, and each factor group's part of it.

    The batch smoother's graph with its own (Gaussian) noise, linearized at
    the truth of every variable (:func:`truth_values`), with each factor's
    residual there: δ = H⁻¹ Σ_g J_gᵀ r_g is the step the smoother takes from
    the truth, and δ_g = H⁻¹ J_gᵀ r_g the part group g pulls. Where every
    factor's noise is what it says, δ ~ N(0, H⁻¹): the step is the size of
    the bound and ``eof_mahalanobis`` about ``eof_dof``. A group whose part
    is larger than the bound pulls the estimate from the truth with an error
    its noise model does not cover (a bias, or correlated errors counted as
    independent). Sizes are measured as the metrics measure errors: the
    SSP's RMS over the insonified column of every ping, the RMS of the
    contacts' depths, the RMS over pings of the 3-D position.
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    if log_with_truth.truth is None:
        raise ValueError("truth_pull: the log has no truth (log_with_truth.truth is None)")
    config = config or SmootherConfig()
    log = screen(log_with_truth)[0]
    builder, rest, values, terms = _build(log, _gaussian(config))
    truth, contacts, _, _, columns = truth_values(builder, log, values, terms)
    offset, n = {}, 0
    for key in truth.keys():
        offset[key] = n
        n += truth.atVector(key).size
    rows: dict[str, list] = {}

    def add(group, keys, blocks, rhs):
        m = np.asarray(rhs).size
        pairs = zip(keys, blocks, strict=True)
        cols = np.concatenate([offset[k] + np.arange(b.shape[1]) for k, b in pairs])
        vals = np.concatenate([np.asarray(b, float) for b in blocks], axis=1)
        mat = sparse.csr_matrix(
            (vals.ravel(), (np.repeat(np.arange(m), cols.size), np.tile(cols, m))), shape=(m, n)
        )
        rows.setdefault(group, []).append((mat, np.asarray(rhs, float)))

    for i in range(rest.size()):
        factor = rest.at(i)
        if factor is None:
            continue
        lin = factor.linearize(truth)
        if not isinstance(lin, gtsam.JacobianFactor):
            lin = gtsam.JacobianFactor(lin)
        mat, rhs = lin.jacobian()
        blocks, col = [], 0
        for key in lin.keys():
            dim = truth.atVector(key).size
            blocks.append(mat[:, col : col + dim])
            col += dim
        add(_group_name(factor), list(lin.keys()), blocks, rhs)
    for term in terms:
        keys, err, jacs, ok = _term_at(term, truth)
        if not ok:
            continue
        root = term.sqrt_information
        blocks = [root @ np.asarray(h, float) for h in jacs]
        add("acoustic", keys, blocks, -root @ np.asarray(err, float))
    hessian = sparse.csc_matrix((n, n))
    gradients = {}
    for group, parts in rows.items():
        jac = sparse.vstack([m for m, _ in parts]).tocsc()
        rhs = np.concatenate([r for _, r in parts])
        hessian = hessian + jac.T @ jac
        gradients[group] = jac.T @ rhs
    solve = splu(hessian.tocsc()).solve
    steps = {g: solve(v) for g, v in gradients.items()}
    total = np.sum(list(steps.values()), axis=0)

    epochs = sorted(e for e in range(builder.n_epochs()) if builder.model_of(e).n_coefficients)
    eof_slices = {e: slice(offset[A(e)], offset[A(e)] + builder.model_of(e).n_coefficients)
                  for e in epochs}  # fmt: skip
    eof_cov = {}
    for e, sl in eof_slices.items():
        unit = np.zeros((n, sl.stop - sl.start))
        unit[sl, :] = np.eye(sl.stop - sl.start)
        eof_cov[e] = solve(unit)[sl, :]
    js = sorted(contacts)
    z_index = [offset[L(j)] + 2 for j in js]
    x_slices = [slice(offset[X(k)], offset[X(k)] + 3) for k in range(len(log.pings))]

    def sizes(step) -> dict:
        ssp = [
            (basis.speed_jacobian()[col] @ step[eof_slices[e]]) ** 2
            for e, basis, col, _ in columns
            if basis is not None and e in eof_slices
        ]
        every = np.concatenate(ssp) if ssp else np.zeros(0)
        pos = np.array([step[s] @ step[s] for s in x_slices])
        return {
            "ssp_rms_mps": float(np.sqrt(np.mean(every))) if every.size else float("nan"),
            "contact_depth_rmse_m": float(np.sqrt(np.mean(step[z_index] ** 2)))
            if js
            else float("nan"),
            "position_rmse_m": float(np.sqrt(np.mean(pos))),
        }

    def mahalanobis(step) -> float:
        return float(
            sum(step[sl] @ np.linalg.solve(eof_cov[e], step[sl]) for e, sl in eof_slices.items())
        )

    ssp_var = [
        np.sum((basis.speed_jacobian()[col] @ eof_cov[e]) * basis.speed_jacobian()[col], axis=1)
        for e, basis, col, _ in columns
        if basis is not None and e in eof_slices
    ]
    every_var = np.concatenate(ssp_var) if ssp_var else np.zeros(0)
    z_var = []
    for i in z_index:
        unit = np.zeros(n)
        unit[i] = 1.0
        z_var.append(solve(unit)[i])
    bound = {
        "ssp_rms_mps": float(np.sqrt(np.mean(every_var))) if every_var.size else float("nan"),
        "contact_depth_rmse_m": float(np.sqrt(np.mean(z_var))) if js else float("nan"),
    }
    return TruthPull(
        groups={g: sizes(s) for g, s in steps.items()},
        total=sizes(total),
        sqrt_crb=bound,
        eof_mahalanobis=mahalanobis(total),
        eof_dof=sum(sl.stop - sl.start for sl in eof_slices.values()),
        group_eof_mahalanobis={g: mahalanobis(s) for g, s in steps.items()},
    )
