"""FastSLAM over the FLS contacts (seed §5.2; Montemerlo et al. 2002, 2003).

A Rao-Blackwellized particle filter: each particle carries a horizontal
path (east, north at every ping) and its INS bias β, and one 3-D EKF per
contact it has mapped. Per ping:

1. motion: β random-walks (sampled); the position moves by the logged INS
   displacement corrected by β, plus the odometry noise of
   :func:`graphslam.missionlog.pings.displacement_sigmas` (FastSLAM 1.0), or — with
   ``proposal="fastslam2"`` — the position is sampled from the motion
   prior conditioned on the ping's detections of known contacts (the
   FastSLAM 2.0 proposal, linearized at the predicted pose);
2. data association per particle: the sonar's track id when it has one;
   otherwise the contact of largest likelihood among those inside the χ²(3)
   99 % gate, or a new contact (whose likelihood is the gate-boundary value);
   contacts started from single detections are dropped unless confirmed by
   ``confirm_hits`` hits within ``confirm_window_pings`` (false alarms);
3. each contact EKF is updated (Joseph form) through the shared acoustic
   model (:func:`graphslam.acoustics.measurement.predict_fls`), and the
   particle's log-weight grows by the innovation's log-likelihood;
4. a NAV fix weights the particles (and resets β when fixes reset the INS);
5. log-weights are normalised by log-sum-exp; when the effective sample size
   drops below ``resample_threshold`` · N the particles are resampled by the
   low-variance (systematic) scheme.

Depth is not sampled: the depth sensor measures it directly (0.1 m), and
its variance enters the measurement noise through ∂h/∂z_sonar. The SSP is
not per particle either: one Gaussian on the EOF coefficients, shared by
all particles, is updated by the velocimeter (with the basis'
representation error), and its uncertainty enters each contact update as
measurement noise H_a P_a H_aᵀ. The reason is cost and what the
coefficients depend on: with a shared profile one vectorized eigenray call
serves every particle at once (the sonar sits at the same depth in all of
them), whereas per-particle coefficients would need one ray-tracing call
per particle and ping; and the coefficients are set mostly by the profile
at and below the array, which no particle's path changes. What is lost: the
contacts do not refine the SSP in FastSLAM (they do in the EKF, the IMM and
the smoother).

Products: the filtered weighted mean and covariance of the position and β
at each ping (the track), the contacts as the weighted mixture over the
particles that hold them, and in ``info`` the weighted best path (the
weighted mean of the particles' full path histories at the end, after
every resampling: FastSLAM's smoothed track) and the highest-weight
particle's path.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from graphslam.acoustics.measurement import predict_fls
from graphslam.backend.association import GATE_CHI2, NEW_CONTACT_ID, AssociationConfig
from graphslam.backend.config import FixConfig, SspModelConfig, check_parts
from graphslam.backend.estimate import Estimate
from graphslam.baselines.common import (
    LOG_2PI,
    check_log,
    config_dict,
    invert_arrival,
    measurement_cov,
    profile_for,
    representation_cov,
    ssp_model,
    ssp_products,
)
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import SensorFigures, ping_stream
from graphslam.units import wrap_pi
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

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "initial_bias_sigma_mps",
                "association_radius_m",
                "new_contact_separation_m",
                "outlier_nis",
            ),
            probability=("resample_threshold",),
            integer_min={
                "n_particles": 1,
                "seed": 0,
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


def _kf3(m, P, nu, H, R):
    """Batched 3-D EKF update (Joseph form) of M contacts; returns (m, P, log N(ν; 0, S), d²)."""
    S = H @ P @ np.swapaxes(H, 1, 2) + R
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    PHt = P @ np.swapaxes(H, 1, 2)
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, 1, 2)), 1, 2)
    IKH = np.eye(3) - K @ H
    P_new = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
    d2 = np.einsum("mi,mi->m", nu, np.linalg.solve(S, nu[..., None])[..., 0])
    ll = -0.5 * (d2 + np.linalg.slogdet(S)[1] + 3 * LOG_2PI)
    return m + np.einsum("mij,mj->mi", K, nu), P_new, ll, d2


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


class _Particles:
    """All particles' state as arrays (N particles, J contact slots)."""

    def __init__(self, n: int):
        self.xy = np.zeros((n, 2))
        self.bias = np.zeros((n, 2))
        self.log_w = np.full(n, -math.log(n))
        self.cm = np.zeros((n, 0, 3))
        self.cP = np.zeros((n, 0, 3, 3))
        self.active = np.zeros((n, 0), dtype=bool)
        self.hits = np.zeros((n, 0), dtype=int)
        self.first = np.zeros((n, 0), dtype=int)

    def add_slot(self) -> int:
        n = self.xy.shape[0]
        self.cm = np.concatenate([self.cm, np.zeros((n, 1, 3))], axis=1)
        self.cP = np.concatenate([self.cP, np.tile(np.eye(3), (n, 1, 1, 1))], axis=1)
        self.active = np.concatenate([self.active, np.zeros((n, 1), dtype=bool)], axis=1)
        self.hits = np.concatenate([self.hits, np.zeros((n, 1), dtype=int)], axis=1)
        self.first = np.concatenate([self.first, np.zeros((n, 1), dtype=int)], axis=1)
        return self.cm.shape[1] - 1

    def take(self, idx: np.ndarray) -> None:
        for name in ("xy", "bias", "cm", "cP", "active", "hits", "first"):
            setattr(self, name, getattr(self, name)[idx].copy())
        self.log_w = np.full(idx.size, -math.log(idx.size))

    def keep_slots(self, keep: np.ndarray) -> None:
        for name in ("cm", "cP", "active", "hits", "first"):
            setattr(self, name, getattr(self, name)[:, keep].copy())


class FastSlam:
    """FastSLAM as an :class:`~graphslam.baselines.contract.Estimator`."""

    name = "fastslam"

    def __init__(self, config: FastSlamConfig | None = None):
        self.config = config or FastSlamConfig()

    # -- helpers ------------------------------------------------------------------

    def _predict(self, ssp, jac, depth, rel_e, rel_n, cz, arrival):
        """Batched prediction from a sonar at (0, 0, depth) to contacts at relative positions."""
        # Rays may not go below the deepest contact, nor is the limit above the sonar.
        deepest = max(float(np.max(cz)), float(depth)) if cz.size else ssp.bottom_m
        bottom = float(np.clip(deepest, ssp.top_m, ssp.bottom_m))
        pred = predict_fls(
            ssp,
            sonar_east_m=0.0,
            sonar_north_m=0.0,
            sonar_depth_m=float(np.clip(depth, ssp.top_m, ssp.bottom_m)),
            heading_rad=arrival.heading_rad,
            contact_east_m=rel_e,
            contact_north_m=rel_n,
            contact_depth_m=np.clip(cz, ssp.top_m, ssp.bottom_m),
            elevation_hint_rad=np.full(rel_e.size, arrival.elevation_rad),
            two_way_time_hint_s=np.full(rel_e.size, arrival.two_way_time_s),
            hint_sigmas=(arrival.sigma_time_s, arrival.sigma_elevation_rad),
            bottom_depth_m=bottom,
        )
        meas = np.array([arrival.two_way_time_s, arrival.elevation_rad, arrival.bearing_rad])
        nu = meas[None, :] - pred.measurement()
        nu[:, 2] = wrap_pi(nu[:, 2])
        ok = np.all(np.isfinite(nu), axis=1)
        R = measurement_cov(arrival, self._noise.sigma_heading_rad)
        hz = pred.d_sonar[:, :, 2]
        ha = pred.d_speed @ jac if self._model.n_coefficients else np.zeros((rel_e.size, 3, 0))
        Rm = (
            R[None]
            + self._noise.sigma_depth_m**2 * np.einsum("mi,mj->mij", hz, hz)
            + ha @ self._a_cov @ np.swapaxes(ha, 1, 2)
        )
        if self.config.ssp.representation_error and self._model.n_coefficients:
            Rm = Rm + representation_cov(self._model, pred.d_speed)
        return nu, pred.d_contact, pred.d_sonar[:, :, :2], Rm, ok

    # -- the filter ---------------------------------------------------------------

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        """Run FastSLAM over the log (without its truth); products at every ping.

        ``info``: ``best_path_m`` (K, 2) the weighted mean of the final
        particles' path histories, ``map_particle_path_m`` (K, 2) the
        highest-weight particle's, ``ess`` (K,) before resampling,
        ``resampled`` (K,) bool, ``contact_history_m`` and
        ``contact_history_sigma_m`` (K, J, 3) (NaN before a contact is held)
        and counts.
        """
        log = log.without_truth()
        check_log(log, "fastslam")
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        model, group = ssp_model(
            log,
            cfg.ssp,
        )
        self._model = model
        noise = self._noise = SensorFigures.from_log(log)
        k_eof = model.n_coefficients
        a = np.zeros(k_eof)
        self._a_cov = np.diag(model.basis.prior_variance) if k_eof else np.zeros((0, 0))
        n = cfg.n_particles
        K = len(log.pings)
        parts = _Particles(n)
        slot_label: list[int] = []
        slot_of_id: dict[int, int] = {}
        unlabelled_slot: list[bool] = []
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
            "resamplings": 0,
            "nav_fixes_applied": 0,
        }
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
                spread = s0 * rng.standard_normal((n, 2))
                parts.bias = sigma_b * rng.standard_normal((n, 2))
                if first is not None and cfg.fixes.resets_bias and lead == 0.0:
                    parts.bias[:] = 0.0
                parts.xy = start - parts.bias * lead + spread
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
                a = a + gain * (ping.speed_mps - float(ssp.speed(z)))
                ikh = np.eye(k_eof) - np.outer(gain, h[0])
                self._a_cov = ikh @ self._a_cov @ ikh.T + r * np.outer(gain, gain)
            held_z = parts.cm[..., 2][parts.active]
            ssp, jac = profile_for(model, a, depth, float(held_z.max()) if held_z.size else depth)
            # -- detections: association and predictions at the predicted pose ------
            x_pred = parts.xy.copy()
            records = []  # (particle idx, slot, nu, H_L, H_x, R, contact mean at prediction)
            unexplained_w = []  # (particle idx, arrival): gate-boundary weight, no update
            new_contacts = []  # (particle idx, slot, offset, arrival, unlabelled)
            for arrival, did in zip(ping.arrivals, ping.detection_id, strict=True):
                did = int(did)
                if did >= 0:
                    if did not in slot_of_id:
                        slot_of_id[did] = parts.add_slot()
                        slot_label.append(did)
                        unlabelled_slot.append(False)
                    j = slot_of_id[did]
                    have = np.flatnonzero(parts.active[:, j])
                    slots = np.full(have.size, j)
                    fresh = np.flatnonzero(~parts.active[:, j])
                else:
                    offset = invert_arrival(model, a, depth, arrival)
                    have, slots, fresh, unexplained = self._associate(
                        parts, x_pred, offset, depth, arrival, ssp, jac, cfg
                    )
                    if unexplained.size:
                        unexplained_w.append((unexplained, arrival))
                if have.size:
                    cm = parts.cm[have, slots]
                    nu, hl, hx, rm, ok = self._predict(
                        ssp,
                        jac,
                        depth,
                        cm[:, 0] - x_pred[have, 0],
                        cm[:, 1] - x_pred[have, 1],
                        cm[:, 2],
                        arrival,
                    )
                    counts["skipped_no_eigenray"] += int(np.sum(~ok))
                    if np.any(ok):
                        records.append(
                            (have[ok], slots[ok], nu[ok], hl[ok], hx[ok], rm[ok], cm[ok])
                        )
                if fresh.size:
                    if did >= 0:
                        j_new = slot_of_id[did]
                    else:
                        j_new = parts.add_slot()
                        slot_label.append(NEW_CONTACT_ID + n_new)
                        unlabelled_slot.append(True)
                        n_new += 1
                    if did >= 0:
                        offset = invert_arrival(model, a, depth, arrival)
                    if offset is not None:
                        new_contacts.append((fresh, j_new, offset, arrival, did < 0))
            # -- FastSLAM 2.0: sample the pose from the measurement-conditioned proposal
            if cfg.proposal == "fastslam2" and k > 0:
                info = np.tile(np.diag(1.0 / motion_var), (n, 1, 1))
                vec = np.zeros((n, 2))
                for idx, slots, nu, hl, hx, rm, _ in records:
                    Pl = parts.cP[idx, slots]
                    S = hl @ Pl @ np.swapaxes(hl, 1, 2) + rm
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
            for idx, slots, nu, hl, hx, rm, cm0 in records:
                m_now = parts.cm[idx, slots]
                nu_lin = (
                    nu
                    - np.einsum("mij,mj->mi", hx, dx[idx])
                    - np.einsum("mij,mj->mi", hl, m_now - cm0)
                )
                m_new, P_new, ll, d2 = _kf3(m_now, parts.cP[idx, slots], nu_lin, hl, rm)
                use = d2 <= cfg.outlier_nis
                counts["skipped_outlier"] += int(np.sum(~use))
                counts["contact_updates"] += int(np.sum(use))
                parts.cm[idx[use], slots[use]] = m_new[use]
                parts.cP[idx[use], slots[use]] = P_new[use]
                parts.hits[idx[use], slots[use]] += 1
                if cfg.proposal == "fastslam1":
                    np.add.at(parts.log_w, idx, np.where(use, ll, gate_ll))
            for idx, j, offset, arrival, unlabelled in new_contacts:
                point = np.column_stack(
                    [
                        parts.xy[idx, 0] + offset[0],
                        parts.xy[idx, 1] + offset[1],
                        np.full(idx.size, offset[2]),
                    ]
                )
                cov = self._new_contact_cov(ssp, jac, depth, offset, arrival)
                if cov is None:
                    continue
                parts.cm[idx, j] = point
                parts.cP[idx, j] = cov
                parts.active[idx, j] = True
                parts.hits[idx, j] = 1
                parts.first[idx, j] = k
                counts["contacts_started"] += int(idx.size)
                if unlabelled:
                    # The new-contact hypothesis' likelihood: the gate boundary of its own S = 2R.
                    R = measurement_cov(arrival, noise.sigma_heading_rad)
                    parts.log_w[idx] += gate_ll - 0.5 * (
                        np.linalg.slogdet(2.0 * R)[1] + 3 * LOG_2PI
                    )
            for idx, arrival in unexplained_w:
                R = measurement_cov(arrival, noise.sigma_heading_rad)
                parts.log_w[idx] += gate_ll - 0.5 * (np.linalg.slogdet(2.0 * R)[1] + 3 * LOG_2PI)
            # -- NAV fix --------------------------------------------------------------
            # (the first fix placed the cloud at ping 0: not applied twice)
            fixes = [f for f in ping.fixes if not (k == 0 and f.row == 0)]
            # (the first fix placed the cloud at ping 0: counted as applied)
            counts["nav_fixes_applied"] += len(ping.fixes)
            for fix in fixes:
                # The fix carried to the ping by the INS: xy + β lead = fix + offset.
                d = parts.xy + parts.bias * fix.lead_s - fix.position_m
                parts.log_w += -0.5 * np.sum(d * d, axis=1) / fix.sigma_m**2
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
                keep = np.flatnonzero(parts.active.any(axis=0) | ~np.array(unlabelled_slot))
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
            mean_xy = w @ parts.xy
            d = parts.xy - mean_xy
            pos[k] = [mean_xy[0], mean_xy[1], depth]
            pos_cov[k, :2, :2] = np.einsum("i,ij,ik->jk", w, d, d)
            pos_cov[k, 2, 2] = noise.sigma_depth_m**2
            bias[k] = w @ parts.bias
            db = parts.bias - bias[k]
            bias_cov[k] = np.einsum("i,ij,ik->jk", w, db, db)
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
        paths = self._paths(hist_xy, parent)
        best_path = np.einsum("i,kij->kj", w, paths)
        ids, cm, cP = self._contacts(parts, w, slot_label, unlabelled_slot, cfg)
        hist = np.full((K, ids.size, 3), np.nan)
        hist_sig = np.full((K, ids.size, 3), np.nan)
        for k, snap in enumerate(contact_hist):
            for j, c in enumerate(ids):
                if int(c) in snap:
                    hist[k, j], hist_sig[k, j] = snap[int(c)]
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
                "config": config_dict(cfg),
                **counts,
            },
            **ssp_products(model, a if k_eof else None, self._a_cov if k_eof else None),
        )

    def _associate(self, parts, x_pred, offset, depth, arrival, ssp, jac, cfg):
        """Per-particle association of a detection without track id.

        ``offset`` is the detection's inversion relative to the sonar (None
        when it does not invert). Returns (particles with a gated contact,
        their slots, particles that start a new contact).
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
            nu, hl, _, rm, ok = self._predict(
                ssp,
                jac,
                depth,
                cm[:, 0] - x_pred[cand_i, 0],
                cm[:, 1] - x_pred[cand_i, 1],
                cm[:, 2],
                arrival,
            )
            for m in np.flatnonzero(ok):
                S = hl[m] @ parts.cP[cand_i[m], cand_j[m]] @ hl[m].T + rm[m]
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

    def _new_contact_cov(self, ssp, jac, depth, offset, arrival):
        """First-order covariance of a contact from its inversion: Hc⁻¹ R' Hc⁻ᵀ."""
        _, hl, _, rm, ok = self._predict(
            ssp,
            jac,
            depth,
            np.array([offset[0]]),
            np.array([offset[1]]),
            np.array([offset[2]]),
            arrival,
        )
        if not ok[0] or abs(np.linalg.det(hl[0])) < 1e-30:
            return None
        g = np.linalg.inv(hl[0])
        cov = g @ rm[0] @ g.T
        return 0.5 * (cov + cov.T)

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
        """Contacts held (and confirmed) by at least half the weight: weighted mixture moments."""
        ids, means, covs = [], [], []
        unl = np.array(unlabelled_slot, dtype=bool)
        for j, label in enumerate(slot_label):
            held = parts.active[:, j] & (~unl[j] | (parts.hits[:, j] >= cfg.association.hits))
            wj = w * held
            if wj.sum() < 0.5:
                continue
            wj = wj / wj.sum()
            m = wj @ parts.cm[:, j]
            d = parts.cm[:, j] - m
            P = np.einsum("i,ijk->jk", wj, parts.cP[:, j]) + np.einsum("i,ij,ik->jk", wj, d, d)
            ids.append(int(label))
            means.append(m)
            covs.append(0.5 * (P + P.T))
        if as_dict:
            return {c: (m, np.sqrt(np.diag(P))) for c, m, P in zip(ids, means, covs, strict=True)}
        return (
            np.array(ids, dtype=int),
            np.array(means).reshape(-1, 3),
            np.array(covs).reshape(-1, 3, 3),
        )
