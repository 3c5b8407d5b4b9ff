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
# # 1. Ray tracing and the SSP-mismatch effect (seed Figs. 6–8)
#
# The seed's transit along 32.8° N crosses four acoustic regions. This
# notebook draws the simulated sound-speed section and profiles (Figs. 6–7),
# traces the sonar fan and the eigenrays one nautical mile ahead through a
# summer shelf-break profile, and repeats the seed's §3.3 demonstration
# (Fig. 8): the same returns inverted with an outdated offshore profile put
# the seabed in the wrong place.
#
# The default size draws the section every 0.5 nmi, the fan in 1° steps and
# the seed's full mismatch scan; `GRAPHSLAM_NOTEBOOK_SIZE=tiny` (what CI
# runs) coarsens all three.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from graphslam.acoustics import SoundSpeedProfile, eigenrays
from graphslam.plots.rays import plot_mismatch, plot_rays
from graphslam.plots.world import plot_transit_profiles, plot_transit_section
from graphslam.scenarios.transit import SabTransitWorld
from graphslam.studies.mismatch import MismatchConfig, run_mismatch

# %% tags=["parameters"]
SIZE = os.environ.get("GRAPHSLAM_NOTEBOOK_SIZE", "default")  # "default" or "tiny" (CI)

# %%
FULL = SIZE not in ("tiny", "small")  # tiny: coarse section, fan and mismatch scan
world = SabTransitWorld.build(np.random.default_rng(6))
print(f"size {SIZE!r}")

# %% [markdown]
# ## The transit: sound-speed section and profiles (Figs. 6–7)

# %%
fig, ax = plt.subplots(figsize=(11, 4.5))
plot_transit_section(world, ax=ax, step_nmi=0.5 if FULL else 4.0, max_depth_m=1000.0)
fig, ax = plt.subplots(figsize=(5, 6))
along = (0.0, 40.0, 80.0, 100.0, 120.0)
plot_transit_profiles(world, along_nmi=along, ax=ax)
plt.show()

# %%
depth_probe_m = 40.0
speeds = {}
for a in along:
    east, north = world.position_at(a * 1852.0)
    profile = world.sound_speed_profile(float(east), float(north), 0.0)
    speeds[a] = float(np.interp(depth_probe_m, profile.depth_m, profile.speed_mps))
print(", ".join(f"{a:g} nmi: {c:.1f} m/s" for a, c in speeds.items()))
lo, hi = min(speeds.values()), max(speeds.values())
print(f"At {depth_probe_m:g} m the sound speed spans {hi - lo:.1f} m/s along the transit: "
      "a profile measured at one end misdescribes the water at the other.")

# %% [markdown]
# ## The fan and the eigenrays one mile ahead
#
# The DESIGN.md test profile (summer, shelf break): the sonar at 60 m, the
# seabed point at 207.6 m one nautical mile ahead.

# %%
ssp = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
rays = eigenrays(ssp, source_depth_m=60.0, target_depth_m=207.6, range_m=1852.0)
fig, ax = plt.subplots(figsize=(9, 4))
fan = np.radians(np.arange(0.0, -31.0, -1.0 if FULL else -3.0))
plot_rays(ssp, 60.0, fan, 2500.0, ax=ax, color="0.6")
plot_rays(ssp, 60.0, [r.launch_elevation_rad for r in rays], 1852.0, ax=ax, color="C3", lw=1.5)
ax.plot([1852.0], [207.6], "k^")
ax.set_title("seed fan 0 to -30 deg (grey) and the eigenrays to the seabed point (red)")
plt.show()
for r in rays:
    print(f"{r.branch:>6}: launched {np.degrees(r.launch_elevation_rad):+7.3f} deg, "
          f"one-way {r.travel_time_s:.6f} s")
n_up = sum(r.launch_elevation_rad > 0 for r in rays)
print(f"{len(rays)} eigenrays reach the point; {n_up} of them are launched upward, outside the "
      "seed's 0 to -30 deg fan.")

# %% [markdown]
# ## The mismatch demonstration (Fig. 8)

# %%
result = run_mismatch(MismatchConfig() if FULL else MismatchConfig(
    fan_down_deg=tuple(float(-k) for k in range(0, 31, 2)),
    fan_up_deg=tuple(0.5 * k for k in range(1, 41, 2)),
))
fig = plt.figure(figsize=(8, 8), layout="constrained")
plot_mismatch(result, axes=fig.subplots(2, 1, sharex=True))
plt.show()

# %%
err = np.abs(result.fan_depth_error_m)
true_d, seen_d = result.true_depth_at_target_m, result.perceived_depth_at_target_m
print(f"One mile ahead: true depth {true_d:.1f} m, perceived with the outdated profile "
      f"{seen_d:.1f} m ({seen_d - true_d:+.1f} m).")
print(f"Over the fan the single-ping chart error has median {np.nanmedian(err):.1f} m and "
      f"worst {np.nanmax(err):.1f} m.")
worst = int(np.nanargmax(err))
print(f"The seed reports 381 m against 210 m at this point with its own profiles; with these "
      f"TEOS-10 archetype profiles the error one mile ahead is {abs(seen_d - true_d):.1f} m, "
      f"but {np.nanmax(err):.0f} m for the return that hits the seabed at "
      f"{result.hit_range_m[worst]:.0f} m range (launched "
      f"{np.degrees(result.launch_elevation_rad[worst]):+.1f} deg): the size of the mismatch "
      "error depends on where in the fan one looks.")
checks = {
    "true_depth_m": float(true_d),
    "perceived_depth_m": float(seen_d),
    "worst_fan_error_m": float(np.nanmax(err)),
    "speed_span_at_probe_mps": float(hi - lo),
}
