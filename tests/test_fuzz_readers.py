"""Every reader fed mutated and truncated copies of real files raises only its documented errors.

Property-based (hypothesis, derandomized so CI is deterministic): the
inputs are the real cast files of ``tests/data/casts/``, the shipped
scenario presets and a mission log written by the project's own writer;
the mutations delete, repeat, swap, cut and overwrite lines, flip and
overwrite bytes and truncate the file. The documented errors are:

- cast readers (:func:`graphslam.acoustics.casts.read_cast`): ``ValueError``;
- scenarios (:func:`graphslam.scenarios.config.parse_scenario`, ``load_scenario``): ``ValueError``;
- mission logs (:func:`graphslam.missionlog.read_log`): ``ValueError``
  (``FileNotFoundError`` only for a missing path).

A ``ValueError`` must name the file; the CLI turns each into one line on
stderr and exit status 2 (checked on a sample of mutated files).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphslam.acoustics.casts import read_cast
from graphslam.cli import main
from graphslam.missionlog import MEASUREMENT_TABLES, MissionLog, read_log, records, write_log
from graphslam.scenarios.config import PRESET_DIR, load_scenario, parse_scenario

DATA = Path(__file__).parent / "data" / "casts"
CAST_FILES = sorted(p.name for p in DATA.iterdir() if p.name != "README.md")
PRESETS = sorted(p.name for p in PRESET_DIR.glob("*.toml"))

FUZZ = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# -- mutations -------------------------------------------------------------------

#: Values a ``key = value`` line may get (TOML types and numbers of every kind).
_VALUES = st.sampled_from(
    [b'"x"', b"[1, \"a\"]", b"{a = 1}", b"true", b"-1", b"0", b"1e400", b"nan", b"inf",
     b"[]", b"[[1.0, 2.0]]", b"[[1.0]]", b'"R1"', b"1.5", b"-1e9", b"1e9", b"[0.0, -5.0]"]
)  # fmt: skip
_JUNK = st.sampled_from(
    [
        b"",
        b"nan",
        b"-inf",
        b"1e400",
        b"-0",
        b",",
        b";",
        b"\t",
        b"=",
        b"[",
        b"]",
        b'"',
        b"x",
        b"\xff\xfe",
        b"\x00",
        b"9" * 30,
        b"-1",
        b"0",
        b"*END*",
        b"[SVP_VERSION_2]",
        b"Section",
    ]
)


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` after one to three random edits of its lines or bytes."""
    lines = data.split(b"\n")
    for _ in range(draw(st.integers(1, 3))):
        op = draw(
            st.sampled_from(
                ["delete", "repeat", "swap", "cut_line", "junk", "flip", "truncate", "value"]
            )
        )
        i = draw(st.integers(0, len(lines) - 1))
        if op == "delete" and len(lines) > 1:
            del lines[i]
        elif op == "repeat":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "cut_line":
            lines[i] = lines[i][: draw(st.integers(0, max(0, len(lines[i]))))]
        elif op == "junk":
            pos = draw(st.integers(0, len(lines[i])))
            cut = draw(st.integers(0, 12))
            lines[i] = lines[i][:pos] + draw(_JUNK) + lines[i][pos + cut :]
        elif op == "flip" and lines[i]:
            pos = draw(st.integers(0, len(lines[i]) - 1))
            line = bytearray(lines[i])
            line[pos] = draw(st.integers(0, 255))
            lines[i] = bytes(line)
        elif op == "value" and b"=" in lines[i]:
            lines[i] = lines[i].split(b"=", 1)[0] + b"= " + draw(_VALUES)
        elif op == "truncate":
            lines = lines[: i + 1]
            lines[-1] = lines[-1][: draw(st.integers(0, len(lines[-1])))]
    return b"\n".join(lines)


def _assert_names_file(exc: BaseException, name: str) -> None:
    assert name in str(exc), f"error does not name the file {name}: {exc}"


# -- cast files --------------------------------------------------------------------


#: The design test profile (DESIGN.md) as a plain CSV cast: the one format without a real file.
SUMMER_CSV = b"depth_m,speed_mps\n" + b"".join(
    b"%d,%d\n" % row
    for row in zip(
        (0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250),
        (1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499),
        strict=True,
    )
)


@pytest.mark.parametrize("name", [*CAST_FILES, "summer.csv"])
def test_cast_readers_raise_only_value_error(name, tmp_path):
    original = SUMMER_CSV if name == "summer.csv" else (DATA / name).read_bytes()

    @FUZZ
    @given(data=mutated(original))
    def check(data):
        path = tmp_path / name
        path.write_bytes(data)
        try:
            casts = read_cast(path)
        except ValueError as exc:
            _assert_names_file(exc, name)
            return
        assert casts
        for cast in casts:
            assert cast.profile.n_nodes >= 2
            assert np.all(np.diff(cast.profile.depth_m) > 0)

    check()


# -- scenario files --------------------------------------------------------------------


@pytest.mark.parametrize("name", PRESETS)
def test_scenario_parser_raises_only_value_error(name, tmp_path):
    original = (PRESET_DIR / name).read_bytes()

    @FUZZ
    @given(data=mutated(original))
    def check(data):
        path = tmp_path / name
        path.write_bytes(data)
        try:
            load_scenario(path)
        except ValueError as exc:
            _assert_names_file(exc, name)

    check()


def test_scenario_text_with_bad_utf8_names_file_and_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b'[scenario]\nname = "x"\ndescription = "caf\xe9"\n')
    with pytest.raises(ValueError, match=r"bad\.toml.*line 3"):
        load_scenario(path)
    with pytest.raises(ValueError, match="not valid TOML"):
        parse_scenario("[world\nkind = 1", source="s.toml")


# -- mission logs ----------------------------------------------------------------------


def _small_log() -> MissionLog:
    tables = {name: cls.empty() for name, cls in MEASUREMENT_TABLES.items()}
    t = np.arange(6.0)
    tables["ins"] = records.InsTable(
        time_s=t,
        velocity_east_mps=np.full(6, 2.0),
        velocity_north_mps=np.zeros(6),
        velocity_down_mps=np.zeros(6),
        heading_rad=np.full(6, np.pi / 2),
        pitch_rad=np.zeros(6),
        roll_rad=np.zeros(6),
    )
    tables["depth"] = records.DepthTable(time_s=t, depth_m=np.full(6, 50.0))
    tables["navfix"] = records.NavFixTable(time_s=[0.0], east_m=[0.0], north_m=[0.0], sigma_m=[4.0])
    tables["pings"] = records.PingTable(time_s=[0.0, 2.0, 4.0])
    tables["detections"] = records.DetectionTable(
        ping_index=[0, 1, 2],
        two_way_time_s=[1.3, 1.29, 1.28],
        elevation_rad=[-0.2, -0.2, -0.21],
        bearing_rad=[0.01, 0.0, -0.01],
        sigma_time_s=[2e-4] * 3,
        sigma_elevation_rad=[5e-3] * 3,
        sigma_bearing_rad=[5e-3] * 3,
        detection_id=[0, 0, 0],
    )
    tables["casts"] = records.CastTable(time_s=[-10.0], east_m=[0.0], north_m=[0.0], group=["R"])
    tables["cast_nodes"] = records.CastNodeTable(
        cast_index=[0, 0, 0], depth_m=[0.0, 100.0, 300.0], speed_mps=[1520.0, 1505.0, 1495.0]
    )
    return MissionLog(
        meta={"scenario": "fuzz", "seed": 1}, sensors={"fls": {"sector_rad": 1.5}}, **tables
    )


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "mission.nc"
    write_log(_small_log(), path)
    return path.read_bytes()


@st.composite
def damaged(draw, data: bytes) -> bytes:
    """A truncated copy, or one with a few bytes overwritten (binary: no lines)."""
    if draw(st.booleans()):
        return data[: draw(st.integers(0, len(data) - 1))]
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        out[draw(st.integers(0, len(out) - 1))] = draw(st.integers(0, 255))
    return bytes(out)


def test_log_reader_raises_only_value_error(log_bytes, tmp_path):
    @settings(FUZZ, max_examples=60)
    @given(data=st.data())
    def check(data):
        path = tmp_path / "mission.nc"
        path.write_bytes(data.draw(damaged(log_bytes)))
        try:
            log = read_log(path, with_truth=data.draw(st.booleans()))
        except ValueError as exc:
            _assert_names_file(exc, "mission.nc")
            return
        assert len(log.pings) == 3

    check()


def test_log_reader_on_a_text_file_names_it(tmp_path):
    path = tmp_path / "notes.nc"
    path.write_text("not a log\n")
    with pytest.raises(ValueError, match=r"notes\.nc.*not a NetCDF-4/HDF5 file"):
        read_log(path)


# -- the command line: one line, exit 2 ---------------------------------------------------


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("graphslam: error:")]
    assert len(errors) == 1, err
    assert "Traceback" not in "\n".join(err)
    return errors[0]


@pytest.mark.parametrize(
    ("name", "cut"),
    [(n, c) for n in CAST_FILES for c in (0.3,)],
)
def test_cli_truncated_cast_file_is_one_line_exit_2(name, cut, tmp_path, capsys):
    data = (DATA / name).read_bytes()
    path = tmp_path / name
    path.write_bytes(data[: int(cut * len(data))] + b"\n1,2,3,x,\n")
    argv = ["eigenray", "--ssp", str(path), "--source-depth", "5", "--range", "100",
            "--target-depth", "6"]  # fmt: skip
    assert main(argv) == 2
    assert name in _one_error_line(capsys)


def test_cli_bad_scenario_is_one_line_exit_2(tmp_path, capsys):
    text = (PRESET_DIR / PRESETS[0]).read_text().replace("[world]", "[world]\nbogus_key = 3")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["simulate", str(path), "--out", str(tmp_path / "x.nc")]) == 2
    assert "bogus_key" in _one_error_line(capsys)


def test_cli_damaged_log_is_one_line_exit_2(log_bytes, tmp_path, capsys):
    path = tmp_path / "mission.nc"
    path.write_bytes(log_bytes[: len(log_bytes) // 2])
    assert main(["smooth", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "mission.nc" in _one_error_line(capsys)
