"""Dead reckoning from the INS table: the track an unaided vehicle believes.

Integrates the logged level-frame velocity (which still contains the INS
bias) from the first NAV fix, with the depth sensor for depth. It is the
baseline every estimator must beat and the initial guess of the smoothers;
it corrects nothing.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from graphslam.backend.estimate import Estimate
from graphslam.missionlog import MissionLog
from graphslam.missionlog.pings import VelocityIntegral


@dataclass(frozen=True, kw_only=True, eq=False)
class Track:
    """A track sampled at the INS times (m, local frame)."""

    time_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray

    def at(self, time_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear interpolation of (east, north, depth) at the given times."""
        t = np.asarray(time_s, dtype=float)
        return (
            np.interp(t, self.time_s, self.east_m),
            np.interp(t, self.time_s, self.north_m),
            np.interp(t, self.time_s, self.depth_m),
        )


def dead_reckoning(log: MissionLog, *, reset_at_fixes: bool = False) -> Track:
    """Integrate the INS velocity (trapezoid rule) from the first NAV fix.

    Parameters
    ----------
    log : MissionLog
        Needs at least two INS samples and one NAV fix (the start position).
    reset_at_fixes : bool, default False
        Jump to each later fix as it arrives (what a navigator does at the
        surface); by default only the first fix is used.

    Raises
    ------
    ValueError
        Without INS samples or without a NAV fix.
    """
    ins = log.ins
    if len(ins) < 2:
        raise ValueError(f"dead reckoning: the log has {len(ins)} INS samples, needs 2")
    if len(log.navfix) == 0:
        raise ValueError("dead reckoning: the log has no NAV fix to start from")
    t = ins.time_s

    def integrate(v):
        return VelocityIntegral.of(t, v).cumulative

    de, dn = integrate(ins.velocity_east_mps), integrate(ins.velocity_north_mps)
    fix_t, fix_e, fix_n = log.navfix.time_s, log.navfix.east_m, log.navfix.north_m
    east = fix_e[0] + de - np.interp(fix_t[0], t, de)
    north = fix_n[0] + dn - np.interp(fix_t[0], t, dn)
    if reset_at_fixes:
        for tk, ek, nk in zip(fix_t[1:], fix_e[1:], fix_n[1:], strict=True):
            after = t >= tk
            east[after] += ek - np.interp(tk, t, east)
            north[after] += nk - np.interp(tk, t, north)
    if len(log.depth):
        depth = np.interp(t, log.depth.time_s, log.depth.depth_m)
    else:
        depth = integrate(ins.velocity_down_mps)
    return Track(time_s=t.copy(), east_m=east, north_m=north, depth_m=depth)


def _meta_number(log: MissionLog, sensor: str, key: str) -> float:
    try:
        value = float(log.sensors[sensor][key])
    except (KeyError, TypeError, ValueError):
        return math.nan
    return value if np.isfinite(value) else math.nan


def dead_reckoning_estimate(log: MissionLog, *, cast_index: int = 0) -> Estimate:
    """Unaided dead reckoning dressed as an :class:`Estimate`: the baseline to beat.

    Positions: :func:`graphslam.backend.dead_reckoning.dead_reckoning`
    (from the first NAV fix, no resets) at the ping times. Covariance, per
    horizontal axis, the INS error model of the simulator: the fix
    variance σ_fix² plus the integrated bias random walk σ_rw² t³/3 plus
    white velocity noise σ_v² Δt t (t: time since the fix, Δt: the INS
    step); depth: the depth sensor's σ². Figures from
    ``log.sensors["navfix"/"ins"/"depth"]`` (``sigma_m`` of the fix table,
    ``bias_random_walk_mps_per_sqrt_s``, ``sigma_velocity_mps``,
    ``sigma_m``); where one is missing (real logs may not say), the
    affected variances are NaN and so is the NEES. The model ignores the
    resets of β at later fixes and any initial bias, so it overstates the
    uncertainty after a later fix. Bias: zero, covariance σ_rw² t.
    No contacts. SSP: historical cast ``cast_index`` of the log, one epoch,
    σ NaN (unknown); no EOFs.

    Raises
    ------
    ValueError
        Without casts, or with ``cast_index`` out of range (and as
        :func:`dead_reckoning` does, without INS or NAV fix).
    """
    t_start = time.perf_counter()
    casts = log.cast_profiles()
    if not casts:
        raise ValueError("dead_reckoning_estimate: the log has no historical casts for the SSP")
    if not -len(casts) <= cast_index < len(casts):
        raise ValueError(
            f"dead_reckoning_estimate: cast_index = {cast_index}, the log has {len(casts)} casts"
        )
    track = dead_reckoning(log)
    t = log.pings.time_s
    east, north, depth = track.at(t)
    k = t.size
    since_fix = np.maximum(t - float(log.navfix.time_s[0]), 0.0)
    sigma_fix = float(log.navfix.sigma_m[0])
    sigma_rw = _meta_number(log, "ins", "bias_random_walk_mps_per_sqrt_s")
    sigma_v = _meta_number(log, "ins", "sigma_velocity_mps")
    sigma_z = _meta_number(log, "depth", "sigma_m")
    dt_ins = float(np.median(np.diff(log.ins.time_s)))
    var_h = sigma_fix**2 + sigma_rw**2 * since_fix**3 / 3.0 + sigma_v**2 * dt_ins * since_fix
    cov = np.zeros((k, 3, 3))
    cov[:, 0, 0] = var_h
    cov[:, 1, 1] = var_h
    cov[:, 2, 2] = sigma_z**2
    bias_cov = np.zeros((k, 2, 2))
    bias_cov[:, 0, 0] = bias_cov[:, 1, 1] = sigma_rw**2 * since_fix
    ssp = casts[cast_index]
    m = ssp.n_nodes
    return Estimate(
        method="dead-reckoning",
        time_s=t,
        position_m=np.stack([east, north, depth], axis=-1),
        position_cov_m2=cov,
        bias_mps=np.zeros((k, 2)),
        bias_cov=bias_cov,
        contact_id=np.zeros(0, dtype=int),
        contact_m=np.zeros((0, 3)),
        contact_cov_m2=np.zeros((0, 3, 3)),
        ssp_depth_m=ssp.depth_m,
        ssp_speed_mps=ssp.speed_mps[None, :],
        ssp_sigma_mps=np.full((1, m), np.nan),
        ssp_epoch_of_ping=np.zeros(k, dtype=int),
        eof_coefficients=np.zeros((1, 0)),
        eof_cov=np.zeros((1, 0, 0)),
        latency_s=np.full(k, np.nan),
        run_time_s=time.perf_counter() - t_start,
        info={"ssp": ssp.source},
    )
