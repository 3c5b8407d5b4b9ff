"""Monte-Carlo RMSE of every method beside the posterior Cramér–Rao bound, per quantity.

For each seed the scenario is simulated once; the posterior CRB of the
batch smoother's graph at the truth is computed
(:func:`graphslam.backend.crlb.posterior_crb`): with the noise the
smoother's factors assume ("model") and with the noise the simulator draws
("true"; how each source is treated is printed under the table and is
:data:`~graphslam.backend.crlb.TRUE_NOISE_NOTES`), the seabed roughness
there white; and twice more with the roughness the correlated random
surface it is ("true, correlated seabed": the world's own plane waves,
conditioned at its anchors as the simulator does; "…, no anchor": the
same surface stationary), from the world the scenario draws for the seed
(``Scenario.world_for``); then every method named
by ``--methods`` (registry names of :data:`graphslam.baselines.contract.METHODS`)
runs on the log with its defaults (the baselines with the smoother's shared
settings, :func:`~graphslam.baselines.contract.estimator_for`) and is scored by
:func:`graphslam.backend.metrics.metrics`.

Over the seeds, each quantity's RMSE is √(mean of the per-seed metric²)
(final errors, or per-seed RMS values) and its bound √(mean of the per-seed
CRB) over the same seeds; the table gives both and RMSE/√CRB against each
bound. A ratio near 1 is an efficient estimator of that model; below 1
against the model's bound means the model's noise is inflated.

With ``--pull``, a second table: the Gauss-Newton step from the truth split
by factor group (:func:`graphslam.backend.crlb.truth_pull`), RMS over the
seeds in the metrics' terms, ranked by the mean Mahalanobis size of each
group's EOF part; the whole step's beside the bound (and its EOF dof, what
the mean Mahalanobis size is when every factor's noise is what it says).

Seeds: ``--seeds N`` spawns N from ``SeedSequence(2026)`` (those of
``benchmarks/consistency_mc.py``), default 20, the fewest for a claim;
fewer for a quick look. ``--seed-list`` takes given seeds instead. A seed
whose bound or method raises is left out of the table, named under it with
its error (and under ``failed`` in the JSON), not the end of the study.

Usage:  python benchmarks/crlb.py [--scenario seed-4.1-nav-correction]
        [--methods batch abe-ekf] [--seeds 20 | --seed-list 41 1 2] [--jobs 1]
        [--config JSON] [--override JSON] [--pull] [--json out/crlb.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from graphslam.backend.config import SmootherConfig
from graphslam.backend.crlb import PULL_QUANTITIES, TRUE_NOISE_NOTES, posterior_crb, truth_pull
from graphslam.backend.metrics import metrics
from graphslam.backend.screening import screen
from graphslam.baselines.contract import METHODS, estimator_for
from graphslam.scenarios.config import load_scenario, scenario_with_overrides

#: The bounds computed per seed (posterior_crb's noise names), their labels, and those a
#: method's RMSE is also given as a ratio of.
BOUNDS = ("model", "true", "true_correlated", "true_correlated_unanchored")
BOUND_LABELS = {
    "model": "model",
    "true": "true",
    "true_correlated": "true, correlated seabed",
    "true_correlated_unanchored": "true, correlated seabed, no anchor",
}
RATIO_BOUNDS = ("model", "true", "true_correlated")
RATIO_LABELS = {"model": "model", "true": "true", "true_correlated": "true corr."}

# (metric name, printed label, unit)
QUANTITIES = (
    ("position_rmse_m", "position RMS over pings", "m"),
    ("position_final_error_m", "final position", "m"),
    ("bias_rmse_mps", "drift β RMS over pings", "m/s"),
    ("bias_final_error_mps", "final drift β", "m/s"),
    ("contact_horizontal_rmse_m", "contact horizontal", "m"),
    ("contact_depth_rmse_m", "contact depth", "m"),
    ("ssp_rms_mps", "SSP over the column", "m/s"),
    ("ssp_final_rms_mps", "SSP at the last ping", "m/s"),
)


def one_seed(
    scenario: str,
    seed: int,
    methods: list[str],
    options: dict,
    override: dict | None = None,
    pull: bool = False,
) -> dict:
    """CRB (model and true noise) and every method's metrics on one simulated log."""
    preset = scenario_with_overrides(scenario, override) if override else load_scenario(scenario)
    log = preset.simulate(seed=seed)
    config = SmootherConfig().with_options(**options)
    t0 = time.perf_counter()
    world = preset.world_for(seed)  # the log's truth has no roughness field
    crb = posterior_crb(log, config, noise=BOUNDS, world=world)
    out = {
        "seed": seed,
        "n_pings": len(log.pings),
        "crb_time_s": time.perf_counter() - t0,
        "crb": {name: b.sqrt_crb for name, b in crb.bounds.items()},
        "crb_info": crb.info,
        "methods": {},
    }
    if pull:
        p = truth_pull(log, config)
        out["pull"] = {
            "groups": p.groups,
            "total": p.total,
            "sqrt_crb": p.sqrt_crb,
            "eof_mahalanobis": p.eof_mahalanobis,
            "eof_dof": p.eof_dof,
            "group_eof_mahalanobis": p.group_eof_mahalanobis,
        }
    for name in methods:
        t0 = time.perf_counter()
        est = estimator_for(name, config).estimate(log)
        run_s = time.perf_counter() - t0
        scored = log if est.time_s.size == len(log.pings) else screen(log)[0]
        m = metrics(scored, est)
        out["methods"][name] = {q: m[q] for q, _, _ in QUANTITIES} | {"run_time_s": run_s}
    print(f"seed {seed}: {len(log.pings)} pings done", file=sys.stderr, flush=True)
    return out


def guarded_seed(*args) -> dict:
    """:func:`one_seed`, a failure reported as ``{"seed", "error"}`` instead of ending the study."""
    try:
        return one_seed(*args)
    except Exception as exc:  # noqa: BLE001 - one seed's failure is a result to report
        seed = args[1]
        print(f"seed {seed}: FAILED {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return {"seed": seed, "error": f"{type(exc).__name__}: {exc}"}


def _mean_square(values) -> float:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return float(np.mean(v**2)) if v.size else math.nan


def summarize(runs: list[dict], methods: list[str]) -> dict:
    """Per quantity: √CRB of each bound, and each method's RMSE and ratios, over the seeds."""
    out = {}
    bounds = [b for b in BOUNDS if all(b in r["crb"] for r in runs)]
    for q, _, _ in QUANTITIES:
        row = {
            f"sqrt_crb_{b}": math.sqrt(_mean_square(r["crb"][b][q] for r in runs)) for b in bounds
        }
        for name in methods:
            pairs = [(r["methods"][name][q], *(r["crb"][b][q] for b in bounds)) for r in runs]
            pairs = [p for p in pairs if all(x is not None and math.isfinite(x) for x in p)]
            rmse = math.sqrt(_mean_square(p[0] for p in pairs)) if pairs else math.nan
            row[name] = {"rmse": rmse, "n_seeds": len(pairs)}
            for i, b in enumerate(bounds):
                sq = math.sqrt(_mean_square(p[i + 1] for p in pairs)) if pairs else math.nan
                row[name][f"ratio_{b}"] = rmse / sq if sq > 0 else math.nan
        out[q] = row
    return out


def _f(x: float, spec: str = ".3g") -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return format(x, spec)


def pull_table(runs: list[dict]) -> str:
    """Per factor group, the RMS over seeds of its part of the Gauss-Newton step from the truth."""
    groups = sorted({g for r in runs for g in r["pull"]["groups"]})
    heads = ["factor group"] + [q for q in PULL_QUANTITIES] + ["EOF Mahalanobis² (mean)"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]

    def row(label, parts, maha):
        cells = [label]
        for q in PULL_QUANTITIES:
            size = math.sqrt(_mean_square(p.get(q) for p in parts)) if parts else math.nan
            cells.append(_f(size))
        cells.append(_f(float(np.mean(maha)) if maha else math.nan))
        return "| " + " | ".join(cells) + " |"

    ranked = sorted(
        groups,
        key=lambda g: -np.mean([r["pull"]["group_eof_mahalanobis"].get(g, 0.0) for r in runs]),
    )
    for g in ranked:
        parts = [r["pull"]["groups"][g] for r in runs if g in r["pull"]["groups"]]
        maha = [r["pull"]["group_eof_mahalanobis"][g] for r in runs if g in r["pull"]["groups"]]
        lines.append(row(g, parts, maha))
    lines.append(row("**whole step**", [r["pull"]["total"] for r in runs],
                     [r["pull"]["eof_mahalanobis"] for r in runs]))  # fmt: skip
    bound = [r["pull"]["sqrt_crb"] for r in runs]
    dof = [r["pull"]["eof_dof"] for r in runs]
    lines.append(row("√CRB (model; EOF: its dof)", bound, dof))
    return "\n".join(lines)


def table(summary: dict, methods: list[str]) -> str:
    """A Markdown table: quantity × (√CRB of each bound, each method's RMSE and ratios)."""
    first = summary[QUANTITIES[0][0]]
    bounds = [b for b in BOUNDS if f"sqrt_crb_{b}" in first]
    ratios = [b for b in RATIO_BOUNDS if b in bounds]
    heads = ["quantity"] + [f"√CRB {BOUND_LABELS[b]}" for b in bounds]
    for name in methods:
        heads += [f"{name} RMSE"] + [f"×{RATIO_LABELS[b]}" for b in ratios]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for q, label, unit in QUANTITIES:
        row = summary[q]
        cells = [f"{label} ({unit})"] + [_f(row[f"sqrt_crb_{b}"]) for b in bounds]
        for name in methods:
            m = row[name]
            cells += [_f(m["rmse"])] + [_f(m[f"ratio_{b}"], ".2f") for b in ratios]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="seed-4.1-nav-correction")
    ap.add_argument(
        "--methods",
        nargs="+",
        default=["batch", "abe-ekf"],
        choices=list(METHODS),
        help="methods to score beside the bound",
    )
    ap.add_argument("--seeds", type=int, default=20, help="spawned seeds (20+ for a claim)")
    ap.add_argument("--seed-list", type=int, nargs="+", help="these seeds instead of spawned ones")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument(
        "--config",
        default="{}",
        help="SmootherConfig options as JSON (the bounded graph and every method take them), "
        'e.g. {"seabed.roughness_m": 6}',
    )
    ap.add_argument(
        "--override",
        type=json.loads,
        default=None,
        help='scenario overrides as JSON, e.g. a smooth seabed: {"world": {"roughness_rms_m": 0}}',
    )
    ap.add_argument(
        "--pull",
        action="store_true",
        help="also the Gauss-Newton step from the truth by factor group (crlb.truth_pull)",
    )
    ap.add_argument("--json", default="out/crlb.json", help="where the report goes")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if args.seeds < 1 and not args.seed_list:
        ap.error("--seeds must be at least 1")
    seeds = args.seed_list or [
        int(s.generate_state(1)[0]) for s in np.random.SeedSequence(2026).spawn(args.seeds)
    ]
    options = json.loads(args.config)
    results = Parallel(n_jobs=args.jobs)(
        delayed(guarded_seed)(args.scenario, s, args.methods, options, args.override, args.pull)
        for s in seeds
    )
    runs = [r for r in results if "error" not in r]
    failed = [r for r in results if "error" in r]
    if not runs:
        first = failed[0]
        sys.exit(f"crlb: every seed failed; the first: seed {first['seed']}: {first['error']}")
    summary = summarize(runs, args.methods)
    report = {
        "scenario": args.scenario,
        "commit": _commit(),
        "seeds": seeds,
        "methods": args.methods,
        "config": options,
        "override": args.override,
        "summary": summary,
        "true_noise_notes": dict(TRUE_NOISE_NOTES),
        "runs": runs,
        "failed": failed,
    }
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    rough = [r["crb_info"]["seabed_roughness_m"] for r in runs]
    misfit = [r["crb_info"].get("seabed_smooth_misfit_m", math.nan) for r in runs]
    floor = [r["crb_info"]["ssp_representation_rms_mps"] for r in runs]
    print(f"{args.scenario}, {len(runs)} seeds, commit {report['commit']}")
    for r in failed:
        print(f"- seed {r['seed']} left out, it failed: {r['error']}")
    print(table(summary, args.methods))
    print(
        f"true-noise seabed roughness (RMS about the patch planes) {np.mean(rough):.2f} m "
        f"(seeds {min(rough):.2f}-{max(rough):.2f}); EOF representation residual of the true "
        f"profile over the column {np.mean(floor):.2f} m/s (in every SSP bound); correlated "
        f"seabed: white part (the smooth seabed's misfit about the planes) {np.mean(misfit):.2f} m"
    )
    for key, note in TRUE_NOISE_NOTES.items():
        print(f"- {key}: {note}")
    if args.pull:
        print()
        print(
            "Gauss-Newton step from the truth (model noise), by factor group, RMS over seeds; "
            "a group whose part exceeds the bound pulls with an error its noise does not cover"
        )
        print(pull_table(runs))
    print(f"report: {out}")


if __name__ == "__main__":
    main()
