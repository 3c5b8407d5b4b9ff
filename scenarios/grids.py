"""ESRI ASCII grids (``.asc``): a validating reader and bilinear interpolation.

Gridded bathymetry such as the NOAA Coastal Relief Model is distributed in
the ESRI ASCII raster format: a header of ``key value`` lines (``ncols``,
``nrows``, ``xllcorner`` or ``xllcenter``, ``yllcorner`` or ``yllcenter``,
``cellsize``, optionally ``NODATA_value``; keys case-insensitive), then
``nrows`` lines of ``ncols`` numbers, the northernmost row first. This
module reads such a file into an :class:`AsciiGrid` (rows flipped so that
row 0 is the southernmost) and interpolates it bilinearly in its own
coordinates (degrees for geographic grids). A file that breaks the format
raises ``ValueError`` naming the file, line and field. Map projections,
sign conventions (elevation against depth) and what the values mean are
left to the worlds that use it (:mod:`graphslam.scenarios.blake_plateau`).

Examples
--------
>>> import pathlib, tempfile
>>> text = ("ncols 3\\nnrows 2\\nxllcorner 0.0\\nyllcorner 10.0\\ncellsize 1.0\\n"
...         "NODATA_value -9999\\n1 2 3\\n4 5 6\\n")
>>> with tempfile.TemporaryDirectory() as folder:
...     path = pathlib.Path(folder) / "tiny.asc"
...     _ = path.write_text(text)
...     grid = read_ascii_grid(path)
>>> grid.values.tolist()  # row 0 is the southern row (the file's last line)
[[4.0, 5.0, 6.0], [1.0, 2.0, 3.0]]
>>> grid.x.tolist(), grid.y.tolist()  # cell centres
([0.5, 1.5, 2.5], [10.5, 11.5])
>>> float(grid.interpolate(1.0, 11.0))
3.0
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["AsciiGrid", "read_ascii_grid"]

# Header fields in file order; the two ll* fields accept either registration.
_REQUIRED = ("ncols", "nrows", "xll", "yll", "cellsize")
_KEYS = {
    "ncols": "ncols",
    "nrows": "nrows",
    "xllcorner": "xll",
    "xllcenter": "xll",
    "yllcorner": "yll",
    "yllcenter": "yll",
    "cellsize": "cellsize",
    "nodata_value": "nodata_value",
}
_FIELD_LABEL = {"xll": "xllcorner", "yll": "yllcorner"}

# Fractional-index slack (cells) allowed at the grid edges for round-off.
_EDGE_TOL = 1e-9


@dataclass(frozen=True, kw_only=True, eq=False)
class AsciiGrid:
    """A regular grid of values at cell centres, row 0 southernmost.

    Attributes
    ----------
    values : numpy.ndarray, shape (nrows, ncols)
        Values at the cell centres; ``values[i, j]`` lies at ``(x[j], y[i])``.
        NODATA cells are NaN.
    x0, y0 : float
        Coordinates of the centre of the south-west cell (grid units).
    cellsize : float
        Spacing of the centres (grid units, the same in x and y).
    nodata_value : float or None
        The file's NODATA marker, if it declared one.
    source : str
        File name, for messages.
    """

    values: np.ndarray
    x0: float
    y0: float
    cellsize: float
    nodata_value: float | None = None
    source: str = ""

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=float)
        if values.ndim != 2 or min(values.shape) < 2:
            raise ValueError(
                f"AsciiGrid {self.source}: values must be 2-D with >= 2 rows and columns, "
                f"got shape {values.shape}"
            )
        if not (np.isfinite(self.cellsize) and self.cellsize > 0.0):
            raise ValueError(f"AsciiGrid {self.source}: cellsize = {self.cellsize!r} must be > 0")
        values.setflags(write=False)
        object.__setattr__(self, "values", values)

    @property
    def nrows(self) -> int:
        return int(self.values.shape[0])

    @property
    def ncols(self) -> int:
        return int(self.values.shape[1])

    @property
    def x(self) -> np.ndarray:
        """Cell-centre x coordinates, increasing, shape (ncols,)."""
        return self.x0 + self.cellsize * np.arange(self.ncols)

    @property
    def y(self) -> np.ndarray:
        """Cell-centre y coordinates, increasing, shape (nrows,)."""
        return self.y0 + self.cellsize * np.arange(self.nrows)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the cell centres: the interpolation domain."""
        return (
            self.x0,
            self.x0 + self.cellsize * (self.ncols - 1),
            self.y0,
            self.y0 + self.cellsize * (self.nrows - 1),
        )

    def interpolate(self, x, y) -> np.ndarray:
        """Bilinear interpolation between cell centres; vectorized, broadcasting.

        Exact at the centres. A NaN (NODATA) corner of non-zero weight makes
        the result NaN.

        Raises
        ------
        ValueError
            For a point outside the centres' extent (naming the point).
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        fx = (x - self.x0) / self.cellsize
        fy = (y - self.y0) / self.cellsize
        bad = ~(
            (fx >= -_EDGE_TOL)
            & (fx <= self.ncols - 1 + _EDGE_TOL)
            & (fy >= -_EDGE_TOL)
            & (fy <= self.nrows - 1 + _EDGE_TOL)
        )
        if bad.any():
            k = int(np.flatnonzero(bad.ravel())[0])
            x_min, x_max, y_min, y_max = self.extent
            raise ValueError(
                f"AsciiGrid {self.source}: point (x={x.ravel()[k]!r}, y={y.ravel()[k]!r}) lies "
                f"outside the grid [{x_min}, {x_max}] x [{y_min}, {y_max}]"
            )
        j = np.clip(np.floor(fx).astype(int), 0, self.ncols - 2)
        i = np.clip(np.floor(fy).astype(int), 0, self.nrows - 2)
        tx = np.clip(fx - j, 0.0, 1.0)
        ty = np.clip(fy - i, 0.0, 1.0)
        v = self.values
        out = np.zeros(x.shape)
        # Corners of zero weight are skipped, so a NODATA cell next to a
        # node or an edge does not spoil the exact value there.
        for di, dj, w in (
            (0, 0, (1.0 - tx) * (1.0 - ty)),
            (0, 1, tx * (1.0 - ty)),
            (1, 0, (1.0 - tx) * ty),
            (1, 1, tx * ty),
        ):
            out += np.where(w > 0.0, v[i + di, j + dj] * w, 0.0)
        return out


def _fail(name: str, line_no: int, field: str, problem: str) -> ValueError:
    return ValueError(f"{name} line {line_no}: field '{field}' {problem}")


def _header_number(name: str, line_no: int, key: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _fail(name, line_no, key, f"value '{text}' is not a number") from None
    if not np.isfinite(value):
        raise _fail(name, line_no, key, f"value '{text}' is not finite")
    return value


def read_ascii_grid(path) -> AsciiGrid:
    """Read an ESRI ASCII grid file.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    AsciiGrid
        Rows flipped so that row 0 is the southernmost; ``x0``/``y0`` are
        cell centres (``xllcorner + cellsize / 2`` for corner registration);
        NODATA cells NaN.

    Raises
    ------
    ValueError
        Naming the file, line and field: a header field missing (truncated
        header), unknown, repeated or not a number; ``ncols``/``nrows`` not
        a positive integer (>= 2); ``cellsize`` not positive; a data line with
        the wrong number of values or a value that is not a number; more or
        fewer data lines than ``nrows``.
    """
    path = Path(path)
    name = path.name
    with path.open(encoding="latin-1") as stream:
        lines = stream.read().splitlines()

    header: dict[str, tuple[int, str, str]] = {}
    line_no = 0
    for line_no, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        if not parts[0][:1].isalpha():
            break
        key = parts[0].lower()
        if key not in _KEYS:
            raise _fail(
                name,
                line_no,
                parts[0],
                f"is not an ESRI ASCII grid header field (expected {', '.join(_KEYS)})",
            )
        canonical = _KEYS[key]
        if canonical in header:
            raise _fail(name, line_no, parts[0], f"repeats line {header[canonical][0]}")
        if len(parts) != 2:
            raise _fail(name, line_no, parts[0], f"needs exactly one value, got {parts[1:]!r}")
        header[canonical] = (line_no, key, parts[1])
    else:
        line_no = len(lines) + 1  # the file ended inside (or right after) the header
    data_start = line_no

    for canonical in _REQUIRED:
        if canonical not in header:
            label = _FIELD_LABEL.get(canonical, canonical)
            found = (
                "end of file"
                if data_start > len(lines)
                else f"'{lines[data_start - 1].strip()[:40]}'"
            )
            raise _fail(
                name, data_start, label, f"is missing from the header (found {found} instead)"
            )

    def integer(canonical: str) -> int:
        ln, key, text = header[canonical]
        value = _header_number(name, ln, key, text)
        if value != int(value) or value < 2:
            raise _fail(name, ln, key, f"value '{text}' must be an integer >= 2")
        return int(value)

    ncols, nrows = integer("ncols"), integer("nrows")
    xll = _header_number(name, header["xll"][0], header["xll"][1], header["xll"][2])
    yll = _header_number(name, header["yll"][0], header["yll"][1], header["yll"][2])
    ln, key, text = header["cellsize"]
    cellsize = _header_number(name, ln, key, text)
    if cellsize <= 0.0:
        raise _fail(name, ln, key, f"value '{text}' must be > 0")
    nodata = None
    if "nodata_value" in header:
        ln, key, text = header["nodata_value"]
        nodata = _header_number(name, ln, key, text)
    if header["xll"][1].endswith("corner"):
        xll += 0.5 * cellsize
    if header["yll"][1].endswith("corner"):
        yll += 0.5 * cellsize

    rows = []
    last = data_start
    for line_no in range(data_start, len(lines) + 1):
        text = lines[line_no - 1]
        parts = text.split()
        if not parts:
            continue
        last = line_no
        if len(rows) == nrows:
            raise ValueError(
                f"{name} line {line_no}: field 'nrows' is {nrows} but a data line "
                f"{len(rows) + 1} follows the last row"
            )
        if len(parts) != ncols:
            raise _fail(
                name,
                line_no,
                "ncols",
                f"is {ncols} but data row {len(rows) + 1} has {len(parts)} values",
            )
        try:
            rows.append(np.array(parts, dtype=float))
        except ValueError:
            for col, token in enumerate(parts, 1):
                try:
                    float(token)
                except ValueError:
                    raise _fail(
                        name, line_no, f"value (column {col})", f"'{token}' is not a number"
                    ) from None
            raise  # pragma: no cover - numpy refused what float() accepts
        bad = np.flatnonzero(~np.isfinite(rows[-1]))
        if bad.size:
            col = int(bad[0])
            raise _fail(name, line_no, f"value (column {col + 1})", f"'{parts[col]}' is not finite")
    if len(rows) != nrows:
        raise ValueError(
            f"{name} line {last}: field 'nrows' is {nrows} but the file has {len(rows)} "
            f"data rows (lines {data_start}-{last})"
        )
    values = np.array(rows[::-1])
    if nodata is not None:
        values[values == nodata] = np.nan
    return AsciiGrid(
        values=values, x0=xll, y0=yll, cellsize=cellsize, nodata_value=nodata, source=name
    )
