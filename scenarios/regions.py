"""The four acoustic region archetypes of the seed's transit along 32.8° N.

The seed's scenario (§3.3) crosses four acoustic regions in August, from
deep water off the Blake Plateau onto the South Carolina shelf, each with
its own group of historical casts. This module holds one literature-typical
summer temperature/salinity profile per region (the table "Region
archetypes for synthesis" of the design notes; not measured data) and turns
it into a TEOS-10 :class:`~graphslam.acoustics.ssp.SoundSpeedProfile`.
Where the table gives no salinity at a node it is interpolated linearly in
depth between the given ones (and held beyond the last). Generating
families of perturbed casts around an archetype, building EOF bases from
them and placing regions along a track are left to the scenario builders
that use this module; only :mod:`graphslam.acoustics` is imported.

Examples
--------
>>> r3 = region("R3-shelf-break")
>>> r3.depth_m.tolist()
[0.0, 20.0, 40.0, 60.0, 100.0, 200.0]
>>> round(float(r3.salinity_psu[2]), 3)
36.2
>>> 1540.0 < float(r3.profile().speed(0.0)) < 1548.0
True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from graphslam.acoustics.ssp import SoundSpeedProfile

LATITUDE_DEG = 32.8  # the seed's transit runs west along this parallel

# Nodes closer than this (m) to the requested bottom are taken to be it, so
# that a grid step dividing the depth exactly does not add a sliver layer.
_NODE_TOL_M = 1e-6


@dataclass(frozen=True, kw_only=True, eq=False)
class RegionArchetype:
    """A summer temperature/salinity profile typical of one acoustic region.

    Parameters
    ----------
    name : str
        "R1-offshore", "R2-gulf-stream", "R3-shelf-break" or "R4-mid-shelf".
    description : str
        Where the region lies and what its water column looks like.
    longitude_deg, latitude_deg : float
        Approximate position, decimal degrees, east positive; used by TEOS-10
        (Absolute Salinity anomaly, gravity for pressure).
    depth_m : array_like, shape (n,)
        Node depths, metres, positive down, strictly increasing, from 0.
    temperature_c : array_like, shape (n,)
        In-situ temperature at the nodes, °C (ITS-90).
    salinity_psu : array_like, shape (n,)
        Practical salinity at the nodes (PSS-78), every node filled.

    Raises
    ------
    ValueError
        On mismatched shapes, non-finite values or depths that do not
        increase.
    """

    name: str
    description: str
    longitude_deg: float
    latitude_deg: float
    depth_m: np.ndarray
    temperature_c: np.ndarray
    salinity_psu: np.ndarray

    def __post_init__(self) -> None:
        z = np.array(self.depth_m, dtype=float)
        t = np.array(self.temperature_c, dtype=float)
        sp = np.array(self.salinity_psu, dtype=float)
        if z.ndim != 1 or z.size < 2:
            raise ValueError(f"{self.name}: depth_m must be 1-D with >= 2 nodes, got {z.shape}")
        for label, values in (("temperature_c", t), ("salinity_psu", sp)):
            if values.shape != z.shape:
                raise ValueError(
                    f"{self.name}: {label} has shape {values.shape}, depth_m {z.shape}"
                )
        for label, values in (("depth_m", z), ("temperature_c", t), ("salinity_psu", sp)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                i = int(bad[0])
                raise ValueError(f"{self.name}: {label}[{i}] = {values[i]} is not finite")
        bad = np.flatnonzero(np.diff(z) <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"{self.name}: depth_m[{i}] = {z[i]} does not increase from {z[i - 1]}"
            )
        for label, values in (("depth_m", z), ("temperature_c", t), ("salinity_psu", sp)):
            values.setflags(write=False)
            object.__setattr__(self, label, values)

    def profile(
        self, *, bottom_m: float | None = None, dz_m: float | None = None
    ) -> SoundSpeedProfile:
        """TEOS-10 sound speed profile of the archetype.

        Parameters
        ----------
        bottom_m : float, optional
            Depth of the last node, metres. Deeper than the last archetype
            node: the water column is continued at constant temperature and
            salinity (the speed still rises with pressure). Shallower: the
            profile is cut there, T/S interpolated linearly. Default: the
            last archetype node.
        dz_m : float, optional
            If given, T/S are interpolated linearly in depth onto nodes every
            ``dz_m`` metres from the top, plus the bottom; archetype nodes
            that fall between grid nodes are not kept. Default: the
            archetype nodes.

        Returns
        -------
        SoundSpeedProfile
            Speed in m/s from :meth:`SoundSpeedProfile.from_temperature_salinity`.

        Raises
        ------
        ValueError
            If ``bottom_m`` is not deeper than the top node or ``dz_m`` is
            not a positive finite number.
        """
        z, t, sp = self._nodes(bottom_m)
        if dz_m is not None:
            step = float(dz_m)
            if not (np.isfinite(step) and step > 0.0):
                raise ValueError(f"dz_m = {dz_m!r} must be a positive finite number of metres")
            span = z[-1] - z[0]
            n_steps = int(np.floor(span / step + _NODE_TOL_M / step))
            grid = z[0] + step * np.arange(n_steps + 1)
            if z[-1] - grid[-1] > _NODE_TOL_M:
                grid = np.append(grid, z[-1])
            else:
                grid[-1] = z[-1]
            z, t, sp = grid, np.interp(grid, z, t), np.interp(grid, z, sp)
        return SoundSpeedProfile.from_temperature_salinity(
            z,
            t,
            sp,
            latitude_deg=self.latitude_deg,
            longitude_deg=self.longitude_deg,
            source=f"{self.name} archetype (TEOS-10)",
        )

    def _nodes(self, bottom_m: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z, t, sp = self.depth_m, self.temperature_c, self.salinity_psu
        if bottom_m is None:
            return z, t, sp
        bottom = float(bottom_m)
        if not (np.isfinite(bottom) and bottom > z[0]):
            raise ValueError(
                f"bottom_m = {bottom_m!r} must be a finite depth below the top node {z[0]} m"
            )
        if abs(bottom - z[-1]) <= _NODE_TOL_M:
            return z, t, sp
        if bottom > z[-1]:
            return np.append(z, bottom), np.append(t, t[-1]), np.append(sp, sp[-1])
        keep = z < bottom - _NODE_TOL_M
        return (
            np.append(z[keep], bottom),
            np.append(t[keep], np.interp(bottom, z, t)),
            np.append(sp[keep], np.interp(bottom, z, sp)),
        )


def _archetype(
    name: str,
    description: str,
    longitude_deg: float,
    rows: tuple[tuple[float, float, float | None], ...],
) -> RegionArchetype:
    """Archetype from (depth m, temperature °C, salinity psu or None) rows."""
    depth = np.array([row[0] for row in rows], dtype=float)
    temperature = np.array([row[1] for row in rows], dtype=float)
    given = [(row[0], row[2]) for row in rows if row[2] is not None]
    # np.interp holds the end values beyond the given nodes, as intended.
    salinity = np.interp(depth, [g[0] for g in given], [g[1] for g in given])
    return RegionArchetype(
        name=name,
        description=description,
        longitude_deg=longitude_deg,
        latitude_deg=LATITUDE_DEG,
        depth_m=depth,
        temperature_c=temperature,
        salinity_psu=salinity,
    )


# Tables from DESIGN.md, "Region archetypes for synthesis"; None where the
# table gives a temperature only. "0–20: 28.8/36.1" is a mixed layer: the
# same T/S at both depths. R4's longitude is not in the table: 79.3° W lies
# inshore of the 78.9° W shelf break, over the 30–50 m mid-shelf.
_ARCHETYPES = (
    _archetype(
        "R1-offshore",
        "Deep water offshore at ~77.0 W: warm mixed layer, main thermocline "
        "below 400 m, sound speed minimum near 1000 m.",
        -77.0,
        (
            (0.0, 29.0, 36.3),
            (25.0, 28.8, None),
            (50.0, 26.0, 36.5),
            (100.0, 22.5, 36.6),
            (200.0, 18.8, None),
            (400.0, 17.5, 36.4),
            (600.0, 12.0, 35.5),
            (800.0, 7.5, 35.1),
            (1000.0, 5.5, 35.0),
        ),
    ),
    _archetype(
        "R2-gulf-stream",
        "Gulf Stream over the Blake Plateau at ~78.3 W (bottom 500-1000 m): "
        "warm, salty core with a steep thermocline from 100 to 600 m.",
        -78.3,
        (
            (0.0, 29.0, 36.2),
            (50.0, 26.5, None),
            (100.0, 23.0, 36.6),
            (200.0, 17.5, None),
            (400.0, 11.5, 35.45),
            (600.0, 8.0, 35.1),
        ),
    ),
    _archetype(
        "R3-shelf-break",
        "Shelf break and upper slope at ~78.9 W (bottom 60-200 m): 20 m "
        "mixed layer over a strong seasonal thermocline (downward refracting).",
        -78.9,
        (
            (0.0, 28.8, 36.1),
            (20.0, 28.8, 36.1),
            (40.0, 25.0, None),
            (60.0, 21.0, 36.3),
            (100.0, 18.0, None),
            (200.0, 15.0, 35.9),
        ),
    ),
    _archetype(
        "R4-mid-shelf",
        "Mid-shelf at ~79.3 W (bottom 30-50 m): 10 m mixed layer over a "
        "shallow thermocline, slightly fresher at the surface.",
        -79.3,
        (
            (0.0, 28.8, 35.8),
            (10.0, 28.8, 35.8),
            (20.0, 27.0, None),
            (40.0, 24.5, 36.0),
        ),
    ),
)

REGIONS: Mapping[str, RegionArchetype] = MappingProxyType({a.name: a for a in _ARCHETYPES})
"""The region archetypes by name, west-bound transit order (read-only)."""


def region(name: str) -> RegionArchetype:
    """The archetype called ``name``; ValueError listing the valid names otherwise.

    Examples
    --------
    >>> region("R1-offshore").longitude_deg
    -77.0
    """
    try:
        return REGIONS[name]
    except KeyError:
        raise ValueError(
            f"region name {name!r} is unknown; valid names: {', '.join(REGIONS)}"
        ) from None
