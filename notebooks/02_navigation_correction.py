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
# # 2. Navigation correction over 40 pings (seed §4.1, Fig. 9a/b)
#
# The boat is at 120 nmi on the transit, 50 m deep, heading west at
# 2.5 m/s; a contact lies on the seabed (207.6 m) one nautical mile ahead; a
# NAV fix has just reset the INS drift β; the profile in use is a cast taken
# 20 nmi back. The factor graph (online iSAM2, and in the full size the
# batch smoother) fuses the INS with the FLS returns from the contact and
# estimates the track, β, the contact and the SSP. Dead reckoning is the
# baseline. The full size is the seed's 40 pings; the small size (CI) the
# first pings only.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.backend.graph import SmootherConfig
from graphslam.backend.metrics import metrics, truth_estimate
from graphslam.plots.estimate import plot_track
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "small")  # "small" (CI) or "full"
SEED = 1

# %%
FULL = SIZE == "full"
duration_s = 59.0 if FULL else 6.0
methods = ["dead-reckoning", "isam2"] + (["batch"] if FULL else [])
scenario = scenario_with_overrides(
    "seed-4.1-nav-correction", {"trajectory": {"duration_s": duration_s}}
)
log = scenario.simulate(seed=SEED)
print(f"{len(log.pings)} pings, {len(log.detections)} detections of "
      f"{len(log.truth.contacts)} contact(s), {len(log.fan)} bottom-fan cells")

# %%
config = SmootherConfig()
estimates = {m: METHODS[m](log, config, None) for m in methods}
scores = {m: metrics(log, est) for m, est in estimates.items()}
truth = truth_estimate(log)

# %% [markdown]
# ## Track and contact (plan view)

# %%
ax = plot_track(log, estimates)
ax.set_title(f"seed 4.1, {len(log.pings)} pings")
plt.show()

# %% [markdown]
# ## Position and drift against time (Fig. 9a/b)
#
# The error of each estimate against the truth, with the estimator's own 1σ
# (√trace of its position covariance; dashed).

# %%
t = truth.time_s
fig, (ax_p, ax_b) = plt.subplots(1, 2, figsize=(12, 4), layout="constrained")
for i, (name, est) in enumerate(estimates.items()):
    err = np.linalg.norm(est.position_m - truth.position_m, axis=1)
    sigma = np.sqrt(np.trace(est.position_cov_m2, axis1=1, axis2=2))
    ax_p.plot(t, err, color=f"C{i}", label=name)
    ax_p.plot(t, sigma, color=f"C{i}", ls="--", lw=0.8)
    ax_b.plot(t, np.linalg.norm(est.bias_mps - truth.bias_mps, axis=1), color=f"C{i}",
              label=name)
ax_p.set(xlabel="time (s)", ylabel="3-D position error (m)", title="position (dashed: 1σ)")
ax_b.set(xlabel="time (s)", ylabel="|β error| (m/s)", title="INS velocity drift β")
for ax in (ax_p, ax_b):
    ax.grid(alpha=0.3)
    ax.legend()
plt.show()

# %%
for name, m in scores.items():
    print(f"{name:>15}: position RMSE {m['position_rmse_m']:.2f} m, final "
          f"{m['position_final_error_m']:.2f} m, bias RMSE {m['bias_rmse_mps']:.4f} m/s, "
          f"contact horizontal {m['contact_horizontal_rmse_m']:.1f} m / depth "
          f"{m['contact_depth_rmse_m']:.1f} m, SSP RMS {m['ssp_rms_mps']:.2f} m/s, "
          f"position ANEES {m['position_anees']:.2f} "
          f"[{m['position_anees_lower']:.2f}, {m['position_anees_upper']:.2f}]")
dr, fg = scores["dead-reckoning"], scores["isam2"]
ratio = fg["position_rmse_m"] / dr["position_rmse_m"]
verdict = (
    "the graph improves the track." if ratio < 0.99 else
    "dead reckoning wins here: right after a fix the INS has not drifted yet, and the "
    "acoustic factors through an uncertain SSP add error rather than remove it."
    if ratio > 1.01 else
    "no real difference: over so short a run the INS has hardly drifted and the acoustic "
    "factors have not (yet) moved the track."
)
print(f"Over these {len(log.pings)} pings iSAM2's position RMSE is "
      f"{fg['position_rmse_m']:.2f} m against dead reckoning's {dr['position_rmse_m']:.2f} m "
      f"(ratio {ratio:.3f}): {verdict}")
print(f"The graph's SSP error is {fg['ssp_rms_mps']:.2f} m/s RMS against "
      f"{dr['ssp_rms_mps']:.2f} m/s for the cast dead reckoning carries; its contact is "
      f"{fg['contact_horizontal_rmse_m']:.1f} m off horizontally and "
      f"{fg['contact_depth_rmse_m']:.1f} m in depth.")
consistent = fg["position_anees_consistent"]
print(f"iSAM2's position ANEES {fg['position_anees']:.2f} is "
      + ("inside" if consistent else "outside")
      + f" its 95 % bounds [{fg['position_anees_lower']:.2f}, {fg['position_anees_upper']:.2f}]"
      + ("." if consistent else
         ": its covariance does not describe its errors " +
         ("(overconfident)." if fg["position_anees"] > fg["position_anees_upper"]
          else "(too cautious).")))

# %% [markdown]
# ## Sound speed: the cast in use, the estimate and the truth at the last ping

# %%
fig, ax = plt.subplots(figsize=(5, 6))
z_true = log.truth.ssp_depth_m
ax.plot(log.truth.ssp_speed_mps[-1], z_true, "k", lw=2, label="truth (last ping)")
for i, (name, est) in enumerate(estimates.items()):
    e = est.ssp_epoch_of_ping[-1]
    ax.plot(est.ssp_speed_mps[e], est.ssp_depth_m, color=f"C{i}", label=name)
    sd = est.ssp_sigma_mps[e]
    if np.isfinite(sd).all():
        ax.fill_betweenx(est.ssp_depth_m, est.ssp_speed_mps[e] - 2 * sd,
                         est.ssp_speed_mps[e] + 2 * sd, color=f"C{i}", alpha=0.2)
ax.set_ylim(260.0, 0.0)
ax.set(xlabel="sound speed (m/s)", ylabel="depth (m)", title="SSP (bands: 2σ)")
ax.legend()
ax.grid(alpha=0.3)
plt.show()
