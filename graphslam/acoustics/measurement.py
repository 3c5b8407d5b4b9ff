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

from dataclasses import dataclass

import numpy as np

from graphslam.acoustics.eigenray import eigenrays_many
from graphslam.acoustics.ssp import SoundSpeedProfile


def wrap_angle(angle_rad):
    """Wrap angles to (-π, π]."""
    a = np.asarray(angle_rad, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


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

    Returns
    -------
    FlsPrediction
    """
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
    bearing = wrap_angle(np.arctan2(de, dn) - heading_rad)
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
