"""Pieces every baseline filter shares: the log read ping by ping, the SSP model, the updates.

The ABE EKF, the IMM and FastSLAM read the mission log the same way the
factor-graph builder does (:mod:`graphslam.backend.graph`): INS samples,
the depth sensor and the velocimeter interpolated at the ping time, a NAV
fix within ``fix_window_s`` of a ping, the ping's FLS detections. This
module turns the log into a sequence of :class:`PingData` records, sets up
the SSP / EOF model exactly as the smoother does
(:func:`graphslam.backend.graph.build_ssp_model`), and holds the linear
algebra of a Kalman update (Joseph form, NIS, Gaussian log-likelihood),
the tentative-contact bookkeeping for detections without track ids, and
the SSP products of an :class:`~graphslam.backend.estimate.Estimate`.
The acoustic prediction itself is
:func:`graphslam.acoustics.model.acoustic_error` /
:func:`graphslam.acoustics.measurement.predict_fls` (one model for all
estimators); estimating anything is the filters' business.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, fields

import numpy as np

from graphslam.acoustics.model import FlsArrival, SspModel
from graphslam.acoustics.raytrace import invert
from graphslam.backend.dead_reckoning import dead_reckoning
from graphslam.backend.graph import SmootherConfig, build_ssp_model
from graphslam.missionlog import MissionLog

CHI2_3_99 = 11.344866730144373  # chi2(3) 99 % quantile: the association gate
LOG_2PI = math.log(2.0 * math.pi)
NEW_CONTACT_ID = 1_000_000  # ids of contacts the filters start themselves (as the smoother)


# ---------------------------------------------------------------------------
# configuration checks
# ---------------------------------------------------------------------------


def check_config(config, *, positive=(), non_negative=(), probability=(), integer_min=None):
    """Raise ``ValueError`` naming the field for out-of-range config values.

    Parameters
    ----------
    config : dataclass instance
    positive, non_negative, probability : sequence of str
        Field names that must be finite and > 0, finite and >= 0, in [0, 1].
    integer_min : dict, optional
        Field name -> smallest allowed integer value.
    """
    name = type(config).__name__
    for f in positive:
        v = getattr(config, f)
        if v is None:
            continue
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}.{f} = {v!r} must be a finite number > 0")
    for f in non_negative:
        v = getattr(config, f)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}.{f} = {v!r} must be a finite number >= 0")
    for f in probability:
        v = getattr(config, f)
        if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
            raise ValueError(f"{name}.{f} = {v!r} must be in [0, 1]")
    for f, lo in (integer_min or {}).items():
        v = getattr(config, f)
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name}.{f} = {v!r} must be an integer >= {lo}")


# ---------------------------------------------------------------------------
# the log, ping by ping
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class PingData:
    """Everything measured up to and at one ping, as plain numbers.

    Attributes
    ----------
    index : int
        Ping index k.
    time_s : float
    ins_time_s : ndarray, shape (n,)
        INS samples after the previous ping up to this one (s).
    ins_velocity_mps : ndarray, shape (n, 3)
        Their logged velocity (east, north, down), which contains β (m/s).
    odometry_m : ndarray, shape (3,)
        The logged velocity integrated from the previous ping (zeros at k = 0).
    dt_s : float
        Time since the previous ping (0 at k = 0).
    depth_m, speed_mps : float
        Depth sensor and velocimeter interpolated at the ping (NaN if absent).
    heading_rad : float
        INS heading at the ping (unwrapped interpolation).
    fix : tuple of (east_m, north_m, sigma_m), or None
        The NAV fix taken at this ping.
    fix_index : int
        Its row in the NAV fix table (-1 without).
    arrivals : list of FlsArrival
    detection_id : ndarray of int, shape (len(arrivals),)
        The sonar's track id of each arrival, -1 without.
    """

    index: int
    time_s: float
    ins_time_s: np.ndarray
    ins_velocity_mps: np.ndarray
    odometry_m: np.ndarray
    dt_s: float
    depth_m: float
    speed_mps: float
    heading_rad: float
    fix: tuple | None
    fix_index: int
    arrivals: list
    detection_id: np.ndarray


def sensor_value(log: MissionLog, sensor: str, key: str, default: float) -> float:
    """A number from the log's sensor metadata, or ``default`` when absent or not a number."""
    value = log.sensors.get(sensor, {}).get(key, default)
    try:
        out = float(value)
    except (TypeError, ValueError):
        return default
    return out if math.isfinite(out) else default


def _integrate(t, v, t0, t1) -> float:
    inside = (t > t0) & (t < t1)
    tt = np.concatenate([[t0], t[inside], [t1]])
    vv = np.interp(tt, t, v)
    return float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)))


def ping_stream(log: MissionLog, *, fix_window_s: float = 1.0) -> Iterator[PingData]:
    """The log as one :class:`PingData` per ping, in time order (as the graph builder reads it).

    A NAV fix belongs to the ping nearest to it in time when within
    ``fix_window_s``; the depth sensor and velocimeter are interpolated at
    the ping time.
    """
    ins = log.ins
    t_ins = ins.time_s
    vel = np.column_stack([ins.velocity_east_mps, ins.velocity_north_mps, ins.velocity_down_mps])
    heading = np.unwrap(ins.heading_rad)
    det = log.detections
    rows = np.split(
        np.arange(len(det)), np.searchsorted(det.ping_index, np.arange(1, len(log.pings)))
    )
    fix_t = log.navfix.time_s
    times = log.pings.time_s
    fix_of_ping: dict[int, int] = {}
    for i, tf in enumerate(fix_t):
        k = int(np.argmin(np.abs(times - tf)))
        if abs(times[k] - tf) <= fix_window_s and k not in fix_of_ping:
            fix_of_ping[k] = i
    t_prev = None
    for k, t in enumerate(times):
        t = float(t)
        if t_prev is None:
            sel = np.flatnonzero(t_ins <= t)[-1:]
            odo = np.zeros(3)
            dt = 0.0
        else:
            sel = np.flatnonzero((t_ins > t_prev) & (t_ins <= t))
            odo = np.array([_integrate(t_ins, vel[:, i], t_prev, t) for i in range(3)])
            dt = t - t_prev
        depth = float(np.interp(t, log.depth.time_s, log.depth.depth_m)) if len(log.depth) else NAN
        c = (
            float(np.interp(t, log.velocimeter.time_s, log.velocimeter.speed_mps))
            if len(log.velocimeter)
            else NAN
        )
        h = float(np.interp(t, t_ins, heading))
        fix = None
        fix_index = fix_of_ping.get(k, -1)
        if k in fix_of_ping:
            i = fix_of_ping[k]
            fix = (
                float(log.navfix.east_m[i]),
                float(log.navfix.north_m[i]),
                float(log.navfix.sigma_m[i]),
            )
        arrivals = [
            FlsArrival.from_row(det, r, h)
            for r in rows[k]
        ]
        yield PingData(
            index=k,
            time_s=t,
            ins_time_s=t_ins[sel].copy(),
            ins_velocity_mps=vel[sel].copy(),
            odometry_m=odo,
            dt_s=dt,
            depth_m=depth,
            speed_mps=c,
            heading_rad=h,
            fix=fix,
            fix_index=fix_index,
            arrivals=arrivals,
            detection_id=np.asarray(det.detection_id[rows[k]], dtype=int),
        )
        t_prev = t


NAN = float("nan")


@dataclass(frozen=True, kw_only=True, eq=False)
class SensorNoise:
    """The sensor figures a filter needs, from the log's metadata (defaults as the smoother's)."""

    sigma_velocity_mps: float
    bias_random_walk: float
    sigma_depth_m: float
    sigma_speed_mps: float
    sigma_heading_rad: float
    ins_interval_s: float

    @classmethod
    def from_log(cls, log: MissionLog) -> SensorNoise:
        dt = np.diff(log.ins.time_s)
        return cls(
            sigma_velocity_mps=sensor_value(log, "ins", "sigma_velocity_mps", 0.01),
            bias_random_walk=sensor_value(log, "ins", "bias_random_walk_mps_per_sqrt_s", 0.01),
            sigma_depth_m=sensor_value(log, "depth", "sigma_m", 0.1),
            sigma_speed_mps=sensor_value(log, "velocimeter", "sigma_mps", 0.02),
            sigma_heading_rad=sensor_value(log, "ins", "sigma_heading_rad", 0.0),
            ins_interval_s=float(np.median(dt)) if dt.size else 1.0,
        )


def check_log(log: MissionLog, who: str) -> None:
    """The minimum a filter needs: pings, INS samples, a NAV fix to start from."""
    if len(log.pings) == 0:
        raise ValueError(f"{who}: the mission log has no FLS pings")
    if len(log.ins) < 2:
        raise ValueError(f"{who}: the mission log has {len(log.ins)} INS samples, needs 2")
    if len(log.navfix) == 0:
        raise ValueError(f"{who}: the mission log has no NAV fix to start from")


def ssp_model(log: MissionLog, *, eof_group, n_eof_modes, fixed_profile) -> tuple[SspModel, str]:
    """The SSP model as the smoother builds it (same group choice, same basis)."""
    dr = dead_reckoning(log)
    e0, n0, _ = dr.at(log.pings.time_s[0])
    cfg = SmootherConfig(eof_group=eof_group, n_eof_modes=n_eof_modes, fixed_profile=fixed_profile)
    return build_ssp_model(log, cfg, float(e0), float(n0))


def profile_for(model: SspModel, coefficients, *depths):
    """The profile at ``coefficients``, extended below its last node to cover ``depths``.

    Returns ``(ssp, speed_jacobian)`` with the Jacobian extended the same
    way (the extra node moves with the last one, as in the acoustic factor).
    """
    ssp = model.profile(coefficients if model.n_coefficients else None)
    jac = model.speed_jacobian()
    deepest = max(float(d) for d in depths) if depths else ssp.bottom_m
    if deepest > ssp.bottom_m:
        ssp = ssp.extended_to(deepest + 1.0)
        jac = np.vstack([jac, jac[-1:]])
    return ssp, jac


def invert_arrival(model: SspModel, coefficients, sonar_depth_m: float, arrival: FlsArrival):
    """Contact position offset (east, north, depth) from the sonar by the sonar's own inversion.

    Returns an array (3,) whose first two entries are relative to the sonar's
    horizontal position and whose last is the absolute depth, or None when
    the ray does not reach (as ``GraphBuilder._initial_contact``).
    """
    ssp = model.profile(coefficients if model.n_coefficients else None)
    r, z = invert(
        ssp,
        source_depth_m=float(np.clip(sonar_depth_m, ssp.top_m, ssp.bottom_m)),
        two_way_time_s=arrival.two_way_time_s,
        elevation_rad=arrival.elevation_rad,
        reflect_surface=ssp.top_m == 0.0,
    )
    if not (np.isfinite(r) and np.isfinite(z)):
        return None
    az = arrival.heading_rad + arrival.bearing_rad
    return np.array([float(r) * math.sin(az), float(r) * math.cos(az), float(z)])


def measurement_cov(arrival: FlsArrival, sigma_heading_rad: float) -> np.ndarray:
    """Diagonal R of (τ, θ, φ); the heading error adds to the bearing (heading is not a state)."""
    s = arrival.noise_sigmas()
    return np.diag([s[0] ** 2, s[1] ** 2, s[2] ** 2 + sigma_heading_rad**2])


def representation_cov(model: SspModel, d_speed) -> np.ndarray:
    """J Σ_r Jᵀ for a batch of predictions, (M, 3, 3): the EOF representation error in (τ, θ, φ).

    ``d_speed`` (M, 3, n) from :func:`~graphslam.acoustics.measurement.predict_fls`
    on the basis grid, or one node longer when the profile was extended
    below its last node (that node repeats the last one, as in
    :func:`graphslam.acoustics.model.representation_covariance`). Zeros without a basis.
    """
    j = np.asarray(d_speed, dtype=float)
    if model.basis is None:
        return np.zeros(j.shape[:-1] + (3,))
    cov = model.basis.residual_cov_m2s2
    m = cov.shape[0]
    if j.shape[-1] > m:
        j = np.concatenate([j[..., : m - 1], j[..., m - 1 :].sum(axis=-1, keepdims=True)], axis=-1)
    return j @ cov @ np.swapaxes(j, -1, -2)


# ---------------------------------------------------------------------------
# Kalman algebra
# ---------------------------------------------------------------------------


def joseph_update(x, P, nu, H, R):
    """Kalman update with the Joseph-form covariance.

    P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ is algebraically the standard
    (I − K H) P, but it stays symmetric and positive semi-definite under
    rounding and for any gain (Bucy and Joseph 1968; Bar-Shalom, Li and
    Kirubarajan 2001, §5.2.3): with tight sensors (velocimeter 0.02 m/s,
    τ σ 0.2 ms) against loose priors the short form loses definiteness.

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    nu : ndarray, shape (m,)
        Innovation z − h(x).
    H : ndarray, shape (m, n)
    R : ndarray, shape (m, m)

    Returns
    -------
    x_new : ndarray, shape (n,)
    P_new : ndarray, shape (n, n)
    nis : float
        νᵀ S⁻¹ ν.
    log_likelihood : float
        log N(ν; 0, S).
    """
    PHt = P @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    chol = np.linalg.cholesky(S)
    K = np.linalg.solve(chol.T, np.linalg.solve(chol, PHt.T)).T
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    P_new = 0.5 * (P_new + P_new.T)
    y = np.linalg.solve(chol, nu)
    nis = float(y @ y)
    logdet = 2.0 * float(np.sum(np.log(np.diag(chol))))
    ll = -0.5 * (nis + logdet + nu.size * LOG_2PI)
    return x + K @ nu, P_new, nis, ll


def gaussian_log_likelihood(nu, S) -> tuple[float, float]:
    """(log N(ν; 0, S), νᵀ S⁻¹ ν) for one innovation."""
    chol = np.linalg.cholesky(0.5 * (S + S.T))
    y = np.linalg.solve(chol, nu)
    d2 = float(y @ y)
    return -0.5 * (d2 + 2.0 * float(np.sum(np.log(np.diag(chol)))) + nu.size * LOG_2PI), d2


# ---------------------------------------------------------------------------
# tentative contacts (detections without track ids)
# ---------------------------------------------------------------------------


@dataclass
class TentativeContacts:
    """Unassociated detections waiting for a second hit at the same place.

    As the smoother's rule (``GraphBuilder._tentative_hit``): an inversion
    within ``radius_m`` of a tentative one extends it; ``hits`` detections
    within ``window_pings`` pings confirm it; older ones are forgotten.
    False alarms rarely repeat at one place, so they die here.
    """

    radius_m: float = 40.0
    hits: int = 2
    window_pings: int = 3
    items: list = field(default_factory=list)

    def hit(self, k: int, point_m: np.ndarray) -> bool:
        """Record an inverted point (absolute east, north, depth); True when it confirms."""
        self.items = [t for t in self.items if k - t["last"] <= self.window_pings]
        for t in self.items:
            if np.linalg.norm(t["point"][:2] - point_m[:2]) < self.radius_m:
                t["n"] += 1
                t["point"] = 0.5 * (t["point"] + point_m)
                t["last"] = k
                if t["n"] >= self.hits:
                    # By identity: list.remove compares dicts of arrays by value.
                    self.items = [u for u in self.items if u is not t]
                    return True
                return False
        self.items.append({"point": np.asarray(point_m, dtype=float), "n": 1, "last": k})
        return False


# ---------------------------------------------------------------------------
# products
# ---------------------------------------------------------------------------


def ssp_products(model: SspModel, coefficients, coeff_cov) -> dict:
    """The SSP fields of an Estimate (one epoch) from coefficients and their covariance."""
    k = model.n_coefficients
    if k:
        a = np.asarray(coefficients, dtype=float).reshape(k)
        cov = np.asarray(coeff_cov, dtype=float).reshape(k, k)
        jac = model.speed_jacobian()
        sigma = np.sqrt(np.maximum(np.einsum("mk,kl,ml->m", jac, cov, jac), 0.0))
        return {
            "ssp_depth_m": model.basis.depth_m,
            "ssp_speed_mps": model.basis.speed(a)[None, :],
            "ssp_sigma_mps": sigma[None, :],
            "eof_coefficients": a[None, :],
            "eof_cov": cov[None, :, :],
        }
    prof = model.profile()
    return {
        "ssp_depth_m": prof.depth_m,
        "ssp_speed_mps": prof.speed_mps[None, :],
        "ssp_sigma_mps": np.full((1, prof.n_nodes), np.nan),
        "eof_coefficients": np.zeros((1, 0)),
        "eof_cov": np.zeros((1, 0, 0)),
    }


def config_dict(config) -> dict:
    """A config dataclass as a plain dict (for ``Estimate.info``)."""
    return {f.name: getattr(config, f.name) for f in fields(config)}
