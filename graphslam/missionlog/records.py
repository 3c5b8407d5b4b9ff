"""The mission log's tables as plain records: what every estimator reads.

A mission log is the seam of the system (DESIGN.md, Data flow): the
simulator writes it, real recorded data is converted into it, and every
estimator reads only it. This module defines its content as frozen
dataclasses of 1-D numpy columns, one class per table, each column with its
unit; truth lives in :class:`Truth`, a separate part that estimators never
receive (:meth:`MissionLog.without_truth`). Storage on disk is
:mod:`graphslam.missionlog.io`'s business; physics is nobody's here.

Frames and units: local level frame with x east, y north, z down (m),
origin at ``meta["origin_latitude_deg"]``, ``meta["origin_longitude_deg"]``;
times in seconds since the mission start ``meta["start_time_utc"]``;
angles in radians, heading from north clockwise, elevation positive up,
bearing relative to the vehicle heading (positive clockwise, to starboard);
FLS travel times two-way. Format 1.1: FLS angles in the sonar frame,
measured at receive (ping time + two-way time), the sonar's mounting in
``sensors["fls"]``, the attitude in the INS table; format 1.0: a level,
static sonar at the reference point (docs/mission_log.md, Frames).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import ClassVar

import numpy as np

FORMAT_NAME = "graphslam-mission-log"
FORMAT_VERSION = "1.1"
#: Every version this code reads and writes, oldest first (docs/mission_log.md, Versioning).
KNOWN_VERSIONS = ("1.0", "1.1")


def version_tuple(version: str) -> tuple[int, int]:
    """``"1.1"`` -> ``(1, 1)``."""
    major, minor = str(version).split(".")
    return int(major), int(minor)


@dataclass(frozen=True, eq=False)
class Table:
    """Base of every table: equal-length 1-D columns with declared units.

    Subclasses list ``COLUMNS``: name -> (unit, numpy dtype kind). Columns
    are stored as read-only arrays. ``len(table)`` is the number of rows.
    """

    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {}
    NAME: ClassVar[str] = ""

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):
            unit, kind = self.COLUMNS[f.name]
            dtype = {"f": np.float64, "i": np.int64, "U": np.str_}[kind]
            arr = np.array(getattr(self, f.name), dtype=dtype).reshape(-1)
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise ValueError(
                    f"table '{self.NAME}': column '{f.name}' has {arr.size} rows, "
                    f"expected {n} like the columns before it"
                )
            arr.setflags(write=False)
            object.__setattr__(self, f.name, arr)

    def __len__(self) -> int:
        first = fields(self)[0].name
        return int(getattr(self, first).size)

    def columns(self) -> dict[str, np.ndarray]:
        """The columns by name, in declaration order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def empty(cls):
        return cls(**{name: [] for name in cls.COLUMNS})

    def select(self, mask):
        """Rows where ``mask`` is True (or the given indices), as a new table."""
        return type(self)(**{k: v[mask] for k, v in self.columns().items()})


# -- measurement tables (what estimators read) ------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class InsTable(Table):
    """INS dead-reckoning output: velocity in the local level frame and attitude.

    The measured velocity includes the INS velocity bias β (the drift that
    the estimators must find); it is what a DR integrator would integrate.
    """

    NAME: ClassVar[str] = "ins"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "time_s": ("s", "f"),
        "velocity_east_mps": ("m s-1", "f"),
        "velocity_north_mps": ("m s-1", "f"),
        "velocity_down_mps": ("m s-1", "f"),
        "heading_rad": ("rad", "f"),
        "pitch_rad": ("rad", "f"),
        "roll_rad": ("rad", "f"),
    }
    time_s: np.ndarray
    velocity_east_mps: np.ndarray
    velocity_north_mps: np.ndarray
    velocity_down_mps: np.ndarray
    heading_rad: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class DepthTable(Table):
    """Pressure-derived depth of the sonar array (m, positive down)."""

    NAME: ClassVar[str] = "depth"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {"time_s": ("s", "f"), "depth_m": ("m", "f")}
    time_s: np.ndarray
    depth_m: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class VelocimeterTable(Table):
    """Sound speed measured at the array (m/s)."""

    NAME: ClassVar[str] = "velocimeter"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "time_s": ("s", "f"),
        "speed_mps": ("m s-1", "f"),
    }
    time_s: np.ndarray
    speed_mps: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class NavFixTable(Table):
    """Position fixes (GPS at the surface, or other absolute fixes) with 1σ."""

    NAME: ClassVar[str] = "navfix"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "time_s": ("s", "f"),
        "east_m": ("m", "f"),
        "north_m": ("m", "f"),
        "sigma_m": ("m", "f"),
    }
    time_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    sigma_m: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class PingTable(Table):
    """One row per FLS ping: the transmit time."""

    NAME: ClassVar[str] = "pings"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {"time_s": ("s", "f")}
    time_s: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class DetectionTable(Table):
    """FLS detections of bottom contacts: one row per arrival.

    ``detection_id`` is the sonar's own track label when it has one (the
    same id on every ping for the same object), else -1. Each resolved
    eigenray of one contact is a separate arrival (multipath).
    """

    NAME: ClassVar[str] = "detections"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "ping_index": ("1", "i"),
        "two_way_time_s": ("s", "f"),
        "elevation_rad": ("rad", "f"),
        "bearing_rad": ("rad", "f"),
        "sigma_time_s": ("s", "f"),
        "sigma_elevation_rad": ("rad", "f"),
        "sigma_bearing_rad": ("rad", "f"),
        "detection_id": ("1", "i"),
    }
    ping_index: np.ndarray
    two_way_time_s: np.ndarray
    elevation_rad: np.ndarray
    bearing_rad: np.ndarray
    sigma_time_s: np.ndarray
    sigma_elevation_rad: np.ndarray
    sigma_bearing_rad: np.ndarray
    detection_id: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class FanTable(Table):
    """The sonar's single-ping bathymetry: one row per bottom cell of each ping."""

    NAME: ClassVar[str] = "fan"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "ping_index": ("1", "i"),
        "two_way_time_s": ("s", "f"),
        "elevation_rad": ("rad", "f"),
        "bearing_rad": ("rad", "f"),
    }
    ping_index: np.ndarray
    two_way_time_s: np.ndarray
    elevation_rad: np.ndarray
    bearing_rad: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class CastTable(Table):
    """Historical sound speed casts, one row per cast; their nodes are in :class:`CastNodeTable`.

    ``group`` names the EOF group (the acoustic region) the cast belongs to.
    """

    NAME: ClassVar[str] = "casts"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "time_s": ("s", "f"),
        "east_m": ("m", "f"),
        "north_m": ("m", "f"),
        "group": ("", "U"),
    }
    time_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    group: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class CastNodeTable(Table):
    """Nodes of every cast: (cast_index, depth, speed), depths increasing within a cast."""

    NAME: ClassVar[str] = "cast_nodes"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "cast_index": ("1", "i"),
        "depth_m": ("m", "f"),
        "speed_mps": ("m s-1", "f"),
    }
    cast_index: np.ndarray
    depth_m: np.ndarray
    speed_mps: np.ndarray


# -- truth (never given to an estimator) --------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class TrackTruth(Table):
    NAME: ClassVar[str] = "truth/track"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "time_s": ("s", "f"),
        "east_m": ("m", "f"),
        "north_m": ("m", "f"),
        "depth_m": ("m", "f"),
        "heading_rad": ("rad", "f"),
        "bias_east_mps": ("m s-1", "f"),
        "bias_north_mps": ("m s-1", "f"),
    }
    time_s: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray
    heading_rad: np.ndarray
    bias_east_mps: np.ndarray
    bias_north_mps: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class ContactTruth(Table):
    NAME: ClassVar[str] = "truth/contacts"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "contact_id": ("1", "i"),
        "east_m": ("m", "f"),
        "north_m": ("m", "f"),
        "depth_m": ("m", "f"),
    }
    contact_id: np.ndarray
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class AssociationTruth(Table):
    """For each detection row: the contact it came from (-1: false alarm) and its branch."""

    NAME: ClassVar[str] = "truth/association"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "contact_id": ("1", "i"),
        "branch": ("", "U"),
    }
    contact_id: np.ndarray
    branch: np.ndarray


@dataclass(frozen=True, kw_only=True, eq=False)
class Truth:
    """What really happened: track and bias, contacts, SSP at each ping, association.

    ``ssp_speed_mps[k]`` is the true local profile at ping k on the common
    grid ``ssp_depth_m``; ``fan_depth_m[i]`` the true seabed depth of fan
    cell i (for chart error metrics).
    """

    track: TrackTruth
    contacts: ContactTruth
    association: AssociationTruth
    ssp_depth_m: np.ndarray
    ssp_speed_mps: np.ndarray  # (n_pings, n_depths)
    fan_east_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fan_north_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fan_depth_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        for name in ("ssp_depth_m", "ssp_speed_mps", "fan_east_m", "fan_north_m", "fan_depth_m"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.ssp_speed_mps.ndim != 2 or self.ssp_speed_mps.shape[1] != self.ssp_depth_m.size:
            raise ValueError(
                f"truth: ssp_speed_mps has shape {self.ssp_speed_mps.shape}, expected "
                f"(n_pings, {self.ssp_depth_m.size})"
            )


# -- the whole log --------------------------------------------------------------


MEASUREMENT_TABLES: dict[str, type[Table]] = {
    "ins": InsTable,
    "depth": DepthTable,
    "velocimeter": VelocimeterTable,
    "navfix": NavFixTable,
    "pings": PingTable,
    "detections": DetectionTable,
    "fan": FanTable,
    "casts": CastTable,
    "cast_nodes": CastNodeTable,
}


def _frozen_mapping(value) -> Mapping:
    return MappingProxyType(
        {k: (_frozen_mapping(v) if isinstance(v, Mapping) else v) for k, v in dict(value).items()}
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class MissionLog:
    """Everything recorded on a mission, plus (optionally) the truth.

    Attributes
    ----------
    meta : Mapping[str, str | float | int]
        Mission metadata: ``origin_latitude_deg``, ``origin_longitude_deg``,
        ``start_time_utc`` (ISO 8601), ``scenario``, ``seed``, ``description``.
    sensors : Mapping[str, Mapping[str, float | str]]
        Sensor metadata by sensor ("fls", "ins", "depth", "velocimeter",
        "navfix"): noise figures and settings, SI units, keys with units.
    ins, depth, velocimeter, navfix, pings, detections, fan, casts, cast_nodes
        The measurement tables.
    truth : Truth or None
        Only in simulated logs; estimators get ``log.without_truth()``.
    format_version : str
        What the tables mean (:data:`KNOWN_VERSIONS`; default the current,
        :data:`FORMAT_VERSION`): a log read from a 1.0 file keeps "1.0", so
        that its angles and times are read as 1.0 defined them, and is
        written back as 1.0.
    """

    meta: Mapping
    sensors: Mapping
    ins: InsTable
    depth: DepthTable
    velocimeter: VelocimeterTable
    navfix: NavFixTable
    pings: PingTable
    detections: DetectionTable
    fan: FanTable
    casts: CastTable
    cast_nodes: CastNodeTable
    truth: Truth | None = None
    format_version: str = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.format_version not in KNOWN_VERSIONS:
            raise ValueError(
                f"MissionLog.format_version = {self.format_version!r}: not one of {KNOWN_VERSIONS}"
            )
        object.__setattr__(self, "meta", _frozen_mapping(self.meta))
        object.__setattr__(self, "sensors", _frozen_mapping(self.sensors))
        for name, cls in MEASUREMENT_TABLES.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise TypeError(f"MissionLog.{name} must be a {cls.__name__}, got {type(value)}")

    def tables(self) -> dict[str, Table]:
        """The measurement tables by name (truth excluded)."""
        return {name: getattr(self, name) for name in MEASUREMENT_TABLES}

    def without_truth(self) -> MissionLog:
        """The same log with the truth removed: what an estimator receives."""
        return MissionLog(
            meta=self.meta,
            sensors=self.sensors,
            format_version=self.format_version,
            **self.tables(),
        )

    def cast_profiles(self):
        """The historical casts as (CastTable row index, SoundSpeedProfile) pairs."""
        from graphslam.acoustics.ssp import SoundSpeedProfile

        out = []
        for i in range(len(self.casts)):
            rows = self.cast_nodes.cast_index == i
            out.append(
                SoundSpeedProfile(
                    depth_m=self.cast_nodes.depth_m[rows],
                    speed_mps=self.cast_nodes.speed_mps[rows],
                    source=f"cast {i} ({self.casts.group[i]})",
                )
            )
        return out
