"""The FLS measurement model: predicted (two-way time, elevation, bearing) with Jacobians.

One function, shared by every estimator (the factor graph's acoustic factor
and the EKF / IMM / FastSLAM baselines), so that comparisons are like for
like: given the sonar position and heading, a bottom contact's position and
a sound speed profile, predict the arrival the sonar measures on a chosen
eigenray branch, and its derivatives with respect to sonar position,
heading, contact position and every node speed (from which EOF-coefficient
derivatives follow by the chain rule, ``J_speed @ dc/da``).

Geometry: local level frame x east, y north, z down; heading from north,
clockwise; bearing relative to the heading, clockwise positive, wrapped to
(-π, π]; elevation positive up at the sonar; two-way travel time. The
medium is horizontally stratified over one ping's footprint (DESIGN.md), so
the eigenray lies in the vertical plane through sonar and contact. Rays may
not go below the contact (a bottom object): ``bottom_depth_m`` defaults to
the contact depth. Choosing the branch, and what to do when there is no
eigenray, is the caller's business: this returns NaN there.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from graphslam.acoustics import _fastray
from graphslam.acoustics.eigenray import eigenrays_many
from graphslam.acoustics.ssp import SoundSpeedProfile
from graphslam.units import wrap_pi


@dataclass(frozen=True, kw_only=True, eq=False)
class FlsPrediction:
    """Predicted FLS arrivals for K contacts seen from one sonar pose.

    Attributes
    ----------
    two_way_time_s, elevation_rad, bearing_rad : ndarray, shape (K,)
        The prediction; NaN where the contact has no eigenray (shadow zone)
        or no eigenray on the requested branch.
    branch : ndarray of str, shape (K,)
        The eigenray branch used ("up-1", ...; "" where none).
    n_eigenrays : ndarray of int, shape (K,)
        How many eigenrays the contact has (multipath count).
    d_sonar : ndarray, shape (K, 3, 3)
        Rows (τ, θ, φ) by sonar (east, north, depth), in s/m and rad/m.
    d_heading : ndarray, shape (K, 3)
        By the heading (rad/rad): (0, 0, -1).
    d_contact : ndarray, shape (K, 3, 3)
        Rows (τ, θ, φ) by contact (east, north, depth).
    d_speed : ndarray, shape (K, 3, n_nodes)
        Rows (τ, θ, φ) by each node speed of the profile (per m/s); φ's row
        is zero.
    """

    two_way_time_s: np.ndarray
    elevation_rad: np.ndarray
    bearing_rad: np.ndarray
    branch: np.ndarray
    n_eigenrays: np.ndarray
    d_sonar: np.ndarray
    d_heading: np.ndarray
    d_contact: np.ndarray
    d_speed: np.ndarray

    def measurement(self) -> np.ndarray:
        """(K, 3) array of (τ, θ, φ)."""
        return np.stack([self.two_way_time_s, self.elevation_rad, self.bearing_rad], axis=1)


def predict_fls(
    ssp: SoundSpeedProfile,
    *,
    sonar_east_m: float,
    sonar_north_m: float,
    sonar_depth_m: float,
    heading_rad: float,
    contact_east_m,
    contact_north_m,
    contact_depth_m,
    elevation_hint_rad=None,
    two_way_time_hint_s=None,
    hint_sigmas=(1e-3, 1e-2),
    branch=None,
    bottom_depth_m: float | None = None,
    solver: str = "compiled",
) -> FlsPrediction:
    """Predict the FLS arrival of each contact, with Jacobians.

    Parameters
    ----------
    ssp : SoundSpeedProfile
        The sound speed profile in use (it must cover sonar and contacts).
    sonar_east_m, sonar_north_m, sonar_depth_m, heading_rad : float
        Sonar pose (m, m, m down, rad from north clockwise).
    contact_east_m, contact_north_m, contact_depth_m : array_like, shape (K,)
        Contact positions (m).
    elevation_hint_rad : array_like, shape (K,), optional
        Choose, per contact, the eigenray whose launch elevation is nearest
        to this (the measured elevation: the factor predicts the arrival on
        the measurement's branch). Default: the first arrival.
    two_way_time_hint_s : array_like, shape (K,), optional
        With the elevation hint: choose the eigenray nearest to the measured
        (τ, θ) in the metric of ``hint_sigmas`` = (σ_τ s, σ_θ rad). Two
        multipath arrivals can be close in elevation yet several σ apart in
        time; the joint distance picks the arrival the sonar measured.
    branch : array_like of str, shape (K,), optional
        Force a branch label per contact ("" = no preference); used before
        the hint. A contact without that branch gets NaN.
    bottom_depth_m : float, optional
        Rays may not go below this depth (m); default: the deepest contact.
    solver : {"compiled", "numpy"}, default "compiled"
        "compiled": each contact by :func:`graphslam.acoustics._fastray.nearest_eigenray`
        (numba; the same search and choice, about 40x faster for one contact);
        "numpy": one :func:`~graphslam.acoustics.eigenray.eigenrays_many` call for
        all contacts, the reference the compiled path is tested against.

    Returns
    -------
    FlsPrediction
    """
    if solver == "compiled":
        return _predict_compiled(
            ssp,
            sonar=(float(sonar_east_m), float(sonar_north_m), float(sonar_depth_m)),
            heading_rad=float(heading_rad),
            contact=(contact_east_m, contact_north_m, contact_depth_m),
            elevation_hint_rad=elevation_hint_rad,
            two_way_time_hint_s=two_way_time_hint_s,
            hint_sigmas=hint_sigmas,
            branch=branch,
            bottom_depth_m=bottom_depth_m,
        )
    if solver != "numpy":
        raise ValueError(f"predict_fls: solver {solver!r} is not 'compiled' or 'numpy'")
    ce = np.atleast_1d(np.asarray(contact_east_m, dtype=float))
    cn = np.atleast_1d(np.asarray(contact_north_m, dtype=float))
    cz = np.atleast_1d(np.asarray(contact_depth_m, dtype=float))
    ce, cn, cz = np.broadcast_arrays(ce, cn, cz)
    k = ce.size
    de, dn = ce - sonar_east_m, cn - sonar_north_m
    r = np.hypot(de, dn)
    bottom = float(np.max(cz)) if bottom_depth_m is None else float(bottom_depth_m)
    table = eigenrays_many(
        ssp,
        source_depth_m=float(sonar_depth_m),
        target_depth_m=cz,
        range_m=r,
        derivatives=True,
        bottom_depth_m=bottom,
    )
    counts = table.count_per_target(k)
    labels = np.array(
        [
            f"{'up' if u else 'down'}-{n}"
            for u, n in zip(table.launched_up, table.n_turns, strict=True)
        ],
        dtype=object,
    )
    # Pick one row per contact: forced branch, else nearest elevation, else first arrival.
    pick = np.full(k, -1)
    hint = (
        None
        if elevation_hint_rad is None
        else np.broadcast_to(np.asarray(elevation_hint_rad, dtype=float), (k,))
    )
    want = None if branch is None else np.broadcast_to(np.asarray(branch, dtype=object), (k,))
    t_hint = (
        None
        if two_way_time_hint_s is None or hint is None
        else np.broadcast_to(np.asarray(two_way_time_hint_s, dtype=float), (k,))
    )
    s_tau, s_theta = (float(v) for v in hint_sigmas)

    def distance(row, t):
        d = ((table.launch_elevation_rad[row] - hint[t]) / s_theta) ** 2
        if t_hint is not None and np.isfinite(t_hint[t]):
            d += ((2.0 * table.travel_time_s[row] - t_hint[t]) / s_tau) ** 2
        return d

    for row in range(len(table)):
        t = table.target_index[row]
        if want is not None and want[t] and labels[row] != want[t]:
            continue
        if pick[t] < 0:
            pick[t] = row
        elif hint is not None and np.isfinite(hint[t]) and distance(row, t) < distance(pick[t], t):
            pick[t] = row
    ok = pick >= 0
    rows = np.where(ok, pick, 0)
    n_nodes = ssp.n_nodes

    def take(values, fill=np.nan):
        if len(table) == 0:
            shape = (k,) + np.shape(values)[1:]
            return np.full(shape, fill)
        out = np.asarray(values)[rows]
        mask = ok.reshape((k,) + (1,) * (out.ndim - 1))
        return np.where(mask, out, fill)

    time_1 = take(table.travel_time_s)
    elev = take(table.launch_elevation_rad)
    bearing = wrap_pi(np.arctan2(de, dn) - heading_rad)
    bearing = np.where(ok, bearing, np.nan)
    dt_dr = take(table.d_time_d_range)
    dt_dzs = take(table.d_time_d_source_depth)
    dt_dzt = take(table.d_time_d_target_depth)
    de_dr = take(table.d_elevation_d_range)
    de_dzs = take(table.d_elevation_d_source_depth)
    de_dzt = take(table.d_elevation_d_target_depth)
    dt_dc = take(table.d_time_d_speed) if len(table) else np.full((k, n_nodes), np.nan)
    de_dc = take(table.d_elevation_d_speed) if len(table) else np.full((k, n_nodes), np.nan)

    with np.errstate(invalid="ignore", divide="ignore"):
        ur_e, ur_n = de / r, dn / r  # d r / d contact (east, north)
        ub_e, ub_n = dn / r**2, -de / r**2  # d bearing / d contact (east, north)
    d_contact = np.zeros((k, 3, 3))
    d_contact[:, 0, 0] = 2 * dt_dr * ur_e
    d_contact[:, 0, 1] = 2 * dt_dr * ur_n
    d_contact[:, 0, 2] = 2 * dt_dzt
    d_contact[:, 1, 0] = de_dr * ur_e
    d_contact[:, 1, 1] = de_dr * ur_n
    d_contact[:, 1, 2] = de_dzt
    d_contact[:, 2, 0] = ub_e
    d_contact[:, 2, 1] = ub_n
    d_sonar = np.zeros((k, 3, 3))
    d_sonar[:, :, :2] = -d_contact[:, :, :2]
    d_sonar[:, 0, 2] = 2 * dt_dzs
    d_sonar[:, 1, 2] = de_dzs
    d_heading = np.zeros((k, 3))
    d_heading[:, 2] = -1.0
    d_speed = np.zeros((k, 3, n_nodes))
    d_speed[:, 0, :] = 2 * dt_dc
    d_speed[:, 1, :] = de_dc
    nan_rows = ~ok
    for arr in (d_contact, d_sonar, d_speed):
        arr[nan_rows] = np.nan
    d_heading[nan_rows] = np.nan
    return FlsPrediction(
        two_way_time_s=2.0 * time_1,
        elevation_rad=elev,
        bearing_rad=bearing,
        branch=np.where(ok, labels[rows] if len(table) else "", ""),
        n_eigenrays=counts,
        d_sonar=d_sonar,
        d_heading=d_heading,
        d_contact=d_contact,
        d_speed=d_speed,
    )


def _predict_compiled(
    ssp: SoundSpeedProfile,
    *,
    sonar,
    heading_rad,
    contact,
    elevation_hint_rad,
    two_way_time_hint_s,
    hint_sigmas,
    branch,
    bottom_depth_m,
) -> FlsPrediction:
    """:func:`predict_fls` with one compiled single-target solve per contact."""
    if all(np.ndim(v) == 0 or np.size(v) == 1 for v in contact) and branch is None:
        hint = np.nan if elevation_hint_rad is None else float(np.ravel(elevation_hint_rad)[0])
        t_hint = np.nan
        if elevation_hint_rad is not None and two_way_time_hint_s is not None:
            t_hint = float(np.ravel(two_way_time_hint_s)[0])
        return predict_fls_single(
            ssp,
            sonar=sonar,
            heading_rad=heading_rad,
            contact=[float(np.ravel(v)[0]) for v in contact],
            elevation_hint_rad=hint,
            two_way_time_hint_s=t_hint,
            hint_sigmas=hint_sigmas,
            bottom_depth_m=bottom_depth_m,
        )
    ce, cn, cz = (np.atleast_1d(np.asarray(v, dtype=float)) for v in contact)
    if not (ce.shape == cn.shape == cz.shape):
        ce, cn, cz = np.broadcast_arrays(ce, cn, cz)
    ce, cn, cz = ce.ravel(), cn.ravel(), cz.ravel()
    k = ce.size
    top, sz = ssp.top_m, sonar[2]
    bottom = (float(np.max(cz)) if k > 1 else float(cz[0])) if bottom_depth_m is None else float(
        bottom_depth_m
    )
    if not (top <= sz <= bottom <= ssp.bottom_m):
        bottom = _fastray._check_geometry(ssp, sz, bottom)  # raises the solver's message
    r = np.hypot(ce - sonar[0], cn - sonar[1])
    if k > 1 or not (top <= cz[0] <= bottom and r[0] > 0.0):
        _fastray._check_targets(ssp, cz, r, bottom)

    def per_contact(values):
        if values is None:
            return np.full(k, np.nan)
        return np.broadcast_to(np.asarray(values, dtype=float), (k,))

    hint = per_contact(elevation_hint_rad)
    t_hint = per_contact(None if elevation_hint_rad is None else two_way_time_hint_s)
    want = None if branch is None else np.broadcast_to(np.asarray(branch, dtype=object), (k,))
    s_tau, s_theta = (float(v) for v in hint_sigmas)
    z0 = np.asarray(ssp.depth_m, dtype=float)
    c0 = np.asarray(ssp.speed_mps, dtype=float)
    n_nodes = ssp.n_nodes
    sonar_xyz = np.array(sonar, dtype=float)
    meas = np.empty((k, 3))
    counts = np.zeros(k, dtype=int)
    labels = np.full(k, "", dtype=object)
    d_sonar = np.empty((k, 3, 3))
    d_contact = np.empty((k, 3, 3))
    d_speed = np.empty((k, 3, n_nodes))
    for i in range(k):
        want_up, want_n = _fastray._parse_branch(want[i] if want is not None else "")
        count, up, n_turns, meas[i], d_sonar[i], d_contact[i], d_speed[i] = _fastray._fls_kernel(
            z0, c0, sonar_xyz, heading_rad, np.array([ce[i], cn[i], cz[i]]), bottom,
            float(hint[i]), float(t_hint[i]), s_tau, s_theta, want_up, want_n, 4,
        )  # fmt: skip
        counts[i] = count
        if up >= 0:
            labels[i] = f"{'up' if up else 'down'}-{n_turns}"
    d_heading = np.zeros((k, 3))
    d_heading[:, 2] = -1.0
    d_heading[~np.isfinite(meas[:, 0])] = np.nan
    return FlsPrediction(
        two_way_time_s=meas[:, 0],
        elevation_rad=meas[:, 1],
        bearing_rad=meas[:, 2],
        branch=labels,
        n_eigenrays=counts,
        d_sonar=d_sonar,
        d_heading=d_heading,
        d_contact=d_contact,
        d_speed=d_speed,
    )


def fls_single(
    ssp: SoundSpeedProfile,
    sonar,
    heading_rad: float,
    contact,
    elevation_hint_rad: float,
    two_way_time_hint_s: float,
    hint_sigmas,
    bottom_depth_m: float | None = None,
    *,
    depth_m=None,
    speed_mps=None,
    branch: tuple[int, int] = (-1, -1),
    track: tuple[int, int, float] | None = None,
):
    """The compiled kernel of :func:`predict_fls_single`, raw: no prediction record.

    Returns ``(count, up, n_turns, meas, d_sonar, d_contact, d_speed)``:
    ``up`` is 1 or 0 for the branch found (-1: no eigenray, ``meas`` and
    the Jacobians NaN), ``meas`` (two-way time, elevation, bearing), the
    Jacobians (3, 3), (3, 3) and (3, n_nodes). ``depth_m`` and
    ``speed_mps``, when given, are ``ssp``'s nodes as float arrays (the
    acoustic factor keeps them, saving the conversion per call). ``branch``
    ``(up, n_turns)`` keeps to that branch (the hints choose among its
    eigenrays); ``(-1, -1)``, the default, searches every branch. Invalid
    geometry raises what :func:`predict_fls` raises.

    ``track``, ``(up, n_turns, launch |θ| rad)`` of an earlier call (e.g. at
    the solver's previous point), continues that branch as :func:`fls_many`'s
    ``track`` does: Newton from the earlier launch angle on the same branch
    (``count`` is then -1: the other eigenrays were not searched), the full
    search only where that finds no ray to the contact (``up < 0`` or a NaN
    angle: the full search at once). A full search after a lost ray keeps to
    ``branch`` when one is given.
    """
    sx, sy, sz = float(sonar[0]), float(sonar[1]), float(sonar[2])
    cx, cy, cz = float(contact[0]), float(contact[1]), float(contact[2])
    bottom = cz if bottom_depth_m is None else float(bottom_depth_m)
    z0 = ssp.depth_m if depth_m is None else depth_m
    c0 = ssp.speed_mps if speed_mps is None else speed_mps
    top = float(z0[0])
    r = math.hypot(cx - sx, cy - sy)
    if not (top <= sz <= bottom <= float(z0[-1]) and top <= cz <= bottom and r > 0.0):
        # Raise exactly what the solver would (the messages name the field and value).
        bottom = _fastray._check_geometry(ssp, sz, bottom)
        _fastray._check_targets(ssp, np.array([cz]), np.array([r]), bottom)
    sonar_xyz, contact_xyz = np.array([sx, sy, sz]), np.array([cx, cy, cz])
    hints = (float(elevation_hint_rad), float(two_way_time_hint_s), float(hint_sigmas[0]),
             float(hint_sigmas[1]))  # fmt: skip
    want_up, want_n = int(branch[0]), int(branch[1])
    if track is not None and track[0] >= 0 and math.isfinite(track[2]):
        found = _fastray._fls_tracked(
            z0, c0, sonar_xyz, float(heading_rad), contact_xyz, bottom, *hints, 4,
            float(track[2]), int(track[0]), int(track[1]),
        )  # fmt: skip
        # Continued (count -1), or lost and searched afresh over every branch: that
        # search stands unless a branch was asked for and it found another one.
        if found[0] == -1 or want_up < 0 or found[1] < 0 or found[1:3] == (want_up, want_n):
            return found
    return _fastray._fls_kernel(
        z0, c0, sonar_xyz, float(heading_rad), contact_xyz, bottom, *hints, want_up, want_n, 4,
    )  # fmt: skip


def _threads() -> int:
    """CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


#: Fewest rows a thread of :func:`fls_many` gets: handing a slice to a thread costs
#: about as much as tracing a few rays.
MIN_ROWS_PER_THREAD = 32

_pool: ThreadPoolExecutor | None = None


def _thread_pool() -> ThreadPoolExecutor:
    """One pool per process, its threads kept between calls (a pool made per call cost
    2-3 ms of thread starts, more than the 32 rays of a seabed factor)."""
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(_threads(), thread_name_prefix="fls_many")
    return _pool


def _forget_pool() -> None:  # a forked child has the pool but not its threads
    global _pool
    _pool = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def fls_many(
    depth_m,
    speed_mps,
    n_nodes,
    profile,
    sonar,
    heading_rad,
    contact,
    bottom_depth_m,
    elevation_hint_rad,
    two_way_time_hint_s,
    sigma_time_s,
    sigma_elevation_rad,
    *,
    track=None,
):
    """:func:`fls_single` for N contacts in compiled code, the rows spread over the CPUs.

    Contact ``i`` (``sonar[i]``, ``contact[i]``: (east, north, depth), m) is
    seen through profile ``profile[i]``, whose nodes are the first
    ``n_nodes[p]`` entries of row ``p`` of ``depth_m`` and ``speed_mps``
    (P, max nodes). The other arguments are (N,) arrays of what
    :func:`fls_single` takes one at a time.

    Returns ``(up (N,), turns (N,), meas (N, 3), d_sonar (N, 3, 3),
    d_contact (N, 3, 3), d_speed (N, 3, max nodes))``, each row what
    :func:`fls_single` returns (``d_speed`` zero past the row's own nodes).
    ``up`` is -1 without an eigenray and -2 where :func:`fls_single` would
    raise (a point outside its profile, a contact below ``bottom_depth_m``,
    zero horizontal range): call :func:`fls_single` on those rows for the
    error.

    ``track``, ``(up, turns, launch |θ|)`` of each row from an earlier call
    (e.g. the previous iterate of a solver), continues each row's branch:
    Newton from the earlier launch angle on the same branch, the full
    search of every branch only where that finds no ray to the contact
    (rows with ``up < 0`` or a NaN angle get the full search). Near the
    earlier point this is the same eigenray as the full search, without
    it; it differs only where another branch has become nearer the hint.
    """
    # C-ordered, writable (numba compiles read-only arrays, e.g. broadcasts, apart).
    z_all = np.require(depth_m, float, ["C", "W"])
    c_all = np.require(speed_mps, float, ["C", "W"])
    n_nodes = np.require(n_nodes, np.int64, ["C", "W"])
    profile = np.require(profile, np.int64, ["C", "W"])
    sonar = np.require(sonar, float, ["C", "W"]).reshape(-1, 3)
    contact = np.require(contact, float, ["C", "W"]).reshape(-1, 3)
    n = sonar.shape[0]
    columns = [
        np.array(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
        for x in (heading_rad, bottom_depth_m, elevation_hint_rad, two_way_time_hint_s,
                  sigma_time_s, sigma_elevation_rad)
    ]  # fmt: skip
    heading, bottom, hint_theta, hint_tau, s_tau, s_theta = columns
    if track is None:
        up0, nt0, theta0 = np.full(n, -1), np.zeros(n), np.full(n, np.nan)
    else:
        up0, nt0, theta0 = track
    up0 = np.array(np.broadcast_to(up0, (n,)), dtype=np.int64)
    nt0 = np.array(np.broadcast_to(nt0, (n,)), dtype=np.int64)
    theta0 = np.array(np.broadcast_to(theta0, (n,)), dtype=float)
    return fls_rows(
        z_all, c_all, n_nodes, profile, sonar, heading, contact, bottom, hint_theta, hint_tau,
        s_tau, s_theta, theta0, up0, nt0,
    )  # fmt: skip


def fls_rows(
    z_all, c_all, n_nodes, profile, sonar, heading, contact, bottom, hint_theta, hint_tau,
    s_tau, s_theta, theta0, up0, nt0,
):  # fmt: skip
    """:func:`fls_many` for callers that hold its arrays already, with no conversion.

    The same rows, the same results, for arguments in the kernel's form:
    C-contiguous, writable float64 arrays (int64 for ``n_nodes``, ``profile``,
    ``up0``, ``nt0``), one row per contact (``sonar`` and ``contact`` (N, 3),
    every other column (N,), no scalars) and the track spelled out (``theta0``
    NaN and ``up0`` -1 where there is none). :func:`fls_many` converts and
    broadcasts its arguments, then comes here; a caller evaluating the same
    few dozen rays again and again can keep them in this form and save that
    (a few hundred µs a call against ~8 µs a ray). When every row is valid (the usual
    case) the kernel writes the outputs directly, without taking the rows
    apart and putting them back.
    """
    n = sonar.shape[0]
    top = z_all[profile, 0]
    end = z_all[profile, n_nodes[profile] - 1]
    r = np.hypot(contact[:, 0] - sonar[:, 0], contact[:, 1] - sonar[:, 1])
    sz, cz = sonar[:, 2], contact[:, 2]
    with np.errstate(invalid="ignore"):
        ok = (top <= sz) & (sz <= bottom) & (bottom <= end) & (top <= cz) & (cz <= bottom)
        ok &= r > 0.0
    width = z_all.shape[1]
    if ok.all():
        out = (
            np.empty(n, dtype=np.int64),
            np.empty(n, dtype=np.int64),
            np.empty((n, 3)),
            np.empty((n, 3, 3)),
            np.empty((n, 3, 3)),
            np.zeros((n, 3, width)),
        )
        args = (
            z_all, c_all, n_nodes, profile, sonar, heading, contact, bottom, hint_theta,
            hint_tau, s_tau, s_theta, 4, theta0, up0, nt0, *out,
        )  # fmt: skip
        run_rows(_fastray._fls_many_kernel, args, n)
        return out
    up = np.full(n, -2, dtype=np.int64)
    turns = np.full(n, -1, dtype=np.int64)
    meas = np.full((n, 3), np.nan)
    d_sonar = np.full((n, 3, 3), np.nan)
    d_contact = np.full((n, 3, 3), np.nan)
    d_speed = np.zeros((n, 3, width))
    rows = np.flatnonzero(ok)
    if rows.size:
        out = (
            np.empty(rows.size, dtype=np.int64),
            np.empty(rows.size, dtype=np.int64),
            np.empty((rows.size, 3)),
            np.empty((rows.size, 3, 3)),
            np.empty((rows.size, 3, 3)),
            np.zeros((rows.size, 3, width)),
        )
        args = (
            z_all, c_all, n_nodes, profile[rows], sonar[rows], heading[rows], contact[rows],
            bottom[rows], hint_theta[rows], hint_tau[rows], s_tau[rows], s_theta[rows], 4,
            theta0[rows], up0[rows], nt0[rows], *out,
        )  # fmt: skip
        run_rows(_fastray._fls_many_kernel, args, rows.size)
        for full, part in zip((up, turns, meas, d_sonar, d_contact, d_speed), out, strict=True):
            full[rows] = part
    return up, turns, meas, d_sonar, d_contact, d_speed


def run_rows(kernel, args, n_rows: int) -> None:
    """``kernel(*args, start, stop)`` over rows 0 to ``n_rows``, spread over the CPUs.

    For the compiled row kernels that release the GIL and write row ``i`` of
    their outputs only (:func:`~graphslam.acoustics._fastray._fls_many_kernel`,
    the seabed factor's): one slice of the rows per CPU, at least
    :data:`MIN_ROWS_PER_THREAD` each, this thread running the first.
    """
    n_jobs = max(1, min(_threads(), n_rows // MIN_ROWS_PER_THREAD))
    if n_jobs == 1:
        kernel(*args, 0, n_rows)
        return
    cuts = np.linspace(0, n_rows, n_jobs + 1).astype(int)
    jobs = list(zip(cuts[:-1], cuts[1:], strict=True))
    pool = _thread_pool()
    others = [pool.submit(kernel, *args, a, b) for a, b in jobs[1:]]
    kernel(*args, *jobs[0])
    for done in others:
        done.result()


def predict_fls_single(
    ssp: SoundSpeedProfile,
    *,
    sonar,
    heading_rad: float,
    contact,
    elevation_hint_rad: float = np.nan,
    two_way_time_hint_s: float = np.nan,
    hint_sigmas=(1e-3, 1e-2),
    bottom_depth_m: float | None = None,
) -> FlsPrediction:
    """:func:`predict_fls` for one contact (K = 1), with as little Python around it as possible.

    ``sonar`` and ``contact`` are (east, north, depth) triples (m); the hints
    are floats (NaN: none). Same result as ``predict_fls(..., solver="compiled")``
    for one contact (the acoustic factor calls its kernel, :func:`fls_single`).
    """
    count, up, n_turns, meas, d_sonar, d_contact, d_speed = fls_single(
        ssp, sonar, heading_rad, contact, elevation_hint_rad, two_way_time_hint_s,
        hint_sigmas, bottom_depth_m,
    )  # fmt: skip
    found = up >= 0
    d_heading = np.array([[0.0, 0.0, -1.0]]) if found else np.full((1, 3), np.nan)
    return FlsPrediction(
        two_way_time_s=meas[0:1],
        elevation_rad=meas[1:2],
        bearing_rad=meas[2:3],
        branch=np.array([f"{'up' if up else 'down'}-{n_turns}" if found else ""], dtype=object),
        n_eigenrays=np.array([count]),
        d_sonar=d_sonar[None],
        d_heading=d_heading,
        d_contact=d_contact[None],
        d_speed=d_speed[None],
    )
