"""Metrics against truth: zero for the truth, known values for known offsets, NEES vs χ² bounds."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.stats import chi2

from graphslam.acoustics import SoundSpeedProfile
from graphslam.backend.dead_reckoning import dead_reckoning, dead_reckoning_estimate
from graphslam.backend.metrics import (
    ANEES_LEGEND,
    anees_bounds,
    anees_outside,
    metrics,
    metrics_table,
    nees,
    truth_estimate,
)
from graphslam.scenarios.sensors import FlsModel, NavFixModel
from graphslam.scenarios.simulate import simulate_mission
from graphslam.scenarios.trajectory import straight
from graphslam.scenarios.world import HistoricalCast, UniformWorld

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
WINTER = SUMMER.replace_speeds(np.linspace(1500.0, 1495.0, SUMMER.n_nodes))
P_TRUE = np.array([[4.0, 1.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.5, 1.0]])


def _log(seed=1, duration_s=150.0, *, sonar=True):
    world = UniformWorld(
        profile=SUMMER,
        seabed_m=210.0,
        contact_positions=[(0.0, 400.0), (-150.0, 700.0)] if sonar else [],
        casts=(
            HistoricalCast(time_s=0.0, east_m=0.0, north_m=0.0, group="a", profile=WINTER),
            HistoricalCast(time_s=1.0, east_m=0.0, north_m=0.0, group="a", profile=SUMMER),
        ),
    )
    return simulate_mission(
        world,
        straight(duration_s=duration_s, heading_rad=0.0, depth_m=60.0),
        fls=FlsModel(
            fan_n_bearings=3 if sonar else 0,
            fan_n_ranges=3 if sonar else 0,
            false_alarm_rate_per_ping=0.0,
        ),
        navfix=NavFixModel(fix_times_s=(0.0,)),
        rng=np.random.default_rng(seed),
    )


@pytest.fixture(scope="module")
def log():
    return _log()


def test_truth_estimate_gives_zero_errors(log):
    m = metrics(log, truth_estimate(log), chart=True)
    assert m["n_pings"] == len(log.pings) == 101
    for name in (
        "position_rmse_m",
        "position_horizontal_rmse_m",
        "position_depth_rmse_m",
        "position_final_error_m",
        "bias_rmse_mps",
        "bias_final_error_mps",
        "contact_horizontal_rmse_m",
        "contact_depth_rmse_m",
        "ssp_rms_mps",
        "ssp_max_abs_mps",
    ):
        assert m[name] == pytest.approx(0.0, abs=1e-12), name
    assert (m["contact_n_matched"], m["contact_n_unmatched"], m["contact_n_missed"]) == (2, 0, 0)
    assert m["ssp_column_bottom_m"] == pytest.approx(210.0, abs=1e-6)
    # Chart errors of the truth are the sonar's own noise: sub-metre horizontally at 1 km.
    assert m["chart_n_valid"] == m["chart_n_soundings"] > 0
    assert m["chart_vertical_rms_m"] < 3.0


def test_known_offsets_give_known_errors(log):
    est = truth_estimate(log)
    k = len(log.pings)
    shifted = dataclasses.replace(
        est,
        position_m=est.position_m + [3.0, 4.0, 12.0],
        bias_mps=est.bias_mps + [0.03, 0.04],
        contact_m=est.contact_m + [6.0, 8.0, 1.5],
        ssp_speed_mps=est.ssp_speed_mps + 1.0,
        latency_s=np.linspace(0.0, 0.1, k),
        run_time_s=12.5,
    )
    m = metrics(log, shifted)
    assert_allclose(m["position_rmse_m"], 13.0, rtol=1e-12)
    assert_allclose(m["position_horizontal_rmse_m"], 5.0, rtol=1e-12)
    assert_allclose(m["position_depth_rmse_m"], 12.0, rtol=1e-12)
    assert_allclose(m["position_final_error_m"], 13.0, rtol=1e-12)
    assert_allclose(m["position_final_horizontal_error_m"], 5.0, rtol=1e-12)
    assert_allclose(m["bias_rmse_mps"], 0.05, rtol=1e-9)
    assert_allclose(m["contact_horizontal_rmse_m"], 10.0, rtol=1e-12)
    assert_allclose(m["contact_horizontal_max_m"], 10.0, rtol=1e-12)
    assert_allclose(m["contact_depth_rmse_m"], 1.5, rtol=1e-12)
    assert_allclose(m["ssp_rms_mps"], 1.0, rtol=1e-12)
    assert_allclose(m["ssp_final_rms_mps"], 1.0, rtol=1e-12)
    assert m["run_time_s"] == 12.5
    assert_allclose(m["latency_p50_s"], 0.05, rtol=1e-12)
    assert_allclose(m["latency_p99_s"], np.percentile(np.linspace(0.0, 0.1, k), 99.0))
    assert_allclose(m["latency_max_s"], 0.1, rtol=1e-12)


def test_ssp_error_only_counts_the_insonified_column(log):
    est = truth_estimate(log)
    z = est.ssp_depth_m
    # Wrong above the sonar (60 m) and below the seabed (210 m): not counted.
    bad = est.ssp_speed_mps + np.where((z < 60.0) | (z > 210.0), 20.0, 0.0)
    m = metrics(log, dataclasses.replace(est, ssp_speed_mps=bad))
    assert m["ssp_rms_mps"] == pytest.approx(0.0, abs=1e-12)
    # Wrong by 2 m/s at 100 m only: one node of the seven in [60, 210] m (60 ... 200).
    bad = est.ssp_speed_mps + np.where(z == 100.0, 2.0, 0.0)
    m = metrics(log, dataclasses.replace(est, ssp_speed_mps=bad))
    assert_allclose(m["ssp_rms_mps"], 2.0 / np.sqrt(5.0), rtol=1e-12)  # nodes 60 80 100 150 200


def test_contacts_are_matched_by_id_and_unmatched_counted(log):
    est = truth_estimate(log)
    # An id unknown to the truth is matched by position (within 50 m) ...
    relabelled = dataclasses.replace(est, contact_id=[0, 99])
    m = metrics(log, relabelled)
    assert (m["contact_n_matched"], m["contact_n_unmatched"], m["contact_n_missed"]) == (2, 0, 0)
    assert m["contact_n_matched_by_position"] == 1
    # ... and left unmatched when it is far from every free true contact.
    far = dataclasses.replace(
        relabelled, contact_m=est.contact_m + [[0.0, 0.0, 0.0], [500.0, 0.0, 0.0]]
    )
    m = metrics(log, far)
    assert (m["contact_n_matched"], m["contact_n_unmatched"], m["contact_n_missed"]) == (1, 1, 1)
    none = dataclasses.replace(
        est,
        contact_id=np.zeros(0, int),
        contact_m=np.zeros((0, 3)),
        contact_cov_m2=np.zeros((0, 3, 3)),
    )
    m = metrics(log, none)
    assert m["contact_n_missed"] == 2
    assert np.isnan(m["contact_horizontal_rmse_m"])
    assert np.isnan(m["contact_anees"])
    assert m["contact_anees_consistent"] is False


def test_nees_of_a_correct_gaussian_passes_and_an_overconfident_one_fails(log):
    est = truth_estimate(log)
    k = len(log.pings)
    rng = np.random.default_rng(2024)
    errors = rng.standard_normal((k, 3)) @ np.linalg.cholesky(P_TRUE).T
    noisy = dataclasses.replace(
        est,
        position_m=est.position_m + errors,
        position_cov_m2=np.broadcast_to(P_TRUE, (k, 3, 3)),
    )
    m = metrics(log, noisy)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * k) / (3 * k)
    assert_allclose([m["position_anees_lower"], m["position_anees_upper"]], [lo, hi], rtol=1e-12)
    assert lo <= m["position_anees"] <= hi
    assert m["position_anees_consistent"] is True
    assert m["position_nees_count"] == k
    overconfident = dataclasses.replace(noisy, position_cov_m2=noisy.position_cov_m2 / 4.0)
    m = metrics(log, overconfident)
    assert m["position_anees"] > hi
    assert m["position_anees"] == pytest.approx(4.0, rel=0.25)
    assert m["position_anees_consistent"] is False


def test_nees_by_hand():
    e = np.array([[1.0, 2.0], [0.0, 0.0], [1.0, 1.0]])
    cov = np.stack([np.diag([1.0, 4.0]), np.eye(2), np.zeros((2, 2))])
    assert_allclose(nees(e, cov)[:2], [2.0, 0.0], rtol=1e-12)
    assert np.isnan(nees(e, cov)[2])  # singular covariance: not usable
    lo, hi = anees_bounds(10, 2)
    assert_allclose([lo, hi], chi2.ppf([0.025, 0.975], 20) / 20, rtol=1e-12)


def test_dead_reckoning_estimate(log):
    dr = dead_reckoning_estimate(log)
    t = log.pings.time_s
    e, n, z = dead_reckoning(log).at(t)
    assert_allclose(dr.position_m, np.stack([e, n, z], axis=-1), rtol=1e-12)
    assert dr.method == "dead-reckoning"
    assert dr.contact_id.size == 0
    assert_allclose(dr.bias_mps, 0.0)
    # First cast of the log (WINTER), σ unknown.
    assert_allclose(dr.ssp_speed_mps[0], WINTER.speed_mps)
    assert np.isnan(dr.ssp_sigma_mps).all()
    # Covariance: 4 m fix, then sigma_rw^2 t^3 / 3 + sigma_v^2 dt t per axis (0.01, 0.01, 1 s).
    assert_allclose(dr.position_cov_m2[0], np.diag([16.0, 16.0, 0.01]), rtol=1e-12)
    tk = t[-1]
    var = 16.0 + 1e-4 * tk**3 / 3.0 + 1e-4 * tk
    assert_allclose(dr.position_cov_m2[-1, 0, 0], var, rtol=1e-12)
    assert_allclose(dr.bias_cov[-1], np.eye(2) * 1e-4 * tk, rtol=1e-12)
    m = metrics(log, dr)
    assert m["position_rmse_m"] > 0.1
    assert np.isfinite(m["position_anees"])
    assert m["ssp_rms_mps"] > 1.0  # the winter cast is wrong by several m/s
    second = dead_reckoning_estimate(log, cast_index=1)
    assert metrics(log, second)["ssp_rms_mps"] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="cast_index = 5"):
        dead_reckoning_estimate(log, cast_index=5)


def test_dead_reckoning_covariance_is_consistent_over_missions():
    """The documented random-walk covariance matches the simulator's INS drift.

    Final-ping NEES of 24 independent 150 s missions: their mean / 3 lies in
    the two-sided 95 % interval for 24 samples of dimension 3.
    """
    d2 = []
    for seed in range(24):
        lg = _log(seed=100 + seed, sonar=False)
        dr = dead_reckoning_estimate(lg)
        m = metrics(lg, dr)
        assert m["position_nees_count"] == len(lg.pings)
        tr = lg.truth.track
        tk = dr.time_s[-1]
        err = dr.position_m[-1] - [
            np.interp(tk, tr.time_s, c) for c in (tr.east_m, tr.north_m, tr.depth_m)
        ]
        d2.append(float(nees(err[None], dr.position_cov_m2[-1:])[0]))
    lo, hi = anees_bounds(len(d2), 3)
    assert lo <= np.mean(d2) / 3.0 <= hi


def test_metrics_need_truth(log):
    with pytest.raises(ValueError, match="no truth"):
        metrics(log.without_truth(), truth_estimate(log))


def test_metrics_table_is_fixed_width(log):
    est = truth_estimate(log)
    rows = {
        "truth": metrics(log, est),
        "dead-reckoning": metrics(log, dead_reckoning_estimate(log)),
        "offset": metrics(
            log, dataclasses.replace(est, position_m=est.position_m + [3.0, 4.0, 0.0])
        ),
    }
    table = metrics_table(rows)
    *lines, legend = table.splitlines()
    assert len(lines) == 4
    assert len({len(line) for line in lines}) == 1
    # 5 m off with the truth's covariance: far above its interval, marked, with the legend.
    assert legend == ANEES_LEGEND
    anees = rows["offset"]["position_anees"]
    assert anees > rows["offset"]["position_anees_upper"]
    assert f"{anees:.3g}* [" in lines[3]
    assert lines[1].count("*") == int(anees_outside(rows["truth"]))
    assert lines[0].split()[:3] == ["method", "pos", "RMSE"]
    offset = lines[3].split()
    assert offset[0] == "offset"
    assert offset[1] == "5.00"
    assert offset[2] == "5.00"
    assert "[" in lines[1]
    assert lines[1].rstrip().endswith("-")
