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
# # 5. Contact revisits: FastSLAM against iSAM2 (seed §5.2, Fig. 11)
#
# The seed's FastSLAM keeps one map of contacts per particle; a turn that
# brings the sonar back over contacts seen before lets it correct the drift
# accumulated in between. The factor graph does the same by adding the
# revisit's factors to the contacts' existing variables. This notebook runs
# both, with dead reckoning as the baseline, on the seed's §5.2 mission: a
# leg, a loop, and a return over the same contacts. The full size is the
# preset (12 contacts, an 1800 m leg); the small size (CI) a tight loop over
# three contacts, too short for much drift: it exercises the code, the full
# size shows the effect.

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
    "trajectory": {"leg_length_m": 8.0, "turn_rate_deg_s": 30.0},
    "world": {"extra_contacts": [[123.25, -150.0], [123.38, -250.0], [123.52, -80.0]]},
}
log = scenario_with_overrides("seed-5.2-revisit", overrides).simulate(seed=SEED)
methods = ["dead-reckoning", "fastslam", "isam2"]
config = SmootherConfig()
estimates = {m: METHODS[m](log, config, None) for m in methods}
scores = {m: metrics(log, est) for m, est in estimates.items()}
truth = truth_estimate(log)

tr = log.truth.track
turning = np.abs(np.gradient(np.unwrap(tr.heading_rad), tr.time_s)) > np.radians(0.5)
t_turn = (tr.time_s[turning].min(), tr.time_s[turning].max()) if turning.any() else None
ping_t = log.pings.time_s[log.detections.ping_index]
source = log.truth.association.contact_id
before = set(source[(source >= 0) & (ping_t < t_turn[0])].tolist()) if t_turn else set()
after = set(source[(source >= 0) & (ping_t > t_turn[1])].tolist()) if t_turn else set()
revisited = sorted(before & after)
print(f"{len(log.pings)} pings, {len(log.detections)} detections of "
      f"{len(log.truth.contacts)} contacts; turning from {t_turn[0]:.0f} to {t_turn[1]:.0f} s; "
      f"contacts seen before and after the turn: {len(revisited)} of {len(log.truth.contacts)}")

# %% [markdown]
# ## Plan view

# %%
ax = plot_track(log, estimates)
ax.set_title("seed 5.2 revisit")
plt.show()

# %% [markdown]
# ## Position error against time (the turn shaded), and FastSLAM's effective sample size

# %%
fig, (ax_e, ax_n) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, layout="constrained")
for i, (name, est) in enumerate(estimates.items()):
    err = np.linalg.norm(est.position_m - truth.position_m, axis=1)
    ax_e.plot(est.time_s, err, color=f"C{i}", label=name)
fs = estimates["fastslam"]
ess = np.asarray(fs.info["ess"], dtype=float)
resampled = np.asarray(fs.info["resampled"], dtype=bool)
ax_n.plot(fs.time_s, ess, "C1", label="ESS")
ax_n.plot(fs.time_s[resampled], ess[resampled], "kx", label="resampled")
ax_n.axhline(fs.info["n_particles"], color="0.5", ls=":", label="particles")
for ax in (ax_e, ax_n):
    if t_turn:
        ax.axvspan(*t_turn, color="0.9", zorder=0)
    ax.grid(alpha=0.3)
    ax.legend()
ax_e.set(ylabel="3-D position error (m)")
ax_n.set(xlabel="time (s)", ylabel="effective sample size")
plt.show()

# %% [markdown]
# ## Each contact's horizontal error (Fig. 11)

# %%
tc = log.truth.contacts
fig, ax = plt.subplots(figsize=(10, 3.5))
width = 0.4
per_method = {}
for i, name in enumerate(("fastslam", "isam2")):
    est = estimates[name]
    errs = np.full(len(tc), np.nan)
    for j, cid in enumerate(tc.contact_id):
        rows = np.flatnonzero(est.contact_id == cid)
        if rows.size:
            errs[j] = np.hypot(est.contact_m[rows[0], 0] - tc.east_m[j],
                               est.contact_m[rows[0], 1] - tc.north_m[j])
    per_method[name] = errs
    ax.bar(np.arange(len(tc)) + (i - 0.5) * width, errs, width, label=name, color=f"C{i + 1}")
ax.set_xticks(np.arange(len(tc)),
              [f"{c}{'*' if c in revisited else ''}" for c in tc.contact_id])
ax.set(xlabel="contact id (* revisited)", ylabel="horizontal error (m)")
ax.legend()
ax.grid(alpha=0.3, axis="y")
plt.show()

# %%
for name, m in scores.items():
    print(f"{name:>15}: position RMSE {m['position_rmse_m']:.2f} m, final "
          f"{m['position_final_error_m']:.2f} m; contacts matched {m['contact_n_matched']} of "
          f"{len(tc)}, horizontal RMSE {m['contact_horizontal_rmse_m']:.1f} m, depth RMSE "
          f"{m['contact_depth_rmse_m']:.1f} m; {1e3 * m['run_time_s'] / m['n_pings']:.1f} ms/ping")
fs_m, fg_m, dr_m = scores["fastslam"], scores["isam2"], scores["dead-reckoning"]
winner = "FastSLAM" if fs_m["position_rmse_m"] < fg_m["position_rmse_m"] else "iSAM2"
print(f"Track: {winner} has the lower position RMSE (FastSLAM {fs_m['position_rmse_m']:.2f} m, "
      f"iSAM2 {fg_m['position_rmse_m']:.2f} m, dead reckoning {dr_m['position_rmse_m']:.2f} m).")
both = np.isfinite(per_method["fastslam"]) & np.isfinite(per_method["isam2"])
if both.any():
    n_fs = int(np.sum(per_method["fastslam"][both] < per_method["isam2"][both]))
    print(f"Contacts estimated by both: {both.sum()}; FastSLAM is closer on {n_fs}, iSAM2 on "
          f"{int(both.sum()) - n_fs}.")
print(f"FastSLAM resampled {int(resampled.sum())} times; its lowest ESS was {ess.min():.0f} of "
      f"{fs.info['n_particles']} particles.")
