"""The graph builder: a mission log turned into factors and initial values, ping by ping.

:class:`GraphBuilder` reads each ping through the ping stream every
estimator shares (:mod:`graphslam.missionlog.pings`), associates detections
by the shared rule (:mod:`graphslam.backend.association`), and adds the
ping's factors: INS odometry and bias random walk, depth, velocimeter, NAV
fixes, the SSP epoch's priors, one ray-traced acoustic factor per detection
and the seabed factors of its bottom fan. Solving is the online
(:mod:`graphslam.backend.online`) and batch (:mod:`graphslam.backend.batch`)
solvers' business.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from graphslam.acoustics._fastray import invert
from graphslam.acoustics.model import (
    SspModel,
    acoustic_error,
    representation_covariance,
)
from graphslam.backend.association import (
    NEW_CONTACT_ID,
    Reacquisitions,
    TentativeContacts,
    in_reach,
    nearest_in_gate,
    predict_known,
)
from graphslam.backend.config import SmootherConfig
from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.screening import RunCounts, screen
from graphslam.backend.ssp_model import build_ssp_model, eof_transfer, plan_epochs
from graphslam.factors import linear
from graphslam.factors.acoustic import (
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
from graphslam.factors.seabed_field import FieldSupport, SeabedField, field_key
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import ping_stream

log_ = logging.getLogger(__name__)


# Fixed lag: L(j) indices of contacts seen again after their variable left the window.
REACQUIRED_VARIABLE = 1 << 40
# The seed's NAV fix "resets β": a tight prior β = 0 at the fix's ping (m/s).
FIX_RESET_SIGMA_MPS = 1e-4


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
        self.stream = ping_stream(log, fix_window_s=self.config.fixes.window_s)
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
        self.tentative = TentativeContacts(self.config.association)
        self.reacquisitions = Reacquisitions(self.config.association)
        self.n_reacquired = 0
        self.patches: dict[tuple[int, int], int] = {}  # live patch of each cell
        self.n_patches = 0
        self.pending: dict[int, list] = {}
        self.patch_anchor: tuple[float, float] | None = None
        # The seabed field (seabed.field_spacing_m): its grid once the anchor is set,
        # the nodes made (by tiles), the prior's stencils made.
        self.field: SeabedField | None = None
        self.field_tiles: set[tuple[int, int]] = set()
        self.field_nodes: set[tuple[int, int]] = set()
        self.field_stencils: set = set()

    def eof_modes(self) -> list[int]:
        """Coefficient count of every SSP epoch that has coefficients."""
        counts = [self.model_of(e).n_coefficients for e in range(self.n_epochs())]
        return [k for k in counts if k]

    def eof_mode_peaks(self) -> list[np.ndarray]:
        """Largest |φ_k(z)| of each EOF mode over its grid, per epoch with coefficients."""
        return [
            np.abs(self.model_of(e).basis.modes).max(axis=1)
            for e in range(self.n_epochs())
            if self.model_of(e).n_coefficients
        ]

    # -- helpers -----------------------------------------------------------------

    def run_counts(self, result: gtsam.Values) -> RunCounts:
        """What the run saw, at the final estimate ``result`` (for the fault report).

        Evaluates every detection with a sonar track id there: rows that
        never entered the graph or whose factor has no eigenray, and rows
        whose whitened residual exceeds ``huber_k``.
        """
        log, cfg = self.log, self.config
        det = log.detections
        no_ray, huber, huber_value = [], [], []
        for row in np.flatnonzero(det.detection_id >= 0):
            cid = int(det.detection_id[row])
            if cid not in self.contacts_seen:
                no_ray.append(row)
                continue
            k = int(det.ping_index[row])
            epoch = self.epoch_of(k)
            model = self.model_of(epoch)  # epochs across an EOF-group crossing differ
            coeff = result.atVector(A(epoch)) if model.n_coefficients else None
            sonar, contact = result.atVector(X(k)), result.atVector(L(self.variable_of(cid, k)))
            # The factor's own evaluation: free where the solver evaluated it last.
            evaluate = self.evaluations.get(int(row))
            if evaluate is not None:
                arrival = evaluate.arrival
                err, *_, ok = evaluate(sonar, contact, coeff)
            else:
                arrival = self.stream.arrival(row)  # the stream's arrival: level frame, legs
                err, *_, ok = acoustic_error(arrival, model, sonar, contact, coeff)
            if not ok:
                no_ray.append(row)
                continue
            whitened = max(
                abs(err[0] / arrival.sigma_time_s),
                abs(err[1] / arrival.sigma_elevation_rad),
                abs(err[2] / arrival.sigma_bearing_rad),
            )
            if cfg.huber_k is not None and whitened > cfg.huber_k:
                huber.append(row)
                huber_value.append(float(whitened))
        used = 0
        if cfg.association.enabled:
            used = self.associated + self.n_new_contacts * cfg.association.hits
        return RunCounts(
            no_eigenray_rows=np.asarray(no_ray, dtype=int),
            huber_rows=np.asarray(huber, dtype=int),
            huber_values=np.asarray(huber_value, dtype=float),
            n_unlabelled_used=used,
            skipped=self.skipped_unlabelled,
            associated=self.associated,
            contacts_started=self.n_new_contacts,
            tentative_left=len(self.tentative),
            acoustic_evaluations=self.stats.evaluations,
            acoustic_inactive_evaluations=self.stats.inactive,
        )

    def _plan_epochs(self) -> tuple[list[str], np.ndarray]:
        return plan_epochs(self.log, self.config, self.eof_group, self.model, self.dr)

    def model_of(self, epoch: int) -> SspModel:
        """The SSP model (EOF basis of its group) of an epoch."""
        group = self.epoch_group[epoch]
        if group not in self._models:
            self._models[group] = build_ssp_model(
                self.log, replace(self.config.ssp, eof_group=group), 0.0, 0.0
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
                    linear.eof_random_walk(epoch - 1, np.full(k_coeff, cfg.epochs.walk_sigma_mps))
                )
                values.insert(A(epoch), estimate_of(A(epoch - 1)).copy())
            else:
                # Into another group's area: its own prior, and the water carried over.
                transfer, offset = eof_transfer(self.model_of(epoch - 1).basis, model.basis)
                graph.add(linear.eof_prior(epoch, model.basis.prior_variance))
                graph.add(
                    linear.eof_crossing(
                        epoch - 1, transfer, offset, np.full(k_coeff, cfg.epochs.crossing_sigma_mps)
                    )
                )
                values.insert(A(epoch), transfer @ estimate_of(A(epoch - 1)) + offset)
        # Depth sensor and velocimeter at the ping time.
        if np.isfinite(ping.depth_m):
            graph.add(linear.depth_measurement(k, ping.depth_m, figures.sigma_depth_m))
        if cfg.ssp.use_velocimeter and k_coeff and np.isfinite(ping.speed_mps):
            c = ping.speed_mps
            sigma = figures.sigma_speed_mps
            if cfg.ssp.representation_error:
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
        if ping.fixes and cfg.fixes.resets_bias:
            # β = 0 at the fix, random-walked since (the nearest fix of the ping).
            nearest = min(ping.fixes, key=lambda f: abs(f.lead_s))
            sigma = nearest.reset_sigma_mps(figures, FIX_RESET_SIGMA_MPS)
            graph.add(linear.bias_prior(k, np.zeros(2), sigma))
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
        if unlabelled and cfg.association.enabled:
            self._associate(graph, values, k, unlabelled, sonar_guess, estimate_of, epoch)
        else:
            self.skipped_unlabelled += len(unlabelled)
        if cfg.seabed.enabled and len(ping.fan_rows) and k % max(1, cfg.seabed.every_pings) == 0:
            self._seabed(graph, values, ping, sonar_guess, estimate_of, epoch)
        return graph, values

    def _seabed(self, graph, values, ping, sonar_guess, estimate_of, epoch):
        """Seabed factors of a ping: its bottom returns, one factor per seabed patch."""
        cfg, fan = self.config, self.stream.fan  # level frame, from X(k) (pings.level_fan)
        k, heading, rows = ping.index, ping.heading_rad, ping.fan_rows
        if rows.size < 3:
            return  # a patch's factor needs three returns of the ping
        n_use = min(rows.size, max(3, int(cfg.seabed.returns_per_ping)))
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
                sonar_offset_m=fan.origin_offset_m[sel],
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
            support, roughness = None, cfg.seabed.roughness_m
            if cfg.seabed.field_spacing_m is not None:
                # The roughness is the field's: the returns' white part is what it
                # does not resolve (σ with the patch plane's slopes: the field's add
                # a few hundredths, a negligible change of the across-beam term).
                support = self._field_support(graph, values, east[sel], north[sel])
                roughness = cfg.seabed.field_residual_m
            sig, scale = seabed_sigmas(
                ret,
                self.model_of(epoch),
                sonar_guess,
                plane,
                coeff,
                roughness_m=roughness,
                representation=cfg.ssp.representation_error,
                with_scale=True,
            )
            if not (np.isfinite(sig) & np.isfinite(scale) & (scale > 0)).any():
                continue
            graph.add(
                seabed_factor(
                    k, patch, ret, self.model_of(epoch), sig, epoch=epoch, huber_k=cfg.huber_k,
                    stats=self.stats, scale_m=scale, field=support,
                )
            )

    def _field_support(self, graph, values, east, north) -> FieldSupport:
        """The field's triangles under points, their nodes made first: every node of
        the tiles (a correlation range a side) around each point's, with the prior's
        stencils that the new nodes complete (each once)."""
        cfg = self.config.seabed
        if self.field is None:
            self.field = SeabedField(
                cfg.field_spacing_m, cfg.field_sigma_m, cfg.field_range_m, self.patch_anchor
            )
        field = self.field
        support = field.support(east, north)
        side = max(1, int(round(field.range_m / field.spacing_m)))
        tiles = {(i // side, j // side) for i, j in support.vertices[:, 0, :].tolist()}
        new = []
        for ti, tj in sorted(tiles):
            for tile in ((ti + a, tj + b) for a in (-1, 0, 1) for b in (-1, 0, 1)):
                if tile in self.field_tiles:
                    continue
                self.field_tiles.add(tile)
                for i in range(tile[0] * side, (tile[0] + 1) * side):
                    for j in range(tile[1] * side, (tile[1] + 1) * side):
                        self.field_nodes.add((i, j))
                        values.insert(field_key(i, j), np.zeros(1))
                        new.append((i, j))
        exists = self.field_nodes.__contains__
        for node in new:
            for name, members, coefficients in field.stencils_with(*node, exists):
                if name not in self.field_stencils:
                    self.field_stencils.add(name)
                    graph.add(field.stencil_factor(members, coefficients))
        return support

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
            # Relative to the sonar of the detection: the guess came from its pose estimate,
            # so an absolute prior there would pull the track to dead reckoning.
            sonar_k = self._estimate(X(k), values, estimate_of)
            graph.add(
                linear.contact_offset_prior(
                    k, j, guess - sonar_k, np.full(3, cfg.contact_prior_sigma_m)
                )
            )
            found = self._seabed_patch(guess)
            if cfg.seabed.contact_sigma_m is not None and found is not None:
                if cfg.seabed.field_spacing_m is None:
                    graph.add(on_seabed_factor(j, *found, cfg.seabed.contact_sigma_m))
                else:
                    support = self._field_support(graph, values, [guess[0]], [guess[1]])
                    graph.add(
                        on_seabed_factor(
                            j, *found, cfg.seabed.field_contact_sigma_m, field=support
                        )
                    )
            self.contacts_seen.setdefault(cid, k)
        extra = None
        if cfg.ssp.representation_error and self.model_of(epoch).n_coefficients:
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
        self.reacquisitions.seen(cid, k)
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
        self.reacquisitions.forget_before(oldest + 1)

    def _associate(self, graph, values, k, arrivals, sonar_guess, estimate_of, epoch):
        """Gate unlabelled detections to contacts; confirm new ones on a second hit.

        A detection joins the known contact with the smallest innovation
        distance d² = νᵀ S⁻¹ ν, S = R + H_L (σ_a² I) H_Lᵀ (σ_a =
        ``association_sigma_m``), if d² is inside the 99 % χ²(3) gate; a
        contact last joined more than ``association.reacquire_after_pings``
        before is held until its re-acquisition is confirmed
        (:class:`~graphslam.backend.association.Reacquisitions`), then all the
        held detections join it. Otherwise its inversion starts (or extends) a
        tentative contact; one with ``association.hits`` detections within
        ``association.window_pings`` becomes a contact (id from
        ``NEW_CONTACT_ID``) with all its stored detections as factors. False
        alarms rarely repeat at one place, so they die as tentatives.
        """
        cfg = self.config
        ssp = self._current_profile(epoch, values, estimate_of)
        known = sorted(set(self.contacts_seen) - self.retired_contacts)
        for arrival in arrivals:
            best = None
            if known:
                pos = np.array([self._contact_estimate(c, values, estimate_of) for c in known])
                # Only the contacts the arrival's time can reach are ray traced.
                reach = in_reach(ssp, sonar_guess, arrival, pos, cfg.association_sigma_m)
                near = np.flatnonzero(reach)
                if near.size:
                    pred, nu = predict_known(ssp, sonar_guess, arrival, pos[near])
                    hl = pred.d_contact
                    cov = np.diag(arrival.noise_sigmas() ** 2) + cfg.association_sigma_m**2 * (
                        hl @ np.swapaxes(hl, -1, -2)
                    )
                    best = nearest_in_gate([known[i] for i in near], nu, cov)
            if best is not None:
                held = [(k, arrival)]
                if self.reacquisitions.stale(best, k):
                    held = self.reacquisitions.hold(best, k, arrival)
                    if held is None:
                        continue
                    self.n_reacquired += 1
                for kk, arr in held:
                    self._add_observation(graph, values, kk, best, arr, sonar_guess, estimate_of)
                self.associated += len(held)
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
        if self.config.seabed.contact_sigma_m is not None and len(candidates) > 1:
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
        size = float(self.config.seabed.patch_m)
        e0, n0 = self.patch_anchor
        e = np.nan_to_num(np.asarray(east, dtype=float) - e0)
        n = np.nan_to_num(np.asarray(north, dtype=float) - n0)
        return np.floor(e / size + 0.5).astype(int), np.floor(n / size + 0.5).astype(int)

    def _cell_origin(self, cell) -> tuple[float, float]:
        size = float(self.config.seabed.patch_m)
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
        depth = float(d0 + ge * (point[0] - origin[0]) + gn * (point[1] - origin[1]))
        if self.field is not None:
            support = self.field.support([point[0]], [point[1]])
            vertices = [tuple(v) for v in support.vertices[0].tolist()]
            if all(v in self.field_nodes for v in vertices):
                f = np.array(
                    [self._estimate(field_key(*v), new_values, estimate_of)[0] for v in vertices]
                )
                depth += float(support.weights(0, point[0], point[1]) @ f)
        return depth
