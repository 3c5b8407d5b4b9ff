"""Piecewise-linear sound speed profiles c(z), depth positive down.

The profile is the medium of every ray computation in the project: nodes
``depth_m`` (strictly increasing) with ``speed_mps``, linear in between, so
each layer has a constant gradient and the ray tracer can use closed forms.
Sound speed from temperature and salinity uses TEOS-10 (``gsw``, IOC et al.
2010). Reading instrument files is left to :mod:`graphslam.acoustics.casts`,
EOF modelling to :mod:`graphslam.acoustics.eof`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

# Sound speed in sea water spans roughly 1400-1600 m/s (fresh cold water to
# warm deep brine); anything outside this band is a unit or parsing error.
MIN_SPEED_MPS = 1300.0
MAX_SPEED_MPS = 1800.0

#: Deeper than any ocean (m): estimated profiles are continued at constant
#: speed down to it before inverting returns, as the simulator does where the
#: seabed is deeper than its profile, so that a ray is not lost only because
#: the estimate's grid stops above the seabed.
PROFILE_FLOOR_M = 11_000.0


@dataclass(frozen=True, eq=False)
class SoundSpeedProfile:
    """Sound speed c(z), linear between nodes.

    Parameters
    ----------
    depth_m : array_like, shape (n,)
        Node depths in metres, positive down, strictly increasing, n >= 2.
    speed_mps : array_like, shape (n,)
        Sound speed at each node, m/s.
    source : str
        Free-text provenance (file name, model name); not used in numerics.

    Raises
    ------
    ValueError
        On fewer than two nodes, non-finite or non-increasing depths, or a
        speed outside [1300, 1800] m/s; the message names index and value.

    Examples
    --------
    >>> ssp = SoundSpeedProfile(depth_m=[0.0, 100.0], speed_mps=[1500.0, 1490.0])
    >>> float(ssp.speed(50.0))
    1495.0
    >>> float(ssp.gradient(50.0))
    -0.1
    """

    depth_m: np.ndarray
    speed_mps: np.ndarray
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        where = f" ({self.source})" if self.source else ""
        z = np.asarray(self.depth_m, dtype=float)
        c = np.asarray(self.speed_mps, dtype=float)
        if z.ndim != 1 or c.ndim != 1:
            raise ValueError(f"SoundSpeedProfile{where}: depth_m and speed_mps must be 1-D")
        if z.shape != c.shape:
            raise ValueError(
                f"SoundSpeedProfile{where}: depth_m has {z.size} nodes, speed_mps {c.size}"
            )
        if z.size < 2:
            raise ValueError(f"SoundSpeedProfile{where}: needs at least 2 nodes, got {z.size}")
        for name, values in (("depth_m", z), ("speed_mps", c)):
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"SoundSpeedProfile{where}: {name}[{i}] = {values[i]} is not finite"
                )
        steps = np.diff(z)
        bad = np.flatnonzero(steps <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"SoundSpeedProfile{where}: depth_m[{i}] = {z[i]} does not increase "
                f"from depth_m[{i - 1}] = {z[i - 1]}"
            )
        bad = np.flatnonzero((c < MIN_SPEED_MPS) | (c > MAX_SPEED_MPS))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"SoundSpeedProfile{where}: speed_mps[{i}] = {c[i]} m/s is outside the physical "
                f"range [{MIN_SPEED_MPS}, {MAX_SPEED_MPS}] m/s"
            )
        z.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "depth_m", z)
        object.__setattr__(self, "speed_mps", c)

    # -- basic queries -------------------------------------------------------

    @property
    def n_nodes(self) -> int:
        return int(self.depth_m.size)

    @property
    def top_m(self) -> float:
        return float(self.depth_m[0])

    @property
    def bottom_m(self) -> float:
        return float(self.depth_m[-1])

    @property
    def layer_gradients(self) -> np.ndarray:
        """dc/dz of each layer, (1/s), shape (n - 1,)."""
        return np.diff(self.speed_mps) / np.diff(self.depth_m)

    def check_covers(self, depth_m, *, what: str = "depth") -> None:
        """Raise ValueError unless every depth lies within the profile."""
        d = np.atleast_1d(np.asarray(depth_m, dtype=float))
        bad = np.flatnonzero(~np.isfinite(d) | (d < self.top_m) | (d > self.bottom_m))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{what} {d[i]} m is outside the sound speed profile "
                f"[{self.top_m}, {self.bottom_m}] m" + (f" ({self.source})" if self.source else "")
            )

    def layer_index(self, depth_m) -> np.ndarray:
        """Index i of the layer [z_i, z_i+1] holding each depth (last layer includes its base)."""
        d = np.asarray(depth_m, dtype=float)
        i = np.searchsorted(self.depth_m, d, side="right") - 1
        return np.clip(i, 0, self.n_nodes - 2)

    def speed(self, depth_m) -> np.ndarray:
        """Sound speed (m/s) at depth; linear extrapolation is refused (ValueError)."""
        self.check_covers(depth_m)
        return np.interp(np.asarray(depth_m, dtype=float), self.depth_m, self.speed_mps)

    def gradient(self, depth_m) -> np.ndarray:
        """dc/dz (1/s) of the layer holding each depth (the lower layer at a node)."""
        self.check_covers(depth_m)
        return self.layer_gradients[self.layer_index(depth_m)]

    def interpolation_weights(self, depth_m) -> sparse.csr_array:
        """Sparse matrix W with c(depth) = W @ speed_mps, shape (len(depth), n).

        Its rows are the derivatives of c(depth) with respect to each node
        speed: the hat functions of the piecewise-linear interpolant, so each
        row holds at most two non-zeros and the matrix takes memory linear
        in ``len(depth) + n`` (a dense one for a 200,001-node cast resampled
        on its own nodes would take 298 GiB). ``W @ x`` and ``A @ W`` with
        dense ``x``, ``A`` give dense arrays; ``W.toarray()`` is the dense
        matrix for small grids.
        """
        d = np.atleast_1d(np.asarray(depth_m, dtype=float))
        self.check_covers(d)
        i = self.layer_index(d)
        w = (d - self.depth_m[i]) / (self.depth_m[i + 1] - self.depth_m[i])
        # Row r holds (1 - w) at column i and w at column i + 1; a zero weight
        # stays an explicit entry so every row has the same two columns.
        data = np.column_stack((1.0 - w, w)).ravel()
        columns = np.column_stack((i, i + 1)).ravel()
        pointers = np.arange(0, 2 * d.size + 1, 2)
        return sparse.csr_array((data, columns, pointers), shape=(d.size, self.n_nodes))

    # -- derived profiles ----------------------------------------------------

    def resample(self, depth_m) -> SoundSpeedProfile:
        """The profile evaluated at new nodes (which must lie within this one)."""
        d = np.asarray(depth_m, dtype=float)
        return SoundSpeedProfile(depth_m=d, speed_mps=self.speed(d), source=self.source)

    def with_nodes(self, depth_m) -> SoundSpeedProfile:
        """The same c(z) with extra nodes inserted (existing ones kept)."""
        d = np.union1d(self.depth_m, np.asarray(depth_m, dtype=float))
        return self.resample(d)

    def truncated(self, bottom_m: float) -> SoundSpeedProfile:
        """The profile cut at ``bottom_m`` (a node is inserted there)."""
        self.check_covers(bottom_m, what="bottom_m")
        d = np.append(self.depth_m[self.depth_m < bottom_m], bottom_m)
        return self.resample(d)

    def extended_to(self, bottom_m: float) -> SoundSpeedProfile:
        """The profile continued at constant speed down to ``bottom_m`` if it is shallower."""
        if bottom_m <= self.bottom_m:
            return self
        return SoundSpeedProfile(
            depth_m=np.append(self.depth_m, bottom_m),
            speed_mps=np.append(self.speed_mps, self.speed_mps[-1]),
            source=self.source,
        )

    def replace_speeds(self, speed_mps) -> SoundSpeedProfile:
        """Same nodes, new speeds (used by EOF reconstruction and perturbation)."""
        return SoundSpeedProfile(depth_m=self.depth_m, speed_mps=speed_mps, source=self.source)

    # -- construction from hydrography --------------------------------------

    @classmethod
    def from_temperature_salinity(
        cls,
        depth_m,
        temperature_c,
        salinity_psu,
        *,
        latitude_deg: float,
        longitude_deg: float,
        source: str = "",
    ) -> SoundSpeedProfile:
        """Sound speed from in-situ temperature and practical salinity by TEOS-10.

        Pressure from depth with ``gsw.p_from_z`` at the given latitude,
        Absolute Salinity from ``gsw.SA_from_SP``, Conservative Temperature
        from ``gsw.CT_from_t``, then ``gsw.sound_speed`` (IOC, SCOR and
        IAPSO 2010, the 75-term expression of Roquet et al. 2015).

        Parameters
        ----------
        depth_m, temperature_c, salinity_psu : array_like, shape (n,)
            Depth (m, positive down), in-situ temperature (deg C, ITS-90) and
            practical salinity (PSS-78).
        latitude_deg, longitude_deg : float
            Position of the cast (decimal degrees, east positive).

        Examples
        --------
        >>> ssp = SoundSpeedProfile.from_temperature_salinity(
        ...     [0.0, 100.0], [20.0, 15.0], [35.0, 35.0], latitude_deg=32.8, longitude_deg=-78.0)
        >>> 1500.0 < float(ssp.speed(0.0)) < 1525.0
        True
        """
        z = np.asarray(depth_m, dtype=float)
        speed = sound_speed_teos10(
            z, temperature_c, salinity_psu, latitude_deg=latitude_deg, longitude_deg=longitude_deg
        )
        return cls(depth_m=z, speed_mps=speed, source=source)


def sound_speed_teos10(
    depth_m, temperature_c, salinity_psu, *, latitude_deg: float, longitude_deg: float
) -> np.ndarray:
    """TEOS-10 sound speed (m/s) from depth, in-situ temperature and practical salinity.

    See :meth:`SoundSpeedProfile.from_temperature_salinity` for the chain of
    ``gsw`` calls. Inputs broadcast; the output has their common shape.
    """
    import gsw

    z = np.asarray(depth_m, dtype=float)
    t = np.asarray(temperature_c, dtype=float)
    sp = np.asarray(salinity_psu, dtype=float)
    pressure_dbar = gsw.p_from_z(-z, latitude_deg)
    sa = gsw.SA_from_SP(sp, pressure_dbar, longitude_deg, latitude_deg)
    ct = gsw.CT_from_t(sa, t, pressure_dbar)
    return np.asarray(gsw.sound_speed(sa, ct, pressure_dbar), dtype=float)
