"""The seed's world: a 160 nmi westerly transit along 32.8° N in August, off South Carolina.

The seed (§3.3, Fig. 6) runs a platform from deep water over the Blake
Plateau onto the South Carolina shelf through four acoustic regions, each
with its own group of historical casts. :class:`SabTransitWorld` is that
truth: a smooth along-track seabed with seeded roughness, a sound speed
field blended from the region archetypes of :mod:`graphslam.scenarios.regions` by
TEOS-10 with seeded mesoscale, internal-wave and Gulf Stream intrusion
perturbations, seeded bottom contacts near the track, and historical casts
that carry their own, independent perturbations (so they are never the
truth). All randomness is drawn in :meth:`SabTransitWorld.build`; every
query afterwards is deterministic. Trajectories, sensors and the mission
log are left to :mod:`graphslam.scenarios.trajectory`, :mod:`graphslam.scenarios.sensors` and
:mod:`graphslam.scenarios.simulate`, figures to :mod:`graphslam.plots.world`.

Frame and mapping
-----------------
Local level frame with its origin at the transit start (the east end, on
32.8° N at ``start_longitude_deg``), x east, y north. The track runs WEST,
so the along-track distance is s = -east (m) and the cross-track offset is
north (m, positive to starboard of the westbound track). Longitude from an
equirectangular projection on a sphere of radius 6371.0088 km
(1° of longitude = 50.47 nmi at 32.8° N). With the default start at
76.52° W the regions sit where the design notes put them:

=========  ==========  ===========  ==============  ===========================
along nmi  longitude   seabed (m)   region          what is there
=========  ==========  ===========  ==============  ===========================
0          76.52° W    1000         R1-offshore     deep water east of the plateau
24         77.00° W     913         R1-offshore     the R1 archetype's longitude
55         77.61° W     801         R1 | R2         boundary (8 nmi blend)
90         78.30° W     674         R2-gulf-stream  Gulf Stream over the Blake Plateau
108        78.66° W     584         R2 | R3         top of the upper slope
120        78.90° W     243         R3-shelf-break  the seed's sonar (§4.1)
121        78.92° W     207.6       R3-shelf-break  the seed's contact (§4.1)
134        79.18° W      58         R3 | R4         shelf edge
142        79.33° W      47         R4-mid-shelf    the R4 archetype's longitude
160        79.69° W      30         R4-mid-shelf    end of the transit
=========  ==========  ===========  ==============  ===========================

(seabed: the smooth profile on the track, before roughness.)

Examples
--------
>>> import numpy as np
>>> world = SabTransitWorld.build(np.random.default_rng(1))
>>> east, north = world.position_at(121.0 * NAUTICAL_MILE_M)
>>> round(float(world.seabed_depth_m(east, north)), 1)
207.6
>>> world.region(*world.position_at(120.0 * NAUTICAL_MILE_M))
'R3-shelf-break'
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from graphslam.acoustics.ssp import SoundSpeedProfile, sound_speed_teos10
from graphslam.scenarios.regions import REGIONS
from graphslam.scenarios.world import Contacts, HistoricalCast, World
from graphslam.units import NAUTICAL_MILE_M

__all__ = [
    "EARTH_RADIUS_M",
    "GulfStreamIntrusion",
    "NAUTICAL_MILE_M",
    "REGION_NAMES",
    "SabTransitConfig",
    "SabTransitWorld",
    "WaveField",
    "draw_wave_field",
]

EARTH_RADIUS_M = 6_371_008.8  # IUGG mean radius, for the equirectangular projection
SECONDS_PER_DAY = 86_400.0
SECONDS_PER_HOUR = 3_600.0

REGION_NAMES = ("R1-offshore", "R2-gulf-stream", "R3-shelf-break", "R4-mid-shelf")
"""The four acoustic regions (EOF groups), in the order the westbound track meets them."""


# ---------------------------------------------------------------------------
# random Fourier fields
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class WaveField:
    """A sum of plane waves f(x, y, t) = Σ a_k cos(kx_k x + ky_k y - ω_k t + φ_k).

    With random phases the field is stationary with covariance
    C(h, τ) = Σ a_k²/2 cos(k·h - ω τ); its variance is Σ a_k²/2.

    Attributes
    ----------
    amplitude : numpy.ndarray, shape (K,)
        a_k, in the unit of the field.
    kx, ky : numpy.ndarray, shape (K,)
        Wavenumber components east and north (rad/m).
    omega : numpy.ndarray, shape (K,)
        Angular frequency (rad/s); zero for a frozen field.
    phase : numpy.ndarray, shape (K,)
        φ_k (rad).
    """

    amplitude: np.ndarray
    kx: np.ndarray
    ky: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.amplitude).size
        for name in ("amplitude", "kx", "ky", "omega", "phase"):
            arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            if arr.size != n:
                raise ValueError(f"WaveField: {name} has {arr.size} entries, amplitude {n}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def rms(self) -> float:
        """Standard deviation of the field over space and time."""
        return float(np.sqrt(0.5 * np.sum(self.amplitude**2)))

    @property
    def bound(self) -> float:
        """Σ |a_k|: no value of the field exceeds it in magnitude."""
        return float(np.sum(np.abs(self.amplitude)))

    def _arguments(self, x, y, t) -> np.ndarray:
        x, y, t = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, t)))
        return (
            x[..., None] * self.kx + y[..., None] * self.ky - t[..., None] * self.omega + self.phase
        )

    def __call__(self, x, y, t=0.0) -> np.ndarray:
        """The field at points (m) and times (s), broadcast; shape of the broadcast inputs."""
        return np.cos(self._arguments(x, y, t)) @ self.amplitude

    def covariance(self, dx, dy) -> np.ndarray:
        """Spatial covariance C(h) at lags (m), τ = 0, broadcast."""
        dx, dy = np.broadcast_arrays(np.asarray(dx, dtype=float), np.asarray(dy, dtype=float))
        arg = dx[..., None] * self.kx + dy[..., None] * self.ky
        return np.cos(arg) @ (0.5 * self.amplitude**2)


def draw_wave_field(
    rng: np.random.Generator,
    *,
    n_modes: int,
    rms: float,
    wavelength_m: tuple[float, float],
    period_s: tuple[float, float] | None = None,
    phase_speed_mps: tuple[float, float] | None = None,
) -> WaveField:
    """Draw a :class:`WaveField` of isotropic plane waves.

    Wavelengths are log-uniform in ``wavelength_m``, directions uniform,
    phases uniform, all amplitudes equal to ``rms * sqrt(2 / n_modes)`` (so the
    field's standard deviation is exactly ``rms``). The frequency comes from a
    log-uniform period, or from a uniform phase speed (ω = k c), or is zero.

    Parameters
    ----------
    rng : numpy.random.Generator
    n_modes : int
        Number of plane waves K (0 gives the zero field).
    rms : float
        Standard deviation of the field (its unit).
    wavelength_m : (float, float)
        Smallest and largest wavelength (m).
    period_s, phase_speed_mps : (float, float), optional
        Range of periods (s) or of phase speeds (m/s); at most one.

    Examples
    --------
    >>> f = draw_wave_field(np.random.default_rng(0), n_modes=8, rms=2.0,
    ...                     wavelength_m=(100.0, 1000.0))
    >>> round(f.rms, 12), f.amplitude.size
    (2.0, 8)
    """
    n = int(n_modes)
    if n < 0:
        raise ValueError(f"n_modes = {n_modes!r} must be >= 0")
    if not (np.isfinite(rms) and rms >= 0.0):
        raise ValueError(f"rms = {rms!r} must be a finite number >= 0")
    _check_range("wavelength_m", wavelength_m, positive=True)
    if period_s is not None and phase_speed_mps is not None:
        raise ValueError("give period_s or phase_speed_mps, not both")
    lo, hi = wavelength_m
    wavelength = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
    k = 2.0 * np.pi / wavelength
    direction = rng.uniform(0.0, 2.0 * np.pi, n)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    if period_s is not None:
        _check_range("period_s", period_s, positive=True)
        period = np.exp(rng.uniform(np.log(period_s[0]), np.log(period_s[1]), n))
        omega = 2.0 * np.pi / period
    elif phase_speed_mps is not None:
        _check_range("phase_speed_mps", phase_speed_mps, positive=True)
        omega = k * rng.uniform(phase_speed_mps[0], phase_speed_mps[1], n)
    else:
        omega = np.zeros(n)
    amplitude = np.full(n, float(rms) * np.sqrt(2.0 / n) if n else 0.0)
    if rms == 0.0:
        amplitude = np.zeros(0)
        k = direction = omega = phase = np.zeros(0)
    return WaveField(
        amplitude=amplitude,
        kx=k * np.cos(direction),
        ky=k * np.sin(direction),
        omega=omega,
        phase=phase,
    )


def _check_range(name: str, value, *, positive: bool = False) -> None:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} must be a pair of numbers (low, high)") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi) or (positive and lo <= 0.0):
        sign = "positive " if positive else ""
        raise ValueError(f"{name} = {value!r} must be {sign}finite numbers with low <= high")


def _smoothstep(u) -> np.ndarray:
    """C1 step from 0 (u <= 0) to 1 (u >= 1): 3u² - 2u³."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _default_depth_grid_m() -> np.ndarray:
    return np.concatenate(
        [
            np.arange(0.0, 100.0, 5.0),  # thermoclines and the shelf: every 5 m
            np.arange(100.0, 200.0, 10.0),
            np.arange(200.0, 400.0, 25.0),
            np.arange(400.0, 2001.0, 50.0),  # cut at the world's deepest seabed
        ]
    )


# ---------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SabTransitConfig:
    """Everything that shapes a :class:`SabTransitWorld`; defaults reproduce the seed.

    Geometry
    --------
    length_nmi : float, default 160.0
        Transit length (nmi).
    latitude_deg : float, default 32.8
        The parallel the track follows (° N).
    start_longitude_deg : float, default -76.52
        Longitude of the transit start, the frame origin (° E); puts 120 nmi
        at 78.90° W, the shelf break.
    domain_along_nmi : (float, float), default (-10.0, 170.0)
        Along-track extent (nmi) in which the world may be queried.
    domain_cross_m : float, default 20000.0
        Largest cross-track offset (m) that may be queried.

    Regions (T/S climatology)
    -------------------------
    region_boundaries_nmi : (float, float, float), default (55.0, 108.0, 134.0)
        Along-track positions (nmi) of the R1|R2, R2|R3 and R3|R4 boundaries.
    transition_nmi : float, default 8.0
        Width (nmi) of the zone centred on each boundary over which T and S
        blend from one archetype to the next (C1 smoothstep weights).

    Bathymetry (smooth part, along the isobath coordinate s')
    ---------------------------------------------------------
    plateau_depth_m : (float, float), default (1000.0, 620.0)
        Offshore depth (m) at 0 nmi and at ``plateau_end_nmi``, linear in s'.
    plateau_end_nmi : float, default 105.0
    shelf_depth_m : (float, float), default (60.0, 30.0)
        Shelf depth (m) at ``shelf_edge_nmi`` and at ``length_nmi``, linear.
    shelf_edge_nmi : float, default 128.0
    slope_width_nmi : float, default 3.5
        Scale w (nmi) of the logistic that carries the log-depth from the
        plateau line to the shelf line (600 → 60 m over about 26 nmi, 48 km).
    calibration_nmi, calibration_depth_m : float, default 121.0, 207.6
        The slope's centre is solved for so that the smooth seabed on the
        track is exactly this deep here (the seed's §4.1 contact).
    isobath_skew_deg : float, default 10.0
        Isobaths turn this far from north-south (towards NE-SW, as off South
        Carolina): s' = s + north tan(skew); the weak cross-track dependence.

    Roughness
    ---------
    roughness_rms_m : float, default 2.0
        Standard deviation (m) of the seabed roughness (0: none).
    roughness_wavelength_m : (float, float), default (300.0, 3000.0)
    roughness_modes : int, default 48
    roughness_anchors : tuple of (along nmi, cross m), default ((121.0, 0.0),)
        Points where the roughness is conditioned to vanish (the Gaussian
        conditional given zero there), so the seabed there is the calibrated
        smooth depth whatever the seed.

    Sound speed perturbations
    -------------------------
    mesoscale_rms_c : float, default 0.7
        Temperature anomaly (°C, standard deviation at the surface).
    mesoscale_wavelength_m : (float, float), default (30e3, 150e3)
    mesoscale_phase_speed_mps : (float, float), default (0.02, 0.25)
        2-20 km/day: periods of days to weeks at these wavelengths.
    mesoscale_decay_m : float, default 250.0
        e-folding depth (m) of the anomaly.
    mesoscale_modes : int, default 16
    internal_wave_rms_m : float, default 3.0
        Vertical displacement (m, standard deviation at the peak of the mode).
    internal_wave_wavelength_m : (float, float), default (1000.0, 10000.0)
    internal_wave_period_h : (float, float), default (1.0, 12.42)
        Up to the semidiurnal tide M2.
    internal_wave_depth_m : float, default 120.0
        The displacement has the first-mode-like shape sin(π z / H) over
        H = min(seabed, this) and is zero below.
    internal_wave_modes : int, default 16
    intrusion_probability : float, default 0.3
        Chance that the world has a Gulf Stream intrusion on the outer shelf.
    intrusion_cooling_c : float, default 2.0
        Temperature drop (°C) at the seabed at the intrusion's centre.
    intrusion_span_nmi : (float, float), default (122.0, 140.0)
        Along-track range (nmi) of the intrusion's centre (cross-track:
        within ± half the smallest radius of the track).
    intrusion_radius_m : (float, float), default (5000.0, 10000.0)
        Range of its e-folding radius (m): a patch 10-20 km across.
    intrusion_thickness_m : float, default 20.0
        Thickness (m) of the cold bottom layer (a smoothstep over 1.5 to 0.5
        of it above the seabed).

    Casts and contacts
    ------------------
    casts_per_region : int, default 6
    cast_cross_track_m : float, default 5556.0
        Casts lie within ± this (m, 3 nmi) of the track, anywhere along their
        region's span.
    cast_age_days : (float, float), default (2.0, 42.0)
        Casts were taken this many days before the mission (time_s < 0).
    n_contacts : int, default 30
        Seeded bottom contacts.
    contact_span_nmi : (float, float), default (0.0, 160.0)
    contact_cross_track_m : float, default 1500.0
    extra_contacts : tuple of (along nmi, cross m), default ()
        Contacts placed on request, on the seabed; they get ids 0, 1, ...
        before the seeded ones.
    watch_casts : tuple of (along nmi, time s), default ()
        Casts of the TRUE water column on the track at that place and time
        (the seed's SXBT "taken at the start of the watch"), added to the
        archive in group "watch" after the regional ones: the profile a
        sonar would be using.

    Depth grid
    ----------
    depth_margin_m : float, default 50.0
        The profile grid reaches at least this far below the deepest seabed
        in the domain.
    """

    length_nmi: float = 160.0
    latitude_deg: float = 32.8
    start_longitude_deg: float = -76.52
    domain_along_nmi: tuple[float, float] = (-10.0, 170.0)
    domain_cross_m: float = 20_000.0

    region_boundaries_nmi: tuple[float, float, float] = (55.0, 108.0, 134.0)
    transition_nmi: float = 8.0

    plateau_depth_m: tuple[float, float] = (1000.0, 620.0)
    plateau_end_nmi: float = 105.0
    shelf_depth_m: tuple[float, float] = (60.0, 30.0)
    shelf_edge_nmi: float = 128.0
    slope_width_nmi: float = 3.5
    calibration_nmi: float = 121.0
    calibration_depth_m: float = 207.6
    isobath_skew_deg: float = 10.0

    roughness_rms_m: float = 2.0
    roughness_wavelength_m: tuple[float, float] = (300.0, 3000.0)
    roughness_modes: int = 48
    roughness_anchors: tuple[tuple[float, float], ...] = ((121.0, 0.0),)

    mesoscale_rms_c: float = 0.7
    mesoscale_wavelength_m: tuple[float, float] = (30e3, 150e3)
    mesoscale_phase_speed_mps: tuple[float, float] = (0.02, 0.25)
    mesoscale_decay_m: float = 250.0
    mesoscale_modes: int = 16
    internal_wave_rms_m: float = 3.0
    internal_wave_wavelength_m: tuple[float, float] = (1000.0, 10000.0)
    internal_wave_period_h: tuple[float, float] = (1.0, 12.42)
    internal_wave_depth_m: float = 120.0
    internal_wave_modes: int = 16
    intrusion_probability: float = 0.3
    intrusion_cooling_c: float = 2.0
    intrusion_span_nmi: tuple[float, float] = (122.0, 140.0)
    intrusion_radius_m: tuple[float, float] = (5000.0, 10000.0)
    intrusion_thickness_m: float = 20.0

    casts_per_region: int = 6
    cast_cross_track_m: float = 5556.0
    cast_age_days: tuple[float, float] = (2.0, 42.0)
    n_contacts: int = 30
    contact_span_nmi: tuple[float, float] = (0.0, 160.0)
    contact_cross_track_m: float = 1500.0
    extra_contacts: tuple[tuple[float, float], ...] = ()
    watch_casts: tuple[tuple[float, float], ...] = ()

    depth_margin_m: float = 50.0

    def __post_init__(self) -> None:
        for name in (
            "domain_along_nmi",
            "plateau_depth_m",
            "shelf_depth_m",
            "intrusion_span_nmi",
            "cast_age_days",
            "contact_span_nmi",
        ):
            value = getattr(self, name)
            _check_range(name, sorted(value) if name.endswith("depth_m") else value)
            object.__setattr__(self, name, tuple(float(v) for v in value))
        for name in (
            "roughness_wavelength_m",
            "mesoscale_wavelength_m",
            "mesoscale_phase_speed_mps",
            "internal_wave_wavelength_m",
            "internal_wave_period_h",
            "intrusion_radius_m",
        ):
            _check_range(name, getattr(self, name), positive=True)
        for name in (
            "length_nmi",
            "domain_cross_m",
            "transition_nmi",
            "slope_width_nmi",
            "calibration_depth_m",
            "mesoscale_decay_m",
            "internal_wave_depth_m",
            "intrusion_thickness_m",
            "depth_margin_m",
        ):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"SabTransitConfig: {name} = {value!r} must be > 0")
        for name in (
            "roughness_rms_m",
            "mesoscale_rms_c",
            "internal_wave_rms_m",
            "intrusion_cooling_c",
            "cast_cross_track_m",
            "contact_cross_track_m",
        ):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"SabTransitConfig: {name} = {value!r} must be >= 0")
        for name in (
            "roughness_modes",
            "mesoscale_modes",
            "internal_wave_modes",
            "casts_per_region",
            "n_contacts",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 0:
                raise ValueError(f"SabTransitConfig: {name} = {value!r} must be an integer >= 0")
        if not 0.0 <= self.intrusion_probability <= 1.0:
            raise ValueError(
                f"SabTransitConfig: intrusion_probability = {self.intrusion_probability!r} "
                "must lie in [0, 1]"
            )
        b = tuple(float(v) for v in self.region_boundaries_nmi)
        if len(b) != 3:
            raise ValueError(
                f"SabTransitConfig: region_boundaries_nmi = {self.region_boundaries_nmi!r} "
                "must give the 3 boundaries between the 4 regions"
            )
        edges = (self.domain_along_nmi[0], *b, self.domain_along_nmi[1])
        for i in range(4):
            gap = edges[i + 1] - edges[i]
            minimum = self.transition_nmi if 0 < i < 3 else 0.5 * self.transition_nmi
            if gap < minimum:
                raise ValueError(
                    f"SabTransitConfig: region_boundaries_nmi = {b!r} leaves "
                    f"{REGION_NAMES[i]} {gap} nmi wide; with transition_nmi = "
                    f"{self.transition_nmi} it needs >= {minimum} nmi inside the domain"
                )
        object.__setattr__(self, "region_boundaries_nmi", b)
        for name in ("roughness_anchors", "extra_contacts", "watch_casts"):
            pairs = getattr(self, name)
            try:
                pairs = tuple((float(a), float(c)) for a, c in pairs)
            except (TypeError, ValueError):
                raise ValueError(
                    f"SabTransitConfig: {name} = {getattr(self, name)!r} must be a sequence "
                    "of (along-track nmi, cross-track m) pairs"
                ) from None
            for along, cross in pairs:
                if not (
                    self.domain_along_nmi[0] <= along <= self.domain_along_nmi[1]
                    and abs(cross) <= self.domain_cross_m
                ):
                    raise ValueError(
                        f"SabTransitConfig: {name} point ({along} nmi, {cross} m) lies outside "
                        f"the domain {self.domain_along_nmi} nmi x ±{self.domain_cross_m} m"
                    )
            object.__setattr__(self, name, pairs)


# ---------------------------------------------------------------------------
# the world
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class GulfStreamIntrusion:
    """A Gulf Stream intrusion: bottom water cooled by ``cooling_c`` (°C) times exp(-r²/radius²).

    Static over a mission (intrusions last days to weeks); salinity unchanged.
    """

    east_m: float
    north_m: float
    radius_m: float
    cooling_c: float

    def weight(self, east_m, north_m) -> np.ndarray:
        r2 = (np.asarray(east_m) - self.east_m) ** 2 + (np.asarray(north_m) - self.north_m) ** 2
        return np.exp(-r2 / self.radius_m**2)


@dataclass(frozen=True, kw_only=True, eq=False)
class SabTransitWorld(World):
    """The seed's South Atlantic Bight transit (see the module docstring for the mapping).

    Build it with :meth:`build`; the fields are the configuration and the
    draws, not meant to be filled by hand.

    Attributes
    ----------
    config : SabTransitConfig
    slope_centre_nmi : float
        Centre of the upper-slope logistic, solved for the calibration depth.
    roughness, mesoscale, internal_waves : WaveField
        Seabed roughness (m), mesoscale temperature anomaly (°C at the
        surface) and internal-wave displacement (m), frozen, drifting and
        oscillating fields.
    roughness_weights : numpy.ndarray, shape (n_anchors,)
        Conditioning weights C⁻¹ r of the roughness at the anchors.
    intrusion : GulfStreamIntrusion or None
        The Gulf Stream intrusion, if this world has one.
    depth_grid_m : numpy.ndarray
        The fixed node depths of every profile (m).
    """

    name = "sab-transit"

    config: SabTransitConfig
    slope_centre_nmi: float
    roughness: WaveField
    roughness_weights: np.ndarray
    mesoscale: WaveField
    internal_waves: WaveField
    intrusion: GulfStreamIntrusion | None
    depth_grid_m: np.ndarray
    _contacts: Contacts = field(repr=False)
    _casts: tuple[HistoricalCast, ...] = field(repr=False)
    _region_t: np.ndarray = field(repr=False)
    _region_s: np.ndarray = field(repr=False)

    # -- construction --------------------------------------------------------

    @classmethod
    def build(
        cls,
        rng: np.random.Generator,
        *,
        config: SabTransitConfig | None = None,
        **options,
    ) -> SabTransitWorld:
        """Draw a world.

        Parameters
        ----------
        rng : numpy.random.Generator
            The only source of randomness. Independent child streams are
            spawned for roughness, mesoscale, internal waves, the intrusion,
            contacts and casts, so changing, say, ``n_contacts`` leaves the
            water column and seabed of the same seed unchanged.
        config : SabTransitConfig, optional
            Base configuration (default: all defaults).
        **options
            Fields of :class:`SabTransitConfig` that override ``config``.

        Returns
        -------
        SabTransitWorld

        Raises
        ------
        TypeError
            On an option that is not a configuration field.
        ValueError
            On an invalid configuration, or if no slope centre matches the
            calibration depth.
        """
        base = SabTransitConfig() if config is None else config
        known = {f.name for f in dataclasses.fields(SabTransitConfig)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(
                f"SabTransitWorld.build: unknown option(s) {', '.join(unknown)}; "
                f"see SabTransitConfig"
            )
        cfg = dataclasses.replace(base, **options)
        r_rough, r_meso, r_iw, r_intr, r_contacts, r_casts = rng.spawn(6)

        centre = _solve_slope_centre(cfg)
        roughness = draw_wave_field(
            r_rough,
            n_modes=cfg.roughness_modes,
            rms=cfg.roughness_rms_m,
            wavelength_m=cfg.roughness_wavelength_m,
        )
        anchors = np.array(
            [(-a * NAUTICAL_MILE_M, c) for a, c in cfg.roughness_anchors], dtype=float
        ).reshape(-1, 2)
        weights = _conditioning_weights(roughness, anchors)
        mesoscale = draw_wave_field(
            r_meso,
            n_modes=cfg.mesoscale_modes,
            rms=cfg.mesoscale_rms_c,
            wavelength_m=cfg.mesoscale_wavelength_m,
            phase_speed_mps=cfg.mesoscale_phase_speed_mps,
        )
        internal_waves = draw_wave_field(
            r_iw,
            n_modes=cfg.internal_wave_modes,
            rms=cfg.internal_wave_rms_m,
            wavelength_m=cfg.internal_wave_wavelength_m,
            period_s=tuple(h * SECONDS_PER_HOUR for h in cfg.internal_wave_period_h),
        )
        intrusion = None
        if r_intr.random() < cfg.intrusion_probability and cfg.intrusion_cooling_c > 0.0:
            along = r_intr.uniform(*cfg.intrusion_span_nmi) * NAUTICAL_MILE_M
            intrusion = GulfStreamIntrusion(
                east_m=-along,
                north_m=float(r_intr.uniform(-0.5, 0.5) * cfg.intrusion_radius_m[0]),
                radius_m=float(r_intr.uniform(*cfg.intrusion_radius_m)),
                cooling_c=cfg.intrusion_cooling_c,
            )

        deepest = _deepest_seabed_m(cfg, centre, roughness, anchors, weights)
        grid = _default_depth_grid_m()
        bottom = max(250.0, deepest + cfg.depth_margin_m)
        n_keep = int(np.searchsorted(grid, bottom, side="left")) + 1
        if n_keep > grid.size:
            raise ValueError(
                f"SabTransitConfig: the deepest seabed in the domain, {deepest:.0f} m, is below "
                f"the deepest profile node available ({grid[-1]:.0f} m minus the margin)"
            )
        grid = grid[:n_keep].copy()
        grid.setflags(write=False)
        # The archetypes' T/S tabulated once on their nodes and the grid's; each
        # query interpolates them at its own (heaved) depths.
        z_all = np.unique(np.concatenate([REGIONS[n].depth_m for n in REGION_NAMES]))
        z_all = np.union1d(z_all, grid)
        region_t = np.array(
            [np.interp(z_all, REGIONS[n].depth_m, REGIONS[n].temperature_c) for n in REGION_NAMES]
        )
        region_s = np.array(
            [np.interp(z_all, REGIONS[n].depth_m, REGIONS[n].salinity_psu) for n in REGION_NAMES]
        )
        table_t = np.vstack([z_all, region_t])
        table_s = np.vstack([z_all, region_s])
        for table in (table_t, table_s):
            table.setflags(write=False)

        world = cls(
            config=cfg,
            slope_centre_nmi=centre,
            roughness=roughness,
            roughness_weights=weights,
            mesoscale=mesoscale,
            internal_waves=internal_waves,
            intrusion=intrusion,
            depth_grid_m=grid,
            _contacts=Contacts(contact_id=np.zeros(0), east_m=[], north_m=[], depth_m=[]),
            _casts=(),
            _region_t=table_t,
            _region_s=table_s,
        )
        object.__setattr__(world, "_contacts", world._draw_contacts(r_contacts))
        object.__setattr__(world, "_casts", world._draw_casts(r_casts))
        return world

    # -- frame ---------------------------------------------------------------

    @property
    def origin_latitude_deg(self) -> float:
        return self.config.latitude_deg

    @property
    def origin_longitude_deg(self) -> float:
        return self.config.start_longitude_deg

    @property
    def metres_per_degree_longitude(self) -> float:
        """Length of 1° of longitude on the track's parallel (m)."""
        return EARTH_RADIUS_M * math.radians(1.0) * math.cos(math.radians(self.config.latitude_deg))

    def along_track_m(self, east_m, north_m) -> np.ndarray:
        """Along-track distance s = -east (m) of points (the track runs west)."""
        shape = np.broadcast(np.asarray(east_m), np.asarray(north_m)).shape
        return np.broadcast_to(-np.asarray(east_m, dtype=float), shape).copy()

    def position_at(self, along_m, cross_m=0.0) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) in m of along-track distance ``along_m`` and offset ``cross_m`` (north)."""
        along, cross = np.broadcast_arrays(
            np.asarray(along_m, dtype=float), np.asarray(cross_m, dtype=float)
        )
        return -along, cross.copy()

    def longitude_at(self, along_m) -> np.ndarray:
        """Longitude (° E) at along-track distance ``along_m`` (m), equirectangular."""
        return self.config.start_longitude_deg - np.asarray(along_m, dtype=float) / (
            self.metres_per_degree_longitude
        )

    def _check_domain(self, east_m, north_m, what: str) -> None:
        along_nmi = -np.atleast_1d(np.asarray(east_m, dtype=float)) / NAUTICAL_MILE_M
        cross = np.atleast_1d(np.asarray(north_m, dtype=float))
        lo, hi = self.config.domain_along_nmi
        along_nmi, cross = np.broadcast_arrays(along_nmi, cross)
        bad = ~(
            (along_nmi >= lo) & (along_nmi <= hi) & (np.abs(cross) <= self.config.domain_cross_m)
        )
        if bad.any():
            i = int(np.flatnonzero(bad.ravel())[0])
            raise ValueError(
                f"{self.name}.{what}: point (east {-along_nmi.ravel()[i] * NAUTICAL_MILE_M:.1f} m, "
                f"north {cross.ravel()[i]:.1f} m) = {along_nmi.ravel()[i]:.3f} nmi along lies "
                f"outside the world's domain [{lo}, {hi}] nmi x ±{self.config.domain_cross_m} m"
            )

    # -- seabed --------------------------------------------------------------

    def _isobath_nmi(self, east_m, north_m) -> np.ndarray:
        skew = math.tan(math.radians(self.config.isobath_skew_deg))
        return (-np.asarray(east_m, dtype=float) + skew * np.asarray(north_m, dtype=float)) / (
            NAUTICAL_MILE_M
        )

    def smooth_seabed_depth_m(self, east_m, north_m) -> np.ndarray:
        """The seabed before roughness (m, positive down); broadcast, no domain check."""
        return _smooth_depth_m(
            self.config, self.slope_centre_nmi, self._isobath_nmi(east_m, north_m)
        )

    def roughness_m(self, east_m, north_m) -> np.ndarray:
        """The seabed roughness (m, positive down): the field conditioned at the anchors."""
        east, north = np.broadcast_arrays(
            np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float)
        )
        return _conditioned(self.roughness, self._anchors(), self.roughness_weights, east, north)

    def roughness_anchors_m(self) -> np.ndarray:
        """The points (east, north; m), shape (n, 2), where the roughness is made to vanish."""
        return self._anchors()

    def _anchors(self) -> np.ndarray:
        return np.array(
            [(-a * NAUTICAL_MILE_M, c) for a, c in self.config.roughness_anchors], dtype=float
        ).reshape(-1, 2)

    def seabed_depth_m(self, east_m, north_m) -> np.ndarray:
        """Seabed depth (m, positive down): smooth profile plus roughness; vectorized.

        Raises
        ------
        ValueError
            For a point outside the domain.
        """
        self._check_domain(east_m, north_m, "seabed_depth_m")
        return self._seabed_unchecked(east_m, north_m)

    def _seabed_unchecked(self, east_m, north_m) -> np.ndarray:
        return self.smooth_seabed_depth_m(east_m, north_m) + self.roughness_m(east_m, north_m)

    # -- water column --------------------------------------------------------

    def region_weights(self, along_m) -> np.ndarray:
        """Blend weights of R1..R4 at along-track distances (m); shape (..., 4), rows sum to 1."""
        s = np.asarray(along_m, dtype=float) / NAUTICAL_MILE_M
        w = self.config.transition_nmi
        u = [_smoothstep((s - b) / w + 0.5) for b in self.config.region_boundaries_nmi]
        return np.stack([1.0 - u[0], u[0] - u[1], u[1] - u[2], u[2]], axis=-1)

    def region(self, east_m, north_m) -> str:
        """R1-offshore, R2-gulf-stream, R3-shelf-break or R4-mid-shelf, by along-track position."""
        s = -float(east_m) / NAUTICAL_MILE_M
        return REGION_NAMES[int(np.searchsorted(self.config.region_boundaries_nmi, s, "right"))]

    def region_span_nmi(self, name: str) -> tuple[float, float]:
        """Along-track span (nmi) of a region, clipped to the transit [0, length]."""
        if name not in REGION_NAMES:
            raise ValueError(f"region name {name!r} is unknown; valid names: {REGION_NAMES}")
        i = REGION_NAMES.index(name)
        edges = (0.0, *self.config.region_boundaries_nmi, self.config.length_nmi)
        return float(edges[i]), float(edges[i + 1])

    def _temperature_salinity(
        self,
        east_m: float,
        north_m: float,
        *,
        displacement_m: float,
        meso_c: float,
        intrusion_c: float,
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """In-situ T (°C) and S (psu) on the depth grid, and the local seabed (m)."""
        cfg = self.config
        z = self.depth_grid_m
        seabed = float(self._seabed_unchecked(east_m, north_m))
        weights = self.region_weights(-east_m)
        # Internal waves heave the column: the water now at z came from
        # z - η g(z), g a first-mode-like shape that vanishes at the surface.
        h_iw = min(seabed, cfg.internal_wave_depth_m)
        shape = np.where(z < h_iw, np.sin(np.pi * np.minimum(z, h_iw) / h_iw), 0.0)
        # Below the seabed the column holds the seabed's T/S (constant).
        z_src = np.clip(np.minimum(z, seabed) - displacement_m * shape, 0.0, None)
        z_tab = self._region_t[0]
        t = np.zeros_like(z)
        s = np.zeros_like(z)
        for r in np.flatnonzero(weights > 0.0):
            t += weights[r] * np.interp(z_src, z_tab, self._region_t[r + 1])
            s += weights[r] * np.interp(z_src, z_tab, self._region_s[r + 1])
        zq = np.minimum(z, seabed)
        t += meso_c * np.exp(-zq / cfg.mesoscale_decay_m)
        if intrusion_c:
            d = cfg.intrusion_thickness_m
            t -= intrusion_c * _smoothstep((zq - (seabed - 1.5 * d)) / d)
        return t, s, seabed

    def _profile(self, east_m, north_m, t, s, label: str) -> SoundSpeedProfile:
        speed = sound_speed_teos10(
            self.depth_grid_m,
            t,
            s,
            latitude_deg=self.config.latitude_deg,
            longitude_deg=float(self.longitude_at(-east_m)),
        )
        return SoundSpeedProfile(depth_m=self.depth_grid_m, speed_mps=speed, source=label)

    def sound_speed_profile(self, east_m, north_m, time_s) -> SoundSpeedProfile:
        """The true local profile: blended region climatology plus this world's perturbations.

        T and S of the neighbouring archetypes are blended (not c), heaved by
        the internal waves, warmed or cooled by the mesoscale field and, under
        an intrusion, cooled near the bottom; sound speed by TEOS-10. Nodes
        are :meth:`truth_depth_grid_m`, from 0 m to at least
        ``depth_margin_m`` below the deepest seabed of the domain (T/S held
        constant below the local seabed).

        Parameters
        ----------
        east_m, north_m : float
            Position in the local frame (m).
        time_s : float
            Time since the mission start (s).

        Raises
        ------
        ValueError
            For a point outside the domain or a non-finite time.
        """
        east, north, time = float(east_m), float(north_m), float(time_s)
        if not np.isfinite(time):
            raise ValueError(f"{self.name}.sound_speed_profile: time_s = {time_s!r} is not finite")
        self._check_domain(east, north, "sound_speed_profile")
        intrusion_c = 0.0
        if self.intrusion is not None:
            intrusion_c = self.intrusion.cooling_c * float(self.intrusion.weight(east, north))
        t, s, _ = self._temperature_salinity(
            east,
            north,
            displacement_m=float(self.internal_waves(east, north, time)),
            meso_c=float(self.mesoscale(east, north, time)),
            intrusion_c=intrusion_c,
        )
        label = (
            f"{self.name} truth at {-east / NAUTICAL_MILE_M:.3f} nmi, {north:.0f} m, t={time:.0f} s"
        )
        return self._profile(east, north, t, s, label)

    def climatology_profile(self, east_m, north_m) -> SoundSpeedProfile:
        """The blended region climatology alone (no perturbations) at a point."""
        east, north = float(east_m), float(north_m)
        self._check_domain(east, north, "climatology_profile")
        t, s, _ = self._temperature_salinity(
            east, north, displacement_m=0.0, meso_c=0.0, intrusion_c=0.0
        )
        label = f"{self.name} climatology at {-east / NAUTICAL_MILE_M:.3f} nmi"
        return self._profile(east, north, t, s, label)

    def truth_depth_grid_m(self) -> np.ndarray:
        """The node depths (m) of every profile this world returns."""
        return self.depth_grid_m

    # -- contacts and casts --------------------------------------------------

    def contacts(self) -> Contacts:
        """Bottom contacts: ``extra_contacts`` first (ids 0..), then the seeded ones."""
        return self._contacts

    def historical_casts(self) -> list[HistoricalCast]:
        """``casts_per_region`` casts per region, grouped by region name, oldest first per group."""
        return list(self._casts)

    def _draw_contacts(self, rng: np.random.Generator) -> Contacts:
        cfg = self.config
        along = [a * NAUTICAL_MILE_M for a, _ in cfg.extra_contacts]
        cross = [c for _, c in cfg.extra_contacts]
        n = int(cfg.n_contacts)
        along.extend(rng.uniform(*cfg.contact_span_nmi, n) * NAUTICAL_MILE_M)
        cross.extend(rng.uniform(-1.0, 1.0, n) * cfg.contact_cross_track_m)
        east, north = self.position_at(np.array(along, dtype=float), np.array(cross, dtype=float))
        return Contacts(
            contact_id=np.arange(east.size),
            east_m=east,
            north_m=north,
            depth_m=self.seabed_depth_m(east, north) if east.size else np.zeros(0),
        )

    def _draw_casts(self, rng: np.random.Generator) -> tuple[HistoricalCast, ...]:
        cfg = self.config
        casts = []
        for name in REGION_NAMES:
            lo, hi = self.region_span_nmi(name)
            drawn = []
            for _ in range(int(cfg.casts_per_region)):
                along = rng.uniform(lo, hi) * NAUTICAL_MILE_M
                cross = rng.uniform(-1.0, 1.0) * cfg.cast_cross_track_m
                time = -rng.uniform(*cfg.cast_age_days) * SECONDS_PER_DAY
                # Independent draws from the marginals of the truth's
                # perturbations: the archive is another realisation.
                displacement = rng.normal(0.0, cfg.internal_wave_rms_m)
                meso = rng.normal(0.0, cfg.mesoscale_rms_c)
                intrusion = 0.0
                lo_i, hi_i = cfg.intrusion_span_nmi
                if (
                    lo_i <= along / NAUTICAL_MILE_M <= hi_i
                    and rng.random() < cfg.intrusion_probability
                ):
                    intrusion = cfg.intrusion_cooling_c * rng.uniform(0.5, 1.0)
                east, north = -along, cross
                t, s, _ = self._temperature_salinity(
                    east, north, displacement_m=displacement, meso_c=meso, intrusion_c=intrusion
                )
                label = f"{name} historical cast at {along / NAUTICAL_MILE_M:.2f} nmi"
                drawn.append(
                    HistoricalCast(
                        time_s=float(time),
                        east_m=float(east),
                        north_m=float(cross),
                        group=name,
                        profile=self._profile(east, north, t, s, label),
                    )
                )
            casts.extend(sorted(drawn, key=lambda c: c.time_s))
        for along_nmi, time_s in cfg.watch_casts:
            east, north = self.position_at(float(along_nmi) * NAUTICAL_MILE_M, 0.0)
            profile = self.sound_speed_profile(float(east), float(north), float(time_s))
            casts.append(
                HistoricalCast(
                    time_s=float(time_s),
                    east_m=float(east),
                    north_m=float(north),
                    group="watch",
                    profile=profile,
                )
            )
        return tuple(casts)


# ---------------------------------------------------------------------------
# bathymetry helpers
# ---------------------------------------------------------------------------


def _smooth_depth_m(cfg: SabTransitConfig, centre_nmi: float, s_nmi) -> np.ndarray:
    """Log-depth logistic between a linear plateau and a linear shelf (m, positive down).

    d(s) = d_p(s)^(1 - L) d_sh(s)^L with L = 1 / (1 + exp(-(s - s_c) / w)):
    monotone decreasing wherever d_p > d_sh > 0.
    """
    s = np.asarray(s_nmi, dtype=float)
    p0, p1 = _as_pair(cfg.plateau_depth_m)
    h0, h1 = _as_pair(cfg.shelf_depth_m)
    plateau = p0 + (p1 - p0) * s / cfg.plateau_end_nmi
    shelf = h0 + (h1 - h0) * (s - cfg.shelf_edge_nmi) / (cfg.length_nmi - cfg.shelf_edge_nmi)
    plateau = np.maximum(plateau, 1.0)
    shelf = np.maximum(shelf, 1.0)
    u = 1.0 / (1.0 + np.exp(-(s - centre_nmi) / cfg.slope_width_nmi))
    return np.exp((1.0 - u) * np.log(plateau) + u * np.log(shelf))


def _as_pair(value) -> tuple[float, float]:
    a, b = value
    return float(a), float(b)


def _solve_slope_centre(cfg: SabTransitConfig) -> float:
    target = cfg.calibration_depth_m

    def mismatch(centre: float) -> float:
        return float(_smooth_depth_m(cfg, centre, cfg.calibration_nmi)) - target

    lo, hi = cfg.calibration_nmi - 60.0, cfg.calibration_nmi + 60.0
    if mismatch(lo) * mismatch(hi) > 0.0:
        raise ValueError(
            f"SabTransitConfig: no slope centre puts the seabed at calibration_depth_m = "
            f"{target} m at calibration_nmi = {cfg.calibration_nmi}; the plateau and shelf "
            f"lines there give {mismatch(hi) + target:.1f} to {mismatch(lo) + target:.1f} m"
        )
    return float(brentq(mismatch, lo, hi, xtol=1e-12))


def _conditioning_weights(roughness: WaveField, anchors: np.ndarray) -> np.ndarray:
    """C⁻¹ r: the kriging weights that make the conditioned field vanish at the anchors."""
    if anchors.shape[0] == 0 or roughness.amplitude.size == 0:
        return np.zeros(anchors.shape[0])
    r = roughness(anchors[:, 0], anchors[:, 1])
    cov = roughness.covariance(
        anchors[:, 0][:, None] - anchors[:, 0][None, :],
        anchors[:, 1][:, None] - anchors[:, 1][None, :],
    )
    # Least squares with a cut-off keeps nearly coincident anchors solvable
    # and is exact for well separated ones.
    return np.linalg.lstsq(cov, r, rcond=1e-10)[0]


def _conditioned(field_: WaveField, anchors, weights, east, north) -> np.ndarray:
    value = field_(east, north)
    if weights.size:
        cov = field_.covariance(east[..., None] - anchors[:, 0], north[..., None] - anchors[:, 1])
        value = value - cov @ weights
    return value


def _deepest_seabed_m(cfg, centre, roughness, anchors, weights) -> float:
    """Upper bound of the seabed depth in the domain (m)."""
    skew = abs(math.tan(math.radians(cfg.isobath_skew_deg)))
    lo, hi = cfg.domain_along_nmi
    reach = skew * cfg.domain_cross_m / NAUTICAL_MILE_M
    s = np.linspace(lo - reach, hi + reach, 4001)
    smooth = float(np.max(_smooth_depth_m(cfg, centre, s)))
    bound = roughness.bound + roughness.rms**2 * float(np.sum(np.abs(weights)))
    return smooth + bound
