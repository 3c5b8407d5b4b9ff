"""Benchmark: online iSAM2 latency per ping and batch smoothing time, against LM.

Targets (issue: the factor-graph backend): iSAM2 per-ping latency p99
<= 100 ms at 12 contacts per ping over a 2-hour mission (flat with the
fixed-lag option), and batch smoothing of 10,000 pings with 12 contacts each
in <= 60 s; the ratio to GTSAM's Levenberg-Marquardt on the same graph is
printed. The world is horizontally uniform (the DESIGN.md summer profile
over a flat 200 m seabed) with a row of contacts along the track so that
about 12 are in the sonar's sector on every ping; the sizes are arguments
because the full-size runs take far longer than the smoother's targets
allow today.

Run: ``.venv/bin/python benchmarks/bench_smoother.py [--pings N] [--lag S] [--no-lm]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import gtsam
import numpy as np

from graphslam.acoustics import SoundSpeedProfile
from graphslam.backend.graph import GraphBuilder, SmootherConfig, smooth_batch, smooth_online
from scenarios import sensors, trajectory
from scenarios.simulate import simulate_mission
from scenarios.world import UniformWorld

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)


def mission(n_pings: int, seed: int = 0):
    ping_s = 1.5
    duration = n_pings * ping_s
    speed = 2.5
    length = speed * duration + 1000.0
    rng = np.random.default_rng(seed)
    # Contacts every ~70 m along the track within ±300 m: ~12 in a 90° x 1 km sector.
    n = int(length / 70.0) + 1
    contacts = np.column_stack([np.linspace(150.0, length, n), rng.uniform(-300, 300, n)])
    world = UniformWorld(profile=SUMMER, seabed_m=200.0, contact_positions=contacts)
    track = trajectory.straight(duration_s=duration, heading_rad=np.pi / 2, depth_m=60.0)
    fls = sensors.FlsModel(
        max_range_m=1000.0, false_alarm_rate_per_ping=0.0, fan_n_bearings=1, fan_n_ranges=1
    )
    return simulate_mission(world, track, fls=fls, rng=np.random.default_rng(seed + 1))


def lm_time(log, config: SmootherConfig) -> float:
    builder = GraphBuilder(log.without_truth(), config)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in range(len(log.pings)):
        g, v = builder.ping(k, values.atVector)
        graph.push_back(g)
        values.insert(v)
    t0 = time.perf_counter()
    gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    return time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pings", type=int, default=60)
    parser.add_argument("--lag", type=float, default=30.0, help="fixed-lag window (s)")
    parser.add_argument("--no-lm", action="store_true", help="skip the LM comparison")
    args = parser.parse_args(argv)

    log = mission(args.pings)
    per_ping = len(log.detections) / len(log.pings)
    print(
        f"mission: {len(log.pings)} pings, {per_ping:.1f} detections per ping, "
        f"{len(log.truth.contacts)} contacts in the world"
    )
    config = SmootherConfig(fixed_profile=True, marginals=False)
    for name, cfg in (
        ("isam2", config),
        (f"fixed-lag {args.lag:g} s", dataclasses.replace(config, fixed_lag_s=args.lag)),
    ):
        est = smooth_online(log, cfg)
        lat = est.latency_s * 1e3
        q = np.nanpercentile(lat, [50, 99])
        first, last = np.nanmedian(lat[: len(lat) // 4]), np.nanmedian(lat[-len(lat) // 4 :])
        print(
            f"{name}: latency p50 {q[0]:.0f} ms, p99 {q[1]:.0f} ms per ping (target p99 <= "
            f"100 ms); median first quarter {first:.0f} ms, last quarter {last:.0f} ms"
        )
    t0 = time.perf_counter()
    smooth_batch(log, config)
    batch = time.perf_counter() - t0
    print(
        f"batch (iSAM2 batch update + passes): {batch:.1f} s for {len(log.pings)} pings "
        f"({batch / len(log.pings) * 1e3:.0f} ms per ping; target 10,000 pings in 60 s)"
    )
    if not args.no_lm:
        lm = lm_time(log, config)
        print(f"Levenberg-Marquardt on the same graph: {lm:.1f} s; ratio batch/LM {batch / lm:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
