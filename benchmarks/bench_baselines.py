"""Benchmark: the smoother against the seed's estimators on the seed's own cases.

1. Pings to IHO Order 1a (seed §4.1): on seed-4.1-nav-correction logs (one
   contact on the seabed one mile ahead, 40 pings), the number of pings
   each method needs before its contact depth error stays inside the S-44
   Order 1a TVU at the true depth (√(0.5² + (0.013 d)²) = 2.74 m at
   207.6 m), and before its own 95 % vertical uncertainty (1.96 σ) does.
   The seed reports convergence "after 40 pings". The filters record their
   contact estimate after every ping; the online smoother's estimate after
   ping n is that of ``smooth_online`` on the log's first n pings (the
   online update is causal), so it is run on every prefix.
2. Cost per ping: wall-clock latency per ping (median, p90, max) of every
   method on the same seed-4.1 log, FastSLAM at several particle counts;
   with ``--revisit`` also FastSLAM on seed-5.2-revisit (1081 pings, ~4
   detections per ping) with its end-of-run position error against dead
   reckoning.

Run: ``.venv/bin/python benchmarks/bench_baselines.py [--seeds 41 1 2]
[--particles 50 200 1000] [--revisit] [--no-smoother-history] [--smoother-fan]``
(``--smoother-fan``: also the smoother on the same scenario and seed simulated
with its bottom fan, which the filters do not fuse).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time

import numpy as np

from graphslam.backend.dead_reckoning import dead_reckoning_estimate
from graphslam.backend.graph import SmootherConfig, smooth_online
from graphslam.backend.s44 import tvu_m
from graphslam.baselines.ekf import AbeEkf
from graphslam.baselines.fastslam import FastSlam, FastSlamConfig
from graphslam.baselines.imm import Imm
from graphslam.scenarios.config import PRESET_DIR, load_scenario, parse_scenario

NO_FAN = "[sensors.fls]\nfan_n_bearings = 0\nfan_n_ranges = 0\n"


def seed_log(name: str, seed: int | None):
    text = (PRESET_DIR / f"{name}.toml").read_text()
    if "[sensors.fls]" in text:
        text = text.replace("[sensors.fls]", NO_FAN)
    else:
        text += "\n" + NO_FAN
    return parse_scenario(text, source=f"{name}.toml").simulate(seed=seed)


def first_pings(log, n: int):
    """The log cut after its n-th ping (later INS, depth and velocimeter rows kept: unused)."""
    keep_det = log.detections.ping_index < n
    keep_fan = log.fan.ping_index < n
    return dataclasses.replace(
        log,
        pings=log.pings.select(np.arange(n)),
        detections=log.detections.select(keep_det),
        fan=log.fan.select(keep_fan),
    )


def pings_inside(values: np.ndarray, limit: float) -> int | None:
    """1-based count of pings after which ``values`` stays <= ``limit``; None if the last is out."""
    bad = np.flatnonzero(~(np.abs(values) <= limit))
    if bad.size == 0:
        return 1
    if bad[-1] == values.size - 1:
        return None
    return int(bad[-1]) + 2


def smoother_depth_history(log, cid: int, config: SmootherConfig | None = None):
    """Contact depth and its σ after each ping from smooth_online on every prefix."""
    k = len(log.pings)
    z, s = np.full(k, np.nan), np.full(k, np.nan)
    for n in range(1, k + 1):
        est = smooth_online(first_pings(log, n), config)
        rows = np.flatnonzero(est.contact_id == cid)
        if rows.size:
            z[n - 1] = est.contact_m[rows[0], 2]
            s[n - 1] = np.sqrt(est.contact_cov_m2[rows[0], 2, 2])
    return z, s


def filter_depth_history(est, cid: int):
    rows = np.flatnonzero(est.contact_id == cid)
    k = est.time_s.size
    if not rows.size:
        return np.full(k, np.nan), np.full(k, np.nan)
    z = est.info["contact_history_m"][:, rows[0], 2]
    sig = est.info.get("contact_history_sigma_m")
    s = sig[:, rows[0], 2] if sig is not None else np.full(k, np.nan)
    return z, s


def _fmt(n):
    return "never" if n is None else str(n)


def order_1a(args) -> None:
    print("== pings to IHO S-44 Order 1a on seed-4.1-nav-correction ==")
    print(
        f"{'seed':>5} {'method':>14} {'err<TVU':>8} {'1.96σ<TVU':>10} "
        f"{'final err m':>12} {'final σ m':>10} {'TVU m':>6}"
    )
    for seed in args.seeds:
        log = seed_log("seed-4.1-nav-correction", seed)
        truth = log.truth.contacts
        cid = int(truth.contact_id[0])
        z_true = float(truth.depth_m[0])
        tvu = float(tvu_m("1a", z_true))
        runs = {
            "abe-ekf": filter_depth_history(AbeEkf().estimate(log), cid),
            "imm": filter_depth_history(Imm().estimate(log), cid),
            "fastslam-200": filter_depth_history(
                FastSlam(FastSlamConfig(n_particles=200)).estimate(log), cid
            ),
        }
        if not args.no_smoother_history:
            runs = {"isam2": smoother_depth_history(log, cid), **runs}
            if args.smoother_fan:
                # The product's own input: the same scenario and seed with the bottom
                # fan the filters do not fuse (its noise draws differ from the log above).
                with_fan = load_scenario("seed-4.1-nav-correction").simulate(seed=seed)
                runs["isam2+fan"] = smoother_depth_history(with_fan, cid)
        for method, (z, s) in runs.items():
            err = z - z_true
            print(
                f"{seed:>5} {method:>14} {_fmt(pings_inside(err, tvu)):>8} "
                f"{_fmt(pings_inside(1.96 * s, tvu)) if np.isfinite(s).any() else '-':>10} "
                f"{err[-1]:>12.2f} {s[-1]:>10.2f} {tvu:>6.2f}"
            )


def _latency(est) -> str:
    lat = est.latency_s[np.isfinite(est.latency_s)] * 1e3
    return f"{np.median(lat):9.1f} {np.percentile(lat, 90):9.1f} {lat.max():9.1f}"


def cost(args) -> None:
    log = seed_log("seed-4.1-nav-correction", None)
    n_det = len(log.detections) / len(log.pings)
    print(
        f"\n== cost per ping, seed-4.1 (seed 41, {len(log.pings)} pings, "
        f"{n_det:.1f} detections/ping) =="
    )
    print(f"{'method':>16} {'median ms':>9} {'p90 ms':>9} {'max ms':>9} {'total s':>8}")
    methods = {
        "isam2": lambda: smooth_online(log),
        "abe-ekf": lambda: AbeEkf().estimate(log),
        "imm": lambda: Imm().estimate(log),
    }
    for n in args.particles:
        methods[f"fastslam-{n}"] = lambda n=n: FastSlam(FastSlamConfig(n_particles=n)).estimate(log)
    methods["fastslam2-200"] = lambda: FastSlam(
        FastSlamConfig(n_particles=200, proposal="fastslam2")
    ).estimate(log)
    for name, run in methods.items():
        t0 = time.perf_counter()
        est = run()
        print(f"{name:>16} {_latency(est)} {time.perf_counter() - t0:8.2f}")
    if not args.revisit:
        return
    log = seed_log("seed-5.2-revisit", None)
    tr = log.truth.track
    n_det = len(log.detections) / len(log.pings)

    def final_error(pos, t):
        return float(
            np.hypot(
                pos[-1, 0] - np.interp(t[-1], tr.time_s, tr.east_m),
                pos[-1, 1] - np.interp(t[-1], tr.time_s, tr.north_m),
            )
        )

    dr = dead_reckoning_estimate(log.without_truth())
    print(
        f"\n== FastSLAM on seed-5.2-revisit ({len(log.pings)} pings, {n_det:.1f} detections/ping;"
        f" dead reckoning final error {final_error(dr.position_m, dr.time_s):.1f} m) =="
    )
    print(
        f"{'method':>16} {'median ms':>9} {'p90 ms':>9} {'max ms':>9} {'total s':>8} "
        f"{'final m':>8} {'contacts':>8}"
    )
    runs = [(n, "fastslam1") for n in args.particles] + [(200, "fastslam2")]
    for n, proposal in runs:
        t0 = time.perf_counter()
        est = FastSlam(FastSlamConfig(n_particles=n, proposal=proposal)).estimate(log)
        total = time.perf_counter() - t0
        label = f"{'fastslam2' if proposal == 'fastslam2' else 'fastslam'}-{n}"
        print(
            f"{label:>16} {_latency(est)} {total:8.2f} "
            f"{final_error(est.position_m, est.time_s):8.2f} {est.contact_id.size:>8}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[41, 1, 2])
    parser.add_argument("--particles", type=int, nargs="+", default=[50, 200, 1000])
    parser.add_argument("--revisit", action="store_true", help="also FastSLAM on seed-5.2")
    parser.add_argument(
        "--no-smoother-history",
        action="store_true",
        help="skip the smoother's 40 prefix runs per seed",
    )
    parser.add_argument(
        "--smoother-fan",
        action="store_true",
        help="also the smoother on the log with its bottom fan (row isam2+fan)",
    )
    args = parser.parse_args()
    # The smoother's screening reports every inactive factor of the 40 prefix runs.
    logging.getLogger("graphslam").setLevel(logging.ERROR)
    order_1a(args)
    cost(args)


if __name__ == "__main__":
    main()
