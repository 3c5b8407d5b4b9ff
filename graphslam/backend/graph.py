"""Factor graphs from a mission log, solved online (iSAM2, one update per ping) or in batch.

The graph has one position X(k) and one INS bias B(k) per ping, one
variable L(j) per contact and one coefficient vector A(e) per sound speed
epoch. Per ping the builder adds: INS odometry from the previous ping (the
logged velocity integrated between the two ping times, corrected by B), the
bias random walk, the depth sensor, the velocimeter, any NAV fix taken at
that ping (with a tight prior β = 0 when fixes reset the INS, as in the
seed), and one ray-traced acoustic factor per FLS detection. Contacts are
identified by the sonar's track ids (``detection_id``) when it has them;
detections without an id (and false alarms) go through data association:
gating on the innovation distance to the known contacts, and new contacts
confirmed by repeated hits at one place (see ``GraphBuilder._associate``).
A new contact is initialized by inverting its return through the current
SSP estimate, with a weak prior, and Huber kernels limit what an outlier
can pull. The EOF basis comes from the log's
historical casts of the region the mission is in; the coefficients start
at their prior (zero: the regional mean profile).

Online and batch use exactly the same factors (:class:`GraphBuilder` makes
them once per ping), so the same log gives the same answer both ways within
solver tolerance. The estimator never sees the truth: it takes
``log.without_truth()``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors import linear
from factors.acoustic import FactorStats, FlsArrival, SspModel, acoustic_factor, velocimeter_factor
from factors.keys import A, B, L, X
from graphslam.acoustics import build_eof_basis
from graphslam.acoustics.measurement import predict_fls, wrap_angle
from graphslam.acoustics.raytrace import invert
from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.estimate import Estimate
from graphslam.missionlog import MissionLog

log_ = logging.getLogger(__name__)

NEW_CONTACT_ID = 1_000_000  # ids of contacts started by data association


@dataclass(frozen=True, kw_only=True)
class SmootherConfig:
    """Options of the factor-graph smoother (defaults in brackets).

    Parameters
    ----------
    eof_group : str or None
        Historical-cast group to build the EOF basis from [None: the group
        of the cast nearest to the start position, "watch" casts excluded].
    n_eof_modes : int
        EOF modes kept [3], at most n_casts - 1.
    eof_epoch_pings : int or None
        Start a new SSP epoch every this many pings, tied to the previous
        one by a random walk [None: one epoch for the whole log].
    eof_walk_sigma_mps : float
        1σ change of each coefficient between epochs (m/s) [0.5].
    fixed_profile : bool
        Do not estimate the SSP: use the basis mean as a known profile [False].
    use_velocimeter : bool
        Add the sound velocimeter factors [True].
    huber_k : float or None
        Huber threshold of the acoustic factors in σ [3.0]; None: Gaussian.
    initial_bias_sigma_mps : float
        Prior 1σ of β at the first ping (m/s) [0.05].
    fix_resets_bias : bool
        A NAV fix resets the INS: tight prior β = 0 at that ping [True].
    fix_window_s : float
        A fix belongs to a ping within this time (s) [1.0].
    relinearize_threshold : float
        iSAM2 relinearization threshold [0.01].
    factorization : str
        iSAM2 factorization, "QR" (robust to ill-conditioning) or "CHOLESKY" ["QR"].
    batch_iterations : int
        Extra relinearizing iSAM2 passes after a batch update [10].
    optimizer : str
        "dogleg" (iSAM2 with a trust region) or "gauss-newton" ["dogleg"].
    contact_prior_sigma_m : float
        A weak prior (1σ, m) on each new contact around its first inversion
        [300]: it keeps the system determinate while a contact's factors are
        inactive (no eigenray at the current estimate).
    fixed_lag_s : float or None
        Online only: keep poses and biases of the last ``fixed_lag_s``
        seconds in the smoother and marginalize older ones
        (``IncrementalFixedLagSmoother``) for bounded latency on long
        missions; contacts and the SSP epoch stay while they are observed
        [None: full iSAM2].
    associate : bool
        Associate detections without a track id to contacts (gating) and
        start new contacts from repeated unassociated detections [True];
        False: skip them.
    association_sigma_m, tentative_radius_m, confirm_hits, confirm_window_pings
        Gate spread of a contact's position (m) [15]; how close (m) two
        inversions must fall to be one tentative contact [40]; detections that
        confirm it [2] within this many pings [3].
    marginals : bool
        Compute marginal covariances of every variable [True].
    """

    eof_group: str | None = None
    n_eof_modes: int = 3
    eof_epoch_pings: int | None = None
    eof_walk_sigma_mps: float = 0.5
    fixed_profile: bool = False
    use_velocimeter: bool = True
    huber_k: float | None = 3.0
    initial_bias_sigma_mps: float = 0.05
    fix_resets_bias: bool = True
    fix_window_s: float = 1.0
    relinearize_threshold: float = 0.01
    factorization: str = "QR"
    batch_iterations: int = 10
    marginals: bool = True
    optimizer: str = "dogleg"
    contact_prior_sigma_m: float = 300.0
    fixed_lag_s: float | None = None
    associate: bool = True
    association_sigma_m: float = 15.0
    tentative_radius_m: float = 40.0
    confirm_hits: int = 2
    confirm_window_pings: int = 3


def _sensor(log: MissionLog, sensor: str, key: str, default: float) -> float:
    value = log.sensors.get(sensor, {}).get(key, default)
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def choose_eof_group(log: MissionLog, start_east_m: float, start_north_m: float) -> str:
    """The group of the historical cast nearest to the start ("watch" casts excluded)."""
    groups = log.casts.group
    usable = np.flatnonzero(groups != "watch")
    if usable.size == 0:
        usable = np.arange(len(log.casts))
    if usable.size == 0:
        raise ValueError("the mission log has no historical casts to build an SSP model from")
    d = np.hypot(log.casts.east_m[usable] - start_east_m, log.casts.north_m[usable] - start_north_m)
    return str(groups[usable[int(np.argmin(d))]])


def build_ssp_model(
    log: MissionLog, config: SmootherConfig, start_east_m: float, start_north_m: float
) -> tuple[SspModel, str]:
    group = config.eof_group or choose_eof_group(log, start_east_m, start_north_m)
    profiles = [p for p, g in zip(log.cast_profiles(), log.casts.group, strict=True) if g == group]
    if not profiles:
        raise ValueError(f"no historical cast in group '{group}'")
    if len(profiles) < 2:
        return SspModel.fixed(profiles[0]), group
    n_modes = min(config.n_eof_modes, len(profiles) - 1)
    basis = build_eof_basis(profiles, n_modes=n_modes, group=group)
    if config.fixed_profile:
        return SspModel.fixed(basis.profile(np.zeros(basis.n_modes))), group
    return SspModel.eof(basis), group


def _integrate_velocity(t, v, t0, t1) -> float:
    """∫ v dt over [t0, t1] with v linear between samples."""
    inside = (t > t0) & (t < t1)
    tt = np.concatenate([[t0], t[inside], [t1]])
    vv = np.interp(tt, t, v)
    return float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)))


@dataclass
class GraphBuilder:
    """Turns a mission log into factors and initial values, one ping at a time."""

    log: MissionLog
    config: SmootherConfig = field(default_factory=SmootherConfig)

    def __post_init__(self) -> None:
        log = self.log
        if len(log.pings) == 0:
            raise ValueError("the mission log has no FLS pings")
        self.dr = dead_reckoning(log)
        e0, n0, _ = self.dr.at(log.pings.time_s[0])
        self.model, self.eof_group = build_ssp_model(log, self.config, float(e0), float(n0))
        self.stats = FactorStats()
        self.sigma_v = _sensor(log, "ins", "sigma_velocity_mps", 0.01)
        self.sigma_rw = _sensor(log, "ins", "bias_random_walk_mps_per_sqrt_s", 0.01)
        self.sigma_depth = _sensor(log, "depth", "sigma_m", 0.1)
        self.sigma_c = _sensor(log, "velocimeter", "sigma_mps", 0.02)
        dt_ins = np.diff(log.ins.time_s)
        self.ins_interval = float(np.median(dt_ins)) if dt_ins.size else 1.0
        self.heading = np.unwrap(log.ins.heading_rad)
        self.contacts_seen: dict[int, int] = {}
        self.skipped_unlabelled = 0
        self.associated = 0
        self.n_new_contacts = 0
        self.tentative: list[dict] = []
        self._det_rows = np.split(
            np.arange(len(log.detections)),
            np.searchsorted(log.detections.ping_index, np.arange(1, len(log.pings))),
        )

    # -- helpers -----------------------------------------------------------------

    def epoch_of(self, k: int) -> int:
        n = self.config.eof_epoch_pings
        return 0 if not n else k // int(n)

    def heading_at(self, t: float) -> float:
        return float(np.interp(t, self.log.ins.time_s, self.heading))

    def n_epochs(self) -> int:
        return self.epoch_of(len(self.log.pings) - 1) + 1

    # -- one ping ---------------------------------------------------------------

    def ping(self, k: int, estimate_of) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Factors and new variables of ping k.

        ``estimate_of(key)`` returns the current estimate of an existing
        variable (for initial guesses); it is only called for keys of
        earlier pings.
        """
        log, cfg = self.log, self.config
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        t = float(log.pings.time_s[k])
        epoch = self.epoch_of(k)
        k_coeff = self.model.n_coefficients
        # Pose and bias: dead reckoning from the previous estimate.
        if k == 0:
            e, n, _ = self.dr.at(t)
            z = float(np.interp(t, log.depth.time_s, log.depth.depth_m)) if len(log.depth) else 0
            values.insert(X(0), np.array([float(e), float(n), z]))
            values.insert(B(0), np.zeros(2))
            graph.add(linear.bias_prior(0, np.zeros(2), cfg.initial_bias_sigma_mps))
        else:
            t_prev = float(log.pings.time_s[k - 1])
            dt = t - t_prev
            disp = np.array(
                [
                    _integrate_velocity(log.ins.time_s, log.ins.velocity_east_mps, t_prev, t),
                    _integrate_velocity(log.ins.time_s, log.ins.velocity_north_mps, t_prev, t),
                    _integrate_velocity(log.ins.time_s, log.ins.velocity_down_mps, t_prev, t),
                ]
            )
            sig = linear.odometry_sigmas(
                dt,
                sigma_velocity_mps=self.sigma_v,
                sample_interval_s=self.ins_interval,
                sigma_rw=self.sigma_rw,
            )
            graph.add(linear.ins_odometry(k - 1, dt, disp, sig))
            graph.add(linear.bias_random_walk(k - 1, dt, self.sigma_rw))
            x_prev, b_prev = estimate_of(X(k - 1)), estimate_of(B(k - 1))
            values.insert(X(k), x_prev + disp - np.r_[b_prev * dt, 0.0])
            values.insert(B(k), b_prev.copy())
        # SSP epoch.
        if k_coeff and (k == 0 or self.epoch_of(k - 1) != epoch):
            if epoch == 0:
                graph.add(linear.eof_prior(0, self.model.basis.prior_variance))
                values.insert(A(0), np.zeros(k_coeff))
            else:
                graph.add(
                    linear.eof_random_walk(epoch - 1, np.full(k_coeff, cfg.eof_walk_sigma_mps))
                )
                values.insert(A(epoch), estimate_of(A(epoch - 1)).copy())
        # Depth sensor and velocimeter at the ping time.
        if len(log.depth):
            z = float(np.interp(t, log.depth.time_s, log.depth.depth_m))
            graph.add(linear.depth_measurement(k, z, self.sigma_depth))
        if cfg.use_velocimeter and k_coeff and len(log.velocimeter):
            c = float(np.interp(t, log.velocimeter.time_s, log.velocimeter.speed_mps))
            graph.add(velocimeter_factor(k, c, self.sigma_c, self.model, epoch=epoch))
        # NAV fixes taken at this ping.
        near = np.flatnonzero(np.abs(log.navfix.time_s - t) <= cfg.fix_window_s)
        for i in near:
            if k > 0 and abs(log.navfix.time_s[i] - log.pings.time_s[k - 1]) < abs(
                log.navfix.time_s[i] - t
            ):
                continue
            graph.add(
                linear.nav_fix(
                    k, log.navfix.east_m[i], log.navfix.north_m[i], log.navfix.sigma_m[i]
                )
            )
            if cfg.fix_resets_bias:
                graph.add(linear.bias_prior(k, np.zeros(2), 1e-4))
        # FLS detections.
        heading = self.heading_at(t)
        sonar_guess = values.atVector(X(k))
        det = log.detections
        unlabelled = []
        for row in self._det_rows[k]:
            cid = int(det.detection_id[row])
            arrival = FlsArrival(
                two_way_time_s=float(det.two_way_time_s[row]),
                elevation_rad=float(det.elevation_rad[row]),
                bearing_rad=float(det.bearing_rad[row]),
                sigma_time_s=float(det.sigma_time_s[row]),
                sigma_elevation_rad=float(det.sigma_elevation_rad[row]),
                sigma_bearing_rad=float(det.sigma_bearing_rad[row]),
                heading_rad=heading,
            )
            if cid < 0:
                unlabelled.append(arrival)
                continue
            self._add_observation(graph, values, k, cid, arrival, sonar_guess, estimate_of, epoch)
        if unlabelled and cfg.associate:
            self._associate(graph, values, k, unlabelled, sonar_guess, estimate_of, epoch)
        else:
            self.skipped_unlabelled += len(unlabelled)
        return graph, values

    def _add_observation(
        self, graph, values, k, cid, arrival, sonar_guess, estimate_of, epoch, guess=None
    ) -> bool:
        cfg = self.config
        if cid not in self.contacts_seen:
            if guess is None:
                guess = self._initial_contact(arrival, sonar_guess, estimate_of, epoch, values)
            if guess is None:
                return False
            values.insert(L(cid), guess)
            graph.add(linear.contact_prior(cid, guess, np.full(3, cfg.contact_prior_sigma_m)))
            self.contacts_seen[cid] = k
        graph.add(
            acoustic_factor(
                k, cid, arrival, self.model, epoch=epoch, huber_k=cfg.huber_k, stats=self.stats
            )
        )
        return True

    def _contact_estimate(self, cid, values, estimate_of):
        key = L(cid)
        return values.atVector(key) if values.exists(key) else estimate_of(key)

    def _associate(self, graph, values, k, arrivals, sonar_guess, estimate_of, epoch):
        """Gate unlabelled detections to contacts; confirm new ones on a second hit.

        A detection joins the known contact with the smallest innovation
        distance d² = νᵀ S⁻¹ ν, S = R + H_L (σ_a² I) H_Lᵀ (σ_a =
        ``association_sigma_m``), if d² is inside the 99 % χ²(3) gate.
        Otherwise its inversion starts (or extends) a tentative contact; one
        with ``confirm_hits`` detections within ``confirm_window_pings``
        becomes a contact (id from ``NEW_CONTACT_ID``) with all its stored
        detections as factors. False alarms rarely repeat at one place, so
        they die as tentatives.
        """
        cfg = self.config
        gate = 11.345  # chi2(3) 99 %
        ssp = self._current_profile(epoch, values, estimate_of)
        known = sorted(self.contacts_seen)
        for arrival in arrivals:
            best, best_d2 = None, gate
            if known:
                pos = np.array([self._contact_estimate(c, values, estimate_of) for c in known])
                pred = predict_fls(
                    ssp,
                    sonar_east_m=sonar_guess[0],
                    sonar_north_m=sonar_guess[1],
                    sonar_depth_m=float(np.clip(sonar_guess[2], ssp.top_m, ssp.bottom_m)),
                    heading_rad=arrival.heading_rad,
                    contact_east_m=pos[:, 0],
                    contact_north_m=pos[:, 1],
                    contact_depth_m=np.clip(pos[:, 2], ssp.top_m, ssp.bottom_m),
                    elevation_hint_rad=np.full(len(known), arrival.elevation_rad),
                    two_way_time_hint_s=np.full(len(known), arrival.two_way_time_s),
                    hint_sigmas=(arrival.sigma_time_s, arrival.sigma_elevation_rad),
                    bottom_depth_m=float(np.clip(pos[:, 2].max(), ssp.top_m, ssp.bottom_m)),
                )
                meas = np.array(
                    [arrival.two_way_time_s, arrival.elevation_rad, arrival.bearing_rad]
                )
                r_cov = np.diag(arrival.noise_sigmas() ** 2)
                for i, cid in enumerate(known):
                    h = pred.measurement()[i]
                    if not np.all(np.isfinite(h)):
                        continue
                    nu = h - meas
                    nu[2] = wrap_angle(nu[2])
                    hl = pred.d_contact[i]
                    cov = r_cov + cfg.association_sigma_m**2 * hl @ hl.T
                    d2 = float(nu @ np.linalg.solve(cov, nu))
                    if d2 < best_d2:
                        best, best_d2 = cid, d2
            if best is not None:
                self._add_observation(
                    graph, values, k, best, arrival, sonar_guess, estimate_of, epoch
                )
                self.associated += 1
                continue
            point = self._initial_contact(arrival, sonar_guess, estimate_of, epoch, values)
            if point is None:
                self.skipped_unlabelled += 1
                continue
            self._tentative_hit(graph, values, k, arrival, point, sonar_guess, estimate_of, epoch)

    def _tentative_hit(self, graph, values, k, arrival, point, sonar_guess, estimate_of, epoch):
        cfg = self.config
        # Forget tentatives that went stale.
        self.tentative = [
            t for t in self.tentative if k - t["last_ping"] <= cfg.confirm_window_pings
        ]
        for t in self.tentative:
            if np.linalg.norm(t["point"][:2] - point[:2]) < cfg.tentative_radius_m:
                t["hits"].append((k, arrival))
                t["point"] = 0.5 * (t["point"] + point)
                t["last_ping"] = k
                if len(t["hits"]) >= cfg.confirm_hits:
                    cid = NEW_CONTACT_ID + self.n_new_contacts
                    self.n_new_contacts += 1
                    for kk, arr in t["hits"]:
                        self._add_observation(
                            graph,
                            values,
                            kk,
                            cid,
                            arr,
                            sonar_guess,
                            estimate_of,
                            epoch,
                            guess=t["point"],
                        )
                    self.tentative.remove(t)
                return
        self.tentative.append({"point": point, "hits": [(k, arrival)], "last_ping": k})

    def _current_profile(self, epoch, values, estimate_of):
        if not self.model.n_coefficients:
            return self.model.profile()
        key = A(epoch)
        coeff = values.atVector(key) if values.exists(key) else estimate_of(key)
        return self.model.profile(coeff)

    def _initial_contact(self, arrival, sonar, estimate_of, epoch, new_values):
        if self.model.n_coefficients:
            key = A(epoch)
            coeff = new_values.atVector(key) if new_values.exists(key) else estimate_of(key)
            ssp = self.model.profile(coeff)
        else:
            ssp = self.model.profile()
        r, z = invert(
            ssp,
            source_depth_m=float(np.clip(sonar[2], ssp.top_m, ssp.bottom_m)),
            two_way_time_s=arrival.two_way_time_s,
            elevation_rad=arrival.elevation_rad,
            reflect_surface=ssp.top_m == 0.0,
        )
        if not (np.isfinite(r) and np.isfinite(z)):
            return None
        az = arrival.heading_rad + arrival.bearing_rad
        return np.array(
            [sonar[0] + float(r) * np.sin(az), sonar[1] + float(r) * np.cos(az), float(z)]
        )


def _isam_params(config: SmootherConfig) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(config.relinearize_threshold)
    params.relinearizeSkip = 1
    params.setFactorization(config.factorization)
    if config.optimizer == "dogleg":
        # A trust region: the acoustic factors are strongly nonlinear where a
        # turning point nears a node, and a full Gauss-Newton step can throw
        # a contact out of the water column.
        params.setOptimizationParams(gtsam.ISAM2DoglegParams())
    if config.fixed_lag_s is not None:
        params.findUnusedFactorSlots = True
    return params


def _isam(config: SmootherConfig) -> gtsam.ISAM2:
    return gtsam.ISAM2(_isam_params(config))


def _products(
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
    contact = np.array([result.atVector(L(j)) for j in ids]).reshape(-1, 3)
    contact_cov = np.array([marginal(L(j), 3) if marginal else nan3 for j in ids]).reshape(-1, 3, 3)
    model = builder.model
    k_coeff = model.n_coefficients
    n_epochs = builder.n_epochs()
    if k_coeff:
        coeff = np.array([result.atVector(A(e)) for e in range(n_epochs)])
        coeff_cov = np.array(
            [
                marginal(A(e), k_coeff) if marginal else np.full((k_coeff, k_coeff), np.nan)
                for e in range(n_epochs)
            ]
        )
        depth = model.basis.depth_m
        speed = np.array([model.basis.speed(a) for a in coeff])
        jac = model.speed_jacobian()
        sigma = np.sqrt(np.maximum(np.einsum("mk,ekl,ml->em", jac, coeff_cov, jac), 0.0))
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
            "n_eof_modes": k_coeff,
            "acoustic_evaluations": builder.stats.evaluations,
            "acoustic_inactive": builder.stats.inactive,
            "skipped_unlabelled_detections": builder.skipped_unlabelled,
            "associated_detections": builder.associated,
            "contacts_started_by_association": builder.n_new_contacts,
            "tentative_contacts_left": len(builder.tentative),
        },
    )


def _marginal_fn(solver, enabled: bool):
    if not enabled:
        return None

    def marginal(key, dim):
        return _safe_marginal(solver, key, dim)

    return marginal


def smooth_online(
    log: MissionLog, config: SmootherConfig | None = None, *, progress=None
) -> Estimate:
    """iSAM2 with one update per ping (or its fixed-lag form); latency per ping is measured.

    ``progress`` is an optional callable (e.g. a tqdm bar's ``update``)
    called with 1 after each ping. With ``config.fixed_lag_s`` each pose's
    products are those it had when it left the window (its estimate and
    marginal covariance then).
    """
    config = config or SmootherConfig()
    log = log.without_truth()
    builder = GraphBuilder(log, config)
    lag = config.fixed_lag_s
    if lag is None:
        solver = _isam(config)
        isam = solver
    else:
        solver = gtsam.IncrementalFixedLagSmoother(float(lag), _isam_params(config))
        isam = solver.getISAM2()
    # Keep a handle on the linearization point for the solver's life: with it
    # every Python factor callback sees the internal Values instead of a copy.
    lin_point = isam.getLinearizationPoint()  # noqa: F841 (held on purpose)
    current = gtsam.Values()
    frozen = gtsam.Values()  # fixed-lag: estimates of keys that left the window
    frozen_cov: dict[int, np.ndarray] = {}
    last_seen: dict[int, float] = {}
    latency = np.full(len(log.pings), np.nan)
    t_start = time.perf_counter()
    times = log.pings.time_s
    for k in range(len(log.pings)):
        t0 = time.perf_counter()
        graph, values = builder.ping(k, current.atVector)
        if lag is None:
            solver.update(graph, values)
        else:
            stamp = float(times[k])
            new_stamps = {int(key): stamp for key in values.keys()}
            new_stamps.update(
                {int(key): stamp for key in graph.keyVector() if not frozen.exists(key)}
            )
            last_seen.update(new_stamps)
            # Variables older than the lag leave at this update: keep their products.
            for key, seen in list(last_seen.items()):
                if seen < stamp - lag:
                    frozen.insert(key, current.atVector(key))
                    if config.marginals:
                        frozen_cov[key] = _safe_marginal(solver, key, current.atVector(key).size)
                    del last_seen[key]
            solver.update(graph, values, new_stamps)
        current = solver.calculateEstimate()
        latency[k] = time.perf_counter() - t0
        if progress is not None:
            progress(1)
    run_time = time.perf_counter() - t_start
    if lag is not None:
        merged = gtsam.Values(frozen)
        for key in current.keys():
            if not merged.exists(key):
                merged.insert(key, current.atVector(key))
        current = merged
    marginal = _marginal_fn(solver, config.marginals)
    if lag is not None and marginal is not None:
        live = marginal

        def marginal(key, dim):
            return frozen_cov[key] if key in frozen_cov else live(key, dim)

    est = _products(
        builder, current, marginal, "isam2" if lag is None else "fixed-lag", latency, run_time
    )
    del lin_point
    return est


def _safe_marginal(solver, key, dim) -> np.ndarray:
    try:
        return np.asarray(solver.marginalCovariance(key))
    except RuntimeError:
        return np.full((dim, dim), np.nan)


def smooth_batch(log: MissionLog, config: SmootherConfig | None = None) -> Estimate:
    """The whole mission at once: one iSAM2 batch update, then relinearizing passes.

    (A ``LevenbergMarquardtOptimizer`` copies the Values for every Python
    factor at every iteration and does not scale; iSAM2 given the whole
    graph solves the same problem with its internal Values; DESIGN.md.)
    Initial values come from a dead-reckoning sweep of the same builder.
    """
    config = config or SmootherConfig()
    log = log.without_truth()
    builder = GraphBuilder(log, config)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    t_start = time.perf_counter()
    for k in range(len(log.pings)):
        g, v = builder.ping(k, values.atVector)
        graph.push_back(g)
        values.insert(v)
    isam = _isam(config)
    lin_point = isam.getLinearizationPoint()  # noqa: F841 (held on purpose)
    isam.update(graph, values)
    for _ in range(config.batch_iterations):
        isam.update()
    result = isam.calculateEstimate()
    run_time = time.perf_counter() - t_start
    latency = np.full(len(log.pings), np.nan)
    est = _products(
        builder, result, _marginal_fn(isam, config.marginals), "batch", latency, run_time
    )
    del lin_point
    return est
