"""Calibration of the chart's uncertainty: the truth inside the claimed 95 %, per preset.

For each scenario the mission is simulated (its own seed unless --seed), a
method is run (batch by default), the fan re-inverted into soundings
(:func:`graphslam.backend.chart.soundings`) and the chart gridded in the UTM
zone of the origin; :func:`graphslam.backend.chart.chart_calibration` gives
the fraction of soundings and of cells whose error against truth lies within
their claimed 95 % TVU and THU (target 95 ± 3). To say why a coverage is off,
the script adds the vertical NEES, the share of each term of the propagated
depth variance (sonar position, measurement, SSP) and the TVU coverage per
tercile of horizontal range.

Usage:  python benchmarks/chart_calibration.py [--scenarios seed-4.1-nav-correction
        seed-5.2-revisit blake-plateau-survey] [--method batch] [--seed N]
        [--json out/chart_calibration.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from graphslam.backend import s44
from graphslam.backend.chart import chart_error_summary, sounding_errors, soundings
from graphslam.backend.graph import SmootherConfig
from graphslam.backend.screening import screen
from graphslam.scenarios.config import load_scenario
from graphslam.studies.run import METHODS

PRESETS = ("seed-4.1-nav-correction", "seed-5.2-revisit", "blake-plateau-survey")


def calibrate(scenario: str, method: str, seed: int | None, cell_m: float) -> dict:
    t0 = time.perf_counter()
    log = load_scenario(scenario).simulate(seed=seed)
    est = METHODS[method](log, SmootherConfig(), None)
    ref = log if est.time_s.size == len(log.pings) else screen(log)[0]
    s = soundings(ref.without_truth(), est)
    summary = chart_error_summary(ref, s, cell_m=cell_m)
    err = sounding_errors(ref, s)
    ok = s.valid & np.isfinite(s.cov_m2[:, 2, 2])
    var = s.cov_m2[ok, 2, 2]
    shares = {
        name: float(np.mean(part[ok, 2, 2] / var))
        for name, part in (
            ("position", s.cov_position_m2),
            ("measurement", s.cov_measurement_m2),
            ("ssp", s.cov_ssp_m2),
        )
    }
    ratio = np.abs(err.vertical_m[ok]) / np.sqrt(var)
    edges = np.percentile(s.range_m[ok], [0.0, 100 / 3, 200 / 3, 100.0])
    by_range = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (s.range_m[ok] >= lo) & (s.range_m[ok] <= hi)
        by_range.append(
            {
                "range_m": [float(lo), float(hi)],
                "tvu_coverage": float(np.mean(ratio[sel] <= s44.VERTICAL_95_FACTOR)),
                "vertical_rms_m": float(np.sqrt(np.mean(err.vertical_m[ok][sel] ** 2))),
                "sigma_rms_m": float(np.sqrt(np.mean(var[sel]))),
            }
        )
    keys = [k for k in summary if "coverage" in k or "n_scored" in k]
    return {
        "scenario": scenario,
        "method": method,
        "seed": log.meta.get("seed"),
        "n_pings": len(log.pings),
        **{k: summary[k] for k in keys},
        "chart_vertical_nees": summary["chart_vertical_nees"],
        "chart_vertical_bias_m": summary["chart_vertical_bias_m"],
        "chart_vertical_rms_m": summary["chart_vertical_rms_m"],
        "depth_variance_share": shares,
        "tvu_coverage_by_range": by_range,
        "wall_s": time.perf_counter() - t0,
    }


def _pct(v) -> str:
    return "   -" if v is None or not math.isfinite(v) else f"{100.0 * v:5.1f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(PRESETS))
    parser.add_argument("--method", default="batch")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--cell", type=float, default=25.0, help="chart cell (m), default 25")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    rows = [calibrate(sc, args.method, args.seed, args.cell) for sc in args.scenarios]
    print(
        f"{'scenario':<26}{'sndg TVU':>9}{'THU':>7}{'ellipse':>8}{'cell TVU':>9}{'THU':>7}"
        f"{'NEES z':>8}{'var pos/meas/ssp':>19}{'s':>6}"
    )
    for r in rows:
        sh = r["depth_variance_share"]
        print(
            f"{r['scenario']:<26}{_pct(r['chart_sounding_tvu_coverage']):>9}"
            f"{_pct(r['chart_sounding_thu_coverage']):>7}"
            f"{_pct(r['chart_sounding_ellipse_coverage']):>8}"
            f"{_pct(r['chart_cell_tvu_coverage']):>9}{_pct(r['chart_cell_thu_coverage']):>7}"
            f"{r['chart_vertical_nees']:>8.2f}"
            f"{sh['position']:>7.2f}/{sh['measurement']:.2f}/{sh['ssp']:.2f}"
            f"{r['wall_s']:>6.0f}"
        )
        for b in r["tvu_coverage_by_range"]:
            lo, hi = b["range_m"]
            print(
                f"    range {lo:6.0f}-{hi:6.0f} m: TVU {_pct(b['tvu_coverage'])} %, "
                f"vertical RMS {b['vertical_rms_m']:.2f} m vs sigma RMS {b['sigma_rms_m']:.2f} m"
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
