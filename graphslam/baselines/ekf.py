"""The Adaptive Bathymetric Estimator (ABE): the seed's augmented-state EKF (seed §3).

One extended Kalman filter over the platform and its world at once:

    x = [position (e, n, d) | velocity (e, n, d) | INS bias β (e, n) | EOF coeffs a | contacts]

The platform moves at constant velocity (white acceleration noise), or, for
the IMM's turn models, at a constant turn rate; β random-walks at the INS's
figure; contacts are fixed; the coefficients start at their historical
prior. The log is screened first, as the smoother's
(:func:`graphslam.backend.screening.screen`; the report is
``Estimate.info["faults"]``). Updates, in time order: every INS sample
(v_meas = v + β), then at each ping the depth sensor, the velocimeter
(c(z; a) at the array), a NAV fix (which resets β, as in the seed), and
every FLS detection through the smoother's acoustic factor's prediction
and Jacobians (:func:`graphslam.acoustics.model.acoustic_error`: the
eigenray on the branch nearest the measurement). Covariance updates use
the Joseph form; the NIS of every sonar update is reported.

Contacts start as the smoother's do: a new contact waits
``contact_init_delay_pings`` pings, then starts at
:func:`graphslam.backend.contact_start.start_point` (the inversion, through
the current SSP estimate, that fits all its stored detections best) with a
weak prior, and every stored detection updates the augmented state at once
by the iterated EKF (:meth:`AbeModel.iterated_update`, Gauss–Newton with
step halving: the smoother's solve of the same problem). A contact whose
detections stop updating it (no eigenray at the estimate, or rejected as
outliers, ``restart_after_lost`` in a row) is marginalized out and starts
again. Detections without track ids are gated to known contacts by
Mahalanobis distance with the current covariance (χ²(3) 99 %); unassociated
ones make tentative contacts confirmed by the shared rule
(:mod:`graphslam.backend.association`), which also re-acquires a contact no
detection has joined for ``association.reacquire_after_pings`` (only the
confirming detection updates it: the held ones belong to past states).

Consistency: see :class:`AbeEkf`.

What it leaves to others: the measurement model (layer 1), the smoother's
SSP set-up (:func:`graphslam.backend.ssp_model.build_ssp_model`), metrics.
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
    Reacquisitions,
    TentativeContacts,
    nearest_in_gate,
    predict_known,
)
from graphslam.backend.config import FixConfig, SspModelConfig, check_parts
from graphslam.backend.contact_start import start_point
from graphslam.backend.estimate import Estimate
from graphslam.backend.screening import screen
from graphslam.baselines.common import (
    check_log,
    config_dict,
    filter_faults,
    gaussian_log_likelihood,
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
        1σ (m) of the weak prior around a new contact's start point, as the
        smoother's [300]; the contact's stored detections then update it.
    outlier_nis : float or None
        Reject a sonar update whose NIS exceeds this [100]; None: accept all.
    contact_init_delay_pings : int
        A new contact waits this many pings after its first detection before
        it starts, as the smoother's (``SmootherConfig.contact_init_delay_pings``) [2].
    restart_after_lost : int or None
        A contact whose last this many detections could not update it (no
        eigenray at the estimate, or NIS above ``outlier_nis``) is
        marginalized out and starts again from its next detections [3]: one
        EKF step at a time cannot leave a wrong linearization, which the
        smoother relinearizes. None: never.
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
    contact_init_delay_pings: int = 2
    restart_after_lost: int | None = 3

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
            integer_min={"contact_init_delay_pings": 0, "restart_after_lost": 1},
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

    def __init__(self, log: MissionLog, config: EkfConfig, report=None):
        self.log = log
        self.config = config
        self.model, self.eof_group = ssp_model(
            log,
            config.ssp,
        )
        self.noise = SensorFigures.from_log(log)
        self.tentative = TentativeContacts(config.association)
        self.reacquisitions = Reacquisitions(config.association)
        self.counts = {
            "sonar_updates": 0,
            "sonar_rejected": 0,
            "sonar_no_eigenray": 0,
            "associated_detections": 0,
            "contacts_started_by_association": 0,
            "skipped_unlabelled_detections": 0,
            "nav_fixes_applied": 0,
            "contacts_started": 0,
            "contacts_restarted": 0,
            "contacts_reacquired": 0,
        }
        self.lost: dict[int, int] = {}  # contact id -> detections in a row not used
        # For the fault report (rows of the screened log's detections).
        self.report = report
        self.used_rows: set[int] = set()
        self.no_ray_rows: set[int] = set()
        self.rejected: list[tuple[int, float]] = []
        self.n_unlabelled = 0
        # Contact id -> its detections before it starts (see _hit).
        self.pending: dict[int, list] = {}
        self.travel_m = np.zeros(3)  # the logged INS velocity integrated since the first ping
        self.time_s = 0.0
        self.nis: list[tuple[int, int, float]] = []

    def faults(self) -> dict:
        """``Estimate.info["faults"]``: the screening report and what the run saw."""
        det = self.log.detections
        waiting = {hit[1].row for hits in self.pending.values() for hit in hits}
        labelled = {r for r in self.no_ray_rows - self.used_rows if det.detection_id[r] >= 0}
        unlabelled_used = int(np.sum(det.detection_id[sorted(self.used_rows)] < 0))
        return filter_faults(
            self.report,
            self.log,
            no_eigenray_rows=labelled | waiting,
            rejected_rows=[r for r, _ in self.rejected],
            rejected_nis=[v for _, v in self.rejected],
            n_unassociated=self.n_unlabelled - unlabelled_used,
            associated=self.counts["associated_detections"],
            contacts_started=self.counts["contacts_started_by_association"],
            skipped=self.counts["skipped_unlabelled_detections"],
        )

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

    def sonar_cov(
        self, state: FilterState, contact_m, arrival, sonar_m=None, coefficients=None
    ) -> np.ndarray:
        """R of a detection: sonar σ, heading σ on the bearing, and the EOF representation error.

        ``sonar_m`` and ``coefficients`` are where the sonar was and the
        profile [the state's current ones].
        """
        R = measurement_cov(arrival, self.noise.sigma_heading_rad)
        if self.config.ssp.representation_error and state.n_eof:
            sonar = state.x[POS] if sonar_m is None else sonar_m
            coeff = state.coefficients() if coefficients is None else coefficients
            extra = representation_covariance(arrival, self.model, sonar, contact_m, coeff)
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
            if record:
                self.no_ray_rows.add(arrival.row)
            return None
        nu, H, R = parts
        S = H @ state.P @ H.T + R
        nis = float(nu @ np.linalg.solve(S, nu))
        if record:
            self.nis.append((ping_index, cid, nis))
        if self.config.outlier_nis is not None and nis > self.config.outlier_nis:
            self.counts["sonar_rejected"] += int(record)
            if record:
                self.rejected.append((arrival.row, nis))
            return None
        _, ll = self._update(state, nu, H, R)
        self.counts["sonar_updates"] += int(record)
        if record:
            self.used_rows.add(arrival.row)
        return nis, ll

    def start_contact(self, state: FilterState, cid: int, point, hits) -> float | None:
        """Augment the state with contact ``cid`` at ``point`` and update it with ``hits``.

        As the smoother starts a contact: a weak prior (``contact_prior_sigma_m``,
        uncorrelated with the rest) around the start point, and every stored
        detection of the contact. ``hits`` are ``(arrival, displacement)``
        pairs, the displacement (3,) being the sonar's estimated motion from
        that detection's ping to now (the filter holds only the current pose,
        so an earlier sonar position is the current one minus that
        displacement; the process noise between is left out). The update is
        the iterated EKF (:meth:`iterated_update`). Returns its
        log-likelihood, or None (state unchanged) when no hit has an eigenray
        at the start.
        """
        n = state.x.size
        trial = FilterState(
            np.concatenate([state.x, np.asarray(point, dtype=float)]),
            np.zeros((n + 3, n + 3)),
            state.n_eof,
            state.contact_ids + [cid],
        )
        trial.P[:n, :n] = state.P
        trial.P[n:, n:] = np.eye(3) * self.config.contact_prior_sigma_m**2
        res = self.iterated_update(trial, cid, hits)
        if res is None:
            return None
        state.x, state.P, state.contact_ids = trial.x, trial.P, trial.contact_ids
        return res[0]

    def iterated_update(self, state: FilterState, cid: int, hits, max_iterations: int = 20):
        """Iterated EKF update with the stacked detections of one contact (in place).

        Gauss–Newton on the MAP cost of the prior N(x⁻, P⁻) and the detections
        (Bell and Cathey 1993), which is what the smoother solves: from the
        iterate x_i the step goes to x⁻ + K_i (z − h(x_i) − H_i (x⁻ − x_i)),
        K_i = P⁻ H_iᵀ (H_i P⁻ H_iᵀ + R_i)⁻¹ (the first iterate is the plain
        EKF update); a step that raises the cost, or loses the eigenray of a
        detection, is halved (up to 8 times; then the iteration stops where
        it is). Iteration ends when the accepted step is below a millimetre;
        the covariance is the Joseph form with the gain at the last iterate.
        One EKF step is not enough along a turning ray: the arrival's time
        and angle change with the contact's depth and the profile by orders
        of magnitude over a weak prior's spread, and a full step can leave
        every eigenray. ``hits`` are ``(arrival, displacement)`` pairs as in
        :meth:`start_contact`; R of each detection (sonar σ, heading σ, EOF
        representation error) is taken at each iterate, and a detection
        without an eigenray there is left out of it (the smoother's factor
        is inactive there).

        Returns ``(log-likelihood, NIS)`` of the stacked innovation at x⁻
        (the plain EKF's), or None (state unchanged) when no detection has
        an eigenray at x⁻.
        """
        x0, P0 = state.x.copy(), state.P
        chol = np.linalg.cholesky(P0 + 1e-12 * np.max(np.diag(P0)) * np.eye(x0.size))

        def linearize(x):
            # (H, R, K, S, ν of the step, used, MAP cost) at x, or None without eigenrays.
            rows = self._stacked(state, x, cid, hits)
            if rows is None:
                return None
            err, H, R, used = rows
            w = np.linalg.solve(chol, x - x0)
            cost = float(w @ w) + float(err @ np.linalg.solve(R, err))
            PHt = P0 @ H.T
            S = 0.5 * (H @ PHt + R + (H @ PHt + R).T)
            return H, R, np.linalg.solve(S, PHt.T).T, S, -err - H @ (x0 - x), len(used), cost

        lin = linearize(x0)
        if lin is None:
            return None
        first = gaussian_log_likelihood(lin[4], lin[3])
        xi = x0
        for _ in range(max_iterations):
            _, _, K, _, nu, n_used, cost = lin
            step = x0 + K @ nu - xi
            accepted = None
            for _ in range(9):
                trial = linearize(xi + step)
                if trial is not None and trial[5] >= n_used and trial[6] <= cost:
                    accepted = trial
                    break
                step = 0.5 * step
            if accepted is None:
                break
            xi, lin = xi + step, accepted
            if np.max(np.abs(step)) < 1e-3:
                break
        H, R, K = lin[:3]
        IKH = np.eye(x0.size) - K @ H
        P = IKH @ P0 @ IKH.T + K @ R @ K.T
        state.x, state.P = xi, 0.5 * (P + P.T)
        return first

    def _stacked(self, state: FilterState, x, cid: int, hits):
        """Stacked residuals (predicted − measured), Jacobians and noise of ``hits`` at ``x``.

        Returns ``(err (3m,), H (3m, n), R (3m, 3m), used)`` over the m hits
        with an eigenray at ``x`` (their indices ``used``), or None.
        """
        sl = state.contact_slice(cid)
        coeff = x[state.eof] if state.n_eof else None
        errs, rows, noise, used = [], [], [], []
        for i, (arrival, disp) in enumerate(hits):
            sonar = x[POS] - disp
            err, hs, hc, ha, ok = acoustic_error(arrival, self.model, sonar, x[sl], coeff)
            if not ok:
                continue
            H = np.zeros((3, x.size))
            H[:, POS] = hs
            H[:, sl] = hc
            if state.n_eof:
                H[:, state.eof] = ha
            errs.append(err)
            rows.append(H)
            noise.append(self.sonar_cov(state, x[sl], arrival, sonar, coeff))
            used.append(i)
        if not used:
            return None
        return np.concatenate(errs), np.vstack(rows), _block_diag(noise), used

    def sonar_updates(self, states: list, ping) -> list:
        """The ping's FLS detections in every state: contacts due start, then each detection.

        As the smoother's builder: contacts whose first detection is
        ``contact_init_delay_pings`` old start first (:meth:`start_pending`),
        then every detection of the ping is associated and used
        (:func:`process_detection`). Decisions are taken on ``states[0]``.
        Returns the log-likelihood of the updates in each state.
        """
        self.travel_m = self.travel_m + ping.odometry_m
        self.time_s = ping.time_s
        lls = np.array(self.start_pending(states, ping.index))
        for arrival, did in zip(ping.arrivals, ping.detection_id, strict=True):
            lls += process_detection(self, states, arrival, int(did), ping.index)
        return lls.tolist()

    def _hit(self, k: int, arrival) -> tuple:
        """A stored detection: (ping, arrival, INS travel so far (3,), time)."""
        return (k, arrival, self.travel_m.copy(), self.time_s)

    def _sonar_then(self, state: FilterState, hit) -> np.ndarray:
        """Where the sonar was at a stored detection: now, minus the INS travel since
        (corrected by the state's β), as the smoother's odometry ties the two poses."""
        _, _, travel, t = hit
        moved = self.travel_m - travel
        moved[:2] -= state.x[BIAS] * (self.time_s - t)
        return state.x[POS] - moved

    def wait(self, states: list, cid: int, arrival, k: int) -> list:
        """Store a detection of a contact not started yet (it starts in :meth:`start_pending`).

        With ``contact_init_delay_pings`` 0 the contact starts at once, from
        this detection, as the smoother's. Returns the log-likelihood in each state.
        """
        hits = self.pending.setdefault(cid, [])
        hits.append(self._hit(k, arrival))
        if self.config.contact_init_delay_pings > 0:
            return [0.0] * len(states)
        lls = self.start(states, cid, hits)
        if lls is not None:
            del self.pending[cid]
        return lls or [0.0] * len(states)

    def start_pending(self, states: list, k: int) -> list:
        """Start the contacts whose first detection is ``contact_init_delay_pings`` old.

        As the smoother's builder (``_retry_pending``): each starts at
        :func:`graphslam.backend.contact_start.start_point` of its latest
        stored detection through the current SSP estimate — the candidate
        that fits all its stored detections best — with all of them
        (:meth:`start`); one with no such candidate waits on.
        """
        lls = np.zeros(len(states))
        for cid in sorted(self.pending):
            hits = self.pending[cid]
            if k - hits[0][0] < self.config.contact_init_delay_pings:
                continue
            started = self.start(states, cid, hits)
            if started is not None:
                del self.pending[cid]
                lls += started
        return lls.tolist()

    def start(self, states: list, cid: int, hits, point=None) -> list | None:
        """Start contact ``cid`` in every state from its stored ``hits``; None if it cannot.

        ``hits`` as :meth:`_hit` makes them; ``point`` (absolute east, north,
        depth) where to start [None: :func:`~graphslam.backend.contact_start.start_point`
        of the latest hit, fitting them all]. Decided on ``states[0]``,
        placed in each state at the same offset from the sonar; returns the
        log-likelihood in each state.
        """
        lead = states[0]
        then = [self._sonar_then(lead, hit) for hit in hits]
        if point is None:
            point = start_point(
                self.model,
                lead.coefficients(),
                [(sonar, hit[1]) for sonar, hit in zip(then, hits, strict=True)],
            )
            if point is None:
                return None
        offset = np.asarray(point, dtype=float) - lead.x[POS]
        lls = []
        for s in states:
            where = np.array([s.x[0] + offset[0], s.x[1] + offset[1], float(point[2])])
            moved = [(hit[1], s.x[POS] - self._sonar_then(s, hit)) for hit in hits]
            ll = self.start_contact(s, cid, where, moved)
            if ll is None:
                # Keep the layouts equal: a contact that one state cannot place is dropped.
                for t in states:
                    if cid in t.contact_ids:
                        _drop_contact(t, cid)
                return None
            lls.append(ll)
        self.counts["contacts_started"] += 1
        self.used_rows.update(hit[1].row for hit in hits)
        return lls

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

    def unlabelled_contact(self, state: FilterState, arrival, k: int):
        """``(new contact id, tentative)`` when this unassociated detection confirms a
        tentative contact (:class:`~graphslam.backend.association.TentativeContacts`),
        else None.

        The detection's place is :func:`~graphslam.backend.contact_start.start_point`
        of it alone, as the smoother's; each hit is kept as :meth:`_hit` makes it.
        """
        point = start_point(self.model, state.coefficients(), [(state.x[POS], arrival)])
        if point is None:
            self.counts["skipped_unlabelled_detections"] += 1
            return None
        confirmed = self.tentative.hit(k, point, self._hit(k, arrival))
        if confirmed is None:
            return None
        cid = NEW_CONTACT_ID + self.counts["contacts_started_by_association"]
        self.counts["contacts_started_by_association"] += 1
        return cid, confirmed


def _contacts_of(state: FilterState):
    ids = np.array(state.contact_ids, dtype=int)
    pos = np.array([state.x[state.contact_slice(c)] for c in state.contact_ids]).reshape(-1, 3)
    cov = np.array(
        [state.P[state.contact_slice(c), state.contact_slice(c)] for c in state.contact_ids]
    ).reshape(-1, 3, 3)
    return ids, pos, cov


class AbeEkf:
    """The ABE EKF as an :class:`~graphslam.baselines.contract.Estimator`.

    Consistency. Position: over 20 seeds of sab-transit-segment its ANEES
    is 0.674 against [0.675, 1.388] (``benchmarks/consistency_mc.py --method
    abe-ekf``): just below, as the start fix's error, the same 20 draws for
    every method, dominates (dead reckoning 0.758, the smoother 0.701).
    Contacts: with the true profile they are consistent (the uniform world
    of ``tests/test_graph.py`` for 90 s, 10 seeds: contact ANEES 0.89 in
    [0.67, 1.39]); where the profile is estimated they are not, by
    construction. An EKF linearizes each detection once, at the estimate of
    its time, and the contact depth and the EOF coefficients trade off
    along a weakly observable direction; detections linearized at different
    estimates of the same unobservable quantity add information the data do
    not hold (the EKF-SLAM inconsistency: Julier and Uhlmann 2001; Huang,
    Mourikis and Roumeliotis 2010), where the smoother relinearizes every
    factor. Measured on the same 20 seeds: contact ANEES 1.96 against
    [0.82, 1.20] (the smoother 0.92; 0.97 without its seabed factors, with
    the static sonar of format 1.0); the mean NIS of the sonar updates
    stays near its 3 dof (2.7 on the worst seeds), so the association is
    not the cause, and iterating every update (IEKF), which still
    linearizes each detection at the estimate of its own time, made it
    worse (15 against 5 on the four worst seeds). Along rays launched
    upward that turn near the surface (seed-4.1 with the sonar at 60 m,
    seeds 1–10) one contact in ten still ends 150 m shallow at 6σ (contact
    ANEES 4.0; 30.6 before contacts started as the smoother's; the
    smoother 3.5).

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

        The log is screened first, as the smoother's
        (:func:`graphslam.backend.screening.screen`). ``info`` holds the
        fault report (``faults``, as the smoother's), the sonar NIS per
        update (``nis_ping``, ``nis_contact``, ``nis``), the contact estimate
        after every ping (``contact_history_m`` (K, J, 3),
        ``contact_history_sigma_m`` (K, J, 3), NaN before a contact is seen)
        and update counts.
        """
        log, report = screen(log.without_truth())
        check_log(log, "abe-ekf")
        cfg = self.config
        abe = AbeModel(log, cfg, report)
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
                abe.sonar_updates([state], ping)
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
        abe.n_unlabelled += 1
        if not abe.config.association.enabled:
            abe.counts["skipped_unlabelled_detections"] += 1
            return lls
        cid = abe.associate(lead, arrival)
        if cid is not None and abe.reacquisitions.stale(cid, k):
            # The shared re-acquisition rule; a filter cannot apply the held detections
            # at their own (past) poses, so the one that confirms it is applied.
            if abe.reacquisitions.hold(cid, k) is None:
                return lls
            abe.counts["contacts_reacquired"] += 1
        if cid is not None:
            abe.counts["associated_detections"] += 1
        else:
            confirmed = abe.unlabelled_contact(lead, arrival, k)
            if confirmed is None:
                return lls
            # As the smoother: a confirmed tentative starts at once, at its point,
            # with all its detections.
            cid, tentative = confirmed
            hits = [hit for _, hit in tentative.hits]
            abe.reacquisitions.seen(cid, k)
            return abe.start(states, cid, hits, point=tentative.point_m) or lls
    else:
        cid = did
    if cid in lead.contact_ids:
        abe.reacquisitions.seen(cid, k)
        for i, s in enumerate(states):
            res = abe.sonar_update(s, cid, arrival, k, record=i == 0)
            if res is not None:
                lls[i] = res[1]
            if i == 0:
                abe.lost[cid] = abe.lost.get(cid, 0) + 1 if res is None else 0
        limit = abe.config.restart_after_lost
        if limit is None or abe.lost.get(cid, 0) < limit:
            return lls
        # The estimate has lost the contact (no eigenray, or its detections rejected):
        # marginalize it out (exact in an EKF) and start it again from its next detections.
        for s in states:
            _drop_contact(s, cid)
        del abe.lost[cid]
        abe.counts["contacts_restarted"] += 1
        return lls
    return abe.wait(states, cid, arrival, k)


def _block_diag(blocks) -> np.ndarray:
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        out[i : i + b.shape[0], i : i + b.shape[0]] = b
        i += b.shape[0]
    return out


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
        info["faults"] = abe.faults()
        info["contacts_waiting"] = len(abe.pending)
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
