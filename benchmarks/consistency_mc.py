"""Monte-Carlo consistency of the online smoother: ANEES over seeds of a scenario.

For each of M seeds the scenario is simulated and smoothed (iSAM2, default
configuration); the NEES of the position at every ping and of every matched
contact at the end are collected. Reported (Bar-Shalom's Monte-Carlo test):

- the position ANEES (NEES per degree of freedom) at each ping, averaged
  over the M runs, against its 95 % χ²(3M)/(3M) interval, and the fraction
  of pings inside it;
- the position ANEES over all pings and runs, against the interval for the
  M runs as independent samples (errors within one run are correlated, so
  this is the M-sample interval, not the M·K one);
- the contact ANEES over all matched contacts against its interval.

Usage:  python benchmarks/consistency_mc.py [--scenario sab-transit-segment]
        [--seeds 20 | --seed-list 41 1 2] [--jobs 2] [--config JSON]
        [--out out/consistency.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from graphslam.backend.graph import SmootherConfig, smooth_online
from graphslam.backend.metrics import anees_bounds, metrics, nees
from graphslam.scenarios.config import load_scenario


def one_run(scenario: str, seed: int, options: dict) -> dict:
    log = load_scenario(scenario).simulate(seed=seed)
    t0 = time.perf_counter()
    est = smooth_online(log, SmootherConfig().with_options(**options))
    run_s = time.perf_counter() - t0
    tr = log.truth.track
    cols = ("east_m", "north_m", "depth_m")
    truth = np.stack([np.interp(est.time_s, tr.time_s, getattr(tr, c)) for c in cols], axis=1)
    m = metrics(log, est)
    contact_nees, depth_err, depth_sigma = [], [], []
    ids = {int(c): i for i, c in enumerate(log.truth.contacts.contact_id)}
    for j, cid in enumerate(est.contact_id):
        if int(cid) in ids:
            i = ids[int(cid)]
            c = log.truth.contacts
            err = est.contact_m[j] - [c.east_m[i], c.north_m[i], c.depth_m[i]]
            contact_nees.append(float(nees(err[None], est.contact_cov_m2[j][None])[0]))
            depth_err.append(float(err[2]))
            depth_sigma.append(float(np.sqrt(est.contact_cov_m2[j][2, 2])))
    return {
        "seed": seed,
        "position_nees": nees(est.position_m - truth, est.position_cov_m2).tolist(),
        "contact_nees": contact_nees,
        "contact_depth_error_m": depth_err,
        "contact_depth_sigma_m": depth_sigma,
        "position_rmse_m": m["position_rmse_m"],
        "contact_depth_rmse_m": m["contact_depth_rmse_m"],
        "run_time_s": run_s,
        "n_pings": len(log.pings),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="sab-transit-segment")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seed-list", type=int, nargs="+", help="these seeds instead of spawned ones")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument(
        "--config", default="{}", help='SmootherConfig options as JSON, e.g. {"seabed": false}'
    )
    ap.add_argument("--out", default="out/consistency.json")
    args = ap.parse_args()
    seeds = args.seed_list or [
        int(s.generate_state(1)[0]) for s in np.random.SeedSequence(2026).spawn(args.seeds)
    ]
    options = json.loads(args.config)
    runs = Parallel(n_jobs=args.jobs)(delayed(one_run)(args.scenario, s, options) for s in seeds)
    # NEES per degree of freedom (3-D errors), as anees_bounds expects.
    pos = np.array([r["position_nees"] for r in runs]) / 3.0  # (M, K)
    m_runs = pos.shape[0]
    per_ping = np.nanmean(pos, axis=0)
    lo, hi = anees_bounds(m_runs, 3)
    inside = float(np.mean((per_ping >= lo) & (per_ping <= hi)))
    overall = float(np.nanmean(pos))
    contacts = np.array([x for r in runs for x in r["contact_nees"]]) / 3.0
    c_lo, c_hi = anees_bounds(max(contacts.size, 1), 3)
    report = {
        "scenario": args.scenario,
        "runs": m_runs,
        "config": options,
        "position_anees_mean": overall,
        "position_anees_interval_per_ping": [lo, hi],
        "fraction_of_pings_inside": inside,
        "contact_anees": float(np.mean(contacts)) if contacts.size else None,
        "contact_anees_interval": [c_lo, c_hi],
        "n_contacts": int(contacts.size),
        "position_rmse_m_mean": float(np.mean([r["position_rmse_m"] for r in runs])),
        "contact_depth_rmse_m_mean": float(np.nanmean([r["contact_depth_rmse_m"] for r in runs])),
        "run_time_per_ping_s": float(
            np.mean([r["run_time_s"] / r["n_pings"] for r in runs])
        ),
        "runs_detail": runs,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    for r in runs:
        pairs = ", ".join(
            f"{e:+.1f}/{s:.1f}"
            for e, s in zip(r["contact_depth_error_m"], r["contact_depth_sigma_m"], strict=True)
        )
        print(f"seed {r['seed']}: contact depth error/sigma (m) {pairs}")
    print(json.dumps({k: v for k, v in report.items() if k != "runs_detail"}, indent=1))


if __name__ == "__main__":
    main()
