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
from collections.abc import Callable, Sequence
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

log_ = logging.getLogger(__name__)


# Every method of the estimator registry, as a callable (log, smoother config, progress).
METHODS: dict[str, Callable] = {name: partial(run_method, name) for name in REGISTRY}


@dataclass(frozen=True, kw_only=True)
class RunResult:
    """Where everything went and the metrics per method (empty without truth)."""

    out_dir: Path
    estimates: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)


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
        ``progress_factory(total, description)`` returning an object with
        ``update(n)`` and ``close()`` (a tqdm bar), for the online method.
    runners : dict, optional
        Method name -> callable with the signature of a :data:`METHODS`
        entry, used instead of that entry (e.g. the online smoother with a
        journal, from ``graphslam smooth --online --journal``).
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method '{unknown[0]}' (methods: {', '.join(METHODS)})")
    if export:
        LocalFrame.from_meta(log.meta, source="mission log (--export)")
    config = config or SmootherConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = RunResult(out_dir=out)
    charts = {}
    for name in methods:
        bar = progress_factory(len(log.pings), name) if progress_factory else None
        runner = (runners or {}).get(name, METHODS[name])
        est = runner(log, config, bar.update if bar else None)
        if bar:
            bar.close()
        result.estimates[name] = est
        path = out / f"{name}_estimate.npz"
        _write_estimate(est, path)
        result.files[f"{name}_estimate"] = str(path)
        # Estimators drop faulty pings (graphslam.backend.screening): score them on the
        # same screened log, whose truth is realigned row for row.
        ref = log if est.time_s.size == len(log.pings) else screen(log)[0]
        sounded = None
        if len(ref.fan) and np.isfinite(est.ssp_speed_mps).all():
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
    if log.truth is not None:
        path = out / "metrics.json"
        doc = {
            "scenario": str(log.meta.get("scenario", "")),
            "seed": log.meta.get("seed"),
            "methods": _json_safe(result.metrics),
            "faults": _json_safe({m: e.info.get("faults") for m, e in result.estimates.items()}),
        }
        path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        result.files["metrics"] = str(path)
    if figures:
        result.files.update(_write_figures(log, result.estimates, charts, out))
    return result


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
    lines.append(f"outputs in {result.out_dir}:")
    lines.extend(f"  {key}: {path}" for key, path in result.files.items())
    return "\n".join(lines)
