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
# # 2. Navigation correction over 40 pings (seed §4.1, Fig. 9a/b)
#
# The boat is at 120 nmi on the transit, 50 m deep, heading west at
# 2.5 m/s; a contact lies on the seabed (207.6 m) one nautical mile ahead; a
# NAV fix has just reset the INS drift β; the profile in use is a cast taken
# 20 nmi back. The factor graph (online iSAM2 and the batch smoother) fuses
# the INS with the FLS returns from the contact and estimates the track, β,
# the contact and the SSP. Dead reckoning, which keeps the old cast, is the
# baseline.
#
# The default size is the seed's: 40 pings (under a minute here).
# `GRAPHSLAM_NOTEBOOK_SIZE=tiny` (what CI runs) keeps the first 5 pings: it
# exercises the code and shows nothing.
#
# What one contact can and cannot correct: its position is unknown, so the
# returns fix the boat's motion relative to it and, through the ray bending,
# the profile; they cannot tell where the whole picture sits. That is set by
# the start fix (σ 4 m per axis), whose error every method keeps. And a
# contact dead ahead measures the range change — the drift *along* track —
# through the travel times, but the drift *across* track only through its
# bearing, which at 1.8 km is worth metres. The notebook therefore shows the
# position error absolute and since the fix, and the drift along and across
# track.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.acoustics import SoundSpeedProfile, eigenrays
from graphslam.acoustics.raytrace import invert, ray_path
from graphslam.backend.graph import SmootherConfig
from graphslam.backend.metrics import metrics, truth_estimate
from graphslam.plots.notebook import MissionFrame, method_colour
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "default")  # "default" or "tiny" (CI)
SEED = None  # None: the preset's own seed (41)

# %%
TINY = SIZE in ("tiny", "small")
methods = ["dead-reckoning", "isam2", "batch"]
scenario = scenario_with_overrides(  # the preset is the seed's 59 s (40 pings)
    "seed-4.1-nav-correction", {"trajectory": {"duration_s": 6.0}} if TINY else {}
)
log = scenario.simulate(seed=SEED)
print(f"size {SIZE!r}, seed {log.meta['seed']}: {len(log.pings)} pings, "
      f"{len(log.detections)} detections of {len(log.truth.contacts)} contact(s), "
      f"{len(log.fan)} bottom-fan cells")

# %%
config = SmootherConfig()
estimates = {m: METHODS[m](log, config, None) for m in methods}
scores = {m: metrics(log, est) for m, est in estimates.items()}
truth = truth_estimate(log)

# %% [markdown]
# ## Side view: the contact as the old cast maps it, and as the graph does (Fig. 9a/b)
#
# Depth is exaggerated. Black: the true eigenray from the sonar to the
# contact through the true water. Grey: the return of the same ping
# inverted through the 20-nmi-old cast from the dead-reckoned position —
# where a sonar without correction charts the contact (left: the first
# ping, right: the last). Blue: after all the pings, the eigenray through
# the graph's estimated profile from its estimated position to its
# estimated contact (with the contact's 2σ).

# %%
frame = MissionFrame.of(log)
contact = log.truth.contacts
true_xyz = np.array([contact.east_m[0], contact.north_m[0], contact.depth_m[0]])
dr, fg = estimates["dead-reckoning"], estimates["isam2"]
cast = SoundSpeedProfile(depth_m=dr.ssp_depth_m, speed_mps=dr.ssp_speed_mps[0])
det = log.detections


def along(east_m):
    """Distance west of the start (m): the track runs west."""
    return -(np.asarray(east_m) - frame.east0_m)


def true_profile(k):
    return SoundSpeedProfile(depth_m=log.truth.ssp_depth_m, speed_mps=log.truth.ssp_speed_mps[k])


def draw_eigenray(ax, ssp, sonar_xyz, target_xyz, elevation_rad, **kw):
    """The eigenray from the sonar to the target nearest the measured elevation, drawn."""
    rng_m = float(np.hypot(*(target_xyz[:2] - sonar_xyz[:2])))
    rays = eigenrays(ssp, source_depth_m=sonar_xyz[2], target_depth_m=target_xyz[2],
                     range_m=rng_m)
    if not rays:
        return None
    ray = min(rays, key=lambda r: abs(r.launch_elevation_rad - elevation_rad))
    path = ray_path(ssp, source_depth_m=sonar_xyz[2], elevation_rad=ray.launch_elevation_rad,
                    max_range_m=rng_m, reflect_surface=ssp.top_m == 0.0)
    ax.plot(along(sonar_xyz[0]) + path.range_m, path.depth_m, **kw)
    return ray


def cast_inversion(k):
    """Where the old cast puts ping k's return (from the dead-reckoned sonar): (x west, depth)."""
    row = np.flatnonzero(det.ping_index == k)[0]
    r, z = invert(cast, source_depth_m=float(dr.position_m[k, 2]),
                  two_way_time_s=det.two_way_time_s[row], elevation_rad=det.elevation_rad[row],
                  reflect_surface=cast.top_m == 0.0)
    return row, float(along(dr.position_m[k, 0]) + r), float(z)


first, last = int(det.ping_index.min()), len(log.pings) - 1
fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True, layout="constrained")
cast_points = {}
for ax, k, title in ((axes[0], first, "first ping"), (axes[1], last, f"after {last + 1} pings")):
    sonar_true = truth.position_m[k]
    row, x_cast, z_cast = cast_inversion(k)
    cast_points[k] = (x_cast, z_cast)
    theta = float(det.elevation_rad[row])
    draw_eigenray(ax, true_profile(k), sonar_true, true_xyz, theta, color="k", lw=1.5,
                  label="true eigenray")
    path = ray_path(cast, source_depth_m=float(dr.position_m[k, 2]), elevation_rad=theta,
                    max_time_s=0.5 * float(det.two_way_time_s[row]),
                    reflect_surface=cast.top_m == 0.0)
    ax.plot(along(dr.position_m[k, 0]) + path.range_m, path.depth_m, color="0.55", lw=1.2,
            label="its return through the old cast")
    ax.plot(x_cast, z_cast, "s", color="0.55", ms=8, label="contact charted with the old cast")
    if k == last and fg.contact_m.size:
        est_profile = SoundSpeedProfile(depth_m=fg.ssp_depth_m,
                                        speed_mps=fg.ssp_speed_mps[fg.ssp_epoch_of_ping[k]])
        draw_eigenray(ax, est_profile, fg.position_m[k], fg.contact_m[0], theta,
                      color=method_colour("isam2"),
                      lw=1.2, label="iSAM2: estimated eigenray")
        sd = np.sqrt(np.diag(fg.contact_cov_m2[0]))
        ax.errorbar(along(fg.contact_m[0, 0]), fg.contact_m[0, 2], xerr=2 * sd[0],
                    yerr=2 * sd[2], fmt="x", color=method_colour("isam2"), ms=9,
                    label="iSAM2 contact (2σ)")
    ax.plot(along(sonar_true[0]), sonar_true[2], "k>", ms=9, label="sonar")
    ax.plot(along(true_xyz[0]), true_xyz[2], "k^", ms=9, label="true contact")
    ax.set(xlabel=f"distance west of the start (m); start {frame.where}", title=title)
    ax.grid(alpha=0.3)
axes[0].set_ylabel("depth (m)")
axes[0].invert_yaxis()
axes[1].legend(fontsize=8, loc="lower left")
plt.show()

# %%
charted = {k: (x - along(true_xyz[0]), z - true_xyz[2]) for k, (x, z) in cast_points.items()}
for k, (dx, dz) in charted.items():
    print(f"Ping {k + 1}: the old cast charts the contact {dx:+.1f} m along track and "
          f"{dz:+.1f} m in depth from where it is (true depth {true_xyz[2]:.1f} m).")
fg_dxyz = fg.contact_m[0] - true_xyz if fg.contact_m.size else np.full(3, np.nan)
print(f"After {len(log.pings)} pings iSAM2 puts it {fg_dxyz[0]:+.1f} m east, {fg_dxyz[1]:+.1f} m "
      f"north and {fg_dxyz[2]:+.1f} m in depth of the truth; relative to its own track at the "
      f"last ping (the part the returns determine) it is "
      f"{np.linalg.norm(fg_dxyz[:2] - (fg.position_m[-1, :2] - truth.position_m[-1, :2])):.1f} m "
      "off horizontally.")

# %% [markdown]
# ## Position and drift against time
#
# Left: the 3-D error of each estimate against the truth, with the
# estimator's own 1σ (√trace of its position covariance; dashed). Middle:
# the error *since the fix* (the error at a ping minus the error at the
# first ping), along track (solid: towards the contact, what its travel
# times measure) and across it (dotted: only its bearing sees that), with
# dead reckoning's own 1σ of along-track drift (grey band). Right: the error
# of β.

# %%
t = truth.time_s
heading = truth.position_m[-1, :2] - truth.position_m[0, :2]
u_along = heading / np.linalg.norm(heading)
u_across = np.array([-u_along[1], u_along[0]])
drift, along_m, across_m = {}, {}, {}
fig, (ax_p, ax_d, ax_b) = plt.subplots(1, 3, figsize=(15, 4), layout="constrained")
for i, (name, est) in enumerate(estimates.items()):
    d = est.position_m - truth.position_m
    since = d[:, :2] - d[0, :2]
    drift[name] = np.linalg.norm(since, axis=1)
    along_m[name], across_m[name] = since @ u_along, since @ u_across
    sigma = np.sqrt(np.trace(est.position_cov_m2, axis1=1, axis2=2))
    colour = method_colour(name, i)
    ax_p.plot(t, np.linalg.norm(d, axis=1), color=colour, label=name)
    ax_p.plot(t, sigma, color=colour, ls="--", lw=0.8)
    ax_d.plot(t, np.abs(along_m[name]), color=colour, label=f"{name}, along")
    ax_d.plot(t, np.abs(across_m[name]), color=colour, ls=":", lw=1.2)
    ax_b.plot(t, np.linalg.norm(est.bias_mps - truth.bias_mps, axis=1), color=colour,
              label=name)
# Dead reckoning's error is the fix's plus the INS's, independent: the growth of its
# covariance since the first ping is the covariance of its drift.
p_dr = dr.position_cov_m2[:, :2, :2] - dr.position_cov_m2[0, :2, :2]
dr_drift_sigma_m = np.sqrt(np.maximum(np.einsum("i,kij,j->k", u_along, p_dr, u_along), 0.0))
ax_d.fill_between(t, 0, dr_drift_sigma_m, color="0.85", zorder=0,
                  label="dead reckoning's 1σ of drift")
ax_p.set(xlabel="time (s)", ylabel="3-D position error (m)", title="position (dashed: 1σ)")
ax_d.set(xlabel="time (s)", ylabel="|error since the fix| (m)",
         title="drift since the fix: along track (solid), across (dotted)")
ax_b.set(xlabel="time (s)", ylabel="|β error| (m/s)", title="INS velocity drift β")
for ax in (ax_p, ax_d, ax_b):
    ax.grid(alpha=0.3)
    ax.legend()
plt.show()

# %%
for name, m in scores.items():
    print(f"{name:>15}: position RMSE {m['position_rmse_m']:.2f} m, final "
          f"{m['position_final_error_m']:.2f} m, drift since the fix at the end "
          f"{drift[name][-1]:.2f} m, β RMSE {m['bias_rmse_mps']:.4f} m/s, SSP RMS "
          f"{m['ssp_rms_mps']:.2f} m/s, position ANEES {m['position_anees']:.2f} "
          f"[{m['position_anees_lower']:.2f}, {m['position_anees_upper']:.2f}]")
dr_m, fg_m = scores["dead-reckoning"], scores["isam2"]
fix_error = float(np.linalg.norm(dr.position_m[0, :2] - truth.position_m[0, :2]))
drift_cut = 1.0 - drift["isam2"][-1] / drift["dead-reckoning"][-1]
print(f"The start fix is {fix_error:.2f} m off; every track keeps that offset (iSAM2's first "
      f"pose is {np.linalg.norm(fg.position_m[0, :2] - truth.position_m[0, :2]):.2f} m off).")
print(f"Since the fix, dead reckoning has drifted {drift['dead-reckoning'][-1]:.2f} m by the last "
      f"ping; iSAM2's track {drift['isam2'][-1]:.2f} m: the graph "
      + (f"removes {100 * drift_cut:.0f} % of the drift." if drift_cut > 0 else
         f"does not reduce the drift here ({100 * -drift_cut:.0f} % more)."))
print(f"Along track, towards the contact: iSAM2 {along_m['isam2'][-1]:+.2f} m, dead reckoning "
      f"{along_m['dead-reckoning'][-1]:+.2f} m, whose own 1σ of drift is "
      f"{dr_drift_sigma_m[-1]:.2f} m by then: iSAM2's along-track drift is "
      f"{abs(along_m['isam2'][-1]) / dr_drift_sigma_m[-1]:.2f} of that σ. Across track: iSAM2 "
      f"{across_m['isam2'][-1]:+.2f} m, dead reckoning {across_m['dead-reckoning'][-1]:+.2f} m "
      "(the contact's bearing is all that sees it).")
ratio = fg_m["position_rmse_m"] / dr_m["position_rmse_m"]
print(f"Absolute position RMSE: iSAM2 {fg_m['position_rmse_m']:.2f} m against dead reckoning's "
      f"{dr_m['position_rmse_m']:.2f} m (ratio {ratio:.2f}); the fix's offset is the floor of "
      "both.")
print(f"β RMSE {fg_m['bias_rmse_mps']:.4f} m/s against {dr_m['bias_rmse_mps']:.4f} m/s for "
      "dead reckoning (which assumes β = 0 after the fix).")
print(f"The graph's SSP error is {fg_m['ssp_rms_mps']:.2f} m/s RMS against "
      f"{dr_m['ssp_rms_mps']:.2f} m/s for the cast dead reckoning carries.")
consistent = fg_m["position_anees_consistent"]
print(f"iSAM2's position ANEES {fg_m['position_anees']:.2f} is "
      + ("inside" if consistent else "outside")
      + f" its 95 % bounds [{fg_m['position_anees_lower']:.2f}, "
      f"{fg_m['position_anees_upper']:.2f}]"
      + ("." if consistent else
         ": its covariance does not describe its errors " +
         ("(overconfident)." if fg_m["position_anees"] > fg_m["position_anees_upper"]
          else "(too cautious).")))
checks = {
    "n_pings": len(log.pings),
    "drift_final_dr_m": float(drift["dead-reckoning"][-1]),
    "drift_final_isam2_m": float(drift["isam2"][-1]),
    "along_final_isam2_m": float(along_m["isam2"][-1]),
    "along_final_dr_m": float(along_m["dead-reckoning"][-1]),
    "dr_drift_sigma_along_m": float(dr_drift_sigma_m[-1]),
    "ssp_rms_dr_mps": dr_m["ssp_rms_mps"],
    "ssp_rms_isam2_mps": fg_m["ssp_rms_mps"],
    "bias_rmse_dr_mps": dr_m["bias_rmse_mps"],
    "bias_rmse_isam2_mps": fg_m["bias_rmse_mps"],
    "cast_depth_error_last_m": float(charted[last][1]),
    "isam2_contact_depth_error_m": float(fg_dxyz[2]),
}

# %% [markdown]
# ## Sound speed: the cast in use, the estimates and the truth at the last ping

# %%
fig, ax = plt.subplots(figsize=(5, 6))
ax.plot(log.truth.ssp_speed_mps[-1], log.truth.ssp_depth_m, "k", lw=2, label="truth (last ping)")
for i, (name, est) in enumerate(estimates.items()):
    e = est.ssp_epoch_of_ping[-1]
    colour = method_colour(name, i)
    ax.plot(est.ssp_speed_mps[e], est.ssp_depth_m, color=colour,
            label="the old cast (dead reckoning)" if name == "dead-reckoning" else name)
    sd = est.ssp_sigma_mps[e]
    if np.isfinite(sd).all():
        ax.fill_betweenx(est.ssp_depth_m, est.ssp_speed_mps[e] - 2 * sd,
                         est.ssp_speed_mps[e] + 2 * sd, color=colour, alpha=0.2)
ax.set_ylim(260.0, 0.0)
ax.set(xlabel="sound speed (m/s)", ylabel="depth (m)", title="SSP (bands: 2σ)")
ax.legend()
ax.grid(alpha=0.3)
plt.show()
