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
import math
import time
from dataclasses import asdict, dataclass, field, replace

import gtsam
import numpy as np

from graphslam.acoustics import EOFBasis, build_eof_basis
from graphslam.acoustics.measurement import predict_fls
from graphslam.acoustics.model import (
    SspModel,
    acoustic_error,
    representation_covariance,
)
from graphslam.acoustics.raytrace import invert
from graphslam.backend.association import (
    GATE_CHI2,
    NEW_CONTACT_ID,
    ConfirmationRule,
    TentativeContacts,
)
from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.estimate import Estimate
from graphslam.backend.journal import (
    Journal,
    JournalError,
    encode_record,
    header_record,
)
from graphslam.backend.screening import runtime_faults, screen
from graphslam.factors import linear
from graphslam.factors.acoustic import (
    AcousticBlock,
    AcousticEvaluation,
    AcousticTerm,
    FactorStats,
    acoustic_term,
    velocimeter_factor,
)
from graphslam.factors.keys import A, B, L, S, X
from graphslam.factors.seabed import (
    FanReturns,
    fit_plane,
    on_seabed_factor,
    seabed_factor,
    seabed_points,
    seabed_sigmas,
)
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import ping_stream
from graphslam.units import wrap_pi
from graphslam.validation import check_config

log_ = logging.getLogger(__name__)

# Fixed lag: L(j) indices of contacts seen again after their variable left the window.
REACQUIRED_VARIABLE = 1 << 40
# iSAM2 relinearizes a variable when a component of its update exceeds these
# (SmootherConfig.relinearize_threshold): positions, contacts and seabed depth in m
# (seabed slopes: that depth over half a patch), EOF coefficients in m/s, and the
# INS bias, which only linear factors touch, effectively never. An acoustic factor
# linearized δ away from the estimate errs by about δ²/2r in range (5 mm for 1 m
# at 100 m, 0.03 σ of the two-way time); every update moves the whole track a
# little, so a tighter pose threshold relinearizes more poses each ping the longer
# the mission (0.2 m: 40 variables per update at ping 50, 180 at ping 350).
# The seed's NAV fix "resets β": a tight prior β = 0 at the fix's ping (m/s).
FIX_RESET_SIGMA_MPS = 1e-4
RELINEARIZE_THRESHOLDS = (("x", 1.0), ("l", 0.5), ("s", 0.2), ("a", 0.05), ("b", 1.0))


@dataclass(frozen=True, kw_only=True)
class SmootherConfig:
    """Options of the factor-graph smoother (defaults in brackets).

    Parameters
    ----------
    eof_group : str or None
        Historical-cast group to build the EOF basis from [None: the group
        of the cast nearest to the start position, "watch" casts excluded].
    n_eof_modes : int or None
        EOF modes kept, at most n_casts - 1 [None: all n_casts - 1; the
        prior from each mode's singular value keeps weak ones small].
    representation_error : bool
        Add the EOF basis' representation error (its leave-one-out misfit
        of the historical casts, :attr:`EOFBasis.residual_cov_m2s2`) to the
        velocimeter's noise at the array depth and, propagated through the
        eigenray, to each acoustic factor's noise [True]. Without it a
        velocimeter of 0.02 m/s forces the truncated model through c(z_k)
        and distorts the rest of the column.
    eof_epoch_pings : int or None
        Start a new SSP epoch every this many pings, tied to the previous
        one by a random walk [None: one epoch for the whole log]. Where the
        water changes along the track one profile cannot follow it: on
        seed-4.2-eof (the true c(55 m) moves 1.9 m/s in 10 min) a single
        epoch leaves EOF mode 1 3.8σ off, 100-ping epochs bring every mode
        within 2σ (``tests/test_acceptance.py``). Not the default: on the
        seed-5.2 loop 100-ping epochs made the SSP worse on two of three
        seeds (1.2 → 4.3 and 1.2 → 1.7 m/s; 4.3 → 3.5 on the third).
    eof_walk_sigma_mps : float
        1σ change of each coefficient between epochs (m/s) [0.5].
    eof_crossing : bool
        With ``eof_group`` None: start a new epoch with the local group's EOF
        basis where the dead-reckoned track enters another historical-cast
        group's area (the nearest cast's group changes) [True];
        docs/eof_crossing.md.
    eof_crossing_sigma_mps : float
        1σ of each new-basis coefficient about the old profile carried over
        at a crossing (m/s) [2.0]; the new group's own prior applies too.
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
    relinearize_threshold : float or tuple of (str, float)
        iSAM2 relinearizes a variable when a component of its update exceeds
        this: one number for every component of every variable (GTSAM's own
        form), or per variable kind, ``(("x", 0.2), ...)`` by the key letters
        of :mod:`graphslam.factors.keys` in their units (seabed slopes: the depth
        threshold over half a patch) [:data:`RELINEARIZE_THRESHOLDS`: 1 m
        for positions, 0.5 m for contacts]. The uniform 0.01 of earlier
        versions relinearized nearly every acoustic factor at every ping;
        0.2 m for positions and contacts still let the count grow with the
        mission.
    factorization : str
        iSAM2 factorization, "QR" (robust to ill-conditioning) or "CHOLESKY" ["QR"].
    batch_iterations : int
        Most linearizations of the batch smoother's Levenberg-Marquardt [10].
    optimizer : str
        "gauss-newton" or "dogleg" (iSAM2 with a trust region, which
        evaluates the error of the whole graph at every update, so its
        latency grows with the mission) ["gauss-newton"].
    contact_prior_sigma_m : float
        A weak prior (1σ, m) on each new contact around its first inversion
        [300]: it keeps the system determinate while a contact's factors are
        inactive (no eigenray at the current estimate).
    fixed_lag_s : float or None
        Online only: keep poses and biases of the last ``fixed_lag_s``
        seconds in the smoother and marginalize older ones
        (``IncrementalFixedLagSmoother``) for bounded latency on long
        missions; contacts and seabed patches stay while they are observed
        within the lag, the current SSP epoch always [None: full iSAM2]. A
        contact detected again after its variable left starts again as a
        new variable (``GraphBuilder.retire``): the revisit does not close
        the loop, which takes the full smoother.
    associate : bool
        Associate detections without a track id to contacts (gating) and
        start new contacts from repeated unassociated detections [True];
        False: skip them.
    association_sigma_m, tentative_radius_m, confirm_hits, confirm_window_pings
        Gate spread of a contact's position (m) [15]; how close (m) two
        inversions must fall to be one tentative contact [40]; detections that
        confirm it [3] within this many pings [3]. With 2, pairs of false
        alarms (0.5 per ping in the seed's scenarios) started spurious
        contacts whose later false-alarm associations dragged the track: on
        one seed-5.2-revisit log the bias estimate jumped 0.7 m/s and the
        final error reached 137 m (1.6 m RMSE and 9.4 m final with 3).
    marginals : bool
        Compute marginal covariances of every variable [True].
    contact_init_delay_pings : int
        A new contact waits this many pings before it is placed by inverting
        its latest detection with the SSP estimate of then [2]: the seabed
        factors of the first pings have corrected the historical profile by
        then, and a contact placed with the wrong profile can sit on the
        wrong ray family (a near-surface point for a refracted arrival) from
        which the solver does not return. 0: place it at once.
    contact_on_seabed_sigma_m : float or None
        Contacts are bottom objects: a factor ties each to the seabed plane
        of its patch with this 1σ (m; object height, roughness, and the
        plane's misfit at the contact) and a new contact starts on the
        seabed estimate [10.0]. None: contacts anywhere
        in the water column, placed by inversion alone.
    seabed : bool
        Add the seabed factors (:mod:`graphslam.factors.seabed`): each ping's FLS
        bottom returns must lie on the local seabed plane, estimated per
        patch [True]. They make the SSP observable from the bottom itself
        (a wrong profile bends the inverted seabed).
    seabed_patch_m : float
        Side of the square seabed patches, each its own plane (m) [3000];
        the grid of patches is centred on the first ping's fan.
    seabed_roughness_m : float
        1σ of the seabed about its patch plane (m) [10.0]: five times the
        simulated worlds' 2 m RMS, because that roughness is correlated over
        hundreds of metres and consecutive fans see it again (counted as
        white, it makes the SSP and the contacts' σ optimistic). Contact
        ANEES over 20 seeds of sab-transit-segment, interval [0.82, 1.20]:
        1.01 with 10 m, 1.42 with 6 m (position ANEES 0.70 with either);
        over seeds 41, 1-5 of seed-4.1: 1.15 with 10 m, 1.98 with 6 m,
        interval [0.46, 1.75] (``benchmarks/consistency_mc.py [--scenario
        ...] --config '{"seabed_roughness_m": 6}'``).
    seabed_returns_per_ping : int
        Bottom returns used per ping, spread evenly over the fan [32].
    seabed_every_pings : int
        Use the fan of every n-th ping [2]: consecutive fans see nearly the
        same seabed, whose roughness is correlated over hundreds of metres.
    """

    eof_group: str | None = None
    n_eof_modes: int | None = None
    representation_error: bool = True
    eof_epoch_pings: int | None = None
    eof_walk_sigma_mps: float = 0.5
    eof_crossing: bool = True
    eof_crossing_sigma_mps: float = 2.0
    fixed_profile: bool = False
    use_velocimeter: bool = True
    huber_k: float | None = 3.0
    initial_bias_sigma_mps: float = 0.05
    fix_resets_bias: bool = True
    fix_window_s: float = 1.0
    relinearize_threshold: float | tuple[tuple[str, float], ...] = RELINEARIZE_THRESHOLDS
    factorization: str = "QR"
    batch_iterations: int = 10
    marginals: bool = True
    optimizer: str = "gauss-newton"
    contact_prior_sigma_m: float = 300.0
    fixed_lag_s: float | None = None
    associate: bool = True
    association_sigma_m: float = 15.0
    tentative_radius_m: float = ConfirmationRule.radius_m
    confirm_hits: int = ConfirmationRule.hits
    confirm_window_pings: int = ConfirmationRule.window_pings
    contact_init_delay_pings: int = 2
    contact_on_seabed_sigma_m: float | None = 10.0
    seabed: bool = True
    seabed_patch_m: float = 3000.0
    seabed_roughness_m: float = 10.0
    seabed_returns_per_ping: int = 32
    seabed_every_pings: int = 2

    def __post_init__(self) -> None:
        # Checked where it is made (a study file, --config, a notebook): ValueError
        # naming the field and value.
        check_config(
            self,
            positive=(
                "eof_walk_sigma_mps",
                "eof_crossing_sigma_mps",
                "initial_bias_sigma_mps",
                "fix_window_s",
                "contact_prior_sigma_m",
                "association_sigma_m",
                "tentative_radius_m",
                "huber_k",
                "fixed_lag_s",
                "contact_on_seabed_sigma_m",
                "seabed_patch_m",
                "seabed_roughness_m",
            ),
            integer_min={
                "n_eof_modes": 1,
                "confirm_hits": 1,
                "confirm_window_pings": 1,
                "eof_epoch_pings": 1,
                "batch_iterations": 1,
                "contact_init_delay_pings": 0,
                "seabed_returns_per_ping": 3,
                "seabed_every_pings": 1,
            },
        )
        name = type(self).__name__
        _check_thresholds(name, self.relinearize_threshold)
        if self.factorization not in ("QR", "CHOLESKY"):
            raise ValueError(f"{name}.factorization = {self.factorization!r}: 'QR' or 'CHOLESKY'")
        if self.optimizer not in ("dogleg", "gauss-newton"):
            raise ValueError(f"{name}.optimizer = {self.optimizer!r}: 'dogleg' or 'gauss-newton'")
        if self.eof_group is not None and not isinstance(self.eof_group, str):
            raise ValueError(f"{name}.eof_group = {self.eof_group!r}: a group name or None")


def _check_thresholds(name: str, spec) -> None:
    where = f"{name}.relinearize_threshold = {spec!r}"
    if isinstance(spec, int | float) and not isinstance(spec, bool):
        if not (math.isfinite(spec) and spec > 0):
            raise ValueError(f"{where} must be a finite number > 0")
        return
    kinds = tuple(dict(RELINEARIZE_THRESHOLDS))
    try:
        by_kind = dict(spec)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where}: a number, or (key letter, threshold) pairs for {', '.join(kinds)}"
        ) from None
    if sorted(by_kind) != sorted(kinds):
        raise ValueError(f"{where}: needs exactly the key letters {', '.join(kinds)}")
    for kind, value in by_kind.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{where}: '{kind}' must be a finite number > 0, got {value!r}")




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
    n_modes = len(profiles) - 1
    if config.n_eof_modes is not None:
        n_modes = min(config.n_eof_modes, n_modes)
    basis = build_eof_basis(profiles, n_modes=n_modes, group=group)
    if config.fixed_profile:
        return SspModel.fixed(basis.profile(np.zeros(basis.n_modes))), group
    return SspModel.eof(basis), group


def _eof_transfer(old: EOFBasis, new: EOFBasis) -> tuple[np.ndarray, np.ndarray]:
    """(T, b) with a_new = T a_old + b: a profile of the old basis projected onto the new one.

    The old profile is evaluated on the new grid (linearly between its
    nodes, at constant speed beyond them).
    """
    z = np.clip(new.depth_m, old.depth_m[0], old.depth_m[-1])
    w = old.profile(np.zeros(old.n_modes)).interpolation_weights(z)  # (m_new, m_old)
    transfer = new.modes @ w @ old.modes.T
    offset = new.modes @ (w @ old.mean_mps - new.mean_mps)
    return transfer, offset


@dataclass
class GraphBuilder:
    """Turns a mission log into factors and initial values, one ping at a time."""

    log: MissionLog
    config: SmootherConfig = field(default_factory=SmootherConfig)
    # False: ping() leaves the acoustic factors out of its graph (the batch
    # smoother evaluates them as one block); ping_terms lists them either way.
    acoustic_factors: bool = True

    def __post_init__(self) -> None:
        # Bad rows are dropped (and counted) before any factor is built: docs/faults.md.
        self.log, self.faults = screen(self.log)
        log = self.log
        if len(log.pings) == 0:
            raise ValueError("the mission log has no FLS pings")
        self.dr = dead_reckoning(log)
        e0, n0, _ = self.dr.at(log.pings.time_s[0])
        self.model, self.eof_group = build_ssp_model(log, self.config, float(e0), float(n0))
        self._models = {self.eof_group: self.model}
        self.epoch_group, self._epoch_of_ping = self._plan_epochs()
        self.stats = FactorStats()
        # The measurements of each ping, by the rule every estimator shares.
        self.stream = ping_stream(log, fix_window_s=self.config.fix_window_s)
        self.figures = self.stream.figures
        self.contacts_seen: dict[int, int] = {}
        # contact id -> [(first ping, j of its variable L(j))]: one variable per contact,
        # except under a fixed lag, where a contact seen again after its variable left
        # the window gets a new one (see retire).
        self.contact_vars: dict[int, list[tuple[int, int]]] = {}
        self.retired_contacts: set[int] = set()
        self.n_retired_patches = 0
        self.n_restarted = 0
        # Detection row -> the evaluation its acoustic factor calls (fault report).
        self.evaluations: dict[int, AcousticEvaluation] = {}
        # The acoustic factors of the last ping() call.
        self.ping_terms: list[AcousticTerm] = []
        self.skipped_unlabelled = 0
        self.n_fixes = 0  # NAV fix factors added
        self.associated = 0
        self.n_new_contacts = 0
        self.tentative = TentativeContacts(ConfirmationRule.of(self.config))
        self.patches: dict[tuple[int, int], int] = {}  # live patch of each cell
        self.n_patches = 0
        self.pending: dict[int, list] = {}
        self.patch_anchor: tuple[float, float] | None = None

    def eof_modes(self) -> list[int]:
        """Coefficient count of every SSP epoch that has coefficients."""
        counts = [self.model_of(e).n_coefficients for e in range(self.n_epochs())]
        return [k for k in counts if k]

    # -- helpers -----------------------------------------------------------------

    def _plan_epochs(self) -> tuple[list[str], np.ndarray]:
        """The SSP epoch of every ping and the EOF group of every epoch.

        A new epoch starts every ``eof_epoch_pings`` pings and, with
        ``eof_crossing``, where the dead-reckoned track enters the area of
        another historical-cast group (the group of the nearest cast changes):
        docs/eof_crossing.md.
        """
        cfg, log = self.config, self.log
        n_ping = len(log.pings)
        crossing = (
            cfg.eof_crossing
            and cfg.eof_group is None
            and not cfg.fixed_profile
            and self.model.n_coefficients > 0
        )
        groups, epochs = [self.eof_group], np.zeros(n_ping, dtype=int)
        start = 0
        for k in range(1, n_ping):
            group = groups[-1]
            if crossing:
                e, n, _ = self.dr.at(log.pings.time_s[k])
                group = choose_eof_group(log, float(e), float(n))
            every = cfg.eof_epoch_pings
            if group != groups[-1] or (every and k - start >= int(every)):
                groups.append(group)
                start = k
            epochs[k] = len(groups) - 1
        return groups, epochs

    def model_of(self, epoch: int) -> SspModel:
        """The SSP model (EOF basis of its group) of an epoch."""
        group = self.epoch_group[epoch]
        if group not in self._models:
            self._models[group] = build_ssp_model(
                self.log, replace(self.config, eof_group=group), 0.0, 0.0
            )[0]
        return self._models[group]

    def epoch_of(self, k: int) -> int:
        return int(self._epoch_of_ping[k])

    def heading_at(self, t: float) -> float:
        return self.stream.heading_at(t)

    def n_epochs(self) -> int:
        return len(self.epoch_group)

    # -- one ping ---------------------------------------------------------------

    def ping(self, k: int, estimate_of) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Factors and new variables of ping k.

        ``estimate_of(key)`` returns the current estimate of an existing
        variable (for initial guesses); it is only called for keys of
        earlier pings. Afterwards :attr:`ping_terms` lists the ping's
        acoustic factors as terms (in the returned graph unless
        ``acoustic_factors`` is False).
        """
        cfg, figures = self.config, self.figures
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        self.ping_terms = []
        ping = self.stream[k]
        t = ping.time_s
        epoch = self.epoch_of(k)
        model = self.model_of(epoch)
        k_coeff = model.n_coefficients
        # Pose and bias: dead reckoning from the previous estimate.
        if k == 0:
            e, n, _ = self.dr.at(t)
            z = ping.depth_m if np.isfinite(ping.depth_m) else 0.0
            values.insert(X(0), np.array([float(e), float(n), z]))
            values.insert(B(0), np.zeros(2))
            graph.add(linear.bias_prior(0, np.zeros(2), cfg.initial_bias_sigma_mps))
        else:
            dt, disp = ping.dt_s, ping.odometry_m
            sig = figures.displacement_sigmas(dt, ping.ins_sample_interval_s)
            rw = figures.bias_random_walk_mps_per_sqrt_s
            graph.add(linear.ins_odometry(k - 1, dt, disp, sig))
            graph.add(linear.bias_random_walk(k - 1, dt, rw))
            x_prev, b_prev = estimate_of(X(k - 1)), estimate_of(B(k - 1))
            values.insert(X(k), x_prev + disp - np.r_[b_prev * dt, 0.0])
            values.insert(B(k), b_prev.copy())
        # SSP epoch.
        if k_coeff and (k == 0 or self.epoch_of(k - 1) != epoch):
            if epoch == 0:
                graph.add(linear.eof_prior(0, model.basis.prior_variance))
                values.insert(A(0), np.zeros(k_coeff))
            elif self.epoch_group[epoch] == self.epoch_group[epoch - 1]:
                graph.add(
                    linear.eof_random_walk(epoch - 1, np.full(k_coeff, cfg.eof_walk_sigma_mps))
                )
                values.insert(A(epoch), estimate_of(A(epoch - 1)).copy())
            else:
                # Into another group's area: its own prior, and the water carried over.
                transfer, offset = _eof_transfer(self.model_of(epoch - 1).basis, model.basis)
                graph.add(linear.eof_prior(epoch, model.basis.prior_variance))
                graph.add(
                    linear.eof_crossing(
                        epoch - 1, transfer, offset, np.full(k_coeff, cfg.eof_crossing_sigma_mps)
                    )
                )
                values.insert(A(epoch), transfer @ estimate_of(A(epoch - 1)) + offset)
        # Depth sensor and velocimeter at the ping time.
        if np.isfinite(ping.depth_m):
            graph.add(linear.depth_measurement(k, ping.depth_m, figures.sigma_depth_m))
        if cfg.use_velocimeter and k_coeff and np.isfinite(ping.speed_mps):
            c = ping.speed_mps
            sigma = figures.sigma_speed_mps
            if cfg.representation_error:
                z_array = float(values.atVector(X(k))[2])
                basis = model.basis
                repr_sigma = np.interp(z_array, basis.depth_m, basis.residual_sigma_mps)
                sigma = float(np.hypot(sigma, repr_sigma))
            graph.add(velocimeter_factor(k, c, sigma, model, epoch=epoch))
        # NAV fixes of this ping, carried to its time by the INS (missionlog.pings).
        for fix in ping.fixes:
            east, north = fix.position_m
            graph.add(linear.nav_fix(k, east, north, fix.sigma_m, lead_s=fix.lead_s))
            self.n_fixes += 1
        if ping.fixes and cfg.fix_resets_bias:
            graph.add(linear.bias_prior(k, np.zeros(2), FIX_RESET_SIGMA_MPS))
        # FLS detections (first, contacts that waited for an eigenray).
        if self.pending:
            self._retry_pending(graph, values, k, estimate_of, epoch)
        sonar_guess = values.atVector(X(k))
        unlabelled = []
        for arrival, cid in zip(ping.arrivals, ping.detection_id.tolist(), strict=True):
            if cid < 0:
                unlabelled.append(arrival)
                continue
            self._add_observation(graph, values, k, cid, arrival, sonar_guess, estimate_of)
        if unlabelled and cfg.associate:
            self._associate(graph, values, k, unlabelled, sonar_guess, estimate_of, epoch)
        else:
            self.skipped_unlabelled += len(unlabelled)
        if cfg.seabed and len(ping.fan_rows) and k % max(1, cfg.seabed_every_pings) == 0:
            self._seabed(graph, values, ping, sonar_guess, estimate_of, epoch)
        return graph, values

    def _seabed(self, graph, values, ping, sonar_guess, estimate_of, epoch):
        """Seabed factors of a ping: its bottom returns, one factor per seabed patch."""
        cfg, fan = self.config, self.log.fan
        k, heading, rows = ping.index, ping.heading_rad, ping.fan_rows
        if rows.size < 3:
            return  # a patch's factor needs three returns of the ping
        n_use = min(rows.size, max(3, int(cfg.seabed_returns_per_ping)))
        rows = rows[np.unique(np.linspace(0, rows.size - 1, n_use).round().astype(int))]
        figures = self.figures
        sig_t = figures.sigma_time_s
        sig_e = figures.sigma_elevation_rad
        sig_b = figures.sigma_bearing_rad
        coeff = None
        if self.model_of(epoch).n_coefficients:
            key = A(epoch)
            coeff = values.atVector(key) if values.exists(key) else estimate_of(key)

        def returns_of(sel, origin):
            return FanReturns(
                two_way_time_s=fan.two_way_time_s[sel],
                elevation_rad=fan.elevation_rad[sel],
                bearing_rad=fan.bearing_rad[sel],
                heading_rad=heading,
                sigma_time_s=sig_t,
                sigma_elevation_rad=sig_e,
                sigma_bearing_rad=sig_b,
                origin_m=origin,
            )

        everything = returns_of(rows, (0.0, 0.0))
        east, north, depth, ok = seabed_points(everything, self.model_of(epoch), sonar_guess, coeff)
        if not ok.any():
            return
        if self.patch_anchor is None:
            # The patch grid is centred on the first fan, so that it is one patch.
            self.patch_anchor = (float(np.mean(east[ok])), float(np.mean(north[ok])))
        cell_e, cell_n = self._cells(east, north)
        for ce, cn in sorted(set(zip(cell_e[ok].tolist(), cell_n[ok].tolist(), strict=True))):
            sel = ok & (cell_e == ce) & (cell_n == cn)
            if sel.sum() < 3:
                continue
            origin = self._cell_origin((ce, cn))
            patch = self.patches.get((ce, cn))
            if patch is None:
                plane = fit_plane(east[sel], north[sel], depth[sel], origin)
                if plane is None:
                    continue
                patch = self.n_patches
                self.n_patches += 1
                self.patches[(ce, cn)] = patch
                values.insert(S(patch), plane)
                graph.add(linear.seabed_prior(patch, plane))
            else:
                plane = values.atVector(S(patch)) if values.exists(S(patch)) else estimate_of(
                    S(patch)
                )
            ret = returns_of(rows[sel], origin)
            sig = seabed_sigmas(
                ret,
                self.model_of(epoch),
                sonar_guess,
                plane,
                coeff,
                roughness_m=cfg.seabed_roughness_m,
                representation=cfg.representation_error,
            )
            if not np.isfinite(sig).any():
                continue
            graph.add(
                seabed_factor(
                    k, patch, ret, self.model_of(epoch), sig, epoch=epoch, huber_k=cfg.huber_k,
                    stats=self.stats,
                )
            )

    def _add_observation(
        self, graph, values, k, cid, arrival, sonar_guess, estimate_of, guess=None
    ) -> bool:
        """The acoustic factor of a detection at ping k (starting its contact if new)."""
        cfg = self.config
        epoch = self.epoch_of(k)  # a stored detection belongs to its own ping's epoch
        if cid not in self.contacts_seen or cid in self.retired_contacts:
            if cid in self.pending:
                self.pending[cid].append((k, arrival))
                return False
            if guess is None and cfg.contact_init_delay_pings <= 0:
                guess = self._initial_contact(arrival, sonar_guess, estimate_of, epoch, values)
            if guess is None:
                # Wait for the SSP estimate: a contact starts after
                # contact_init_delay_pings, or later if the detection has no
                # eigenray to any point it could come from in the current SSP.
                self.pending[cid] = [(k, arrival)]
                return False
            j = cid
            if cid in self.retired_contacts:
                j = REACQUIRED_VARIABLE + self.n_restarted
                self.n_restarted += 1
                self.retired_contacts.discard(cid)
            self.contact_vars.setdefault(cid, []).append((k, j))
            values.insert(L(j), guess)
            graph.add(linear.contact_prior(j, guess, np.full(3, cfg.contact_prior_sigma_m)))
            found = self._seabed_patch(guess)
            if cfg.contact_on_seabed_sigma_m is not None and found is not None:
                graph.add(on_seabed_factor(j, *found, cfg.contact_on_seabed_sigma_m))
            self.contacts_seen.setdefault(cid, k)
        extra = None
        if cfg.representation_error and self.model_of(epoch).n_coefficients:
            # Linearized once, at the guess: the noise model of a factor is fixed.
            key = A(epoch)
            coeff = values.atVector(key) if values.exists(key) else estimate_of(key)
            contact = self._contact_estimate(cid, values, estimate_of)
            extra = representation_covariance(
                arrival, self.model_of(epoch), sonar_guess, contact, coeff
            )
        evaluation = AcousticEvaluation(arrival, self.model_of(epoch), self.stats)
        if arrival.row >= 0:
            self.evaluations[arrival.row] = evaluation
        term = acoustic_term(
            k,
            self.variable_of(cid),
            arrival,
            self.model_of(epoch),
            epoch=epoch,
            huber_k=cfg.huber_k,
            extra_cov=extra,
            evaluation=evaluation,
        )
        self.ping_terms.append(term)
        if self.acoustic_factors:
            graph.add(term.factor())
        return True

    def _retry_pending(self, graph, values, k, estimate_of, epoch):
        """Start the contacts whose first detections had no eigenray when they came.

        Each is re-inverted from its latest detection with the current SSP
        estimate; once that gives a point with an eigenray the contact starts
        there with all its stored detections as factors.
        """
        for cid in sorted(self.pending):
            hits = self.pending[cid]
            if k - hits[0][0] < self.config.contact_init_delay_pings:
                continue
            kk, arrival = hits[-1]
            sonar = self._estimate(X(kk), values, estimate_of)
            guess = self._initial_contact(arrival, sonar, estimate_of, epoch, values, hits)
            if guess is None:
                continue
            del self.pending[cid]
            for i, (kk, arr) in enumerate(hits):
                sonar = self._estimate(X(kk), values, estimate_of)
                self._add_observation(
                    graph, values, kk, cid, arr, sonar, estimate_of, guess=guess if i == 0 else None
                )

    def _contact_estimate(self, cid, values, estimate_of):
        return self._estimate(L(self.variable_of(cid)), values, estimate_of)

    def variable_of(self, cid: int, k: int | None = None) -> int:
        """Index j of the variable L(j) of contact ``cid`` (at ping ``k``; default its latest)."""
        pairs = self.contact_vars[cid]
        if k is None:
            return pairs[-1][1]
        return next((j for first, j in reversed(pairs) if first <= k), pairs[0][1])

    def retire(self, keys) -> None:
        """Variables that left a fixed-lag window: nothing built later may touch them.

        A contact whose variable left is started again, as a new variable
        (:data:`REACQUIRED_VARIABLE` and up), when it is detected again; a
        seabed cell whose patch left gets a new patch; stored detections
        (waiting contacts, tentatives) of poses that left are dropped. The
        revisit then does not close the loop through the old variable: that
        needs the full smoother (iSAM2 or batch), whose cost grows with the
        mission, where the window's is bounded.
        """
        if not keys:
            return
        latest = {pairs[-1][1]: cid for cid, pairs in self.contact_vars.items()}
        chr_l, chr_s, chr_x = (gtsam.Symbol(f(0)).chr() for f in (L, S, X))
        oldest = -1
        for key in keys:
            sym = gtsam.Symbol(int(key))
            if sym.chr() == chr_l and sym.index() in latest:
                self.retired_contacts.add(latest[sym.index()])
            elif sym.chr() == chr_s:
                self.patches = {c: p for c, p in self.patches.items() if p != sym.index()}
                self.n_retired_patches += 1
            elif sym.chr() == chr_x:
                oldest = max(oldest, int(sym.index()))
        if oldest < 0:
            return
        for cid in list(self.pending):
            self.pending[cid] = [hit for hit in self.pending[cid] if hit[0] > oldest]
            if not self.pending[cid]:
                del self.pending[cid]
        self.tentative.forget_before(oldest + 1)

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
        ssp = self._current_profile(epoch, values, estimate_of)
        known = sorted(set(self.contacts_seen) - self.retired_contacts)
        for arrival in arrivals:
            best, best_d2 = None, GATE_CHI2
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
                    # Not above the sonar (as in acoustic_error): a contact estimate may be.
                    bottom_depth_m=float(
                        np.clip(max(pos[:, 2].max(), sonar_guess[2]), ssp.top_m, ssp.bottom_m)
                    ),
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
                    nu[2] = wrap_pi(nu[2])
                    hl = pred.d_contact[i]
                    cov = r_cov + cfg.association_sigma_m**2 * hl @ hl.T
                    d2 = float(nu @ np.linalg.solve(cov, nu))
                    if d2 < best_d2:
                        best, best_d2 = cid, d2
            if best is not None:
                self._add_observation(graph, values, k, best, arrival, sonar_guess, estimate_of)
                self.associated += 1
                continue
            point = self._initial_contact(arrival, sonar_guess, estimate_of, epoch, values)
            if point is None:
                self.skipped_unlabelled += 1
                continue
            self._tentative_hit(graph, values, k, arrival, point, sonar_guess, estimate_of)

    def _tentative_hit(self, graph, values, k, arrival, point, sonar_guess, estimate_of):
        confirmed = self.tentative.hit(k, point, arrival)
        if confirmed is None:
            return
        cid = NEW_CONTACT_ID + self.n_new_contacts
        self.n_new_contacts += 1
        for kk, arr in confirmed.hits:
            self._add_observation(
                graph, values, kk, cid, arr, sonar_guess, estimate_of, guess=confirmed.point_m
            )

    def _current_profile(self, epoch, values, estimate_of):
        if not self.model_of(epoch).n_coefficients:
            return self.model_of(epoch).profile()
        key = A(epoch)
        coeff = values.atVector(key) if values.exists(key) else estimate_of(key)
        return self.model_of(epoch).profile(coeff)

    def _initial_contact(self, arrival, sonar, estimate_of, epoch, new_values, hits=None):
        """Where a new contact starts: the best of a few candidates, or None.

        Candidates: the detection inverted with the current SSP estimate
        (without, then with, a surface reflection), and each of those moved
        vertically onto the current seabed estimate (a bottom contact lies on
        the bottom; near a shadow boundary 0.3° of elevation noise can send
        the inverted ray to the wrong family, tens of metres up in the
        water). The one whose acoustic factors fit ``hits`` (the stored
        detections ``(ping, arrival)``, default just this one) best, with an
        eigenray for each, wins.
        """
        coeff = None
        if self.model_of(epoch).n_coefficients:
            key = A(epoch)
            coeff = new_values.atVector(key) if new_values.exists(key) else estimate_of(key)
        ssp = self.model_of(epoch).profile(coeff)
        az = arrival.heading_rad + arrival.bearing_rad
        z_s = float(np.clip(sonar[2], ssp.top_m, ssp.bottom_m))
        candidates = []
        for reflect in (False, True) if ssp.top_m == 0.0 else (False,):
            r, z = invert(
                ssp,
                source_depth_m=z_s,
                two_way_time_s=arrival.two_way_time_s,
                elevation_rad=arrival.elevation_rad,
                reflect_surface=reflect,
            )
            if not (np.isfinite(r) and np.isfinite(z)):
                continue
            point = np.array(
                [sonar[0] + float(r) * np.sin(az), sonar[1] + float(r) * np.cos(az), float(z)]
            )
            candidates.append(point)
            bottom = self._seabed_depth(point, new_values, estimate_of)
            if bottom is not None:
                candidates.append(np.array([point[0], point[1], bottom]))
        if not candidates:
            return None
        if self.config.contact_on_seabed_sigma_m is not None and len(candidates) > 1:
            # A bottom contact with a seabed estimate under it starts on the seabed,
            # under the first inversion; its on-seabed factor holds it there while
            # the acoustic factors wait for an eigenray.
            if self._seabed_patch(candidates[0]) is not None:
                return candidates[1]
        hits = hits or [(None, arrival)]
        best, best_cost = None, np.inf
        for point in candidates:
            cost = 0.0
            for kk, arr in hits:
                s_kk = sonar if kk is None else self._estimate(X(kk), new_values, estimate_of)
                err, *_, ok = acoustic_error(arr, self.model_of(epoch), s_kk, point, coeff)
                if not ok:
                    cost = np.inf
                    break
                cost += float(np.sum((err / arr.noise_sigmas()) ** 2))
            if cost < best_cost:
                best, best_cost = point, cost
        return best

    @staticmethod
    def _estimate(key, new_values, estimate_of):
        return new_values.atVector(key) if new_values.exists(key) else estimate_of(key)

    def _cells(self, east, north):
        """Patch cell indices of points (the grid is centred on the first fan)."""
        size = float(self.config.seabed_patch_m)
        e0, n0 = self.patch_anchor
        e = np.nan_to_num(np.asarray(east, dtype=float) - e0)
        n = np.nan_to_num(np.asarray(north, dtype=float) - n0)
        return np.floor(e / size + 0.5).astype(int), np.floor(n / size + 0.5).astype(int)

    def _cell_origin(self, cell) -> tuple[float, float]:
        size = float(self.config.seabed_patch_m)
        return (self.patch_anchor[0] + cell[0] * size, self.patch_anchor[1] + cell[1] * size)

    def _seabed_patch(self, point) -> tuple[int, tuple[float, float]] | None:
        """(patch, origin) of the seabed patch under a point, if one exists yet."""
        if self.patch_anchor is None:
            return None
        ce, cn = self._cells([point[0]], [point[1]])
        cell = (int(ce[0]), int(cn[0]))
        patch = self.patches.get(cell)
        if patch is None:
            return None
        return patch, self._cell_origin(cell)

    def _seabed_depth(self, point, new_values, estimate_of) -> float | None:
        """The current seabed estimate's depth under a point, if a patch covers it."""
        found = self._seabed_patch(point)
        if found is None:
            return None
        patch, origin = found
        d0, ge, gn = self._estimate(S(patch), new_values, estimate_of)
        return float(d0 + ge * (point[0] - origin[0]) + gn * (point[1] - origin[1]))


def relinearization_thresholds(config: SmootherConfig, eof_modes=()):
    """``config.relinearize_threshold`` as iSAM2 takes it: a float or a ``ISAM2ThresholdMap``.

    ``eof_modes`` are the coefficient counts of the graph's EOF epochs: the
    map holds one vector per key letter, so epochs of different sizes (an
    EOF-group crossing) fall back to the smallest threshold on everything.
    """
    spec = config.relinearize_threshold
    if isinstance(spec, int | float):
        return float(spec)
    by_kind = dict(spec)
    modes = set(eof_modes)
    if len(modes) > 1:
        return float(min(by_kind.values()))
    half_patch = 0.5 * float(config.seabed_patch_m)
    dims = {"x": 3, "l": 3, "b": 2, "a": modes.pop() if modes else 1}
    out = gtsam.ISAM2ThresholdMap()
    for kind, dim in dims.items():
        out.insert((kind, np.full(dim, float(by_kind[kind]))))
    d = float(by_kind["s"])
    out.insert(("s", np.array([d, d / half_patch, d / half_patch])))
    return out


def _isam_params(config: SmootherConfig, eof_modes=()) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearization_thresholds(config, eof_modes))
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
            "contacts_restarted": builder.n_restarted,
            "contacts_waiting": len(builder.pending),
            "n_eof_modes": k_coeff,
            "acoustic_evaluations": builder.stats.evaluations,
            "acoustic_inactive": builder.stats.inactive,
            "skipped_unlabelled_detections": builder.skipped_unlabelled,
            "associated_detections": builder.associated,
            "contacts_started_by_association": builder.n_new_contacts,
            "nav_fixes_applied": builder.n_fixes,
            "sensor_defaults_used": list(builder.figures.defaults_used),
            "tentative_contacts_left": len(builder.tentative),
            "faults": runtime_faults(builder, result),
        },
    )


def _marginal_fn(solver, enabled: bool):
    if not enabled:
        return None

    def marginal(key, dim):
        return _safe_marginal(solver, key, dim)

    return marginal


# Weak priors of the last remedy (1σ per variable kind): far wider than anything
# the data says, so they only remove directions that nothing else constrains.
WEAK_PRIOR_SIGMA = {"x": 1.0e3, "b": 1.0, "a": 1.0e2, "l": 1.0e4}


class _NonFiniteEstimate(RuntimeError):
    """An update that returned NaN or infinity: an ill-conditioned system GTSAM did not flag."""


def _error_text(exc: BaseException) -> str:
    # GTSAM's message is a paragraph with a tutorial appended: keep the diagnosis.
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.split(" Thrown when")[0][:300]


def _weak_priors(keys, values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for key in keys:
        value = values.atVector(key)
        sigma = WEAK_PRIOR_SIGMA.get(chr(gtsam.Symbol(key).chr()), 1.0e3)
        graph.add(
            gtsam.PriorFactorVector(key, value, gtsam.noiseModel.Isotropic.Sigma(value.size, sigma))
        )
    return graph


class _RecoveringSolver:
    """iSAM2 (or its fixed-lag form) that recovers from failed updates.

    After a failed update iSAM2 keeps the bad factors and keeps failing,
    while a fresh solver fed the same data succeeds (DESIGN.md, GTSAM facts).
    So every accepted factor is also kept here, and a failure (a GTSAM
    ``RuntimeError`` such as "Indeterminate linear system", or a non-finite
    estimate) rebuilds a fresh solver from them with the next remedy that
    works: QR factorization if it was Cholesky ("qr-rebuild"), then weak
    priors on the failing ping's new variables ("weak-prior"), then on every
    variable ("weak-prior-all"), and last without the ping's factors, its
    new variables held by weak priors ("drop-ping": a measurement that makes
    the problem unsolvable is left out). The remedy stays in force (QR, the
    priors) for the rest of the run. Every recovery is logged and kept in
    :attr:`recoveries`. Remedies are deterministic, so a replayed run
    recovers the same way at the same ping.
    """

    def __init__(self, config: SmootherConfig, eof_modes=()) -> None:
        self.config = config
        self.eof_modes = tuple(eof_modes)
        self.factorization = config.factorization
        self.accepted = gtsam.NonlinearFactorGraph()
        self.stamps: dict[int, float] = {}  # fixed-lag: last time each key was touched
        self.recoveries: list[dict] = []
        self._start()

    def _start(self) -> None:
        params = _isam_params(
            replace(self.config, factorization=self.factorization), self.eof_modes
        )
        lag = self.config.fixed_lag_s
        if lag is None:
            self.solver = gtsam.ISAM2(params)
            isam = self.solver
        else:
            self.solver = gtsam.IncrementalFixedLagSmoother(float(lag), params)
            isam = self.solver.getISAM2()
        # Keep a handle on the linearization point for the solver's life: with it
        # every Python factor callback sees the internal Values instead of a copy.
        self.lin_point = isam.getLinearizationPoint()

    def _apply(self, graph, values, stamps, check_keys) -> gtsam.Values:
        if self.config.fixed_lag_s is None:
            self.solver.update(graph, values)
        else:
            self.solver.update(graph, values, stamps)
        estimate = self.solver.calculateEstimate()
        for key in check_keys:
            if estimate.exists(key) and not np.all(np.isfinite(estimate.atVector(key))):
                raise _NonFiniteEstimate(
                    f"non-finite estimate of {gtsam.DefaultKeyFormatter(key)} after the update"
                )
        return estimate

    def update(self, k, graph, values, stamps, known) -> gtsam.Values:
        """Add ping ``k``'s factors and new variables; the new estimate.

        ``known()`` returns the current value of every variable already in
        the problem (for fixed-lag, those that left the window too): the
        initial values of a rebuild, made only if one is needed.
        """
        check = list(values.keys()) + list(graph.keyVector())
        try:
            estimate = self._apply(graph, values, stamps, check)
        except (RuntimeError, ValueError) as exc:  # ValueError: a factor refused them
            estimate = self._recover(k, graph, values, stamps, known, exc)
        else:
            self.accepted.push_back(graph)
        self.stamps.update(stamps)
        return estimate

    def _recover(self, k, graph, values, stamps, known, first: Exception) -> gtsam.Values:
        init = gtsam.Values(known())
        init.insert(values)
        remedies = []
        if self.factorization != "QR":
            remedies.append(("qr-rebuild", []))
        remedies.append(("weak-prior", list(values.keys())))
        remedies.append(("weak-prior-all", list(init.keys())))
        # Last: the ping's measurements make the problem unsolvable (a faulty
        # one that screening let through): leave them out, keep its variables.
        remedies.append(("drop-ping", list(values.keys())))
        error = _error_text(first)
        log_.warning("ping %d: the %s update failed: %s", k, self.factorization, error)
        all_stamps = {**self.stamps, **stamps}
        for remedy, prior_keys in remedies:
            self.factorization = "QR"
            self._start()
            priors = _weak_priors(prior_keys, init)
            kept = gtsam.NonlinearFactorGraph() if remedy == "drop-ping" else graph
            full = gtsam.NonlinearFactorGraph(self.accepted)
            full.push_back(kept)
            full.push_back(priors)
            try:
                estimate = self._apply(full, init, all_stamps, list(init.keys()))
            except (RuntimeError, ValueError) as exc:
                log_.warning("ping %d: remedy %s failed too: %s", k, remedy, _error_text(exc))
                continue
            self.accepted.push_back(kept)
            self.accepted.push_back(priors)
            self.recoveries.append(
                {
                    "ping": int(k),
                    "error": error,
                    "remedy": remedy,
                    "factorization": self.factorization,
                    "n_weak_priors": len(prior_keys),
                    "dropped_factors": graph.size() - kept.size(),
                }
            )
            log_.warning(
                "ping %d: recovered by %s (fresh QR solver from %d factors, %d weak priors)",
                k,
                remedy,
                full.size(),
                len(prior_keys),
            )
            return estimate
        raise RuntimeError(f"ping {k}: the online solver failed and no remedy worked: {error}")

    def marginal(self, key, dim) -> np.ndarray:
        return _safe_marginal(self.solver, key, dim)


def smooth_online(
    log: MissionLog,
    config: SmootherConfig | None = None,
    *,
    progress=None,
    journal=None,
    resume: bool = False,
) -> Estimate:
    """iSAM2 with one update per ping (or its fixed-lag form); latency per ping is measured.

    Parameters
    ----------
    log : MissionLog
        Its truth, if any, is dropped first.
    config : SmootherConfig, optional
    progress : callable, optional
        Called with 1 after each ping (e.g. a tqdm bar's ``update``).
    journal : path, optional
        Directory of a write-ahead journal (:mod:`graphslam.backend.journal`):
        each ping's measurements are appended and synced to disk before the
        update uses them.
    resume : bool
        Continue the run whose journal is in ``journal``: its pings are
        replayed into a fresh builder and solver in their order (giving the
        very same state), then the log's remaining pings are processed; each
        ping is applied exactly once. The journal must come from the same log
        and configuration (``JournalError``, a ``ValueError``, otherwise).
        With no journal there yet, the run starts from the beginning.

    Returns
    -------
    Estimate
        ``info["recoveries"]`` lists every solver recovery (ping, error,
        remedy); ``info["journal"]`` the journal's path, replayed and
        appended pings and dropped torn bytes.

    Notes
    -----
    With ``config.fixed_lag_s`` each pose's products are those it had when
    it left the window (its estimate and marginal covariance then). Failed
    updates are recovered by :class:`_RecoveringSolver`.
    """
    config = config or SmootherConfig()
    log = log.without_truth()
    builder = GraphBuilder(log, config)
    log = builder.log  # screened: faulty rows dropped (docs/faults.md)
    lag = config.fixed_lag_s
    method = "isam2" if lag is None else "fixed-lag"
    if resume and journal is None:
        raise ValueError("resume=True needs the journal directory of the run to resume")
    writer, replay, journal_info = None, [], {}
    if journal is not None:
        header = header_record(log=log, config=asdict(config), method=method)
        writer, replay, journal_info = Journal.open(journal, header=header, resume=resume)
        if replay:
            log_.info("%s: replaying %d journaled pings", writer.path, len(replay))
    state = _RecoveringSolver(config, builder.eof_modes())
    current = gtsam.Values()
    frozen = gtsam.Values()  # fixed-lag: estimates of keys that left the window
    frozen_cov: dict[int, np.ndarray] = {}
    last_seen: dict[int, float] = {}
    latency = np.full(len(log.pings), np.nan)
    t_start = time.perf_counter()
    times = log.pings.time_s
    try:
        for k in range(len(log.pings)):
            t0 = time.perf_counter()
            if writer is not None:
                _journal_ping(writer, replay, builder, k)
            graph, values = builder.ping(k, current.atVector)
            new_stamps: dict[int, float] = {}
            leaving = []
            if lag is not None:
                stamp = float(times[k])
                new_stamps = {int(key): stamp for key in values.keys()}
                new_stamps.update(
                    {int(key): stamp for key in graph.keyVector() if not frozen.exists(key)}
                )
                if builder.model_of(builder.epoch_of(k)).n_coefficients:
                    # The current SSP epoch stays, measured at this ping or not.
                    new_stamps[int(A(builder.epoch_of(k)))] = stamp
                last_seen.update(new_stamps)
                # Variables older than the lag leave at this update: keep their products.
                for key, seen in list(last_seen.items()):
                    if seen < stamp - lag:
                        frozen.insert(key, current.atVector(key))
                        if config.marginals:
                            frozen_cov[key] = state.marginal(key, current.atVector(key).size)
                        del last_seen[key]
                        leaving.append(key)

            def known(current=current):  # only a recovery needs it (a whole copy)
                return current if lag is None else _merged(frozen, current)

            current = state.update(k, graph, values, new_stamps, known)
            builder.retire(leaving)
            latency[k] = time.perf_counter() - t0
            if progress is not None:
                progress(1)
    finally:
        if writer is not None:
            writer.close()
    run_time = time.perf_counter() - t_start
    if lag is not None:
        current = _merged(frozen, current)
    marginal = state.marginal if config.marginals else None
    if lag is not None and marginal is not None:
        live = marginal

        def marginal(key, dim):
            return frozen_cov[key] if key in frozen_cov else live(key, dim)

    est = _products(builder, current, marginal, method, latency, run_time)
    est.info["recoveries"] = list(state.recoveries)
    est.info["factorization"] = state.factorization
    if writer is not None:
        est.info["journal"] = journal_info | {"appended_pings": len(log.pings) - len(replay)}
    return est


def _merged(frozen: gtsam.Values, live: gtsam.Values) -> gtsam.Values:
    merged = gtsam.Values(frozen)
    for key in live.keys():
        if not merged.exists(key):
            merged.insert(key, live.atVector(key))
    return merged


def _journal_ping(writer: Journal, replay: list[dict], builder: GraphBuilder, k: int) -> None:
    """Journal ping k before it is used, or check it against its journaled record."""
    record = builder.stream[k].to_record(builder.log)
    if k >= len(replay):
        writer.append(record)
    elif encode_record(record) != encode_record(replay[k]):
        raise JournalError(
            f"{writer.path}: ping {k}: the log's measurements differ from the journaled ones; "
            "cannot resume"
        )


def _safe_marginal(solver, key, dim) -> np.ndarray:
    try:
        return np.asarray(solver.marginalCovariance(key))
    except RuntimeError:
        return np.full((dim, dim), np.nan)


def smooth_batch(log: MissionLog, config: SmootherConfig | None = None) -> Estimate:
    """The whole mission at once: Levenberg-Marquardt on GTSAM's sparse linear solver.

    GTSAM's ``LevenbergMarquardtOptimizer`` copies the whole Values for every
    Python factor at every iteration (DESIGN.md), and iSAM2's dogleg
    re-evaluates the whole graph at every pass; here the same algorithm
    runs with the Values held by Python (no copies): per iteration one
    linearization, a damped sparse solve (COLAMD ordering computed once)
    and one error evaluation per trial step (:func:`_levenberg_marquardt`).
    The acoustic factors, nearly all of the problem, are evaluated together
    by an :class:`~graphslam.factors.acoustic.AcousticBlock` (compiled code over all
    CPUs, each eigenray continued from the previous iterate's) instead of
    one Python callback per factor; the other factors are GTSAM's. At most
    ``config.batch_iterations`` linearizations. Initial values come from a
    dead-reckoning sweep of the same builder; marginals, when asked for,
    from one QR iSAM2 batch update at the solution. ``info["batch_iterations"]``,
    ``info["batch_error"]`` and, per accepted step, ``info["batch_errors"]``
    and ``info["batch_steps"]`` (the largest update component) say how it went.
    """
    config = config or SmootherConfig()
    log = log.without_truth()
    builder = GraphBuilder(log, config, acoustic_factors=False)
    log = builder.log  # screened: faulty rows dropped (docs/faults.md)
    t_start = time.perf_counter()
    rest, values, terms = build_batch(builder)
    block = AcousticBlock(terms)
    result, summary = _levenberg_marquardt(
        rest,
        values,
        block=block,
        ordering=batch_ordering(rest, terms),
        max_iterations=config.batch_iterations,
    )
    block.store(result)  # the fault report reads the final evaluations
    isam = None
    if config.marginals:
        isam = gtsam.ISAM2(_isam_params(config, builder.eof_modes()))
        lin_point = isam.getLinearizationPoint()  # held on purpose: no Values copies
        isam.update(with_acoustic(rest, terms), result)
    run_time = time.perf_counter() - t_start
    latency = np.full(len(log.pings), np.nan)
    est = _products(
        builder, result, _marginal_fn(isam, config.marginals), "batch", latency, run_time
    )
    est.info.update(summary)
    if isam is not None:
        del lin_point
    return est


def build_batch(builder: GraphBuilder):
    """Every ping of the builder's log: ``(graph, initial values, acoustic terms)``.

    The graph holds the acoustic factors only if ``builder.acoustic_factors``.
    """
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    terms: list[AcousticTerm] = []
    for k in range(len(builder.log.pings)):
        g, v = builder.ping(k, values.atVector)
        terms.extend(builder.ping_terms)
        graph.push_back(g)
        values.insert(v)
    return graph, values, terms


def with_acoustic(graph: gtsam.NonlinearFactorGraph, terms) -> gtsam.NonlinearFactorGraph:
    """A copy of ``graph`` with the terms' acoustic factors added."""
    full = gtsam.NonlinearFactorGraph(graph)
    for term in terms:
        full.add(term.factor())
    return full


def batch_ordering(graph: gtsam.NonlinearFactorGraph, terms) -> gtsam.Ordering:
    """COLAMD ordering of ``graph`` with the terms' factors, from the keys alone."""
    symbolic = gtsam.SymbolicFactorGraph()
    for i in range(graph.size()):
        symbolic.push_back(gtsam.SymbolicFactor(*graph.at(i).keys()))
    for term in terms:
        symbolic.push_back(gtsam.SymbolicFactor(*term.keys))
    return gtsam.Ordering.ColamdSymbolicFactorGraph(symbolic)


def _levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    *,
    max_iterations: int,
    block: AcousticBlock | None = None,
    ordering: gtsam.Ordering | None = None,
    relative_tolerance: float = 1e-5,
    absolute_tolerance: float = 1e-5,
    initial_lambda: float = 1e-5,
    lambda_factor: float = 10.0,
    max_lambda: float = 1e5,
) -> tuple[gtsam.Values, dict]:
    """Levenberg-Marquardt as in GTSAM (λI damping, its default tolerances) without Values copies.

    The problem is ``graph`` plus, when given, the acoustic factors of
    ``block`` (then ``ordering``, the COLAMD ordering of the whole graph,
    is needed: ``graph`` alone lacks their structure). Each iteration
    linearizes at the current values (one Jacobian per factor), adds √λ I
    on every variable, solves by multifrontal elimination in a fixed
    COLAMD ordering (QR where Cholesky finds the system indeterminate) and
    accepts the step if the nonlinear error drops (λ /= 10), else retries
    with λ *= 10 (also when a factor raises ``ValueError`` or
    ``RuntimeError`` at the trial values). Stops when the relative or
    absolute decrease is below tolerance, λ exceeds ``max_lambda``, or
    after ``max_iterations`` linearizations. Returns the values and a summary
    (``batch_iterations``, ``batch_error``, ``batch_initial_error``, and per
    accepted step ``batch_errors`` and ``batch_steps``).
    """
    if block is not None and ordering is None:
        raise ValueError("_levenberg_marquardt: an acoustic block needs the whole graph's ordering")
    ordering = graph.orderingCOLAMD() if ordering is None else ordering

    def total_error(v: gtsam.Values) -> float:
        return graph.error(v) + (block.error(v) if block is not None else 0.0)

    def linearized(v: gtsam.Values) -> gtsam.GaussianFactorGraph:
        linear = graph.linearize(v)
        if block is not None:
            linear.push_back(block.linearize(v))
        return linear

    dims = [(key, values.atVector(key).size) for key in values.keys()]
    units = {dim: gtsam.noiseModel.Unit.Create(dim) for _, dim in dims}
    dampings: dict[float, gtsam.GaussianFactorGraph] = {}

    def damping(lam: float) -> gtsam.GaussianFactorGraph:
        """√λ I on every variable (the same few λ recur: kept)."""
        if lam not in dampings:
            graph_lam = gtsam.GaussianFactorGraph()
            root = np.sqrt(lam)
            for key, dim in dims:
                graph_lam.push_back(
                    gtsam.JacobianFactor(key, root * np.eye(dim), np.zeros(dim), units[dim])
                )
            dampings[lam] = graph_lam
        return dampings[lam]

    error = total_error(values)
    initial_error = error
    lam = initial_lambda
    iterations = 0
    steps: list[float] = []
    errors: list[float] = []
    while iterations < max_iterations and error > absolute_tolerance:
        linear = linearized(values)
        iterations += 1
        accepted = False
        while lam <= max_lambda:
            damped = gtsam.GaussianFactorGraph()
            damped.push_back(linear)
            damped.push_back(damping(lam))
            try:
                delta = damped.optimize(ordering)
            except RuntimeError:
                delta = damped.optimize(ordering, gtsam.EliminateQR)
            trial = values.retract(delta)
            try:
                trial_error = total_error(trial)
            except (ValueError, RuntimeError) as exc:
                # A step into values a factor refuses (an EOF step to a profile
                # outside the physical speeds): rejected like an uphill step.
                log_.debug("LM trial step rejected: %s", exc)
                trial_error = np.inf
            if np.isfinite(trial_error) and trial_error <= error:
                accepted = True
                break
            lam *= lambda_factor
        if not accepted:
            break
        decrease = error - trial_error
        converged = decrease <= relative_tolerance * error or decrease <= absolute_tolerance
        steps.append(float(np.abs(delta.vector()).max(initial=0.0)))
        errors.append(float(trial_error))
        values, error = trial, trial_error
        lam = max(lam / lambda_factor, 1e-10)
        if converged:
            break
    summary = {
        "batch_iterations": iterations,
        "batch_error": float(error),
        "batch_initial_error": float(initial_error),
        "batch_errors": errors,
        "batch_steps": steps,
    }
    return values, summary
