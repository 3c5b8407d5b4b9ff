"""The Adaptive Bathymetric Estimator (ABE): the seed's augmented-state EKF (seed §3).

One extended Kalman filter over the platform and its world at once:

    x = [position (e, n, d) | velocity (e, n, d) | INS bias β (e, n) | EOF coeffs a | contacts]

The platform moves at constant velocity (white acceleration noise), or, for
the IMM's turn models, at a constant turn rate; β random-walks at the INS's
figure; contacts are fixed; the coefficients start at their historical
prior. Updates, in time order: every INS sample (v_meas = v + β), then at
each ping the depth sensor, the velocimeter (c(z; a) at the array), a NAV
fix (which resets β, as in the seed), and every FLS detection through the
same ray-traced prediction and Jacobians as the smoother's acoustic factor
(:func:`graphslam.acoustics.model.acoustic_error`). Covariance updates use the Joseph
form; the NIS of every sonar update is reported. A contact enters the state
when first seen, at its inversion through the current SSP, with the
first-order covariance of that inversion (cross-covariances with the
platform and the SSP included). Detections without track ids are gated to
known contacts by Mahalanobis distance with the current covariance (χ²(3)
99 %); unassociated ones start a contact after a second hit at one place.

What it leaves to others: the measurement model (layer 1), the smoother's
SSP set-up (:func:`graphslam.backend.graph.build_ssp_model`), metrics.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from graphslam.acoustics.model import (
    acoustic_error,
    representation_covariance,
    velocimeter_error,
)
from graphslam.backend.association import (
    NEW_CONTACT_ID,
    AssociationConfig,
    TentativeContacts,
    nearest_in_gate,
    predict_known,
)
from graphslam.backend.config import FixConfig, SspModelConfig, check_parts
from graphslam.backend.estimate import Estimate
from graphslam.baselines.common import (
    check_log,
    config_dict,
    invert_arrival,
    joseph_update,
    measurement_cov,
    profile_for,
    representation_cov,
    ssp_model,
    ssp_products,
)
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import SensorFigures, ping_stream
from graphslam.validation import check_config, check_flags

POS, VEL, BIAS = slice(0, 3), slice(3, 6), slice(6, 8)
N_PLATFORM = 8


@dataclass(frozen=True, kw_only=True)
class EkfConfig:
    """Options of the ABE EKF (defaults in brackets).

    Parameters
    ----------
    ssp : SspModelConfig
        The SSP model (EOF group, modes, representation error, a fixed
        profile, the velocimeter), the part the smoother has
        (:class:`graphslam.backend.config.SspModelConfig`).
    fixes : FixConfig
        NAV fixes (window, β reset), the smoother's part.
    association : AssociationConfig
        Association and contact confirmation, the smoother's part.
    accel_noise_mps2 : float
        White acceleration noise density of the constant-velocity model,
        horizontal (m/s² per √Hz) [0.05: follows a 1.5 deg/s turn at
        2.5 m/s; with 0.01 the EKF puts the turn into β].
    vertical_accel_noise_mps2 : float
        The same for depth [0.01].
    initial_position_sigma_m : float
        1σ of the start position before the first fix (m) [1000].
    initial_velocity_sigma_mps : float
        1σ of the start velocity around the first INS sample (m/s) [0.5].
    initial_bias_sigma_mps : float
        Prior 1σ of β (m/s) [0.05].
    use_sonar : bool
        Use the sonar updates [True].
    eof_walk_mps_per_sqrt_s : float
        Random walk of each coefficient, a rate (m/s per √s) [0: a constant
        profile]. (The smoother's ``epochs.walk_sigma_mps`` is per epoch.)
    contact_prior_sigma_m : float
        Fallback 1σ (m) of a new contact whose inversion has no usable
        Jacobian [300].
    outlier_nis : float or None
        Reject a sonar update whose NIS exceeds this [100]; None: accept all.
    """

    ssp: SspModelConfig = field(default_factory=SspModelConfig)
    fixes: FixConfig = field(default_factory=FixConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    accel_noise_mps2: float = 0.05
    vertical_accel_noise_mps2: float = 0.01
    initial_position_sigma_m: float = 1000.0
    initial_velocity_sigma_mps: float = 0.5
    initial_bias_sigma_mps: float = 0.05
    use_sonar: bool = True
    eof_walk_mps_per_sqrt_s: float = 0.0
    contact_prior_sigma_m: float = 300.0
    outlier_nis: float | None = 100.0

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "accel_noise_mps2",
                "vertical_accel_noise_mps2",
                "initial_position_sigma_m",
                "initial_velocity_sigma_mps",
                "initial_bias_sigma_mps",
                "contact_prior_sigma_m",
                "outlier_nis",
            ),
            non_negative=("eof_walk_mps_per_sqrt_s",),
        )
        check_parts(self)
        check_flags(self, "use_sonar")


@dataclass
class FilterState:
    """One augmented EKF's mean and covariance, and where each contact sits in it."""

    x: np.ndarray
    P: np.ndarray
    n_eof: int
    contact_ids: list

    def copy(self) -> FilterState:
        return FilterState(self.x.copy(), self.P.copy(), self.n_eof, list(self.contact_ids))

    @property
    def eof(self) -> slice:
        return slice(N_PLATFORM, N_PLATFORM + self.n_eof)

    def contact_slice(self, cid: int) -> slice:
        i = N_PLATFORM + self.n_eof + 3 * self.contact_ids.index(cid)
        return slice(i, i + 3)

    def coefficients(self):
        return self.x[self.eof] if self.n_eof else None


def transition(dt: float, turn_rate_rad_s: float) -> np.ndarray:
    """Platform block (8×8) of the state transition over ``dt``.

    Constant velocity for ω = 0; otherwise the horizontal velocity turns at
    ω (heading from north, clockwise: ω > 0 is a right turn) and the position
    follows the arc exactly.
    """
    F = np.eye(N_PLATFORM)
    w = float(turn_rate_rad_s)
    F[2, 5] = dt
    if abs(w) * dt < 1e-9:
        F[0, 3] = F[1, 4] = dt
        return F
    s, c = math.sin(w * dt), math.cos(w * dt)
    F[0, 3], F[0, 4] = s / w, (1.0 - c) / w
    F[1, 3], F[1, 4] = -(1.0 - c) / w, s / w
    F[3, 3], F[3, 4] = c, s
    F[4, 3], F[4, 4] = -s, c
    return F


def predict_state(
    state: FilterState,
    dt: float,
    turn_rate_rad_s: float,
    *,
    accel_noise_mps2: float,
    vertical_accel_noise_mps2: float,
    bias_random_walk: float,
    eof_walk_mps_per_sqrt_s: float = 0.0,
) -> None:
    """Propagate a state over ``dt`` in place: x ← F x, P ← F P Fᵀ + Q.

    Q: white acceleration noise per axis (q² [[dt³/3, dt²/2], [dt²/2, dt]]
    on position and velocity), β random walk (σ_rw² dt), optional EOF random
    walk; contacts are fixed. Only the platform rows and columns of P change.
    """
    if dt <= 0.0:
        return
    F = transition(dt, turn_rate_rad_s)
    x, P = state.x, state.P
    x[:N_PLATFORM] = F @ x[:N_PLATFORM]
    P[:N_PLATFORM, :] = F @ P[:N_PLATFORM, :]
    P[:, :N_PLATFORM] = P[:, :N_PLATFORM] @ F.T
    for axis, q in ((0, accel_noise_mps2), (1, accel_noise_mps2), (2, vertical_accel_noise_mps2)):
        q2 = q * q
        i, j = axis, axis + 3
        P[i, i] += q2 * dt**3 / 3.0
        P[i, j] += q2 * dt**2 / 2.0
        P[j, i] += q2 * dt**2 / 2.0
        P[j, j] += q2 * dt
    P[6, 6] += bias_random_walk**2 * dt
    P[7, 7] += bias_random_walk**2 * dt
    if state.n_eof and eof_walk_mps_per_sqrt_s > 0:
        idx = np.arange(N_PLATFORM, N_PLATFORM + state.n_eof)
        P[idx, idx] += eof_walk_mps_per_sqrt_s**2 * dt


class AbeModel:
    """The ABE's models on a log: prediction and updates on a :class:`FilterState`.

    Shared by the EKF (one state) and the IMM (one state per manoeuvre model).
    """

    def __init__(self, log: MissionLog, config: EkfConfig):
        self.log = log
        self.config = config
        self.model, self.eof_group = ssp_model(
            log,
            config.ssp,
        )
        self.noise = SensorFigures.from_log(log)
        self.tentative = TentativeContacts(config.association)
        self.counts = {
            "sonar_updates": 0,
            "sonar_rejected": 0,
            "sonar_no_eigenray": 0,
            "associated_detections": 0,
            "contacts_started_by_association": 0,
            "skipped_unlabelled_detections": 0,
            "nav_fixes_applied": 0,
        }
        self.nis: list[tuple[int, int, float]] = []

    # -- state ------------------------------------------------------------------

    def initial_state(self, ping) -> FilterState:
        cfg, log = self.config, self.log
        k = self.model.n_coefficients
        x = np.zeros(N_PLATFORM + k)
        P = np.zeros((x.size, x.size))
        e0 = float(np.interp(ping.time_s, log.navfix.time_s, log.navfix.east_m))
        n0 = float(np.interp(ping.time_s, log.navfix.time_s, log.navfix.north_m))
        z0 = ping.depth_m if math.isfinite(ping.depth_m) else 0.0
        ins = log.ins
        x[POS] = [e0, n0, z0]
        x[VEL] = [
            float(np.interp(ping.time_s, ins.time_s, v))
            for v in (ins.velocity_east_mps, ins.velocity_north_mps, ins.velocity_down_mps)
        ]
        P[POS, POS] = np.eye(3) * cfg.initial_position_sigma_m**2
        P[VEL, VEL] = np.eye(3) * cfg.initial_velocity_sigma_mps**2
        P[BIAS, BIAS] = np.eye(2) * cfg.initial_bias_sigma_mps**2
        if k:
            P[N_PLATFORM:, N_PLATFORM:] = np.diag(self.model.basis.prior_variance)
        return FilterState(x, P, k, [])

    def predict(self, state: FilterState, dt: float, turn_rate_rad_s: float = 0.0) -> None:
        cfg = self.config
        predict_state(
            state,
            dt,
            turn_rate_rad_s,
            accel_noise_mps2=cfg.accel_noise_mps2,
            vertical_accel_noise_mps2=cfg.vertical_accel_noise_mps2,
            bias_random_walk=self.noise.bias_random_walk_mps_per_sqrt_s,
            eof_walk_mps_per_sqrt_s=cfg.eof_walk_mps_per_sqrt_s,
        )

    def representation_var(self, depth_m: float) -> float:
        """Variance of the EOF basis' representation error at a depth ((m/s)²).

        A k-mode basis misses part of every real profile (≈ 1 m/s at the array
        on the seed's shelf-break group against the velocimeter's 0.02 m/s):
        without this term the velocimeter, through dc/dz, would pull the
        depth by metres and make the coefficients overconfident.
        """
        if not self.config.ssp.representation_error or not self.model.n_coefficients:
            return 0.0
        b = self.model.basis
        return float(np.interp(depth_m, b.depth_m, b.residual_sigma_mps)) ** 2

    def _update(self, state, nu, H, R):
        state.x, state.P, nis, ll = joseph_update(state.x, state.P, nu, H, R)
        return nis, ll

    def propagate(
        self, state: FilterState, ping, t_from_s: float, turn_rate_rad_s: float = 0.0
    ) -> float:
        """INS samples since ``t_from_s`` (the previous ping), then predict to the ping.

        Returns the log-likelihood sum of the INS updates.
        """
        t = t_from_s
        ll = 0.0
        if ping.index > 0:
            for ti, v in zip(ping.ins_time_s, ping.ins_velocity_mps, strict=True):
                self.predict(state, float(ti) - t, turn_rate_rad_s)
                t = float(ti)
                H = np.zeros((3, state.x.size))
                H[:, VEL] = np.eye(3)
                H[0, 6] = H[1, 7] = 1.0
                nu = v - H @ state.x
                R = np.eye(3) * self.noise.sigma_velocity_mps**2
                ll += self._update(state, nu, H, R)[1]
            self.predict(state, ping.time_s - t, turn_rate_rad_s)
        return ll

    def ping_updates(self, state: FilterState, ping, *, record: bool = True) -> float:
        """Depth sensor, velocimeter and NAV fixes at the ping; log-likelihood sum.

        ``record``: count the fixes in ``counts`` (the IMM counts its first model's).
        """
        cfg = self.config
        n = state.x.size
        ll = 0.0
        if math.isfinite(ping.depth_m):
            H = np.zeros((1, n))
            H[0, 2] = 1.0
            nu = np.array([ping.depth_m - state.x[2]])
            ll += self._update(state, nu, H, np.array([[self.noise.sigma_depth_m**2]]))[1]
        if cfg.ssp.use_velocimeter and state.n_eof and math.isfinite(ping.speed_mps):
            err, h_x, h_a = velocimeter_error(
                ping.speed_mps, self.model, state.x[POS], state.coefficients()
            )
            H = np.zeros((1, n))
            H[0, POS] = h_x[0]
            H[0, state.eof] = h_a[0]
            r = self.noise.sigma_speed_mps**2 + self.representation_var(state.x[2])
            ll += self._update(state, -err, H, np.array([[r]]))[1]
        for fix in ping.fixes:
            # The fix carried to the ping by the INS: x[:2] + β lead = fix + offset.
            H = np.zeros((2, n))
            H[0, 0] = H[1, 1] = 1.0
            H[0, 6] = H[1, 7] = fix.lead_s
            nu = fix.position_m - H @ state.x
            ll += self._update(state, nu, H, np.eye(2) * fix.sigma_m**2)[1]
            self.counts["nav_fixes_applied"] += int(record)
        if ping.fixes and cfg.fixes.resets_bias:
            # β = 0 at the fix, random-walked since (the nearest fix of the ping).
            nearest = min(ping.fixes, key=lambda f: abs(f.lead_s))
            H = np.zeros((2, n))
            H[0, 6] = H[1, 7] = 1.0
            var = nearest.reset_sigma_mps(self.noise, 1e-4) ** 2
            self._update(state, -state.x[BIAS], H, np.eye(2) * var)
        return ll

    # -- sonar ------------------------------------------------------------------

    def sonar_jacobian(self, state: FilterState, cid: int, arrival):
        """(ν, H, R) of one detection of contact ``cid``, or None without an eigenray."""
        sl = state.contact_slice(cid)
        err, hs, hc, ha, ok = acoustic_error(
            arrival, self.model, state.x[POS], state.x[sl], state.coefficients()
        )
        if not ok:
            return None
        H = np.zeros((3, state.x.size))
        H[:, POS] = hs
        H[:, sl] = hc
        if state.n_eof:
            H[:, state.eof] = ha
        return -err, H, self.sonar_cov(state, state.x[sl], arrival)

    def sonar_cov(self, state: FilterState, contact_m, arrival) -> np.ndarray:
        """R of a detection: sonar σ, heading σ on the bearing, and the EOF representation error."""
        R = measurement_cov(arrival, self.noise.sigma_heading_rad)
        if self.config.ssp.representation_error and state.n_eof:
            extra = representation_covariance(
                arrival, self.model, state.x[POS], contact_m, state.coefficients()
            )
            if extra is not None:
                R = R + extra
        return R

    def sonar_update(
        self, state: FilterState, cid: int, arrival, ping_index: int, record: bool = True
    ):
        """Update with one detection of a known contact; returns (nis, loglik) or None.

        The NIS is νᵀ S⁻¹ ν with S = H P Hᵀ + R before the update; with
        ``record`` it and the counts are kept (the IMM records its lead model).
        """
        parts = self.sonar_jacobian(state, cid, arrival)
        if parts is None:
            self.counts["sonar_no_eigenray"] += int(record)
            return None
        nu, H, R = parts
        S = H @ state.P @ H.T + R
        nis = float(nu @ np.linalg.solve(S, nu))
        if record:
            self.nis.append((ping_index, cid, nis))
        if self.config.outlier_nis is not None and nis > self.config.outlier_nis:
            self.counts["sonar_rejected"] += int(record)
            return None
        _, ll = self._update(state, nu, H, R)
        self.counts["sonar_updates"] += int(record)
        return nis, ll

    def add_contact(self, state: FilterState, cid: int, arrival) -> bool:
        """Augment the state with a contact at its inversion (first-order covariance)."""
        offset = invert_arrival(self.model, state.coefficients(), state.x[2], arrival)
        if offset is None:
            return False
        point = np.array([state.x[0] + offset[0], state.x[1] + offset[1], offset[2]])
        n = state.x.size
        x = np.concatenate([state.x, point])
        P = np.zeros((n + 3, n + 3))
        P[:n, :n] = state.P
        err, hs, hc, ha, ok = acoustic_error(
            arrival, self.model, state.x[POS], point, state.coefficients()
        )
        R = self.sonar_cov(state, point, arrival)
        G = None
        if ok and np.all(np.isfinite(hc)) and abs(np.linalg.det(hc)) > 1e-30:
            # h(x, L, a) = z  =>  dL = Hc⁻¹ (dz − Hs dx − Ha da).
            hc_inv = np.linalg.inv(hc)
            G = np.zeros((3, n))
            G[:, POS] = -hc_inv @ hs
            if state.n_eof:
                G[:, state.eof] = -hc_inv @ ha
            P[n:, :n] = G @ state.P
            P[:n, n:] = P[n:, :n].T
            P[n:, n:] = G @ state.P @ G.T + hc_inv @ R @ hc_inv.T
        if G is None or not np.all(np.isfinite(P)):
            P[n:, :n] = 0.0
            P[:n, n:] = 0.0
            P[n:, n:] = np.eye(3) * self.config.contact_prior_sigma_m**2
        state.x, state.P = x, 0.5 * (P + P.T)
        state.contact_ids.append(cid)
        return True

    def associate(self, state: FilterState, arrival) -> int | None:
        """The known contact nearest in Mahalanobis distance inside the χ²(3) 99 % gate."""
        ids = state.contact_ids
        if not ids:
            return None
        pos = np.array([state.x[state.contact_slice(c)] for c in ids])
        sonar = state.x[POS]
        ssp, jac = profile_for(self.model, state.coefficients(), sonar[2], *pos[:, 2])
        pred, nu = predict_known(ssp, sonar, arrival, pos)
        R0 = measurement_cov(arrival, self.noise.sigma_heading_rad)
        extra = (
            representation_cov(self.model, pred.d_speed)
            if self.config.ssp.representation_error and state.n_eof
            else np.zeros((len(ids), 3, 3))
        )
        S = np.zeros((len(ids), 3, 3))
        for i, cid in enumerate(ids):
            H = np.zeros((3, state.x.size))
            H[:, POS] = pred.d_sonar[i]
            H[:, state.contact_slice(cid)] = pred.d_contact[i]
            if state.n_eof:
                H[:, state.eof] = pred.d_speed[i] @ jac
            S[i] = H @ state.P @ H.T + R0 + extra[i]
        best = nearest_in_gate(ids, nu, np.where(np.isfinite(S), S, 0.0) + 0.0)
        return best

    def unlabelled_contact(self, state: FilterState, arrival, k: int) -> int | None:
        """A new contact id when this unassociated detection confirms a tentative one."""
        offset = invert_arrival(self.model, state.coefficients(), state.x[2], arrival)
        if offset is None:
            self.counts["skipped_unlabelled_detections"] += 1
            return None
        point = np.array([state.x[0] + offset[0], state.x[1] + offset[1], offset[2]])
        if self.tentative.hit(k, point) is None:
            return None
        cid = NEW_CONTACT_ID + self.counts["contacts_started_by_association"]
        self.counts["contacts_started_by_association"] += 1
        return cid


def _contacts_of(state: FilterState):
    ids = np.array(state.contact_ids, dtype=int)
    pos = np.array([state.x[state.contact_slice(c)] for c in state.contact_ids]).reshape(-1, 3)
    cov = np.array(
        [state.P[state.contact_slice(c), state.contact_slice(c)] for c in state.contact_ids]
    ).reshape(-1, 3, 3)
    return ids, pos, cov


class AbeEkf:
    """The ABE EKF as an :class:`~graphslam.baselines.contract.Estimator`.

    Examples
    --------
    >>> AbeEkf(EkfConfig(accel_noise_mps2=0.02)).name
    'abe-ekf'
    """

    name = "abe-ekf"

    def __init__(self, config: EkfConfig | None = None):
        self.config = config or EkfConfig()

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        """Run the filter over the log (without its truth); products at every ping.

        ``info`` holds the sonar NIS per update (``nis_ping``, ``nis_contact``,
        ``nis``), the contact estimate after every ping
        (``contact_history_m`` (K, J, 3), ``contact_history_sigma_m``
        (K, J, 3), NaN before a contact is seen) and update counts.
        """
        log = log.without_truth()
        check_log(log, "abe-ekf")
        cfg = self.config
        abe = AbeModel(log, cfg)
        K = len(log.pings)
        out = _Recorder(K)
        t_start = time.perf_counter()
        state, t_prev = None, 0.0
        for ping in ping_stream(log, fix_window_s=cfg.fixes.window_s):
            t0 = time.perf_counter()
            if state is None:
                state = abe.initial_state(ping)
            else:
                abe.propagate(state, ping, t_prev)
            t_prev = ping.time_s
            abe.ping_updates(state, ping)
            if cfg.use_sonar:
                for arrival, did in zip(ping.arrivals, ping.detection_id, strict=True):
                    process_detection(abe, [state], arrival, int(did), ping.index)
            out.record(ping.index, state, time.perf_counter() - t0)
            if progress is not None:
                progress(1)
        return out.estimate(self.name, log, abe, state, time.perf_counter() - t_start, cfg)


def process_detection(abe: AbeModel, states: list, arrival, did: int, k: int) -> list:
    """Associate one detection and update (or augment) every state in ``states`` with it.

    Decisions (which contact, whether to start one) are taken on
    ``states[0]`` (the IMM passes its most probable model first), so that
    all states keep the same layout; NIS and counts are recorded for it.
    Returns the log-likelihood of the update in each state (0 where none).
    """
    lead = states[0]
    lls = [0.0] * len(states)
    if did < 0:
        if not abe.config.association.enabled:
            abe.counts["skipped_unlabelled_detections"] += 1
            return lls
        cid = abe.associate(lead, arrival)
        if cid is not None:
            abe.counts["associated_detections"] += 1
        else:
            cid = abe.unlabelled_contact(lead, arrival, k)
            if cid is None:
                return lls
    else:
        cid = did
    if cid in lead.contact_ids:
        for i, s in enumerate(states):
            res = abe.sonar_update(s, cid, arrival, k, record=i == 0)
            if res is not None:
                lls[i] = res[1]
        return lls
    for s in states:
        if not abe.add_contact(s, cid, arrival):
            # Keep the layouts equal: a contact that one state cannot place is dropped.
            for t in states:
                if cid in t.contact_ids:
                    _drop_contact(t, cid)
            return lls
    return lls


def _drop_contact(state: FilterState, cid: int) -> None:
    sl = state.contact_slice(cid)
    keep = np.r_[0 : sl.start, sl.stop : state.x.size]
    state.x = state.x[keep]
    state.P = state.P[np.ix_(keep, keep)]
    state.contact_ids.remove(cid)


class _Recorder:
    """Per-ping products of a filter, turned into an Estimate at the end."""

    def __init__(self, K: int):
        self.pos = np.full((K, 3), np.nan)
        self.pos_cov = np.full((K, 3, 3), np.nan)
        self.bias = np.full((K, 2), np.nan)
        self.bias_cov = np.full((K, 2, 2), np.nan)
        self.latency = np.full(K, np.nan)
        self.history: list[dict] = []

    def record(self, k, state: FilterState, latency_s: float) -> None:
        self.pos[k] = state.x[POS]
        self.pos_cov[k] = state.P[POS, POS]
        self.bias[k] = state.x[BIAS]
        self.bias_cov[k] = state.P[BIAS, BIAS]
        self.latency[k] = latency_s
        ids, pos, cov = _contacts_of(state)
        self.history.append({int(c): (pos[j], np.sqrt(np.diag(cov[j]))) for j, c in enumerate(ids)})

    def estimate(self, method, log, abe: AbeModel, state, run_time, cfg, extra=None) -> Estimate:
        ids, pos, cov = _contacts_of(state)
        K = len(log.pings)
        hist = np.full((K, ids.size, 3), np.nan)
        hist_sig = np.full((K, ids.size, 3), np.nan)
        for k, snap in enumerate(self.history):
            for j, c in enumerate(ids):
                if int(c) in snap:
                    hist[k, j], hist_sig[k, j] = snap[int(c)]
        nis = np.array(abe.nis, dtype=float).reshape(-1, 3)
        info = {
            "eof_group": abe.eof_group,
            "n_eof_modes": abe.model.n_coefficients,
            **abe.counts,
            "nis_ping": nis[:, 0].astype(int),
            "nis_contact": nis[:, 1].astype(int),
            "nis": nis[:, 2],
            "contact_history_m": hist,
            "contact_history_sigma_m": hist_sig,
            "config": config_dict(cfg),
        }
        info.update(extra or {})
        return Estimate(
            method=method,
            time_s=log.pings.time_s,
            position_m=self.pos,
            position_cov_m2=self.pos_cov,
            bias_mps=self.bias,
            bias_cov=self.bias_cov,
            contact_id=ids,
            contact_m=pos,
            contact_cov_m2=cov,
            ssp_epoch_of_ping=np.zeros(K, dtype=int),
            latency_s=self.latency,
            run_time_s=run_time,
            info=info,
            **ssp_products(
                abe.model,
                state.coefficients() if state.n_eof else None,
                state.P[state.eof, state.eof] if state.n_eof else None,
            ),
        )
