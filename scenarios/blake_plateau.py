"""A survey world on real data: NOAA Coastal Relief Model seabed and a real August XCTD cast.

The seabed is the NOAA Coastal Relief Model 3 arc-second grid of a
0.2° x 0.2° box of the Blake Plateau east of Georgia (29.40-29.60° N,
79.90-79.70° W, 622-771 m deep, packaged in ``scenarios/data/``, see the
README there); the water column is the Sippican XCTD-1 cast
``C3_00011.EDF`` of 2015-08-01, Gulf Stream / Sargasso water (taken at
37.5° N 70.9° W, so not co-located: it stands in for the Gulf Stream water
over the plateau). :class:`BlakePlateauWorld` puts seeded bottom contacts on
that seabed and offers the XCTD (thinned and, if wanted, heaved by seeded
internal waves) as the truth, with a few independently perturbed copies as
historical casts. Reading the grid is :mod:`graphslam.scenarios.grids`, the cast
:func:`graphslam.acoustics.read_cast`; trajectories, sensors and logs are
elsewhere.

Frame: origin at the grid centre (29.50° N, 79.80° W), x east, y north, by
an equirectangular projection on a sphere of radius 6371.0088 km with the
scale of the centre's parallel. Over the ±11 km of the box the scale of a
degree of longitude changes by ±0.1 % with latitude, so grid-relative
positions are off by at most ≈ 10 m at the corners; interpolation is done
in degrees, so the seabed at a grid node is exact whatever the projection.

Examples
--------
>>> import numpy as np
>>> world = BlakePlateauWorld.build(np.random.default_rng(0))
>>> float(world.seabed_depth_m(0.0, 0.0)) > 600.0
True
>>> world.region(0.0, 0.0), len(world.contacts())
('blake-plateau', 12)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from graphslam.acoustics.casts import Cast, read_cast
from graphslam.acoustics.ssp import SoundSpeedProfile, sound_speed_teos10
from graphslam.scenarios.grids import AsciiGrid, read_ascii_grid
from graphslam.scenarios.transit import (
    EARTH_RADIUS_M,
    SECONDS_PER_DAY,
    SECONDS_PER_HOUR,
    WaveField,
    draw_wave_field,
)
from graphslam.scenarios.world import Contacts, HistoricalCast, World

__all__ = ["GROUP", "BlakePlateauConfig", "BlakePlateauWorld", "thin_cast"]

GROUP = "blake-plateau"
"""The region / EOF group name of every point and cast of this world."""

GRID_FILE = "crm_blake_plateau_29.4N_79.9W.asc"
CAST_FILE = "C3_00011.EDF"


def _data_path(name: str) -> Path:
    return Path(str(resources.files("graphslam.scenarios").joinpath("data", name)))


def _profile_depth_grid_m(bottom_m: float) -> np.ndarray:
    """Nodes every 5 m to 100 m, 10 m to 300 m, 25 m to 600 m, then 50 m, to ``bottom_m``."""
    grid = np.concatenate(
        [
            np.arange(0.0, 100.0, 5.0),
            np.arange(100.0, 300.0, 10.0),
            np.arange(300.0, 600.0, 25.0),
            np.arange(600.0, max(bottom_m, 600.0) + 50.0, 50.0),
        ]
    )
    return grid[: int(np.searchsorted(grid, bottom_m - 1e-9)) + 1]


def thin_cast(cast: Cast, depth_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, temperature and salinity of a cast averaged onto coarser nodes.

    Each node gets the mean of the cast's samples in its cell (half-way to
    the neighbouring nodes), which keeps the profile's shape and removes
    sample noise; a cell without samples takes the linear interpolation
    (held constant above the first sample). Below the cast's last sample
    T and S are held constant and the speed follows TEOS-10's pressure
    dependence at that T/S.

    Parameters
    ----------
    cast : Cast
        Must carry temperature and salinity.
    depth_m : array_like, shape (n,)
        Node depths (m), strictly increasing.

    Returns
    -------
    speed_mps, temperature_c, salinity_psu : numpy.ndarray, shape (n,)

    Raises
    ------
    ValueError
        If the cast has no temperature or salinity.
    """
    if cast.temperature_c is None or cast.salinity_psu is None:
        raise ValueError(f"thin_cast: cast {cast.source} has no measured temperature and salinity")
    z = np.asarray(depth_m, dtype=float)
    raw_z = cast.profile.depth_m
    columns = (cast.profile.speed_mps, cast.temperature_c, cast.salinity_psu)
    edges = np.concatenate([[-np.inf], 0.5 * (z[1:] + z[:-1]), [np.inf]])
    lo = np.searchsorted(raw_z, edges[:-1], side="left")
    hi = np.searchsorted(raw_z, edges[1:], side="left")
    count = hi - lo
    out = []
    for values in columns:
        csum = np.concatenate([[0.0], np.cumsum(values)])
        mean = np.divide(csum[hi] - csum[lo], count, out=np.full(z.size, np.nan), where=count > 0)
        out.append(np.where(count > 0, mean, np.interp(z, raw_z, values)))
    speed, temperature, salinity = out
    below = z > raw_z[-1]
    if below.any():
        lat = cast.latitude_deg if cast.latitude_deg is not None else 0.0
        lon = cast.longitude_deg if cast.longitude_deg is not None else 0.0
        t_last, s_last = cast.temperature_c[-1], cast.salinity_psu[-1]
        ref = sound_speed_teos10(raw_z[-1], t_last, s_last, latitude_deg=lat, longitude_deg=lon)
        deep = sound_speed_teos10(z[below], t_last, s_last, latitude_deg=lat, longitude_deg=lon)
        speed[below] = cast.profile.speed_mps[-1] + deep - ref
        temperature[below] = t_last
        salinity[below] = s_last
    return speed, temperature, salinity


@dataclass(frozen=True, kw_only=True)
class BlakePlateauConfig:
    """Options of a :class:`BlakePlateauWorld`; the defaults give the packaged real data.

    Parameters
    ----------
    grid_path, cast_path : str, optional
        ESRI ASCII seabed grid (elevation, m, negative down) and XCTD file;
        default: the packaged CRM grid and ``C3_00011.EDF``.
    n_contacts : int, default 12
        Seeded bottom contacts, uniform over the grid less ``contact_margin_m``.
    contact_margin_m : float, default 1000.0
    extra_contacts : tuple of (east m, north m), default ()
        Contacts placed on request (ids 0, 1, ... before the seeded ones).
    n_perturbed_casts : int, default 4
        Historical casts besides the XCTD itself.
    cast_displacement_rms_m : float, default 5.0
        Vertical heave (m) of each perturbed cast (shape sin(π z / H)).
    cast_temperature_rms_c : float, default 0.5
        Temperature anomaly (°C at the surface, e-folding over
        ``cast_temperature_decay_m``) of each perturbed cast.
    cast_temperature_decay_m : float, default 250.0
    cast_age_days : (float, float), default (1.0, 30.0)
        Perturbed casts were taken this many days before the mission.
    internal_wave_rms_m : float, default 0.0
        Internal-wave heave of the truth (m); 0 keeps it constant in time.
    internal_wave_wavelength_m : (float, float), default (1000.0, 10000.0)
    internal_wave_period_h : (float, float), default (1.0, 12.42)
    internal_wave_modes : int, default 16
    heave_depth_m : float, default 1000.0
        Heave shape sin(π z / H) over H = min(seabed, this), zero below.
    depth_margin_m : float, default 100.0
        The profile reaches at least this far below the deepest seabed.
    """

    grid_path: str | None = None
    cast_path: str | None = None
    n_contacts: int = 12
    contact_margin_m: float = 1000.0
    extra_contacts: tuple[tuple[float, float], ...] = ()
    n_perturbed_casts: int = 4
    cast_displacement_rms_m: float = 5.0
    cast_temperature_rms_c: float = 0.5
    cast_temperature_decay_m: float = 250.0
    cast_age_days: tuple[float, float] = (1.0, 30.0)
    internal_wave_rms_m: float = 0.0
    internal_wave_wavelength_m: tuple[float, float] = (1000.0, 10000.0)
    internal_wave_period_h: tuple[float, float] = (1.0, 12.42)
    internal_wave_modes: int = 16
    heave_depth_m: float = 1000.0
    depth_margin_m: float = 100.0

    def __post_init__(self) -> None:
        for name in ("n_contacts", "n_perturbed_casts", "internal_wave_modes"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 0:
                raise ValueError(f"BlakePlateauConfig: {name} = {value!r} must be an integer >= 0")
        for name in (
            "contact_margin_m",
            "cast_displacement_rms_m",
            "cast_temperature_rms_c",
            "internal_wave_rms_m",
        ):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"BlakePlateauConfig: {name} = {value!r} must be >= 0")
        for name in ("cast_temperature_decay_m", "heave_depth_m", "depth_margin_m"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"BlakePlateauConfig: {name} = {value!r} must be > 0")
        for name in ("cast_age_days", "internal_wave_wavelength_m", "internal_wave_period_h"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi):
                raise ValueError(
                    f"BlakePlateauConfig: {name} = {getattr(self, name)!r} must be "
                    "(low, high) with 0 <= low <= high"
                )
        try:
            pairs = tuple((float(e), float(n)) for e, n in self.extra_contacts)
        except (TypeError, ValueError):
            raise ValueError(
                f"BlakePlateauConfig: extra_contacts = {self.extra_contacts!r} must be a "
                "sequence of (east m, north m) pairs"
            ) from None
        object.__setattr__(self, "extra_contacts", pairs)


@dataclass(frozen=True, kw_only=True, eq=False)
class BlakePlateauWorld(World):
    """Real seabed (CRM grid) and real water column (XCTD) with seeded contacts and casts.

    Build it with :meth:`build`.

    Attributes
    ----------
    config : BlakePlateauConfig
    grid : AsciiGrid
        The seabed grid (elevation, m, negative down; degrees).
    cast : Cast
        The XCTD as read.
    depth_grid_m, speed_mps, temperature_c, salinity_psu : numpy.ndarray
        The thinned cast on its nodes (m, m/s, °C, psu).
    internal_waves : WaveField
        Heave of the truth (m); the zero field by default.
    """

    name = GROUP

    config: BlakePlateauConfig
    grid: AsciiGrid
    cast: Cast
    depth_grid_m: np.ndarray
    speed_mps: np.ndarray
    temperature_c: np.ndarray
    salinity_psu: np.ndarray
    internal_waves: WaveField
    _contacts: Contacts = field(repr=False)
    _casts: tuple[HistoricalCast, ...] = field(repr=False)

    @classmethod
    def build(
        cls, rng: np.random.Generator, *, config: BlakePlateauConfig | None = None, **options
    ) -> BlakePlateauWorld:
        """Read the data and draw the contacts, casts and (optional) internal waves.

        Parameters
        ----------
        rng : numpy.random.Generator
            The only source of randomness (child streams are spawned for
            internal waves, contacts and casts).
        config : BlakePlateauConfig, optional
        **options
            Fields of :class:`BlakePlateauConfig` overriding ``config``.

        Raises
        ------
        TypeError
            On an option that is not a configuration field.
        ValueError
            On an invalid configuration or unreadable data file.
        """
        base = BlakePlateauConfig() if config is None else config
        known = {f.name for f in dataclasses.fields(BlakePlateauConfig)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(
                f"BlakePlateauWorld.build: unknown option(s) {', '.join(unknown)}; "
                "see BlakePlateauConfig"
            )
        cfg = dataclasses.replace(base, **options)
        r_iw, r_contacts, r_casts = rng.spawn(3)

        grid = read_ascii_grid(cfg.grid_path or _data_path(GRID_FILE))
        casts = read_cast(cfg.cast_path or _data_path(CAST_FILE))
        if len(casts) != 1:
            raise ValueError(
                f"BlakePlateauWorld: cast file {casts[0].source if casts else cfg.cast_path} "
                f"holds {len(casts)} casts, expected 1"
            )
        cast = casts[0]
        deepest = float(-np.nanmin(grid.values))
        z = _profile_depth_grid_m(deepest + cfg.depth_margin_m)
        speed, temperature, salinity = thin_cast(cast, z)
        for arr in (z, speed, temperature, salinity):
            arr.setflags(write=False)
        internal_waves = draw_wave_field(
            r_iw,
            n_modes=cfg.internal_wave_modes,
            rms=cfg.internal_wave_rms_m,
            wavelength_m=cfg.internal_wave_wavelength_m,
            period_s=tuple(h * SECONDS_PER_HOUR for h in cfg.internal_wave_period_h),
        )
        world = cls(
            config=cfg,
            grid=grid,
            cast=cast,
            depth_grid_m=z,
            speed_mps=speed,
            temperature_c=temperature,
            salinity_psu=salinity,
            internal_waves=internal_waves,
            _contacts=Contacts(contact_id=np.zeros(0), east_m=[], north_m=[], depth_m=[]),
            _casts=(),
        )
        object.__setattr__(world, "_contacts", world._draw_contacts(r_contacts))
        object.__setattr__(world, "_casts", world._draw_casts(r_casts))
        return world

    # -- frame ---------------------------------------------------------------

    @property
    def origin_latitude_deg(self) -> float:
        x_min, x_max, y_min, y_max = self.grid.extent
        return 0.5 * (y_min + y_max)

    @property
    def origin_longitude_deg(self) -> float:
        x_min, x_max, y_min, y_max = self.grid.extent
        return 0.5 * (x_min + x_max)

    @property
    def _metres_per_degree(self) -> tuple[float, float]:
        north = EARTH_RADIUS_M * math.radians(1.0)
        return north * math.cos(math.radians(self.origin_latitude_deg)), north

    def local_from_geographic(self, latitude_deg, longitude_deg) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) in m of geographic positions (° N, ° E)."""
        kx, ky = self._metres_per_degree
        east = (np.asarray(longitude_deg, dtype=float) - self.origin_longitude_deg) * kx
        north = (np.asarray(latitude_deg, dtype=float) - self.origin_latitude_deg) * ky
        return east, north

    def geographic_from_local(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """(latitude, longitude) in degrees of local positions (m)."""
        kx, ky = self._metres_per_degree
        lat = self.origin_latitude_deg + np.asarray(north_m, dtype=float) / ky
        lon = self.origin_longitude_deg + np.asarray(east_m, dtype=float) / kx
        return lat, lon

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(east_min, east_max, north_min, north_max) of the grid's nodes (m)."""
        x_min, x_max, y_min, y_max = self.grid.extent
        e0, n0 = self.local_from_geographic(y_min, x_min)
        e1, n1 = self.local_from_geographic(y_max, x_max)
        return float(e0), float(e1), float(n0), float(n1)

    # -- World ---------------------------------------------------------------

    def seabed_depth_m(self, east_m, north_m) -> np.ndarray:
        """Seabed depth (m, positive down), bilinear in the CRM grid; vectorized.

        Raises
        ------
        ValueError
            For a point outside the grid.
        """
        lat, lon = self.geographic_from_local(east_m, north_m)
        try:
            return -self.grid.interpolate(lon, lat)
        except ValueError as err:
            e0, e1, n0, n1 = self.extent_m
            raise ValueError(
                f"{self.name}.seabed_depth_m: a point lies outside the grid, east "
                f"[{e0:.1f}, {e1:.1f}] m x north [{n0:.1f}, {n1:.1f}] m ({err})"
            ) from None

    def _heaved_speed(self, displacement_m: float, anomaly_c, seabed_m: float) -> np.ndarray:
        """The thinned cast heaved by ``displacement_m`` and warmed by ``anomaly_c``.

        The TEOS-10 change of speed from the T/S change is added to the
        cast's own speeds, so no perturbation gives back the cast exactly.
        """
        z = self.depth_grid_m
        h = min(seabed_m, self.config.heave_depth_m)
        shape = np.where(z < h, np.sin(np.pi * np.minimum(z, h) / h), 0.0)
        z_src = np.clip(z - displacement_m * shape, 0.0, z[-1])
        t = np.interp(z_src, z, self.temperature_c) + anomaly_c
        s = np.interp(z_src, z, self.salinity_psu)
        kwargs = {
            "latitude_deg": self.origin_latitude_deg,
            "longitude_deg": self.origin_longitude_deg,
        }
        new = sound_speed_teos10(z, t, s, **kwargs)
        old = sound_speed_teos10(z, self.temperature_c, self.salinity_psu, **kwargs)
        return self.speed_mps + new - old

    def sound_speed_profile(self, east_m, north_m, time_s) -> SoundSpeedProfile:
        """The thinned XCTD, heaved by the internal waves if ``internal_wave_rms_m`` > 0.

        Raises
        ------
        ValueError
            For a point outside the grid.
        """
        east, north, time = float(east_m), float(north_m), float(time_s)
        seabed = float(self.seabed_depth_m(east, north))
        if self.internal_waves.amplitude.size == 0:
            return SoundSpeedProfile(
                depth_m=self.depth_grid_m, speed_mps=self.speed_mps, source=self.cast.source
            )
        displacement = float(self.internal_waves(east, north, time))
        return SoundSpeedProfile(
            depth_m=self.depth_grid_m,
            speed_mps=self._heaved_speed(displacement, 0.0, seabed),
            source=f"{self.cast.source} heaved {displacement:+.2f} m",
        )

    def contacts(self) -> Contacts:
        """Bottom contacts on the seabed: ``extra_contacts`` first, then the seeded ones."""
        return self._contacts

    def historical_casts(self) -> list[HistoricalCast]:
        """The XCTD (t = 0, grid centre) then ``n_perturbed_casts`` perturbed copies."""
        return list(self._casts)

    def region(self, east_m, north_m) -> str:
        return GROUP

    def truth_depth_grid_m(self) -> np.ndarray:
        return self.depth_grid_m

    # -- draws ---------------------------------------------------------------

    def _uniform_points(self, rng: np.random.Generator, n: int, margin_m: float):
        e0, e1, n0, n1 = self.extent_m
        m = min(margin_m, 0.49 * (e1 - e0), 0.49 * (n1 - n0))
        return rng.uniform(e0 + m, e1 - m, n), rng.uniform(n0 + m, n1 - m, n)

    def _draw_contacts(self, rng: np.random.Generator) -> Contacts:
        cfg = self.config
        east_s, north_s = self._uniform_points(rng, int(cfg.n_contacts), cfg.contact_margin_m)
        east = np.concatenate([[e for e, _ in cfg.extra_contacts], east_s])
        north = np.concatenate([[n for _, n in cfg.extra_contacts], north_s])
        return Contacts(
            contact_id=np.arange(east.size),
            east_m=east,
            north_m=north,
            depth_m=self.seabed_depth_m(east, north) if east.size else np.zeros(0),
        )

    def _draw_casts(self, rng: np.random.Generator) -> tuple[HistoricalCast, ...]:
        cfg = self.config
        casts = [
            HistoricalCast(
                time_s=0.0,
                east_m=0.0,
                north_m=0.0,
                group=GROUP,
                profile=SoundSpeedProfile(
                    depth_m=self.depth_grid_m, speed_mps=self.speed_mps, source=self.cast.source
                ),
            )
        ]
        n = int(cfg.n_perturbed_casts)
        east, north = self._uniform_points(rng, n, 0.0)
        for k in range(n):
            time = -rng.uniform(*cfg.cast_age_days) * SECONDS_PER_DAY
            displacement = rng.normal(0.0, cfg.cast_displacement_rms_m)
            anomaly = rng.normal(0.0, cfg.cast_temperature_rms_c) * np.exp(
                -self.depth_grid_m / cfg.cast_temperature_decay_m
            )
            seabed = float(self.seabed_depth_m(east[k], north[k]))
            casts.append(
                HistoricalCast(
                    time_s=float(time),
                    east_m=float(east[k]),
                    north_m=float(north[k]),
                    group=GROUP,
                    profile=SoundSpeedProfile(
                        depth_m=self.depth_grid_m,
                        speed_mps=self._heaved_speed(displacement, anomaly, seabed),
                        source=f"{self.cast.source} perturbed copy {k + 1}",
                    ),
                )
            )
        return tuple(casts)
