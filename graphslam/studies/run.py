"""Run estimators on one mission log and write their products, figures and metrics.

Orchestration only (layer 6): each method is called on the log without its
truth, its products are written (estimate arrays, the gridded chart with
its S-44 orders), the figures drawn (:mod:`graphslam.plots`), and — when
the log carries truth — ``metrics.json`` holds one entry per method under
the stable names of :func:`graphslam.backend.metrics.metrics`.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from graphslam.backend.chart import (
    ContactPoints,
    chart_error_summary,
    grid_chart,
    soundings,
    write_chart,
)
from graphslam.backend.estimate import Estimate
from graphslam.backend.export import export_chart
from graphslam.backend.georef import LocalFrame
from graphslam.backend.graph import SmootherConfig
from graphslam.backend.metrics import metrics, metrics_table
from graphslam.backend.screening import screen
from graphslam.baselines.contract import METHODS as REGISTRY
from graphslam.baselines.contract import run_method
from graphslam.missionlog import MissionLog
from graphslam.studies.kernels import CompileWatch, describe, prepare_kernels
from graphslam.studies.progress import method_warnings, stage

log_ = logging.getLogger(__name__)


# Every method of the estimator registry, as a callable (log, smoother config, progress).
METHODS: dict[str, Callable] = {name: partial(run_method, name) for name in REGISTRY}


@dataclass(frozen=True, kw_only=True)
class RunResult:
    """Where everything went and the metrics per method (empty without truth).

    ``timings`` maps stage (``"<method>"``, ``"<method> chart"``, ``"figures"``, ...) to
    seconds; ``kernels`` is :func:`graphslam.studies.kernels.prepare_kernels`'s record.
    """

    out_dir: Path
    estimates: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    kernels: dict = field(default_factory=dict)


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_estimate(est: Estimate, path: Path) -> None:
    arrays = {k: v for k, v in asdict(est).items() if isinstance(v, np.ndarray)}
    np.savez_compressed(path, **arrays)


def run_methods(
    log: MissionLog,
    methods: Sequence[str],
    out_dir,
    *,
    config: SmootherConfig | None = None,
    chart_cell_m: float = 25.0,
    chart_crs="utm",
    export: bool = False,
    figures: bool = True,
    progress_factory=None,
    runners: dict[str, Callable] | None = None,
    report: bool = True,
    context: Mapping | None = None,
) -> RunResult:
    """Run each method on ``log`` and write products under ``out_dir``.

    Parameters
    ----------
    log : MissionLog
        With or without truth; estimators always get it without.
    methods : sequence of str
        Names in :data:`METHODS`.
    out_dir : path
        Created if needed: ``<method>_estimate.npz``, ``<method>_chart.nc``,
        with truth ``metrics.json`` and, with ``figures``, ``track.png``,
        ``errors.png``, ``ssp.png``, ``eigenrays.png`` and (when a chart
        was made) ``chart.png`` (:mod:`graphslam.plots.products`). With
        truth, ``metrics.json`` also holds each chart's errors and
        calibration (:func:`graphslam.backend.chart.chart_error_summary`).
    config : SmootherConfig, optional
    chart_cell_m : float, default 25
        Chart cell size (m).
    chart_crs : "utm" or CRS spec, default "utm"
        Projected CRS of the chart (:func:`graphslam.backend.georef.resolve_crs`).
    export : bool, default False
        Also write each chart's deliverables (:mod:`graphslam.backend.export`):
        ``<method>_chart.bag``, ``<method>_chart.tif`` (COG),
        ``<method>_soundings.csv``, ``<method>_contacts.geojson``. Needs the
        log's origin: checked before any method runs.
    figures : bool, default True
        Draw and write the PNG figures (matplotlib, Agg backend).
    progress_factory : callable, optional
        ``progress_factory(total, description, unit)`` returning an object with
        ``update(n)``, ``refresh()`` and ``close()`` (a tqdm bar, or
        :func:`graphslam.studies.progress.progress_factory`'s minute lines): one
        per method (its pings), per chart, for the kernels and the figures.
    runners : dict, optional
        Method name -> callable with the signature of a :data:`METHODS`
        entry, used instead of that entry (e.g. the online smoother with a
        journal, from ``graphslam smooth --online --journal``).
    report : bool, default True
        Write ``report.html`` (:mod:`graphslam.studies.report`) and the run's
        manifest ``run.json`` (what ran, configuration, timings, files).
    context : mapping, optional
        Lines for the report's head and the manifest (``command``, ``log``, ...);
        a ``timings`` entry (stage -> seconds, e.g. the simulation) goes first in
        the timings.

    Notes
    -----
    The numba kernels the methods use are compiled (or loaded from numba's
    cache) before the first method runs (:func:`graphslam.studies.kernels.prepare_kernels`),
    so no latency includes compilation; a kernel that still compiles inside a
    method is reported (a warning, and ``compiled_during`` in ``metrics.json``).
    Warnings logged while a method runs are prefixed with its name; the log is
    screened once first, and the same fault warnings are not repeated per method.
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method '{unknown[0]}' (methods: {', '.join(METHODS)})")
    if export:
        LocalFrame.from_meta(log.meta, source="mission log (--export)")
    config = config or SmootherConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    result = RunResult(out_dir=out)
    result.timings.update((context or {}).get("timings", {}))
    # Every estimator screens the log itself; screening it once here prints its faults
    # once, and the same lines from the estimators are dropped (method_warnings).
    seen: set[str] = set()
    with method_warnings("mission log", seen=seen, record_seen=True):
        screened, screening = screen(log)
    result.kernels.update(prepare_kernels(methods, progress_factory=progress_factory))
    result.timings["numba kernels"] = result.kernels["compile_s"]
    watch = CompileWatch()
    compiled_during: dict[str, list[str]] = {}
    charts = {}
    for name in methods:
        runner = (runners or {}).get(name, METHODS[name])
        watch.start()
        t0 = time.perf_counter()
        with method_warnings(name, seen=seen):
            with stage(progress_factory, name, total=len(log.pings)) as bar:
                est = runner(log, config, bar.update if bar is not None else None)
            result.timings[name] = time.perf_counter() - t0
            grew = watch.changes()
            if grew:
                compiled_during[name] = grew
                log_.warning(
                    "numba compiled %s while the method ran: its run time and latencies "
                    "include that compilation", ", ".join(grew)
                )
            result.estimates[name] = est
            path = out / f"{name}_estimate.npz"
            _write_estimate(est, path)
            result.files[f"{name}_estimate"] = str(path)
            # Estimators drop faulty pings (graphslam.backend.screening): score them on the
            # same screened log, whose truth is realigned row for row.
            ref = log if est.time_s.size == len(log.pings) else screened
            t0 = time.perf_counter()
            sounded = None
            if len(ref.fan) and np.isfinite(est.ssp_speed_mps).all():
                with stage(progress_factory, f"{name}: chart"):
                    sounded = soundings(ref.without_truth(), est)
                    chart = grid_chart(
                        sounded,
                        cell_m=chart_cell_m,
                        crs=chart_crs,
                        contacts=ContactPoints.from_estimate(est),
                    )
                    charts[name] = chart
                    path = write_chart(chart, out / f"{name}_chart.nc")
                    result.files[f"{name}_chart"] = str(path)
                    if export:
                        written = export_chart(
                            chart,
                            bag=out / f"{name}_chart.bag",
                            geotiff=out / f"{name}_chart.tif",
                            soundings=out / f"{name}_soundings.csv",
                            contacts=out / f"{name}_contacts.geojson",
                        )
                        result.files.update({f"{name}_{k}": str(v) for k, v in written.items()})
            if log.truth is not None:
                result.metrics[name] = metrics(ref, est)
                if sounded is not None:
                    result.metrics[name].update(
                        chart_error_summary(ref, sounded, cell_m=chart_cell_m, crs=chart_crs)
                    )
                if name in compiled_during:
                    result.metrics[name]["compiled_during"] = compiled_during[name]
            result.timings[f"{name}: chart and scores"] = time.perf_counter() - t0
    faults = {m: e.info.get("faults") for m, e in result.estimates.items()}
    if log.truth is not None:
        path = out / "metrics.json"
        doc = {
            "scenario": str(log.meta.get("scenario", "")),
            "seed": log.meta.get("seed"),
            "methods": _json_safe(result.metrics),
            "faults": _json_safe(faults),
            "kernels": _json_safe(result.kernels),
            "timings": _json_safe(result.timings),
        }
        path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        result.files["metrics"] = str(path)
    if figures:
        t0 = time.perf_counter()
        with stage(progress_factory, "figures"):
            result.files.update(_write_figures(log, result.estimates, charts, out))
        result.timings["figures"] = time.perf_counter() - t0
    if report:
        faults = {"mission log": screening.as_dict(), **faults}
        _write_report_and_manifest(log, result, config, faults, context or {}, started)
    return result


def _write_report_and_manifest(log, result: RunResult, config, faults, context, started) -> None:
    from graphslam import __version__
    from graphslam.studies.outputs import RUN_MANIFEST
    from graphslam.studies.report import write_report

    meta = log.meta
    title = f"graphslam: {meta.get('scenario') or context.get('log', 'mission log')}"
    if meta.get("seed") is not None:
        title += f" (seed {meta['seed']})"
    extra = {k: v for k, v in context.items() if k != "timings"}
    extra.update(methods=", ".join(result.estimates), pings=len(log.pings),
                 truth="yes" if log.truth is not None else "no")
    path = write_report(
        result.out_dir,
        title=title,
        metrics=result.metrics,
        faults=faults,
        files=result.files,
        timings=result.timings,
        kernels=result.kernels,
        config=config,
        context=extra,
    )
    result.files["report"] = str(path)
    manifest = {
        "graphslam": __version__,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **extra,
        "scenario": str(meta.get("scenario", "")),
        "seed": meta.get("seed"),
        "methods": list(result.estimates),
        "kernels": result.kernels,
        "timings": result.timings,
        "config": repr(config),
        "files": {k: Path(v).name for k, v in result.files.items()},
    }
    path = result.out_dir / RUN_MANIFEST
    path.write_text(json.dumps(_json_safe(manifest), indent=2, allow_nan=False) + "\n")


def _write_figures(log: MissionLog, estimates: dict, charts: dict, out: Path) -> dict[str, str]:
    """track.png, errors.png, ssp.png, eigenrays.png and (with a chart) chart.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graphslam.plots.estimate import plot_track
    from graphslam.plots.products import (
        COLUMN_MARGIN_M,
        insonified_bottom_m,
        plot_charts,
        plot_eigenrays,
        plot_errors,
        plot_ssp,
    )

    # Without truth the fan's true depths are unknown: the charts' deepest cell stands in.
    bottom = insonified_bottom_m(log, estimates)
    if log.truth is None and charts:
        deepest = [float(np.nanmax(c["depth"].values, initial=-np.inf)) for c in charts.values()]
        deepest.append(-np.inf if bottom is None else bottom)
        bottom = max(deepest) if np.isfinite(max(deepest)) else None
    max_depth_m = None if bottom is None else bottom + COLUMN_MARGIN_M
    drawings = {
        "track_figure": ("track.png", lambda: plot_track(log, estimates)),
        "errors_figure": ("errors.png", lambda: plot_errors(log, estimates)),
        "ssp_figure": ("ssp.png", lambda: plot_ssp(log, estimates, max_depth_m=max_depth_m)),
        "eigenrays_figure": ("eigenrays.png", lambda: plot_eigenrays(log, estimates)),
    }
    if charts:
        drawings["chart_figure"] = ("chart.png", lambda: plot_charts(charts))
    files = {}
    for key, (filename, draw) in drawings.items():
        fig = np.ravel(draw())[0].figure
        path = out / filename
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
        files[key] = str(path)
    return files


def summary(result: RunResult) -> str:
    """The metrics table (when there is truth) and where the outputs are."""
    lines = []
    if result.metrics:
        lines.append(metrics_table(result.metrics))
    if result.kernels:
        lines.append(f"numba kernels: {describe(result.kernels)}; not in any latency")
    lines.append(f"outputs in {result.out_dir}:")
    lines.extend(f"  {key}: {path}" for key, path in result.files.items())
    return "\n".join(lines)
