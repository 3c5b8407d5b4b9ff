"""The seed's sound-speed-mismatch demonstration (§3.3, Fig. 8): a sloping bottom mapped wrongly.

A forward-looking sonar at the shelf break measures bottom returns (two-way
time τ, launch elevation θ) through the true water column, then turns them
back into bottom points with an outdated profile, as a sonar does when its
cast is from somewhere else. The seed traces the 120 nmi returns with the
0 nmi profile and finds the bottom one mile ahead at 381 m instead of
210 m; this study repeats the experiment with the region archetypes of
:mod:`graphslam.scenarios.regions` (true: R3 shelf break; outdated: R1 offshore) over a
plane slope, and reports what those profiles give, whatever it is. It only
orchestrates: ray tracing, eigenrays and inversion are
:mod:`graphslam.acoustics`, the profiles :mod:`graphslam.scenarios.regions`, figures
:mod:`graphslam.plots.rays`. Reflections are not modelled: a ray's first
contact with the seabed is its return, and a ray that reaches the surface
first gives none.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from graphslam.acoustics.eigenray import Eigenray, eigenrays
from graphslam.acoustics.raytrace import invert, trace_to_range
from graphslam.acoustics.ssp import SoundSpeedProfile
from graphslam.scenarios.regions import region
from graphslam.units import NAUTICAL_MILE_M

log = logging.getLogger(__name__)


# Depth of the last node of the default true profile (m): the R3 archetype
# ends at 200 m, above the seabed under the sonar (234 m), so it is continued
# at constant T/S to here, comfortably below the deepest bottom of the fan.
_TRUE_PROFILE_BOTTOM_M = 400.0

# Bisection steps on range for the seabed crossing: the search-grid step
# (10 m) halved 50 times is ~1e-14 m, below what the tracer resolves.
_BISECTION_STEPS = 50


def _default_true_profile() -> SoundSpeedProfile:
    return region("R3-shelf-break").profile(bottom_m=_TRUE_PROFILE_BOTTOM_M)


def _default_outdated_profile() -> SoundSpeedProfile:
    return region("R1-offshore").profile()


@dataclass(frozen=True, kw_only=True, eq=False)
class MismatchConfig:
    """Geometry, fan and profiles of the mismatch study.

    Parameters
    ----------
    source_depth_m : float, default 60.0
        Sonar depth (m), as in the seed's Fig. 8.
    bottom_intercept_m : float, default 234.0
        Seabed depth under the sonar (m).
    bottom_slope : float, default 0.013
        Seabed rise per metre of range (m/m): depth ``234 - 0.013 r`` at
        range r, the upper-slope gradient of DESIGN.md (about 600 -> 60 m
        over 40 km), about 210 m one nautical mile ahead.
    fan_down_deg : tuple of float, default 0, -1, ..., -30
        Launch elevations of the seed's fan (deg, positive up, so these point
        down).
    fan_up_deg : tuple of float, default 0.5, 1.0, ..., 20.0
        Upward launch elevations added to the fan (deg). In a downward
        refracting summer profile these turn and reach the bottom farther
        out than any downward ray; those that reach the surface first are
        dropped.
    target_range_m : float, default 1852.0
        Range of the reported bottom point (m): one nautical mile ahead.
    max_range_m : float, default 5000.0
        A ray that has not met the seabed by this range (m) is dropped.
    search_step_m : float, default 10.0
        Range step (m) of the grid on which the first seabed crossing is
        bracketed before bisection.
    true_profile : SoundSpeedProfile, default R3 shelf break to 400 m
        The water column the sonar measures through. It must reach from the
        sonar to below the deepest seabed within ``max_range_m``.
    outdated_profile : SoundSpeedProfile, default R1 offshore (to 1000 m)
        The profile the sonar inverts its returns with (the seed's "0 nmi"
        cast).
    reflect_surface : bool, default True
        Whether the sonar's inversion reflects rays that the outdated profile
        sends to the sea surface (a ray tracer with a pressure-release
        surface). Without it those returns have no perceived point. The true
        returns themselves never touch the surface.

    Raises
    ------
    ValueError
        On a non-positive range, step or sonar depth, a seabed not below the
        sonar, an empty fan, or a true profile that does not cover the sonar
        and the seabed.
    """

    source_depth_m: float = 60.0
    bottom_intercept_m: float = 234.0
    bottom_slope: float = 0.013
    fan_down_deg: tuple[float, ...] = tuple(float(-k) for k in range(31))
    fan_up_deg: tuple[float, ...] = tuple(0.5 * k for k in range(1, 41))
    target_range_m: float = NAUTICAL_MILE_M
    max_range_m: float = 5000.0
    search_step_m: float = 10.0
    true_profile: SoundSpeedProfile = field(default_factory=_default_true_profile)
    outdated_profile: SoundSpeedProfile = field(default_factory=_default_outdated_profile)
    reflect_surface: bool = True

    def __post_init__(self) -> None:
        for name in ("source_depth_m", "target_range_m", "max_range_m", "search_step_m"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"MismatchConfig: {name} = {value} must be finite and positive")
        for name in ("bottom_intercept_m", "bottom_slope"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ValueError(f"MismatchConfig: {name} = {value} must be finite")
        object.__setattr__(self, "fan_down_deg", tuple(float(a) for a in self.fan_down_deg))
        object.__setattr__(self, "fan_up_deg", tuple(float(a) for a in self.fan_up_deg))
        if not (self.fan_down_deg or self.fan_up_deg):
            raise ValueError("MismatchConfig: the fan is empty (fan_down_deg and fan_up_deg)")
        if self.target_range_m > self.max_range_m:
            raise ValueError(
                f"MismatchConfig: target_range_m = {self.target_range_m} m is beyond "
                f"max_range_m = {self.max_range_m} m"
            )
        if self.bottom_depth_m(0.0) <= self.source_depth_m:
            raise ValueError(
                f"MismatchConfig: the seabed under the sonar ({self.bottom_depth_m(0.0)} m) "
                f"is not below the sonar at {self.source_depth_m} m"
            )
        if self.bottom_depth_m(self.target_range_m) <= 0.0:
            raise ValueError(
                f"MismatchConfig: the seabed at target_range_m = {self.target_range_m} m is "
                f"{self.bottom_depth_m(self.target_range_m)} m deep, above the surface"
            )
        deepest = max(self.bottom_depth_m(0.0), self.bottom_depth_m(self.max_range_m))
        self.true_profile.check_covers(self.source_depth_m, what="true_profile: source depth")
        self.true_profile.check_covers(deepest, what="true_profile: deepest seabed")
        self.outdated_profile.check_covers(
            self.source_depth_m, what="outdated_profile: source depth"
        )

    def bottom_depth_m(self, range_m):
        """Seabed depth (m) at horizontal range ``range_m`` (m) ahead of the sonar."""
        return self.bottom_intercept_m - self.bottom_slope * np.asarray(range_m, dtype=float)

    @property
    def launch_elevation_rad(self) -> np.ndarray:
        """The whole fan, downward then upward launches (rad, positive up), shape (n,)."""
        return np.radians(np.concatenate([self.fan_down_deg, self.fan_up_deg]))


@dataclass(frozen=True, kw_only=True, eq=False)
class MismatchResult:
    """What the sonar measures and what the outdated profile makes of it.

    The fan arrays hold one entry per launched ray that met the seabed (rays
    that reached the surface or no seabed within ``max_range_m`` are left
    out), in the order of ``config.launch_elevation_rad``.

    Attributes
    ----------
    config : MismatchConfig
        The inputs.
    true_profile, outdated_profile : SoundSpeedProfile
        The profiles used (those of ``config``).
    target_range_m : float
        Range of the reported bottom point (m), one nautical mile by default.
    true_depth_at_target_m : float
        True seabed depth there (m).
    perceived_depth_at_target_m : float
        Seabed depth there (m) on the bottom perceived through the outdated
        profile: the perceived fan points with finite coordinates, sorted by
        perceived range, interpolated linearly in range at
        ``target_range_m``. NaN if the perceived ranges do not span it.
    launch_elevation_rad : ndarray, shape (n,)
        Launch elevation of each return (rad, positive up): the θ measured.
    two_way_time_s : ndarray, shape (n,)
        Two-way travel time of each return (s): the τ measured.
    hit_range_m, hit_depth_m : ndarray, shape (n,)
        Where each ray first meets the seabed in the true water column (m).
    perceived_range_m, perceived_depth_m : ndarray, shape (n,)
        Each return inverted with the outdated profile (m); NaN where the
        outdated ray leaves that profile before τ/2.
    eigenrays : tuple of Eigenray
        Every reflection-free eigenray, in the true profile, from the sonar
        to the seabed point at ``target_range_m`` (sorted by travel time).
    eigenray_perceived_range_m, eigenray_perceived_depth_m : ndarray, shape (k,)
        Those eigenrays' returns (τ = 2 T, θ = launch elevation) inverted
        with the outdated profile (m).
    """

    config: MismatchConfig
    true_profile: SoundSpeedProfile
    outdated_profile: SoundSpeedProfile
    target_range_m: float
    true_depth_at_target_m: float
    perceived_depth_at_target_m: float
    launch_elevation_rad: np.ndarray
    two_way_time_s: np.ndarray
    hit_range_m: np.ndarray
    hit_depth_m: np.ndarray
    perceived_range_m: np.ndarray
    perceived_depth_m: np.ndarray
    eigenrays: tuple[Eigenray, ...]
    eigenray_perceived_range_m: np.ndarray
    eigenray_perceived_depth_m: np.ndarray

    def __post_init__(self) -> None:
        for name in (
            "launch_elevation_rad",
            "two_way_time_s",
            "hit_range_m",
            "hit_depth_m",
            "perceived_range_m",
            "perceived_depth_m",
            "eigenray_perceived_range_m",
            "eigenray_perceived_depth_m",
        ):
            values = np.array(getattr(self, name), dtype=float)
            values.setflags(write=False)
            object.__setattr__(self, name, values)

    @property
    def fan_depth_error_m(self) -> np.ndarray:
        """Per return: perceived depth minus the true seabed depth at the perceived range (m).

        NaN where a return has no perceived point. This is the error a chart
        built from the single ping would carry at each sounding.
        """
        return self.perceived_depth_m - self.config.bottom_depth_m(self.perceived_range_m)

    @property
    def depth_error_at_target_m(self) -> float:
        """Perceived minus true seabed depth at ``target_range_m`` (m; positive: too deep)."""
        return self.perceived_depth_at_target_m - self.true_depth_at_target_m


def first_bottom_hit(
    ssp: SoundSpeedProfile,
    *,
    source_depth_m: float,
    elevation_rad,
    bottom_depth_m,
    max_range_m: float,
    search_step_m: float = 10.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where launched rays first meet a seabed z = bottom(r), all rays at once.

    Each ray's depth is compared with the seabed's on a range grid of step
    ``search_step_m`` (one vectorized :func:`trace_to_range` call over rays
    x ranges); the first grid range where the ray is at or below the seabed
    brackets the crossing, which bisection on range then pins down. A dip
    below the seabed and back within one grid step would be missed; over a
    plane slope with a 10 m step no ray does that.

    Parameters
    ----------
    ssp : SoundSpeedProfile
        The water column; it must extend below the seabed.
    source_depth_m : float
        Sonar depth (m), above the seabed at range 0.
    elevation_rad : array_like, shape (n,)
        Launch elevations (rad, positive up).
    bottom_depth_m : callable
        Seabed depth (m) as a vectorized function of range (m).
    max_range_m : float
        Largest range searched (m).
    search_step_m : float, default 10.0
        Bracketing grid step (m).

    Returns
    -------
    range_m, depth_m, time_s : ndarray, shape (n,)
        Range (m), depth (m) and one-way travel time (s) of each ray's first
        seabed contact; NaN for rays that leave the profile (e.g. through
        the surface) first or meet no seabed within ``max_range_m``.
    """
    theta = np.atleast_1d(np.asarray(elevation_rad, dtype=float))
    grid = np.arange(1, int(np.ceil(max_range_m / search_step_m)) + 1) * search_step_m
    grid = np.minimum(grid, max_range_m)
    pt = trace_to_range(
        ssp, source_depth_m=source_depth_m, elevation_rad=theta[:, None], range_m=grid[None, :]
    )
    with np.errstate(invalid="ignore"):
        below = pt.depth_m >= bottom_depth_m(grid)[None, :]
    left = ~np.isfinite(pt.depth_m)
    stop = below | left
    first = np.argmax(stop, axis=1)
    rows = np.arange(theta.size)
    hits = stop[rows, first] & below[rows, first]
    lo = np.where(first > 0, grid[np.maximum(first - 1, 0)], 0.0)
    hi = grid[first]
    lo, hi, th = lo[hits], hi[hits], theta[hits]
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        z = trace_to_range(ssp, source_depth_m=source_depth_m, elevation_rad=th, range_m=mid)
        deeper = z.depth_m >= bottom_depth_m(mid)
        lo = np.where(deeper, lo, mid)
        hi = np.where(deeper, mid, hi)
    end = trace_to_range(
        ssp, source_depth_m=source_depth_m, elevation_rad=th, range_m=0.5 * (lo + hi)
    )
    range_m = np.full(theta.size, np.nan)
    depth_m = np.full(theta.size, np.nan)
    time_s = np.full(theta.size, np.nan)
    range_m[hits], depth_m[hits], time_s[hits] = end.range_m, end.depth_m, end.time_s
    return range_m, depth_m, time_s


def perceived_depth_at(range_m, depth_m, target_range_m: float) -> float:
    """Depth (m) at ``target_range_m`` on a perceived bottom given as scattered points.

    Points with a non-finite coordinate are ignored; the rest are sorted by
    range and interpolated linearly. NaN if they do not span the target.

    Examples
    --------
    >>> perceived_depth_at([300.0, 100.0, np.nan], [30.0, 10.0, 5.0], 200.0)
    20.0
    >>> perceived_depth_at([100.0, 150.0], [10.0, 15.0], 200.0)
    nan
    """
    r = np.asarray(range_m, dtype=float)
    z = np.asarray(depth_m, dtype=float)
    ok = np.isfinite(r) & np.isfinite(z)
    r, z = r[ok], z[ok]
    if r.size == 0 or not (r.min() <= target_range_m <= r.max()):
        return float("nan")
    order = np.argsort(r, kind="stable")
    return float(np.interp(target_range_m, r[order], z[order]))


def run_mismatch(config: MismatchConfig | None = None) -> MismatchResult:
    """Trace the fan in the true profile, invert its returns with the outdated one.

    Parameters
    ----------
    config : MismatchConfig, optional
        Geometry, fan and profiles; default ``MismatchConfig()`` (the seed's
        shelf-break case with the region archetypes).

    Returns
    -------
    MismatchResult
        Returns, true and perceived bottom points, and the eigenrays to the
        point ``config.target_range_m`` ahead with their perceived positions.
    """
    cfg = MismatchConfig() if config is None else config
    true, old = cfg.true_profile, cfg.outdated_profile
    theta = cfg.launch_elevation_rad
    hit_r, hit_z, hit_t = first_bottom_hit(
        true,
        source_depth_m=cfg.source_depth_m,
        elevation_rad=theta,
        bottom_depth_m=cfg.bottom_depth_m,
        max_range_m=cfg.max_range_m,
        search_step_m=cfg.search_step_m,
    )
    ok = np.isfinite(hit_r)
    log.info(
        "mismatch: %d of %d launched rays meet the seabed within %.0f m",
        int(ok.sum()),
        theta.size,
        cfg.max_range_m,
    )
    theta, tau = theta[ok], 2.0 * hit_t[ok]
    seen_r, seen_z = invert(
        old,
        source_depth_m=cfg.source_depth_m,
        two_way_time_s=tau,
        elevation_rad=theta,
        reflect_surface=cfg.reflect_surface,
    )
    lost = int(np.count_nonzero(~np.isfinite(seen_r)))
    if lost:
        log.info("mismatch: %d returns leave the outdated profile when inverted", lost)
    target_z = float(cfg.bottom_depth_m(cfg.target_range_m))
    rays = tuple(
        eigenrays(
            true,
            source_depth_m=cfg.source_depth_m,
            target_depth_m=target_z,
            range_m=cfg.target_range_m,
            bottom_depth_m=target_z,
        )
    )
    if rays:
        eig_r, eig_z = invert(
            old,
            source_depth_m=cfg.source_depth_m,
            two_way_time_s=[2.0 * ray.travel_time_s for ray in rays],
            elevation_rad=[ray.launch_elevation_rad for ray in rays],
            reflect_surface=cfg.reflect_surface,
        )
    else:
        log.info("mismatch: no eigenray to the seabed %.0f m ahead", cfg.target_range_m)
        eig_r = eig_z = np.zeros(0)
    perceived = perceived_depth_at(seen_r, seen_z, cfg.target_range_m)
    log.info(
        "mismatch: seabed %.0f m ahead is %.1f m deep, perceived %.1f m",
        cfg.target_range_m,
        target_z,
        perceived,
    )
    return MismatchResult(
        config=cfg,
        true_profile=true,
        outdated_profile=old,
        target_range_m=float(cfg.target_range_m),
        true_depth_at_target_m=target_z,
        perceived_depth_at_target_m=perceived,
        launch_elevation_rad=theta,
        two_way_time_s=tau,
        hit_range_m=hit_r[ok],
        hit_depth_m=hit_z[ok],
        perceived_range_m=seen_r,
        perceived_depth_m=seen_z,
        eigenrays=rays,
        eigenray_perceived_range_m=np.atleast_1d(eig_r),
        eigenray_perceived_depth_m=np.atleast_1d(eig_z),
    )
