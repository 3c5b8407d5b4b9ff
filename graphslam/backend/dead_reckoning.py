"""Dead reckoning from the INS table: the track an unaided vehicle believes.

Integrates the logged level-frame velocity (which still contains the INS
bias) from the first NAV fix, with the depth sensor for depth. It is the
baseline every estimator must beat and the initial guess of the smoothers;
it corrects nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphslam.missionlog import MissionLog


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


@dataclass(frozen=True, eq=False)
class VelocityIntegral:
    """∫ v dt of a sampled velocity: linear between samples, constant outside them.

    Built once from the samples (the trapezoid rule's cumulative sum);
    :meth:`between` is then O(log n) for any interval, the same as the
    trapezoid over the samples inside it with its ends interpolated.

    Examples
    --------
    >>> w = VelocityIntegral.of([0.0, 1.0, 2.0], [0.0, 2.0, 2.0])
    >>> w.between(0.5, 1.5), w.between(-1.0, 0.0), w.between(2.0, 3.0)
    (1.75, 0.0, 2.0)
    """

    time_s: np.ndarray
    velocity: np.ndarray
    cumulative: np.ndarray  # ∫ from time_s[0] to each sample

    @classmethod
    def of(cls, time_s, velocity) -> VelocityIntegral:
        t = np.asarray(time_s, dtype=float)
        v = np.asarray(velocity, dtype=float)
        steps = 0.5 * (v[1:] + v[:-1]) * np.diff(t)
        return cls(time_s=t, velocity=v, cumulative=np.concatenate([[0.0], np.cumsum(steps)]))

    def _from_start(self, x: float) -> float:
        t, v = self.time_s, self.velocity
        if x <= t[0]:
            return (x - t[0]) * v[0]
        if x >= t[-1]:
            return self.cumulative[-1] + (x - t[-1]) * v[-1]
        j = int(np.searchsorted(t, x, side="right")) - 1
        vx = v[j] + (v[j + 1] - v[j]) * (x - t[j]) / (t[j + 1] - t[j])
        return self.cumulative[j] + 0.5 * (v[j] + vx) * (x - t[j])

    def between(self, t0: float, t1: float) -> float:
        """∫ v dt over [t0, t1]."""
        return float(self._from_start(float(t1)) - self._from_start(float(t0)))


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
