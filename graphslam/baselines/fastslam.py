"""FastSLAM over the FLS contacts (seed §5.2; Montemerlo et al. 2002, 2003).

A Rao-Blackwellized particle filter: each particle carries a horizontal
path (east, north at every ping), its INS bias β, a Gaussian offset of its
whole path and map (below), and one 3-D EKF per contact it has mapped. The
log is screened first, as the smoother's
(:func:`graphslam.backend.screening.screen`; the report is
``Estimate.info["faults"]``). Per ping:

1. motion: β random-walks (sampled); the position moves by the logged INS
   displacement corrected by β, plus the odometry noise of
   :func:`graphslam.missionlog.pings.displacement_sigmas` (FastSLAM 1.0), or — with
   ``proposal="fastslam2"`` — the position is sampled from the motion
   prior conditioned on the ping's detections of known contacts (the
   FastSLAM 2.0 proposal, linearized at the predicted pose);
2. contacts due start, as the smoother's: ``contact_init_delay_pings``
   after the first detection, at :func:`graphslam.backend.contact_start.start_point`
   with a weak prior, updated in each particle by all stored detections
   (iterated EKF);
3. data association per particle: the sonar's track id when it has one;
   otherwise the contact of largest likelihood among those inside the χ²(3)
   99 % gate, or a new contact (whose likelihood is the gate-boundary value);
   contacts started from single detections are dropped unless confirmed by
   ``association.hits`` hits within ``association.window_pings`` (false alarms);
   ``association.reacquire_after_pings`` does not apply: each particle gates
   at its own sampled path, and a false association costs that particle its
   weight instead of bending a shared track;
4. each contact EKF is updated through the smoother's acoustic factor's
   prediction (:func:`~graphslam.baselines.common.acoustic_errors`: the
   branch nearest the measurement, rays no deeper than that contact), and
   the particle's log-weight grows by the innovation's log-likelihood; a
   particle's contact that stops updating (``restart_after_lost``) starts
   again;
5. a NAV fix weights the particles and updates their offsets (and resets β
   when fixes reset the INS);
6. log-weights are normalised by log-sum-exp; when the effective sample size
   drops below ``resample_threshold`` · N the particles are resampled by the
   low-variance (systematic) scheme.

Depth is not sampled: the depth sensor measures it directly (0.1 m), and
its variance enters the measurement noise through ∂h/∂z_sonar. The SSP is
not per particle either: one Gaussian on the EOF coefficients, shared by
all particles, is updated by the velocimeter (with the basis'
representation error) and is a consider parameter of every contact EKF
(:func:`consider_update`: each contact carries its cross-covariance with
the coefficients, so the profile's error, common to all detections, does
not average out over them). The reason is cost and what the coefficients
depend on: with a shared profile one vectorized eigenray call serves every
particle at once, whereas per-particle coefficients would need one
ray-tracing call per particle and ping; and the coefficients are set
mostly by the profile at and below the array, which no particle's path
changes. What is lost: the contacts do not refine the SSP in FastSLAM
(they do in the EKF, the IMM and the smoother), so its contacts are less
certain where the profile is.

Products: at each ping the moments of the weighted particle mixture —
position (each particle's offset covariance included), β, and each contact
over the particles that hold it (each particle's contact covariance and
offset covariance included, :func:`mixture_moments`) — and in ``info`` the
weighted best path (the weighted mean of the particles' full path
histories at the end, after every resampling: FastSLAM's smoothed track)
and the highest-weight particle's path.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from graphslam.backend.association import GATE_CHI2, NEW_CONTACT_ID, AssociationConfig
from graphslam.backend.config import FixConfig, SspModelConfig, check_parts
from graphslam.backend.contact_start import start_point
from graphslam.backend.estimate import Estimate
from graphslam.backend.screening import screen
from graphslam.baselines.common import (
    LOG_2PI,
    acoustic_errors,
    check_log,
    config_dict,
    filter_faults,
    measurement_cov,
    ssp_model,
    ssp_products,
)
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import SensorFigures, ping_stream
from graphslam.validation import check_config

PROPOSALS = ("fastslam1", "fastslam2")


@dataclass(frozen=True, kw_only=True)
class FastSlamConfig:
    """Options of FastSLAM (defaults in brackets).

    Parameters
    ----------
    n_particles : int
        Number of particles [100].
    seed : int
        Seed of the filter's ``numpy.random.Generator`` [0].
    proposal : str
        "fastslam1" (motion-model proposal) or "fastslam2" (proposal
        conditioned on the ping's detections) ["fastslam1"].
    resample_threshold : float
        Resample when ESS < this fraction of N [0.5].
    ssp : SspModelConfig
        The SSP model, the smoother's part (the representation error enters
        the velocimeter's and every contact update's noise).
    fixes : FixConfig
        NAV fixes (window, β reset), the smoother's part.
    association : AssociationConfig
        Association and contact confirmation, the smoother's part: a
        contact started from a detection without track id is kept only if
        it has ``association.hits`` hits within ``association.window_pings``
        pings (its ``radius_m`` is the EKF's and the smoother's tentative
        radius; FastSLAM starts contacts per particle, see below).
    initial_bias_sigma_mps : float
        Prior 1σ of β (m/s) [0.05].
    association_radius_m : float
        Only contacts within this horizontal distance (m) of a detection's
        inversion are tried for association (a cheap pre-gate before the
        Mahalanobis gate) [100].
    new_contact_separation_m : float
        A detection without track id that fails the gate starts a new contact
        only if its inversion is farther than this (m) from every contact of
        the particle; otherwise it counts as an unexplained return (weight at
        the gate boundary, no update) [20]. Without it a particle whose β is
        off starts duplicates of the contacts it sees.
    outlier_nis : float
        A contact update with a larger NIS is skipped (its weight is the
        gate-boundary value) [100].
    contact_prior_sigma_m, contact_init_delay_pings
        A contact starts as the smoother's: ``contact_init_delay_pings`` pings
        after its first detection [2], at the candidate of
        :func:`~graphslam.backend.contact_start.start_point` that fits its
        stored detections best, with a prior of this 1σ (m) [300] updated by
        them (each particle's contact EKF, iterated).
    restart_after_lost : int or None
        A particle's contact whose last this many detections could not
        update it (no eigenray at its estimate, or NIS above
        ``outlier_nis``) is dropped from that particle and starts again from
        the next detection [3]; None: never.
    """

    n_particles: int = 100
    seed: int = 0
    proposal: str = "fastslam1"
    resample_threshold: float = 0.5
    ssp: SspModelConfig = field(default_factory=SspModelConfig)
    fixes: FixConfig = field(default_factory=FixConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    initial_bias_sigma_mps: float = 0.05
    association_radius_m: float = 100.0
    new_contact_separation_m: float = 20.0
    outlier_nis: float = 100.0
    contact_prior_sigma_m: float = 300.0
    contact_init_delay_pings: int = 2
    restart_after_lost: int | None = 3

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "initial_bias_sigma_mps",
                "association_radius_m",
                "new_contact_separation_m",
                "outlier_nis",
                "contact_prior_sigma_m",
            ),
            probability=("resample_threshold",),
            integer_min={
                "n_particles": 1,
                "seed": 0,
                "contact_init_delay_pings": 0,
                "restart_after_lost": 1,
            },
        )
        check_parts(self)
        if self.proposal not in PROPOSALS:
            raise ValueError(
                f"FastSlamConfig.proposal = {self.proposal!r}; expected one of {PROPOSALS}"
            )


# ---------------------------------------------------------------------------
# weights and resampling
# ---------------------------------------------------------------------------


def normalize_log_weights(log_w) -> np.ndarray:
    """Normalised log-weights (log-sum-exp): exp of the result sums to 1.

    Robust to any finite values (−1e6 and 0 together); -inf entries stay -inf;
    all -inf gives uniform weights.

    >>> np.exp(normalize_log_weights([-1e6, 0.0])).round(6).tolist()
    [0.0, 1.0]
    """
    lw = np.asarray(log_w, dtype=float)
    if not np.any(np.isfinite(lw)):
        return np.full(lw.shape, -math.log(lw.size))
    # Shift by the largest first: logsumexp(1e308, 1e308) rounds to 1e308 and loses log 2.
    lw = lw - np.max(lw)
    return lw - math.log(float(np.sum(np.exp(lw))))


def effective_sample_size(log_w) -> float:
    """ESS = 1 / Σ w_i² of the normalised weights (N for equal weights, 1 for one)."""
    w = np.exp(normalize_log_weights(log_w))
    return float(1.0 / np.sum(w * w))


def low_variance_resample(log_w, rng: np.random.Generator) -> np.ndarray:
    """Indices of the survivors by low-variance (systematic) resampling.

    One uniform draw u ~ U[0, 1/N) and the N points u + i/N on the
    cumulative weights (Thrun, Burgard and Fox 2005, Table 4.4): particle i
    gets either ⌊N w_i⌋ or ⌈N w_i⌉ copies, the least variance of any
    unbiased scheme.
    """
    w = np.exp(normalize_log_weights(log_w))
    n = w.size
    points = (rng.random() + np.arange(n)) / n
    cdf = np.cumsum(w)
    cdf[-1] = 1.0
    return np.minimum(np.searchsorted(cdf, points, side="right"), n - 1)


# ---------------------------------------------------------------------------
# batched contact EKF
# ---------------------------------------------------------------------------


def innovation_cov(P, C, hl, ha, a_cov, R):
    """S = H_L P H_Lᵀ + H_L C H_aᵀ + H_a Cᵀ H_Lᵀ + H_a P_a H_aᵀ + R, batched over M rows.

    The innovation covariance of a detection of a contact with covariance
    P (M, 3, 3) and cross-covariance C (M, 3, k) with the shared EOF
    coefficients (covariance ``a_cov`` (k, k)); H_L (M, 3, 3), H_a (M, 3, k).
    """
    hlt = np.swapaxes(hl, 1, 2)
    cross = hl @ C @ np.swapaxes(ha, 1, 2)
    S = hl @ P @ hlt + cross + np.swapaxes(cross, 1, 2) + ha @ a_cov @ np.swapaxes(ha, 1, 2) + R
    return 0.5 * (S + np.swapaxes(S, 1, 2))


def consider_update(m, P, C, nu, hl, ha, a_cov, R):
    """Batched Schmidt–Kalman update of M contact EKFs that share the EOF coefficients.

    The coefficients a are a consider parameter of every contact EKF: their
    error enters each detection (∂h/∂a), is common to all detections, and
    is carried through each contact's cross-covariance C = cov(L, a), but
    contacts do not update a (it is one Gaussian shared by all particles;
    the velocimeter updates it). Gain K = (P H_Lᵀ + C H_aᵀ) S⁻¹ on the
    contact only; P and C from the Joseph form of the joint (L, a)
    covariance with the gain [K; 0], valid for any gain (Schmidt 1966;
    Simon 2006, §7.5). Counting the shared profile's error as white noise
    per detection instead lets it average out over repeated detections and
    makes the contacts overconfident wherever the profile is uncertain.

    Returns ``(m, P, C, log N(ν; 0, S), d²)``.
    """
    k = a_cov.shape[0]
    S = innovation_cov(P, C, hl, ha, a_cov, R)
    n = m.shape[0]
    joint = np.zeros((n, 3 + k, 3 + k))
    joint[:, :3, :3] = P
    joint[:, :3, 3:] = C
    joint[:, 3:, :3] = np.swapaxes(C, 1, 2)
    joint[:, 3:, 3:] = a_cov
    H = np.concatenate([hl, ha], axis=2)
    PHt = joint[:, :3] @ np.swapaxes(H, 1, 2)  # (P H_Lᵀ + C H_aᵀ), (M, 3, 3)
    K = np.zeros((n, 3 + k, 3))
    K[:, :3] = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, 1, 2)), 1, 2)
    IKH = np.eye(3 + k) - K @ H
    new = IKH @ joint @ np.swapaxes(IKH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
    new = 0.5 * (new + np.swapaxes(new, 1, 2))
    d2 = np.einsum("mi,mi->m", nu, np.linalg.solve(S, nu[..., None])[..., 0])
    ll = -0.5 * (d2 + np.linalg.slogdet(S)[1] + 3 * LOG_2PI)
    return m + np.einsum("mij,mj->mi", K[:, :3], nu), new[:, :3, :3], new[:, :3, 3:], ll, d2


def proposal_update(info, vec, hx, S, nu):
    """One detection's step of the FastSLAM 2.0 pose proposal, in information form, batched.

    The proposal over the pose offset δ from the predicted pose is
    N(Λ⁻¹ η, Λ⁻¹), starting from the motion prior (Λ = Σ_m⁻¹, η = 0); a
    detection linearized at the predicted pose, ν ≈ H_x δ + w with
    w ~ N(0, S) (S = H_L P_L H_Lᵀ + R: the contact's and the sonar's
    uncertainty), adds H_xᵀ S⁻¹ H_x to Λ and H_xᵀ S⁻¹ ν to η (Montemerlo et
    al. 2003, eq. 9–10). The particle's weight grows by the predictive
    likelihood N(ν − H_x μ; 0, S + H_x Λ⁻¹ H_xᵀ) under the proposal so far,
    so that sequential detections multiply to the joint likelihood.

    Parameters
    ----------
    info : ndarray, shape (M, 2, 2)
    vec : ndarray, shape (M, 2)
    hx : ndarray, shape (M, 3, 2)
        d(τ, θ, φ)/d(sonar east, north).
    S : ndarray, shape (M, 3, 3)
    nu : ndarray, shape (M, 3)

    Returns
    -------
    info, vec : the updated information matrix and vector
    log_likelihood, d2 : ndarray, shape (M,)
    """
    cov_now = np.linalg.inv(info)
    mean_now = np.einsum("mij,mj->mi", cov_now, vec)
    nu_eff = nu - np.einsum("mij,mj->mi", hx, mean_now)
    st = S + hx @ cov_now @ np.swapaxes(hx, 1, 2)
    d2 = np.einsum("mi,mi->m", nu_eff, np.linalg.solve(st, nu_eff[..., None])[..., 0])
    ll = -0.5 * (d2 + np.linalg.slogdet(st)[1] + 3 * LOG_2PI)
    hxt_si = np.swapaxes(hx, 1, 2) @ np.linalg.inv(S)
    return info + hxt_si @ hx, vec + np.einsum("mij,mj->mi", hxt_si, nu), ll, d2


def mixture_moments(weights, means, covs=None):
    """Mean and covariance of a weighted mixture of Gaussians (or of point masses).

    μ̄ = Σ w_i μ_i and P̄ = Σ w_i (P_i + (μ_i − μ̄)(μ_i − μ̄)ᵀ): the moments of
    the particle cloud, each particle's own covariance included. Reporting
    one particle's P_i, or the spread alone, understates the uncertainty.

    Parameters
    ----------
    weights : array_like, shape (N,)
        Normalised weights (sum 1).
    means : array_like, shape (N, d)
    covs : array_like, shape (N, d, d) or (d, d), optional
        Each component's covariance (one for all); None: point masses.

    Returns
    -------
    mean : ndarray, shape (d,)
    cov : ndarray, shape (d, d)

    Examples
    --------
    >>> m, P = mixture_moments([0.5, 0.5], [[0.0], [2.0]], [[[1.0]], [[3.0]]])
    >>> m.tolist(), P.tolist()
    ([1.0], [[3.0]])
    """
    w = np.asarray(weights, dtype=float)
    mu = np.asarray(means, dtype=float)
    mean = w @ mu
    d = mu - mean
    cov = np.einsum("i,ij,ik->jk", w, d, d)
    if covs is not None:
        c = np.asarray(covs, dtype=float)
        cov = cov + (np.einsum("i,ijk->jk", w, c) if c.ndim == 3 else c * w.sum())
    return mean, 0.5 * (cov + cov.T)


class _Particles:
    """All particles' state as arrays (N particles, J contact slots).

    ``xy`` and the contact means ``cm`` are in each particle's own frame:
    its absolute position is ``xy + g_mean``, the offset of its whole path
    and map, Gaussian with mean ``g_mean`` (per particle) and covariance
    ``g_cov`` (2, 2; the same in every particle, see :class:`FastSlam`).
    """

    def __init__(self, n: int, n_coefficients: int = 0):
        self.n_coefficients = n_coefficients
        self.xy = np.zeros((n, 2))
        self.bias = np.zeros((n, 2))
        self.g_mean = np.zeros((n, 2))
        self.g_cov = np.zeros((2, 2))
        self.log_w = np.full(n, -math.log(n))
        self.cm = np.zeros((n, 0, 3))
        self.cP = np.zeros((n, 0, 3, 3))
        self.cC = np.zeros((n, 0, 3, n_coefficients))  # cov(contact, EOF coefficients)
        self.active = np.zeros((n, 0), dtype=bool)
        self.hits = np.zeros((n, 0), dtype=int)
        self.first = np.zeros((n, 0), dtype=int)
        self.lost = np.zeros((n, 0), dtype=int)

    def add_slot(self) -> int:
        n = self.xy.shape[0]
        self.cm = np.concatenate([self.cm, np.zeros((n, 1, 3))], axis=1)
        self.cP = np.concatenate([self.cP, np.tile(np.eye(3), (n, 1, 1, 1))], axis=1)
        self.cC = np.concatenate([self.cC, np.zeros((n, 1, 3, self.n_coefficients))], axis=1)
        for name, dtype in (("active", bool), ("hits", int), ("first", int), ("lost", int)):
            setattr(
                self, name, np.concatenate([getattr(self, name), np.zeros((n, 1), dtype)], 1)
            )
        return self.cm.shape[1] - 1

    def take(self, idx: np.ndarray) -> None:
        for name in ("xy", "bias", "g_mean", "cm", "cP", "cC", "active", "hits", "first", "lost"):
            setattr(self, name, getattr(self, name)[idx].copy())
        self.log_w = np.full(idx.size, -math.log(idx.size))

    def keep_slots(self, keep: np.ndarray) -> None:
        for name in ("cm", "cP", "cC", "active", "hits", "first", "lost"):
            setattr(self, name, getattr(self, name)[:, keep].copy())


class FastSlam:
    """FastSLAM as an :class:`~graphslam.baselines.contract.Estimator`.

    Consistency: the sonar measures the contacts relative to the vehicle, so
    the particle weights cannot tell a path and map from the same path and
    map shifted; only NAV fixes see absolute position. Sampled, that shift
    (the start fix's uncertainty) is lost to resampling: within a few
    resamplings every particle descends from one or two of the first ones
    (path degeneracy; Bailey, Nieto and Nebot 2006) and the cloud, hence the
    reported covariance, shrinks to a fraction of the fix's σ while the
    error does not (the uniform world of ``tests/test_graph.py`` for 90 s,
    10 seeds, 100 particles: position ANEES 1,051, contacts 11,456). It is
    therefore carried analytically: each particle holds a Gaussian offset of
    its path and map, N(g_mean, g_cov), which NAV fixes update by a Kalman
    step (and weight by its predictive likelihood); g_cov is the same in
    every particle (it depends on no particle's data). Now: 0.77 and 1.06
    there, inside [0.56, 1.57] and [0.67, 1.39]; over 20 seeds of
    sab-transit-segment position 0.668 against [0.675, 1.388] (just below,
    as the EKF's 0.674: the start fix's error, the same draws for every
    method, dominates; dead reckoning 0.758) and contacts 1.59 against
    [0.82, 1.20]. Not consistent by construction there: the contacts
    cannot refine the shared profile, whose error (on some seeds the true
    profile lies 3–5 prior σ out along an EOF) they inherit through the
    velocimeter-updated Gaussian, and each contact EKF linearizes each
    detection once (see :class:`~graphslam.baselines.ekf.AbeEkf`). What the
    particles still sample — the INS bias and odometry noise since the
    start — degenerates with too few particles (30 on the uniform world:
    contacts 1.87) and on long runs between fixes.
    The SSP is one Gaussian shared by all particles (see the module text):
    its reported covariance is that Gaussian's.
    """

    name = "fastslam"

    def __init__(self, config: FastSlamConfig | None = None):
        self.config = config or FastSlamConfig()

    # -- helpers ------------------------------------------------------------------

    def _predict(self, coeff, sonar, contact, arrival):
        """Innovations, Jacobians and noise of one arrival at M (sonar, contact) pairs.

        The prediction is the smoother's acoustic factor's (:func:`acoustic_errors`:
        the branch nearest the measurement, rays no deeper than each contact).
        The noise R adds to the sonar's the depth sensor's variance through
        ∂h/∂z_sonar (depth is not sampled) and the EOF representation error;
        the shared SSP's uncertainty enters through H_a
        (:func:`consider_update`). Returns ``(ν (M, 3), H_L (M, 3, 3), H_xy
        (M, 3, 2), H_a (M, 3, k), R (M, 3, 3), ok (M,))``.
        """
        err, hs, hc, ha, extra, ok = acoustic_errors(
            arrival,
            self._model,
            sonar,
            contact,
            coeff,
            representation=self.config.ssp.representation_error,
        )
        R = measurement_cov(arrival, self._noise.sigma_heading_rad)
        hz = hs[:, :, 2]
        Rm = R[None] + self._noise.sigma_depth_m**2 * np.einsum("mi,mj->mij", hz, hz) + extra
        return -err, hc, hs[:, :, :2], ha, Rm, ok

    def _start_contacts(self, coeff, points, hits):
        """The smoother's contact start in each particle's contact EKF, batched.

        Each of the M particles starts its contact at ``points[i]`` with the
        weak prior N(point, σ² I) (σ = ``contact_prior_sigma_m``, as the
        smoother) and updates it with ``hits``, a list of ``(arrival, sonar
        (M, 3))``: the iterated EKF (Gauss–Newton on the prior and the
        detections; a step that raises a particle's cost or loses an
        eigenray is halved, up to 8 times). The detections' noise is
        stacked: each one's R plus the shared profile's H_a P_a H_aᵀ, whose
        off-diagonal blocks tie the detections together (one profile error
        for all), taken at each iterate. The cross-covariance with the
        coefficients follows from the final gain (:func:`consider_update`).
        Returns ``(mean (M, 3), cov (M, 3, 3), cross-cov (M, 3, k), started
        (M,))``; ``started`` is False where no detection has an eigenray at
        the start.
        """
        m0 = np.asarray(points, dtype=float)
        n, n_hits = m0.shape[0], len(hits)
        k = self._a_cov.shape[0]
        P0 = np.eye(3) * self.config.contact_prior_sigma_m**2

        def linearize(m):
            # Stacked innovations, Jacobians and noise at m. A detection without an
            # eigenray there is left out (the smoother's factor is inactive): zero
            # rows, and a huge variance in place of its noise.
            nu = np.zeros((n, 3 * n_hits))
            hl = np.zeros((n, 3 * n_hits, 3))
            ha = np.zeros((n, 3 * n_hits, k))
            r = np.zeros((n, 3 * n_hits, 3 * n_hits))
            used = np.zeros(n, dtype=int)
            for i, (arrival, sonar) in enumerate(hits):
                e, hc, _, h_a, rm, ok = self._predict(coeff, sonar, m, arrival)
                rows = slice(3 * i, 3 * i + 3)
                nu[:, rows] = np.where(ok[:, None], e, 0.0)
                hl[:, rows] = np.where(ok[:, None, None], hc, 0.0)
                ha[:, rows] = np.where(ok[:, None, None], h_a, 0.0)
                r[:, rows, rows] = np.where(ok[:, None, None], rm, 1e12 * np.eye(3))
                used += ok
            r = r + ha @ self._a_cov @ np.swapaxes(ha, 1, 2)
            d = m - m0
            cost = np.einsum("mi,mi->m", d, d) / P0[0, 0] + np.einsum(
                "mi,mi->m", nu, np.linalg.solve(r, nu[..., None])[..., 0]
            )
            return nu, hl, ha, r, used, cost

        m = m0.copy()
        nu, hl, ha, r, used, j = linearize(m)
        started = used > 0
        live = started.copy()

        def gauss_newton(m, nu, hl, r):
            # x⁺ = x⁻ + K (z − h(x) − H (x⁻ − x)), K = P H_Lᵀ (H_L P H_Lᵀ + R)⁻¹.
            S = hl @ P0 @ np.swapaxes(hl, 1, 2) + r
            K = P0 @ np.swapaxes(np.linalg.solve(S, hl), 1, 2)
            return m0 + np.einsum("mij,mj->mi", K, nu - np.einsum("mij,mj->mi", hl, m0 - m)), K

        for _ in range(20):
            if not live.any():
                break
            target, _ = gauss_newton(m, nu, hl, r)
            step = np.where(live[:, None], target - m, 0.0)
            waiting = live.copy()
            for _ in range(9):
                trial = np.where(waiting[:, None], m + step, m)
                t_nu, t_hl, t_ha, t_r, t_used, t_j = linearize(trial)
                good = waiting & (t_used >= used) & (t_j <= j)
                m[good], nu[good], hl[good] = trial[good], t_nu[good], t_hl[good]
                ha[good], r[good] = t_ha[good], t_r[good]
                used[good], j[good] = t_used[good], t_j[good]
                live &= ~(good & (np.max(np.abs(step), axis=1) < 1e-3))
                waiting &= ~good
                if not waiting.any():
                    break
                step = 0.5 * step
            live &= ~waiting  # no step helped: stop there
        _, K = gauss_newton(m, nu, hl, r)
        IKH = np.eye(3) - K @ hl
        cov = IKH @ P0 @ np.swapaxes(IKH, 1, 2) + K @ r @ np.swapaxes(K, 1, 2)
        cross = -K @ ha @ self._a_cov if k else np.zeros((n, 3, 0))
        return m, 0.5 * (cov + np.swapaxes(cov, 1, 2)), cross, started

    # -- the filter ---------------------------------------------------------------

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        """Run FastSLAM over the log (without its truth); products at every ping.

        The log is screened first, as the smoother's
        (:func:`graphslam.backend.screening.screen`). ``info``: ``faults``
        (the screening report plus what the run saw, as the smoother's),
        ``best_path_m`` (K, 2) the weighted mean of the final particles'
        path histories, ``map_particle_path_m`` (K, 2) the highest-weight
        particle's, ``ess`` (K,) before resampling, ``resampled`` (K,)
        bool, ``contact_history_m`` and ``contact_history_sigma_m`` (K, J, 3)
        (NaN before a contact is held) and counts.
        """
        log, report = screen(log.without_truth())
        check_log(log, "fastslam")
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        model, group = ssp_model(log, cfg.ssp)
        self._model = model
        noise = self._noise = SensorFigures.from_log(log)
        k_eof = model.n_coefficients
        a = np.zeros(k_eof)
        self._a_cov = np.diag(model.basis.prior_variance) if k_eof else np.zeros((0, 0))
        n = cfg.n_particles
        K = len(log.pings)
        parts = _Particles(n, k_eof)
        slot_label: list[int] = []
        slot_of_id: dict[int, int] = {}
        unlabelled_slot: list[bool] = []
        # Contacts seen but not started: id -> [(ping, arrival, INS travel, time, depth)].
        pending: dict[int, list] = {}
        travel = np.zeros(3)  # the logged INS velocity integrated since the first ping
        n_new = 0
        hist_xy = np.zeros((K, n, 2))
        parent = np.zeros((K, n), dtype=int)
        pos = np.zeros((K, 3))
        pos_cov = np.zeros((K, 3, 3))
        bias = np.zeros((K, 2))
        bias_cov = np.zeros((K, 2, 2))
        latency = np.full(K, np.nan)
        ess_hist = np.zeros(K)
        resampled = np.zeros(K, dtype=bool)
        contact_hist: list[dict] = []
        counts = {
            "contact_updates": 0,
            "skipped_no_eigenray": 0,
            "skipped_outlier": 0,
            "contacts_started": 0,
            "contacts_pruned": 0,
            "contacts_restarted": 0,
            "resamplings": 0,
            "nav_fixes_applied": 0,
        }
        used_rows: set[int] = set()  # detections that updated some particle or started a contact
        no_ray_rows: set[int] = set()
        n_unlabelled = 0
        gate_ll = -0.5 * GATE_CHI2  # the new-contact hypothesis sits at the gate
        t_start = time.perf_counter()
        for ping in ping_stream(log, fix_window_s=cfg.fixes.window_s):
            t0 = time.perf_counter()
            k = ping.index
            depth = ping.depth_m if math.isfinite(ping.depth_m) else 0.0
            # -- motion ---------------------------------------------------------------
            motion_var = np.zeros(2)
            if k == 0:
                first = next((f for f in ping.fixes if f.row == 0), None)
                if first is None:
                    e0 = float(np.interp(ping.time_s, log.navfix.time_s, log.navfix.east_m))
                    n0 = float(np.interp(ping.time_s, log.navfix.time_s, log.navfix.north_m))
                    start, s0, lead = np.array([e0, n0]), float(log.navfix.sigma_m[0]), 0.0
                    sigma_b = cfg.initial_bias_sigma_mps
                else:
                    # The first fix carried to the ping: xy + β lead = fix + offset.
                    start, s0, lead = first.position_m, first.sigma_m, first.lead_s
                    sigma_b = (
                        first.reset_sigma_mps(noise, 0.0)
                        if cfg.fixes.resets_bias
                        else cfg.initial_bias_sigma_mps
                    )
                parts.bias = sigma_b * rng.standard_normal((n, 2))
                if first is not None and cfg.fixes.resets_bias and lead == 0.0:
                    parts.bias[:] = 0.0
                # The start fix's σ is the path-and-map offset's (g_cov), not sampled.
                parts.xy = start - parts.bias * lead
                parts.g_cov = np.eye(2) * s0**2
            else:
                dt = ping.dt_s
                sig = noise.displacement_sigmas(dt, ping.ins_sample_interval_s)
                motion_var = sig[:2] ** 2
                parts.xy = parts.xy + ping.odometry_m[:2] - parts.bias * dt
                if cfg.proposal == "fastslam1":
                    parts.xy += sig[:2] * rng.standard_normal((n, 2))
                parts.bias = parts.bias + noise.bias_random_walk_mps_per_sqrt_s * math.sqrt(
                    dt
                ) * rng.standard_normal((n, 2))
            # -- shared SSP: velocimeter ------------------------------------------
            if cfg.ssp.use_velocimeter and k_eof and math.isfinite(ping.speed_mps):
                ssp = model.profile(a)
                z = float(np.clip(depth, ssp.top_m, ssp.bottom_m))
                h = (ssp.interpolation_weights([z]) @ model.speed_jacobian()).reshape(1, k_eof)
                r = noise.sigma_speed_mps**2 + (float(ssp.gradient(z)) * noise.sigma_depth_m) ** 2
                if cfg.ssp.representation_error:
                    r += (
                        float(np.interp(z, model.basis.depth_m, model.basis.residual_sigma_mps))
                        ** 2
                    )
                s = float((h @ self._a_cov @ h.T)[0, 0]) + r
                gain = (self._a_cov @ h.T)[:, 0] / s
                innovation = ping.speed_mps - float(ssp.speed(z))
                a = a + gain * innovation
                # The contacts move with the coefficients they are correlated with:
                # the joint (L, a) update with gain [C hᵀ; P_a hᵀ] / s.
                if parts.cm.shape[1]:
                    c_h = parts.cC @ h[0]  # (N, J, 3)
                    parts.cm += c_h * (innovation / s)
                    parts.cP -= np.einsum("nji,njk->njik", c_h, c_h) / s
                    parts.cC -= np.einsum("nji,k->njik", c_h, h[0] @ self._a_cov) / s
                ikh = np.eye(k_eof) - np.outer(gain, h[0])
                self._a_cov = ikh @ self._a_cov @ ikh.T + r * np.outer(gain, gain)
            coeff = a if k_eof else None
            travel = travel + ping.odometry_m
            # As the smoother's builder: contacts due start before the ping's detections.
            due = (parts, pending, slot_of_id, k, coeff, travel, ping.time_s, counts, used_rows)
            self._start_due(*due)
            w_now = np.exp(normalize_log_weights(parts.log_w))
            # -- detections: association and predictions at the predicted pose ------
            x_pred = parts.xy.copy()
            sonar_pred = np.column_stack([x_pred, np.full(n, depth)])
            sonar_mean = np.append(w_now @ x_pred, depth)
            records = []  # (particle idx, slot, nu, H_L, H_x, H_a, R, contact mean at prediction)
            unexplained_w = []  # (particle idx, arrival): gate-boundary weight, no update
            new_contacts = []  # (particle idx, slot, offset from the sonar, arrival, unlabelled)
            for arrival, did in zip(ping.arrivals, ping.detection_id, strict=True):
                did = int(did)
                fresh = np.zeros(0, dtype=int)
                if did >= 0:
                    if did not in slot_of_id:
                        slot_of_id[did] = parts.add_slot()
                        slot_label.append(did)
                        unlabelled_slot.append(False)
                    j = slot_of_id[did]
                    have = np.flatnonzero(parts.active[:, j])
                    slots = np.full(have.size, j)
                    if not have.size:
                        # Not started anywhere yet: it waits (start_due).
                        pending.setdefault(did, []).append(
                            (k, arrival, travel.copy(), ping.time_s, depth)
                        )
                    else:
                        fresh = np.flatnonzero(~parts.active[:, j])  # lost it: start again
                        offset = self._offset(coeff, sonar_mean, arrival)
                else:
                    n_unlabelled += 1
                    offset = self._offset(coeff, sonar_mean, arrival)
                    have, slots, fresh, unexplained = self._associate(
                        parts, x_pred, offset, depth, arrival, coeff, cfg
                    )
                    if unexplained.size:
                        unexplained_w.append((unexplained, arrival))
                if have.size:
                    cm = parts.cm[have, slots]
                    nu, hl, hx, ha, rm, ok = self._predict(coeff, sonar_pred[have], cm, arrival)
                    counts["skipped_no_eigenray"] += int(np.sum(~ok))
                    lost = parts.lost[have, slots] + ~ok
                    parts.lost[have, slots] = np.where(ok, 0, lost)
                    if np.any(ok):
                        used_rows.add(arrival.row)
                        records.append(
                            (have[ok], slots[ok], nu[ok], hl[ok], hx[ok], ha[ok], rm[ok], cm[ok])
                        )
                    else:
                        no_ray_rows.add(arrival.row)
                if fresh.size and offset is not None:
                    if did >= 0:
                        j_new = slot_of_id[did]
                    else:
                        j_new = parts.add_slot()
                        slot_label.append(NEW_CONTACT_ID + n_new)
                        unlabelled_slot.append(True)
                        n_new += 1
                    new_contacts.append((fresh, j_new, offset, arrival, did < 0))
            # -- FastSLAM 2.0: sample the pose from the measurement-conditioned proposal
            if cfg.proposal == "fastslam2" and k > 0:
                info = np.tile(np.diag(1.0 / motion_var), (n, 1, 1))
                vec = np.zeros((n, 2))
                for idx, slots, nu, hl, hx, ha, rm, _ in records:
                    S = innovation_cov(
                        parts.cP[idx, slots], parts.cC[idx, slots], hl, ha, self._a_cov, rm
                    )
                    new_info, new_vec, ll, d2 = proposal_update(info[idx], vec[idx], hx, S, nu)
                    np.add.at(parts.log_w, idx, np.where(d2 > cfg.outlier_nis, gate_ll, ll))
                    use = d2 <= cfg.outlier_nis
                    np.add.at(info, idx[use], (new_info - info[idx])[use])
                    np.add.at(vec, idx[use], (new_vec - vec[idx])[use])
                cov = np.linalg.inv(info)
                mean = np.einsum("mij,mj->mi", cov, vec)
                chol = np.linalg.cholesky(cov)
                parts.xy = (
                    x_pred + mean + np.einsum("mij,mj->mi", chol, rng.standard_normal((n, 2)))
                )
            # -- contact updates at the sampled pose --------------------------------
            dx = parts.xy - x_pred
            for idx, slots, nu, hl, hx, ha, rm, cm0 in records:
                m_now = parts.cm[idx, slots]
                nu_lin = (
                    nu
                    - np.einsum("mij,mj->mi", hx, dx[idx])
                    - np.einsum("mij,mj->mi", hl, m_now - cm0)
                )
                m_new, P_new, C_new, ll, d2 = consider_update(
                    m_now, parts.cP[idx, slots], parts.cC[idx, slots], nu_lin, hl, ha,
                    self._a_cov, rm,
                )  # fmt: skip
                use = d2 <= cfg.outlier_nis
                counts["skipped_outlier"] += int(np.sum(~use))
                counts["contact_updates"] += int(np.sum(use))
                parts.cm[idx[use], slots[use]] = m_new[use]
                parts.cP[idx[use], slots[use]] = P_new[use]
                parts.cC[idx[use], slots[use]] = C_new[use]
                parts.hits[idx[use], slots[use]] += 1
                parts.lost[idx, slots] = np.where(use, 0, parts.lost[idx, slots] + 1)
                if cfg.proposal == "fastslam1":
                    np.add.at(parts.log_w, idx, np.where(use, ll, gate_ll))
            # -- a contact the estimate has lost (no eigenray, or rejected) starts again
            if cfg.restart_after_lost is not None and parts.lost.size:
                gone = parts.active & (parts.lost >= cfg.restart_after_lost)
                counts["contacts_restarted"] += int(gone.sum())
                parts.active &= ~gone
                parts.lost[gone] = 0
            # -- new contacts -------------------------------------------------------------
            sonar_now = np.column_stack([parts.xy, np.full(n, depth)])
            for idx, j, offset, arrival, unlabelled in new_contacts:
                started = self._start_slot(parts, idx, j, k, coeff, sonar_now[idx] + offset,
                                           [(arrival, sonar_now[idx])])  # fmt: skip
                counts["contacts_started"] += int(started.size)
                if started.size:
                    used_rows.add(arrival.row)
                if unlabelled and started.size:
                    # The new-contact hypothesis' likelihood: the gate boundary of its own S = 2R.
                    R = measurement_cov(arrival, noise.sigma_heading_rad)
                    parts.log_w[started] += gate_ll - 0.5 * (
                        np.linalg.slogdet(2.0 * R)[1] + 3 * LOG_2PI
                    )
            if cfg.contact_init_delay_pings == 0:
                self._start_due(*due)
            for idx, arrival in unexplained_w:
                R = measurement_cov(arrival, noise.sigma_heading_rad)
                parts.log_w[idx] += gate_ll - 0.5 * (np.linalg.slogdet(2.0 * R)[1] + 3 * LOG_2PI)
            # -- NAV fix: weighs the particles and updates their offsets ------------
            # (the first fix placed the cloud at ping 0: not applied twice)
            fixes = [f for f in ping.fixes if not (k == 0 and f.row == 0)]
            # (the first fix placed the cloud at ping 0: counted as applied)
            counts["nav_fixes_applied"] += len(ping.fixes)
            for fix in fixes:
                # The fix carried to the ping by the INS: xy + g + β lead = fix + offset.
                S = parts.g_cov + np.eye(2) * fix.sigma_m**2
                nu = fix.position_m - (parts.xy + parts.g_mean + parts.bias * fix.lead_s)
                d2 = np.einsum("mi,ij,mj->m", nu, np.linalg.inv(S), nu)
                parts.log_w += -0.5 * (d2 + np.linalg.slogdet(S)[1])
                gain = parts.g_cov @ np.linalg.inv(S)
                parts.g_mean = parts.g_mean + nu @ gain.T
                parts.g_cov = parts.g_cov - gain @ parts.g_cov
            if fixes and cfg.fixes.resets_bias:
                # β = 0 at the fix, random-walked since (the nearest fix of the ping).
                nearest = min(fixes, key=lambda f: abs(f.lead_s))
                sigma_b = nearest.reset_sigma_mps(noise, 0.0)
                parts.bias = sigma_b * rng.standard_normal((n, 2)) if sigma_b else 0.0 * parts.bias
            # -- prune unconfirmed contacts started from unlabelled detections -------
            if parts.active.size:
                unl = np.array(unlabelled_slot, dtype=bool)[None, :]
                stale = (
                    unl
                    & parts.active
                    & (parts.hits < cfg.association.hits)
                    & (k - parts.first >= cfg.association.window_pings)
                )
                counts["contacts_pruned"] += int(stale.sum())
                parts.active &= ~stale
                keep = np.flatnonzero(
                    parts.active.any(axis=0) | ~np.array(unlabelled_slot, dtype=bool)
                )
                if keep.size < len(slot_label):
                    parts.keep_slots(keep)
                    slot_label = [slot_label[i] for i in keep]
                    unlabelled_slot = [unlabelled_slot[i] for i in keep]
                    slot_of_id = {
                        c: int(np.flatnonzero(keep == j)[0]) for c, j in slot_of_id.items()
                    }
            # -- products, then resampling -------------------------------------------
            parts.log_w = normalize_log_weights(parts.log_w)
            w = np.exp(parts.log_w)
            mean_xy, cov_xy = mixture_moments(w, parts.xy + parts.g_mean, parts.g_cov)
            pos[k] = [mean_xy[0], mean_xy[1], depth]
            pos_cov[k, :2, :2] = cov_xy
            pos_cov[k, 2, 2] = noise.sigma_depth_m**2
            bias[k], bias_cov[k] = mixture_moments(w, parts.bias)
            contact_hist.append(
                self._contacts(parts, w, slot_label, unlabelled_slot, cfg, as_dict=True)
            )
            ess_hist[k] = effective_sample_size(parts.log_w)
            idx = np.arange(n)
            if ess_hist[k] < cfg.resample_threshold * n:
                idx = low_variance_resample(parts.log_w, rng)
                parts.take(idx)
                resampled[k] = True
                counts["resamplings"] += 1
            parent[k] = idx
            hist_xy[k] = parts.xy
            latency[k] = time.perf_counter() - t0
            if progress is not None:
                progress(1)
        run_time = time.perf_counter() - t_start
        w = np.exp(parts.log_w)
        paths = self._paths(hist_xy, parent) + parts.g_mean[None, :, :]
        best_path = np.einsum("i,kij->kj", w, paths)
        ids, cm, cP = self._contacts(parts, w, slot_label, unlabelled_slot, cfg)
        hist = np.full((K, ids.size, 3), np.nan)
        hist_sig = np.full((K, ids.size, 3), np.nan)
        for k, snap in enumerate(contact_hist):
            for j, c in enumerate(ids):
                if int(c) in snap:
                    hist[k, j], hist_sig[k, j] = snap[int(c)]
        waiting = {hit[1].row for hits in pending.values() for hit in hits}
        det_id = log.detections.detection_id
        labelled_no_ray = {r for r in no_ray_rows - used_rows if det_id[r] >= 0}
        faults = filter_faults(
            report,
            log,
            no_eigenray_rows=labelled_no_ray | waiting,
            n_unassociated=n_unlabelled - int(np.sum(det_id[sorted(used_rows)] < 0)),
            contacts_started=n_new,
        )
        return Estimate(
            method=self.name,
            time_s=log.pings.time_s,
            position_m=pos,
            position_cov_m2=pos_cov,
            bias_mps=bias,
            bias_cov=bias_cov,
            contact_id=ids,
            contact_m=cm,
            contact_cov_m2=cP,
            ssp_epoch_of_ping=np.zeros(K, dtype=int),
            latency_s=latency,
            run_time_s=run_time,
            info={
                "eof_group": group,
                "n_eof_modes": k_eof,
                "n_particles": n,
                "proposal": cfg.proposal,
                "best_path_m": best_path,
                "map_particle_path_m": paths[:, int(np.argmax(w))],
                "ess": ess_hist,
                "resampled": resampled,
                "contact_history_m": hist,
                "contact_history_sigma_m": hist_sig,
                "contacts_waiting": len(pending),
                "faults": faults,
                "config": config_dict(cfg),
                **counts,
            },
            **ssp_products(model, a if k_eof else None, self._a_cov if k_eof else None),
        )

    def _offset(self, coeff, sonar, arrival):
        """Where a detection places a contact, relative to ``sonar`` (the smoother's
        :func:`~graphslam.backend.contact_start.start_point` of it alone), or None."""
        point = start_point(self._model, coeff, [(sonar, arrival)])
        return None if point is None else point - sonar

    def _start_due(
        self, parts, pending, slot_of_id, k, coeff, travel, time_s, counts, used_rows
    ) -> None:
        """Start the waiting contacts whose first detection is ``contact_init_delay_pings`` old
        (:meth:`_start_pending`); one that cannot start waits on."""
        for did in sorted(pending):
            hits = pending[did]
            if k - hits[0][0] < self.config.contact_init_delay_pings:
                continue
            started = self._start_pending(parts, slot_of_id[did], k, coeff, hits, travel, time_s)
            if started.size:
                counts["contacts_started"] += int(started.size)
                used_rows.update(hit[1].row for hit in hits)
                del pending[did]

    def _start_pending(self, parts, j, k, coeff, hits, travel, time_s) -> np.ndarray:
        """Start slot ``j`` in every particle from its stored ``hits``; those started.

        Each particle's sonar at a stored detection is its position now minus
        the INS travel since, corrected by its own β (as the smoother's
        odometry ties the poses). The start point is
        :func:`~graphslam.backend.contact_start.start_point` of the latest
        hit, fitting them all, on the weighted mean of those sonar
        positions; each particle starts at the same offset from its own.
        """
        n = parts.xy.shape[0]
        w = np.exp(normalize_log_weights(parts.log_w))
        then = []
        for _, _, travel_then, t_then, depth_then in hits:
            moved = travel[:2] - travel_then[:2] - parts.bias * (time_s - t_then)
            then.append(np.column_stack([parts.xy - moved, np.full(n, depth_then)]))
        means = [w @ sonar for sonar in then]
        arrivals = [hit[1] for hit in hits]
        point = start_point(self._model, coeff, list(zip(means, arrivals, strict=True)))
        if point is None:
            return np.zeros(0, dtype=int)
        points = then[-1] + (point - means[-1])
        per_hit = list(zip(arrivals, then, strict=True))
        return self._start_slot(parts, np.arange(n), j, k, coeff, points, per_hit)

    def _start_slot(self, parts, idx, j, k, coeff, points, hits) -> np.ndarray:
        """Start slot ``j`` in particles ``idx`` (:meth:`_start_contacts`); those started."""
        mean, cov, cross, ok = self._start_contacts(coeff, points, hits)
        started = idx[ok]
        parts.cm[started, j] = mean[ok]
        parts.cP[started, j] = cov[ok]
        parts.cC[started, j] = cross[ok]
        parts.active[started, j] = True
        parts.hits[started, j] = len(hits)
        parts.first[started, j] = k
        parts.lost[started, j] = 0
        return started

    def _associate(self, parts, x_pred, offset, depth, arrival, coeff, cfg):
        """Per-particle association of a detection without track id.

        ``offset`` is the detection's start point relative to the sonar (None
        when it does not invert). Returns (particles with a gated contact,
        their slots, particles that start a new contact, particles for which
        it is an unexplained return).
        """
        n = parts.xy.shape[0]
        none = np.zeros(0, int)
        if offset is None:
            return none, none, none, none
        if parts.active.shape[1] == 0:
            return none, none, np.arange(n), none
        point = x_pred + offset[:2]
        dist = np.linalg.norm(parts.cm[..., :2] - point[:, None, :], axis=2)
        cand_i, cand_j = np.nonzero(parts.active & (dist < cfg.association_radius_m))
        best_ll = np.full(n, -np.inf)
        best_j = np.full(n, -1)
        if cand_i.size:
            cm = parts.cm[cand_i, cand_j]
            sonar = np.column_stack([x_pred[cand_i], np.full(cand_i.size, depth)])
            nu, hl, _, ha, rm, ok = self._predict(coeff, sonar, cm, arrival)
            S_all = innovation_cov(
                parts.cP[cand_i, cand_j], parts.cC[cand_i, cand_j], hl, ha, self._a_cov, rm
            )
            for m in np.flatnonzero(ok):
                S = S_all[m]
                d2 = float(nu[m] @ np.linalg.solve(S, nu[m]))
                if d2 < GATE_CHI2:
                    ll = -0.5 * (d2 + np.linalg.slogdet(S)[1])
                    if ll > best_ll[cand_i[m]]:
                        best_ll[cand_i[m]], best_j[cand_i[m]] = ll, cand_j[m]
        have = np.flatnonzero(best_j >= 0)
        # A detection that fails the gate but falls close to one of the particle's contacts
        # is an unexplained return of that contact, not a new one: no duplicates.
        near = np.any(parts.active & (dist < cfg.new_contact_separation_m), axis=1)
        fresh = np.flatnonzero((best_j < 0) & ~near)
        unexplained = np.flatnonzero((best_j < 0) & near)
        return have, best_j[have], fresh, unexplained

    @staticmethod
    def _paths(hist_xy, parent):
        """Each final particle's ancestral path (K, N, 2), following the resampling indices."""
        K, n, _ = hist_xy.shape
        paths = np.zeros_like(hist_xy)
        lineage = np.arange(n)
        for k in range(K - 1, -1, -1):
            paths[k] = hist_xy[k][lineage]
            lineage = parent[k][lineage]
        return paths

    @staticmethod
    def _contacts(parts, w, slot_label, unlabelled_slot, cfg, as_dict=False):
        """Contacts held (and confirmed) by at least half the weight: the mixture's moments.

        Over the particles that hold a contact (weights renormalised), each
        with its contact EKF's covariance plus its path-and-map offset's
        (:func:`mixture_moments`).
        """
        ids, means, covs = [], [], []
        unl = np.array(unlabelled_slot, dtype=bool)
        offset_cov = np.zeros((3, 3))
        offset_cov[:2, :2] = parts.g_cov
        offset = np.column_stack([parts.g_mean, np.zeros(parts.g_mean.shape[0])])
        for j, label in enumerate(slot_label):
            held = parts.active[:, j] & (~unl[j] | (parts.hits[:, j] >= cfg.association.hits))
            wj = w * held
            if wj.sum() < 0.5:
                continue
            m, P = mixture_moments(
                wj / wj.sum(), parts.cm[:, j] + offset, parts.cP[:, j] + offset_cov
            )
            ids.append(int(label))
            means.append(m)
            covs.append(P)
        if as_dict:
            return {c: (m, np.sqrt(np.diag(P))) for c, m, P in zip(ids, means, covs, strict=True)}
        return (
            np.array(ids, dtype=int),
            np.array(means).reshape(-1, 3),
            np.array(covs).reshape(-1, 3, 3),
        )

