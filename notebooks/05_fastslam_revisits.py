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
# # 5. Contact revisits: FastSLAM, the ABE EKF and the smoother (seed §5.2, Fig. 11)
#
# The seed's FastSLAM keeps one map of contacts per particle; a turn that
# brings the sonar back over contacts seen before lets it correct the drift
# accumulated in between ("the red track shows the platform making a major
# correction ... when it sees the previously visited contacts for the
# second time"). The factor graph does the same by adding the revisit's
# factors to the contacts' existing variables. This notebook runs FastSLAM,
# the single-model ABE EKF, the batch smoother and dead reckoning on the
# seed's §5.2 mission: a 1.8 km leg west past 12 contacts, a loop (90°
# left, 270° right at 2°/s), and the return east over the same contacts.
#
# The default size is the preset itself (1,081 pings; about 6 minutes
# here). The smoother runs as the batch smoother: online iSAM2 ends on the
# same estimate (position RMSE 6.55 m for both on this seed) but takes about
# ten times as long (211 s against 18 s here).
# FastSLAM and the EKF are filters, so their track at a ping is what they
# knew *then*: the correction at the revisit shows in them as a step. The
# smoother's track is the whole mission's best estimate, corrected
# everywhere at once. `GRAPHSLAM_NOTEBOOK_SIZE=tiny` (what CI runs) is a
# tight loop over three contacts: it exercises the code and shows nothing.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.backend.graph import SmootherConfig
from graphslam.backend.metrics import metrics, truth_estimate
from graphslam.plots.notebook import MissionFrame, frame_limits, method_colour, plot_plan
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "default")  # "default" or "tiny" (CI)
SEED = None  # None: the preset's own seed (52)

# %%
TINY = SIZE in ("tiny", "small")
overrides = {
    "trajectory": {"leg_length_m": 8.0, "turn_rate_deg_s": 30.0},
    "world": {"extra_contacts": [[123.25, -150.0], [123.38, -250.0], [123.52, -80.0]]},
} if TINY else {}
log = scenario_with_overrides("seed-5.2-revisit", overrides).simulate(seed=SEED)
methods = ["dead-reckoning", "abe-ekf", "fastslam", "batch"]
online = ("abe-ekf", "fastslam")
config = SmootherConfig()
estimates = {m: METHODS[m](log, config, None) for m in methods}
scores = {m: metrics(log, est) for m, est in estimates.items()}
truth = truth_estimate(log)

tr = log.truth.track
turning = np.abs(np.gradient(np.unwrap(tr.heading_rad), tr.time_s)) > np.radians(0.5)
t_turn = (tr.time_s[turning].min(), tr.time_s[turning].max())
ping_t = log.pings.time_s[log.detections.ping_index]
source = log.truth.association.contact_id
before = set(source[(source >= 0) & (ping_t < t_turn[0])].tolist())
after = set(source[(source >= 0) & (ping_t > t_turn[1])].tolist())
revisited = sorted(before & after)
# The revisit: the first detection, after the turn began, of a contact seen before it and
# then out of sight for at least a minute.
GAP_S = 60.0
t_revisit = np.inf
for c in before:
    seen = np.sort(ping_t[source == c])
    back = np.flatnonzero((np.diff(seen) >= GAP_S) & (seen[1:] > t_turn[0]))
    if back.size:
        t_revisit = min(t_revisit, float(seen[1:][back[0]]))
k_revisit = int(np.searchsorted(log.pings.time_s, t_revisit)) if np.isfinite(t_revisit) else None
print(f"size {SIZE!r}, seed {log.meta['seed']}: {len(log.pings)} pings over "
      f"{log.pings.time_s[-1]:.0f} s, {len(log.detections)} detections of "
      f"{len(log.truth.contacts)} contacts; turning from {t_turn[0]:.0f} to {t_turn[1]:.0f} s")
print(f"Contacts seen before and after the turn: {len(revisited)} of {len(log.truth.contacts)}; "
      + (f"the first one back in view after {GAP_S:.0f} s or more out of it: at {t_revisit:.1f} s "
         f"(ping {k_revisit + 1})." if k_revisit is not None else "none comes back into view."))
print("Run time: " + ", ".join(f"{m} {s['run_time_s']:.0f} s" for m, s in scores.items()))

# %% [markdown]
# ## Plan view (Fig. 11a/b)
#
# Left, the whole mission: the dead-reckoned track (grey, dashed) drifts
# away; the estimates stay on the truth (x: the smoother's contacts).
# Right, around the revisit (circle on the true track): the filters'
# tracks as they ran, each marked at the revisit ping — where they jump
# back towards the contacts they mapped on the way out.

# %%
frame = MissionFrame.of(log)
fig, (ax_all, ax_loop) = plt.subplots(1, 2, figsize=(15, 5.5), width_ratios=(2.3, 1),
                                      layout="constrained")
plot_plan(log, estimates, ax=ax_all, n_ellipses=0, contacts_of=("batch",))
ax_all.set_title(f"seed 5.2: {len(log.pings)} pings, {len(log.truth.contacts)} contacts")
marks = {"revisit (truth)": (k_revisit, "o")} if k_revisit is not None else {}
plot_plan(log, {m: estimates[m] for m in ("dead-reckoning", *online)}, ax=ax_loop,
          n_ellipses=0, contacts_of=(), marks=marks)
t_mid = t_revisit if k_revisit is not None else t_turn[1]
near = np.abs(log.pings.time_s - t_mid) <= 45.0
zx, zy = [], []
for m in online:
    x, y = frame.xy(*estimates[m].position_m[:, :2].T)
    zx.append(x[near])
    zy.append(y[near])
    if k_revisit is not None:
        ax_loop.plot(x[k_revisit], y[k_revisit], "o", color=method_colour(m), ms=8, mfc="none",
                     mew=1.5)
x, y = frame.xy(truth.position_m[near, 0], truth.position_m[near, 1])
frame_limits(ax_loop, np.concatenate([x, *zx]), np.concatenate([y, *zy]))
ax_loop.set_title("±45 s around the revisit")
ax_loop.legend(fontsize=7, loc="lower right")
plt.show()

# %% [markdown]
# ## Position error against time (the turn shaded, the revisit dotted)
#
# Top: the horizontal error against the truth. Middle: the error *since
# the fix* (the error at a ping minus the error at the first ping), which
# removes the start fix's offset that no contact can correct. Bottom:
# FastSLAM's effective sample size and its resamplings.

# %%
fig, (ax_e, ax_d, ax_n) = plt.subplots(3, 1, figsize=(11, 9), sharex=True, layout="constrained")
since_fix = {}
for i, (name, est) in enumerate(estimates.items()):
    d = est.position_m[:, :2] - truth.position_m[:, :2]
    since_fix[name] = np.linalg.norm(d - d[0], axis=1)
    ls = "--" if name == "dead-reckoning" else "-"
    ax_e.plot(est.time_s, np.linalg.norm(d, axis=1), color=method_colour(name, i), ls=ls,
              label=name)
    ax_d.plot(est.time_s, since_fix[name], color=method_colour(name, i), ls=ls, label=name)
fs = estimates["fastslam"]
ess = np.asarray(fs.info["ess"], dtype=float)
resampled = np.asarray(fs.info["resampled"], dtype=bool)
ax_n.plot(fs.time_s, ess, color=method_colour("fastslam"), label="ESS")
ax_n.plot(fs.time_s[resampled], ess[resampled], "k|", ms=8, label="resampled")
ax_n.axhline(fs.info["n_particles"], color="0.5", ls=":", label="particles")
for ax in (ax_e, ax_d, ax_n):
    ax.axvspan(*t_turn, color="0.9", zorder=0)
    if k_revisit is not None:
        ax.axvline(t_revisit, color="k", ls=":", lw=1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
ax_e.set(ylabel="horizontal error (m)")
ax_d.set(ylabel="error since the fix (m)")
ax_n.set(xlabel="time (s)", ylabel="effective sample size")
plt.show()

# %%
for name, m in scores.items():
    print(f"{name:>15}: position RMSE {m['position_rmse_m']:.2f} m, final "
          f"{m['position_final_error_m']:.2f} m, ANEES {m['position_anees']:.3g}; contacts "
          f"matched {m['contact_n_matched']} of {len(log.truth.contacts)}, horizontal RMSE "
          f"{m['contact_horizontal_rmse_m']:.1f} m; {1e3 * m['run_time_s'] / m['n_pings']:.1f} "
          "ms/ping")
correction = {}
if k_revisit is not None:
    k_after = min(k_revisit + 20, len(log.pings) - 1)
    dt_after = log.pings.time_s[k_after] - log.pings.time_s[k_revisit - 1]
    for name in ("dead-reckoning", *online):
        pre, post = since_fix[name][k_revisit - 1], since_fix[name][k_after]
        correction[name] = (float(pre), float(post))
        print(f"At the revisit {name}'s error since the fix goes from {pre:.1f} m (the ping "
              f"before) to {post:.1f} m {dt_after:.0f} s later"
              + (f" ({100 * (1 - post / pre):.0f} % less)." if post < pre else "."))
fs_m, fg_m, dr_m = scores["fastslam"], scores["batch"], scores["dead-reckoning"]
ranked = sorted(scores, key=lambda n: scores[n]["position_rmse_m"])
print("Position RMSE, best first: " + ", ".join(
    f"{n} {scores[n]['position_rmse_m']:.2f} m" for n in ranked) + ".")
print(f"FastSLAM resampled {int(resampled.sum())} times; its lowest ESS was {ess.min():.0f} of "
      f"{fs.info['n_particles']} particles; its position ANEES {fs_m['position_anees']:.3g} "
      + ("(overconfident: its particle cloud is narrower than its error)."
         if fs_m["position_anees"] > fs_m["position_anees_upper"] else "."))

# %% [markdown]
# ## Each contact's horizontal error, the start fix's offset removed
#
# A contact is mapped from the track, so the start fix's offset (which the
# track keeps) moves every mapped contact with it. The bars are each
# contact's error minus the estimate's own error at the first ping: how well
# the contact is placed relative to where the estimate started.

# %%
tc = log.truth.contacts
fig, ax = plt.subplots(figsize=(11, 3.5))
mapped = ("abe-ekf", "fastslam", "batch")
width = 0.8 / len(mapped)
per_method = {}
for i, name in enumerate(mapped):
    est = estimates[name]
    offset = est.position_m[0, :2] - truth.position_m[0, :2]
    errs = np.full(len(tc), np.nan)
    for j, cid in enumerate(tc.contact_id):
        rows = np.flatnonzero(est.contact_id == cid)
        if rows.size:
            d = est.contact_m[rows[0], :2] - np.array([tc.east_m[j], tc.north_m[j]])
            errs[j] = np.linalg.norm(d - offset)
    per_method[name] = errs
    ax.bar(np.arange(len(tc)) + (i - (len(mapped) - 1) / 2) * width, errs, width, label=name,
           color=method_colour(name))
ax.set_xticks(np.arange(len(tc)),
              [f"{c}{'*' if c in revisited else ''}" for c in tc.contact_id])
ax.set(xlabel="contact id (* seen again after the turn)",
       ylabel="horizontal error less\nthe start offset (m)")
ax.legend()
ax.grid(alpha=0.3, axis="y")
plt.show()

# %%
both = np.isfinite(per_method["fastslam"]) & np.isfinite(per_method["batch"])
if both.any():
    n_fs = int(np.sum(per_method["fastslam"][both] < per_method["batch"][both]))
    print(f"Contacts estimated by both FastSLAM and the smoother: {both.sum()}; with the start "
          f"offset removed FastSLAM is closer on {n_fs}, the smoother on "
          f"{int(both.sum()) - n_fs} (median {np.median(per_method['fastslam'][both]):.1f} m "
          f"against {np.median(per_method['batch'][both]):.1f} m).")
checks = {
    "n_pings": len(log.pings),
    "n_revisited": len(revisited),
    "revisit_found": k_revisit is not None,
    "fastslam_resamplings": int(resampled.sum()),
    "correction": correction,
    "position_rmse_m": {n: s["position_rmse_m"] for n, s in scores.items()},
}
