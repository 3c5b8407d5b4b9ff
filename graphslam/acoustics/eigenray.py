"""Eigenrays: every reflection-free ray joining a sonar and a target, with derivatives.

A ray launched at elevation θ from the source keeps its ray parameter
p = cos θ / c_s. For each p the water column splits into the channel
between the nearest turning depths above and below the source (where
p c(z) = 1); a ray launched up (down) crosses the target depth after
n = 0, 1, 2, ... turning points at a horizontal range that is a fixed
combination of three closed-form quantities:

- A(p): range from the source to the upper turning point,
- B(p): range from the source to the lower turning point,
- Δ(p): signed range from the source depth to the target depth (+ below).

========================  ==============================
launched, turns n         range R(p)
========================  ==============================
up, 0 (target above)      -Δ
down, 0 (target below)    Δ
up, n odd                 (n+1) A + (n-1) B + Δ
up, n even (>= 2)         n A + n B - Δ
down, n odd               (n-1) A + (n+1) B - Δ
down, n even (>= 2)       n A + n B + Δ
========================  ==============================

The same combination gives the travel time and every derivative. On each
branch R is smooth in the launch angle except where a turning point
crosses a profile node (p = 1/c_i), where it may jump; so the solver
samples every branch between those breakpoints, brackets sign changes of
R - r (and extrema that could hide a pair of roots), and refines each
bracket by safeguarded Newton. Every eigenray found is returned, labelled
by branch, or none (shadow zone): never a wrong one.

Derivatives follow from the τ-p identity: with τ(p) = T - pR (the
intercept time), dT/dx = ∂τ/∂x at fixed p for every parameter x of the
geometry or the profile, and dT/dr = p. The launch elevation's derivatives
come from differentiating R(p, x) = r implicitly.

Conventions as in DESIGN.md: depth positive down, elevations positive up,
one-way travel times.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from graphslam.acoustics.raytrace import (
    atanh_ratio,
    segment_range,
    segment_range_time,
    segment_time,
    turn_range_time,
    vertical_sine,
)
from graphslam.acoustics.ssp import SoundSpeedProfile

_THETA_MAX = np.pi / 2 - 1e-6  # steepest launch searched (rad)
_END_REL = 1e-11  # one-sided samples this close to a breakpoint (relative to interval width)


# ---------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Eigenray:
    """One reflection-free eigenray from a source to a target.

    Attributes
    ----------
    travel_time_s : float
        One-way travel time (s).
    launch_elevation_rad, arrival_elevation_rad : float
        Ray elevation at the source and at the target (rad, positive up).
    ray_parameter : float
        p = cos θ / c (s/m), constant along the ray.
    n_turns : int
        Number of turning points between source and target.
    launched_up : bool
        Whether the ray leaves the source upward.
    kind : str
        "direct" (no turning point), "turning-above", "turning-below" (one
        turning point above or below), or "ducted" (two or more).
    branch : str
        Stable branch label, e.g. "up-1", "down-0": the measurement branch a
        factor must predict on.
    d_time_d_range, d_time_d_source_depth, d_time_d_target_depth : float or None
        Derivatives of the one-way time (s/m), when requested.
    d_time_d_speed : ndarray, shape (n_nodes,), or None
        dT/dc_i for every node speed of the profile (s per m/s).
    d_elevation_d_range, d_elevation_d_source_depth, d_elevation_d_target_depth : float or None
        Derivatives of the launch elevation (rad/m).
    d_elevation_d_speed : ndarray, shape (n_nodes,), or None
        d(launch elevation)/dc_i (rad per m/s).
    """

    travel_time_s: float
    launch_elevation_rad: float
    arrival_elevation_rad: float
    ray_parameter: float
    n_turns: int
    launched_up: bool
    kind: str
    branch: str
    d_time_d_range: float | None = None
    d_time_d_source_depth: float | None = None
    d_time_d_target_depth: float | None = None
    d_time_d_speed: np.ndarray | None = field(default=None, repr=False)
    d_elevation_d_range: float | None = None
    d_elevation_d_source_depth: float | None = None
    d_elevation_d_target_depth: float | None = None
    d_elevation_d_speed: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True, kw_only=True, eq=False)
class EigenrayTable:
    """Eigenrays to many targets from one source, as flat arrays of length K.

    Rows are sorted by target then travel time; ``target_index`` says which
    input target each row belongs to (a target may have 0, 1 or several
    rows). Derivative arrays are None unless requested; ``d_*_d_speed``
    have shape (K, n_nodes).
    """

    target_index: np.ndarray
    travel_time_s: np.ndarray
    launch_elevation_rad: np.ndarray
    arrival_elevation_rad: np.ndarray
    ray_parameter: np.ndarray
    n_turns: np.ndarray
    launched_up: np.ndarray
    d_time_d_range: np.ndarray | None = None
    d_time_d_source_depth: np.ndarray | None = None
    d_time_d_target_depth: np.ndarray | None = None
    d_time_d_speed: np.ndarray | None = None
    d_elevation_d_range: np.ndarray | None = None
    d_elevation_d_source_depth: np.ndarray | None = None
    d_elevation_d_target_depth: np.ndarray | None = None
    d_elevation_d_speed: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.target_index.size)

    def count_per_target(self, n_targets: int) -> np.ndarray:
        """Number of eigenrays found for each of ``n_targets`` targets."""
        return np.bincount(self.target_index, minlength=n_targets)

    def rows(self, target: int) -> list[Eigenray]:
        """The eigenrays of one target as records."""
        out = []
        for k in np.flatnonzero(self.target_index == target):
            n = int(self.n_turns[k])
            up = bool(self.launched_up[k])
            extra = {}
            if self.d_time_d_range is not None:
                extra = {
                    "d_time_d_range": float(self.d_time_d_range[k]),
                    "d_time_d_source_depth": float(self.d_time_d_source_depth[k]),
                    "d_time_d_target_depth": float(self.d_time_d_target_depth[k]),
                    "d_time_d_speed": self.d_time_d_speed[k].copy(),
                    "d_elevation_d_range": float(self.d_elevation_d_range[k]),
                    "d_elevation_d_source_depth": float(self.d_elevation_d_source_depth[k]),
                    "d_elevation_d_target_depth": float(self.d_elevation_d_target_depth[k]),
                    "d_elevation_d_speed": self.d_elevation_d_speed[k].copy(),
                }
            out.append(
                Eigenray(
                    travel_time_s=float(self.travel_time_s[k]),
                    launch_elevation_rad=float(self.launch_elevation_rad[k]),
                    arrival_elevation_rad=float(self.arrival_elevation_rad[k]),
                    ray_parameter=float(self.ray_parameter[k]),
                    n_turns=n,
                    launched_up=up,
                    kind=_kind(n, up),
                    branch=f"{'up' if up else 'down'}-{n}",
                    **extra,
                )
            )
        return out


def _kind(n_turns: int, launched_up: bool) -> str:
    if n_turns == 0:
        return "direct"
    if n_turns == 1:
        return "turning-above" if launched_up else "turning-below"
    return "ducted"


# ---------------------------------------------------------------------------
# the medium and per-p tables
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Medium:
    """Profile with the source inserted as a node and cut at the bottom limit."""

    z: np.ndarray
    c: np.ndarray
    h: np.ndarray  # layer thicknesses
    src: int  # index of the source node
    weights: sparse.csr_array  # (n_aug, n_orig): c_aug = weights @ c_orig, 2 non-zeros a row
    cmax_down: np.ndarray  # max speed over nodes src..k (k >= src), else nan
    cmax_up: np.ndarray  # max speed over nodes k..src (k <= src), else nan

    @classmethod
    def build(cls, ssp: SoundSpeedProfile, source_depth_m: float, bottom_m: float | None):
        ssp.check_covers(source_depth_m, what="source depth")
        bottom = ssp.bottom_m if bottom_m is None else float(bottom_m)
        ssp.check_covers(bottom, what="bottom depth")
        if bottom < source_depth_m:
            raise ValueError(f"bottom depth {bottom} m is above the source at {source_depth_m} m")
        z = np.union1d(ssp.depth_m[ssp.depth_m < bottom], [source_depth_m, bottom])
        z = z[z <= bottom]
        weights = ssp.interpolation_weights(z)
        c = weights @ ssp.speed_mps
        src = int(np.flatnonzero(z == source_depth_m)[0])
        cmax_down = np.full(z.size, np.nan)
        cmax_down[src:] = np.maximum.accumulate(c[src:])
        cmax_up = np.full(z.size, np.nan)
        cmax_up[: src + 1] = np.maximum.accumulate(c[: src + 1][::-1])[::-1]
        return cls(
            z=z, c=c, h=np.diff(z), src=src, weights=weights, cmax_down=cmax_down, cmax_up=cmax_up
        )


@dataclass(frozen=True, eq=False)
class _Table:
    """Per-ray-parameter quantities shared by all targets (arrays of leading size P).

    ``prefix[q][:, k]`` is the sum over layers above node k of quantity q
    (0 range, 1 time, 2 d(range)/dp) for a ray crossing them; layers that
    hold a turning point count 0, so a sum is meaningful only over layers
    the ray really crosses (callers check that). Times are None when not
    asked for.
    """

    p: np.ndarray
    s: np.ndarray  # (P, n) vertical sine at nodes
    prefix: tuple
    a: tuple  # (range, time, drdp) source -> upper vertex, NaN if none, (P,)
    b: tuple  # source -> lower vertex
    k_up: np.ndarray  # node above the upper turning layer (turn in layer [k_up, k_up+1]); -1 none
    m_lo: np.ndarray  # node below the lower turning layer (turn in [m_lo-1, m_lo]); -1 none
    src: int
    layer_time: np.ndarray | None = None  # (P, n - 1) one-way time across each layer

    def from_source(self, q: int, rows, col):
        """Sum of quantity q between the source node and node ``col`` (either side)."""
        pre = self.prefix[q]
        at_source = (
            pre[:, self.src : self.src + 1] if isinstance(rows, slice) else pre[rows, self.src]
        )
        return np.abs(pre[rows, col] - at_source)


@np.errstate(divide="ignore", invalid="ignore")
def _table(med: _Medium, p: np.ndarray, s_src: np.ndarray, with_time: bool = True) -> _Table:
    c, h, src = med.c, med.h, med.src
    n = c.size
    pc = p[:, None] * c[None, :]
    s = vertical_sine(p[:, None], c[None, :])
    s[:, src] = s_src
    # At the source p c_s = cos θ rounds to 1 for nearly horizontal launches;
    # the exact |sin θ| > 0 says the ray is not turning there.
    pc[:, src] = np.where(s_src > 0.0, np.minimum(pc[:, src], np.nextafter(1.0, 0.0)), pc[:, src])
    blocked = np.maximum(pc[:, :-1], pc[:, 1:]) >= 1.0  # layer holds a turning point
    args = (p[:, None], c[None, :-1], c[None, 1:], s[:, :-1], s[:, 1:], h)
    if with_time:
        dr, dt, dp = segment_range_time(*args)
    else:
        dr, dp = segment_range(*args)
        dt = None
    prefix = []
    for q in (dr, dt, dp):
        if q is None:
            prefix.append(None)
            continue
        pre = np.zeros((p.size, n))
        np.cumsum(np.where(blocked, 0.0, q), axis=1, out=pre[:, 1:])
        prefix.append(pre)
    rows = np.arange(p.size)

    def vertex(ok, start, other, layer):
        """Range, time, drdp from the source to the turning point in ``layer``."""
        tr, tt, tp = turn_range_time(p, c[start], s[rows, start], c[other], h[layer])
        out = []
        for pre, q in zip(prefix, (tr, tt, tp), strict=True):
            if pre is None:
                out.append(None)
                continue
            out.append(np.where(ok, np.abs(pre[rows, start] - pre[rows, src]) + q, np.nan))
        return tuple(out)

    # Upper vertex: nearest node above the source with p c >= 1.
    # (argmax of an empty row raises: a source on the top or bottom node has
    # no node on that side.)
    turn_up = pc[:, :src] >= 1.0
    k_up = np.full(p.size, -1)
    if src > 0:
        k_up = np.where(turn_up.any(axis=1), src - 1 - np.argmax(turn_up[:, ::-1], axis=1), -1)
    k = np.maximum(k_up, 0)
    a = vertex(k_up >= 0, np.minimum(k + 1, n - 1), k, np.minimum(k, n - 2))
    # Lower vertex: nearest node below the source with p c >= 1.
    turn_lo = pc[:, src + 1 :] >= 1.0
    m_lo = np.full(p.size, -1)
    if src < n - 1:
        m_lo = np.where(turn_lo.any(axis=1), src + 1 + np.argmax(turn_lo, axis=1), -1)
    m = np.maximum(m_lo, 1)
    b = vertex(m_lo >= 0, m - 1, np.minimum(m, n - 1), np.minimum(m - 1, n - 2))
    return _Table(
        p=p, s=s, prefix=tuple(prefix), a=a, b=b, k_up=k_up, m_lo=m_lo, src=src, layer_time=dt
    )


@dataclass(frozen=True, eq=False)
class _Targets:
    z: np.ndarray  # target depths (N,)
    r: np.ndarray  # ranges (N,)
    j: np.ndarray  # augmented layer index holding the target
    c: np.ndarray  # speed at target
    below: np.ndarray  # target deeper than the source
    same: np.ndarray  # target at the source depth
    p_max: np.ndarray  # leg from source depth to target depth is turn-free for p < p_max
    c_lo: np.ndarray  # speeds of the target layer's nodes
    c_hi: np.ndarray
    w: np.ndarray  # position of the target in its layer (0 at top node)
    max_at_source: np.ndarray  # the source is the fastest point between source and target

    @classmethod
    def build(cls, med: _Medium, depth_m, range_m):
        z = np.atleast_1d(np.asarray(depth_m, dtype=float))
        r = np.atleast_1d(np.asarray(range_m, dtype=float))
        z, r = np.broadcast_arrays(z, r)
        z, r = z.ravel().copy(), r.ravel().copy()
        bad = np.flatnonzero(~np.isfinite(z) | (z < med.z[0]) | (z > med.z[-1]))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"target_depth_m[{i}] = {z[i]} m is outside the profile / bottom limit "
                f"[{med.z[0]}, {med.z[-1]}] m"
            )
        bad = np.flatnonzero(~np.isfinite(r) | (r <= 0.0))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"range_m[{i}] = {r[i]} m must be finite and positive")
        j = np.clip(np.searchsorted(med.z, z, side="right") - 1, 0, med.z.size - 2)
        w = (z - med.z[j]) / med.h[j]
        c_lo, c_hi = med.c[j], med.c[j + 1]
        c = c_lo + (c_hi - c_lo) * w
        src_z = med.z[med.src]
        below = z > src_z
        same = z == src_z
        # Largest speed between the source and target depths, nodes included.
        leg_max = np.where(
            below,
            np.fmax(med.cmax_down[np.maximum(j, med.src)], c),
            np.fmax(med.cmax_up[np.minimum(j + 1, med.src)], c),
        )
        leg_max = np.where(same, med.c[med.src], leg_max)
        return cls(
            z=z,
            r=r,
            j=j,
            c=c,
            below=below,
            same=same,
            p_max=1.0 / leg_max,
            c_lo=c_lo,
            c_hi=c_hi,
            w=w,
            max_at_source=leg_max == med.c[med.src],
        )

    def leg_ok(self, p, s_src, idx=slice(None)):
        """The leg between source and target depths is free of turning points.

        Where the source itself is the fastest point of the leg, p c_s = cos θ
        rounds to 1 for nearly horizontal launches: decide by |sin θ| > 0.
        """
        return (p < self.p_max[idx]) | (self.max_at_source[idx] & (s_src > 0.0))


@np.errstate(divide="ignore", invalid="ignore")
def _delta_outer(med: _Medium, tab: _Table, tg: _Targets):
    """Δ(p) for every (p, target): (range, drdp), each (P, N); NaN where the leg turns."""
    p = tab.p[:, None]
    j = tg.j
    # Partial segment between each target and its layer node on the source side.
    node = np.where(tg.below, j, np.minimum(j + 1, med.z.size - 1))
    c_node = np.where(tg.below, tg.c_lo, tg.c_hi)
    seg_r, seg_p = segment_range(
        p,
        c_node[None, :],
        tg.c[None, :],
        tab.s[:, node],
        vertical_sine(p, tg.c[None, :]),
        np.abs(tg.z - med.z[node])[None, :],
    )
    cum_col = np.where(tg.below, np.maximum(j, med.src), np.minimum(j + 1, med.src))
    sign = np.where(tg.same, 0.0, np.where(tg.below, 1.0, -1.0))[None, :]
    valid = tg.leg_ok(p, tab.s[:, med.src][:, None], (None, slice(None)))
    out = []
    for q, seg in ((0, seg_r), (2, seg_p)):
        cum = tab.from_source(q, slice(None), cum_col)
        out.append(np.where(valid, sign * (cum + seg), np.nan))
    return out


def _coefficient_arrays(up, n):
    """(alpha, beta, gamma, last leg descends) per branch, with R = alpha A + beta B + gamma Δ.

    Vectorized over arrays of branches (launched up?, number of turns); the
    module docstring's table, written once.
    """
    n = np.asarray(n, dtype=float)
    up = np.asarray(up, dtype=bool)
    odd = (n % 2) == 1
    zero = n == 0
    alpha = np.where(zero, 0.0, np.where(up, np.where(odd, n + 1, n), np.where(odd, n - 1, n)))
    beta = np.where(zero, 0.0, np.where(up, np.where(odd, n - 1, n), np.where(odd, n + 1, n)))
    gamma = np.where(zero, np.where(up, -1.0, 1.0), np.where(up == odd, 1.0, -1.0))
    last_down = np.where(zero, ~up, up == odd)
    return alpha, beta, gamma, last_down


def _family_coefficients(up: bool, n: int):
    """:func:`_coefficient_arrays` for one branch, as Python numbers."""
    alpha, beta, gamma, last_down = _coefficient_arrays(up, n)
    return int(alpha), int(beta), int(gamma), bool(last_down)


def _families(max_turns: int):
    for n in range(max_turns + 1):
        for up in (True, False):
            yield up, n


# ---------------------------------------------------------------------------
# paired evaluation: one ray parameter per (target, branch), with gradients
# ---------------------------------------------------------------------------


@np.errstate(divide="ignore", invalid="ignore")
def _eval_paired(
    med: _Medium,
    tg: _Targets,
    idx,
    theta,
    up,
    n_turns,
    *,
    gradients=False,
    with_time=True,
    tab=None,
):
    """Range, time, dR/dp (and gradients) of given branches at launch angles |θ|.

    idx: target index per ray; theta: |launch elevation| (K,); up, n_turns: branch.
    """
    p = np.cos(theta) / med.c[med.src]
    if tab is None:
        tab = _table(med, p, np.sin(theta), with_time=with_time)
    k_rows = np.arange(p.size)
    alpha, beta, gamma, last_down = _coefficient_arrays(up, n_turns)
    j = tg.j[idx]
    below = tg.below[idx]
    same = tg.same[idx]
    c_t = tg.c[idx]
    s_t = vertical_sine(p, c_t)
    # Partial segment between target and its layer node on the source side.
    z_node = np.where(below, med.z[j], med.z[np.minimum(j + 1, med.z.size - 1)])
    c_node = np.where(below, tg.c_lo[idx], tg.c_hi[idx])
    s_node = tab.s[k_rows, np.where(below, j, np.minimum(j + 1, med.z.size - 1))]
    seg = (p, c_node, c_t, s_node, s_t, np.abs(tg.z[idx] - z_node))
    if with_time:
        part = segment_range_time(*seg)
    else:
        part_r, part_p = segment_range(*seg)
        part = (part_r, None, part_p)
    sign_part = np.where(same, 0.0, np.where(below, 1.0, -1.0))
    cum_col = np.where(below, np.maximum(j, med.src), np.minimum(j + 1, med.src))
    delta = []
    for q in range(3):
        if part[q] is None:
            delta.append(None)
            continue
        cum = tab.from_source(q, k_rows, cum_col)
        delta.append(np.where(same, 0.0, sign_part * (cum + part[q])))
    valid = tg.leg_ok(p, np.sin(theta), idx)
    valid &= (alpha == 0) | np.isfinite(tab.a[0])
    valid &= (beta == 0) | np.isfinite(tab.b[0])
    valid &= (n_turns > 0) | (up & ~below & ~same) | (~up & below)

    def combine(q):
        if delta[q] is None:
            return None
        a = np.where(alpha > 0, tab.a[q], 0.0)
        b = np.where(beta > 0, tab.b[q], 0.0)
        return np.where(valid, alpha * a + beta * b + gamma * delta[q], np.nan)

    res = {
        "p": p,
        "range": combine(0),
        "time": combine(1),
        "drdp": combine(2),
        "valid": valid,
        "s_t": s_t,
        "c_t": c_t,
        "last_down": last_down,
    }
    if gradients:
        res.update(
            _gradients(
                med,
                tab,
                tg,
                idx,
                p,
                alpha,
                beta,
                gamma,
                sign_part,
                below,
                same,
                s_t,
                c_t,
                z_node,
                c_node,
                s_node,
            )
        )
    return res


@np.errstate(divide="ignore", invalid="ignore")
def _gradients(
    med,
    tab,
    tg,
    idx,
    p,
    alpha,
    beta,
    gamma,
    sign_part,
    below,
    same,
    s_t,
    c_t,
    z_node,
    c_node,
    s_node,
):
    """d(range)/dc_aug and d(tau)/dc_aug at fixed p, each (K, n_aug)."""
    c, h, src = med.c, med.h, med.src
    n_aug = c.size
    n_layers = n_aug - 1
    K = p.size
    k_rows = np.arange(K)
    lay = np.arange(n_layers)[None, :]
    # Multiplicity of each full layer in the branch's path.
    k_up, m_lo, j = tab.k_up[:, None], tab.m_lo[:, None], tg.j[idx][:, None]
    in_a = (lay >= k_up + 1) & (lay <= src - 1) & (k_up >= 0)
    in_b = (lay >= src) & (lay <= m_lo - 2) & (m_lo >= 0)
    in_d = np.where(
        below[:, None], (lay >= src) & (lay <= j - 1), (lay >= j + 1) & (lay <= src - 1)
    )
    mult = alpha[:, None] * in_a + beta[:, None] * in_b + (gamma * sign_part)[:, None] * in_d
    mult = np.where(same[:, None], alpha[:, None] * in_a + beta[:, None] * in_b, mult)
    pp = p[:, None]
    s = tab.s
    s_a, s_b = s[:, :-1], s[:, 1:]
    c_a, c_b = c[None, :-1], c[None, 1:]
    dr_ca, dr_cb = _segment_range_partials(pp, c_a, c_b, s_a, s_b, h[None, :])
    ta_lo, ta_hi = _segment_tau_partials(
        pp, c_a, c_b, s_a, s_b, h[None, :], 0.0, 1.0, dt=tab.layer_time
    )
    mult = np.where(np.isfinite(dr_ca) & np.isfinite(dr_cb), mult, 0.0) * 1.0
    g_r = np.zeros((K, n_aug))
    g_tau = np.zeros((K, n_aug))
    g_r[:, :-1] += np.nan_to_num(mult * dr_ca)
    g_r[:, 1:] += np.nan_to_num(mult * dr_cb)
    g_tau[:, :-1] += np.nan_to_num(mult * ta_lo)
    g_tau[:, 1:] += np.nan_to_num(mult * ta_hi)

    # Turning layers.
    def add_turn(weight, start, other):
        ok = weight > 0
        if not ok.any():
            return
        st, ot = np.clip(start, 0, n_aug - 1), np.clip(other, 0, n_aug - 1)
        hh = np.abs(med.z[st] - med.z[ot])
        r_ca, r_co, t_ca, t_co = _turn_partials(p, c[st], s[k_rows, st], c[ot], hh)
        # One (row, node) pair per ray: plain fancy-index adds are exact here.
        for arr, v_start, v_other in ((g_r, r_ca, r_co), (g_tau, t_ca, t_co)):
            arr[k_rows[ok], st[ok]] += (weight * v_start)[ok]
            arr[k_rows[ok], ot[ok]] += (weight * v_other)[ok]

    add_turn(np.where(tab.k_up >= 0, alpha, 0.0), tab.k_up + 1, tab.k_up)
    add_turn(np.where(tab.m_lo >= 0, beta, 0.0), tab.m_lo - 1, tab.m_lo)
    # Target partial segment (between the target and its layer node on the source side).
    jj = tg.j[idx]
    dz = np.abs(tg.z[idx] - z_node)
    w_t = tg.w[idx]
    # Order the segment ends shallow (a) -> deep (b) within layer jj.
    c_sh = np.where(below, c_node, c_t)
    c_dp = np.where(below, c_t, c_node)
    s_sh = np.where(below, s_node, s_t)
    s_dp = np.where(below, s_t, s_node)
    w_sh = np.where(below, 0.0, w_t)
    w_dp = np.where(below, w_t, 1.0)
    pr_a, pr_b = _segment_range_partials(p, c_sh, c_dp, s_sh, s_dp, dz)
    pt_lo, pt_hi = _segment_tau_partials(p, c_sh, c_dp, s_sh, s_dp, dz, w_sh, w_dp)
    wgt = np.where(same, 0.0, gamma * sign_part)
    pr_lo = pr_a * (1.0 - w_sh) + pr_b * (1.0 - w_dp)
    pr_hi = pr_a * w_sh + pr_b * w_dp
    for arr, lo, hi in ((g_r, pr_lo, pr_hi), (g_tau, pt_lo, pt_hi)):
        arr[k_rows, jj] += np.nan_to_num(wgt * lo)
        arr[k_rows, jj + 1] += np.nan_to_num(wgt * hi)
    return {"grad_range_aug": g_r, "grad_tau_aug": g_tau}


def _segment_range_partials(p, c_a, c_b, s_a, s_b, dz):
    """∂Δr/∂c_a and ∂Δr/∂c_b of a non-turning segment at fixed p and end depths."""
    s_sum = s_a + s_b
    c_sum = c_a + c_b
    common = p * dz / s_sum
    pr_a = common * (1.0 + p * p * c_a * c_sum / (s_a * s_sum))
    pr_b = common * (1.0 + p * p * c_b * c_sum / (s_b * s_sum))
    return pr_a, pr_b


def _segment_tau_partials(p, c_a, c_b, s_a, s_b, dz, w_a, w_b, dt=None):
    """∂τ/∂c_lo and ∂τ/∂c_hi of a non-turning segment of a layer [lo, hi].

    Fermat: ∂τ/∂c_i = -∫ φ_i /(c² s) dz, with φ the hat weights of the
    layer's nodes; the segment runs from weight w_a to w_b. Uses the closed
    forms M0 = ∫ dz/(c² s) and Δt = ∫ dz/(c s).
    """
    if dt is None:
        dt = segment_time(p, c_a, c_b, s_a, s_b, dz)
    m0 = dz * (c_a + c_b) / (c_a * c_b * (s_a * c_b + s_b * c_a))
    dc = c_b - c_a
    tiny = np.abs(dc) <= 1e-9 * np.abs(c_a)
    # Integral of the segment-relative weight v = (c - c_a)/(c_b - c_a).
    i_v = np.where(tiny, 0.5 * m0, (dt - c_a * m0) / np.where(tiny, 1.0, dc))
    i_hi = w_a * m0 + (w_b - w_a) * i_v
    i_lo = m0 - i_hi
    return -i_lo, -i_hi


def _turn_partials(p, c_a, s_a, c_o, h):
    """∂R/∂c and ∂τ/∂c (start node, other node) of node -> vertex in a turning layer."""
    d = c_o - c_a
    r = s_a * h / (p * d)
    tau = s_a * (atanh_ratio(s_a) - 1.0) * h / d
    r_ca = h * (s_a - p * p * c_a * d / s_a) / (p * d * d)
    r_co = -r / d
    t_ca = -h * s_a / (c_a * d) + tau / d
    t_co = -tau / d
    return r_ca, r_co, t_ca, t_co


# ---------------------------------------------------------------------------
# the solver
# ---------------------------------------------------------------------------


def _breakpoints(med: _Medium):
    """|θ| where a turning point meets a node (p = 1/c_i), plus the search ends."""
    c_s = med.c[med.src]
    faster = med.c[med.c > c_s]
    breaks = np.unique(np.concatenate([[0.0, _THETA_MAX], np.arccos(c_s / faster)]))
    return breaks[breaks <= _THETA_MAX]


def _launch_grid(med: _Medium, points_per_interval: int):
    """|θ| samples clustered toward both ends of every smooth interval, and interval ids."""
    breaks = _breakpoints(med)
    thetas, ids = [], []
    for i, (a, b) in enumerate(zip(breaks[:-1], breaks[1:], strict=True)):
        width = b - a
        if width <= 0:
            continue
        # Fewer samples in narrow intervals: R varies less there.
        m = np.ceil(points_per_interval * np.sqrt(width / 0.2))
        m = int(np.clip(m, 5, points_per_interval))
        x = 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / (m - 1)))
        x[0], x[-1] = _END_REL, 1.0 - _END_REL
        thetas.append(a + width * x)
        ids.append(np.full(m, i))
    return np.concatenate(thetas), np.concatenate(ids)


@np.errstate(divide="ignore", invalid="ignore")
def _solve(med: _Medium, tg: _Targets, *, max_turns: int, points_per_interval: int):
    """Find all roots: returns arrays (target, theta_abs, up, n)."""
    theta, interval = _launch_grid(med, points_per_interval)
    c_s = med.c[med.src]
    tab = _table(med, np.cos(theta) / c_s, np.sin(theta))
    delta = _delta_outer(med, tab, tg)
    dp_dtheta = (-np.sin(theta) / c_s)[:, None]
    # The extra sample per target where its depth becomes a turning point.
    # (just inside: rounding in p = cos θ / c_s must not put it outside)
    theta_b = np.arccos(np.clip(c_s * tg.p_max, -1.0, 1.0)) * (1.0 + 1e-12)
    has_b = (tg.p_max < 1.0 / c_s) & (theta_b < _THETA_MAX)
    breaks = _breakpoints(med)
    b_interval = np.searchsorted(breaks, theta_b, side="right") - 1
    q_b = np.clip(np.searchsorted(theta, theta_b) - 1, 0, theta.size - 2)
    b_cols = np.flatnonzero(has_b)
    tab_b = _table(med, np.cos(theta_b[b_cols]) / c_s, np.sin(theta_b[b_cols]), with_time=False)
    th = theta[:, None]
    same_interval = (interval[:-1] == interval[1:])[:, None]

    found_t, found_theta, found_up, found_n = [], [], [], []
    has_a = np.isfinite(tab.a[0]).any()
    has_bv = np.isfinite(tab.b[0]).any()
    # Along one ray each later crossing of the target depth lies farther out,
    # so R grows with n on each launch direction: once a branch lies wholly
    # beyond every target (or exists nowhere) the higher ones are skipped.
    exhausted = {True: False, False: False}
    for up, n in _families(max_turns):
        alpha, beta, gamma, _ = _family_coefficients(up, n)
        if exhausted[up] or (alpha > 0 and not has_a) or (beta > 0 and not has_bv):
            continue
        if n == 0:
            mask = (~tg.below & ~tg.same) if up else tg.below
            if not mask.any():
                continue
        v = gamma * delta[0]
        dv = gamma * delta[1]
        if alpha:
            v = v + alpha * tab.a[0][:, None]
            dv = dv + alpha * tab.a[2][:, None]
        if beta:
            v = v + beta * tab.b[0][:, None]
            dv = dv + beta * tab.b[2][:, None]
        v = v - tg.r[None, :]
        if n == 0:
            v = np.where(mask[None, :], v, np.nan)
        dv = dv * dp_dtheta
        v0, v1, d0, d1 = v[:-1], v[1:], dv[:-1], dv[1:]
        ok = np.isfinite(v0) & np.isfinite(v1) & same_interval
        change = ok & (v0 * v1 <= 0.0)
        # Cells without a sign change where the slope changes sign may hide two
        # roots; only where the tangents at both ends meet beyond zero can the
        # extremum reach it (the curve lies inside its tangents on a cell
        # holding one extremum and no inflection).
        hidden = ok & ~change & (d0 * d1 < 0.0)
        hr, hc = np.nonzero(hidden)
        if hr.size:
            a0, a1, w0, w1, e0, e1 = (
                th[hr, 0],
                th[hr + 1, 0],
                v0[hr, hc],
                v1[hr, hc],
                d0[hr, hc],
                d1[hr, hc],
            )
            bound = w0 + e0 * ((w1 - w0 + e0 * a0 - e1 * a1) / (e0 - e1) - a0)
            keep = np.sign(bound) != np.sign(w0)
            hidden[hr[~keep], hc[~keep]] = False
        if n > 0 and not hidden.any() and not (np.isfinite(v) & (v <= 0.0)).any():
            exhausted[up] = True
        # The cell holding a target's own turning-point angle is split there.
        if b_cols.size:
            change[q_b[b_cols], b_cols] = False
            hidden[q_b[b_cols], b_cols] = False
        rows, cols = np.nonzero(change)
        parts = [
            (
                cols,
                theta[rows],
                theta[rows + 1],
                v[rows, cols],
                v[rows + 1, cols],
                dv[rows, cols],
                dv[rows + 1, cols],
            )
        ]
        if b_cols.size:
            res = _eval_paired(
                med,
                tg,
                b_cols,
                theta_b[b_cols],
                np.full(b_cols.size, up),
                np.full(b_cols.size, n),
                with_time=False,
                tab=tab_b,
            )
            vb = res["range"] - tg.r[b_cols]
            q = q_b[b_cols]
            for xa, fa, xb, fb, same in (
                (theta[q], v[q, b_cols], theta_b[b_cols], vb, interval[q] == b_interval[b_cols]),
                (
                    theta_b[b_cols],
                    vb,
                    theta[q + 1],
                    v[q + 1, b_cols],
                    interval[q + 1] == b_interval[b_cols],
                ),
            ):
                sel = (
                    same
                    & np.isfinite(fa)
                    & np.isfinite(fb)
                    & ((np.sign(fa) != np.sign(fb)) | (fa == 0.0))
                )
                nan = np.full(sel.sum(), np.nan)
                parts.append((b_cols[sel], xa[sel], xb[sel], fa[sel], fb[sel], nan, nan))
        hr, hc = np.nonzero(hidden)
        if hr.size:
            ext = _extremum(med, tg, hc, theta[hr], theta[hr + 1], up, n)
            res = _eval_paired(
                med, tg, hc, ext, np.full(hc.size, up), np.full(hc.size, n), with_time=False
            )
            ve = res["range"] - tg.r[hc]
            sp = np.isfinite(ve) & (np.sign(ve) != np.sign(v[hr, hc]))
            hr, hc, ext, ve = hr[sp], hc[sp], ext[sp], ve[sp]
            nan = np.full(hc.size, np.nan)
            parts.append((hc, theta[hr], ext, v[hr, hc], ve, dv[hr, hc], nan))
            parts.append((hc, ext, theta[hr + 1], ve, v[hr + 1, hc], nan, dv[hr + 1, hc]))
        cols, lo, hi, f_lo, f_hi, d_lo, d_hi = (np.concatenate(q) for q in zip(*parts, strict=True))
        if cols.size == 0:
            continue
        # The singular angles around each bracket: its interval's ends, and
        # the target's own turning-point angle where that is nearer.
        iv = np.searchsorted(breaks, 0.5 * (lo + hi), side="right") - 1
        sa, sb = breaks[iv], breaks[iv + 1]
        tb = np.where(has_b[cols], theta_b[cols], np.nan)
        sa = np.where(tb <= lo, np.fmax(sa, tb), sa)
        sb = np.where(tb >= hi, np.fmin(sb, tb), sb)
        roots = _refine(med, tg, cols, lo, hi, f_lo, f_hi, d_lo, d_hi, sa, sb, up, n)
        good = np.isfinite(roots)
        found_t.append(cols[good])
        found_theta.append(roots[good])
        found_up.append(np.full(good.sum(), up))
        found_n.append(np.full(good.sum(), n))
    if not found_t:
        empty = np.zeros(0)
        return empty.astype(int), empty, empty.astype(bool), empty.astype(int)
    return (
        np.concatenate(found_t),
        np.concatenate(found_theta),
        np.concatenate(found_up),
        np.concatenate(found_n),
    )


def _hermite_root(f_lo, f_hi, m_lo, m_hi):
    """Root in [0, 1] of the cubic Hermite interpolant with end values and slopes.

    Falls back to the secant where a slope is unknown (NaN).
    """
    t = np.clip(f_lo / (f_lo - f_hi), 0.0, 1.0)
    cubic = np.isfinite(m_lo) & np.isfinite(m_hi)
    m0, m1 = np.where(cubic, m_lo, 0.0), np.where(cubic, m_hi, 0.0)
    for _ in range(3):
        t2, t3 = t * t, t * t * t
        h = (2 * t3 - 3 * t2 + 1) * f_lo + (t3 - 2 * t2 + t) * m0
        h = h + (-2 * t3 + 3 * t2) * f_hi + (t3 - t2) * m1
        dh = (6 * t2 - 6 * t) * f_lo + (3 * t2 - 4 * t + 1) * m0
        dh = dh + (-6 * t2 + 6 * t) * f_hi + (3 * t2 - 2 * t) * m1
        step = np.where(cubic & (dh != 0), h / np.where(dh != 0, dh, 1.0), 0.0)
        t = np.clip(t - step, 0.0, 1.0)
    return t


def _refine(med, tg, idx, lo, hi, f_lo, f_hi, d_lo, d_hi, sa, sb, up, n, *, max_iter=60):
    """Safeguarded Newton on R(|θ|) - r in brackets [lo, hi] with known end values.

    R behaves like a square root of the distance to the branch's singular
    angles ``sa`` < lo and ``sb`` > hi (a turning point meeting a node or
    the target depth), where Newton in θ crawls. So the iteration runs in
    u with θ = sa + (sb - sa) sin²(πu/2), which makes R smooth at both ends.
    It starts from the root of the cubic through the bracket ends (grid
    values and slopes; the secant where a slope is unknown), takes Newton
    steps while they stay inside the shrinking bracket and bisects
    otherwise. Returns the roots in θ, NaN where none converged.
    """
    upv = np.full(idx.size, up)
    nv = np.full(idx.size, n)
    width = sb - sa

    def theta_of(u, k=slice(None)):
        return sa[k] + width[k] * np.sin(0.5 * np.pi * u) ** 2

    def u_of(theta):
        return (2.0 / np.pi) * np.arcsin(np.sqrt(np.clip((theta - sa) / width, 0.0, 1.0)))

    def dtheta_du(u, k=slice(None)):
        return width[k] * 0.5 * np.pi * np.sin(np.pi * u)

    lo, hi = u_of(lo), u_of(hi)
    f_lo = f_lo.copy()
    span = hi - lo
    t = _hermite_root(f_lo, f_hi, d_lo * dtheta_du(lo) * span, d_hi * dtheta_du(hi) * span)
    x = lo + t * span
    x = np.where((x > lo) & (x < hi), x, 0.5 * (lo + hi))
    x = np.where(f_lo == 0.0, lo, x)
    f_last = np.full(idx.size, np.inf)
    done = np.zeros(idx.size, dtype=bool)
    r = tg.r[idx]
    c_s = med.c[med.src]
    for _ in range(max_iter):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        xa = x[act]
        th = theta_of(xa, act)
        res = _eval_paired(med, tg, idx[act], th, upv[act], nv[act], with_time=False)
        f = res["range"] - r[act]
        dfdx = res["drdp"] * (-np.sin(th) / c_s) * dtheta_du(xa, act)
        same_side = np.sign(f) == np.sign(f_lo[act])
        lo_a = np.where(same_side, xa, lo[act])
        hi_a = np.where(same_side, hi[act], xa)
        f_lo[act] = np.where(same_side, f, f_lo[act])
        lo[act], hi[act] = lo_a, hi_a
        newton = xa - f / dfdx
        inside = np.isfinite(newton) & (newton > lo_a) & (newton < hi_a)
        x_new = np.where(inside & np.isfinite(f), newton, 0.5 * (lo_a + hi_a))
        conv = np.abs(f) <= 1e-13 * np.maximum(1.0, r[act])
        # A Newton step this small leaves an error of its square: take it
        # without another evaluation (the caller's final evaluation checks).
        tiny_step = inside & (np.abs(newton - xa) <= 1e-9)
        narrow = (hi_a - lo_a) <= 1e-15
        done[act] = conv | narrow | tiny_step
        x[act] = np.where(conv, xa, x_new)
        f_last[act] = np.where(tiny_step & ~conv, 0.0, f)
    ok = np.isfinite(f_last) & (np.abs(f_last) <= 1e-6 * np.maximum(1.0, r))
    return np.where(ok, theta_of(x), np.nan)


def _extremum(med, tg, idx, lo, hi, up, n, *, n_iter=60):
    """Bisection on the sign of dR/dθ: the extremum of R inside each cell."""
    upv = np.full(idx.size, up)
    nv = np.full(idx.size, n)
    lo, hi = lo.copy(), hi.copy()
    d_lo = np.sign(_eval_paired(med, tg, idx, lo, upv, nv)["drdp"])
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        d = np.sign(_eval_paired(med, tg, idx, mid, upv, nv)["drdp"])
        same = d == d_lo
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    return 0.5 * (lo + hi)


def eigenrays_many(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    target_depth_m,
    range_m,
    derivatives: bool = False,
    bottom_depth_m: float | None = None,
    max_turns: int = 4,
    points_per_interval: int = 24,
) -> EigenrayTable:
    """Every reflection-free eigenray from one source to many targets, vectorized.

    Parameters
    ----------
    ssp : SoundSpeedProfile
        The medium; it must cover the source and target depths.
    source_depth_m : float
        Sonar depth (m).
    target_depth_m, range_m : array_like, shape (N,)
        Target depths (m) and horizontal ranges (m, > 0); broadcast.
    derivatives : bool, default False
        Also return derivatives of travel time and launch elevation with
        respect to range, source depth, target depth and every node speed.
    bottom_depth_m : float, optional
        Rays may not go deeper than this (default: the profile's last node);
        pass the seabed depth for bottom targets.
    max_turns : int, default 4
        Largest number of turning points per ray searched (ducted paths).
    points_per_interval : int, default 24
        Launch-angle samples per smooth interval of the search (cost vs the
        smallest separation of two roots it resolves).

    Returns
    -------
    EigenrayTable
        Rows sorted by target, then travel time.
    """
    med = _Medium.build(ssp, source_depth_m, bottom_depth_m)
    tg = _Targets.build(med, target_depth_m, range_m)
    t_idx, theta, up, n = _solve(
        med, tg, max_turns=max_turns, points_per_interval=points_per_interval
    )
    return _table_from_roots(med, tg, t_idx, theta, up, n, derivatives)


def _table_from_roots(med, tg, t_idx, theta, up, n, derivatives) -> EigenrayTable:
    """Evaluate roots (target, |θ|, branch) into an EigenrayTable, dropping any that miss."""
    res = _eval_paired(med, tg, t_idx, theta, up, n, gradients=derivatives)
    # Every returned ray must hit its target: never a wrong one.
    hit = np.abs(res["range"] - tg.r[t_idx]) <= 1e-9 * np.maximum(1.0, tg.r[t_idx])
    if not hit.all():
        t_idx, theta, up, n = t_idx[hit], theta[hit], up[hit], n[hit]
        res = {
            k: (v[hit] if isinstance(v, np.ndarray) and v.shape[:1] == hit.shape else v)
            for k, v in res.items()
        }
    launch = np.where(up, theta, -theta)
    p = res["p"]
    pc_t = p * res["c_t"]
    arrival = np.arctan2(res["s_t"], pc_t) * np.where(res["last_down"], -1.0, 1.0)
    time = res["time"]
    # De-duplicate roots found on two branches where they join (the same ray).
    order = np.lexsort((time, t_idx))
    keep = np.ones(order.size, dtype=bool)
    for i in range(1, order.size):
        a, b = order[i - 1], order[i]
        keep[i] = not (
            t_idx[a] == t_idx[b]
            and abs(launch[a] - launch[b]) < 1e-9
            and abs(time[a] - time[b]) < 1e-9
        )
    order = order[keep]
    fields = {
        "target_index": t_idx[order],
        "travel_time_s": time[order],
        "launch_elevation_rad": launch[order],
        "arrival_elevation_rad": arrival[order],
        "ray_parameter": p[order],
        "n_turns": n[order].astype(int),
        "launched_up": up[order].astype(bool),
    }
    if derivatives:
        fields.update(_derivatives(med, tg, res, t_idx, theta, up, order))
    return EigenrayTable(**fields)


def _derivatives(med, tg, res, t_idx, theta, up, order):
    c_s = med.c[med.src]
    p = res["p"]
    s_s = np.sin(theta)
    sgn_s = np.where(up, 1.0, -1.0)  # +1: deeper source lengthens the path
    sgn_t = np.where(res["last_down"], 1.0, -1.0)
    s_t, c_t = res["s_t"], res["c_t"]
    drdp = res["drdp"]
    W = med.weights
    # dT/dx = dτ/dx at fixed p.
    dt_dr = p
    dt_dzs = sgn_s * s_s / c_s
    dt_dzt = sgn_t * s_t / c_t
    dt_dc = res["grad_tau_aug"] @ W
    # Launch elevation θ = ±arccos(p c_s): dθ = ∓(c_s dp + p dc_s)/s_s, dp = -(∂R/∂x)/(∂R/∂p).
    g_src = np.where(up, _gradient_above(med), _gradient_below(med))
    dp_dr = 1.0 / drdp
    dp_dzs = -(sgn_s * p * c_s / s_s) / drdp
    dp_dzt = -(sgn_t * p * c_t / s_t) / drdp
    dp_dc = -(res["grad_range_aug"] @ W) / drdp[:, None]
    dcs_dc = W[[med.src]].toarray()[0]  # c at the source against the node speeds, (n_orig,)
    k = -sgn_s / s_s
    de_dr = k * c_s * dp_dr
    de_dzs = k * (c_s * dp_dzs + p * g_src)
    de_dzt = k * c_s * dp_dzt
    de_dc = k[:, None] * (c_s * dp_dc + p[:, None] * dcs_dc[None, :])
    return {
        "d_time_d_range": dt_dr[order],
        "d_time_d_source_depth": dt_dzs[order],
        "d_time_d_target_depth": dt_dzt[order],
        "d_time_d_speed": dt_dc[order],
        "d_elevation_d_range": de_dr[order],
        "d_elevation_d_source_depth": de_dzs[order],
        "d_elevation_d_target_depth": de_dzt[order],
        "d_elevation_d_speed": de_dc[order],
    }


def _gradient_above(med):
    k = med.src
    return (med.c[k] - med.c[k - 1]) / med.h[k - 1] if k > 0 else 0.0


def _gradient_below(med):
    k = med.src
    return (med.c[k + 1] - med.c[k]) / med.h[k] if k < med.c.size - 1 else 0.0


def eigenrays(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    target_depth_m: float,
    range_m: float,
    derivatives: bool = False,
    bottom_depth_m: float | None = None,
    max_turns: int = 4,
) -> list[Eigenray]:
    """Every reflection-free eigenray from a source to one target, sorted by travel time.

    An empty list means the target is in a shadow zone for this profile.

    Examples
    --------
    The seed-like summer shelf-break profile has three eigenrays to a bottom
    point one nautical mile ahead, all launched upward (DESIGN.md):

    >>> ssp = SoundSpeedProfile(
    ...     depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    ...     speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499])
    >>> rays = eigenrays(ssp, source_depth_m=60.0, target_depth_m=207.6, range_m=1852.0)
    >>> [round(r.travel_time_s, 6) for r in rays]
    [1.234036, 1.237134, 1.237263]
    >>> [r.branch for r in rays]
    ['up-1', 'up-1', 'up-1']
    """
    table = eigenrays_many(
        ssp,
        source_depth_m=source_depth_m,
        target_depth_m=[target_depth_m],
        range_m=[range_m],
        derivatives=derivatives,
        bottom_depth_m=bottom_depth_m,
        max_turns=max_turns,
    )
    return table.rows(0)
