"""Benchmark: one seabed factor's evaluation (error and linearization) on real fans.

The seabed factors are those :class:`graphslam.backend.builder.GraphBuilder`
makes for the first pings of a preset (default ``seed-5.2-revisit``, seed 1:
its simulation takes about a minute), captured as the builder makes them.
Each is timed two ways in the same process: the evaluation the solvers use
(:func:`graphslam.factors.seabed.seabed_error`: the inversion from the node
arrays, each return's Gauss–Newton in one compiled call) and the
step-by-step one it replaced
(:func:`graphslam.factors._seabed_reference.seabed_error_reference`, the
baseline), both

- ``error``: ``seabed_error`` with the factor's fixed scale, repeated at the
  same point (what one error evaluation costs; the factor itself keeps its
  last evaluation, so this calls the function under it), and
- ``linearize``: the GTSAM factor's ``linearize`` at slightly moved points
  (sonar ±0.5 m, plane depth ±0.2 m and slopes ±1e-4, EOF coefficients ±0.02:
  a new point each time, so every call evaluates).

It prints µs per evaluation and the ratio baseline / new, and the largest
difference between the two paths' residuals and Jacobians (relative to each
array's largest entry; 0 when bit for bit). The machine may be shared:
the ratio is measured in one process, the two paths alternated.

Run: ``.venv/bin/python benchmarks/bench_seabed.py [--pings 60] [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np

import graphslam.factors.seabed as seabed
from graphslam.acoustics._fastray import warm_up
from graphslam.backend import builder as builder_module
from graphslam.backend.graph import SmootherConfig
from graphslam.factors._seabed_reference import seabed_error_reference
from graphslam.factors.keys import A, S, X
from graphslam.scenarios.config import load_scenario


def capture_factors(preset: str, seed: int, n_pings: int) -> list[dict]:
    """The arguments of every seabed factor the builder makes over the first ``n_pings``
    pings, with the values (sonar, plane, coefficients) it starts them at."""
    log = load_scenario(preset).simulate(seed=seed)
    made = []
    make = builder_module.seabed_factor

    def capture(k, patch, returns, model, sigmas, **kw):
        made.append(dict(k=k, patch=patch, returns=returns, model=model, sigmas=sigmas, kw=kw))
        return make(k, patch, returns, model, sigmas, **kw)

    builder_module.seabed_factor = capture
    try:
        b = builder_module.GraphBuilder(log.without_truth(), SmootherConfig(),
                                        acoustic_factors=False)  # fmt: skip
        values = gtsam.Values()
        for k in range(min(n_pings, len(b.log.pings))):
            _, v = b.ping(k, values.atVector)
            values.insert(v)
    finally:
        builder_module.seabed_factor = make
    for f in made:
        f["sonar"] = values.atVector(X(f["k"]))
        f["plane"] = values.atVector(S(f["patch"]))
        epoch = f["kw"].get("epoch", 0)
        f["coeff"] = values.atVector(A(epoch)) if f["model"].n_coefficients else None
        sig = np.asarray(f["sigmas"], float)
        scale = np.asarray(f["kw"]["scale_m"], float)
        keep = np.isfinite(sig) & (sig > 0) & np.isfinite(scale) & (scale > 0)
        f["sub"], f["scale"] = f["returns"].subset(keep), scale[keep]
    return made


def _moved_values(f, rng):
    values = gtsam.Values()
    values.insert(X(f["k"]), f["sonar"] + rng.uniform(-0.5, 0.5, 3))
    values.insert(S(f["patch"]), f["plane"] + rng.uniform(-1, 1, 3) * [0.2, 1e-4, 1e-4])
    if f["coeff"] is not None:
        values.insert(A(f["kw"].get("epoch", 0)), f["coeff"] + rng.uniform(-0.02, 0.02,
                                                                            f["coeff"].size))
    return values


def time_error(factors, evaluate, repeat: int) -> float:
    """µs per ``evaluate`` call at each factor's own point."""
    t = time.perf_counter()
    for _ in range(repeat):
        for f in factors:
            evaluate(f["sub"], f["model"], f["sonar"], f["plane"], f["coeff"], scale_m=f["scale"])
    return (time.perf_counter() - t) / (repeat * len(factors)) * 1e6


def time_linearize(factors, evaluate, repeat: int, seed: int) -> float:
    """µs per GTSAM ``linearize`` of fresh factors at moved points, through ``evaluate``."""
    saved = seabed.seabed_error
    seabed.seabed_error = evaluate  # the factor's closure calls the module's function
    try:
        made = [
            builder_module.seabed_factor(f["k"], f["patch"], f["returns"], f["model"],
                                         f["sigmas"], **f["kw"])  # fmt: skip
            for f in factors
        ]
        rng = np.random.default_rng(seed)
        points = [[_moved_values(f, rng) for _ in range(repeat)] for f in factors]
        t = time.perf_counter()
        for i in range(repeat):
            for factor, pts in zip(made, points, strict=True):
                factor.linearize(pts[i])
        return (time.perf_counter() - t) / (repeat * len(factors)) * 1e6
    finally:
        seabed.seabed_error = saved


def largest_difference(factors, seed: int) -> float:
    """Largest |new - baseline| / max |baseline| over residuals and Jacobians, own and moved
    points."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for f in factors:
        for j in range(3):
            son, pl, co = f["sonar"], f["plane"], f["coeff"]
            if j:
                son = son + rng.uniform(-0.5, 0.5, 3)
                pl = pl + rng.uniform(-1, 1, 3) * [0.2, 1e-4, 1e-4]
                co = None if co is None else co + rng.uniform(-0.02, 0.02, co.size)
            new = seabed.seabed_error(f["sub"], f["model"], son, pl, co, scale_m=f["scale"])
            old = seabed_error_reference(f["sub"], f["model"], son, pl, co, scale_m=f["scale"])
            if not np.array_equal(new[4], old[4]):
                return float("inf")
            for a, b in zip(new[:4], old[:4], strict=True):
                if b.size:
                    worst = max(worst, float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)),
                                                                          1e-300)))
    return worst


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="seed-5.2-revisit")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--pings", type=int, default=60)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=3, help="alternations of the two paths")
    args = parser.parse_args(argv)
    warm_up()
    t = time.perf_counter()
    factors = capture_factors(args.preset, args.seed, args.pings)
    rows = int(np.mean([len(f["sub"]) for f in factors]))
    print(f"{len(factors)} seabed factors over the first {args.pings} pings of {args.preset} "
          f"(seed {args.seed}), {rows} returns each on average; setup "
          f"{time.perf_counter() - t:.0f} s")  # fmt: skip
    paths = {"baseline": seabed_error_reference, "new": seabed.seabed_error}
    for fn in paths.values():  # one pass each first (caches, branch predictors)
        time_error(factors, fn, 1)
    best = {(p, what): np.inf for p in paths for what in ("error", "linearize")}
    for r in range(args.rounds):
        for name, fn in paths.items():
            best[name, "error"] = min(best[name, "error"], time_error(factors, fn, args.repeat))
            best[name, "linearize"] = min(
                best[name, "linearize"], time_linearize(factors, fn, args.repeat, args.seed + r)
            )
    for what in ("error", "linearize"):
        old, new = best["baseline", what], best["new", what]
        print(f"{what:>9}: baseline {old:8.0f} us   new {new:8.0f} us   ratio {old / new:5.2f}x"
              f"   (best of {args.rounds} rounds)")  # fmt: skip
    print(f"largest residual/Jacobian difference (relative): {largest_difference(factors, 7):.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
