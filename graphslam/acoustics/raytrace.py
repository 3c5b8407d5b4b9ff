"""Exact ray tracing through piecewise-linear sound speed profiles.

In a layer of constant gradient g a ray is a circular arc of radius
1/(p|g|) (straight when g = 0), so range, travel time and their derivatives
across a layer have closed forms and nothing here integrates numerically.
The textbook forms Δr = (s_a - s_b)/(p g), Δt = (atanh s_a - atanh s_b)/g
(s = |sin θ| = sqrt(1 - p²c²), p = cos θ / c the ray parameter) lose all
precision as g -> 0, so every kernel below uses an algebraically equivalent
form without the division by g (see DESIGN.md, Acoustics).

This module traces *launched* rays: to a travel time (the sonar inversion),
to a range, to a depth, or sampled along its path for plots. Solving for the
rays that join two points is :mod:`graphslam.acoustics.eigenray`.

Conventions: depth z positive down, elevation θ positive UP, one-way times,
vectorized over rays (inputs broadcast to a common 1-D shape). A ray that
leaves the profile (through its top or bottom node) before reaching what was
asked returns NaN there: reflections are not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphslam.acoustics.ssp import SoundSpeedProfile

# Elevations are clipped this far from +-90 deg: a vertical ray has p = 0,
# where the arc formulas have removable singularities.
_MAX_ELEVATION_RAD = np.pi / 2 - 1e-9


# ---------------------------------------------------------------------------
# closed-form kernels (all vectorized; no Python loops over rays)
# ---------------------------------------------------------------------------


def vertical_sine(p, c):
    """s = sqrt(1 - p²c²) computed as sqrt((1 - pc)(1 + pc)); 0 past a turning point."""
    pc = p * c
    return np.sqrt(np.maximum((1.0 - pc) * (1.0 + pc), 0.0))


def atanh_ratio(x):
    """atanh(x)/x, exact to rounding for every |x| < 1 (1 at x = 0)."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-4
    xs = np.where(small, 0.5, x)
    x2 = np.where(small, x, 0.0) ** 2
    return np.where(small, 1.0 + x2 / 3.0 + x2 * x2 / 5.0, np.arctanh(xs) / xs)


def sinh_ratio(x):
    """sinh(x)/x, exact to rounding (1 at x = 0)."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-4
    xs = np.where(small, 1.0, x)
    x2 = np.where(small, x, 0.0) ** 2
    return np.where(small, 1.0 + x2 / 6.0 + x2 * x2 / 120.0, np.sinh(xs) / xs)


def segment_range_time(p, c_a, c_b, s_a, s_b, dz):
    """Range, time and d(range)/dp across a non-turning segment of a linear layer.

    Parameters
    ----------
    p : array_like
        Ray parameter (s/m).
    c_a, c_b : array_like
        Speeds at the two ends (m/s); the order does not matter.
    s_a, s_b : array_like
        ``vertical_sine(p, c)`` at the two ends (passed in because callers
        often have them, e.g. exactly ``|sin θ|`` at the source).
    dz : array_like
        Thickness |z_b - z_a| (m), >= 0.

    Returns
    -------
    range_m, time_s, drange_dp : ndarray
        Horizontal range, one-way travel time and the derivative of the range
        with respect to p at fixed end depths (m²/s). ``drange_dp`` diverges
        as either end approaches a turning point (s -> 0).
    """
    range_m, drange_dp = segment_range(p, c_a, c_b, s_a, s_b, dz)
    return range_m, segment_time(p, c_a, c_b, s_a, s_b, dz), drange_dp


def segment_range(p, c_a, c_b, s_a, s_b, dz):
    """Range and d(range)/dp of :func:`segment_range_time` alone (no time: cheaper)."""
    s_sum = s_a + s_b
    c_sum = c_a + c_b
    range_m = p * c_sum * dz / s_sum
    drange_dp = dz * c_sum / (s_sum * s_a * s_b)
    return range_m, drange_dp


def segment_time(p, c_a, c_b, s_a, s_b, dz):
    """One-way time of :func:`segment_range_time` alone."""
    s_sum = s_a + s_b
    c_sum = c_a + c_b
    # Δt = K atanh(gK)/(gK), K chosen so that no division by g occurs.
    k = dz * c_sum * (1.0 + s_a * s_b) / (s_sum * (c_a * c_a + c_b * c_b - (p * c_a * c_b) ** 2))
    g_k = (c_b - c_a) * k / np.where(dz > 0, dz, 1.0)
    return k * atanh_ratio(np.abs(g_k))


def turn_range_time(p, c_a, s_a, c_o, h):
    """Range, time and d(range)/dp from a node to the turning point inside its layer.

    The layer runs from the node (speed ``c_a``) to its other node (speed
    ``c_o`` >= 1/p, so the ray turns inside), thickness ``h``; the ray
    starts at the node and the results cover node -> vertex only (double
    them for node -> vertex -> node).
    """
    dc = c_o - c_a
    range_m = s_a * h / (p * dc)
    time_s = np.arctanh(np.minimum(s_a, 1.0 - 1e-16)) * h / dc
    drange_dp = -h / (s_a * p * p * dc)
    return range_m, time_s, drange_dp


# ---------------------------------------------------------------------------
# launched rays: a layer-by-layer walker
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Medium:
    """The profile with the source inserted as a node, as plain arrays."""

    z: np.ndarray  # node depths
    c: np.ndarray  # node speeds
    source_node: int
    reflect_surface: bool = False

    @classmethod
    def build(
        cls, ssp: SoundSpeedProfile, source_depth_m: float, reflect_surface: bool = False
    ) -> _Medium:
        ssp.check_covers(source_depth_m, what="source depth")
        if reflect_surface and ssp.top_m != 0.0:
            raise ValueError(
                f"surface reflection needs a profile starting at the surface, this one starts "
                f"at {ssp.top_m} m" + (f" ({ssp.source})" if ssp.source else "")
            )
        aug = ssp.with_nodes([source_depth_m])
        k = int(np.flatnonzero(aug.depth_m == source_depth_m)[0])
        return cls(
            z=np.asarray(aug.depth_m),
            c=np.asarray(aug.speed_mps),
            source_node=k,
            reflect_surface=reflect_surface,
        )

    @property
    def gradient(self) -> np.ndarray:
        return np.diff(self.c) / np.diff(self.z)


def _launch(medium: _Medium, elevation_rad):
    th = np.clip(np.asarray(elevation_rad, dtype=float), -_MAX_ELEVATION_RAD, _MAX_ELEVATION_RAD)
    c_s = medium.c[medium.source_node]
    p = np.cos(th) / c_s
    # Signed vertical sine, positive DOWN (elevation is positive up).
    sigma = -np.sin(th)
    return th, p, sigma


def _in_layer_by_time(p, c_a, sigma_a, g, t):
    """Advance a ray by time t inside one linear layer: (Δr, Δz, sigma_b).

    With u = atanh(sigma), u decreases linearly in time at rate g; the ray
    passes smoothly through a turning point (sigma changes sign).
    """
    u_a = np.arctanh(np.clip(sigma_a, -1 + 1e-16, 1 - 1e-16))
    u_b = u_a - g * t
    sech_b = 1.0 / np.cosh(u_b)
    dr = t * sinh_ratio(g * t) * c_a * sech_b
    dz = np.sinh(0.5 * (u_a + u_b)) * t * sinh_ratio(0.5 * g * t) * c_a * sech_b
    return dr, dz, np.tanh(u_b)


def _in_layer_by_range(p, c_a, sigma_a, g, dr):
    """Advance a ray by range dr inside one linear layer: (Δt, Δz, sigma_b)."""
    sigma_b = sigma_a - p * g * dr
    denom = 1.0 - sigma_a * sigma_b
    x = p * g * dr / denom
    dt = p * dr / denom * atanh_ratio(x)
    # Δz from the arc: Δz = (c_b - c_a)/g = (s_b... ) written without 1/g:
    # c = sqrt(1 - sigma^2)/p, so Δc = (sigma_a^2 - sigma_b^2)/(p (sqrt_a + sqrt_b)).
    root_a = np.sqrt(np.maximum(1.0 - sigma_a**2, 0.0))
    root_b = np.sqrt(np.maximum(1.0 - sigma_b**2, 0.0))
    # (sigma_a^2 - sigma_b^2)/g = (sigma_a + sigma_b) p dr
    dz = (sigma_a + sigma_b) * dr / (root_a + root_b)
    return dt, dz, sigma_b


@np.errstate(divide="ignore", invalid="ignore")
def _walk(medium: _Medium, elevation_rad, stop_value, mode: str, max_steps: int | None = None):
    """Walk rays layer by layer until a time, range or depth is reached.

    Returns (range, depth, time, sigma, ok) at the stopping point.
    ``mode`` is "time", "range" or "depth" (first crossing of a depth).
    """
    th, p, sigma0 = _launch(medium, elevation_rad)
    target = np.asarray(stop_value, dtype=float)
    th, p, sigma0, target = np.broadcast_arrays(th, p, sigma0, target)
    n_ray = p.size
    p = p.ravel().copy()
    sigma = sigma0.ravel().copy()
    target = target.ravel().copy()
    z_n, c_n, g_n = medium.z, medium.c, medium.gradient
    n_layers = g_n.size

    node = np.full(n_ray, medium.source_node)
    # A horizontal launch bends toward the slower side; give it that sign.
    flat = sigma == 0.0
    if flat.any():
        k = medium.source_node
        below_slower = k + 1 < c_n.size and c_n[min(k + 1, c_n.size - 1)] < c_n[k]
        above_slower = k > 0 and c_n[max(k - 1, 0)] < c_n[k]
        sigma[flat] = -1e-300 if (above_slower and not below_slower) else 1e-300
    r = np.zeros(n_ray)
    t = np.zeros(n_ray)
    out_r = np.full(n_ray, np.nan)
    out_z = np.full(n_ray, np.nan)
    out_t = np.full(n_ray, np.nan)
    out_sigma = np.full(n_ray, np.nan)
    active = np.isfinite(target) & (target >= 0.0 if mode != "depth" else np.isfinite(target))
    if mode == "depth":
        # Already there: zero-length path.
        at = active & (target == z_n[node])
        out_r[at], out_z[at], out_t[at], out_sigma[at] = 0.0, target[at], 0.0, sigma[at]
        active &= ~at
    max_steps = max_steps or 4 * n_layers + 16
    for _ in range(max_steps * 8):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        nd = node[idx]
        down = sigma[idx] > 0
        if medium.reflect_surface:
            # Specular reflection at a pressure-release sea surface.
            bounce = ~down & (nd == 0)
            sigma[idx[bounce]] = -sigma[idx[bounce]]
            down = down | bounce
        layer = np.where(down, nd, nd - 1)
        outside = (layer < 0) | (layer >= n_layers)
        if outside.any():
            active[idx[outside]] = False
            idx, nd, down, layer = idx[~outside], nd[~outside], down[~outside], layer[~outside]
        pp = p[idx]
        sg = sigma[idx]
        c_a = c_n[nd]
        far = np.where(down, nd + 1, nd - 1)
        c_far = c_n[far]
        g = g_n[layer]
        h = np.abs(z_n[far] - z_n[nd])
        s_a = np.abs(sg)
        turns = pp * c_far >= 1.0
        s_far = vertical_sine(pp, c_far)
        # Full traversal of this layer (to the far node, or to the vertex and back).
        seg_r, seg_t, _ = segment_range_time(pp, c_a, c_far, s_a, s_far, h)
        trn_r, trn_t, _ = turn_range_time(pp, c_a, s_a, c_far, h)
        full_r = np.where(turns, 2.0 * trn_r, seg_r)
        full_t = np.where(turns, 2.0 * trn_t, seg_t)
        next_node = np.where(turns, nd, far)
        next_sigma = np.where(turns, -sg, np.sign(sg) * s_far)
        rem = target[idx] - (t[idx] if mode == "time" else r[idx])
        if mode == "depth":
            zt = target[idx]
            lo = np.minimum(z_n[nd], z_n[far])
            hi = np.maximum(z_n[nd], z_n[far])
            inside = (zt >= lo) & (zt <= hi) & (zt != z_n[nd])
            # A turning ray only reaches the depths between the node and its vertex.
            c_t = np.interp(zt, z_n, c_n)
            finish = inside & (~turns | (pp * c_t < 1.0))
        else:
            finish = rem <= full_r if mode == "range" else rem <= full_t
        # Rays finishing inside this layer.
        if finish.any():
            f = np.flatnonzero(finish)
            gi = idx[f]
            if mode == "time":
                dr, dz, sb = _in_layer_by_time(pp[f], c_a[f], sg[f], g[f], rem[f])
                out_t[gi] = target[gi]
                out_r[gi] = r[gi] + dr
                out_z[gi] = z_n[nd[f]] + dz
            elif mode == "range":
                dt, dz, sb = _in_layer_by_range(pp[f], c_a[f], sg[f], g[f], rem[f])
                out_r[gi] = target[gi]
                out_t[gi] = t[gi] + dt
                out_z[gi] = z_n[nd[f]] + dz
            else:
                zt = target[gi]
                c_t = np.interp(zt, z_n, c_n)
                s_t = vertical_sine(pp[f], c_t)
                dr, dt, _ = segment_range_time(
                    pp[f], c_a[f], c_t, s_a[f], s_t, np.abs(zt - z_n[nd[f]])
                )
                out_r[gi] = r[gi] + dr
                out_t[gi] = t[gi] + dt
                out_z[gi] = zt
                sb = np.sign(sg[f]) * s_t
            out_sigma[gi] = sb
            active[gi] = False
        cont = ~finish
        if cont.any():
            ci = idx[cont]
            r[ci] += full_r[cont]
            t[ci] += full_t[cont]
            node[ci] = next_node[cont]
            sigma[ci] = next_sigma[cont]
    shape = th.shape
    ok = np.isfinite(out_r)
    return (
        out_r.reshape(shape),
        out_z.reshape(shape),
        out_t.reshape(shape),
        out_sigma.reshape(shape),
        ok.reshape(shape),
    )


def _elevation_from_sigma(sigma):
    return -np.arcsin(np.clip(sigma, -1.0, 1.0))


@dataclass(frozen=True, kw_only=True)
class RayPoint:
    """Where launched rays are at a stopping condition (arrays of one shape).

    Attributes
    ----------
    range_m, depth_m, time_s : ndarray
        Horizontal range (m), depth (m, down) and one-way time (s); NaN
        where the ray left the profile first.
    elevation_rad : ndarray
        Local ray elevation there (rad, positive up).
    """

    range_m: np.ndarray
    depth_m: np.ndarray
    time_s: np.ndarray
    elevation_rad: np.ndarray


def _point(res) -> RayPoint:
    r, z, t, sigma, _ = res
    return RayPoint(range_m=r, depth_m=z, time_s=t, elevation_rad=_elevation_from_sigma(sigma))


def trace_to_time(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    elevation_rad,
    time_s,
    reflect_surface: bool = False,
) -> RayPoint:
    """Where rays launched at ``elevation_rad`` are after one-way ``time_s``.

    With ``reflect_surface`` a ray reaching the sea surface (a profile
    starting at 0 m) is reflected specularly instead of being lost.

    Examples
    --------
    Isovelocity water: a ray launched 30 deg down travels c t along a line.

    >>> ssp = SoundSpeedProfile(depth_m=[0.0, 500.0], speed_mps=[1500.0, 1500.0])
    >>> pt = trace_to_time(ssp, source_depth_m=50.0, elevation_rad=-np.pi / 6, time_s=0.2)
    >>> round(float(pt.range_m), 6), round(float(pt.depth_m), 6)
    (259.807621, 200.0)
    """
    medium = _Medium.build(ssp, source_depth_m, reflect_surface)
    return _point(_walk(medium, elevation_rad, time_s, "time"))


def trace_to_range(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    elevation_rad,
    range_m,
    reflect_surface: bool = False,
) -> RayPoint:
    """Where rays launched at ``elevation_rad`` are at horizontal ``range_m``."""
    medium = _Medium.build(ssp, source_depth_m, reflect_surface)
    return _point(_walk(medium, elevation_rad, range_m, "range"))


def trace_to_depth(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    elevation_rad,
    depth_m,
    reflect_surface: bool = False,
) -> RayPoint:
    """Where rays launched at ``elevation_rad`` first reach ``depth_m`` (NaN if never)."""
    medium = _Medium.build(ssp, source_depth_m, reflect_surface)
    return _point(_walk(medium, elevation_rad, depth_m, "depth"))


def invert(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    two_way_time_s,
    elevation_rad,
    reflect_surface: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The sonar's own inversion: (range_m, depth_m) of returns (τ two-way, θ at the sonar).

    Traces each launched ray for τ/2 with the given profile; this is how a
    forward-looking sonar turns (τ, θ) into a bottom point, and how an
    outdated profile puts the bottom in the wrong place (seed §3.3). With
    ``reflect_surface`` rays that the profile sends to the surface are
    reflected there (as a sonar's ray tracer would), else they give NaN.

    Examples
    --------
    >>> ssp = SoundSpeedProfile(depth_m=[0.0, 500.0], speed_mps=[1500.0, 1500.0])
    >>> r, z = invert(ssp, source_depth_m=0.0, two_way_time_s=0.4, elevation_rad=-np.pi / 2 + 1e-9)
    >>> round(float(z), 6)
    300.0
    """
    pt = trace_to_time(
        ssp,
        source_depth_m=source_depth_m,
        elevation_rad=elevation_rad,
        time_s=0.5 * np.asarray(two_way_time_s, dtype=float),
        reflect_surface=reflect_surface,
    )
    return pt.range_m, pt.depth_m


@dataclass(frozen=True, kw_only=True)
class RayPath:
    """A sampled ray path for plots and checks: arrays of shape (n_points,)."""

    range_m: np.ndarray
    depth_m: np.ndarray
    time_s: np.ndarray
    elevation_rad: float
    left_profile: bool


def ray_path(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    elevation_rad: float,
    max_range_m: float | None = None,
    max_time_s: float | None = None,
    n_points: int = 200,
    reflect_surface: bool = False,
) -> RayPath:
    """Sample one launched ray uniformly in time, up to a range or a time.

    The path stops early where the ray leaves the profile
    (``left_profile`` is then True).
    """
    if (max_range_m is None) == (max_time_s is None):
        raise ValueError("ray_path: give exactly one of max_range_m and max_time_s")
    medium = _Medium.build(ssp, source_depth_m, reflect_surface)
    if max_time_s is None:
        t_end = float(_walk(medium, elevation_rad, max_range_m, "range")[2])
        hi = 1.0
    else:
        t_end = float(max_time_s)
        hi = t_end
    left = not (np.isfinite(t_end) and np.isfinite(_walk(medium, elevation_rad, t_end, "time")[0]))
    if left:
        # Find when it leaves: bisect on time with the walker (cheap, plots only).
        lo = 0.0
        while max_time_s is None and np.isfinite(_walk(medium, elevation_rad, hi, "time")[0]):
            lo, hi = hi, 2.0 * hi
            if hi > 1e5:
                break
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if np.isfinite(_walk(medium, elevation_rad, mid, "time")[0]):
                lo = mid
            else:
                hi = mid
        t_end = lo
    times = np.linspace(0.0, t_end, n_points)
    r, z, t, _, _ = _walk(medium, np.full(n_points, float(elevation_rad)), times, "time")
    return RayPath(
        range_m=r, depth_m=z, time_s=t, elevation_rad=float(elevation_rad), left_profile=left
    )
