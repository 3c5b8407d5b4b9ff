"""The Interacting Multiple Model filter over ABE EKFs (seed §5.1).

Several ABE EKFs (:mod:`graphslam.baselines.ekf`) run side by side, each
with its own platform motion: straight (constant velocity) and
constant-rate turns, left and right by default (more models, other rates:
``turn_rates_deg_s``). Between pings the models switch by a Markov chain
whose transition matrix is ROW-stochastic,

    T[i, j] = P(model j at ping k+1 | model i at ping k),  Σ_j T[i, j] = 1,

(filterpy's ``IMMEstimator`` documents the opposite; the convention is
checked in ``__post_init__`` and tested). One IMM cycle per ping (Blom and
Bar-Shalom 1988; Bar-Shalom, Li and Kirubarajan 2001, §11.6.6): mixing
(predicted model probabilities c̄_j = Σ_i T[i, j] μ_i, mixing weights
μ_{i|j} = T[i, j] μ_i / c̄_j, mixed means and covariances with spread
terms), each model's INS, depth, velocimeter, fix and sonar updates, model
probabilities μ_j ∝ c̄_j Λ_j from the product of the update likelihoods
(log-space), and the combined estimate. All models share one state layout:
contacts enter (and detections are associated) in every model at once,
decided on the most probable one. The model probabilities per ping are in
``info["mode_probability"]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.special import logsumexp

from graphslam.backend.estimate import Estimate
from graphslam.backend.screening import screen
from graphslam.baselines.common import check_log
from graphslam.baselines.ekf import AbeModel, EkfConfig, FilterState, _Recorder
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import ping_stream
from graphslam.validation import check_config


@dataclass(frozen=True, kw_only=True)
class ImmConfig:
    """Options of the IMM (defaults in brackets).

    Parameters
    ----------
    ekf : EkfConfig
        The model filters' options (noise, SSP model, association) [the EKF
        defaults with ``accel_noise_mps2`` 0.01: the turn models carry the
        manoeuvres, so each model can be tight].
    turn_rates_deg_s : tuple of float
        Heading rate of each model (deg/s, positive = right turn, 0 =
        straight) [(0, -1.5, 1.5): straight, left, right at the seed 5.1
        preset's rate].
    transition : tuple of tuples, or None
        Row-stochastic model transition matrix per ping, ``T[i][j]`` = P(next j |
        now i) [None: ``stay_probability`` on the diagonal, the rest spread
        evenly].
    stay_probability : float
        Diagonal of the default transition matrix [0.95].
    initial_probability : tuple of float or None
        Model probabilities at the first ping [None: uniform].
    """

    ekf: EkfConfig = field(default_factory=lambda: EkfConfig(accel_noise_mps2=0.01))
    turn_rates_deg_s: tuple = (0.0, -1.5, 1.5)
    transition: tuple | None = None
    stay_probability: float = 0.95
    initial_probability: tuple | None = None

    def __post_init__(self) -> None:
        check_config(self, probability=("stay_probability",))
        rates = tuple(float(r) for r in self.turn_rates_deg_s)
        if len(rates) < 1 or not all(math.isfinite(r) for r in rates):
            raise ValueError(
                f"ImmConfig.turn_rates_deg_s = {self.turn_rates_deg_s!r}: finite rates"
            )
        object.__setattr__(self, "turn_rates_deg_s", rates)
        m = len(rates)
        T = self.transition_matrix()
        if T.shape != (m, m):
            raise ValueError(f"ImmConfig.transition has shape {T.shape}, expected ({m}, {m})")
        if np.any(~np.isfinite(T)) or np.any(T < 0):
            raise ValueError("ImmConfig.transition must be finite and non-negative")
        rows = T.sum(axis=1)
        if not np.allclose(rows, 1.0, rtol=0, atol=1e-9):
            raise ValueError(
                f"ImmConfig.transition rows sum to {rows.tolist()}: it must be row-stochastic "
                "(T[i][j] = P(next j | now i))"
            )
        if self.initial_probability is not None:
            p = np.asarray(self.initial_probability, dtype=float)
            if p.shape != (m,) or np.any(p < 0) or not math.isclose(p.sum(), 1.0, abs_tol=1e-9):
                raise ValueError(
                    f"ImmConfig.initial_probability = {self.initial_probability!r}: "
                    f"{m} non-negative numbers summing to 1"
                )

    def transition_matrix(self) -> np.ndarray:
        m = len(self.turn_rates_deg_s)
        if self.transition is not None:
            return np.array(self.transition, dtype=float)
        if m == 1:
            return np.ones((1, 1))
        T = np.full((m, m), (1.0 - self.stay_probability) / (m - 1))
        np.fill_diagonal(T, self.stay_probability)
        return T

    def model_names(self) -> list[str]:
        names = []
        for r in self.turn_rates_deg_s:
            names.append(
                "straight" if r == 0 else f"{'right' if r > 0 else 'left'} {abs(r):g} deg/s"
            )
        return names


def mixing_probabilities(transition, mu) -> tuple[np.ndarray, np.ndarray]:
    """Predicted model probabilities and mixing weights of one IMM cycle.

    Parameters
    ----------
    transition : ndarray, shape (M, M)
        Row-stochastic, T[i, j] = P(next j | now i).
    mu : ndarray, shape (M,)
        Model probabilities now.

    Returns
    -------
    c_bar : ndarray, shape (M,)
        c̄_j = Σ_i T[i, j] μ_i, the probability of model j at the next ping.
    mix : ndarray, shape (M, M)
        mix[i, j] = μ_{i|j} = T[i, j] μ_i / c̄_j (each column sums to 1).

    Examples
    --------
    >>> c, w = mixing_probabilities(np.array([[0.9, 0.1], [0.2, 0.8]]), np.array([1.0, 0.0]))
    >>> c.tolist(), w[:, 1].tolist()
    ([0.9, 0.1], [1.0, 0.0])
    """
    T = np.asarray(transition, dtype=float)
    mu = np.asarray(mu, dtype=float)
    joint = T * mu[:, None]
    c_bar = joint.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mix = np.where(c_bar > 0, joint / c_bar, 1.0 / T.shape[0])
    return c_bar, mix


def _mix(states: list[FilterState], weights: np.ndarray) -> FilterState:
    """Gaussian mixture moment match: Σ w_i x_i and Σ w_i (P_i + d_i d_iᵀ)."""
    x = sum(w * s.x for w, s in zip(weights, states, strict=True))
    P = np.zeros_like(states[0].P)
    for w, s in zip(weights, states, strict=True):
        d = s.x - x
        P += w * (s.P + np.outer(d, d))
    return FilterState(x, 0.5 * (P + P.T), states[0].n_eof, list(states[0].contact_ids))


class Imm:
    """The IMM as an :class:`~graphslam.baselines.contract.Estimator`.

    Consistency: its model filters are ABE EKFs, with their linearization
    (:class:`~graphslam.baselines.ekf.AbeEkf`). Over 20 seeds of
    sab-transit-segment the position ANEES is 0.673 against [0.675, 1.388]
    (just below, as the EKF's 0.674: the start fix's error, the same 20
    draws for every method, dominates; dead reckoning 0.758) and the
    contact ANEES 1.88 against [0.82, 1.20], for the EKF's reason.
    """

    name = "imm"

    def __init__(self, config: ImmConfig | None = None):
        self.config = config or ImmConfig()

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        """Run the IMM over the log (without its truth); combined products at every ping.

        ``info["mode_probability"]`` (K, M) holds μ after each ping,
        ``info["models"]`` their names; the other ``info`` entries as the EKF's.
        """
        log, report = screen(log.without_truth())
        check_log(log, "imm")
        cfg = self.config
        abe = AbeModel(log, cfg.ekf, report)
        T = cfg.transition_matrix()
        rates = np.radians(cfg.turn_rates_deg_s)
        m = rates.size
        mu = (
            np.full(m, 1.0 / m)
            if cfg.initial_probability is None
            else np.asarray(cfg.initial_probability, dtype=float)
        )
        K = len(log.pings)
        out = _Recorder(K)
        mode_prob = np.zeros((K, m))
        t_start = time.perf_counter()
        states: list[FilterState] | None = None
        t_prev = 0.0
        for ping in ping_stream(log, fix_window_s=cfg.ekf.fixes.window_s):
            t0 = time.perf_counter()
            ll = np.zeros(m)
            if states is None:
                first = abe.initial_state(ping)
                states = [first.copy() for _ in range(m)]
                c_bar = mu.copy()
            else:
                c_bar, mix = mixing_probabilities(T, mu)
                states = [_mix(states, mix[:, j]) for j in range(m)]
                for j in range(m):
                    ll[j] += abe.propagate(states[j], ping, t_prev, float(rates[j]))
            t_prev = ping.time_s
            for j in range(m):
                ll[j] += abe.ping_updates(states[j], ping, record=j == 0)
            if cfg.ekf.use_sonar:
                order = [int(i) for i in np.argsort(-c_bar, kind="stable")]
                lls = abe.sonar_updates([states[i] for i in order], ping)
                for pos, i in enumerate(order):
                    ll[i] += lls[pos]
            log_mu = np.log(np.maximum(c_bar, 1e-300)) + ll
            mu = np.exp(log_mu - logsumexp(log_mu))
            mode_prob[ping.index] = mu
            out.record(ping.index, _mix(states, mu), time.perf_counter() - t0)
            if progress is not None:
                progress(1)
        combined = _mix(states, mu)
        return out.estimate(
            self.name,
            log,
            abe,
            combined,
            time.perf_counter() - t_start,
            cfg.ekf,
            extra={
                "mode_probability": mode_prob,
                "models": cfg.model_names(),
                "turn_rates_deg_s": list(cfg.turn_rates_deg_s),
                "transition": T,
            },
        )
