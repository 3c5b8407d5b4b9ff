# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 6. The Monte-Carlo comparison table and errors over time
#
# A study runs every method on every scenario for several Monte-Carlo seeds
# (:mod:`graphslam.studies.study`; the same as `graphslam study CONFIG --out
# DIR`). The full size runs `studies/seed-comparison.toml` (all estimators on
# the seed's four scenarios, ten seeds: hours, or a cluster through
# `--scheduler`); the small size a shortened §4.1 mission with two seeds.
# Results land in one NetCDF Dataset (run × method × time) and a summary
# table.

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

from graphslam.studies.study import (
    load_study,
    parse_study,
    run_study,
    summary_markdown,
    summary_table,
)

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "small")  # "small" (CI) or "full"
OUT = os.environ.get("GRAPHSLAM_NOTEBOOK_OUT", "")  # study folder; default a temporary one
N_JOBS = int(os.environ.get("GRAPHSLAM_NOTEBOOK_JOBS", "1"))

# %%
FULL = SIZE == "full"
if FULL:
    config = load_study(Path("..") / "studies" / "seed-comparison.toml")
else:
    config = parse_study(
        """
[study]
name = "notebook-small"
methods = ["dead-reckoning", "isam2"]
scenarios = ["seed-4.1-nav-correction"]
n_seeds = 2
root_seed = 2026
chart = false

[scenario_overrides."seed-4.1-nav-correction".trajectory]
duration_s = 4.0
""",
        source="notebook-small",
    )
out = Path(OUT) if OUT else Path(tempfile.mkdtemp(prefix="graphslam-study-"))
result = run_study(config, out, n_jobs=N_JOBS, progress=False)
ds = result.dataset
print(f"{len(result.executed)} runs executed, {len(result.skipped)} reused; "
      f"Dataset dims {dict(ds.sizes)} in {result.files['dataset']}")

# %% [markdown]
# ## The summary table (mean ± sample std over the seeds)

# %%
rows = summary_table(ds)
display(Markdown(summary_markdown(rows, ds)))

# %% [markdown]
# ## Position error over time: mean over the runs, with the mean 1σ the estimators claim

# %%
scenarios = list(dict.fromkeys(ds["scenario"].values.tolist()))
fig, axes = plt.subplots(1, len(scenarios), figsize=(6 * len(scenarios), 4),
                         squeeze=False, layout="constrained")
for ax, scenario in zip(axes[0], scenarios, strict=True):
    sel = ds.isel(run=np.flatnonzero(ds["scenario"].values == scenario))
    t = np.nanmean(sel["time_s"].values, axis=0)
    for i, method in enumerate(ds["method"].values.tolist()):
        one = sel.sel({"method": method})
        err = one["position_error_m"].values
        if not np.isfinite(err).any():
            continue
        mean = np.nanmean(err, axis=0)
        spread = np.nanstd(err, axis=0)
        ax.plot(t, mean, color=f"C{i}", label=method)
        ax.fill_between(t, mean - spread, mean + spread, color=f"C{i}", alpha=0.15)
        ax.plot(t, np.nanmean(one["position_sigma_m"].values, axis=0), color=f"C{i}",
                ls="--", lw=0.8)
    ax.set(xlabel="time (s)", ylabel="3-D position error (m)",
           title=f"{scenario} (band: ±1 std over runs; dashed: claimed 1σ)")
    ax.grid(alpha=0.3)
    ax.legend()
plt.show()

# %% [markdown]
# ## What the numbers show

# %%
for scenario in scenarios:
    here = [r for r in rows if r["scenario"] == scenario and r["position_rmse_m_n"]]
    if not here:
        continue
    ranked = sorted(here, key=lambda r: r["position_rmse_m_mean"])
    best, worst = ranked[0], ranked[-1]
    print(f"{scenario}: lowest mean position RMSE {best['method']} "
          f"({best['position_rmse_m_mean']:.2f} m over {best['position_rmse_m_n']} runs), "
          f"highest {worst['method']} ({worst['position_rmse_m_mean']:.2f} m).")
    dr = next((r for r in here if r["method"] == "dead-reckoning"), None)
    if dr is not None:
        beaten_by = [r["method"] for r in here if r["method"] != "dead-reckoning"
                     and r["position_rmse_m_mean"] < 0.99 * dr["position_rmse_m_mean"]]
        not_beaten = [r["method"] for r in here if r["method"] != "dead-reckoning"
                      and r["method"] not in beaten_by]
        print(f"  dead reckoning ({dr['position_rmse_m_mean']:.2f} m) is beaten by more than 1 % "
              f"by: {', '.join(beaten_by) or 'none'}; not beaten by: "
              f"{', '.join(not_beaten) or 'none'}.")
    for r in here:
        anees, n = r["position_anees_mean"], r["position_anees_n"]
        if np.isfinite(anees):
            print(f"  {r['method']}: mean position ANEES {anees:.2f} "
                  + ("(overconfident: > 1)" if anees > 1.0 else "(cautious: <= 1)")
                  + f", {r['run_time_per_ping_s_mean'] * 1e3:.1f} ms per ping, "
                  f"{r['n_failed']} failed run(s)")
