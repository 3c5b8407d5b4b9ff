"""What a simulated world must answer: water column, seabed, contacts, historical casts.

A world is the truth the simulator samples: the local sound speed profile
at any place and time, the seabed depth, the fixed bottom contacts, and the
historical casts an estimator may use as prior knowledge (they are not the
truth). Worlds draw all their randomness when they are built, from the
``numpy.random.Generator`` they are given, so every query afterwards is
deterministic. Trajectories, sensors and the mission log are elsewhere
(:mod:`graphslam.scenarios.trajectory`, :mod:`graphslam.scenarios.sensors`,
:mod:`graphslam.scenarios.simulate`); :class:`UniformWorld` is the simplest world, for
tests and toy studies.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from graphslam.acoustics import SoundSpeedProfile


@dataclass(frozen=True, kw_only=True, eq=False)
class Contacts:
    """Fixed bottom contacts (arrays of one length): ids and positions (m, local frame)."""

    contact_id: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.contact_id).size
        for name in ("contact_id", "east_m", "north_m", "depth_m"):
            arr = np.array(getattr(self, name), dtype=int if name == "contact_id" else float)
            arr = arr.reshape(-1)
            if arr.size != n:
                raise ValueError(f"Contacts: {name} has {arr.size} entries, expected {n}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.contact_id.size)


@dataclass(frozen=True, kw_only=True, eq=False)
class HistoricalCast:
    """A cast from an archive (not the truth): where, when, which EOF group, the profile."""

    time_s: float
    east_m: float
    north_m: float
    group: str
    profile: SoundSpeedProfile


class World(abc.ABC):
    """The interface every simulated world implements.

    Local level frame: x east, y north, z down (m), origin at
    (``origin_latitude_deg``, ``origin_longitude_deg``); times in seconds
    since the mission start.
    """

    name: str = "world"
    origin_latitude_deg: float = 0.0
    origin_longitude_deg: float = 0.0

    @abc.abstractmethod
    def sound_speed_profile(
        self, east_m: float, north_m: float, time_s: float
    ) -> SoundSpeedProfile:
        """The true local profile there and then, from the surface to below the local seabed."""

    @abc.abstractmethod
    def seabed_depth_m(self, east_m, north_m) -> np.ndarray:
        """Seabed depth (m, positive down) at each point (vectorized, broadcasting)."""

    @abc.abstractmethod
    def contacts(self) -> Contacts:
        """The fixed bottom contacts."""

    @abc.abstractmethod
    def historical_casts(self) -> list[HistoricalCast]:
        """The archive of casts an estimator may use (grouped by EOF group)."""

    @abc.abstractmethod
    def region(self, east_m: float, north_m: float) -> str:
        """Name of the acoustic region (EOF group) at a point."""

    def truth_depth_grid_m(self) -> np.ndarray:
        """Common depth grid on which the log stores the true profile at each ping."""
        return np.arange(0.0, 1001.0, 5.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class UniformWorld(World):
    """One horizontally uniform, constant-in-time water column over a flat seabed.

    For tests and toy studies. ``casts`` defaults to the true profile itself
    (group "uniform").
    """

    profile: SoundSpeedProfile
    seabed_m: float
    contact_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    casts: tuple[HistoricalCast, ...] = ()
    name: str = "uniform"
    origin_latitude_deg: float = 32.8
    origin_longitude_deg: float = -78.9

    def __post_init__(self) -> None:
        self.profile.check_covers(self.seabed_m, what="UniformWorld: seabed")
        pos = np.array(self.contact_positions, dtype=float).reshape(-1, 2)
        object.__setattr__(self, "contact_positions", pos)

    def sound_speed_profile(self, east_m, north_m, time_s) -> SoundSpeedProfile:
        return self.profile

    def seabed_depth_m(self, east_m, north_m) -> np.ndarray:
        shape = np.broadcast(np.asarray(east_m), np.asarray(north_m)).shape
        return np.full(shape, float(self.seabed_m))

    def contacts(self) -> Contacts:
        n = self.contact_positions.shape[0]
        return Contacts(
            contact_id=np.arange(n),
            east_m=self.contact_positions[:, 0],
            north_m=self.contact_positions[:, 1],
            depth_m=np.full(n, self.seabed_m),
        )

    def historical_casts(self) -> list[HistoricalCast]:
        if self.casts:
            return list(self.casts)
        return [
            HistoricalCast(
                time_s=0.0, east_m=0.0, north_m=0.0, group="uniform", profile=self.profile
            )
        ]

    def region(self, east_m, north_m) -> str:
        return "uniform"

    def truth_depth_grid_m(self) -> np.ndarray:
        return np.asarray(self.profile.depth_m)
