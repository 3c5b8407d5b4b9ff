"""Plan view of a mission: true and dead-reckoned tracks, contacts and sonar coverage.

Reads a mission log (truth drawn only when the log carries it); estimation
is not done here, the dead-reckoned track comes from the backend.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Wedge

from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.missionlog import MissionLog


def plot_mission(log: MissionLog, ax=None, *, n_sectors: int = 8):
    """Tracks, contacts, the true seabed points the fan covered and a few FLS sectors.

    Parameters
    ----------
    log : MissionLog
        The mission; truth is used when present.
    ax : matplotlib Axes, optional
    n_sectors : int, default 8
        How many FLS sectors to outline along the track.

    Returns
    -------
    matplotlib Axes
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 7))
    truth = log.truth
    dr = dead_reckoning(log)
    if truth is not None and truth.fan_east_m.size:
        ax.scatter(
            truth.fan_east_m,
            truth.fan_north_m,
            s=1,
            color="0.8",
            label="fan cells (true)",
            rasterized=True,
        )
    if truth is not None:
        tr = truth.track
        ax.plot(tr.east_m, tr.north_m, color="k", lw=1.5, label="true track")
        c = truth.contacts
        ax.scatter(
            c.east_m,
            c.north_m,
            marker="^",
            s=40,
            color="tab:red",
            zorder=3,
            label=f"contacts ({len(c)})",
        )
    ax.plot(dr.east_m, dr.north_m, color="tab:blue", lw=1.2, ls="--", label="dead reckoning")
    fls = log.sensors.get("fls", {})
    sector = float(fls.get("sector_rad", np.pi / 2))
    max_range = float(fls.get("max_range_m", 1000.0))
    if len(log.pings) and n_sectors > 0:
        picks = np.linspace(0, len(log.pings) - 1, n_sectors).round().astype(int)
        t = log.pings.time_s[picks]
        if truth is not None:
            e = np.interp(t, truth.track.time_s, truth.track.east_m)
            n = np.interp(t, truth.track.time_s, truth.track.north_m)
            hdg = np.interp(t, truth.track.time_s, np.unwrap(truth.track.heading_rad))
        else:
            e, n, _ = dr.at(t)
            hdg = np.interp(t, log.ins.time_s, np.unwrap(log.ins.heading_rad))
        for ek, nk, hk in zip(e, n, hdg, strict=True):
            # Matplotlib angles are counter-clockwise from east; headings clockwise from north.
            centre = 90.0 - np.degrees(hk)
            half = np.degrees(sector) / 2
            ax.add_patch(
                Wedge(
                    (ek, nk),
                    max_range,
                    centre - half,
                    centre + half,
                    fill=False,
                    ec="tab:green",
                    lw=0.7,
                    alpha=0.7,
                )
            )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(str(log.meta.get("scenario", "mission")))
    ax.legend(loc="best", fontsize=8)
    return ax
