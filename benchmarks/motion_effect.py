"""What the sonar's motion during the two-way travel costs, and what modelling it recovers.

For each scenario and seed, three batch smoothings (``smooth_batch``, default
configuration) of logs simulated from the same world, trajectory and noise
streams:

- ``static``: the sonar of format 1.0 (``FlsModel(motion_compensated=True,
  attitude_stabilized=True)``, bit for bit the simulator of before): it does
  not move between transmit and receive, angles in the level frame;
- ``modelled``: the sonar moves during each echo's travel and measures in its
  own frame (tilted ``--tilt-deg``, on a lever arm ``--lever-arm``), and the
  estimator models both (format 1.1: the receive position from the INS, two
  eigenrays, the angles turned into the level frame);
- ``ignored``: the same log as ``modelled`` with ``fls.motion_compensated = 1``
  set in its metadata, so that the estimator takes every echo from the
  transmit position (the attitude and mounting still converted): the bias.

Reported per run: position RMSE and final error (m), contact errors (east,
north, depth, m) and their σ, position and contact NEES; and over the seeds
of each scenario: the mean of each, the modelled/static ratio, and the mean
signed contact error (the bias) with its standard error.

With ``--fan``: the bottom fan alone. A noise-free sonar and INS on a
straight 2.5 m/s run over a flat seabed (the summer profile, sonar at 60 m,
seabed 210 m, fan to ``--fan-range`` m); the chart's soundings
(``chart.soundings`` at the true track) against the true seabed points, for
the static sonar, for the moving one read with its motion ignored, and for
the moving one with each return launched from its receive position (``pings.level_fan``).

Usage:  python benchmarks/motion_effect.py [--scenarios seed-4.1-nav-correction
        sab-transit-segment] [--seeds 5] [--tilt-deg -8] [--lever-arm 1.5 0 0.3]
        [--json out/motion_effect.json]
        python benchmarks/motion_effect.py --fan [--fan-range 1000]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from graphslam.backend.graph import SmootherConfig, smooth_batch
from graphslam.backend.metrics import metrics, nees
from graphslam.scenarios.config import load_scenario, scenario_with_overrides
from graphslam.scenarios.simulate import simulate_mission

CASES = ("static", "modelled", "ignored")


def simulate(name: str, seed: int, fls_changes: dict):
    """The scenario's log for ``seed`` with the FLS model changed (same world and noise)."""
    return scenario_with_overrides(name, {"sensors": {"fls": fls_changes}}).simulate(seed)


def ignoring_motion(log):
    """The log with its metadata saying the sonar compensated its motion (it did not)."""
    sensors = {name: dict(v) for name, v in log.sensors.items()}
    sensors["fls"]["motion_compensated"] = 1
    return dataclasses.replace(log, sensors=sensors)


def summarize(log, est) -> dict:
    m = metrics(log, est)
    tr = log.truth.track
    cols = ("east_m", "north_m", "depth_m")
    truth = np.stack([np.interp(est.time_s, tr.time_s, getattr(tr, c)) for c in cols], axis=1)
    c = log.truth.contacts
    index = {int(cid): i for i, cid in enumerate(c.contact_id)}
    errors, sigmas, contact_nees, ids = [], [], [], []
    for j, cid in enumerate(est.contact_id):
        i = index.get(int(cid))
        if i is None:
            continue
        ids.append(int(cid))
        err = est.contact_m[j] - [c.east_m[i], c.north_m[i], c.depth_m[i]]
        errors.append(err.tolist())
        sigmas.append(np.sqrt(np.diag(est.contact_cov_m2[j])).tolist())
        contact_nees.append(float(nees(err[None], est.contact_cov_m2[j][None])[0]))
    pos_nees = nees(est.position_m - truth, est.position_cov_m2)
    final_err = est.position_m[-1] - truth[-1]
    return {
        "position_rmse_m": m["position_rmse_m"],
        "position_final_error_m": final_err.tolist(),
        "position_final_sigma_m": np.sqrt(np.diag(est.position_cov_m2[-1])).tolist(),
        "position_anees": float(np.mean(pos_nees) / 3.0),
        "contact_id": ids,
        "contact_error_m": errors,
        "contact_sigma_m": sigmas,
        "contact_anees": float(np.mean(contact_nees) / 3.0) if contact_nees else float("nan"),
        "contact_rmse_m": float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))
        if errors
        else float("nan"),
    }


def one_seed(name: str, seed: int, fls_moving: dict) -> dict:
    static = simulate(name, seed, {"motion_compensated": True, "attitude_stabilized": True})
    moving = simulate(name, seed, fls_moving)
    logs = {"static": static, "modelled": moving, "ignored": ignoring_motion(moving)}
    out = {"scenario": name, "seed": seed}
    for case, log in logs.items():
        t0 = time.perf_counter()
        est = smooth_batch(log, SmootherConfig())
        out[case] = summarize(log, est) | {"run_s": time.perf_counter() - t0}
        print(f"  {name} seed {seed} {case}: position RMSE {out[case]['position_rmse_m']:.3f} m, "
              f"contact RMSE {out[case]['contact_rmse_m']:.3f} m", flush=True)  # fmt: skip
    return out


def table(runs: list[dict]) -> str:
    lines = []
    for name in dict.fromkeys(r["scenario"] for r in runs):
        mine = [r for r in runs if r["scenario"] == name]
        lines.append(f"{name} ({len(mine)} seeds: {', '.join(str(r['seed']) for r in mine)})")
        lines.append(
            f"  {'case':<9} {'pos RMSE':>9} {'final |e|':>9} {'pos ANEES':>9} {'ct RMSE':>8} "
            f"{'ct ANEES':>8}   mean contact error (E, N, D) ± s.e. (m)"
        )
        for case in CASES:
            rows = [r[case] for r in mine]
            errs = np.array([e for r in rows for e in r["contact_error_m"]])
            mean = errs.mean(axis=0) if errs.size else np.full(3, np.nan)
            se = errs.std(axis=0, ddof=1) / np.sqrt(len(errs)) if len(errs) > 1 else np.full(3, 0)
            final = np.mean([np.linalg.norm(r["position_final_error_m"]) for r in rows])
            lines.append(
                f"  {case:<9} {np.mean([r['position_rmse_m'] for r in rows]):9.3f} {final:9.3f} "
                f"{np.mean([r['position_anees'] for r in rows]):9.2f} "
                f"{np.mean([r['contact_rmse_m'] for r in rows]):8.3f} "
                f"{np.mean([r['contact_anees'] for r in rows]):8.2f}   "
                + ", ".join(f"{m:+.2f}±{s:.2f}" for m, s in zip(mean, se, strict=True))
            )
        # Paired by contact (same world, track and noise draws): the change each case makes.
        for a, b in (("modelled", "static"), ("ignored", "modelled")):
            diffs = []
            for r in mine:  # by true contact id: the contacts both cases found
                other = dict(zip(r[b]["contact_id"], r[b]["contact_error_m"], strict=True))
                for cid, e in zip(r[a]["contact_id"], r[a]["contact_error_m"], strict=True):
                    if cid in other:
                        diffs.append(np.subtract(e, other[cid]))
            d = np.array(diffs).reshape(-1, 3)
            if len(d) > 1:
                se = d.std(axis=0, ddof=1) / np.sqrt(len(d))
                lines.append(
                    f"  {a} - {b} contact error, paired ({len(d)} contacts): "
                    + ", ".join(f"{m:+.2f}±{e:.2f}" for m, e in zip(d.mean(0), se, strict=True))
                )
            dp = [np.subtract(r[a]["position_final_error_m"], r[b]["position_final_error_m"])
                  for r in mine]  # fmt: skip
            lines.append(f"  {a} - {b} final position error (E, N, D): "
                         + ", ".join(f"{m:+.2f}" for m in np.mean(dp, axis=0)))  # fmt: skip
        for what in ("position_rmse_m", "contact_rmse_m"):
            ratio = np.mean([r["modelled"][what] for r in mine]) / np.mean(
                [r["static"][what] for r in mine]
            )
            lines.append(f"  modelled / static {what}: {ratio:.3f}")
    return "\n".join(lines)


def fan_effect(max_range_m: float, tilt_deg: float, lever_arm) -> str:
    """Soundings' errors of a noise-free run: static / motion ignored / modelled."""
    from graphslam.acoustics import SoundSpeedProfile
    from graphslam.backend import chart
    from graphslam.backend.metrics import truth_estimate
    from graphslam.scenarios.sensors import FlsModel, InsModel
    from graphslam.scenarios.trajectory import straight
    from graphslam.scenarios.world import UniformWorld

    summer = SoundSpeedProfile(
        depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
        speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
    )
    base = dict(sigma_time_s=0.0, sigma_elevation_rad=0.0, sigma_bearing_rad=0.0,
                max_range_m=max_range_m, fan_n_bearings=9, fan_n_ranges=16,
                false_alarm_rate_per_ping=0.0, sector_rad=float(np.radians(90.0)))  # fmt: skip
    ins = InsModel(sigma_velocity_mps=0.0, bias_random_walk_mps_per_sqrt_s=0.0,
                   sigma_heading_rad=0.0, sigma_pitch_rad=0.0, sigma_roll_rad=0.0)  # fmt: skip
    world = UniformWorld(profile=summer, seabed_m=210.0)
    track = straight(duration_s=9.0, heading_rad=np.radians(30.0), depth_m=60.0, speed_mps=2.5)
    moving_fls = base | {"mount_tilt_rad": float(np.radians(tilt_deg)),
                         "lever_arm_forward_m": lever_arm[0], "lever_arm_starboard_m": lever_arm[1],
                         "lever_arm_down_m": lever_arm[2]}  # fmt: skip
    logs = {
        "static": simulate_mission(
            world, track, ins=ins, rng=np.random.default_rng(3),
            fls=FlsModel(**base, motion_compensated=True, attitude_stabilized=True),
        ),
        "corrected": simulate_mission(world, track, ins=ins, rng=np.random.default_rng(3),
                                      fls=FlsModel(**moving_fls)),  # fmt: skip
    }
    logs["ignored"] = ignoring_motion(logs["corrected"])
    sensors_sigmas = {"sigma_time_s": 2e-4, "sigma_elevation_rad": 0.005,
                      "sigma_bearing_rad": 0.005}  # fmt: skip
    lines = [f"fan to {max_range_m:.0f} m, 2.5 m/s, noise-free; sounding errors vs the true seabed "
             "(m): max / RMS"]  # fmt: skip
    for case in ("static", "ignored", "corrected"):
        log = logs[case]
        sensors = {name: dict(v) for name, v in log.sensors.items()}
        sensors["fls"].update(sensors_sigmas)
        log = dataclasses.replace(log, sensors=sensors)
        s = chart.soundings(log.without_truth(), truth_estimate(log))
        err = chart.sounding_errors(log, s)
        h, v = err.horizontal_m, err.vertical_m
        lines.append(
            f"  {case:<9} horizontal {np.nanmax(h):6.3f} / {np.sqrt(np.nanmean(h**2)):6.3f}   "
            f"vertical {np.nanmax(np.abs(v)):6.3f} / {np.sqrt(np.nanmean(v**2)):6.3f}   "
            f"({np.count_nonzero(np.isfinite(v))} soundings)"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+",
                    default=["seed-4.1-nav-correction", "sab-transit-segment"])  # fmt: skip
    ap.add_argument("--seeds", type=int, default=5, help="the scenario's own seed, then 101, ...")
    ap.add_argument("--seed-list", type=int, nargs="+", help="these seeds instead")
    ap.add_argument("--tilt-deg", type=float, default=-8.0, help="sonar tilt (negative: down)")
    ap.add_argument("--lever-arm", type=float, nargs=3, default=(1.5, 0.0, 0.3),
                    metavar=("FWD", "STBD", "DOWN"))  # fmt: skip
    ap.add_argument("--json", default="out/motion_effect.json")
    ap.add_argument("--fan", action="store_true", help="the bottom fan's soundings only")
    ap.add_argument("--fan-range", type=float, default=1000.0)
    args = ap.parse_args()
    if args.fan:
        print(fan_effect(args.fan_range, args.tilt_deg, args.lever_arm))
        return
    fls_moving = {
        "mount_tilt_rad": float(np.radians(args.tilt_deg)),
        "lever_arm_forward_m": args.lever_arm[0],
        "lever_arm_starboard_m": args.lever_arm[1],
        "lever_arm_down_m": args.lever_arm[2],
    }
    runs = []
    t0 = time.perf_counter()
    for name in args.scenarios:
        seeds = args.seed_list or [
            load_scenario(name).default_seed, *range(101, 100 + args.seeds)
        ]
        for seed in seeds:
            runs.append(one_seed(name, seed, fls_moving))
    text = table(runs)
    print(text)
    print(f"{time.perf_counter() - t0:.0f} s")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"options": vars(args) | {"fls_moving": fls_moving}, "runs": runs,
                               "table": text}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
