"""``report.html``: one self-contained page per run, to open in a browser or attach to a mail.

:func:`write_report` puts on one page what :func:`graphslam.studies.run.run_methods`
wrote: the metrics table (ANEES values outside their 95 % interval marked),
every figure (embedded as base64 PNG: no file beside the page is needed),
the fault report of each method, the configuration, the timings (the
compile or cache-load time of the numba kernels on its own line) and the
list of output files. No scripts, no external style sheets or fonts: it
renders the same offline, years later.

Presentation only: the numbers are those of :mod:`graphslam.backend.metrics`
and of the estimates; nothing is computed here.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import math
import time
from collections.abc import Mapping
from pathlib import Path

from graphslam import __version__
from graphslam.backend.metrics import ANEES_LEGEND, anees_outside

REPORT_FILE = "report.html"

#: (heading, metric, format, scale) of the report's metrics table.
METRIC_COLUMNS = (
    ("pos RMSE (m)", "position_rmse_m", "{:.2f}", 1.0),
    ("final error (m)", "position_final_error_m", "{:.2f}", 1.0),
    ("contact horiz. RMSE (m)", "contact_horizontal_rmse_m", "{:.2f}", 1.0),
    ("contact depth RMSE (m)", "contact_depth_rmse_m", "{:.2f}", 1.0),
    ("contacts matched", "contact_n_matched", "{:.0f}", 1.0),
    ("SSP RMS (m/s)", "ssp_rms_mps", "{:.2f}", 1.0),
    ("bias RMSE (mm/s)", "bias_rmse_mps", "{:.1f}", 1e3),
    ("p50 latency (ms)", "latency_p50_s", "{:.1f}", 1e3),
    ("p99 latency (ms)", "latency_p99_s", "{:.1f}", 1e3),
    ("run time (s)", "run_time_s", "{:.2f}", 1.0),
)
#: (prefix, heading) of the consistency columns: value with its 95 % interval.
ANEES_COLUMNS = (("position", "position ANEES [95 %]"), ("bias", "bias ANEES [95 %]"),
                 ("contact", "contact ANEES [95 %]"))
#: Figure keys of run_methods' files, in page order, with captions.
FIGURES = (
    ("track_figure", "Tracks of the methods (and the truth, when the log has it)."),
    ("errors_figure", "Position and INS-bias errors against time, each with its ±2σ band."),
    ("ssp_figure", "Estimated sound speed profile (last epoch, ±2σ), the truth at the last ping "
                   "and the casts' mean."),
    ("eigenrays_figure", "Eigenray to one contact at the first and the last ping, truth against "
                         "estimates."),
    ("chart_figure", "Gridded depth and the IHO S-44 order met per cell, per method."),
)

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 75em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child, td.text { text-align: left; }
th { background: #eee; }
td.out { color: #b00; font-weight: bold; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption, p.note { color: #555; font-size: 0.9em; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _number(value, spec: str = "{:.2f}", scale: float = 1.0) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "–"
    return spec.format(v * scale) if math.isfinite(v) else "–"


def _table(table_id: str, heads: list[str], rows: list[list[tuple[str, str]]]) -> str:
    """A table; each cell is (text, css class)."""
    out = [f'<table id="{_e(table_id)}">', "<thead><tr>"]
    out += [f"<th>{_e(h)}</th>" for h in heads]
    out.append("</tr></thead><tbody>")
    for row in rows:
        cells = "".join(
            f'<td class="{_e(cls)}">{_e(text)}</td>' if cls else f"<td>{_e(text)}</td>"
            for text, cls in row
        )
        out.append(f"<tr>{cells}</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def metrics_rows(metrics: Mapping[str, Mapping]) -> tuple[list[str], list[list[tuple[str, str]]]]:
    """Heads and cells of the metrics table; an ANEES outside its interval has class "out"."""
    heads = ["method", *(c[0] for c in METRIC_COLUMNS[:6]), *(h for _, h in ANEES_COLUMNS),
             *(c[0] for c in METRIC_COLUMNS[6:])]
    rows = []
    for name, m in metrics.items():
        cells = [(str(name), "text")]
        cells += [(_number(m.get(k), spec, scale), "") for _, k, spec, scale in METRIC_COLUMNS[:6]]
        for prefix, _ in ANEES_COLUMNS:
            value = _number(m.get(f"{prefix}_anees"), "{:.3g}")
            if value == "–":
                cells.append((value, ""))
                continue
            lo = _number(m.get(f"{prefix}_anees_lower"))
            hi = _number(m.get(f"{prefix}_anees_upper"))
            out = anees_outside(dict(m), prefix)
            cells.append((f"{value}{'*' if out else ''} [{lo}, {hi}]", "out" if out else ""))
        cells += [(_number(m.get(k), spec, scale), "") for _, k, spec, scale in METRIC_COLUMNS[6:]]
        rows.append(cells)
    return heads, rows


def _flat_config(config, prefix: str = "") -> list[tuple[str, str]]:
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        out = []
        for f in dataclasses.fields(config):
            out += _flat_config(getattr(config, f.name), f"{prefix}{f.name}.")
        return out
    text = repr(config)
    return [(prefix.rstrip("."), text if len(text) <= 200 else text[:197] + "...")]


def _fault_rows(faults: Mapping[str, Mapping | None]) -> list[list[tuple[str, str]]]:
    rows = []
    for method, report in faults.items():
        if not isinstance(report, Mapping):
            rows.append([(method, "text"), ("(not screened by this method)", "text"), ("", ""),
                         ("", "text"), ("", "text")])
            continue
        entries = report.get("faults", {})
        if not entries:
            rows.append([(method, "text"), ("none", "text"), ("0", ""), ("", "text"),
                         ("", "text")])
            continue
        for fault, entry in entries.items():
            tables = ", ".join(f"{t} {n}" for t, n in entry.get("tables", {}).items())
            rows.append([(method, "text"), (fault, "text"), (str(entry.get("count", "")), ""),
                         (tables, "text"), (str(entry.get("action", "")), "text")])
    return rows


def _figure(key: str, path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure id="{_e(key)}"><img alt="{_e(path.name)}" '
        f'src="data:image/png;base64,{data}"><figcaption>{_e(path.name)}: {_e(caption)}'
        "</figcaption></figure>"
    )


def write_report(
    out_dir,
    *,
    title: str,
    metrics: Mapping[str, Mapping],
    faults: Mapping[str, Mapping | None],
    files: Mapping[str, str],
    timings: Mapping[str, float],
    kernels: Mapping | None = None,
    config=None,
    context: Mapping[str, object] | None = None,
) -> Path:
    """Write ``out_dir/report.html`` and return its path.

    Parameters
    ----------
    out_dir : path
    title : str
        The page's heading (scenario or log, seed).
    metrics : mapping
        Method -> :func:`graphslam.backend.metrics.metrics` (empty without truth).
    faults : mapping
        Name -> screening report (``FaultReport.as_dict()``: the log's own screening,
        ``Estimate.info["faults"]`` per method) or None (a method that does not screen).
    files : mapping
        Label -> path of every output; the figures (keys of :data:`FIGURES`)
        are embedded, the rest listed.
    timings : mapping
        Stage -> seconds, in page order.
    kernels : mapping, optional
        :func:`graphslam.studies.kernels.prepare_kernels`'s record.
    config : dataclass, optional
        The smoother configuration (each field listed, nested parts as ``part.field``).
    context : mapping, optional
        Extra lines for the page head (``command``, ``log``, ...).
    """
    from graphslam.studies.kernels import describe

    out = Path(out_dir)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        '<table id="run"><tbody>',
    ]
    head = {"written": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "graphslam": __version__,
            **(context or {})}
    parts += [f'<tr><th>{_e(k)}</th><td class="text">{_e(v)}</td></tr>' for k, v in head.items()]
    parts.append("</tbody></table>")

    parts.append('<h2 id="metrics-heading">Metrics</h2>')
    if metrics:
        heads, rows = metrics_rows(metrics)
        parts.append(_table("metrics", heads, rows))
        parts.append(f'<p class="note">{_e(ANEES_LEGEND)}. Latencies exclude the compile time '
                     "of the numba kernels (see Timings).</p>")
    else:
        parts.append('<p class="note">The log carries no truth: no metrics '
                     "(<code>graphslam smooth --truth</code> scores a simulated log).</p>")

    parts.append('<h2 id="figures-heading">Figures</h2>')
    shown = [(k, Path(files[k]), c) for k, c in FIGURES if k in files and Path(files[k]).is_file()]
    parts += [_figure(k, p, c) for k, p, c in shown]
    if not shown:
        parts.append('<p class="note">No figures were drawn.</p>')

    parts.append('<h2 id="faults-heading">Faults</h2>')
    parts.append('<p class="note">What each method\'s screening of the log found and did '
                 "(docs/faults.md).</p>")
    parts.append(_table("faults", ["method", "fault", "rows", "tables", "action"],
                        _fault_rows(faults)))

    parts.append('<h2 id="timings-heading">Timings</h2>')
    rows = [[(stage, "text"), (_number(s, "{:.2f}"), "")] for stage, s in timings.items()]
    parts.append(_table("timings", ["stage", "seconds"], rows))
    if kernels is not None:
        parts.append(f'<p class="note">numba kernels: {_e(describe(dict(kernels)))}.</p>')

    parts.append('<h2 id="configuration-heading">Configuration</h2>')
    rows = [[(k, "text"), (v, "text")] for k, v in _flat_config(config)] if config else []
    parts.append(_table("configuration", ["field", "value"], rows))

    parts.append('<h2 id="files-heading">Files</h2><ul id="files">')
    for label, path in files.items():
        name = Path(path).name
        parts.append(f'<li>{_e(label)}: <a href="{_e(name)}">{_e(name)}</a></li>')
    parts.append("</ul></body></html>")
    path = out / REPORT_FILE
    path.write_text("\n".join(parts) + "\n", encoding="utf-8")
    return path
