"""Online smoothing at the ping rate on the presets as they ship (every factor on).

Simulates a preset (its fan, false alarms and contacts as configured),
compiles or loads the numba kernels first (the time is reported apart, never
in a latency), smooths the log offline (``smooth_batch``) and then online
(plain iSAM2 and the fixed lag) in the same process, and prints per method:
the whole run and its ratio to the batch smoother, latency p50/p99/max per
ping, the medians per tenth of the mission (growth), and the accuracy
(position RMSE, contact depth RMSE, SSP RMS, ANEES) beside the batch run's.
``--profile`` adds where the online time goes (cProfile, top functions).

Examples::

    .venv/bin/python benchmarks/bench_online.py --scenario seed-5.2-revisit --seed 1
    .venv/bin/python benchmarks/bench_online.py --scenario sab-transit \\
        --override '{"trajectory": {"duration_s": 7200}, "world": {"n_contacts": 60,
        "contact_span_nmi": [115.2, 124.5]}}' --json out/bench_online.json

The preset's mission is cut to its first ``--pings`` pings when given
(:func:`graphslam.plots.notebook.log_until`: the log as it stood then).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import time

import numpy as np

from graphslam.acoustics._fastray import warm_up
from graphslam.backend.graph import SmootherConfig, smooth_batch, smooth_online
from graphslam.backend.metrics import metrics
from graphslam.baselines.contract import FIXED_LAG_S
from graphslam.plots.notebook import log_until
from graphslam.scenarios.config import load_scenario, scenario_with_overrides


def _accuracy(log, est) -> dict:
    m = metrics(log, est)
    keys = (
        "position_rmse_m",
        "contact_depth_rmse_m",
        "ssp_rms_mps",
        "position_anees",
        "contact_anees",
    )
    return {k: m.get(k, float("nan")) for k in keys}


def run(args) -> dict:
    t0 = time.perf_counter()
    compile_s = warm_up()
    scenario = (
        scenario_with_overrides(args.scenario, args.override)
        if args.override
        else load_scenario(args.scenario)
    )
    log = scenario.simulate(seed=args.seed)
    if args.pings and args.pings < len(log.pings):
        log = log_until(log, args.pings)
    out = {
        "scenario": args.scenario,
        "seed": args.seed,
        "override": args.override,
        "config": args.config,
        "pings": len(log.pings),
        "detections": len(log.detections),
        "fan_cells": len(log.fan),
        "compile_s": compile_s,
        "simulate_s": time.perf_counter() - t0 - compile_s,
        "methods": {},
    }
    config = SmootherConfig().with_options(args.config)
    print(
        f"{args.scenario} seed {args.seed}: {out['pings']} pings, {out['detections']} detections, "
        f"{out['fan_cells']} fan cells; kernels {compile_s:.1f} s (compile or cache, apart)"
    )
    out["batch_s"] = float("nan")
    if not args.skip_batch:
        t0 = time.perf_counter()
        batch = smooth_batch(log, config)
        out["batch_s"] = time.perf_counter() - t0
        out["batch"] = _accuracy(log, batch)
        print(f"  batch      {out['batch_s']:7.1f} s   {_fmt(out['batch'])}")
    for name in args.methods:
        cfg = config if name == "isam2" else config.with_options(fixed_lag_s=args.lag)
        profile = cProfile.Profile() if args.profile else None
        t0 = time.perf_counter()
        if profile is not None:
            profile.enable()
        est = smooth_online(log, cfg)
        if profile is not None:
            profile.disable()
        total = time.perf_counter() - t0
        lat = est.latency_s * 1e3
        tenths = [float(np.median(x)) for x in np.array_split(lat, 10)]
        row = {
            "run_s": total,
            "ratio_to_batch": total / out["batch_s"],
            "latency_p50_ms": float(np.percentile(lat, 50)),
            "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(np.max(lat)),
            "median_per_tenth_ms": tenths,
            **_accuracy(log, est),
            "factorization": est.info["factorization"],
            "recoveries": [(r["ping"], r["remedy"]) for r in est.info["recoveries"]],
            "contacts_restarted": est.info.get("contacts_restarted", 0),
        }
        out["methods"][name] = row
        print(
            f"  {name:10s} {total:7.1f} s ({row['ratio_to_batch']:.2f}x batch)  "
            f"p50/p99/max {row['latency_p50_ms']:.0f}/{row['latency_p99_ms']:.0f}/"
            f"{row['latency_max_ms']:.0f} ms   {_fmt(row)}"
        )
        print("             medians per tenth (ms): " + " ".join(f"{x:.0f}" for x in tenths))
        print(
            f"             {row['factorization']}, recoveries {row['recoveries'] or 'none'}, "
            f"contacts restarted {row['contacts_restarted']}"
        )
        if profile is not None:
            text = io.StringIO()
            pstats.Stats(profile, stream=text).sort_stats("cumulative").print_stats(25)
            print(text.getvalue())
    return out


def _fmt(row: dict) -> str:
    return (
        f"pos {row['position_rmse_m']:.2f} m, contact z {row['contact_depth_rmse_m']:.2f} m, "
        f"SSP {row['ssp_rms_mps']:.2f} m/s, ANEES pos {row['position_anees']:.2f} "
        f"contact {row['contact_anees']:.2f}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="seed-5.2-revisit")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--pings", type=int, default=0, help="first N pings only (0: all)")
    parser.add_argument(
        "--methods",
        type=lambda s: [m.strip() for m in s.split(",")],
        default=["isam2", "fixed-lag"],
    )
    parser.add_argument("--lag", type=float, default=FIXED_LAG_S, help="fixed-lag window (s)")
    parser.add_argument(
        "--override",
        type=json.loads,
        default=None,
        metavar="JSON",
        help="scenario overrides as the studies take them, e.g. a 2-hour transit: "
        '\'{"trajectory": {"duration_s": 7200}}\'',
    )
    parser.add_argument(
        "--config",
        type=json.loads,
        default=None,
        metavar="JSON",
        help="smoother options by name for every method (SmootherConfig.with_options), e.g. "
        '\'{"isam2.seabed_freeze_after_s": 60}\'',
    )
    parser.add_argument(
        "--skip-batch",
        action="store_true",
        help="online methods only (no ratio to the batch smoother)",
    )
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    out = run(args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
