"""The numpy measurement model every estimator shares: the SSP model and the FLS arrival.

:class:`SspModel` is the sound speed model of an estimator (an EOF basis
with coefficients, or a fixed profile); :class:`FlsArrival` one FLS
detection as plain numbers; :func:`acoustic_error` the residual of an
arrival against a sonar and contact position with its Jacobians (the
eigenray on the branch nearest the measured launch elevation, through
:func:`graphslam.acoustics.measurement.fls_single`);
:func:`representation_covariance` what the EOF basis' representation error
does to (τ, θ, φ); :func:`velocimeter_error` the velocimeter's residual.
The GTSAM factors (:mod:`graphslam.factors.acoustic`) and the filters
(:mod:`graphslam.baselines`) both call these, so that every estimator
predicts a measurement the same way; nothing here imports gtsam.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graphslam.acoustics.eof import EOFBasis
from graphslam.acoustics.measurement import fls_single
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


@dataclass(frozen=True, kw_only=True)
class FlsArrival:
    """One FLS detection as the factor needs it (plain numbers, picklable)."""

    two_way_time_s: float
    elevation_rad: float
    bearing_rad: float
    sigma_time_s: float
    sigma_elevation_rad: float
    sigma_bearing_rad: float
    heading_rad: float
    row: int = -1  # its row in the log's detection table (-1: not from a table)

    def noise_sigmas(self) -> np.ndarray:
        return np.array([self.sigma_time_s, self.sigma_elevation_rad, self.sigma_bearing_rad])

    @classmethod
    def from_row(cls, detections, row: int, heading_rad: float) -> FlsArrival:
        """Row ``row`` of a mission log's detection table, seen at INS heading ``heading_rad``."""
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


def _predict(arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None):
    """The prediction on the hinted branch: ``(meas (3,), d_sonar, d_contact, d_speed,
    d(node speeds)/d(coefficients))``, or None without an eigenray."""
    ssp, z0, c0, speed_jac = model.nodes(coefficients)
    sonar_z, contact_z = float(sonar[2]), float(contact[2])
    deepest = max(sonar_z, contact_z)
    if deepest > z0[-1]:
        # An estimate below the modelled column (the optimizer's step, not the
        # sea): continue c(z) at its last value so the factor still pulls it
        # back; the extra node moves with the last one.
        ssp = ssp.extended_to(deepest + 1.0)
        z0 = np.append(z0, deepest + 1.0)
        c0 = np.append(c0, c0[-1])
        speed_jac = np.vstack([speed_jac, speed_jac[-1:]])
    if not (z0[0] <= sonar_z and z0[0] <= contact_z):
        return None
    # The compiled one-contact path of predict_fls (same search and branch choice).
    _, up, _, meas, d_sonar, d_contact, d_speed = fls_single(
        ssp,
        sonar,
        arrival.heading_rad,
        contact,
        arrival.elevation_rad,
        arrival.two_way_time_s,
        (arrival.sigma_time_s, arrival.sigma_elevation_rad),
        deepest,
        depth_m=z0,
        speed_mps=c0,
    )
    if up < 0:
        return None
    return meas, d_sonar, d_contact, d_speed, speed_jac


def acoustic_error(arrival: FlsArrival, model: SspModel, sonar, contact, coefficients=None):
    """Residual (predicted - measured) and Jacobians (sonar, contact, coefficients).

    Returns ``(error (3,), H_sonar (3,3), H_contact (3,3), H_coeff (3,k), ok)``; with
    ``ok`` False (no eigenray, or a point outside the profile) everything is zero.
    """
    k = model.n_coefficients
    found = _predict(arrival, model, sonar, contact, coefficients)
    if found is None:
        return np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, k)), False
    meas, d_sonar, d_contact, d_speed, speed_jac = found
    err = np.array(
        [
            meas[0] - arrival.two_way_time_s,
            meas[1] - arrival.elevation_rad,
            wrap_pi_float(float(meas[2]) - arrival.bearing_rad),
        ]
    )
    return err, d_sonar, d_contact, d_speed @ speed_jac, True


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
    ssp, _, _, speed_jac = model.nodes(coefficients)
    z = float(np.clip(sonar[2], ssp.top_m, ssp.bottom_m))
    err = np.array([float(ssp.speed(z)) - speed_mps])
    h_x = np.zeros((1, 3))
    h_x[0, 2] = float(ssp.gradient(z))
    h_a = ssp.interpolation_weights([z]) @ speed_jac
    return err, h_x, h_a
