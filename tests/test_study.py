"""The Monte-Carlo study runner: seeding, restart, joblib and Dask paths, Dataset, summary, config.

One tiny study (the seed §4.1 mission cut to 3 s, dead reckoning and
iSAM2, two seeds) is run once in this process; the other paths must give
the same numbers, bit for bit, except the wall-clock timings.
"""

from __future__ import annotations

import csv
import shutil
import tomllib

import numpy as np
import pytest
import xarray as xr

from graphslam.cli import main
from graphslam.scenarios.config import PRESET_DIR
from graphslam.studies import study
from graphslam.studies.study import (
    TIMING_VARIABLES,
    load_study,
    parse_study,
    run_seeds,
    run_study,
    study_records,
    summary_table,
)
from graphslam.toml_io import toml_dumps

TINY = """
[study]
name = "tiny"
methods = ["dead-reckoning", "isam2"]
scenarios = ["seed-4.1-nav-correction"]
n_seeds = 2
root_seed = 1

[scenario_overrides."seed-4.1-nav-correction".trajectory]
duration_s = 3.0
"""


@pytest.fixture(scope="module")
def tiny_config():
    return parse_study(TINY, source="tiny.toml")


@pytest.fixture(scope="module")
def serial(tiny_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return run_study(tiny_config, out, n_jobs=1, progress=False)


def _without_timing(ds: xr.Dataset) -> xr.Dataset:
    return ds.drop_vars([v for v in TIMING_VARIABLES if v in ds])


def test_seeds_come_from_seed_sequence_spawn():
    seeds = run_seeds(2026, 6)
    # Child i of SeedSequence(root).spawn(n) is SeedSequence(root, spawn_key=(i,)).
    expected = [
        int(np.random.SeedSequence(2026, spawn_key=(i,)).generate_state(1, np.uint32)[0])
        for i in range(6)
    ]
    assert seeds == expected
    assert len(set(seeds)) == 6
    assert run_seeds(2026, 3) == seeds[:3]
    assert run_seeds(2027, 6) != seeds


def test_records_share_the_seed_of_a_run_across_methods(tiny_config):
    records = study_records(tiny_config)
    assert len(records) == 4
    assert {r.key for r in records} == {
        f"seed-4.1-nav-correction__{m}__run000{i}"
        for m in ("dead-reckoning", "isam2")
        for i in (0, 1)
    }
    seeds = run_seeds(1, 2)
    for r in records:
        assert r.seed == seeds[r.run]
    assert records == study_records(parse_study(TINY, source="tiny.toml"))
    # A record is a plain value: it pickles and compares equal afterwards.
    import pickle

    assert pickle.loads(pickle.dumps(records[1])) == records[1]


def test_dataset_dims_and_variables(serial):
    ds = serial.dataset
    assert dict(ds.sizes) == {"run": 2, "method": 2, "time": ds.sizes["time"]}
    assert ds.sizes["time"] >= 2
    assert list(ds["method"].values) == ["dead-reckoning", "isam2"]
    assert ds["seed"].values.tolist() == run_seeds(1, 2)
    for name in ("position_rmse_m", "position_final_error_m", "contact_horizontal_rmse_m",
                 "contact_depth_rmse_m", "ssp_rms_mps", "position_anees",
                 "run_time_per_ping_s", "s44_met_2", "s44_order_met"):
        assert ds[name].dims == ("run", "method"), name
    for name in ("position_error_m", "position_sigma_m", "position_depth_error_m"):
        assert ds[name].dims == ("run", "method", "time"), name
    # The per-ping errors agree with the scalar metrics computed separately.
    err = ds["position_error_m"].values
    np.testing.assert_allclose(
        ds["position_rmse_m"].values, np.sqrt(np.mean(err**2, axis=-1)), rtol=1e-12
    )
    np.testing.assert_allclose(ds["position_final_error_m"].values, err[..., -1], rtol=1e-12)
    assert ds["run_time_s"].attrs["timing"] == 1
    # Dead reckoning estimates no contact; iSAM2 does (once confirmed: not in every 3-s run).
    assert np.isnan(ds["contact_horizontal_rmse_m"].sel({"method": "dead-reckoning"})).all()
    assert np.isfinite(ds["contact_horizontal_rmse_m"].sel({"method": "isam2"})).any()
    # The written file holds the same numbers.
    with xr.open_dataset(serial.files["dataset"], engine="h5netcdf") as disk:
        xr.testing.assert_identical(disk.load(), ds)


def test_restart_skips_done_runs(serial, tiny_config, tmp_path, monkeypatch):
    shutil.copytree(serial.out_dir / "runs", tmp_path / "runs")
    (tmp_path / "runs" / "seed-4.1-nav-correction__isam2__run0001.nc").unlink()
    calls = []
    real = study.execute_record

    def counting(record):
        calls.append(record.key)
        return real(record)

    monkeypatch.setattr(study, "execute_record", counting)
    again = run_study(tiny_config, tmp_path, n_jobs=1, progress=False)
    assert calls == ["seed-4.1-nav-correction__isam2__run0001"]
    assert again.executed == tuple(calls)
    assert len(again.skipped) == 3
    xr.testing.assert_identical(
        _without_timing(again.dataset), _without_timing(serial.dataset)
    )
    # A changed option is a different run: it is not skipped.
    text = TINY.replace('"dead-reckoning", "isam2"', '"dead-reckoning"')
    changed = parse_study(text.replace("root_seed = 1", "root_seed = 1\nchart = false"),
                          source="tiny.toml")
    calls.clear()
    run_study(changed, tmp_path, n_jobs=1, progress=False)
    assert sorted(calls) == [f"seed-4.1-nav-correction__dead-reckoning__run000{i}" for i in (0, 1)]


def test_joblib_matches_serial(serial, tiny_config, tmp_path):
    par = run_study(tiny_config, tmp_path, n_jobs=2, progress=False)
    assert len(par.executed) == 4
    xr.testing.assert_identical(_without_timing(par.dataset), _without_timing(serial.dataset))


def test_dask_cluster_matches_local(serial, tiny_config, tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = run_study(
            tiny_config, tmp_path, scheduler=cluster.scheduler_address, progress=False
        )
    assert len(remote.executed) == 4
    xr.testing.assert_identical(
        _without_timing(remote.dataset), _without_timing(serial.dataset)
    )


def test_summary_equals_hand_computation(serial):
    per_run: dict[str, dict[str, list[float]]] = {}
    for path in sorted((serial.out_dir / "runs").glob("*.nc")):
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            m = per_run.setdefault(ds.attrs["method"], {})
            for name in ("position_rmse_m", "ssp_rms_mps", "run_time_s", "n_pings"):
                m.setdefault(name, []).append(float(ds[name]))
    with open(serial.files["summary_csv"], newline="") as f:
        rows = {row["method"]: row for row in csv.DictReader(f)}
    assert set(rows) == {"dead-reckoning", "isam2"}
    for method, m in per_run.items():
        row = rows[method]
        assert int(row["n_runs"]) == 2
        for name in ("position_rmse_m", "ssp_rms_mps"):
            v = np.array(m[name])
            assert float(row[f"{name}_mean"]) == pytest.approx(v.sum() / 2, rel=1e-12)
            hand_std = np.sqrt(((v - v.mean()) ** 2).sum() / (v.size - 1))
            assert float(row[f"{name}_std"]) == pytest.approx(hand_std, rel=1e-9)
        per_ping = np.array(m["run_time_s"]) / np.array(m["n_pings"])
        assert float(row["run_time_per_ping_s_mean"]) == pytest.approx(per_ping.mean())
    md = (serial.out_dir / "summary.md").read_text()
    mean = float(rows["isam2"]["position_rmse_m_mean"])
    std = float(rows["isam2"]["position_rmse_m_std"])
    assert f"| isam2 | 2 | 0 | {mean:.2f} ± {std:.2f} |" in md
    assert summary_table(serial.dataset)[0]["method"] == "dead-reckoning"


def test_s44_fraction_is_the_share_of_runs_meeting_the_order(serial):
    ds = serial.dataset
    rows = {r["method"]: r for r in summary_table(ds)}
    for order in ("special", "1a", "2"):
        met = ds[f"s44_met_{order}"].sel({"method": "isam2"}).values
        assert rows["isam2"][f"s44_met_{order}_fraction"] == pytest.approx(np.nanmean(met))
    # An order is met only if every laxer order is met too.
    special, order_1a, order_2 = (ds[f"s44_met_{o}"].values for o in ("special", "1a", "2"))
    assert np.isfinite(order_2).all()
    assert np.all(special <= order_1a)
    assert np.all(order_1a <= order_2)


@pytest.mark.parametrize("path", sorted(PRESET_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_toml_dumps_round_trips_scenario_files(path):
    doc = tomllib.loads(path.read_text())
    assert tomllib.loads(toml_dumps(doc)) == doc


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[study]\nmethods=['isam2']\nscenarios=['seed-4.1-nav-correction']", "'n_seeds'"),
        (TINY.replace("n_seeds = 2", "n_seeds = 0"), "'n_seeds' must be an integer >= 1"),
        (TINY.replace('"isam2"]', '"isam3"]'), "unknown method 'isam3'"),
        (TINY.replace('["seed-4.1-nav-correction"]', '["nowhere", "seed-4.1-nav-correction"]'),
         "unknown scenario 'nowhere'"),
        (TINY + "\n[study2]\n", "unknown table [study2]"),
        (TINY.replace("root_seed", "rootseed"), "unknown key 'rootseed'"),
        (TINY.replace("duration_s", "duraton_s"), "unknown key 'duraton_s'"),
        (TINY + "\n[method_options.isam2]\nhuberk = 2.0\n", "no option 'huberk'"),
        (TINY + "\n[method_options.batch]\nhuber_k = 2.0\n", "[method_options.batch]"),
        (TINY.replace("root_seed = 1", "chart = 1"), "'chart' must be true or false"),
    ],
    ids=["no-seeds", "zero-seeds", "method", "scenario", "table", "study-key",
         "override-key", "option-key", "option-method", "chart"],
)
def test_bad_config_names_the_key(text, expected):
    with pytest.raises(ValueError, match="tiny.toml") as info:
        parse_study(text, source="tiny.toml")
    assert expected in str(info.value)


def test_a_failed_run_is_recorded_counted_and_retried(tmp_path, monkeypatch):
    from graphslam.studies.run import METHODS

    def boom(log, config, progress):
        raise RuntimeError("solver diverged")

    monkeypatch.setitem(METHODS, "boom", boom)
    text = TINY.replace('"isam2"]', '"boom"]').replace("n_seeds = 2", "n_seeds = 1")
    config = parse_study(text, source="tiny.toml")
    first = run_study(config, tmp_path, n_jobs=1, progress=False)
    ds = first.dataset
    assert ds["failed"].values.tolist() == [[0.0, 1.0]]
    assert ds["error"].values[0, 1] == "RuntimeError: solver diverged"
    assert np.isnan(ds["position_rmse_m"].values[0, 1])
    assert np.isnan(ds["position_error_m"].values[0, 1]).all()
    rows = {r["method"]: r for r in summary_table(ds)}
    assert (rows["boom"]["n_failed"], rows["dead-reckoning"]["n_failed"]) == (1, 0)
    assert rows["boom"]["position_rmse_m_n"] == 0
    again = run_study(config, tmp_path, n_jobs=1, progress=False)
    assert again.executed == ("seed-4.1-nav-correction__boom__run0000",)


def test_cli_study(serial, tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "out"
    shutil.copytree(serial.out_dir / "runs", out / "runs")
    assert main(["study", str(config), "--out", str(out), "--jobs", "1"]) == 0
    text = capsys.readouterr().out
    assert "0 runs executed, 4 already done" in text
    assert "| seed-4.1-nav-correction | isam2 | 2 | 0 |" in text
    assert load_study(config).n_seeds == 2
    config.write_text(TINY.replace("n_seeds = 2", "n_seeds = -1"))
    assert main(["study", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "n_seeds" in err[0]
    assert str(config) in err[0]
