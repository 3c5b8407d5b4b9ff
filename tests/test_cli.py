"""The ``graphslam`` command line: eigenray tables and JSON, the mismatch demo, error paths."""

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from graphslam import __version__
from graphslam.cli import main

CASTS = Path(__file__).parent / "data" / "casts"
SUMMER_DEPTH_M = [0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250]
SUMMER_SPEED_MPS = [1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499]
GEOMETRY = ["--source-depth", "60", "--range", "1852", "--target-depth", "207.6"]


@pytest.fixture
def summer_csv(tmp_path):
    path = tmp_path / "summer.csv"
    rows = "".join(f"{z},{c}\n" for z, c in zip(SUMMER_DEPTH_M, SUMMER_SPEED_MPS, strict=True))
    path.write_text("depth_m,speed_mps\n" + rows)
    return path


def _json_eigenrays(capsys, *argv):
    assert main(["eigenray", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_eigenray_json_design_case(summer_csv, capsys):
    """DESIGN.md: three eigenrays, one-way 1.234036, 1.237134, 1.237263 s, launched up."""
    rays = _json_eigenrays(capsys, "--ssp", str(summer_csv), *GEOMETRY)
    assert len(rays) == 3
    assert_allclose(
        [r["travel_time_s"] for r in rays], [1.234036, 1.237134, 1.237263], rtol=0, atol=5e-7
    )
    assert_allclose(
        [r["two_way_time_s"] for r in rays],
        [2.0 * r["travel_time_s"] for r in rays],
        rtol=0,
        atol=1e-15,
    )
    assert_allclose(
        [r["launch_elevation_deg"] for r in rays], [11.52, 0.0056, 5.58], rtol=0, atol=5e-3
    )
    assert all(r["arrival_elevation_deg"] < 0.0 for r in rays)
    assert {r["branch"] for r in rays} == {"up-1"}
    assert {r["kind"] for r in rays} == {"turning-above"}
    assert {r["n_turns"] for r in rays} == {1}
    assert {r["profile_source"] for r in rays} == {"summer.csv"}
    # Snell: p = cos(theta_s) / c(60 m) = cos(theta_t) / c(207.6 m); 200-250 m is 1499 m/s.
    for r in rays:
        cos_s = math.cos(math.radians(r["launch_elevation_deg"]))
        cos_t = math.cos(math.radians(r["arrival_elevation_deg"]))
        assert_allclose(r["ray_parameter"], cos_s / 1508.0, rtol=1e-12)
        assert_allclose(r["ray_parameter"], cos_t / 1499.0, rtol=1e-9)


def test_eigenray_table_design_case(summer_csv, capsys):
    assert main(["eigenray", "--ssp", str(summer_csv), *GEOMETRY]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith("up-1")]
    assert len(rows) == 3
    assert [row[2] for row in rows] == ["1.234036", "1.237134", "1.237263"]
    assert "summer.csv" in out


@pytest.mark.parametrize(
    ("name", "source"),
    [("C3_00011.EDF", "C3_00011.EDF"), ("20120321_224205.asvp", "20120321_224205.asvp")],
    ids=["sippican-xctd", "kongsberg-asvp"],
)
def test_eigenray_on_real_casts(name, source, capsys):
    """Every reported ray is a real eigenray: the straight-line time bounds it from below."""
    rays = _json_eigenrays(capsys, "--ssp", str(CASTS / name), *GEOMETRY)
    assert rays, "a bottom point 1 nmi ahead is reached in these casts"
    slant_m = (1852.0**2 + (207.6 - 60.0) ** 2) ** 0.5
    for r in rays:
        assert r["profile_source"] == source
        # Speeds in these casts lie between 1480 and 1545 m/s over 60-210 m.
        assert slant_m / 1545.0 < r["travel_time_s"] < 1.01 * slant_m / 1480.0
        assert r["arrival_elevation_deg"] < 0.0  # every path arrives going down
    times = [r["travel_time_s"] for r in rays]
    assert times == sorted(times)


def test_eigenray_caris_section(capsys):
    rays = _json_eigenrays(
        capsys,
        "--ssp",
        str(CASTS / "caris_test.svp"),
        "--section",
        "1",
        "--source-depth",
        "20",
        "--range",
        "500",
        "--target-depth",
        "100",
    )
    assert rays
    assert rays[0]["profile_source"].endswith("section 2")


def test_eigenray_shadow_zone(tmp_path, capsys):
    """A strong downward gradient: a shallow target far away is in the shadow."""
    path = tmp_path / "down.csv"
    path.write_text("depth_m,speed_mps\n0,1540\n100,1500\n300,1490\n")
    argv = ["--ssp", str(path), "--source-depth", "50", "--range", "5000", "--target-depth", "10"]
    assert main(["eigenray", *argv]) == 0
    assert "no eigenray (shadow zone)" in capsys.readouterr().out
    assert _json_eigenrays(capsys, *argv) == []


def _bad_file(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("depth_m,speed_mps\n0,1500\nten,1499\n")
    return path


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (lambda d, s: ["--ssp", str(d / "missing.csv"), *GEOMETRY], "No such file"),
        (lambda d, s: ["--ssp", str(d), *GEOMETRY], "directory"),
        (lambda d, s: ["--ssp", str(_bad_file(d)), *GEOMETRY], "bad.csv line 3"),
        (
            lambda d, s: (
                ["--ssp", str(s), "--source-depth", "60", "--range", "1852"]
                + ["--target-depth", "400"]
            ),
            "target_depth_m",
        ),
        (
            lambda d, s: (
                ["--ssp", str(s), "--source-depth", "-5", "--range", "1852"]
                + ["--target-depth", "100"]
            ),
            "source depth",
        ),
        (
            lambda d, s: (
                ["--ssp", str(s), "--source-depth", "60", "--range", "-10"]
                + ["--target-depth", "100"]
            ),
            "--range -10.0 m",
        ),
        (
            lambda d, s: ["--ssp", str(CASTS / "caris_test.svp"), "--section", "8", *GEOMETRY],
            "--section 8",
        ),
    ],
    ids=[
        "missing-file",
        "directory",
        "unparsable",
        "target-below-profile",
        "source-above-profile",
        "negative-range",
        "bad-section",
    ],
)
def test_eigenray_errors_are_one_line_exit_2(argv, needle, tmp_path, summer_csv, capsys):
    assert main(["eigenray", *argv(tmp_path, summer_csv)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("graphslam: error: ")
    assert needle in lines[0]
    assert "Traceback" not in captured.err
    assert captured.out == ""


def test_usage_errors_exit_2(capsys):
    assert main([]) == 2
    assert main(["eigenray", "--ssp", "x.csv"]) == 2
    assert main(["eigenray", "--ssp", "x.csv", "--range", "ten", *GEOMETRY[:2]]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"graphslam {__version__}"


def test_demo_mismatch_writes_figure_and_numbers(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["demo-mismatch", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "true depth 1852 m ahead:      209.92 m" in text
    assert "eigenray up-1" in text
    assert str(out / "mismatch.png") in text
    assert (out / "mismatch.png").stat().st_size > 1000
    doc = json.loads((out / "mismatch.json").read_text())
    assert_allclose(doc["true_depth_m"], 234.0 - 0.013 * 1852.0, rtol=0, atol=1e-9)
    # Measured with the 60 m sonar (surface-reflecting inversion): 208.55 m.
    assert doc["perceived_depth_m"] == pytest.approx(208.55, abs=1.5)
    assert doc["fan_depth_error_max_abs_m"] > 100.0
    assert len(doc["returns"]) == doc["n_returns"] > 31
    assert [e["branch"] for e in doc["eigenrays"]] == ["up-1"]


def test_demo_mismatch_json_70_m(capsys):
    assert main(["demo-mismatch", "--source-depth", "70", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["source_depth_m"] == 70.0
    assert doc["files"] == {}
    # Regression guard around the measured 127.97 m (true 209.92 m).
    assert 0.85 * 127.97 < doc["perceived_depth_m"] < 1.15 * 127.97
    assert len(doc["eigenrays"]) == 3


def test_demo_mismatch_bad_depth_exit_2(capsys):
    assert main(["demo-mismatch", "--source-depth", "300"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith("graphslam: error: MismatchConfig")


def test_console_script_exit_codes(summer_csv, tmp_path):
    """The installed entry point (or ``python -m graphslam.cli``) returns the status."""
    script = shutil.which("graphslam", path=str(Path(sys.executable).parent))
    command = [script] if script else [sys.executable, "-m", "graphslam.cli"]
    ok = subprocess.run(
        [*command, "eigenray", "--ssp", str(summer_csv), *GEOMETRY, "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert ok.returncode == 0, ok.stderr
    assert len(json.loads(ok.stdout)) == 3
    bad = subprocess.run(
        [*command, "eigenray", "--ssp", str(tmp_path / "missing.csv"), *GEOMETRY],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1
    assert "Traceback" not in bad.stderr


def test_simulate_makes_the_folders_of_its_outputs_and_refuses_a_folder(tmp_path, capsys):
    """On a fresh clone `out/` does not exist: simulate writes into new folders (it failed
    with an HDF5 error), and an --out that is a folder is one line, exit 2, before any work."""
    out = tmp_path / "out" / "tour" / "mission.nc"
    figure = tmp_path / "out" / "figs" / "mission.png"
    assert main(["simulate", "seed-4.1-nav-correction", "--out", str(out),
                 "--figure", str(figure)]) == 0  # fmt: skip
    assert out.stat().st_size > 0
    assert figure.stat().st_size > 0
    capsys.readouterr()
    assert main(["simulate", "seed-4.1-nav-correction", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "is a folder" in err[0]
