"""The shared FLS measurement model: predictions and every Jacobian against finite differences."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile, eigenrays
from graphslam.acoustics.measurement import predict_fls
from graphslam.units import wrap_pi as wrap_angle

SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
POSE = {"sonar_east_m": 100.0, "sonar_north_m": -50.0, "sonar_depth_m": 55.0,
        "heading_rad": np.radians(250.0)}
CONTACTS = np.array([[-900.0, -400.0, 190.0], [-1300.0, 300.0, 205.0], [-300.0, -700.0, 160.0]])


def _predict(ssp=SUMMER, pose=POSE, contacts=CONTACTS, **kw):
    return predict_fls(ssp, **pose, contact_east_m=contacts[:, 0], contact_north_m=contacts[:, 1],
                       contact_depth_m=contacts[:, 2], bottom_depth_m=210.0, **kw)


def test_prediction_matches_eigenray_and_geometry():
    pred = _predict()
    for k, (e, n, z) in enumerate(CONTACTS):
        de, dn = e - POSE["sonar_east_m"], n - POSE["sonar_north_m"]
        rays = eigenrays(SUMMER, source_depth_m=55.0, target_depth_m=z, range_m=np.hypot(de, dn),
                         bottom_depth_m=210.0)
        assert pred.n_eigenrays[k] == len(rays)
        assert_allclose(pred.two_way_time_s[k], 2 * rays[0].travel_time_s, rtol=1e-14)
        assert_allclose(pred.elevation_rad[k], rays[0].launch_elevation_rad, rtol=1e-14)
        expected = wrap_angle(np.arctan2(de, dn) - POSE["heading_rad"])
        assert_allclose(pred.bearing_rad[k], expected, rtol=0, atol=1e-15)
    assert np.all(np.abs(pred.bearing_rad) <= np.pi)


def test_elevation_hint_selects_the_branch():
    contact = np.array([[-1752.0, -600.0, 207.6]])
    pose = dict(POSE, sonar_east_m=100.0, sonar_north_m=-600.0, sonar_depth_m=60.0)
    first = _predict(pose=pose, contacts=contact)
    assert first.n_eigenrays[0] == 3
    # The first arrival is the 11.52 deg ray; a hint near level picks the 0.0056 deg one.
    assert_allclose(np.degrees(first.elevation_rad[0]), 11.52, atol=0.01)
    hinted = _predict(pose=pose, contacts=contact, elevation_hint_rad=[np.radians(0.1)])
    assert_allclose(np.degrees(hinted.elevation_rad[0]), 0.0056, atol=1e-4)
    assert_allclose(hinted.two_way_time_s[0], 2 * 1.237134, atol=2e-6)
    forced = _predict(pose=pose, contacts=contact, branch=["down-0"])
    assert np.isnan(forced.two_way_time_s[0])


def test_shadow_zone_gives_nan():
    ssp = SoundSpeedProfile(depth_m=[0.0, 30.0, 60.0], speed_mps=[1500.0, 1540.0, 1500.0])
    pred = predict_fls(ssp, sonar_east_m=0.0, sonar_north_m=0.0, sonar_depth_m=30.0,
                       heading_rad=0.0, contact_east_m=[0.0], contact_north_m=[4000.0],
                       contact_depth_m=[30.5], bottom_depth_m=30.5)
    assert pred.n_eigenrays[0] == 0
    assert np.isnan(pred.two_way_time_s[0])
    assert np.all(np.isnan(pred.d_contact[0]))


def _fd_columns(fun, x0, h):
    cols = []
    for i in range(x0.size):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fun(xp) - fun(xm)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_jacobians_match_finite_differences():
    pred = _predict()
    hint = pred.elevation_rad

    def meas(pose=POSE, contacts=CONTACTS, ssp=SUMMER):
        pred = _predict(ssp=ssp, pose=pose, contacts=contacts, elevation_hint_rad=hint)
        return pred.measurement()

    keys = ["sonar_east_m", "sonar_north_m", "sonar_depth_m"]
    x0 = np.array([POSE[k] for k in keys])
    fd = _fd_columns(lambda x: meas(pose=dict(POSE, **dict(zip(keys, x, strict=True)))), x0, 1e-2)
    assert_allclose(pred.d_sonar, fd, rtol=1e-5, atol=1e-9)
    fd = _fd_columns(lambda x: meas(pose=dict(POSE, heading_rad=x[0])),
                     np.array([POSE["heading_rad"]]), 1e-6)
    assert_allclose(pred.d_heading, fd[..., 0], rtol=1e-6, atol=1e-9)
    for k in range(len(CONTACTS)):
        def one(x, k=k):
            c = CONTACTS.copy()
            c[k] = x
            return meas(contacts=c)[k]

        fd = _fd_columns(one, CONTACTS[k].copy(), 1e-2)
        assert_allclose(pred.d_contact[k], fd, rtol=1e-5, atol=1e-9)
    fd = _fd_columns(lambda c: meas(ssp=SUMMER.replace_speeds(c)), SUMMER.speed_mps.copy(), 1e-2)
    assert_allclose(pred.d_speed, fd, rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize(("angle", "wrapped"), [(3 * np.pi, np.pi), (-np.pi, np.pi),
                                                (0.5, 0.5), (-3.5, -3.5 + 2 * np.pi)])
def test_wrap_angle(angle, wrapped):
    assert_allclose(wrap_angle(angle), wrapped, rtol=0, atol=1e-15)
