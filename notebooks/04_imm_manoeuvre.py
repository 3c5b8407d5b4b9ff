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
# # 4. Manoeuvring platform: IMM mode probabilities against the smoother (seed §5.1, Fig. 10)
#
# The seed handles a manoeuvring platform with an Interacting Multiple Model
# filter: straight, left-turn and right-turn motion models run side by side
# and their probabilities follow the manoeuvre. The factor-graph smoother
# needs no motion model: the INS odometry carries the turns. This notebook
# runs both (and the single-model ABE EKF and dead reckoning) on the seed's
# §5.1 mission — straight legs joined by a left and a right turn — and shows
# the IMM's mode probabilities against the true manoeuvre. The full size is
# the seed-sized preset; the small size (CI) short legs and short turns.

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
overrides = {} if FULL else {
    "trajectory": {"leg_durations_s": [3.0, 3.0, 3.0], "heading_changes_deg": [9.0, -9.0]},
    "world": {"n_contacts": 2},
}
scenario = scenario_with_overrides("seed-5.1-manoeuvre", overrides)
log = scenario.simulate(seed=SEED)
methods = ["dead-reckoning", "abe-ekf", "imm", "isam2"]
config = SmootherConfig()
estimates = {m: METHODS[m](log, config, None) for m in methods}
scores = {m: metrics(log, est) for m, est in estimates.items()}
truth = truth_estimate(log)
print(f"{len(log.pings)} pings over {log.pings.time_s[-1]:.0f} s, "
      f"{len(log.detections)} detections of {len(log.truth.contacts)} contacts")

# %% [markdown]
# ## Plan view

# %%
ax = plot_track(log, estimates)
ax.set_title("seed 5.1 manoeuvre")
plt.show()

# %% [markdown]
# ## IMM mode probabilities against the true manoeuvre (Fig. 10)
#
# The true mode at each ping is the IMM model whose turn rate is nearest the
# true rate of turn (from the true heading).

# %%
imm = estimates["imm"]
mu = np.asarray(imm.info["mode_probability"])
names = list(imm.info["models"])
rates = np.radians(np.asarray(imm.info["turn_rates_deg_s"], dtype=float))
tr = log.truth.track
true_rate = np.gradient(np.unwrap(tr.heading_rad), tr.time_s)
rate_at_ping = np.interp(imm.time_s, tr.time_s, true_rate)
true_mode = np.argmin(np.abs(rate_at_ping[:, None] - rates[None, :]), axis=1)

fig, (ax_mu, ax_rate) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, layout="constrained")
for j, name in enumerate(names):
    ax_mu.plot(imm.time_s, mu[:, j], color=f"C{j}", label=f"μ {name}")
    ax_mu.fill_between(imm.time_s, 0, 1, where=true_mode == j, color=f"C{j}", alpha=0.12,
                       step="mid")
ax_mu.set(ylabel="mode probability", title="IMM (shaded: the true mode)")
ax_mu.legend(loc="center right")
ax_rate.plot(tr.time_s, np.degrees(true_rate), "k")
ax_rate.set(xlabel="time (s)", ylabel="true rate of turn (deg/s)")
for ax in (ax_mu, ax_rate):
    ax.grid(alpha=0.3)
plt.show()

# %%
picked = np.argmax(mu, axis=1)
hit = picked == true_mode
print(f"The IMM's most probable model is the true one at {hit.sum()} of {hit.size} pings "
      f"({100 * hit.mean():.0f} %).")
for j, name in enumerate(names):
    on = true_mode == j
    if on.any():
        print(f"  while the truth is '{name}' ({on.sum()} pings) the IMM gives it on average "
              f"μ = {mu[on, j].mean():.2f}")

# %% [markdown]
# ## Position error against time

# %%
fig, ax = plt.subplots(figsize=(10, 4))
for i, (name, est) in enumerate(estimates.items()):
    err = np.linalg.norm(est.position_m - truth.position_m, axis=1)
    ax.plot(est.time_s, err, color=f"C{i}", label=name)
ax.set(xlabel="time (s)", ylabel="3-D position error (m)")
ax.grid(alpha=0.3)
ax.legend()
plt.show()

# %%
for name, m in scores.items():
    print(f"{name:>15}: position RMSE {m['position_rmse_m']:.2f} m, final "
          f"{m['position_final_error_m']:.2f} m, ANEES {m['position_anees']:.2f} "
          f"[{m['position_anees_lower']:.2f}, {m['position_anees_upper']:.2f}], "
          f"{1e3 * m['run_time_s'] / max(m['n_pings'], 1):.1f} ms per ping")
ranked = sorted(scores, key=lambda n: scores[n]["position_rmse_m"])
print(f"Lowest position RMSE: {ranked[0]} ({scores[ranked[0]]['position_rmse_m']:.2f} m); "
      f"highest: {ranked[-1]} ({scores[ranked[-1]]['position_rmse_m']:.2f} m).")
gain = scores["abe-ekf"]["position_rmse_m"] - scores["imm"]["position_rmse_m"]
print(f"The IMM is {abs(gain):.2f} m {'better' if gain > 0 else 'worse'} than the single-model "
      "ABE EKF in position RMSE.")
lead = scores["imm"]["position_rmse_m"] - scores["isam2"]["position_rmse_m"]
print(f"The smoother (isam2) {'beats' if lead > 0 else 'loses to'} the IMM by {abs(lead):.2f} m "
      "of position RMSE" + (": here the baseline wins." if lead <= 0 else "."))
