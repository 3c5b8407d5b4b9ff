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
from typing import NamedTuple

import numpy as np
import pyproj
import xarray as xr

from graphslam.acoustics.raytrace import invert
from graphslam.acoustics.ssp import PROFILE_FLOOR_M, SoundSpeedProfile
from graphslam.backend import s44
from graphslam.backend.estimate import Estimate
from graphslam.backend.georef import (
    EARTH_RADIUS_M,
    SEA_SURFACE_DEPTH_EPSG,
    VERTICAL_CRS_KEY,
    Georeference,
    LocalFrame,
    resolve_crs,
    vertical_crs,
)
from graphslam.missionlog.pings import level_fan
from graphslam.missionlog.records import MissionLog

logger = logging.getLogger(__name__)

__all__ = [
    "EARTH_RADIUS_M",
    "CHI2_2DOF_95",
    "ContactPoints",
    "SoundingErrors",
    "Soundings",
    "chart_calibration",
    "chart_error_summary",
    "chart_georeference",
    "grid_chart",
    "sounding_errors",
    "soundings",
    "write_chart",
]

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
    vertical_crs : str
        The log's ``meta["vertical_crs"]`` ("" when it names none: depth
        below the instantaneous sea surface, EPSG:5831).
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
    vertical_crs: str = ""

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
    def beam_index(self) -> np.ndarray:
        """Position of each sounding among its ping's fan rows (fan-table order), shape (n,)."""
        order = np.lexsort((self.fan_index, self.ping_index))
        ping = self.ping_index[order]
        starts = np.flatnonzero(np.diff(ping, prepend=ping[:1] - 1)) if ping.size else ping
        rank = np.arange(ping.size) - np.repeat(starts, np.diff(np.append(starts, ping.size)))
        out = np.empty(ping.size, dtype=int)
        out[order] = rank
        return out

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
    fan = level_fan(log)  # level frame, each return from its receive position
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
        # Each return's ray starts from its receive position (level_fan); the
        # ping's mean vertical offset is the source depth, a return's own moves its point.
        offset = fan.origin_offset_m[rows]
        dz_source = float(offset[:, 2].mean())
        e_s, n_s, z_s = (float(v) for v in estimate.position_m[k])
        z_s += dz_source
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
        east[rows] = e_s + offset[:, 0] + r * sa
        north[rows] = n_s + offset[:, 1] + r * ca
        depth[rows] = z + offset[:, 2] - dz_source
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
        vertical_crs=str(log.meta.get(VERTICAL_CRS_KEY, "")),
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

#: Name of the CF grid-mapping variable of a georeferenced chart.
GRID_MAPPING = "crs"


def _flag_table(orders: tuple[str, ...]) -> tuple[np.ndarray, list[str], dict[str, int]]:
    """flag_values, flag_meanings and name -> code for orders given strictest first."""
    names = [s44.survey_order(o).name for o in orders]
    codes = {s44.NOT_MET: _NOT_MET}
    meanings = ["no_soundings", "no_order_met"]
    for i, name in enumerate(reversed(names)):
        codes[name] = _NOT_MET + 1 + i
        meanings.append("order_" + name.replace("-", "_") if name != "special" else "special")
    return np.arange(len(meanings), dtype=np.int8), meanings, codes


@dataclass(frozen=True, kw_only=True, eq=False)
class ContactPoints:
    """Estimated bottom contacts to put on the chart as point features.

    Attributes
    ----------
    contact_id : ndarray of int, shape (J,)
    position_m : ndarray, shape (J, 3)
        (east, north, depth) in the local frame (m).
    cov_m2 : ndarray, shape (J, 3, 3)
        Its covariance (m²); NaN where unknown.
    """

    contact_id: np.ndarray
    position_m: np.ndarray
    cov_m2: np.ndarray

    def __post_init__(self) -> None:
        ids = np.array(self.contact_id, dtype=np.int64).reshape(-1)
        j = ids.size
        for name, value, shape in (
            ("position_m", self.position_m, (j, 3)),
            ("cov_m2", self.cov_m2, (j, 3, 3)),
        ):
            arr = np.array(value, dtype=float)
            if arr.shape != shape:
                raise ValueError(f"ContactPoints.{name} has shape {arr.shape}, expected {shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        ids.setflags(write=False)
        object.__setattr__(self, "contact_id", ids)

    @classmethod
    def from_estimate(cls, estimate: Estimate) -> ContactPoints:
        """The contacts of an estimate (``contact_id``, ``contact_m``, ``contact_cov_m2``)."""
        return cls(
            contact_id=estimate.contact_id,
            position_m=estimate.contact_m,
            cov_m2=estimate.contact_cov_m2,
        )


def chart_georeference(soundings: Soundings, crs="utm") -> Georeference | None:
    """The georeference of a chart of these soundings, or None for the local frame.

    Parameters
    ----------
    soundings : Soundings
        Their ``origin_latitude_deg`` / ``origin_longitude_deg`` tie the
        local frame to WGS 84 (:class:`graphslam.backend.georef.LocalFrame`),
        ``vertical_crs`` names the vertical reference ("" for the sea
        surface, EPSG:5831).
    crs : "utm", CRS spec or None
        See :func:`graphslam.backend.georef.resolve_crs`; None keeps the
        local frame. With "utm" and no known origin the chart stays in the
        local frame (logged as a warning); any other CRS then raises.
    """
    if crs is None:
        return None
    lat0, lon0 = soundings.origin_latitude_deg, soundings.origin_longitude_deg
    if not (np.isfinite(lat0) and np.isfinite(lon0)):
        if isinstance(crs, str) and crs.strip().lower() == "utm":
            logger.warning(
                "chart: the log gives no origin (meta origin_latitude_deg / "
                "origin_longitude_deg): the chart stays in the local frame, not georeferenced"
            )
            return None
        raise ValueError(
            f"chart: crs = {crs!r} asked for, but the log gives no origin (meta "
            f"origin_latitude_deg = {lat0}, origin_longitude_deg = {lon0})"
        )
    source = f"soundings of '{soundings.method or 'unknown'}'"
    frame = LocalFrame(origin_latitude_deg=lat0, origin_longitude_deg=lon0, source=source)
    meta = {VERTICAL_CRS_KEY: soundings.vertical_crs} if soundings.vertical_crs else None
    return Georeference(
        frame=frame, crs=resolve_crs(crs, frame), vertical=vertical_crs(meta, source=source)
    )


class _Grid(NamedTuple):
    """Valid soundings binned into square cells, and the cells' statistics."""

    x0: float  # lower-left corner of the grid (m, chart frame)
    y0: float
    nx: int
    ny: int
    x_m: np.ndarray  # (n,) every sounding in the chart frame (NaN where invalid)
    y_m: np.ndarray
    cov_m2: np.ndarray  # (n, 3, 3) every sounding's covariance in the chart frame
    rows: np.ndarray  # (m,) sounding of each binned entry (valid and inside)
    cell: np.ndarray  # (m,) flat cell (iy * nx + ix) of each binned entry
    weight: np.ndarray  # (m,) its weight in the cell mean (sums to 1 over a cell)
    count: np.ndarray  # (ny * nx,) soundings per cell
    mean: np.ndarray  # (ny * nx,) weighted mean depth, NaN without soundings
    uncertainty: np.ndarray  # (ny * nx,) 1-sigma of the cell depth
    cell_h: np.ndarray  # (ny * nx, 2, 2) horizontal covariance of the cell
    n_outside: int


def _grid(
    soundings: Soundings,
    geo: Georeference | None,
    *,
    cell_m: float,
    bounds,
    errors_correlated: bool,
) -> _Grid:
    if not (np.isfinite(cell_m) and cell_m > 0.0):
        raise ValueError(f"grid_chart: cell_m = {cell_m} must be finite and positive")
    if geo is None:
        x_all, y_all, cov_all = soundings.east_m, soundings.north_m, soundings.cov_m2
    else:
        x_all, y_all = geo.projected(soundings.east_m, soundings.north_m)
        cov_all = geo.covariance(soundings.east_m, soundings.north_m, soundings.cov_m2)
    valid = np.flatnonzero(soundings.valid)
    e, nn, z = x_all[valid], y_all[valid], soundings.depth_m[valid]
    var = cov_all[valid, 2, 2]
    hcov = cov_all[valid, :2, :2]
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
    rows = valid[inside]
    ix, iy, z, var, hcov = ix[inside], iy[inside], z[inside], var[inside], hcov[inside]
    cell = iy * nx + ix
    n_cells = nx * ny

    def total(values):
        # float even when no sounding falls inside (bincount of nothing is int).
        return np.bincount(cell, weights=values, minlength=n_cells).astype(float)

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
        weight = w_used / sum_w[cell]
        if errors_correlated:
            sigma_mean = total(w_used * sigma) / sum_w
            weights_h = weight
        else:
            sigma_mean = 1.0 / np.sqrt(sum_w)
            weights_h = weight**2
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
    return _Grid(
        x0=float(x0),
        y0=float(y0),
        nx=nx,
        ny=ny,
        x_m=x_all,
        y_m=y_all,
        cov_m2=cov_all,
        rows=rows,
        cell=cell,
        weight=weight,
        count=count,
        mean=mean,
        uncertainty=uncertainty,
        cell_h=cell_h,
        n_outside=n_outside,
    )


def _ellipse_95(cov_2x2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """95 % error ellipse of 2×2 covariances: semi-major, semi-minor (m), azimuth (°).

    Semi-axes 2.45 √λ (√χ²₂(0.95) = 2.4477, as S-44 rounds it); the azimuth
    of the major axis clockwise from the frame's y axis (north), in [0, 180).
    """
    a = cov_2x2[..., 0, 0]
    b = 0.5 * (cov_2x2[..., 0, 1] + cov_2x2[..., 1, 0])
    c = cov_2x2[..., 1, 1]
    root = np.sqrt((0.5 * (a - c)) ** 2 + b * b)
    lam_max = 0.5 * (a + c) + root
    lam_min = np.maximum(0.5 * (a + c) - root, 0.0)
    # Eigenvector of λmax as (east, north): (b, λmax − a) or, when that vanishes
    # (an axis-aligned ellipse), (λmax − c, b); the longer of the two is exact.
    ve1, vn1, ve2, vn2 = b, lam_max - a, lam_max - c, b
    first = np.hypot(ve1, vn1) >= np.hypot(ve2, vn2)
    azimuth = np.degrees(np.arctan2(np.where(first, ve1, ve2), np.where(first, vn1, vn2)))
    k = s44.HORIZONTAL_95_FACTOR
    return k * np.sqrt(np.maximum(lam_max, 0.0)), k * np.sqrt(lam_min), np.mod(azimuth, 180.0)


def _depth_names(vertical: pyproj.CRS | None) -> dict[str, str]:
    """CF attributes of a depth variable referred to a vertical CRS."""
    if vertical is None or vertical.to_epsg() == SEA_SURFACE_DEPTH_EPSG:
        return {"standard_name": "sea_floor_depth_below_sea_surface"}
    datum = vertical.datum.name if vertical.datum is not None else vertical.name
    if "mean sea level" in datum.lower():
        return {"standard_name": "sea_floor_depth_below_mean_sea_level"}
    return {"comment": f"depth below {datum} ({vertical.name})"}


def grid_chart(
    soundings: Soundings,
    *,
    cell_m: float = 25.0,
    bounds: tuple[float, float, float, float] | None = None,
    errors_correlated: bool = True,
    orders: tuple[str, ...] = s44.DEFAULT_ORDERS,
    crs="utm",
    contacts: ContactPoints | None = None,
    with_soundings: bool = True,
) -> xr.Dataset:
    """Grid soundings into square cells of a projected CRS: depth, its uncertainty, S-44 order.

    The soundings' local positions are carried into ``crs`` (the UTM zone
    of the log's origin by default) through the local frame's mapping
    (:mod:`graphslam.backend.georef`), their horizontal covariances by the
    mapping's Jacobian; the grid's cells are squares of ``cell_m`` in that
    CRS, their edges on multiples of ``cell_m``.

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
    (depth, uncertainty, horizontal covariance); the 95 % figures are TVU =
    1.96 σ and THU = 2.45 √λ_max (:func:`graphslam.backend.s44.horizontal_95_m`).

    Parameters
    ----------
    soundings : Soundings
        From :func:`soundings`; rows with a NaN position are skipped.
    cell_m : float, default 25
        Cell size (m).
    bounds : (x_min, x_max, y_min, y_max), optional
        Grid edges (m, in ``crs``; in the local frame when ``crs`` is None).
        Default: the valid soundings' extent snapped outwards to multiples
        of ``cell_m``. Soundings outside are dropped
        (``dataset.attrs["n_soundings_outside"]``).
    errors_correlated : bool, default True
        How the soundings' uncertainties combine in a cell (see above).
    orders : tuple of str, default ("special", "1a", "2")
        S-44 orders to label, strictest first.
    crs : "utm", CRS spec or None, default "utm"
        :func:`chart_georeference`. None grids in the local frame (x east,
        y north of the origin), with 1-D ``lat(y)``, ``lon(x)`` when the
        origin is known (exact there: the frame's mapping is separable).
    contacts : ContactPoints, optional
        Estimated contacts, written as point features (dimension
        ``contact``) with their 95 % error ellipses.
    with_soundings : bool, default True
        Also carry the valid soundings (dimension ``sounding``): position,
        depth, per-sounding TVU / THU, ping and beam, what
        :mod:`graphslam.backend.export` writes as CSV.

    Returns
    -------
    xarray.Dataset
        Dimensions (y, x), cell centres increasing. Cell variables
        ``depth`` (m, positive down, NaN without soundings),
        ``depth_uncertainty`` (1σ, m), ``horizontal_uncertainty`` (1σ along
        the error ellipse's major axis, m), ``tvu_95`` and ``thu_95`` (m,
        95 %), ``n_soundings`` and ``s44_order`` (int8 CF flags), each with
        ``grid_mapping = "crs"`` when georeferenced. Coordinates ``x``, ``y``
        (m, CRS easting / northing) and ``lat(y, x)``, ``lon(y, x)`` of the
        cell centres (WGS 84); the scalar ``crs`` holds the CF grid mapping
        (``crs_wkt``, the vertical CRS in ``vertical_crs_wkt``). With
        soundings: ``sounding_*`` over ``sounding``; with contacts:
        ``contact_*`` over ``contact``. Global attributes
        ``Conventions="CF-1.8"``, ``title``, ``history``, the provenance and
        the frame (``origin_latitude_deg``, ``origin_longitude_deg``,
        ``local_frame_proj``).

    Raises
    ------
    ValueError
        On a non-positive ``cell_m``, empty / inverted ``bounds``, a CRS
        that is not projected in metres, or a CRS asked for without origin.
    """
    geo = chart_georeference(soundings, crs)
    g = _grid(soundings, geo, cell_m=cell_m, bounds=bounds, errors_correlated=errors_correlated)
    nx, ny = g.nx, g.ny
    has = g.count > 0
    flag_values, flag_meanings, codes = _flag_table(tuple(orders))
    labels = s44.order_met(g.mean, g.uncertainty, g.cell_h, orders=tuple(orders))
    flags = np.full(nx * ny, _NO_SOUNDINGS, dtype=np.int8)
    for name, code in codes.items():
        flags[has & (labels == name)] = code
    thu95 = s44.horizontal_95_m(g.cell_h)
    h_sigma = thu95 / s44.HORIZONTAL_95_FACTOR

    x = g.x0 + (np.arange(nx) + 0.5) * cell_m
    y = g.y0 + (np.arange(ny) + 0.5) * cell_m

    def grid(values):
        return values.reshape(ny, nx)

    dims = ("y", "x")
    method = soundings.method or "unknown"
    depth_attrs = {
        **_depth_names(None if geo is None else geo.vertical),
        "long_name": "inverse-variance weighted mean sounding depth",
        "units": "m",
        "positive": "down",
        "ancillary_variables": "depth_uncertainty tvu_95 thu_95 n_soundings s44_order",
    }
    cells = {
        "depth": (dims, grid(g.mean), depth_attrs),
        "depth_uncertainty": (
            dims,
            grid(g.uncertainty),
            {
                "long_name": "1-sigma uncertainty of the cell depth (propagated and spread)",
                "units": "m",
                "combination": "correlated" if errors_correlated else "independent",
            },
        ),
        "horizontal_uncertainty": (
            dims,
            grid(h_sigma),
            {
                "long_name": "1-sigma horizontal uncertainty along the error ellipse's major axis",
                "units": "m",
            },
        ),
        "tvu_95": (
            dims,
            grid(s44.vertical_95_m(g.uncertainty)),
            {
                "long_name": "total vertical uncertainty at 95 % confidence (1.96 sigma)",
                "units": "m",
            },
        ),
        "thu_95": (
            dims,
            grid(thu95),
            {
                "long_name": "total horizontal uncertainty at 95 % confidence "
                "(2.45 sigma of the error ellipse's major axis)",
                "units": "m",
            },
        ),
        "n_soundings": (
            dims,
            grid(g.count.astype(np.int32)),
            {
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
    }
    if geo is None:
        x_name = "easting of the cell centre in the local level frame"
        y_name = "northing of the cell centre in the local level frame"
        comment = "local level frame: x east, y north (m); depth positive down"
    else:
        for _, _, attrs in cells.values():
            attrs["grid_mapping"] = GRID_MAPPING
        x_name = f"easting of the cell centre ({geo.crs.name})"
        y_name = f"northing of the cell centre ({geo.crs.name})"
        comment = (
            f"x, y: {geo.crs.name}; depth positive down below {geo.vertical.name}; local frame "
            f"mapped to WGS 84 by {geo.frame.proj_string}"
        )
    ds = xr.Dataset(
        data_vars=cells,
        coords={
            "x": (
                "x",
                x,
                {
                    "standard_name": "projection_x_coordinate",
                    "long_name": x_name,
                    "units": "m",
                    "axis": "X",
                },
            ),
            "y": (
                "y",
                y,
                {
                    "standard_name": "projection_y_coordinate",
                    "long_name": y_name,
                    "units": "m",
                    "axis": "Y",
                },
            ),
        },
        attrs={
            "Conventions": "CF-1.8",
            "title": f"Corrected multi-ping bathymetric chart ({method})",
            "history": f"{datetime.now(UTC).strftime('%Y-%m-%dT%H:%M:%SZ')} "
            f"graphslam.backend.chart.grid_chart: {int(g.count.sum())} soundings, "
            f"cell {cell_m:g} m",
            "source": f"fan cells re-inverted with the SSP and track of estimator '{method}'",
            "references": "IHO S-44 Standards for Hydrographic Surveys, Edition 6.0.0 (2020)",
            "comment": comment,
            "method": method,
            "cell_size_m": float(cell_m),
            "n_soundings_outside": g.n_outside,
        },
    )
    lat0, lon0 = soundings.origin_latitude_deg, soundings.origin_longitude_deg
    if geo is not None:
        xx, yy = np.meshgrid(x, y)
        lat, lon = geo.geographic_of_projected(xx, yy)
        ds = ds.assign_coords(
            lat=(dims, lat, _LAT_ATTRS),
            lon=(dims, lon, _LON_ATTRS),
        )
        ds[GRID_MAPPING] = ((), np.int32(0), _grid_mapping_attrs(geo))
        ds.attrs.update(
            origin_latitude_deg=geo.frame.origin_latitude_deg,
            origin_longitude_deg=geo.frame.origin_longitude_deg,
            local_frame_proj=geo.frame.proj_string,
            crs_name=geo.crs.name,
            vertical_crs_name=geo.vertical.name,
            geospatial_lat_min=float(np.min(lat)),
            geospatial_lat_max=float(np.max(lat)),
            geospatial_lon_min=float(np.min(lon)),
            geospatial_lon_max=float(np.max(lon)),
        )
    elif np.isfinite(lat0) and np.isfinite(lon0):
        frame = LocalFrame(origin_latitude_deg=lat0, origin_longitude_deg=lon0)
        lat, _ = frame.geographic(np.zeros_like(y), y)
        _, lon = frame.geographic(x, np.zeros_like(x))
        ds = ds.assign_coords(lat=("y", lat, _LAT_ATTRS), lon=("x", lon, _LON_ATTRS))
        ds.attrs.update(
            origin_latitude_deg=lat0,
            origin_longitude_deg=lon0,
            local_frame_proj=frame.proj_string,
        )
        ds.attrs["comment"] += f"; lat/lon by the local frame's mapping {frame.proj_string}"
    if with_soundings:
        ds = ds.merge(_sounding_table(soundings, g, geo))
    if contacts is not None:
        ds = ds.merge(_contact_table(contacts, geo, soundings))
    return ds


_LAT_ATTRS = {"standard_name": "latitude", "units": "degrees_north", "long_name": "latitude"}
_LON_ATTRS = {"standard_name": "longitude", "units": "degrees_east", "long_name": "longitude"}


def _grid_mapping_attrs(geo: Georeference) -> dict:
    attrs = dict(geo.crs.to_cf())
    wkt = geo.crs.to_wkt()
    attrs["crs_wkt"] = wkt
    attrs["spatial_ref"] = wkt  # what GDAL's netCDF driver reads
    attrs["vertical_crs_wkt"] = geo.vertical.to_wkt()
    attrs["vertical_crs_name"] = geo.vertical.name
    if geo.crs.to_epsg() is not None:
        attrs["epsg_code"] = f"EPSG:{geo.crs.to_epsg()}"
    if geo.vertical.to_epsg() is not None:
        attrs["vertical_epsg_code"] = f"EPSG:{geo.vertical.to_epsg()}"
    return attrs


def _sounding_table(soundings: Soundings, g: _Grid, geo: Georeference | None) -> xr.Dataset:
    """The valid soundings as a point table (dimension ``sounding``)."""
    ok = np.flatnonzero(soundings.valid)
    dim = "sounding"
    cov = g.cov_m2[ok]
    frame = "local frame" if geo is None else geo.crs.name
    data = {
        "sounding_x": (dim, g.x_m[ok], {"long_name": f"sounding easting ({frame})", "units": "m"}),
        "sounding_y": (dim, g.y_m[ok], {"long_name": f"sounding northing ({frame})", "units": "m"}),
        "sounding_depth": (
            dim,
            soundings.depth_m[ok],
            {"long_name": "sounding depth", "units": "m", "positive": "down"},
        ),
        "sounding_tvu_95": (
            dim,
            s44.vertical_95_m(np.sqrt(cov[:, 2, 2])),
            {"long_name": "sounding total vertical uncertainty, 95 % (1.96 sigma)", "units": "m"},
        ),
        "sounding_thu_95": (
            dim,
            s44.horizontal_95_m(cov[:, :2, :2]),
            {
                "long_name": "sounding total horizontal uncertainty, 95 % "
                "(2.45 sigma of the major axis)",
                "units": "m",
            },
        ),
        "sounding_ping": (dim, soundings.ping_index[ok], {"long_name": "ping index", "units": "1"}),
        "sounding_beam": (
            dim,
            soundings.beam_index[ok],
            {"long_name": "fan cell index within its ping (fan-table order)", "units": "1"},
        ),
        "sounding_fan_index": (
            dim,
            soundings.fan_index[ok],
            {"long_name": "row of the mission log's fan table", "units": "1"},
        ),
    }
    coords = {}
    latlon = _geographic(geo, soundings, g.x_m[ok], g.y_m[ok])
    if latlon is not None:
        coords = {
            "sounding_lat": (dim, latlon[0], _LAT_ATTRS),
            "sounding_lon": (dim, latlon[1], _LON_ATTRS),
        }
    return xr.Dataset(data, coords=coords)


def _geographic(geo: Georeference | None, soundings: Soundings, x, y):
    """(lat, lon) of chart-frame positions, or None when the frame's origin is unknown."""
    if geo is not None:
        return geo.geographic_of_projected(x, y)
    lat0, lon0 = soundings.origin_latitude_deg, soundings.origin_longitude_deg
    if not (np.isfinite(lat0) and np.isfinite(lon0)):
        return None
    return LocalFrame(origin_latitude_deg=lat0, origin_longitude_deg=lon0).geographic(x, y)


def _contact_table(
    contacts: ContactPoints, geo: Georeference | None, soundings: Soundings
) -> xr.Dataset:
    """Contacts as points with 95 % error ellipses (dimension ``contact``)."""
    dim = "contact"
    e, n = contacts.position_m[:, 0], contacts.position_m[:, 1]
    if geo is None:
        x, y, cov = e, n, contacts.cov_m2
        frame = "local frame"
    else:
        x, y = geo.projected(e, n)
        cov = geo.covariance(e, n, contacts.cov_m2)
        frame = geo.crs.name
    major, minor, azimuth = _ellipse_95(cov[:, :2, :2])
    data = {
        "contact_id": (dim, contacts.contact_id, {"long_name": "contact identifier", "units": "1"}),
        "contact_x": (dim, x, {"long_name": f"contact easting ({frame})", "units": "m"}),
        "contact_y": (dim, y, {"long_name": f"contact northing ({frame})", "units": "m"}),
        "contact_depth": (
            dim,
            contacts.position_m[:, 2],
            {"long_name": "contact depth", "units": "m", "positive": "down"},
        ),
        "contact_tvu_95": (
            dim,
            s44.vertical_95_m(np.sqrt(cov[:, 2, 2])),
            {"long_name": "contact depth uncertainty, 95 % (1.96 sigma)", "units": "m"},
        ),
        "contact_cov_xx": (dim, cov[:, 0, 0], {"long_name": "contact x variance", "units": "m2"}),
        "contact_cov_xy": (
            dim,
            cov[:, 0, 1],
            {"long_name": "contact x-y covariance", "units": "m2"},
        ),
        "contact_cov_yy": (dim, cov[:, 1, 1], {"long_name": "contact y variance", "units": "m2"}),
        "contact_ellipse_major_95": (
            dim,
            major,
            {"long_name": "semi-major axis of the 95 % horizontal error ellipse", "units": "m"},
        ),
        "contact_ellipse_minor_95": (
            dim,
            minor,
            {"long_name": "semi-minor axis of the 95 % horizontal error ellipse", "units": "m"},
        ),
        "contact_ellipse_azimuth": (
            dim,
            azimuth,
            {
                "long_name": f"azimuth of the ellipse's major axis, clockwise from the y "
                f"axis of {frame} (grid north)",
                "units": "degree",
            },
        ),
    }
    coords = {}
    latlon = _geographic(geo, soundings, x, y)
    if latlon is not None:
        coords = {
            "contact_lat": (dim, latlon[0], _LAT_ATTRS),
            "contact_lon": (dim, latlon[1], _LON_ATTRS),
        }
    return xr.Dataset(data, coords=coords)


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


#: 95 % quantile of χ² with 2 degrees of freedom, -2 ln 0.05: the exact 95 % error ellipse.
CHI2_2DOF_95 = -2.0 * math.log(0.05)


def chart_calibration(
    log: MissionLog,
    soundings: Soundings,
    *,
    cell_m: float = 25.0,
    crs="utm",
    errors_correlated: bool = True,
) -> dict[str, float]:
    """How often the truth lies inside the chart's claimed 95 % uncertainties.

    Soundings and the true seabed point of each fan cell are carried into
    the chart's CRS (:func:`chart_georeference`), and the chart gridded as
    :func:`grid_chart` does. A sounding is covered vertically when
    |e_z| <= TVU = 1.96 σ_z, horizontally when |e_h| <= THU =
    2.45 √λ_max (the radius the chart claims, conservative for an elongated
    ellipse) and by its ellipse when e_hᵀ Σ⁻¹ e_h <= χ²₂(0.95) = 5.99 (the
    exact 95 % region). A cell's error is the weighted mean of its
    soundings' errors with the weights of its depth (the cell against the
    truth of the same footprint); covered when within the cell's TVU / THU.
    A calibrated chart covers 95 %; more is conservative, less optimistic.

    Returns
    -------
    dict
        ``chart_sounding_tvu_coverage``, ``chart_sounding_thu_coverage``,
        ``chart_sounding_ellipse_coverage`` over the valid soundings with a
        finite covariance (``chart_sounding_n_scored``);
        ``chart_cell_tvu_coverage``, ``chart_cell_thu_coverage`` over the
        cells with a finite uncertainty (``chart_cell_n_scored``). NaN when
        nothing is scored.

    Raises
    ------
    ValueError
        As :func:`sounding_errors`, and for a bad ``cell_m`` or ``crs``.
    """
    truth = log.truth
    if truth is None:
        raise ValueError("chart: the log has no truth to measure chart calibration against")
    sounding_errors(log, soundings)  # checks the truth covers the soundings
    geo = chart_georeference(soundings, crs)
    g = _grid(soundings, geo, cell_m=cell_m, bounds=None, errors_correlated=errors_correlated)
    idx = soundings.fan_index
    t_e, t_n = truth.fan_east_m[idx], truth.fan_north_m[idx]
    t_x, t_y = (t_e, t_n) if geo is None else geo.projected(t_e, t_n)
    err = np.stack([g.x_m - t_x, g.y_m - t_y, soundings.depth_m - truth.fan_depth_m[idx]], -1)
    cov = g.cov_m2
    ok = soundings.valid & np.all(np.isfinite(cov.reshape(len(soundings), -1)), axis=1)
    nan = float("nan")
    out = {"chart_sounding_n_scored": float(np.count_nonzero(ok))}
    if np.any(ok):
        e, c = err[ok], cov[ok]
        out["chart_sounding_tvu_coverage"] = float(
            np.mean(np.abs(e[:, 2]) <= s44.vertical_95_m(np.sqrt(c[:, 2, 2])))
        )
        out["chart_sounding_thu_coverage"] = float(
            np.mean(np.hypot(e[:, 0], e[:, 1]) <= s44.horizontal_95_m(c[:, :2, :2]))
        )
        h = c[:, :2, :2] + _MIN_VARIANCE_M2 * np.eye(2)
        d2 = np.einsum("ni,ni->n", e[:, :2], np.linalg.solve(h, e[:, :2, None])[..., 0])
        out["chart_sounding_ellipse_coverage"] = float(np.mean(d2 <= CHI2_2DOF_95))
    else:
        out.update(
            chart_sounding_tvu_coverage=nan,
            chart_sounding_thu_coverage=nan,
            chart_sounding_ellipse_coverage=nan,
        )
    n_cells = g.nx * g.ny
    cell_err = np.stack(
        [
            np.bincount(g.cell, weights=g.weight * err[g.rows, k], minlength=n_cells)
            for k in range(3)
        ],
        axis=-1,
    )
    scored = (g.count > 0) & np.isfinite(g.uncertainty) & np.all(np.isfinite(g.cell_h), (1, 2))
    out["chart_cell_n_scored"] = float(np.count_nonzero(scored))
    if np.any(scored):
        ce = cell_err[scored]
        out["chart_cell_tvu_coverage"] = float(
            np.mean(np.abs(ce[:, 2]) <= s44.vertical_95_m(g.uncertainty[scored]))
        )
        out["chart_cell_thu_coverage"] = float(
            np.mean(np.hypot(ce[:, 0], ce[:, 1]) <= s44.horizontal_95_m(g.cell_h[scored]))
        )
    else:
        out.update(chart_cell_tvu_coverage=nan, chart_cell_thu_coverage=nan)
    return out


def chart_error_summary(
    log: MissionLog,
    soundings: Soundings,
    *,
    orders: tuple[str, ...] = s44.DEFAULT_ORDERS,
    cell_m: float = 25.0,
    crs="utm",
) -> dict[str, float]:
    """Summary of the sounding errors against truth, and the chart's calibration.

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
        at the true depth d; and :func:`chart_calibration`'s coverages of
        the claimed 95 % uncertainties (chart of ``cell_m`` in ``crs``).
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
        out.update(
            chart_sounding_n_scored=0.0,
            chart_sounding_tvu_coverage=nan,
            chart_sounding_thu_coverage=nan,
            chart_sounding_ellipse_coverage=nan,
            chart_cell_n_scored=0.0,
            chart_cell_tvu_coverage=nan,
            chart_cell_thu_coverage=nan,
        )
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
    out.update(chart_calibration(log, soundings, cell_m=cell_m, crs=crs))
    return out
