"""Faulty measurements injected into a simulated log: each is counted, reported and survived.

Every test injects one fault type into the seed 4.1 log (first ``N_PINGS``
pings, to keep the suite fast), runs the online smoother, and checks that
the run completes, that ``est.info["faults"]`` counts exactly the injected
rows, and that the position error (and the contact error) stays within 1.5x
the clean run's. Faults that only drop rows are also checked row for row:
the screened log must be the clean log itself (nothing accepted is lost).
"""

import json
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from graphslam.backend.dead_reckoning import dead_reckoning_estimate
from graphslam.backend.graph import SmootherConfig, smooth_online
from graphslam.backend.metrics import metrics
from graphslam.backend.screening import ScreeningConfig, screen
from graphslam.missionlog import records
from graphslam.scenarios.config import load_scenario

N_PINGS = 20
# The seabed factors (factors/seabed.py: several ray inversions per fan cell)
# cost most of a run and none of these faults is about them.
CONFIG = SmootherConfig().with_options(seabed=False)
TOLERANCE = 1.5  # estimate error at most this times the clean run's


def _first_pings(log, n):
    """The log cut after ping ``n - 1`` (sensors kept 1 s beyond it), truth aligned."""
    t_end = float(log.pings.time_s[n - 1]) + 1.0
    truth = log.truth
    det = log.detections.ping_index < n
    fan = log.fan.ping_index < n

    def upto(table):
        return table.select(table.time_s <= t_end)

    truth = replace(
        truth,
        track=upto(truth.track),
        association=truth.association.select(det),
        ssp_speed_mps=truth.ssp_speed_mps[:n],
        fan_east_m=truth.fan_east_m[fan],
        fan_north_m=truth.fan_north_m[fan],
        fan_depth_m=truth.fan_depth_m[fan],
    )
    return replace(
        log,
        ins=upto(log.ins),
        depth=upto(log.depth),
        velocimeter=upto(log.velocimeter),
        pings=log.pings.select(np.arange(n)),
        detections=log.detections.select(det),
        fan=log.fan.select(fan),
        truth=truth,
    )


def _with_column(table, name, rows, values):
    col = getattr(table, name).copy()
    col[rows] = values
    return replace(table, **{name: col})


def _insert(table, after, row_values: dict):
    """``table`` with one row inserted after row ``after`` (values: a copy of row ``after``)."""
    cols = {}
    for name, col in table.columns().items():
        cols[name] = np.insert(col, after + 1, row_values.get(name, col[after]))
    return type(table)(**cols)


def _run(log):
    """Online smoother on ``log``; metrics against its screened truth."""
    est = smooth_online(log, CONFIG)
    clean, _ = screen(log)
    return est, metrics(clean, est)


def _faults(est):
    """Counts per fault type, without the Huber count.

    A clean log has residuals beyond the Huber threshold too (3σ: about one
    component in a hundred), so that count is checked on its own
    (:func:`test_moderate_outliers_are_downweighted_by_huber`).
    """
    faults = est.info["faults"]["faults"]
    return {name: e["count"] for name, e in faults.items() if name != "huber_downweighted"}


def _tables(est, fault):
    return est.info["faults"]["faults"][fault]["tables"]


@pytest.fixture(scope="module")
def log():
    return _first_pings(load_scenario("seed-4.1-nav-correction").simulate(seed=41), N_PINGS)


@pytest.fixture(scope="module")
def clean_run(log):
    return _run(log)


def _assert_within(run, clean_run, *, contact=True):
    (_, m), (_, m0) = run, clean_run
    assert m["position_rmse_m"] <= TOLERANCE * m0["position_rmse_m"]
    if contact:
        assert m["contact_n_matched"] == m0["contact_n_matched"] == 1
        assert m["contact_horizontal_rmse_m"] <= TOLERANCE * m0["contact_horizontal_rmse_m"]


def _assert_same_tables(a, b):
    for name, table in a.tables().items():
        for col, values in table.columns().items():
            assert_array_equal(values, getattr(getattr(b, name), col), err_msg=f"{name}.{col}")


def test_clean_log_has_no_faults(log, clean_run):
    est, m = clean_run
    assert _faults(est) == {}
    clean, report = screen(log)
    assert report.counts == {}
    _assert_same_tables(clean, log)
    # The reference itself: on track (DR drifts ~2 m here) and the contact found at 1 nmi.
    assert m["position_rmse_m"] < 5.0
    assert m["contact_n_matched"] == 1
    assert m["contact_horizontal_rmse_m"] < 100.0


def test_non_finite_values(log, clean_run):
    faulty = replace(
        log,
        ins=_with_column(log.ins, "velocity_east_mps", 5, np.nan),
        depth=_with_column(log.depth, "depth_m", 7, np.inf),
        velocimeter=_with_column(log.velocimeter, "speed_mps", 9, np.nan),
        detections=_with_column(log.detections, "elevation_rad", 3, -np.inf),
        fan=_with_column(log.fan, "two_way_time_s", 11, np.nan),
    )
    run = _run(faulty)
    assert _faults(run[0]) == {"non_finite": 5}
    assert _tables(run[0], "non_finite") == {
        "ins": 1,
        "depth": 1,
        "velocimeter": 1,
        "detections": 1,
        "fan": 1,
    }
    example = run[0].info["faults"]["faults"]["non_finite"]["examples"][0]
    assert (example["table"], example["row"]) == ("ins", 5)
    assert (example["field"], example["value"]) == ("velocity_east_mps", "nan")
    _assert_within(run, clean_run)
    # Dead reckoning on the screened log survives too (INS row 5 dropped).
    m_dr = metrics(log, dead_reckoning_estimate(log.without_truth()))
    screened, _ = screen(faulty)
    dr = dead_reckoning_estimate(screened.without_truth())
    assert metrics(screened, dr)["position_rmse_m"] <= TOLERANCE * m_dr["position_rmse_m"]


def test_angles_and_travel_times_out_of_range(log, clean_run):
    det = log.detections
    det = _with_column(det, "elevation_rad", 2, 2.0)  # beyond pi/2
    det = _with_column(det, "bearing_rad", 4, np.radians(70.0))  # the sector is +-45 deg
    det = _with_column(det, "two_way_time_s", 6, -0.1)
    det = _with_column(det, "two_way_time_s", 8, 0.0)
    det = _with_column(det, "two_way_time_s", 10, 40.0)  # 30 km at 1500 m/s: beyond range
    fan = _with_column(log.fan, "elevation_rad", 20, -3.0)
    run = _run(replace(log, detections=det, fan=fan))
    assert _faults(run[0]) == {
        "elevation_out_of_range": 2,
        "bearing_outside_sector": 1,
        "travel_time_not_positive": 2,
        "travel_time_beyond_range": 1,
    }
    assert _tables(run[0], "elevation_out_of_range") == {"detections": 1, "fan": 1}
    _assert_within(run, clean_run)


def test_duplicate_and_backwards_timestamps(log, clean_run):
    ins = _insert(log.ins, 4, {})  # a repeated sample
    ins = _insert(ins, 9, {"time_s": 2.5})  # a clock glitch backwards
    ins = _insert(ins, 12, {"time_s": 500.0})  # ... and forwards: one row, not all after it
    depth = _insert(log.depth, 3, {"time_s": 1.0})
    velocimeter = _insert(log.velocimeter, 6, {})
    navfix = _insert(log.navfix, 0, {"east_m": log.navfix.east_m[0] + 50.0})
    # A repeated ping, with a copy of its detection: both go.
    pings = _insert(log.pings, 5, {})
    det = log.detections
    row = int(np.flatnonzero(det.ping_index == 5)[0])
    index = det.ping_index + (det.ping_index > 5)
    det = _insert(replace(det, ping_index=index), row, {"ping_index": 6})
    fan = replace(log.fan, ping_index=log.fan.ping_index + (log.fan.ping_index > 5))
    assoc = _insert(log.truth.association, row, {})
    truth = replace(log.truth, association=assoc)
    faulty = replace(
        log,
        ins=ins,
        depth=depth,
        velocimeter=velocimeter,
        navfix=navfix,
        pings=pings,
        detections=det,
        fan=fan,
        truth=truth,
    )
    screened, report = screen(faulty)
    _assert_same_tables(screened, log)
    assert report.count("duplicate_timestamp", "ins") == 1
    assert report.count("backwards_timestamp", "ins") == 2
    run = _run(faulty)
    assert _faults(run[0]) == {
        "duplicate_timestamp": 5,
        "backwards_timestamp": 2,
        "parent_dropped": 1,
    }
    assert _tables(run[0], "duplicate_timestamp") == {
        "ins": 1,
        "depth": 1,
        "velocimeter": 1,
        "navfix": 1,
        "pings": 1,
    }
    _assert_within(run, clean_run)


def test_ins_gap_is_kept_and_reported(log, clean_run):
    t = log.ins.time_s
    gap = (t > 8.5) & (t < 16.5)  # 8 samples of 1 s: a 9 s interval
    run = _run(replace(log, ins=log.ins.select(~gap)))
    assert _faults(run[0]) == {"ins_gap": 1}
    example = run[0].info["faults"]["faults"]["ins_gap"]["examples"][0]
    assert example["value"] == pytest.approx(9.0)
    _assert_within(run, clean_run)
    m_dr = metrics(log, dead_reckoning_estimate(log.without_truth()))
    faulty = replace(log, ins=log.ins.select(~gap))
    m = metrics(faulty, dead_reckoning_estimate(faulty.without_truth()))
    assert m["position_rmse_m"] <= TOLERANCE * m_dr["position_rmse_m"]


def test_detection_without_eigenray(log, clean_run):
    """Returns that no ray through the SSP estimate can produce: counted, not used."""
    det, assoc = log.detections, log.truth.association
    for k in (4, 11):
        row = int(np.flatnonzero(det.ping_index == k)[-1])
        # Straight down for 1 s one way: ~1500 m, below the 1150 m modelled column.
        det = _insert(det, row, {"detection_id": 99, "elevation_rad": -1.5, "two_way_time_s": 2.0})
        assoc = _insert(assoc, row, {"contact_id": -1})
    run = _run(replace(log, detections=det, truth=replace(log.truth, association=assoc)))
    assert _faults(run[0]) == {"no_eigenray": 2}
    assert 99 not in run[0].contact_id
    _assert_within(run, clean_run)


def test_false_alarms_die_unassociated(log, clean_run):
    rng = np.random.default_rng(7)
    det, assoc = log.detections, log.truth.association
    pings = rng.choice(N_PINGS, size=N_PINGS // 2, replace=False)
    for k in np.sort(pings):
        row = int(np.flatnonzero(det.ping_index == k)[-1])
        values = {
            "detection_id": -1,
            "two_way_time_s": rng.uniform(0.5, 2.6),
            "elevation_rad": rng.uniform(np.radians(-30.0), 0.0),
            "bearing_rad": rng.uniform(-np.pi / 4, np.pi / 4),
        }
        det = _insert(det, row, values)
        assoc = _insert(assoc, row, {"contact_id": -1, "branch": "false-alarm"})
    run = _run(replace(log, detections=det, truth=replace(log.truth, association=assoc)))
    faults = run[0].info["faults"]["faults"]
    assert faults["unassociated_detection"]["count"] == pings.size
    assert faults["unassociated_detection"]["contacts_started"] == 0
    assert run[1]["contact_n_unmatched"] == 0
    _assert_within(run, clean_run)


@pytest.mark.parametrize("field", ["two_way_time_s", "elevation_rad"])
def test_gross_outliers_at_ten_percent(log, clean_run, field):
    rng = np.random.default_rng(11)
    det = log.detections
    rows = rng.choice(len(det), size=max(1, len(det) // 10), replace=False)
    size = {"two_way_time_s": (0.02, 0.5), "elevation_rad": (0.05, 0.5)}[field]
    jump = rng.uniform(*size, rows.size) * rng.choice([-1.0, 1.0], rows.size)
    faulty = replace(
        log, detections=_with_column(det, field, rows, getattr(det, field)[rows] + jump)
    )
    run = _run(faulty)
    assert _faults(run[0]) == {"track_outlier": rows.size}
    examples = run[0].info["faults"]["faults"]["track_outlier"]["examples"]
    assert {e["row"] for e in examples} <= set(rows.tolist())
    _assert_within(run, clean_run)
    # Without the screening gate the same rows pass through to the graph.
    _, report = screen(faulty, ScreeningConfig(track_gate_sigmas=None))
    assert report.counts == {}


def test_moderate_outliers_are_downweighted_by_huber(log, clean_run):
    """Errors under the screening gate (6σ) but over the Huber threshold (3σ) reach the graph."""
    det = log.detections
    rows = np.array([5, 13])
    det = _with_column(
        det, "two_way_time_s", rows, det.two_way_time_s[rows] + 5.0 * det.sigma_time_s[rows]
    )
    det = _with_column(
        det, "elevation_rad", rows, det.elevation_rad[rows] - 5.0 * det.sigma_elevation_rad[rows]
    )
    faulty = replace(log, detections=det)
    run = _run(faulty)
    assert _faults(run[0]) == {}
    huber = run[0].info["faults"]["faults"]["huber_downweighted"]
    assert set(rows.tolist()) <= {e["row"] for e in huber["examples"]}
    assert all(e["value"] > CONFIG.huber_k for e in huber["examples"])
    _assert_within(run, clean_run)


def test_cast_contradicting_the_velocimeter_is_excluded(log, clean_run):
    group = clean_run[0].info["eof_group"]
    cast = int(np.flatnonzero(log.casts.group == group)[0])
    nodes = log.cast_nodes
    mine = nodes.cast_index == cast
    speed = nodes.speed_mps.copy()
    speed[mine] += 30.0  # a mis-calibrated probe
    faulty = replace(log, cast_nodes=replace(nodes, speed_mps=speed))
    run = _run(faulty)
    assert _faults(run[0]) == {"cast_contradicts_velocimeter": 1, "parent_dropped": int(mine.sum())}
    example = run[0].info["faults"]["faults"]["cast_contradicts_velocimeter"]["examples"][0]
    assert example["row"] == cast
    assert example["value"] > 15.0
    assert run[0].info["eof_group"] == group
    _assert_within(run, clean_run)


def test_only_cast_of_its_group_is_kept_with_a_warning(log):
    casts = log.casts
    cast = int(np.flatnonzero(casts.group == "watch")[0])
    speed = log.cast_nodes.speed_mps.copy()
    speed[log.cast_nodes.cast_index == cast] -= 40.0
    clean, report = screen(replace(log, cast_nodes=replace(log.cast_nodes, speed_mps=speed)))
    assert report.counts == {"cast_contradicts_velocimeter_kept": 1}
    assert len(clean.casts) == len(casts)


def test_dropped_ping_keeps_every_other_row_aligned(log):
    """A ping with a bad time goes with its returns; the rest keep their data and truth."""
    k = 6
    faulty = replace(log, pings=_with_column(log.pings, "time_s", k, np.nan))
    clean, report = screen(faulty)
    n_det = int(np.sum(log.detections.ping_index == k))
    n_fan = int(np.sum(log.fan.ping_index == k))
    assert report.counts == {"non_finite": 1, "parent_dropped": n_det + n_fan}
    assert len(clean.pings) == len(log.pings) - 1
    keep_det = log.detections.ping_index != k
    assert_array_equal(clean.detections.two_way_time_s, log.detections.two_way_time_s[keep_det])
    expected = log.detections.ping_index[keep_det]
    assert_array_equal(clean.detections.ping_index, expected - (expected > k))
    keep_fan = log.fan.ping_index != k
    assert_array_equal(clean.truth.fan_depth_m, log.truth.fan_depth_m[keep_fan])
    assert_array_equal(
        clean.truth.association.contact_id, log.truth.association.contact_id[keep_det]
    )
    assert_array_equal(clean.truth.ssp_speed_mps, np.delete(log.truth.ssp_speed_mps, k, axis=0))


def test_unsorted_returns_are_reordered_not_dropped(log):
    det = log.detections
    order = np.r_[3, 0, 1, 2, np.arange(4, len(det))]
    clean, report = screen(replace(log, detections=det.select(order)))
    assert report.counts == {"ping_index_unsorted": 1}
    _assert_same_tables(clean, log)


def test_fault_report_is_strict_json():
    tables = {name: cls.empty() for name, cls in records.MEASUREMENT_TABLES.items()}
    tables["depth"] = records.DepthTable(time_s=[0.0, 1.0, 2.0], depth_m=[5.0, np.nan, -np.inf])
    _, report = screen(records.MissionLog(meta={}, sensors={}, **tables))
    doc = json.loads(json.dumps(report.as_dict(), allow_nan=False))
    assert doc["total"] == 2
    assert doc["faults"]["non_finite"]["examples"] == [
        {"table": "depth", "row": 1, "field": "depth_m", "value": "nan"},
        {"table": "depth", "row": 2, "field": "depth_m", "value": "-inf"},
    ]


def test_run_methods_writes_the_report_to_metrics_json(log, tmp_path):
    """A dropped ping: the run is scored on the screened log and the faults sit in metrics.json."""
    from graphslam.studies.run import run_methods

    faulty = replace(log, pings=_with_column(log.pings, "time_s", 6, np.nan))
    run_methods(faulty, ["isam2"], tmp_path, config=CONFIG, figures=False)
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["methods"]["isam2"]["n_pings"] == N_PINGS - 1
    faults = doc["faults"]["isam2"]["faults"]
    assert faults["non_finite"]["examples"][0] == {
        "table": "pings",
        "row": 6,
        "field": "time_s",
        "value": "nan",
    }
    assert faults["parent_dropped"]["tables"] == {
        "detections": int(np.sum(log.detections.ping_index == 6)),
        "fan": int(np.sum(log.fan.ping_index == 6)),
    }


def test_row_nanmedian_is_numpys():
    from graphslam.backend.screening import _row_nanmedian

    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 4, 7, 45):
        a = rng.normal(size=(500, m))
        a[rng.random(a.shape) < 0.4] = np.nan
        a[:, 0] = rng.normal(size=500)  # a finite value in every row
        a = a[:, rng.permutation(m)]
        assert np.array_equal(_row_nanmedian(a), np.nanmedian(a, axis=1))


def test_values_no_sensor_can_produce_are_screened(log, clean_run):
    """A NAV fix at 1e30 m moved the whole solution there, and an INS velocity of 1e30
    ended in an OverflowError in the chart: both are now dropped and reported."""
    two_fixes = replace(
        log.navfix,
        time_s=np.r_[log.navfix.time_s, 20.0],
        east_m=np.r_[log.navfix.east_m, 1e30],
        north_m=np.r_[log.navfix.north_m, 0.0],
        sigma_m=np.r_[log.navfix.sigma_m, 4.0],
    )
    faulty = replace(
        log, navfix=two_fixes, ins=_with_column(log.ins, "velocity_north_mps", 12, 1e30)
    )
    run = _run(faulty)
    assert _faults(run[0]) == {"position_out_of_range": 1, "speed_over_ground_out_of_range": 1}
    assert _tables(run[0], "position_out_of_range") == {"navfix": 1}
    _assert_within(run, clean_run)


def test_a_fix_that_contradicts_dead_reckoning_is_screened(log, clean_run):
    """A fix 2 km off 20 s after the start: no INS drift explains it (0.5 m/s x 20 s + 6σ)."""
    nav = log.navfix
    t = log.truth.track
    east = float(np.interp(20.0, t.time_s, t.east_m)) + 2000.0
    north = float(np.interp(20.0, t.time_s, t.north_m))
    faulty = replace(
        log,
        navfix=replace(
            nav,
            time_s=np.r_[nav.time_s, 20.0],
            east_m=np.r_[nav.east_m, east],
            north_m=np.r_[nav.north_m, north],
            sigma_m=np.r_[nav.sigma_m, 4.0],
        ),
    )
    clean, report = screen(faulty)
    assert report.counts == {"fix_contradicts_dead_reckoning": 1}
    example = report.entries["fix_contradicts_dead_reckoning"]["examples"][0]
    assert example["row"] == 1
    assert 1950.0 < example["value"] < 2050.0  # its distance from dead reckoning (m)
    _assert_same_tables(clean, log)
    # A fix that agrees (the truth itself, 20 s on) is kept.
    good = replace(faulty, navfix=replace(faulty.navfix, east_m=np.r_[nav.east_m, east - 2000.0]))
    assert screen(good)[1].counts == {}
    _assert_within(_run(faulty), clean_run)


def test_pings_beyond_the_ins_record_are_dropped_and_reported(log):
    """An INS table that ends halfway: dead reckoning was 76 m off with a claimed 6.7 m 1σ.
    The pings it does not cover cannot be dead-reckoned and are dropped (with their
    detections); a depth table that ends early is reported and its pings lose the depth
    measurement."""
    t_half = float(log.pings.time_s[9]) + 0.5
    faulty = replace(
        log,
        ins=log.ins.select(log.ins.time_s <= t_half),
        depth=log.depth.select(log.depth.time_s <= t_half + 5.0),
    )
    clean, report = screen(faulty)
    n_out = int(np.sum(log.pings.time_s > t_half + 2.0 * np.median(np.diff(log.ins.time_s))))
    assert n_out >= 8
    assert report.count("ping_outside_ins") == n_out
    assert report.count("parent_dropped", "detections") > 0
    assert len(clean.pings) == N_PINGS - n_out
    assert report.count("ping_outside_depth") == 0  # those pings are gone already
    est = smooth_online(faulty, CONFIG)
    assert est.time_s.size == N_PINGS - n_out
    assert _faults(est)["ping_outside_ins"] == n_out
