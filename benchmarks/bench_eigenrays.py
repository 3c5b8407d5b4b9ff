"""Benchmark: eigenrays with derivatives to 1,000 bottom points in one call.

Target (issue: acoustics core): <= 20 ms on one core for 1,000 bottom points
0.3-3 km from the sonar through a 50-node profile, derivatives included.
Two solvers are timed in the same process on the same points: the
vectorized numpy solver (:func:`graphslam.acoustics.eigenrays_many`, the
reference) and its compiled twin (:func:`graphslam.acoustics._fastray.eigenrays_table`,
numba; one launch-grid table shared by all targets), with a check that
they return the same eigenrays. The independent numerical ray tracer of the
tests (scipy DOP853 integration of the ray equations,
``tests/reference_raytrace.py``) runs on a few of the same points; its cost
per point is scaled to the 1,000 and the ratio printed.

Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_eigenrays.py [--reference-points N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from graphslam.acoustics import eigenrays_many
from graphslam.acoustics._fastray import eigenrays_table, warm_up
from graphslam.scenarios.regions import region

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import reference_raytrace  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1000)
    parser.add_argument("--reference-points", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args(argv)

    ssp = region("R3-shelf-break").profile(bottom_m=250.0, dz_m=250.0 / 49)
    rng = np.random.default_rng(2026)
    range_m = rng.uniform(300.0, 3000.0, args.points)
    depth_m = rng.uniform(150.0, 245.0, args.points)
    source_m = 60.0
    kwargs = dict(source_depth_m=source_m, target_depth_m=depth_m, range_m=range_m,
                  derivatives=True, bottom_depth_m=250.0)

    compile_s = warm_up()

    def best_of(solver):
        solver(ssp, **kwargs)  # warm-up
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            table = solver(ssp, **kwargs)
            times.append(time.perf_counter() - t0)
        return table, min(times), float(np.median(times))

    ref_table, ref_best, ref_median = best_of(eigenrays_many)
    table, best, median = best_of(eigenrays_table)
    counts = np.bincount(table.count_per_target(args.points))
    same = np.array_equal(
        table.count_per_target(args.points), ref_table.count_per_target(args.points)
    )
    dt = np.max(np.abs(table.travel_time_s - ref_table.travel_time_s)) if same else np.nan

    t0 = time.perf_counter()
    n_ref = 0
    for i in range(args.reference_points):
        n_ref += len(reference_raytrace.eigenrays_ode(
            ssp.depth_m, ssp.speed_mps, source_m, depth_m[i], range_m[i]))
    ref_per_point = (time.perf_counter() - t0) / max(args.reference_points, 1)
    closed_per_point = best / args.points

    print(f"profile: R3 shelf-break archetype, {ssp.n_nodes} nodes, source {source_m} m")
    print(f"targets: {args.points} bottom points, 0.3-3 km, 150-245 m deep")
    print(f"eigenrays found: {len(table)} (targets with 0/1/2/... rays: {counts.tolist()})")
    print(f"numba kernels ready in {compile_s:.1f} s (compiled or loaded from cache)")
    print(f"numpy solver (reference): best {ref_best * 1e3:.1f} ms, median "
          f"{ref_median * 1e3:.1f} ms per call")
    print(f"compiled solver: best {best * 1e3:.1f} ms, median {median * 1e3:.1f} ms per call "
          f"({closed_per_point * 1e6:.1f} us per point); target 20 ms; "
          f"speed-up over numpy {ref_best / best:.1f}x")
    print(f"same eigenrays per target: {same}; max |time difference| {dt:.1e} s")
    print(f"reference ODE scan: {ref_per_point:.2f} s per point "
          f"({args.reference_points} points, {n_ref} eigenrays, no derivatives)")
    print(f"speed-up of the compiled solver over the ODE reference: "
          f"{ref_per_point / closed_per_point:,.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
