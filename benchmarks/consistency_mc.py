"""Monte-Carlo consistency of the estimators: ANEES over seeds of a scenario.

For each of M seeds the scenario is simulated once and every method named
by ``--method`` (registry names of :data:`graphslam.baselines.contract.METHODS`:
isam2, fixed-lag, batch, abe-ekf, imm, fastslam, dead-reckoning; default
isam2) is run on that log with its defaults (the baselines with the
smoother's shared settings, :func:`~graphslam.baselines.contract.estimator_for`);
the NEES of the position at every ping and of every matched contact at the
end are collected. Reported per method (Bar-Shalom's Monte-Carlo test):

- the position ANEES (NEES per degree of freedom) at each ping, averaged
  over the M runs, against its 95 % χ²(3M)/(3M) interval, and the fraction
  of pings inside it;
- the position ANEES over all pings and runs, against the interval for the
  M runs as independent samples (errors within one run are correlated, so
  this is the M-sample interval, not the M·K one);
- the contact ANEES over all matched contacts against its interval.

Estimators drop faulty rows before they run
(:func:`graphslam.backend.screening.screen`); where that changes the pings
the errors are taken against the screened log's truth, realigned row for row.

Usage:  python benchmarks/consistency_mc.py [--scenario sab-transit-segment]
        [--method isam2 abe-ekf imm fastslam dead-reckoning]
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

from graphslam.backend.config import SmootherConfig
from graphslam.backend.metrics import anees_bounds, metrics, nees
from graphslam.backend.screening import screen
from graphslam.baselines.contract import METHODS, estimator_for
from graphslam.scenarios.config import load_scenario


def _errors(log, est) -> dict:
    """NEES and contact errors of one estimate against the log's truth."""
    if est.time_s.size != len(log.pings):
        log = screen(log)[0]  # the estimator's screened log: truth realigned
    tr = log.truth.track
    cols = ("east_m", "north_m", "depth_m")
    truth = np.stack([np.interp(est.time_s, tr.time_s, getattr(tr, c)) for c in cols], axis=1)
    m = metrics(log, est)
    contact_nees, depth_err, depth_sigma = [], [], []
    c = log.truth.contacts
    ids = {int(cid): i for i, cid in enumerate(c.contact_id)}
    for j, cid in enumerate(est.contact_id):
        if int(cid) in ids:
            i = ids[int(cid)]
            err = est.contact_m[j] - [c.east_m[i], c.north_m[i], c.depth_m[i]]
            contact_nees.append(float(nees(err[None], est.contact_cov_m2[j][None])[0]))
            depth_err.append(float(err[2]))
            depth_sigma.append(float(np.sqrt(est.contact_cov_m2[j][2, 2])))
    return {
        "position_nees": nees(est.position_m - truth, est.position_cov_m2).tolist(),
        "contact_nees": contact_nees,
        "contact_depth_error_m": depth_err,
        "contact_depth_sigma_m": depth_sigma,
        "position_rmse_m": m["position_rmse_m"],
        "contact_depth_rmse_m": m["contact_depth_rmse_m"],
        "ssp_rms_mps": m.get("ssp_rms_mps", float("nan")),
    }


def one_run(scenario: str, seed: int, methods: list[str], options: dict) -> dict:
    log = load_scenario(scenario).simulate(seed=seed)
    config = SmootherConfig().with_options(**options)
    out = {"seed": seed, "n_pings": len(log.pings), "methods": {}}
    for name in methods:
        t0 = time.perf_counter()
        est = estimator_for(name, config).estimate(log)
        run_s = time.perf_counter() - t0
        out["methods"][name] = _errors(log, est) | {"run_time_s": run_s}
    return out


def summarize(runs: list[dict], name: str) -> dict:
    """The ANEES report of one method over the runs."""
    rows = [r["methods"][name] for r in runs]
    # NEES per degree of freedom (3-D errors), as anees_bounds expects.
    pos = np.array([r["position_nees"] for r in rows]) / 3.0  # (M, K)
    m_runs = pos.shape[0]
    per_ping = np.nanmean(pos, axis=0)
    lo, hi = anees_bounds(m_runs, 3)
    contacts = np.array([x for r in rows for x in r["contact_nees"]]) / 3.0
    c_lo, c_hi = anees_bounds(max(contacts.size, 1), 3)
    return {
        "position_anees_mean": float(np.nanmean(pos)),
        "position_anees_interval_per_ping": [lo, hi],
        "fraction_of_pings_inside": float(np.mean((per_ping >= lo) & (per_ping <= hi))),
        "contact_anees": float(np.mean(contacts)) if contacts.size else None,
        "contact_anees_interval": [c_lo, c_hi] if contacts.size else None,
        "n_contacts": int(contacts.size),
        "position_rmse_m_mean": float(np.mean([r["position_rmse_m"] for r in rows])),
        "contact_depth_rmse_m_mean": (
            float(np.nanmean([r["contact_depth_rmse_m"] for r in rows]))
            if contacts.size
            else None
        ),
        # Root mean square over the seeds of each seed's RMSE (the accuracy tables' figure).
        "rms_over_seeds": {
            k: float(np.sqrt(np.nanmean(np.square([r[k] for r in rows]))))
            for k in ("position_rmse_m", "contact_depth_rmse_m", "ssp_rms_mps")
        },
        "run_time_per_ping_s": float(
            np.mean([r["run_time_s"] / run["n_pings"] for r, run in zip(rows, runs, strict=True)])
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="sab-transit-segment")
    ap.add_argument(
        "--method", nargs="+", default=["isam2"], choices=list(METHODS), help="methods to run"
    )
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seed-list", type=int, nargs="+", help="these seeds instead of spawned ones")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument(
        "--config",
        default="{}",
        help='SmootherConfig options as JSON (the baselines take its shared parts), '
        'e.g. {"seabed.roughness_m": 6}',
    )
    ap.add_argument("--out", default="out/consistency.json")
    args = ap.parse_args()
    seeds = args.seed_list or [
        int(s.generate_state(1)[0]) for s in np.random.SeedSequence(2026).spawn(args.seeds)
    ]
    options = json.loads(args.config)
    runs = Parallel(n_jobs=args.jobs)(
        delayed(one_run)(args.scenario, s, args.method, options) for s in seeds
    )
    report = {
        "scenario": args.scenario,
        "runs": len(runs),
        "seeds": seeds,
        "config": options,
        "methods": {name: summarize(runs, name) for name in args.method},
        "runs_detail": runs,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    for r in runs:
        for name, row in r["methods"].items():
            errors = zip(row["contact_depth_error_m"], row["contact_depth_sigma_m"], strict=True)
            pairs = ", ".join(f"{e:+.1f}/{s:.1f}" for e, s in errors)
            print(f"seed {r['seed']} {name}: contact depth error/sigma (m) {pairs}")
    print(json.dumps({k: v for k, v in report.items() if k != "runs_detail"}, indent=1))


if __name__ == "__main__":
    main()
