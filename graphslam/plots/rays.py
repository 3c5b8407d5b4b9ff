"""Sound speed profiles, ray fans and the SSP-mismatch figure (seed Figs. 7 and 8).

Draws what :mod:`graphslam.acoustics` and :mod:`graphslam.studies.mismatch`
compute: profiles as sound speed against depth, launched rays sampled by
:func:`~graphslam.acoustics.raytrace.ray_path`, and the two panels of the
mismatch study (true rays to the seabed; the bottom perceived through the
outdated profile). Depth axes point down. Each function draws on the axes
it is given or on a new figure and returns the axes; saving, showing and
the choice of backend are left to the caller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from graphslam.acoustics.raytrace import ray_path
from graphslam.acoustics.ssp import SoundSpeedProfile
from graphslam.units import NAUTICAL_MILE_M

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from graphslam.studies.mismatch import MismatchResult



def plot_profiles(
    profiles: dict[str, SoundSpeedProfile],
    ax: Axes | None = None,
    *,
    max_depth_m: float | None = None,
) -> Axes:
    """Sound speed (m/s) against depth (m, down), one line per profile (seed Fig. 7).

    Parameters
    ----------
    profiles : dict of str to SoundSpeedProfile
        Legend label -> profile.
    ax : matplotlib Axes, optional
        Where to draw; a new figure if None.
    max_depth_m : float, optional
        Lower limit of the depth axis (m); default: the deepest node.

    Returns
    -------
    matplotlib Axes
        One line per profile, in the order given.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 6.0))
    for label, ssp in profiles.items():
        ax.plot(ssp.speed_mps, ssp.depth_m, marker=".", label=label)
    deepest = max((p.bottom_m for p in profiles.values()), default=1.0)
    ax.set_ylim(deepest if max_depth_m is None else max_depth_m, 0.0)
    ax.set_xlabel("sound speed (m/s)")
    ax.set_ylabel("depth (m)")
    if profiles:
        ax.legend(loc="lower left")
    ax.grid(alpha=0.3)
    return ax


def plot_rays(
    ssp: SoundSpeedProfile,
    source_depth_m: float,
    elevations_rad,
    max_range_m: float,
    ax: Axes | None = None,
    **line_kw,
) -> Axes:
    """Launched rays from one source, each to ``max_range_m`` or until it leaves the profile.

    Parameters
    ----------
    ssp : SoundSpeedProfile
        The medium.
    source_depth_m : float
        Source depth (m).
    elevations_rad : array_like, shape (n,)
        Launch elevations (rad, positive up).
    max_range_m : float
        Range (m) each ray is drawn to.
    ax : matplotlib Axes, optional
        Where to draw; a new figure if None.
    **line_kw
        Passed to ``Axes.plot`` (default thin black lines).

    Returns
    -------
    matplotlib Axes
        One line per ray, in the order of ``elevations_rad``.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(8.0, 4.0))
    kw = {"color": "k", "lw": 0.6} | line_kw
    for theta in np.atleast_1d(np.asarray(elevations_rad, dtype=float)):
        path = ray_path(
            ssp, source_depth_m=source_depth_m, elevation_rad=float(theta), max_range_m=max_range_m
        )
        ax.plot(path.range_m, path.depth_m, **kw)
    _depth_axis(ax)
    return ax


def plot_mismatch(result: MismatchResult, axes=None):
    """The two panels of the seed's Fig. 8 from a mismatch study result.

    (a) the true rays of the fan to their first seabed contact, the
    eigenrays to the point ``result.target_range_m`` ahead, the true seabed
    and the sonar; (b) the same returns traced with the outdated profile for
    their measured one-way time (a ray that leaves that profile is drawn to
    where it leaves), the perceived bottom points against the true seabed,
    the true point ahead, the perceived one (where the perceived bottom
    reaches it) and the eigenrays' perceived points, with both depths in the
    legend.

    Parameters
    ----------
    result : MismatchResult
        From :func:`graphslam.studies.mismatch.run_mismatch`.
    axes : sequence of two matplotlib Axes, optional
        Panels (a) and (b); a new two-row figure if None.

    Returns
    -------
    ndarray of two matplotlib Axes
        Panel (a) holds n + k + 2 lines (n returns, k eigenrays, seabed,
        sonar); panel (b) n + 5 (n perceived rays, seabed, perceived bottom,
        true point, perceived point, eigenrays' perceived points).
    """
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(8.0, 8.0), sharex=True)
    ax_a, ax_b = axes[0], axes[1]
    cfg = result.config
    zs = cfg.source_depth_m
    true, old = result.true_profile, result.outdated_profile
    finite_r = np.concatenate(
        [result.hit_range_m, result.perceived_range_m[np.isfinite(result.perceived_range_m)]]
    )
    r_end = max(float(np.max(finite_r, initial=0.0)), result.target_range_m) * 1.05
    seabed_r = np.array([0.0, r_end])
    seabed_z = cfg.bottom_depth_m(seabed_r)
    nmi = result.target_range_m / NAUTICAL_MILE_M
    where = f"{nmi:g} nmi" if np.isclose(nmi, round(nmi)) else f"{result.target_range_m:.0f} m"

    # (a) truth
    for i, (theta, r_hit) in enumerate(
        zip(result.launch_elevation_rad, result.hit_range_m, strict=True)
    ):
        path = ray_path(true, source_depth_m=zs, elevation_rad=float(theta), max_range_m=r_hit)
        ax_a.plot(
            path.range_m, path.depth_m, color="0.35", lw=0.6, label="fan rays" if i == 0 else None
        )
    for j, ray in enumerate(result.eigenrays):
        path = ray_path(
            true,
            source_depth_m=zs,
            elevation_rad=ray.launch_elevation_rad,
            max_range_m=result.target_range_m,
        )
        ax_a.plot(
            path.range_m,
            path.depth_m,
            color="tab:red",
            lw=1.6,
            label=f"eigenrays to {where}" if j == 0 else None,
        )
    ax_a.plot(seabed_r, seabed_z, color="saddlebrown", lw=2.0, label="true seabed")
    ax_a.plot([0.0], [zs], "k^", label=f"sonar at {zs:g} m")
    ax_a.set_title(f"(a) true rays ({true.source or 'true profile'})", fontsize="medium")

    # (b) what the outdated profile makes of the same returns
    for i, (theta, tau) in enumerate(
        zip(result.launch_elevation_rad, result.two_way_time_s, strict=True)
    ):
        path = ray_path(
            old, source_depth_m=zs, elevation_rad=float(theta), max_time_s=0.5 * float(tau)
        )
        ax_b.plot(
            path.range_m,
            path.depth_m,
            color="tab:blue",
            lw=0.5,
            alpha=0.6,
            label="rays with outdated SSP" if i == 0 else None,
        )
    ax_b.plot(seabed_r, seabed_z, color="saddlebrown", lw=2.0, label="true seabed")
    order = np.argsort(result.perceived_range_m)
    ax_b.plot(
        result.perceived_range_m[order],
        result.perceived_depth_m[order],
        "o-",
        color="tab:orange",
        ms=3,
        lw=0.8,
        label="perceived bottom",
    )
    ax_b.plot(
        [result.target_range_m],
        [result.true_depth_at_target_m],
        "ks",
        ms=7,
        label=f"true depth at {where}: {result.true_depth_at_target_m:.1f} m",
    )
    perceived = result.perceived_depth_at_target_m
    ax_b.plot(
        [result.target_range_m],
        [perceived],
        "D",
        color="tab:red",
        ms=7,
        label=(
            f"perceived depth at {where}: {perceived:.1f} m"
            if np.isfinite(perceived)
            else f"perceived bottom does not reach {where}"
        ),
    )
    ax_b.plot(
        result.eigenray_perceived_range_m,
        result.eigenray_perceived_depth_m,
        "x",
        color="tab:red",
        ms=8,
        mew=2,
        label="eigenray returns, perceived",
    )
    ax_b.set_title(
        f"(b) perceived with the outdated SSP ({old.source or 'outdated profile'})",
        fontsize="medium",
    )
    ax_b.set_xlabel("range (m)")
    for ax, loc in ((ax_a, "upper right"), (ax_b, "best")):
        _depth_axis(ax)
        ax.set_xlim(0.0, r_end)
        ax.legend(loc=loc, fontsize="small")
    return np.asarray([ax_a, ax_b], dtype=object)


def _depth_axis(ax: Axes) -> None:
    """Depth pointing down, the sea surface at the top."""
    ax.set_ylabel("depth (m)")
    ax.set_ylim(max(ax.get_ylim()), 0.0)
    ax.grid(alpha=0.3)
