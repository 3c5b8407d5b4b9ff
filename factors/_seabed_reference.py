"""The seabed factor's error evaluation as it was before its lean path: the reference.

:func:`seabed_error_reference` is :func:`graphslam.factors.seabed.seabed_error`
as it stood before the evaluation was made cheaper (commit eb67de1): each
Gauss-Newton step through the public :func:`~graphslam.acoustics.measurement.fls_many`
(its conversions and broadcasts), the returns inverted through
:func:`graphslam.acoustics._fastray.invert` (profiles built and validated per
call). It is kept, unchanged, so that ``tests/test_seabed.py`` and
``benchmarks/bench_seabed.py`` can compare the lean path's residuals,
Jacobians and time against it in one process. Not used by the solvers.
"""

from __future__ import annotations

import numpy as np

from graphslam.acoustics import _fastray
from graphslam.acoustics.measurement import MIN_ROWS_PER_THREAD, _thread_pool, _threads
from graphslam.acoustics.model import SspModel
from graphslam.acoustics.ssp import PROFILE_FLOOR_M
from graphslam.factors.seabed import FanReturns, _Inversion


def fls_many(
    depth_m,
    speed_mps,
    n_nodes,
    profile,
    sonar,
    heading_rad,
    contact,
    bottom_depth_m,
    elevation_hint_rad,
    two_way_time_hint_s,
    sigma_time_s,
    sigma_elevation_rad,
    *,
    track=None,
):
    """:func:`~graphslam.acoustics.measurement.fls_many` as it was (its conversions, broadcasts
    and row copies per call), the same results."""
    # C-ordered, writable (numba compiles read-only arrays, e.g. broadcasts, apart).
    z_all = np.require(depth_m, float, ["C", "W"])
    c_all = np.require(speed_mps, float, ["C", "W"])
    n_nodes = np.require(n_nodes, np.int64, ["C", "W"])
    profile = np.require(profile, np.int64, ["C", "W"])
    sonar = np.require(sonar, float, ["C", "W"]).reshape(-1, 3)
    contact = np.require(contact, float, ["C", "W"]).reshape(-1, 3)
    n = sonar.shape[0]
    columns = [
        np.array(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
        for x in (heading_rad, bottom_depth_m, elevation_hint_rad, two_way_time_hint_s,
                  sigma_time_s, sigma_elevation_rad)
    ]  # fmt: skip
    heading, bottom, hint_theta, hint_tau, s_tau, s_theta = columns
    top = z_all[profile, 0]
    end = z_all[profile, n_nodes[profile] - 1]
    r = np.hypot(contact[:, 0] - sonar[:, 0], contact[:, 1] - sonar[:, 1])
    sz, cz = sonar[:, 2], contact[:, 2]
    with np.errstate(invalid="ignore"):
        ok = (top <= sz) & (sz <= bottom) & (bottom <= end) & (top <= cz) & (cz <= bottom)
        ok &= r > 0.0
    if track is None:
        up0, nt0, theta0 = np.full(n, -1), np.zeros(n), np.full(n, np.nan)
    else:
        up0, nt0, theta0 = track
    up0 = np.array(np.broadcast_to(up0, (n,)), dtype=np.int64)
    nt0 = np.array(np.broadcast_to(nt0, (n,)), dtype=np.int64)
    theta0 = np.array(np.broadcast_to(theta0, (n,)), dtype=float)
    up = np.full(n, -2, dtype=np.int64)
    turns = np.full(n, -1, dtype=np.int64)
    meas = np.full((n, 3), np.nan)
    d_sonar = np.full((n, 3, 3), np.nan)
    d_contact = np.full((n, 3, 3), np.nan)
    d_speed = np.zeros((n, 3, z_all.shape[1]))
    rows = np.flatnonzero(ok)
    if rows.size:
        out = (
            np.empty(rows.size, dtype=np.int64),
            np.empty(rows.size, dtype=np.int64),
            np.empty((rows.size, 3)),
            np.empty((rows.size, 3, 3)),
            np.empty((rows.size, 3, 3)),
            np.zeros((rows.size, 3, z_all.shape[1])),
        )
        args = (
            z_all, c_all, n_nodes, profile[rows], sonar[rows], heading[rows], contact[rows],
            bottom[rows], hint_theta[rows], hint_tau[rows], s_tau[rows], s_theta[rows], 4,
            theta0[rows], up0[rows], nt0[rows], *out,
        )  # fmt: skip
        # The kernel releases the GIL: one slice of the rows per CPU, this thread
        # tracing the first.
        n_jobs = max(1, min(_threads(), rows.size // MIN_ROWS_PER_THREAD))
        cuts = np.linspace(0, rows.size, n_jobs + 1).astype(int)
        jobs = list(zip(cuts[:-1], cuts[1:], strict=True))
        pool = _thread_pool() if len(jobs) > 1 else None
        others = [pool.submit(_fastray._fls_many_kernel, *args, a, b) for a, b in jobs[1:]]
        _fastray._fls_many_kernel(*args, *jobs[0])
        for done in others:
            done.result()
        for full, part in zip((up, turns, meas, d_sonar, d_contact, d_speed), out, strict=True):
            full[rows] = part
    return up, turns, meas, d_sonar, d_contact, d_speed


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


def _plane_rays(returns, model, sonar, plane, coefficients, idx, rng_m, ext, floor, dz_source):
    """Forward eigenrays of returns ``idx`` to the points of the plane at horizontal ranges
    ``rng_m`` along their beams: ``(up, meas (q, 2), d_sonar_z (q, 2), g_z (q, 2),
    g_r (q, 2), d_speed (q, 2, nodes), east, north)``."""
    offset = returns.sonar_offset_m[idx]
    az = returns.heading_rad + returns.bearing_rad[idx]
    sa, ca = np.sin(az), np.cos(az)
    d0, ge, gn = (float(v) for v in plane)
    e0, n0 = returns.origin_m
    east = sonar[0] + offset[:, 0] + rng_m * sa
    north = sonar[1] + offset[:, 1] + rng_m * ca
    depth = d0 + ge * (east - e0) + gn * (north - n0)
    # The ray from the ping's mean source depth; a return's own vertical offset moves
    # its target the other way (as in the inversion).
    target = depth - (offset[:, 2] - dz_source)
    up, _, meas, d_sonar, d_contact, d_speed = _bottom_rays(
        returns, idx, ext, floor, sonar[2],
        np.stack([rng_m * sa, rng_m * ca, np.minimum(target, floor)], axis=1),
    )  # fmt: skip
    g_z = d_contact[:, :2, 2]
    g_r = np.einsum("qij,qj->qi", d_contact[:, :2, :2], np.stack([sa, ca], axis=1))
    return up, meas[:, :2], d_sonar[:, :2, 2], g_z, g_r, d_speed[:, :2, :], east, north


def seabed_error_reference(
    returns: FanReturns,
    model: SspModel,
    sonar,
    plane,
    coefficients=None,
    *,
    scale_m=None,
    n_iter: int = 2,
):
    """Residuals of the returns against the plane, and Jacobians by sonar, plane and coefficients.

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
    """
    m = len(returns)
    err = np.zeros(m)
    h_s = np.zeros((m, 3))
    h_p = np.zeros((m, 3))
    h_a = np.zeros((m, model.n_coefficients))
    inv = _invert(returns, model, sonar, coefficients, jacobians=False)
    ok = inv.ok.copy()
    if not ok.any():
        return err, h_s, h_p, h_a, ok
    ssp = model.nodes(coefficients)[0]
    n_nodes = ssp.n_nodes
    offset = returns.sonar_offset_m
    dz_source = float(offset[:, 2].mean())
    source = np.asarray(sonar, dtype=float) + np.array([0.0, 0.0, dz_source])
    d0, ge, gn = (float(v) for v in plane)
    e0, n0 = returns.origin_m
    idx = np.flatnonzero(ok)
    rng_m = inv.range_m[idx].copy()
    # Below the deepest point the rays may reach: the plane under the fan, with room.
    beam = np.stack([inv.sin_az[idx], inv.cos_az[idx]])
    far = source[:2, None] + offset[idx, :2].T + rng_m * beam
    plane_depth = d0 + ge * (far[0] - e0) + gn * (far[1] - n0)
    floor = float(max(np.nanmax(inv.depth[idx]), np.nanmax(plane_depth), source[2])) + 50.0
    ext = ssp.extended_to(floor + 1.0)
    w = np.array([1.0 / returns.sigma_time_s, 1.0 / returns.sigma_elevation_rad])
    meas = np.stack([returns.two_way_time_s[idx], returns.elevation_rad[idx]], axis=1)
    along = ge * inv.sin_az[idx] + gn * inv.cos_az[idx]
    for it in range(n_iter + 1):

        up, pred, dzs, g_z, g_r, d_speed, east, north = _plane_rays(
            returns, model, source, plane, coefficients, idx, rng_m, ext, floor, dz_source
        )
        good = (up >= 0) & np.all(np.isfinite(pred), axis=1)
        tangent = w * (g_r + along[:, None] * g_z)  # whitened ∂(τ̂, θ̂)/∂R along the plane
        diff = w * (meas - pred)
        tt = np.einsum("qi,qi->q", tangent, tangent)
        good &= np.isfinite(tt) & (tt > 0.0)
        if it == n_iter:
            break
        step = np.where(good, np.einsum("qi,qi->q", tangent, diff) / np.where(good, tt, 1.0), 0.0)
        rng_m = np.maximum(rng_m + step, 1e-3)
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
    d_target = np.zeros((idx.size, 3))  # ∂(plane depth at the point)/∂(d0, g_e, g_n)
    d_target[:, 0] = 1.0
    d_target[:, 1] = east - e0
    d_target[:, 2] = north - n0
    hs = np.zeros((idx.size, 3))
    hs[:, 0] = -n_gz * ge
    hs[:, 1] = -n_gz * gn
    hs[:, 2] = -np.einsum("qi,qi->q", normal, w * dzs)
    hp = -n_gz[:, None] * d_target
    if model.n_coefficients:
        d_c = d_speed
        if d_c.shape[2] > n_nodes:
            d_c = np.concatenate(
                [d_c[:, :, : n_nodes - 1], d_c[:, :, n_nodes - 1 :].sum(axis=2, keepdims=True)],
                axis=2,
            )
        ha = -np.einsum("qi,qin->qn", normal * w, d_c) @ model.speed_jacobian()
    keep = idx[good]
    ok = np.zeros(m, bool)
    ok[keep] = True
    f = scale[good]
    err[keep] = f * r_w[good]
    h_s[keep] = f[:, None] * hs[good]
    h_p[keep] = f[:, None] * hp[good]
    if model.n_coefficients:
        h_a[keep] = f[:, None] * ha[good]
    return err, h_s, h_p, h_a, ok
