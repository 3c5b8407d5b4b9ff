"""The acoustic factors: FLS detections and the sound velocimeter, ray-traced through c(z; a).

The acoustic factor ties a sonar position X(k), a contact L(j) and the EOF
coefficients A(e) of the sound speed epoch to one FLS arrival (two-way time,
elevation, bearing). Its prediction is the eigenray through the profile
c(z) = c̄(z) + Σ a_i φ_i(z) on the same branch as the measurement (nearest
launch elevation), with the analytic Jacobians of
:func:`graphslam.acoustics.measurement.predict_fls` chained through the EOF
modes. Where the current estimate has no eigenray to the contact (a shadow
zone for this SSP and geometry) the factor is inactive at that
linearization point (zero error and Jacobian) and counts it in its
:class:`FactorStats`; the solver sees no pull from a prediction it cannot
make. The velocimeter factor compares c(z_k; a) with the sound speed
measured at the array. Both are GTSAM ``CustomFactor``s; their error
functions capture only plain records (never the graph or the solver).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gtsam
import numpy as np

from graphslam.acoustics.measurement import fls_many
from graphslam.acoustics.model import (
    NO_TRACK,
    FlsArrival,
    SspModel,
    acoustic_error,
    acoustic_error_tracked,
    velocimeter_error,
)
from graphslam.factors.keys import A, L, X


@dataclass
class FactorStats:
    """Counts kept by factors across linearizations (mutable on purpose: diagnostics)."""

    evaluations: int = 0
    inactive: int = 0


class LastPoint:
    """A factor's last evaluation, by the bytes of the point it was made at.

    ``get(point, compute)`` returns the stored result when ``point`` is the
    last one, else ``compute()`` (stored). LM linearizes where it has just
    evaluated the error, so every accepted step reuses one evaluation.
    """

    __slots__ = ("_point", "_result")

    def __init__(self) -> None:
        self._point = None
        self._result = None

    def get(self, point: bytes, compute):
        if point != self._point:
            self._result = compute()
            self._point = point
        return self._result

    def prime(self, point: bytes, result) -> None:
        """Hold ``result`` as the evaluation at ``point`` (computed elsewhere)."""
        self._point, self._result = point, result


class AcousticEvaluation:
    """:func:`acoustic_error` of one arrival, remembering its last point and its eigenray.

    Calling it with the point it was last called with returns the stored
    result: LM linearizes where it has just evaluated the error, and the
    fault report evaluates the final estimate the solver evaluated last.
    ``stats`` counts the eigenray evaluations actually made.

    With ``track_branches`` (default) each evaluation continues the eigenray
    of the last successful one, as :class:`AcousticBlock`'s
    ``track_branches`` does (:func:`acoustic_error_tracked`): the return leg
    (or the only one) by Newton from its last launch angle on the same
    branch, the outbound leg of a moving sonar from the return leg's new
    launch angle on that branch; the full search of every branch, nearest
    the measurement, where a ray is lost, and at the first evaluation or
    the one after an evaluation without an eigenray. A solver's points move
    little from one linearization to the next, so this is the full search's
    eigenray at a fraction of its cost; it differs only where another
    branch has become nearer the measurement than the one followed.
    ``track_branches=False`` is the full search at every point.
    """

    __slots__ = ("arrival", "model", "stats", "track_branches", "_last", "_track")

    def __init__(
        self,
        arrival: FlsArrival,
        model: SspModel,
        stats: FactorStats | None = None,
        *,
        track_branches: bool = True,
    ):
        self.arrival, self.model, self.stats = arrival, model, stats
        self.track_branches = track_branches
        self._last = LastPoint()
        self._track = NO_TRACK  # (up, n_turns, launch |θ|) of the last eigenray

    @staticmethod
    def _point(sonar, contact, coefficients) -> bytes:
        point = sonar.tobytes() + contact.tobytes()
        if coefficients is not None:
            point += coefficients.tobytes()
        return point

    def __call__(self, sonar: np.ndarray, contact: np.ndarray, coefficients=None):
        point = self._point(sonar, contact, coefficients)
        return self._last.get(point, lambda: self._compute(sonar, contact, coefficients))

    def prime(self, sonar: np.ndarray, contact: np.ndarray, coefficients, result, track=None):
        """Hold ``result`` (computed elsewhere, e.g. by :class:`AcousticBlock`) as the
        evaluation at this point; ``track``, when given, is its eigenray
        ``(up, n_turns, launch |θ|)`` (:data:`NO_TRACK`: none) for the next one to
        continue."""
        self._last.prime(self._point(sonar, contact, coefficients), result)
        if track is not None:
            self._track = track

    def _compute(self, sonar, contact, coefficients):
        if self.track_branches:
            *result, branch = acoustic_error_tracked(
                self.arrival, self.model, sonar, contact, coefficients, self._track
            )
            self._track = NO_TRACK if branch is None else branch
            result = tuple(result)
        else:
            result = acoustic_error(self.arrival, self.model, sonar, contact, coefficients)
        if self.stats is not None:
            self.stats.evaluations += 1
            self.stats.inactive += int(not result[4])
        return result


@dataclass(frozen=True, eq=False)
class AcousticTerm:
    """One FLS factor's definition: its keys, what it evaluates and its noise.

    The GTSAM factor (:meth:`factor`) and the bulk evaluation of many
    factors (:class:`AcousticBlock`) are both made from it.
    ``sqrt_information`` is R with ‖R e‖² the squared Mahalanobis
    distance of a residual e under ``noise`` (before the robust kernel).
    """

    keys: tuple[int, ...]  # X(k), L(j)[, A(epoch)]
    evaluation: AcousticEvaluation
    noise: gtsam.noiseModel.Base
    sqrt_information: np.ndarray
    huber_k: float | None

    def factor(self) -> gtsam.CustomFactor:
        keys, evaluate = list(self.keys), self.evaluation
        with_eof = len(keys) == 3

        def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
            sonar = values.atVector(keys[0])
            contact = values.atVector(keys[1])
            coeff = values.atVector(keys[2]) if with_eof else None
            err, hs, hc, ha, _ = evaluate(sonar, contact, coeff)
            if H is not None:
                H[0] = hs
                H[1] = hc
                if with_eof:
                    H[2] = ha
            return err

        return gtsam.CustomFactor(self.noise, keys, error)


def acoustic_term(
    k: int,
    j: int,
    arrival: FlsArrival,
    model: SspModel,
    *,
    epoch: int = 0,
    huber_k: float | None = None,
    stats: FactorStats | None = None,
    extra_cov: np.ndarray | None = None,
    evaluation: AcousticEvaluation | None = None,
) -> AcousticTerm:
    """The FLS factor on X(k), L(j) (and A(epoch) when the model has EOFs), as a term.

    ``huber_k`` (in σ units) makes it robust against false alarms and
    outliers (``noiseModel.Robust`` with a Huber kernel). ``extra_cov``
    (3, 3) is added to the sonar's noise covariance (e.g. the
    :func:`representation_covariance` of the SSP model). ``evaluation``
    (default: a new one of ``arrival``, ``model`` and ``stats``) is what the
    factor calls; pass one to read the factor's last evaluation elsewhere.
    """
    huber_k = None if huber_k is None else float(huber_k)
    if extra_cov is None:
        sigmas = (arrival.sigma_time_s, arrival.sigma_elevation_rad, arrival.sigma_bearing_rad)
        noise, root = _diagonal_noise(sigmas, huber_k)
    else:
        sigmas = arrival.noise_sigmas()
        cov = np.diag(sigmas**2) + np.asarray(extra_cov, dtype=float)
        cov = 0.5 * (cov + cov.T)
        noise = _robust(gtsam.noiseModel.Gaussian.Covariance(cov), huber_k)
        root = np.linalg.cholesky(np.linalg.inv(cov)).T
    keys = (X(k), L(j)) + ((A(epoch),) if model.n_coefficients > 0 else ())
    evaluate = evaluation or AcousticEvaluation(arrival, model, stats)
    return AcousticTerm(
        keys=keys,
        evaluation=evaluate,
        noise=noise,
        sqrt_information=root,
        huber_k=huber_k,
    )


def _robust(noise, huber_k: float | None):
    if huber_k is None:
        return noise
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), noise)


@functools.lru_cache(maxsize=256)
def _diagonal_noise(sigmas: tuple[float, float, float], huber_k: float | None):
    """The (shared, immutable) noise model of a diagonal FLS factor and its R."""
    sigmas = np.array(sigmas)
    noise = _robust(gtsam.noiseModel.Diagonal.Sigmas(sigmas), huber_k)
    root = np.diag(1.0 / sigmas)
    root.flags.writeable = False
    return noise, root


def acoustic_factor(k: int, j: int, arrival: FlsArrival, model: SspModel, **kwargs):
    """The GTSAM factor of :func:`acoustic_term` (same arguments)."""
    return acoustic_term(k, j, arrival, model, **kwargs).factor()


class AcousticBlock:
    """Many acoustic factors evaluated together: one compiled, multi-threaded call per point.

    The same residuals, Jacobians, noise and robust kernel as the terms'
    GTSAM factors (:meth:`AcousticTerm.factor`; ``tests/test_factors.py``
    compares the two), without one Python callback per factor: a batch
    solver gives the block the values, and gets back the summed error
    (:meth:`error`, GTSAM's loss of each factor) or the linearized
    factors (:meth:`linearize`, whitened and reweighted as GTSAM's
    ``NoiseModelFactor.linearize`` does). Rows the compiled path cannot
    take (a point outside its profile, zero range) go through the term's
    own :class:`AcousticEvaluation`, which also raises what the factor
    would raise. The last point's evaluation is kept: LM linearizes where
    it has just evaluated the error; :meth:`store` leaves it, and its
    eigenray, with each term's evaluation.

    With ``track_branches`` (default) each term continues the eigenray of
    its previous evaluation: Newton from that launch angle on the same
    branch (``fls_many(track=...)``), the full search of every branch only
    where the ray is lost. A solver's iterates move little, so this is the
    full search's eigenray at under a third of its cost (16 against 52 µs
    in the benchmark's geometry); the first evaluation, and any
    after a lost ray, is the full search. It differs from the factor's own
    evaluation only where another branch has become nearer the
    measurement than the one followed.
    """

    def __init__(self, terms, *, track_branches: bool = True) -> None:
        self.terms = list(terms)
        self.track_branches = track_branches
        self._track = None
        n = len(self.terms)
        self._key_ids: dict[int, int] = {}
        self._keys: list[int] = []

        def index(key: int) -> int:
            i = self._key_ids.get(key)
            if i is None:
                i = self._key_ids[key] = len(self._keys)
                self._keys.append(key)
            return i

        self._sonar = np.array([index(t.keys[0]) for t in self.terms], dtype=np.int64)
        self._contact = np.array([index(t.keys[1]) for t in self.terms], dtype=np.int64)
        # One profile per (model, coefficient key): the terms' own SSP at the point.
        self._models: list[SspModel] = []
        self._profile_of: dict[tuple[int, int], int] = {}
        profile = np.empty(n, dtype=np.int64)
        for i, t in enumerate(self.terms):
            coeff = t.keys[2] if len(t.keys) == 3 else -1
            slot = (id(t.evaluation.model), coeff)
            if slot not in self._profile_of:
                self._profile_of[slot] = len(self._models)
                self._models.append(t.evaluation.model)
            profile[i] = self._profile_of[slot]
        self._profile = profile
        self._profile_keys = [key for _, key in self._profile_of]
        self._k = np.array([m.n_coefficients for m in self._models], dtype=np.int64)
        arr = [t.evaluation.arrival for t in self.terms]
        self._measured = np.array(
            [[a.two_way_time_s, a.elevation_rad, a.bearing_rad] for a in arr]
        ).reshape(n, 3)
        self._sigma_tau = np.array([a.sigma_time_s for a in arr])
        self._sigma_theta = np.array([a.sigma_elevation_rad for a in arr])
        self._heading = np.array([a.heading_rad for a in arr])
        # Where the sonar was at transmit and at receive, from X(k) (FlsArrival).
        self._tx_offset = np.array([a.transmit_offset_m for a in arr], dtype=float).reshape(n, 3)
        self._rx_offset = np.array([a.receive_offset_m for a in arr], dtype=float).reshape(n, 3)
        self._offset = bool(np.any(self._tx_offset) or np.any(self._rx_offset))
        self._moving = np.flatnonzero([a.moving for a in arr])
        if self._moving.size:
            # -ŝ·Δ of each moving term (ŝ: the measured direction), for the legs' hints.
            m = self._moving
            az = self._heading[m] + self._measured[m, 2]
            ce = np.cos(self._measured[m, 1])
            s = np.column_stack([ce * np.sin(az), ce * np.cos(az), -np.sin(self._measured[m, 1])])
            delta = self._rx_offset[m] - self._tx_offset[m]
            self._shift_m = -np.einsum("ni,ni->n", s, delta)
        self._root = np.array([t.sqrt_information for t in self.terms]).reshape(n, 3, 3)
        self._huber = np.array([np.inf if t.huber_k is None else t.huber_k for t in self.terms])
        self._unit = gtsam.noiseModel.Unit.Create(3)
        self._point: bytes | None = None
        self._result = None
        self._inputs = None  # (sonar, contact, coefficients) of the last evaluation
        self._branches = None  # (up, turns, launch |θ|) of the last evaluation's eigenrays

    def __len__(self) -> int:
        return len(self.terms)

    def evaluate(self, values: gtsam.Values):
        """``(error (N, 3), H_sonar (N, 3, 3), H_contact (N, 3, 3), H_coeff (N, 3, k max),
        ok (N,))`` of every term at ``values`` (H_coeff zero past a term's own k)."""
        vectors = [values.atVector(key) for key in self._keys]
        coeffs = [values.atVector(key) if key >= 0 else None for key in self._profile_keys]
        point = b"".join(v.tobytes() for v in vectors)
        point += b"".join(c.tobytes() for c in coeffs if c is not None)
        if point == self._point:
            return self._result
        n = len(self.terms)
        kmax = int(self._k.max(initial=0))
        positions = np.array(vectors).reshape(-1, 3) if vectors else np.zeros((0, 3))
        sonar, contact = positions[self._sonar], positions[self._contact]
        nodes = [m.nodes(c) for m, c in zip(self._models, coeffs, strict=True)]
        n_nodes = np.array([z.size for _, z, _, _ in nodes], dtype=np.int64)
        depth = np.zeros((len(nodes), int(n_nodes.max(initial=1))))
        speed = np.zeros_like(depth)
        for p, (_, z, c, _) in enumerate(nodes):
            depth[p, : z.size], speed[p, : c.size] = z, c
            depth[p, z.size :] = z[-1]
        # The return leg (or the only one) from the receive position; the outbound leg
        # of a moving sonar below (FlsArrival, model._predict).
        tx = rx = sonar
        tau_hint = self._measured[:, 0]
        moving = self._moving
        if self._offset:
            tx = sonar + self._tx_offset
            rx = tx.copy()
            rx[moving] = sonar[moving] + self._rx_offset[moving]
        if moving.size:
            c_rx = np.array([np.interp(rx[i, 2], *nodes[self._profile[i]][1:3]) for i in moving])
            shift = self._shift_m / c_rx
            tau_hint = tau_hint.copy()
            tau_hint[moving] += shift
        up, turns, meas, h_sonar, h_contact, d_speed = fls_many(
            depth, speed, n_nodes, self._profile, rx, self._heading, contact,
            np.maximum(rx[:, 2], contact[:, 2]), self._measured[:, 1], tau_hint,
            self._sigma_tau, self._sigma_theta, track=self._track,
        )  # fmt: skip
        # The return legs' eigenrays (a lost outbound leg marks its row below).
        self._branches = (up, turns, np.abs(meas[:, 1]))
        if self.track_branches:
            self._track = self._branches
        if moving.size:
            m = moving
            # Outbound legs on their return leg's branch: Newton from its launch angle.
            up_o, _, meas_o, h_sonar_o, h_contact_o, d_speed_o = fls_many(
                depth, speed, n_nodes, self._profile[m], tx[m], self._heading[m], contact[m],
                np.maximum(tx[m, 2], contact[m, 2]), meas[m, 1],
                self._measured[m, 0] - shift, self._sigma_tau[m], self._sigma_theta[m],
                track=(up[m], turns[m], np.abs(meas[m, 1])),
            )  # fmt: skip
            meas[m, 0] = 0.5 * (meas[m, 0] + meas_o[:, 0])
            h_sonar[m, 0] = 0.5 * (h_sonar[m, 0] + h_sonar_o[:, 0])
            h_contact[m, 0] = 0.5 * (h_contact[m, 0] + h_contact_o[:, 0])
            d_speed[m, 0] = 0.5 * (d_speed[m, 0] + d_speed_o[:, 0])
            # A lost outbound leg loses the row; one fls_many cannot take goes the term's way.
            up[m] = np.where((up[m] >= 0) & (up_o < 0), up_o, up[m])
        err = meas - self._measured
        err[:, 2] = np.pi - np.mod(np.pi - err[:, 2], 2.0 * np.pi)
        h_coeff = np.zeros((n, 3, kmax))
        for p, (_, z, _, speed_jac) in enumerate(nodes):
            rows = np.flatnonzero(self._profile == p)
            if self._k[p] and rows.size:
                h_coeff[rows, :, : self._k[p]] = d_speed[rows, :, : z.size] @ speed_jac
        ok = up >= 0
        err[~ok], h_sonar[~ok], h_contact[~ok], h_coeff[~ok] = 0.0, 0.0, 0.0, 0.0
        for i in np.flatnonzero(up == -2):
            # The term's own path: a point below the profile, or what fls_single raises.
            p = self._profile[i]
            e, hs, hc, ha, good = self.terms[i].evaluation(sonar[i], contact[i], coeffs[p])
            err[i], h_sonar[i], h_contact[i], ok[i] = e, hs, hc, good
            h_coeff[i, :, : self._k[p]] = ha
        stats = self.terms[0].evaluation.stats if n else None
        if stats is not None:  # the fallback rows counted themselves
            compiled = up != -2
            stats.evaluations += int(np.count_nonzero(compiled))
            stats.inactive += int(np.count_nonzero(~ok & compiled))
        self._point, self._result = point, (err, h_sonar, h_contact, h_coeff, ok)
        self._inputs = (sonar, contact, coeffs)
        return self._result

    def _whitened(self, values):
        err, h_sonar, h_contact, h_coeff, ok = self.evaluate(values)
        white = np.einsum("nij,nj->ni", self._root, err)
        dist = np.sqrt(np.einsum("ni,ni->n", white, white))
        return white, dist, (err, h_sonar, h_contact, h_coeff, ok)

    def error(self, values: gtsam.Values) -> float:
        """The sum of the terms' GTSAM errors at ``values`` (Huber loss where robust)."""
        _, dist, _ = self._whitened(values)
        k = self._huber
        loss = np.where(dist <= k, 0.5 * dist**2, k * (dist - 0.5 * k))
        return float(loss.sum())

    def linearize(self, values: gtsam.Values) -> gtsam.GaussianFactorGraph:
        """The terms' linearized factors at ``values``: whitened, Huber-reweighted Jacobians."""
        white, dist, (_, h_sonar, h_contact, h_coeff, ok) = self._whitened(values)
        with np.errstate(divide="ignore"):
            w = np.sqrt(np.where(dist <= self._huber, 1.0, self._huber / dist))
        root = self._root * w[:, None, None]
        a_sonar = root @ h_sonar
        a_contact = root @ h_contact
        a_coeff = root @ h_coeff
        b = -white * w[:, None]
        graph = gtsam.GaussianFactorGraph()
        unit = self._unit
        for i in np.flatnonzero(ok):
            keys = self.terms[i].keys
            if len(keys) == 3:
                k = self._k[self._profile[i]]
                factor = gtsam.JacobianFactor(
                    keys[0], a_sonar[i], keys[1], a_contact[i], keys[2], a_coeff[i, :, :k],
                    b[i], unit,
                )  # fmt: skip
            else:
                factor = gtsam.JacobianFactor(
                    keys[0], a_sonar[i], keys[1], a_contact[i], b[i], unit
                )
            graph.push_back(factor)
        return graph

    def store(self, values: gtsam.Values) -> None:
        """Leave each term's evaluation holding its result at ``values`` (as its factor would)."""
        err, h_sonar, h_contact, h_coeff, ok = self.evaluate(values)
        sonar, contact, coeffs = self._inputs  # the very vectors of values, gathered
        up, turns, theta = self._branches
        for i, t in enumerate(self.terms):
            p = self._profile[i]
            k = self._k[p]
            result = (err[i].copy(), h_sonar[i].copy(), h_contact[i].copy(),
                      h_coeff[i, :, :k].copy(), bool(ok[i]))  # fmt: skip
            # Its eigenray for the term's next evaluation to continue (a row on the
            # term's own path set its own).
            track = None
            if up[i] >= 0:
                track = (int(up[i]), int(turns[i]), float(theta[i]))
            elif up[i] == -1:
                track = NO_TRACK
            t.evaluation.prime(sonar[i], contact[i], coeffs[p], result, track)


def velocimeter_factor(
    k: int, speed_mps: float, sigma_mps: float, model: SspModel, *, epoch: int = 0
) -> gtsam.CustomFactor:
    """The sound velocimeter at the array: c(depth of X(k); A(epoch)) = measured."""
    if model.n_coefficients == 0:
        raise ValueError(
            "velocimeter_factor needs an EOF model (a fixed profile has nothing to estimate)"
        )
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_mps))
    keys = [X(k), A(epoch)]
    last = LastPoint()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        sonar = values.atVector(keys[0])
        coeff = values.atVector(keys[1])
        err, h_x, h_a = last.get(
            sonar[2:].tobytes() + coeff.tobytes(),
            lambda: velocimeter_error(speed_mps, model, sonar, coeff),
        )
        if H is not None:
            H[0] = h_x
            H[1] = h_a
        return err

    return gtsam.CustomFactor(noise, keys, error)
