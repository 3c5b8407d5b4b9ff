"""Readers for sound speed, CTD and XBT cast files, each returned as a validated :class:`Cast`.

Survey instruments write their casts in their own text formats: plain CSV,
Lockheed Martin Sippican MK21 export (``.EDF``: XBT, XSV and XCTD), Kongsberg SIS
``.asvp``, CARIS ``[SVP_VERSION_2]`` ``.svp`` (several casts per file),
Sea-Bird ``.cnv`` and AML ``.calc``. This module turns each into a
:class:`Cast`: a :class:`~graphslam.acoustics.ssp.SoundSpeedProfile` with
strictly increasing depth plus the time, position, temperature and salinity
the file holds. Every reader applies the same row validation: rows with
non-finite values, rows the instrument
flagged, physically impossible temperature, salinity or sound speed, and rows
that do not deepen the cast are dropped, counted in ``Cast.dropped_rows``,
described in ``Cast.notes`` and logged as warnings; a file that cannot be
parsed raises ``ValueError`` naming the file, line, field and value. Sound
speed missing from a file is computed by TEOS-10 (``gsw``, IOC et al. 2010).
The module deliberately leaves everything downstream to others: no spike
editing, smoothing, thinning, extension to the seabed or blending of casts
(:mod:`graphslam.acoustics.ssp`, :mod:`graphslam.acoustics.eof`), and no
writers.

Examples
--------
>>> import pathlib, tempfile
>>> with tempfile.TemporaryDirectory() as folder:
...     path = pathlib.Path(folder) / "cast.csv"
...     _ = path.write_text("depth_m,speed_mps\\n0,1500.0\\n10,1499.5\\n")
...     [cast] = read_cast(path)
>>> cast.profile.n_nodes, float(cast.profile.speed(5.0))
(2, 1499.75)
"""

from __future__ import annotations

import codecs
import datetime as dt
import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphslam.acoustics.ssp import (
    MAX_SPEED_MPS,
    MIN_SPEED_MPS,
    SoundSpeedProfile,
    sound_speed_teos10,
)

__all__ = [
    "COASTAL_SALINITY_RANGE_PSU",
    "DEFAULT_ASSUMED_SALINITY_PSU",
    "EDF_GOOD_STATUS",
    "MAX_TEMPERATURE_C",
    "MIN_TEMPERATURE_C",
    "NOMINAL_LATITUDE_DEG",
    "OPEN_OCEAN_SALINITY_RANGE_PSU",
    "Cast",
    "read_asvp",
    "read_calc",
    "read_caris_svp",
    "read_cast",
    "read_cnv",
    "read_csv_cast",
    "read_edf",
]

log = logging.getLogger(__name__)

#: In-situ temperature accepted, deg C: ``MIN_TEMPERATURE_C < T <= MAX_TEMPERATURE_C``.
#: Tuned for temperate and tropical casts: a reading at or below 0 degC there is
#: a dropout (the MK21 writes 0.00) or a broken XBT wire (the sample T-5 reads a
#: constant -2.53 degC after its break), not water. Polar casts would need a
#: lower bound near -2 degC.
MIN_TEMPERATURE_C = 0.0
MAX_TEMPERATURE_C = 40.0

#: Practical salinity (PSS-78) accepted from open-ocean probes (Sippican XCTD):
#: open-ocean water lies within about 32-41 (river plumes and polar melt water
#: aside); below 30 is a conductivity dropout (the MK21 writes 0.00), above 42
#: a spike.
OPEN_OCEAN_SALINITY_RANGE_PSU = (30.0, 42.0)

#: Practical salinity accepted from CTDs that also profile bays and estuaries
#: (Sea-Bird ``.cnv``): the bay water of the sample file is about 11. Below 1 the
#: conductivity cell is taken to be out of the water.
COASTAL_SALINITY_RANGE_PSU = (1.0, 42.0)

#: Salinity assumed for temperature-only probes (XBT) when the caller gives none.
DEFAULT_ASSUMED_SALINITY_PSU = 35.0

#: MK21 status word of a clean sample. Other values (8001, 8002, 8003 in the
#: sample XCTD, a "noise reduced" export) mark samples the MK21 flagged: their
#: scatter about a running median in T, S and sound speed is 10-30 times that
#: of status-8000 samples there.
EDF_GOOD_STATUS = "8000"

#: Latitude used to turn pressure into depth (and back) when a file has no
#: position; gravity varies 0.5 % pole to equator, so depth is off by < 0.3 %
#: (1 cm in the 4 m sample cnv cast).
NOMINAL_LATITUDE_DEG = 45.0


@dataclass(frozen=True, kw_only=True, eq=False)
class Cast:
    """One sound speed cast as read from an instrument file, after validation.

    ``eq=False``: casts hold arrays, so equality is identity.

    Attributes
    ----------
    profile : SoundSpeedProfile
        Depth (m, positive down, strictly increasing) and sound speed (m/s).
    time : numpy.datetime64 or None
        Time of the cast, UTC (millisecond unit); None if the file has none.
    latitude_deg, longitude_deg : float or None
        Position, decimal degrees, north and east positive; None if absent.
    temperature_c : numpy.ndarray or None, shape (n,)
        In-situ temperature (deg C, ITS-90) at the profile nodes, if measured.
    salinity_psu : numpy.ndarray or None, shape (n,)
        Practical salinity (PSS-78) at the profile nodes, if measured or
        computed from conductivity; None when it was assumed (see ``notes``).
    source : str
        File name, with ``" section k"`` (1-based) for multi-section files.
    instrument : str
        Instrument or format, e.g. ``"Sippican XCTD-1"``, ``"Kongsberg asvp"``.
    dropped_rows : int
        Number of data rows rejected by validation.
    notes : tuple of str
        Why rows were dropped and which assumptions were made.
    """

    profile: SoundSpeedProfile
    time: np.datetime64 | None
    latitude_deg: float | None
    longitude_deg: float | None
    temperature_c: np.ndarray | None
    salinity_psu: np.ndarray | None
    source: str
    instrument: str
    dropped_rows: int
    notes: tuple[str, ...]

    def __post_init__(self) -> None:
        for name in ("temperature_c", "salinity_psu"):
            values = getattr(self, name)
            if values is None:
                continue
            values = np.array(values, dtype=float)
            if values.shape != self.profile.depth_m.shape:
                raise ValueError(
                    f"Cast {self.source}: {name} has shape {values.shape}, "
                    f"the profile {self.profile.depth_m.shape}"
                )
            values.setflags(write=False)
            object.__setattr__(self, name, values)


# -- reading text ------------------------------------------------------------


def _read_lines(path) -> tuple[str, list[str]]:
    """File name and its lines.

    Latin-1 never fails and keeps ASCII as is (EDF headers use it). A file
    that starts with a UTF-8 byte-order mark (Excel's "CSV UTF-8") is UTF-8
    and the mark is not part of its first line.
    """
    path = Path(path)
    raw = path.read_bytes()
    if raw.startswith(codecs.BOM_UTF8):
        try:
            return path.name, raw[len(codecs.BOM_UTF8) :].decode("utf-8").splitlines()
        except UnicodeDecodeError as error:
            line_no = raw[: error.start + len(codecs.BOM_UTF8)].count(b"\n") + 1
            raise _error(
                path.name, line_no, "encoding", "UTF-8 byte-order mark", f"but {error.reason}"
            ) from None
    return path.name, raw.decode("latin-1").splitlines()


def _error(name: str, line_no: int, field_name: str, value: str, problem: str) -> ValueError:
    return ValueError(f"{name} line {line_no}: field '{field_name}' value '{value}' {problem}")


def _number(text: str, *, name: str, line_no: int, field_name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise _error(name, line_no, field_name, text, "is not a number") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_data_row(text: str) -> bool:
    """Two or more numbers and nothing else: a data row, not header text."""
    tokens = text.replace(",", " ").split()
    return len(tokens) >= 2 and all(_is_number(t) for t in tokens)


def _table(
    name: str,
    rows: Sequence[tuple[int, str]],
    fields: Sequence[str],
    *,
    last_line: int,
    text_fields: Sequence[str] = (),
    sep: str | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Parse numbered data lines into columns.

    Every row must have exactly ``len(fields)`` values; ``text_fields`` are
    kept as strings, all others must be numbers. Returns the line numbers and
    a dict of columns. ``last_line`` is the line an error about no rows names.
    """
    if not rows:
        raise _error(name, last_line, "data", "", "is missing: no data rows after the header")
    columns: dict[str, list] = {f: [] for f in fields}
    for line_no, line in rows:
        values = [v.strip() for v in line.split(sep)]
        if len(values) < len(fields):
            missing = fields[len(values)]
            raise _error(
                name,
                line_no,
                missing,
                "",
                f"is missing (row has {len(values)} of {len(fields)} fields; truncated file?)",
            )
        if len(values) > len(fields):
            raise _error(
                name,
                line_no,
                "row",
                line.strip(),
                f"has {len(values)} fields, expected {len(fields)} ({', '.join(fields)})",
            )
        for f, v in zip(fields, values, strict=True):
            if f in text_fields:
                columns[f].append(v)
            else:
                columns[f].append(_number(v, name=name, line_no=line_no, field_name=f))
    line_nos = np.array([n for n, _ in rows], dtype=int)
    return line_nos, {
        f: np.array(v, dtype=object if f in text_fields else float) for f, v in columns.items()
    }


def _deg_min(degrees: str, minutes: str, hemisphere: str) -> float:
    """Decimal degrees from degrees, decimal minutes and N/S/E/W."""
    value = float(degrees) + float(minutes) / 60.0
    return -value if hemisphere.upper() in "SW" else value


def _dms(text: str) -> float:
    """Decimal degrees from ``[-]dd:mm:ss.ss`` or a plain decimal number."""
    if ":" not in text:
        return float(text)
    sign = -1.0 if text.strip().startswith("-") else 1.0
    d, m, s = (abs(float(p)) for p in text.split(":"))
    return sign * (d + m / 60.0 + s / 3600.0)


def _utc(value: dt.datetime) -> np.datetime64:
    return np.datetime64(value.replace(tzinfo=None), "ms")


# -- validation, shared by every reader ---------------------------------------


def _line_list(line_nos: np.ndarray, limit: int = 6) -> str:
    """``"lines 5-9, 12, ..."``: consecutive runs of line numbers, at most ``limit`` runs."""
    runs: list[tuple[int, int]] = []
    for n in (int(x) for x in line_nos):
        if runs and n == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], n)
        else:
            runs.append((n, n))
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:limit])
    if len(runs) > limit:
        text += ", ..."
    return ("line " if len(line_nos) == 1 else "lines ") + text


def _monotone(depth_m: np.ndarray, keep: str) -> tuple[np.ndarray, np.ndarray]:
    """Masks (kept, upcast) selecting a strictly deepening cast.

    ``keep="first"`` keeps each row deeper than every row before it: the
    first passage through each depth. ``keep="last"`` drops the rows after
    the deepest one (the upcast) and keeps each earlier row shallower than
    every row after it up to the deepest: the last passage through each
    depth, i.e. the final descent, which skips a surface soak.
    """
    n = depth_m.size
    if keep == "first":
        previous_max = np.concatenate(([-np.inf], np.maximum.accumulate(depth_m)[:-1]))
        return depth_m > previous_max, np.zeros(n, dtype=bool)
    deepest = int(np.argmax(depth_m)) if n else -1
    upcast = np.arange(n) > deepest
    down = depth_m[: deepest + 1]
    later_min = np.concatenate((np.minimum.accumulate(down[::-1])[::-1][1:], [np.inf]))
    kept = np.zeros(n, dtype=bool)
    kept[: deepest + 1] = down < later_min
    return kept, upcast


_NOT_DEEPENING = {
    "first": "depth not below every earlier row (depth reversals, repeated depths)",
    "last": "not the last passage through its depth before the deepest sample "
    "(surface soak, depth reversals)",
}


def _validated_cast(
    *,
    name: str,
    source: str,
    instrument: str,
    line_no: np.ndarray,
    depth_m: np.ndarray,
    speed_mps: np.ndarray,
    temperature_c: np.ndarray | None = None,
    salinity_psu: np.ndarray | None = None,
    salinity_range_psu: tuple[float, float] | None = None,
    flagged: tuple[np.ndarray, str] | None = None,
    keep: str = "first",
    time: np.datetime64 | None = None,
    latitude_deg: float | None = None,
    longitude_deg: float | None = None,
    notes: Sequence[str] = (),
    reference_speed: tuple[np.ndarray, str] | None = None,
) -> Cast:
    """Apply the row rules, log and note what they drop, and build the Cast.

    Rules, in order (a row is counted under the first rule it fails):
    instrument flag (``flagged``: mask of bad rows and a description);
    non-finite depth, speed, temperature or salinity; temperature outside
    (MIN_TEMPERATURE_C, MAX_TEMPERATURE_C]; salinity outside
    ``salinity_range_psu`` (not checked when None, e.g. assumed); sound speed
    outside [MIN_SPEED_MPS, MAX_SPEED_MPS]; then, among the rows left, depth
    not strictly increasing (see :func:`_monotone` for ``keep``).
    ``reference_speed`` (values per row, description) is a second sound
    speed the file implies; its RMS difference from the kept profile is noted.

    Raises
    ------
    ValueError
        When fewer than two rows survive.
    """
    n = depth_m.size
    rules: list[tuple[np.ndarray, str]] = []
    if flagged is not None:
        rules.append(flagged)
    present = [depth_m, speed_mps] + [a for a in (temperature_c, salinity_psu) if a is not None]
    rules.append((~np.all([np.isfinite(a) for a in present], axis=0), "non-finite values"))
    with np.errstate(invalid="ignore"):
        if temperature_c is not None:
            rules.append(
                (
                    ~((temperature_c > MIN_TEMPERATURE_C) & (temperature_c <= MAX_TEMPERATURE_C)),
                    f"temperature outside ({MIN_TEMPERATURE_C:g}, {MAX_TEMPERATURE_C:g}] degC",
                )
            )
        if salinity_psu is not None and salinity_range_psu is not None:
            lo, hi = salinity_range_psu
            rules.append(
                (
                    ~((salinity_psu >= lo) & (salinity_psu <= hi)),
                    f"salinity outside [{lo:g}, {hi:g}] PSU",
                )
            )
        rules.append(
            (
                ~((speed_mps >= MIN_SPEED_MPS) & (speed_mps <= MAX_SPEED_MPS)),
                f"sound speed outside [{MIN_SPEED_MPS:g}, {MAX_SPEED_MPS:g}] m/s",
            )
        )

    good = np.ones(n, dtype=bool)
    drops: list[tuple[np.ndarray, str]] = []
    for bad, reason in rules:
        hit = good & bad
        drops.append((hit, reason))
        good &= ~hit
    index = np.flatnonzero(good)
    kept_sub, upcast_sub = _monotone(depth_m[index], keep)
    upcast = np.zeros(n, dtype=bool)
    upcast[index[upcast_sub]] = True
    drops.append((upcast, "the upcast (after the deepest sample)"))
    reversed_ = np.zeros(n, dtype=bool)
    reversed_[index[~kept_sub & ~upcast_sub]] = True
    drops.append((reversed_, _NOT_DEEPENING[keep]))
    good[index[~kept_sub]] = False

    all_notes = list(notes)
    for hit, reason in drops:
        count = int(hit.sum())
        if count:
            rows = "row" if count == 1 else "rows"
            text = f"dropped {count} {rows}: {reason} ({_line_list(line_no[hit])})"
            log.warning("%s: %s", source, text)
            all_notes.append(text)
    kept = np.flatnonzero(good)
    if kept.size < 2:
        last = int(line_no[-1]) if n else 1
        raise ValueError(
            f"{name} line {last}: field 'data' value '{kept.size} valid rows' is fewer than "
            f"the 2 a profile needs ({'; '.join(all_notes) or f'{n} rows read'})"
        )
    if reference_speed is not None:
        other, what = reference_speed
        difference = other[kept] - speed_mps[kept]
        rms = float(np.sqrt(np.mean(difference[np.isfinite(difference)] ** 2)))
        all_notes.append(f"{what} differs from the profile by {rms:.2f} m/s RMS")
    return Cast(
        profile=SoundSpeedProfile(depth_m=depth_m[kept], speed_mps=speed_mps[kept], source=source),
        time=time,
        latitude_deg=latitude_deg,
        longitude_deg=longitude_deg,
        temperature_c=None if temperature_c is None else temperature_c[kept],
        salinity_psu=None if salinity_psu is None else salinity_psu[kept],
        source=source,
        instrument=instrument,
        dropped_rows=int(n - kept.size),
        notes=tuple(all_notes),
    )


def _teos10_speed(
    depth_m: np.ndarray,
    temperature_c: np.ndarray,
    salinity_psu,
    *,
    latitude_deg: float | None,
    longitude_deg: float | None,
    notes: list[str],
) -> np.ndarray:
    """TEOS-10 sound speed (m/s); reference-composition salinity when the position is unknown.

    With a position this is :func:`~graphslam.acoustics.ssp.sound_speed_teos10`.
    Without one, TEOS-10's advice is Absolute Salinity = Reference Salinity
    (``gsw.SR_from_SP``). The anomaly it ignores is about 0.02 g/kg in the
    open ocean and 0.07 g/kg in the Baltic (0.02-0.09 m/s on the gsw check
    casts). Pressure comes from depth at :data:`NOMINAL_LATITUDE_DEG`, which
    is exact when the depth was made from pressure at that latitude (cnv) and
    otherwise off by < 0.3 % of pressure (about 0.3 m/s at 6000 m).
    """
    with np.errstate(invalid="ignore"):
        if latitude_deg is not None and longitude_deg is not None:
            return sound_speed_teos10(
                depth_m,
                temperature_c,
                salinity_psu,
                latitude_deg=latitude_deg,
                longitude_deg=longitude_deg,
            )
        import gsw

        notes.append(
            "no position in the file: TEOS-10 sound speed with Reference Salinity "
            f"(gsw.SR_from_SP) and pressure at latitude {NOMINAL_LATITUDE_DEG:g} deg"
        )
        pressure_dbar = gsw.p_from_z(-np.asarray(depth_m, dtype=float), NOMINAL_LATITUDE_DEG)
        sa = gsw.SR_from_SP(np.asarray(salinity_psu, dtype=float))
        ct = gsw.CT_from_t(sa, temperature_c, pressure_dbar)
        return np.asarray(gsw.sound_speed(sa, ct, pressure_dbar), dtype=float)


# -- CSV -----------------------------------------------------------------------

_CSV_HEADER = ("depth_m", "speed_mps")


def read_csv_cast(path) -> list[Cast]:
    """Read a two-column CSV cast: depth (m), sound speed (m/s).

    Lines starting with ``#`` and blank lines are ignored; an optional first
    line ``depth_m,speed_mps`` names the columns. The file carries no time or
    position.

    Returns
    -------
    list of Cast
        One cast.

    Raises
    ------
    ValueError
        Unknown header, a row without two numbers, or fewer than 2 valid rows.
    """
    name, lines = _read_lines(path)
    rows = [(i, s) for i, s in enumerate(lines, 1) if s.strip() and not s.lstrip().startswith("#")]
    if rows and not _is_number(rows[0][1].split(",")[0]):
        line_no, header = rows.pop(0)
        cells = tuple(c.strip() for c in header.split(","))
        if cells != _CSV_HEADER:
            raise _error(name, line_no, "header", header.strip(), f"is not {','.join(_CSV_HEADER)}")
    line_no, col = _table(name, rows, _CSV_HEADER, last_line=len(lines), sep=",")
    return [
        _validated_cast(
            name=name,
            source=name,
            instrument="CSV depth/speed",
            line_no=line_no,
            depth_m=col["depth_m"],
            speed_mps=col["speed_mps"],
        )
    ]


# -- Sippican MK21 EDF ---------------------------------------------------------

# Header column names (lower case, substring) -> our fields.
_EDF_FIELDS = (
    ("depth", "depth_m"),
    ("temperature", "temperature_c"),
    ("conductivity", "conductivity"),
    ("salinity", "salinity_psu"),
    ("sound velocity", "speed_mps"),
    ("density", "density"),
    ("status", "status"),
    ("resistance", "resistance"),
    ("time", "elapsed_s"),
)
_DEG_MIN = re.compile(r"^\s*(\d+)\s+(\d+(?:\.\d*)?)\s*([NSEW])\s*$", re.IGNORECASE)


def _edf_field(label: str) -> str:
    lower = label.lower()
    for key, field_name in _EDF_FIELDS:
        if key in lower:
            return field_name
    return lower.strip()


# Header salinity of a temperature-only probe: newer exports write
# ``Salinity : 33.00 ppt`` under ``// Information - XBT``, older ones the
# comment ``// Sound velocity derived with assumed salinity: 35.00 ppt``.
_EDF_SALINITY = re.compile(
    r"^(?://\s*Sound velocity derived with assumed salinity|Salinity)\s*:\s*(?P<value>\S+)"
    r"\s*(?P<unit>ppt|psu)?\s*$",
    re.IGNORECASE,
)


def _edf_header_salinity(name: str, lines: list[str], last_line: int) -> tuple[float, str] | None:
    """(salinity, where) of the header's salinity line, or None; a bad one raises ValueError."""
    for line_no, line in enumerate(lines[: last_line - 1], 1):
        match = _EDF_SALINITY.match(line.strip())
        if match is None:
            continue
        value = match.group("value")
        salinity = _number(value, name=name, line_no=line_no, field_name="salinity")
        if not 0.0 <= salinity <= OPEN_OCEAN_SALINITY_RANGE_PSU[1]:
            raise _error(
                name,
                line_no,
                "salinity",
                value,
                f"is not a practical salinity in [0, {OPEN_OCEAN_SALINITY_RANGE_PSU[1]:g}]",
            )
        return salinity, f"the MK21 header ('{line.strip()}', line {line_no})"
    return None


def read_edf(path, *, assumed_salinity_psu: float | None = None) -> list[Cast]:
    """Read a Lockheed Martin Sippican MK21 export data file (EDF): XBT, XSV, XCTD.

    Header lines ``Key : value`` give the launch date (mm/dd/yyyy) and time
    (taken as UTC), latitude and longitude (degrees, decimal minutes,
    N/S/E/W) and probe type. Columns come either from a ``Depth (m) -
    Temperature (C) - ...`` line (older exports) or from ``FieldN : name``
    lines ended by ``// Data`` (newer exports). Salinity labelled ppt is
    taken as practical salinity.

    Sound speed, by what the probe measures:

    - salinity and temperature (XCTD): the MK21's own sound velocity column
      (TEOS-10 from T and S without one; the RMS difference between the two
      is noted);
    - temperature only (XBT): TEOS-10 from T and one salinity at every
      depth: ``assumed_salinity_psu`` if given, else the salinity the
      operator entered in the MK21, read from the header (``Salinity :
      33.00 ppt``, or ``// Sound velocity derived with assumed salinity:
      35.00 ppt`` in older exports), else
      :data:`DEFAULT_ASSUMED_SALINITY_PSU`. The MK21's own sound velocity
      column is not used; its RMS difference from the profile is noted;
    - sound speed itself (XSV-01/02, no temperature column): the file's
      sound velocity column as measured.

    Rows whose status differs from :data:`EDF_GOOD_STATUS` are dropped;
    measured salinity must lie in :data:`OPEN_OCEAN_SALINITY_RANGE_PSU`; the
    shared row validation drops sound speeds outside the physical band
    (the zeros an XSV writes after its wire breaks).

    Parameters
    ----------
    path : str or path-like
    assumed_salinity_psu : float, optional
        Practical salinity (PSS-78) assumed at every depth for probes
        without conductivity (XBT), overriding the header's; ignored for
        XCTD and XSV.

    Returns
    -------
    list of Cast
        One cast. When salinity was assumed, ``salinity_psu`` is None and
        ``notes`` says which value and where it came from.
    """
    name, lines = _read_lines(path)
    header: dict[str, tuple[int, str]] = {}
    numbered_fields: dict[int, str] = {}
    columns: list[str] | None = None
    first_data = len(lines) + 1
    for line_no, line in enumerate(lines, 1):
        text = line.strip()
        if text == "// Data":
            columns = [numbered_fields[k] for k in sorted(numbered_fields)]
        elif text.startswith("Depth (m)"):
            columns = [_edf_field(c) for c in text.split(" - ")]
        elif _is_data_row(text):
            raise _error(
                name,
                line_no,
                "header",
                text,
                "is a data row before any column "
                "header ('Depth (m) - ...' line or '// Data' marker)",
            )
        elif not text.startswith("//"):
            key, sep, value = (part.strip() for part in text.partition(":"))
            if sep:
                header[key] = (line_no, value)
                if re.fullmatch(r"Field\d+", key):
                    numbered_fields[int(key[5:])] = _edf_field(value)
        if columns is not None:
            first_data = line_no + 1
            break
    if not columns:
        raise _error(
            name,
            len(lines),
            "header",
            "",
            "is missing: no 'Depth (m) - ...' column line or '// Data' marker with 'FieldN' lines",
        )
    if "depth_m" not in columns or not ({"temperature_c", "speed_mps"} & set(columns)):
        missing = "depth" if "depth_m" not in columns else "temperature or sound velocity"
        raise _error(name, first_data - 1, "header", ", ".join(columns), f"has no {missing} column")
    max_salinity = OPEN_OCEAN_SALINITY_RANGE_PSU[1]
    if assumed_salinity_psu is not None and not 0.0 <= assumed_salinity_psu <= max_salinity:
        raise ValueError(
            f"{name}: assumed_salinity_psu = {assumed_salinity_psu} is not in [0, {max_salinity:g}]"
        )

    rows = [(i, lines[i - 1]) for i in range(first_data, len(lines) + 1) if lines[i - 1].strip()]
    line_no, col = _table(name, rows, columns, last_line=len(lines), text_fields=("status",))
    notes: list[str] = []
    position: dict[str, float | None] = {"Latitude": None, "Longitude": None}
    for key in position:
        k_line, value = header.get(key, (0, ""))
        if value:
            match = _DEG_MIN.match(value)
            if match is None:
                raise _error(name, k_line, key.lower(), value, "is not 'degrees minutes N/S/E/W'")
            position[key] = _deg_min(*match.groups())
    latitude, longitude = position["Latitude"], position["Longitude"]
    time = None
    if "Date of Launch" in header:
        d_line, date_text = header["Date of Launch"]
        stamp = f"{date_text} {header.get('Time of Launch', (d_line, '00:00:00'))[1]}"
        try:
            time = _utc(dt.datetime.strptime(stamp, "%m/%d/%Y %H:%M:%S"))
        except ValueError:
            raise _error(name, d_line, "date", stamp, "is not 'mm/dd/yyyy hh:mm:ss'") from None
        notes.append("launch time from the MK21 header, taken as UTC")

    depth = col["depth_m"]
    temperature = col.get("temperature_c")
    salinity = col.get("salinity_psu")
    file_speed = col.get("speed_mps")
    probe = header.get("Probe Type", (0, "unknown probe"))[1]
    reference = None
    if temperature is None:
        speed = file_speed
        notes.append(
            f"sound speed measured by the probe ({probe}): the file's Sound Velocity column; "
            "no temperature or salinity"
        )
    elif salinity is not None:
        teos10 = _teos10_speed(
            depth,
            temperature,
            salinity,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
        )
        if file_speed is not None:
            speed = file_speed
            reference = (teos10, "TEOS-10 from the measured T and S")
            notes.append("sound speed from the file's Sound Velocity column (measured T and S)")
        else:
            speed = teos10
            notes.append("sound speed by TEOS-10 from the measured T and S")
    else:
        from_header = _edf_header_salinity(name, lines, first_data)
        if assumed_salinity_psu is not None:
            assumed, where = assumed_salinity_psu, "the caller (assumed_salinity_psu)"
            if from_header is not None and from_header[0] != assumed_salinity_psu:
                where += f", not the {from_header[0]:g} of {from_header[1]}"
        elif from_header is not None:
            assumed, where = from_header
        else:
            assumed = DEFAULT_ASSUMED_SALINITY_PSU
            where = "the default (no salinity in the header)"
        speed = _teos10_speed(
            depth,
            temperature,
            assumed,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
        )
        notes.append(
            f"salinity assumed: {assumed:g} PSU at every depth (temperature-only probe), "
            f"from {where}; sound speed by TEOS-10 from T and that salinity"
        )
        if file_speed is not None:
            entered = "an unstated salinity" if from_header is None else f"{from_header[0]:g} PSU"
            reference = (
                file_speed,
                f"the file's own Sound Velocity column (MK21, with {entered}; not used)",
            )
    flagged = None
    if "status" in col:
        flagged = (
            col["status"] != EDF_GOOD_STATUS,
            f"MK21 status other than {EDF_GOOD_STATUS} (sample flagged by the MK21)",
        )
    return [
        _validated_cast(
            name=name,
            source=name,
            instrument=f"Sippican {probe}",
            line_no=line_no,
            depth_m=depth,
            speed_mps=speed,
            temperature_c=temperature,
            salinity_psu=salinity,
            salinity_range_psu=OPEN_OCEAN_SALINITY_RANGE_PSU,
            flagged=flagged,
            time=time,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
            reference_speed=reference,
        )
    ]


# -- Kongsberg SIS asvp --------------------------------------------------------

_ASVP_HEADER = re.compile(r"^\(\s*SoundVelocity\s+(?P<body>.*?)\s*\)\s*$")


def read_asvp(path) -> list[Cast]:
    """Read a Kongsberg SIS ``.asvp`` sound velocity profile.

    Line 1 is ``( SoundVelocity 1.0 0 YYYYMMDDHHMM[SS] lat lon ... count )``
    (time taken as UTC, decimal degrees, ``count`` data rows), followed by
    ``depth speed`` rows in m and m/s. A count that disagrees with the rows
    read is noted, not fatal.

    Returns
    -------
    list of Cast
        One cast.
    """
    name, lines = _read_lines(path)
    match = _ASVP_HEADER.match(lines[0]) if lines else None
    if match is None:
        raise _error(
            name, 1, "header", lines[0].strip() if lines else "", "is not '( SoundVelocity ... )'"
        )
    tokens = match.group("body").split()
    if len(tokens) < 5:
        raise _error(name, 1, "header", lines[0].strip(), "has fewer than 5 fields")
    stamp = tokens[2]
    try:
        time = _utc(
            dt.datetime.strptime(stamp, "%Y%m%d%H%M%S" if len(stamp) == 14 else "%Y%m%d%H%M")
        )
    except ValueError:
        raise _error(name, 1, "time", stamp, "is not YYYYMMDDHHMM[SS]") from None
    latitude = _number(tokens[3], name=name, line_no=1, field_name="latitude")
    longitude = _number(tokens[4], name=name, line_no=1, field_name="longitude")
    rows = [(i, s) for i, s in enumerate(lines[1:], 2) if s.strip()]
    line_no, col = _table(name, rows, ("depth_m", "speed_mps"), last_line=len(lines))
    notes = ["time from the header, taken as UTC"]
    if tokens[-1].isdigit() and int(tokens[-1]) != len(rows):
        notes.append(f"header announces {int(tokens[-1])} rows, the file has {len(rows)}")
        log.warning("%s: %s", name, notes[-1])
    return [
        _validated_cast(
            name=name,
            source=name,
            instrument="Kongsberg asvp",
            line_no=line_no,
            depth_m=col["depth_m"],
            speed_mps=col["speed_mps"],
            time=time,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
        )
    ]


# -- CARIS SVP -----------------------------------------------------------------

_CARIS_SECTION = re.compile(
    r"^Section\s+(?P<year>\d{4})-(?P<doy>\d{1,3})\s+(?P<time>\d{1,2}:\d{2}(?::\d{2})?)"
    r"(?:\s+(?P<lat>\S+)\s+(?P<lon>\S+))?"
)


def read_caris_svp(path) -> list[Cast]:
    """Read every section of a CARIS ``[SVP_VERSION_2]`` ``.svp`` file.

    Line 1 is ``[SVP_VERSION_2]``, line 2 the file name it was written as;
    each section starts ``Section yyyy-ddd hh:mm:ss lat lon [comment]``
    (day of year, UTC, ``[-]dd:mm:ss.ss``) and holds ``depth speed`` rows.

    Returns
    -------
    list of Cast
        One cast per section, in file order; ``source`` is
        ``"<file> section k"`` with k from 1.
    """
    name, lines = _read_lines(path)
    if not lines or lines[0].strip() != "[SVP_VERSION_2]":
        raise _error(
            name, 1, "header", lines[0].strip() if lines else "", "is not '[SVP_VERSION_2]'"
        )
    sections: list[tuple[int, str, list[tuple[int, str]]]] = []
    for line_no, line in enumerate(lines[2:], 3):
        if line.strip().startswith("Section"):
            sections.append((line_no, line.strip(), []))
        elif line.strip():
            if not sections:
                raise _error(
                    name,
                    line_no,
                    "header",
                    line.strip(),
                    "is a data row before the first 'Section' line",
                )
            sections[-1][2].append((line_no, line))
    if not sections:
        raise _error(name, len(lines), "header", "", "is missing: no 'Section' line")
    casts = []
    for k, (s_line, text, rows) in enumerate(sections, 1):
        match = _CARIS_SECTION.match(text)
        if match is None:
            raise _error(
                name, s_line, "section", text, "is not 'Section yyyy-ddd hh:mm:ss lat lon'"
            )
        clock = match.group("time") + (":00" if match.group("time").count(":") == 1 else "")
        stamp = f"{match.group('year')}-{match.group('doy')} {clock}"
        try:
            time = _utc(dt.datetime.strptime(stamp, "%Y-%j %H:%M:%S"))
        except ValueError:
            raise _error(name, s_line, "time", stamp, "is not a valid yyyy-ddd hh:mm:ss") from None
        latitude = longitude = None
        if match.group("lat") is not None:
            try:
                latitude, longitude = _dms(match.group("lat")), _dms(match.group("lon"))
            except ValueError:
                raise _error(
                    name,
                    s_line,
                    "position",
                    f"{match.group('lat')} {match.group('lon')}",
                    "is not dd:mm:ss dd:mm:ss",
                ) from None
        if not rows:
            raise _error(name, s_line, "data", "", f"is missing: section {k} has no rows")
        line_no, col = _table(name, rows, ("depth_m", "speed_mps"), last_line=s_line)
        casts.append(
            _validated_cast(
                name=name,
                source=f"{name} section {k}",
                instrument="CARIS svp",
                line_no=line_no,
                depth_m=col["depth_m"],
                speed_mps=col["speed_mps"],
                time=time,
                latitude_deg=latitude,
                longitude_deg=longitude,
            )
        )
    return casts


# -- Sea-Bird cnv --------------------------------------------------------------

# Sea-Bird short names (``# name N = short: long [unit]``) -> (our field, scale to our unit).
_CNV_COLUMNS: tuple[tuple[str, str, float], ...] = (
    (r"pr[A-Za-z]?M", "pressure_dbar", 1.0),
    (r"dep[SF]M", "depth_m", 1.0),
    (r"tv?\d*90C", "temperature_c", 1.0),
    (r"c\dS/m", "conductivity_mscm", 10.0),
    (r"c\dmS/cm", "conductivity_mscm", 1.0),
    (r"c\duS/cm", "conductivity_mscm", 1e-3),
    (r"sal\d\d", "salinity_psu", 1.0),
    (r"sv[CDW]M\d?", "speed_mps", 1.0),
    (r"flag", "flag", 1.0),
)
_CNV_NAME = re.compile(r"^#\s*name\s+(\d+)\s*=\s*([^:]+?)\s*:")
_NMEA_POSITION = re.compile(
    r"^\*\s*NMEA\s+(Latitude|Longitude)\s*=\s*(\d+)\s+(\d+(?:\.\d*)?)\s*([NSEW])", re.IGNORECASE
)


def _cnv_time(name: str, header: list[tuple[int, str]], notes: list[str]) -> np.datetime64 | None:
    """Cast time: NMEA UTC, else the SBE 19plus ``cast`` line, else ``start_time``."""
    patterns = (
        (
            r"^\*\s*NMEA UTC \(Time\)\s*=\s*(\w{3} \d{2} \d{4} \d{2}:\d{2}:\d{2})",
            "%b %d %Y %H:%M:%S",
            "NMEA UTC header line",
        ),
        (
            r"^\*.*\bcast\s+\d+\s+(\d{2} \w{3} \d{4} \d{2}:\d{2}:\d{2})",
            "%d %b %Y %H:%M:%S",
            "instrument clock ('cast' header line), taken as UTC",
        ),
        (
            r"^#\s*start_time\s*=\s*(\w{3} \d{2} \d{4} \d{2}:\d{2}:\d{2})(?!.*UpLoad)",
            "%b %d %Y %H:%M:%S",
            "start_time header line, taken as UTC",
        ),
    )
    for pattern, fmt, what in patterns:
        for line_no, line in header:
            match = re.search(pattern, line)
            if match:
                try:
                    time = _utc(dt.datetime.strptime(match.group(1), fmt))
                except ValueError:
                    raise _error(name, line_no, "time", match.group(1), "is not a date") from None
                notes.append(f"time from the {what}")
                return time
    return None


def read_cnv(path) -> list[Cast]:
    """Read a Sea-Bird ``.cnv`` file (SBE 19plus and other SBE Data Processing output).

    Columns are found from the ``# name N = short: long [unit]`` header lines
    by their Sea-Bird short names: pressure ``prDM``/``prdM`` (dbar), depth
    ``depSM``, ITS-90 temperature ``t090C``/``tv290C``, conductivity
    ``c0S/m``/``c0mS/cm``, salinity ``sal00``, sound speed ``svCM``/``svDM``/
    ``svWM`` and ``flag``. Values equal to ``bad_flag`` count as missing, a
    non-zero ``flag`` drops the row. Depth without a depth column is
    ``-gsw.z_from_p`` of pressure; salinity without a salinity column is
    ``gsw.SP_from_C``; sound speed without a sound speed column is TEOS-10
    from T, S and depth. Position comes from ``* NMEA Latitude/Longitude``
    lines when present; time from ``* NMEA UTC (Time)``, else the
    instrument's ``cast`` line, else ``# start_time`` (not when it is only the
    upload time).

    Downcast: when the file holds a down and an up cast, only the downcast is
    kept: rows after the deepest valid sample are dropped as the upcast, and
    of the rows before it each row is kept only if it is shallower than every
    row after it, i.e. the last (final-descent) passage through each depth.
    This drops the surface soak and the bobbing before the descent, which a
    first-passage rule would keep with the probe not yet in equilibrium.
    Salinity must lie in :data:`COASTAL_SALINITY_RANGE_PSU` (this CTD also
    profiles bays), which drops samples taken in air.

    Returns
    -------
    list of Cast
        One cast (the downcast).
    """
    import gsw

    name, lines = _read_lines(path)
    header: list[tuple[int, str]] = []
    end = None
    for line_no, line in enumerate(lines, 1):
        if line.strip() == "*END*":
            end = line_no
            break
        if line.strip() and not line.lstrip().startswith(("*", "#")):
            raise _error(
                name,
                line_no,
                "header",
                line.strip(),
                "is a data row before the '*END*' line ending the header",
            )
        header.append((line_no, line))
    if end is None:
        raise _error(name, len(lines), "header", "", "is missing its '*END*' line")

    names: dict[int, str] = {}
    bad_flag = None
    announced = ""
    latitude = longitude = None
    for line_no, line in header:
        match = _CNV_NAME.match(line)
        if match:
            names[int(match.group(1))] = match.group(2)
        elif line.startswith("# nvalues"):
            announced = line.partition("=")[2].strip()
        elif line.startswith("# bad_flag"):
            bad_flag = _number(
                line.partition("=")[2].strip(), name=name, line_no=line_no, field_name="bad_flag"
            )
        match = _NMEA_POSITION.match(line)
        if match:
            value = _deg_min(match.group(2), match.group(3), match.group(4))
            if match.group(1).lower() == "latitude":
                latitude = value
            else:
                longitude = value
    if not names or sorted(names) != list(range(len(names))):
        raise _error(
            name,
            end,
            "header",
            ", ".join(names.values()),
            "is missing or has gaps in its '# name N = ...' lines",
        )
    fields = [names[i] for i in range(len(names))]

    rows = [(i, lines[i - 1]) for i in range(end + 1, len(lines) + 1) if lines[i - 1].strip()]
    line_no, raw = _table(name, rows, fields, last_line=len(lines))
    notes: list[str] = []
    if announced.isdigit() and int(announced) != len(rows):
        notes.append(f"header announces {announced} rows (# nvalues), the file has {len(rows)}")
        log.warning("%s: %s", name, notes[-1])
    col: dict[str, np.ndarray] = {}
    for short in fields:
        for pattern, ours, scale in _CNV_COLUMNS:
            if ours not in col and re.fullmatch(pattern, short):
                values = raw[short].copy()
                if bad_flag is not None:
                    values[np.isclose(values, bad_flag, rtol=1e-6, atol=0.0)] = np.nan
                col[ours] = values * scale
                break
    if "temperature_c" not in col or not ({"pressure_dbar", "depth_m"} & col.keys()):
        raise _error(
            name,
            end,
            "header",
            ", ".join(fields),
            "needs an ITS-90 temperature and a pressure or depth column",
        )
    if not ({"salinity_psu", "conductivity_mscm", "speed_mps"} & col.keys()):
        raise _error(
            name,
            end,
            "header",
            ", ".join(fields),
            "needs a salinity, conductivity or sound speed column",
        )

    lat_for_depth = NOMINAL_LATITUDE_DEG if latitude is None else latitude
    if "depth_m" in col:
        depth = col["depth_m"]
    else:
        depth = -gsw.z_from_p(col["pressure_dbar"], lat_for_depth)
        notes.append(f"depth from pressure by gsw.z_from_p at latitude {lat_for_depth:g} deg")
    pressure = col.get("pressure_dbar")
    if pressure is None:
        pressure = gsw.p_from_z(-depth, lat_for_depth)
    temperature = col["temperature_c"]
    salinity = col.get("salinity_psu")
    with np.errstate(invalid="ignore"):
        if salinity is None and "conductivity_mscm" in col:
            salinity = gsw.SP_from_C(col["conductivity_mscm"], temperature, pressure)
            notes.append("salinity from conductivity by gsw.SP_from_C (PSS-78)")
    if "speed_mps" in col:
        speed = col["speed_mps"]
        notes.append("sound speed from the file's sound velocity column")
    else:
        speed = _teos10_speed(
            depth,
            temperature,
            salinity,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
        )
        notes.append("sound speed by TEOS-10 from T, S and depth")
    time = _cnv_time(name, header, notes)
    first = lines[0].lstrip("* ").strip() if lines else ""
    instrument = first.removesuffix(":").removesuffix(" Data File") if first else "Sea-Bird cnv"
    flagged = None
    if "flag" in col:
        flagged = (col["flag"] != 0.0, "non-zero Sea-Bird flag")
    return [
        _validated_cast(
            name=name,
            source=name,
            instrument=instrument,
            line_no=line_no,
            depth_m=depth,
            speed_mps=speed,
            temperature_c=temperature,
            salinity_psu=salinity,
            salinity_range_psu=COASTAL_SALINITY_RANGE_PSU,
            flagged=flagged,
            keep="last",
            time=time,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
        )
    ]


# -- AML calc ------------------------------------------------------------------

_CALC_COLUMNS = {"DEPTH": "depth_m", "VELOCITY": "speed_mps", "TEMP": "temperature_c"}
# NAV block lines: ``KEY (units): value`` or ``Key [units]: value``.
_NAV_LINE = re.compile(r"^\s*(?P<key>[^:(\[]+?)\s*(?:[(\[][^)\]]*[)\]])?\s*:\s*(?P<value>.*?)\s*$")
_NAV_DDMM = re.compile(r"^(\d+)(\d{2}\.\d+)\s*,\s*([NSEW])$", re.IGNORECASE)


def read_calc(path) -> list[Cast]:
    """Read an AML sound velocity profiler ``.calc`` file.

    Line 1 starts ``CALC``; a ``DEPTH (M) VELOCITY (M/S) TEMP (C)`` line
    names the columns; the data end at a row of zeros or the ``*** NAV ***``
    block, whose ``LAT (ddmm.mmm,N)``, ``LON (dddmm.mmm,E)``, ``Time`` and
    ``Date [dd/mm/yyyy]`` lines give position and time (taken as UTC). Without
    them the header ``DATE:yyddd TIME:hhmm`` gives the time. The header's
    ``DEPTH OFFSET`` is not applied (a non-zero one is noted).

    Returns
    -------
    list of Cast
        One cast.
    """
    name, lines = _read_lines(path)
    if not lines or not lines[0].strip().upper().startswith("CALC"):
        raise _error(name, 1, "header", lines[0].strip() if lines else "", "does not start 'CALC'")
    columns: list[str] | None = None
    first_data = len(lines) + 1
    for line_no, line in enumerate(lines, 1):
        if line.strip().upper().startswith("DEPTH ("):
            labels = re.findall(r"([A-Z]+)\s*\(", line.upper())
            columns = [_CALC_COLUMNS.get(label, label.lower()) for label in labels]
            first_data = line_no + 1
            break
        if _is_data_row(line):
            raise _error(
                name,
                line_no,
                "header",
                line.strip(),
                "is a data row before the 'DEPTH (M) VELOCITY (M/S) ...' line",
            )
    if columns is None:
        raise _error(
            name, len(lines), "header", "", "is missing: no 'DEPTH (M) VELOCITY (M/S) ...' line"
        )
    for required in ("depth_m", "speed_mps"):
        if required not in columns:
            raise _error(
                name,
                first_data - 1,
                "header",
                lines[first_data - 2].strip(),
                f"has no {required.split('_')[0]} column",
            )
    rows = []
    nav_start = len(lines) + 1
    for line_no in range(first_data, len(lines) + 1):
        text = lines[line_no - 1].strip()
        if text.startswith("***") or (_is_data_row(text) and not any(map(float, text.split()))):
            nav_start = line_no  # the NAV block or the all-zero row ends the data
            break
        if text:
            rows.append((line_no, text))
    line_no, col = _table(name, rows, columns, last_line=nav_start - 1)

    notes: list[str] = []
    nav: dict[str, tuple[int, str]] = {}
    for n in range(nav_start, len(lines) + 1):
        match = _NAV_LINE.match(lines[n - 1])
        if match:
            nav[match.group("key").upper()] = (n, match.group("value"))
    position: dict[str, float | None] = {"LAT": None, "LON": None}
    for key in position:
        n, value = nav.get(key, (0, ""))
        if value:
            match = _NAV_DDMM.match(value)
            if match is None:
                raise _error(name, n, key.lower(), value, "is not 'ddmm.mmm,N/S/E/W'")
            position[key] = _deg_min(*match.groups())
    latitude, longitude = position["LAT"], position["LON"]
    time = None
    if "DATE" in nav and "TIME" in nav:
        n, date_text = nav["DATE"]
        stamp = f"{date_text} {nav['TIME'][1]}"
        try:
            time = _utc(
                dt.datetime.strptime(
                    stamp, "%d/%m/%Y %H:%M:%S.%f" if "." in stamp else "%d/%m/%Y %H:%M:%S"
                )
            )
        except ValueError:
            raise _error(name, n, "date", stamp, "is not 'dd/mm/yyyy hh:mm:ss'") from None
        notes.append("time from the NAV block, taken as UTC")
    for n, line in enumerate(lines[: first_data - 1], 1):
        match = re.search(r"DATE:\s*(\d{5})\s+TIME:\s*(\d{4})", line)
        if match and time is None:
            try:
                time = _utc(dt.datetime.strptime(match.group(1) + match.group(2), "%y%j%H%M"))
            except ValueError:
                raise _error(name, n, "time", match.group(0), "is not yyddd hhmm") from None
            notes.append("time from the header DATE:yyddd TIME:hhmm line, taken as UTC")
        if line.upper().startswith("DEPTH OFFSET"):
            offset = _number(
                line.partition(":")[2].strip(), name=name, line_no=n, field_name="depth offset"
            )
            if offset != 0.0:
                notes.append(f"header depth offset {offset:g} m is not applied")
    return [
        _validated_cast(
            name=name,
            source=name,
            instrument="AML calc",
            line_no=line_no,
            depth_m=col["depth_m"],
            speed_mps=col["speed_mps"],
            temperature_c=col.get("temperature_c"),
            time=time,
            latitude_deg=latitude,
            longitude_deg=longitude,
            notes=notes,
        )
    ]


# -- dispatch ------------------------------------------------------------------

_READERS: dict[str, Callable[..., list[Cast]]] = {
    "csv": read_csv_cast,
    "edf": read_edf,
    "asvp": read_asvp,
    "svp": read_caris_svp,
    "cnv": read_cnv,
    "calc": read_calc,
}

# First-line signatures for files whose extension says nothing.
_SIGNATURES = (
    ("svp", lambda first: first.strip() == "[SVP_VERSION_2]"),
    ("asvp", lambda first: first.lstrip().startswith("( SoundVelocity")),
    ("edf", lambda first: "MK21 EXPORT DATA FILE" in first),
    ("cnv", lambda first: first.startswith("* Sea-Bird")),
    ("calc", lambda first: first.upper().startswith("CALC")),
)


def read_cast(path, *, format: str | None = None, **options) -> list[Cast]:
    """Read any supported cast file.

    Parameters
    ----------
    path : str or path-like
    format : {"csv", "edf", "asvp", "svp", "cnv", "calc"}, optional
        File format; by default from the extension (case-insensitive), else
        from the first line's signature.
    **options
        Passed to the reader, e.g. ``assumed_salinity_psu`` for ``"edf"``.

    Returns
    -------
    list of Cast
        One cast per profile in the file (several for CARIS ``.svp``).

    Raises
    ------
    ValueError
        Unknown format, or any error of the reader.
    """
    path = Path(path)
    if format is None:
        format = path.suffix.lower().lstrip(".")
        if format not in _READERS:
            with path.open(encoding="latin-1") as stream:
                first = stream.readline().removeprefix(codecs.BOM_UTF8.decode("latin-1"))
            format = next((fmt for fmt, test in _SIGNATURES if test(first)), None)
            if format is None:
                raise ValueError(
                    f"{path.name} line 1: cannot tell the cast format from the extension "
                    f"'{path.suffix}' or the first line '{first.strip()}'; pass format= one of "
                    f"{sorted(_READERS)}"
                )
    if format not in _READERS:
        raise ValueError(
            f"{path.name}: unknown cast format '{format}', expected one of {sorted(_READERS)}"
        )
    return _READERS[format](path, **options)
