"""Plan views for the notebooks: framed on the tracks and contacts, in metres from the start.

(And :func:`log_until`, the prefix of a log that an online estimator had at
a ping, which the notebooks use to show estimates converging.)

A simulated log's local frame has its origin at the start of the seed's
160 nmi transit, so a mission 120 nmi along it sits at -222 km east: plotted
as is, the ticks say nothing and a far-off estimate or a wide ellipse
shrinks the tracks to a dot. These helpers draw in *mission-relative*
coordinates — metres east and north of the mission's start (its first
dead-reckoned position, the start fix), whose latitude and longitude the
axis labels give — and frame the axes on what the figure is about: the
tracks and the contacts the sonar saw, not the ellipses or contacts it never
reached. Estimation is not done here; the dead-reckoned track comes from the
backend, the latitude and longitude from the log's own mapping
(:mod:`graphslam.missionlog.geodesy`).
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse

from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.missionlog import MissionLog
from graphslam.missionlog.geodesy import geodetic_from_local
from graphslam.missionlog.records import Truth

#: One colour per method across the notebooks' figures (dead reckoning grey, dashed in plans).
METHOD_COLOURS = {
    "dead-reckoning": "0.45",
    "isam2": "C0",
    "fixed-lag": "C4",
    "batch": "C2",
    "abe-ekf": "C1",
    "imm": "C3",
    "fastslam": "C5",
}


def method_colour(name: str, i: int = 0) -> str:
    """The colour of a method's lines (a cycle colour for a method not listed)."""
    return METHOD_COLOURS.get(name, f"C{(i + 6) % 10}")


def _degrees_minutes(value_deg: float, positive: str, negative: str) -> str:
    hemisphere = positive if value_deg >= 0 else negative
    minutes = abs(value_deg) * 60.0
    return f"{int(minutes // 60)}°{minutes % 60:05.2f}′ {hemisphere}"


@dataclass(frozen=True, kw_only=True)
class MissionFrame:
    """Metres east and north of the mission's start, and where that start is on the Earth.

    Attributes
    ----------
    east0_m, north0_m : float
        The start in the log's local frame (m).
    latitude_deg, longitude_deg : float
        The start in WGS 84 (NaN when the log has no origin).
    """

    east0_m: float
    north0_m: float
    latitude_deg: float
    longitude_deg: float

    @classmethod
    def of(cls, log: MissionLog) -> MissionFrame:
        """The frame of a log: its first dead-reckoned position (the start fix)."""
        dr = dead_reckoning(log)
        e0, n0 = float(dr.east_m[0]), float(dr.north_m[0])
        lat = lon = float("nan")
        meta = log.meta
        if "origin_latitude_deg" in meta and "origin_longitude_deg" in meta:
            lat, lon = geodetic_from_local(
                e0,
                n0,
                origin_latitude_deg=float(meta["origin_latitude_deg"]),
                origin_longitude_deg=float(meta["origin_longitude_deg"]),
            )
        return cls(east0_m=e0, north0_m=n0, latitude_deg=float(lat), longitude_deg=float(lon))

    def xy(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """Local-frame east, north (m) -> metres east, north of the start."""
        return np.asarray(east_m) - self.east0_m, np.asarray(north_m) - self.north0_m

    @property
    def where(self) -> str:
        """The start as degrees and minutes, e.g. "32°48.00′ N 78°58.31′ W"."""
        if not np.isfinite(self.latitude_deg):
            return "local frame"
        return (
            f"{_degrees_minutes(self.latitude_deg, 'N', 'S')} "
            f"{_degrees_minutes(self.longitude_deg, 'E', 'W')}"
        )

    def label_axes(self, ax) -> None:
        ax.set_xlabel(f"east of the start (m); start {self.where}")
        ax.set_ylabel("north of the start (m)")


def log_until(log: MissionLog, n_pings: int) -> MissionLog:
    """The log as it stood after its first ``n_pings`` pings: what an online estimator had then.

    Pings, their detections and fan cells, and the sensor records up to the
    last kept ping's time (the INS up to its first sample at or after it);
    the historical casts whole. The truth, when present, is cut the same way.
    A filter run on it ends in the state it was in at that ping, a smoother
    in the estimate an incremental smoother would hold then.
    """
    n = int(n_pings)
    if not 1 <= n <= len(log.pings):
        raise ValueError(f"log_until: n_pings = {n_pings!r} must be in [1, {len(log.pings)}]")
    t_end = float(log.pings.time_s[n - 1])
    ins_t = log.ins.time_s
    after = np.flatnonzero(ins_t >= t_end)
    ins_end = ins_t[after[0]] if after.size else np.inf
    det = log.detections.ping_index < n
    fan = log.fan.ping_index < n
    tables = dict(
        ins=log.ins.select(ins_t <= ins_end),
        depth=log.depth.select(log.depth.time_s <= t_end),
        velocimeter=log.velocimeter.select(log.velocimeter.time_s <= t_end),
        navfix=log.navfix.select(log.navfix.time_s <= t_end),
        pings=log.pings.select(np.arange(len(log.pings)) < n),
        detections=log.detections.select(det),
        fan=log.fan.select(fan),
        casts=log.casts,
        cast_nodes=log.cast_nodes,
    )
    truth = None
    if log.truth is not None:
        tr = log.truth
        has_fan = tr.fan_depth_m.size == len(log.fan)
        truth = Truth(
            track=tr.track.select(tr.track.time_s <= ins_end),
            contacts=tr.contacts,
            association=tr.association.select(det),
            ssp_depth_m=tr.ssp_depth_m,
            ssp_speed_mps=tr.ssp_speed_mps[:n],
            fan_east_m=tr.fan_east_m[fan] if has_fan else tr.fan_east_m,
            fan_north_m=tr.fan_north_m[fan] if has_fan else tr.fan_north_m,
            fan_depth_m=tr.fan_depth_m[fan] if has_fan else tr.fan_depth_m,
        )
    return MissionLog(meta=log.meta, sensors=log.sensors, **tables, truth=truth)


def _ellipse(mean, cov, n_sigma, **kw) -> Ellipse:
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(
        mean, 2 * n_sigma * np.sqrt(vals[1]), 2 * n_sigma * np.sqrt(vals[0]), angle=angle,
        fill=False, **kw,
    )


def seen_contacts(log: MissionLog) -> np.ndarray:
    """Ids of the true contacts the sonar detected at least once (needs the truth)."""
    if log.truth is None:
        return np.zeros(0, dtype=int)
    source = np.asarray(log.truth.association.contact_id)
    return np.unique(source[source >= 0])


def frame_limits(ax, x, y, *, margin: float = 0.06, min_span_m: float = 60.0) -> None:
    """Frame the axes on the bounding box of the points (x, y), with a margin, at equal scale.

    The axes box takes the box's shape (``adjustable="box"``): a long, narrow
    mission gets a long, narrow plot rather than a square one of empty sea.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size == 0:
        return
    span = max(x.max() - x.min(), y.max() - y.min(), min_span_m)
    pad = margin * span
    for lo, hi, setter in ((x.min(), x.max(), ax.set_xlim), (y.min(), y.max(), ax.set_ylim)):
        half = 0.5 * max(hi - lo, 0.15 * span) + pad
        setter(0.5 * (lo + hi) - half, 0.5 * (lo + hi) + half)
    ax.set_aspect("equal", adjustable="box")


def plot_plan(
    log: MissionLog,
    estimates: dict,
    ax=None,
    *,
    paths: dict | None = None,
    n_ellipses: int = 6,
    contacts_of: tuple[str, ...] | None = None,
    marks: dict | None = None,
    frame_contacts: bool = True,
):
    """Plan view in metres from the start: truth, dead reckoning, estimates, contacts.

    Framed on the true track, the dead-reckoned and estimated tracks and the
    true contacts the sonar saw; ellipses and unseen contacts are drawn but
    do not widen the frame.

    Parameters
    ----------
    log : MissionLog
    estimates : dict of str -> Estimate
        Each drawn as its track (``position_m``), ``n_ellipses`` 2σ
        position ellipses along it, its contacts (x) and their 2σ ellipses
        (dotted). "dead-reckoning" is drawn once, from the log, dashed grey.
    ax : matplotlib Axes, optional
    paths : dict of str -> ndarray (K, 2), optional
        A track to draw for a method instead of its ``position_m`` (local
        frame, m), e.g. FastSLAM's smoothed ``info["best_path_m"]``.
    n_ellipses : int, default 6
    contacts_of : tuple of str, optional
        Methods whose estimated contacts are drawn (default: all).
    marks : dict of str -> (ping index, marker), optional
        A labelled marker on the true track at a ping (e.g. the revisit).
    frame_contacts : bool, default True
        Whether the seen contacts count in the frame (False: the tracks
        alone, for a contact far ahead of a short track).

    Returns
    -------
    matplotlib Axes
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 7))
    frame = MissionFrame.of(log)
    xs, ys = [], []
    if log.truth is not None:
        tr = log.truth.track
        x, y = frame.xy(tr.east_m, tr.north_m)
        ax.plot(x, y, color="k", lw=1.5, label="truth")
        xs.append(x)
        ys.append(y)
        c = log.truth.contacts
        seen = np.isin(c.contact_id, seen_contacts(log))
        cx, cy = frame.xy(c.east_m, c.north_m)
        ax.scatter(cx[seen], cy[seen], marker="^", color="k", s=40, zorder=3,
                   label=f"true contacts seen ({int(seen.sum())})")
        if (~seen).any():
            ax.scatter(cx[~seen], cy[~seen], marker="^", facecolor="none", edgecolor="0.6",
                       s=40, label=f"never seen ({int((~seen).sum())})")
        if frame_contacts:
            xs.append(cx[seen])
            ys.append(cy[seen])
        for name, (k, marker) in (marks or {}).items():
            t = log.pings.time_s[k]
            mx, my = frame.xy(np.interp(t, tr.time_s, tr.east_m),
                              np.interp(t, tr.time_s, tr.north_m))
            ax.plot(mx, my, marker, color="k", ms=10, mfc="none", mew=1.5, label=name, zorder=4)
    dr = dead_reckoning(log)
    x, y = frame.xy(dr.east_m, dr.north_m)
    ax.plot(x, y, color=method_colour("dead-reckoning"), ls="--", label="dead reckoning")
    xs.append(x)
    ys.append(y)
    for i, (name, est) in enumerate(estimates.items()):
        if name == "dead-reckoning":
            continue
        colour = method_colour(name, i)
        track = (paths or {}).get(name)
        e, n = (track[:, 0], track[:, 1]) if track is not None else est.position_m[:, :2].T
        x, y = frame.xy(e, n)
        ax.plot(x, y, color=colour, lw=1.2, label=name)
        xs.append(x)
        ys.append(y)
        picks = np.linspace(0, len(est.time_s) - 1, n_ellipses).round().astype(int)
        for k in picks if n_ellipses else ():
            cov = est.position_cov_m2[k, :2, :2]
            if np.all(np.isfinite(cov)):
                ax.add_patch(_ellipse(frame.xy(*est.position_m[k, :2]), cov, 2.0, ec=colour,
                                      lw=0.8))
        if est.contact_m.size and (contacts_of is None or name in contacts_of):
            ex, ey = frame.xy(est.contact_m[:, 0], est.contact_m[:, 1])
            ax.scatter(ex, ey, marker="x", color=colour, s=40)
            for j in range(est.contact_m.shape[0]):
                cov = est.contact_cov_m2[j, :2, :2]
                if np.all(np.isfinite(cov)):
                    ax.add_patch(_ellipse((ex[j], ey[j]), cov, 2.0, ec=colour, lw=0.6, ls=":"))
    frame_limits(ax, np.concatenate(xs), np.concatenate(ys))
    frame.label_axes(ax)
    ax.set_title(f"{log.meta.get('scenario', 'mission')}: tracks and contacts (2σ ellipses)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return ax
