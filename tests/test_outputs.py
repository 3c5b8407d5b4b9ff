"""Output folders: a file --out fails before any work, one writer at a time, no silent overwrite.

The lock is an ``flock`` held by a live process (a second one is refused,
``--force`` or not) and gone with it, ``kill -9`` included; a folder that
holds a finished run is refused unless ``--force``, which removes that
run's files; a study's folder takes the same study again (a resume), not
another one.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from graphslam.cli import main
from graphslam.studies.outputs import (
    LOCK_FILE,
    RUN_MANIFEST,
    STUDY_MANIFEST,
    OutputError,
    claim_out_dir,
)

ROOT = Path(__file__).resolve().parents[1]

TINY_SCENARIO = """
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
duration_s = 8.0
depth_m = 50.0
"""

TINY_STUDY = """
[study]
name = "tiny"
methods = ["dead-reckoning"]
scenarios = ["seed-4.1-nav-correction"]
n_seeds = 1

[scenario_overrides."seed-4.1-nav-correction".trajectory]
duration_s = 3.0
"""


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("graphslam: error: --out ")
    return err[0]


@pytest.mark.parametrize("command", ["run", "smooth", "study"])
def test_a_file_as_out_fails_at_once_without_loading_the_estimators(command, tmp_path):
    target = tmp_path / "results.txt"
    target.write_text("not a folder\n")
    argv = {"run": ["run"], "smooth": ["smooth", "mission.nc"], "study": ["study", "s.toml"]}
    script = (
        "import sys, time\n"
        "from graphslam.cli import main\n"
        "t = time.perf_counter()\n"
        f"code = main({argv[command] + ['--out', str(target)]!r})\n"
        "print(code, round(time.perf_counter() - t, 3),"
        " 'graphslam.baselines.contract' in sys.modules, 'gtsam' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=ROOT, timeout=120, check=False)
    code, seconds, estimators, gtsam = done.stdout.split()
    assert (code, estimators, gtsam) == ("2", "False", "False")
    assert float(seconds) < 1.0
    err = done.stderr.strip().splitlines()
    assert err == [f"graphslam: error: --out {target}: is a file, not a folder; give a folder "
                   "to write into"]
    assert target.read_text() == "not a folder\n"


def test_out_under_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["run", "--out", str(tmp_path / "f" / "run")]) == 2
    assert "lies under" in _one_error_line(capsys)


def test_a_finished_run_is_refused_unless_force(tmp_path, capsys):
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(TINY_SCENARIO)
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--method", "dead-reckoning,abe-ekf", "--out",
                 str(out)]) == 0
    capsys.readouterr()
    manifest = json.loads((out / RUN_MANIFEST).read_text())
    assert manifest["methods"] == ["dead-reckoning", "abe-ekf"]
    assert manifest["files"]["report"] == "report.html"
    metrics = (out / "metrics.json").read_bytes()

    assert main(["run", str(scenario), "--method", "dead-reckoning", "--out", str(out)]) == 2
    assert _one_error_line(capsys) == (
        f"graphslam: error: --out {out}: already holds a run (run.json, metrics.json, "
        "report.html, mission.nc, 2 estimate files); pass --force to overwrite it, or give "
        "another --out"
    )
    assert (out / "metrics.json").read_bytes() == metrics
    # smooth into it is refused too; the input log itself does not count for smooth.
    assert main(["smooth", str(out / "mission.nc"), "--method", "dead-reckoning",
                 "--out", str(out)]) == 2
    assert "already holds a run" in _one_error_line(capsys)

    assert main(["run", str(scenario), "--method", "dead-reckoning", "--out", str(out),
                 "--force"]) == 0
    manifest = json.loads((out / RUN_MANIFEST).read_text())
    assert manifest["methods"] == ["dead-reckoning"]
    # The earlier run's files are gone: the folder holds one run, not two mixed.
    assert not (out / "abe-ekf_estimate.npz").exists()
    assert set(json.loads((out / "metrics.json").read_text())["methods"]) == {"dead-reckoning"}
    assert (out / "report.html").stat().st_size > 10_000


def _hold_lock(out: Path) -> subprocess.Popen:
    script = (
        "import sys, time\n"
        "from graphslam.studies.outputs import claim_out_dir\n"
        f"claim_out_dir({str(out)!r}, kind='run', command='graphslam run')\n"
        "print('locked', flush=True)\n"
        "time.sleep(120)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_folder_in_use_is_refused_even_with_force_and_freed_when_its_holder_dies(
    tmp_path, capsys
):
    out = tmp_path / "busy"
    holder = _hold_lock(out)
    try:
        for extra in ([], ["--force"]):
            t0 = time.perf_counter()
            assert main(["run", "--method", "dead-reckoning", "--out", str(out), *extra]) == 2
            assert time.perf_counter() - t0 < 5.0  # refused before simulating
            line = _one_error_line(capsys)
            assert f"in use by another graphslam process (pid {holder.pid}, 'graphslam run'" in line
        with pytest.raises(OutputError, match="in use"):
            claim_out_dir(out, kind="study", command="graphslam study", study="x")
        assert list(out.iterdir()) == [out / LOCK_FILE]
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # The stale lock file stays, but its lock died with the holder.
    assert (out / LOCK_FILE).exists()
    with claim_out_dir(out, kind="run", command="graphslam run") as claimed:
        info = json.loads((out / LOCK_FILE).read_text())
        assert info["pid"] == os.getpid()
        with pytest.raises(OutputError, match=f"pid {os.getpid()}"):
            claim_out_dir(out, kind="run", command="again")  # the same process, twice
    assert claimed._fd is None


def _study_folder(path: Path, name: str) -> Path:
    path.mkdir(parents=True)
    (path / STUDY_MANIFEST).write_text(json.dumps({"study": name}))
    return path


def test_a_study_folder_resumes_the_same_study_and_refuses_another(tmp_path):
    folder = _study_folder(tmp_path / "study", "tiny")
    claim_out_dir(folder, kind="study", command="graphslam study", study="tiny").release()
    with pytest.raises(OutputError, match="holds study 'tiny', not 'other'.*--force"):
        claim_out_dir(folder, kind="study", command="graphslam study", study="other")
    claim_out_dir(folder, kind="study", command="s", study="other", force=True).release()
    # run/smooth into a study's folder, and a study into a run's, are refused.
    with pytest.raises(OutputError, match="already holds a run .*study 'tiny'"):
        claim_out_dir(folder, kind="run", command="graphslam run")
    run = tmp_path / "run"
    run.mkdir()
    (run / RUN_MANIFEST).write_text("{}")
    with pytest.raises(OutputError, match=r"holds a run \(run.json\), not a study"):
        claim_out_dir(run, kind="study", command="graphslam study", study="tiny")
    # The online smoother's --resume continues the run its folder holds.
    claim_out_dir(run, kind="smooth", command="graphslam smooth", resume=True).release()


def test_cli_study_refuses_another_studys_folder_before_running(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_STUDY)
    folder = _study_folder(tmp_path / "out", "smoke")
    t0 = time.perf_counter()
    assert main(["study", str(config), "--out", str(folder), "--jobs", "1"]) == 2
    assert time.perf_counter() - t0 < 10.0
    line = _one_error_line(capsys)
    assert "holds study 'smoke', not 'tiny'" in line
    assert not (folder / "runs").exists()
