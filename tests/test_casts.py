"""Cast readers on real instrument files (tests/data/casts/README.md) and on damaged copies.

Expected node counts, rows and metadata below were read off the raw files
(line numbers are 1-based lines of those files); counts after the drop rules
were cross-checked with awk / plain numpy on the raw text.
"""

from __future__ import annotations

import codecs
import logging
import os
import re
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path

import gsw
import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics.casts import (
    NOMINAL_LATITUDE_DEG,
    Cast,
    read_caris_svp,
    read_cast,
    read_cnv,
    read_csv_cast,
    read_edf,
)
from graphslam.acoustics.ssp import sound_speed_teos10

DATA = Path(__file__).parent / "data" / "casts"

XCTD = "C3_00011.EDF"
XBT = "T5_00004.EDF"
XSV = "S2_synthetic.EDF"  # made by tests/data/make_xsv_edf.py, not a recording
ASVP = "20120321_224205.asvp"
CARIS = "caris_test.svp"
CNV = "SBE19Plus_CTP_2013_066_200153.cnv"
CALC = "hsrr_2017_s250_dn242_0004.calc"

EXACT = {"rtol": 0.0, "atol": 1e-9}  # values parsed from text: no arithmetic in between


def _lines(name: str) -> list[str]:
    return (DATA / name).read_text(encoding="latin-1").splitlines()


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


# -- every real file -----------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Expected:
    file: str
    instrument: str
    n_nodes: int
    dropped_rows: int
    depth_range_m: tuple[float, float]
    speed_range_mps: tuple[float, float] | None  # None: computed by TEOS-10, tested apart
    first: dict[str, float]  # Cast field -> value of the first kept row, from the raw text
    last: dict[str, float]
    time: str | None
    latitude_deg: float | None
    longitude_deg: float | None
    note_words: tuple[str, ...] = field(default=())


EXPECTED = [
    # 7716 data rows (lines 33-7748); 769 have status != 8000, then 167 T <= 0
    # and 611 S < 30 dropouts: 6169 left, all deepening.
    Expected(
        file=XCTD,
        instrument="Sippican XCTD-1",
        n_nodes=6169,
        dropped_rows=7716 - 6169,
        depth_range_m=(0.9629, 1383.5835),
        speed_range_mps=(1486.41, 1544.60),
        first={
            "depth_m": 0.9629,
            "temperature_c": 28.87,
            "salinity_psu": 35.55,
            "speed_mps": 1543.80,
        },  # line 33
        last={
            "depth_m": 1383.5835,
            "temperature_c": 4.22,
            "salinity_psu": 34.96,
            "speed_mps": 1490.32,
        },  # line 7708
        time="2015-08-01T02:13:33",
        latitude_deg=37 + 32.79102 / 60,
        longitude_deg=-(70 + 52.09619 / 60),
        note_words=("769 rows: MK21 status", "167 rows: temperature", "611 rows: salinity"),
    ),
    # 1233 rows (lines 38-1270); the wire breaks at 683.98 m (line 1068), after
    # which the probe reads a constant -2.53 degC: 203 rows dropped. Line 1067
    # (683.33 m, 3.38 degC) is the break's first sample, physically possible, kept.
    Expected(
        file=XBT,
        instrument="Sippican T-5",
        n_nodes=1030,
        dropped_rows=203,
        depth_range_m=(0.0, 683.33),
        speed_range_mps=None,
        first={"depth_m": 0.0, "temperature_c": 15.38},  # line 38
        last={"depth_m": 683.33, "temperature_c": 3.38},  # line 1067
        time="2023-01-17T21:54:24",
        latitude_deg=33 + 30.75146 / 60,
        longitude_deg=-(118 + 47.86035 / 60),
        note_words=(
            "salinity assumed: 33 PSU",
            "from the MK21 header ('Salinity          :  33.00 ppt', line 27)",
            "203 rows: temperature",
            "lines 1068-1270",
        ),
    ),
    # 1226 rows (lines 34-1259); the probe writes 0.00 m/s at line 487 (a
    # dropout) and after the wire breaks (lines 1235-1259): 1200 left.
    Expected(
        file=XSV,
        instrument="Sippican XSV-02",
        n_nodes=1200,
        dropped_rows=26,
        depth_range_m=(0.0, 649.49),
        speed_range_mps=None,  # tested against the column in test_xsv_keeps_its_sound_velocity
        first={"depth_m": 0.0, "speed_mps": 1505.56},  # line 34
        last={"depth_m": 649.49, "speed_mps": 1489.03},  # line 1234
        time="2023-01-17T22:31:05",
        latitude_deg=33 + 30.8 / 60,
        longitude_deg=-(118 + 47.9 / 60),
        note_words=("measured by the probe (XSV-02)", "26 rows: sound speed", "lines 487, 1235"),
    ),
    Expected(
        file=ASVP,
        instrument="Kongsberg asvp",
        n_nodes=35,
        dropped_rows=0,
        depth_range_m=(0.0, 12000.0),
        speed_range_mps=(1481.40, 1675.82),
        first={"depth_m": 0.0, "speed_mps": 1531.40},  # line 2
        last={"depth_m": 12000.0, "speed_mps": 1675.82},  # line 36
        time="2012-03-21T22:42",
        latitude_deg=22.5,
        longitude_deg=-156.5,
    ),
    # 653 rows (lines 144-796; the header's nvalues says 1309): 65 in air
    # (S < 1, lines 144-207 and 796), 54 on the way up after the deepest
    # sample (line 741, 3.831 dbar), 440 surface soak / not the final passage.
    Expected(
        file=CNV,
        instrument="Sea-Bird SBE19Plus",
        n_nodes=94,
        dropped_rows=653 - 94,
        depth_range_m=(
            float(-gsw.z_from_p(0.138, NOMINAL_LATITUDE_DEG)),
            float(-gsw.z_from_p(3.831, NOMINAL_LATITUDE_DEG)),
        ),
        speed_range_mps=None,
        first={"temperature_c": 7.9741},  # line 208: 0.138 dbar
        last={"temperature_c": 4.9175},  # line 741: 3.831 dbar
        time="2013-03-07T20:01:53",
        latitude_deg=None,
        longitude_deg=None,
        note_words=("65 rows: salinity", "54 rows: the upcast", "nvalues"),
    ),
    # 13 rows (lines 6-18) before the 0 0 0 terminator; line 13 repeats 7.7 m.
    Expected(
        file=CALC,
        instrument="AML calc",
        n_nodes=12,
        dropped_rows=1,
        depth_range_m=(1.4, 11.2),
        speed_range_mps=(1543.68, 1544.64),
        first={"depth_m": 1.4, "speed_mps": 1544.60, "temperature_c": 29.142},  # line 6
        last={"depth_m": 11.2, "speed_mps": 1543.68, "temperature_c": 28.649},  # line 18
        time="2017-08-30T23:34:05.600",
        latitude_deg=30 + 24.6128 / 60,
        longitude_deg=-(81 + 16.05471 / 60),
        note_words=("1 row: depth not below", "line 13"),
    ),
]


def _column(cast: Cast, name: str) -> np.ndarray:
    if name in ("depth_m", "speed_mps"):
        return getattr(cast.profile, name)
    return getattr(cast, name)


@pytest.mark.parametrize("expected", EXPECTED, ids=[e.file for e in EXPECTED])
def test_real_file(expected: Expected) -> None:
    casts = read_cast(DATA / expected.file)
    assert len(casts) == 1
    [cast] = casts
    profile = cast.profile
    assert cast.source == expected.file
    assert cast.instrument == expected.instrument
    assert profile.n_nodes == expected.n_nodes
    assert cast.dropped_rows == expected.dropped_rows
    assert_allclose([profile.top_m, profile.bottom_m], expected.depth_range_m, **EXACT)
    if expected.speed_range_mps is not None:
        assert_allclose(
            [profile.speed_mps.min(), profile.speed_mps.max()], expected.speed_range_mps, **EXACT
        )
    for name, value in expected.first.items():
        assert_allclose(_column(cast, name)[0], value, **EXACT, err_msg=name)
    for name, value in expected.last.items():
        assert_allclose(_column(cast, name)[-1], value, **EXACT, err_msg=name)
    for name in ("temperature_c", "salinity_psu"):
        values = getattr(cast, name)
        assert values is None or values.shape == (expected.n_nodes,)
    if expected.time is None:
        assert cast.time is None
    else:
        assert cast.time == np.datetime64(expected.time)
    for name in ("latitude_deg", "longitude_deg"):
        want = getattr(expected, name)
        if want is None:
            assert getattr(cast, name) is None
        else:
            assert_allclose(getattr(cast, name), want, rtol=0.0, atol=1e-9, err_msg=name)
    text = " | ".join(cast.notes)
    for words in expected.note_words:
        assert words in text


@dataclass(frozen=True, kw_only=True)
class CarisSection:
    line: int  # of its "Section ..." header
    n_nodes: int
    first: tuple[float, float]  # depth (m), speed (m/s) of its first row
    last: tuple[float, float]
    time: str
    position: tuple[float, float]  # from dd:mm:ss.ss


def _dms(d: float, m: float, s: float) -> float:
    return d + m / 60 + s / 3600


CARIS_SECTIONS = [
    CarisSection(
        line=3,
        n_nodes=449,
        first=(9.773, 1465.337),
        last=(48.914, 1478.043),
        time="2012-05-05T14:33:12",
        position=(_dms(43, 51, 34.46), -_dms(70, 45, 16.14)),
    ),
    CarisSection(
        line=453,
        n_nodes=2693,
        first=(0.0, 1513.25),
        last=(460.1, 1561.35),
        time="2010-01-01T15:41:44",
        position=(_dms(14, 39, 19.8), -_dms(144, 47, 6.0)),
    ),
    CarisSection(
        line=3147,
        n_nodes=1475,
        first=(0.67, 1537.499767),
        last=(937.97, 1486.935096),
        time="2017-01-27T19:33:00",
        position=(1.0, -162.0),
    ),
    CarisSection(
        line=4623,
        n_nodes=35,
        first=(0.0, 1531.40),
        last=(12000.0, 1675.82),
        time="2012-03-21T22:42:00",
        position=(22.5, -156.5),
    ),
    CarisSection(
        line=4659,
        n_nodes=32,
        first=(0.0, 1515.392176),
        last=(5000.0, 1545.680951),
        time="2017-02-02T00:00:00",
        position=(37.5, -42.5),
    ),
    CarisSection(
        line=4692,
        n_nodes=98,
        first=(0.0, 1514.80712),
        last=(5100.0, 1547.474716),
        time="2017-02-02T00:00:00",
        position=(_dms(37, 37, 30), -_dms(42, 52, 30)),
    ),
    CarisSection(
        line=4791,
        n_nodes=31,
        first=(0.0, 1516.786663),
        last=(4500.0, 1536.715462),
        time="2017-02-02T00:00:00",
        position=(_dms(37, 34, 41.63), -_dms(42, 55, 58.98)),
    ),
    CarisSection(
        line=4823,
        n_nodes=1226,
        first=(0.0, 1530.49),
        last=(760.4, 1483.26),
        time="2012-01-01T03:01:01",
        position=(_dms(22, 3, 52.35), -_dms(157, 3, 29.94)),
    ),
]


def test_caris_returns_every_section() -> None:
    casts = read_caris_svp(DATA / CARIS)
    assert len(casts) == 8
    assert [c.source for c in casts] == [f"{CARIS} section {k}" for k in range(1, 9)]
    assert [c.profile.n_nodes for c in read_cast(DATA / CARIS)] == [
        s.n_nodes for s in CARIS_SECTIONS
    ]


@pytest.mark.parametrize(
    ("index", "section"),
    list(enumerate(CARIS_SECTIONS)),
    ids=[f"section{k + 1}-line{s.line}" for k, s in enumerate(CARIS_SECTIONS)],
)
def test_caris_section(index: int, section: CarisSection) -> None:
    cast = read_caris_svp(DATA / CARIS)[index]
    assert cast.profile.n_nodes == section.n_nodes
    assert cast.dropped_rows == 0
    assert cast.instrument == "CARIS svp"
    assert_allclose([cast.profile.depth_m[0], cast.profile.speed_mps[0]], section.first, **EXACT)
    assert_allclose([cast.profile.depth_m[-1], cast.profile.speed_mps[-1]], section.last, **EXACT)
    assert cast.time == np.datetime64(section.time)
    assert_allclose([cast.latitude_deg, cast.longitude_deg], section.position, rtol=0.0, atol=1e-9)


# -- sound speed physics -------------------------------------------------------


def _medwin_1975(temperature_c, salinity_psu, depth_m):
    """Medwin (1975) simple sound speed formula (m/s): an oracle independent of TEOS-10.

    Stated for 0-35 degC, 0-45 PSU, 0-1000 m; within about 1 m/s of TEOS-10 there.
    """
    t = np.asarray(temperature_c, dtype=float)
    return (
        1449.2
        + 4.6 * t
        - 0.055 * t**2
        + 0.00029 * t**3
        + (1.34 - 0.010 * t) * (np.asarray(salinity_psu, dtype=float) - 35.0)
        + 0.016 * np.asarray(depth_m, dtype=float)
    )


def test_xctd_sound_velocity_agrees_with_teos10() -> None:
    """The MK21's own sound velocity vs TEOS-10 from its T and S (README: 0.1-0.3 m/s)."""
    [cast] = read_edf(DATA / XCTD)
    teos10 = sound_speed_teos10(
        cast.profile.depth_m,
        cast.temperature_c,
        cast.salinity_psu,
        latitude_deg=cast.latitude_deg,
        longitude_deg=cast.longitude_deg,
    )
    difference = cast.profile.speed_mps - teos10
    rms = float(np.sqrt(np.mean(difference**2)))
    assert rms < 0.5
    assert np.max(np.abs(difference)) < 1.0
    assert f"differs from the profile by {rms:.2f} m/s RMS" in " ".join(cast.notes)


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def test_xbt_uses_the_salinity_in_its_header() -> None:
    """The T-5's header salinity (33.00 ppt, line 27) reproduces the MK21's own column.

    The MK21 computed its sound velocity column with the salinity entered
    there; TEOS-10 with it is within 0.03 m/s RMS (0.08 m/s at worst) of that
    column, the 35 PSU assumed before was 2.44 m/s RMS off.
    """
    raw = np.loadtxt(DATA / XBT, skiprows=37, encoding="latin-1")  # lines 38-1270
    kept = raw[:1030]  # before the wire break
    [cast] = read_cast(DATA / XBT)
    assert cast.salinity_psu is None  # assumed, not measured
    assert_allclose(cast.temperature_c, kept[:, 3], **EXACT)
    assert _rms(cast.profile.speed_mps, kept[:, 4]) < 0.05
    assert_allclose(cast.profile.speed_mps, kept[:, 4], rtol=0.0, atol=0.1)
    [given] = read_cast(DATA / XBT, assumed_salinity_psu=33.0)
    assert_allclose(given.profile.speed_mps, cast.profile.speed_mps, **EXACT)
    assert any("from the caller" in n for n in given.notes)
    # The caller's salinity overrides the header's, and the note says so.
    [cast35] = read_edf(DATA / XBT, assumed_salinity_psu=35.0)
    note = " | ".join(cast35.notes)
    assert "salinity assumed: 35 PSU" in note
    assert "not the 33 of the MK21 header" in note
    assert "differs from the profile by 2.44 m/s RMS" in note
    assert_allclose(_rms(cast35.profile.speed_mps, kept[:, 4]), 2.44, rtol=0.0, atol=0.01)
    # dc/dS is about 1.2 m/s per PSU (Medwin 1975: 1.34 - 0.010 T).
    medwin = _medwin_1975(cast35.temperature_c, 35.0, cast35.profile.depth_m)
    assert_allclose(cast35.profile.speed_mps, medwin, rtol=0.0, atol=0.5)
    shift = cast35.profile.speed_mps - cast.profile.speed_mps
    assert_allclose(shift.mean(), 2.4, rtol=0.0, atol=0.2)


@pytest.mark.parametrize(
    ("header_line", "salinity", "source"),
    [
        ("// Sound velocity derived with assumed salinity: 33.00 ppt", 33.0, "line 27"),
        ("Salinity          :  31.50 ppt", 31.5, "line 27"),
        ("", 35.0, "the default (no salinity in the header)"),
    ],
    ids=["older-export-comment", "another-value", "none"],
)
def test_xbt_header_salinity_forms(tmp_path: Path, header_line, salinity, source) -> None:
    lines = _replace(_lines(XBT), 27, "Salinity          :  33.00 ppt", header_line)
    [cast] = read_edf(_write(tmp_path / XBT, lines))
    [reference] = read_edf(DATA / XBT, assumed_salinity_psu=salinity)
    assert_allclose(cast.profile.speed_mps, reference.profile.speed_mps, **EXACT)
    note = next(n for n in cast.notes if n.startswith("salinity assumed"))
    assert f"salinity assumed: {salinity:g} PSU" in note
    assert source in note


def test_xsv_keeps_its_sound_velocity(tmp_path: Path) -> None:
    """An XSV measures sound speed itself: the column is the profile, row for row.

    The same cast in the older export layout (a ``Depth (m) - Sound Velocity
    (m/s)`` line, two columns) reads the same.
    """
    raw = np.loadtxt(DATA / XSV, skiprows=33, encoding="latin-1")  # lines 34-1259
    good = raw[:, 2] > 0.0
    [cast] = read_edf(DATA / XSV)
    assert cast.temperature_c is None
    assert cast.salinity_psu is None
    assert_allclose(cast.profile.depth_m, raw[good, 1], **EXACT)
    assert_allclose(cast.profile.speed_mps, raw[good, 2], **EXACT)
    older = [
        "// This is a MK21 EXPORT DATA FILE  (EDF)",
        "Date of Launch:  01/17/2023",
        "Time of Launch:  22:31:05",
        "Latitude      :  33 30.80000N",
        "Longitude     :  118 47.90000W",
        "Probe Type       :  XSV-02",
        "// This XSV export file has not been noise reduced or averaged.",
        "Depth (m) - Sound Velocity (m/s)",
        *(f"{z:.2f}\t{c:.2f}" for z, c in raw[:, 1:]),
    ]
    [same] = read_edf(_write(tmp_path / "S2_older.EDF", older))
    assert same.instrument == "Sippican XSV-02"
    assert same.dropped_rows == 26
    assert_allclose(same.profile.speed_mps, cast.profile.speed_mps, **EXACT)
    assert_allclose(same.profile.depth_m, cast.profile.depth_m, **EXACT)


def test_edf_without_position_uses_reference_salinity(tmp_path: Path) -> None:
    lines = [re.sub(r"^(Latitude|Longitude)(\s*:).*$", r"\1\2", s) for s in _lines(XBT)]
    [blind] = read_edf(_write(tmp_path / XBT, lines))
    [located] = read_edf(DATA / XBT)
    assert blind.latitude_deg is None
    assert blind.longitude_deg is None
    assert any("no position" in n for n in blind.notes)
    # Only the salinity anomaly and gravity at 683 m separate the two.
    assert_allclose(blind.profile.speed_mps, located.profile.speed_mps, rtol=0.0, atol=0.02)


def test_cnv_keeps_the_final_descent_with_teos10_speed() -> None:
    raw = np.loadtxt(DATA / CNV, skiprows=143)  # lines 144-796: p (dbar), C (S/m), T, flag
    [cast] = read_cnv(DATA / CNV)
    pressure = gsw.p_from_z(-cast.profile.depth_m, NOMINAL_LATITUDE_DEG)
    # The deepest node is the deepest sample; nothing of the upcast is left.
    assert_allclose(pressure[-1], raw[:, 0].max(), rtol=0.0, atol=1e-9)
    # Every node is a row of the file (pressure and temperature together).
    rows = {(round(p, 3), round(t, 4)) for p, _, t, _ in raw}
    assert all(
        (round(p, 3), round(t, 4)) in rows
        for p, t in zip(pressure, cast.temperature_c, strict=True)
    )
    # Brackish bay water, about 11.7 PSU at 5 degC.
    assert_allclose(np.median(cast.salinity_psu), 11.7, rtol=0.0, atol=0.2)
    # Independent TEOS-10 chain at the measured pressure, no position known.
    sa = gsw.SR_from_SP(cast.salinity_psu)
    expected = gsw.sound_speed(sa, gsw.CT_from_t(sa, cast.temperature_c, pressure), pressure)
    assert_allclose(cast.profile.speed_mps, expected, rtol=0.0, atol=1e-9)
    medwin = _medwin_1975(cast.temperature_c, cast.salinity_psu, cast.profile.depth_m)
    assert_allclose(cast.profile.speed_mps, medwin, rtol=0.0, atol=1.0)


def test_cnv_reads_nmea_position(tmp_path: Path) -> None:
    lines = _lines(CNV)
    lines[1:1] = ["* NMEA Latitude = 38 58.50 N", "* NMEA Longitude = 076 28.80 W"]
    [cast] = read_cnv(_write(tmp_path / CNV, lines))
    assert_allclose([cast.latitude_deg, cast.longitude_deg], [38.975, -76.48], rtol=0, atol=1e-12)
    assert cast.profile.n_nodes == 94
    assert not any("no position" in n for n in cast.notes)


GSW_CHECK = np.load(os.path.join(os.path.dirname(gsw.__file__), "tests", "gsw_cv_v3_0.npz"))


@pytest.mark.parametrize("j", [0, 1, 2], ids=["cast-11N-142E", "cast-9.5N-183E", "cast-59N-20E"])
def test_teos10_reproduces_gsw_check_casts(j: int) -> None:
    """TEOS-10 check casts shipped with gsw (shape (45, 3), NaN-padded; lat, long (3,))."""
    reference = GSW_CHECK["sound_speed"][:, j]
    tolerance = float(GSW_CHECK["sound_speed_ca"])
    p = GSW_CHECK["p_chck_cast"][:, j]
    ok = np.isfinite(reference) & np.isfinite(p)
    assert ok.sum() >= 8
    lat = float(GSW_CHECK["lat_chck_cast"][j])
    lon = float(GSW_CHECK["long_chck_cast"][j])
    direct = gsw.sound_speed(
        GSW_CHECK["SA_chck_cast"][ok, j], GSW_CHECK["CT_chck_cast"][ok, j], p[ok]
    )
    assert_allclose(direct, reference[ok], rtol=0.0, atol=tolerance)
    # Our depth-based path: SP and in-situ t, depth from pressure at the cast's latitude.
    depth_m = -gsw.z_from_p(p[ok], lat)
    ours = sound_speed_teos10(
        depth_m,
        GSW_CHECK["t_chck_cast"][ok, j],
        GSW_CHECK["SP_chck_cast"][ok, j],
        latitude_deg=lat,
        longitude_deg=lon,
    )
    assert_allclose(ours, reference[ok], rtol=0.0, atol=1e-8)


# -- CSV -------------------------------------------------------------------------


def test_csv_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(20240501)
    depth = np.cumsum(rng.uniform(0.1, 25.0, size=40))
    speed = 1500.0 + np.cumsum(rng.normal(0.0, 0.5, size=40))
    path = tmp_path / "cast.csv"
    body = [f"{float(d)!r},{float(c)!r}" for d, c in zip(depth, speed, strict=True)]
    _write(
        path,
        [
            "# written by test_csv_round_trip",
            "depth_m,speed_mps",
            *body[:20],
            "",
            "# a comment in the middle",
            *body[20:],
        ],
    )
    [cast] = read_cast(path)
    assert_allclose(cast.profile.depth_m, depth, rtol=0.0, atol=0.0)
    assert_allclose(cast.profile.speed_mps, speed, rtol=0.0, atol=0.0)
    assert cast.dropped_rows == 0
    assert cast.time is None
    assert cast.latitude_deg is None
    assert cast.temperature_c is None
    # The header line is optional.
    [bare] = read_csv_cast(_write(tmp_path / "bare.csv", body))
    assert_allclose(bare.profile.speed_mps, speed, rtol=0.0, atol=0.0)


@pytest.mark.parametrize("header", [True, False], ids=["with-header", "bare"])
def test_csv_saved_by_excel(tmp_path: Path, header: bool) -> None:
    """Excel's "CSV UTF-8" starts the file with a byte-order mark and ends lines CRLF."""
    lines = CSV_LINES if header else CSV_LINES[1:]
    path = tmp_path / "excel.csv"
    path.write_bytes(codecs.BOM_UTF8 + "\r\n".join(lines).encode("utf-8") + b"\r\n")
    [cast] = read_cast(path)
    assert_allclose(cast.profile.depth_m, [0.0, 10.0, 20.0], **EXACT)
    assert_allclose(cast.profile.speed_mps, [1500.0, 1499.0, 1498.5], **EXACT)
    # A mark before a signature line still tells the format.
    svp = tmp_path / "caris.txt"
    svp.write_bytes(codecs.BOM_UTF8 + (DATA / CARIS).read_bytes())
    assert [c.profile.n_nodes for c in read_cast(svp)] == [s.n_nodes for s in CARIS_SECTIONS]


def test_csv_with_a_mark_but_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "broken.csv"
    path.write_bytes(codecs.BOM_UTF8 + b"depth_m,speed_mps\n0,1500\n\xb0,1499\n")
    with pytest.raises(ValueError, match=r"broken\.csv line 3: field 'encoding'"):
        read_cast(path)


def test_dense_cast_memory_is_linear_in_nodes(tmp_path: Path) -> None:
    """200,001 nodes (5 mm apart): the interpolation weights hold two numbers a row.

    As a dense (n + 2, n) matrix they took 298 GiB; sparse they take
    2 (n + 2) values, 2 (n + 2) column indices and n + 3 row pointers.
    """
    n = 200_001
    depth = np.linspace(0.0, 1000.0, n)
    speed = 1500.0 - 0.02 * depth + 2.0 * np.sin(depth / 37.0)
    path = tmp_path / "dense.csv"
    np.savetxt(path, np.column_stack((depth, speed)), delimiter=",", fmt="%.17g")
    [cast] = read_cast(path)
    profile = cast.profile
    assert profile.n_nodes == n
    z = np.union1d(profile.depth_m, [123.4567, 876.54321])  # as the eigenray solver asks
    tracemalloc.start()
    try:
        weights = profile.interpolation_weights(z)
        _, peak_bytes = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert weights.shape == (n + 2, n)
    assert weights.nnz == 2 * (n + 2)
    # Linear: under 100 bytes a node (a dense matrix needs 8 n bytes a node).
    assert peak_bytes < 100 * n, peak_bytes
    assert_allclose(weights @ profile.speed_mps, np.interp(z, depth, speed), rtol=0.0, atol=1e-9)
    assert_allclose(weights.sum(axis=1), 1.0, rtol=0.0, atol=1e-12)
    # A small grid's matrix is the dense hat-function matrix it was before.
    small = profile.interpolation_weights([0.0, 0.0025, 1000.0]).toarray()
    assert_allclose(small[:, :2], [[1.0, 0.0], [0.5, 0.5], [0.0, 0.0]], rtol=0.0, atol=1e-9)
    assert_allclose(small[2, -1], 1.0, rtol=0.0, atol=0.0)
    assert_allclose(small.sum(axis=1), 1.0, rtol=0.0, atol=1e-12)


# -- errors ------------------------------------------------------------------------


def _truncate(lines: list[str], keep: int, chars: int) -> list[str]:
    """The first ``keep`` lines, then ``chars`` characters of the next: a cut-off file."""
    return [*lines[:keep], lines[keep][:chars]]


def _replace(lines: list[str], line_no: int, old: str, new: str) -> list[str]:
    out = list(lines)
    assert old in out[line_no - 1]
    out[line_no - 1] = out[line_no - 1].replace(old, new, 1)
    return out


def _drop_line(lines: list[str], line_no: int) -> list[str]:
    return lines[: line_no - 1] + lines[line_no:]


CSV_LINES = ["depth_m,speed_mps", "0.0,1500.0", "10.0,1499.0", "20.0,1498.5"]

# (file, damage, regex the message must match: file, line and field)
ERRORS = {
    "edf-xctd-truncated": (
        XCTD,
        lambda s: _truncate(s, 60, 12),
        r"C3_00011\.EDF line 61: field 'conductivity' value '' is missing",
    ),
    "edf-xctd-garbled": (
        XCTD,
        lambda s: _replace(s, 57, "\t28.92\t", "\tabc\t"),
        r"C3_00011\.EDF line 57: field 'temperature_c' value 'abc' is not a "
        r"number",
    ),
    "edf-xctd-no-header": (
        XCTD,
        lambda s: _drop_line(s, 32),
        r"C3_00011\.EDF line 32: field 'header' value '0\.9629.*data row",
    ),
    "edf-xctd-one-row": (
        XCTD,
        lambda s: s[:33],
        r"C3_00011\.EDF line 33: field 'data' value '1 valid rows' is fewer",
    ),
    "edf-xbt-garbled": (
        XBT,
        lambda s: _replace(s, 40, "1.37", "1.3.7"),
        r"T5_00004\.EDF line 40: field 'depth_m' value '1\.3\.7'",
    ),
    "edf-xbt-no-data-marker": (
        XBT,
        lambda s: _drop_line(s, 37),
        r"T5_00004\.EDF line 37: field 'header' value '0\.0\s+7718",
    ),
    "edf-xbt-no-rows": (
        XBT,
        lambda s: s[:37],
        r"T5_00004\.EDF line 37: field 'data' value '' is missing",
    ),
    "edf-xbt-bad-header-salinity": (
        XBT,
        lambda s: _replace(s, 27, "33.00 ppt", "3x.00 ppt"),
        r"T5_00004\.EDF line 27: field 'salinity' value '3x\.00' is not a number",
    ),
    "edf-xbt-impossible-header-salinity": (
        XBT,
        lambda s: _replace(s, 27, "33.00 ppt", "330.0 ppt"),
        r"T5_00004\.EDF line 27: field 'salinity' value '330\.0' is not a practical salinity",
    ),
    "edf-xsv-no-depth": (
        XSV,
        lambda s: _replace(s, 31, "Depth (m)", "Range (m)"),
        r"S2_synthetic\.EDF line 33: field 'header' value 'elapsed_s, range \(m\), speed_mps' "
        r"has no depth column",
    ),
    "edf-xbt-no-temperature-or-speed": (
        XBT,
        lambda s: _replace(_replace(s, 35, "Temperature", "Tension"), 36, "Sound Velocity", "SV"),
        r"T5_00004\.EDF line 37: field 'header' value .* has no temperature or sound velocity",
    ),
    "asvp-truncated": (
        ASVP,
        lambda s: _truncate(s, 10, 6),
        r"20120321_224205\.asvp line 11: field 'speed_mps' value '' is missing",
    ),
    "asvp-garbled": (
        ASVP,
        lambda s: _replace(s, 5, "1530.19", "153O.19"),
        r"20120321_224205\.asvp line 5: field 'speed_mps' value '153O\.19' is not",
    ),
    "asvp-no-header": (
        ASVP,
        lambda s: s[1:],
        r"20120321_224205\.asvp line 1: field 'header' value '0\.00 1531\.40'",
    ),
    "asvp-one-row": (
        ASVP,
        lambda s: s[:2],
        r"20120321_224205\.asvp line 2: field 'data' value '1 valid rows'",
    ),
    "svp-truncated": (
        CARIS,
        lambda s: _truncate(s, 100, 5),
        r"caris_test\.svp line 101: field 'speed_mps' value '' is missing",
    ),
    "svp-garbled": (
        CARIS,
        lambda s: _replace(s, 460, "1.", "x."),
        r"caris_test\.svp line 460: field 'depth_m' value 'x\.\d+' is not a number",
    ),
    "svp-no-header": (
        CARIS,
        lambda s: s[1:],
        r"caris_test\.svp line 1: field 'header' value '.*test\.svp' is not "
        r"'\[SVP_VERSION_2\]'",
    ),
    "svp-one-row": (
        CARIS,
        lambda s: s[:4] + s[452:],
        r"caris_test\.svp line 4: field 'data' value '1 valid rows'",
    ),
    "svp-bad-section": (
        CARIS,
        lambda s: _replace(s, 453, "2010-001", "2010-400"),
        r"caris_test\.svp line 453: field 'time' value '2010-400 15:41:44' is not",
    ),
    "cnv-truncated": (
        CNV,
        lambda s: _truncate(s, 400, 20),
        r"SBE19Plus_CTP_2013_066_200153\.cnv line 401: field 'tv290C' value '' is "
        r"missing",
    ),
    "cnv-garbled": (
        CNV,
        lambda s: _replace(s, 500, "1.2", "1,2"),
        r"SBE19Plus_CTP_2013_066_200153\.cnv line 500: field 'c0S/m' value '1,2\d*'",
    ),
    "cnv-no-header-end": (
        CNV,
        lambda s: _drop_line(s, 143),
        r"SBE19Plus_CTP_2013_066_200153\.cnv line 143: field 'header' value "
        r"'0\.029.*before the '\*END\*'",
    ),
    "cnv-in-air-only": (
        CNV,
        lambda s: s[:207],
        r"SBE19Plus_CTP_2013_066_200153\.cnv line 207: field 'data' value "
        r"'0 valid rows'.*salinity",
    ),
    "calc-truncated": (
        CALC,
        lambda s: _truncate(s, 8, 10),
        r"hsrr_2017_s250_dn242_0004\.calc line 9: field 'temperature_c' value '' "
        r"is missing",
    ),
    "calc-garbled": (
        CALC,
        lambda s: _replace(s, 7, "1544.64", "1544.6.4"),
        r"hsrr_2017_s250_dn242_0004\.calc line 7: field 'speed_mps' value "
        r"'1544\.6\.4'",
    ),
    "calc-no-header": (
        CALC,
        lambda s: _drop_line(s, 5),
        r"hsrr_2017_s250_dn242_0004\.calc line 5: field 'header' value '1\.4",
    ),
    "calc-one-row": (
        CALC,
        lambda s: [*s[:6], *s[18:]],
        r"hsrr_2017_s250_dn242_0004\.calc line 6: field 'data' value '1 valid rows'",
    ),
    "csv-truncated": (
        "cast.csv",
        lambda s: [*CSV_LINES[:3], "20.0"],
        r"cast\.csv line 4: field 'speed_mps' value '' is missing",
    ),
    "csv-garbled": (
        "cast.csv",
        lambda s: _replace(CSV_LINES, 3, "1499.0", "1499,0"),
        r"cast\.csv line 3: field 'row' value '10\.0,1499,0' has 3 fields",
    ),
    "csv-bad-number": (
        "cast.csv",
        lambda s: _replace(CSV_LINES, 2, "1500.0", "fast"),
        r"cast\.csv line 2: field 'speed_mps' value 'fast' is not a number",
    ),
    "csv-bad-header": (
        "cast.csv",
        lambda s: ["depth,sv", *CSV_LINES[1:]],
        r"cast\.csv line 1: field 'header' value 'depth,sv' is not "
        r"depth_m,speed_mps",
    ),
    "csv-one-row": (
        "cast.csv",
        lambda s: CSV_LINES[:2],
        r"cast\.csv line 2: field 'data' value '1 valid rows' is fewer",
    ),
}


@pytest.mark.parametrize(("file", "damage", "message"), ERRORS.values(), ids=ERRORS.keys())
def test_unparseable_file_names_file_line_field(tmp_path: Path, file, damage, message) -> None:
    source = CSV_LINES if file == "cast.csv" else _lines(file)
    path = _write(tmp_path / file, damage(source))
    with pytest.raises(ValueError, match=message):
        read_cast(path)


def test_assumed_salinity_must_be_physical() -> None:
    with pytest.raises(ValueError, match=r"T5_00004\.EDF: assumed_salinity_psu = 50\.0 is not"):
        read_edf(DATA / XBT, assumed_salinity_psu=50.0)


def test_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"notes\.txt line 1: cannot tell the cast format"):
        read_cast(_write(tmp_path / "notes.txt", ["hello", "world"]))
    with pytest.raises(ValueError, match=r"unknown cast format 'xyz'"):
        read_cast(DATA / ASVP, format="xyz")


def test_format_from_content(tmp_path: Path) -> None:
    """An unhelpful extension falls back on the first line's signature."""
    for file in (XCTD, ASVP, CARIS, CNV, CALC):
        renamed = _write(tmp_path / f"{file}.txt", _lines(file))
        assert [c.profile.n_nodes for c in read_cast(renamed)] == [
            c.profile.n_nodes for c in read_cast(DATA / file)
        ]
    # Explicit format wins over the extension.
    assert read_cast(_write(tmp_path / "cast.dat", CSV_LINES), format="csv")[0].profile.n_nodes == 3


# -- dropped rows are counted, noted and logged ------------------------------------

# (file, line number the bad row is inserted at, the row, words the note must hold)
INJECTED = {
    "edf-xctd-flagged": (
        XCTD,
        34,
        "1.0000\t28.87\t57.94\t35.55\t1543.80\t1022.53\t8002",
        "MK21 status",
    ),
    "edf-xbt-hot": (XBT, 39, "0.05\t7800.000\t0.30\t45.00\t1505.00", "temperature"),
    "asvp-fast": (ASVP, 3, "3.00 1900.00", "sound speed"),
    "svp-nan": (CARIS, 5, "9.780000 nan", "non-finite"),
    "cnv-hot": (CNV, 700, "      2.100   1.236947    45.0000  0.000e+00", "temperature"),
    "calc-frozen": (CALC, 7, "    2.0  1544.60  -1.000", "temperature"),
    "csv-reversal": ("cast.csv", 4, "5.0,1499.5", "depth not below"),
}


@pytest.mark.parametrize(
    ("file", "line_no", "row", "words"), INJECTED.values(), ids=INJECTED.keys()
)
def test_injected_bad_row_is_counted(tmp_path: Path, caplog, file, line_no, row, words) -> None:
    source = CSV_LINES if file == "cast.csv" else _lines(file)
    (tmp_path / "base").mkdir()
    base = read_cast(_write(tmp_path / "base" / file, source))[0]
    lines = [*source[: line_no - 1], row, *source[line_no - 1 :]]
    with caplog.at_level(logging.WARNING, logger="graphslam.acoustics.casts"):
        cast = read_cast(_write(tmp_path / file, lines))[0]
    assert cast.dropped_rows == base.dropped_rows + 1
    assert cast.profile.n_nodes == base.profile.n_nodes
    pattern = re.compile(rf"dropped \d+ rows?: .*{words}.*\blines? ([\d, -]+, )?{line_no}\b")
    assert any(pattern.search(n) for n in cast.notes), cast.notes
    assert any(file in r.getMessage() and pattern.search(r.getMessage()) for r in caplog.records)
