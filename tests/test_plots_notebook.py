"""The notebooks' helpers: a log's prefix, mission-relative coordinates, framed plans."""

from __future__ import annotations

import dataclasses

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest

from graphslam.backend.graph import SmootherConfig
from graphslam.missionlog.geodesy import local_from_geodetic
from graphslam.plots.notebook import MissionFrame, frame_limits, log_until, plot_plan
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.run import METHODS


def _log(duration_s: float):
    scenario = scenario_with_overrides(
        "seed-4.1-nav-correction", {"trajectory": {"duration_s": duration_s}}
    )
    return scenario.simulate(seed=3)


@pytest.fixture(scope="module")
def logs():
    # Both end on a ping that is also an INS sample (pings every 1.5 s, INS at 1 Hz).
    return _log(6.0), _log(12.0)


def test_log_until_is_the_shorter_mission(logs):
    """The simulator is prefix-consistent, so the first pings of a longer log are the
    shorter log: log_until must give it back table for table, truth included."""
    short, long = logs
    n = len(short.pings)
    assert len(long.pings) > n
    cut = log_until(long, n)
    for name, table in short.tables().items():
        other = getattr(cut, name)
        assert len(other) == len(table), name
        for column, values in table.columns().items():
            np.testing.assert_array_equal(getattr(other, column), values, err_msg=name)
    np.testing.assert_array_equal(cut.truth.ssp_speed_mps, short.truth.ssp_speed_mps)
    np.testing.assert_array_equal(cut.truth.association.contact_id,
                                  short.truth.association.contact_id)
    np.testing.assert_array_equal(cut.truth.track.time_s, short.truth.track.time_s)
    np.testing.assert_array_equal(cut.truth.fan_depth_m, short.truth.fan_depth_m)


def test_a_filter_on_the_prefix_is_the_filter_on_the_shorter_mission(logs):
    short, long = logs
    config = SmootherConfig()
    a = METHODS["abe-ekf"](short, config, None)
    b = METHODS["abe-ekf"](log_until(long, len(short.pings)), config, None)
    np.testing.assert_allclose(b.position_m, a.position_m, rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", [0, 10_000], ids=["zero", "too-many"])
def test_log_until_refuses_a_count_outside_the_log(logs, n):
    with pytest.raises(ValueError, match="n_pings"):
        log_until(logs[0], n)


def test_mission_frame_is_metres_from_the_start_fix(logs):
    log = logs[0]
    frame = MissionFrame.of(log)
    x, y = frame.xy(log.navfix.east_m[0], log.navfix.north_m[0])
    np.testing.assert_allclose([x, y], [0.0, 0.0], atol=1e-9)
    # Back through the log's mapping: the start's latitude/longitude are its local position.
    east, north = local_from_geodetic(
        frame.latitude_deg, frame.longitude_deg,
        origin_latitude_deg=log.meta["origin_latitude_deg"],
        origin_longitude_deg=log.meta["origin_longitude_deg"],
    )
    np.testing.assert_allclose([east, north], [frame.east0_m, frame.north0_m], atol=1e-6)
    assert frame.where.startswith("32°48.")
    assert frame.where.endswith(" W")


def test_plan_is_framed_on_the_tracks_not_on_a_far_off_contact(logs):
    log = logs[1]
    est = METHODS["dead-reckoning"](log, SmootherConfig(), None)
    # An estimate with a contact 50 km away and a huge ellipse must not widen the frame.
    far = dataclasses.replace(
        est, method="isam2", contact_id=np.array([7]),
        contact_m=np.array([[est.position_m[0, 0] + 50e3, est.position_m[0, 1], 200.0]]),
        contact_cov_m2=np.diag([1e8, 1e8, 1.0])[None],
    )
    ax = plot_plan(log, {"dead-reckoning": est, "isam2": far}, frame_contacts=False)
    frame = MissionFrame.of(log)
    x, _ = frame.xy(log.truth.track.east_m, log.truth.track.north_m)
    lo, hi = ax.get_xlim()
    assert lo <= x.min()
    assert hi >= x.max()
    assert hi - lo < 500.0, (lo, hi)
    assert "east of the start" in ax.get_xlabel()
    plt.close(ax.figure)


def test_frame_limits_keep_a_long_mission_long():
    fig, ax = plt.subplots()
    frame_limits(ax, [0.0, 2000.0], [0.0, 100.0])
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x1 - x0 > 3 * (y1 - y0)
    assert x0 < 0.0 < 2000.0 < x1
    assert y0 < 0.0 < 100.0 < y1
    plt.close(fig)
