"""Benchmark: online iSAM2 latency per ping and batch smoothing time, with same-process baselines.

Targets (issue: the factor-graph backend): iSAM2 per-ping latency p99
<= 100 ms at 12 contacts per ping over a 2-hour mission (4,800 pings at
1.5 s; flat with the fixed-lag option), and batch smoothing of 10,000 pings
with 12 contacts each in <= 60 s, as a ratio to GTSAM's
Levenberg-Marquardt on the same graph. The world is horizontally uniform
(the DESIGN.md summer profile over a flat 200 m seabed) with contacts along
the track so that about 12 are in the sonar's sector on every ping.

Every figure comes with a baseline measured in the same process:

1. one acoustic-factor evaluation, compiled eigenray path against the numpy
   reference (``predict_fls(..., solver="numpy")``);
2. online iSAM2 on the first ``--baseline-pings`` pings with either path;
3. online iSAM2 and fixed-lag over ``--pings`` pings: latency p50 / p99,
   medians per tenth of the mission (how it grows), and a linear
   extrapolation of the per-ping median to ``--mission-pings``;
4. batch smoothing (``smooth_batch``) of ``--batch-sizes`` pings, and
   ``gtsam.LevenbergMarquardtOptimizer`` on the same graph and initial
   values up to ``--lm-max-pings`` (its Values copies make it far slower).

Run: ``.venv/bin/python benchmarks/bench_smoother.py [--pings N] [--batch-sizes 1000,10000]``
(``--help`` lists the sizes). Full size (``--pings 4800``) takes hours for
plain iSAM2 on a 2-core machine: pass what you can afford and read the
extrapolation.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from contextlib import contextmanager
from unittest import mock

import gtsam
import numpy as np

import graphslam.acoustics.model
import graphslam.factors.acoustic
from graphslam.acoustics import SoundSpeedProfile
from graphslam.acoustics._fastray import warm_up
from graphslam.acoustics.measurement import predict_fls
from graphslam.backend.graph import (
    GraphBuilder,
    SmootherConfig,
    batch_ordering,
    build_batch,
    levenberg_marquardt,
    smooth_batch,
    smooth_online,
    with_acoustic,
)
from graphslam.factors.acoustic import AcousticBlock
from graphslam.scenarios import sensors, trajectory
from graphslam.scenarios.simulate import simulate_mission
from graphslam.scenarios.world import UniformWorld

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
PING_S = 1.5
CONTACT_SPACING_M = 63.0  # ~12 contacts in a 90° x 1 km sector along a ±300 m strip


def mission(n_pings: int, seed: int = 0):
    """A straight run at 2.5 m/s over a row of contacts, ~12 detections per ping."""
    duration = n_pings * PING_S
    speed = 2.5
    length = speed * duration + 1000.0
    rng = np.random.default_rng(seed)
    n = int(length / CONTACT_SPACING_M) + 1
    contacts = np.column_stack([np.linspace(150.0, length, n), rng.uniform(-300, 300, n)])
    world = UniformWorld(profile=SUMMER, seabed_m=200.0, contact_positions=contacts)
    track = trajectory.straight(duration_s=duration, heading_rad=np.pi / 2, depth_m=60.0)
    fls = sensors.FlsModel(
        max_range_m=1000.0, false_alarm_rate_per_ping=0.0, fan_n_bearings=1, fan_n_ranges=1
    )
    return simulate_mission(world, track, fls=fls, rng=np.random.default_rng(seed + 1))


def _numpy_single(ssp, sonar, heading_rad, contact, elevation_hint_rad, two_way_time_hint_s,
                  hint_sigmas, bottom_depth_m=None, *, depth_m=None, speed_mps=None,
                  branch=(-1, -1), track=None):  # fmt: skip
    """``fls_single`` on the numpy reference solver (same return tuple; ``track`` ignored:
    the reference searches every time, on ``branch`` when one is given)."""
    want = None if branch[0] < 0 else [f"{'up' if branch[0] else 'down'}-{branch[1]}"]
    pred = predict_fls(
        ssp,
        sonar_east_m=sonar[0],
        sonar_north_m=sonar[1],
        sonar_depth_m=sonar[2],
        heading_rad=heading_rad,
        contact_east_m=[contact[0]],
        contact_north_m=[contact[1]],
        contact_depth_m=[contact[2]],
        elevation_hint_rad=[elevation_hint_rad],
        two_way_time_hint_s=[two_way_time_hint_s],
        hint_sigmas=hint_sigmas,
        bottom_depth_m=bottom_depth_m,
        branch=want,
        solver="numpy",
    )
    label = str(pred.branch[0])
    up = -1 if not label else int(label.startswith("up"))
    meas = np.array([pred.two_way_time_s[0], pred.elevation_rad[0], pred.bearing_rad[0]])
    turns = int(label.split("-")[1]) if label else -1
    return (int(pred.n_eigenrays[0]), up, turns, meas, pred.d_sonar[0], pred.d_contact[0],
            pred.d_speed[0])  # fmt: skip


@contextmanager
def numpy_eigenrays():
    """The acoustic factor on the numpy reference solver (the pre-compiled baseline)."""
    with mock.patch.object(graphslam.acoustics.model, "fls_single", _numpy_single):
        yield


def _latency_line(name, est, mission_pings):
    lat = est.latency_s * 1e3
    q = np.nanpercentile(lat, [50, 99])
    tenths = [float(np.nanmedian(part)) for part in np.array_split(lat, 10)]
    k = np.arange(lat.size)
    ok = np.isfinite(lat)
    slope, icpt = np.polyfit(k[ok], lat[ok], 1)
    at_end = icpt + slope * (mission_pings - 1)
    print(
        f"{name}: {lat.size} pings, latency p50 {q[0]:.0f} ms, p99 {q[1]:.0f} ms "
        f"(target p99 <= 100 ms); medians per tenth "
        f"{', '.join(f'{t:.0f}' for t in tenths)} ms; linear fit {slope:+.2f} ms per ping "
        f"-> {at_end:.0f} ms at ping {mission_pings}"
    )
    return q


def bench_factor(log, config, repeat=5):
    """Time acoustic_error on the mission's first detections, both solvers."""
    builder = GraphBuilder(log.without_truth(), config)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in range(min(4, len(log.pings))):
        g, v = builder.ping(k, values.atVector)
        graph.push_back(g)
        values.insert(v)
    calls = []
    tracked = graphslam.factors.acoustic.acoustic_error_tracked
    orig = graphslam.acoustics.model.acoustic_error  # the full search, every call

    def record(*args):
        calls.append(args[:5])
        return tracked(*args)

    with mock.patch.object(graphslam.factors.acoustic, "acoustic_error_tracked", record):
        graph.error(values)
    calls = calls[:40]

    def per_call():
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            for args in calls:
                orig(*args)
            best = min(best, (time.perf_counter() - t0) / len(calls))
        return best

    fast = per_call()
    with numpy_eigenrays():
        ref = per_call()
    print(
        f"acoustic factor evaluation ({len(calls)} calls, best of {repeat}): compiled "
        f"{fast * 1e6:.0f} us, numpy reference {ref * 1e6:.0f} us; speed-up {ref / fast:.0f}x"
    )


def bench_online(log, config, args):
    n_base = min(args.baseline_pings, len(log.pings))
    short = mission(n_base)
    with numpy_eigenrays():
        ref = smooth_online(short, config)
    fast = smooth_online(short, config)
    q_ref = np.nanpercentile(ref.latency_s * 1e3, [50, 99])
    q_fast = np.nanpercentile(fast.latency_s * 1e3, [50, 99])
    print(
        f"isam2 baseline, first {len(short.pings)} pings: numpy eigenrays p50 {q_ref[0]:.0f} ms, "
        f"p99 {q_ref[1]:.0f} ms; compiled p50 {q_fast[0]:.0f} ms, p99 {q_fast[1]:.0f} ms; "
        f"ratio compiled/numpy p50 {q_fast[0] / q_ref[0]:.3f}, p99 {q_fast[1] / q_ref[1]:.3f}"
    )
    runs = [(f"fixed-lag {args.lag:g} s", dataclasses.replace(config, fixed_lag_s=args.lag))]
    if not args.no_isam2_long:
        runs.insert(0, ("isam2", config))
    for name, cfg in runs:
        t0 = time.perf_counter()
        est = smooth_online(log, cfg)
        _latency_line(name, est, args.mission_pings)
        print(f"  ({name}: {time.perf_counter() - t0:.0f} s wall for the whole run)")


def bench_batch(config, sizes, lm_max):
    for n in sizes:
        t0 = time.perf_counter()
        log = mission(n)
        t_sim = time.perf_counter() - t0
        per_ping = len(log.detections) / len(log.pings)
        t0 = time.perf_counter()
        est = smooth_batch(log, config)
        t_batch = time.perf_counter() - t0
        print(
            f"batch {len(log.pings)} pings ({per_ping:.1f} detections per ping; simulated in "
            f"{t_sim:.0f} s): smooth_batch {t_batch:.1f} s end to end (graph build + LM, "
            f"{est.info['batch_iterations']} linearizations, error "
            f"{est.info['batch_initial_error']:.4g} -> {est.info['batch_error']:.4g}); "
            f"target 10,000 pings in 60 s"
        )
        if n > lm_max:
            print(f"  gtsam LM skipped at {n} pings (--lm-max-pings {lm_max})")
            continue
        builder = GraphBuilder(log.without_truth(), config, acoustic_factors=False)
        t0 = time.perf_counter()
        rest, values, terms = build_batch(builder)
        t_build = time.perf_counter() - t0
        graph = with_acoustic(rest, terms)
        t0 = time.perf_counter()
        ours, summary = levenberg_marquardt(
            rest,
            values,
            block=AcousticBlock(terms),
            ordering=batch_ordering(rest, terms),
            max_iterations=config.batch_iterations,
        )
        t_ours = time.perf_counter() - t0
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(config.batch_iterations)
        t0 = time.perf_counter()
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        lm = optimizer.optimize()
        t_lm = time.perf_counter() - t0
        print(
            f"  same graph ({graph.size()} factors, built in {t_build:.1f} s): our LM "
            f"{t_ours:.1f} s ({summary['batch_iterations']} iterations, error "
            f"{summary['batch_error']:.6g}); gtsam.LevenbergMarquardtOptimizer {t_lm:.1f} s "
            f"({optimizer.iterations()} iterations, error {graph.error(lm):.6g}); "
            f"ratio ours/gtsam {t_ours / t_lm:.3f}"
        )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pings", type=int, default=200, help="online mission length")
    parser.add_argument("--mission-pings", type=int, default=4800,
                        help="2-hour mission length the latency is extrapolated to")
    parser.add_argument("--baseline-pings", type=int, default=15,
                        help="online pings run with the numpy reference too")
    parser.add_argument("--lag", type=float, default=30.0, help="fixed-lag window (s)")
    parser.add_argument("--no-isam2-long", action="store_true",
                        help="run only fixed-lag over --pings (plain iSAM2 grows with N)")
    parser.add_argument("--batch-sizes", default="1000",
                        help="comma-separated batch sizes in pings (e.g. 1000,10000)")
    parser.add_argument("--lm-max-pings", type=int, default=1000,
                        help="largest batch size also run with gtsam's LM")
    parser.add_argument("--skip", default="", help="comma list of: factor,online,batch")
    args = parser.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))

    print(f"numba kernels ready in {warm_up():.1f} s (compiled or loaded from cache)")
    config = SmootherConfig().with_options(fixed_profile=True, marginals=False)
    if not {"factor", "online"} <= skip:
        log = mission(args.pings)
        per_ping = len(log.detections) / len(log.pings)
        print(
            f"mission: {len(log.pings)} pings, {per_ping:.1f} detections per ping, "
            f"{len(log.truth.contacts)} contacts in the world"
        )
        if "factor" not in skip:
            bench_factor(log, config)
        if "online" not in skip:
            bench_online(log, config, args)
    if "batch" not in skip:
        sizes = [int(s) for s in args.batch_sizes.split(",") if s]
        bench_batch(config, sizes, args.lm_max_pings)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
