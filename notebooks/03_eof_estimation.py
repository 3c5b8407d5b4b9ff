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
# # 3. EOF modelling and coefficient estimation (seed §4.2)
#
# The sound speed profile is not measured along the track: it is modelled
# as the mean of the region's historical casts plus a few Empirical
# Orthogonal Functions, c(z) = c̄(z) + Σ a_k φ_k(z), and the coefficients
# a are estimated with the track and the contacts. This notebook builds the
# basis the smoother uses from the log's casts (mean + 3 EOFs from four
# casts, as in the seed), shows how well it can represent the true water
# column, and compares the coefficients the graph estimates with the best
# the basis could do (the projection of the truth).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.backend.graph import SmootherConfig, build_ssp_model
from graphslam.backend.metrics import metrics
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "small")  # "small" (CI) or "full"
SEED = 2

# %%
FULL = SIZE == "full"
overrides = {"trajectory": {"duration_s": 600.0 if FULL else 6.0}}
if not FULL:
    overrides["world"] = {"n_contacts": 3}
log = scenario_with_overrides("seed-4.2-eof", overrides).simulate(seed=SEED)
config = SmootherConfig().with_options(eof_epoch_pings=None if not FULL else 100)
start = log.navfix.east_m[0], log.navfix.north_m[0]
model, group = build_ssp_model(log, config, *start)
basis = model.basis
print(f"{len(log.pings)} pings; EOF group '{group}': {basis.n_casts} casts, "
      f"{basis.n_modes} modes on {basis.depth_m.size} depth nodes "
      f"({basis.depth_m[0]:.0f} to {basis.depth_m[-1]:.0f} m)")

# %% [markdown]
# ## The basis: casts, mean and modes

# %%
casts = [p for p, g in zip(log.cast_profiles(), log.casts.group, strict=True) if g == group]
fig, (ax_c, ax_m) = plt.subplots(1, 2, figsize=(10, 6), sharey=True, layout="constrained")
for p in casts:
    ax_c.plot(p.speed_mps, p.depth_m, color="0.6", lw=1)
ax_c.plot(basis.mean_mps, basis.depth_m, "k", lw=2, label="mean c̄(z)")
ax_c.set(xlabel="sound speed (m/s)", ylabel="depth (m)", title=f"casts of group '{group}'")
ax_c.legend()
sigma = np.sqrt(basis.prior_variance)
for k in range(basis.n_modes):
    ax_m.plot(sigma[k] * basis.modes[k], basis.depth_m,
              label=f"σ_{k + 1} φ_{k + 1} ({100 * basis.explained_variance_ratio[k]:.1f} %)")
ax_m.set(xlabel="mode × prior σ (m/s)", title="EOFs, scaled by their prior σ")
ax_m.legend()
ax_c.set_ylim(basis.depth_m[-1], 0.0)
for ax in (ax_c, ax_m):
    ax.grid(alpha=0.3)
plt.show()
print("explained variance: " + ", ".join(
    f"mode {k + 1} {100 * v:.1f} %" for k, v in enumerate(basis.explained_variance_ratio)))
print("prior σ of the coefficients: " + ", ".join(f"{s:.2f} m/s" for s in sigma))

# %% [markdown]
# ## How well can the basis describe the water the boat is in?
#
# The true profile at each ping, projected on the basis (least squares):
# the best any estimator using this basis can do.

# %%
z = basis.depth_m
true_at_nodes = np.array([
    np.interp(z, log.truth.ssp_depth_m, row, left=np.nan, right=np.nan)
    for row in log.truth.ssp_speed_mps
])
ok = np.isfinite(true_at_nodes).all(axis=0)
a_true = np.array([basis.modes[:, ok] @ (row[ok] - basis.mean_mps[ok]) for row in true_at_nodes])
best = basis.mean_mps[None, ok] + a_true @ basis.modes[:, ok]
rms_mean = np.sqrt(np.mean((true_at_nodes[:, ok] - basis.mean_mps[ok]) ** 2))
rms_best = np.sqrt(np.mean((true_at_nodes[:, ok] - best) ** 2))
print(f"RMS error of the cast mean against the truth: {rms_mean:.2f} m/s; of the best "
      f"{basis.n_modes}-mode fit: {rms_best:.2f} m/s (over {ok.sum()} nodes, all pings).")
print(f"The basis can remove {100 * (1 - rms_best / rms_mean):.0f} % of the mean's error; the "
      f"remaining {rms_best:.2f} m/s is water no combination of these casts describes.")

# %% [markdown]
# ## Coefficients estimated by the graph (iSAM2) against the projection of the truth

# %%
est = METHODS["isam2"](log, config, None)
m_fg = metrics(log, est)
m_dr = metrics(log, METHODS["dead-reckoning"](log, config, None))
epochs = est.ssp_epoch_of_ping
t = est.time_s
fig, axes = plt.subplots(1, basis.n_modes, figsize=(4 * basis.n_modes, 3.5),
                         layout="constrained", squeeze=False)
for k, ax in enumerate(axes[0]):
    a = est.eof_coefficients[epochs, k]
    s = np.sqrt(est.eof_cov[epochs, k, k])
    ax.plot(t, a_true[:, k], "k", label="truth projected")
    ax.plot(t, a, "C0", label="iSAM2")
    ax.fill_between(t, a - 2 * s, a + 2 * s, color="C0", alpha=0.2)
    ax.axhspan(-2 * sigma[k], 2 * sigma[k], color="0.9", zorder=0, label="prior ±2σ")
    ax.set(xlabel="time (s)", ylabel=f"a_{k + 1} (m/s)")
    ax.grid(alpha=0.3)
axes[0][0].legend()
plt.show()

# %%
a_last = est.eof_coefficients[epochs[-1]]
s_last = np.sqrt(np.diag(est.eof_cov[epochs[-1]]))
for k in range(basis.n_modes):
    z_score = (a_last[k] - a_true[-1, k]) / s_last[k]
    print(f"a_{k + 1}: estimated {a_last[k]:+.2f} ± {s_last[k]:.2f} m/s, truth projected "
          f"{a_true[-1, k]:+.2f} m/s ({z_score:+.1f} σ); prior σ {sigma[k]:.2f} m/s, "
          f"shrunk to {100 * s_last[k] / sigma[k]:.0f} %")
print(f"SSP RMS over the insonified column: iSAM2 {m_fg['ssp_rms_mps']:.2f} m/s, dead "
      f"reckoning with the log's first historical cast {m_dr['ssp_rms_mps']:.2f} m/s, best "
      f"basis fit {rms_best:.2f} m/s (the latter over the whole basis grid).")
if m_fg["ssp_rms_mps"] > m_dr["ssp_rms_mps"]:
    print("Here a single historical cast beats the estimated profile: the estimate has not "
          "been pulled far enough from the prior by these pings.")
else:
    print("The estimated profile is closer to the truth than that single cast.")
