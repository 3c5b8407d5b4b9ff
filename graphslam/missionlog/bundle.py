"""A mission log as a folder of CSV files plus a TOML of metadata, both ways.

The bundle is the plain-text way into the system for a recorded data set
(``docs/import.md`` is its specification): one CSV per table of the log,
named after it (``ins.csv`` ... ``cast_nodes.csv``), with the log's own
column names, units and frames, and ``mission.toml`` with the root
attributes (``[meta]``) and sensor metadata (``[sensors.<name>]``). For
convenience a CSV may give ``time_utc`` (ISO 8601) for ``time_s``,
``*_deg`` for any ``*_rad`` column, and ``latitude_deg``/``longitude_deg``
for ``east_m``/``north_m`` (``navfix``, ``casts``; the mapping of
:mod:`graphslam.missionlog.geodesy`); ``[[casts]]`` in ``mission.toml`` may
name instrument cast files instead of ``casts.csv``/``cast_nodes.csv``.
:func:`read_bundle` builds the :class:`~graphslam.missionlog.records.MissionLog`,
:func:`import_bundle` also writes it (``write_log`` validates it, and a
broken row is reported with its CSV file and line), :func:`write_bundle`
goes the other way (exact: floats by ``repr``) and :func:`write_template`
writes an empty, commented bundle. Truth is never part of a bundle.
"""

from __future__ import annotations

import csv
import logging
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from graphslam.missionlog.convert import (
    casts_from_files,
    local_position,
    parse_utc,
    read_metadata,
    seconds_since,
    start_of,
    toml_document,
    write_converted,
)
from graphslam.missionlog.records import MEASUREMENT_TABLES, MissionLog

__all__ = [
    "COLUMN_HELP",
    "MISSION_FILE",
    "import_bundle",
    "read_bundle",
    "write_bundle",
    "write_template",
]

log = logging.getLogger(__name__)

#: The bundle's metadata file.
MISSION_FILE = "mission.toml"

#: What each table holds and each column means (unit, meaning), for the
#: template and docs/import.md; tests check it covers every column.
COLUMN_HELP: dict[str, tuple[str, dict[str, str]]] = {
    "ins": (
        "INS dead reckoning, one row per sample, time_s non-decreasing",
        {
            "time_s": "s since start_time_utc (or time_utc: ISO 8601 UTC)",
            "velocity_east_mps": "m/s, INS velocity east, INS bias included",
            "velocity_north_mps": "m/s, INS velocity north, INS bias included",
            "velocity_down_mps": "m/s, INS velocity DOWN (positive descending)",
            "heading_rad": "rad from north, clockwise (or heading_deg)",
            "pitch_rad": "rad, positive nose up (or pitch_deg)",
            "roll_rad": "rad, positive starboard down (or roll_deg)",
        },
    ),
    "depth": (
        "pressure depth of the sonar array, one row per sample",
        {"time_s": "s (or time_utc)", "depth_m": "m, positive down"},
    ),
    "velocimeter": (
        "sound speed at the sonar array, one row per sample",
        {"time_s": "s (or time_utc)", "speed_mps": "m/s"},
    ),
    "navfix": (
        "absolute position fixes (GNSS at the surface, ...)",
        {
            "time_s": "s (or time_utc)",
            "east_m": "m east of the origin (or latitude_deg, WGS 84)",
            "north_m": "m north of the origin (or longitude_deg, WGS 84)",
            "sigma_m": "m, 1-sigma horizontal error, > 0",
        },
    ),
    "pings": ("FLS ping transmit times, one row per ping", {"time_s": "s (or time_utc)"}),
    "detections": (
        "FLS arrivals from contacts, one row per arrival (each eigenray its own row)",
        {
            "ping_index": "row of the ping in pings.csv (0-based, non-decreasing)",
            "two_way_time_s": "s, two-way travel time, >= 0",
            "elevation_rad": "rad at the sonar, positive UP (or elevation_deg)",
            "bearing_rad": "rad from the vehicle heading, positive to starboard (or bearing_deg)",
            "sigma_time_s": "s, 1-sigma of two_way_time_s, > 0",
            "sigma_elevation_rad": "rad, 1-sigma of elevation, > 0 (or sigma_elevation_deg)",
            "sigma_bearing_rad": "rad, 1-sigma of bearing, > 0 (or sigma_bearing_deg)",
            "detection_id": "integer, the sonar's track label, -1 when none",
        },
    ),
    "fan": (
        "FLS single-ping bathymetry, one row per bottom cell",
        {
            "ping_index": "row of the ping in pings.csv (0-based, non-decreasing)",
            "two_way_time_s": "s, >= 0",
            "elevation_rad": "rad at the sonar, positive UP (or elevation_deg)",
            "bearing_rad": "rad from the vehicle heading, positive to starboard (or bearing_deg)",
        },
    ),
    "casts": (
        "historical sound speed casts, one row per cast (any time order)",
        {
            "time_s": "s, negative before the mission (or time_utc)",
            "east_m": "m east of the origin (or latitude_deg)",
            "north_m": "m north of the origin (or longitude_deg)",
            "group": "text, EOF group (acoustic region)",
        },
    ),
    "cast_nodes": (
        "nodes of the casts: each cast one block, depths strictly increasing",
        {
            "cast_index": "row of the cast in casts.csv (0-based)",
            "depth_m": "m, positive down",
            "speed_mps": "m/s",
        },
    ),
}

_POSITION = {"east_m": "latitude_deg", "north_m": "longitude_deg"}


def _file(table: str) -> str:
    return f"{table}.csv"


# -- reading -------------------------------------------------------------------------


def _rows(path: Path) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """Header line number, header, and (line number, cells) of the rows of a CSV.

    Lines starting with '#' and blank lines are skipped.
    """
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")  # Excel's "CSV UTF-8" starts with a byte-order mark
    except UnicodeDecodeError as error:
        line_no = raw[: error.start].count(b"\n") + 1
        raise ValueError(f"{path.name} line {line_no}: not UTF-8 text ({error.reason})") from None
    numbered = [
        (n, line)
        for n, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not numbered:
        raise ValueError(f"{path.name}: no header row (the column names)")
    parsed = [
        (n, cells)
        for (n, _), cells in zip(numbered, csv.reader(line for _, line in numbered), strict=True)
    ]
    (header_line, header), rows = parsed[0], parsed[1:]
    return header_line, [h.strip() for h in header], rows


def _number(text: str, kind: str, *, where: str):
    text = text.strip()
    if not text:
        raise ValueError(f"{where}: the value is empty")
    try:
        return int(text) if kind == "i" else float(text)
    except ValueError:
        what = "an integer" if kind == "i" else "a number"
        raise ValueError(f"{where}: value '{text}' is not {what}") from None


def _read_table(path: Path, table: str, meta: Mapping) -> tuple[dict, list[int]]:
    """Columns of one bundle CSV (the log's names and units) and each row's line number."""
    columns = MEASUREMENT_TABLES[table].COLUMNS
    header_line, header, rows = _rows(path)
    given = {name: i for i, name in enumerate(header)}
    if len(given) != len(header):
        twice = next(h for h in header if header.count(h) > 1)
        raise ValueError(f"{path.name}: column '{twice}' appears twice in the header")
    source: dict[str, str] = {}  # log column -> the header column that gives it
    for name in columns:
        options = [name]
        if name == "time_s":
            options.append("time_utc")
        if name.endswith("_rad"):
            options.append(name.removesuffix("_rad") + "_deg")
        if table in ("navfix", "casts") and name in _POSITION:
            options.append(_POSITION[name])
        present = [o for o in options if o in given]
        if len(present) > 1:
            raise ValueError(
                f"{path.name}: columns '{present[0]}' and '{present[1]}' give the same "
                f"field '{name}': keep one"
            )
        if not present:
            raise ValueError(
                f"{path.name} line {header_line}: column '{name}' is missing "
                f"(header: {', '.join(header)}; alternatives: {', '.join(options[1:]) or 'none'})"
            )
        source[name] = present[0]
    extra = sorted(set(header) - set(source.values()))
    if extra:
        raise ValueError(
            f"{path.name}: unknown column '{extra[0]}' (the table '{table}' has "
            f"{', '.join(columns)})"
        )
    width = len(header)
    lines = []
    values: dict[str, list] = {h: [] for h in header}
    for line_no, cells in rows:
        if len(cells) != width:
            raise ValueError(
                f"{path.name} line {line_no}: {len(cells)} values, the header names {width}"
            )
        lines.append(line_no)
        for h, cell in zip(header, cells, strict=True):
            values[h].append((line_no, cell))
    out: dict[str, np.ndarray] = {}
    for name, (_, kind) in columns.items():
        column = source[name]
        cells = values[column]

        def where(n, c=column):
            return f"{path.name} line {n} column '{c}'"

        if kind == "U":
            out[name] = np.array([c.strip() for _, c in cells], dtype=np.str_)
        elif column == "time_utc":
            start = start_of(meta, source=f"{path.name} column 'time_utc'")
            stamps = [parse_utc(c, where=where(n)) for n, c in cells]
            out[name] = seconds_since(start, stamps) if stamps else np.zeros(0)
        else:
            if column in _POSITION.values():
                continue  # turned into east/north below, with its partner
            numbers = np.array([_number(c, kind, where=where(n)) for n, c in cells])
            if column.endswith("_deg"):
                numbers = np.deg2rad(numbers)
            out[name] = numbers.astype(np.int64 if kind == "i" else np.float64)
    geodetic = [source.get(k) in _POSITION.values() for k in _POSITION]
    if any(geodetic):
        if not all(geodetic):
            raise ValueError(
                f"{path.name}: give latitude_deg and longitude_deg together, or east_m and north_m"
            )
        degrees = {
            c: np.array(
                [_number(v, "f", where=f"{path.name} line {n} column '{c}'") for n, v in values[c]]
            )
            for c in _POSITION.values()
        }
        out["east_m"], out["north_m"] = local_position(
            meta, degrees["latitude_deg"], degrees["longitude_deg"], source=path.name
        )
    return {k: out[k] for k in columns}, lines


def _read_mission(folder: Path) -> tuple[dict, dict, list]:
    path = folder / MISSION_FILE
    if not path.is_file():
        raise ValueError(f"{folder}: no {MISSION_FILE} (the [meta] and [sensors.*] of the log)")
    try:
        document = tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{MISSION_FILE}: {error}") from None
    unknown = sorted(set(document) - {"meta", "sensors", "casts"})
    if unknown:
        raise ValueError(
            f"{MISSION_FILE}: unknown table [{unknown[0]}] (known: [meta], [sensors.<name>], "
            "[[casts]])"
        )
    meta, sensors = read_metadata(document, source=MISSION_FILE)
    return meta, sensors, document.get("casts", [])


def _read(folder) -> tuple[MissionLog, dict[str, list[str]]]:
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder (a CSV bundle is a folder)")
    meta, sensors, cast_files = _read_mission(folder)
    known = {_file(t) for t in MEASUREMENT_TABLES}
    strays = sorted(p.name for p in folder.glob("*.csv") if p.name not in known)
    if strays:
        raise ValueError(
            f"{folder / strays[0]}: not a table of the bundle "
            f"(expected: {', '.join(sorted(known))})"
        )
    tables, origins = {}, {}
    for table, cls in MEASUREMENT_TABLES.items():
        path = folder / _file(table)
        if path.is_file():
            columns, lines = _read_table(path, table, meta)
            tables[table] = cls(**columns)
            origins[table] = [f"{path.name} line {n}" for n in lines]
        else:
            tables[table] = cls.empty()
            origins[table] = []
            log.info("%s: no %s, table '%s' is empty", folder, path.name, table)
    if cast_files:
        if len(tables["casts"]) or len(tables["cast_nodes"]):
            raise ValueError(
                f"{MISSION_FILE}: [[casts]] names cast files and casts.csv/cast_nodes.csv "
                "hold casts too: give the casts one way"
            )
        casts, nodes = casts_from_files(cast_files, meta=meta, base=folder, source=MISSION_FILE)
        tables["casts"] = MEASUREMENT_TABLES["casts"](**casts)
        tables["cast_nodes"] = MEASUREMENT_TABLES["cast_nodes"](**nodes)
        origins["casts"] = [f"{MISSION_FILE} [[casts]] entry {k}" for k in range(len(cast_files))]
        origins["cast_nodes"] = [
            f"{MISSION_FILE} [[casts]] entry {k}" for k in tables["cast_nodes"].cast_index
        ]
    return MissionLog(meta=meta, sensors=sensors, **tables), origins


def read_bundle(folder) -> MissionLog:
    """The mission log a CSV bundle describes (not yet validated: see :func:`import_bundle`).

    Raises
    ------
    ValueError
        Naming the file, line, column and value: a missing or unknown file
        or column, a value that is not a number, a row of the wrong length,
        a time without ``start_time_utc``, a latitude without an origin.
    """
    return _read(folder)[0]


def import_bundle(folder, out) -> Path:
    """Read a CSV bundle and write it as a mission log at ``out``; returns ``out``.

    The log writer's validation applies (``docs/mission_log.md``,
    "Validation rules"); a row that breaks a rule is named by its CSV file
    and line as well as its table and row.
    """
    log_, origins = _read(folder)

    def origin(table: str, row: int) -> str | None:
        places = origins.get(table, [])
        return places[row] if row < len(places) else None

    return write_converted(log_, out, origin=origin)


# -- writing -----------------------------------------------------------------------------


def _cell(value) -> str:
    if isinstance(value, float | np.floating):
        return repr(float(value))  # shortest text that reads back to the same float
    return str(value)


def write_bundle(log_: MissionLog, folder) -> Path:
    """Write ``log_``'s measurement tables and metadata as a CSV bundle (truth left out).

    Floats are written by ``repr``, so :func:`read_bundle` gives back the
    same numbers bit for bit. Returns the folder.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if log_.truth is not None:
        log.info("write_bundle: the log's truth is not part of a bundle and is left out")
    for table, data in log_.tables().items():
        columns = data.columns()
        with (folder / _file(table)).open("w", newline="", encoding="utf-8") as stream:
            writer = csv.writer(stream, lineterminator="\n")
            writer.writerow(columns)
            for row in zip(*(c.tolist() for c in columns.values()), strict=True):
                writer.writerow([_cell(v) for v in row])
    document = {"meta": dict(log_.meta)}
    document.update({f"sensors.{name}": dict(v) for name, v in log_.sensors.items()})
    header = "Mission metadata of a graphslam CSV bundle (docs/import.md)"
    text = toml_document(document, header=header)
    (folder / MISSION_FILE).write_text(text, encoding="utf-8")
    return folder


_MISSION_TEMPLATE = """\
# Mission metadata of a graphslam CSV bundle (docs/import.md).
# Every key of [meta] becomes a root attribute of the log; values are strings,
# integers or floats. Lines starting with # are comments.

[meta]
# origin_latitude_deg = 43.0125          # local frame origin, degrees north (WGS 84)
# origin_longitude_deg = 9.85            # degrees east
# start_time_utc = "2023-05-17T09:30:00Z"  # every time_s counts from it (ISO 8601 UTC)
# scenario = "sea trial 2023-05-17, run 4"
# description = "converted from the vehicle's recordings"

# Sensor metadata, one table per sensor: noise figures and settings in SI units,
# the unit in the key. The smoother reads these (docs/mission_log.md, Sensors).
# [sensors.fls]
# sigma_time_s = 2e-4
# sigma_elevation_rad = 0.009
# sigma_bearing_rad = 0.005
# [sensors.ins]
# [sensors.depth]
# [sensors.velocimeter]
# [sensors.navfix]

# Casts may come from instrument files (EDF, asvp, svp, cnv, calc, csv)
# instead of casts.csv and cast_nodes.csv, one [[casts]] per cast:
# [[casts]]
# file = "casts/T5_00004.EDF"   # relative to this folder
# group = "shelf"                # EOF group (acoustic region)
# # position and time default to the file's own; else east_m/north_m or
# # latitude_deg/longitude_deg, and time_s or time_utc
"""


def write_template(folder) -> Path:
    """Write an empty, commented bundle into ``folder`` (created; existing files refused)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = [MISSION_FILE] + [_file(t) for t in MEASUREMENT_TABLES]
    existing = [n for n in names if (folder / n).exists()]
    if existing:
        raise ValueError(f"{folder / existing[0]}: exists; the template does not overwrite files")
    (folder / MISSION_FILE).write_text(_MISSION_TEMPLATE, encoding="utf-8")
    for table, cls in MEASUREMENT_TABLES.items():
        what, help_ = COLUMN_HELP[table]
        width = max(len(c) for c in cls.COLUMNS)
        lines = [f"# {_file(table)}: {what}.", "# Columns (any order; the header row is required):"]
        lines += [f"#   {c:<{width}}  {help_[c]}" for c in cls.COLUMNS]
        lines += ["# A data set without this table keeps only the header row."]
        lines += [",".join(cls.COLUMNS)]
        (folder / _file(table)).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return folder
