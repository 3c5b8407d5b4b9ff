"""The offline smoother: Levenberg-Marquardt over the whole log.

:func:`smooth_batch` builds every ping's factors, evaluates the acoustic
factors together (:class:`~graphslam.factors.acoustic.AcousticBlock`), and
runs :func:`levenberg_marquardt` on GTSAM's sparse linear solvers; the
marginals come from one iSAM2 update of the solved graph.
"""

from __future__ import annotations

import logging
import time

import gtsam
import numpy as np

from graphslam.backend.builder import GraphBuilder
from graphslam.backend.config import SmootherConfig
from graphslam.backend.estimate import Estimate
from graphslam.backend.online import isam_params
from graphslam.backend.products import estimate_products, marginal_function
from graphslam.factors.acoustic import (
    AcousticBlock,
    AcousticTerm,
)
from graphslam.missionlog import MissionLog

log_ = logging.getLogger(__name__)


def smooth_batch(log: MissionLog, config: SmootherConfig | None = None) -> Estimate:
    """The whole mission at once: Levenberg-Marquardt on GTSAM's sparse linear solver.

    GTSAM's ``LevenbergMarquardtOptimizer`` copies the whole Values for every
    Python factor at every iteration (DESIGN.md), and iSAM2's dogleg
    re-evaluates the whole graph at every pass; here the same algorithm
    runs with the Values held by Python (no copies): per iteration one
    linearization, a damped sparse solve (COLAMD ordering computed once)
    and one error evaluation per trial step (:func:`levenberg_marquardt`).
    The acoustic factors, nearly all of the problem, are evaluated together
    by an :class:`~graphslam.factors.acoustic.AcousticBlock` (compiled code over all
    CPUs, each eigenray continued from the previous iterate's) instead of
    one Python callback per factor; the other factors are GTSAM's. At most
    ``config.batch.iterations`` linearizations. Initial values come from a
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
    result, summary = levenberg_marquardt(
        rest,
        values,
        block=block,
        ordering=batch_ordering(rest, terms),
        max_iterations=config.batch.iterations,
    )
    block.store(result)  # the fault report reads the final evaluations
    isam = None
    if config.marginals:
        isam = gtsam.ISAM2(isam_params(config, builder.eof_modes()))
        lin_point = isam.getLinearizationPoint()  # held on purpose: no Values copies
        isam.update(with_acoustic(rest, terms), result)
    run_time = time.perf_counter() - t_start
    latency = np.full(len(log.pings), np.nan)
    est = estimate_products(
        builder, result, marginal_function(isam, config.marginals), "batch", latency, run_time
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
        _add_symbolic(symbolic, list(graph.at(i).keys()))
    for term in terms:
        _add_symbolic(symbolic, list(term.keys))
    return gtsam.Ordering.ColamdSymbolicFactorGraph(symbolic)


def _add_symbolic(symbolic: gtsam.SymbolicFactorGraph, keys: list) -> None:
    """A factor's keys as symbolic factors: one, or (GTSAM's Python SymbolicFactor takes
    at most six keys; a seabed factor on the field's nodes has dozens) chunks of five
    that share its first key."""
    if len(keys) <= 6:
        symbolic.push_back(gtsam.SymbolicFactor(*keys))
        return
    for start in range(1, len(keys), 5):
        symbolic.push_back(gtsam.SymbolicFactor(keys[0], *keys[start : start + 5]))


def levenberg_marquardt(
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
        raise ValueError("levenberg_marquardt: an acoustic block needs the whole graph's ordering")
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
