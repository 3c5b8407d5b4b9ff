"""The online smoother: iSAM2 with one update per ping, or its fixed-lag form, with recovery.

:func:`smooth_online` feeds each ping's factors (:class:`~graphslam.backend.builder.GraphBuilder`)
to :class:`_RecoveringSolver` (ordered, deterministic, logged remedies for a
failed update), journals each ping before it is used (crash-safe resume,
:mod:`graphslam.backend.journal`) and measures the latency per ping.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import asdict

import gtsam
import numpy as np

from graphslam.backend.builder import GraphBuilder
from graphslam.backend.config import SmootherConfig
from graphslam.backend.estimate import Estimate
from graphslam.backend.journal import (
    Journal,
    JournalError,
    encode_record,
    header_record,
)
from graphslam.backend.products import estimate_products, safe_marginal
from graphslam.factors.keys import A, G, L, S
from graphslam.missionlog import MissionLog

log_ = logging.getLogger(__name__)


def threshold_vectors(config: SmootherConfig, eof_modes=(), mode_peaks=None):
    """``config.isam2.relinearize_threshold`` per key letter: a float, or {letter: vector}.

    ``eof_modes`` are the coefficient counts of the graph's EOF epochs: iSAM2's
    map holds one vector per key letter, so epochs of different sizes (an
    EOF-group crossing) fall back to the smallest threshold on everything.
    ``mode_peaks``, the largest |φ_k(z)| of each mode over its grid (one
    array per epoch), turn the EOF threshold, a sound speed (m/s), into one
    per coefficient: a_k relinearizes when its update could move the
    profile by that much somewhere, ``threshold / peak_k`` (the largest
    peak of mode k over the epochs). Without them the threshold applies to
    the coefficients themselves.
    """
    spec = config.isam2.relinearize_threshold
    if isinstance(spec, int | float):
        return float(spec)
    by_kind = dict(spec)
    modes = set(eof_modes)
    if len(modes) > 1:
        return float(min(by_kind.values()))
    half_patch = 0.5 * float(config.seabed.patch_m)
    n_a = modes.pop() if modes else 1
    out = {kind: np.full(dim, float(by_kind[kind])) for kind, dim in (("x", 3), ("l", 3), ("b", 2))}
    d = float(by_kind["s"])
    out["s"] = np.array([d, d / half_patch, d / half_patch])
    out["g"] = np.array([d])  # the seabed field's nodes: depth, as a patch's
    a = np.full(n_a, float(by_kind["a"]))
    if mode_peaks:
        peaks = np.max(np.stack([np.asarray(p, dtype=float) for p in mode_peaks]), axis=0)
        if peaks.size == n_a and np.all(np.isfinite(peaks) & (peaks > 0)):
            a = a / peaks
    out["a"] = a
    return out


def relinearization_thresholds(config: SmootherConfig, eof_modes=(), mode_peaks=None):
    """:func:`threshold_vectors` as iSAM2 takes them: a float or a ``ISAM2ThresholdMap``."""
    vectors = threshold_vectors(config, eof_modes, mode_peaks)
    if isinstance(vectors, float):
        return vectors
    out = gtsam.ISAM2ThresholdMap()
    for kind, vector in vectors.items():
        out.insert((kind, vector))
    return out


def isam_params(config: SmootherConfig, eof_modes=(), mode_peaks=None) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(relinearization_thresholds(config, eof_modes, mode_peaks))
    params.relinearizeSkip = 1
    params.setFactorization(config.isam2.factorization)
    if config.isam2.optimizer == "dogleg":
        # A trust region: the acoustic factors are strongly nonlinear where a
        # turning point nears a node, and a full Gauss-Newton step can throw
        # a contact out of the water column.
        params.setOptimizationParams(gtsam.ISAM2DoglegParams())
    if config.fixed_lag_s is not None:
        params.findUnusedFactorSlots = True
    return params


WEAK_PRIOR_SIGMA = {"x": 1.0e3, "b": 1.0, "a": 1.0e2, "l": 1.0e4}


class _NonFiniteEstimate(RuntimeError):
    """An update that returned NaN or infinity: an ill-conditioned system GTSAM did not flag."""


def _error_text(exc: BaseException) -> str:
    # GTSAM's message is a paragraph with a tutorial appended: keep the diagnosis.
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.split(" Thrown when")[0][:300]


def _is_seabed(factor) -> bool:
    """A seabed factor (:func:`graphslam.factors.seabed.seabed_factor`): on a pose and a
    seabed patch (a contact's on-seabed factor is on a contact and a patch)."""
    kinds = {chr(gtsam.Symbol(key).chr()) for key in factor.keys()}
    return "x" in kinds and "s" in kinds


def _traced_keys(graph) -> list[int]:
    """The keys of ``graph``'s ray-traced factors (CustomFactors), once per factor."""
    keys: list[int] = []
    for i in range(graph.size()):
        factor = graph.at(i)
        if isinstance(factor, gtsam.CustomFactor):
            keys.extend(factor.keys())
    return keys


def _compressed(linear: gtsam.GaussianFactor, point: gtsam.Values) -> gtsam.GaussianFactor:
    """A linear factor with more rows than unknowns as the R of its QR: the same system.

    ``linear`` is whitened, ‖A δ − b‖²; with Q R = [A | b], ‖A δ − b‖² = ‖R_A δ − r_b‖² + ρ²
    for the first n rows of R (n unknowns) and the constant ρ² of the row below, so the
    compressed factor gives iSAM2 the same information and the same step, with fewer rows
    to eliminate (a seabed factor: 32 returns on 11 unknowns with 5 EOF modes).
    """
    keys = list(linear.keys())
    if not isinstance(linear, gtsam.JacobianFactor) or not 1 <= len(keys) <= 3:
        return linear
    if linear.isConstrained():
        return linear
    dims = [point.atVector(key).size for key in keys]
    n = sum(dims)
    ab = linear.augmentedJacobian()  # whitened [A | b]
    if ab.shape[0] <= n + 1 or ab.shape[1] != n + 1:
        return linear
    r = np.linalg.qr(ab, mode="r")[:n]
    args = []
    for key, lo, hi in zip(keys, np.cumsum([0, *dims[:-1]]), np.cumsum(dims), strict=True):
        args += [key, r[:, lo:hi]]
    return gtsam.JacobianFactor(*args, r[:, n], gtsam.noiseModel.Unit.Create(n))


def _weak_priors(keys, values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for key in keys:
        value = values.atVector(key)
        sigma = WEAK_PRIOR_SIGMA.get(chr(gtsam.Symbol(key).chr()), 1.0e3)
        graph.add(
            gtsam.PriorFactorVector(key, value, gtsam.noiseModel.Isotropic.Sigma(value.size, sigma))
        )
    return graph


class _Frozen:
    """A frozen factor's origin: the nonlinear factor, and the EOF key and value it was
    linearized at (None without coefficients)."""

    __slots__ = ("factor", "coeff", "refreshes", "index")

    def __init__(self, factor, coeff, refreshes: int = 0) -> None:
        self.factor, self.coeff, self.refreshes, self.index = factor, coeff, refreshes, -1


class _RecoveringSolver:
    """iSAM2 (or its fixed-lag form) that recovers from failed updates.

    After a failed update iSAM2 keeps the bad factors and keeps failing,
    while a fresh solver fed the same data succeeds (DESIGN.md, GTSAM facts).
    So the solver's factor list as it stood before each update is kept here
    (plain iSAM2: a copy by index, kept up to date; the fixed lag, whose
    marginalization rewrites its list: a copy taken before the update, its
    marginals included), and a failure (a GTSAM ``RuntimeError`` such as
    "Indeterminate linear system", or a non-finite estimate) rebuilds a
    fresh solver from it — frozen factors as frozen, the fixed lag's window
    as it was — with the next remedy that works: QR factorization if it was
    Cholesky ("qr-rebuild"), then weak priors on the failing ping's new
    variables ("weak-prior"), then on every
    variable ("weak-prior-all"), and last without the ping's factors, its
    new variables held by weak priors ("drop-ping": a measurement that makes
    the problem unsolvable is left out). The remedy stays in force (QR, the
    priors) for the rest of the run. Every recovery is logged and kept in
    :attr:`recoveries`. Remedies are deterministic, so a replayed run
    recovers the same way at the same ping.
    """

    def __init__(self, config: SmootherConfig, eof_modes=(), mode_peaks=None) -> None:
        self.config = config
        self.eof_modes = tuple(eof_modes)
        self.mode_peaks = mode_peaks
        self.factorization = config.isam2.factorization
        # What a rebuild starts from. Plain iSAM2: the solver's own factor list, index by
        # index (None where removed), frozen factors as frozen, so a rebuild keeps them
        # (and keeps relinearizations cheap for the rest of the run). The fixed lag's
        # marginalization changes its list behind our back (and reuses free slots): a
        # copy of its window's factors is taken before each update instead.
        self.mirror: list | None = [] if config.fixed_lag_s is None else None
        self.stamps: dict[int, float] = {}  # fixed-lag: last time each key was touched
        self.recoveries: list[dict] = []
        # Plain iSAM2 with ``isam2.freeze_after_s``: the solver's indices of each
        # recent ping's ray-traced factors, oldest first, until they are frozen.
        self.freeze_after_s = None if config.fixed_lag_s is not None else (
            config.isam2.freeze_after_s
        )
        self.live: list[tuple[float, list[int], list[int]]] = []
        # The seabed factors of recent pings, frozen after ``isam2.seabed_freeze_after_s``
        # (in the fixed lag too: its window holds a minute of them, each re-inverting its
        # returns at every relinearization of the coefficients or of its patch).
        sb = config.isam2.seabed_freeze_after_s
        self.seabed_freeze_after_s = None if sb is None else float(sb)
        if self.freeze_after_s is not None and sb is None:
            self.seabed_freeze_after_s = self.freeze_after_s
        self.live_seabed: list[tuple[float, list[int]]] = []
        # Variables whose every factor is linear (all their ray-traced factors frozen):
        # iSAM2 is told not to relinearize them (noRelinKeys). Relinearizing a variable
        # re-eliminates every clique that has it in its separator; for a linear factor
        # it changes nothing, so the solution is the same without that work: poses and
        # biases of frozen pings, contacts and seabed patches no ping sees any more
        # (each in the separators of every pose that saw it), and the EOF coefficients
        # of a closed epoch (in the separator of each of its poses: relinearizing an
        # old epoch re-eliminated all of them). A settled epoch's estimate, not its
        # linearization point, then says which of its frozen factors are stale
        # (_refresh). A new nonlinear factor on a settled variable frees it again.
        self.settled = gtsam.KeyList()
        self.settled_keys: set[int] = set()
        self.live_factors: dict[int, int] = {}  # key -> its ray-traced factors not frozen
        self.pending_settled: list[int] = []  # poses and biases of the pings just frozen
        self.frozen: dict[int, _Frozen] = {}  # solver index -> the frozen factor's origin
        self.a_keys: set[int] = set()  # the EOF keys of frozen factors
        self.a_seen: dict[int, np.ndarray] = {}  # their linearization point at the last look
        self.stale: list[int] = []  # frozen factors to linearize again, farthest first
        self.n_frozen = 0
        self.n_refreshed = 0
        self.n_frozen_seabed = 0
        vectors = threshold_vectors(config, self.eof_modes, mode_peaks)
        self.a_threshold = vectors.get("a") if isinstance(vectors, dict) else None
        self.refresh_waits = config.isam2.refresh_waits_for_eof
        self._start()

    def _start(self) -> None:
        params = isam_params(
            self.config.with_options(factorization=self.factorization),
            self.eof_modes,
            self.mode_peaks,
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

    def _apply(self, graph, values, stamps, check_keys, remove=(), last=None) -> gtsam.Values:
        """One solver update; ``last``: the keys the re-eliminated part puts at the root
        (plain iSAM2 with ``isam2.ping_keys_last``; None: GTSAM's choice)."""
        if self.config.fixed_lag_s is None:
            settled = self.settled if self.settled.size() else None
            groups = None
            if last:
                groups = gtsam.KeyGroupMap()
                for key in last:
                    groups.insert2(key, 1)
            result = self.solver.update(
                graph, values, list(remove), constrainedKeys=groups, noRelinKeys=settled
            )
            self.new_indices = list(result.getNewFactorsIndices())
        else:
            self.solver.update(graph, values, stamps, list(remove))
            self.new_indices = list(self.solver.getISAM2Result().getNewFactorsIndices())
        if self.config.fixed_lag_s is None:
            estimate = _LazyEstimate(self.solver)
        else:
            estimate = self.solver.calculateEstimate()  # the window only: bounded
        for key in check_keys:
            if estimate.exists(key) and not np.all(np.isfinite(estimate.atVector(key))):
                raise _NonFiniteEstimate(
                    f"non-finite estimate of {gtsam.DefaultKeyFormatter(key)} after the update"
                )
        return estimate

    def update(self, k, graph, values, stamps, known, time_s=None) -> gtsam.Values:
        """Add ping ``k``'s factors and new variables; the new estimate.

        ``known()`` returns the current value of every variable already in
        the problem (for fixed-lag, those that left the window too): the
        initial values of a rebuild, made only if one is needed. ``time_s``,
        the ping's time, ages its factors for ``isam2.freeze_after_s``.
        """
        check = list(values.keys()) + list(graph.keyVector())
        swaps = self._freeze(time_s) + self._refresh()
        self._unsettle(graph)
        full = graph
        if swaps:
            full = gtsam.NonlinearFactorGraph(graph)
            for _, linear, _ in swaps:
                full.add(linear)
        remove = [old for old, _, _ in swaps]
        # The fixed lag's window before the update (~50 us per 5,000 factors).
        before = None if self.mirror is not None else gtsam.NonlinearFactorGraph(self._factors())
        last = self._root_keys(graph) if self.config.isam2.ping_keys_last else None
        try:
            estimate = self._apply(full, values, stamps, check, remove, last)
        except (RuntimeError, ValueError) as exc:  # ValueError: a factor refused them
            estimate, graph, new_indices = self._recover(
                k, graph, values, stamps, known, exc, swaps, remove, before
            )
        else:
            new_indices = self.new_indices
            if self.mirror is not None:
                for idx in remove:
                    self.mirror[idx] = None
                for i, idx in enumerate(new_indices):
                    self.mirror.extend([None] * (idx + 1 - len(self.mirror)))
                    self.mirror[idx] = full.at(i)
        self._register(graph, values, swaps, new_indices, time_s)
        if self.config.fixed_lag_s is not None:
            self._forget_marginalized()
        self.stamps.update(stamps)
        return estimate

    @staticmethod
    def _root_keys(graph) -> set[int]:
        """The variables of the ping's own nonlinear factors: the root of the re-eliminated
        part (not the old poses, contacts and epochs of the frozen and refreshed factors
        swapped in with it, nor the previous pose of the ping's linear INS factor)."""
        keys: set[int] = set()
        for i in range(graph.size()):
            factor = graph.at(i)
            if not isinstance(factor, gtsam.LinearContainerFactor):
                keys.update(factor.keys())
        return keys

    def _register(self, graph, values, swaps, new_indices, time_s) -> None:
        """Book an accepted update: ``new_indices`` are the solver's indices of ``graph``'s
        factors, then of the swaps' linear factors (frozen or refreshed)."""
        n = graph.size()
        for (_, _, entry), idx in zip(swaps, new_indices[n:], strict=True):
            entry.index = idx
            self.frozen[idx] = entry
            if entry.coeff is not None:
                self.a_keys.add(entry.coeff[0])
        self._count_live(graph, swaps)
        self.n_frozen += sum(1 for _, _, e in swaps if not e.refreshes)
        self.n_refreshed += sum(1 for _, _, e in swaps if e.refreshes)
        self.n_frozen_seabed += sum(
            1 for _, _, e in swaps if not e.refreshes and _is_seabed(e.factor)
        )
        if time_s is not None and (
            self.freeze_after_s is not None or self.seabed_freeze_after_s is not None
        ):
            traced, seabed = [], []
            for i, idx in enumerate(new_indices[:n]):
                factor = graph.at(i)
                if isinstance(factor, gtsam.CustomFactor):
                    (seabed if _is_seabed(factor) else traced).append(idx)
            if self.freeze_after_s is not None:
                own = [key for key in values.keys() if chr(gtsam.Symbol(key).chr()) in "xb"]
                self.live.append((float(time_s), traced, own))
            if seabed and self.seabed_freeze_after_s is not None:
                self.live_seabed.append((float(time_s), seabed))

    def _count_live(self, graph, swaps) -> None:
        """Plain iSAM2: count each variable's ray-traced factors not yet frozen (``graph``
        adds, ``swaps`` freeze); settle those left with none, and the poses and biases of
        the pings just frozen that have none."""
        if self.freeze_after_s is None:
            return
        live = self.live_factors
        candidates, self.pending_settled = self.pending_settled, []
        for key in _traced_keys(graph):
            live[key] = live.get(key, 0) + 1
        for _, _, entry in swaps:
            if entry.refreshes:
                continue  # linear before and after
            for key in entry.factor.keys():
                left = live.get(key, 0) - 1
                if left > 0:
                    live[key] = left
                    continue
                live.pop(key, None)
                candidates.append(key)
        for key in candidates:
            if key not in live and key not in self.settled_keys:
                self.settled_keys.add(key)
                self.settled.push_back(key)

    def _unsettle(self, graph) -> None:
        """Free the settled variables a new ray-traced factor of ``graph`` is on (a
        contact seen again, a pose given a late detection) before the update."""
        if not self.settled_keys:
            return
        freed = {key for key in _traced_keys(graph) if key in self.settled_keys}
        for key in freed:
            self.settled_keys.discard(key)
            self.settled.remove(key)

    def _reindex(self, new_of: dict[int, int]) -> None:
        """A rebuilt solver numbers the factors afresh: ``new_of[old index]``."""
        frozen = {}
        for idx, entry in self.frozen.items():
            if idx in new_of:
                entry.index = new_of[idx]
                frozen[entry.index] = entry
        self.frozen = frozen
        self.live = [
            (t, [new_of[i] for i in idx if i in new_of], own) for t, idx, own in self.live
        ]
        self.live_seabed = [
            (t, [new_of[i] for i in idx if i in new_of]) for t, idx in self.live_seabed
        ]
        self.stale = [new_of[i] for i in self.stale if i in new_of]

    def _linearized(self, factor) -> tuple[gtsam.LinearContainerFactor, np.ndarray | None]:
        """``factor`` as iSAM2 holds it: linearized at the current linearization point,
        but at the current estimate of settled variables (whose linearization point
        iSAM2 no longer moves: a refresh there would take the Jacobians where the
        variable was when it settled)."""
        point = gtsam.Values()
        coeff = None
        for key in factor.keys():
            if key in self.settled_keys:
                value = self.solver.calculateEstimateVector(key)
            else:
                value = self.lin_point.atVector(key)
            point.insert(key, value)
            if chr(gtsam.Symbol(key).chr()) == "a":
                coeff = (key, value.copy())
        linear = _compressed(factor.linearize(point), point)
        return gtsam.LinearContainerFactor(linear, point), coeff

    def _freeze(self, time_s) -> list:
        """The ray-traced factors of pings older than ``freeze_after_s``, as iSAM2 holds them.

        Each becomes the linear factor iSAM2 has cached for it (its Jacobians
        at the current linearization point: a LinearContainerFactor), so a
        later relinearization of a variable it touches (the EOF coefficients
        above all) no longer re-traces its rays. Returns ``(solver index it
        replaces, frozen factor, entry)`` for each.
        """
        swaps = []
        if time_s is None or (self.freeze_after_s is None and self.seabed_freeze_after_s is None):
            return swaps
        factors = self._factors()
        due = []
        # Seabed factors first: their horizon is at most the others' (Isam2Config).
        while self.live_seabed and (
            self.live_seabed[0][0] < float(time_s) - self.seabed_freeze_after_s
        ):
            due.extend(i for i in self.live_seabed.pop(0)[1] if factors.exists(i))
        while self.freeze_after_s is not None and self.live and (
            self.live[0][0] < float(time_s) - self.freeze_after_s
        ):
            _, indices, own = self.live.pop(0)
            self.pending_settled.extend(own)  # the ping's pose and bias
            due.extend(indices)
        for idx in due:
            factor = factors.at(idx)
            linear, coeff = self._linearized(factor)
            swaps.append((idx, linear, _Frozen(factor, coeff)))
        return swaps

    def _factors(self) -> gtsam.NonlinearFactorGraph:
        """The solver's own factor list (not a copy), indexed as its update results are."""
        if self.config.fixed_lag_s is None:
            return self.solver.getFactorsUnsafe()
        return self.solver.getISAM2().getFactorsUnsafe()

    def _forget_marginalized(self) -> None:
        """Fixed lag: drop the frozen factors the window's marginalization has removed.

        The smoother replaces every factor on a variable that left the window by the
        marginal on what stays; a frozen factor among them has nothing left to refresh,
        nor have the EOF coefficients of an epoch that left.
        """
        factors = self._factors()
        for idx in [idx for idx in self.frozen if not factors.exists(idx)]:
            del self.frozen[idx]
        if any(not self.lin_point.exists(key) for key in self.a_keys):
            self.a_keys = {key for key in self.a_keys if self.lin_point.exists(key)}
            self.a_seen = {key: v for key, v in self.a_seen.items() if key in self.a_keys}

    def _refresh(self) -> list:
        """Frozen factors linearized where the EOF coefficients no longer are, linearized again.

        A frozen factor is stale once the coefficients' linearization point
        has moved past their relinearization threshold since it was frozen
        (a profile that changed since: the Jacobians of its rays did too);
        for a closed epoch's settled coefficients, whose linearization point
        iSAM2 no longer moves, their estimate, looked at again once it has
        moved a threshold from the last look.
        At most ``isam2.refresh_per_update`` of them per update, the
        farthest first, so the work of a large change of the profile is
        spread over the following pings instead of one update; of them at
        most ``isam2.refresh_seabed_per_update`` seabed factors (each inverts
        its returns again), and none in an update that relinearizes the
        coefficients itself (``isam2.refresh_waits_for_eof``).
        """
        budget = self.config.isam2.refresh_per_update
        if not self.frozen or not budget or self.a_threshold is None:
            return []
        now, moved_any = {}, False
        for key in self.a_keys:
            seen = self.a_seen.get(key)
            if key in self.settled_keys:
                # A closed epoch's coefficients (settled: iSAM2 no longer moves their
                # linearization point): their estimate, once a threshold from the last look.
                v = self.solver.calculateEstimateVector(key)
                if seen is not None and np.max(np.abs(v - seen) / self.a_threshold) <= 1.0:
                    v = seen
            else:
                v = self.lin_point.atVector(key)
            now[key] = v
            moved_any = moved_any or seen is None or not np.array_equal(v, seen)
        if moved_any:
            # The coefficients moved: which frozen factors did that leave behind?
            self.a_seen = now
            moved = []
            by_key: dict[int, tuple[list[int], list[np.ndarray]]] = {}
            for idx, entry in self.frozen.items():
                if entry.coeff is not None:
                    indices, points = by_key.setdefault(entry.coeff[0], ([], []))
                    indices.append(idx)
                    points.append(entry.coeff[1])
            for key, (indices, points) in by_key.items():
                d = np.max(np.abs(now[key] - np.stack(points)) / self.a_threshold, axis=1)
                moved += [(float(di), idx) for di, idx in zip(d, indices, strict=True) if di > 1.0]
            self.stale = [idx for _, idx in sorted(moved, reverse=True)]
        swaps = []
        if self.refresh_waits and self.stale and self._relinearizes_coefficients():
            return swaps  # that update re-eliminates the whole tree already: refresh after it
        seabed_budget = self.config.isam2.refresh_seabed_per_update
        deferred = []  # seabed factors past their own budget: first in the next update
        i = 0
        while i < len(self.stale) and len(swaps) < budget:
            idx = self.stale[i]
            i += 1
            entry = self.frozen.get(idx)
            if entry is None:
                continue
            if _is_seabed(entry.factor):
                if seabed_budget <= 0:
                    deferred.append(idx)
                    continue
                seabed_budget -= 1
            del self.frozen[idx]
            linear, coeff = self._linearized(entry.factor)
            swaps.append((entry.index, linear, _Frozen(entry.factor, coeff, entry.refreshes + 1)))
        self.stale = deferred + self.stale[i:]
        return swaps

    def _relinearizes_coefficients(self) -> bool:
        """Whether the coming update relinearizes EOF coefficients (their step past the
        threshold, as iSAM2 checks it)."""
        delta = self.solver.getDelta()
        for key in self.a_keys - self.settled_keys:
            if delta.exists(key) and np.any(np.abs(delta.at(key)) > self.a_threshold):
                return True
        return False

    def _recover(self, k, graph, values, stamps, known, first, swaps, remove, before=None):
        """A fresh solver that takes ping ``k``'s update, by the first remedy that works.

        It starts from the failed solver's factor list as it stood before the update
        (plain iSAM2: :attr:`mirror`; the fixed lag: ``before``, its window with the
        marginals of what left), less ``remove``, then the weak priors, the ping's
        factors and the swaps' linear factors, its variables at their current estimate
        (the fixed lag: only the window's). Returns the estimate, the ping's factors it
        kept and the new indices of those and of the swaps.
        """
        current = _as_values(known())
        listed = self.mirror
        if listed is None:
            listed = [before.at(i) if before.exists(i) else None for i in range(before.size())]
        base, new_of, gone = gtsam.NonlinearFactorGraph(), {}, set(remove)
        for idx, factor in enumerate(listed):
            if factor is not None and idx not in gone:
                new_of[idx] = base.size()
                base.add(factor)
        all_stamps = {**self.stamps, **stamps}
        if self.mirror is not None:
            # The last estimate of what was there (a failed update may have added the
            # ping's new variables to the solver already), then the ping's guesses.
            init = gtsam.Values()
            for key in current.keys():
                if not values.exists(key):
                    init.insert(key, current.atVector(key))
            init.insert(values)
        else:
            keys = {int(key) for key in base.keyVector()} | {int(key) for key in graph.keyVector()}
            for _, linear, _ in swaps:
                keys.update(int(key) for key in linear.keys())
            init = gtsam.Values()
            for key in sorted(keys):
                init.insert(key, (values if values.exists(key) else current).atVector(key))
            all_stamps = {key: t for key, t in all_stamps.items() if key in keys}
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
        for remedy, prior_keys in remedies:
            self.factorization = "QR"
            self._start()
            priors = _weak_priors(prior_keys, init)
            kept = gtsam.NonlinearFactorGraph() if remedy == "drop-ping" else graph
            full = gtsam.NonlinearFactorGraph(base)
            full.push_back(priors)
            full.push_back(kept)
            for _, linear, _ in swaps:
                full.add(linear)
            try:
                estimate = self._apply(full, init, all_stamps, list(init.keys()))
            except (RuntimeError, ValueError) as exc:
                log_.warning("ping %d: remedy %s failed too: %s", k, remedy, _error_text(exc))
                continue
            if self.mirror is not None:
                self.mirror = [full.at(i) for i in range(full.size())]
            self._reindex(new_of)
            new_indices = self.new_indices[base.size() + priors.size():]
            self.recoveries.append(
                {
                    "ping": int(k),
                    "error": error,
                    "remedy": remedy,
                    "factorization": self.factorization,
                    "n_weak_priors": len(prior_keys),
                    "dropped_factors": graph.size() - kept.size(),
                    "rebuilt_from_factors": full.size(),
                }
            )
            log_.warning(
                "ping %d: recovered by %s (fresh QR solver from %d factors, %d weak priors)",
                k,
                remedy,
                full.size(),
                len(prior_keys),
            )
            return estimate, kept, new_indices
        raise RuntimeError(f"ping {k}: the online solver failed and no remedy worked: {error}")

    def marginal(self, key, dim) -> np.ndarray:
        return safe_marginal(self.solver, key, dim)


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
    state = _RecoveringSolver(config, builder.eof_modes(), builder.eof_mode_peaks())
    current = gtsam.Values()
    frozen = gtsam.Values()  # fixed-lag: estimates of keys that left the window
    frozen_cov: dict[int, np.ndarray] = {}
    last_seen: dict[int, float] = {}  # fixed lag: when each key was last in a factor
    map_lag = None
    if lag is not None:
        map_lag = np.inf if config.fixed_lag_map_s is None else config.fixed_lag_map_s
        map_lag = max(float(map_lag), float(lag))
    map_keys = _MapKeys()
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
                # The map (contacts, seabed patches, SSP epochs) stays for fixed_lag_map_s
                # after its last factor: the smoother is told it was seen now, until then.
                for key, seen in last_seen.items():
                    if key in map_keys and seen >= stamp - map_lag:
                        new_stamps.setdefault(key, stamp)
                # Variables older than the lag leave at this update: keep their products.
                for key, seen in list(last_seen.items()):
                    horizon = map_lag if key in map_keys else lag
                    if seen < stamp - horizon:
                        frozen.insert(key, current.atVector(key))
                        if config.marginals:
                            frozen_cov[key] = state.marginal(key, current.atVector(key).size)
                        del last_seen[key]
                        leaving.append(key)

            def known(current=current):  # only a recovery needs it (a whole copy)
                return _as_values(current) if lag is None else _merged(frozen, current)

            current = state.update(k, graph, values, new_stamps, known, float(times[k]))
            builder.retire(leaving)
            latency[k] = time.perf_counter() - t0
            if progress is not None:
                progress(1)
    finally:
        if writer is not None:
            writer.close()
    run_time = time.perf_counter() - t_start
    current = _as_values(current) if lag is None else _merged(frozen, current)
    marginal = state.marginal if config.marginals else None
    if lag is not None and marginal is not None:
        live = marginal

        def marginal(key, dim):
            return frozen_cov[key] if key in frozen_cov else live(key, dim)

    est = estimate_products(builder, current, marginal, method, latency, run_time)
    est.info["recoveries"] = list(state.recoveries)
    est.info["factorization"] = state.factorization
    est.info["frozen_factors"] = state.n_frozen
    est.info["refreshed_factors"] = state.n_refreshed
    est.info["frozen_seabed_factors"] = state.n_frozen_seabed
    settled = Counter(chr(gtsam.Symbol(key).chr()) for key in state.settled_keys)
    est.info["settled_variables"] = dict(sorted(settled.items()))
    if writer is not None:
        est.info["journal"] = journal_info | {"appended_pings": len(log.pings) - len(replay)}
    return est


class _LazyEstimate:
    """Plain iSAM2's estimate of the keys asked for, each computed once.

    ``ISAM2.calculateEstimate()`` retracts every variable into a new
    ``Values``: linear in the mission's size at every update (on the 2-hour
    transit 60 of 230 s, the largest share after the update itself, and
    growing), where the next ping needs a handful of keys (the last pose and
    bias, the contacts it sees, its patch and epoch) and the check of the
    update its own. The same numbers: ``calculateEstimateVector(key)`` is
    the same retraction of the same delta for one key.
    """

    def __init__(self, isam: gtsam.ISAM2) -> None:
        self._isam = isam
        self._memo: dict[int, np.ndarray] = {}

    def exists(self, key) -> bool:
        return self._isam.valueExists(key)

    def atVector(self, key) -> np.ndarray:  # noqa: N802 (gtsam.Values' name)
        value = self._memo.get(key)
        if value is None:
            value = self._memo[key] = self._isam.calculateEstimateVector(key)
        return value

    def values(self) -> gtsam.Values:
        """The whole estimate (a recovery, the products at the end). After an update
        that failed, its linearization point if the estimate cannot be had (the
        relinearized variables have their estimate there, the others nearly)."""
        try:
            return self._isam.calculateEstimate()
        except RuntimeError:
            return gtsam.Values(self._isam.getLinearizationPoint())


def _as_values(estimate) -> gtsam.Values:
    return estimate.values() if isinstance(estimate, _LazyEstimate) else estimate


class _MapKeys:
    """``key in _MapKeys()``: whether a key is the map's, not the track's: a contact, a
    seabed patch or an SSP epoch's EOF coefficients (its letter, cached)."""

    def __init__(self) -> None:
        self._letters = {gtsam.Symbol(f(0)).chr() for f in (L, S, A, G)}
        self._known: dict[int, bool] = {}

    def __contains__(self, key) -> bool:
        hit = self._known.get(key)
        if hit is None:
            hit = self._known[key] = gtsam.Symbol(int(key)).chr() in self._letters
        return hit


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
