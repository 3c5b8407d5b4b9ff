"""Numerical reference ray tracer for piecewise-linear sound speed profiles.

This module is the independent yardstick for the closed-form layered tracer in
:mod:`graphslam.acoustics`: it shares no code with it (only the profile's node
arrays are read) and uses no per-layer closed form. Rays are found by
integrating the 2-D ray equations in arc length with DOP853
(:func:`scipy.integrate.solve_ivp`), one layer at a time so that no step
straddles a kink of c(z); eigenrays by a dense scan of launch angles refined
with :func:`scipy.optimize.brentq`; time and range along a monotone leg by
:func:`scipy.integrate.quad`. Everything here is slow (tens of milliseconds
per ray, 10-20 s per eigenray search) and is meant for tests and
benchmarks only, never for the estimators. Boundary interaction (surface or
bottom reflection), attenuation and amplitudes are deliberately left out: a
ray that reaches the top or the bottom of the profile simply stops.

Conventions follow DESIGN.md: depth z positive down, elevation angle theta
positive up, range r positive along the ray's horizontal direction, travel
time one-way. The state integrated is (r, z, xi, zeta, t) with
xi = cos(theta)/c (the ray parameter p, constant in a stratified medium) and
zeta = -sin(theta)/c, so that dz/ds = c zeta = -sin(theta).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

log = logging.getLogger(__name__)

#: Default absolute tolerances on (r [m], z [m], xi [s/m], zeta [s/m], t [s]).
#: zeta is ~1/c ~ 7e-4 s/m for steep rays and tends to 0 at a vertex, so its
#: floor is set far below rtol/c; t is ~1 s.
DEFAULT_ATOL = (1.0e-10, 1.0e-10, 1.0e-18, 1.0e-18, 1.0e-14)

#: Default largest step (m of arc). Without a cap DOP853 takes steps of
#: hundreds of metres along these nearly circular arcs; near-grazing node
#: crossings then inherit the dense-output error in depth times cot(theta)
#: (3e-7 m in range on the DESIGN.md surface-grazing eigenray); at 50 m it is
#: below 1e-9 m for ~25 % more work.
DEFAULT_MAX_STEP_M = 50.0

#: Exit reasons of a traced ray.
EXITS = ("surface", "bottom", "max_range", "max_time", "max_arc", "trapped")

# Consecutive zero-length layer segments after which a ray that is horizontal
# exactly at a sound speed minimum node is declared trapped there.
_MAX_ZERO_SEGMENTS = 6


class Crossing(NamedTuple):
    """One crossing of the target depth (unpacks as a 3-tuple)."""

    range_m: float
    time_s: float
    arrival_elevation_rad: float


@dataclass(frozen=True)
class RayPath:
    """A ray traced by :func:`trace_ode`.

    Attributes
    ----------
    range_m, depth_m, time_s, elevation_rad : ndarray, shape (n,)
        The accepted integrator steps (and every layer boundary, turning point
        and stop), in order along the ray: horizontal range (m), depth (m,
        positive down), one-way travel time (s) and elevation (rad, positive up).
    ray_parameter_spm : float
        p = cos(theta)/c at launch (s/m).
    exit : str
        Why the trace stopped, one of :data:`EXITS`: ``"surface"`` or
        ``"bottom"`` (reached the top or bottom node of the profile),
        ``"max_range"``, ``"max_time"``, ``"max_arc"``, or ``"trapped"`` (the
        ray runs exactly horizontally along a node that is a sound speed
        minimum and would stay there).
    turning_points : ndarray, shape (k, 3)
        (range m, depth m, time s) of each vertex (where the ray turns).
    invariant_error : float
        max |c^2 (xi^2 + zeta^2) - 1| over the path, a check on the integration.
    """

    range_m: np.ndarray
    depth_m: np.ndarray
    time_s: np.ndarray
    elevation_rad: np.ndarray
    ray_parameter_spm: float
    exit: str
    turning_points: np.ndarray
    invariant_error: float


@dataclass(frozen=True)
class _Segment:
    """One solve_ivp run inside one layer; z is monotone along it."""

    layer: int
    sol: object  # scipy OdeSolution over [s0, s1], or None when s1 == s0
    s0: float
    s1: float
    y0: np.ndarray
    y1: np.ndarray
    end: str  # "node", "turn", or an exit reason
    node: int  # node index crossed when end == "node", else -1
    n_turns_before: int  # turning points before this segment starts
    steps_s: np.ndarray
    steps_y: np.ndarray


def _check_profile(depth_m, speed_mps) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(depth_m, dtype=float)
    c = np.asarray(speed_mps, dtype=float)
    if z.ndim != 1 or z.shape != c.shape or z.size < 2:
        raise ValueError(
            f"depth_m and speed_mps must be 1-D of equal length >= 2, got shapes "
            f"{z.shape} and {c.shape}"
        )
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(c))):
        raise ValueError("depth_m and speed_mps must be finite")
    if np.any(np.diff(z) <= 0.0):
        i = int(np.flatnonzero(np.diff(z) <= 0.0)[0]) + 1
        raise ValueError(f"depth_m[{i}] = {z[i]} does not increase from {z[i - 1]}")
    if np.any(c <= 0.0):
        i = int(np.flatnonzero(c <= 0.0)[0])
        raise ValueError(f"speed_mps[{i}] = {c[i]} is not positive")
    return z, c


def _check_depth(z: np.ndarray, depth: float, what: str) -> float:
    d = float(depth)
    if not (np.isfinite(d) and z[0] <= d <= z[-1]):
        raise ValueError(f"{what} {d} m is outside the profile [{z[0]}, {z[-1]}] m")
    return d


def _layer_rhs(za: float, ca: float, g: float):
    """Ray equations in arc length s for c = ca + g (z - za)."""

    def rhs(s, y):
        c = ca + g * (y[1] - za)
        return np.array([c * y[2], c * y[3], 0.0, -g / (c * c), 1.0 / c])

    return rhs


def _event(fun, *, direction: float):
    fun.terminal = True
    fun.direction = direction
    return fun


def _segments(
    z,
    c,
    source_depth_m,
    elevation_rad,
    *,
    max_range_m,
    max_time_s,
    max_arc_m,
    rtol,
    atol,
    max_step_m,
):
    """Integrate a ray layer by layer; yields one :class:`_Segment` per solve_ivp run.

    Each run stays in one layer and ends at the first of: a node (the layer
    boundary), a turning point, or a stop. Turning points end a run too, so
    every run is monotone in depth; that is what makes node and target
    crossings impossible to miss between two steps.
    """
    n = z.size
    g_layers = np.diff(c) / np.diff(z)
    th = float(elevation_rad)
    if not (np.isfinite(th) and abs(th) < 0.5 * math.pi):
        raise ValueError(f"elevation_rad {th} must lie strictly within (-pi/2, pi/2)")
    zs = _check_depth(z, source_depth_m, "source_depth_m")
    cs = float(np.interp(zs, z, c))
    y = np.array([0.0, zs, math.cos(th) / cs, -math.sin(th) / cs, 0.0])
    r_lim = math.inf if max_range_m is None else float(max_range_m)
    t_lim = math.inf if max_time_s is None else float(max_time_s)
    atol = np.broadcast_to(np.asarray(DEFAULT_ATOL if atol is None else atol, float), (5,))

    # Where the ray starts: inside a layer, or on node k (choose the layer by
    # the direction of travel; when exactly horizontal, by the curvature:
    # dzeta/ds = -g/c^2, so a layer with g <= 0 below takes it down).
    k = int(np.searchsorted(z, zs))
    on_node = k < n and z[k] == zs
    s = 0.0
    n_turns = 0
    zero_run = 0
    if on_node:
        if y[3] != 0.0:
            going_down = y[3] > 0.0
        elif k < n - 1 and g_layers[k] <= 0.0:
            going_down = True
        elif k > 0 and g_layers[k - 1] >= 0.0:
            going_down = False
        elif k in (0, n - 1):
            going_down = k == n - 1  # bent out of the profile at once
        else:  # horizontal at a sound speed minimum: stays on the node
            yield _exit_segment(k - 1, s, y, "trapped", n_turns)
            return
        if going_down and k == n - 1:
            yield _exit_segment(k - 1, s, y, "bottom", n_turns)
            return
        if not going_down and k == 0:
            yield _exit_segment(0, s, y, "surface", n_turns)
            return
        layer = k if going_down else k - 1
        start = "bottom_node" if not going_down else "top_node"
    else:
        layer = k - 1
        start = "interior"

    while True:
        za, zb = z[layer], z[layer + 1]
        ca, g = c[layer], g_layers[layer]
        ev_top = _event(lambda s_, y_, za=za: y_[1] - za, direction=-1.0)
        ev_bot = _event(lambda s_, y_, zb=zb: y_[1] - zb, direction=1.0)
        ev_turn = _event(lambda s_, y_: y_[3], direction=0.0)
        ev_rng = _event(lambda s_, y_: y_[0] - r_lim, direction=1.0)
        ev_tim = _event(lambda s_, y_: y_[4] - t_lim, direction=1.0)
        # The boundary the ray starts on cannot be met again before a turn,
        # and after a turn no second turn exists in a linear layer (the other
        # vertex of the circular arc lies beyond c = 0). Leaving those events
        # out avoids spurious roots at the starting point.
        events, names = [ev_rng, ev_tim], ["max_range", "max_time"]
        if start != "top_node":
            events.append(ev_top)
            names.append("top")
        if start != "bottom_node":
            events.append(ev_bot)
            names.append("bottom")
        if start != "vertex" and g != 0.0:
            events.append(ev_turn)
            names.append("turn")
        # The node that could be overshot inside the step that holds a turn.
        if start == "top_node":
            far = "bottom"
        elif start == "bottom_node":
            far = "top"
        elif start == "interior":
            far = "bottom" if (y[3] > 0.0 or (y[3] == 0.0 and g < 0.0)) else "top"
        else:
            far = None

        if s >= max_arc_m:
            yield _exit_segment(layer, s, y, "max_arc", n_turns)
            return
        sol = solve_ivp(
            _layer_rhs(za, ca, g),
            (s, max_arc_m),
            y,
            method="DOP853",
            rtol=rtol,
            atol=atol,
            max_step=max_step_m,
            events=events,
            dense_output=True,
        )
        if sol.status == -1:
            raise RuntimeError(f"solve_ivp failed in layer {layer}: {sol.message}")
        fired = [
            (float(te[0]), name, ye[0])
            for te, ye, name in zip(sol.t_events, sol.y_events, names, strict=True)
            if te.size
        ]
        if fired:
            s1, what, y1 = min(fired, key=lambda f: f[0])
            y1 = np.array(y1, dtype=float)
        else:
            s1, what, y1 = float(sol.t[-1]), "max_arc", sol.y[:, -1].copy()

        if what == "turn":
            # A turn beyond the far node means the node was crossed and
            # re-crossed within one step of the continued layer: find the true
            # crossing on the dense output (z is monotone up to the turn).
            z_far = zb if far == "bottom" else za
            overshot = (far == "bottom" and y1[1] > zb) or (far == "top" and y1[1] < za)
            if overshot:

                def depth_past(q, sol=sol, z_far=z_far):
                    return sol.sol(q)[1] - z_far

                s1 = brentq(depth_past, s, s1, xtol=1e-13)
                y1 = sol.sol(s1)
                what = far
            else:
                y1[1] = min(max(y1[1], za), zb)
        if what in ("top", "bottom"):
            y1[1] = za if what == "top" else zb
            # Keep the sign of zeta consistent with the crossing direction.
            y1[3] = min(y1[3], -0.0) if what == "top" else max(y1[3], 0.0)

        steps_s = np.append(sol.t[sol.t < s1], s1)
        steps_y = np.column_stack([sol.y[:, sol.t < s1], y1])
        node = -1
        if what in ("top", "bottom"):
            node = layer if what == "top" else layer + 1
            end = "node"
        elif what == "turn":
            end = "turn"
        else:
            end = what
        if node == 0:
            end = "surface"
        elif node == n - 1:
            end = "bottom"
        yield _Segment(
            layer=layer,
            sol=sol.sol,
            s0=s,
            s1=s1,
            y0=y,
            y1=y1,
            end=end,
            node=node,
            n_turns_before=n_turns,
            steps_s=steps_s,
            steps_y=steps_y,
        )
        if end not in ("node", "turn"):
            return
        zero_run = zero_run + 1 if s1 - s <= 1e-9 else 0
        if zero_run >= _MAX_ZERO_SEGMENTS:
            yield _exit_segment(layer, s1, y1, "trapped", n_turns + (end == "turn"))
            return
        s, y = s1, y1
        if end == "turn":
            n_turns += 1
            start = "vertex"
        elif what == "top":
            layer -= 1
            start = "bottom_node"
        else:
            layer += 1
            start = "top_node"


def _exit_segment(layer, s, y, end, n_turns) -> _Segment:
    y = np.asarray(y, dtype=float)
    return _Segment(
        layer=layer,
        sol=None,
        s0=s,
        s1=s,
        y0=y,
        y1=y,
        end=end,
        node=-1,
        n_turns_before=n_turns,
        steps_s=np.array([s]),
        steps_y=y[:, None],
    )


def _elevation(y) -> float:
    return math.atan2(-y[3], y[2])


def trace_ode(
    depth_m,
    speed_mps,
    source_depth_m,
    elevation_rad,
    *,
    max_range_m=None,
    max_time_s=None,
    max_arc_m=1.0e6,
    rtol=1e-12,
    atol=None,
    max_step_m=DEFAULT_MAX_STEP_M,
) -> RayPath:
    """Trace one ray through a piecewise-linear c(z) by integrating the ray equations.

    The 2-D ray equations in arc length s, dr/ds = c xi, dz/ds = c zeta,
    dxi/ds = 0, dzeta/ds = -c_z/c^2, dt/ds = 1/c, are integrated with DOP853,
    restarted at every node so that no step straddles a kink of c(z) and at
    every turning point (zeta = 0) so that each run is monotone in depth.

    Parameters
    ----------
    depth_m, speed_mps : array_like, shape (n,)
        Profile nodes: depth (m, positive down, strictly increasing) and sound
        speed (m/s), linear in between (e.g. ``ssp.depth_m, ssp.speed_mps``).
    source_depth_m : float
        Launch depth (m), within the profile.
    elevation_rad : float
        Launch elevation (rad, positive up), strictly within (-pi/2, pi/2).
    max_range_m, max_time_s : float or None
        Stop at this horizontal range (m) or one-way time (s); default none.
    max_arc_m : float
        Safety stop on the arc length (m), default 1e6.
    rtol : float
        Relative tolerance of DOP853, default 1e-12.
    atol : float or array_like of 5, optional
        Absolute tolerances on (r, z, xi, zeta, t); default :data:`DEFAULT_ATOL`.
    max_step_m : float
        Largest integrator step in arc length (m), default
        :data:`DEFAULT_MAX_STEP_M`.

    Returns
    -------
    RayPath
        The path, the exit reason and the turning points.

    Raises
    ------
    ValueError
        On a malformed profile, a source outside it or an elevation of +-90 deg.
    """
    z, c = _check_profile(depth_m, speed_mps)
    ss, ys, turns = [], [], []
    exit_reason = "max_arc"
    for seg in _segments(
        z,
        c,
        source_depth_m,
        elevation_rad,
        max_range_m=max_range_m,
        max_time_s=max_time_s,
        max_arc_m=max_arc_m,
        rtol=rtol,
        atol=atol,
        max_step_m=max_step_m,
    ):
        first = 0 if not ss else 1  # each run starts where the last ended
        ss.append(seg.steps_s[first:])
        ys.append(seg.steps_y[:, first:])
        if seg.end == "turn":
            turns.append((seg.y1[0], seg.y1[1], seg.y1[4]))
        elif seg.end != "node":
            exit_reason = seg.end
    y = np.concatenate(ys, axis=1)
    cz = np.interp(y[1], z, c)
    inv = float(np.max(np.abs(cz**2 * (y[2] ** 2 + y[3] ** 2) - 1.0)))
    return RayPath(
        range_m=y[0],
        depth_m=y[1],
        time_s=y[4],
        elevation_rad=np.arctan2(-y[3], y[2]),
        ray_parameter_spm=float(y[2, 0]),
        exit=exit_reason,
        turning_points=np.array(turns, dtype=float).reshape(-1, 3),
        invariant_error=inv,
    )


def _crossings_detail(
    z,
    c,
    source_depth_m,
    elevation_rad,
    target_depth_m,
    *,
    max_range_m,
    rtol=1e-12,
    atol=None,
    max_step_m=None,
):
    """Crossings as (range, time, arrival elevation, turns before) and the exit reason."""
    zt = _check_depth(z, target_depth_m, "target_depth_m")
    # A target within 1e-9 m of a node is treated as on it: crossings are then
    # the node-crossing stops themselves (a root search there would be
    # ill-conditioned against the node event).
    near = np.flatnonzero(np.abs(z - zt) <= 1e-9)
    target_node = int(near[0]) if near.size else -1
    if target_node >= 0:
        zt = float(z[target_node])
    out = []
    exit_reason = "max_arc"
    for seg in _segments(
        z,
        c,
        source_depth_m,
        elevation_rad,
        max_range_m=max_range_m,
        max_time_s=None,
        max_arc_m=1.0e6,
        rtol=rtol,
        atol=atol,
        max_step_m=DEFAULT_MAX_STEP_M if max_step_m is None else max_step_m,
    ):
        if target_node >= 0:
            if seg.node == target_node:
                y1 = seg.y1
                out.append((float(y1[0]), float(y1[4]), _elevation(y1), seg.n_turns_before))
        elif seg.sol is not None and (seg.y0[1] - zt) * (seg.y1[1] - zt) < 0.0:

            def f(q, sol=seg.sol):
                return sol(q)[1] - zt

            a, b = seg.s0, seg.s1
            fa, fb = f(a), f(b)
            if fa * fb > 0.0:  # roundoff: the target is within ~1e-13 m of an end
                q = a if abs(fa) < abs(fb) else b
            else:
                q = brentq(f, a, b, xtol=1e-13)
            yq = seg.sol(q)
            out.append((float(yq[0]), float(yq[4]), _elevation(yq), seg.n_turns_before))
        if seg.end not in ("node", "turn"):
            exit_reason = seg.end
    return out, exit_reason


def crossings_ode(
    depth_m,
    speed_mps,
    source_depth_m,
    elevation_rad,
    target_depth_m,
    *,
    max_range_m,
    rtol=1e-12,
    atol=None,
    max_step_m=DEFAULT_MAX_STEP_M,
) -> list[Crossing]:
    """Every crossing of the target depth by one ray, in order along the ray.

    The ray is integrated as in :func:`trace_ode` until it leaves the profile
    (reaches its top or bottom node) or passes ``max_range_m``. A ray that only
    touches the target depth (a vertex exactly there) does not cross it; the
    launch point does not count when the source is at the target depth. A
    target on the profile's top or bottom node counts when the ray reaches it.

    Parameters
    ----------
    depth_m, speed_mps : array_like, shape (n,)
        Profile nodes (m, m/s).
    source_depth_m, target_depth_m : float
        Depths (m, positive down), within the profile.
    elevation_rad : float
        Launch elevation (rad, positive up).
    max_range_m : float
        Stop the ray at this horizontal range (m).
    rtol, atol, max_step_m
        Integrator settings, as in :func:`trace_ode`.

    Returns
    -------
    list of Crossing
        (range_m, time_s one-way, arrival_elevation_rad positive up) per crossing.
    """
    z, c = _check_profile(depth_m, speed_mps)
    out, _ = _crossings_detail(
        z,
        c,
        source_depth_m,
        elevation_rad,
        target_depth_m,
        max_range_m=max_range_m,
        rtol=rtol,
        atol=atol,
        max_step_m=max_step_m,
    )
    return [Crossing(r, t, a) for r, t, a, _ in out]


class _NoCrossing(Exception):
    """Crossing k does not exist for this launch angle."""


def default_launch_angles_rad(n_angles: int = 1801, n_near_horizontal: int = 61) -> np.ndarray:
    """Scan grid of launch elevations (rad), sorted, in (-89.9, 89.9) deg.

    ``n_angles`` uniformly spaced from -89.9 to 89.9 deg, plus 0 and
    +-``n_near_horizontal`` geometrically spaced from 1e-6 to 1e-1 deg, because
    eigenrays launched within a hundredth of a degree of horizontal exist
    (they turn right next to the source).
    """
    near = np.geomspace(1e-6, 1e-1, n_near_horizontal)
    deg = np.concatenate([np.linspace(-89.9, 89.9, n_angles), near, -near, [0.0]])
    return np.unique(np.radians(deg))


def eigenrays_ode(
    depth_m,
    speed_mps,
    source_depth_m,
    target_depth_m,
    range_m,
    *,
    n_angles: int = 1801,
    n_near_horizontal: int = 61,
    max_turns: int = 8,
    launch_angles_rad=None,
    xtol_rad: float = 1e-13,
    transition_xtol_rad: float = 1e-11,
    range_residual_m: float = 1e-3,
    rtol: float = 1e-12,
    atol=None,
    max_step_m: float = DEFAULT_MAX_STEP_M,
) -> list[dict]:
    """Every reflection-free eigenray from source to target, by shooting. Slow; reference only.

    1. Shoot a ray at every angle of a scan grid (see
       :func:`default_launch_angles_rad`) up to a little beyond the target's
       range, and record the range R_k at its k-th crossing of the target
       depth (k = 0, 1, ...). A ray still travelling at that range limit
       counts as overshooting its next crossing.
    2. Where two neighbouring rays differ in their number of crossings (a
       vertex passing through the target depth, a ray starting to touch the
       surface or bottom before the target), bisect down to
       ``transition_xtol_rad`` and add the rays found: an eigenray can sit between such
       a transition and the next grid angle, where R_k exists on one side only.
    3. For each k, a sign change of R_k - range between neighbouring angles
       brackets a root, refined on the launch angle by
       :func:`scipy.optimize.brentq`. R_k jumps where crossing indices shift;
       brentq then converges onto the jump, and such a root is rejected by
       its range residual (``range_residual_m``).

    Rays that touch the top or bottom of the profile before the target are
    not eigenrays here (no reflections). Two eigenrays on one branch closer
    in angle than the grid step can still be missed; densify the grid to
    check. About 2000 rays and 10-20 s on the DESIGN.md shelf-break case (2-core machine).

    Parameters
    ----------
    depth_m, speed_mps : array_like, shape (n,)
        Profile nodes (m, m/s).
    source_depth_m, target_depth_m : float
        Depths (m, positive down), within the profile.
    range_m : float
        Horizontal range from source to target (m), > 0.
    n_angles, n_near_horizontal : int
        Scan grid sizes, defaults 1801 (0.1 deg steps) and 61 per sign.
    max_turns : int
        Keep eigenrays with at most this many turning points before arrival,
        default 8; crossing indices above it are not scanned.
    launch_angles_rad : array_like, optional
        An explicit scan grid (rad); overrides the two sizes.
    xtol_rad : float
        brentq tolerance on the launch angle of a root (rad), default 1e-13.
    transition_xtol_rad : float
        Bisection tolerance on transitions (rad), default 1e-11.
    range_residual_m : float
        Largest accepted |R(theta*) - range| (m), default 1e-3.
    rtol, atol, max_step_m
        Integrator settings, as in :func:`trace_ode`.

    Returns
    -------
    list of dict
        Sorted by travel time, each with ``travel_time_s`` (one-way),
        ``launch_elevation_rad``, ``arrival_elevation_rad`` (positive up),
        ``crossing_index``, ``n_turns`` (vertices before arrival; a
        horizontal launch counts as one) and
        ``range_error_m`` (R(theta*) - range).
    """
    z, c = _check_profile(depth_m, speed_mps)
    zs = _check_depth(z, source_depth_m, "source_depth_m")
    zt = _check_depth(z, target_depth_m, "target_depth_m")
    r = float(range_m)
    if not (np.isfinite(r) and r > 0.0):
        raise ValueError(f"range_m {range_m} must be positive")
    if launch_angles_rad is None:
        angles = default_launch_angles_rad(n_angles, n_near_horizontal)
    else:
        angles = np.unique(np.asarray(launch_angles_rad, dtype=float))
    r_lim = 1.05 * r + 10.0
    k_max = int(max_turns)

    def shoot(theta, step_m=max_step_m):
        return _crossings_detail(
            z, c, zs, theta, zt, max_range_m=r_lim, rtol=rtol, atol=atol, max_step_m=step_m
        )

    def residual(k, crossings, exit_reason):
        if k < len(crossings):
            return crossings[k][0] - r
        if exit_reason == "max_range":
            return r_lim - r  # the next crossing, if any, lies beyond the limit
        return None

    def signature(shot):
        # Only a change in the number of crossings can hide a root next to a
        # grid angle; a change of exit alone (surface, bottom, range limit)
        # with equal counts cannot make a new crossing appear.
        return min(len(shot[0]), k_max + 1)

    # Scan and transitions with uncapped steps (3x faster on long rays, range
    # error ~1e-7 m); the brackets are re-checked with the accurate settings.
    shots = {float(th): shoot(th, math.inf) for th in angles}

    def refine(a, b):
        # Bisect [a, b] wherever the two ends differ in signature.
        stack = [(a, b)]
        while stack:
            lo, hi = stack.pop()
            if hi - lo <= transition_xtol_rad or signature(shots[lo]) == signature(shots[hi]):
                continue
            mid = 0.5 * (lo + hi)
            shots[mid] = shoot(mid, math.inf)
            stack.extend([(lo, mid), (mid, hi)])

    for a, b in zip(angles[:-1], angles[1:], strict=True):
        refine(float(a), float(b))
    grid = sorted(shots)

    coarse = []
    for j in range(len(grid) - 1):
        for k in range(k_max + 1):
            fa, fb = residual(k, *shots[grid[j]]), residual(k, *shots[grid[j + 1]])
            if fa is not None and fb is not None and (fa < 0.0) != (fb < 0.0):
                coarse.append((k, j))

    accurate = {}

    def f_accurate(k, j):
        if grid[j] not in accurate:
            accurate[grid[j]] = shoot(grid[j], max_step_m)
        return residual(k, *accurate[grid[j]])

    brackets = []
    for k, j in coarse:
        # A grid ray within ~1e-6 m of the target range can flip sign between
        # the two settings: widen the bracket by a grid step until it holds.
        for lo, hi in ((j, j + 1), (j - 1, j + 1), (j, j + 2), (j - 1, j + 2)):
            if lo < 0 or hi >= len(grid):
                continue
            fa, fb = f_accurate(k, lo), f_accurate(k, hi)
            if fa is not None and fb is not None and (fa < 0.0) != (fb < 0.0):
                brackets.append((k, grid[lo], grid[hi]))
                break
        else:
            log.warning("bracket of crossing %d at %.17g rad lost on re-check", k, grid[j])

    found = []
    for k, a, b in brackets:

        def f(theta, k=k):
            val = residual(k, *shoot(theta))
            if val is None:
                raise _NoCrossing
            return val

        try:
            theta = brentq(f, a, b, xtol=xtol_rad)
        except _NoCrossing:
            log.warning("crossing %d vanishes inside bracket [%.17g, %.17g] rad; skipped", k, a, b)
            continue
        crossings, _ = shoot(theta)
        if k >= len(crossings):  # converged onto a transition, not a root
            continue
        rk, tk, ak, nt = crossings[k]
        if abs(rk - r) > range_residual_m or nt > max_turns:
            log.debug(
                "rejected root k=%d theta=%.17g: residual %g m, %d turns", k, theta, rk - r, nt
            )
            continue
        if any(
            e["crossing_index"] == k and abs(e["launch_elevation_rad"] - theta) < 1e-10
            for e in found
        ):
            continue
        found.append(
            {
                "travel_time_s": tk,
                "launch_elevation_rad": float(theta),
                "arrival_elevation_rad": ak,
                "crossing_index": k,
                "n_turns": nt,
                "range_error_m": rk - r,
            }
        )
    return sorted(found, key=lambda e: e["travel_time_s"])


def range_time_quad(
    depth_m, speed_mps, p, z_from, z_to, *, to_vertex: bool = False
) -> tuple[float, float]:
    """Range and time along a monotone leg at ray parameter p, by quadrature per layer.

    Computes R = int p c / sqrt(1 - p^2 c^2) dz and T = int 1 / (c sqrt(1 - p^2 c^2)) dz
    over [z_from, z_to] with :func:`scipy.integrate.quad`. Where 1 - p c(z)
    vanishes at or near a layer end (a vertex at the end of the leg, or a
    near-horizontal ray), the layer is integrated in u = sqrt(1 - p c), in
    which both integrands are smooth: dz = -2u du / (p g), so
    R = int 2c / (|g| sqrt(1 + p c)) du and T = int 2 / (p |g| c sqrt(1 + p c)) du
    with c = (1 - u^2)/p.

    Parameters
    ----------
    depth_m, speed_mps : array_like, shape (n,)
        Profile nodes (m, m/s).
    p : float
        Ray parameter cos(theta)/c (s/m), >= 0.
    z_from, z_to : float
        Ends of the leg (m); the order does not matter. The ray must not turn
        inside it: p c(z) <= 1 on the whole leg (= 1 allowed at an end).
    to_vertex : bool
        ``z_to`` is the ray's vertex (p c(z_to) = 1 up to roundoff, checked to
        1e-9): integrate up to u = 0 exactly there. Needed because the leg is
        ill-conditioned at a vertex: an end depth off by dz changes the range
        by about sqrt(2 dz / (p |g|)), 2.5e-5 m for dz = 2e-13 m in a
        1/s gradient.

    Returns
    -------
    range_m, time_s : float
        Horizontal distance (m) and one-way travel time (s) along the leg.

    Raises
    ------
    ValueError
        If p c(z) > 1 somewhere on the leg, or an end lies outside the profile.
    """
    z, c = _check_profile(depth_m, speed_mps)
    lo, hi = sorted((_check_depth(z, z_from, "z_from"), _check_depth(z, z_to, "z_to")))
    p = float(p)
    if not p >= 0.0:
        raise ValueError(f"ray parameter {p} s/m must be >= 0")
    nodes = np.concatenate([[lo], z[(z > lo) & (z < hi)], [hi]])
    speeds = np.interp(nodes, z, c)
    w_nodes = 1.0 - p * speeds
    if to_vertex:
        end = 0 if float(z_to) == lo else -1
        if abs(w_nodes[end]) > 1e-9:
            raise ValueError(f"z_to {z_to} m is not a vertex: 1 - p c = {w_nodes[end]:.3g}")
        w_nodes[end] = 0.0
    if np.any(p * speeds > 1.0 + 1e-14):
        i = int(np.argmax(p * speeds))
        raise ValueError(
            f"the ray turns inside the leg: p c = {p * speeds[i]:.15g} > 1 at {nodes[i]} m"
        )
    opts = {"epsabs": 0.0, "epsrel": 1e-13, "limit": 200}
    rng = tim = 0.0
    for i in range(nodes.size - 1):
        a, b, ca, cb = nodes[i], nodes[i + 1], speeds[i], speeds[i + 1]
        if b <= a:
            continue
        g = (cb - ca) / (b - a)
        wa, wb = max(w_nodes[i], 0.0), max(w_nodes[i + 1], 0.0)
        if g != 0.0 and p > 0.0 and min(wa, wb) < abs(wa - wb):
            ua, ub = sorted((math.sqrt(wa), math.sqrt(wb)))
            ag = abs(g)
            rng += quad(
                lambda u, ag=ag: 2.0 * (1.0 - u * u) / (p * ag * math.sqrt(2.0 - u * u)),
                ua,
                ub,
                **opts,
            )[0]
            tim += quad(
                lambda u, ag=ag: 2.0 / (ag * (1.0 - u * u) * math.sqrt(2.0 - u * u)), ua, ub, **opts
            )[0]
        else:

            def cz(zz, a=a, ca=ca, g=g):
                return ca + g * (zz - a)

            rng += quad(lambda zz: p * cz(zz) / math.sqrt(1.0 - (p * cz(zz)) ** 2), a, b, **opts)[0]
            tim += quad(
                lambda zz: 1.0 / (cz(zz) * math.sqrt(1.0 - (p * cz(zz)) ** 2)), a, b, **opts
            )[0]
    return rng, tim
