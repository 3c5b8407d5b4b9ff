"""What the recorded-data converters share: metadata in TOML, UTC times, casts from files, checks.

The CSV bundle (:mod:`graphslam.missionlog.bundle`) and the rosbag importer
(:mod:`graphslam.missionlog.rosbag`) both take the log's root attributes and
sensor metadata from a TOML file (``[meta]``, ``[sensors.<name>]``), both
turn UTC times into seconds since ``meta["start_time_utc"]``, both may read
historical casts from instrument files (:func:`graphslam.acoustics.casts.read_cast`),
and both hand the finished :class:`~graphslam.missionlog.records.MissionLog`
to :func:`~graphslam.missionlog.io.write_log`, whose validation is the one
that counts: :func:`write_converted` turns its "table 'x' row i" into the
input file and line (or bag topic and message) that row came from. Parsing
any particular input is the converters' business; the file format is
``docs/mission_log.md``, the inputs ``docs/import.md``.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from graphslam.missionlog.geodesy import local_from_geodetic
from graphslam.missionlog.io import write_log
from graphslam.missionlog.records import MissionLog

__all__ = [
    "parse_utc",
    "read_metadata",
    "seconds_since",
    "toml_document",
    "write_converted",
]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


# -- times -----------------------------------------------------------------------


def parse_utc(text, *, where: str) -> np.datetime64:
    """A UTC time (ISO 8601, optional ``Z`` or ``+00:00``; or a TOML datetime) in ns.

    Raises
    ------
    ValueError
        Naming ``where`` and the value, for text that is not such a time or
        an offset other than UTC.
    """
    if isinstance(text, dt.datetime):
        if text.tzinfo is not None:
            text = text.astimezone(dt.UTC).replace(tzinfo=None)
        return np.datetime64(text, "ns")
    value = str(text).strip()
    body = value.removesuffix("Z").removesuffix("z")
    for suffix in ("+00:00", "+0000"):
        body = body.removesuffix(suffix)
    try:
        stamp = np.datetime64(body, "ns")
    except ValueError:
        stamp = None
    if stamp is None or np.isnat(stamp) or re.search(r"[+-]\d\d:?\d\d$", body[10:]):
        raise ValueError(f"{where}: value '{value}' is not an ISO 8601 UTC time")
    return stamp


def seconds_since(start: np.datetime64, stamps) -> np.ndarray:
    """Seconds (float64) from ``start`` to each of ``stamps`` (datetime64), exact to the ns."""
    delta = (np.asarray(stamps, dtype="datetime64[ns]") - start).astype(np.int64)
    return delta / 1e9


# -- metadata ---------------------------------------------------------------------


def _plain_value(value, where: str):
    if isinstance(value, bool) or not isinstance(value, str | int | float | dt.datetime):
        raise ValueError(
            f"{where}: value {value!r} is not a string or a number (the log keeps "
            "strings, integers and floats)"
        )
    if isinstance(value, dt.datetime):
        return str(parse_utc(value, where=where).astype("datetime64[ms]")) + "Z"
    return value


def read_metadata(document: Mapping, *, source: str) -> tuple[dict, dict]:
    """``(meta, sensors)`` from a parsed TOML document's ``[meta]`` and ``[sensors.*]``.

    A TOML datetime becomes an ISO 8601 UTC string. ``start_time_utc`` must
    parse (:func:`parse_utc`); the origin, when given, must be numbers.
    """
    meta_in = document.get("meta", {})
    if not isinstance(meta_in, Mapping):
        raise ValueError(f"{source}: [meta] must be a table, got {meta_in!r}")
    meta = {k: _plain_value(v, f"{source} [meta] key '{k}'") for k, v in meta_in.items()}
    if "start_time_utc" in meta:
        parse_utc(meta["start_time_utc"], where=f"{source} [meta] key 'start_time_utc'")
    for key in ("origin_latitude_deg", "origin_longitude_deg"):
        if key in meta and not (
            isinstance(meta[key], int | float) and math.isfinite(float(meta[key]))
        ):
            raise ValueError(f"{source} [meta] key '{key}': value {meta[key]!r} is not a number")
    sensors_in = document.get("sensors", {})
    if not isinstance(sensors_in, Mapping):
        raise ValueError(f"{source}: [sensors] must hold tables [sensors.<name>]")
    sensors = {}
    for name, values in sensors_in.items():
        if not isinstance(values, Mapping):
            raise ValueError(f"{source} [sensors.{name}]: must be a table of key = value")
        sensors[name] = {
            k: _plain_value(v, f"{source} [sensors.{name}] key '{k}'") for k, v in values.items()
        }
    return meta, sensors


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _toml_value(value) -> str:
    if isinstance(value, bool | np.bool_):
        raise TypeError(f"value {value!r}: the log keeps no booleans")
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # shortest text that reads back to the same float
    return json.dumps(str(value), ensure_ascii=False)  # JSON escapes are TOML basic-string ones


def toml_document(
    tables: Mapping[str, Mapping], *, header: str = "", arrays: Mapping[str, list] | None = None
) -> str:
    """TOML text of ``{"meta": {...}, "sensors.fls": {...}}`` and arrays of tables ``[[name]]``.

    Values are exact: floats by ``repr``, the shortest text that reads back
    to the same float.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    blocks = [(f"[{'.'.join(_toml_key(p) for p in n.split('.'))}]", v) for n, v in tables.items()]
    for name, entries in (arrays or {}).items():
        blocks += [(f"[[{_toml_key(name)}]]", entry) for entry in entries]
    for title, values in blocks:
        lines += ["", title]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def start_of(meta: Mapping, *, source: str) -> np.datetime64:
    """The mission start ``meta["start_time_utc"]``, which time columns need."""
    if "start_time_utc" not in meta:
        raise ValueError(
            f"{source}: [meta] has no 'start_time_utc', which UTC times are counted from"
        )
    return parse_utc(meta["start_time_utc"], where=f"{source} [meta] key 'start_time_utc'")


def local_position(meta: Mapping, latitude_deg, longitude_deg, *, source: str):
    """(east, north) in m of WGS 84 positions, in the frame of ``meta``'s origin."""
    for key in ("origin_latitude_deg", "origin_longitude_deg"):
        if key not in meta:
            raise ValueError(
                f"{source}: [meta] has no '{key}', which latitudes and longitudes need"
            )
    try:
        return local_from_geodetic(
            latitude_deg,
            longitude_deg,
            origin_latitude_deg=meta["origin_latitude_deg"],
            origin_longitude_deg=meta["origin_longitude_deg"],
        )
    except ValueError as error:
        raise ValueError(f"{source}: {error}") from None


# -- casts from instrument files ------------------------------------------------------


def casts_from_files(entries, *, meta: Mapping, base: Path, source: str):
    """Cast rows and node rows from ``[[casts]]`` entries naming instrument files.

    Each entry: ``file`` (relative to ``base``; any format
    :func:`~graphslam.acoustics.casts.read_cast` reads), ``group`` (EOF
    group), optional ``section`` (0-based, for multi-cast files), optional
    position ``east_m``/``north_m`` or ``latitude_deg``/``longitude_deg``
    (default: the file's own), optional time ``time_s`` or ``time_utc``
    (default: the file's own). Returns ``(casts, nodes)`` dicts of columns.
    """
    from graphslam.acoustics.casts import read_cast

    columns = {"time_s": [], "east_m": [], "north_m": [], "group": []}
    nodes = {"cast_index": [], "depth_m": [], "speed_mps": []}
    if not isinstance(entries, list):
        raise ValueError(f"{source}: 'casts' must be an array of tables [[casts]]")
    known = {"file", "group", "section", "east_m", "north_m", "latitude_deg", "longitude_deg"}
    known |= {"time_s", "time_utc"}
    for k, entry in enumerate(entries):
        where = f"{source} [[casts]] entry {k}"
        unknown = sorted(set(entry) - known)
        if unknown:
            raise ValueError(f"{where}: unknown key '{unknown[0]}' (known: {sorted(known)})")
        for key in ("file", "group"):
            if not isinstance(entry.get(key), str):
                raise ValueError(f"{where}: key '{key}' (a string) is missing")
        path = base / entry["file"]
        casts = read_cast(path)
        section = entry.get("section", 0)
        if not isinstance(section, int) or not 0 <= section < len(casts):
            raise ValueError(
                f"{where}: section {section!r} is not one of the {len(casts)} casts in {path.name}"
            )
        cast = casts[section]
        if "east_m" in entry or "north_m" in entry:
            east, north = float(entry["east_m"]), float(entry["north_m"])
        else:
            lat = entry.get("latitude_deg", cast.latitude_deg)
            lon = entry.get("longitude_deg", cast.longitude_deg)
            if lat is None or lon is None:
                raise ValueError(
                    f"{where}: {path.name} has no position; give east_m and north_m or "
                    "latitude_deg and longitude_deg"
                )
            east, north = (float(v) for v in local_position(meta, lat, lon, source=where))
        if "time_s" in entry:
            time_s = float(entry["time_s"])
        else:
            when = entry.get("time_utc", cast.time)
            if when is None:
                raise ValueError(f"{where}: {path.name} has no time; give time_s or time_utc")
            start = start_of(meta, source=where)
            time_s = float(seconds_since(start, [parse_utc(when, where=where)])[0])
        i = len(columns["time_s"])
        columns["time_s"].append(time_s)
        columns["east_m"].append(east)
        columns["north_m"].append(north)
        columns["group"].append(entry["group"])
        nodes["cast_index"] += [i] * cast.profile.n_nodes
        nodes["depth_m"] += cast.profile.depth_m.tolist()
        nodes["speed_mps"] += cast.profile.speed_mps.tolist()
    return columns, nodes


# -- validation by the log writer, reported against the input -------------------------

_ROW_ERROR = re.compile(r"table '(?P<table>[\w/]+)' row (?P<row>\d+)")


def write_converted(log: MissionLog, out, *, origin: Callable[[str, int], str | None]) -> Path:
    """``write_log(log, out)``; a broken row is reported as ``origin(table, row)``'s input place.

    ``origin`` returns e.g. ``"ins.csv line 14"`` for row 12 of table
    ``ins``, or None when it cannot tell.
    """
    try:
        return write_log(log, out)
    except ValueError as error:
        text = str(error)
        match = _ROW_ERROR.search(text)
        place = origin(match["table"], int(match["row"])) if match else None
        if place is None:
            raise
        raise ValueError(f"{place}: {text}") from None
