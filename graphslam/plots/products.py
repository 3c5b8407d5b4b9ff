"""Product figures of a run: errors with 2σ bands, the SSP, eigenrays (seed Fig. 9), the chart.

Each function draws estimators' products (:class:`~graphslam.backend.estimate.Estimate`)
against the truth of a simulated log when it has one, and returns its axes;
``graphslam run`` and ``graphslam smooth`` save them as ``errors.png``,
``ssp.png``, ``eigenrays.png`` and ``chart.png`` beside ``track.png``
(:func:`graphslam.plots.estimate.plot_track`, which already draws the
contacts with their 2σ ellipses). Without truth the truth curves are left
out, never invented. What is missing in an estimate — no contacts, a NaN
covariance or σ — is skipped, not drawn as zero. The only computation here
is evaluation of what lower layers provide: the truth at the estimate's
times (from :func:`graphslam.backend.metrics.truth_estimate`) and the
eigenrays traced by :mod:`graphslam.acoustics`.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
import pyproj
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.ticker import FuncFormatter, MaxNLocator
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from graphslam.acoustics.eigenray import eigenrays
from graphslam.acoustics.raytrace import ray_path
from graphslam.acoustics.ssp import SoundSpeedProfile
from graphslam.backend.export import cell_corners_geographic, contact_ellipses, is_georeferenced
from graphslam.backend.graph import choose_eof_group
from graphslam.backend.metrics import CONTACT_MATCH_RADIUS_M, truth_estimate
from graphslam.missionlog import MissionLog
from graphslam.plots.rays import _depth_axis

with warnings.catch_warnings():
    # cmocean 3.0 builds its maps with ListedColormap(N=...), deprecated in matplotlib 3.11:
    # a warning per map at import that says nothing about this project.
    warnings.simplefilter("ignore", DeprecationWarning)
    import cmocean

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.axes import Axes

    from graphslam.backend.estimate import Estimate

#: Below the deepest contact or fan cell, how much more water column (m) the SSP figure shows.
COLUMN_MARGIN_M = 20.0

_ERROR_PANELS = (
    ("east error (m)", "position", 0),
    ("north error (m)", "position", 1),
    ("depth error (m)", "position", 2),
    ("bias east error (m/s)", "bias", 0),
    ("bias north error (m/s)", "bias", 1),
)


def _colours(estimates: dict) -> dict[str, str]:
    """One colour per method, the same in every figure (matplotlib's cycle, in order)."""
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {name: cycle[i % len(cycle)] for i, name in enumerate(estimates)}


def _truth_at(log: MissionLog, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True position (K, 3) and bias (K, 2) at ``time_s``, linear between pings."""
    ref = truth_estimate(log)
    t = ref.time_s
    pos = np.stack([np.interp(time_s, t, ref.position_m[:, i]) for i in range(3)], axis=-1)
    bias = np.stack([np.interp(time_s, t, ref.bias_mps[:, i]) for i in range(2)], axis=-1)
    return pos, bias


def plot_errors(log: MissionLog, estimates: dict[str, Estimate], axes=None):
    """Position and INS-bias errors against time, each with its ±2σ band, one colour per method.

    Five panels sharing the time axis (s since the first ping): east,
    north and depth position error (m), east and north bias error (m/s),
    errors estimated minus true. Each method draws its error (when the log
    has truth) and the band ±2√P_ii about zero, P its marginal covariance
    (pings with a NaN variance left out of the band). Without truth only
    the bands are drawn: what each estimator claims, not what it achieved.

    Parameters
    ----------
    log : MissionLog
        With or without truth.
    estimates : dict of str to Estimate
        Method name -> estimate (its ``time_s`` may be a subset of the pings).
    axes : sequence of five matplotlib Axes, optional
        A new five-row figure if None.

    Returns
    -------
    ndarray of five matplotlib Axes
        Each panel holds one line per method (with truth) and one
        ``PolyCollection`` band per method with a finite variance.
    """
    if axes is None:
        _, axes = plt.subplots(5, 1, figsize=(8.0, 10.0), sharex=True)
    axes = np.asarray(axes, dtype=object).ravel()
    colours = _colours(estimates)
    t0 = float(log.pings.time_s[0]) if len(log.pings) else 0.0
    for name, est in estimates.items():
        t = est.time_s - t0
        truth = _truth_at(log, est.time_s) if log.truth is not None else None
        for ax, (_, what, i) in zip(axes, _ERROR_PANELS, strict=True):
            value = est.position_m if what == "position" else est.bias_mps
            cov = est.position_cov_m2 if what == "position" else est.bias_cov
            two_sigma = 2.0 * np.sqrt(np.maximum(cov[:, i, i], 0.0))
            finite = np.isfinite(two_sigma)
            if finite.any():
                ax.fill_between(
                    t,
                    -two_sigma,
                    two_sigma,
                    where=finite,
                    color=colours[name],
                    alpha=0.2,
                    lw=0,
                    label=f"{name} ±2σ",
                )
            if truth is not None:
                ref = truth[0] if what == "position" else truth[1]
                ax.plot(t, value[:, i] - ref[:, i], color=colours[name], lw=1.2, label=name)
    for ax, (label, _, _) in zip(axes, _ERROR_PANELS, strict=True):
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since first ping (s)")
    if estimates:
        axes[0].legend(loc="upper left", fontsize="small", ncol=2)
    kind = "errors" if log.truth is not None else "2σ bounds (no truth)"
    axes[0].set_title(f"{log.meta.get('scenario', 'mission')}: {kind}", fontsize="medium")
    return axes


def _last_epoch_group(log: MissionLog, est: Estimate) -> str | None:
    """The EOF group of the estimate's last SSP epoch, or that of the nearest cast."""
    groups = est.info.get("eof_group_of_epoch")
    if groups:
        return str(groups[-1])
    if est.info.get("eof_group"):
        return str(est.info["eof_group"])
    if len(log.casts) == 0 or est.time_s.size == 0:
        return None
    return choose_eof_group(log, float(est.position_m[0, 0]), float(est.position_m[0, 1]))


def _group_profiles(log: MissionLog, group: str) -> list[SoundSpeedProfile]:
    return [p for p, g in zip(log.cast_profiles(), log.casts.group, strict=True) if g == group]


def _mean_profile(profiles: list[SoundSpeedProfile], depth_m: np.ndarray) -> np.ndarray:
    """Mean speed of the casts at ``depth_m``, over the casts that reach each depth."""
    stack = np.asarray(
        [np.interp(depth_m, p.depth_m, p.speed_mps, left=np.nan, right=np.nan) for p in profiles]
    )
    count = np.sum(np.isfinite(stack), axis=0)
    return np.where(count > 0, np.nansum(stack, axis=0) / np.maximum(count, 1), np.nan)


def insonified_bottom_m(log: MissionLog, estimates: dict[str, Estimate]) -> float | None:
    """Deepest true contact or fan cell (with truth), else deepest estimated contact (m).

    The column of :func:`graphslam.backend.metrics.metrics`' SSP errors when
    the log has truth. None when neither is known (no truth, no contacts).
    """
    if log.truth is not None:
        parts = [np.asarray(log.truth.contacts.depth_m, float), log.truth.fan_depth_m]
    else:
        parts = [np.asarray(est.contact_m[:, 2], dtype=float) for est in estimates.values()]
    depths = np.concatenate([p.ravel() for p in parts]) if parts else np.zeros(0)
    depths = depths[np.isfinite(depths)]
    return float(depths.max()) if depths.size else None


def plot_ssp(
    log: MissionLog,
    estimates: dict[str, Estimate],
    ax: Axes | None = None,
    *,
    max_depth_m: float | None = None,
) -> Axes:
    """Estimated SSP (last epoch, ±2σ) against the truth at the last ping and the casts' mean.

    Parameters
    ----------
    log : MissionLog
        Truth drawn when present (black, at the last ping).
    estimates : dict of str to Estimate
        One line per method for its last epoch, with a ±2σ band where σ is
        finite; one dashed grey line per distinct EOF group of those epochs
        for the mean of the group's historical casts.
    ax : matplotlib Axes, optional
    max_depth_m : float, optional
        Depth (m) the axis reaches. Default: the insonified column, the
        deepest contact or fan cell (:func:`insonified_bottom_m`) plus
        :data:`COLUMN_MARGIN_M`; the deepest node when that is unknown.

    Returns
    -------
    matplotlib Axes
        Lines: truth (if any), one per group mean, one per method; one
        ``PolyCollection`` per method with a finite σ.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(5.0, 6.5))
    colours = _colours(estimates)
    if max_depth_m is None:
        bottom = insonified_bottom_m(log, estimates)
        max_depth_m = None if bottom is None else bottom + COLUMN_MARGIN_M
    deepest = [float(np.max(e.ssp_depth_m)) for e in estimates.values() if e.ssp_depth_m.size]
    if log.truth is not None:
        truth = log.truth
        k = len(log.pings) - 1
        ax.plot(
            truth.ssp_speed_mps[k], truth.ssp_depth_m, color="k", lw=1.8, label="truth, last ping"
        )
        deepest.append(float(np.max(truth.ssp_depth_m)))
    groups = []
    for est in estimates.values():
        group = _last_epoch_group(log, est)
        if group is not None and group not in groups:
            groups.append(group)
    for group in groups:
        profiles = _group_profiles(log, group)
        if not profiles:
            continue
        z = np.unique(np.concatenate([p.depth_m for p in profiles]))
        ax.plot(
            _mean_profile(profiles, z),
            z,
            color="0.5",
            ls="--",
            lw=1.2,
            label=f"mean of {group} casts",
        )
    for name, est in estimates.items():
        if est.ssp_speed_mps.shape[0] == 0:
            continue
        speed, sigma, z = est.ssp_speed_mps[-1], est.ssp_sigma_mps[-1], est.ssp_depth_m
        ax.plot(speed, z, color=colours[name], lw=1.2, label=f"{name}, last epoch")
        finite = np.isfinite(speed) & np.isfinite(sigma)
        if finite.any():
            ax.fill_betweenx(
                z,
                speed - 2.0 * sigma,
                speed + 2.0 * sigma,
                where=finite,
                color=colours[name],
                alpha=0.2,
                lw=0,
                label=f"{name} ±2σ",
            )
    ax.set_ylim(max_depth_m if max_depth_m is not None else max(deepest, default=1.0), 0.0)
    _autoscale_speed(ax)
    ax.set_xlabel("sound speed (m/s)")
    ax.set_ylabel("depth (m)")
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(loc="lower left", fontsize="small")
    ax.set_title("sound speed profile", fontsize="medium")
    return ax


def _autoscale_speed(ax: Axes) -> None:
    """Speed limits from what lies within the depth axis (deep nodes off-screen ignored)."""
    z_max = max(ax.get_ylim())
    lo, hi = np.inf, -np.inf
    for line in ax.lines:
        x, z = (np.asarray(v, dtype=float) for v in line.get_data())
        seen = np.isfinite(x) & (z <= z_max)
        if seen.any():
            lo, hi = min(lo, float(x[seen].min())), max(hi, float(x[seen].max()))
    for band in ax.collections:
        for path in band.get_paths():
            x, z = path.vertices[:, 0], path.vertices[:, 1]
            seen = np.isfinite(x) & (z <= z_max)
            if seen.any():
                lo, hi = min(lo, float(x[seen].min())), max(hi, float(x[seen].max()))
    if np.isfinite(lo) and np.isfinite(hi):
        pad = max(0.05 * (hi - lo), 0.5)
        ax.set_xlim(lo - pad, hi + pad)


# ---------------------------------------------------------------------------
# eigenrays (seed Fig. 9)
# ---------------------------------------------------------------------------


def _contact_to_draw(log: MissionLog, estimates: dict[str, Estimate]) -> int | None:
    """A contact detected at the first and the last ping if there is one, else any known one."""
    det = log.detections
    ids = det.detection_id
    known = set()
    if log.truth is not None:
        known.update(int(c) for c in log.truth.contacts.contact_id)
    for est in estimates.values():
        known.update(int(c) for c in est.contact_id)
    last = len(log.pings) - 1
    first_ids = {int(c) for c in ids[det.ping_index == 0]} & known
    last_ids = {int(c) for c in ids[det.ping_index == last]} & known
    for pool in (first_ids & last_ids, first_ids | last_ids, known):
        if pool:
            # The most often detected of them, the smallest id on a tie.
            return min(pool, key=lambda c: (-int(np.count_nonzero(ids == c)), c))
    return None


def _estimated_contact(est: Estimate, contact_id: int, true_xyz: np.ndarray | None):
    """The estimate's position of the contact: by id, else the nearest within the match radius."""
    rows = np.flatnonzero(est.contact_id == contact_id)
    if rows.size:
        xyz = est.contact_m[rows[0]]
        return xyz if np.all(np.isfinite(xyz)) else None
    if true_xyz is None or est.contact_id.size == 0:
        return None
    d = np.hypot(est.contact_m[:, 0] - true_xyz[0], est.contact_m[:, 1] - true_xyz[1])
    d = np.where(np.isfinite(d), d, np.inf)
    j = int(np.argmin(d))
    return est.contact_m[j] if d[j] <= CONTACT_MATCH_RADIUS_M else None


def _profile(depth_m, speed_mps, source: str, bottom_m: float) -> SoundSpeedProfile | None:
    """The finite nodes as a profile continued at constant speed to ``bottom_m``; None if < 2."""
    z, c = np.asarray(depth_m, dtype=float), np.asarray(speed_mps, dtype=float)
    ok = np.isfinite(z) & np.isfinite(c)
    if ok.sum() < 2:
        return None
    return SoundSpeedProfile(depth_m=z[ok], speed_mps=c[ok], source=source).extended_to(bottom_m)


def _draw_eigenray(ax, ssp, sonar_xyz, contact_xyz, measured_elevation_rad, *, colour, label):
    """The eigenray nearest the measured elevation (else the fastest) and its two ends.

    Returns False (and draws only the ends) in a shadow zone or where the
    geometry lies outside the profile.
    """
    r = float(np.hypot(contact_xyz[0] - sonar_xyz[0], contact_xyz[1] - sonar_xyz[1]))
    zs, zc = float(sonar_xyz[2]), float(contact_xyz[2])
    ax.scatter([0.0, r], [zs, zc], color=colour, marker="o", s=25, zorder=3)
    if ssp is None or not (ssp.top_m <= min(zs, zc)) or r <= 0.0:
        return False
    try:
        rays = eigenrays(ssp, source_depth_m=zs, target_depth_m=zc, range_m=r)
    except ValueError:
        return False
    if not rays:
        return False
    ray = rays[0]
    if measured_elevation_rad is not None:
        ray = min(rays, key=lambda e: abs(e.launch_elevation_rad - measured_elevation_rad))
    path = ray_path(ssp, source_depth_m=zs, elevation_rad=ray.launch_elevation_rad, max_range_m=r)
    ax.plot(path.range_m, path.depth_m, color=colour, lw=1.4, label=label)
    return True


def plot_eigenrays(
    log: MissionLog,
    estimates: dict[str, Estimate],
    axes=None,
    *,
    contact_id: int | None = None,
):
    """Eigenray to one contact at the first and the last ping, truth against estimates (Fig. 9).

    Side view, horizontal range from the sonar against depth (down). In
    each panel: the true eigenray (black), traced through the true profile
    of that ping from the true sonar position to the true contact; and per
    method that estimated the contact, its eigenray traced through its SSP
    epoch of that ping from its estimated sonar position to its estimated
    contact. Of several eigenrays the one launched nearest the elevation
    the sonar measured for that contact at that ping is drawn (else the
    fastest). Each ray's ends (sonar, contact) are marked. A method without
    the contact, or whose geometry falls in a shadow zone, gets no ray.

    Parameters
    ----------
    log : MissionLog
        With or without truth.
    estimates : dict of str to Estimate
    axes : sequence of two matplotlib Axes, optional
        First-ping and last-ping panels; a new two-column figure if None.
    contact_id : int, optional
        The contact (truth / estimate id). Default: one detected at the
        first and the last ping, the most often detected, if any.

    Returns
    -------
    ndarray of two matplotlib Axes
        Each holds one line per ray drawn and one two-point marker
        collection per source (truth, each method with the contact).
    """
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11.0, 4.5), sharey=True)
    axes = np.asarray(axes, dtype=object).ravel()
    colours = _colours(estimates)
    if contact_id is None:
        contact_id = _contact_to_draw(log, estimates)
    n_ping = len(log.pings)
    truth = truth_estimate(log) if log.truth is not None else None
    true_xyz = None
    if truth is not None and contact_id is not None:
        rows = np.flatnonzero(truth.contact_id == contact_id)
        true_xyz = truth.contact_m[rows[0]] if rows.size else None
    det = log.detections
    for ax, k, when in zip(axes, (0, n_ping - 1), ("first", "last"), strict=True):
        ax.set_title(f"{when} ping (ping {k})", fontsize="medium")
        if contact_id is None or n_ping == 0:
            ax.text(0.5, 0.5, "no contact", transform=ax.transAxes, ha="center")
            continue
        seen = np.flatnonzero((det.ping_index == k) & (det.detection_id == contact_id))
        measured = float(det.elevation_rad[seen[0]]) if seen.size else None
        if truth is not None and true_xyz is not None:
            sonar = truth.position_m[k]
            bottom = max(sonar[2], true_xyz[2]) + COLUMN_MARGIN_M
            ssp = _profile(truth.ssp_depth_m, truth.ssp_speed_mps[k], "truth", bottom)
            _draw_eigenray(ax, ssp, sonar, true_xyz, measured, colour="k", label="truth")
        t_k = float(log.pings.time_s[k])
        for name, est in estimates.items():
            contact = _estimated_contact(est, contact_id, true_xyz)
            if contact is None or est.time_s.size == 0:
                continue
            i = int(np.argmin(np.abs(est.time_s - t_k)))
            sonar = est.position_m[i]
            if not np.all(np.isfinite(sonar)):
                continue
            epoch = int(est.ssp_epoch_of_ping[i])
            bottom = max(sonar[2], contact[2]) + COLUMN_MARGIN_M
            ssp = _profile(est.ssp_depth_m, est.ssp_speed_mps[epoch], name, bottom)
            _draw_eigenray(ax, ssp, sonar, contact, measured, colour=colours[name], label=name)
        ax.set_xlabel("range from the sonar (m)")
        _depth_axis(ax)
        if ax.lines:
            ax.legend(loc="best", fontsize="small")
    if contact_id is not None:
        axes[0].figure.suptitle(f"eigenrays to contact {contact_id}", fontsize="medium")
    return axes


# ---------------------------------------------------------------------------
# the chart and its S-44 map
# ---------------------------------------------------------------------------


def _degrees_minutes(hemispheres: str):
    """Tick formatter: 32°48.0′N, 78°54.0′W (degrees and decimal minutes)."""

    def fmt(value, _pos=None):
        hemi = hemispheres[0] if value >= 0 else hemispheres[1]
        minutes = round(abs(value) * 60.0, 1)
        deg, minute = divmod(minutes, 60.0)
        return f"{int(deg)}°{minute:04.1f}′{hemi}"

    return FuncFormatter(fmt)


def _nice_length_m(span_m: float) -> float:
    """1, 2 or 5 × 10^k m, about a fifth of ``span_m``."""
    target = max(span_m / 5.0, 1e-3)
    k = math.floor(math.log10(target))
    return max((m * 10.0**k for m in (1.0, 2.0, 5.0) if m * 10.0**k <= target), default=10.0**k)


def add_scale_bar(ax: Axes, latitude_deg: float, *, location: str = "lower left") -> float:
    """A scale bar on a longitude/latitude map; returns its length (m).

    The length is taken along the parallel ``latitude_deg`` on the WGS 84
    ellipsoid (:class:`pyproj.Geod`), a round 1, 2 or 5 × 10^k m near a
    fifth of the axes' width.
    """
    lon0, lon1 = ax.get_xlim()
    geod = pyproj.Geod(ellps="WGS84")
    m_per_deg = geod.inv(lon0, latitude_deg, lon0 + 1.0, latitude_deg)[2]
    length = _nice_length_m(abs(lon1 - lon0) * m_per_deg)
    label = f"{length / 1000.0:g} km" if length >= 1000.0 else f"{length:g} m"
    bar = AnchoredSizeBar(
        ax.transData,
        length / m_per_deg,
        label,
        location,
        pad=0.4,
        frameon=True,
        size_vertical=0.0,
        sep=3,
        borderpad=0.6,
    )
    ax.add_artist(bar)
    return length


def _draw_contacts(ax: Axes, chart: xr.Dataset, geographic: bool) -> None:
    if "contact_id" not in chart or chart.sizes.get("contact", 0) == 0:
        return
    if geographic:
        x = np.asarray(chart["contact_lon"].values, dtype=float)
        y = np.asarray(chart["contact_lat"].values, dtype=float)
        rings = contact_ellipses(chart)
    else:
        x = np.asarray(chart["contact_x"].values, dtype=float)
        y = np.asarray(chart["contact_y"].values, dtype=float)
        rings = _local_ellipses(chart)
    for ring in rings:
        if np.isfinite(ring).all():
            ax.plot(ring[:, 0], ring[:, 1], color="tab:red", lw=0.9)
    ax.plot(x, y, "+", color="tab:red", ms=7, mew=1.4, ls="none", label="contact (95 % ellipse)")


def _local_ellipses(chart: xr.Dataset, n_vertices: int = 72) -> np.ndarray:
    """95 % ellipses in the chart's own (local) x, y, shape (J, n + 1, 2)."""
    t = np.linspace(0.0, 2.0 * math.pi, n_vertices + 1)[None, :]
    az = np.radians(np.asarray(chart["contact_ellipse_azimuth"].values, dtype=float))[:, None]
    a = np.asarray(chart["contact_ellipse_major_95"].values, dtype=float)[:, None]
    b = np.asarray(chart["contact_ellipse_minor_95"].values, dtype=float)[:, None]
    x = np.asarray(chart["contact_x"].values, dtype=float)[:, None]
    y = np.asarray(chart["contact_y"].values, dtype=float)[:, None]
    px = x + a * np.cos(t) * np.sin(az) - b * np.sin(t) * np.cos(az)
    py = y + a * np.cos(t) * np.cos(az) + b * np.sin(t) * np.sin(az)
    return np.stack([px, py], axis=-1)


def plot_chart(
    chart: xr.Dataset,
    axes=None,
    *,
    title: str | None = None,
    depth_range_m: tuple[float, float] | None = None,
):
    """Gridded depth and the IHO S-44 order met per cell, side by side (plan view).

    A georeferenced chart (one with a CF grid mapping) is drawn in
    geographic coordinates: each cell as the quadrilateral of its corners'
    longitudes and latitudes (:func:`graphslam.backend.export.cell_corners_geographic`),
    ticks in degrees and minutes, the aspect of the mean latitude, a scale
    bar (:func:`add_scale_bar`) and the contacts with their 95 % error
    ellipses. A chart in the local frame is drawn in metres east / north.

    Parameters
    ----------
    chart : xarray.Dataset
        From :func:`graphslam.backend.chart.grid_chart` (``depth``,
        ``s44_order`` with CF ``flag_values`` / ``flag_meanings``).
    axes : sequence of two matplotlib Axes, optional
        A new one-row figure if None.
    title : str, optional
        Prefix of the panel titles (e.g. the method).
    depth_range_m : (float, float), optional
        Limits (m) of the depth colour map; default the chart's own range.

    Returns
    -------
    ndarray of two matplotlib Axes
        One ``QuadMesh`` each, with a colour bar: depth (m, ``cmocean``'s
        deep map) and the order, one colour and one tick per flag meaning.
    """
    if axes is None:
        # Not shared: an equal aspect with adjustable="datalim" cannot apply to shared axes.
        _, axes = plt.subplots(1, 2, figsize=(13.0, 5.0), layout="constrained")
    axes = np.asarray(axes, dtype=object).ravel()
    ax_d, ax_o = axes[0], axes[1]
    geographic = is_georeferenced(chart)
    if geographic:
        lat, lon = cell_corners_geographic(chart)
        x, y, shading = lon, lat, "flat"
    else:
        x, y = np.asarray(chart["x"].values), np.asarray(chart["y"].values)
        shading = "nearest"
    depth = np.ma.masked_invalid(np.asarray(chart["depth"].values, dtype=float))
    vmin, vmax = depth_range_m if depth_range_m is not None else (None, None)
    mesh = ax_d.pcolormesh(x, y, depth, cmap=cmocean.cm.deep, shading=shading, vmin=vmin, vmax=vmax)
    ax_d.figure.colorbar(mesh, ax=ax_d, label="depth (m)")
    order = chart["s44_order"]
    values = np.asarray(order.attrs["flag_values"], dtype=int)
    meanings = str(order.attrs["flag_meanings"]).split()
    palette = ["white", "tab:red", "tab:orange", "gold", "tab:green", "tab:blue", "tab:purple"]
    cmap = ListedColormap([palette[i % len(palette)] for i in range(values.size)])
    norm = BoundaryNorm(np.append(values, values[-1] + 1) - 0.5, cmap.N)
    flags = np.asarray(order.values, dtype=int)
    mesh = ax_o.pcolormesh(x, y, flags, cmap=cmap, norm=norm, shading=shading)
    bar = ax_o.figure.colorbar(mesh, ax=ax_o, ticks=values)
    bar.ax.set_yticklabels([m.replace("_", " ") for m in meanings])
    prefix = f"{title}: " if title else ""
    ax_d.set_title(f"{prefix}gridded depth", fontsize="medium")
    ax_o.set_title(f"{prefix}S-44 order met", fontsize="medium")
    if geographic:
        mid_lat = float(np.nanmean(lat))
        for ax in axes:
            _draw_contacts(ax, chart, True)
            ax.set_aspect(1.0 / math.cos(math.radians(mid_lat)), adjustable="datalim")
            ax.xaxis.set_major_locator(MaxNLocator(4))
            ax.yaxis.set_major_locator(MaxNLocator(5))
            ax.xaxis.set_major_formatter(_degrees_minutes("EW"))
            ax.yaxis.set_major_formatter(_degrees_minutes("NS"))
            ax.set_xlabel("longitude")
            ax.autoscale_view()
            add_scale_bar(ax, mid_lat)
        ax_d.set_ylabel("latitude")
        crs = chart.attrs.get("crs_name", "")
        if crs:
            ax_o.text(
                1.0,
                -0.16,
                f"grid: {crs}; ellipses 95 %",
                transform=ax_o.transAxes,
                ha="right",
                va="top",
                fontsize="x-small",
                color="0.3",
            )
    else:
        for ax in axes:
            _draw_contacts(ax, chart, False)
            ax.set_aspect("equal", adjustable="datalim")
            ax.xaxis.set_major_locator(MaxNLocator(5))
            ax.set_xlabel("east (m)")
        ax_d.set_ylabel("north (m)")
    return axes


def plot_charts(charts: dict[str, xr.Dataset], axes=None):
    """:func:`plot_chart` for each method, one row per method, on one depth colour scale.

    Returns
    -------
    ndarray of matplotlib Axes, shape (n_methods, 2)
    """
    n = max(len(charts), 1)
    if axes is None:
        _, axes = plt.subplots(n, 2, figsize=(13.0, 4.5 * n), squeeze=False, layout="constrained")
    axes = np.asarray(axes, dtype=object).reshape(n, 2)
    depths = [np.asarray(c["depth"].values, dtype=float) for c in charts.values()]
    finite = np.concatenate([d[np.isfinite(d)] for d in depths]) if depths else np.zeros(0)
    shared = (float(finite.min()), float(finite.max())) if finite.size else None
    for row, (name, chart) in zip(axes, charts.items(), strict=False):
        plot_chart(chart, row, title=name, depth_range_m=shared)
    return axes
