"""The corrected multi-ping bathymetric chart: soundings, their uncertainty, the gridded product.

Every bottom-fan cell of every ping (the sonar's own single-ping
bathymetry, :class:`graphslam.missionlog.FanTable`) is re-inverted with an
estimator's products — the estimated SSP of the ping's epoch and the
estimated sonar position — which is how the seed turns a navigation and
SSP solution into a chart (DESIGN.md, Products and standards). Each
sounding carries a first-order propagated covariance from the sonar
position, the sonar's (τ, θ, φ) noise, the INS heading noise and the SSP
uncertainty; :func:`grid_chart` grids the soundings into a CF-1.8 dataset
(depth positive down) with the IHO S-44 order each cell meets, and
:func:`write_chart` writes it as NetCDF that GMT reads. Errors against
truth (:func:`sounding_errors`, :func:`chart_error_summary`) use the true
seabed point of each fan cell that simulated logs carry. Estimating the
track and the SSP is the estimators' business, S-44's numbers are
:mod:`graphslam.backend.s44`'s, plotting is layer 6's.

Approximations, deliberate: the sonar sits at the vehicle reference point
and its angles are in the level frame (pitch and roll are not used); the
medium is stratified over a ping's footprint; the SSP uncertainty is taken
as a fully correlated scaling of the profile (c + σ(z), one draw, all
depths at once); the errors of the sonar position, the SSP and the
measurements are independent of each other.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import xarray as xr

from graphslam.acoustics.raytrace import invert
from graphslam.acoustics.ssp import PROFILE_FLOOR_M, SoundSpeedProfile
from graphslam.backend import s44
from graphslam.backend.estimate import Estimate
from graphslam.missionlog.records import MissionLog

logger = logging.getLogger(__name__)

#: Sphere radius of the equirectangular local <-> geographic mapping (IUGG mean
#: radius), the same as the simulated worlds use.
EARTH_RADIUS_M = 6_371_008.8

# Variances are floored at (1 mm)^2 before inverse-variance weighting, so a
# "perfect" estimate with zero covariance still grids.
_MIN_VARIANCE_M2 = 1e-6


@dataclass(frozen=True, kw_only=True, eq=False)
class Soundings:
    """Re-inverted fan cells, one row per row of the log's fan table.

    Attributes
    ----------
    fan_index : ndarray of int, shape (n,)
        Row of ``log.fan`` (and of ``log.truth.fan_*``) of each sounding.
    ping_index : ndarray of int, shape (n,)
        Ping of each sounding.
    east_m, north_m, depth_m : ndarray, shape (n,)
        Sounding position (m, local frame, depth positive down); NaN where
        the re-inverted ray left the profile or reached the surface.
    range_m : ndarray, shape (n,)
        Horizontal range from the sonar (m).
    cov_m2 : ndarray, shape (n, 3, 3)
        Total covariance of (east, north, depth) (m²): the sum of the
        three parts below.
    cov_position_m2, cov_measurement_m2, cov_ssp_m2 : ndarray, shape (n, 3, 3)
        Contributions of the sonar position covariance, the (τ, θ, φ) and
        heading noise, and the SSP σ(z) (m²).
    method : str
        The estimator whose products were used.
    origin_latitude_deg, origin_longitude_deg : float
        Origin of the local frame (NaN when the log does not give it).
    """

    fan_index: np.ndarray
    ping_index: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray
    range_m: np.ndarray
    cov_m2: np.ndarray
    cov_position_m2: np.ndarray
    cov_measurement_m2: np.ndarray
    cov_ssp_m2: np.ndarray
    method: str = ""
    origin_latitude_deg: float = float("nan")
    origin_longitude_deg: float = float("nan")

    def __post_init__(self) -> None:
        n = np.asarray(self.fan_index).size
        for name in (
            "fan_index",
            "ping_index",
            "east_m",
            "north_m",
            "depth_m",
            "range_m",
            "cov_m2",
            "cov_position_m2",
            "cov_measurement_m2",
            "cov_ssp_m2",
        ):
            dtype = int if name in ("fan_index", "ping_index") else float
            arr = np.array(getattr(self, name), dtype=dtype)
            expected = (n, 3, 3) if name.startswith("cov") else (n,)
            if arr.shape != expected:
                raise ValueError(f"Soundings.{name} has shape {arr.shape}, expected {expected}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.fan_index.size)

    @property
    def valid(self) -> np.ndarray:
        """Soundings with a finite position, shape (n,) bool."""
        return np.isfinite(self.east_m) & np.isfinite(self.north_m) & np.isfinite(self.depth_m)

    @property
    def sigma_vertical_m(self) -> np.ndarray:
        """1σ of the depth (m), shape (n,)."""
        return np.sqrt(self.cov_m2[:, 2, 2])

    @property
    def horizontal_cov_m2(self) -> np.ndarray:
        """(east, north) covariance (m²), shape (n, 2, 2)."""
        return self.cov_m2[:, :2, :2]


# ---------------------------------------------------------------------------
# soundings
# ---------------------------------------------------------------------------


def _sensor_value(log: MissionLog, sensor: str, key: str) -> float:
    try:
        value = float(log.sensors[sensor][key])
    except KeyError:
        raise ValueError(
            f"chart: the log's sensors[{sensor!r}] has no {key!r}, needed for the "
            f"sounding uncertainty"
        ) from None
    except (TypeError, ValueError):
        raise ValueError(
            f"chart: sensors[{sensor!r}][{key!r}] = {log.sensors[sensor][key]!r} is not a number"
        ) from None
    if not np.isfinite(value) or value < 0.0:
        raise ValueError(f"chart: sensors[{sensor!r}][{key!r}] = {value} must be finite and >= 0")
    return value


def _epoch_profiles(estimate: Estimate, epoch: int, floor_m: float):
    """(profile, profile + σ or None) of one SSP epoch, over its finite nodes."""
    speed = estimate.ssp_speed_mps[epoch]
    sigma = estimate.ssp_sigma_mps[epoch]
    finite = np.isfinite(speed)
    if finite.sum() < 2:
        raise ValueError(
            f"chart: estimate.ssp_speed_mps[{epoch}] has {int(finite.sum())} finite nodes, needs 2"
        )
    where = f"{estimate.method} SSP epoch {epoch}"
    ssp = SoundSpeedProfile(
        depth_m=estimate.ssp_depth_m[finite], speed_mps=speed[finite], source=where
    ).extended_to(floor_m)
    plus = None
    if np.all(np.isfinite(sigma[finite])):
        plus = SoundSpeedProfile(
            depth_m=estimate.ssp_depth_m[finite],
            speed_mps=speed[finite] + sigma[finite],
            source=where + " + 1 sigma",
        ).extended_to(floor_m)
    return ssp, plus


def _heading_at(log: MissionLog, time_s: np.ndarray) -> np.ndarray:
    ins = log.ins
    if len(ins) == 0:
        raise ValueError("chart: the log has no INS samples to take the heading from")
    # Unwrap first: interpolating across the 0/2π seam would swing through south.
    return np.interp(time_s, ins.time_s, np.unwrap(ins.heading_rad))


def soundings(
    log: MissionLog,
    estimate: Estimate,
    *,
    heading_sigma_rad: float | None = None,
    time_step_s: float = 1e-5,
    elevation_step_rad: float = 1e-5,
    depth_step_m: float = 1e-3,
    profile_floor_m: float = PROFILE_FLOOR_M,
) -> Soundings:
    """Re-invert every fan cell with an estimate's SSP and sonar position.

    For fan row i of ping k: (r, z) = ``invert(ssp_e, source_depth_m=ẑ_k,
    two_way_time_s=τ_i, elevation_rad=θ_i)`` with ssp_e the estimated
    profile of the ping's epoch (its finite nodes, continued at constant
    speed to ``profile_floor_m``) and ẑ_k the estimated sonar depth; east =
    ê_k + r sin(ψ_k + φ_i), north = n̂_k + r cos(ψ_k + φ_i), depth = z, with
    ψ_k the INS heading interpolated (unwrapped) at the ping time.

    Covariance, first order, as the sum of independent parts:

    - sonar position: J_p P_k J_pᵀ, P_k = ``estimate.position_cov_m2[k]``;
      east and north enter with unit Jacobian, the sonar depth through
      ∂(r, z)/∂ẑ by a central difference of ``invert`` (step
      ``depth_step_m``, one-sided where the profile's top is closer);
    - measurement: ∂/∂τ and ∂/∂θ by central differences of ``invert``
      (steps ``time_step_s`` and ``elevation_step_rad``: at 1e-5 the
      truncation error, O(h²), and the rounding error, O(1e-16 r / h),
      are both below 1e-9 relative), ∂/∂φ analytically (r cos α, −r sin α,
      0); variances σ_τ², σ_θ², σ_φ² from ``log.sensors["fls"]``
      (``sigma_time_s``, ``sigma_elevation_rad``, ``sigma_bearing_rad``)
      and the heading's σ_ψ² added to σ_φ² (same Jacobian);
    - SSP: the profile shifted by +σ(z) at every node at once (the
      uncertainty as one fully correlated scaling), re-inverted; the
      difference Δ gives ΔΔᵀ. An epoch whose σ is not finite everywhere
      (e.g. a historical cast used as is) gives NaN here, and so a NaN
      total: the uncertainty is then unknown, not zero.

    Parameters
    ----------
    log : MissionLog
        Fan table, pings, INS heading, ``sensors["fls"]`` noise figures.
        Truth is not read.
    estimate : Estimate
        One row per ping of the log (``estimate.time_s`` of size
        ``len(log.pings)``).
    heading_sigma_rad : float, optional
        1σ of the heading (rad); default ``log.sensors["ins"]["sigma_heading_rad"]``
        when the log has it, else 0.
    time_step_s, elevation_step_rad, depth_step_m : float
        Finite-difference steps (s, rad, m), defaults 1e-5 s, 1e-5 rad, 1e-3 m.
    profile_floor_m : float, default 11000
        Depth (m) to which the estimated profile is continued at constant
        speed (no effect on rays that stay within the estimate's grid).

    Returns
    -------
    Soundings
        One row per fan row, in the fan table's order.

    Raises
    ------
    ValueError
        When the estimate does not have one row per ping, a fan row names a
        ping that does not exist, the FLS noise figures are missing, or an
        epoch's profile has fewer than two finite nodes.
    """
    n_ping = len(log.pings)
    if estimate.time_s.size != n_ping:
        raise ValueError(
            f"chart: estimate.time_s has {estimate.time_s.size} rows, the log has {n_ping} pings"
        )
    for name, value in (
        ("time_step_s", time_step_s),
        ("elevation_step_rad", elevation_step_rad),
        ("depth_step_m", depth_step_m),
    ):
        if not (np.isfinite(value) and value > 0.0):
            raise ValueError(f"chart: {name} = {value} must be finite and positive")
    fan = log.fan
    n = len(fan)
    if n and (fan.ping_index.min() < 0 or fan.ping_index.max() >= n_ping):
        bad = int(np.flatnonzero((fan.ping_index < 0) | (fan.ping_index >= n_ping))[0])
        raise ValueError(
            f"chart: fan.ping_index[{bad}] = {fan.ping_index[bad]} is not a ping of the log "
            f"(0..{n_ping - 1})"
        )
    n_epoch = estimate.ssp_speed_mps.shape[0]
    bad = np.flatnonzero((estimate.ssp_epoch_of_ping < 0) | (estimate.ssp_epoch_of_ping >= n_epoch))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"chart: estimate.ssp_epoch_of_ping[{i}] = {estimate.ssp_epoch_of_ping[i]} is not "
            f"an epoch of estimate.ssp_speed_mps (0..{n_epoch - 1})"
        )
    var_tau = _sensor_value(log, "fls", "sigma_time_s") ** 2
    var_theta = _sensor_value(log, "fls", "sigma_elevation_rad") ** 2
    var_phi = _sensor_value(log, "fls", "sigma_bearing_rad") ** 2
    if heading_sigma_rad is None:
        ins_meta = log.sensors.get("ins", {})
        heading_sigma_rad = (
            _sensor_value(log, "ins", "sigma_heading_rad")
            if "sigma_heading_rad" in ins_meta
            else 0.0
        )
    var_phi += float(heading_sigma_rad) ** 2

    east = np.full(n, np.nan)
    north = np.full(n, np.nan)
    depth = np.full(n, np.nan)
    rng_m = np.full(n, np.nan)
    cov_pos = np.full((n, 3, 3), np.nan)
    cov_meas = np.full((n, 3, 3), np.nan)
    cov_ssp = np.full((n, 3, 3), np.nan)
    heading = _heading_at(log, log.pings.time_s) if n else np.zeros(0)
    profiles: dict[int, tuple] = {}
    order = np.argsort(fan.ping_index, kind="stable")
    starts = np.flatnonzero(np.diff(fan.ping_index[order], prepend=-1))
    bounds = np.append(starts, n)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        rows = order[a:b]
        k = int(fan.ping_index[rows[0]])
        epoch = int(estimate.ssp_epoch_of_ping[k])
        if epoch not in profiles:
            profiles[epoch] = _epoch_profiles(estimate, epoch, profile_floor_m)
        ssp, ssp_plus = profiles[epoch]
        e_s, n_s, z_s = (float(v) for v in estimate.position_m[k])
        tau = fan.two_way_time_s[rows]
        theta = fan.elevation_rad[rows]
        m = rows.size
        zero = np.zeros(m)
        # Nominal and the τ, θ central differences in one vectorized call.
        r5, z5 = invert(
            ssp,
            source_depth_m=z_s,
            two_way_time_s=np.concatenate([tau, tau + time_step_s, tau - time_step_s, tau, tau]),
            elevation_rad=np.concatenate(
                [theta, theta, theta, theta + elevation_step_rad, theta - elevation_step_rad]
            ),
        )
        r5, z5 = r5.reshape(5, m), z5.reshape(5, m)
        r, z = r5[0], z5[0]
        dr_dtau = (r5[1] - r5[2]) / (2.0 * time_step_s)
        dz_dtau = (z5[1] - z5[2]) / (2.0 * time_step_s)
        dr_dth = (r5[3] - r5[4]) / (2.0 * elevation_step_rad)
        dz_dth = (z5[3] - z5[4]) / (2.0 * elevation_step_rad)
        z_hi = z_s + depth_step_m
        z_lo = max(z_s - depth_step_m, ssp.top_m)
        r_hi, zz_hi = invert(ssp, source_depth_m=z_hi, two_way_time_s=tau, elevation_rad=theta)
        r_lo, zz_lo = invert(ssp, source_depth_m=z_lo, two_way_time_s=tau, elevation_rad=theta)
        dr_dzs = (r_hi - r_lo) / (z_hi - z_lo)
        dz_dzs = (zz_hi - zz_lo) / (z_hi - z_lo)
        if ssp_plus is not None:
            r_p, z_p = invert(ssp_plus, source_depth_m=z_s, two_way_time_s=tau, elevation_rad=theta)
            d_r, d_z = r_p - r, z_p - z
        else:
            d_r = d_z = np.full(m, np.nan)

        alpha = heading[k] + fan.bearing_rad[rows]
        sa, ca = np.sin(alpha), np.cos(alpha)
        east[rows] = e_s + r * sa
        north[rows] = n_s + r * ca
        depth[rows] = z
        rng_m[rows] = r

        j_pos = np.zeros((m, 3, 3))
        j_pos[:, 0, 0] = 1.0
        j_pos[:, 1, 1] = 1.0
        j_pos[:, :, 2] = np.stack([dr_dzs * sa, dr_dzs * ca, dz_dzs], axis=-1)
        p_k = estimate.position_cov_m2[k]
        cov_pos[rows] = j_pos @ p_k @ np.swapaxes(j_pos, 1, 2)

        j_tau = np.stack([dr_dtau * sa, dr_dtau * ca, dz_dtau], axis=-1)
        j_th = np.stack([dr_dth * sa, dr_dth * ca, dz_dth], axis=-1)
        j_phi = np.stack([r * ca, -r * sa, zero], axis=-1)
        cov_meas[rows] = (
            var_tau * _outer(j_tau) + var_theta * _outer(j_th) + var_phi * _outer(j_phi)
        )
        cov_ssp[rows] = _outer(np.stack([d_r * sa, d_r * ca, d_z], axis=-1))
    lost = int(np.count_nonzero(~np.isfinite(depth)))
    if lost:
        logger.info("chart: %d of %d fan cells could not be re-inverted (ray lost)", lost, n)
    return Soundings(
        fan_index=np.arange(n),
        ping_index=fan.ping_index,
        east_m=east,
        north_m=north,
        depth_m=depth,
        range_m=rng_m,
        cov_m2=cov_pos + cov_meas + cov_ssp,
        cov_position_m2=cov_pos,
        cov_measurement_m2=cov_meas,
        cov_ssp_m2=cov_ssp,
        method=estimate.method,
        origin_latitude_deg=_meta_float(log, "origin_latitude_deg"),
        origin_longitude_deg=_meta_float(log, "origin_longitude_deg"),
    )


def _outer(v: np.ndarray) -> np.ndarray:
    return v[:, :, None] * v[:, None, :]


def _meta_float(log: MissionLog, key: str) -> float:
    try:
        return float(log.meta[key])
    except (KeyError, TypeError, ValueError):
        return float("nan")


# ---------------------------------------------------------------------------
# gridding
# ---------------------------------------------------------------------------

#: Integer codes of the gridded ``s44_order`` flag variable, from worst to best.
_NO_SOUNDINGS = 0
_NOT_MET = 1


def _flag_table(orders: tuple[str, ...]) -> tuple[np.ndarray, list[str], dict[str, int]]:
    """flag_values, flag_meanings and name -> code for orders given strictest first."""
    names = [s44.survey_order(o).name for o in orders]
    codes = {s44.NOT_MET: _NOT_MET}
    meanings = ["no_soundings", "no_order_met"]
    for i, name in enumerate(reversed(names)):
        codes[name] = _NOT_MET + 1 + i
        meanings.append("order_" + name.replace("-", "_") if name != "special" else "special")
    return np.arange(len(meanings), dtype=np.int8), meanings, codes


def grid_chart(
    soundings: Soundings,
    *,
    cell_m: float = 25.0,
    bounds: tuple[float, float, float, float] | None = None,
    errors_correlated: bool = True,
    orders: tuple[str, ...] = s44.DEFAULT_ORDERS,
) -> xr.Dataset:
    """Grid soundings into square cells: weighted mean depth, its uncertainty, S-44 order.

    In each cell: depth = inverse-variance weighted mean of the soundings'
    depths (weights 1/σ_z², σ_z² floored at (1 mm)²); uncertainty (1σ) =
    √(σ_mean² + s²), s² the weighted spread of the depths about the mean
    (seabed relief within the cell and errors the propagation missed) and
    σ_mean the propagated σ of the mean: with ``errors_correlated`` (the
    default) the weighted mean of the soundings' σ, because the dominant
    terms — sonar position and SSP — are shared by the soundings of a
    cell; otherwise 1/√Σw (independent errors; optimistic). The horizontal
    covariance of the cell is the matching combination of the soundings'
    2×2 covariances. A cell holding any sounding without a finite
    covariance gets the plain mean and NaN uncertainties (it meets no
    order). The S-44 order is :func:`graphslam.backend.s44.order_met` of
    (depth, uncertainty, horizontal covariance).

    Parameters
    ----------
    soundings : Soundings
        From :func:`soundings`; rows with a NaN position are skipped.
    cell_m : float, default 25
        Cell size (m).
    bounds : (x_min, x_max, y_min, y_max), optional
        Grid edges (m, local frame). Default: the valid soundings' extent
        snapped outwards to multiples of ``cell_m``. Soundings outside are
        dropped (``dataset.attrs["n_soundings_outside"]``).
    errors_correlated : bool, default True
        How the soundings' uncertainties combine in a cell (see above).
    orders : tuple of str, default ("special", "1a", "2")
        S-44 orders to label, strictest first.

    Returns
    -------
    xarray.Dataset
        Dimensions (y, x), cell centres increasing; variables ``depth``
        (m, positive down, NaN without soundings), ``depth_uncertainty``
        (1σ, m), ``horizontal_uncertainty`` (1σ along the error ellipse's
        major axis, m), ``n_soundings`` and ``s44_order`` (int8 CF flags);
        coordinates ``x``, ``y`` (m) and, when the soundings know the
        frame's origin, ``lat(y)``, ``lon(x)`` by an equirectangular
        mapping; global attributes ``Conventions="CF-1.8"``, ``title``,
        ``history`` and the provenance.

    Raises
    ------
    ValueError
        On a non-positive ``cell_m`` or empty / inverted ``bounds``.
    """
    if not (np.isfinite(cell_m) and cell_m > 0.0):
        raise ValueError(f"grid_chart: cell_m = {cell_m} must be finite and positive")
    ok = soundings.valid
    e, nn, z = soundings.east_m[ok], soundings.north_m[ok], soundings.depth_m[ok]
    var = soundings.cov_m2[ok, 2, 2]
    hcov = soundings.horizontal_cov_m2[ok]
    if bounds is None:
        if e.size == 0:
            raise ValueError("grid_chart: no valid soundings and no bounds to make an empty grid")
        x0 = math.floor(e.min() / cell_m) * cell_m
        x1 = math.ceil(e.max() / cell_m) * cell_m
        y0 = math.floor(nn.min() / cell_m) * cell_m
        y1 = math.ceil(nn.max() / cell_m) * cell_m
        x1 = max(x1, x0 + cell_m)
        y1 = max(y1, y0 + cell_m)
    else:
        x0, x1, y0, y1 = (float(v) for v in bounds)
        if not (np.all(np.isfinite([x0, x1, y0, y1])) and x1 > x0 and y1 > y0):
            raise ValueError(
                f"grid_chart: bounds = {bounds} must be finite (x_min, x_max, y_min, y_max) "
                f"with x_max > x_min and y_max > y_min"
            )
    nx = max(1, int(math.ceil((x1 - x0) / cell_m - 1e-9)))
    ny = max(1, int(math.ceil((y1 - y0) / cell_m - 1e-9)))
    ix = np.floor((e - x0) / cell_m).astype(int)
    iy = np.floor((nn - y0) / cell_m).astype(int)
    # Soundings exactly on the upper edge belong to the last cell.
    ix[(ix == nx) & np.isclose(e, x0 + nx * cell_m)] = nx - 1
    iy[(iy == ny) & np.isclose(nn, y0 + ny * cell_m)] = ny - 1
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    n_outside = int(np.count_nonzero(~inside))
    ix, iy, z, var, hcov = ix[inside], iy[inside], z[inside], var[inside], hcov[inside]
    cell = iy * nx + ix
    n_cells = nx * ny

    def total(values):
        return np.bincount(cell, weights=values, minlength=n_cells)

    count = np.bincount(cell, minlength=n_cells)
    known = np.isfinite(var) & np.all(np.isfinite(hcov), axis=(1, 2))
    cell_unknown = np.bincount(cell, weights=(~known).astype(float), minlength=n_cells) > 0
    w = np.where(known, 1.0 / np.maximum(np.where(known, var, 1.0), _MIN_VARIANCE_M2), 0.0)
    w_used = np.where(cell_unknown[cell], 1.0, w)
    sum_w = total(w_used)
    has = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total(w_used * z) / sum_w
        spread2 = total(w_used * (z - mean[cell]) ** 2) / sum_w
        sigma = np.sqrt(np.where(known, np.maximum(var, 0.0), 0.0))
        if errors_correlated:
            sigma_mean = total(w_used * sigma) / sum_w
            weights_h = w_used / sum_w[cell]
        else:
            sigma_mean = 1.0 / np.sqrt(sum_w)
            weights_h = (w_used / sum_w[cell]) ** 2
    h_known = np.where(known[:, None, None], hcov, 0.0)
    cell_h = np.stack(
        [
            np.stack([total(weights_h * h_known[:, i, j]) for j in range(2)], axis=-1)
            for i in range(2)
        ],
        axis=-2,
    )
    uncertainty = np.sqrt(sigma_mean**2 + spread2)
    mean[~has] = np.nan
    uncertainty[~has | cell_unknown] = np.nan
    cell_h[~has | cell_unknown] = np.nan

    flag_values, flag_meanings, codes = _flag_table(tuple(orders))
    labels = s44.order_met(mean, uncertainty, cell_h, orders=tuple(orders))
    flags = np.full(n_cells, _NO_SOUNDINGS, dtype=np.int8)
    for name, code in codes.items():
        flags[has & (labels == name)] = code
    h_sigma = s44.horizontal_95_m(cell_h) / s44.HORIZONTAL_95_FACTOR

    x = x0 + (np.arange(nx) + 0.5) * cell_m
    y = y0 + (np.arange(ny) + 0.5) * cell_m

    def grid(values):
        return values.reshape(ny, nx)

    dims = ("y", "x")
    method = soundings.method or "unknown"
    ds = xr.Dataset(
        data_vars={
            "depth": (
                dims,
                grid(mean),
                {
                    "standard_name": "sea_floor_depth_below_sea_surface",
                    "long_name": "inverse-variance weighted mean sounding depth",
                    "units": "m",
                    "positive": "down",
                    "ancillary_variables": "depth_uncertainty n_soundings s44_order",
                },
            ),
            "depth_uncertainty": (
                dims,
                grid(uncertainty),
                {
                    "standard_name": "sea_floor_depth_below_sea_surface standard_error",
                    "long_name": "1-sigma uncertainty of the cell depth (propagated and spread)",
                    "units": "m",
                    "combination": "correlated" if errors_correlated else "independent",
                },
            ),
            "horizontal_uncertainty": (
                dims,
                grid(h_sigma),
                {
                    "long_name": "1-sigma horizontal uncertainty along the error ellipse's "
                    "major axis",
                    "units": "m",
                },
            ),
            "n_soundings": (
                dims,
                grid(count.astype(np.int32)),
                {
                    "standard_name": "sea_floor_depth_below_sea_surface number_of_observations",
                    "long_name": "number of soundings in the cell",
                    "units": "1",
                },
            ),
            "s44_order": (
                dims,
                grid(flags),
                {
                    "long_name": "strictest IHO S-44 order met at 95 % confidence",
                    "flag_values": flag_values,
                    "flag_meanings": " ".join(flag_meanings),
                    "comment": "TVU = 1.96 depth_uncertainty, THU = 2.45 horizontal_uncertainty; "
                    "orders checked: " + ", ".join(orders),
                },
            ),
        },
        coords={
            "x": (
                "x",
                x,
                {
                    "standard_name": "projection_x_coordinate",
                    "long_name": "easting of the cell centre in the local level frame",
                    "units": "m",
                    "axis": "X",
                },
            ),
            "y": (
                "y",
                y,
                {
                    "standard_name": "projection_y_coordinate",
                    "long_name": "northing of the cell centre in the local level frame",
                    "units": "m",
                    "axis": "Y",
                },
            ),
        },
        attrs={
            "Conventions": "CF-1.8",
            "title": f"Corrected multi-ping bathymetric chart ({method})",
            "history": f"{datetime.now(UTC).strftime('%Y-%m-%dT%H:%M:%SZ')} "
            f"graphslam.backend.chart.grid_chart: {int(count.sum())} soundings, "
            f"cell {cell_m:g} m",
            "source": f"fan cells re-inverted with the SSP and track of estimator '{method}'",
            "references": "IHO S-44 Standards for Hydrographic Surveys, Edition 6.0.0 (2020)",
            "comment": "local level frame: x east, y north (m); depth positive down",
            "cell_size_m": float(cell_m),
            "n_soundings_outside": n_outside,
        },
    )
    lat0, lon0 = soundings.origin_latitude_deg, soundings.origin_longitude_deg
    if np.isfinite(lat0) and np.isfinite(lon0):
        m_per_deg = EARTH_RADIUS_M * math.pi / 180.0
        ds = ds.assign_coords(
            lat=(
                "y",
                lat0 + y / m_per_deg,
                {"standard_name": "latitude", "units": "degrees_north", "long_name": "latitude"},
            ),
            lon=(
                "x",
                lon0 + x / (m_per_deg * math.cos(math.radians(lat0))),
                {
                    "standard_name": "longitude",
                    "units": "degrees_east",
                    "long_name": "longitude",
                },
            ),
        )
        ds.attrs["comment"] += (
            f"; lat/lon by an equirectangular mapping on a sphere of radius {EARTH_RADIUS_M} m "
            f"about the origin {lat0} N, {lon0} E with the scale of its parallel"
        )
    return ds


def write_chart(ds: xr.Dataset, path) -> Path:
    """Write a gridded chart as NetCDF-4 (engine h5netcdf), in the layout GMT reads.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`grid_chart`: 2-D variables with dimensions (y, x) and
        strictly increasing coordinates ``x``, ``y``.
    path : str or path-like
        Output file (overwritten).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        When a 2-D variable is not (y, x) or a coordinate does not
        increase strictly (GMT would misread it).
    """
    for name in ("x", "y"):
        if name not in ds.coords:
            raise ValueError(f"write_chart: the dataset has no coordinate {name!r}")
        c = np.asarray(ds[name].values, dtype=float)
        if c.size > 1 and not np.all(np.diff(c) > 0):
            raise ValueError(f"write_chart: coordinate {name!r} does not increase strictly")
    for name, var in ds.data_vars.items():
        if var.ndim == 2 and var.dims != ("y", "x"):
            raise ValueError(
                f"write_chart: variable {name!r} has dimensions {var.dims}, expected ('y', 'x')"
            )
    path = Path(path)
    ds.to_netcdf(path, engine="h5netcdf")
    logger.info("chart written to %s", path)
    return path


# ---------------------------------------------------------------------------
# errors against truth
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class SoundingErrors:
    """Each sounding against the true seabed point of its fan cell.

    Attributes
    ----------
    east_m, north_m : ndarray, shape (n,)
        Horizontal error components, estimated minus true (m).
    horizontal_m : ndarray, shape (n,)
        Horizontal error magnitude (m).
    vertical_m : ndarray, shape (n,)
        Depth error, estimated minus true (m, positive: too deep).
    true_depth_m : ndarray, shape (n,)
        The true seabed depth of the cell (m).
    """

    east_m: np.ndarray
    north_m: np.ndarray
    horizontal_m: np.ndarray
    vertical_m: np.ndarray
    true_depth_m: np.ndarray


def sounding_errors(log: MissionLog, soundings: Soundings) -> SoundingErrors:
    """Errors of each sounding against ``log.truth.fan_*`` of its fan row.

    Raises
    ------
    ValueError
        When the log has no truth, or its fan truth does not cover the
        soundings' fan rows.
    """
    truth = log.truth
    if truth is None:
        raise ValueError("chart: the log has no truth to measure chart errors against")
    idx = soundings.fan_index
    n_truth = truth.fan_depth_m.size
    if idx.size and idx.max() >= n_truth:
        raise ValueError(
            f"chart: truth has {n_truth} fan points, soundings refer to fan row {int(idx.max())}"
        )
    de = soundings.east_m - truth.fan_east_m[idx]
    dn = soundings.north_m - truth.fan_north_m[idx]
    return SoundingErrors(
        east_m=de,
        north_m=dn,
        horizontal_m=np.hypot(de, dn),
        vertical_m=soundings.depth_m - truth.fan_depth_m[idx],
        true_depth_m=truth.fan_depth_m[idx].copy(),
    )


def chart_error_summary(
    log: MissionLog, soundings: Soundings, *, orders: tuple[str, ...] = s44.DEFAULT_ORDERS
) -> dict[str, float]:
    """Summary of the sounding errors against truth.

    Returns
    -------
    dict
        ``chart_n_soundings`` (fan rows), ``chart_n_valid`` (re-inverted);
        over the valid soundings: ``chart_horizontal_rms_m``,
        ``chart_horizontal_p95_m`` (95th percentile of the horizontal error
        magnitude), ``chart_vertical_rms_m``, ``chart_vertical_p95_m`` (of
        \\|vertical error\\|), ``chart_vertical_bias_m`` (mean signed
        error, m, positive too deep), ``chart_vertical_nees`` (mean of
        (e_z/σ_z)², 1 when the propagated σ is right; NaN without σ) and,
        per order o, ``chart_fraction_within_tvu_<o>`` and
        ``chart_fraction_within_thu_<o>``: the fraction of valid soundings
        whose \\|vertical\\| (horizontal) error lies within TVU(d) (THU(d))
        at the true depth d.
    """
    err = sounding_errors(log, soundings)
    ok = soundings.valid
    out: dict[str, float] = {
        "chart_n_soundings": float(len(soundings)),
        "chart_n_valid": float(np.count_nonzero(ok)),
    }
    h, v, d = err.horizontal_m[ok], err.vertical_m[ok], err.true_depth_m[ok]
    if h.size == 0:
        nan = float("nan")
        out.update(
            chart_horizontal_rms_m=nan,
            chart_horizontal_p95_m=nan,
            chart_vertical_rms_m=nan,
            chart_vertical_p95_m=nan,
            chart_vertical_bias_m=nan,
            chart_vertical_nees=nan,
        )
        for o in orders:
            out[f"chart_fraction_within_tvu_{o}"] = nan
            out[f"chart_fraction_within_thu_{o}"] = nan
        return out
    out["chart_horizontal_rms_m"] = float(np.sqrt(np.mean(h**2)))
    out["chart_horizontal_p95_m"] = float(np.percentile(h, 95.0))
    out["chart_vertical_rms_m"] = float(np.sqrt(np.mean(v**2)))
    out["chart_vertical_p95_m"] = float(np.percentile(np.abs(v), 95.0))
    out["chart_vertical_bias_m"] = float(np.mean(v))
    var = soundings.cov_m2[ok, 2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        out["chart_vertical_nees"] = float(np.mean(v**2 / var)) if np.all(var > 0) else float("nan")
    for o in orders:
        out[f"chart_fraction_within_tvu_{o}"] = float(np.mean(np.abs(v) <= s44.tvu_m(o, d)))
        out[f"chart_fraction_within_thu_{o}"] = float(np.mean(h <= s44.thu_m(o, d)))
    return out
