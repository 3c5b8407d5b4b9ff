"""The assembled mission log: determinism, independent streams, truth, metadata, casts."""

import re
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from graphslam.acoustics import SoundSpeedProfile
from graphslam.missionlog import MEASUREMENT_TABLES, MissionLog
from graphslam.scenarios.sensors import FlsModel, InsModel, NavFixModel
from graphslam.scenarios.simulate import simulate_mission
from graphslam.scenarios.trajectory import revisit_loop, straight
from graphslam.scenarios.world import HistoricalCast, UniformWorld

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
CONTACTS = [(0.0, 400.0), (-150.0, 700.0), (250.0, 900.0), (80.0, 300.0)]


def _world(**kw):
    kw.setdefault("contact_positions", CONTACTS)
    return UniformWorld(profile=SUMMER, seabed_m=210.0, **kw)


def _track():
    return straight(duration_s=30.0, heading_rad=0.0, depth_m=60.0)


def _run(seed=7, world=None, trajectory=None, **kw):
    kw.setdefault("navfix", NavFixModel(fix_times_s=(0.0, 15.0)))
    return simulate_mission(
        world or _world(),
        trajectory or _track(),
        rng=np.random.default_rng(seed),
        **kw,
    )


def _arrays(log: MissionLog) -> dict[str, np.ndarray]:
    out = {}
    for name, table in log.tables().items():
        for col, values in table.columns().items():
            out[f"{name}.{col}"] = values
    t = log.truth
    for part in ("track", "contacts", "association"):
        for col, values in getattr(t, part).columns().items():
            out[f"truth.{part}.{col}"] = values
    for name in ("ssp_depth_m", "ssp_speed_mps", "fan_east_m", "fan_north_m", "fan_depth_m"):
        out[f"truth.{name}"] = getattr(t, name)
    return out


def test_same_seed_gives_an_identical_log():
    a, b = _arrays(_run(seed=7)), _arrays(_run(seed=7))
    assert a.keys() == b.keys()
    for key in a:
        assert_array_equal(a[key], b[key], err_msg=key)  # bit for bit, NaN included
    c = _arrays(_run(seed=8))
    assert not np.array_equal(a["ins.velocity_east_mps"], c["ins.velocity_east_mps"])
    assert not np.array_equal(a["detections.two_way_time_s"], c["detections.two_way_time_s"])


def test_changing_one_sensor_leaves_the_others_noise_unchanged():
    base = _arrays(_run())
    other_fls = _arrays(
        _run(
            fls=FlsModel(
                sector_rad=np.radians(60.0), ping_interval_s=2.0, false_alarm_rate_per_ping=3.0
            )
        )
    )
    other_ins = _arrays(_run(ins=InsModel(sigma_velocity_mps=0.05)))
    for key in base:
        if key.startswith(("ins.", "depth.", "velocimeter.", "navfix.", "truth.track.")):
            assert_array_equal(base[key], other_fls[key], err_msg=key)
        if key.startswith(("detections.", "fan.", "depth.", "navfix.", "truth.association")):
            assert_array_equal(base[key], other_ins[key], err_msg=key)
    assert not np.array_equal(
        base["detections.two_way_time_s"], other_fls["detections.two_way_time_s"]
    )
    assert not np.array_equal(base["ins.velocity_east_mps"], other_ins["ins.velocity_east_mps"])


def test_association_marks_false_alarms_exactly():
    with_fa = _run(fls=FlsModel(false_alarm_rate_per_ping=2.0))
    without = _run(fls=FlsModel(false_alarm_rate_per_ping=0.0))
    assoc = with_fa.truth.association
    assert len(assoc) == len(with_fa.detections)
    fa = assoc.contact_id == -1
    assert fa.sum() > 20
    # The rows that are not marked -1 are exactly the log without false alarms.
    for col, values in with_fa.detections.columns().items():
        assert_array_equal(values[~fa], getattr(without.detections, col), err_msg=col)
    assert_array_equal(assoc.contact_id[~fa], without.truth.association.contact_id)
    assert np.all(without.truth.association.contact_id >= 0)
    assert np.all(assoc.branch[fa] == "false-alarm")
    assert all(re.fullmatch(r"(up|down)-\d", b) for b in assoc.branch[~fa])
    # The sonar reports track ids: they are the true contact ids; -1 for false alarms.
    assert_array_equal(with_fa.detections.detection_id, assoc.contact_id)


def test_truth_track_bias_profile_and_fan():
    log = _run(fls=FlsModel(fan_n_bearings=3, fan_n_ranges=4))
    tr = _track()
    t = log.truth
    assert_array_equal(t.track.east_m, tr.east_m)
    assert_array_equal(t.track.time_s, log.ins.time_s)
    # NAV fixes at 0 and 15 s reset the drift.
    assert t.track.bias_east_mps[0] == 0.0
    assert t.track.bias_north_mps[15] == 0.0
    assert np.any(t.track.bias_east_mps[1:15] != 0.0)
    assert_array_equal(log.navfix.time_s, [0.0, 15.0])
    assert t.ssp_speed_mps.shape == (len(log.pings), SUMMER.n_nodes)
    assert_allclose(t.ssp_speed_mps, np.tile(SUMMER.speed_mps, (len(log.pings), 1)))
    # Fan truth: the seabed under each cell, at the cell's range from the sonar.
    assert len(log.fan) == len(log.pings) * 12
    states = tr.at(log.pings.time_s)
    k = log.fan.ping_index
    r = np.hypot(t.fan_east_m - states.east_m[k], t.fan_north_m - states.north_m[k])
    cell_r = 10.0 + 990.0 * (np.arange(4) + 0.5) / 4
    assert_allclose(r, np.tile(cell_r, len(log.pings) * 3), rtol=1e-12)
    assert_allclose(t.fan_depth_m, 210.0)
    assert_array_equal(t.contacts.contact_id, [0, 1, 2, 3])
    assert_allclose(t.contacts.depth_m, 210.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class _DeepGridWorld(UniformWorld):
    """A uniform world whose truth grid goes deeper than its profile."""

    def truth_depth_grid_m(self):
        return np.arange(0.0, 401.0, 50.0)


def test_truth_profile_is_nan_below_the_profiles_bottom():
    world = _DeepGridWorld(profile=SUMMER, seabed_m=210.0, contact_positions=CONTACTS)
    log = _run(world=world)
    grid = log.truth.ssp_depth_m
    assert_array_equal(grid, np.arange(0.0, 401.0, 50.0))
    deep = grid > 250.0
    assert np.all(np.isnan(log.truth.ssp_speed_mps[:, deep]))
    assert_allclose(
        log.truth.ssp_speed_mps[:, ~deep], np.tile(SUMMER.speed(grid[~deep]), (len(log.pings), 1))
    )


def test_meta_sensors_and_casts():
    casts = (
        HistoricalCast(time_s=-86400.0, east_m=100.0, north_m=0.0, group="A", profile=SUMMER),
        HistoricalCast(
            time_s=-3600.0,
            east_m=0.0,
            north_m=50.0,
            group="B",
            profile=SoundSpeedProfile(depth_m=[0.0, 300.0], speed_mps=[1530.0, 1495.0]),
        ),
    )
    log = _run(world=_world(casts=casts), scenario_name="toy", meta={"seed": 7, "description": "x"})
    assert log.meta["scenario"] == "toy"
    assert log.meta["seed"] == 7
    assert log.meta["origin_latitude_deg"] == 32.8
    assert log.meta["start_time_utc"].startswith("2000-08-15T")
    assert set(log.sensors) == {"ins", "depth", "velocimeter", "navfix", "fls"}
    assert log.sensors["fls"]["sector_rad"] == pytest.approx(np.pi / 2)
    assert log.sensors["fls"]["reports_track_ids"] == "true"
    assert log.sensors["depth"]["sigma_m"] == pytest.approx(0.1)
    assert log.sensors["navfix"]["fix_times_s"] == "0.0, 15.0"
    assert log.sensors["ins"]["bias_random_walk_mps_per_sqrt_s"] == 0.01
    assert_array_equal(log.casts.group, ["A", "B"])
    assert_array_equal(log.cast_nodes.cast_index, [0] * 11 + [1] * 2)
    profiles = log.cast_profiles()
    assert_allclose(profiles[1].speed_mps, [1530.0, 1495.0])
    assert set(log.tables()) == set(MEASUREMENT_TABLES)
    assert log.without_truth().truth is None
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        simulate_mission(_world(), _track(), rng=7)


def test_revisit_loop_sees_contacts_twice():
    """Seed §5.2: after the loop the sonar sees the first leg's contacts again."""
    world = _world(contact_positions=[(20.0, 500.0), (-40.0, 700.0)])
    tr = revisit_loop(leg_length_m=800.0, heading_rad=0.0, depth_m=60.0)
    log = simulate_mission(
        world,
        tr,
        rng=np.random.default_rng(3),
        fls=FlsModel(ping_interval_s=15.0, false_alarm_rate_per_ping=0.0),
    )
    ping_t = log.pings.time_s[log.detections.ping_index]
    for cid in (0, 1):
        seen = ping_t[log.truth.association.contact_id == cid]
        assert seen.min() < 800.0 / 2.5  # first leg
        assert seen.max() > 800.0 / 2.5 + 2 * np.pi / np.radians(2.0)  # after the loop
