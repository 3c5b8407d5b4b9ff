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
insonified column (minimum norm: a mode combination the column does not see
stays at the mean); each seabed patch the plane fitted to the true seabed of
the fan cells that fall in it. The square roots of the bound are reported
per quantity under the names of :func:`graphslam.backend.metrics.metrics`,
so an RMSE and its bound sit side by side (``benchmarks/crlb.py``).

Two noise choices for the same graph:

- ``"model"``: the noise the smoother's factors assume (its configuration's
  seabed roughness, representation error, on-seabed σ, …);
- ``"true"``: the noise the simulator draws, where that can be written as a
  factor's noise (:data:`TRUE_NOISE_NOTES` says, factor by factor, what is
  replaced and what stays the model's), the seabed's roughness counted as
  white noise per return;
- ``"true_correlated"``: the same with the roughness as the simulator makes
  it, a fixed random surface correlated over hundreds of metres that
  consecutive fans see again (:class:`SeabedField`: the world's own plane
  waves, their coefficients nuisance variables with the field's Gaussian
  prior, conditioned at the world's anchors, marginalized;
  :func:`whitened_system`, :func:`correlated_marginals`), and
  ``"true_correlated_unanchored"`` without the anchors. These need the world
  that made the log (``world=``), which the log's truth does not carry.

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

#: The bounds that treat the seabed roughness as a correlated surface (:class:`SeabedField`).
CORRELATED_BOUNDS = ("true_correlated", "true_correlated_unanchored")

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
    "seabed_correlated": "seabed roughness as what it is ('true_correlated'): a Gaussian random "
    "surface with the simulator's covariance C(h) = sum a_k^2/2 cos(k.h) over the world's own "
    "plane waves, conditioned to vanish at its anchors as the simulator's field is (nuisance "
    "coefficients of cos/sin of each wave, marginalized), entering every bottom return and "
    "every on-seabed factor through its Jacobian by the seabed depth at its point; white "
    "there only the smooth seabed's misfit about the patch planes (seabed_smooth_misfit_m). "
    "'true_correlated_unanchored': the same without the anchors' conditioning (a stationary "
    "field). The Gaussian has the field's covariance; the simulator's own coefficients have "
    "fixed magnitudes a_k with random phases",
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
class SeabedField:
    """The simulator's seabed roughness as a Gaussian random surface: f(x) = g(x)ᵀ η, η ~ N(0, I).

    The world's roughness is a sum of K frozen plane waves a_k cos(k_k·x + φ_k)
    (:class:`~graphslam.scenarios.transit.WaveField`) conditioned to vanish at
    anchor points. Written f(x) = b(x)ᵀ θ with b(x) = (cos k_k·x, sin k_k·x)
    (2K) and θ = (a_k cos φ_k, −a_k sin φ_k), random phases give θ the
    covariance P = diag(a_k²/2) (twice), whose Gaussian has the field's
    covariance C(h) = Σ a_k²/2 cos(k_k·h). The simulator's conditioning,
    f(x) − C(x − a) C_aa⁺ f(a), is linear in θ: f(x) = b(x)ᵀ T θ with
    T = I − P B_a (B_aᵀ P B_a)⁺ B_aᵀ, so that with η = P^(-1/2) θ,
    g(x)ᵀ = b(x)ᵀ T P^(1/2) and Cov f = g gᵀ, the conditioned covariance.

    Attributes
    ----------
    kx, ky : ndarray, shape (K,)
        Wavenumbers east and north (rad/m).
    variance : ndarray, shape (K,)
        a_k²/2 (m²).
    anchors_m : ndarray, shape (n, 2)
        Points (east, north) where the field is conditioned to vanish (none: stationary).
    """

    kx: np.ndarray
    ky: np.ndarray
    variance: np.ndarray
    anchors_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        for name in ("kx", "ky", "variance"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), float).reshape(-1))
        anchors = np.asarray(self.anchors_m, float).reshape(-1, 2)
        object.__setattr__(self, "anchors_m", anchors)
        if not (self.kx.size == self.ky.size == self.variance.size):
            raise ValueError("SeabedField: kx, ky and variance differ in size")
        if np.any(self.variance < 0.0) or not np.all(np.isfinite(self.variance)):
            raise ValueError("SeabedField: variance must be finite and >= 0")
        root = np.sqrt(np.concatenate([self.variance, self.variance]))
        transform = np.diag(root)
        if anchors.shape[0] and self.variance.size:
            b_a = self._waves(anchors[:, 0], anchors[:, 1]).T  # (2K, n)
            p = root**2
            pb = p[:, None] * b_a
            # The simulator's own cut-off (transit._conditioning_weights' lstsq, rcond 1e-10).
            gain = pb @ np.linalg.pinv(b_a.T @ pb, rcond=1e-10)
            transform = (np.eye(root.size) - gain @ b_a.T) * root[None, :]
        object.__setattr__(self, "_transform", transform)

    @classmethod
    def from_world(cls, world, *, anchors: bool = True) -> SeabedField:
        """The field of a simulated world (:class:`~graphslam.scenarios.transit.SabTransitWorld`
        or any world with a ``roughness`` WaveField and ``roughness_anchors_m()``); a world
        without roughness gives the zero field."""
        wave = getattr(world, "roughness", None)
        if wave is None:
            return cls(kx=np.zeros(0), ky=np.zeros(0), variance=np.zeros(0))
        points = world.roughness_anchors_m() if anchors else np.zeros((0, 2))
        return cls(kx=wave.kx, ky=wave.ky, variance=0.5 * np.asarray(wave.amplitude) ** 2,
                   anchors_m=points)  # fmt: skip

    @property
    def n_nuisance(self) -> int:
        """Size of η (2K)."""
        return 2 * self.variance.size

    def _waves(self, east, north) -> np.ndarray:
        east, north = np.asarray(east, float), np.asarray(north, float)
        arg = east[:, None] * self.kx + north[:, None] * self.ky
        return np.concatenate([np.cos(arg), np.sin(arg)], axis=1)

    def basis(self, east, north) -> np.ndarray:
        """g(x)ᵀ at points (m,): shape (m, 2K); the field there is g η, η ~ N(0, I)."""
        east = np.asarray(east, float).reshape(-1)
        return self._waves(east, np.asarray(north, float).reshape(-1)) @ self._transform

    def covariance(self, east, north) -> np.ndarray:
        """The field's covariance between the points (m, m), conditioned like the world's."""
        g = self.basis(east, north)
        return g @ g.T

    def coefficients_of(self, wave) -> np.ndarray:
        """η of a WaveField drawn with these wavenumbers (its phases), for checks: the
        conditioned field is then ``basis(x) @ η``."""
        a, ph = np.asarray(wave.amplitude, float), np.asarray(wave.phase, float)
        theta = np.concatenate([a * np.cos(ph), -a * np.sin(ph)])
        root = np.sqrt(np.concatenate([self.variance, self.variance]))
        return np.where(root > 0, theta / np.where(root > 0, root, 1.0), 0.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class PosteriorBound:
    """The posterior CRB of one noise choice.

    Attributes
    ----------
    noise : str
        "model", "true", "true_correlated" or "true_correlated_unanchored".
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
    initial guess and not counted), ``n_variables``, ``n_patches``; with a
    correlated bound, ``seabed_smooth_misfit_m`` (the white σ of its seabed
    rows: the RMS of the world's smooth seabed, without roughness, about the
    planes fitted to it per patch), ``seabed_field_mismatch_m`` (the largest
    difference over the fan cells between the true seabed and the smooth one
    plus :class:`SeabedField` at the world's own phases: zero when the field
    is the simulator's), ``n_seabed_rows``, ``n_seabed_nuisance``.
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


#: Singular values of an epoch's column-restricted modes below this fraction of
#: the largest are directions the scored column does not see (a mode living
#: above the vehicle): the truth projection leaves them at the EOF mean (0).
_EOF_TRUTH_RCOND = 1e-3


def _eof_truth(builder: GraphBuilder, columns) -> dict[int, np.ndarray]:
    """Least-squares EOF coefficients of the true profiles of each epoch's pings.

    The fit is over the scored column of each ping only, so a combination of
    modes that (nearly) vanishes there is not determined by the truth; an
    ordinary least-squares solution puts thousands of m/s on it (seed-5.2-revisit,
    one of 20 seeds: a singular value 1e-4 of the largest, a profile of 488 m/s
    outside the column). The minimum-norm solution over the well-determined
    directions (:data:`_EOF_TRUTH_RCOND`) keeps those at the mean, which the
    column's residual hardly notices (0.264 -> 0.279 m/s on that seed).
    """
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
        out[e] = np.linalg.lstsq(mat, rhs, rcond=_EOF_TRUTH_RCOND)[0]
    return out


def _seabed_truth(builder: GraphBuilder, log: MissionLog, depth_m=None):
    """Plane (d0, g_e, g_n) of each patch fitted to the true fan cells in it, and residuals
    (``depth_m``: another depth of the same cells, e.g. the smooth seabed without roughness)."""
    truth = log.truth
    e, n, z = (
        np.asarray(v, dtype=float) for v in (truth.fan_east_m, truth.fan_north_m, truth.fan_depth_m)
    )
    if depth_m is not None:
        z = np.asarray(depth_m, dtype=float)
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


def _jacobian_blocks(factor, values: gtsam.Values):
    """A GTSAM factor's whitened linearization at ``values``: its keys, one Jacobian block
    per key (in the key order) and the right-hand side."""
    lin = factor.linearize(values)
    if not isinstance(lin, gtsam.JacobianFactor):
        lin = gtsam.JacobianFactor(lin)
    mat, rhs = lin.jacobian()
    keys, blocks, col = list(lin.keys()), [], 0
    for key in keys:
        dim = values.atVector(key).size
        blocks.append(mat[:, col : col + dim])
        col += dim
    return keys, blocks, rhs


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


#: Factor groups (:data:`FACTOR_GROUPS`) whose residual is a seabed depth: their noise has
#: the roughness of the seabed at each row's point.
SEABED_GROUPS = ("seabed", "on_seabed")


@dataclass(frozen=True, kw_only=True, eq=False)
class WhitenedSystem:
    """Every factor of a graph linearized at the truth, whitened, stacked: J (rows, n).

    ``seabed_rows``: the rows of :data:`SEABED_GROUPS`' factors; ``seabed_d0`` the
    whitened Jacobian of each by the depth of its patch plane (which is its
    Jacobian by the seabed depth at its point: the residual's noise from a
    seabed δ higher there is −``seabed_d0`` δ); ``seabed_east``, ``seabed_north``
    the point (the plane point a return's residual is measured at, the
    contact's position), read off the plane Jacobian (∂/∂(g_e, g_n) over
    ∂/∂d0 is the point's offset from the patch origin). ``offset`` and
    ``dims``: each key's columns.
    """

    jacobian: object  # scipy.sparse.csr_matrix
    seabed_rows: np.ndarray
    seabed_d0: np.ndarray
    seabed_east: np.ndarray
    seabed_north: np.ndarray
    offset: dict
    dims: dict
    n: int


def whitened_system(
    rest: gtsam.NonlinearFactorGraph,
    terms,
    truth: gtsam.Values,
    builder: GraphBuilder,
    acoustic_sqrt_information=None,
) -> WhitenedSystem:
    """:class:`WhitenedSystem` of ``rest`` and the acoustic ``terms`` at ``truth`` (the
    acoustic rows whitened as in :func:`information_graph`, inactive ones left out)."""
    from scipy import sparse

    offset, dims, n = {}, {}, 0
    for key in truth.keys():
        offset[key], dims[key] = n, truth.atVector(key).size
        n += dims[key]
    origin_of = {p: builder._cell_origin(cell) for cell, p in builder.patches.items()}
    chr_s = gtsam.Symbol(S(0)).chr()
    data, rows_i, cols_i = [], [], []
    seabed_rows, d0s, easts, norths = [], [], [], []
    row0 = 0

    def add(keys, blocks):
        nonlocal row0
        m = blocks[0].shape[0]
        pairs = zip(keys, blocks, strict=True)
        cols = np.concatenate([offset[k] + np.arange(b.shape[1]) for k, b in pairs])
        vals = np.concatenate([np.asarray(b, float) for b in blocks], axis=1)
        data.append(vals.ravel())
        rows_i.append(np.repeat(row0 + np.arange(m), cols.size))
        cols_i.append(np.tile(cols, m))
        row0 += m

    for i in range(rest.size()):
        factor = rest.at(i)
        if factor is None:
            continue
        keys, blocks, _ = _jacobian_blocks(factor, truth)
        if _group_name(factor) in SEABED_GROUPS:
            where = [j for j, k in enumerate(keys) if gtsam.Symbol(k).chr() == chr_s]
            patch = int(gtsam.Symbol(keys[where[0]]).index())
            if patch not in origin_of:
                raise RuntimeError(f"whitened_system: patch {patch} has no cell (retired?)")
            hp = blocks[where[0]]
            d0 = hp[:, 0]
            safe = np.where(d0 != 0.0, d0, 1.0)
            e0, n0 = origin_of[patch]
            seabed_rows.append(row0 + np.arange(blocks[0].shape[0]))
            d0s.append(d0)
            easts.append(np.where(d0 != 0.0, e0 + hp[:, 1] / safe, e0))
            norths.append(np.where(d0 != 0.0, n0 + hp[:, 2] / safe, n0))
        add(keys, blocks)
    for term in terms:
        keys, _, jacs, ok = _term_at(term, truth)
        if not ok:
            continue
        root = term.sqrt_information if acoustic_sqrt_information is None else (
            acoustic_sqrt_information(term)
        )  # fmt: skip
        add(keys, [root @ np.asarray(h, float) for h in jacs])
    cat = (lambda parts: np.concatenate(parts) if parts else np.zeros(0))  # noqa: E731
    jac = sparse.csr_matrix(
        (cat(data), (cat(rows_i).astype(int), cat(cols_i).astype(int))), shape=(row0, n)
    )
    return WhitenedSystem(
        jacobian=jac,
        seabed_rows=cat(seabed_rows).astype(int),
        seabed_d0=cat(d0s),
        seabed_east=cat(easts),
        seabed_north=cat(norths),
        offset=offset,
        dims=dims,
        n=n,
    )


def correlated_marginals(system: WhitenedSystem, seabed: SeabedField, *, full_covariance=False):
    """key -> marginal covariance of the system whose seabed rows also carry the roughness.

    Nuisance form [default]: the seabed rows get the columns G = −d0 g(x)ᵀ of η
    (:class:`SeabedField`), η a prior N(0, I); the Hessian of (θ, η) is
    factored (sparse LU) and each key's block of its inverse is θ's marginal with
    η marginalized. ``full_covariance``: the same by the other formula, dense:
    the seabed rows' whitened noise covariance I + G Gᵀ, information
    J_oᵀ J_o + J_sᵀ (I + G Gᵀ)⁻¹ J_s (a check; small graphs).
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    jac = system.jacobian
    rows = system.seabed_rows
    g = -system.seabed_d0[:, None] * seabed.basis(system.seabed_east, system.seabed_north)
    r = g.shape[1]
    if full_covariance:
        dense = jac.toarray()
        other = np.setdiff1d(np.arange(dense.shape[0]), rows)
        j_o, j_s = dense[other], dense[rows]
        noise = np.eye(rows.size) + g @ g.T
        info = j_o.T @ j_o + j_s.T @ np.linalg.solve(noise, j_s)
        cov = np.linalg.inv(info)
        return lambda key: cov[
            system.offset[key] : system.offset[key] + system.dims[key],
            system.offset[key] : system.offset[key] + system.dims[key],
        ]
    n_rows = jac.shape[0]
    g_full = sparse.csr_matrix(
        (g.ravel(), (np.repeat(rows, r), np.tile(np.arange(r), rows.size))), shape=(n_rows, r)
    )
    top = sparse.hstack([jac, g_full])
    prior = sparse.hstack([sparse.csr_matrix((r, system.n)), sparse.identity(r, format="csr")])
    aug = sparse.vstack([top, prior]).tocsc()
    lu = splu((aug.T @ aug).tocsc())
    total = system.n + r

    def marginal(key):
        start, dim = system.offset[key], system.dims[key]
        unit = np.zeros((total, dim))
        unit[start : start + dim] = np.eye(dim)
        block = lu.solve(unit)[start : start + dim]
        return 0.5 * (block + block.T)

    return marginal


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


def _bound(name, marginal, log, contacts, columns, eof_truth_of) -> PosteriorBound:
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
    world=None,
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
        Which bounds: "model" (the factors' own noise), "true" (the
        simulator's, :data:`TRUE_NOISE_NOTES`, the seabed roughness white),
        "true_correlated" (the same with the roughness the correlated random
        surface it is, conditioned at the world's anchors as the simulator
        does) and "true_correlated_unanchored" (that surface stationary, no
        anchors). The last two need ``world``.
    true_noise : TrueNoise, optional
        Options of the true-noise graph [defaults].
    dense : bool
        Invert the dense Hessian instead of GTSAM's sparse marginals (small
        graphs; a check of the sparse path) [False].
    world : World, optional
        The simulated world that made the log (the log's truth does not carry
        the seabed's roughness field): for a scenario and seed,
        ``load_scenario(name).world_for(seed)``, the world
        :meth:`~graphslam.scenarios.config.Scenario.simulate` draws. Read: its
        ``roughness`` (a WaveField), ``roughness_anchors_m()`` and
        ``smooth_seabed_depth_m`` (:class:`~graphslam.scenarios.transit.SabTransitWorld`);
        a world without ``roughness`` has none.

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
    known = {"model", "true", *CORRELATED_BOUNDS}
    bad = sorted(set(noise) - known)
    if bad:
        raise ValueError(f"posterior_crb: noise {bad[0]!r} is unknown ({', '.join(sorted(known))})")
    correlated = [name for name in CORRELATED_BOUNDS if name in noise]
    if correlated and world is None:
        raise ValueError(
            f"posterior_crb: noise {correlated[0]!r} needs the world that made the log "
            "(world=scenario.world_for(seed)): the log's truth has no roughness field"
        )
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
            "model", _marginal_function(linear, truth, dense), log, contacts, columns,
            eof_truth_of,
        )  # fmt: skip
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

    if "true" in noise:
        t_builder, t_rest, t_values, t_terms = _build(log, _true_config(config, roughness))
        if set(t_values.keys()) != set(values.keys()) or len(t_terms) != len(terms):
            raise RuntimeError(
                "posterior_crb: the true-noise graph has other variables or factors than the "
                "model's (the builder is expected to be deterministic)"
            )
        linear, inactive["true"] = information_graph(t_rest, t_terms, truth, true_root)
        bounds["true"] = _bound(
            "true", _marginal_function(linear, truth, dense), log, contacts, columns, eof_truth_of
        )
    extra_info = {}
    if correlated:
        t = log.truth
        smooth_of = getattr(world, "smooth_seabed_depth_m", None)
        if smooth_of is None or not len(t.fan_east_m):  # no roughness: the seabed itself
            smooth = np.asarray(t.fan_depth_m, float)
        else:
            smooth = smooth_of(t.fan_east_m, t.fan_north_m)
        _, misfit = _seabed_truth(builder, log, smooth)
        white = float(np.sqrt(np.mean(misfit**2))) if misfit.size else 0.0
        white = max(white, MIN_ROUGHNESS_M)
        c_builder, c_rest, c_values, c_terms = _build(log, _true_config(config, white))
        if set(c_values.keys()) != set(values.keys()) or len(c_terms) != len(terms):
            raise RuntimeError("posterior_crb: the correlated graph has other variables than the "
                               "model's (the builder is expected to be deterministic)")  # fmt: skip
        system = whitened_system(c_rest, c_terms, truth, c_builder, true_root)
        for name in correlated:
            field_ = SeabedField.from_world(world, anchors=name == "true_correlated")
            if name == "true_correlated" and len(t.fan_east_m) and field_.n_nuisance:
                rough = field_.basis(t.fan_east_m, t.fan_north_m) @ field_.coefficients_of(
                    world.roughness
                )  # the field as the simulator's world has it, from its own phases
                extra_info["seabed_field_mismatch_m"] = float(
                    np.nanmax(np.abs(np.asarray(t.fan_depth_m) - smooth - rough))
                )
            bounds[name] = _bound(
                name, correlated_marginals(system, field_), log, contacts, columns, eof_truth_of
            )
        extra_info |= {
            "seabed_smooth_misfit_m": white,
            "n_seabed_rows": int(system.seabed_rows.size),
            "n_seabed_nuisance": SeabedField.from_world(world).n_nuisance,
        }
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
    } | extra_info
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
        keys, blocks, rhs = _jacobian_blocks(factor, truth)
        add(_group_name(factor), keys, blocks, rhs)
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
