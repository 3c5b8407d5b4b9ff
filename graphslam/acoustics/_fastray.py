"""Compiled eigenray solver: the algorithm of ``eigenray``, one target at a time.

The acoustic factor asks for ONE eigenray per evaluation: the arrival of a
single contact on the branch nearest the measured (two-way time,
elevation). The vectorized solver of :mod:`graphslam.acoustics.eigenray`
gets there through dozens of small numpy calls (about 5 ms of call
overhead), so this module runs the same algorithm, step for step, as
scalar loops compiled by numba (``@njit(cache=True)``): the launch grid
between the breakpoints p = 1/c_i, the closed-form layer kernels of
:mod:`graphslam.acoustics.raytrace`, sign changes and hidden extrema of
R(θ) - r on every branch family, the split at the target's own
turning-point angle, the safeguarded Newton refinement in the variable u
with θ = a + (b - a) sin²(πu/2) (smooth at the square-root ends of a
branch, where Newton in θ crawls), the final hit check and the
de-duplication. It returns the same eigenrays, or "none", as the numpy
path, which stays the reference (``tests/test_fastray.py`` compares the
two on random profiles and geometries).

It deliberately leaves out what the vectorized solver shares between
targets: each target recomputes the launch-grid table. For many targets
:func:`eigenrays_table` computes that table once and loops over targets in
compiled code. Record types and the branch-choice contract are those of
:mod:`graphslam.acoustics.eigenray` and
:func:`graphslam.acoustics.measurement.predict_fls`.

The seabed factor's inversion of bottom returns has its twin here too:
:func:`trace_to_time` and :func:`invert` walk launched rays to a travel
time exactly as :func:`graphslam.acoustics.raytrace._walk` does in mode
"time" (same medium, launch, flat-launch sign, surface reflection, layer
closed forms and step bound), one ray at a time in compiled code.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from graphslam.acoustics.eigenray import _END_REL, _THETA_MAX, EigenrayTable
from graphslam.acoustics.raytrace import RayPoint, _elevation_from_sigma, _launch, _Medium
from graphslam.acoustics.ssp import SoundSpeedProfile

_ONE_MINUS = float(np.nextafter(1.0, 0.0))
_MAX_FLOAT = float(np.finfo(float).max)
_JIT = {"cache": True, "error_model": "numpy", "nogil": True}

# Columns of the per-root output table of _solve_target.
_C_THETA, _C_UP, _C_N, _C_TIME, _C_RANGE, _C_DRDP = 0, 1, 2, 3, 4, 5
_N_COLS = 6


# ---------------------------------------------------------------------------
# scalar helpers (numpy semantics: sign(nan) = nan, nan_to_num)
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return np.nan


@njit(**_JIT)
def _nan_to_num(x):
    if x != x:
        return 0.0
    if x == np.inf:
        return _MAX_FLOAT
    if x == -np.inf:
        return -_MAX_FLOAT
    return x


@njit(**_JIT)
def _clip(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(**_JIT)
def _search_right(a, x):
    """numpy.searchsorted(a, x, side="right") for sorted a."""
    lo, hi = 0, a.size
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**_JIT)
def _search_left(a, x):
    """numpy.searchsorted(a, x, side="left") for sorted a."""
    lo, hi = 0, a.size
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**_JIT)
def _vsine(p, c):
    pc = p * c
    return math.sqrt(max((1.0 - pc) * (1.0 + pc), 0.0))


@njit(**_JIT)
def _atanh_ratio(x):
    if abs(x) < 1e-4:
        x2 = x * x
        return 1.0 + x2 / 3.0 + x2 * x2 / 5.0
    return np.arctanh(x) / x


@njit(**_JIT)
def _seg_range(p, c_a, c_b, s_a, s_b, dz):
    s_sum = s_a + s_b
    c_sum = c_a + c_b
    return p * c_sum * dz / s_sum, dz * c_sum / (s_sum * s_a * s_b)


@njit(**_JIT)
def _seg_time(p, c_a, c_b, s_a, s_b, dz):
    s_sum = s_a + s_b
    c_sum = c_a + c_b
    k = dz * c_sum * (1.0 + s_a * s_b) / (s_sum * (c_a * c_a + c_b * c_b - (p * c_a * c_b) ** 2))
    g_k = (c_b - c_a) * k / (dz if dz > 0 else 1.0)
    return k * _atanh_ratio(abs(g_k))


@njit(**_JIT)
def _turn(p, c_a, s_a, c_o, h, with_time):
    dc = c_o - c_a
    return (
        s_a * h / (p * dc),
        np.arctanh(min(s_a, 1.0 - 1e-16)) * h / dc if with_time else np.nan,
        -h / (s_a * p * p * dc),
    )


@njit(**_JIT)
def _coef(up, n):
    """(alpha, beta, gamma, last leg descends) of branch (up, n): R = αA + βB + γΔ."""
    if n == 0:
        return 0.0, 0.0, (-1.0 if up else 1.0), not up
    odd = (n % 2) == 1
    if up:
        alpha = float(n + 1 if odd else n)
        beta = float(n - 1 if odd else n)
    else:
        alpha = float(n - 1 if odd else n)
        beta = float(n + 1 if odd else n)
    return alpha, beta, (1.0 if up == odd else -1.0), up == odd


# ---------------------------------------------------------------------------
# the medium (source and bottom inserted as nodes) and one target
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _medium(z0, c0, zs, bottom):
    """Augmented nodes z, c, layer thicknesses h, source index, interpolation (index, weight)."""
    n0 = z0.size
    cnt = 0
    for i in range(n0):
        if z0[i] < bottom:
            cnt += 1
    buf = np.empty(cnt + 2)
    k = 0
    for i in range(n0):
        if z0[i] < bottom:
            buf[k] = z0[i]
            k += 1
    buf[cnt] = zs
    buf[cnt + 1] = bottom
    z = np.unique(buf)
    n = z.size
    c = np.empty(n)
    wi = np.empty(n, np.int64)
    ww = np.empty(n)
    src = 0
    for k in range(n):
        i = min(max(_search_right(z0, z[k]) - 1, 0), n0 - 2)
        w = (z[k] - z0[i]) / (z0[i + 1] - z0[i])
        wi[k] = i
        ww[k] = w
        c[k] = (1.0 - w) * c0[i] + w * c0[i + 1]
        if z[k] == zs:
            src = k
    h = z[1:] - z[:-1]
    return z, c, h, src, wi, ww


@njit(**_JIT)
def _target(z, c, h, src, zt, r):
    """(zt, r, j, c_t, c_lo, c_hi, w, below, same, p_max, max_at_source) of one target."""
    n = z.size
    j = min(max(_search_right(z, zt) - 1, 0), n - 2)
    w = (zt - z[j]) / h[j]
    c_lo, c_hi = c[j], c[j + 1]
    ct = c_lo + (c_hi - c_lo) * w
    zs = z[src]
    below = zt > zs
    same = zt == zs
    if same:
        leg = c[src]
    elif below:
        leg = c[src]
        for k in range(src, max(j, src) + 1):
            leg = max(leg, c[k])
        leg = max(leg, ct)
    else:
        leg = c[src]
        for k in range(min(j + 1, src), src + 1):
            leg = max(leg, c[k])
        leg = max(leg, ct)
    return zt, r, j, ct, c_lo, c_hi, w, below, same, 1.0 / leg, leg == c[src]


# ---------------------------------------------------------------------------
# one ray parameter: node sines, prefix sums, the two turning points
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _row(c, h, src, p, s_src, s, pre_r, pre_t, pre_p, with_time, work):
    """Fill s, prefix sums (range, time, drdp); return the vertices A, B and k_up, m_lo.

    ``work`` is scratch of shape (3, n). The loops are split so that the
    node and layer kernels vectorize (blocked layers are selected to 0).
    """
    n = c.size
    pc = work[0]
    dr = work[1]
    dp = work[2]
    for k in range(n):
        x = p * c[k]
        pc[k] = x
        s[k] = math.sqrt(max((1.0 - x) * (1.0 + x), 0.0))
    s[src] = s_src
    # p c_s = cos θ rounds to 1 for nearly horizontal launches; |sin θ| > 0 says it is not turning.
    if s_src > 0.0:
        pc[src] = min(pc[src], _ONE_MINUS)
    for m in range(n - 1):
        s_a = s[m]
        s_b = s[m + 1]
        s_sum = s_a + s_b
        c_sum = c[m] + c[m + 1]
        blocked = max(pc[m], pc[m + 1]) >= 1.0
        r_m = p * c_sum * h[m] / s_sum
        p_m = h[m] * c_sum / (s_sum * s_a * s_b)
        dr[m] = 0.0 if blocked else r_m
        dp[m] = 0.0 if blocked else p_m
    pre_r[0] = 0.0
    pre_p[0] = 0.0
    for m in range(n - 1):
        pre_r[m + 1] = pre_r[m] + dr[m]
        pre_p[m + 1] = pre_p[m] + dp[m]
    pre_t[0] = 0.0
    if with_time:
        for m in range(n - 1):
            dt = 0.0
            if max(pc[m], pc[m + 1]) < 1.0:
                dt = _seg_time(p, c[m], c[m + 1], s[m], s[m + 1], h[m])
            pre_t[m + 1] = pre_t[m] + dt
    k_up = -1
    for k in range(src - 1, -1, -1):
        if pc[k] >= 1.0:
            k_up = k
            break
    a_r = a_t = a_p = np.nan
    if k_up >= 0:
        start = min(k_up + 1, n - 1)
        tr, tt, tp = _turn(p, c[start], s[start], c[k_up], h[min(k_up, n - 2)], with_time)
        a_r = abs(pre_r[start] - pre_r[src]) + tr
        a_p = abs(pre_p[start] - pre_p[src]) + tp
        if with_time:
            a_t = abs(pre_t[start] - pre_t[src]) + tt
    m_lo = -1
    for k in range(src + 1, n):
        if pc[k] >= 1.0:
            m_lo = k
            break
    b_r = b_t = b_p = np.nan
    if m_lo >= 0:
        mm = max(m_lo, 1)
        start = mm - 1
        tr, tt, tp = _turn(
            p, c[start], s[start], c[min(mm, n - 1)], h[min(mm - 1, n - 2)], with_time
        )
        b_r = abs(pre_r[start] - pre_r[src]) + tr
        b_p = abs(pre_p[start] - pre_p[src]) + tp
        if with_time:
            b_t = abs(pre_t[start] - pre_t[src]) + tt
    return a_r, a_t, a_p, b_r, b_t, b_p, k_up, m_lo


@njit(**_JIT)
def _leg_ok(tg, p, s_src):
    return (p < tg[9]) or (tg[10] and s_src > 0.0)


@njit(**_JIT)
def _eval(z, c, h, src, tg, theta, up, nt, with_time, s, pre_r, pre_t, pre_p, work):
    """Branch (up, nt) at |θ|: (range, time, drdp, p, s_t, k_up, m_lo); NaN where invalid."""
    n = z.size
    zt, j, ct, c_lo, c_hi, below, same = tg[0], tg[2], tg[3], tg[4], tg[5], tg[7], tg[8]
    c_s = c[src]
    p = math.cos(theta) / c_s
    s_src = math.sin(theta)
    a_r, a_t, a_p, b_r, b_t, b_p, k_up, m_lo = _row(
        c, h, src, p, s_src, s, pre_r, pre_t, pre_p, with_time, work
    )
    alpha, beta, gamma, _ = _coef(up, nt)
    s_t = _vsine(p, ct)
    node = j if below else min(j + 1, n - 1)
    c_node = c_lo if below else c_hi
    dz = abs(zt - z[node])
    part_r, part_p = _seg_range(p, c_node, ct, s[node], s_t, dz)
    part_t = _seg_time(p, c_node, ct, s[node], s_t, dz) if with_time else 0.0
    sign_part = 0.0 if same else (1.0 if below else -1.0)
    col = max(j, src) if below else min(j + 1, src)
    if same:
        d_r = d_t = d_p = 0.0
    else:
        d_r = sign_part * (abs(pre_r[col] - pre_r[src]) + part_r)
        d_t = sign_part * (abs(pre_t[col] - pre_t[src]) + part_t)
        d_p = sign_part * (abs(pre_p[col] - pre_p[src]) + part_p)
    valid = _leg_ok(tg, p, s_src)
    valid = valid and (alpha == 0 or np.isfinite(a_r))
    valid = valid and (beta == 0 or np.isfinite(b_r))
    valid = valid and (nt > 0 or (up and not below and not same) or (not up and below))
    if not valid:
        return np.nan, np.nan, np.nan, p, s_t, k_up, m_lo
    ar = a_r if alpha > 0 else 0.0
    at = a_t if alpha > 0 else 0.0
    ap = a_p if alpha > 0 else 0.0
    br = b_r if beta > 0 else 0.0
    bt = b_t if beta > 0 else 0.0
    bp = b_p if beta > 0 else 0.0
    rng = alpha * ar + beta * br + gamma * d_r
    tim = alpha * at + beta * bt + gamma * d_t
    drdp = alpha * ap + beta * bp + gamma * d_p
    return rng, tim, drdp, p, s_t, k_up, m_lo


# ---------------------------------------------------------------------------
# the launch grid and its table (shared by all targets of one source)
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _breakpoints(c, src):
    c_s = c[src]
    cnt = 0
    for k in range(c.size):
        if c[k] > c_s:
            cnt += 1
    buf = np.empty(cnt + 2)
    buf[0] = 0.0
    buf[1] = _THETA_MAX
    i = 2
    for k in range(c.size):
        if c[k] > c_s:
            buf[i] = np.arccos(c_s / c[k])
            i += 1
    u = np.unique(buf)
    m = 0
    for k in range(u.size):
        if u[k] <= _THETA_MAX:
            m += 1
    return u[:m].copy()


@njit(**_JIT)
def _grid(z, c, h, src, ppi):
    """Launch grid (θ, interval id), breakpoints and per-θ table (s, prefix range/drdp, A, B)."""
    n = c.size
    breaks = _breakpoints(c, src)
    nb = breaks.size
    counts = np.zeros(max(nb - 1, 0), np.int64)
    total = 0
    for i in range(nb - 1):
        width = breaks[i + 1] - breaks[i]
        if width <= 0:
            continue
        m = math.ceil(ppi * math.sqrt(width / 0.2))
        m = min(max(m, 5), ppi)
        counts[i] = m
        total += m
    theta = np.empty(total)
    interval = np.empty(total, np.int64)
    q = 0
    for i in range(nb - 1):
        m = counts[i]
        if m == 0:
            continue
        a = breaks[i]
        width = breaks[i + 1] - a
        for k in range(m):
            if k == 0:
                x = _END_REL
            elif k == m - 1:
                x = 1.0 - _END_REL
            else:
                x = 0.5 * (1.0 - math.cos(np.pi * k / (m - 1)))
            theta[q] = a + width * x
            interval[q] = i
            q += 1
    s = np.empty((total, n))
    pre_r = np.empty((total, n))
    pre_p = np.empty((total, n))
    pre_t = np.empty(n)
    wk = np.empty((3, n))
    ab = np.empty((total, 4))  # A range, A drdp, B range, B drdp
    c_s = c[src]
    for q in range(total):
        p = math.cos(theta[q]) / c_s
        a_r, _, a_p, b_r, _, b_p, _, _ = _row(
            c, h, src, p, math.sin(theta[q]), s[q], pre_r[q], pre_t, pre_p[q], False, wk
        )
        ab[q, 0] = a_r
        ab[q, 1] = a_p
        ab[q, 2] = b_r
        ab[q, 3] = b_p
    return theta, interval, breaks, s, pre_r, pre_p, ab


# ---------------------------------------------------------------------------
# root finding on one branch
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _hermite_root(f_lo, f_hi, m_lo, m_hi):
    t = _clip(f_lo / (f_lo - f_hi), 0.0, 1.0)
    cubic = np.isfinite(m_lo) and np.isfinite(m_hi)
    m0 = m_lo if cubic else 0.0
    m1 = m_hi if cubic else 0.0
    for _ in range(3):
        t2 = t * t
        t3 = t * t * t
        hh = (2 * t3 - 3 * t2 + 1) * f_lo + (t3 - 2 * t2 + t) * m0
        hh = hh + (-2 * t3 + 3 * t2) * f_hi + (t3 - t2) * m1
        dh = (6 * t2 - 6 * t) * f_lo + (3 * t2 - 4 * t + 1) * m0
        dh = dh + (-6 * t2 + 6 * t) * f_hi + (3 * t2 - 2 * t) * m1
        step = hh / dh if (cubic and dh != 0) else 0.0
        t = _clip(t - step, 0.0, 1.0)
    return t


@njit(**_JIT)
def _refine(
    z, c, h, src, tg, lo, hi, f_lo, f_hi, d_lo, d_hi, sa, sb, up, nt, s, pr, pt, pp, wk
):
    """Safeguarded Newton in u (θ = sa + (sb - sa) sin²(πu/2)); the root θ or NaN."""
    r = tg[1]
    c_s = c[src]
    width = sb - sa
    half_pi = 0.5 * np.pi
    lo = (2.0 / np.pi) * math.asin(math.sqrt(_clip((lo - sa) / width, 0.0, 1.0)))
    hi = (2.0 / np.pi) * math.asin(math.sqrt(_clip((hi - sa) / width, 0.0, 1.0)))
    span = hi - lo
    t = _hermite_root(
        f_lo,
        f_hi,
        d_lo * (width * half_pi * math.sin(np.pi * lo)) * span,
        d_hi * (width * half_pi * math.sin(np.pi * hi)) * span,
    )
    x = lo + t * span
    if not (x > lo and x < hi):
        x = 0.5 * (lo + hi)
    if f_lo == 0.0:
        x = lo
    f_last = np.inf
    for _ in range(60):
        th = sa + width * math.sin(half_pi * x) ** 2
        rng, _, drdp, _, _, _, _ = _eval(z, c, h, src, tg, th, up, nt, False, s, pr, pt, pp, wk)
        f = rng - r
        dfdx = drdp * (-math.sin(th) / c_s) * (width * half_pi * math.sin(np.pi * x))
        if _sign(f) == _sign(f_lo):
            lo = x
            f_lo = f
        else:
            hi = x
        newton = x - f / dfdx
        inside = np.isfinite(newton) and newton > lo and newton < hi
        x_new = newton if (inside and np.isfinite(f)) else 0.5 * (lo + hi)
        conv = abs(f) <= 1e-13 * max(1.0, r)
        # A Newton step this small leaves an error of its square: take it unevaluated.
        tiny_step = inside and abs(newton - x) <= 1e-9
        narrow = (hi - lo) <= 1e-15
        if not conv:
            x = x_new
        f_last = 0.0 if (tiny_step and not conv) else f
        if conv or narrow or tiny_step:
            break
    if np.isfinite(f_last) and abs(f_last) <= 1e-6 * max(1.0, r):
        return sa + width * math.sin(half_pi * x) ** 2
    return np.nan


@njit(**_JIT)
def _extremum(z, c, h, src, tg, lo, hi, up, nt, s, pr, pt, pp, wk):
    """Bisection on the sign of dR/dθ: the extremum of R inside a cell."""
    d_lo = _sign(_eval(z, c, h, src, tg, lo, up, nt, False, s, pr, pt, pp, wk)[2])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        d = _sign(_eval(z, c, h, src, tg, mid, up, nt, False, s, pr, pt, pp, wk)[2])
        if d == d_lo:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@njit(**_JIT)
def _solve_target(z, c, h, src, tg, theta, interval, breaks, s_grid, pre_r, pre_p, ab, max_turns):
    """Every eigenray of one target: rows (θ, up, n, time, range, drdp), sorted by time."""
    n = z.size
    P = theta.size
    zt, r, j, ct, c_lo, c_hi, below, same = tg[0], tg[1], tg[2], tg[3], tg[4], tg[5], tg[7], tg[8]
    c_s = c[src]
    s = np.empty(n)
    pr = np.empty(n)
    pt = np.empty(n)
    pp = np.empty(n)
    wk = np.empty((3, n))
    # Δ(p) on the grid (range, drdp); NaN where the leg turns.
    node = j if below else min(j + 1, n - 1)
    c_node = c_lo if below else c_hi
    dzn = abs(zt - z[node])
    col = max(j, src) if below else min(j + 1, src)
    sgn = 0.0 if same else (1.0 if below else -1.0)
    d0 = np.empty(P)
    d2 = np.empty(P)
    has_a = False
    has_bv = False
    for q in range(P):
        p = math.cos(theta[q]) / c_s
        seg_r, seg_p = _seg_range(p, c_node, ct, s_grid[q, node], _vsine(p, ct), dzn)
        if _leg_ok(tg, p, s_grid[q, src]):
            d0[q] = sgn * (abs(pre_r[q, col] - pre_r[q, src]) + seg_r)
            d2[q] = sgn * (abs(pre_p[q, col] - pre_p[q, src]) + seg_p)
        else:
            d0[q] = np.nan
            d2[q] = np.nan
        has_a = has_a or np.isfinite(ab[q, 0])
        has_bv = has_bv or np.isfinite(ab[q, 2])
    # The target's own turning-point angle (just inside: rounding must not put it outside).
    theta_b = np.arccos(_clip(c_s * tg[9], -1.0, 1.0)) * (1.0 + 1e-12)
    has_b = (tg[9] < 1.0 / c_s) and (theta_b < _THETA_MAX)
    b_interval = _search_right(breaks, theta_b) - 1
    q_b = min(max(_search_left(theta, theta_b) - 1, 0), P - 2)

    v = np.empty(P)
    dv = np.empty(P)
    change = np.zeros(max(P - 1, 0), np.bool_)
    hidden = np.zeros(max(P - 1, 0), np.bool_)
    cap = 4 * P + 8
    br = np.empty((cap, 6))  # lo, hi, f_lo, f_hi, d_lo, d_hi
    ext = np.empty(P)
    ext_q = np.empty(P, np.int64)
    ext_v = np.empty(P)
    roots = np.empty((cap * (2 * max_turns + 2), 3))
    n_roots = 0
    exhausted_up = False
    exhausted_down = False
    for nt in range(max_turns + 1):
        for up in (True, False):
            alpha, beta, gamma, _ = _coef(up, nt)
            if (exhausted_up if up else exhausted_down) or (alpha > 0 and not has_a):
                continue
            if beta > 0 and not has_bv:
                continue
            if nt == 0 and not ((not below and not same) if up else below):
                continue
            for q in range(P):
                vq = gamma * d0[q]
                dq = gamma * d2[q]
                if alpha:
                    vq = vq + alpha * ab[q, 0]
                    dq = dq + alpha * ab[q, 1]
                if beta:
                    vq = vq + beta * ab[q, 2]
                    dq = dq + beta * ab[q, 3]
                v[q] = vq - r
                dv[q] = dq * (-math.sin(theta[q]) / c_s)
            any_hidden = False
            any_below = False
            for q in range(P - 1):
                v0, v1, e0, e1 = v[q], v[q + 1], dv[q], dv[q + 1]
                ok = np.isfinite(v0) and np.isfinite(v1) and interval[q] == interval[q + 1]
                change[q] = ok and v0 * v1 <= 0.0
                hid = ok and not change[q] and e0 * e1 < 0.0
                if hid:
                    # Only where the tangents at both ends meet beyond zero can the
                    # extremum reach it.
                    a0, a1 = theta[q], theta[q + 1]
                    bound = v0 + e0 * ((v1 - v0 + e0 * a0 - e1 * a1) / (e0 - e1) - a0)
                    hid = _sign(bound) != _sign(v0)
                hidden[q] = hid
                any_hidden = any_hidden or hid
            for q in range(P):
                if np.isfinite(v[q]) and v[q] <= 0.0:
                    any_below = True
                    break
            if nt > 0 and not any_hidden and not any_below:
                # Later crossings lie farther out: this launch direction is done.
                if up:
                    exhausted_up = True
                else:
                    exhausted_down = True
            if has_b and P > 1:
                change[q_b] = False
                hidden[q_b] = False
            nb = 0
            for q in range(P - 1):
                if change[q]:
                    br[nb, 0] = theta[q]
                    br[nb, 1] = theta[q + 1]
                    br[nb, 2] = v[q]
                    br[nb, 3] = v[q + 1]
                    br[nb, 4] = dv[q]
                    br[nb, 5] = dv[q + 1]
                    nb += 1
            if has_b and P > 1:
                vb = _eval(z, c, h, src, tg, theta_b, up, nt, False, s, pr, pt, pp, wk)[0] - r
                q = q_b
                for half in range(2):
                    if half == 0:
                        xa, fa, xb, fb = theta[q], v[q], theta_b, vb
                        same_iv = interval[q] == b_interval
                    else:
                        xa, fa, xb, fb = theta_b, vb, theta[q + 1], v[q + 1]
                        same_iv = interval[q + 1] == b_interval
                    if (
                        same_iv
                        and np.isfinite(fa)
                        and np.isfinite(fb)
                        and ((_sign(fa) != _sign(fb)) or fa == 0.0)
                    ):
                        br[nb, 0] = xa
                        br[nb, 1] = xb
                        br[nb, 2] = fa
                        br[nb, 3] = fb
                        br[nb, 4] = np.nan
                        br[nb, 5] = np.nan
                        nb += 1
            n_ext = 0
            for q in range(P - 1):
                if hidden[q]:
                    e = _extremum(
                        z, c, h, src, tg, theta[q], theta[q + 1], up, nt, s, pr, pt, pp, wk
                    )
                    ve = _eval(z, c, h, src, tg, e, up, nt, False, s, pr, pt, pp, wk)[0] - r
                    if np.isfinite(ve) and _sign(ve) != _sign(v[q]):
                        ext[n_ext] = e
                        ext_q[n_ext] = q
                        ext_v[n_ext] = ve
                        n_ext += 1
            for i in range(n_ext):
                q = ext_q[i]
                br[nb, 0] = theta[q]
                br[nb, 1] = ext[i]
                br[nb, 2] = v[q]
                br[nb, 3] = ext_v[i]
                br[nb, 4] = dv[q]
                br[nb, 5] = np.nan
                nb += 1
            for i in range(n_ext):
                q = ext_q[i]
                br[nb, 0] = ext[i]
                br[nb, 1] = theta[q + 1]
                br[nb, 2] = ext_v[i]
                br[nb, 3] = v[q + 1]
                br[nb, 4] = np.nan
                br[nb, 5] = dv[q + 1]
                nb += 1
            for i in range(nb):
                lo, hi = br[i, 0], br[i, 1]
                # The singular angles around the bracket: its interval's ends, and the
                # target's turning-point angle where that is nearer.
                iv = _search_right(breaks, 0.5 * (lo + hi)) - 1
                sa, sb = breaks[iv], breaks[iv + 1]
                if has_b and theta_b <= lo:
                    sa = max(sa, theta_b)
                if has_b and theta_b >= hi:
                    sb = min(sb, theta_b)
                root = _refine(
                    z, c, h, src, tg, lo, hi, br[i, 2], br[i, 3], br[i, 4], br[i, 5],
                    sa, sb, up, nt, s, pr, pt, pp, wk,
                )  # fmt: skip
                if np.isfinite(root):
                    roots[n_roots, 0] = root
                    roots[n_roots, 1] = 1.0 if up else 0.0
                    roots[n_roots, 2] = nt
                    n_roots += 1
    # Evaluate; every returned ray must hit its target: never a wrong one.
    out = np.empty((n_roots, _N_COLS))
    m = 0
    for i in range(n_roots):
        th = roots[i, 0]
        up = roots[i, 1] > 0.5
        nt = int(roots[i, 2])
        rng, tim, drdp, _, _, _, _ = _eval(z, c, h, src, tg, th, up, nt, True, s, pr, pt, pp, wk)
        if abs(rng - r) <= 1e-9 * max(1.0, r):
            out[m, _C_THETA] = th
            out[m, _C_UP] = roots[i, 1]
            out[m, _C_N] = nt
            out[m, _C_TIME] = tim
            out[m, _C_RANGE] = rng
            out[m, _C_DRDP] = drdp
            m += 1
    # Stable sort by time, then drop roots found on two branches where they join.
    order = np.arange(m)
    for i in range(1, m):
        k = order[i]
        q = i - 1
        while q >= 0 and out[order[q], _C_TIME] > out[k, _C_TIME]:
            order[q + 1] = order[q]
            q -= 1
        order[q + 1] = k
    keep = np.ones(m, np.bool_)
    for i in range(1, m):
        a, b = order[i - 1], order[i]
        la = out[a, 0] if out[a, 1] > 0.5 else -out[a, 0]
        lb = out[b, 0] if out[b, 1] > 0.5 else -out[b, 0]
        keep[i] = not (abs(la - lb) < 1e-9 and abs(out[a, 3] - out[b, 3]) < 1e-9)
    cnt = 0
    for i in range(m):
        if keep[i]:
            cnt += 1
    res = np.empty((cnt, _N_COLS))
    k = 0
    for i in range(m):
        if keep[i]:
            res[k] = out[order[i]]
            k += 1
    return res


# ---------------------------------------------------------------------------
# derivatives of one eigenray
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _seg_range_partials(p, c_a, c_b, s_a, s_b, dz):
    s_sum = s_a + s_b
    c_sum = c_a + c_b
    common = p * dz / s_sum
    return (
        common * (1.0 + p * p * c_a * c_sum / (s_a * s_sum)),
        common * (1.0 + p * p * c_b * c_sum / (s_b * s_sum)),
    )


@njit(**_JIT)
def _seg_tau_partials(p, c_a, c_b, s_a, s_b, dz, w_a, w_b, dt):
    m0 = dz * (c_a + c_b) / (c_a * c_b * (s_a * c_b + s_b * c_a))
    dc = c_b - c_a
    if abs(dc) <= 1e-9 * abs(c_a):
        i_v = 0.5 * m0
    else:
        i_v = (dt - c_a * m0) / dc
    i_hi = w_a * m0 + (w_b - w_a) * i_v
    return -(m0 - i_hi), -i_hi


@njit(**_JIT)
def _turn_partials(p, c_a, s_a, c_o, h):
    d = c_o - c_a
    r = s_a * h / (p * d)
    tau = s_a * (_atanh_ratio(s_a) - 1.0) * h / d
    r_ca = h * (s_a - p * p * c_a * d / s_a) / (p * d * d)
    return r_ca, -r / d, -h * s_a / (c_a * d) + tau / d, -tau / d


@njit(**_JIT)
def _derivatives(z, c, h, src, wi, ww, n0, tg, theta, up, nt, drdp, out):
    """Fill out[0:6] = dT/d(r, zs, zt), dθ/d(r, zs, zt); out[6:6+n0] dT/dc; then dθ/dc."""
    n = z.size
    zt, j, ct, c_lo, c_hi, w, below, same = tg[0], tg[2], tg[3], tg[4], tg[5], tg[6], tg[7], tg[8]
    s = np.empty(n)
    pr = np.empty(n)
    pt = np.empty(n)
    pq = np.empty(n)
    wk = np.empty((3, n))
    _, _, _, p, s_t, k_up, m_lo = _eval(z, c, h, src, tg, theta, up, nt, False, s, pr, pt, pq, wk)
    alpha, beta, gamma, last_down = _coef(up, nt)
    sign_part = 0.0 if same else (1.0 if below else -1.0)
    g_r = np.zeros(n)
    g_tau = np.zeros(n)
    lay_r = np.zeros((n - 1, 2))
    lay_t = np.zeros((n - 1, 2))
    for m in range(n - 1):
        in_a = (m >= k_up + 1) and (m <= src - 1) and (k_up >= 0)
        in_b = (m >= src) and (m <= m_lo - 2) and (m_lo >= 0)
        if below:
            in_d = (m >= src) and (m <= j - 1)
        else:
            in_d = (m >= j + 1) and (m <= src - 1)
        if same:
            mult = alpha * in_a + beta * in_b
        else:
            mult = alpha * in_a + beta * in_b + (gamma * sign_part) * in_d
        if mult == 0.0:
            continue  # 0 × anything is 0 after nan_to_num
        ra, rb = _seg_range_partials(p, c[m], c[m + 1], s[m], s[m + 1], h[m])
        if not (np.isfinite(ra) and np.isfinite(rb)):
            continue
        dt = _seg_time(p, c[m], c[m + 1], s[m], s[m + 1], h[m])
        ta, tb = _seg_tau_partials(p, c[m], c[m + 1], s[m], s[m + 1], h[m], 0.0, 1.0, dt)
        lay_r[m, 0] = _nan_to_num(mult * ra)
        lay_r[m, 1] = _nan_to_num(mult * rb)
        lay_t[m, 0] = _nan_to_num(mult * ta)
        lay_t[m, 1] = _nan_to_num(mult * tb)
    for m in range(n - 1):
        g_r[m] += lay_r[m, 0]
        g_tau[m] += lay_t[m, 0]
    for m in range(n - 1):
        g_r[m + 1] += lay_r[m, 1]
        g_tau[m + 1] += lay_t[m, 1]
    # Turning layers.
    for which in range(2):
        if which == 0:
            weight = alpha if k_up >= 0 else 0.0
            start, other = k_up + 1, k_up
        else:
            weight = beta if m_lo >= 0 else 0.0
            start, other = m_lo - 1, m_lo
        if weight > 0:
            st = min(max(start, 0), n - 1)
            ot = min(max(other, 0), n - 1)
            r_ca, r_co, t_ca, t_co = _turn_partials(p, c[st], s[st], c[ot], abs(z[st] - z[ot]))
            g_r[st] += weight * r_ca
            g_r[ot] += weight * r_co
            g_tau[st] += weight * t_ca
            g_tau[ot] += weight * t_co
    # The target's partial segment, ends ordered shallow -> deep within layer j.
    node = j if below else min(j + 1, n - 1)
    c_node = c_lo if below else c_hi
    s_node = s[node]
    dz = abs(zt - z[node])
    c_sh, c_dp = (c_node, ct) if below else (ct, c_node)
    s_sh, s_dp = (s_node, s_t) if below else (s_t, s_node)
    w_sh, w_dp = (0.0, w) if below else (w, 1.0)
    pr_a, pr_b = _seg_range_partials(p, c_sh, c_dp, s_sh, s_dp, dz)
    dt = _seg_time(p, c_sh, c_dp, s_sh, s_dp, dz)
    pt_lo, pt_hi = _seg_tau_partials(p, c_sh, c_dp, s_sh, s_dp, dz, w_sh, w_dp, dt)
    wgt = 0.0 if same else gamma * sign_part
    g_r[j] += _nan_to_num(wgt * (pr_a * (1.0 - w_sh) + pr_b * (1.0 - w_dp)))
    g_r[j + 1] += _nan_to_num(wgt * (pr_a * w_sh + pr_b * w_dp))
    g_tau[j] += _nan_to_num(wgt * pt_lo)
    g_tau[j + 1] += _nan_to_num(wgt * pt_hi)
    # Chain to the original nodes: c_aug = W c_orig.
    c_s = c[src]
    s_s = math.sin(theta)
    sgn_s = 1.0 if up else -1.0
    sgn_t = 1.0 if last_down else -1.0
    if up:
        g_src = (c[src] - c[src - 1]) / h[src - 1] if src > 0 else 0.0
    else:
        g_src = (c[src + 1] - c[src]) / h[src] if src < n - 1 else 0.0
    dp_dzs = -(sgn_s * p * c_s / s_s) / drdp
    dp_dzt = -(sgn_t * p * ct / s_t) / drdp
    k = -sgn_s / s_s
    out[0] = p
    out[1] = sgn_s * s_s / c_s
    out[2] = sgn_t * s_t / ct
    out[3] = k * c_s * (1.0 / drdp)
    out[4] = k * (c_s * dp_dzs + p * g_src)
    out[5] = k * c_s * dp_dzt
    dt_dc = out[6 : 6 + n0]
    de_dc = out[6 + n0 : 6 + 2 * n0]
    dt_dc[:] = 0.0
    gr_w = np.zeros(n0)
    for m in range(n):
        i = wi[m]
        dt_dc[i] += g_tau[m] * (1.0 - ww[m])
        dt_dc[i + 1] += g_tau[m] * ww[m]
        gr_w[i] += g_r[m] * (1.0 - ww[m])
        gr_w[i + 1] += g_r[m] * ww[m]
    dcs = np.zeros(n0)
    dcs[wi[src]] = 1.0 - ww[src]
    dcs[wi[src] + 1] += ww[src]
    for i in range(n0):
        de_dc[i] = k * (c_s * (-gr_w[i] / drdp) + p * dcs[i])


# ---------------------------------------------------------------------------
# entry points compiled
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _nearest_kernel(
    z0, c0, zs, zt, r, bottom, hint_theta, hint_tau, s_tau, s_theta, want_up, want_n, max_turns
):
    """One target: (count, row (θ, up, n, time, range, drdp) or NaNs, derivative vector)."""
    z, c, h, src, wi, ww = _medium(z0, c0, zs, bottom)
    tg = _target(z, c, h, src, zt, r)
    theta, interval, breaks, s_grid, pre_r, pre_p, ab = _grid(z, c, h, src, 24)
    rows = _solve_target(
        z, c, h, src, tg, theta, interval, breaks, s_grid, pre_r, pre_p, ab, max_turns
    )
    n0 = z0.size
    deriv = np.full(6 + 2 * n0, np.nan)
    pick = -1
    best = np.inf
    use_hint = np.isfinite(hint_theta)
    for i in range(rows.shape[0]):
        if want_up >= 0 and (int(rows[i, 1]) != want_up or int(rows[i, 2]) != want_n):
            continue
        launch = rows[i, 0] if rows[i, 1] > 0.5 else -rows[i, 0]
        d = ((launch - hint_theta) / s_theta) ** 2
        if np.isfinite(hint_tau):
            d += ((2.0 * rows[i, 3] - hint_tau) / s_tau) ** 2
        if pick < 0:
            pick, best = i, d
        elif use_hint and d < best:
            pick, best = i, d
    row = np.full(_N_COLS, np.nan)
    if pick >= 0:
        row[:] = rows[pick]
        up = rows[pick, 1] > 0.5
        _derivatives(
            z, c, h, src, wi, ww, n0, tg, rows[pick, 0], up, int(rows[pick, 2]), rows[pick, 5],
            deriv,
        )  # fmt: skip
    return rows.shape[0], row, deriv


@njit(**_JIT)
def _table_kernel(z0, c0, zs, zts, rs, bottom, max_turns, with_derivatives):
    """Many targets, one grid table: (target index, rows, derivative matrix)."""
    z, c, h, src, wi, ww = _medium(z0, c0, zs, bottom)
    theta, interval, breaks, s_grid, pre_r, pre_p, ab = _grid(z, c, h, src, 24)
    n0 = z0.size
    n_t = zts.size
    cap = 4 * n_t + 16
    idx = np.empty(cap, np.int64)
    rows = np.empty((cap, _N_COLS))
    k = 0
    for t in range(n_t):
        tg = _target(z, c, h, src, zts[t], rs[t])
        res = _solve_target(
            z, c, h, src, tg, theta, interval, breaks, s_grid, pre_r, pre_p, ab, max_turns
        )
        if k + res.shape[0] > cap:
            cap = 2 * (k + res.shape[0])
            idx2 = np.empty(cap, np.int64)
            rows2 = np.empty((cap, _N_COLS))
            idx2[:k] = idx[:k]
            rows2[:k] = rows[:k]
            idx, rows = idx2, rows2
        for i in range(res.shape[0]):
            idx[k] = t
            rows[k] = res[i]
            k += 1
    deriv = np.full((k if with_derivatives else 0, 6 + 2 * n0), np.nan)
    if with_derivatives:
        for i in range(k):
            tg = _target(z, c, h, src, zts[idx[i]], rs[idx[i]])
            _derivatives(
                z, c, h, src, wi, ww, n0, tg, rows[i, 0], rows[i, 1] > 0.5, int(rows[i, 2]),
                rows[i, 5], deriv[i],
            )  # fmt: skip
    # The arrival elevation needs s_t and c_t: (θ_t = ±atan2(s_t, p c_t)).
    arrival = np.empty(k)
    ray_p = np.empty(k)
    for i in range(k):
        tg = _target(z, c, h, src, zts[idx[i]], rs[idx[i]])
        p = math.cos(rows[i, 0]) / c[src]
        ct = tg[3]
        s_t = _vsine(p, ct)
        _, _, _, last_down = _coef(rows[i, 1] > 0.5, int(rows[i, 2]))
        arrival[i] = math.atan2(s_t, p * ct) * (-1.0 if last_down else 1.0)
        ray_p[i] = p
    return idx[:k].copy(), rows[:k].copy(), deriv, arrival, ray_p


# ---------------------------------------------------------------------------
# Python API
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class NearestEigenray:
    """The eigenray of one target, chosen as ``predict_fls`` chooses it.

    Attributes
    ----------
    n_eigenrays : int
        How many eigenrays the target has (0: shadow zone; then every other
        field is NaN and ``branch`` is "").
    travel_time_s, launch_elevation_rad : float
        One-way time (s) and launch elevation at the source (rad, positive up).
    branch : str
        "up-1", "down-0", ...
    d_time_d_range, d_time_d_source_depth, d_time_d_target_depth : float
        Derivatives of the one-way time (s/m).
    d_elevation_d_range, d_elevation_d_source_depth, d_elevation_d_target_depth : float
        Derivatives of the launch elevation (rad/m).
    d_time_d_speed, d_elevation_d_speed : ndarray, shape (n_nodes,)
        By every node speed of the profile (per m/s).
    """

    n_eigenrays: int
    travel_time_s: float
    launch_elevation_rad: float
    branch: str
    d_time_d_range: float
    d_time_d_source_depth: float
    d_time_d_target_depth: float
    d_elevation_d_range: float
    d_elevation_d_source_depth: float
    d_elevation_d_target_depth: float
    d_time_d_speed: np.ndarray
    d_elevation_d_speed: np.ndarray

    @property
    def found(self) -> bool:
        return bool(np.isfinite(self.travel_time_s))


def _check_geometry(ssp: SoundSpeedProfile, source_depth_m, bottom_depth_m):
    """The checks (and messages) of the numpy solver's medium; returns the bottom limit."""
    ssp.check_covers(source_depth_m, what="source depth")
    bottom = ssp.bottom_m if bottom_depth_m is None else float(bottom_depth_m)
    ssp.check_covers(bottom, what="bottom depth")
    if bottom < source_depth_m:
        raise ValueError(f"bottom depth {bottom} m is above the source at {source_depth_m} m")
    return bottom


def _check_targets(ssp, z, r, bottom):
    top = ssp.top_m
    bad = np.flatnonzero(~np.isfinite(z) | (z < top) | (z > bottom))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"target_depth_m[{i}] = {z[i]} m is outside the profile / bottom limit "
            f"[{top}, {bottom}] m"
        )
    bad = np.flatnonzero(~np.isfinite(r) | (r <= 0.0))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"range_m[{i}] = {r[i]} m must be finite and positive")


def _parse_branch(branch: str) -> tuple[int, int]:
    if not branch:
        return -1, -1
    head, _, tail = branch.partition("-")
    if head not in ("up", "down") or not tail.isdigit():
        raise ValueError(f"branch {branch!r} is not a label like 'up-1' or 'down-0'")
    return int(head == "up"), int(tail)


def nearest_eigenray(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    target_depth_m: float,
    range_m: float,
    bottom_depth_m: float | None = None,
    elevation_hint_rad: float = np.nan,
    two_way_time_hint_s: float = np.nan,
    hint_sigmas=(1e-3, 1e-2),
    branch: str = "",
    max_turns: int = 4,
) -> NearestEigenray:
    """The eigenray to one target nearest a measured (τ, θ), with derivatives (compiled).

    Same search as :func:`graphslam.acoustics.eigenray.eigenrays` (every
    reflection-free eigenray up to ``max_turns`` turning points) and the same
    choice as :func:`graphslam.acoustics.measurement.predict_fls`: a forced
    ``branch`` first, then the smallest (θ - θ_hint)²/σ_θ² + (2T - τ_hint)²/σ_τ²
    (the time term only with a finite ``two_way_time_hint_s``), else the
    first arrival.

    Parameters
    ----------
    ssp : SoundSpeedProfile
        The medium; it must cover source, target and bottom limit.
    source_depth_m, target_depth_m, range_m : float
        Sonar depth (m), target depth (m) and horizontal range (m, > 0).
    bottom_depth_m : float, optional
        Rays may not go below this (m); default the profile's last node.
    elevation_hint_rad, two_way_time_hint_s : float, optional
        The measurement (rad, s two-way); NaN: no hint (first arrival).
    hint_sigmas : (float, float), default (1e-3, 1e-2)
        (σ_τ s, σ_θ rad) of the branch-choice metric.
    branch : str, default ""
        Force a branch label ("up-1", ...); "" = no preference.
    max_turns : int, default 4
        Largest number of turning points searched.

    Returns
    -------
    NearestEigenray
        ``found`` is False (NaN fields) in a shadow zone or without the
        forced branch.

    Examples
    --------
    >>> ssp = SoundSpeedProfile(
    ...     depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    ...     speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499])
    >>> ray = nearest_eigenray(ssp, source_depth_m=60.0, target_depth_m=207.6, range_m=1852.0,
    ...                        elevation_hint_rad=np.radians(5.6))
    >>> ray.n_eigenrays, ray.branch, round(ray.travel_time_s, 6)
    (3, 'up-1', 1.237263)
    """
    zs = float(source_depth_m)
    bottom = _check_geometry(ssp, zs, bottom_depth_m)
    zt, r = float(target_depth_m), float(range_m)
    _check_targets(ssp, np.array([zt]), np.array([r]), bottom)
    want_up, want_n = _parse_branch(branch)
    s_tau, s_theta = (float(v) for v in hint_sigmas)
    count, row, d = _nearest_kernel(
        np.asarray(ssp.depth_m, dtype=float),
        np.asarray(ssp.speed_mps, dtype=float),
        zs,
        zt,
        r,
        bottom,
        float(elevation_hint_rad),
        float(two_way_time_hint_s),
        s_tau,
        s_theta,
        want_up,
        want_n,
        int(max_turns),
    )
    n0 = ssp.n_nodes
    found = np.isfinite(row[_C_THETA])
    up = found and row[_C_UP] > 0.5
    return NearestEigenray(
        n_eigenrays=int(count),
        travel_time_s=float(row[_C_TIME]),
        launch_elevation_rad=float(row[_C_THETA] if up else -row[_C_THETA]),
        branch=f"{'up' if up else 'down'}-{int(row[_C_N])}" if found else "",
        d_time_d_range=float(d[0]),
        d_time_d_source_depth=float(d[1]),
        d_time_d_target_depth=float(d[2]),
        d_elevation_d_range=float(d[3]),
        d_elevation_d_source_depth=float(d[4]),
        d_elevation_d_target_depth=float(d[5]),
        d_time_d_speed=d[6 : 6 + n0],
        d_elevation_d_speed=d[6 + n0 :],
    )


def eigenrays_table(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    target_depth_m,
    range_m,
    derivatives: bool = False,
    bottom_depth_m: float | None = None,
    max_turns: int = 4,
) -> EigenrayTable:
    """Compiled twin of :func:`graphslam.acoustics.eigenray.eigenrays_many` (same arguments).

    The launch-grid table is computed once and shared by all targets; each
    target is then solved as by :func:`nearest_eigenray`. One difference
    from the vectorized solver: a launch direction whose branches lie
    beyond the target is abandoned per target rather than when it is
    beyond every target (the same eigenrays wherever R grows with the
    number of turns, which the search assumes in both).
    """
    zs = float(source_depth_m)
    bottom = _check_geometry(ssp, zs, bottom_depth_m)
    z = np.atleast_1d(np.asarray(target_depth_m, dtype=float))
    r = np.atleast_1d(np.asarray(range_m, dtype=float))
    z, r = np.broadcast_arrays(z, r)
    z, r = np.ascontiguousarray(z.ravel()), np.ascontiguousarray(r.ravel())
    _check_targets(ssp, z, r, bottom)
    idx, rows, d, arrival, ray_p = _table_kernel(
        np.asarray(ssp.depth_m, dtype=float),
        np.asarray(ssp.speed_mps, dtype=float),
        zs,
        z,
        r,
        bottom,
        int(max_turns),
        bool(derivatives),
    )
    up = rows[:, _C_UP] > 0.5
    fields = {
        "target_index": idx,
        "travel_time_s": rows[:, _C_TIME].copy(),
        "launch_elevation_rad": np.where(up, rows[:, _C_THETA], -rows[:, _C_THETA]),
        "arrival_elevation_rad": arrival,
        "ray_parameter": ray_p,
        "n_turns": rows[:, _C_N].astype(int),
        "launched_up": up,
    }
    if derivatives:
        n0 = ssp.n_nodes
        fields.update(
            d_time_d_range=d[:, 0].copy(),
            d_time_d_source_depth=d[:, 1].copy(),
            d_time_d_target_depth=d[:, 2].copy(),
            d_elevation_d_range=d[:, 3].copy(),
            d_elevation_d_source_depth=d[:, 4].copy(),
            d_elevation_d_target_depth=d[:, 5].copy(),
            d_time_d_speed=d[:, 6 : 6 + n0].copy(),
            d_elevation_d_speed=d[:, 6 + n0 :].copy(),
        )
    return EigenrayTable(**fields)


#: The groups of kernels :func:`warm_up_kernels` can prepare, by the entry point that uses them:
#: ``nearest`` (:func:`nearest_eigenray`), ``table`` (:func:`eigenrays_table`), ``fls``
#: (one contact: ``measurement.fls_single`` and ``predict_fls``, the factor and the filters),
#: ``fls_many`` (``measurement.fls_many``, the batch smoother, and the seabed factor's
#: Gauss-Newton :func:`_plane_nearest_kernel`) and ``invert`` (:func:`invert`,
#: :func:`invert_nodes` and :func:`trace_to_time`, the seabed factor's inversion of bottom
#: returns).
KERNEL_GROUPS = ("nearest", "table", "fls", "fls_many", "invert")
#: The groups the estimators call (the eigenray API's ``nearest`` and ``table`` are not among them).
ESTIMATOR_KERNELS = ("fls", "fls_many", "invert")


class WarmUp(NamedTuple):
    """What :func:`warm_up_kernels` did.

    Attributes
    ----------
    seconds : float
        Wall-clock time it took.
    compiled : int
        Kernel signatures compiled (not found in numba's cache, or stale).
    loaded : int
        Kernel signatures loaded from numba's cache.
    """

    seconds: float
    compiled: int
    loaded: int


def _dispatchers() -> list:
    from numba.core.registry import CPUDispatcher

    return [v for v in globals().values() if isinstance(v, CPUDispatcher)]


def cache_counts() -> tuple[int, int]:
    """(loaded from cache, compiled) kernel signatures so far in this process, over every kernel."""
    hits = misses = 0
    for d in _dispatchers():
        hits += sum(d.stats.cache_hits.values())
        misses += sum(d.stats.cache_misses.values())
    return hits, misses


def signature_counts() -> dict[str, int]:
    """Compiled or loaded signatures per kernel (a kernel that grows during a timed run compiled
    there: the check of ``tests/test_kernels.py``)."""
    return {d.py_func.__name__: len(d.signatures) for d in _dispatchers()}


def warm_up_kernels(groups=KERNEL_GROUPS) -> WarmUp:
    """Compile (or load from numba's cache) the kernels of ``groups``, with the argument types
    the library passes them, so that no later call compiles.

    Each call goes through the same entry point, or the same array preparation, as the
    library's own calls (read-only profile nodes where those are read-only, writable arrays
    where ``fls_many`` makes them so): numba compiles one machine-code version per argument
    type signature, and a version compiled here for other types would leave the real one to
    compile inside a timed ping.

    Parameters
    ----------
    groups : iterable of str, default :data:`KERNEL_GROUPS`
        Names in :data:`KERNEL_GROUPS`; :data:`ESTIMATOR_KERNELS` are those the estimators use.
    """
    groups = tuple(groups)
    unknown = sorted(set(groups) - set(KERNEL_GROUPS))
    if unknown:
        raise ValueError(
            f"unknown kernel group '{unknown[0]}' (groups: {', '.join(KERNEL_GROUPS)})"
        )
    hits0, misses0 = cache_counts()
    t0 = time.perf_counter()
    ssp = SoundSpeedProfile(depth_m=[0.0, 50.0, 100.0], speed_mps=[1510.0, 1500.0, 1505.0])
    nan = math.nan
    if "nearest" in groups:
        nearest_eigenray(ssp, source_depth_m=20.0, target_depth_m=90.0, range_m=500.0,
                         elevation_hint_rad=0.0, two_way_time_hint_s=0.7)
    if "table" in groups:
        eigenrays_table(ssp, source_depth_m=20.0, target_depth_m=[90.0], range_m=[500.0],
                        derivatives=True)
    if "fls" in groups:
        # measurement.fls_single / _predict_compiled: the profile's own (read-only) nodes.
        _fls_kernel(ssp.depth_m, ssp.speed_mps, np.array([0.0, 0.0, 20.0]), 0.0,
                    np.array([300.0, 0.0, 90.0]), 90.0, nan, nan, 1e-3, 1e-2, -1, -1, 4)
        # fls_single(track=...): the factor continuing its last eigenray.
        _fls_tracked(ssp.depth_m, ssp.speed_mps, np.array([0.0, 0.0, 20.0]), 0.0,
                     np.array([300.0, 0.0, 90.0]), 90.0, nan, nan, 1e-3, 1e-2, 4, 0.1, 1, 0)
    if "fls_many" in groups:
        # measurement.fls_many: every array C-ordered and writable (np.require(..., "W")).
        one, zero = np.ones(1), np.zeros(1)
        ints = np.zeros(1, np.int64)
        _fls_many_kernel(
            np.array(ssp.depth_m, float)[None], np.array(ssp.speed_mps, float)[None],
            np.array([ssp.n_nodes]), ints.copy(), np.array([[0.0, 0.0, 20.0]]), zero.copy(),
            np.array([[300.0, 0.0, 90.0]]), np.array([90.0]), zero.copy(), np.full(1, nan),
            1e-3 * one, 1e-2 * one, 4, np.full(1, nan), ints - 1, ints.copy(), ints.copy(),
            ints.copy(), np.empty((1, 3)), np.empty((1, 3, 3)), np.empty((1, 3, 3)),
            np.zeros((1, 3, ssp.n_nodes)), 0, 1,
        )
        # The seabed factor's Gauss-Newton (factors.seabed.seabed_error), as it calls it.
        z, c, f = np.array(ssp.depth_m, float), np.array(ssp.speed_mps, float), np.empty((1, 2))
        _plane_nearest_kernel(
            z, c, np.array([0.0, 0.0, 20.0]), 0.0, 95.0, np.array([[90.0, 0.0, 0.0]]),
            np.zeros((1, 2)), np.array([1e3, 1e2]), 1e-3, 1e-2, 2, zero.copy(), one.copy(),
            np.zeros((1, 3)), zero.copy(), zero.copy(), np.array([300.0]), np.array([-0.3]),
            np.array([0.4]), ints.copy(), np.array([0.3]), ints.copy(), f, one.copy(),
            f.copy(), f.copy(), f.copy(), np.empty((1, 2, ssp.n_nodes)), zero.copy(),
            zero.copy(), zero.copy(), 0, 1,
        )
    if "invert" in groups:
        invert(ssp, source_depth_m=20.0, two_way_time_s=np.array([0.2]),
               elevation_rad=np.array([-0.5]))
        invert_nodes(np.array(ssp.depth_m, float), np.array(ssp.speed_mps, float), 20.0,
                     np.array([0.2]), np.array([-0.5]))
    hits, misses = cache_counts()
    return WarmUp(time.perf_counter() - t0, misses - misses0, hits - hits0)


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel; returns the seconds it took."""
    return warm_up_kernels(KERNEL_GROUPS).seconds


@njit(**_JIT)
def _fls_kernel(
    z0, c0, sonar, heading, contact, bottom, hint_theta, hint_tau, s_tau, s_theta, want_up,
    want_n, max_turns,
):  # fmt: skip
    """One contact's FLS prediction as predict_fls makes it.

    Returns (count, branch up, branch turns, meas (τ two-way, θ, φ), d_sonar (3, 3),
    d_contact (3, 3), d_speed (3, n0)); NaN everywhere without an eigenray.
    """
    de = contact[0] - sonar[0]
    dn = contact[1] - sonar[1]
    r = math.hypot(de, dn)
    count, row, d = _nearest_kernel(
        z0, c0, sonar[2], contact[2], r, bottom, hint_theta, hint_tau, s_tau, s_theta,
        want_up, want_n, max_turns,
    )  # fmt: skip
    return _fls_outputs(count, row, d, sonar, heading, contact, z0.size)


@njit(**_JIT)
def _fls_outputs(count, row, d, sonar, heading, contact, n0):
    """:func:`_fls_kernel`'s outputs from an eigenray row and its derivative vector."""
    de = contact[0] - sonar[0]
    dn = contact[1] - sonar[1]
    r = math.hypot(de, dn)
    meas = np.full(3, np.nan)
    d_sonar = np.full((3, 3), np.nan)
    d_contact = np.full((3, 3), np.nan)
    d_speed = np.full((3, n0), np.nan)
    if not np.isfinite(row[0]):
        return count, -1, -1, meas, d_sonar, d_contact, d_speed
    up = row[1] > 0.5
    meas[0] = 2.0 * row[3]
    meas[1] = row[0] if up else -row[0]
    a = math.atan2(de, dn) - heading
    meas[2] = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    ur_e, ur_n = de / r, dn / r
    r2 = r * r
    d_contact[0, 0] = 2 * d[0] * ur_e
    d_contact[0, 1] = 2 * d[0] * ur_n
    d_contact[0, 2] = 2 * d[2]
    d_contact[1, 0] = d[3] * ur_e
    d_contact[1, 1] = d[3] * ur_n
    d_contact[1, 2] = d[5]
    d_contact[2, 0] = dn / r2
    d_contact[2, 1] = -de / r2
    d_contact[2, 2] = 0.0
    for i in range(3):
        d_sonar[i, 0] = -d_contact[i, 0]
        d_sonar[i, 1] = -d_contact[i, 1]
    d_sonar[0, 2] = 2 * d[1]
    d_sonar[1, 2] = d[4]
    d_sonar[2, 2] = 0.0
    for i in range(n0):
        d_speed[0, i] = 2 * d[6 + i]
        d_speed[1, i] = d[6 + n0 + i]
        d_speed[2, i] = 0.0
    return count, (1 if up else 0), int(row[2]), meas, d_sonar, d_contact, d_speed


@njit(**_JIT)
def _track(z, c, h, src, tg, theta0, up, nt, s, pr, pt, pp, wk):
    """The root of branch (up, nt) reached from θ0 by safeguarded Newton; NaN if none.

    Stays inside θ0's interval between the breakpoints (and on θ0's side of
    the target's own turning-point angle), as the full search brackets
    there; at most 8 Newton steps to a sign change, then :func:`_refine`.
    ``s`` to ``wk`` are :func:`_eval`'s work arrays.
    """
    r = tg[1]
    c_s = c[src]
    breaks = _breakpoints(c, src)
    iv = _search_right(breaks, theta0) - 1
    if iv < 0 or iv >= breaks.size - 1:
        return np.nan
    sa, sb = breaks[iv], breaks[iv + 1]
    theta_b = np.arccos(_clip(c_s * tg[9], -1.0, 1.0)) * (1.0 + 1e-12)
    if (tg[9] < 1.0 / c_s) and (theta_b < _THETA_MAX):
        if theta_b <= theta0:
            sa = max(sa, theta_b)
        else:
            sb = min(sb, theta_b)
    if not (theta0 > sa and theta0 < sb):
        return np.nan
    x = theta0
    rng, _, drdp, _, _, _, _ = _eval(z, c, h, src, tg, x, up, nt, False, s, pr, pt, pp, wk)
    f = rng - r
    d = drdp * (-math.sin(x) / c_s)
    if not (np.isfinite(f) and np.isfinite(d)):
        return np.nan
    tol = 1e-13 * max(1.0, r)
    for _ in range(8):
        if abs(f) <= tol:
            return x
        if d == 0.0:
            return np.nan
        x_new = x - f / d
        if not (x_new > sa and x_new < sb):
            x_new = 0.5 * (x + (sa if x_new <= sa else sb))
        rng, _, drdp, _, _, _, _ = _eval(
            z, c, h, src, tg, x_new, up, nt, False, s, pr, pt, pp, wk
        )  # fmt: skip
        f_new = rng - r
        d_new = drdp * (-math.sin(x_new) / c_s)
        if not (np.isfinite(f_new) and np.isfinite(d_new)):
            return np.nan
        if _sign(f_new) != _sign(f) or f_new == 0.0:
            if x < x_new:
                lo, hi, f_lo, f_hi, d_lo, d_hi = x, x_new, f, f_new, d, d_new
            else:
                lo, hi, f_lo, f_hi, d_lo, d_hi = x_new, x, f_new, f, d_new, d
            return _refine(
                z, c, h, src, tg, lo, hi, f_lo, f_hi, d_lo, d_hi, sa, sb, up, nt, s, pr, pt,
                pp, wk,
            )  # fmt: skip
        x, f, d = x_new, f_new, d_new
    return np.nan


@njit(**_JIT)
def _fls_tracked(
    z0, c0, sonar, heading, contact, bottom, hint_theta, hint_tau, s_tau, s_theta, max_turns,
    theta0, up0, nt0,
):  # fmt: skip
    """:func:`_fls_kernel` continuing branch (up0, nt0) from launch angle |θ0|.

    Newton from the last evaluation's launch angle on its branch
    (:func:`_track`); where that finds no ray hitting the contact (or θ0 is
    NaN) the full search of every branch, nearest the hint. ``count`` is -1
    for a tracked ray (the other eigenrays were not searched).
    """
    if np.isfinite(theta0) and up0 >= 0:
        de = contact[0] - sonar[0]
        dn = contact[1] - sonar[1]
        r = math.hypot(de, dn)
        z, c, h, src, wi, ww = _medium(z0, c0, sonar[2], bottom)
        tg = _target(z, c, h, src, contact[2], r)
        up = up0 == 1
        n = z.size
        s = np.empty(n)
        pr = np.empty(n)
        pt = np.empty(n)
        pp = np.empty(n)
        wk = np.empty((3, n))
        root = _track(z, c, h, src, tg, theta0, up, nt0, s, pr, pt, pp, wk)
        if np.isfinite(root):
            rng, tim, drdp, _, _, _, _ = _eval(
                z, c, h, src, tg, root, up, nt0, True, s, pr, pt, pp, wk
            )  # fmt: skip
            if abs(rng - r) <= 1e-9 * max(1.0, r):
                n0 = z0.size
                row = np.empty(_N_COLS)
                row[_C_THETA] = root
                row[_C_UP] = 1.0 if up else 0.0
                row[_C_N] = nt0
                row[_C_TIME] = tim
                row[_C_RANGE] = rng
                row[_C_DRDP] = drdp
                deriv = np.full(6 + 2 * n0, np.nan)
                _derivatives(z, c, h, src, wi, ww, n0, tg, root, up, nt0, drdp, deriv)
                return _fls_outputs(-1, row, deriv, sonar, heading, contact, n0)
    return _fls_kernel(
        z0, c0, sonar, heading, contact, bottom, hint_theta, hint_tau, s_tau, s_theta, -1, -1,
        max_turns,
    )  # fmt: skip


@njit(**_JIT)
def _fls_many_kernel(
    z_all, c_all, n_nodes, profile, sonar, heading, contact, bottom, hint_theta, hint_tau,
    s_tau, s_theta, max_turns, theta0, up0, nt0, up_out, nt_out, meas, d_sonar, d_contact,
    d_speed, start, stop,
):  # fmt: skip
    """:func:`_fls_tracked` for contacts ``start`` to ``stop`` (GIL released: threads
    may share the arrays, each on its own rows).

    Contact ``i`` is seen through profile ``profile[i]``: the first
    ``n_nodes[p]`` entries of row ``p`` of ``z_all`` / ``c_all``. Results go
    to the output arrays, row ``i`` (``d_speed[i, :, :n_nodes[p]]``).
    """
    for i in range(start, stop):
        p = profile[i]
        n0 = n_nodes[p]
        z0 = np.ascontiguousarray(z_all[p, :n0])
        c0 = np.ascontiguousarray(c_all[p, :n0])
        _, up, nt, m, ds, dc, dv = _fls_tracked(
            z0, c0, sonar[i], heading[i], contact[i], bottom[i], hint_theta[i], hint_tau[i],
            s_tau[i], s_theta[i], max_turns, theta0[i], up0[i], nt0[i],
        )  # fmt: skip
        up_out[i] = up
        nt_out[i] = nt
        meas[i] = m
        d_sonar[i] = ds
        d_contact[i] = dc
        d_speed[i, :, :n0] = dv


# ---------------------------------------------------------------------------
# launched rays to a travel time: the compiled twin of raytrace._walk(..., "time")
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _sinh_ratio(x):
    if abs(x) < 1e-4:
        x2 = x * x
        return 1.0 + x2 / 6.0 + x2 * x2 / 120.0
    return np.sinh(x) / x


@njit(**_JIT)
def _time_walk_kernel(z, c, grad, src, reflect, p, sigma0, target, max_iter):
    """raytrace._walk(medium, θ, target, "time") ray by ray: (range, depth, time, sigma).

    ``p`` and ``sigma0`` are the launch of :func:`raytrace._launch` (flattened);
    the steps, their closed forms and the iteration bound are those of the
    vectorized walker, so a ray still walking after ``max_iter`` layer steps
    (the walker's ``8 * max_steps`` loop passes) gives NaN as there.
    """
    n_ray = p.size
    n_layers = grad.size
    n_nodes = c.size
    out_r = np.full(n_ray, np.nan)
    out_z = np.full(n_ray, np.nan)
    out_t = np.full(n_ray, np.nan)
    out_s = np.full(n_ray, np.nan)
    # A horizontal launch bends toward the slower side; give it that sign.
    below_slower = src + 1 < n_nodes and c[min(src + 1, n_nodes - 1)] < c[src]
    above_slower = src > 0 and c[max(src - 1, 0)] < c[src]
    flat_sigma = -1e-300 if (above_slower and not below_slower) else 1e-300
    lo_clip = -1 + 1e-16
    hi_clip = 1 - 1e-16
    for i in range(n_ray):
        tg = target[i]
        if not (np.isfinite(tg) and tg >= 0.0):
            continue
        pp = p[i]
        sg = sigma0[i]
        if sg == 0.0:
            sg = flat_sigma
        nd = src
        r = 0.0
        t = 0.0
        for _ in range(max_iter):
            down = sg > 0
            if reflect and not down and nd == 0:
                # Specular reflection at a pressure-release sea surface.
                sg = -sg
                down = True
            layer = nd if down else nd - 1
            if layer < 0 or layer >= n_layers:
                break
            c_a = c[nd]
            far = nd + 1 if down else nd - 1
            c_far = c[far]
            g = grad[layer]
            h = abs(z[far] - z[nd])
            s_a = abs(sg)
            turns = pp * c_far >= 1.0
            s_far = _vsine(pp, c_far)
            if turns:
                trn_r, trn_t, _ = _turn(pp, c_a, s_a, c_far, h, True)
                full_r = 2.0 * trn_r
                full_t = 2.0 * trn_t
            else:
                full_r = _seg_range(pp, c_a, c_far, s_a, s_far, h)[0]
                full_t = _seg_time(pp, c_a, c_far, s_a, s_far, h)
            rem = tg - t
            if rem <= full_t:
                # Finishes inside this layer (raytrace._in_layer_by_time).
                u_a = np.arctanh(_clip(sg, lo_clip, hi_clip))
                u_b = u_a - g * rem
                sech_b = 1.0 / np.cosh(u_b)
                dr = rem * _sinh_ratio(g * rem) * c_a * sech_b
                dz = np.sinh(0.5 * (u_a + u_b)) * rem * _sinh_ratio(0.5 * g * rem) * c_a * sech_b
                out_t[i] = tg
                out_r[i] = r + dr
                out_z[i] = z[nd] + dz
                out_s[i] = np.tanh(u_b)
                break
            r += full_r
            t += full_t
            if turns:
                sg = -sg
            else:
                nd = far
                sg = _sign(sg) * s_far
    return out_r, out_z, out_t, out_s


def _walk_time(medium, elevation_rad, time_s):
    """Compiled ``raytrace._walk(medium, elevation_rad, time_s, "time")[:4]`` (same shapes)."""
    th, p, sigma0 = _launch(medium, elevation_rad)
    target = np.asarray(time_s, dtype=float)
    th, p, sigma0, target = np.broadcast_arrays(th, p, sigma0, target)
    shape = th.shape
    n_layers = medium.z.size - 1
    out = _time_walk_kernel(
        np.ascontiguousarray(medium.z, dtype=float),
        np.ascontiguousarray(medium.c, dtype=float),
        np.ascontiguousarray(medium.gradient, dtype=float),
        int(medium.source_node),
        bool(medium.reflect_surface),
        np.ascontiguousarray(p.ravel(), dtype=float),
        np.ascontiguousarray(sigma0.ravel(), dtype=float),
        np.ascontiguousarray(target.ravel(), dtype=float),
        8 * (4 * n_layers + 16),
    )
    return tuple(a.reshape(shape) for a in out)


def trace_to_time(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    elevation_rad,
    time_s,
    reflect_surface: bool = False,
):
    """Compiled twin of :func:`graphslam.acoustics.raytrace.trace_to_time` (same arguments).

    Returns the same :class:`~graphslam.acoustics.raytrace.RayPoint`: range,
    depth, one-way time and local elevation after ``time_s``, NaN where the
    ray leaves the profile first or the time is not finite and >= 0.

    Examples
    --------
    >>> ssp = SoundSpeedProfile(depth_m=[0.0, 500.0], speed_mps=[1500.0, 1500.0])
    >>> pt = trace_to_time(ssp, source_depth_m=50.0, elevation_rad=-np.pi / 6, time_s=0.2)
    >>> round(float(pt.range_m), 6), round(float(pt.depth_m), 6)
    (259.807621, 200.0)
    """
    medium = _Medium.build(ssp, source_depth_m, reflect_surface)
    r, z, t, sigma = _walk_time(medium, elevation_rad, time_s)
    return RayPoint(range_m=r, depth_m=z, time_s=t, elevation_rad=_elevation_from_sigma(sigma))


def invert(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    two_way_time_s,
    elevation_rad,
    reflect_surface: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Compiled twin of :func:`graphslam.acoustics.raytrace.invert`: (range_m, depth_m).

    Each return (τ two-way, θ at the sonar) is the launched ray after τ/2;
    NaN where it leaves the profile (or reaches the surface without
    ``reflect_surface``).

    Examples
    --------
    >>> ssp = SoundSpeedProfile(depth_m=[0.0, 500.0], speed_mps=[1500.0, 1500.0])
    >>> r, z = invert(ssp, source_depth_m=0.0, two_way_time_s=0.4, elevation_rad=-np.pi / 2 + 1e-9)
    >>> round(float(z), 6)
    300.0
    """
    medium = _Medium.build(ssp, source_depth_m, reflect_surface)
    r, z, _, _ = _walk_time(medium, elevation_rad, 0.5 * np.asarray(two_way_time_s, dtype=float))
    return r, z


def invert_nodes(depth_m, speed_mps, source_depth_m: float, two_way_time_s, elevation_rad):
    """:func:`invert` on a profile given by its node arrays, without building one: (range, depth).

    The same medium (the nodes with the source inserted, speeds by
    ``np.interp`` as :meth:`SoundSpeedProfile.with_nodes` makes them) and the
    same walk, so the same numbers, without the profile objects and their
    validation per call (the seabed factor inverts its returns at every
    evaluation). The caller guarantees what :func:`invert` checks: valid
    nodes (``depth_m`` increasing float64) and a source within them; no
    surface reflection.
    """
    zs = float(source_depth_m)
    z = np.union1d(depth_m, [zs])
    c = np.interp(z, depth_m, speed_mps)
    # Read-only, as a profile's nodes are: the walk kernel's signature of invert(),
    # not a second one compiled for writable arrays.
    z.setflags(write=False)
    c.setflags(write=False)
    medium = _Medium(z=z, c=c, source_node=int(np.searchsorted(z, zs)))
    r, z, _, _ = _walk_time(medium, elevation_rad, 0.5 * np.asarray(two_way_time_s, dtype=float))
    return r, z


# ---------------------------------------------------------------------------
# the seabed factor's search: each bottom return's nearest point of a plane
# ---------------------------------------------------------------------------


@njit(**_JIT)
def _plane_nearest_kernel(
    z0, c0, source, heading, floor, plane, origin, w, s_tau, s_theta, n_iter, sin_az, cos_az,
    offset, off_down, along, range0, hint_theta, hint_tau, launched_up, theta0, good_out,
    tangent_out, tt_out, diff_out, g_z_out, d_zs_out, d_speed_out, east_out, north_out,
    range_out, start, stop,
):  # fmt: skip
    """The Gauss–Newton of :func:`graphslam.factors.seabed.seabed_error` for returns
    ``start`` to ``stop``, in compiled code (GIL released: threads may share the arrays).

    Return ``i``'s point of its plane (d0, g_e, g_n) = ``plane[i]`` about ``origin[i]`` at
    horizontal range R along its beam (``sin_az``, ``cos_az``) from the sonar
    ``source`` (east, north, depth) plus its ``offset`` (east, north) is seen
    through the eigenray :func:`_fls_tracked` continues from the measured launch
    angle ``theta0`` on the branch ``launched_up`` (a row outside the profile, as
    :func:`~graphslam.acoustics.measurement.fls_many` refuses it, has none);
    ``n_iter`` Gauss–Newton steps on R from ``range0`` toward the measured
    (``hint_tau``, ``hint_theta``) in the whitening ``w`` (2,), then the curve's
    values at the last R: ``good`` (1: an eigenray and a finite, non-zero tangent),
    the whitened tangent ∂(τ̂, θ̂)/∂R along the plane, its squared norm, the
    whitened difference measured − predicted, ∂(τ̂, θ̂)/∂(target depth), ∂/∂(source
    depth), ∂/∂(node speeds) (zero outside the profile), the point's east and
    north and R. The arithmetic, operation for operation, of the numpy steps it
    replaces (``factors/_seabed_reference.py``), so the same numbers.
    """
    n0 = z0.size
    top, end = z0[0], z0[n0 - 1]
    sz = source[2]
    sonar = np.zeros(3)
    sonar[2] = sz
    contact = np.empty(3)
    w0, w1 = w[0], w[1]
    for i in range(start, stop):
        d0, ge, gn = plane[i, 0], plane[i, 1], plane[i, 2]
        oe, on = origin[i, 0], origin[i, 1]
        sa, ca = sin_az[i], cos_az[i]
        rng = range0[i]
        for it in range(n_iter + 1):
            # The ray from the mean source: a return's own vertical offset moves its
            # target the other way.
            east = source[0] + offset[i, 0] + rng * sa
            north = source[1] + offset[i, 1] + rng * ca
            target = d0 + ge * (east - oe) + gn * (north - on) - off_down[i]
            contact[0] = rng * sa
            contact[1] = rng * ca
            contact[2] = floor if target > floor else target
            cz = contact[2]
            r = math.hypot(contact[0], contact[1])
            up = -2
            p0 = p1 = gz0 = gz1 = dzs0 = dzs1 = gr0 = gr1 = np.nan
            if (top <= sz) and (sz <= floor) and (floor <= end) and (top <= cz) and (
                cz <= floor
            ) and (r > 0.0):
                _, up, _, m, ds, dc, dv = _fls_tracked(
                    z0, c0, sonar, heading, contact, floor, hint_theta[i], hint_tau[i], s_tau,
                    s_theta, 4, theta0[i], launched_up[i], launched_up[i],
                )  # fmt: skip
                p0, p1 = m[0], m[1]
                gz0, gz1 = dc[0, 2], dc[1, 2]
                dzs0, dzs1 = ds[0, 2], ds[1, 2]
                gr0 = dc[0, 0] * sa + dc[0, 1] * ca
                gr1 = dc[1, 0] * sa + dc[1, 1] * ca
                d_speed_out[i, 0, :] = dv[0, :]
                d_speed_out[i, 1, :] = dv[1, :]
            else:
                d_speed_out[i, :, :] = 0.0
            good = (up >= 0) and np.isfinite(p0) and np.isfinite(p1)
            t0 = w0 * (gr0 + along[i] * gz0)  # whitened ∂(τ̂, θ̂)/∂R along the plane
            t1 = w1 * (gr1 + along[i] * gz1)
            f0 = w0 * (hint_tau[i] - p0)
            f1 = w1 * (hint_theta[i] - p1)
            tt = t0 * t0 + t1 * t1
            good = good and np.isfinite(tt) and tt > 0.0
            if it == n_iter:
                break
            step = (t0 * f0 + t1 * f1) / tt if good else 0.0
            moved = rng + step
            rng = 1e-3 if moved < 1e-3 else moved
        good_out[i] = 1 if good else 0
        tangent_out[i, 0] = t0
        tangent_out[i, 1] = t1
        tt_out[i] = tt
        diff_out[i, 0] = f0
        diff_out[i, 1] = f1
        g_z_out[i, 0] = gz0
        g_z_out[i, 1] = gz1
        d_zs_out[i, 0] = dzs0
        d_zs_out[i, 1] = dzs1
        east_out[i] = east
        north_out[i] = north
        range_out[i] = rng
