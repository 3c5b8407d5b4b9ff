# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 6. The Monte-Carlo comparison: which differences are real
#
# A study runs every method on every scenario for several Monte-Carlo seeds
# (:mod:`graphslam.studies.study`; the same as `graphslam study CONFIG --out
# DIR`). Results land in one NetCDF Dataset (run × method × time) and a
# summary table. Every method sees the same simulated log for a given
# scenario and seed, so methods are compared *paired*, seed by seed: a
# difference is real when the mean of the per-seed differences is well
# beyond its standard error, however wide the spread of the runs themselves.
#
# The default size reads the study `studies/notebook-comparison.toml` — the
# batch smoother against the ABE EKF, the IMM, FastSLAM and dead reckoning,
# 10 seeds, on the seed's §4.1 (40 pings, one contact) and §5.2 (the
# 1,081-ping revisit loop) — from the summary dataset shipped beside it
# (`studies/notebook-comparison.nc`), since running it takes about an hour
# here. `GRAPHSLAM_NOTEBOOK_SIZE=full` runs that study itself (into
# `GRAPHSLAM_NOTEBOOK_OUT`, resumable) and rewrites the shipped dataset;
# `tiny` (what CI runs) is a two-seed, 3-ping study that shows nothing.

# %%
import os
import subprocess
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import xarray as xr
from IPython.display import Markdown, display
from matplotlib.ticker import FuncFormatter, NullFormatter

import graphslam
from graphslam.plots.notebook import method_colour
from graphslam.studies.study import (
    load_study,
    parse_study,
    run_study,
    summary_markdown,
    summary_table,
)

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "default")  # "default", "tiny" (CI) or "full"
OUT = os.environ.get("GRAPHSLAM_NOTEBOOK_OUT", "")  # study folder; default a temporary one
N_JOBS = int(os.environ.get("GRAPHSLAM_NOTEBOOK_JOBS", "1"))

# %%
STUDY_FILE = Path("..") / "studies" / "notebook-comparison.toml"
SHIPPED = STUDY_FILE.with_suffix(".nc")
TINY = SIZE in ("tiny", "small")


def reduced(ds: xr.Dataset) -> xr.Dataset:
    """What the notebook reads of a study, small enough to ship: every (run, method)
    scalar, and the 3-D position error and claimed 1σ over time as float32."""
    keep = [v for v in ds.data_vars if ds[v].dims != ("run", "method", "time")]
    out = ds[keep + ["position_error_m", "position_sigma_m"]]
    for name in ("position_error_m", "position_sigma_m", "time_s"):
        out[name] = out[name].astype(np.float32)
    return out


def log_ticks(ax) -> None:
    """Plain numbers on a log axis; minor ticks labelled only within a decade."""
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_formatter(plain)
    lo, hi = ax.get_ylim()
    ax.yaxis.set_minor_formatter(plain if hi / lo < 10 else NullFormatter())


if TINY:
    config = parse_study(
        """
[study]
name = "notebook-tiny"
methods = ["dead-reckoning", "isam2"]
scenarios = ["seed-4.1-nav-correction"]
n_seeds = 2
root_seed = 2026
chart = false

[scenario_overrides."seed-4.1-nav-correction".trajectory]
duration_s = 4.0
""",
        source="notebook-tiny",
    )
elif SIZE == "full":
    config = load_study(STUDY_FILE)
if TINY or SIZE == "full":
    out = Path(OUT) if OUT else Path(tempfile.mkdtemp(prefix="graphslam-study-"))
    result = run_study(config, out, n_jobs=N_JOBS, progress=False)
    ds = result.dataset
    print(f"{len(result.executed)} runs executed, {len(result.skipped)} reused; "
          f"Dataset in {result.files['dataset']}")
    if SIZE == "full":
        package = Path(graphslam.__file__).resolve().parent
        commit = subprocess.run(["git", "-C", str(package), "describe", "--always", "--dirty"],
                                capture_output=True, text=True, check=False).stdout.strip()
        small = reduced(ds).assign_attrs(
            code_commit=commit or "unknown",
            source=STUDY_FILE.as_posix()[3:],
            remake=f"graphslam study {STUDY_FILE.as_posix()[3:]} --out DIR, then this "
                   "notebook at GRAPHSLAM_NOTEBOOK_SIZE=full (GRAPHSLAM_NOTEBOOK_OUT=DIR)")
        encoding = {v: {"zlib": True, "complevel": 9} for v in small.data_vars
                    if small[v].dtype.kind == "f"}
        small.to_netcdf(SHIPPED, engine="h5netcdf", encoding=encoding)
        print(f"wrote {SHIPPED} ({SHIPPED.stat().st_size / 1e6:.2f} MB)")
else:
    with xr.open_dataset(SHIPPED, engine="h5netcdf") as f:
        ds = f.load()
    print(f"Study '{ds.attrs['study']}' read from {SHIPPED} (code {ds.attrs.get('code_commit')}; "
          f"remake: {ds.attrs.get('remake')})")
print(f"size {SIZE!r}: {ds.attrs['n_seeds']} seeds × {ds.sizes['method']} methods × "
      f"{len(set(ds['scenario'].values.tolist()))} scenarios; failed runs: "
      f"{int(np.nansum(ds['failed'].values))}")

# %% [markdown]
# ## The summary table (mean ± sample std over the seeds)

# %%
rows = summary_table(ds)
display(Markdown(summary_markdown(rows, ds)))

# %% [markdown]
# ## Position RMSE seed by seed
#
# One line per seed across the methods: the spread between seeds is mostly
# the start fix's error, which every method keeps; what matters is how each
# line runs.

# %%
scenarios = list(dict.fromkeys(ds["scenario"].values.tolist()))
methods = ds["method"].values.tolist()
fig, axes = plt.subplots(1, len(scenarios), figsize=(6.5 * len(scenarios), 4),
                         squeeze=False, layout="constrained")
for ax, scenario in zip(axes[0], scenarios, strict=True):
    sel = ds.isel(run=np.flatnonzero(ds["scenario"].values == scenario))
    rmse = sel["position_rmse_m"].values  # (run, method)
    x = np.arange(len(methods))
    for r in range(rmse.shape[0]):
        ax.plot(x, rmse[r], color="0.75", lw=0.8, zorder=1)
    for j, m in enumerate(methods):
        ax.scatter(np.full(rmse.shape[0], j), rmse[:, j], color=method_colour(m, j), zorder=2,
                   s=18)
    ax.set_xticks(x, methods, rotation=20)
    ax.set_yscale("log")
    log_ticks(ax)
    ax.set(ylabel="position RMSE (m, log scale)", title=f"{scenario}: one line per seed")
    ax.grid(alpha=0.3, axis="y")
plt.show()

# %% [markdown]
# ## Paired differences: which methods are separated
#
# For each scenario and metric, each method against the best one: the
# mean over seeds of (method − best) with its standard error, and on how
# many seeds the best is ahead. Separated: the mean difference exceeds two
# standard errors (and 1 % of the best's mean).

# %%
METRICS = {"position_rmse_m": "position RMSE (m)", "ssp_rms_mps": "SSP RMS (m/s)",
           "contact_horizontal_rmse_m": "contact horizontal RMSE (m)"}
separation = {}
for scenario in scenarios:
    sel = ds.isel(run=np.flatnonzero(ds["scenario"].values == scenario))
    for name, label in METRICS.items():
        v = sel[name].values
        have = [j for j in range(len(methods)) if np.isfinite(v[:, j]).sum() >= 2]
        if len(have) < 2:
            continue
        means = {j: np.nanmean(v[:, j]) for j in have}
        best = min(means, key=means.get)
        lines = []
        for j in sorted(have, key=means.get):
            if j == best:
                continue
            d = v[:, j] - v[:, best]
            d = d[np.isfinite(d)]
            se = np.std(d, ddof=1) / np.sqrt(d.size)
            apart = bool(np.mean(d) > max(2 * se, 0.01 * means[best]))
            separation[(scenario, name, methods[j])] = apart
            lines.append(f"{methods[j]} +{np.mean(d):.2f} ± {se:.2f} "
                         f"({'separated' if apart else 'not separated'}; best ahead on "
                         f"{int(np.sum(d > 0))}/{d.size})")
        print(f"{scenario}, {label}: best {methods[best]} ({means[best]:.2f}); " + "; ".join(lines))
    print()

# %% [markdown]
# ## Position error over time: the median over the seeds (band: the middle half), and
# ## the median 1σ the estimators claim (dashed); log scale

# %%
fig, axes = plt.subplots(1, len(scenarios), figsize=(6.5 * len(scenarios), 4),
                         squeeze=False, layout="constrained")
for ax, scenario in zip(axes[0], scenarios, strict=True):
    sel = ds.isel(run=np.flatnonzero(ds["scenario"].values == scenario))
    t = np.nanmean(sel["time_s"].values, axis=0)
    for i, method in enumerate(methods):
        one = sel.sel({"method": method})
        err = one["position_error_m"].values
        if not np.isfinite(err).any():
            continue
        q25, q50, q75 = np.nanpercentile(err, [25, 50, 75], axis=0)
        colour = method_colour(method, i)
        ax.plot(t, q50, color=colour, label=method)
        ax.fill_between(t, q25, q75, color=colour, alpha=0.12)
        ax.plot(t, np.nanmedian(one["position_sigma_m"].values, axis=0), color=colour,
                ls="--", lw=0.8)
    ax.set_yscale("log")
    log_ticks(ax)
    ax.set(xlabel="time (s)", ylabel="3-D position error (m, log scale)", title=scenario)
    ax.set_xlim(0, np.nanmax(t))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## What the numbers show

# %%
beaten = {}
for scenario in scenarios:
    here = [r for r in rows if r["scenario"] == scenario and r["position_rmse_m_n"]]
    ranked = sorted(here, key=lambda r: r["position_rmse_m_mean"])
    print(f"{scenario}: position RMSE, best first: " + ", ".join(
        f"{r['method']} {r['position_rmse_m_mean']:.2f} m" for r in ranked) + ".")
    sel = ds.isel(run=np.flatnonzero(ds["scenario"].values == scenario))
    j_dr = methods.index("dead-reckoning") if "dead-reckoning" in methods else None
    if j_dr is not None:
        v = sel["position_rmse_m"].values
        beaten[scenario] = []
        for j, m in enumerate(methods):
            if j == j_dr:
                continue
            d = v[:, j_dr] - v[:, j]
            d = d[np.isfinite(d)]
            se = np.std(d, ddof=1) / np.sqrt(d.size) if d.size >= 2 else np.inf
            if np.mean(d) > max(2 * se, 0.01 * np.nanmean(v[:, j_dr])):
                beaten[scenario].append(m)
        print(f"  dead reckoning is beaten on position, beyond two standard errors of the paired "
              f"difference and 1 %, by: {', '.join(beaten[scenario]) or 'none'}.")
    for r in here:
        anees = r["position_anees_mean"]
        if np.isfinite(anees):
            print(f"  {r['method']}: mean position ANEES {anees:.3g} "
                  + ("(overconfident: > 1)" if anees > 1.0 else "(cautious: <= 1)")
                  + f", {r['run_time_per_ping_s_mean'] * 1e3:.1f} ms per ping, "
                  f"{r['n_failed']} failed run(s)")
checks = {
    "n_seeds": int(ds.attrs["n_seeds"]),
    "scenarios": scenarios,
    "dead_reckoning_beaten_by": beaten,
    "separated": {" / ".join(k): v for k, v in separation.items()},
}
