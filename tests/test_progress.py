"""What a long run shows: a line a minute off a terminal, a bar on one, named warnings."""

from __future__ import annotations

import dataclasses
import io
import logging
import time

import numpy as np
import pytest

from graphslam.backend.graph import SmootherConfig
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies import progress
from graphslam.studies.progress import LineProgress, progress_factory, stage


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_line_a_minute_with_count_percent_elapsed_and_time_left():
    clock, out = Clock(), io.StringIO()
    bar = LineProgress(4800, "isam2", stream=out, clock=clock)
    for _ in range(1199):  # 1199 pings in 59 s: no line yet
        clock.now += 59.0 / 1199
        bar.update(1)
    assert out.getvalue() == ""
    clock.now = 1000.0 + 186.0
    bar.update(1)
    assert out.getvalue() == "isam2: ping 1200/4800, 25 %, 3.1 min elapsed, ~9 min left\n"
    clock.now += 30.0  # within the next minute: nothing more
    bar.update(600)
    assert out.getvalue().count("\n") == 1
    clock.now = 1000.0 + 246.0
    bar.update(600)
    assert out.getvalue().splitlines()[1] == (
        "isam2: ping 2400/4800, 50 %, 4.1 min elapsed, ~4 min left"
    )
    clock.now = 1000.0 + 600.0
    bar.update(2400)
    bar.close()
    assert out.getvalue().splitlines()[2:] == [
        "isam2: ping 4800/4800, 100 %, 10.0 min elapsed",
        "isam2: done, 4800 pings in 10.0 min",
    ]
    bar.close()
    assert out.getvalue().count("\n") == 4


def test_short_stages_stay_silent_and_elapsed_only_lines():
    clock, out = Clock(), io.StringIO()
    short = LineProgress(10, "imm", stream=out, clock=clock)
    short.update(10)
    clock.now += 59.0
    short.close()
    assert out.getvalue() == ""
    batch = LineProgress(None, "batch", stream=out, clock=clock, unit="ping")
    clock.now += 125.0
    batch.refresh()
    clock.now += 3700.0
    batch.refresh()
    batch.close()
    assert out.getvalue().splitlines() == [
        "batch: 2.1 min elapsed",
        "batch: 1.1 h elapsed",
        "batch: done in 1.1 h",
    ]


def test_factory_gives_a_bar_on_a_terminal_and_lines_elsewhere():
    from tqdm import tqdm

    make = progress_factory(stream=io.StringIO())
    assert isinstance(make(5, "x"), LineProgress)
    bar = progress_factory(stream=io.StringIO(), terminal=True)(5, "x", "run")
    assert isinstance(bar, tqdm)
    assert bar.unit == "run"
    bar.close()


def test_stage_heartbeat_writes_while_the_block_gives_no_callback(monkeypatch):
    monkeypatch.setattr(progress, "TICK_S", 0.01)
    clock, out = Clock(), io.StringIO()
    make = progress_factory(stream=out, clock=clock)
    with stage(make, "batch") as bar:
        assert isinstance(bar, LineProgress)
        clock.now += 61.0
        deadline = time.monotonic() + 10.0
        while not out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
    assert out.getvalue().splitlines() == ["batch: 1.0 min elapsed", "batch: done in 1.0 min"]
    with stage(None, "nothing") as none:
        assert none is None


@pytest.fixture
def faulty_log():
    trajectory = {"trajectory": {"duration_s": 12.0}}
    log = scenario_with_overrides("seed-4.1-nav-correction", trajectory).simulate(seed=1)
    depth = log.depth.depth_m.copy()
    depth[2] = np.nan
    return dataclasses.replace(log, depth=dataclasses.replace(log.depth, depth_m=depth))


def test_warnings_name_the_method_and_fault_lines_are_not_repeated(faulty_log, tmp_path):
    from graphslam.studies.run import METHODS, run_methods

    def noisy(log, config, progress):
        logging.getLogger("graphslam.backend.online").warning("ping %d: the %s update failed",
                                                              3, "QR")
        return METHODS["isam2"](log, config, progress)

    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        result = run_methods(
            faulty_log,
            ["isam2", "fixed-lag"],
            tmp_path,
            config=SmootherConfig().with_options(seabed=False),
            figures=False,
            runners={"isam2": noisy},
        )
    finally:
        root.removeHandler(handler)
    lines = buf.getvalue().splitlines()
    fault = ("non_finite: 1 row(s) of table 'depth' (field 'depth_m', first row 2, value 'nan'): "
             "row dropped")
    # Printed once, by the screening before the methods; both methods dropped that row.
    assert [line for line in lines if "non_finite" in line] == [f"mission log: {fault}"]
    for name in ("isam2", "fixed-lag"):
        assert result.estimates[name].info["faults"]["faults"]["non_finite"]["count"] == 1
    assert "isam2: ping 3: the QR update failed" in lines
    assert all(line.startswith(("mission log: ", "isam2: ", "fixed-lag: ")) for line in lines)
    # The filters are gone afterwards.
    assert not any(handler.filters for handler in root.handlers)
    logging.getLogger("graphslam.backend.online").warning("after")
