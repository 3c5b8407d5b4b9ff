"""Track figures: truth, dead reckoning and each estimate with its 2σ ellipses.

Draws estimator products; computes nothing but the ellipse geometry.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse

from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.missionlog import MissionLog


def _ellipse(mean, cov, n_sigma, **kw):
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(
        mean,
        2 * n_sigma * np.sqrt(vals[1]),
        2 * n_sigma * np.sqrt(vals[0]),
        angle=angle,
        fill=False,
        **kw,
    )


def plot_track(log: MissionLog, estimates: dict, ax=None, *, n_ellipses: int = 6):
    """Plan view: true track (if any), dead reckoning, estimates with 2σ ellipses, contacts.

    Parameters
    ----------
    log : MissionLog
    estimates : dict of str -> Estimate
    ax : matplotlib Axes, optional
    n_ellipses : int, default 6
        2σ position ellipses drawn per estimate, evenly along the track.

    Returns
    -------
    matplotlib Axes
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 6))
    if log.truth is not None:
        tr = log.truth.track
        ax.plot(tr.east_m, tr.north_m, color="k", lw=1.5, label="truth")
        c = log.truth.contacts
        ax.scatter(c.east_m, c.north_m, marker="^", color="k", s=40, label="true contacts")
    dr = dead_reckoning(log)
    ax.plot(dr.east_m, dr.north_m, color="0.5", ls="--", label="dead reckoning")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, est) in enumerate(estimates.items()):
        if name == "dead-reckoning":
            continue
        colour = colours[i % len(colours)]
        ax.plot(est.position_m[:, 0], est.position_m[:, 1], color=colour, lw=1.2, label=name)
        picks = np.linspace(0, len(est.time_s) - 1, n_ellipses).round().astype(int)
        for k in picks:
            cov = est.position_cov_m2[k, :2, :2]
            if np.all(np.isfinite(cov)):
                ax.add_patch(_ellipse(est.position_m[k, :2], cov, 2.0, ec=colour, lw=0.8))
        if est.contact_m.size:
            ax.scatter(est.contact_m[:, 0], est.contact_m[:, 1], marker="x", color=colour, s=40)
            for j in range(est.contact_m.shape[0]):
                cov = est.contact_cov_m2[j, :2, :2]
                if np.all(np.isfinite(cov)):
                    ax.add_patch(
                        _ellipse(est.contact_m[j, :2], cov, 2.0, ec=colour, lw=0.6, ls=":")
                    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{log.meta.get('scenario', 'mission')}: tracks and contacts (2σ ellipses)")
    ax.legend(loc="best", fontsize=8)
    return ax
