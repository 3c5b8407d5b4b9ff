"""A killed study takes its worker processes with it: kill -9 (watchdog), SIGTERM (handler)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]

STUDY = """
[study]
name = "busy"
methods = ["isam2"]
scenarios = ["seed-4.1-nav-correction"]
n_seeds = 4
chart = false

[scenario_overrides."seed-4.1-nav-correction".trajectory]
duration_s = 60.0
"""


def _workers(parent: psutil.Process) -> list[psutil.Process]:
    try:
        return [
            p for p in parent.children(recursive=True)
            if "loky" in " ".join(p.cmdline()) and "resource_tracker" not in " ".join(p.cmdline())
        ]
    except psutil.NoSuchProcess:
        return []


def _alive(proc: psutil.Process) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_workers_end_with_a_killed_study(sig, tmp_path):
    config = tmp_path / "busy.toml"
    config.write_text(STUDY)
    stderr = tmp_path / "stderr.txt"
    with stderr.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "graphslam.cli", "study", str(config), "--out",
             str(tmp_path / "out"), "--jobs", "2"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err,
        )
    parent = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + 120.0
        workers: list[psutil.Process] = []
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            workers = _workers(parent)
        assert len(workers) == 2, f"no two workers started: {stderr.read_text()}"
        time.sleep(3.0)  # let them get into their runs
        assert all(_alive(w) for w in workers), "a worker ended before the kill"
        everyone = parent.children(recursive=True)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        t0 = time.monotonic()
        while any(_alive(p) for p in everyone) and time.monotonic() - t0 < 15.0:
            time.sleep(0.1)
        left = [p.pid for p in everyone if _alive(p)]
        assert left == [], f"processes left {time.monotonic() - t0:.1f} s after the kill: {left}"
    finally:
        for p in [parent, *parent.children(recursive=True)] if proc.poll() is None else []:
            p.kill()
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM
        assert stderr.read_text().strip().splitlines()[-1] == (
            "graphslam: interrupted (terminated by SIGTERM)"
        )
    else:
        assert proc.returncode == -signal.SIGKILL
