"""The seabed factor: the FLS bottom returns of a ping must lie on the local seabed.

A forward-looking sonar ensonifies the bottom in front of it; each fan cell
gives a return (two-way time τ, elevation θ, bearing φ). Inverted with a
sound speed profile and the sonar position, (τ, θ) become a bottom point
(range R along the beam, depth z), as the sonar's own single-ping map does
(seed §2.1). A wrong profile bends the inverted bottom (seed Fig. 8b): the
same seabed seen at different ranges and angles does not line up. That is
what makes the profile observable from the bottom itself, the "fuse
returns from multiple pings" of the seed's ABE. Here the seabed of a patch
is a plane

    d(e, n) = d0 + g_e (e - e0) + g_n (n - n0),

a 3-vector variable S(p) = (d0, g_e, g_n) about the patch origin (e0, n0).
Each return's residual is its distance in measurement space from what the
plane predicts: along the return's beam, the point of the plane whose
forward eigenray (τ̂, θ̂) is nearest the measured (τ, θ) in σ units, and the
whitened difference's component normal to that curve, in metres of depth
(to first order z_i − d(e_i, n_i) of the point the return inverts to).
Its noise is the seabed's roughness about the plane and the sonar's noise.
Why not that depth difference itself: the inverted point and its
Jacobians move with the measurement noise that makes the residual, and
over a mission's thousands of returns that correlation adds up to a bias
(an error in variables) that pulled the profile; at the nearest point the
Jacobians depend on the noise only through its part along the curve,
which is independent of the residual (tests/test_seabed.py).

The returns are inverted first (the start of the search, and which
returns are usable): with F(R, z; z_s, c) = (τ, θ) the forward model, the
inversion's derivatives come from the forward eigenray at the inverted
point by the implicit function theorem (M = ∂F/∂(R, z),
∂(R, z)/∂q = -M⁻¹ ∂F/∂q, ∂(R, z)/∂(τ, θ) = M⁻¹ for the noise of
:func:`seabed_sigmas`). Returns that cannot be inverted (the ray leaves
the column, or its eigenray does not close) or whose plane point has no
eigenray are inactive at that linearization point. The distance's
Jacobians are those of the forward eigenray at the nearest point
(envelope theorem: exact there). All returns of one ping and patch make
one factor, so the inversion and the eigenray search are vectorized; each
component has its own Huber kernel (a square-root-ρ residual), so one
outlier among them is down-weighted alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import gtsam
import numpy as np

from graphslam.acoustics import _fastray
from graphslam.acoustics.measurement import fls_many, run_rows
from graphslam.acoustics.model import SspModel
from graphslam.acoustics.ssp import PROFILE_FLOOR_M
from graphslam.factors.acoustic import FactorStats, LastPoint
from graphslam.factors.keys import A, L, S, X
from graphslam.factors.seabed_field import FieldSupport, field_key


@dataclass(frozen=True, kw_only=True, eq=False)
class FanReturns:
    """The bottom returns of one ping on one seabed patch (plain arrays, picklable).

    Each return's ray is launched from the sonar position X(k) plus its
    ``sonar_offset_m`` (east, north, down; the receive position of
    :func:`graphslam.missionlog.pings.level_fan`, default zero) at its
    level-frame elevation and bearing (from ``heading_rad``), for half its
    two-way time.
    """

    two_way_time_s: np.ndarray
    elevation_rad: np.ndarray
    bearing_rad: np.ndarray
    heading_rad: float
    sigma_time_s: float
    sigma_elevation_rad: float
    sigma_bearing_rad: float
    origin_m: tuple[float, float]
    sonar_offset_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = np.asarray(self.two_way_time_s).size
        for name in ("two_way_time_s", "elevation_rad", "bearing_rad"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            if arr.size != m:
                raise ValueError(f"FanReturns.{name} has {arr.size} values, expected {m}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        off = np.zeros((m, 3)) if self.sonar_offset_m is None else self.sonar_offset_m
        off = np.array(off, dtype=float)
        if off.shape != (m, 3) or not np.all(np.isfinite(off)):
            raise ValueError(
                f"FanReturns.sonar_offset_m has shape {off.shape}, expected finite ({m}, 3)"
            )
        off.setflags(write=False)
        object.__setattr__(self, "sonar_offset_m", off)

    def subset(self, keep) -> FanReturns:
        """The returns selected by ``keep`` (a mask or indices), the rest unchanged."""
        return dataclasses.replace(
            self,
            two_way_time_s=self.two_way_time_s[keep],
            elevation_rad=self.elevation_rad[keep],
            bearing_rad=self.bearing_rad[keep],
            sonar_offset_m=self.sonar_offset_m[keep],
        )

    def __len__(self) -> int:
        return self.two_way_time_s.size


@dataclass(frozen=True, eq=False)
class _Inversion:
    east: np.ndarray
    north: np.ndarray
    depth: np.ndarray
    range_m: np.ndarray
    ok: np.ndarray
    d_rz_d_zs: np.ndarray  # (m, 2)
    d_rz_d_speed: np.ndarray  # (m, 2, n_nodes of the model grid)
    d_rz_d_meas: np.ndarray  # (m, 2, 2): by (τ, θ)
    sin_az: np.ndarray
    cos_az: np.ndarray


def _bottom_rays(returns: FanReturns, idx, ext, floor, source_depth_m, targets):
    """Forward eigenrays of returns ``idx`` to ``targets`` (q, 3: east, north from the source,
    depth), continued from each measured launch angle on the branch a bottom return takes
    (down and direct; launched up, one turn): no eigenray search where the target is on
    (or near) the measured ray; the full search only where that ray does not reach it.
    Returns what :func:`~graphslam.acoustics.measurement.fls_many` does."""
    q = idx.size
    launched_up = (returns.elevation_rad[idx] > 0.0).astype(np.int64)
    return fls_many(
        ext.depth_m[None, :],
        ext.speed_mps[None, :],
        np.array([ext.n_nodes]),
        np.zeros(q, dtype=np.int64),
        np.broadcast_to(np.array([0.0, 0.0, float(source_depth_m)]), (q, 3)),
        returns.heading_rad,
        targets,
        floor,
        returns.elevation_rad[idx],
        returns.two_way_time_s[idx],
        returns.sigma_time_s,
        returns.sigma_elevation_rad,
        track=(launched_up, launched_up, np.abs(returns.elevation_rad[idx])),
    )


def _invert(
    returns: FanReturns, model: SspModel, sonar, coefficients, *, jacobians: bool = True
) -> _Inversion:
    ssp = model.nodes(coefficients)[0]
    n_nodes = ssp.n_nodes
    m = len(returns)
    # Every ray starts from the ping's mean source depth; a return's own vertical
    # offset from it (centimetres: a lever arm under pitch) moves its point with it.
    offset = returns.sonar_offset_m
    dz_source = float(offset[:, 2].mean()) if m else 0.0
    sonar = np.asarray(sonar, dtype=float) + np.array([0.0, 0.0, dz_source])
    az = returns.heading_rad + returns.bearing_rad
    sa, ca = np.sin(az), np.cos(az)
    nan = np.full(m, np.nan)
    empty = _Inversion(
        nan,
        nan,
        nan,
        nan,
        np.zeros(m, bool),
        np.zeros((m, 2)),
        np.zeros((m, 2, n_nodes)),
        np.zeros((m, 2, 2)),
        sa,
        ca,
    )
    if not ssp.top_m <= sonar[2]:
        return empty
    deep = ssp.extended_to(PROFILE_FLOOR_M)
    r, z = _fastray.invert(
        deep,
        source_depth_m=float(sonar[2]),
        two_way_time_s=returns.two_way_time_s,
        elevation_rad=returns.elevation_rad,
    )
    r, z = np.asarray(r, dtype=float), np.asarray(z, dtype=float)
    ok = np.isfinite(r) & np.isfinite(z) & (r > 0.0) & (z > sonar[2] - 1e3)
    if not ok.any():
        return empty
    if not jacobians:  # the inverted points alone (no forward eigenray)
        off = offset[:, 2] - dz_source
        return _Inversion(
            np.where(ok, sonar[0] + offset[:, 0] + r * sa, np.nan),
            np.where(ok, sonar[1] + offset[:, 1] + r * ca, np.nan),
            np.where(ok, z + off, np.nan),
            np.where(ok, r, np.nan),
            ok,
            empty.d_rz_d_zs,
            empty.d_rz_d_speed,
            empty.d_rz_d_meas,
            sa,
            ca,
        )
    idx = np.flatnonzero(ok)
    floor = float(max(z[idx].max(), sonar[2]))
    ext = ssp.extended_to(floor + 1.0)
    # The forward eigenray of each inverted point (Newton starts on the root).
    points = np.stack([r[idx] * sa[idx], r[idx] * ca[idx], z[idx]], axis=1)
    up, _, meas, d_sonar, d_contact, d_speed = _bottom_rays(
        returns, idx, ext, floor, sonar[2], points
    )
    # The forward eigenray must close on the measurement (same ray as the inversion).
    with np.errstate(invalid="ignore"):
        closes = (
            (up >= 0)
            & (np.abs(meas[:, 0] - returns.two_way_time_s[idx]) < 1e-6)
            & (np.abs(meas[:, 1] - returns.elevation_rad[idx]) < 1e-6)
        )
    u = np.stack([sa[idx], ca[idx], np.zeros(idx.size)], axis=1)
    g_contact = d_contact[:, :2, :]  # (q, 2, 3) rows τ, θ
    mat = np.stack(
        [np.einsum("qij,qj->qi", g_contact, u), g_contact[:, :, 2]], axis=2
    )  # (q, 2, 2): columns ∂/∂R, ∂/∂z
    det = mat[:, 0, 0] * mat[:, 1, 1] - mat[:, 0, 1] * mat[:, 1, 0]
    closes &= np.isfinite(det) & (np.abs(det) > 0.0)
    inv = np.zeros_like(mat)
    safe = np.where(closes, det, 1.0)
    inv[:, 0, 0] = mat[:, 1, 1] / safe
    inv[:, 1, 1] = mat[:, 0, 0] / safe
    inv[:, 0, 1] = -mat[:, 0, 1] / safe
    inv[:, 1, 0] = -mat[:, 1, 0] / safe
    d_zs = -np.einsum("qij,qj->qi", inv, d_sonar[:, :2, 2])
    d_speed = -np.einsum("qij,qjn->qin", inv, d_speed[:, :2, :])
    # The node added below the grid moves with the last one.
    if d_speed.shape[2] > n_nodes:
        d_speed = np.concatenate(
            [d_speed[:, :, : n_nodes - 1], d_speed[:, :, n_nodes - 1 :].sum(axis=2, keepdims=True)],
            axis=2,
        )
    good = idx[closes]
    out_ok = np.zeros(m, bool)
    out_ok[good] = True
    east, north, depth, rng = nan.copy(), nan.copy(), nan.copy(), nan.copy()
    rng[good] = r[good]
    depth[good] = z[good] + offset[good, 2] - dz_source
    east[good] = sonar[0] + offset[good, 0] + r[good] * sa[good]
    north[good] = sonar[1] + offset[good, 1] + r[good] * ca[good]
    d_rz_zs = np.zeros((m, 2))
    d_rz_c = np.zeros((m, 2, n_nodes))
    d_rz_meas = np.zeros((m, 2, 2))
    d_rz_zs[good] = d_zs[closes]
    d_rz_c[good] = d_speed[closes]
    d_rz_meas[good] = inv[closes]
    return _Inversion(east, north, depth, rng, out_ok, d_rz_zs, d_rz_c, d_rz_meas, sa, ca)


def seabed_points(returns: FanReturns, model: SspModel, sonar, coefficients=None):
    """The returns inverted to bottom points: ``(east, north, depth, ok)``, each (m,)."""
    inv = _invert(returns, model, sonar, coefficients)
    return inv.east, inv.north, inv.depth, inv.ok


def _profile_rows(z0, c0, bottom_m: float):
    """The nodes continued at constant speed to ``bottom_m`` (as
    :meth:`SoundSpeedProfile.extended_to`), as fresh writable float arrays."""
    if bottom_m <= z0[-1]:
        return np.array(z0, dtype=float), np.array(c0, dtype=float)
    return np.append(z0, bottom_m), np.append(c0, c0[-1])


def seabed_error(
    returns: FanReturns,
    model: SspModel,
    sonar,
    plane,
    coefficients=None,
    *,
    scale_m=None,
    n_iter: int = 2,
    origins_m=None,
):
    """Residuals of the returns against the plane, and Jacobians by sonar, plane and coefficients.

    ``plane`` is one plane (3,) about ``returns.origin_m``, or one per return
    (m, 3) about ``origins_m`` (m, 2): the local plane of each return's
    triangle of the seabed field (:class:`SeabedField`); ``H_plane``'s rows
    are then by each return's own plane.

    Each return's residual is its distance in measurement space from what the
    plane predicts: the point of the plane along the return's beam (its
    horizontal range R) whose forward eigenray's (τ̂, θ̂) is nearest the
    measured (τ, θ) in σ units (Gauss–Newton on R from the inverted point,
    ``n_iter`` steps), the whitened difference's component normal to the
    curve R → (τ̂, θ̂). In metres: times ``scale_m`` (m,), the depth one σ unit
    is worth (a factor's is fixed; None: at this point, 1 / (n̂ · W ∂(τ̂, θ̂)/∂z),
    so that the residual is, to first order, z_i − d(e_i, n_i) of the
    inverted point, positive below the plane). Unlike that depth difference
    of a point inverted from the noisy measurement — whose Jacobians move
    with the noise that makes the residual, a bias that a mission's
    thousands of returns add up (an error in variables) — the distance and
    its Jacobians at the nearest point depend on the noise only through its
    part along the curve, which is independent of the residual. The
    Jacobians are exact at the nearest point (envelope theorem).

    Returns ``(error (m,), H_sonar (m, 3), H_plane (m, 3), H_coeff (m, k), ok (m,))``;
    rows where ``ok`` is False (not invertible, no ray to the plane) are zero.

    Every seabed-factor evaluation of both solvers comes here: a few dozen
    rays, each traced ``n_iter + 1`` times. Done step by step in numpy around
    small compiled calls, most of the time went to the calls' Python and
    numpy overhead, not to the rays; so the returns are inverted from the
    node arrays (:func:`~graphslam.acoustics._fastray.invert_nodes`, no
    profile objects) and each return's whole Gauss–Newton runs in one
    compiled call (:func:`~graphslam.acoustics._fastray._plane_nearest_kernel`,
    the same arithmetic). The numbers are those of the step-by-step
    evaluation, :func:`graphslam.factors._seabed_reference.seabed_error_reference`,
    bit for bit (``tests/test_seabed.py``).
    """
    m = len(returns)
    err = np.zeros(m)
    h_s = np.zeros((m, 3))
    h_p = np.zeros((m, 3))
    h_a = np.zeros((m, model.n_coefficients))
    ok = np.zeros(m, bool)
    if not m:
        return err, h_s, h_p, h_a, ok
    _, z0, c0, speed_jac = model.nodes(coefficients)
    n_nodes = z0.size
    offset = returns.sonar_offset_m
    # Every ray starts from the ping's mean source depth; a return's own vertical
    # offset from it (centimetres: a lever arm under pitch) moves its point with it.
    dz_source = float(offset[:, 2].mean())
    source = np.asarray(sonar, dtype=float) + np.array([0.0, 0.0, dz_source])
    if not float(z0[0]) <= source[2]:
        return err, h_s, h_p, h_a, ok
    # The returns inverted (the start of the search, and which returns are usable).
    deep_z, deep_c = _profile_rows(z0, c0, PROFILE_FLOOR_M)
    r, z = _fastray.invert_nodes(
        deep_z, deep_c, float(source[2]), returns.two_way_time_s, returns.elevation_rad
    )
    r, z = np.asarray(r, dtype=float), np.asarray(z, dtype=float)
    ok = np.isfinite(r) & np.isfinite(z) & (r > 0.0) & (z > source[2] - 1e3)
    if not ok.any():
        return err, h_s, h_p, h_a, ok
    planes = np.broadcast_to(np.asarray(plane, dtype=float), (m, 3))
    origins = np.broadcast_to(
        np.asarray(returns.origin_m if origins_m is None else origins_m, dtype=float), (m, 2)
    )
    idx = np.flatnonzero(ok)
    q = idx.size
    d0, ge, gn = (np.ascontiguousarray(planes[idx, c]) for c in range(3))
    e0, n0 = (np.ascontiguousarray(origins[idx, c]) for c in range(2))
    az = returns.heading_rad + returns.bearing_rad[idx]
    sa, ca = np.sin(az), np.cos(az)
    off = offset[idx]
    off_down = off[:, 2] - dz_source
    rng_m = r[idx]
    # Below the deepest point the rays may reach: the plane under the fan, with room.
    beam = np.stack([sa, ca])
    far = source[:2, None] + off[:, :2].T + rng_m * beam
    plane_depth = d0 + ge * (far[0] - e0) + gn * (far[1] - n0)
    floor = float(max(np.nanmax(z[idx] + off_down), np.nanmax(plane_depth), source[2])) + 50.0
    # Each return's Gauss–Newton on R, compiled: the point of the plane at R along its
    # beam, seen through the eigenray from the mean source (a return's own vertical
    # offset moves its target the other way) continued from the measured launch angle
    # on the branch a bottom return takes (down and direct; launched up, one turn),
    # the full search only where that ray does not reach it; the profile continued
    # below the floor.
    ext_z, ext_c = _profile_rows(z0, c0, floor + 1.0)
    w = np.array([1.0 / returns.sigma_time_s, 1.0 / returns.sigma_elevation_rad])
    hint_theta = returns.elevation_rad[idx]
    launched_up = (hint_theta > 0.0).astype(np.int64)
    along = ge * sa + gn * ca
    good = np.empty(q, dtype=np.int64)
    tangent, diff, g_z, dzs = (np.empty((q, 2)) for _ in range(4))
    tt, east, north, rng_out = (np.empty(q) for _ in range(4))
    d_speed = np.empty((q, 2, ext_z.size))
    args = (
        ext_z, ext_c, source, float(returns.heading_rad), floor, np.stack([d0, ge, gn], axis=1),
        np.stack([e0, n0], axis=1), w, float(returns.sigma_time_s),
        float(returns.sigma_elevation_rad), int(n_iter), sa, ca, np.ascontiguousarray(off),
        off_down, along, rng_m, hint_theta, returns.two_way_time_s[idx], launched_up,
        np.abs(hint_theta), good, tangent, tt, diff, g_z, dzs, d_speed, east, north, rng_out,
    )  # fmt: skip
    run_rows(_fastray._plane_nearest_kernel, args, q)
    good = good.astype(bool)
    # The unit normal of the curve, oriented so that moving the point down is positive.
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    normal /= np.sqrt(np.where(good, tt, 1.0))[:, None]
    down = np.einsum("qi,qi->q", normal, w * g_z)
    normal = np.where((down < 0.0)[:, None], -normal, normal)
    down = np.abs(down)
    good &= np.isfinite(down) & (down > 0.0)
    scale = 1.0 / np.where(good, down, 1.0) if scale_m is None else np.asarray(scale_m, float)[idx]
    r_w = np.einsum("qi,qi->q", normal, diff)
    # d r_w / d q = -n̂ · W ∂(τ̂, θ̂)/∂q at the nearest point.
    n_gz = np.einsum("qi,qi->q", normal, w * g_z)  # per unit of target depth
    d_target = np.empty((q, 3))  # ∂(plane depth at the point)/∂(d0, g_e, g_n)
    d_target[:, 0] = 1.0
    d_target[:, 1] = east - e0
    d_target[:, 2] = north - n0
    hs = np.empty((q, 3))
    hs[:, 0] = -n_gz * ge
    hs[:, 1] = -n_gz * gn
    hs[:, 2] = -np.einsum("qi,qi->q", normal, w * dzs)
    hp = -n_gz[:, None] * d_target
    keep = idx[good]
    ok = np.zeros(m, bool)
    ok[keep] = True
    f = scale[good]
    err[keep] = f * r_w[good]
    h_s[keep] = f[:, None] * hs[good]
    h_p[keep] = f[:, None] * hp[good]
    if model.n_coefficients:
        d_c = d_speed[:, :2, :]
        if d_c.shape[2] > n_nodes:  # the node added below the grid moves with the last one
            d_c = np.concatenate(
                [d_c[:, :, : n_nodes - 1], d_c[:, :, n_nodes - 1 :].sum(axis=2, keepdims=True)],
                axis=2,
            )
        ha = -np.einsum("qi,qin->qn", normal * w, d_c) @ speed_jac
        h_a[keep] = f[:, None] * ha[good]
    return err, h_s, h_p, h_a, ok


def seabed_sigmas(
    returns: FanReturns,
    model: SspModel,
    sonar,
    plane,
    coefficients=None,
    *,
    roughness_m: float,
    representation: bool = False,
    with_scale: bool = False,
):
    """1σ of each residual at a linearization point (m); NaN where it cannot be inverted.

    ``plane``: one (3,), or each return's own (m, 3) (only its slopes matter here).

    σ² = roughness² + (∂e/∂τ σ_τ)² + (∂e/∂θ σ_θ)² + (∂e/∂φ σ_φ)², and with
    ``representation`` the EOF basis' representation error J Σ_r Jᵀ. With
    ``with_scale``, ``(σ, scale)``: the (τ, θ) part alone, the depth one σ
    unit of the measurement is worth, which a factor's residual
    (:func:`seabed_error`'s ``scale_m``) keeps fixed.
    """
    inv = _invert(returns, model, sonar, coefficients)
    ok = inv.ok
    planes = np.broadcast_to(np.asarray(plane, dtype=float), (len(returns), 3))
    ge, gn = planes[:, 1], planes[:, 2]
    along = ge * inv.sin_az + gn * inv.cos_az
    across = ge * inv.cos_az - gn * inv.sin_az  # ∂(plane depth)/∂az per unit range
    d_meas = inv.d_rz_d_meas[:, 1, :] - along[:, None] * inv.d_rz_d_meas[:, 0, :]
    var_meas = (d_meas[:, 0] * returns.sigma_time_s) ** 2 + (
        d_meas[:, 1] * returns.sigma_elevation_rad
    ) ** 2
    var = (
        roughness_m**2
        + var_meas
        + (np.nan_to_num(inv.range_m) * across * returns.sigma_bearing_rad) ** 2
    )
    if representation and model.basis is not None:
        d_c = inv.d_rz_d_speed[:, 1, :] - along[:, None] * inv.d_rz_d_speed[:, 0, :]
        var = var + np.einsum("qi,ij,qj->q", d_c, model.basis.residual_cov_m2s2, d_c)
    sigma = np.where(ok, np.sqrt(var), np.nan)
    if with_scale:
        return sigma, np.where(ok, np.sqrt(var_meas), np.nan)
    return sigma


def _huber_rows(u: np.ndarray, k: float | None):
    """Square-root-ρ residuals of whitened u and their derivative (Huber, per row)."""
    if k is None:
        return u, np.ones_like(u)
    a = np.abs(u)
    big = a > k
    out = u.copy()
    scale = np.ones_like(u)
    root = np.sqrt(np.maximum(2.0 * k * a - k * k, 0.0))
    out[big] = np.sign(u[big]) * root[big]
    scale[big] = k / root[big]
    return out, scale


def seabed_factor(
    k: int,
    patch: int,
    returns: FanReturns,
    model: SspModel,
    sigmas_m: np.ndarray,
    *,
    epoch: int = 0,
    huber_k: float | None = 3.0,
    stats: FactorStats | None = None,
    scale_m=None,
    field: FieldSupport | None = None,
) -> gtsam.CustomFactor:
    """The seabed factor on X(k), S(patch) (and A(epoch) with EOFs, and the field's nodes).

    ``sigmas_m`` (m,) whiten the residuals (from :func:`seabed_sigmas` at
    the initial guess; a noise model is fixed for a factor's life), and
    ``scale_m`` (m,), the depth a σ unit of the measurement is worth (its
    ``with_scale`` part), fixes the residual's metres (None: the σ of the
    measurement alone, sqrt(σ² − roughness²) is not known here, so the
    scale at the first evaluation, then kept). Rows with a non-finite σ or
    scale are dropped. Each row has its own Huber kernel of threshold
    ``huber_k`` σ (None: Gaussian).

    With ``field`` (each return's triangle of the seabed field,
    :mod:`graphslam.factors.seabed_field`) the seabed under a return is its
    patch plane plus the field's plane of its triangle, and the factor is
    also on those nodes ``G``, after X, S (and A).
    """
    sig = np.asarray(sigmas_m, dtype=float)
    keep = np.isfinite(sig) & (sig > 0)
    if scale_m is not None:
        scale_m = np.asarray(scale_m, dtype=float)
        keep &= np.isfinite(scale_m) & (scale_m > 0)
    if not keep.any():
        raise ValueError("seabed_factor: no return with a finite sigma")
    sub = returns.subset(keep)
    w = 1.0 / sig[keep]
    m = int(keep.sum())
    with_eof = model.n_coefficients > 0
    keys = [X(k), S(patch)]
    if with_eof:
        keys.append(A(epoch))
    n_fixed = len(keys)
    lift = None
    if field is not None:
        field = field.subset(keep)
        node_keys = field.keys()
        keys += node_keys
        lift = _FieldLift(field, node_keys, returns.origin_m)
    noise = gtsam.noiseModel.Unit.Create(m)
    last = LastPoint()

    scale = None if scale_m is None else scale_m[keep]
    fixed = {}

    def evaluate(sonar, plane, coeff, nodes):
        planes, origins = (plane, None) if lift is None else lift.planes(plane, nodes)
        if "scale" not in fixed:
            fixed["scale"] = scale
            if scale is None:
                fixed["scale"] = seabed_sigmas(
                    sub, model, sonar, planes, coeff, roughness_m=0.0, with_scale=True
                )[1]
        result = seabed_error(
            sub, model, sonar, planes, coeff, scale_m=fixed["scale"], origins_m=origins
        )
        if stats is not None:
            stats.evaluations += 1
            stats.inactive += int(not result[4].all())
        return result

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        sonar = values.atVector(keys[0])
        plane = values.atVector(keys[1])
        coeff = values.atVector(keys[2]) if with_eof else None
        nodes = None
        point = sonar.tobytes() + plane.tobytes() + (coeff.tobytes() if with_eof else b"")
        if lift is not None:
            nodes = np.array([values.atVector(key)[0] for key in keys[n_fixed:]])
            point += nodes.tobytes()
        err, h_s, h_p, h_a, ok = last.get(point, lambda: evaluate(sonar, plane, coeff, nodes))
        u, scale = _huber_rows(err * w, huber_k)
        if H is not None:
            f = (scale * w)[:, None]
            H[0] = f * h_s
            if lift is None:
                H[1] = f * h_p
            else:
                h_patch, h_nodes = lift.jacobians(h_p)
                H[1] = f * h_patch
                for c in range(h_nodes.shape[1]):
                    H[n_fixed + c] = f * h_nodes[:, c : c + 1]
            if with_eof:
                H[2] = f * h_a
        return u

    return gtsam.CustomFactor(noise, keys, error)


class _FieldLift:
    """Each return's local plane from its patch plane and its triangle's nodes, and
    the chain rule back: plane_i = P_i S + F_i f[vertices_i], about vertex 0 of the
    triangle, with P_i = [[1, Δe_i, Δn_i], [0, 1, 0], [0, 0, 1]] (Δ: vertex 0 from
    the patch origin) and F_i the field's ``to_plane``."""

    def __init__(self, field: FieldSupport, node_keys: list[int], patch_origin) -> None:
        column = {key: c for c, key in enumerate(node_keys)}
        self.columns = np.array(
            [[column[field_key(i, j)] for i, j in row] for row in field.vertices.tolist()],
            dtype=np.int64,
        ).reshape(len(field), 3)
        self.n_nodes = len(node_keys)
        self.origins = field.origins_m
        self.to_plane = field.to_plane
        self.offset = field.origins_m - np.asarray(patch_origin, dtype=float)[None, :]

    def planes(self, plane, nodes) -> tuple[np.ndarray, np.ndarray]:
        """Each return's plane (m, 3) about its origin (m, 2)."""
        d0, ge, gn = (float(v) for v in plane)
        out = np.einsum("qij,qj->qi", self.to_plane, nodes[self.columns])
        out[:, 0] += d0 + ge * self.offset[:, 0] + gn * self.offset[:, 1]
        out[:, 1] += ge
        out[:, 2] += gn
        return out, self.origins

    def jacobians(self, h_planes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(∂/∂S (m, 3), ∂/∂nodes (m, n_nodes)) from ∂/∂(each return's plane) (m, 3)."""
        h_patch = h_planes.copy()
        h_patch[:, 1] += h_planes[:, 0] * self.offset[:, 0]
        h_patch[:, 2] += h_planes[:, 0] * self.offset[:, 1]
        per_vertex = np.einsum("qi,qij->qj", h_planes, self.to_plane)
        h_nodes = np.zeros((h_planes.shape[0], self.n_nodes))
        rows = np.repeat(np.arange(h_planes.shape[0]), 3)
        np.add.at(h_nodes, (rows, self.columns.reshape(-1)), per_vertex.reshape(-1))
        return h_patch, h_nodes


def on_seabed_factor(
    j: int, patch: int, origin_m, sigma_m: float, field: FieldSupport | None = None
) -> gtsam.CustomFactor:
    """A bottom contact lies on its patch's seabed: L_z - d(L_e, L_n) ~ N(0, σ²), on L(j), S(p).

    σ covers the object's height and the roughness about the plane. With
    ``field`` (the contact's triangle, one row) the seabed is the plane plus
    the field's plane of that triangle, and the factor is also on its three
    nodes.
    """
    e0, n0 = (float(v) for v in origin_m)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_m))
    keys = [L(j), S(patch)]
    if field is not None:
        keys += [field_key(a, b) for a, b in field.vertices[0].tolist()]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        c = values.atVector(keys[0])
        d0, ge, gn = values.atVector(keys[1])
        de, dn = c[0] - e0, c[1] - n0
        depth = d0 + ge * de + gn * dn
        slope_e, slope_n = ge, gn
        if field is not None:
            f = np.array([values.atVector(key)[0] for key in keys[2:]])
            weights = field.weights(0, c[0], c[1])
            _, fe, fn = field.to_plane[0] @ f
            depth += weights @ f
            slope_e, slope_n = ge + fe, gn + fn
        if H is not None:
            H[0] = np.array([[-slope_e, -slope_n, 1.0]])
            H[1] = np.array([[-1.0, -de, -dn]])
            if field is not None:
                for v in range(3):
                    H[2 + v] = np.array([[-weights[v]]])
        return np.array([c[2] - depth])

    return gtsam.CustomFactor(noise, keys, error)


def fit_plane(east, north, depth, origin_m, *, n_iter: int = 5) -> np.ndarray | None:
    """Robust least-squares plane (d0, g_e, g_n) about ``origin_m`` (3σ MAD trimming)."""
    e, n, z = (np.asarray(v, dtype=float) for v in (east, north, depth))
    ok = np.isfinite(e) & np.isfinite(n) & np.isfinite(z)
    if ok.sum() < 3:
        return None
    a = np.stack([np.ones(ok.sum()), e[ok] - origin_m[0], n[ok] - origin_m[1]], axis=1)
    zz = z[ok]
    keep = np.ones(zz.size, bool)
    coef = None
    for _ in range(n_iter):
        if keep.sum() < 3:
            break
        coef, *_ = np.linalg.lstsq(a[keep], zz[keep], rcond=None)
        res = zz - a @ coef
        mad = 1.4826 * np.median(np.abs(res[keep]))
        keep = np.abs(res) <= 3.0 * mad + 1e-9
    return coef
