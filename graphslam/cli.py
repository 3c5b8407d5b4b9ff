"""The ``graphslam`` command line: eigenrays from a cast file, and the seed's mismatch demo.

A thin shell over the library for people at a terminal: it parses
arguments, calls :mod:`graphslam.acoustics` and :mod:`graphslam.studies`,
and prints the results (a table or JSON) on stdout. Bad input (a missing
or unreadable file, a depth outside the profile, a negative range, a
section the file does not have, ...) is reported as one line
``graphslam: error: <message>`` on stderr with exit status 2, like an
argparse usage error; log messages go to stderr (WARNING by default, INFO
with ``-v``). Nothing here computes physics: eigenrays, inversion and the
mismatch study live in the library, figures in :mod:`graphslam.plots`.

Examples
--------
>>> main(["eigenray", "--ssp", "missing.csv", "--source-depth", "60",
...       "--range", "1852", "--target-depth", "207.6"])
2
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from graphslam import __version__

log = logging.getLogger(__name__)

PROG = "graphslam"


# -- helpers -------------------------------------------------------------------


def _finite(value: float) -> float | None:
    """A float for JSON: None for NaN or infinity (strict JSON has no NaN)."""
    value = float(value)
    return value if math.isfinite(value) else None


def _fmt(value: float, spec: str = ".2f", unit: str = " m") -> str:
    return f"{value:{spec}}{unit}" if math.isfinite(value) else "n/a"


@contextlib.contextmanager
def _stderr_logging(verbose: int) -> Iterator[None]:
    """Log records of every logger to the current stderr while the command runs.

    A handler of our own (removed afterwards) rather than
    ``logging.basicConfig``: the latter does nothing once any handler exists
    and would leave state behind for the next call of :func:`main`.
    """
    level = logging.INFO if verbose else logging.WARNING
    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(level)
    handler.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(level)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)


def _error_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


# -- eigenray ------------------------------------------------------------------


def _eigenray_records(rays, source: str) -> list[dict]:
    return [
        {
            "branch": ray.branch,
            "kind": ray.kind,
            "travel_time_s": ray.travel_time_s,
            "two_way_time_s": 2.0 * ray.travel_time_s,
            "launch_elevation_deg": math.degrees(ray.launch_elevation_rad),
            "arrival_elevation_deg": math.degrees(ray.arrival_elevation_rad),
            "ray_parameter": ray.ray_parameter,
            "n_turns": ray.n_turns,
            "profile_source": source,
        }
        for ray in rays
    ]


def _cmd_eigenray(args: argparse.Namespace) -> int:
    from graphslam.acoustics.casts import read_cast
    from graphslam.acoustics.eigenray import eigenrays

    if not (math.isfinite(args.range) and args.range > 0.0):
        raise ValueError(f"--range {args.range} m must be a finite, positive horizontal range")
    casts = read_cast(args.ssp)
    if not 0 <= args.section < len(casts):
        raise ValueError(
            f"{args.ssp}: --section {args.section} does not exist; the file holds "
            f"{len(casts)} section(s), numbered 0 to {len(casts) - 1}"
        )
    cast = casts[args.section]
    ssp = cast.profile
    source = cast.source or ssp.source or str(args.ssp)
    log.info(
        "%s: %d nodes, %.2f to %.2f m (%s)",
        source,
        ssp.n_nodes,
        ssp.top_m,
        ssp.bottom_m,
        cast.instrument,
    )
    rays = eigenrays(
        ssp,
        source_depth_m=args.source_depth,
        target_depth_m=args.target_depth,
        range_m=args.range,
        bottom_depth_m=args.bottom_depth,
    )
    if args.json:
        print(json.dumps(_eigenray_records(rays, source), indent=2, allow_nan=False))
        return 0
    print(
        f"profile: {source} ({cast.instrument}), {ssp.top_m:.2f} to {ssp.bottom_m:.2f} m, "
        f"{ssp.n_nodes} nodes"
    )
    print(
        f"source {args.source_depth:g} m, target {args.target_depth:g} m at range "
        f"{args.range:g} m" + (f", bottom {args.bottom_depth:g} m" if args.bottom_depth else "")
    )
    if not rays:
        print("no eigenray (shadow zone)")
        return 0
    header = (
        f"{'branch':<8}{'kind':<15}{'one-way (s)':>13}{'two-way (s)':>13}"
        f"{'launch (deg)':>14}{'arrival (deg)':>15}"
    )
    print(header)
    for ray in rays:
        print(
            f"{ray.branch:<8}{ray.kind:<15}{ray.travel_time_s:>13.6f}"
            f"{2.0 * ray.travel_time_s:>13.6f}{math.degrees(ray.launch_elevation_rad):>14.4f}"
            f"{math.degrees(ray.arrival_elevation_rad):>15.4f}"
        )
    return 0


# -- demo-mismatch -------------------------------------------------------------


def _nan_stat(stat, result) -> float:
    err = np.abs(result.fan_depth_error_m)
    return float(stat(err)) if np.isfinite(err).any() else math.nan


def _mismatch_document(result) -> dict:
    cfg = result.config
    return {
        "source_depth_m": cfg.source_depth_m,
        "bottom_intercept_m": cfg.bottom_intercept_m,
        "bottom_slope": cfg.bottom_slope,
        "target_range_m": result.target_range_m,
        "true_profile": result.true_profile.source,
        "outdated_profile": result.outdated_profile.source,
        "n_launched": int(cfg.launch_elevation_rad.size),
        "n_returns": int(result.two_way_time_s.size),
        "true_depth_m": result.true_depth_at_target_m,
        "perceived_depth_m": _finite(result.perceived_depth_at_target_m),
        "fan_depth_error_median_abs_m": _finite(_nan_stat(np.nanmedian, result)),
        "fan_depth_error_max_abs_m": _finite(_nan_stat(np.nanmax, result)),
        "eigenrays": [
            {
                "branch": ray.branch,
                "kind": ray.kind,
                "launch_elevation_deg": math.degrees(ray.launch_elevation_rad),
                "travel_time_s": ray.travel_time_s,
                "two_way_time_s": 2.0 * ray.travel_time_s,
                "perceived_range_m": _finite(r),
                "perceived_depth_m": _finite(z),
            }
            for ray, r, z in zip(
                result.eigenrays,
                result.eigenray_perceived_range_m,
                result.eigenray_perceived_depth_m,
                strict=True,
            )
        ],
        "returns": [
            {
                "launch_elevation_deg": math.degrees(theta),
                "two_way_time_s": float(tau),
                "hit_range_m": float(r),
                "hit_depth_m": float(z),
                "perceived_range_m": _finite(pr),
                "perceived_depth_m": _finite(pz),
            }
            for theta, tau, r, z, pr, pz in zip(
                result.launch_elevation_rad,
                result.two_way_time_s,
                result.hit_range_m,
                result.hit_depth_m,
                result.perceived_range_m,
                result.perceived_depth_m,
                strict=True,
            )
        ],
    }


def _write_mismatch_files(result, document: dict, out: Path) -> dict[str, str]:
    from matplotlib.figure import Figure

    from graphslam.plots.rays import plot_mismatch

    out.mkdir(parents=True, exist_ok=True)
    # A bare Figure, not pyplot: no backend is chosen and nothing stays open.
    fig = Figure(figsize=(8.0, 8.0), layout="constrained")
    plot_mismatch(result, axes=fig.subplots(2, 1, sharex=True))
    png = out / "mismatch.png"
    fig.savefig(png, dpi=120)
    path_json = out / "mismatch.json"
    path_json.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
    return {"figure": str(png), "numbers": str(path_json)}


def _cmd_demo_mismatch(args: argparse.Namespace) -> int:
    from graphslam.studies.mismatch import MismatchConfig, run_mismatch

    config = (
        MismatchConfig()
        if args.source_depth is None
        else MismatchConfig(source_depth_m=args.source_depth)
    )
    result = run_mismatch(config)
    document = _mismatch_document(result)
    files = _write_mismatch_files(result, document, Path(args.out)) if args.out else {}
    if args.json:
        print(json.dumps(document | {"files": files}, indent=2, allow_nan=False))
        return 0
    where = f"{result.target_range_m:g} m ahead"
    print("SSP mismatch at the shelf break (seed section 3.3, Fig. 8)")
    print(f"  sonar depth        {config.source_depth_m:g} m")
    print(f"  true SSP           {result.true_profile.source}")
    print(f"  outdated SSP       {result.outdated_profile.source}")
    print(
        f"  seabed             {config.bottom_intercept_m:g} - {config.bottom_slope:g} r m; "
        f"{document['n_returns']} of {document['n_launched']} launched rays reach it"
    )
    print(f"  true depth {where}:      {_fmt(result.true_depth_at_target_m)}")
    if math.isfinite(result.perceived_depth_at_target_m):
        print(f"  perceived depth {where}: {_fmt(result.perceived_depth_at_target_m)}")
    else:
        farthest = float(np.nanmax(result.perceived_range_m, initial=-np.inf))
        print(
            f"  perceived depth {where}: n/a (the perceived bottom does not reach it; "
            f"farthest perceived return at {_fmt(farthest, '.1f')})"
        )
    print(
        f"  single-ping chart error over the fan (perceived - true seabed): median "
        f"{_fmt(_nan_stat(np.nanmedian, result))}, worst {_fmt(_nan_stat(np.nanmax, result))}"
    )
    if not result.eigenrays:
        print(f"  no eigenray to the seabed {where} (shadow zone)")
    for ray, r, z in zip(
        result.eigenrays,
        result.eigenray_perceived_range_m,
        result.eigenray_perceived_depth_m,
        strict=True,
    ):
        seen = (
            f"perceived at range {_fmt(r, '.1f')}, depth {_fmt(z)}"
            if math.isfinite(z)
            else "perceived: none (the ray leaves the outdated profile)"
        )
        print(
            f"  eigenray {ray.branch:<6} launch {math.degrees(ray.launch_elevation_rad):+8.3f} deg"
            f"  two-way {2.0 * ray.travel_time_s:.6f} s  {seen}"
        )
    for label, path in files.items():
        print(f"wrote {label}: {path}")
    return 0


# -- scenarios -------------------------------------------------------------------


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from graphslam.scenarios.config import list_presets

    presets = list_presets()
    width = max(len(name) for name, _ in presets)
    for name, description in presets:
        print(f"{name:<{width}}  {description}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from graphslam.missionlog import write_log
    from graphslam.scenarios.config import load_scenario
    from graphslam.studies.progress import stage

    scenario = load_scenario(args.scenario)
    # Checked before the work: the folders are made, a folder is not a file name.
    for flag, target in (("--out", args.out), ("--figure", args.figure)):
        if target is None:
            continue
        if Path(target).is_dir():
            raise ValueError(f"{flag} {target}: is a folder; give the file to write")
        Path(target).parent.mkdir(parents=True, exist_ok=True)
    with stage(_progress, "simulate"):
        log = scenario.simulate(seed=args.seed)
    path = write_log(log, args.out)
    n_ping = len(log.pings)
    duration = float(log.ins.time_s[-1] - log.ins.time_s[0]) if len(log.ins) else 0.0
    print(
        f"scenario {scenario.name} (seed {log.meta['seed']}): {duration:.0f} s, "
        f"{n_ping} pings, {len(log.detections)} detections, {len(log.fan)} fan cells, "
        f"{len(log.truth.contacts)} contacts, {len(log.casts)} historical casts"
    )
    print(f"wrote mission log: {path}")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from graphslam.plots.mission import plot_mission

        ax = plot_mission(log)
        ax.figure.savefig(args.figure, dpi=120, bbox_inches="tight")
        plt.close(ax.figure)
        print(f"wrote figure: {args.figure}")
    return 0


def _cmd_world_figures(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graphslam.plots.world import plot_seabed, plot_transit_profiles, plot_transit_section
    from graphslam.scenarios.blake_plateau import BlakePlateauWorld
    from graphslam.scenarios.transit import SabTransitWorld

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    transit = SabTransitWorld.build(np.random.default_rng(args.seed))
    blake = BlakePlateauWorld.build(np.random.default_rng(args.seed))
    figures = {
        "transit_section.png": (lambda ax: plot_transit_section(transit, ax=ax), (11, 4.5)),
        "transit_profiles.png": (lambda ax: plot_transit_profiles(transit, ax=ax), (6, 6)),
        "blake_plateau_seabed.png": (lambda ax: plot_seabed(blake, ax=ax), (7, 6)),
    }
    for name, (draw, size) in figures.items():
        fig, ax = plt.subplots(figsize=size)
        draw(ax)
        fig.savefig(out / name, dpi=120, bbox_inches="tight")
        plt.close(fig)
        print(f"wrote figure: {out / name}")
    return 0


# -- estimation -------------------------------------------------------------------

DEFAULT_SCENARIO = "seed-4.1-nav-correction"


def _progress(total: int | None, description: str, unit: str = "ping"):
    """A tqdm bar on a terminal, otherwise one plain line a minute (graphslam.studies.progress)."""
    from graphslam.studies.progress import progress_factory

    return progress_factory()(total, description, unit)


def _claim(args: argparse.Namespace, kind: str, **options):
    """The ``--out`` folder, checked and locked before any work (graphslam.studies.outputs)."""
    from graphslam.studies.outputs import claim_out_dir

    return claim_out_dir(
        args.out, kind=kind, command=f"{PROG} {args.command}", force=args.force, **options
    )


def _methods(args: argparse.Namespace) -> list[str]:
    from graphslam.studies.run import METHODS

    methods = [m.strip() for m in args.method.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"--method: unknown method '{unknown[0]}' (methods: {', '.join(METHODS)})")
    return methods


def _estimate_and_report(log, args, methods: list[str], context: dict) -> int:
    from graphslam.studies.run import run_methods, summary

    result = run_methods(
        log,
        methods,
        args.out,
        progress_factory=_progress,
        chart_crs=args.chart_crs,
        export=args.export,
        context=context,
    )
    print(summary(result))
    return 0


def _command_line(args: argparse.Namespace) -> str:
    import shlex

    return shlex.join([PROG, *getattr(args, "argv", [args.command])])


def _cmd_run(args: argparse.Namespace) -> int:
    import time

    from graphslam.missionlog import write_log
    from graphslam.scenarios.config import load_scenario
    from graphslam.studies.progress import stage

    methods = _methods(args)
    with _claim(args, "run"):
        scenario = load_scenario(args.scenario)
        t0 = time.perf_counter()
        with stage(_progress, "simulate"):
            log = scenario.simulate(seed=args.seed)
        simulate_s = time.perf_counter() - t0
        path = write_log(log, Path(args.out) / "mission.nc")
        print(
            f"scenario {scenario.name} (seed {log.meta['seed']}): {len(log.pings)} pings, "
            f"{len(log.detections)} detections; log: {path}"
        )
        context = {"command": _command_line(args), "log": str(path),
                   "timings": {"simulate": simulate_s}}
        return _estimate_and_report(log, args, methods, context)


def _cmd_smooth(args: argparse.Namespace) -> int:
    from graphslam.missionlog import read_log

    if args.journal is not None and not args.online:
        raise ValueError("--journal DIR journals the online solver: add --online")
    if args.resume and args.journal is None:
        raise ValueError("--resume continues a journaled run: add --journal DIR")
    methods = ["isam2"] if args.online else _methods(args)
    with _claim(args, "smooth", resume=args.resume):
        log = read_log(args.log, with_truth=args.truth)
        context = {"command": _command_line(args), "log": str(args.log)}
        if args.online:
            return _smooth_online(log, args, context)
        return _estimate_and_report(log, args, methods, context)


def _smooth_online(log, args, context: dict) -> int:
    """The online iSAM2 alone, journaled to (and resumable from) ``--journal DIR``."""
    from graphslam.backend.graph import smooth_online
    from graphslam.studies.run import run_methods, summary

    def online(log, config, progress):
        return smooth_online(
            log, config, progress=progress, journal=args.journal, resume=args.resume
        )

    result = run_methods(
        log,
        ["isam2"],
        args.out,
        progress_factory=_progress,
        runners={"isam2": online},
        chart_crs=args.chart_crs,
        export=args.export,
        context=context,
    )
    info = result.estimates["isam2"].info
    if "journal" in info:
        j = info["journal"]
        print(
            f"journal {j['path']}: {j['replayed_pings']} pings replayed, "
            f"{j['appended_pings']} appended"
            + (f", {j['torn_bytes_dropped']} torn bytes dropped" if j["torn_bytes_dropped"] else "")
        )
    for rec in info.get("recoveries", []):
        print(f"solver recovery at ping {rec['ping']}: {rec['remedy']} ({rec['error']})")
    print(summary(result))
    return 0


# -- export ------------------------------------------------------------------------


def _cmd_export(args: argparse.Namespace) -> int:
    from graphslam.backend.export import export_chart

    wanted = {
        "bag": args.bag,
        "geotiff": args.geotiff,
        "soundings": args.soundings,
        "contacts": args.contacts,
    }
    if not any(wanted.values()):
        raise ValueError(
            f"{args.chart}: nothing to write: give at least one of --bag, --geotiff, "
            f"--soundings, --contacts"
        )
    for label, path in export_chart(args.chart, **wanted).items():
        print(f"wrote {label}: {path}")
    return 0


def _add_force_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--force",
        action="store_true",
        help=f"{what} (never one another process is writing; docs/outputs.md)",
    )


def _add_chart_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--export",
        action="store_true",
        help="also write each chart as BAG, Cloud-Optimized GeoTIFF, soundings CSV and "
        "contacts GeoJSON (docs/chart.md)",
    )
    parser.add_argument(
        "--chart-crs",
        default="utm",
        metavar="CRS",
        help="projected CRS of the charts: 'utm' (the zone of the log's origin, default) "
        "or e.g. EPSG:32618",
    )


# -- import ------------------------------------------------------------------------


def _cmd_import_csv(args: argparse.Namespace) -> int:
    from graphslam.missionlog.bundle import import_bundle, write_template

    if args.template is not None:
        if args.bundle is not None or args.out is not None:
            raise ValueError("import csv --template DIR writes a template: give no bundle or --out")
        print(f"wrote an empty CSV bundle: {write_template(args.template)}")
        return 0
    if args.bundle is None or args.out is None:
        raise ValueError("import csv: give the bundle folder DIR, or --template DIR, and --out LOG")
    _report_import(import_bundle(args.bundle, args.out))
    return 0


def _cmd_import_rosbag(args: argparse.Namespace) -> int:
    from graphslam.missionlog.rosbag import import_rosbag

    _report_import(import_rosbag(args.bag, args.map, args.out))
    return 0


def _report_import(path: Path) -> None:
    from graphslam.missionlog import read_log

    log_ = read_log(path)
    sizes = ", ".join(f"{len(table)} {name}" for name, table in log_.tables().items())
    print(f"wrote mission log: {path} ({sizes})")


# -- study -------------------------------------------------------------------------


def _cmd_study(args: argparse.Namespace) -> int:
    from graphslam.studies.outputs import check_out_path
    from graphslam.studies.study import load_study, run_study

    if args.jobs == 0 or args.jobs < -1:
        raise ValueError(f"--jobs {args.jobs}: give a positive number of workers, or -1 for all")
    check_out_path(args.out)  # before the study file is read and its scenarios checked
    config = load_study(args.config)
    with _claim(args, "study", study=config.name):
        result = run_study(
            config,
            args.out,
            n_jobs=args.jobs,
            scheduler=args.scheduler,
            progress=_progress,
        )
    print(
        f"study {config.name}: {len(result.executed)} runs executed, "
        f"{len(result.skipped)} already done"
    )
    print(Path(result.files["summary_md"]).read_text(encoding="utf-8").rstrip())
    for label, path in result.files.items():
        print(f"wrote {label}: {path}")
    return 0


# -- parser and entry point ----------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    verbose = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: a -v before the subcommand is not reset by the subparser's default.
    verbose.add_argument(
        "-v", "--verbose", action="count", default=argparse.SUPPRESS, help="log at INFO level"
    )
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Factor-graph underwater navigation with ray-traced acoustics.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="log at INFO level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    eig = sub.add_parser(
        "eigenray",
        parents=[verbose],
        help="every reflection-free eigenray from a sonar to a target through a cast",
        description="Read a sound speed cast and print every reflection-free eigenray "
        "from the source to the target (one-way times; elevations positive up).",
    )
    eig.add_argument(
        "--ssp", required=True, metavar="FILE", help="cast file (any supported format)"
    )
    eig.add_argument(
        "--section", type=int, default=0, metavar="N", help="cast index in the file (default 0)"
    )
    eig.add_argument(
        "--source-depth", type=float, required=True, metavar="M", help="sonar depth (m)"
    )
    eig.add_argument("--range", type=float, required=True, metavar="M", help="horizontal range (m)")
    eig.add_argument(
        "--target-depth", type=float, required=True, metavar="M", help="target depth (m)"
    )
    eig.add_argument(
        "--bottom-depth",
        type=float,
        default=None,
        metavar="M",
        help="seabed depth (m): rays may not go deeper (default: the cast's last node)",
    )
    eig.add_argument("--json", action="store_true", help="print JSON instead of a table")
    eig.set_defaults(func=_cmd_eigenray)

    demo = sub.add_parser(
        "demo-mismatch",
        parents=[verbose],
        help="the seed's SSP-mismatch demonstration (section 3.3, Fig. 8)",
        description="Trace a sonar fan to a sloping seabed through the shelf-break profile "
        "and invert the returns with the outdated offshore profile.",
    )
    demo.add_argument(
        "--out", default=None, metavar="DIR", help="write mismatch.png and mismatch.json here"
    )
    demo.add_argument(
        "--source-depth", type=float, default=None, metavar="M", help="sonar depth (m, default 60)"
    )
    demo.add_argument("--json", action="store_true", help="print the numbers as JSON")
    demo.set_defaults(func=_cmd_demo_mismatch)

    scen = sub.add_parser("scenarios", parents=[verbose], help="list the shipped scenario presets")
    scen.set_defaults(func=_cmd_scenarios)

    sim = sub.add_parser(
        "simulate",
        parents=[verbose],
        help="simulate a scenario (preset name or TOML file) into a mission log",
        description="Simulate a scenario and write its mission log (NetCDF-4). "
        "The same scenario and seed give the same file, byte for byte.",
    )
    sim.add_argument("scenario", metavar="SCENARIO", help="preset name or path to a TOML file")
    sim.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="random seed (default: the scenario's own)",
    )
    sim.add_argument("--out", required=True, metavar="LOG", help="mission log file to write")
    sim.add_argument(
        "--figure",
        default=None,
        metavar="PNG",
        help="also draw the tracks, contacts and sonar coverage",
    )
    sim.set_defaults(func=_cmd_simulate)

    wfig = sub.add_parser(
        "world-figures",
        parents=[verbose],
        help="draw the transit's SSP section and profiles (seed Figs. 6-7) and the CRM seabed",
    )
    wfig.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG files")
    wfig.add_argument("--seed", type=int, default=0, metavar="N", help="world seed (default 0)")
    wfig.set_defaults(func=_cmd_world_figures)

    from graphslam.baselines.contract import methods_help as _methods_help

    methods_help = f"comma-separated method names ({_methods_help()}); default: %(default)s"
    run = sub.add_parser(
        "run",
        parents=[verbose],
        help="simulate a scenario, run the estimators, write products, figures and metrics",
    )
    run.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        metavar="SCENARIO",
        help=f"preset name or TOML file (default {DEFAULT_SCENARIO})",
    )
    run.add_argument("--method", default="dead-reckoning,isam2,batch", help=methods_help)
    run.add_argument("--seed", type=int, default=None, metavar="N")
    run.add_argument("--out", required=True, metavar="DIR")
    _add_force_option(run, "overwrite a finished run in DIR")
    _add_chart_options(run)
    run.set_defaults(func=_cmd_run)

    smooth = sub.add_parser(
        "smooth", parents=[verbose], help="run the estimators on a recorded mission log"
    )
    smooth.add_argument("log", metavar="LOG", help="mission log (NetCDF-4)")
    smooth.add_argument("--method", default="dead-reckoning,isam2,batch", help=methods_help)
    smooth.add_argument("--out", required=True, metavar="DIR")
    smooth.add_argument(
        "--truth", action="store_true", help="read the log's truth too and write metrics.json"
    )
    smooth.add_argument(
        "--online",
        action="store_true",
        help="run only the online iSAM2 smoother (--method is ignored)",
    )
    smooth.add_argument(
        "--journal",
        default=None,
        metavar="DIR",
        help="with --online: journal every ping's measurements durably to DIR before use",
    )
    smooth.add_argument(
        "--resume",
        action="store_true",
        help="with --journal: replay DIR's journal (after a crash or kill) and carry on",
    )
    _add_force_option(smooth, "overwrite a finished run in DIR")
    _add_chart_options(smooth)
    smooth.set_defaults(func=_cmd_smooth)

    exp = sub.add_parser(
        "export",
        parents=[verbose],
        help="write a chart (<method>_chart.nc) as BAG, GeoTIFF, soundings CSV, GeoJSON",
        description="Write the deliverables of a georeferenced chart written by 'run' or "
        "'smooth': a BAG (elevation and uncertainty), a Cloud-Optimized GeoTIFF, the "
        "soundings as CSV and the contacts as GeoJSON (docs/chart.md).",
    )
    exp.add_argument("chart", metavar="CHART", help="chart NetCDF (<method>_chart.nc)")
    exp.add_argument("--bag", default=None, metavar="OUT.bag", help="BAG file to write")
    exp.add_argument("--geotiff", default=None, metavar="OUT.tif", help="COG file to write")
    exp.add_argument("--soundings", default=None, metavar="OUT.csv", help="soundings CSV")
    exp.add_argument("--contacts", default=None, metavar="OUT.geojson", help="contacts GeoJSON")
    exp.set_defaults(func=_cmd_export)

    imp = sub.add_parser(
        "import",
        parents=[verbose],
        help="convert recorded data (CSV bundle, ROS bag) into a mission log",
        description="Convert a recorded mission into a mission log (docs/import.md).",
    )
    imp_sub = imp.add_subparsers(dest="source", metavar="SOURCE", required=True)
    imp_csv = imp_sub.add_parser(
        "csv",
        parents=[verbose],
        help="a folder of CSV tables plus mission.toml",
        description="Read a CSV bundle (one CSV per table, mission.toml of metadata; "
        "docs/import.md) and write it as a mission log, or write an empty template.",
    )
    imp_csv.add_argument("bundle", nargs="?", default=None, metavar="DIR", help="bundle folder")
    imp_csv.add_argument("--out", default=None, metavar="LOG", help="mission log file to write")
    imp_csv.add_argument(
        "--template", default=None, metavar="DIR", help="write an empty, commented bundle here"
    )
    imp_csv.set_defaults(func=_cmd_import_csv)
    imp_bag = imp_sub.add_parser(
        "rosbag",
        parents=[verbose],
        help="a ROS 1 .bag or ROS 2 bag folder, with a map of its topics (no ROS needed)",
        description="Read a ROS 1 or ROS 2 bag with the topics named in a map file "
        "(TOML; docs/import.md) and write the mission log.",
    )
    imp_bag.add_argument("bag", metavar="BAG", help="ROS 1 .bag file or ROS 2 bag folder")
    imp_bag.add_argument(
        "--map", required=True, metavar="MAP.toml", help="which topic feeds which table"
    )
    imp_bag.add_argument("--out", required=True, metavar="LOG", help="mission log file to write")
    imp_bag.set_defaults(func=_cmd_import_rosbag)

    study = sub.add_parser(
        "study",
        parents=[verbose],
        help="Monte-Carlo comparison: methods x scenarios x seeds, NetCDF results, summary table",
        description="Run a study file (TOML; examples in studies/): every method on every "
        "scenario for each Monte-Carlo seed. Runs already in OUT/runs are skipped.",
    )
    study.add_argument("config", metavar="CONFIG", help="study file (TOML)")
    study.add_argument("--out", required=True, metavar="DIR")
    study.add_argument(
        "--jobs", type=int, default=-1, metavar="N", help="local workers (default -1: all cores)"
    )
    study.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDR",
        help="Dask distributed scheduler (tcp://host:port): run on that cluster instead",
    )
    _add_force_option(study, "use DIR even if it holds a run or a different study")
    study.set_defaults(func=_cmd_study)
    return parser


def _out_is_a_file(argv: list[str]) -> str | None:
    """The error for a ``run``/``smooth``/``study`` ``--out`` that is a file, before anything
    is imported (building the parser imports the estimators: seconds)."""
    from graphslam.studies.outputs import OutputError, check_out_path

    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in ("run", "smooth", "study"):
        return None
    for i, arg in enumerate(argv):
        value = arg.split("=", 1)[1] if arg.startswith("--out=") else None
        if arg == "--out" and i + 1 < len(argv):
            value = argv[i + 1]
        if value:
            try:
                check_out_path(value)
            except OutputError as exc:
                return str(exc)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 2 bad input or usage).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; default ``sys.argv[1:]``.
    """
    early = _out_is_a_file(sys.argv[1:] if argv is None else list(argv))
    if early is not None:
        print(f"{PROG}: error: {early}", file=sys.stderr)
        return 2
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (2), --help and --version (0)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    with _stderr_logging(args.verbose):
        try:
            return args.func(args)
        except BrokenPipeError:
            # stdout closed early (piped into head): not bad input; stay quiet.
            with contextlib.suppress(OSError, ValueError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 1
        except (ValueError, OSError) as exc:
            print(f"{PROG}: error: {_error_line(exc)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM/SIGHUP in a study
            signum = getattr(exc, "signal", 2)
            print(f"{PROG}: interrupted ({exc or 'SIGINT'})", file=sys.stderr)
            return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
