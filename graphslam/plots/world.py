"""Figures of the simulated worlds: the transit's sound speed section and profiles, a seabed map.

Draws what :mod:`graphslam.scenarios.transit` and :mod:`graphslam.scenarios.blake_plateau`
hold: the sound speed along the seed's transit as a section (along-track
distance against depth) with the seabed and the four acoustic regions
(seed Fig. 6), the profiles at two positions along it (seed Fig. 7), and a
plan view of a gridded seabed with its contacts. Depth axes point down;
colour maps come from ``cmocean`` when it is installed (``thermal`` for
sound speed, ``deep`` for depth), else from matplotlib (``plasma``,
``viridis_r``). Each function draws on the axes it is given or on a new
figure and returns the axes; saving, showing and the backend are left to
the caller. Estimation results are drawn by the other modules of :mod:`graphslam.plots`.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from graphslam.scenarios.transit import REGION_NAMES
from graphslam.units import NAUTICAL_MILE_M

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from graphslam.scenarios.blake_plateau import BlakePlateauWorld
    from graphslam.scenarios.transit import SabTransitWorld

__all__ = ["colormap", "plot_seabed", "plot_transit_profiles", "plot_transit_section"]

_FALLBACK = {"thermal": "plasma", "deep": "viridis_r"}
_SEABED_COLOUR = "0.55"


def colormap(name: str):
    """The cmocean colour map ``name`` if cmocean is installed, else a matplotlib stand-in.

    Parameters
    ----------
    name : {"thermal", "deep"}

    Examples
    --------
    >>> colormap("deep").N > 0
    True
    """
    if name not in _FALLBACK:
        raise ValueError(f"colormap name {name!r} is unknown; valid names: {sorted(_FALLBACK)}")
    try:
        with warnings.catch_warnings():
            # cmocean 3.0 builds its maps with an argument matplotlib 3.11 deprecates.
            warnings.simplefilter("ignore", DeprecationWarning)
            import cmocean
    except ImportError:
        return plt.get_cmap(_FALLBACK[name])
    return getattr(cmocean.cm, name)


def plot_transit_section(
    world: SabTransitWorld,
    ax: Axes | None = None,
    *,
    time_s: float = 0.0,
    step_nmi: float = 0.5,
    max_depth_m: float | None = None,
) -> Axes:
    """Sound speed along the transit (along-track nmi x depth m, down), seabed and regions (Fig. 6).

    Parameters
    ----------
    world : SabTransitWorld
    ax : matplotlib Axes, optional
        Where to draw; a new figure if None.
    time_s : float, default 0.0
        Time (s) of the snapshot.
    step_nmi : float, default 0.5
        Spacing (nmi) of the profiles sampled along the track.
    max_depth_m : float, optional
        Lower limit of the depth axis (m); default: the deepest seabed on the
        track plus 5 %.

    Returns
    -------
    matplotlib Axes
        A ``pcolormesh`` of sound speed (its colour range that of the water),
        the seabed line and fill over it, dashed region boundaries and region names along the top.
    """
    if not (np.isfinite(step_nmi) and step_nmi > 0.0):
        raise ValueError(f"step_nmi = {step_nmi!r} must be a positive number of nmi")
    if ax is None:
        _, ax = plt.subplots(figsize=(9.0, 4.5))
    length = world.config.length_nmi
    along_nmi = np.linspace(0.0, length, int(round(length / step_nmi)) + 1)
    east, north = world.position_at(along_nmi * NAUTICAL_MILE_M)
    seabed = world.seabed_depth_m(east, north)
    depth = world.truth_depth_grid_m()
    speed = np.array(
        [
            world.sound_speed_profile(e, n, time_s).speed_mps
            for e, n in zip(east, north, strict=True)
        ]
    )
    # The colour scale spans the water only; below the seabed the profiles
    # continue (T/S held constant) and the seabed fill covers them.
    water = depth[None, :] <= seabed[:, None]
    mesh = ax.pcolormesh(
        along_nmi,
        depth,
        speed.T,
        shading="gouraud",
        cmap=colormap("thermal"),
        vmin=float(speed[water].min()),
        vmax=float(speed[water].max()),
    )
    bottom = float(seabed.max()) * 1.05 if max_depth_m is None else float(max_depth_m)
    ax.fill_between(along_nmi, seabed, bottom, color=_SEABED_COLOUR, zorder=2)
    ax.plot(along_nmi, seabed, color="k", lw=1.0, zorder=3)
    for boundary in world.config.region_boundaries_nmi:
        ax.axvline(boundary, color="w", ls="--", lw=0.8, zorder=4)
    for name in REGION_NAMES:
        lo, hi = world.region_span_nmi(name)
        ax.text(
            0.5 * (lo + hi),
            0.02 * bottom,
            name.replace("-", "\n", 1),
            ha="center",
            va="top",
            fontsize=8,
            color="w",
            zorder=5,
        )
    ax.set_xlim(0.0, length)
    ax.set_ylim(bottom, 0.0)
    ax.set_xlabel("along-track distance (nmi, westward)")
    ax.set_ylabel("depth (m)")
    ax.figure.colorbar(mesh, ax=ax, label="sound speed (m/s)")
    return ax


def plot_transit_profiles(
    world: SabTransitWorld,
    along_nmi=(0.0, 120.0),
    ax: Axes | None = None,
    *,
    time_s: float = 0.0,
    max_depth_m: float | None = None,
) -> Axes:
    """Sound speed profiles (m/s) at positions along the transit, each to its seabed (Fig. 7).

    Parameters
    ----------
    world : SabTransitWorld
    along_nmi : sequence of float, default (0.0, 120.0)
        Along-track positions (nmi) on the track line.
    ax : matplotlib Axes, optional
    time_s : float, default 0.0
    max_depth_m : float, optional
        Lower limit of the depth axis (m); default: the deepest seabed drawn.

    Returns
    -------
    matplotlib Axes
        One line per position, in order, labelled with the position and
        region, each ending at the local seabed (marked).
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 6.0))
    deepest = 0.0
    for s in np.atleast_1d(np.asarray(along_nmi, dtype=float)):
        east, north = (float(v) for v in world.position_at(s * NAUTICAL_MILE_M))
        seabed = float(world.seabed_depth_m(east, north))
        profile = world.sound_speed_profile(east, north, time_s).truncated(seabed)
        (line,) = ax.plot(
            profile.speed_mps,
            profile.depth_m,
            marker=".",
            label=f"{s:g} nmi ({world.region(east, north)})",
        )
        ax.plot(profile.speed_mps[-1], seabed, marker="s", color=line.get_color(), ls="none")
        deepest = max(deepest, seabed)
    ax.set_ylim(deepest if max_depth_m is None else float(max_depth_m), 0.0)
    ax.set_xlabel("sound speed (m/s)")
    ax.set_ylabel("depth (m)")
    ax.legend(loc="lower right", fontsize=8)
    return ax


def plot_seabed(
    world: BlakePlateauWorld,
    ax: Axes | None = None,
    *,
    contacts: bool = True,
    contour_m: float | None = 10.0,
) -> Axes:
    """Plan view of a gridded seabed (east x north, km) with its contacts.

    Parameters
    ----------
    world : BlakePlateauWorld
        Any world with ``extent_m`` and ``seabed_depth_m`` will do.
    ax : matplotlib Axes, optional
    contacts : bool, default True
        Mark the contacts with their ids.
    contour_m : float or None, default 10.0
        Contour interval (m); None for no contours.

    Returns
    -------
    matplotlib Axes
        Equal-aspect map, depth colour-coded (deeper darker).
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6.0, 6.0))
    e0, e1, n0, n1 = world.extent_m
    east = np.linspace(e0, e1, 241)
    north = np.linspace(n0, n1, 241)
    depth = world.seabed_depth_m(east[None, :], north[:, None])
    mesh = ax.pcolormesh(east / 1e3, north / 1e3, depth, shading="auto", cmap=colormap("deep"))
    if contour_m is not None:
        levels = np.arange(
            np.ceil(depth.min() / contour_m) * contour_m, depth.max() + 1e-9, contour_m
        )
        if levels.size:
            ax.contour(east / 1e3, north / 1e3, depth, levels=levels, colors="k", linewidths=0.4)
    if contacts:
        found = world.contacts()
        ax.plot(found.east_m / 1e3, found.north_m / 1e3, "r^", ms=6, label="contacts")
        for cid, x, y in zip(found.contact_id, found.east_m, found.north_m, strict=True):
            ax.annotate(
                str(cid),
                (x / 1e3, y / 1e3),
                xytext=(3, 3),
                textcoords="offset points",
                fontsize=7,
                color="r",
            )
    ax.set_aspect("equal")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.figure.colorbar(mesh, ax=ax, label="seabed depth (m)")
    return ax
