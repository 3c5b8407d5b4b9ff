"""The sonar's frame and the level frame: mounting, attitude and the conversion of angles.

A forward-looking sonar measures the direction of an echo in its own frame
(elevation θ_s positive up, bearing φ_s positive to starboard, both from its
boresight); the estimators' model works in the local level frame (elevation
from the horizontal, bearing from the vehicle heading). Between the two lie
the sonar's mounting on the vehicle (:class:`SonarMounting`: tilt, heading
offset, roll, lever arm, from ``/sensors/fls``) and the vehicle's attitude
at the instant of reception (heading, pitch, roll from the INS table). This
module holds that geometry, vectorized, for the ping stream (which converts
every logged detection) and the simulator (which converts the truth the
other way). What the conversion does to the noise is returned beside it
(:func:`sonar_to_level` with ``sigmas``).

Conventions (aerospace Z-Y-X Euler angles): the body frame is x forward,
y starboard, z down; heading ψ from north clockwise, pitch positive nose up,
roll positive starboard down, R_nb = Rz(ψ) Ry(pitch) Rx(roll) maps body to
north-east-down. The sonar frame is the body frame rotated by the mounting,
R_bs = Rz(heading offset) Ry(tilt) Rx(roll offset) (tilt positive boresight
up, as pitch: a sonar tilted 10° down has tilt −10°). A sonar-frame
direction is u_s = (cos θ cos φ, cos θ sin φ, −sin θ). Positions are in the
log's (east, north, down).

>>> m = SonarMounting(tilt_rad=math.radians(-10.0))
>>> theta, phi = sonar_to_level(0.0, 0.0, mounting=m, heading_rad=0.0, pitch_rad=0.0,
...                             roll_rad=0.0, reference_heading_rad=0.0)
>>> round(math.degrees(float(theta)), 9), round(float(phi), 12)
(-10.0, 0.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graphslam.units import wrap_pi


@dataclass(frozen=True, kw_only=True)
class SonarMounting:
    """How the sonar sits on the vehicle (``/sensors/fls`` keys in brackets).

    Attributes
    ----------
    tilt_rad : float
        Rotation about the vehicle's starboard axis, positive boresight up
        (rad) [mount_tilt_rad, 0].
    heading_offset_rad : float
        Rotation about the vehicle's down axis, positive boresight to
        starboard (rad) [mount_heading_offset_rad, 0].
    roll_rad : float
        Rotation about the boresight, positive starboard down (rad)
        [mount_roll_rad, 0].
    lever_arm_m : tuple of 3 floats
        The sonar's acoustic centre from the vehicle reference point (the
        point the INS, the depth sensor and the track refer to), in the body
        frame: forward, starboard, down (m) [lever_arm_forward_m,
        lever_arm_starboard_m, lever_arm_down_m; 0].
    """

    tilt_rad: float = 0.0
    heading_offset_rad: float = 0.0
    roll_rad: float = 0.0
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        arm = tuple(float(v) for v in self.lever_arm_m)
        if len(arm) != 3:
            raise ValueError(f"SonarMounting: lever_arm_m = {self.lever_arm_m} needs 3 entries")
        object.__setattr__(self, "lever_arm_m", arm)
        for name in ("tilt_rad", "heading_offset_rad", "roll_rad"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"SonarMounting: {name} = {value} must be finite")
            object.__setattr__(self, name, value)
        if not all(math.isfinite(v) for v in arm):
            raise ValueError(f"SonarMounting: lever_arm_m = {arm} must be finite")

    @property
    def has_lever_arm(self) -> bool:
        return any(v != 0.0 for v in self.lever_arm_m)

    def rotation(self) -> np.ndarray:
        """R_bs (3, 3): sonar frame to body frame."""
        return rotation_zyx(self.heading_offset_rad, self.tilt_rad, self.roll_rad)


def rotation_zyx(yaw_rad, pitch_rad, roll_rad) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll), shape (..., 3, 3), for scalars or arrays of angles."""
    y, p, r = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw_rad, pitch_rad,
                                                                          roll_rad)))  # fmt: skip
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    out = np.empty(y.shape + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def _direction(theta, phi) -> np.ndarray:
    """(..., 3) unit vector (forward/north, starboard/east, down) of elevation θ, bearing φ."""
    ct = np.cos(theta)
    return np.stack([ct * np.cos(phi), ct * np.sin(phi), -np.sin(theta)], axis=-1)


def _angles(u) -> tuple[np.ndarray, np.ndarray]:
    """Elevation and azimuth (rad) of (..., 3) directions in a (north, east, down) frame."""
    theta = np.arcsin(np.clip(-u[..., 2], -1.0, 1.0))
    return theta, np.arctan2(u[..., 1], u[..., 0])


def sonar_to_level(
    elevation_rad,
    bearing_rad,
    *,
    mounting: SonarMounting,
    heading_rad,
    pitch_rad,
    roll_rad,
    reference_heading_rad,
    sigmas=None,
):
    """Sonar-frame angles to level-frame ones, at the vehicle's attitude.

    Parameters
    ----------
    elevation_rad, bearing_rad : array_like
        Measured in the sonar frame (rad).
    mounting : SonarMounting
    heading_rad, pitch_rad, roll_rad : array_like
        Vehicle attitude when the echo was received (rad).
    reference_heading_rad : array_like
        The heading the level bearing is counted from (rad): the ping's.
    sigmas : (sigma_elevation_rad, sigma_bearing_rad), optional
        1σ of the sonar-frame angles (arrays or floats).

    Returns
    -------
    elevation_rad, bearing_rad : ndarray
        Level-frame elevation (from the horizontal, positive up) and bearing
        (from ``reference_heading_rad``, positive clockwise, wrapped to (−π, π]).
    sigma_elevation_rad, sigma_bearing_rad : ndarray
        Only with ``sigmas``: 1σ of the level-frame angles, the diagonal of
        J diag(σ²) Jᵀ with J the conversion's Jacobian (its correlation is
        dropped: at a roll ρ it is about sin ρ cos ρ (σ_φ² cos²θ − σ_θ²),
        zero for σ_θ = σ_φ cos θ).
    """
    theta_s, phi_s = np.broadcast_arrays(
        np.asarray(elevation_rad, dtype=float), np.asarray(bearing_rad, dtype=float)
    )
    rot = rotation_zyx(heading_rad, pitch_rad, roll_rad) @ mounting.rotation()
    u = np.einsum("...ij,...j->...i", rot, _direction(theta_s, phi_s))
    theta, azimuth = _angles(u)
    bearing = wrap_pi(azimuth - np.asarray(reference_heading_rad, dtype=float))
    if sigmas is None:
        return theta, bearing
    # Tangent vectors of the sonar-frame angles, carried through the rotation, in the
    # level frame's (θ, φ) tangent basis: e_θ unit, e_φ of length cos θ.
    ct, st = np.cos(theta_s), np.sin(theta_s)
    cp, sp = np.cos(phi_s), np.sin(phi_s)
    d_theta = np.stack([-st * cp, -st * sp, -ct], axis=-1)
    d_phi = np.stack([-ct * sp, ct * cp, np.zeros_like(ct)], axis=-1)
    d_theta = np.einsum("...ij,...j->...i", rot, d_theta)
    d_phi = np.einsum("...ij,...j->...i", rot, d_phi)
    cl, sl = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(azimuth), np.sin(azimuth)
    t_theta = np.stack([-sl * ca, -sl * sa, -cl], axis=-1)
    t_phi = np.stack([-sa, ca, np.zeros_like(ca)], axis=-1)  # unit; dφ_L = (·) / cos θ_L
    s_theta, s_phi = (np.asarray(s, dtype=float) for s in sigmas)
    j00 = np.einsum("...i,...i->...", d_theta, t_theta)
    j01 = np.einsum("...i,...i->...", d_phi, t_theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        j10 = np.einsum("...i,...i->...", d_theta, t_phi) / cl
        j11 = np.einsum("...i,...i->...", d_phi, t_phi) / cl
    sig_theta = np.hypot(j00 * s_theta, j01 * s_phi)
    sig_phi = np.hypot(j10 * s_theta, j11 * s_phi)
    return theta, bearing, sig_theta, sig_phi


def level_to_sonar(
    elevation_rad,
    azimuth_rad,
    *,
    mounting: SonarMounting,
    heading_rad,
    pitch_rad,
    roll_rad,
):
    """Level-frame direction (elevation, azimuth from north) to sonar-frame angles.

    The inverse of :func:`sonar_to_level` (with ``bearing + reference_heading``
    as the azimuth): what a sonar at this attitude and mounting measures for
    an echo arriving from that direction. Returns ``(elevation_rad, bearing_rad)``.
    """
    theta, az = np.broadcast_arrays(
        np.asarray(elevation_rad, dtype=float), np.asarray(azimuth_rad, dtype=float)
    )
    rot = rotation_zyx(heading_rad, pitch_rad, roll_rad) @ mounting.rotation()
    u = np.einsum("...ji,...j->...i", rot, _direction(theta, az))  # Rᵀ u
    theta_s, phi_s = _angles(u)
    return theta_s, wrap_pi(phi_s)


def lever_arm_offset(mounting: SonarMounting, heading_rad, pitch_rad, roll_rad) -> np.ndarray:
    """The sonar from the reference point in the log's (east, north, down), (..., 3) m."""
    rot = rotation_zyx(heading_rad, pitch_rad, roll_rad)
    ned = np.einsum("...ij,j->...i", rot, np.asarray(mounting.lever_arm_m, dtype=float))
    return ned[..., [1, 0, 2]]
