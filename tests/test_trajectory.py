"""Trajectory builders: velocity/position consistency, turns, survey geometry, depth changes."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.scenarios.trajectory import (
    Trajectory,
    constant_turn,
    lawnmower,
    revisit_loop,
    straight,
)
from graphslam.units import wrap_heading, wrap_pi

RATE = np.radians(2.0)
SPEED = 2.5
RADIUS = SPEED / RATE  # 71.6 m

BUILDERS = {
    "straight-dive": lambda: straight(duration_s=400.0, depth_changes=[(20.0, 120.0)]),
    "turn-right": lambda: constant_turn(heading_rad=np.radians(300.0)),
    "turn-left-twice": lambda: constant_turn(
        leg_durations_s=(30.0, 40.0, 50.0), heading_changes_rad=(-np.pi, -np.pi / 3)
    ),
    "lawnmower": lambda: lawnmower(n_lines=3, line_length_m=400.0),
    "loop": lambda: revisit_loop(leg_length_m=600.0),
    "u-turn": lambda: revisit_loop(leg_length_m=600.0, mode="u-turn", turn="left"),
}


def _cumtrapz(y, t):
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


@pytest.mark.parametrize("build", BUILDERS.values(), ids=BUILDERS.keys())
def test_integrating_velocity_reproduces_position(build):
    tr = build()
    assert np.all(np.diff(tr.time_s) == pytest.approx(1.0, abs=1e-12))  # 1 Hz
    for pos, vel in (
        (tr.east_m, tr.velocity_east_mps),
        (tr.north_m, tr.velocity_north_mps),
        (tr.depth_m, tr.velocity_down_mps),
    ):
        err = pos - pos[0] - _cumtrapz(vel, tr.time_s)
        assert np.abs(err).max() < 1e-3  # the brief's 1 mm; by construction ~1e-12
        assert np.abs(err).max() < 1e-9
    assert_allclose(np.hypot(tr.velocity_east_mps, tr.velocity_north_mps), tr.speed_mps, atol=1e-12)
    # The horizontal velocity points along the heading.
    course = np.arctan2(tr.velocity_east_mps, tr.velocity_north_mps)
    assert_allclose(wrap_pi(course - tr.heading_rad), 0.0, atol=1e-9)
    assert tr.heading_rad.min() >= 0.0
    assert tr.heading_rad.max() < 2 * np.pi


@pytest.mark.parametrize("build", BUILDERS.values(), ids=BUILDERS.keys())
def test_interpolation_stays_consistent_between_samples(build):
    tr = build()
    # At its own samples the interpolant is the record.
    same = tr.at(tr.time_s)
    for name in ("east_m", "north_m", "depth_m", "velocity_east_mps", "speed_mps"):
        assert_allclose(getattr(same, name), getattr(tr, name), rtol=0, atol=1e-9)
    assert_allclose(wrap_pi(same.heading_rad - tr.heading_rad), 0.0, atol=1e-12)
    # On a 0.1 s grid the (linear) velocity integrates exactly to the (quadratic) position.
    fine = tr.at(np.arange(tr.start_time_s, tr.end_time_s, 0.1))
    err = fine.east_m - fine.east_m[0] - _cumtrapz(fine.velocity_east_mps, fine.time_s)
    assert np.abs(err).max() < 1e-6


def test_heading_wraps_through_north():
    tr = constant_turn(
        leg_durations_s=(5.0, 5.0),
        heading_changes_rad=(np.radians(20.0),),
        heading_rad=np.radians(350.0),
        turn_rate_rad_s=np.radians(2.0),
    )
    assert_allclose(np.degrees(tr.heading_rad[[0, -1]]), [350.0, 10.0], atol=1e-9)
    # Interpolation across 360/0 goes the short way: half way from 359 to 1 deg is 0 deg.
    k = int(np.flatnonzero(np.degrees(tr.heading_rad) < 90)[0])  # first sample past north
    mid = tr.at(0.5 * (tr.time_s[k - 1] + tr.time_s[k]))
    expected = wrap_heading(
        tr.heading_rad[k - 1] + 0.5 * wrap_pi(tr.heading_rad[k] - tr.heading_rad[k - 1])
    )
    assert_allclose(mid.heading_rad, expected, atol=1e-12)
    assert np.all(np.abs(np.degrees(wrap_pi(np.diff(tr.heading_rad)))) <= 2.0 + 1e-9)


@pytest.mark.parametrize(
    ("change_deg", "final_deg"), [(90.0, 90.0), (-135.0, 225.0)], ids=["right-90", "left-135"]
)
def test_constant_turn_rate_and_radius(change_deg, final_deg):
    tr = constant_turn(leg_durations_s=(20.0, 20.0), heading_changes_rad=(np.radians(change_deg),))
    assert_allclose(np.degrees(tr.heading_rad[-1]), final_deg, atol=1e-9)
    rate = np.abs(wrap_pi(np.diff(tr.heading_rad)))
    assert rate.max() == pytest.approx(RATE, rel=1e-9)
    # Curvature radius from consecutive samples inside the turn: v / omega.
    turning = np.flatnonzero(rate > RATE * (1 - 1e-9))
    chord = np.hypot(np.diff(tr.east_m), np.diff(tr.north_m))[turning]
    assert_allclose(chord / rate[turning], RADIUS, rtol=2e-4)


def test_lawnmower_line_spacing_and_alternation():
    tr = lawnmower(n_lines=4, line_length_m=500.0, line_spacing_m=200.0, heading_rad=0.0)
    on_line = np.abs(np.sin(tr.heading_rad)) < 1e-9
    east = tr.east_m[on_line]
    lines = np.unique(np.round(east, 0))
    assert_allclose(lines, [0.0, 200.0, 400.0, 600.0], atol=0.5)
    # Each line runs the opposite way to the one before.
    north_going = {
        round(e, -1): bool(c > 0)
        for e, c in zip(east, np.cos(tr.heading_rad[on_line]), strict=True)
    }
    assert [north_going[x] for x in (0.0, 200.0, 400.0, 600.0)] == [True, False, True, False]
    assert tr.north_m.max() == pytest.approx(500.0 + RADIUS, abs=0.1)


def test_revisit_loop_returns_over_the_first_leg():
    tr = revisit_loop(leg_length_m=800.0, mode="loop", turn="right", heading_rad=0.0)
    back = (np.abs(wrap_pi(tr.heading_rad - np.pi)) < 1e-9) & (tr.time_s > 800.0 / SPEED)
    # The return leg runs south along the first leg's own line (east = 0).
    assert back.sum() > 300
    assert np.abs(tr.east_m[back]).max() < 0.05
    # 800 m back from 2R past the turn start: 2R short of the first leg's start.
    assert tr.north_m[back].min() == pytest.approx(2 * RADIUS, abs=0.1)
    uturn = revisit_loop(leg_length_m=800.0, mode="u-turn", turn="right", heading_rad=0.0)
    back = np.abs(wrap_pi(uturn.heading_rad - np.pi)) < 1e-9
    assert_allclose(uturn.east_m[back], 2 * RADIUS, atol=0.05)


def test_depth_changes_are_smooth_and_rate_limited():
    tr = straight(
        duration_s=1000.0,
        depth_m=50.0,
        depth_changes=[(10.0, 150.0), (500.0, 30.0)],
        max_vertical_rate_mps=0.4,
    )
    assert np.abs(tr.velocity_down_mps).max() <= 0.4 + 1e-12
    assert np.abs(tr.velocity_down_mps).max() == pytest.approx(0.4, rel=1e-3)
    # First change: 100 m at 0.4 m/s peak -> 375 s long, done by t = 385 s.
    assert tr.depth_m[385] == pytest.approx(150.0, abs=0.01)
    assert tr.depth_m[-1] == pytest.approx(30.0, abs=0.01)
    assert np.all(np.diff(tr.depth_m[:385]) >= -1e-12)
    assert tr.pitch_rad.min() < 0  # nose down while diving


def test_from_kinematics_and_validation_messages():
    tr = Trajectory.from_kinematics(
        time_s=[0.0, 1.0, 2.0], heading_rad=np.pi / 2, speed_mps=1.0, start_depth_m=5.0
    )
    assert_allclose(tr.east_m, [0.0, 1.0, 2.0], atol=1e-12)
    with pytest.raises(ValueError, match="outside the trajectory"):
        tr.at(2.5)
    with pytest.raises(ValueError, match=r"time_s\[2\] = 1.0 s does not increase"):
        Trajectory.from_kinematics(time_s=[0.0, 1.0, 1.0], heading_rad=0.0, speed_mps=1.0)
    with pytest.raises(ValueError, match="speed_mps = -1.0"):
        straight(speed_mps=-1.0)
    with pytest.raises(ValueError, match="sample_interval_s = 0.0"):
        straight(sample_interval_s=0.0)
    with pytest.raises(ValueError, match="line_spacing_m = 100.0 m is less than the turning"):
        lawnmower(line_spacing_m=100.0)
    with pytest.raises(ValueError, match="mode = 'zigzag'"):
        revisit_loop(mode="zigzag")
    with pytest.raises(ValueError, match=r"depth_changes\[1\] starts at 20.0 s"):
        straight(depth_changes=[(0.0, 100.0), (20.0, 50.0)])
    with pytest.raises(ValueError, match="heading_changes_rad has 2 turns"):
        constant_turn(heading_changes_rad=(1.0, 1.0))
    with pytest.raises(ValueError, match="first_turn = 'up'"):
        lawnmower(first_turn="up")
