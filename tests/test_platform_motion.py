"""The sonar that moves and tilts (issue 13): frames, the two-leg model, its factor and stream.

- :mod:`graphslam.acoustics.frames`: sonar frame <-> level frame (round trip, known
  cases, the σ Jacobian against finite differences), the lever arm.
- The two-leg model (:func:`graphslam.acoustics.model.acoustic_error` for a moving sonar):
  τ against both legs traced independently with :func:`eigenrays`, the angles of the
  return leg at the receiver, every Jacobian against finite differences, the batch block
  and the vectorized prediction equal to the factor's own evaluation.
- The ping stream: a format 1.0 log reads as before (bit for bit); format 1.1 angles are
  converted with mounting and attitude at receive, the receive offset is the INS
  displacement over τ, required keys raise naming group and key.
"""

import dataclasses
import math

import gtsam
import numpy as np
import pytest

from graphslam.acoustics import SoundSpeedProfile, eigenrays
from graphslam.acoustics.eof import build_eof_basis
from graphslam.acoustics.frames import (
    SonarMounting,
    level_to_sonar,
    lever_arm_offset,
    rotation_zyx,
    sonar_to_level,
)
from graphslam.acoustics.model import FlsArrival, SspModel, acoustic_error, predict_arrival
from graphslam.factors.acoustic import AcousticBlock, acoustic_term
from graphslam.factors.keys import A, L, X
from graphslam.units import wrap_pi

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
TILT = SonarMounting(
    tilt_rad=math.radians(-8.0),
    heading_offset_rad=math.radians(3.0),
    roll_rad=math.radians(1.0),
    lever_arm_m=(1.2, -0.3, 0.4),
)


# -- frames ---------------------------------------------------------------------------


def test_rotation_is_orthonormal_and_zyx():
    rot = rotation_zyx(0.3, -0.2, 0.1)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-15)
    # Pitch nose up: the body's forward axis points up (negative down component).
    nose = rotation_zyx(0.0, 0.1, 0.0) @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(nose, [math.cos(0.1), 0.0, -math.sin(0.1)], atol=1e-15)


@pytest.mark.parametrize(
    "mounting",
    [SonarMounting(), TILT, SonarMounting(tilt_rad=-0.3, roll_rad=0.2)],
    ids=["aligned", "tilted", "rolled"],
)
def test_sonar_to_level_inverts_level_to_sonar(mounting):
    rng = np.random.default_rng(5)
    n = 50
    theta = rng.uniform(-0.6, 0.3, n)
    az = rng.uniform(-np.pi, np.pi, n)
    heading = rng.uniform(0, 2 * np.pi, n)
    pitch, roll = rng.normal(0, 0.1, n), rng.normal(0, 0.1, n)
    ref = heading + rng.normal(0, 0.05, n)
    ts, ps = level_to_sonar(theta, az, mounting=mounting, heading_rad=heading, pitch_rad=pitch,
                            roll_rad=roll)  # fmt: skip
    back_theta, back_bearing = sonar_to_level(
        ts, ps, mounting=mounting, heading_rad=heading, pitch_rad=pitch, roll_rad=roll,
        reference_heading_rad=ref,
    )  # fmt: skip
    np.testing.assert_allclose(back_theta, theta, atol=1e-12)
    np.testing.assert_allclose(wrap_pi(back_bearing - (az - ref)), 0.0, atol=1e-12)


def test_pitch_and_roll_move_the_angles_as_expected():
    none = SonarMounting()
    # Nose up 5°: a level echo dead ahead is seen 5° below the boresight.
    ts, ps = level_to_sonar(0.0, 0.0, mounting=none, heading_rad=0.0, pitch_rad=math.radians(5),
                            roll_rad=0.0)  # fmt: skip
    assert math.degrees(float(ts)) == pytest.approx(-5.0, abs=1e-12)
    assert float(ps) == pytest.approx(0.0, abs=1e-15)
    # Rolled 10° starboard down: an echo 5° to starboard on the horizon looks raised.
    ts, ps = level_to_sonar(0.0, math.radians(5), mounting=none, heading_rad=0.0, pitch_rad=0.0,
                            roll_rad=math.radians(10))  # fmt: skip
    assert float(ts) > 0.0
    # A heading offset of 3° to starboard: an echo dead ahead of the vehicle is at -3°.
    ts, ps = level_to_sonar(0.0, 0.0, mounting=SonarMounting(heading_offset_rad=math.radians(3)),
                            heading_rad=0.0, pitch_rad=0.0, roll_rad=0.0)  # fmt: skip
    assert math.degrees(float(ps)) == pytest.approx(-3.0, abs=1e-12)


def test_level_sigmas_match_finite_differences_of_the_conversion():
    theta_s, phi_s, s_t, s_p = -0.2, 0.4, 0.004, 0.009
    att = dict(mounting=TILT, heading_rad=1.0, pitch_rad=0.05, roll_rad=0.15,
               reference_heading_rad=1.0)  # fmt: skip
    _, _, sig_t, sig_p = sonar_to_level(theta_s, phi_s, sigmas=(s_t, s_p), **att)
    h = 1e-7
    jac = np.zeros((2, 2))
    for j, (dt, dp) in enumerate([(h, 0.0), (0.0, h)]):
        up = np.array(sonar_to_level(theta_s + dt, phi_s + dp, **att))
        down = np.array(sonar_to_level(theta_s - dt, phi_s - dp, **att))
        jac[:, j] = (up - down) / (2 * h)
    cov = jac @ np.diag([s_t**2, s_p**2]) @ jac.T
    np.testing.assert_allclose([sig_t, sig_p], np.sqrt(np.diag(cov)), rtol=1e-6)


def test_lever_arm_turns_with_the_vehicle():
    arm = SonarMounting(lever_arm_m=(2.0, 0.0, 0.5))
    # Heading east: forward is +east in the (east, north, down) frame.
    np.testing.assert_allclose(lever_arm_offset(arm, math.pi / 2, 0.0, 0.0), [2.0, 0.0, 0.5],
                               atol=1e-15)  # fmt: skip
    # Nose up: the forward arm rises.
    off = lever_arm_offset(arm, 0.0, 0.1, 0.0)
    assert off[2] == pytest.approx(0.5 * math.cos(0.1) - 2.0 * math.sin(0.1), abs=1e-15)


# -- the two-leg model ---------------------------------------------------------------------

SONAR = np.array([100.0, -50.0, 60.0])
CONTACT = np.array([-1600.0, 30.0, 207.6])
# 2.5 m/s west for 2.47 s, a little deeper, and a lever arm's change.
TX_OFFSET = (0.6, 0.1, -0.05)
RX_OFFSET = (-5.6, 0.3, 0.15)


def moving_arrival(**changes):
    base = dict(
        two_way_time_s=2.2732, elevation_rad=0.107, bearing_rad=0.0,
        sigma_time_s=2e-4, sigma_elevation_rad=0.005, sigma_bearing_rad=0.005,
        heading_rad=math.radians(272.0), transmit_offset_m=TX_OFFSET, receive_offset_m=RX_OFFSET,
    )  # fmt: skip
    base.update(changes)
    return FlsArrival(**base)


def _independent_arrivals(sonar, contact, arrival):
    """Every two-leg arrival (τ, θ, φ, branch) by tracing each leg with the numpy solver.

    The return leg's eigenrays from the receive position, each paired with the
    outbound eigenray from the transmit position on the same branch, nearest in angle.
    """
    tx = sonar + np.array(arrival.transmit_offset_m)
    rx = sonar + np.array(arrival.receive_offset_m)

    def leg(src):
        return eigenrays(
            SUMMER, source_depth_m=src[2], target_depth_m=contact[2],
            range_m=float(np.hypot(*(contact[:2] - src[:2]))), bottom_depth_m=contact[2],
        )  # fmt: skip

    out = leg(tx)
    bearing = float(wrap_pi(math.atan2(contact[0] - rx[0], contact[1] - rx[1])
                            - arrival.heading_rad))  # fmt: skip
    found = []
    for ret in leg(rx):
        same = [r for r in out if r.branch == ret.branch]
        go = min(same, key=lambda r: abs(r.launch_elevation_rad - ret.launch_elevation_rad))
        found.append((go.travel_time_s + ret.travel_time_s, ret.launch_elevation_rad, bearing,
                      ret.branch))  # fmt: skip
    return found


@pytest.mark.parametrize("which", [0, 1, 2], ids=["up-1-high", "down-0", "up-1-low"])
def test_two_leg_time_and_angles_match_both_legs_traced_independently(which):
    """Three eigenrays reach the contact (multipath): each measured arrival is predicted
    on its own branch, to 1 ns and 1 nrad, and the static model is milliseconds off."""
    fixed = SspModel.fixed(SUMMER)
    found = _independent_arrivals(SONAR, CONTACT, moving_arrival())
    assert len(found) == 3
    tau, theta, phi, _ = found[which]
    arrival = moving_arrival(two_way_time_s=tau, elevation_rad=theta, bearing_rad=phi)
    err, *_, ok = acoustic_error(arrival, fixed, SONAR, CONTACT)
    assert ok
    np.testing.assert_allclose(err, 0.0, atol=1e-9)
    static = dataclasses.replace(arrival, transmit_offset_m=(0.0,) * 3, receive_offset_m=(0.0,) * 3)
    err_static, *_ = acoustic_error(static, fixed, SONAR, CONTACT)
    assert abs(err_static[0]) > 3e-3


@pytest.fixture(scope="module")
def eof_model():
    rng = np.random.default_rng(2)
    casts = []
    for _ in range(6):
        bump = rng.normal(0, 1.5) * np.exp(-((SUMMER.depth_m - 30.0) / 20.0) ** 2)
        tilt = rng.normal(0, 0.8) * SUMMER.depth_m / 250.0
        casts.append(SoundSpeedProfile(depth_m=SUMMER.depth_m,
                                       speed_mps=SUMMER.speed_mps + bump + tilt))  # fmt: skip
    return SspModel.eof(build_eof_basis(casts, n_modes=2))


def test_two_leg_jacobians_match_finite_differences(eof_model):
    arrival = moving_arrival()
    coeff = np.array([0.3, -0.2])
    err, hs, hc, ha, ok = acoustic_error(arrival, eof_model, SONAR, CONTACT, coeff)
    assert ok
    assert (hs.shape, hc.shape, ha.shape) == ((3, 3), (3, 3), (3, 2))

    def numeric(f, x, h):
        cols = []
        for i in range(x.size):
            dx = np.zeros(x.size)
            dx[i] = h
            cols.append((f(x + dx) - f(x - dx)) / (2 * h))
        return np.column_stack(cols)

    def by_sonar(x):
        return acoustic_error(arrival, eof_model, x, CONTACT, coeff)[0]

    def by_contact(x):
        return acoustic_error(arrival, eof_model, SONAR, x, coeff)[0]

    def by_coeff(x):
        return acoustic_error(arrival, eof_model, SONAR, CONTACT, x)[0]

    np.testing.assert_allclose(hs, numeric(by_sonar, SONAR, 1e-3), rtol=1e-4, atol=1e-10)
    np.testing.assert_allclose(hc, numeric(by_contact, CONTACT, 1e-3), rtol=1e-4, atol=1e-10)
    np.testing.assert_allclose(ha, numeric(by_coeff, coeff, 1e-4), rtol=1e-4, atol=1e-10)
    # The τ rows are the two legs': different from the return leg's alone.
    back_only = dataclasses.replace(arrival, transmit_offset_m=RX_OFFSET)
    _, hs_back, *_ = acoustic_error(back_only, eof_model, SONAR, CONTACT, coeff)
    assert abs(hs_back[0, 0] - hs[0, 0]) > 1e-9


def test_static_arrival_with_zero_offsets_is_the_model_of_before():
    fixed = SspModel.fixed(SUMMER)
    plain = moving_arrival(transmit_offset_m=(0.0, 0.0, 0.0), receive_offset_m=(0.0, 0.0, 0.0))
    assert not plain.moving
    err, hs, hc, _, ok = acoustic_error(plain, fixed, SONAR, CONTACT)
    from graphslam.acoustics.measurement import fls_single

    _, _, _, meas, d_sonar, d_contact, _ = fls_single(
        SUMMER, SONAR, plain.heading_rad, CONTACT, plain.elevation_rad, plain.two_way_time_s,
        (plain.sigma_time_s, plain.sigma_elevation_rad), CONTACT[2],
    )  # fmt: skip
    assert err[0] == meas[0] - plain.two_way_time_s  # bit for bit
    assert np.array_equal(hs, d_sonar)
    assert np.array_equal(hc, d_contact)
    # A lever arm alone (equal offsets) is a static sonar away from the reference point.
    arm = moving_arrival(receive_offset_m=TX_OFFSET)
    assert not arm.moving
    err_arm, *_ = acoustic_error(arm, fixed, SONAR, CONTACT)
    err_moved, *_ = acoustic_error(plain, fixed, SONAR + TX_OFFSET, CONTACT)
    np.testing.assert_array_equal(err_arm, err_moved)


def test_vectorized_prediction_equals_the_factor_evaluation(eof_model):
    coeff = np.array([0.3, -0.2])
    ssp = eof_model.profile(coeff)
    contacts = np.array([CONTACT, CONTACT + [40.0, -30.0, 0.0], CONTACT + [-80.0, 60.0, -2.0]])
    arrival = moving_arrival()
    pred = predict_arrival(ssp, arrival, SONAR, contacts)
    for i, c in enumerate(contacts):
        err, hs, hc, ha, ok = acoustic_error(arrival, eof_model, SONAR, c, coeff)
        assert ok
        meas = [arrival.two_way_time_s, arrival.elevation_rad, arrival.bearing_rad]
        np.testing.assert_allclose(pred.measurement()[i], err + meas, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pred.d_sonar[i], hs, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(pred.d_contact[i], hc, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(pred.d_speed[i] @ eof_model.speed_jacobian(), ha, rtol=1e-9,
                                   atol=1e-15)  # fmt: skip


def test_block_equals_the_factors_for_moving_arrivals(eof_model):
    coeff = np.array([0.3, -0.2])
    values = gtsam.Values()
    values.insert(X(0), SONAR)
    values.insert(X(1), SONAR + [-3.0, 0.2, 0.1])
    values.insert(L(0), CONTACT)
    values.insert(L(1), CONTACT + [40.0, -30.0, 0.0])
    values.insert(A(0), coeff)
    arrivals = [
        moving_arrival(),
        moving_arrival(transmit_offset_m=(0.0,) * 3, receive_offset_m=(0.0,) * 3),
        moving_arrival(receive_offset_m=TX_OFFSET, elevation_rad=-0.019),
        moving_arrival(elevation_rad=0.198, two_way_time_s=2.2708),
    ]
    keys = [(0, 0), (1, 0), (0, 1), (1, 1)]
    terms = [acoustic_term(k, j, a, eof_model, huber_k=3.0) for (k, j), a in
             zip(keys, arrivals, strict=True)]  # fmt: skip
    block = AcousticBlock(terms)
    err, hs, hc, ha, ok = block.evaluate(values)
    assert ok.all()
    for i, (t, (k, j)) in enumerate(zip(terms, keys, strict=True)):
        e, s, c, a, good = acoustic_error(
            t.evaluation.arrival, eof_model, values.atVector(X(k)), values.atVector(L(j)), coeff
        )
        assert good
        np.testing.assert_allclose(err[i], e, rtol=0, atol=1e-12)
        np.testing.assert_allclose(hs[i], s, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(hc[i], c, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(ha[i], a, rtol=1e-8, atol=1e-14)
    graph = gtsam.NonlinearFactorGraph()
    for t in terms:
        graph.add(t.factor())
    assert block.error(values) == pytest.approx(graph.error(values), rel=1e-9)


# -- the simulator and the ping stream ---------------------------------------------------


def _turning_dive_log(*, fls_changes=None, seed=3):
    """A noise-free INS, a sonar tilted and offset on a lever arm, turning while it dives."""
    from graphslam.scenarios.sensors import FlsModel, InsModel
    from graphslam.scenarios.simulate import simulate_mission
    from graphslam.scenarios.trajectory import constant_turn
    from graphslam.scenarios.world import UniformWorld

    track = constant_turn(
        leg_durations_s=(6.0, 14.0), heading_changes_rad=(math.radians(40.0),),
        turn_rate_rad_s=math.radians(4.0), speed_mps=2.5, depth_m=60.0,
        depth_changes=[(2.0, 66.0)], max_vertical_rate_mps=0.5,
    )  # fmt: skip
    contacts = [[300.0, 700.0], [-80.0, 500.0], [420.0, 350.0], [150.0, 1150.0]]
    world = UniformWorld(profile=SUMMER, seabed_m=230.0, contact_positions=contacts)
    options = dict(
        sigma_time_s=1e-12, sigma_elevation_rad=1e-12, sigma_bearing_rad=1e-12,
        detection_probability=1.0, false_alarm_rate_per_ping=0.0, fan_n_bearings=0,
        max_range_m=1500.0, sector_rad=math.radians(120.0), ping_interval_s=2.0,
        mount_tilt_rad=math.radians(-6.0), mount_heading_offset_rad=math.radians(2.0),
        mount_roll_rad=math.radians(0.5), lever_arm_forward_m=1.5, lever_arm_starboard_m=0.2,
        lever_arm_down_m=0.3,
    )  # fmt: skip
    options.update(fls_changes or {})
    ins = InsModel(sigma_velocity_mps=0.0, bias_random_walk_mps_per_sqrt_s=0.0,
                   sigma_heading_rad=0.0, sigma_pitch_rad=0.0, sigma_roll_rad=0.0)  # fmt: skip
    log = simulate_mission(world, track, ins=ins, fls=FlsModel(**options),
                           rng=np.random.default_rng(seed))  # fmt: skip
    return log, track


@pytest.fixture(scope="module")
def turning_dive():
    return _turning_dive_log()


def _residuals_at_truth(log, track, *, ignore_motion=False):
    from graphslam.missionlog.pings import PingStream

    stream = PingStream(log.without_truth(), fix_window_s=600.0)
    truth = log.truth
    fixed = SspModel.fixed(SUMMER)
    contacts = np.column_stack([truth.contacts.east_m, truth.contacts.north_m,
                                truth.contacts.depth_m])  # fmt: skip
    at = track.at(log.pings.time_s)
    refs = np.column_stack([at.east_m, at.north_m, at.depth_m])
    out = []
    for row in range(len(log.detections)):
        arrival = stream.arrival(row)
        if ignore_motion:
            arrival = dataclasses.replace(arrival, receive_offset_m=arrival.transmit_offset_m)
        k = int(log.detections.ping_index[row])
        cid = int(truth.association.contact_id[row])
        err, *_, ok = acoustic_error(arrival, fixed, refs[k], contacts[cid])
        assert ok
        out.append(err)
    return np.array(out)


def test_simulated_detections_are_what_the_model_predicts_at_the_truth(turning_dive):
    """Turning 4°/s while diving at 0.5 m/s, the sonar tilted 6° down on a 1.5 m arm: the
    model, fed the stream's level-frame arrivals and both legs, reproduces every noise-free
    detection at the true track and contacts; ignoring the move during the two-way travel
    leaves milliseconds."""
    log, track = turning_dive
    assert log.format_version == "1.1"
    assert np.ptp(log.ins.pitch_rad) > math.radians(5.0)  # the dive pitches the vehicle
    assert np.max(np.abs(log.ins.roll_rad)) > math.radians(0.9)  # and the turn rolls it
    err = _residuals_at_truth(log, track)
    assert len(err) > 20
    np.testing.assert_allclose(err[:, 0], 0.0, atol=2e-7)  # s: 0.001 σ of a 0.2 ms sonar
    # rad: the INS's 1 Hz pitch interpolated linearly is off the flight-path angle by up to
    # 2.4e-5 rad in the dive's curve (0.005 σ of 0.3°); the rest is 1e-8.
    np.testing.assert_allclose(err[:, 1:], 0.0, atol=3e-5)
    ignored = _residuals_at_truth(log, track, ignore_motion=True)
    assert np.median(np.abs(ignored[:, 0])) > 5e-4  # s: 2.5 σ and more


def test_stream_level_frame_and_offsets(turning_dive):
    from graphslam.missionlog.pings import PingStream

    log, track = turning_dive
    stream = PingStream(log.without_truth(), fix_window_s=600.0)
    det = log.detections
    row = int(np.flatnonzero(det.ping_index == 5)[0])
    a = stream.arrival(row)
    t = float(log.pings.time_s[5])
    t_rx = t + float(det.two_way_time_s[row])
    tx, rx = track.at([t]), track.at([t_rx])
    # The receive offset: the move from t to t + τ plus the lever arm then.
    arm = stream.figures.mounting
    moved = np.array([rx.east_m[0] - tx.east_m[0], rx.north_m[0] - tx.north_m[0],
                      rx.depth_m[0] - tx.depth_m[0]])  # fmt: skip
    heading, pitch, roll = stream.attitude_at(t_rx)
    np.testing.assert_allclose(
        a.receive_offset_m, moved + lever_arm_offset(arm, heading, pitch, roll), atol=1e-9
    )
    at_t = stream.attitude_at(t)
    np.testing.assert_allclose(a.transmit_offset_m, lever_arm_offset(arm, *at_t), atol=1e-12)
    assert np.hypot(*moved[:2]) > 2.0
    # A 1.0 log: the angles as logged, a static sonar at the reference point.
    old = dataclasses.replace(log.without_truth(), format_version="1.0")
    stream_old = PingStream(old, fix_window_s=600.0)
    for r in range(len(det)):
        heading_k = stream_old.heading_at(float(log.pings.time_s[det.ping_index[r]]))
        assert stream_old.arrival(r) == FlsArrival.from_row(det, r, heading_k)
    # Its fan as logged, every return from the reference point.
    for name in ("ping_index", "two_way_time_s", "elevation_rad", "bearing_rad"):
        assert getattr(stream_old.fan, name) is getattr(old.fan, name)
    assert stream_old.fan.origin_offset_m.shape == (len(old.fan), 3)
    assert not stream_old.fan.origin_offset_m.any()


def test_motion_compensated_and_stabilized_logs_are_read_that_way():
    """A sonar that compensates its motion and stabilizes its angles (the simulator's
    switches) is read as such: zero receive move, angles unrotated, and the model agrees."""
    log, track = _turning_dive_log(fls_changes=dict(motion_compensated=True,
                                                    attitude_stabilized=True))  # fmt: skip
    from graphslam.missionlog.pings import PingStream

    stream = PingStream(log.without_truth(), fix_window_s=600.0)
    assert stream.figures.motion_compensated
    assert stream.figures.attitude_stabilized
    a = stream.arrival(3)
    assert a.receive_offset_m == a.transmit_offset_m
    assert not a.moving
    err = _residuals_at_truth(log, track)
    np.testing.assert_allclose(err, 0.0, atol=2e-7)


def test_sensor_keys_required_in_format_1_1_and_defaulted_in_1_0(turning_dive):
    from graphslam.missionlog.pings import SensorFigures

    log, _ = turning_dive
    sensors = {name: dict(v) for name, v in log.sensors.items()}
    del sensors["ins"]["bias_random_walk_mps_per_sqrt_s"]
    missing = dataclasses.replace(log.without_truth(), sensors=sensors)
    with pytest.raises(ValueError, match=r"sensors\['ins'\] has no 'bias_random_walk"):
        SensorFigures.from_log(missing)
    old = dataclasses.replace(missing, format_version="1.0")
    figures = SensorFigures.from_log(old)
    assert figures.defaults_used == ("ins.bias_random_walk_mps_per_sqrt_s",)
    assert not figures.sonar_frame
    # Optional keys default and are reported; a required one only when its table has rows.
    sensors = {name: dict(v) for name, v in log.sensors.items()}
    for key in ("mount_tilt_rad", "lever_arm_down_m", "sigma_time_s"):
        del sensors["fls"][key]
    lean = dataclasses.replace(log.without_truth(), sensors=sensors)  # no fan rows
    used = SensorFigures.from_log(lean).defaults_used
    assert used == ("fls.sigma_time_s", "fls.mount_tilt_rad", "fls.lever_arm_down_m")
    sensors["fls"]["motion_compensated"] = "maybe"
    with pytest.raises(ValueError, match=r"\['fls'\]\['motion_compensated'\].*0 or 1"):
        SensorFigures.from_log(dataclasses.replace(lean, sensors=sensors))
    sensors["fls"]["motion_compensated"] = 0
    sensors["fls"]["mount_roll_rad"] = float("nan")
    with pytest.raises(ValueError, match=r"mount_roll_rad.*finite"):
        SensorFigures.from_log(dataclasses.replace(lean, sensors=sensors))


def test_format_version_round_trips(tmp_path, turning_dive):
    from graphslam.missionlog import read_log, write_log

    log, _ = turning_dive
    back = read_log(write_log(log, tmp_path / "new.nc"))
    assert back.format_version == "1.1"
    old = dataclasses.replace(log.without_truth(), format_version="1.0")
    back = read_log(write_log(old, tmp_path / "old.nc"))
    assert back.format_version == "1.0"
    with pytest.raises(ValueError, match="format_version = '1.2'"):
        dataclasses.replace(old, format_version="1.2")


def test_documentation_lists_every_sensor_key_with_its_rule():
    """docs/mission_log.md, Sensors: every key the estimators read, its default and whether
    format 1.1 requires it, as graphslam.missionlog.pings.FIGURES has them."""
    from pathlib import Path

    from graphslam.missionlog.pings import FIGURES

    text = (Path(__file__).parents[1] / "docs" / "mission_log.md").read_text(encoding="utf-8")
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and cells[0].startswith("`"):
            rows[(cells[0].strip("`"), cells[1].strip("`"))] = cells
    for fig in FIGURES:
        cells = rows.get((fig.group, fig.key))
        assert cells is not None, f"{fig.group}.{fig.key} is not documented"
        assert float(cells[5]) == fig.default, (fig.key, cells[5])
        expected = {"always": "yes", "": "no"}.get(fig.required, f"when `/{fig.required}` has rows")
        assert cells[4] == expected, (fig.key, cells[4])


def test_fan_launched_from_the_receive_position():
    """The bottom fan of a moving, tilted sonar, as the chart inverts it: each return
    launched back from its receive position (pings.level_fan) puts the soundings on the
    true seabed to a millimetre, horizontally and vertically (what is left is second
    order in the displacement over the travel time); with the motion ignored they are
    metres off horizontally and decimetres vertically (docs/mission_log.md, Frames)."""
    from graphslam.backend import chart
    from graphslam.backend.metrics import truth_estimate
    from graphslam.scenarios.sensors import FlsModel, InsModel
    from graphslam.scenarios.simulate import simulate_mission
    from graphslam.scenarios.trajectory import straight
    from graphslam.scenarios.world import UniformWorld

    fls = FlsModel(
        sigma_time_s=0.0, sigma_elevation_rad=0.0, sigma_bearing_rad=0.0,
        false_alarm_rate_per_ping=0.0, fan_n_bearings=5, fan_n_ranges=6, max_range_m=1000.0,
        mount_tilt_rad=math.radians(-8.0), lever_arm_forward_m=1.5, lever_arm_down_m=0.3,
    )  # fmt: skip
    ins = InsModel(sigma_velocity_mps=0.0, bias_random_walk_mps_per_sqrt_s=0.0,
                   sigma_heading_rad=0.0, sigma_pitch_rad=0.0, sigma_roll_rad=0.0)  # fmt: skip
    log = simulate_mission(
        UniformWorld(profile=SUMMER, seabed_m=210.0),
        straight(duration_s=6.0, heading_rad=math.radians(30.0), depth_m=60.0),
        ins=ins, fls=fls, rng=np.random.default_rng(3),
    )  # fmt: skip
    sensors = {name: dict(v) for name, v in log.sensors.items()}
    sensors["fls"].update(sigma_time_s=2e-4, sigma_elevation_rad=0.005, sigma_bearing_rad=0.005)
    log = dataclasses.replace(log, sensors=sensors)

    def errors(lg):
        s = chart.soundings(lg.without_truth(), truth_estimate(lg))
        e = chart.sounding_errors(lg, s)
        return np.sqrt(np.mean(e.horizontal_m**2)), np.sqrt(np.mean(e.vertical_m**2))

    h, v = errors(log)
    sensors["fls"]["motion_compensated"] = 1
    h_ignored, v_ignored = errors(dataclasses.replace(log, sensors=sensors))
    assert h < 1e-3 < 1.0 < h_ignored
    assert v < 1e-3 < 0.1 < v_ignored
