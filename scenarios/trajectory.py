"""True platform motion: a record of sampled kinematics and builders for typical manoeuvres.

A :class:`Trajectory` is what the vehicle really did, sampled at a fixed
rate (1 Hz by default): position in the local level frame (x east, y north,
z down), heading from north clockwise, horizontal speed and the velocity
vector. Positions are *defined* as the trapezoidal integral of the sampled
velocity, so velocity and position are consistent to rounding and a
trapezoidal dead reckoning of the true velocity reproduces the track
exactly; between samples :meth:`Trajectory.at` integrates the linearly
interpolated velocity, which keeps the same consistency at any time. The
builders (:func:`straight`, :func:`constant_turn`, :func:`lawnmower`,
:func:`revisit_loop`) describe motion by legs and constant-rate turns plus
optional smooth depth changes. Against the continuous-time arc a 1 Hz
trapezoidal turn is off by centimetres, which is irrelevant because the
sampled record *is* the truth. Sensors, worlds and the mission log are left
to :mod:`graphslam.scenarios.sensors`, :mod:`graphslam.scenarios.world` and
:mod:`graphslam.scenarios.simulate`; no currents, sideslip, pitch or roll dynamics are
modelled (the vehicle moves along its heading).

Examples
--------
>>> tr = straight(duration_s=10.0, heading_rad=np.pi / 2, speed_mps=2.0, depth_m=50.0)
>>> len(tr), float(tr.east_m[-1]), round(float(tr.north_m[-1]), 9)
(11, 20.0, 0.0)
>>> mid = tr.at(2.5)
>>> float(mid.east_m[0])
5.0
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from graphslam.units import wrap_heading, wrap_pi

logger = logging.getLogger(__name__)

_TIME_TOL_S = 1e-9  # slack when checking that a requested time lies within the record


@dataclass(frozen=True, kw_only=True, eq=False)
class Trajectory:
    """Sampled true kinematics of the platform (all arrays of one length n).

    Attributes
    ----------
    time_s : ndarray, shape (n,)
        Sample times (s since mission start), strictly increasing.
    east_m, north_m, depth_m : ndarray, shape (n,)
        Position of the sonar / vehicle reference point (m); depth positive
        down, never negative.
    heading_rad : ndarray, shape (n,)
        Heading from north, clockwise, wrapped to [0, 2π) (rad).
    speed_mps : ndarray, shape (n,)
        Horizontal speed (m/s), non-negative.
    velocity_east_mps, velocity_north_mps, velocity_down_mps : ndarray, shape (n,)
        Velocity in the local level frame (m/s).

    Notes
    -----
    The builders make positions the trapezoidal integral of velocity; a
    record made by hand is accepted as it is (that consistency is not
    checked), and :meth:`at` then integrates the interpolated velocity
    between samples.
    """

    time_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray
    heading_rad: np.ndarray
    speed_mps: np.ndarray
    velocity_east_mps: np.ndarray
    velocity_north_mps: np.ndarray
    velocity_down_mps: np.ndarray

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):
            arr = np.array(getattr(self, f.name), dtype=float).reshape(-1)
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise ValueError(f"Trajectory: {f.name} has {arr.size} samples, expected {n}")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                i = int(bad[0])
                raise ValueError(f"Trajectory: {f.name}[{i}] = {arr[i]} is not finite")
            if f.name == "heading_rad":
                arr = wrap_heading(arr)
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)
        if n == 0:
            raise ValueError("Trajectory: needs at least one sample, got 0")
        steps = np.diff(self.time_s)
        bad = np.flatnonzero(steps <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"Trajectory: time_s[{i}] = {self.time_s[i]} s does not increase from "
                f"time_s[{i - 1}] = {self.time_s[i - 1]} s"
            )
        bad = np.flatnonzero(self.depth_m < 0.0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"Trajectory: depth_m[{i}] = {self.depth_m[i]} m is above the surface")
        bad = np.flatnonzero(self.speed_mps < 0.0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"Trajectory: speed_mps[{i}] = {self.speed_mps[i]} m/s is negative")

    def __len__(self) -> int:
        return int(self.time_s.size)

    @property
    def start_time_s(self) -> float:
        return float(self.time_s[0])

    @property
    def end_time_s(self) -> float:
        return float(self.time_s[-1])

    @property
    def duration_s(self) -> float:
        return self.end_time_s - self.start_time_s

    @property
    def pitch_rad(self) -> np.ndarray:
        """Flight-path pitch (rad, positive nose up): atan2(-v_down, horizontal speed)."""
        return np.arctan2(-self.velocity_down_mps, self.speed_mps)

    @classmethod
    def from_kinematics(
        cls,
        *,
        time_s,
        heading_rad,
        speed_mps,
        velocity_down_mps=None,
        start_east_m: float = 0.0,
        start_north_m: float = 0.0,
        start_depth_m: float = 0.0,
    ) -> Trajectory:
        """A trajectory from sampled heading, speed and vertical velocity.

        The horizontal velocity is speed × (sin ψ, cos ψ); positions are the
        trapezoidal integral of the sampled velocity from the start point.

        Parameters
        ----------
        time_s, heading_rad, speed_mps : array_like, shape (n,)
            Sample times (s), headings (rad, from north clockwise) and
            horizontal speeds (m/s).
        velocity_down_mps : array_like, shape (n,), optional
            Vertical velocity (m/s, positive down); default 0.
        start_east_m, start_north_m, start_depth_m : float
            Position at the first sample (m).
        """
        t = np.asarray(time_s, dtype=float).reshape(-1)
        psi = np.broadcast_to(np.asarray(heading_rad, dtype=float), t.shape)
        v = np.broadcast_to(np.asarray(speed_mps, dtype=float), t.shape)
        w = np.zeros_like(t) if velocity_down_mps is None else velocity_down_mps
        w = np.broadcast_to(np.asarray(w, dtype=float), t.shape)
        ve = v * np.sin(psi)
        vn = v * np.cos(psi)
        return cls(
            time_s=t,
            east_m=start_east_m + _cumulative_trapezoid(ve, t),
            north_m=start_north_m + _cumulative_trapezoid(vn, t),
            depth_m=start_depth_m + _cumulative_trapezoid(w, t),
            heading_rad=psi,
            speed_mps=v,
            velocity_east_mps=ve,
            velocity_north_mps=vn,
            velocity_down_mps=w,
        )

    def at(self, time_s) -> Trajectory:
        """The state at arbitrary times within the record, as a new Trajectory.

        Velocity and speed are interpolated linearly between samples and
        positions are their exact integral (a quadratic in time), so a record
        built by trapezoidal integration is reproduced at its own samples and
        stays consistent in between. Heading is interpolated along the
        shorter way round.

        Parameters
        ----------
        time_s : float or array_like, shape (m,)
            Strictly increasing times (s) within [start_time_s, end_time_s].

        Raises
        ------
        ValueError
            If a time lies outside the record.
        """
        t = np.atleast_1d(np.asarray(time_s, dtype=float)).reshape(-1)
        bad = np.flatnonzero(
            ~np.isfinite(t)
            | (t < self.start_time_s - _TIME_TOL_S)
            | (t > self.end_time_s + _TIME_TOL_S)
        )
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"Trajectory.at: time_s[{i}] = {t[i]} s is outside the trajectory "
                f"[{self.start_time_s}, {self.end_time_s}] s"
            )
        if len(self) == 1:
            return Trajectory(
                **{f.name: np.repeat(getattr(self, f.name), t.size) for f in fields(self)}
            )
        k = np.clip(np.searchsorted(self.time_s, t, side="right") - 1, 0, len(self) - 2)
        t0 = self.time_s[k]
        dt = self.time_s[k + 1] - t0
        s = t - t0
        frac = s / dt

        def lin(a):
            return a[k] + (a[k + 1] - a[k]) * frac

        def pos(x, v):
            return x[k] + v[k] * s + (v[k + 1] - v[k]) * s * s / (2.0 * dt)

        dpsi = wrap_pi(self.heading_rad[k + 1] - self.heading_rad[k])
        return Trajectory(
            time_s=t,
            east_m=pos(self.east_m, self.velocity_east_mps),
            north_m=pos(self.north_m, self.velocity_north_mps),
            depth_m=np.maximum(pos(self.depth_m, self.velocity_down_mps), 0.0),
            heading_rad=self.heading_rad[k] + dpsi * frac,
            speed_mps=lin(self.speed_mps),
            velocity_east_mps=lin(self.velocity_east_mps),
            velocity_north_mps=lin(self.velocity_north_mps),
            velocity_down_mps=lin(self.velocity_down_mps),
        )


def _cumulative_trapezoid(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y, dtype=float)
    if y.size > 1:
        np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t), out=out[1:])
    return out


# ---------------------------------------------------------------------------
# builders
# ---------------------------------------------------------------------------


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} = {value} must be finite and positive")
    return value


def _check_nonnegative(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} = {value} must be finite and non-negative")
    return value


def _turn_sign(name: str, turn: str) -> float:
    if turn not in ("left", "right"):
        raise ValueError(f"{name} = {turn!r} must be 'left' or 'right'")
    return 1.0 if turn == "right" else -1.0


def _depth_schedule(
    t_rel: np.ndarray,
    depth_m: float,
    depth_changes: Sequence[tuple[float, float]],
    max_vertical_rate_mps: float,
) -> np.ndarray:
    """Vertical velocity (m/s) at the sample times for smooth, rate-limited depth changes.

    Each change (t_i, z_i) starts at t_i and follows a smoothstep
    z(u) = z_a + (z_i - z_a)(3u² - 2u³) over T_i = 1.5 |z_i - z_a| / rate, whose
    steepest point moves at exactly ``max_vertical_rate_mps``.
    """
    w = np.zeros_like(t_rel)
    if not depth_changes:
        return w
    rate = _check_positive("max_vertical_rate_mps", max_vertical_rate_mps)
    current = depth_m
    free_from = -np.inf
    for i, change in enumerate(depth_changes):
        try:
            t_i, z_i = (float(x) for x in change)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"depth_changes[{i}] = {change!r} must be a (time_s, depth_m) pair"
            ) from exc
        if not (np.isfinite(t_i) and np.isfinite(z_i)) or z_i < 0.0:
            raise ValueError(
                f"depth_changes[{i}] = ({t_i}, {z_i}): time must be finite and depth >= 0 m"
            )
        if t_i < free_from:
            raise ValueError(
                f"depth_changes[{i}] starts at {t_i} s, before the previous change ends at "
                f"{free_from} s (max_vertical_rate_mps = {rate})"
            )
        dz = z_i - current
        duration = 1.5 * abs(dz) / rate
        if duration > 0.0:
            u = (t_rel - t_i) / duration
            inside = (u > 0.0) & (u < 1.0)
            w = w + np.where(inside, dz * 6.0 * u * (1.0 - u) / duration, 0.0)
        current = z_i
        free_from = t_i + duration
    return w


def _from_segments(
    segments: Sequence[tuple[float, float]],
    *,
    heading_rad: float,
    speed_mps: float,
    depth_m: float,
    depth_changes: Sequence[tuple[float, float]],
    max_vertical_rate_mps: float,
    start_east_m: float,
    start_north_m: float,
    start_time_s: float,
    sample_interval_s: float,
) -> Trajectory:
    """Trajectory from (duration_s, heading rate rad/s) segments at constant speed."""
    dt = _check_positive("sample_interval_s", sample_interval_s)
    _check_nonnegative("speed_mps", speed_mps)
    _check_nonnegative("depth_m", depth_m)
    if not np.isfinite(heading_rad):
        raise ValueError(f"heading_rad = {heading_rad} must be finite")
    durations = np.array([d for d, _ in segments], dtype=float)
    rates = np.array([r for _, r in segments], dtype=float)
    total = float(durations.sum())
    if total < dt:
        raise ValueError(
            f"total duration {total} s is shorter than sample_interval_s = {dt} s "
            "(a trajectory needs at least two samples)"
        )
    # Samples at the fixed rate; a final partial interval is dropped.
    n = int(np.floor(total / dt * (1.0 + 1e-12))) + 1
    t_rel = np.arange(n) * dt
    knots = np.concatenate([[0.0], np.cumsum(durations)])
    psi_knots = heading_rad + np.concatenate([[0.0], np.cumsum(durations * rates)])
    psi = np.interp(t_rel, knots, psi_knots)
    w = _depth_schedule(t_rel, depth_m, depth_changes, max_vertical_rate_mps)
    tr = Trajectory.from_kinematics(
        time_s=start_time_s + t_rel,
        heading_rad=psi,
        speed_mps=np.full(n, speed_mps),
        velocity_down_mps=w,
        start_east_m=start_east_m,
        start_north_m=start_north_m,
        start_depth_m=depth_m,
    )
    logger.debug("trajectory: %d samples over %.1f s", n, t_rel[-1])
    return tr


def straight(
    *,
    duration_s: float = 600.0,
    heading_rad: float = 1.5 * np.pi,
    speed_mps: float = 2.5,
    depth_m: float = 50.0,
    depth_changes: Sequence[tuple[float, float]] = (),
    max_vertical_rate_mps: float = 0.5,
    start_east_m: float = 0.0,
    start_north_m: float = 0.0,
    start_time_s: float = 0.0,
    sample_interval_s: float = 1.0,
) -> Trajectory:
    """A transit at constant speed and heading, with optional depth changes.

    Parameters
    ----------
    duration_s : float, default 600
        Length of the transit (s).
    heading_rad : float, default 3π/2
        Heading from north, clockwise (rad); the default is due west, as
        the seed's westerly transit along 32.8° N.
    speed_mps : float, default 2.5
        Horizontal speed (m/s, ≈ 4.9 kn: a large UUV or a slow submarine).
    depth_m : float, default 50
        Initial depth (m); the seed's boat sits at 50 m (§4.1).
    depth_changes : sequence of (time_s, depth_m), default ()
        Each change starts at ``time_s`` (relative to the start) and moves
        smoothly to ``depth_m``, at most ``max_vertical_rate_mps``; a change
        may not start before the previous one has ended.
    max_vertical_rate_mps : float, default 0.5
        Peak vertical speed of a depth change (m/s).
    start_east_m, start_north_m : float, default 0
        Start position (m).
    start_time_s : float, default 0
        Time of the first sample (s).
    sample_interval_s : float, default 1
        Sampling interval (s): 1 Hz.

    Returns
    -------
    Trajectory
    """
    return _from_segments(
        [(_check_positive("duration_s", duration_s), 0.0)],
        heading_rad=heading_rad,
        speed_mps=speed_mps,
        depth_m=depth_m,
        depth_changes=depth_changes,
        max_vertical_rate_mps=max_vertical_rate_mps,
        start_east_m=start_east_m,
        start_north_m=start_north_m,
        start_time_s=start_time_s,
        sample_interval_s=sample_interval_s,
    )


def constant_turn(
    *,
    leg_durations_s: Sequence[float] = (120.0, 120.0),
    heading_changes_rad: Sequence[float] = (0.5 * np.pi,),
    turn_rate_rad_s: float = np.radians(2.0),
    heading_rad: float = 0.0,
    speed_mps: float = 2.5,
    depth_m: float = 50.0,
    depth_changes: Sequence[tuple[float, float]] = (),
    max_vertical_rate_mps: float = 0.5,
    start_east_m: float = 0.0,
    start_north_m: float = 0.0,
    start_time_s: float = 0.0,
    sample_interval_s: float = 1.0,
) -> Trajectory:
    """Straight legs joined by constant-rate turns (the IMM's manoeuvre, seed §5.1).

    Parameters
    ----------
    leg_durations_s : sequence of float, default (120, 120)
        Duration of each straight leg (s); a leg may be 0.
    heading_changes_rad : sequence of float, default (π/2,)
        Heading change of the turn after each leg but the last (rad):
        positive turns right (clockwise), negative left. One fewer than legs.
    turn_rate_rad_s : float, default 2°/s
        Magnitude of the heading rate in every turn (rad/s); 2°/s at
        2.5 m/s is a 72 m turning radius.
    heading_rad : float, default 0
        Heading of the first leg (rad, from north clockwise).
    speed_mps, depth_m, depth_changes, max_vertical_rate_mps, start_east_m, start_north_m, \
start_time_s, sample_interval_s
        As in :func:`straight`.

    Examples
    --------
    >>> tr = constant_turn(leg_durations_s=(10.0, 10.0), heading_changes_rad=(-np.pi / 2,),
    ...                    turn_rate_rad_s=np.radians(3.0))
    >>> round(float(np.degrees(tr.heading_rad[-1])), 6)
    270.0
    """
    legs = [_check_nonnegative(f"leg_durations_s[{i}]", d) for i, d in enumerate(leg_durations_s)]
    changes = [float(c) for c in heading_changes_rad]
    if len(changes) != len(legs) - 1:
        raise ValueError(
            f"heading_changes_rad has {len(changes)} turns; expected one fewer than the "
            f"{len(legs)} legs in leg_durations_s"
        )
    rate = _check_positive("turn_rate_rad_s", turn_rate_rad_s)
    segments = [(legs[0], 0.0)]
    for i, (change, leg) in enumerate(zip(changes, legs[1:], strict=True)):
        if not np.isfinite(change):
            raise ValueError(f"heading_changes_rad[{i}] = {change} must be finite")
        segments.append((abs(change) / rate, np.sign(change) * rate))
        segments.append((leg, 0.0))
    return _from_segments(
        segments,
        heading_rad=heading_rad,
        speed_mps=speed_mps,
        depth_m=depth_m,
        depth_changes=depth_changes,
        max_vertical_rate_mps=max_vertical_rate_mps,
        start_east_m=start_east_m,
        start_north_m=start_north_m,
        start_time_s=start_time_s,
        sample_interval_s=sample_interval_s,
    )


def lawnmower(
    *,
    n_lines: int = 4,
    line_length_m: float = 1000.0,
    line_spacing_m: float = 200.0,
    first_turn: str = "right",
    turn_rate_rad_s: float = np.radians(2.0),
    heading_rad: float = 0.0,
    speed_mps: float = 2.5,
    depth_m: float = 50.0,
    depth_changes: Sequence[tuple[float, float]] = (),
    max_vertical_rate_mps: float = 0.5,
    start_east_m: float = 0.0,
    start_north_m: float = 0.0,
    start_time_s: float = 0.0,
    sample_interval_s: float = 1.0,
) -> Trajectory:
    """A survey of parallel lines run in alternate directions.

    Each line end is joined to the next line by a 90° turn, a crossing leg
    of ``line_spacing_m - 2R`` and another 90° turn (R = speed / turn rate),
    so that consecutive lines lie ``line_spacing_m`` apart; turns alternate
    between right and left.

    Parameters
    ----------
    n_lines : int, default 4
        Number of survey lines (>= 1).
    line_length_m : float, default 1000
        Length of each line (m).
    line_spacing_m : float, default 200
        Distance between adjacent lines (m); at least the turning diameter.
    first_turn : {"right", "left"}, default "right"
        Side of the first turn.
    turn_rate_rad_s : float, default 2°/s
        Heading rate in the turns (rad/s).
    heading_rad, speed_mps, depth_m, depth_changes, max_vertical_rate_mps, start_east_m, \
start_north_m, start_time_s, sample_interval_s
        As in :func:`constant_turn`; ``speed_mps`` must be positive.

    Raises
    ------
    ValueError
        If the turning diameter 2 × speed / turn rate exceeds the spacing.
    """
    if int(n_lines) != n_lines or n_lines < 1:
        raise ValueError(f"n_lines = {n_lines} must be a positive integer")
    v = _check_positive("speed_mps", speed_mps)
    length = _check_positive("line_length_m", line_length_m)
    spacing = _check_positive("line_spacing_m", line_spacing_m)
    rate = _check_positive("turn_rate_rad_s", turn_rate_rad_s)
    sign = _turn_sign("first_turn", first_turn)
    diameter = 2.0 * v / rate
    if diameter > spacing * (1.0 + 1e-12):
        raise ValueError(
            f"line_spacing_m = {spacing} m is less than the turning diameter "
            f"2 speed / turn rate = {diameter:.3f} m: raise turn_rate_rad_s or lower speed_mps"
        )
    quarter = 0.5 * np.pi / rate
    segments = [(length / v, 0.0)]
    for _ in range(int(n_lines) - 1):
        segments += [(quarter, sign * rate), ((spacing - diameter) / v, 0.0)]
        segments += [(quarter, sign * rate), (length / v, 0.0)]
        sign = -sign
    return _from_segments(
        segments,
        heading_rad=heading_rad,
        speed_mps=v,
        depth_m=depth_m,
        depth_changes=depth_changes,
        max_vertical_rate_mps=max_vertical_rate_mps,
        start_east_m=start_east_m,
        start_north_m=start_north_m,
        start_time_s=start_time_s,
        sample_interval_s=sample_interval_s,
    )


def revisit_loop(
    *,
    leg_length_m: float = 1500.0,
    return_length_m: float | None = None,
    mode: str = "loop",
    turn: str = "right",
    turn_rate_rad_s: float = np.radians(2.0),
    heading_rad: float = 0.0,
    speed_mps: float = 2.5,
    depth_m: float = 50.0,
    depth_changes: Sequence[tuple[float, float]] = (),
    max_vertical_rate_mps: float = 0.5,
    start_east_m: float = 0.0,
    start_north_m: float = 0.0,
    start_time_s: float = 0.0,
    sample_interval_s: float = 1.0,
) -> Trajectory:
    """A leg, a turn back, and a return leg over the first leg's contacts (seed §5.2).

    Parameters
    ----------
    leg_length_m : float, default 1500
        Length of the first leg (m).
    return_length_m : float, optional
        Length of the return leg (m); default ``leg_length_m``.
    mode : {"loop", "u-turn"}, default "loop"
        "loop": turn 90° to the side opposite ``turn``, then 270° towards
        ``turn``; with circular arcs of one radius R this ends on the first
        leg's own line, 2R past the turn start, heading back along it (in
        the sampled trajectory within a few centimetres), so the return leg
        runs over the first leg's contacts. "u-turn": a single 180° turn
        towards ``turn``; the return leg is parallel, 2R to that side.
    turn : {"right", "left"}, default "right"
        Side of the main turn.
    turn_rate_rad_s : float, default 2°/s
        Heading rate in the turns (rad/s).
    heading_rad, speed_mps, depth_m, depth_changes, max_vertical_rate_mps, start_east_m, \
start_north_m, start_time_s, sample_interval_s
        As in :func:`constant_turn`; ``speed_mps`` must be positive.
    """
    v = _check_positive("speed_mps", speed_mps)
    leg = _check_positive("leg_length_m", leg_length_m)
    if return_length_m is None:
        back = leg
    else:
        back = _check_nonnegative("return_length_m", return_length_m)
    rate = _check_positive("turn_rate_rad_s", turn_rate_rad_s)
    sign = _turn_sign("turn", turn)
    segments = [(leg / v, 0.0)]
    if mode == "loop":
        segments += [(0.5 * np.pi / rate, -sign * rate), (1.5 * np.pi / rate, sign * rate)]
    elif mode == "u-turn":
        segments += [(np.pi / rate, sign * rate)]
    else:
        raise ValueError(f"mode = {mode!r} must be 'loop' or 'u-turn'")
    segments.append((back / v, 0.0))
    return _from_segments(
        segments,
        heading_rad=heading_rad,
        speed_mps=v,
        depth_m=depth_m,
        depth_changes=depth_changes,
        max_vertical_rate_mps=max_vertical_rate_mps,
        start_east_m=start_east_m,
        start_north_m=start_north_m,
        start_time_s=start_time_s,
        sample_interval_s=sample_interval_s,
    )
