"""Sensor models that turn the true motion and world into mission-log tables.

Each model is a frozen, keyword-only dataclass whose defaults are the
figures of DESIGN.md's Sensors table (every parameter can be changed) and
whose ``simulate`` method takes the truth and a ``numpy.random.Generator``
and returns log tables: the INS (velocity with a random-walk drift β that a
NAV fix resets), the pressure depth sensor, the sound velocimeter, NAV
fixes, and the forward-looking sonar, whose contact returns and bottom fan
are ray traced with :func:`graphslam.acoustics.eigenrays_many` through the
TRUE local profile at each ping, one detection row per resolved eigenray
(multipath). ``metadata()`` lists every parameter for the log's
``sensors`` part. Assembling a whole mission, splitting the random streams
between sensors and the truth part of the log are left to
:mod:`graphslam.scenarios.simulate`; the motion itself to :mod:`graphslam.scenarios.trajectory`.

The sonar moves during each echo's two-way travel (format 1.1): it
transmits at the ping time from the reference point plus its lever arm,
and receives at t + τ on the true trajectory, τ solved self-consistently
(outbound eigenray + return eigenray to the receive position, two fixed-point
steps: the change per step shrinks by v/c ≈ 2e-3); the angles are those of
the return ray at the receiver, in the sonar's frame at the true attitude
then (pitch the flight-path angle, roll that of a coordinated turn,
atan(v ψ̇ / g)). ``FlsModel.motion_compensated`` and
``attitude_stabilized`` turn either off (the sonar of format 1.0: static at
the transmit position, angles in the level frame).

Approximations, deliberate: the return leg is not checked against the
seabed (the outbound leg is, and the two are metres apart); a moving
sonar's return leg is traced from one source depth per ping and carried to
each receive depth by its depth derivative (receive depths differ by
centimetres within a ping; the error is below 1e-6 s); only same-branch
pairs of legs are echoes (an outbound ray on one branch returning on
another is not simulated); the medium is stratified over a ping's footprint with the
profile of the vehicle's position (DESIGN.md, Acoustics), continued at
constant speed where the seabed ahead is deeper than that profile; rays
may not pass below the seabed, checked at points every 50 m or less along
their horizontal path (so hills shadow what lies behind them); no
reflections, no amplitudes (merging of unresolved multipath keeps the first
arrival), no vertical field-of-view limit.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from graphslam.acoustics import SoundSpeedProfile, eigenrays_many, trace_to_range
from graphslam.acoustics.frames import SonarMounting, level_to_sonar, lever_arm_offset
from graphslam.missionlog.records import (
    AssociationTruth,
    DepthTable,
    DetectionTable,
    FanTable,
    InsTable,
    NavFixTable,
    PingTable,
    VelocimeterTable,
)
from graphslam.scenarios.trajectory import Trajectory
from graphslam.scenarios.world import World
from graphslam.units import wrap_heading, wrap_pi

logger = logging.getLogger(__name__)

FALSE_ALARM_BRANCH = "false-alarm"  # AssociationTruth.branch of a false alarm
_DEPTH_TOL_M = 1e-3  # slack on "the ray stays above the seabed" (m)
GRAVITY_MPS2 = 9.80665
# Fixed-point steps of the receive time: each shrinks the change by v/c, 4 ms -> 7 us -> 1e-8 s.
_RECEIVE_ITERATIONS = 2


def roll_rad(trajectory: Trajectory, time_s=None) -> np.ndarray:
    """True roll (rad, starboard down positive): a coordinated turn, atan(v ψ̇ / g).

    ψ̇ from the sampled heading (central differences); at the trajectory's
    samples, or interpolated at ``time_s``. Zero on straight legs.
    """
    t = np.asarray(trajectory.time_s, dtype=float)
    if t.size < 2:
        rate = np.zeros(t.size)
    else:
        rate = np.gradient(np.unwrap(trajectory.heading_rad), t)
    roll = np.arctan(np.asarray(trajectory.speed_mps) * rate / GRAVITY_MPS2)
    return roll if time_s is None else np.interp(time_s, t, roll)


def vehicle_at(trajectory: Trajectory, time_s) -> dict[str, np.ndarray]:
    """Position, heading, pitch and roll at any times (unsorted, repeated, or after the end).

    :meth:`Trajectory.at` at the distinct times; a time after the record's
    end (an echo received after the last sample) continues from the end at
    its last velocity and attitude.
    """
    t = np.asarray(time_s, dtype=float).reshape(-1)
    inside = np.minimum(t, trajectory.end_time_s)
    unique, where = np.unique(inside, return_inverse=True)
    st = trajectory.at(unique)
    late = t - inside
    return {
        "east_m": st.east_m[where] + st.velocity_east_mps[where] * late,
        "north_m": st.north_m[where] + st.velocity_north_mps[where] * late,
        "depth_m": st.depth_m[where] + st.velocity_down_mps[where] * late,
        "heading_rad": st.heading_rad[where],
        "pitch_rad": st.pitch_rad[where],
        "roll_rad": roll_rad(trajectory, inside),
    }


# ---------------------------------------------------------------------------
# validation and metadata helpers
# ---------------------------------------------------------------------------


def _nonnegative(model: str, name: str, value) -> None:
    v = float(value)
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"{model}: {name} = {value} must be finite and non-negative")


def _positive(model: str, name: str, value) -> None:
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{model}: {name} = {value} must be finite and positive")


def _metadata(model) -> dict[str, float | int | str]:
    """Every parameter as log metadata (bools "true"/"false", None "none", sequences as text)."""
    out: dict[str, float | int | str] = {"model": type(model).__name__}
    for f in fields(model):
        value = getattr(model, f.name)
        if value is None:
            out[f.name] = "none"
        elif isinstance(value, bool):
            out[f.name] = "true" if value else "false"
        elif isinstance(value, int | float | np.integer | np.floating):
            out[f.name] = value.item() if isinstance(value, np.generic) else value
        elif isinstance(value, str):
            out[f.name] = value
        else:
            out[f.name] = ", ".join(repr(float(v)) for v in np.ravel(value))
    return out


def sample_times(trajectory: Trajectory, interval_s: float | None) -> np.ndarray:
    """Regular sample times (s) over a trajectory; ``None`` means its own samples."""
    if interval_s is None:
        return np.asarray(trajectory.time_s)
    n = int(np.floor(trajectory.duration_s / interval_s * (1.0 + 1e-12))) + 1
    return trajectory.start_time_s + np.arange(n) * interval_s


# ---------------------------------------------------------------------------
# INS
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class InsOutput:
    """What :meth:`InsModel.simulate` returns: the log table and the true drift β(t)."""

    table: InsTable
    bias_east_mps: np.ndarray
    bias_north_mps: np.ndarray


@dataclass(frozen=True, kw_only=True)
class InsModel:
    """Unaided inertial navigation: level-frame velocity with a drifting bias, and attitude.

    Measured velocity = true velocity + β(t) + white noise, with β a 2-D
    (east, north) random walk, β(t_k) = β(t_k-1) + σ_rw √Δt w_k, reset to 0
    at each NAV fix time (the seed, §4.1: "a NAV fix has just set β = 0")
    and continued from there. The vertical velocity has white noise only
    (the depth sensor aids it). Samples are at the trajectory's own times.

    Parameters
    ----------
    sigma_velocity_mps : float, default 0.01
        White noise on each velocity component (m/s, 1σ per sample).
    bias_random_walk_mps_per_sqrt_s : float, default 0.01
        σ_rw of β (m/s/√s). Chosen for ≈ 1 nmi/h, the figure of an unaided
        nav-grade INS: integrated, the random walk gives a position error of
        σ_rw √(t³/3) per axis, so a 2-D RMS of √(2/3) σ_rw t^1.5; 0.01
        gives 1764 m ≈ 0.95 nmi after one hour (:meth:`drift_rms_m`).
    initial_bias_east_mps, initial_bias_north_mps : float, default 0
        β at the first sample (m/s), unless a reset falls on it.
    sigma_heading_rad : float, default 0.05°
        White noise on heading (rad), nav-grade gyrocompassing.
    sigma_pitch_rad, sigma_roll_rad : float, default 0.01°
        White noise on pitch and roll (rad). True pitch is the flight-path
        angle, true roll that of a coordinated turn (:func:`roll_rad`; 0 on
        straight legs).
    """

    sigma_velocity_mps: float = 0.01
    bias_random_walk_mps_per_sqrt_s: float = 0.01
    initial_bias_east_mps: float = 0.0
    initial_bias_north_mps: float = 0.0
    sigma_heading_rad: float = float(np.radians(0.05))
    sigma_pitch_rad: float = float(np.radians(0.01))
    sigma_roll_rad: float = float(np.radians(0.01))

    def __post_init__(self) -> None:
        for name in (
            "sigma_velocity_mps",
            "bias_random_walk_mps_per_sqrt_s",
            "sigma_heading_rad",
            "sigma_pitch_rad",
            "sigma_roll_rad",
        ):
            _nonnegative("InsModel", name, getattr(self, name))
        for name in ("initial_bias_east_mps", "initial_bias_north_mps"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"InsModel: {name} = {getattr(self, name)} must be finite")

    def drift_rms_m(self, duration_s) -> np.ndarray:
        """Expected 2-D RMS dead-reckoning error (m) after ``duration_s`` without a fix.

        √(2/3) σ_rw t^1.5 from the bias random walk plus √2 σ_v √(t Δt) from
        the white noise at 1 Hz (negligible), initial bias ignored.

        >>> round(float(InsModel().drift_rms_m(3600.0)))
        1764
        """
        t = np.asarray(duration_s, dtype=float)
        rw = np.sqrt(2.0 / 3.0) * self.bias_random_walk_mps_per_sqrt_s * t**1.5
        white = np.sqrt(2.0 * t) * self.sigma_velocity_mps
        return np.sqrt(rw**2 + white**2)

    def _bias(self, t: np.ndarray, steps: np.ndarray, reset_times_s) -> np.ndarray:
        """β at times t (n, 2) from standard normal steps (n, 2; row 0 unused)."""
        resets = np.sort(np.asarray(reset_times_s, dtype=float).reshape(-1))
        sigma_rw = self.bias_random_walk_mps_per_sqrt_s
        start = np.array([self.initial_bias_east_mps, self.initial_bias_north_mps])
        if np.any(resets == t[0]):
            start = np.zeros(2)
        resets = resets[(resets > t[0]) & (resets <= t[-1])]
        dt = np.diff(t, prepend=t[0])
        # A reset in (t[k-1], t[k]] restarts the walk there: β[k] ~ σ √(t[k] - reset).
        first = np.unique(np.searchsorted(t, resets, side="left"))
        dt[first] = t[first] - resets[np.searchsorted(resets, t[first], side="right") - 1]
        inc = sigma_rw * np.sqrt(dt)[:, None] * steps
        inc[0] = start
        beta = np.empty_like(inc)
        bounds = [0, *first.tolist(), t.size]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            beta[a:b] = np.cumsum(inc[a:b], axis=0)
        return beta

    def simulate(
        self,
        trajectory: Trajectory,
        rng: np.random.Generator,
        *,
        reset_times_s: Sequence[float] = (),
    ) -> InsOutput:
        """The INS table at the trajectory's samples and the true β there.

        Parameters
        ----------
        trajectory : Trajectory
            The true motion.
        rng : numpy.random.Generator
            Source of the drift and the noise (split into independent
            streams for β, velocity noise and attitude noise).
        reset_times_s : sequence of float, default ()
            Times (s) at which β is set to 0 (the NAV fixes); times outside
            the trajectory are ignored.

        Returns
        -------
        InsOutput
        """
        t = np.asarray(trajectory.time_s)
        n = t.size
        rw_rng, vel_rng, att_rng = rng.spawn(3)
        beta = self._bias(t, rw_rng.standard_normal((n, 2)), reset_times_s)
        v_noise = self.sigma_velocity_mps * vel_rng.standard_normal((n, 3))
        a_noise = att_rng.standard_normal((n, 3))
        table = InsTable(
            time_s=t,
            velocity_east_mps=trajectory.velocity_east_mps + beta[:, 0] + v_noise[:, 0],
            velocity_north_mps=trajectory.velocity_north_mps + beta[:, 1] + v_noise[:, 1],
            velocity_down_mps=trajectory.velocity_down_mps + v_noise[:, 2],
            heading_rad=wrap_heading(
                trajectory.heading_rad + self.sigma_heading_rad * a_noise[:, 0]
            ),
            pitch_rad=trajectory.pitch_rad + self.sigma_pitch_rad * a_noise[:, 1],
            roll_rad=roll_rad(trajectory) + self.sigma_roll_rad * a_noise[:, 2],
        )
        return InsOutput(table=table, bias_east_mps=beta[:, 0], bias_north_mps=beta[:, 1])

    def metadata(self) -> dict[str, float | int | str]:
        """Every parameter, SI units in the keys."""
        return _metadata(self)


# ---------------------------------------------------------------------------
# depth sensor, velocimeter, NAV fixes
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class DepthSensorModel:
    """Pressure depth of the array: true depth + white noise of σ = fraction × full scale.

    Parameters
    ----------
    full_scale_m : float, default 1000
        Full scale of the transducer (m of sea water); PUMA-class platforms
        need several hundred metres.
    sigma_fraction_of_full_scale : float, default 1e-4
        1σ as a fraction of full scale (the Sensors table gives 0.01–0.1 %;
        0.01 % is a quartz-crystal navigation sensor): σ = 0.1 m by default.
    interval_s : float or None, default None
        Sampling interval (s); None samples at the trajectory's own times.
    """

    full_scale_m: float = 1000.0
    sigma_fraction_of_full_scale: float = 1e-4
    interval_s: float | None = None

    def __post_init__(self) -> None:
        _positive("DepthSensorModel", "full_scale_m", self.full_scale_m)
        _nonnegative(
            "DepthSensorModel", "sigma_fraction_of_full_scale", self.sigma_fraction_of_full_scale
        )
        if self.sigma_fraction_of_full_scale > 0.1:
            raise ValueError(
                f"DepthSensorModel: sigma_fraction_of_full_scale = "
                f"{self.sigma_fraction_of_full_scale} is a fraction (1e-4 is 0.01 %), not a percent"
            )
        if self.interval_s is not None:
            _positive("DepthSensorModel", "interval_s", self.interval_s)

    @property
    def sigma_m(self) -> float:
        """1σ of a depth reading (m)."""
        return self.full_scale_m * self.sigma_fraction_of_full_scale

    def simulate(self, trajectory: Trajectory, rng: np.random.Generator) -> DepthTable:
        """Depth readings at the sampling times."""
        t = sample_times(trajectory, self.interval_s)
        depth = trajectory.at(t).depth_m
        return DepthTable(time_s=t, depth_m=depth + self.sigma_m * rng.standard_normal(t.size))

    def metadata(self) -> dict[str, float | int | str]:
        out = _metadata(self)
        out["sigma_m"] = self.sigma_m
        return out


@dataclass(frozen=True, kw_only=True)
class VelocimeterModel:
    """Sound speed at the array: the world's true local c at the sonar depth + white noise.

    Parameters
    ----------
    sigma_mps : float, default 0.02
        1σ (m/s); the Sensors table's ±0.02 m/s.
    interval_s : float or None, default None
        Sampling interval (s); None samples at the trajectory's own times.
    """

    sigma_mps: float = 0.02
    interval_s: float | None = None

    def __post_init__(self) -> None:
        _nonnegative("VelocimeterModel", "sigma_mps", self.sigma_mps)
        if self.interval_s is not None:
            _positive("VelocimeterModel", "interval_s", self.interval_s)

    def true_speed_mps(self, world: World, states: Trajectory) -> np.ndarray:
        """The true sound speed (m/s) at each state's position, depth and time."""
        return np.array(
            [
                float(world.sound_speed_profile(e, n, t).speed(z))
                for e, n, z, t in zip(
                    states.east_m, states.north_m, states.depth_m, states.time_s, strict=True
                )
            ]
        )

    def simulate(
        self, world: World, trajectory: Trajectory, rng: np.random.Generator
    ) -> VelocimeterTable:
        """Sound speed readings at the sampling times."""
        t = sample_times(trajectory, self.interval_s)
        c = self.true_speed_mps(world, trajectory.at(t))
        return VelocimeterTable(
            time_s=t, speed_mps=c + self.sigma_mps * rng.standard_normal(t.size)
        )

    def metadata(self) -> dict[str, float | int | str]:
        return _metadata(self)


@dataclass(frozen=True, kw_only=True)
class NavFixModel:
    """Absolute position fixes (GPS at the surface) at given times, with white noise.

    Parameters
    ----------
    fix_times_s : sequence of float, default (0.0,)
        Fix times (s since mission start); the default start fix anchors
        the gauge shared by track and contacts. Times outside the
        trajectory are dropped (logged). Surfacing is not checked.
    sigma_m : float, default 4.0
        1σ per horizontal axis (m); GPS is 3–5 m.
    """

    fix_times_s: tuple[float, ...] = (0.0,)
    sigma_m: float = 4.0

    def __post_init__(self) -> None:
        times = tuple(float(t) for t in np.ravel(self.fix_times_s))
        for i, t in enumerate(times):
            if not np.isfinite(t):
                raise ValueError(f"NavFixModel: fix_times_s[{i}] = {t} must be finite")
        object.__setattr__(self, "fix_times_s", tuple(sorted(times)))
        _nonnegative("NavFixModel", "sigma_m", self.sigma_m)

    def times_within(self, trajectory: Trajectory) -> np.ndarray:
        """The fix times that lie within the trajectory (s)."""
        t = np.asarray(self.fix_times_s, dtype=float)
        inside = (t >= trajectory.start_time_s) & (t <= trajectory.end_time_s)
        if not inside.all():
            logger.warning(
                "NavFixModel: %d fix time(s) outside the trajectory [%g, %g] s dropped",
                int((~inside).sum()),
                trajectory.start_time_s,
                trajectory.end_time_s,
            )
        return t[inside]

    def simulate(self, trajectory: Trajectory, rng: np.random.Generator) -> NavFixTable:
        """The fixes: true horizontal position + noise, with their σ."""
        t = self.times_within(trajectory)
        noise = self.sigma_m * rng.standard_normal((t.size, 2))
        if t.size == 0:
            return NavFixTable.empty()
        states = trajectory.at(t)
        return NavFixTable(
            time_s=t,
            east_m=states.east_m + noise[:, 0],
            north_m=states.north_m + noise[:, 1],
            sigma_m=np.full(t.size, float(self.sigma_m)),
        )

    def metadata(self) -> dict[str, float | int | str]:
        return _metadata(self)


# ---------------------------------------------------------------------------
# forward-looking sonar
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class FlsOutput:
    """What :meth:`FlsModel.simulate` returns: the log tables and their truth.

    Attributes
    ----------
    pings, detections, fan : PingTable, DetectionTable, FanTable
        The measurement tables.
    association : AssociationTruth
        One row per detection: contact id (-1 for a false alarm) and the
        eigenray branch label (``"false-alarm"`` for a false alarm).
    fan_east_m, fan_north_m, fan_depth_m : ndarray, shape (len(fan),)
        True seabed point of each fan row (m).
    profiles : tuple of SoundSpeedProfile
        The true local profile used at each ping (as the world gave it).
    """

    pings: PingTable
    detections: DetectionTable
    fan: FanTable
    association: AssociationTruth
    fan_east_m: np.ndarray
    fan_north_m: np.ndarray
    fan_depth_m: np.ndarray
    profiles: tuple[SoundSpeedProfile, ...] = field(repr=False)


_MERGE_RULES = ("time_and_elevation", "time_or_elevation")


@dataclass(frozen=True, kw_only=True)
class FlsModel:
    """Forward-looking sonar: contact returns (one row per resolved eigenray) and a bottom fan.

    For each ping, contacts within the sector (bearing relative to the
    heading, positive to starboard, |bearing| <= sector/2) and within
    [min_range_m, max_range_m] of horizontal range, and the seabed point of
    every fan cell, get their eigenrays through the true local profile at
    the vehicle's position and time, from the sonar depth to the target
    depth, rays not allowed below the seabed anywhere along their path
    (``seabed_check_step_m``). A contact in a shadow zone (no eigenray)
    gives nothing. Each resolved eigenray is a separate detection: two-way
    time τ = 2 × one-way time, elevation θ = launch elevation, bearing φ =
    geometric bearing relative to the heading, each with Gaussian noise of
    the given σ (recorded in the row). Rows of a ping are ordered by contact
    id, then arrival time, false alarms last. A fan cell reports its
    first-arriving eigenray; cells without one, or without water (seabed
    depth <= 0 or unknown), are dropped; fan rows carry the same σ as
    detections.

    Multipath resolution: the arrivals of one contact, taken in order of
    arrival, are kept unless unresolved from an arrival already kept, which
    then absorbs them (the first arrival stands for the merged echo; no
    amplitudes are modelled). With ``merge_rule="time_and_elevation"``
    (default) two arrivals are unresolved when they are closer than the
    pulse length in two-way time AND closer than the elevation beamwidth:
    a sonar that beamforms in elevation separates echoes that overlap in
    time but come from different beams, and echoes in one beam that are a
    pulse length apart. ``"time_or_elevation"`` merges arrivals closer in
    either (a sonar with poor elevation or time resolution). Set
    ``pulse_length_s = 0`` to keep every eigenray.

    Detection: each resolved arrival is detected independently with
    ``detection_probability``. False alarms: a Poisson number per ping,
    bearings uniform in the sector, horizontal range uniform in
    [min_range_m, max_range_m], elevation uniform in
    ``false_alarm_elevation_rad``, τ = 2 r / (c_sonar cos θ) (a straight
    path at the sound speed of the array); their ``detection_id`` is -1.

    Parameters
    ----------
    sector_rad : float, default 90°
        Horizontal sector width (rad), centred on the heading, at most 2π.
    max_range_m : float, default 1000
        Maximum horizontal range (m); FarSounder-class 200–1000 m, 2–3 km
        for PUMA-class long-range modes.
    min_range_m : float, default 10
        Blanking: nothing closer in horizontal range is reported (m).
    ping_interval_s : float, default 1.5
        Time between pings (s); the Sensors table's 1–2 s.
    first_ping_s : float, default 0
        Time of the first ping after the trajectory start (s).
    sigma_time_s : float, default 0.2 ms
        1σ of the two-way travel time (s); 0.1–0.5 ms.
    sigma_elevation_rad, sigma_bearing_rad : float, default 0.3°
        1σ of the arrival angles (rad); beamwidth/10 to /3, 0.1–0.5°.
    detection_probability : float, default 0.9
        Probability that a resolved arrival is reported.
    false_alarm_rate_per_ping : float, default 0.5
        Poisson mean of false alarms per ping.
    false_alarm_elevation_rad : (float, float), default (-30°, 0°)
        Elevation interval of false alarms (rad): the seed's fan span.
    pulse_length_s : float, default 1 ms
        Two-way time resolution (s); 1 ms is 0.75 m of range.
    elevation_beamwidth_rad : float, default 2°
        Elevation resolution (rad); consistent with σ_θ = 0.3° as about
        beamwidth/7.
    merge_rule : {"time_and_elevation", "time_or_elevation"}
        How unresolved multipath is decided (see above).
    reports_track_ids : bool, default True
        Whether ``detection_id`` is the contact id (the sonar tracks
        objects) or -1 for every row.
    fan_n_bearings, fan_n_ranges : int, default 9 and 16
        Fan grid: cell centres evenly across the sector and across
        [min_range_m, max_range_m]; 0 disables the fan.
    max_turns : int, default 4
        Largest number of ray turning points searched.
    seabed_check_step_m : float, default 50
        Largest horizontal spacing (m) of the points along each eigenray at
        which it is checked against the world's seabed; a ray below the
        seabed at any of them is blocked (terrain shadowing). 0 disables
        the check, leaving only the scalar bottom limit of the ray solver.
    motion_compensated : bool, default False
        False: the sonar moves during the two-way travel (the module's
        rule). True: every return as if the sonar stood still at its
        transmit position (what format 1.0 assumed; a sonar whose
        processing compensates its motion).
    attitude_stabilized : bool, default False
        False: angles in the sonar's own frame at the true attitude. True:
        elevations from the horizontal and bearings from the boresight's
        heading (a stabilized sonar, or format 1.0's level one).
    mount_tilt_rad, mount_heading_offset_rad, mount_roll_rad : float, default 0
        The sonar's mounting (rad): :class:`~graphslam.acoustics.frames.SonarMounting`.
        The sector and the fan are centred on the boresight's heading.
    lever_arm_forward_m, lever_arm_starboard_m, lever_arm_down_m : float, default 0
        The sonar from the vehicle reference point, body frame (m).
    """

    sector_rad: float = float(np.radians(90.0))
    max_range_m: float = 1000.0
    min_range_m: float = 10.0
    ping_interval_s: float = 1.5
    first_ping_s: float = 0.0
    sigma_time_s: float = 2e-4
    sigma_elevation_rad: float = float(np.radians(0.3))
    sigma_bearing_rad: float = float(np.radians(0.3))
    detection_probability: float = 0.9
    false_alarm_rate_per_ping: float = 0.5
    false_alarm_elevation_rad: tuple[float, float] = (float(np.radians(-30.0)), 0.0)
    pulse_length_s: float = 1e-3
    elevation_beamwidth_rad: float = float(np.radians(2.0))
    merge_rule: str = "time_and_elevation"
    reports_track_ids: bool = True
    fan_n_bearings: int = 9
    fan_n_ranges: int = 16
    max_turns: int = 4
    seabed_check_step_m: float = 50.0
    motion_compensated: bool = False
    attitude_stabilized: bool = False
    mount_tilt_rad: float = 0.0
    mount_heading_offset_rad: float = 0.0
    mount_roll_rad: float = 0.0
    lever_arm_forward_m: float = 0.0
    lever_arm_starboard_m: float = 0.0
    lever_arm_down_m: float = 0.0

    def __post_init__(self) -> None:
        m = "FlsModel"
        for name in ("motion_compensated", "attitude_stabilized"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{m}: {name} = {getattr(self, name)!r} must be true or false")
        _positive(m, "sector_rad", self.sector_rad)
        if self.sector_rad > 2.0 * np.pi * (1.0 + 1e-12):
            raise ValueError(
                f"{m}: sector_rad = {self.sector_rad} rad "
                f"({np.degrees(self.sector_rad):.1f}°) exceeds 360°"
            )
        _positive(m, "max_range_m", self.max_range_m)
        _nonnegative(m, "min_range_m", self.min_range_m)
        if self.min_range_m >= self.max_range_m:
            raise ValueError(
                f"{m}: min_range_m = {self.min_range_m} m must be less than "
                f"max_range_m = {self.max_range_m} m"
            )
        _positive(m, "ping_interval_s", self.ping_interval_s)
        _nonnegative(m, "first_ping_s", self.first_ping_s)
        for name in (
            "sigma_time_s",
            "sigma_elevation_rad",
            "sigma_bearing_rad",
            "false_alarm_rate_per_ping",
            "pulse_length_s",
            "elevation_beamwidth_rad",
            "seabed_check_step_m",
        ):
            _nonnegative(m, name, getattr(self, name))
        p = float(self.detection_probability)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{m}: detection_probability = {p} must lie in [0, 1]")
        lo, hi = (float(x) for x in self.false_alarm_elevation_rad)
        if not (-0.5 * np.pi <= lo <= hi <= 0.5 * np.pi):
            raise ValueError(
                f"{m}: false_alarm_elevation_rad = ({lo}, {hi}) must be an interval "
                "within [-π/2, π/2] rad"
            )
        object.__setattr__(self, "false_alarm_elevation_rad", (lo, hi))
        if self.merge_rule not in _MERGE_RULES:
            raise ValueError(f"{m}: merge_rule = {self.merge_rule!r} must be one of {_MERGE_RULES}")
        for name in ("fan_n_bearings", "fan_n_ranges", "max_turns"):
            value = getattr(self, name)
            if int(value) != value or value < 0:
                raise ValueError(f"{m}: {name} = {value} must be a non-negative integer")
        self.mounting  # noqa: B018 -- checks the mounting's numbers

    @property
    def mounting(self) -> SonarMounting:
        """The sonar's mounting on the vehicle."""
        return SonarMounting(
            tilt_rad=self.mount_tilt_rad,
            heading_offset_rad=self.mount_heading_offset_rad,
            roll_rad=self.mount_roll_rad,
            lever_arm_m=(self.lever_arm_forward_m, self.lever_arm_starboard_m,
                         self.lever_arm_down_m),
        )  # fmt: skip

    # -- geometry ------------------------------------------------------------

    def ping_times(self, trajectory: Trajectory) -> np.ndarray:
        """Ping transmit times (s) within the trajectory."""
        span = trajectory.duration_s - self.first_ping_s
        if span < 0.0:
            return np.zeros(0)
        n = int(np.floor(span / self.ping_interval_s * (1.0 + 1e-12))) + 1
        return trajectory.start_time_s + self.first_ping_s + np.arange(n) * self.ping_interval_s

    def fan_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Relative bearing (rad) and horizontal range (m) of every fan cell centre.

        Bearings vary slowest: cell i is bearing i // fan_n_ranges, range
        i % fan_n_ranges.
        """
        nb, nr = int(self.fan_n_bearings), int(self.fan_n_ranges)
        bearing = self.sector_rad * ((np.arange(nb) + 0.5) / max(nb, 1) - 0.5)
        width = self.max_range_m - self.min_range_m
        rng_m = self.min_range_m + width * (np.arange(nr) + 0.5) / max(nr, 1)
        b, r = np.meshgrid(bearing, rng_m, indexing="ij")
        return b.ravel(), r.ravel()

    def in_view(self, relative_bearing_rad, range_m) -> np.ndarray:
        """Whether targets at these relative bearings (rad) and horizontal ranges (m) are seen."""
        b = np.abs(wrap_pi(relative_bearing_rad))
        r = np.asarray(range_m, dtype=float)
        inside = b <= 0.5 * self.sector_rad + 1e-12
        return inside & (r >= self.min_range_m) & (r <= self.max_range_m) & (r > 0.0)

    def _resolved(self, time_s: np.ndarray, elevation_rad: np.ndarray) -> np.ndarray:
        """Mask of the arrivals of ONE contact that the sonar resolves (input sorted by time)."""
        keep = np.zeros(time_s.size, dtype=bool)
        for i in range(time_s.size):
            kept = np.flatnonzero(keep)
            close_t = np.abs(time_s[kept] - time_s[i]) < self.pulse_length_s
            close_e = np.abs(elevation_rad[kept] - elevation_rad[i]) < self.elevation_beamwidth_rad
            if self.merge_rule == "time_and_elevation":
                merged = np.any(close_t & close_e)
            else:
                merged = np.any(close_t | close_e)
            keep[i] = not merged
        return keep

    # -- simulation ----------------------------------------------------------

    def simulate(self, world: World, trajectory: Trajectory, rng: np.random.Generator) -> FlsOutput:
        """Pings, detections and fan over the whole trajectory, with their truth.

        Parameters
        ----------
        world : World
            Truth: local profiles, seabed, contacts.
        trajectory : Trajectory
            True motion; the vehicle state at each ping comes from
            :meth:`Trajectory.at`.
        rng : numpy.random.Generator
            Split into independent streams for contact returns, false alarms
            and the fan, so that e.g. a change of false-alarm rate leaves the
            noise on true returns unchanged.

        Returns
        -------
        FlsOutput
        """
        det_rng, fa_rng, fan_rng = rng.spawn(3)
        times = self.ping_times(trajectory)
        states = trajectory.at(times) if times.size else None
        contacts = world.contacts()
        c_e, c_n, c_z = contacts.east_m, contacts.north_m, contacts.depth_m
        cell_b, cell_r = self.fan_cells()
        det_cols: dict[str, list] = {k: [] for k in DetectionTable.COLUMNS}
        assoc_id: list[np.ndarray] = []
        assoc_branch: list[np.ndarray] = []
        fan_cols: dict[str, list] = {k: [] for k in FanTable.COLUMNS}
        fan_truth: list[list[np.ndarray]] = [[], [], []]
        profiles = []
        mount = self.mounting
        for k in range(times.size):
            e, n, z = states.east_m[k], states.north_m[k], states.depth_m[k]
            psi = states.heading_rad[k]
            ssp = world.sound_speed_profile(e, n, times[k])
            profiles.append(ssp)
            if mount.has_lever_arm:
                arm = lever_arm_offset(mount, psi, states.pitch_rad[k], roll_rad(trajectory,
                                                                                times[k]))
                e, n, z = e + arm[0], n + arm[1], z + arm[2]  # the sonar at transmit
            boresight = psi + mount.heading_offset_rad
            # Contacts in view.
            dx, dy = c_e - e, c_n - n
            r_c = np.hypot(dx, dy)
            b_c = wrap_pi(np.arctan2(dx, dy) - boresight)
            seen = np.flatnonzero(self.in_view(b_c, r_c))
            # Fan cells: seabed under each cell centre.
            f_e = e + cell_r * np.sin(boresight + cell_b)
            f_n = n + cell_r * np.cos(boresight + cell_b)
            f_z = np.asarray(world.seabed_depth_m(f_e, f_n), dtype=float).reshape(-1)
            wet = np.flatnonzero(np.isfinite(f_z) & (f_z > 0.0))  # no land, no unknown seabed
            tgt_z = np.concatenate([c_z[seen], f_z[wet]])
            tgt_r = np.concatenate([r_c[seen], cell_r[wet]])
            tgt_e = np.concatenate([c_e[seen], f_e[wet]])
            tgt_n = np.concatenate([c_n[seen], f_n[wet]])
            tgt_b = np.concatenate([b_c[seen], cell_b[wet]])  # from the boresight at transmit
            rays, medium = self._eigenrays(world, ssp, e, n, z, tgt_e, tgt_n, tgt_z, tgt_r)
            rays = self._measured(rays, medium, trajectory, times[k], (e, n, z), states, k,
                                  (tgt_e, tgt_n, tgt_z, tgt_b))  # fmt: skip
            c_s = float(ssp.speed(z))
            # -- contact returns --
            ping_det, ping_id, ping_branch = self._contact_returns(
                rays, seen, contacts.contact_id, det_rng
            )
            ping_fa = self._false_alarms(c_s, fa_rng)
            for key in DetectionTable.COLUMNS:
                if key == "ping_index":
                    continue
                det_cols[key].append(np.concatenate([ping_det[key], ping_fa[key]]))
            n_rows = ping_det["two_way_time_s"].size + ping_fa["two_way_time_s"].size
            det_cols["ping_index"].append(np.full(n_rows, k))
            assoc_id.append(np.concatenate([ping_id, np.full(ping_fa["two_way_time_s"].size, -1)]))
            assoc_branch.append(
                np.concatenate(
                    [ping_branch, np.full(ping_fa["two_way_time_s"].size, FALSE_ALARM_BRANCH)]
                )
            )
            # -- fan: first arrival per cell --
            t_idx = rays["target_index"] - seen.size
            in_fan = t_idx >= 0
            first = np.flatnonzero(in_fan)
            first = first[np.unique(t_idx[first], return_index=True)[1]]
            noise = fan_rng.standard_normal((first.size, 3))
            # Not reported: a cell whose measured elevation is past the vertical.
            up_to_vertical = (
                np.abs(rays["elevation_rad"][first] + self.sigma_elevation_rad * noise[:, 1])
                <= 0.5 * np.pi
            )
            first, noise = first[up_to_vertical], noise[up_to_vertical]
            cells = wet[t_idx[first]]
            fan_cols["ping_index"].append(np.full(first.size, k))
            fan_cols["two_way_time_s"].append(
                rays["two_way_time_s"][first] + self.sigma_time_s * noise[:, 0]
            )
            fan_cols["elevation_rad"].append(
                rays["elevation_rad"][first] + self.sigma_elevation_rad * noise[:, 1]
            )
            fan_cols["bearing_rad"].append(
                wrap_pi(rays["bearing_rad"][first] + self.sigma_bearing_rad * noise[:, 2])
            )
            fan_truth[0].append(f_e[cells])
            fan_truth[1].append(f_n[cells])
            fan_truth[2].append(f_z[cells])
        pings = PingTable(time_s=times)
        if times.size:
            detections = DetectionTable(**{k: np.concatenate(v) for k, v in det_cols.items()})
            fan = FanTable(**{k: np.concatenate(v) for k, v in fan_cols.items()})
            association = AssociationTruth(
                contact_id=np.concatenate(assoc_id), branch=np.concatenate(assoc_branch)
            )
            fan_e, fan_n, fan_z = (np.concatenate(v) for v in fan_truth)
        else:
            detections, fan, association = (
                DetectionTable.empty(),
                FanTable.empty(),
                AssociationTruth.empty(),
            )
            fan_e = fan_n = fan_z = np.zeros(0)
        logger.debug(
            "FLS: %d pings, %d detections, %d fan cells", len(pings), len(detections), len(fan)
        )
        return FlsOutput(
            pings=pings,
            detections=detections,
            fan=fan,
            association=association,
            fan_east_m=fan_e,
            fan_north_m=fan_n,
            fan_depth_m=fan_z,
            profiles=tuple(profiles),
        )

    def _eigenrays(self, world, ssp, east_m, north_m, sonar_m, tgt_e, tgt_n, tgt_z, tgt_r):
        """Eigenray columns for all targets of one ping, rays that pass below the seabed dropped,
        and ``(profile, bottom limit)`` they were solved in.

        One :func:`eigenrays_many` call whose scalar bottom limit is the
        deepest seabed anywhere relevant (under the sonar, under each target
        and under the check points), so no ray that could be physical is
        excluded by the solver; then every ray is traced to check points at
        most ``seabed_check_step_m`` apart along its horizontal path and
        dropped where it lies below the world's seabed there (a hill between
        sonar and target, a bank it would dip under). On a flat seabed this
        drops nothing.
        """
        empty = {
            "target_index": np.zeros(0, dtype=int),
            "travel_time_s": np.zeros(0),
            "launch_elevation_rad": np.zeros(0),
            "n_turns": np.zeros(0, dtype=int),
            "launched_up": np.zeros(0, dtype=bool),
        }
        if tgt_z.size == 0:
            return empty, (ssp, float(sonar_m))
        floor_here = float(np.asarray(world.seabed_depth_m(east_m, north_m)))
        if np.isfinite(floor_here) and sonar_m > floor_here + _DEPTH_TOL_M:
            raise ValueError(
                f"FlsModel: sonar at {sonar_m} m is below the seabed ({floor_here} m) at "
                f"east {east_m:.1f} m, north {north_m:.1f} m"
            )
        check = self.seabed_check_step_m > 0.0
        if check:
            m = max(1, int(np.ceil(tgt_r.max() / self.seabed_check_step_m)))
            frac = (np.arange(m) + 0.5) / m  # interior points: the target itself may touch
            pts_e = east_m + (tgt_e - east_m)[:, None] * frac[None, :]
            pts_n = north_m + (tgt_n - north_m)[:, None] * frac[None, :]
            floor_pts = np.asarray(world.seabed_depth_m(pts_e, pts_n), dtype=float)
            floor_pts = floor_pts.reshape(tgt_z.size, m)
            # Where the world does not know its seabed, nothing blocks.
            floor_pts = np.where(np.isfinite(floor_pts), floor_pts, np.inf)
            deepest_floor = float(np.max(floor_pts, initial=-np.inf, where=floor_pts < np.inf))
        else:
            deepest_floor = -np.inf
        limit = float(np.nanmax([tgt_z.max(), deepest_floor, floor_here, sonar_m]))
        if limit > ssp.bottom_m:
            # The seabed ahead is deeper than the local profile reaches: continue it at
            # constant speed (the world's profile is only promised below the local seabed).
            logger.debug("FLS: profile extended from %g m to %g m", ssp.bottom_m, limit)
            ssp = ssp.extended_to(limit)
        tab = eigenrays_many(
            ssp,
            source_depth_m=float(sonar_m),
            target_depth_m=tgt_z,
            range_m=tgt_r,
            bottom_depth_m=limit,
            max_turns=int(self.max_turns),
        )
        out = {
            "target_index": tab.target_index,
            "travel_time_s": tab.travel_time_s,
            "launch_elevation_rad": tab.launch_elevation_rad,
            "n_turns": tab.n_turns,
            "launched_up": tab.launched_up,
        }
        if check and len(tab):
            ti = tab.target_index
            # A ray without a turning point below the source never goes deeper than
            # max(sonar, target), one with such a turn no deeper than the limit: only
            # rays that could reach below the seabed somewhere need tracing.
            turns_below = (~tab.launched_up & (tab.n_turns >= 1)) | (tab.n_turns >= 2)
            bound = np.where(turns_below, limit, np.maximum(sonar_m, tgt_z[ti]))
            suspect = np.flatnonzero(np.any(floor_pts[ti] < bound[:, None] - _DEPTH_TOL_M, axis=1))
            if suspect.size:
                at = trace_to_range(
                    ssp,
                    source_depth_m=float(sonar_m),
                    elevation_rad=np.repeat(tab.launch_elevation_rad[suspect], m),
                    range_m=(tgt_r[ti[suspect]][:, None] * frac[None, :]).ravel(),
                )
                ray_z = at.depth_m.reshape(suspect.size, m)
                # NaN (the tracer lost the ray) counts as blocked: never fake a return.
                blocked = ~np.all(ray_z <= floor_pts[ti[suspect]] + _DEPTH_TOL_M, axis=1)
                ok = np.ones(len(tab), dtype=bool)
                ok[suspect[blocked]] = False
                if not ok.all():
                    out = {key: v[ok] for key, v in out.items()}
        return out, (ssp, limit)

    def _measured(self, rays, medium, trajectory, t, sonar, states, k, targets):
        """The rays' columns with what the sonar measures: two-way time and sonar-frame angles.

        Adds ``two_way_time_s``, ``elevation_rad`` and ``bearing_rad`` to each
        eigenray row (the module's rule); rows whose return leg finds no
        eigenray on the outbound's branch are dropped.
        """
        tgt_e, tgt_n, tgt_z, tgt_b = targets
        ti = rays["target_index"]
        out = dict(rays)
        if ti.size == 0:
            for key in ("two_way_time_s", "elevation_rad", "bearing_rad"):
                out[key] = np.zeros(0)
            return out
        mount = self.mounting
        if self.motion_compensated:
            tau = 2.0 * rays["travel_time_s"]
            theta = rays["launch_elevation_rad"]
            at = {
                "heading_rad": np.full(ti.size, states.heading_rad[k]),
                "pitch_rad": np.full(ti.size, states.pitch_rad[k]),
                "roll_rad": np.full(ti.size, roll_rad(trajectory, t)),
            }
            if self.attitude_stabilized:
                # The sonar of format 1.0: bearings exactly the targets' own.
                out.update(two_way_time_s=tau, elevation_rad=theta, bearing_rad=tgt_b[ti])
                return out
            azimuth = tgt_b[ti] + states.heading_rad[k] + mount.heading_offset_rad
        else:
            ssp, limit = medium
            t_out = rays["travel_time_s"]
            tau = 2.0 * t_out
            keep = np.ones(ti.size, dtype=bool)
            for _ in range(_RECEIVE_ITERATIONS):
                at = vehicle_at(trajectory, t + tau)
                rx = np.column_stack([at["east_m"], at["north_m"], at["depth_m"]])
                if mount.has_lever_arm:
                    rx = rx + lever_arm_offset(mount, at["heading_rad"], at["pitch_rad"],
                                               at["roll_rad"])  # fmt: skip
                t_back, theta, found = self._return_legs(ssp, limit, rays, rx, tgt_e, tgt_n, tgt_z)
                keep &= found
                tau = np.where(found, t_out + t_back, tau)
            azimuth = np.arctan2(tgt_e[ti] - rx[:, 0], tgt_n[ti] - rx[:, 1])
        if self.attitude_stabilized:
            theta_s = theta
            phi_s = wrap_pi(azimuth - at["heading_rad"] - mount.heading_offset_rad)
        else:
            theta_s, phi_s = level_to_sonar(
                theta, azimuth, mounting=mount, heading_rad=at["heading_rad"],
                pitch_rad=at["pitch_rad"], roll_rad=at["roll_rad"],
            )  # fmt: skip
        out.update(two_way_time_s=tau, elevation_rad=theta_s, bearing_rad=phi_s)
        if not self.motion_compensated and not keep.all():
            out = {key: v[keep] for key, v in out.items()}
        return out

    def _return_legs(self, ssp, limit, rays, rx, tgt_e, tgt_n, tgt_z):
        """One-way time and launch elevation of each ray row's return leg, from ``rx`` (n, 3).

        The eigenrays from one source depth (the median receive depth) to
        each row's target at its range from ``rx``, on the row's branch
        nearest its outbound launch angle, carried to the row's own receive
        depth by the depth derivatives. Returns ``(time, elevation, found)``.
        """
        ti = rays["target_index"]
        n = ti.size
        z_ref = float(np.median(rx[:, 2]))
        tab = eigenrays_many(
            ssp,
            source_depth_m=z_ref,
            target_depth_m=tgt_z[ti],
            range_m=np.hypot(tgt_e[ti] - rx[:, 0], tgt_n[ti] - rx[:, 1]),
            derivatives=True,
            bottom_depth_m=max(limit, z_ref),
            max_turns=int(self.max_turns),
        )
        time = np.full(n, np.nan)
        theta = np.full(n, np.nan)
        best = np.full(n, np.inf)
        row_of = tab.target_index
        same = (tab.launched_up == rays["launched_up"][row_of]) & (
            tab.n_turns == rays["n_turns"][row_of]
        )
        gap = np.abs(tab.launch_elevation_rad - rays["launch_elevation_rad"][row_of])
        dz = rx[row_of, 2] - z_ref
        for j in np.flatnonzero(same):
            i = row_of[j]
            if gap[j] < best[i]:
                best[i] = gap[j]
                time[i] = tab.travel_time_s[j] + tab.d_time_d_source_depth[j] * dz[j]
                theta[i] = tab.launch_elevation_rad[j] + tab.d_elevation_d_source_depth[j] * dz[j]
        return time, theta, np.isfinite(time)

    def _contact_returns(self, rays, seen, contact_ids, rng):
        """Detection columns (without ping_index), contact ids and branches of one ping."""
        cols = {k: [] for k in DetectionTable.COLUMNS if k != "ping_index"}
        ids, branches = [], []
        t_idx = rays["target_index"]
        for j, ci in enumerate(seen):
            rows = np.flatnonzero(t_idx == j)  # sorted by travel time
            if rows.size == 0:
                continue  # shadow zone
            tau = rays["two_way_time_s"][rows]
            theta = rays["elevation_rad"][rows]
            phi = rays["bearing_rad"][rows]
            keep = self._resolved(tau, theta)
            # Draw for every resolved arrival, detected or not, so that the
            # noise does not depend on the detection probability.
            u = rng.random(int(keep.sum()))
            noise = rng.standard_normal((int(keep.sum()), 3))
            # A return measured past the vertical (noise on a ray near nadir) is not one a
            # sonar reports: elevations are in [-pi/2, pi/2] (docs/mission_log.md).
            measured = theta[keep] + self.sigma_elevation_rad * noise[:, 1]
            detected = (u < self.detection_probability) & (np.abs(measured) <= 0.5 * np.pi)
            rows, tau, theta = rows[keep][detected], tau[keep][detected], theta[keep][detected]
            phi = phi[keep][detected]
            noise = noise[detected]
            m = rows.size
            cols["two_way_time_s"].append(tau + self.sigma_time_s * noise[:, 0])
            cols["elevation_rad"].append(theta + self.sigma_elevation_rad * noise[:, 1])
            cols["bearing_rad"].append(wrap_pi(phi + self.sigma_bearing_rad * noise[:, 2]))
            cols["sigma_time_s"].append(np.full(m, float(self.sigma_time_s)))
            cols["sigma_elevation_rad"].append(np.full(m, float(self.sigma_elevation_rad)))
            cols["sigma_bearing_rad"].append(np.full(m, float(self.sigma_bearing_rad)))
            cid = int(contact_ids[ci])
            cols["detection_id"].append(np.full(m, cid if self.reports_track_ids else -1))
            ids.append(np.full(m, cid))
            up = rays["launched_up"][rows]
            branches.append(
                np.array(
                    [
                        f"{'up' if u_ else 'down'}-{int(n_)}"
                        for u_, n_ in zip(up, rays["n_turns"][rows], strict=True)
                    ],
                    dtype=str,
                )
            )
        out = {
            k: (
                np.concatenate(v) if v else np.zeros(0, dtype=int if k == "detection_id" else float)
            )
            for k, v in cols.items()
        }
        ids_arr = np.concatenate(ids) if ids else np.zeros(0, dtype=int)
        br_arr = np.concatenate(branches) if branches else np.zeros(0, dtype=str)
        return out, ids_arr, br_arr

    def _false_alarms(self, sound_speed_mps: float, rng: np.random.Generator):
        """Detection columns (without ping_index) of one ping's false alarms."""
        m = int(rng.poisson(self.false_alarm_rate_per_ping))
        bearing = self.sector_rad * (rng.random(m) - 0.5)
        r = self.min_range_m + (self.max_range_m - self.min_range_m) * rng.random(m)
        lo, hi = self.false_alarm_elevation_rad
        theta = lo + (hi - lo) * rng.random(m)
        return {
            "two_way_time_s": 2.0 * r / (sound_speed_mps * np.cos(theta)),
            "elevation_rad": theta,
            "bearing_rad": wrap_pi(bearing),
            "sigma_time_s": np.full(m, float(self.sigma_time_s)),
            "sigma_elevation_rad": np.full(m, float(self.sigma_elevation_rad)),
            "sigma_bearing_rad": np.full(m, float(self.sigma_bearing_rad)),
            "detection_id": np.full(m, -1),
        }

    def metadata(self) -> dict[str, float | int | str]:
        return _metadata(self)
