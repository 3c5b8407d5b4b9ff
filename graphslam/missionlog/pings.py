"""The mission log read ping by ping: one record per ping, one rule for what belongs to it.

Every estimator — the factor-graph builder, the ABE EKF, the IMM, FastSLAM —
and the online journal read a log through :func:`ping_stream`, so that a
comparison runs on the same measurements taken by the same rules:

- **INS.** The logged velocity (which still contains the INS bias β) is
  integrated between consecutive ping times by the trapezoid rule, linear
  between samples and constant beyond the table (:class:`VelocityIntegral`);
  the INS samples in (t_{k-1}, t_k] are listed for filters that update on
  each. The white part of the displacement's noise integrates over the INS
  sample interval, or over the longest gap between the samples bracketing
  the interval when that exceeds 2.5 nominal intervals (the velocity is
  interpolated across a gap, so its error no longer averages out:
  docs/faults.md). Heading: the unwrapped INS heading, interpolated.
- **Depth sensor, velocimeter.** Interpolated at the ping time; NaN when the
  log has no such table or the ping lies outside its record by more than
  two sample intervals (:func:`covered`; screening reports such pings).
- **NAV fixes.** Each fix belongs to exactly one ping: the one nearest to it
  in time (the earlier on a tie), and only if within ``fix_window_s``
  (except the earliest fix, which always anchors the first ping). A
  fix taken between pings is carried to its ping through the INS:
  position at the ping = fix + ∫ v dt − β (t_k − t_fix), so a consumer
  applies ``X_k[:2] + β lead_s = fix + ins_offset_m`` with the fix's σ grown
  by the INS displacement noise over ``|lead_s|`` (``sigma_m`` here is that
  total; ``fix_sigma_m`` the fix's own). A ping may carry several fixes;
  each is applied once, by every estimator.
- **FLS.** The ping's detections (rows sorted by ping, as the log stores
  them) as :class:`~graphslam.acoustics.model.FlsArrival` in the level
  frame, bearings from the ping's heading, with the sonar's track id (−1
  without), and the rows of its bottom fan. Format 1.1 (the sonar's own
  frame, received at t + τ): each detection's angles are turned into the
  level frame by the mounting (``/sensors/fls``) and the INS attitude
  interpolated at t + τ (:mod:`graphslam.acoustics.frames`; their σ with
  them), and the arrival carries the sonar's transmit and receive
  positions from the reference point: the lever arm at the attitude of
  each instant, plus, at receive, the logged velocity integrated from t to
  t + τ (unless ``fls.motion_compensated``). Format 1.0: the angles as
  logged, a static sonar at the reference point, as before. The bottom fan
  is turned into the level frame the same way, each return launched back
  from its receive position (:func:`level_fan`, :attr:`PingStream.fan`:
  what the seabed factors and the chart invert).

The sensor figures (noise σ, the sonar's mounting and processing) come
from :class:`SensorFigures`, read once from the log's metadata with one
policy for missing values: required keys (format 1.1) raise, optional ones
take their default and are reported.
Screening (dropping impossible rows) is the backend's business and happens
before a stream is made (:func:`graphslam.backend.screening.screen`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from graphslam.acoustics.frames import SonarMounting, lever_arm_offset, sonar_to_level
from graphslam.acoustics.model import FlsArrival
from graphslam.missionlog.records import MissionLog, version_tuple


@dataclass(frozen=True)
class Figure:
    """One sensor key the estimators read (docs/mission_log.md, Sensors).

    ``required``: "always", or the table whose rows need it ("depth": the
    key is required when ``/depth`` has rows), or "" (optional) — in
    format 1.1 logs; format 1.0 logs take every default. ``kind``:
    "sigma" (finite, >= 0), "signed" (finite) or "flag" (0/1, or
    "true"/"false").
    """

    name: str
    group: str
    key: str
    default: float
    required: str = ""
    kind: str = "sigma"


FIGURES = (
    Figure("sigma_velocity_mps", "ins", "sigma_velocity_mps", 0.01, "always"),
    Figure("bias_random_walk_mps_per_sqrt_s", "ins", "bias_random_walk_mps_per_sqrt_s", 0.01,
           "always"),  # fmt: skip
    Figure("sigma_heading_rad", "ins", "sigma_heading_rad", 0.0),
    Figure("sigma_depth_m", "depth", "sigma_m", 0.1, "depth"),
    Figure("sigma_speed_mps", "velocimeter", "sigma_mps", 0.02, "velocimeter"),
    Figure("sigma_time_s", "fls", "sigma_time_s", 2e-4, "fan"),
    Figure("sigma_elevation_rad", "fls", "sigma_elevation_rad", 0.005, "fan"),
    Figure("sigma_bearing_rad", "fls", "sigma_bearing_rad", 0.005, "fan"),
    Figure("mount_tilt_rad", "fls", "mount_tilt_rad", 0.0, "", "signed"),
    Figure("mount_heading_offset_rad", "fls", "mount_heading_offset_rad", 0.0, "", "signed"),
    Figure("mount_roll_rad", "fls", "mount_roll_rad", 0.0, "", "signed"),
    Figure("lever_arm_forward_m", "fls", "lever_arm_forward_m", 0.0, "", "signed"),
    Figure("lever_arm_starboard_m", "fls", "lever_arm_starboard_m", 0.0, "", "signed"),
    Figure("lever_arm_down_m", "fls", "lever_arm_down_m", 0.0, "", "signed"),
    Figure("motion_compensated", "fls", "motion_compensated", 0.0, "", "flag"),
    Figure("attitude_stabilized", "fls", "attitude_stabilized", 0.0, "", "flag"),
)
# Keys format 1.0 did not have: a 1.0 log means a static, level sonar at the reference point.
_NEW_IN_1_1 = {
    "mount_tilt_rad", "mount_heading_offset_rad", "mount_roll_rad", "lever_arm_forward_m",
    "lever_arm_starboard_m", "lever_arm_down_m", "motion_compensated", "attitude_stabilized",
}  # fmt: skip
_FLAG_TEXT = {"true": 1.0, "false": 0.0}
# An INS gap: the longest interval between samples when it exceeds this many nominal ones.
INS_GAP_FACTOR = 2.5
# A time more than this many sample intervals outside a table is not covered by it.
COVERAGE_TOLERANCE_INTERVALS = 2.0


def covered(time_s, table_time_s, tolerance_intervals: float = COVERAGE_TOLERANCE_INTERVALS):
    """Whether each time lies within a sampled table, give or take a few sample intervals.

    >>> covered([-5.0, 0.0, 9.5, 13.0], [0.0, 1.0, 2.0, 10.0])
    array([False,  True,  True, False])
    """
    t = np.asarray(time_s, dtype=float)
    table = np.asarray(table_time_s, dtype=float)
    if table.size == 0:
        return np.zeros(t.shape, dtype=bool)
    step = float(np.median(np.diff(table))) if table.size > 1 else 0.0
    return (t >= table[0] - tolerance_intervals * step) & (
        t <= table[-1] + tolerance_intervals * step
    )


@dataclass(frozen=True, kw_only=True)
class SensorFigures:
    """The sensor figures every estimator uses, read once from the log's metadata.

    One policy for every key (group and key in :data:`FIGURES`, the table of
    docs/mission_log.md, Sensors). Format 1.1: a required key the log does
    not give is an error naming group and key (``ins`` noise always; the
    depth, velocimeter and bottom-fan σ when that table has rows); an
    optional one takes its default and is named in ``defaults_used`` (the
    estimators report it among their faults). Format 1.0 logs take every
    default (reported the same way), the sonar keys of 1.1 without report:
    a 1.0 log is a static, level sonar at the reference point. A key present
    with a value of the wrong kind (a σ that is not a finite number ≥ 0, a
    mounting that is not finite, a flag not 0/1) is an error naming it.

    Attributes
    ----------
    sigma_velocity_mps : float
        INS velocity white noise per sample (m/s) [ins.sigma_velocity_mps, 0.01].
    bias_random_walk_mps_per_sqrt_s : float
        INS bias random walk (m/s/√s) [ins.bias_random_walk_mps_per_sqrt_s, 0.01].
    sigma_heading_rad : float
        INS heading 1σ (rad) [ins.sigma_heading_rad, 0].
    sigma_depth_m : float
        Depth sensor 1σ (m) [depth.sigma_m, 0.1].
    sigma_speed_mps : float
        Velocimeter 1σ (m/s) [velocimeter.sigma_mps, 0.02].
    sigma_time_s, sigma_elevation_rad, sigma_bearing_rad : float
        FLS 1σ of a bottom-fan return's two-way time (s), elevation and
        bearing (rad) [fls.*, 2e-4, 0.005, 0.005]; detections carry their own.
    mount_tilt_rad, mount_heading_offset_rad, mount_roll_rad : float
        The sonar's mounting (rad) [fls.*, 0]; see :class:`SonarMounting`.
    lever_arm_forward_m, lever_arm_starboard_m, lever_arm_down_m : float
        The sonar from the reference point, body frame (m) [fls.*, 0].
    motion_compensated : bool
        The sonar's processing referred each detection to the transmit
        position (a static sonar) [fls.motion_compensated, 0].
    attitude_stabilized : bool
        The sonar reports angles from the horizontal, bearings from its
        boresight's heading: pitch and roll do not enter
        [fls.attitude_stabilized, 0].
    ins_interval_s : float
        Median INS sample interval (s) [1 without two samples].
    format_version : str
        The log's format version (what its angles and times mean).
    defaults_used : tuple of str
        ``"group.key"`` of every figure the log did not give.
    """

    sigma_velocity_mps: float
    bias_random_walk_mps_per_sqrt_s: float
    sigma_heading_rad: float
    sigma_depth_m: float
    sigma_speed_mps: float
    sigma_time_s: float
    sigma_elevation_rad: float
    sigma_bearing_rad: float
    ins_interval_s: float
    mount_tilt_rad: float = 0.0
    mount_heading_offset_rad: float = 0.0
    mount_roll_rad: float = 0.0
    lever_arm_forward_m: float = 0.0
    lever_arm_starboard_m: float = 0.0
    lever_arm_down_m: float = 0.0
    motion_compensated: bool = False
    attitude_stabilized: bool = False
    format_version: str = "1.0"
    defaults_used: tuple[str, ...] = ()

    @classmethod
    def from_log(cls, log: MissionLog) -> SensorFigures:
        version = getattr(log, "format_version", "1.0")
        current = version_tuple(version) >= (1, 1)
        values, defaulted = {}, []
        for fig in FIGURES:
            settings = log.sensors.get(fig.group, {})
            if fig.key not in settings:
                if not current and fig.name in _NEW_IN_1_1:
                    values[fig.name] = fig.default
                    continue
                needed = fig.required == "always" or (
                    fig.required and len(getattr(log, fig.required))
                )
                if current and needed:
                    why = "" if fig.required == "always" else f" (the log has /{fig.required} rows)"
                    raise ValueError(
                        f"mission log sensors[{fig.group!r}] has no {fig.key!r}: required in "
                        f"format {version}{why}; docs/mission_log.md, Sensors"
                    )
                values[fig.name] = fig.default
                defaulted.append(f"{fig.group}.{fig.key}")
                continue
            values[fig.name] = _figure_value(fig, settings[fig.key])
        for name in ("motion_compensated", "attitude_stabilized"):
            values[name] = bool(values[name])
        dt = np.diff(log.ins.time_s)
        interval = float(np.median(dt)) if dt.size else 1.0
        return cls(
            **values,
            ins_interval_s=interval,
            format_version=version,
            defaults_used=tuple(defaulted),
        )

    @property
    def sonar_frame(self) -> bool:
        """Whether the log's FLS angles are in the sonar's frame at receive (format 1.1)."""
        return version_tuple(self.format_version) >= (1, 1)

    @property
    def mounting(self) -> SonarMounting:
        return SonarMounting(
            tilt_rad=self.mount_tilt_rad,
            heading_offset_rad=self.mount_heading_offset_rad,
            roll_rad=self.mount_roll_rad,
            lever_arm_m=(self.lever_arm_forward_m, self.lever_arm_starboard_m,
                         self.lever_arm_down_m),
        )  # fmt: skip

    def displacement_sigmas(self, dt_s: float, sample_interval_s: float | None = None):
        """1σ of an INS displacement over ``dt_s`` (east, north, depth) (m).

        White velocity noise σ_v on samples every Δt_s integrates to
        σ_v √(Δt_s dt); a bias that random-walks at σ_rw inside the interval
        adds σ_rw √(dt³/3) horizontally (a factor or filter step holds β
        constant over it). ``sample_interval_s`` defaults to the nominal one.
        """
        return displacement_sigmas(
            dt_s,
            sigma_velocity_mps=self.sigma_velocity_mps,
            sample_interval_s=sample_interval_s or self.ins_interval_s,
            sigma_rw=self.bias_random_walk_mps_per_sqrt_s,
        )


def _figure_value(fig: Figure, raw) -> float:
    """A sensor key's value, checked for its kind (error naming group and key)."""
    where = f"mission log sensors[{fig.group!r}][{fig.key!r}] = {raw!r}"
    if fig.kind == "flag":
        value = _FLAG_TEXT.get(raw.strip().lower()) if isinstance(raw, str) else raw
        if isinstance(value, bool) or value not in (0, 1, 0.0, 1.0):
            raise ValueError(f"{where}: must be 0 or 1 (or \"false\"/\"true\")")
        return float(value)
    try:
        value = float(raw)
    except (TypeError, ValueError):
        value = math.nan
    bad = isinstance(raw, bool) or not math.isfinite(value)
    if fig.kind == "sigma" and (bad or value < 0.0):
        raise ValueError(f"{where}: must be a finite number >= 0")
    if bad:
        raise ValueError(f"{where}: must be a finite number")
    return value


def displacement_sigmas(dt_s: float, *, sigma_velocity_mps, sample_interval_s, sigma_rw):
    """1σ of the dead-reckoned displacement over ``dt_s`` (east, north, depth) (m).

    See :meth:`SensorFigures.displacement_sigmas`.
    """
    dt_s = abs(float(dt_s))
    white = np.asarray(sigma_velocity_mps, dtype=float) * np.sqrt(sample_interval_s * dt_s)
    walk = float(sigma_rw) * np.sqrt(dt_s**3 / 3.0)
    out = np.broadcast_to(white, (3,)).astype(float).copy()
    out[:2] = np.hypot(out[:2], walk)
    return np.maximum(out, 1e-6)


@dataclass(frozen=True, eq=False)
class VelocityIntegral:
    """∫ v dt of a sampled velocity: linear between samples, constant outside them.

    Built once from the samples (the trapezoid rule's cumulative sum);
    :meth:`between` is then O(log n) for any interval, the same as the
    trapezoid over the samples inside it with its ends interpolated.

    Examples
    --------
    >>> w = VelocityIntegral.of([0.0, 1.0, 2.0], [0.0, 2.0, 2.0])
    >>> w.between(0.5, 1.5), w.between(-1.0, 0.0), w.between(2.0, 3.0)
    (1.75, 0.0, 2.0)
    """

    time_s: np.ndarray
    velocity: np.ndarray
    cumulative: np.ndarray  # ∫ from time_s[0] to each sample

    @classmethod
    def of(cls, time_s, velocity) -> VelocityIntegral:
        t = np.asarray(time_s, dtype=float)
        v = np.asarray(velocity, dtype=float)
        steps = 0.5 * (v[1:] + v[:-1]) * np.diff(t)
        return cls(time_s=t, velocity=v, cumulative=np.concatenate([[0.0], np.cumsum(steps)]))

    def _from_start(self, x: float) -> float:
        t, v = self.time_s, self.velocity
        if x <= t[0]:
            return (x - t[0]) * v[0]
        if x >= t[-1]:
            return self.cumulative[-1] + (x - t[-1]) * v[-1]
        j = int(np.searchsorted(t, x, side="right")) - 1
        vx = v[j] + (v[j + 1] - v[j]) * (x - t[j]) / (t[j + 1] - t[j])
        return self.cumulative[j] + 0.5 * (v[j] + vx) * (x - t[j])

    def between(self, t0: float, t1: float) -> float:
        """∫ v dt over [t0, t1]."""
        return float(self._from_start(float(t1)) - self._from_start(float(t0)))

    def from_start_many(self, x) -> np.ndarray:
        """∫ v dt from ``time_s[0]`` to each of many times (the rule of :meth:`between`)."""
        t, v = self.time_s, self.velocity
        x = np.asarray(x, dtype=float)
        if t.size < 2:
            return (x - t[0]) * v[0]
        j = np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.size - 2)
        vx = v[j] + (v[j + 1] - v[j]) * (x - t[j]) / (t[j + 1] - t[j])
        inside = self.cumulative[j] + 0.5 * (v[j] + vx) * (x - t[j])
        before = (x - t[0]) * v[0]
        after = self.cumulative[-1] + (x - t[-1]) * v[-1]
        return np.where(x <= t[0], before, np.where(x >= t[-1], after, inside))


@dataclass(frozen=True, kw_only=True, eq=False)
class FixSample:
    """One NAV fix as it applies to its ping (see the module's rule).

    Attributes
    ----------
    row : int
        Its row in the log's NAV fix table.
    time_s, east_m, north_m : float
        As logged.
    fix_sigma_m : float
        The fix's own 1σ per horizontal axis (m).
    lead_s : float
        Ping time minus fix time (s); 0 for a fix taken at the ping.
    ins_offset_m : ndarray, shape (2,)
        Logged-velocity displacement (east, north) from the fix time to the
        ping time (m); it contains β ``lead_s``.
    sigma_m : float
        1σ of ``fix + ins_offset_m`` as a position at the ping: the fix's own
        with the INS displacement noise over ``|lead_s|``.
    """

    row: int
    time_s: float
    east_m: float
    north_m: float
    fix_sigma_m: float
    lead_s: float
    ins_offset_m: np.ndarray
    sigma_m: float

    def reset_sigma_mps(self, figures: SensorFigures, floor_mps: float) -> float:
        """1σ of β at the ping after this fix reset it: the bias random walk since the fix."""
        walk = figures.bias_random_walk_mps_per_sqrt_s * math.sqrt(abs(self.lead_s))
        return float(math.hypot(floor_mps, walk))

    @property
    def position_m(self) -> np.ndarray:
        """The fix carried to the ping time, before the bias correction (east, north)."""
        return np.array([self.east_m, self.north_m]) + self.ins_offset_m


@dataclass(frozen=True, kw_only=True, eq=False)
class PingData:
    """Everything measured for one ping, as plain numbers (the module's rule).

    Attributes
    ----------
    index : int
        Ping index k.
    time_s : float
    previous_time_s : float
        Time of ping k − 1 (NaN at k = 0).
    dt_s : float
        Time since the previous ping (0 at k = 0).
    odometry_m : ndarray, shape (3,)
        The logged velocity integrated from the previous ping (zeros at k = 0).
    ins_sample_interval_s : float
        The interval the displacement's white noise integrates over (s).
    ins_time_s : ndarray, shape (n,)
        INS samples in (t_{k-1}, t_k] (at k = 0 the last one at or before t_0).
    ins_velocity_mps : ndarray, shape (n, 3)
        Their logged velocity (east, north, down), which contains β (m/s).
    depth_m, speed_mps : float
        Depth sensor and velocimeter at the ping (NaN without the table).
    heading_rad : float
        INS heading at the ping (unwrapped interpolation).
    fixes : tuple of FixSample
        The NAV fixes that belong to this ping.
    arrivals : tuple of FlsArrival
        The ping's detections.
    detection_id : ndarray of int, shape (len(arrivals),)
        The sonar's track id of each arrival, −1 without.
    fan_rows : ndarray of int
        Rows of the log's fan table for this ping.
    """

    index: int
    time_s: float
    previous_time_s: float
    dt_s: float
    odometry_m: np.ndarray
    ins_sample_interval_s: float
    ins_time_s: np.ndarray
    ins_velocity_mps: np.ndarray
    depth_m: float
    speed_mps: float
    heading_rad: float
    fixes: tuple[FixSample, ...]
    arrivals: tuple[FlsArrival, ...]
    detection_id: np.ndarray
    fan_rows: np.ndarray

    def to_record(self, log: MissionLog) -> dict:
        """The ping as a plain, JSON-ready record (the online journal's ping record).

        Every number an estimator reads for this ping: the derived values
        above, each fix, each detection, and the ping's bottom-fan returns
        (from ``log``, the log this ping was read from).
        """
        fan = log.fan
        rows = self.fan_rows
        return {
            "kind": "ping",
            "ping": int(self.index),
            "time_s": self.time_s,
            "previous_time_s": _plain_float(self.previous_time_s),
            "odometry_m": self.odometry_m.tolist(),
            "ins_sample_interval_s": self.ins_sample_interval_s,
            "ins_time_s": self.ins_time_s.tolist(),
            "ins_velocity_mps": self.ins_velocity_mps.tolist(),
            "depth_m": _plain_float(self.depth_m),
            "speed_mps": _plain_float(self.speed_mps),
            "heading_rad": self.heading_rad,
            "fixes": [
                {
                    "row": f.row,
                    "time_s": f.time_s,
                    "east_m": f.east_m,
                    "north_m": f.north_m,
                    "fix_sigma_m": f.fix_sigma_m,
                    "lead_s": f.lead_s,
                    "ins_offset_m": f.ins_offset_m.tolist(),
                }
                for f in self.fixes
            ],
            "detections": [
                {
                    "row": a.row,
                    "detection_id": int(i),
                    "two_way_time_s": a.two_way_time_s,
                    "elevation_rad": a.elevation_rad,
                    "bearing_rad": a.bearing_rad,
                    "sigma_time_s": a.sigma_time_s,
                    "sigma_elevation_rad": a.sigma_elevation_rad,
                    "sigma_bearing_rad": a.sigma_bearing_rad,
                    "transmit_offset_m": list(a.transmit_offset_m),
                    "receive_offset_m": list(a.receive_offset_m),
                }
                for a, i in zip(self.arrivals, self.detection_id.tolist(), strict=True)
            ],
            "fan": {
                "row": rows.tolist(),
                "two_way_time_s": fan.two_way_time_s[rows].tolist(),
                "elevation_rad": fan.elevation_rad[rows].tolist(),
                "bearing_rad": fan.bearing_rad[rows].tolist(),
            },
        }


def _plain_float(value: float):
    return None if not math.isfinite(value) else float(value)


def fix_assignment(
    fix_time_s: np.ndarray, ping_time_s: np.ndarray, fix_window_s: float
) -> np.ndarray:
    """The ping each NAV fix belongs to (−1: none within the window).

    The nearest ping in time, the earlier on a tie, if within ``fix_window_s``.
    The earliest fix anchors the track: when it is within no ping's window
    it belongs to the first ping all the same (carried there through the
    INS, its σ grown with the time between them).

    >>> fix_assignment(np.array([0.0, 8.4, 8.25, 30.0]), np.array([0.0, 7.5, 9.0]), 1.0)
    array([ 0,  2,  1, -1])
    >>> fix_assignment(np.array([-5.0, 30.0]), np.array([0.0, 7.5, 9.0]), 1.0)
    array([ 0, -1])
    """
    fix_time_s = np.asarray(fix_time_s, dtype=float)
    ping_time_s = np.asarray(ping_time_s, dtype=float)
    if ping_time_s.size == 0:
        return np.full(fix_time_s.size, -1, dtype=int)
    right = np.clip(np.searchsorted(ping_time_s, fix_time_s, side="left"), 0, ping_time_s.size - 1)
    left = np.clip(right - 1, 0, ping_time_s.size - 1)
    d_left = np.abs(fix_time_s - ping_time_s[left])
    d_right = np.abs(ping_time_s[right] - fix_time_s)
    nearest = np.where(d_left <= d_right, left, right)
    gap = np.abs(ping_time_s[nearest] - fix_time_s)
    owner = np.where(gap <= fix_window_s, nearest, -1).astype(int)
    if owner.size:
        first = int(np.argmin(fix_time_s))
        if owner[first] < 0:
            owner[first] = 0
    return owner


class PingStream:
    """The log's pings as :class:`PingData`, by index or in order (see the module's rule).

    Parameters
    ----------
    log : MissionLog
        A screened log (time-ordered tables).
    fix_window_s : float
        A NAV fix belongs to its nearest ping when within this time (s).
    figures : SensorFigures, optional
        Default: read from ``log``.
    """

    def __init__(
        self, log: MissionLog, *, fix_window_s: float, figures: SensorFigures | None = None
    ) -> None:
        self.log = log
        self.figures = figures or SensorFigures.from_log(log)
        self.fix_window_s = float(fix_window_s)
        ins = log.ins
        self._ins_t = ins.time_s
        self._vel = np.column_stack(
            [ins.velocity_east_mps, ins.velocity_north_mps, ins.velocity_down_mps]
        )
        self._integrals = [VelocityIntegral.of(ins.time_s, self._vel[:, i]) for i in range(3)]
        self._heading = np.unwrap(ins.heading_rad)
        self._pitch, self._roll = ins.pitch_rad, ins.roll_rad
        n_ping = len(log.pings)
        self._det_rows = np.split(
            np.arange(len(log.detections)),
            np.searchsorted(log.detections.ping_index, np.arange(1, n_ping)),
        )
        self._fan_rows = np.split(
            np.arange(len(log.fan)), np.searchsorted(log.fan.ping_index, np.arange(1, n_ping))
        )
        self._level = self._level_detections() if self.figures.sonar_frame else None
        #: The bottom fan in the level frame, bearings from the ping's heading (format
        #: 1.1: converted as the detections are; 1.0: the log's own table).
        self.fan: LevelFan = level_fan(log, self)
        owner = fix_assignment(log.navfix.time_s, log.pings.time_s, self.fix_window_s)
        self._fixes_of: dict[int, list[int]] = {}
        for i, k in enumerate(owner.tolist()):
            if k >= 0:
                self._fixes_of.setdefault(k, []).append(i)

    def __len__(self) -> int:
        return len(self.log.pings)

    def __iter__(self) -> Iterator[PingData]:
        for k in range(len(self)):
            yield self[k]

    def displacement(self, t0: float, t1: float) -> np.ndarray:
        """The logged velocity integrated over [t0, t1] (east, north, down) (m)."""
        return np.array([w.between(t0, t1) for w in self._integrals])

    def sample_interval(self, t0: float, t1: float) -> float:
        """The interval the INS displacement noise over [t0, t1] integrates over (s)."""
        t = self._ins_t
        nominal = self.figures.ins_interval_s
        if t.size < 2:
            return nominal
        i0 = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
        i1 = min(int(np.searchsorted(t, t1, side="left")), t.size - 1)
        longest = float(np.diff(t[i0 : i1 + 1]).max(initial=0.0))
        return longest if longest > INS_GAP_FACTOR * nominal else nominal

    def heading_at(self, t: float) -> float:
        return float(np.interp(t, self._ins_t, self._heading))

    def attitude_at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """INS (heading unwrapped, pitch, roll) interpolated at time(s) ``t`` (rad)."""
        t = np.asarray(t, dtype=float)
        return (
            np.interp(t, self._ins_t, self._heading),
            np.interp(t, self._ins_t, self._pitch),
            np.interp(t, self._ins_t, self._roll),
        )

    def displacement_many(self, t0, t1) -> np.ndarray:
        """:meth:`displacement` over many intervals [t0_i, t1_i], shape (n, 3) (m)."""
        return np.column_stack(
            [w.from_start_many(t1) - w.from_start_many(t0) for w in self._integrals]
        )

    def sonar_geometry(self, ping_time_s, two_way_time_s, elevation_rad, bearing_rad,
                       sigmas=None):  # fmt: skip
        """Sonar-frame returns of format 1.1 as the level-frame model takes them.

        For returns logged at ping times ``ping_time_s`` (n,) with two-way
        times, sonar-frame angles and (optionally) their σ: the level-frame
        elevation, the bearing from the ping's heading, their σ, and the
        sonar's transmit and receive offsets from the reference point (n, 3)
        (see the module's rule). Returns a dict of those arrays.
        """
        fig = self.figures
        mount = fig.mounting
        t = np.asarray(ping_time_s, dtype=float)
        receive = t if fig.motion_compensated else t + np.asarray(two_way_time_s, dtype=float)
        ref_heading = np.interp(t, self._ins_t, self._heading)
        heading, pitch, roll = self.attitude_at(receive)
        if fig.attitude_stabilized:
            # Angles from the horizontal; bearings from the boresight's heading at receive.
            pitch, roll = np.zeros_like(pitch), np.zeros_like(roll)
            mount = SonarMounting(heading_offset_rad=mount.heading_offset_rad,
                                  lever_arm_m=mount.lever_arm_m)  # fmt: skip
        out = sonar_to_level(
            elevation_rad, bearing_rad, mounting=mount, heading_rad=heading, pitch_rad=pitch,
            roll_rad=roll, reference_heading_rad=ref_heading, sigmas=sigmas,
        )  # fmt: skip
        geometry = {"elevation_rad": out[0], "bearing_rad": out[1]}
        if sigmas is not None:
            geometry["sigma_elevation_rad"], geometry["sigma_bearing_rad"] = out[2], out[3]
        arm = fig.mounting  # the lever arm turns with the vehicle, stabilized or not
        n = t.size
        tx = np.zeros((n, 3))
        rx = np.zeros((n, 3))
        if arm.has_lever_arm:
            tx = lever_arm_offset(arm, *self.attitude_at(t))
            rx = lever_arm_offset(arm, *self.attitude_at(receive))
        if not fig.motion_compensated:
            rx = rx + self.displacement_many(t, receive)
        else:
            rx = tx
        geometry["transmit_offset_m"], geometry["receive_offset_m"] = tx, rx
        return geometry

    def _level_detections(self) -> dict:
        """:meth:`sonar_geometry` of every detection row (format 1.1)."""
        det = self.log.detections
        return self.sonar_geometry(
            self.log.pings.time_s[det.ping_index], det.two_way_time_s, det.elevation_rad,
            det.bearing_rad, sigmas=(det.sigma_elevation_rad, det.sigma_bearing_rad),
        )  # fmt: skip

    def arrival(self, row: int, heading_rad: float | None = None) -> FlsArrival:
        """Detection ``row`` as the model takes it (level frame; the sonar's positions).

        ``heading_rad``: the ping's INS heading (default: interpolated here).
        """
        det = self.log.detections
        if heading_rad is None:
            heading_rad = self.heading_at(float(self.log.pings.time_s[det.ping_index[row]]))
        if self._level is None:
            return FlsArrival.from_row(det, int(row), heading_rad)
        g = self._level
        return FlsArrival(
            two_way_time_s=float(det.two_way_time_s[row]),
            elevation_rad=float(g["elevation_rad"][row]),
            bearing_rad=float(g["bearing_rad"][row]),
            sigma_time_s=float(det.sigma_time_s[row]),
            sigma_elevation_rad=float(g["sigma_elevation_rad"][row]),
            sigma_bearing_rad=float(g["sigma_bearing_rad"][row]),
            heading_rad=float(heading_rad),
            row=int(row),
            transmit_offset_m=tuple(g["transmit_offset_m"][row].tolist()),
            receive_offset_m=tuple(g["receive_offset_m"][row].tolist()),
        )

    def __getitem__(self, k: int) -> PingData:
        log = self.log
        k = int(k)
        if not 0 <= k < len(self):
            raise IndexError(f"ping {k} is not in the log (0..{len(self) - 1})")
        t = float(log.pings.time_s[k])
        t_ins = self._ins_t
        if k == 0:
            t_prev, dt = math.nan, 0.0
            odometry = np.zeros(3)
            sel = np.flatnonzero(t_ins <= t)[-1:]
            interval = self.figures.ins_interval_s
        else:
            t_prev = float(log.pings.time_s[k - 1])
            dt = t - t_prev
            odometry = self.displacement(t_prev, t)
            sel = np.arange(
                np.searchsorted(t_ins, t_prev, side="right"), np.searchsorted(t_ins, t, "right")
            )
            interval = self.sample_interval(t_prev, t)
        depth = self._sample(t, log.depth.time_s, log.depth.depth_m)
        speed = self._sample(t, log.velocimeter.time_s, log.velocimeter.speed_mps)
        heading = self.heading_at(t)
        det = log.detections
        rows = self._det_rows[k]
        return PingData(
            index=k,
            time_s=t,
            previous_time_s=t_prev,
            dt_s=dt,
            odometry_m=odometry,
            ins_sample_interval_s=interval,
            ins_time_s=t_ins[sel].copy(),
            ins_velocity_mps=self._vel[sel].copy(),
            depth_m=depth,
            speed_mps=speed,
            heading_rad=heading,
            fixes=tuple(self._fix(i, t) for i in self._fixes_of.get(k, ())),
            arrivals=tuple(self.arrival(int(r), heading) for r in rows),
            detection_id=np.asarray(det.detection_id[rows], dtype=int),
            fan_rows=self._fan_rows[k],
        )

    @staticmethod
    def _sample(t: float, times: np.ndarray, values: np.ndarray) -> float:
        """A sensor interpolated at ``t``; NaN outside its record (:func:`covered`)."""
        if not covered(t, times):
            return math.nan
        return float(np.interp(t, times, values))

    def _fix(self, i: int, t_ping: float) -> FixSample:
        nav = self.log.navfix
        t_fix = float(nav.time_s[i])
        lead = t_ping - t_fix
        own = float(nav.sigma_m[i])
        sigma = own
        offset = np.zeros(2)
        if lead != 0.0:
            offset = self.displacement(t_fix, t_ping)[:2]
            carry = self.figures.displacement_sigmas(
                lead, self.sample_interval(min(t_fix, t_ping), max(t_fix, t_ping))
            )[0]
            sigma = float(math.hypot(own, carry))
        return FixSample(
            row=i,
            time_s=t_fix,
            east_m=float(nav.east_m[i]),
            north_m=float(nav.north_m[i]),
            fix_sigma_m=own,
            lead_s=lead,
            ins_offset_m=offset,
            sigma_m=sigma,
        )


@dataclass(frozen=True, eq=False)
class LevelFan:
    """The bottom fan as the level-frame model inverts it: each return from where its ray starts.

    ``two_way_time_s``, ``elevation_rad`` and ``bearing_rad`` (bearings from
    the ping's heading) are those of a level sonar at ``origin_offset_m``
    (n, 3; east, north, down from the reference point X(k) at the ping
    time): the return's ray is launched from X(k) + ``origin_offset_m`` at
    the elevation and bearing, for half the two-way time. Zero offsets: a
    static sonar at X(k) (format 1.0, or no lever arm and motion
    compensated).
    """

    ping_index: np.ndarray
    two_way_time_s: np.ndarray
    elevation_rad: np.ndarray
    bearing_rad: np.ndarray
    origin_offset_m: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.ping_index).size)


def level_fan(log: MissionLog, stream: PingStream | None = None) -> LevelFan:
    """The log's bottom fan in the level frame, each return from its receive position.

    Format 1.1: each return's sonar-frame angles turned into the level frame
    with the mounting and the INS attitude at its receive time
    (:meth:`PingStream.sonar_geometry`), bearings from the ping's heading.
    The echo is received at the sonar's receive position, o_r from X(k) at
    the ping time, along the measured direction û; the outbound leg left
    from the transmit position o_t. The return is the ray launched back from
    o_r along û for its one-way time

        t_back = (τ − û·(o_r − o_t) / c) / 2,

    with c the sound speed at the sonar (the velocimeter at the ping,
    1500 m/s without one): the outbound leg from o_t takes t_back +
    û·(o_r − o_t) / c to first order in o_r − o_t (the displacement over the
    travel time, metres against a range of hundreds). So the fan is
    ``two_way_time_s`` = 2 t_back, the measured angles, and
    ``origin_offset_m`` = o_r, which the seabed factors and the chart invert
    through the profile from X(k) + o_r; what is left is second order,
    |o_r − o_t|² / range. Format 1.0: the fan as logged, zero offsets.
    ``stream``: a stream of ``log`` to use (default: one made here).
    """
    fan = log.fan
    zeros = np.zeros((len(fan), 3))
    if stream is None:
        stream = PingStream(log, fix_window_s=0.0)
    if not stream.figures.sonar_frame or len(fan) == 0:
        return LevelFan(fan.ping_index, fan.two_way_time_s, fan.elevation_rad, fan.bearing_rad,
                        zeros)  # fmt: skip
    t = log.pings.time_s[fan.ping_index]
    g = stream.sonar_geometry(t, fan.two_way_time_s, fan.elevation_rad, fan.bearing_rad)
    theta, bearing, tau = g["elevation_rad"], g["bearing_rad"], fan.two_way_time_s
    o_t, o_r = g["transmit_offset_m"], g["receive_offset_m"]
    if np.any(o_r - o_t):
        vel = log.velocimeter
        c = np.full(t.size, 1500.0)
        if len(vel):
            c = np.where(covered(t, vel.time_s), np.interp(t, vel.time_s, vel.speed_mps), c)
        heading = np.interp(t, stream._ins_t, stream._heading)
        az = heading + bearing
        u = np.column_stack([np.cos(theta) * np.sin(az), np.cos(theta) * np.cos(az),
                             -np.sin(theta)])  # fmt: skip
        tau = tau - np.einsum("ni,ni->n", u, o_r - o_t) / c
    return LevelFan(fan.ping_index, tau, theta, bearing, np.array(o_r, dtype=float))


def ping_stream(
    log: MissionLog, *, fix_window_s: float, figures: SensorFigures | None = None
) -> PingStream:
    """The log as one :class:`PingData` per ping (:class:`PingStream`; the module's rule)."""
    return PingStream(log, fix_window_s=fix_window_s, figures=figures)
