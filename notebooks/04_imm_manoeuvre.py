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
# # 4. Manoeuvring platform: IMM mode probabilities against the smoother (seed §5.1, Fig. 10)
#
# The seed handles a manoeuvring platform with an Interacting Multiple Model
# filter: straight, left-turn and right-turn motion models run side by side
# and their probabilities follow the manoeuvre. The factor-graph smoother
# needs no motion model: the INS odometry carries the turns. This notebook
# runs both (and the single-model ABE EKF and dead reckoning) on the seed's
# §5.1 mission — 150 s legs joined by a 90° right and a 120° left turn at
# 1.5°/s, 20 contacts — and shows the IMM's mode probabilities against the
# true manoeuvre.
#
# The default size is the preset itself (394 pings; about 1.5 minutes here).
# The smoother runs as the batch smoother, whose estimate is the one online
# iSAM2 ends with, in a fraction of iSAM2's time. `GRAPHSLAM_NOTEBOOK_SIZE=tiny`
# (what CI runs) has 3 s legs and 9° turns: it exercises the code and shows
# nothing.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.backend.graph import SmootherConfig
from graphslam.backend.metrics import metrics, truth_estimate
from graphslam.plots.notebook import method_colour, plot_plan
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "default")  # "default" or "tiny" (CI)
SEED = None  # None: the preset's own seed (51)

# %%
TINY = SIZE in ("tiny", "small")
overrides = {
    "trajectory": {"leg_durations_s": [3.0, 3.0, 3.0], "heading_changes_deg": [9.0, -9.0]},
    "world": {"n_contacts": 2},
} if TINY else {}
scenario = scenario_with_overrides("seed-5.1-manoeuvre", overrides)
log = scenario.simulate(seed=SEED)
methods = ["dead-reckoning", "abe-ekf", "imm", "batch"]
config = SmootherConfig()
estimates = {m: METHODS[m](log, config, None) for m in methods}
scores = {m: metrics(log, est) for m, est in estimates.items()}
truth = truth_estimate(log)
print(f"size {SIZE!r}, seed {log.meta['seed']}: {len(log.pings)} pings over "
      f"{log.pings.time_s[-1]:.0f} s, {len(log.detections)} detections of "
      f"{len(log.truth.contacts)} contacts")
print("Run time: " + ", ".join(f"{m} {s['run_time_s']:.0f} s" for m, s in scores.items()))

# %% [markdown]
# ## Plan view

# %%
ax = plot_plan(log, estimates, n_ellipses=0, contacts_of=("batch",))
ax.set_title(f"seed 5.1 manoeuvre: {len(log.pings)} pings (x: the smoother's contacts)")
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
#
# Left: the 3-D error against the truth. Right: the horizontal error *since
# the fix* (the error at a ping minus that at the first ping) of the fused
# methods, which removes the start fix's offset — common to all of them and
# beyond any contact's reach — and leaves what the methods differ in.
# Shaded: the turns.

# %%
fig, (ax, ax_d) = plt.subplots(1, 2, figsize=(14, 4), layout="constrained")
for i, (name, est) in enumerate(estimates.items()):
    d = est.position_m - truth.position_m
    style = {"color": method_colour(name, i), "ls": "--" if name == "dead-reckoning" else "-",
             "label": name}
    ax.plot(est.time_s, np.linalg.norm(d, axis=1), **style)
    if name != "dead-reckoning":
        ax_d.plot(est.time_s, np.linalg.norm(d[:, :2] - d[0, :2], axis=1), **style)
for a in (ax, ax_d):
    a.fill_between(imm.time_s, 0, 1, where=true_mode != 0, color="0.85", step="mid",
                   transform=a.get_xaxis_transform(), zorder=0)
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
ax.set(xlabel="time (s)", ylabel="3-D position error (m)", title="position error")
ax_d.set(xlabel="time (s)", ylabel="horizontal error since the fix (m)",
         title="since the fix (fused methods)")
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
lead = scores["imm"]["position_rmse_m"] - scores["batch"]["position_rmse_m"]
print(f"The smoother (batch) {'beats' if lead > 0 else 'loses to'} the IMM by {abs(lead):.2f} m "
      "of position RMSE" + (": here the baseline wins." if lead <= 0 else "."))
fix_error = float(np.linalg.norm(estimates["dead-reckoning"].position_m[0, :2]
                                 - truth.position_m[0, :2]))
print(f"The start fix is {fix_error:.2f} m off, and no contact can remove that offset: it is the "
      "floor under every method's error; dead reckoning ends "
      f"{scores['dead-reckoning']['position_final_error_m']:.0f} m off.")
turn_pings = true_mode != 0
turn_err = {n: float(np.sqrt(np.mean(np.sum(
    (e.position_m[turn_pings] - truth.position_m[turn_pings]) ** 2, axis=1))))
    for n, e in estimates.items()} if turn_pings.any() else {}
if turn_err:
    print("Position RMSE over the turning pings only: " + ", ".join(
        f"{n} {v:.2f} m" for n, v in turn_err.items()) + ".")
checks = {
    "n_pings": len(log.pings),
    "correct_mode_fraction": float(hit.mean()),
    "mean_mu_of_true_mode": {names[j]: float(mu[true_mode == j, j].mean())
                             for j in range(len(names)) if (true_mode == j).any()},
    "position_rmse_m": {n: s["position_rmse_m"] for n, s in scores.items()},
}
