"""Write and read a mission log as one self-describing NetCDF-4 (HDF5) file.

:func:`write_log` stores a :class:`~graphslam.missionlog.records.MissionLog`
with xarray (engine ``h5netcdf``): one group per table (``/ins`` ...
``/cast_nodes``) holding its columns as 1-D variables with ``units`` and
``long_name``, one ``/sensors/<name>`` group per sensor with its metadata as
attributes, ``meta`` as root attributes beside ``format``, ``format_version``
and ``Conventions``, and the truth, when there is one, in its own ``/truth``
tree. The same log always gives the same bytes (HDF5 object timestamps are
off, no time-dependent attribute is written). :func:`read_log` reads the file
back with h5py, bit for bit and without CF decoding (the file is plain HDF5
underneath), and never opens ``/truth`` unless asked; writer and reader check
the same rules (finite values, time order, index ranges, positive sigmas,
physical angles) and raise ``ValueError`` naming the file, table, row and
field, so a log that was written always reads back. The layout and the rules
are documented in ``docs/mission_log.md``. This module leaves to others what
the numbers mean: simulation (``scenarios``), conversion of a particular
recorder's files (a user script that builds the tables and calls
:func:`write_log`), and estimation.

Examples
--------
>>> import pathlib, tempfile
>>> from graphslam.missionlog import MEASUREMENT_TABLES, MissionLog
>>> log = MissionLog(
...     meta={"scenario": "empty", "seed": 3},
...     sensors={"fls": {"sigma_time_s": 1e-4}},
...     **{name: table.empty() for name, table in MEASUREMENT_TABLES.items()},
... )
>>> with tempfile.TemporaryDirectory() as folder:
...     path = write_log(log, pathlib.Path(folder) / "mission.nc")
...     back = read_log(path)
>>> dict(back.meta), dict(back.sensors["fls"]), len(back.pings), back.truth is None
({'scenario': 'empty', 'seed': 3}, {'sigma_time_s': 0.0001}, 0, True)
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import h5py
import numpy as np
import xarray as xr

from graphslam.missionlog.records import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MEASUREMENT_TABLES,
    AssociationTruth,
    ContactTruth,
    MissionLog,
    Table,
    TrackTruth,
    Truth,
    version_tuple,
)

__all__ = ["CONVENTIONS", "read_log", "write_log"]

logger = logging.getLogger(__name__)

#: Value of the root attribute ``Conventions``. The file follows CF where CF
#: has something to say (units, long_name, standard_name, positive); its
#: groups and row dimensions are this format's own.
CONVENTIONS = "CF-1.10"

_RESERVED_ROOT_ATTRS = ("format", "format_version", "Conventions")

_INT64_MIN = int(np.iinfo(np.int64).min)
_INT64_MAX = int(np.iinfo(np.int64).max)


@dataclass(frozen=True, eq=False, kw_only=True)
class _FanTruthColumns(Table):
    """``/truth/fan``: the true seabed position of each fan cell (Truth.fan_*)."""

    NAME: ClassVar[str] = "truth/fan"
    COLUMNS: ClassVar[dict[str, tuple[str, str]]] = {
        "east_m": ("m", "f"),
        "north_m": ("m", "f"),
        "depth_m": ("m", "f"),
    }
    east_m: np.ndarray
    north_m: np.ndarray
    depth_m: np.ndarray


_TRUTH_TABLES: dict[str, type[Table]] = {
    "truth/track": TrackTruth,
    "truth/contacts": ContactTruth,
    "truth/association": AssociationTruth,
    "truth/fan": _FanTruthColumns,
}

#: ``/truth/ssp``: the true profile at each ping on a common depth grid.
_SSP_GROUP = "truth/ssp"
_SSP_COLUMNS: dict[str, tuple[str, str]] = {"depth_m": ("m", "f"), "speed_mps": ("m s-1", "f")}

#: Name of the row dimension of each table's group.
_DIMENSION: dict[str, str] = {
    "ins": "sample",
    "depth": "sample",
    "velocimeter": "sample",
    "navfix": "fix",
    "pings": "ping",
    "detections": "arrival",
    "fan": "cell",
    "casts": "cast",
    "cast_nodes": "node",
    "truth/track": "sample",
    "truth/contacts": "contact",
    "truth/association": "arrival",
    "truth/fan": "cell",
}

#: ``long_name`` of every variable (docs/mission_log.md repeats these).
_LONG_NAMES: dict[str, dict[str, str]] = {
    "ins": {
        "time_s": "time since mission start",
        "velocity_east_mps": "INS velocity, east component (includes the INS velocity bias)",
        "velocity_north_mps": "INS velocity, north component (includes the INS velocity bias)",
        "velocity_down_mps": "INS velocity, down component",
        "heading_rad": "heading from north, clockwise",
        "pitch_rad": "pitch, positive nose up",
        "roll_rad": "roll, positive starboard down",
    },
    "depth": {
        "time_s": "time since mission start",
        "depth_m": "pressure depth of the sonar array",
    },
    "velocimeter": {
        "time_s": "time since mission start",
        "speed_mps": "sound speed at the sonar array",
    },
    "navfix": {
        "time_s": "time since mission start",
        "east_m": "fix position east of the origin",
        "north_m": "fix position north of the origin",
        "sigma_m": "1-sigma horizontal error of the fix",
    },
    "pings": {"time_s": "FLS ping transmit time since mission start"},
    "detections": {
        "ping_index": "row of the ping in /pings",
        "two_way_time_s": "two-way travel time of the arrival",
        "elevation_rad": "elevation of the arrival in the sonar frame at receive, positive up",
        "bearing_rad": (
            "bearing of the arrival from the sonar boresight at receive, positive to starboard"
        ),
        "sigma_time_s": "1-sigma error of two_way_time_s",
        "sigma_elevation_rad": "1-sigma error of elevation_rad",
        "sigma_bearing_rad": "1-sigma error of bearing_rad",
        "detection_id": "sonar track label of the detected object (-1: none)",
    },
    "fan": {
        "ping_index": "row of the ping in /pings",
        "two_way_time_s": "two-way travel time of the bottom cell",
        "elevation_rad": "elevation of the bottom cell in the sonar frame at receive, positive up",
        "bearing_rad": (
            "bearing of the bottom cell from the sonar boresight at receive, positive to starboard"
        ),
    },
    "casts": {
        "time_s": "cast time since mission start (negative: before the mission)",
        "east_m": "cast position east of the origin",
        "north_m": "cast position north of the origin",
        "group": "EOF group (acoustic region) of the cast",
    },
    "cast_nodes": {
        "cast_index": "row of the cast in /casts",
        "depth_m": "depth of the cast node",
        "speed_mps": "sound speed at the cast node",
    },
    "truth/track": {
        "time_s": "time since mission start",
        "east_m": "true position east of the origin",
        "north_m": "true position north of the origin",
        "depth_m": "true depth of the sonar array",
        "heading_rad": "true heading from north, clockwise",
        "bias_east_mps": "true INS velocity bias, east component",
        "bias_north_mps": "true INS velocity bias, north component",
    },
    "truth/contacts": {
        "contact_id": "contact identifier",
        "east_m": "true contact position east of the origin",
        "north_m": "true contact position north of the origin",
        "depth_m": "true contact depth",
    },
    "truth/association": {
        "contact_id": "true contact of the detection row (-1: false alarm)",
        "branch": "eigenray branch of the arrival",
    },
    "truth/fan": {
        "east_m": "true seabed position of the fan cell, east of the origin",
        "north_m": "true seabed position of the fan cell, north of the origin",
        "depth_m": "true seabed depth of the fan cell",
    },
    _SSP_GROUP: {
        "depth_m": "depth of the common sound speed grid",
        "speed_mps": "true local sound speed at each ping",
    },
}

#: CF standard names, only where one fits exactly.
_STANDARD_NAMES: dict[tuple[str, str], str] = {
    ("depth", "depth_m"): "depth",
    ("cast_nodes", "depth_m"): "depth",
    ("velocimeter", "speed_mps"): "speed_of_sound_in_sea_water",
    ("cast_nodes", "speed_mps"): "speed_of_sound_in_sea_water",
    (_SSP_GROUP, "speed_mps"): "speed_of_sound_in_sea_water",
}

# -- validation rules (one place, used by the writer and the reader) ---------

#: Tables whose rows are a time series: ``time_s`` must be non-decreasing.
#: The casts are a catalogue, not a series: any order.
_TIME_SERIES = ("ins", "depth", "velocimeter", "navfix", "pings", "truth/track")
#: Columns that must be > 0.
_POSITIVE = {
    "navfix": ("sigma_m",),
    "detections": ("sigma_time_s", "sigma_elevation_rad", "sigma_bearing_rad"),
}
#: Columns that must be >= 0.
_NON_NEGATIVE = {"detections": ("two_way_time_s",), "fan": ("two_way_time_s",)}
#: Columns that must lie in [-pi/2, pi/2].
_ELEVATIONS = {"detections": ("elevation_rad",), "fan": ("elevation_rad",)}
#: Tables whose ``ping_index`` points into /pings (range and non-decreasing).
_PING_INDEXED = ("detections", "fan")
#: A profile needs two nodes (SoundSpeedProfile).
_MIN_CAST_NODES = 2


def _where(path, table: str, row: int | None = None, field: str | None = None) -> str:
    text = f"{path}: table '{table}'"
    if row is not None:
        text += f" row {row}"
    if field is not None:
        text += f" field '{field}'"
    return text


def _scalar(value):
    """A numpy scalar as the plain Python number, for messages (``2.1``, not ``np.float64``)."""
    return value.item() if isinstance(value, np.generic) else value


def _check_columns(path, table: str, columns: Mapping[str, np.ndarray]) -> None:
    """Row-level rules of one table: finite floats, time order, signs, angle range."""
    for field, values in columns.items():
        if values.dtype.kind != "f":
            continue
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{_where(path, table, i, field)}: value {_scalar(values[i])} is not finite"
            )
    if table in _TIME_SERIES:
        t = columns["time_s"]
        bad = np.flatnonzero(np.diff(t) < 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"{_where(path, table, i, 'time_s')}: value {_scalar(t[i])} is before the "
                f"previous row's {_scalar(t[i - 1])} (time must be non-decreasing)"
            )
    for field in _POSITIVE.get(table, ()):
        values = columns[field]
        bad = np.flatnonzero(values <= 0.0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{_where(path, table, i, field)}: value {_scalar(values[i])} is not > 0"
            )
    for field in _NON_NEGATIVE.get(table, ()):
        values = columns[field]
        bad = np.flatnonzero(values < 0.0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{_where(path, table, i, field)}: value {_scalar(values[i])} is negative"
            )
    for field in _ELEVATIONS.get(table, ()):
        values = columns[field]
        bad = np.flatnonzero(np.abs(values) > np.pi / 2)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{_where(path, table, i, field)}: value {_scalar(values[i])} is outside "
                "[-pi/2, pi/2]"
            )


def _check_index(path, table: str, field: str, index: np.ndarray, target: str, n: int) -> None:
    bad = np.flatnonzero((index < 0) | (index >= n))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{_where(path, table, i, field)}: value {_scalar(index[i])} is outside [0, {n}) "
            f"(the '{target}' table has {n} rows)"
        )


def _check_links(path, tables: Mapping[str, Mapping[str, np.ndarray]]) -> None:
    """Rules across measurement tables: ping and cast indices, node depth order."""
    n_pings = tables["pings"]["time_s"].size
    for table in _PING_INDEXED:
        index = tables[table]["ping_index"]
        _check_index(path, table, "ping_index", index, "pings", n_pings)
        bad = np.flatnonzero(np.diff(index) < 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"{_where(path, table, i, 'ping_index')}: value {_scalar(index[i])} is less than "
                f"the previous row's {_scalar(index[i - 1])} (ping_index must be non-decreasing)"
            )
    nodes = tables["cast_nodes"]
    n_casts = tables["casts"]["time_s"].size
    cast = nodes["cast_index"]
    _check_index(path, "cast_nodes", "cast_index", cast, "casts", n_casts)
    # Nodes of one cast need not be contiguous: compare each node with the
    # previous node of the same cast, in file order (stable sort).
    order = np.argsort(cast, kind="stable")
    depth = nodes["depth_m"][order]
    same_cast = cast[order][1:] == cast[order][:-1]
    bad = np.flatnonzero(same_cast & (np.diff(depth) <= 0.0))
    if bad.size:
        rows = order[bad + 1]
        k = int(bad[np.argmin(rows)])
        i, prev = int(order[k + 1]), int(order[k])
        raise ValueError(
            f"{_where(path, 'cast_nodes', i, 'depth_m')}: value {_scalar(nodes['depth_m'][i])} "
            f"does not increase from {_scalar(nodes['depth_m'][prev])} (row {prev}, same cast "
            f"{_scalar(cast[i])}): depths must be strictly increasing within a cast"
        )
    counts = np.bincount(cast, minlength=n_casts)
    bad = np.flatnonzero(counts < _MIN_CAST_NODES)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{_where(path, 'casts', i)}: has {int(counts[i])} nodes in table 'cast_nodes' "
            f"(field 'cast_index'), needs at least {_MIN_CAST_NODES}"
        )


def _check_truth(
    path,
    tables: Mapping[str, Mapping[str, np.ndarray]],
    ssp_depth_m: np.ndarray,
    ssp_speed_mps: np.ndarray,
) -> None:
    """Rules of the truth tree, and its row counts against the measurement tables."""
    for table in _TRUTH_TABLES:
        _check_columns(path, table, tables[table])
    ids = tables["truth/contacts"]["contact_id"]
    unique, first = np.unique(ids, return_index=True)
    if unique.size != ids.size:
        dup = np.setdiff1d(np.arange(ids.size), first)
        i = int(dup.min())
        raise ValueError(
            f"{_where(path, 'truth/contacts', i, 'contact_id')}: value {_scalar(ids[i])} "
            "repeats an earlier row (contact ids must be unique)"
        )
    association = tables["truth/association"]["contact_id"]
    n_detections = tables["detections"]["ping_index"].size
    if association.size != n_detections:
        raise ValueError(
            f"{_where(path, 'truth/association', field='contact_id')}: has {association.size} "
            f"rows, expected {n_detections} (one per row of table 'detections')"
        )
    bad = np.flatnonzero((association != -1) & ~np.isin(association, ids))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{_where(path, 'truth/association', i, 'contact_id')}: value "
            f"{_scalar(association[i])} is neither -1 nor a contact_id of table 'truth/contacts'"
        )
    n_fan = tables["fan"]["ping_index"].size
    n_fan_truth = tables["truth/fan"]["depth_m"].size
    if n_fan_truth not in (0, n_fan):
        raise ValueError(
            f"{_where(path, 'truth/fan', field='depth_m')}: has {n_fan_truth} rows, expected "
            f"{n_fan} (one per row of table 'fan') or 0"
        )
    # NaN in the true profile means "no water there" (below the profile's last
    # node, as the simulator writes it); an infinity is always an error.
    for field, values, bad_values in (
        ("depth_m", ssp_depth_m, ~np.isfinite(ssp_depth_m)),
        ("speed_mps", ssp_speed_mps, np.isinf(ssp_speed_mps)),
    ):
        bad = np.argwhere(bad_values)
        if bad.size:
            i = tuple(int(j) for j in bad[0])
            at = f" (depth index {i[1]})" if len(i) == 2 else ""
            allowed = " (NaN marks no profile there; inf is never allowed)" if at else ""
            raise ValueError(
                f"{_where(path, _SSP_GROUP, i[0], field)}: value {_scalar(values[i])}{at} is "
                f"not finite{allowed}"
            )
    bad = np.flatnonzero(np.diff(ssp_depth_m) <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"{_where(path, _SSP_GROUP, i, 'depth_m')}: value {_scalar(ssp_depth_m[i])} does not "
            f"increase from {_scalar(ssp_depth_m[i - 1])} (the grid must be strictly increasing)"
        )
    n_pings = tables["pings"]["time_s"].size
    if ssp_speed_mps.shape != (n_pings, ssp_depth_m.size):
        raise ValueError(
            f"{_where(path, _SSP_GROUP, field='speed_mps')}: has shape {ssp_speed_mps.shape}, "
            f"expected ({n_pings}, {ssp_depth_m.size}) (one profile per row of table 'pings' "
            "on the 'depth_m' grid)"
        )


def _truth_columns(truth: Truth, path) -> dict[str, dict[str, np.ndarray]]:
    try:
        fan = _FanTruthColumns(
            east_m=truth.fan_east_m, north_m=truth.fan_north_m, depth_m=truth.fan_depth_m
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    return {
        "truth/track": truth.track.columns(),
        "truth/contacts": truth.contacts.columns(),
        "truth/association": truth.association.columns(),
        "truth/fan": fan.columns(),
    }


# -- writing ------------------------------------------------------------------


def _attribute(path, owner: str, key, value):
    """A meta or sensor value as the attribute to store; rejects what would not round-trip."""
    if not isinstance(key, str) or not key or key.startswith("_") or "/" in key:
        raise ValueError(
            f"{path}: {owner} key {key!r} is not a valid attribute name (a non-empty string, "
            "not starting with '_', without '/')"
        )
    if isinstance(value, str):
        return value
    if isinstance(value, bool | np.bool_):
        raise TypeError(
            f"{path}: {owner} key {key!r}: value {value!r} is a bool; store 0/1 or a string"
        )
    if isinstance(value, int | np.integer):
        if not _INT64_MIN <= int(value) <= _INT64_MAX:
            raise ValueError(f"{path}: {owner} key {key!r}: value {value} does not fit in int64")
        return np.int64(value)
    if isinstance(value, float | np.floating):
        return np.float64(value)
    raise TypeError(
        f"{path}: {owner} key {key!r}: value {value!r} of type {type(value).__name__} is not "
        "a number or a string"
    )


def _variable(table: str, field: str, unit: str, dims, values: np.ndarray) -> xr.Variable:
    attrs = {}
    if unit:
        attrs["units"] = unit
    attrs["long_name"] = _LONG_NAMES[table][field]
    if field == "depth_m":
        attrs["positive"] = "down"
    standard_name = _STANDARD_NAMES.get((table, field))
    if standard_name:
        attrs["standard_name"] = standard_name
    # No _FillValue: every value is a real value, and a NaN fill attribute would
    # invite readers to mask.
    return xr.Variable(dims, np.asarray(values), attrs=attrs, encoding={"_FillValue": None})


def _table_dataset(table: str, columns: Mapping[str, tuple[str, str]], data) -> xr.Dataset:
    dim = _DIMENSION[table]
    return xr.Dataset({f: _variable(table, f, columns[f][0], (dim,), data[f]) for f in columns})


def _tree(log: MissionLog, path) -> xr.DataTree:
    root_attrs = {
        "format": FORMAT_NAME,
        "format_version": log.format_version,
        "Conventions": CONVENTIONS,
    }
    for key, value in log.meta.items():
        if key in _RESERVED_ROOT_ATTRS:
            raise ValueError(f"{path}: meta key {key!r} is reserved for the file format")
        root_attrs[key] = _attribute(path, "meta", key, value)
    groups: dict[str, xr.Dataset] = {"/": xr.Dataset(attrs=root_attrs)}
    for name, table in log.tables().items():
        groups[f"/{name}"] = _table_dataset(name, table.COLUMNS, table.columns())
    groups["/sensors"] = xr.Dataset()
    for sensor, settings in log.sensors.items():
        if not isinstance(sensor, str) or not sensor or "/" in sensor or sensor.startswith("_"):
            raise ValueError(f"{path}: sensor name {sensor!r} is not a valid group name")
        if not isinstance(settings, Mapping):
            raise TypeError(
                f"{path}: sensors[{sensor!r}] is a {type(settings).__name__}, expected a mapping "
                "of key -> number or string"
            )
        attrs = {k: _attribute(path, f"sensors[{sensor!r}]", k, v) for k, v in settings.items()}
        groups[f"/sensors/{sensor}"] = xr.Dataset(attrs=attrs)
    truth = log.truth
    if truth is not None:
        groups["/truth"] = xr.Dataset(
            attrs={"comment": "simulation truth: for metrics only, never read by an estimator"}
        )
        for name, columns in _truth_columns(truth, path).items():
            groups[f"/{name}"] = _table_dataset(name, _TRUTH_TABLES[name].COLUMNS, columns)
        groups[f"/{_SSP_GROUP}"] = xr.Dataset(
            {
                field: _variable(_SSP_GROUP, field, unit, dims, getattr(truth, f"ssp_{field}"))
                for (field, (unit, _)), dims in zip(
                    _SSP_COLUMNS.items(), (("depth",), ("ping", "depth")), strict=True
                )
            }
        )
    return xr.DataTree.from_dict(groups)


def write_log(log: MissionLog, path) -> Path:
    """Write ``log`` (with its truth, if any) to one NetCDF-4 file at ``path``.

    The log is validated first with the reader's rules, so a file this
    writes always reads back. The file is written beside ``path`` under a
    temporary name and moved into place, so ``path`` never holds half a log.
    Writing the same log twice gives byte-identical files (for the same
    versions of xarray, h5netcdf and HDF5, which are named in the file's
    ``_NCProperties``).

    Parameters
    ----------
    log : MissionLog
        The log. ``meta`` and sensor values must be strings, ints (int64) or
        floats; keys must not start with ``_`` (and ``meta`` must not use
        ``format``, ``format_version`` or ``Conventions``).
    path : str or os.PathLike
        Output file, conventionally ``*.nc``; overwritten if it exists.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ValueError
        A table breaks a rule (message names the file, table, row and field),
        or a key is not a valid attribute name.
    TypeError
        A meta or sensor value is neither a number nor a string.
    """
    path = Path(path)
    tables = {name: table.columns() for name, table in log.tables().items()}
    for name, columns in tables.items():
        _check_columns(path, name, columns)
    _check_links(path, tables)
    if log.truth is not None:
        tables.update(_truth_columns(log.truth, path))
        _check_truth(path, tables, log.truth.ssp_depth_m, log.truth.ssp_speed_mps)
    tree = _tree(log, path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tree.to_netcdf(tmp, mode="w", engine="h5netcdf")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    logger.info(
        "wrote mission log %s: %d pings, %d detections, %d fan cells%s",
        path,
        len(log.pings),
        len(log.detections),
        len(log.fan),
        " (with truth)" if log.truth is not None else "",
    )
    return path


# -- reading ------------------------------------------------------------------


def _plain(value):
    """An attribute as read back: str, int or float (arrays of several: a tuple)."""
    if isinstance(value, bytes | np.bytes_):
        return bytes(value).decode("utf-8")
    if isinstance(value, str):
        return str(value)
    arr = np.asarray(value)
    if arr.dtype.kind in "SO":
        items = [x.decode("utf-8") if isinstance(x, bytes) else x for x in arr.reshape(-1)]
    else:
        items = [x.item() for x in arr.reshape(-1)]
    return items[0] if len(items) == 1 else tuple(items)


def _group(path, f: h5py.File, name: str, *, table: bool = True) -> h5py.Group:
    grp = f
    for part in name.split("/"):
        if grp.get(part, getclass=True) is not h5py.Group:
            prefix = f"table '{name}': " if table else ""
            raise ValueError(f"{path}: {prefix}group '/{name}' is missing")
        grp = grp[part]
    return grp


def _attributes(obj) -> dict:
    """Attributes other than the netCDF/HDF5 bookkeeping ones (names starting with '_')."""
    return {k: _plain(v) for k, v in obj.attrs.items() if not k.startswith("_")}


def _read_variable(path, grp, table: str, field: str, unit: str, kind: str, ndim: int = 1):
    where = _where(path, table, field=field)
    if grp.get(field, getclass=True) is not h5py.Dataset:
        raise ValueError(f"{where}: variable is missing from group '/{table}'")
    var = grp[field]
    if var.ndim != ndim:
        raise ValueError(f"{where}: has shape {var.shape}, expected {ndim}-D")
    attrs = var.attrs
    units = _plain(attrs["units"]) if "units" in attrs else None
    if unit and units is None:
        raise ValueError(f"{where}: units attribute is missing, expected '{unit}'")
    if (units or "") != unit:
        expected = f"'{unit}'" if unit else "no units"
        raise ValueError(f"{where}: units '{units}', expected {expected}")
    if field == "depth_m" and "positive" in attrs and _plain(attrs["positive"]) != "down":
        raise ValueError(
            f"{where}: positive '{_plain(attrs['positive'])}', expected 'down' (depth increases "
            "downward)"
        )
    is_text = h5py.check_string_dtype(var.dtype) is not None
    if kind == "U":
        if not is_text:
            raise ValueError(f"{where}: stored as {var.dtype}, expected text")
        return np.array(var.asstr()[...].tolist(), dtype=np.str_).reshape(var.shape)
    target = {"f": np.float64, "i": np.int64}[kind]
    allowed = "f" if kind == "f" else "iu"
    if is_text or var.dtype.kind not in allowed or not np.can_cast(var.dtype, target):
        name = "a float type" if kind == "f" else "an integer type that fits in int64"
        raise ValueError(f"{where}: stored as {var.dtype}, expected {name}")
    return var[...].astype(target, copy=False)


def _read_columns(path, f, table: str, columns: Mapping[str, tuple[str, str]]):
    grp = _group(path, f, table)
    out: dict[str, np.ndarray] = {}
    first = None
    for field, (unit, kind) in columns.items():
        values = _read_variable(path, grp, table, field, unit, kind)
        if first is None:
            first = field
        elif values.size != out[first].size:
            raise ValueError(
                f"{_where(path, table, field=field)}: has {values.size} rows, expected "
                f"{out[first].size} like field '{first}' (column length mismatch)"
            )
        out[field] = values
    if logger.isEnabledFor(logging.DEBUG):
        extra = [
            k
            for k, obj in grp.items()
            if k not in columns and isinstance(obj, h5py.Dataset) and not h5py.h5ds.is_scale(obj.id)
        ]
        if extra:
            logger.debug("%s: table '%s': ignoring unknown variables %s", path, table, extra)
    return out


def _check_format(path, attrs: Mapping) -> str:
    """The version the file is read as: its own, or the newest this reader knows."""
    if "format" not in attrs:
        raise ValueError(
            f"{path}: not a graphslam mission log (root attribute 'format' is missing)"
        )
    name = _plain(attrs["format"])
    if name != FORMAT_NAME:
        raise ValueError(
            f"{path}: not a graphslam mission log (root attribute 'format' is {name!r}, "
            f"expected {FORMAT_NAME!r})"
        )
    if "format_version" not in attrs:
        raise ValueError(f"{path}: root attribute 'format_version' is missing")
    version = str(_plain(attrs["format_version"]))
    known_major, known_minor = version_tuple(FORMAT_VERSION)
    match = re.fullmatch(r"(\d+)\.(\d+)", version)
    if match is None or int(match[1]) != known_major:
        raise ValueError(f"{path}: unknown version {version} (this reader knows {FORMAT_VERSION})")
    if int(match[2]) > known_minor:
        # Minor versions only add groups, variables and attributes, which this
        # reader ignores; it reads what its own version defines.
        logger.info(
            "%s: format_version %s is newer than %s; reading the %s content only",
            path,
            version,
            FORMAT_VERSION,
            FORMAT_VERSION,
        )
        return FORMAT_VERSION
    return f"{int(match[1])}.{int(match[2])}"


def read_log(path, *, with_truth: bool = False) -> MissionLog:
    """Read and validate a mission log written by :func:`write_log`.

    Parameters
    ----------
    path : str or os.PathLike
        The NetCDF-4 file.
    with_truth : bool, default False
        Also read ``/truth``. By default the truth tree is not opened at all
        and the log's ``truth`` is None: what estimators receive. With True,
        ``truth`` is None only if the file has no ``/truth``.

    Returns
    -------
    MissionLog
        Columns exactly as stored (float64, int64, str), ``meta`` and
        ``sensors`` with their values as str, int or float.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    ValueError
        The file is not NetCDF-4/HDF5, not a mission log, of an unknown
        major version, or breaks a rule of docs/mission_log.md; the message
        names the file, the table (group), the row (0-based) and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mission log file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a NetCDF-4/HDF5 file ({exc})") from exc
    try:
        with f:
            attrs = _attributes(f)
            version = _check_format(path, attrs)
            meta = {k: v for k, v in attrs.items() if k not in _RESERVED_ROOT_ATTRS}
            sensors = {
                name: _attributes(grp)
                for name, grp in _group(path, f, "sensors", table=False).items()
                if isinstance(grp, h5py.Group)
            }
            tables = {
                name: _read_columns(path, f, name, cls.COLUMNS)
                for name, cls in MEASUREMENT_TABLES.items()
            }
            for name, columns in tables.items():
                _check_columns(path, name, columns)
            _check_links(path, tables)
            truth = None
            if with_truth and "truth" not in f:
                logger.info("%s: no /truth group; truth is None", path)
            elif with_truth:
                truth = _read_truth(path, f, tables)
    except (OSError, KeyError, RuntimeError) as exc:
        # HDF5-level damage below the netCDF layer (unreadable object headers,
        # dangling references) surfaces as these; keep the message file-named.
        raise ValueError(f"{path}: cannot read the file ({type(exc).__name__}: {exc})") from exc
    return MissionLog(
        meta=meta,
        sensors=sensors,
        truth=truth,
        format_version=version,
        **{name: cls(**tables[name]) for name, cls in MEASUREMENT_TABLES.items()},
    )


def _read_truth(path, f, tables: dict[str, dict[str, np.ndarray]]) -> Truth:
    if f.get("truth", getclass=True) is not h5py.Group:
        raise ValueError(f"{path}: '/truth' is not a group")
    truth_tables = {
        name: _read_columns(path, f, name, cls.COLUMNS) for name, cls in _TRUTH_TABLES.items()
    }
    ssp = _group(path, f, _SSP_GROUP)
    depth, speed = (
        _read_variable(path, ssp, _SSP_GROUP, field, unit, kind, ndim=ndim)
        for (field, (unit, kind)), ndim in zip(_SSP_COLUMNS.items(), (1, 2), strict=True)
    )
    _check_truth(path, {**tables, **truth_tables}, depth, speed)
    fan = truth_tables["truth/fan"]
    return Truth(
        track=TrackTruth(**truth_tables["truth/track"]),
        contacts=ContactTruth(**truth_tables["truth/contacts"]),
        association=AssociationTruth(**truth_tables["truth/association"]),
        ssp_depth_m=depth,
        ssp_speed_mps=speed,
        fan_east_m=fan["east_m"],
        fan_north_m=fan["north_m"],
        fan_depth_m=fan["depth_m"],
    )
