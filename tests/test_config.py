"""Scenario files: schema validation, unit keys, presets and deterministic simulation."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.cli import main
from graphslam.missionlog import read_log, write_log
from graphslam.scenarios.config import list_presets, load_scenario, parse_scenario

NMI = 1852.0
MINIMAL = """
[scenario]
name = "tiny"
seed = 3

[world]
kind = "uniform"
depth_m = [0.0, 100.0, 300.0]
speed_mps = [1510.0, 1500.0, 1495.0]
seabed_m = 200.0
contacts_east_m = [600.0]
contacts_north_m = [0.0]

[trajectory]
kind = "straight"
heading_deg = 90.0
duration_s = 20.0
depth_m = 50.0
"""


def test_presets_are_listed_with_descriptions():
    names = [name for name, _ in list_presets()]
    assert sorted(names) == sorted(
        [
            "sab-transit",
            "sab-transit-segment",
            "seed-4.1-nav-correction",
            "seed-4.2-eof",
            "seed-5.1-manoeuvre",
            "seed-5.2-revisit",
            "blake-plateau-survey",
        ]
    )
    assert all(len(desc) > 20 for _, desc in list_presets())


def test_unit_keys_are_converted():
    sc = parse_scenario(MINIMAL + "\n[sensors.fls]\nsector_deg = 60.0\n", source="t.toml")
    assert_allclose(sc.trajectory_options["heading_rad"], np.pi / 2)
    assert_allclose(sc.sensor_options["fls"]["sector_rad"], np.radians(60.0))
    turn = load_scenario("seed-5.1-manoeuvre")
    assert_allclose(turn.trajectory_options["turn_rate_rad_s"], np.radians(1.5))
    assert_allclose(turn.trajectory_options["heading_changes_rad"], np.radians([90.0, -120.0]))


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            ("[sensors.fls]\nsectr_deg = 60.0\n"),
            r"t\.toml: \[sensors\.fls\]: unknown key 'sectr_deg'",
        ),
        (("[sensors.sonar]\nx = 1\n"), r"unknown sensor table \[sensors\.sonar\]"),
        (("[sensors.fls]\nsigma_time_s = -1.0\n"), r"t\.toml: \[sensors\.fls\].*sigma_time_s"),
        (("[extras]\nx = 1\n"), r"unknown table"),
    ],
    ids=["unknown-key", "unknown-sensor", "bad-value", "unknown-table"],
)
def test_errors_name_file_table_and_key(edit, match):
    with pytest.raises(ValueError, match=match):
        parse_scenario(MINIMAL + "\n" + edit, source="t.toml")


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('kind = "uniform"', 'kind = "moon"', r"\[world\] key 'kind' = 'moon' is unknown"),
        ('kind = "straight"', 'kind = "zigzag"', r"\[trajectory\] key 'kind' = 'zigzag'"),
        ("seed = 3", "seed = -3", r"\[scenario\] key 'seed' must be a non-negative integer"),
        (
            "duration_s = 20.0",
            "duration_s = 20.0\nspeeed_mps = 2.0",
            r"\[trajectory\]: unknown key 'speeed_mps'",
        ),
        ("seed = 3", "seed = 3\nname = [", r"not valid TOML"),
    ],
    ids=["world-kind", "trajectory-kind", "seed", "trajectory-key", "toml-syntax"],
)
def test_header_errors(old, new, match):
    with pytest.raises(ValueError, match=match):
        parse_scenario(MINIMAL.replace(old, new), source="t.toml")


def test_transit_world_options_are_checked():
    text = load_scenario("sab-transit").source
    assert text == "sab-transit.toml"
    bad = """
[world]
kind = "sab-transit"
n_contactz = 3
[trajectory]
kind = "straight"
"""
    with pytest.raises(ValueError, match=r"\[world\]: unknown key 'n_contactz'"):
        parse_scenario(bad, source="w.toml")


def test_same_seed_same_file_byte_for_byte(tmp_path):
    sc = parse_scenario(MINIMAL, source="t.toml")
    a = write_log(sc.simulate(), tmp_path / "a.nc")
    b = write_log(sc.simulate(), tmp_path / "b.nc")
    c = write_log(sc.simulate(seed=4), tmp_path / "c.nc")
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_seed_41_preset_is_the_seed_geometry():
    log = load_scenario("seed-4.1-nav-correction").simulate()
    truth = log.truth
    assert len(log.pings) == 40
    # Contact one nautical mile ahead of the 120 nmi start, on the seabed at 207.6 m.
    assert len(truth.contacts) == 1
    assert_allclose(-truth.contacts.east_m[0], 121.0 * NMI, atol=1e-6)
    assert_allclose(truth.contacts.depth_m[0], 207.6, atol=1e-6)
    assert_allclose(-truth.track.east_m[0], 120.0 * NMI, atol=1e-6)
    assert_allclose(truth.track.depth_m, 50.0, atol=1e-9)
    # The fix has just been taken: no drift at the start.
    assert truth.track.bias_east_mps[0] == 0.0
    assert truth.track.bias_north_mps[0] == 0.0
    # The profile in use: the watch cast at 100 nmi.
    watch = np.flatnonzero(log.casts.group == "watch")
    assert watch.size == 1
    assert_allclose(-log.casts.east_m[watch[0]], 100.0 * NMI, atol=1e-6)
    # With seed 41 the contact is seen on every ping (from 50 m it can be in a
    # shadow zone for other draws of the water column).
    assert len(np.unique(log.detections.ping_index)) == 40


def test_cli_scenarios_and_simulate(tmp_path, capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "seed-5.2-revisit" in out
    path = tmp_path / "tiny.toml"
    path.write_text(MINIMAL)
    log_path = tmp_path / "tiny.nc"
    assert (
        main(
            ["simulate", str(path), "--out", str(log_path), "--figure", str(tmp_path / "tiny.png")]
        )
        == 0
    )
    log = read_log(log_path)
    assert log.truth is None
    assert len(log.pings) > 5
    assert (tmp_path / "tiny.png").stat().st_size > 1000
    path.write_text(MINIMAL.replace("seabed_m = 200.0", "seabed_m = 200.0\ncolour = 1"))
    assert main(["simulate", str(path), "--out", str(log_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "unknown key 'colour'" in err[0]


def test_cli_run_and_smooth_write_metrics(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(MINIMAL.replace("duration_s = 20.0", "duration_s = 8.0"))
    out = tmp_path / "run"
    assert main(["run", str(path), "--method", "dead-reckoning,batch", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "pos RMSE m" in text
    import json

    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["methods"]) == {"dead-reckoning", "batch"}
    assert doc["methods"]["batch"]["n_pings"] == 6
    assert (out / "track.png").stat().st_size > 1000
    # smooth a recorded log: without --truth there are no metrics
    out2 = tmp_path / "smooth"
    assert main(["smooth", str(out / "mission.nc"), "--method", "batch", "--out", str(out2)]) == 0
    assert not (out2 / "metrics.json").exists()
    assert (out2 / "batch_estimate.npz").exists()
    assert main(["smooth", str(out / "mission.nc"), "--method", "magic", "--out", str(out2)]) == 2
