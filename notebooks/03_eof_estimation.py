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
# # 3. EOF modelling and coefficient estimation (seed §4.2)
#
# The sound speed profile is not measured along the track: it is modelled
# as the mean of the region's historical casts plus a few Empirical
# Orthogonal Functions, c(z) = c̄(z) + Σ a_k φ_k(z), and the coefficients
# a are estimated with the track and the contacts. This notebook builds the
# basis the estimators use from the log's casts (mean + 3 EOFs from four
# casts, as in the seed), shows how well it can represent the true water
# column, and follows the coefficients as the pings come in (the seed's
# Fig. 9, bottom middle) for the seed's ABE EKF and for the factor graph,
# against the best the basis could do (the projection of the truth), and
# the profile they describe against the truth in the column the sonar
# insonifies.
#
# The default size is the preset itself: 10 minutes (401 pings) at the
# shelf break with 15 contacts, about 2 minutes here.
# `GRAPHSLAM_NOTEBOOK_SIZE=tiny` (what CI runs) keeps 5 pings and 3
# contacts: it exercises the code and shows nothing.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.backend.graph import SmootherConfig, build_ssp_model
from graphslam.backend.metrics import metrics, truth_estimate
from graphslam.plots.notebook import log_until, method_colour
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "default")  # "default" or "tiny" (CI)
SEED = None  # None: the preset's own seed (42)

# %%
TINY = SIZE in ("tiny", "small")
overrides = {"trajectory": {"duration_s": 6.0}, "world": {"n_contacts": 3}} if TINY else {}
log = scenario_with_overrides("seed-4.2-eof", overrides).simulate(seed=SEED)
config = SmootherConfig()  # one SSP epoch for the whole log: one set of coefficients
start = log.navfix.east_m[0], log.navfix.north_m[0]
model, group = build_ssp_model(log, config, *start)
basis = model.basis
print(f"size {SIZE!r}, seed {log.meta['seed']}: {len(log.pings)} pings; EOF group '{group}': "
      f"{basis.n_casts} casts, {basis.n_modes} modes on {basis.depth_m.size} depth nodes "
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

# The column the sonar insonifies (as the metrics define it): from the sonar down to the
# deepest contact or fan cell. What the returns can tell about the profile lies there.
bottom_m = max(np.nanmax(log.truth.contacts.depth_m), np.nanmax(log.truth.fan_depth_m))
sonar_depth_m = truth_estimate(log).position_m[:, 2]
col = ok & (z <= bottom_m)


def column_rms(k, speed_at_nodes):
    # RMS over the insonified nodes at ping k of a profile on the basis grid, against the truth.
    here = col & (z >= sonar_depth_m[k])
    return float(np.sqrt(np.mean((speed_at_nodes[here] - true_at_nodes[k, here]) ** 2)))


a_col = np.array([np.linalg.lstsq(basis.modes[:, col].T, row[col] - basis.mean_mps[col],
                                  rcond=None)[0] for row in true_at_nodes])

# %% [markdown]
# ## The coefficients as the pings come in (Fig. 9, bottom middle)
#
# Each estimator run on the log as it stood after its first N pings: the
# ABE EKF's state at ping N, and the factor graph's estimate from those
# pings (the batch smoother on them: what online iSAM2 holds at ping N),
# with one set of coefficients for the whole run as in the seed. Black: the
# projection of the true profile averaged over those pings (the best one
# set of coefficients can do); bands: ±2σ; grey: the prior ±2σ. Below,
# the profile each describes at ping N against the true profile there, over
# the insonified column, beside the cast mean (the prior) and the best the
# basis could do at that ping.

# %%
K = len(log.pings)
counts = sorted({n for n in (3, 6, 12, 25, 50, 100, 200, K) if n <= K})
mapped = ("abe-ekf", "batch")
runs = {m: [] for m in mapped}
for n in counts:
    part = log_until(log, n)
    for m in mapped:
        est = METHODS[m](part, config, None)
        e = est.ssp_epoch_of_ping[-1]
        runs[m].append((est.eof_coefficients[e], np.sqrt(np.diag(est.eof_cov[e])),
                        column_rms(n - 1, basis.mean_mps + est.eof_coefficients[e] @ basis.modes)))
target = np.array([a_true[:n].mean(axis=0) for n in counts])
prior_rms = [column_rms(n - 1, basis.mean_mps) for n in counts]
floor_rms = [column_rms(n - 1, basis.mean_mps + a_col[n - 1] @ basis.modes) for n in counts]

fig, axes = plt.subplots(1, basis.n_modes, figsize=(4.5 * basis.n_modes, 3.8),
                         layout="constrained", squeeze=False)
for k, ax in enumerate(axes[0]):
    ax.axhspan(-2 * sigma[k], 2 * sigma[k], color="0.92", zorder=0, label="prior ±2σ")
    ax.plot(counts, target[:, k], "k", marker=".", label="truth projected")
    for m in mapped:
        a = np.array([r[0][k] for r in runs[m]])
        sd = np.array([r[1][k] for r in runs[m]])
        ax.plot(counts, a, color=method_colour(m), marker="o", ms=3, label=m)
        ax.fill_between(counts, a - 2 * sd, a + 2 * sd, color=method_colour(m), alpha=0.2)
    ax.set_xscale("log")
    ax.set(xlabel="pings used", ylabel=f"a_{k + 1} (m/s)", title=f"mode {k + 1}")
    ax.grid(alpha=0.3)
axes[0][0].legend(fontsize=8)
plt.show()

fig, ax = plt.subplots(figsize=(7, 3.8), layout="constrained")
ax.plot(counts, prior_rms, color="0.5", ls="--", marker=".", label="cast mean (the prior)")
ax.plot(counts, floor_rms, "k", marker=".", label="best basis fit")
for m in mapped:
    ax.plot(counts, [r[2] for r in runs[m]], color=method_colour(m), marker="o", ms=3, label=m)
ax.set_xscale("log")
ax.set_yscale("log")
ax.set(xlabel="pings used", ylabel="RMS error at ping N (m/s, log)",
       title=f"the profile at ping N, sonar to {bottom_m:.0f} m, against the truth")
ax.grid(alpha=0.3, which="both")
ax.legend(fontsize=8)
plt.show()

# %%
for m in mapped:
    a, sd, rms_last = runs[m][-1]
    zs = (a - target[-1]) / sd
    first = np.abs(runs[m][0][0] - target[0])
    print(f"{m} after {K} pings: " + "; ".join(
        f"a_{k + 1} {a[k]:+.2f} ± {sd[k]:.2f} m/s (truth {target[-1, k]:+.2f}, {zs[k]:+.1f} σ, "
        f"σ {100 * sd[k] / sigma[k]:.0f} % of the prior)" for k in range(basis.n_modes)))
    print(f"  distance to the truth's projection: mode 1 {first[0]:.1f} m/s after {counts[0]} "
          f"pings, {abs(a[0] - target[-1, 0]):.1f} m/s after {K}"
          + ("; " + ", ".join(f"a_{k + 1} {zs[k]:+.1f} σ" for k in np.flatnonzero(np.abs(zs) > 2))
             + " off: its σ is tighter than its error." if np.any(np.abs(zs) > 2) else "."))
    print(f"  its profile at the ping: {runs[m][0][2]:.2f} m/s RMS after {counts[0]} pings, "
          f"{rms_last:.2f} m/s after {K} (cast mean {prior_rms[-1]:.2f}, best basis fit "
          f"{floor_rms[-1]:.2f}).")

# %% [markdown]
# ## When the water changes along the track: SSP epochs
#
# Over these 10 minutes the shelf-break water changes (the truth's
# projection moves above), and one set of coefficients can only follow its
# average. The smoother can instead start a new set every 100 pings, tied
# to the previous one by a random walk (`eof_epoch_pings = 100`, not the
# default; docs/configuration.md). Its coefficients per epoch, against the
# projection of the truth at each ping:

# %%
epoch_config = SmootherConfig().with_options(eof_epoch_pings=100)
est = METHODS["batch"](log, epoch_config, None)
m_ep = metrics(log, est)
m_one = metrics(log, METHODS["batch"](log, config, None))
m_ekf = metrics(log, METHODS["abe-ekf"](log, config, None))
m_dr = metrics(log, METHODS["dead-reckoning"](log, config, None))
epochs = est.ssp_epoch_of_ping
t = est.time_s
fig, axes = plt.subplots(1, basis.n_modes, figsize=(4.5 * basis.n_modes, 3.5),
                         layout="constrained", squeeze=False)
for k, ax in enumerate(axes[0]):
    a = est.eof_coefficients[epochs, k]
    s = np.sqrt(est.eof_cov[epochs, k, k])
    ax.axhspan(-2 * sigma[k], 2 * sigma[k], color="0.92", zorder=0, label="prior ±2σ")
    ax.plot(t, a_true[:, k], "k", label="truth projected")
    ax.plot(t, a, color=method_colour("batch"), label="batch, 100-ping epochs")
    ax.fill_between(t, a - 2 * s, a + 2 * s, color=method_colour("batch"), alpha=0.2)
    lo = min(np.min(a - 2 * s), np.min(a_true[:, k]))
    hi = max(np.max(a + 2 * s), np.max(a_true[:, k]))
    ax.set_ylim(lo - 0.15 * (hi - lo), hi + 0.15 * (hi - lo))  # the data, not the prior's span
    ax.set(xlabel="time (s)", ylabel=f"a_{k + 1} (m/s)")
    ax.grid(alpha=0.3)
axes[0][0].legend(fontsize=8)
plt.show()

# %%
a_last = est.eof_coefficients[epochs[-1]]
s_last = np.sqrt(np.diag(est.eof_cov[epochs[-1]]))
z_epoch = (a_last - a_true[-1]) / s_last
for k in range(basis.n_modes):
    print(f"a_{k + 1} in the last epoch: {a_last[k]:+.2f} ± {s_last[k]:.2f} m/s, truth projected "
          f"at the last ping {a_true[-1, k]:+.2f} m/s ({z_epoch[k]:+.1f} σ"
          + (", outside 2σ)" if abs(z_epoch[k]) > 2 else ")"))
print(f"SSP RMS over the insonified column: batch with 100-ping epochs {m_ep['ssp_rms_mps']:.2f} "
      f"m/s, batch with one set {m_one['ssp_rms_mps']:.2f} m/s, ABE EKF "
      f"{m_ekf['ssp_rms_mps']:.2f} m/s; dead reckoning with the log's first historical cast "
      f"{m_dr['ssp_rms_mps']:.2f} m/s; the best basis fit {rms_best:.2f} m/s (over the whole "
      "basis grid).")
best = min(("batch, epochs", m_ep), ("batch, one set", m_one), ("abe-ekf", m_ekf),
           key=lambda x: x[1]["ssp_rms_mps"])
print(f"Closest profile: {best[0]}; "
      + ("every estimate is closer to the truth than the single historical cast."
         if max(m_ep["ssp_rms_mps"], m_one["ssp_rms_mps"], m_ekf["ssp_rms_mps"])
         < m_dr["ssp_rms_mps"] else
         "a single historical cast beats at least one estimate here."))
checks = {
    "n_pings": K,
    "column_rms_first_mps": {m: runs[m][0][2] for m in mapped},
    "column_rms_last_mps": {m: runs[m][-1][2] for m in mapped},
    "prior_column_rms_last_mps": prior_rms[-1],
    "floor_column_rms_last_mps": floor_rms[-1],
    "z_single_set": {m: ((runs[m][-1][0] - target[-1]) / runs[m][-1][1]).tolist() for m in mapped},
    "sigma_over_prior": {m: (runs[m][-1][1] / sigma).tolist() for m in mapped},
    "mode1_error_first_mps": {m: float(abs(runs[m][0][0][0] - target[0, 0])) for m in mapped},
    "mode1_error_last_mps": {m: float(abs(runs[m][-1][0][0] - target[-1, 0])) for m in mapped},
    "z_epochs": z_epoch.tolist(),
    "ssp_rms_mps": {"batch-epochs": m_ep["ssp_rms_mps"], "batch": m_one["ssp_rms_mps"],
                    "abe-ekf": m_ekf["ssp_rms_mps"], "dead-reckoning": m_dr["ssp_rms_mps"]},
}
