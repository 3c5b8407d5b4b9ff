"""The numpy measurement model every estimator shares: the SSP model and the FLS arrival.

:class:`SspModel` is the sound speed model of an estimator (an EOF basis
with coefficients, or a fixed profile); :class:`FlsArrival` one FLS
detection as plain numbers, in the level frame, with where the sonar was
at transmit and at receive; :func:`acoustic_error` the residual of an
arrival against a vehicle and contact position with its Jacobians (the
eigenray on the branch nearest the measured launch elevation, through
:func:`graphslam.acoustics.measurement.fls_single`; for a sonar that moved
during the two-way travel, the outbound and the return eigenray);
:func:`acoustic_error_tracked` the same continuing the eigenray of an
earlier evaluation (the factor's, between linearizations);
:func:`predict_arrival` the same for many contacts at once (gating);
:func:`representation_covariance` what the EOF basis' representation error
does to (τ, θ, φ); :func:`velocimeter_error` the velocimeter's residual.
The GTSAM factors (:mod:`graphslam.factors.acoustic`) and the filters
(:mod:`graphslam.baselines`) both call these, so that every estimator
predicts a measurement the same way; nothing here imports gtsam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from graphslam.acoustics.eof import EOFBasis
from graphslam.acoustics.measurement import FlsPrediction, fls_single, predict_fls
from graphslam.acoustics.ssp import SoundSpeedProfile
from graphslam.units import wrap_pi_float


@dataclass(frozen=True, eq=False)
class SspModel:
    """The sound speed model of the graph: an EOF basis, or a fixed profile (no A keys).

    Examples
    --------
    >>> fixed = SspModel.fixed(SoundSpeedProfile(depth_m=[0, 300], speed_mps=[1500, 1490]))
    >>> fixed.n_coefficients
    0
    """

    basis: EOFBasis | None = None
    profile_fixed: SoundSpeedProfile | None = None
    # The last few profiles built, by coefficient bytes: the factors of one
    # linearization pass share a handful of coefficient vectors.
    _memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def fixed(cls, profile: SoundSpeedProfile) -> SspModel:
        return cls(basis=None, profile_fixed=profile)

    @classmethod
    def eof(cls, basis: EOFBasis) -> SspModel:
        return cls(basis=basis, profile_fixed=None)

    @property
    def n_coefficients(self) -> int:
        return 0 if self.basis is None else self.basis.n_modes

    def profile(self, coefficients=None) -> SoundSpeedProfile:
        if self.basis is None:
            return self.profile_fixed
        return self.basis.profile(np.asarray(coefficients, dtype=float))

    def speed_jacobian(self) -> np.ndarray:
        """d(node speeds)/d(coefficients), (n_nodes, k)."""
        if self.basis is None:
            return np.zeros((self.profile_fixed.n_nodes, 0))
        return self.basis.speed_jacobian()

    def nodes(self, coefficients=None):
        """``(profile, node depths, node speeds, speed_jacobian())`` for the coefficients.

        The same as :meth:`profile` and :meth:`speed_jacobian`, memoized on the
        coefficients' bytes (the last 8): the factors of one linearization
        pass evaluate the same few profiles thousands of times.
        """
        key = b"" if self.basis is None else np.asarray(coefficients, dtype=float).tobytes()
        hit = self._memo.get(key)
        if hit is None:
            prof = self.profile(coefficients)
            hit = (
                prof,
                np.ascontiguousarray(prof.depth_m, dtype=float),
                np.ascontiguousarray(prof.speed_mps, dtype=float),
                self.speed_jacobian(),
            )
            if len(self._memo) >= 8:
                self._memo.clear()
            self._memo[key] = hit
        return hit


_NO_OFFSET = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class FlsArrival:
    """One FLS detection as the estimators' model takes it (plain numbers, picklable).

    Angles are in the level frame (elevation from the horizontal, bearing from
    ``heading_rad``); the ping stream converts a log's sonar-frame angles
    (:mod:`graphslam.missionlog.pings`). The sonar positions are offsets
    from the vehicle reference point X(k) at the ping time, measurements the
    model takes as known:

    - ``transmit_offset_m``: the sonar at transmit (the lever arm at the
      ping's attitude), (east, north, down) m;
    - ``receive_offset_m``: the sonar at receive, t + τ (the INS
      displacement over τ plus the lever arm at the attitude then).

    Both zero (format 1.0 logs, a motion-compensated sonar at the reference
    point) is the static sonar of before, bit for bit; equal, a static sonar
    away from the reference point; different, the two-leg model of
    :func:`acoustic_error`.
    """

    two_way_time_s: float
    elevation_rad: float
    bearing_rad: float
    sigma_time_s: float
    sigma_elevation_rad: float
    sigma_bearing_rad: float
    heading_rad: float
    row: int = -1  # its row in the log's detection table (-1: not from a table)
    transmit_offset_m: tuple[float, float, float] = _NO_OFFSET
    receive_offset_m: tuple[float, float, float] = _NO_OFFSET

    def __post_init__(self) -> None:
        for name in ("transmit_offset_m", "receive_offset_m"):
            value = getattr(self, name)
            if value is not _NO_OFFSET:
                value = tuple(float(v) for v in np.ravel(value))
                if len(value) != 3:
                    raise ValueError(f"FlsArrival: {name} = {value} needs 3 entries")
                object.__setattr__(self, name, value)

    def noise_sigmas(self) -> np.ndarray:
        return np.array([self.sigma_time_s, self.sigma_elevation_rad, self.sigma_bearing_rad])

    @property
    def moving(self) -> bool:
        """Whether the sonar moved between transmit and receive (two legs)."""
        return self.receive_offset_m != self.transmit_offset_m

    def sonar_positions(self, position_m) -> tuple[np.ndarray, np.ndarray]:
        """(transmit, receive) sonar positions for the reference point ``position_m`` (3,)."""
        x = np.asarray(position_m, dtype=float)
        tx = x if self.transmit_offset_m == _NO_OFFSET else x + self.transmit_offset_m
        rx = tx if not self.moving else x + self.receive_offset_m
        return tx, rx

    def return_time_shift_s(self, sound_speed_mps: float) -> float:
        """δ ≈ T_return − T_outbound from the sonar's move, to first order (s).

        Moving the receiver by Δ = receive − transmit offset changes the
        one-way time by −ŝ·Δ / c, ŝ the ray's direction at the sonar (the
        measured angles) and c the sound speed there; the legs' two-way
        times are then about τ + δ (return) and τ − δ (outbound). Used only
        to choose each leg's eigenray nearest the measurement.
        """
        rx, tx = self.receive_offset_m, self.transmit_offset_m
        d = (rx[0] - tx[0], rx[1] - tx[1], rx[2] - tx[2])
        az = self.heading_rad + self.bearing_rad
        ce = math.cos(self.elevation_rad)
        s = (ce * math.sin(az), ce * math.cos(az), -math.sin(self.elevation_rad))
        return -(s[0] * d[0] + s[1] * d[1] + s[2] * d[2]) / float(sound_speed_mps)

    @classmethod
    def from_row(cls, detections, row: int, heading_rad: float) -> FlsArrival:
        """Row ``row`` of a detection table as logged, seen at INS heading ``heading_rad``.

        The angles as they stand (format 1.0: a static, level sonar at the
        reference point); :class:`graphslam.missionlog.pings.PingStream` makes
        every estimator's arrivals, converting format 1.1's sonar frame.
        """
        return cls(
            two_way_time_s=float(detections.two_way_time_s[row]),
            elevation_rad=float(detections.elevation_rad[row]),
            bearing_rad=float(detections.bearing_rad[row]),
            sigma_time_s=float(detections.sigma_time_s[row]),
            sigma_elevation_rad=float(detections.sigma_elevation_rad[row]),
            sigma_bearing_rad=float(detections.sigma_bearing_rad[row]),
            heading_rad=float(heading_rad),
            row=int(row),
        )


#: ``track`` of an evaluation with nothing to continue yet: the full search.
NO_TRACK = (-1, -1, math.nan)


def _predict(arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None, track=None):
    """The prediction on the hinted branch: ``(meas (3,), d_sonar, d_contact, d_speed,
    d(node speeds)/d(coefficients), branch)``, or None without an eigenray; ``branch``
    is ``(up, n_turns, launch |θ|)`` of the return leg (or the only one).

    A moving sonar (:attr:`FlsArrival.moving`) gets two eigenrays: the
    outbound leg from the transmit position, the return leg to the receive
    position; τ is the sum of their one-way times, the angles are the
    return leg's at the receiver, and every Jacobian row of τ sums the two
    legs' (each sonar position is the reference point plus a known offset,
    so d/dX is d/d(sonar) of each leg).

    ``track`` None: the full search of every branch for the return leg, then
    the outbound leg's eigenrays on its branch, nearest the hints. ``track``
    a ``branch`` of an earlier call (:data:`NO_TRACK`: none yet): the return
    leg continues it, and the outbound leg the return leg's eigenray, by
    Newton from its launch angle (``fls_single(track=...)``, as
    ``AcousticBlock`` does); the full search where a ray is lost.
    """
    ssp, z0, c0, speed_jac = model.nodes(coefficients)
    moving = arrival.moving
    tx, rx = arrival.sonar_positions(sonar)
    contact_z = float(contact[2])
    leg_z = (float(tx[2]), float(rx[2]))
    deepest = max(leg_z[0], leg_z[1], contact_z)
    if deepest > z0[-1]:
        # An estimate below the modelled column (the optimizer's step, not the
        # sea): continue c(z) at its last value so the factor still pulls it
        # back; the extra node moves with the last one.
        ssp = ssp.extended_to(deepest + 1.0)
        z0 = np.append(z0, deepest + 1.0)
        c0 = np.append(c0, c0[-1])
        speed_jac = np.vstack([speed_jac, speed_jac[-1:]])
    if not (z0[0] <= leg_z[0] and z0[0] <= leg_z[1] and z0[0] <= contact_z):
        return None
    sigmas = (arrival.sigma_time_s, arrival.sigma_elevation_rad)
    tau, theta = arrival.two_way_time_s, arrival.elevation_rad
    shift = 0.0
    if moving:
        shift = arrival.return_time_shift_s(float(np.interp(leg_z[1], z0, c0)))
    # The compiled one-contact path of predict_fls (same search and branch choice):
    # the return leg (or the only one) nearest the measurement.
    _, up, turns, meas, d_sonar, d_contact, d_speed = fls_single(
        ssp, rx, arrival.heading_rad, contact, theta, tau + shift, sigmas,
        max(leg_z[1], contact_z), depth_m=z0, speed_mps=c0, track=track,
    )  # fmt: skip
    if up < 0:
        return None
    branch = (up, turns, abs(float(meas[1])))
    if not moving:
        return meas, d_sonar, d_contact, d_speed, speed_jac, branch
    # The outbound leg on the return leg's branch, nearest its launch angle.
    _, up_o, _, meas_o, d_sonar_o, d_contact_o, d_speed_o = fls_single(
        ssp, tx, arrival.heading_rad, contact, float(meas[1]), tau - shift, sigmas,
        max(leg_z[0], contact_z), depth_m=z0, speed_mps=c0, branch=(up, turns),
        track=None if track is None else branch,
    )  # fmt: skip
    if up_o < 0:
        return None
    # The kernel's outputs are fresh arrays: the τ rows become the legs' mean in place
    # ((a + b) * 0.5, as 0.5 * (a + b) rounds).
    meas[0] = 0.5 * (float(meas[0]) + float(meas_o[0]))
    for row, other in ((d_sonar[0], d_sonar_o[0]), (d_contact[0], d_contact_o[0]),
                       (d_speed[0], d_speed_o[0])):  # fmt: skip
        row += other
        row *= 0.5
    return meas, d_sonar, d_contact, d_speed, speed_jac, branch


def predict_arrival(ssp: SoundSpeedProfile, arrival: FlsArrival, sonar_m, contacts_m):
    """The arrival predicted from each of many contacts, on the arrival's branch.

    :func:`graphslam.acoustics.measurement.predict_fls` from the sonar
    position(s) of ``arrival`` for the reference point ``sonar_m`` (3,),
    to ``contacts_m`` (n, 3), with the hints of the measurement; for a
    moving sonar the two legs combined as :func:`acoustic_error` combines
    them (τ the sum of the one-way times, its Jacobian rows the sum of the
    legs', the angles the return leg's). Depths are clipped to the profile
    and rays may not go below the deepest contact nor the sonar (a
    contact estimate may lie above it). Returns the
    :class:`~graphslam.acoustics.measurement.FlsPrediction`; its ``d_sonar``
    is by the reference point.
    """
    pos = np.asarray(contacts_m, dtype=float).reshape(-1, 3)
    tx, rx = arrival.sonar_positions(sonar_m)
    n = len(pos)
    top, bottom = ssp.top_m, ssp.bottom_m
    deepest = max(float(pos[:, 2].max()), float(tx[2]), float(rx[2])) if n else bottom
    common = dict(
        contact_east_m=pos[:, 0],
        contact_north_m=pos[:, 1],
        contact_depth_m=np.clip(pos[:, 2], top, bottom),
        hint_sigmas=(arrival.sigma_time_s, arrival.sigma_elevation_rad),
        bottom_depth_m=float(np.clip(deepest, top, bottom)),
    )
    shift = 0.0
    if arrival.moving:
        shift = arrival.return_time_shift_s(float(ssp.speed(float(np.clip(rx[2], top, bottom)))))
    ret = predict_fls(
        ssp,
        sonar_east_m=float(rx[0]),
        sonar_north_m=float(rx[1]),
        sonar_depth_m=float(np.clip(rx[2], top, bottom)),
        heading_rad=arrival.heading_rad,
        elevation_hint_rad=np.full(n, arrival.elevation_rad),
        two_way_time_hint_s=np.full(n, arrival.two_way_time_s + shift),
        **common,
    )
    if not arrival.moving:
        return ret
    out = predict_fls(
        ssp,
        sonar_east_m=float(tx[0]),
        sonar_north_m=float(tx[1]),
        sonar_depth_m=float(np.clip(tx[2], top, bottom)),
        heading_rad=arrival.heading_rad,
        elevation_hint_rad=np.where(np.isfinite(ret.elevation_rad), ret.elevation_rad, 0.0),
        two_way_time_hint_s=np.full(n, arrival.two_way_time_s - shift),
        branch=ret.branch,
        **common,
    )
    return combine_legs(out, ret)


def combine_legs(outbound: FlsPrediction, ret: FlsPrediction) -> FlsPrediction:
    """One two-leg arrival from its outbound and return predictions (each a two-way 2T).

    τ = T_out + T_return, with each Jacobian row of τ the mean of the legs'
    two-way rows; elevation, bearing and the branch from the return leg.
    NaN where either leg has no eigenray.
    """

    def tau_row(a, b):
        out = b.copy()
        out[:, 0] = 0.5 * (a[:, 0] + b[:, 0])
        return out

    tau = 0.5 * (outbound.two_way_time_s + ret.two_way_time_s)
    lost = ~np.isfinite(tau)
    fields = dict(
        two_way_time_s=tau,
        elevation_rad=np.where(lost, np.nan, ret.elevation_rad),
        bearing_rad=np.where(lost, np.nan, ret.bearing_rad),
        branch=np.where(lost, "", ret.branch),
        n_eigenrays=ret.n_eigenrays,
        d_sonar=tau_row(outbound.d_sonar, ret.d_sonar),
        d_heading=ret.d_heading.copy(),
        d_contact=tau_row(outbound.d_contact, ret.d_contact),
        d_speed=tau_row(outbound.d_speed, ret.d_speed),
    )
    for name in ("d_sonar", "d_contact", "d_speed", "d_heading"):
        fields[name][lost] = np.nan
    return FlsPrediction(**fields)


def acoustic_error(arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None):
    """Residual (predicted - measured) and Jacobians (sonar, contact, coefficients).

    Returns ``(error (3,), H_sonar (3,3), H_contact (3,3), H_coeff (3,k), ok)``; with
    ``ok`` False (no eigenray, or a point outside the profile) everything is zero.
    The eigenray is the full search's (every branch, nearest the measurement).
    """
    return acoustic_error_tracked(arrival, model, sonar, contact, coefficients)[:5]


def acoustic_error_tracked(
    arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None, track=None
):
    """:func:`acoustic_error` continuing an earlier evaluation's eigenray; also returns it.

    Returns ``(error, H_sonar, H_contact, H_coeff, ok, branch)``: the first
    five those of :func:`acoustic_error`, ``branch`` ``(up, n_turns, launch
    |θ| rad)`` of the return leg's eigenray (None where not ``ok``). Pass a
    ``branch`` back as ``track`` to continue it at the next point (Newton from
    its launch angle on the same branch; the full search where the ray is
    lost); ``track`` None (or :data:`NO_TRACK`) is the full search.
    """
    k = model.n_coefficients
    found = _predict(arrival, model, sonar, contact, coefficients, track)
    if found is None:
        return np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, k)), False, None
    meas, d_sonar, d_contact, d_speed, speed_jac, branch = found
    err = np.array(
        [
            meas[0] - arrival.two_way_time_s,
            meas[1] - arrival.elevation_rad,
            wrap_pi_float(float(meas[2]) - arrival.bearing_rad),
        ]
    )
    return err, d_sonar, d_contact, d_speed @ speed_jac, True, branch


def representation_covariance(
    arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None
) -> np.ndarray | None:
    """What the EOF model's representation error does to (τ, θ, φ): J Σ_r Jᵀ, (3, 3).

    ``J`` is d(τ, θ, φ)/d(node speeds) of the eigenray at the given point and
    Σ_r the basis' :attr:`~graphslam.acoustics.EOFBasis.residual_cov_m2s2`
    (continued like the profile below its last node). None without an EOF
    basis or an eigenray there.
    """
    if model.basis is None:
        return None
    found = _predict(arrival, model, sonar, contact, coefficients)
    if found is None:
        return None
    cov = model.basis.residual_cov_m2s2
    j = found[3]
    if j.shape[1] > cov.shape[0]:
        # The extra node below the grid repeats the last one.
        j = np.hstack([j[:, : cov.shape[0] - 1], j[:, cov.shape[0] - 1 :].sum(axis=1)[:, None]])
    return j @ cov @ j.T


def velocimeter_error(speed_mps: float, model: SspModel, sonar, coefficients):
    """Residual c(z; a) - c_measured and Jacobians by sonar position (1,3) and a (1,k)."""
    ssp, z0, c0, speed_jac = model.nodes(coefficients)
    z = min(max(float(sonar[2]), float(z0[0])), float(z0[-1]))
    # The layer holding z and the hat-function weights of its two nodes, in plain
    # arithmetic (every relinearization of every velocimeter factor comes here).
    i = min(max(int(np.searchsorted(z0, z, side="right")) - 1, 0), z0.size - 2)
    w = (z - z0[i]) / (z0[i + 1] - z0[i])
    err = np.array([float(np.interp(z, z0, c0)) - speed_mps])
    h_x = np.zeros((1, 3))
    h_x[0, 2] = (c0[i + 1] - c0[i]) / (z0[i + 1] - z0[i])
    h_a = ((1.0 - w) * speed_jac[i] + w * speed_jac[i + 1])[None, :]
    return err, h_x, h_a
