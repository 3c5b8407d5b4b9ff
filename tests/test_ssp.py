"""SoundSpeedProfile: validation messages, interpolation and derived profiles."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.acoustics import SoundSpeedProfile


@pytest.mark.parametrize(
    ("depth", "speed", "match"),
    [
        ([0.0], [1500.0], "at least 2 nodes"),
        ([0.0, 10.0], [1500.0], "2 nodes, speed_mps 1"),
        ([0.0, np.nan], [1500.0, 1500.0], r"depth_m\[1\] = nan is not finite"),
        ([0.0, 10.0, 10.0], [1500.0] * 3, r"depth_m\[2\] = 10.0 does not increase"),
        ([0.0, 10.0], [1500.0, 15.0], r"speed_mps\[1\] = 15.0 m/s is outside"),
        ([0.0, 10.0], [1500.0, np.inf], r"speed_mps\[1\] = inf is not finite"),
    ],
    ids=["one-node", "length-mismatch", "nan-depth", "repeated-depth", "speed-in-km", "inf"],
)
def test_validation_names_index_and_value(depth, speed, match):
    with pytest.raises(ValueError, match=match):
        SoundSpeedProfile(depth_m=depth, speed_mps=speed)


def test_source_is_named_in_errors():
    with pytest.raises(ValueError, match=r"cast\.asvp"):
        SoundSpeedProfile(depth_m=[0.0, -1.0], speed_mps=[1500, 1500], source="cast.asvp")


def test_speed_gradient_and_weights():
    ssp = SoundSpeedProfile(depth_m=[0.0, 10.0, 30.0], speed_mps=[1500.0, 1490.0, 1494.0])
    z = np.array([0.0, 5.0, 10.0, 20.0, 30.0])
    assert_allclose(ssp.speed(z), [1500.0, 1495.0, 1490.0, 1492.0, 1494.0])
    assert_allclose(ssp.gradient(z), [-1.0, -1.0, 0.2, 0.2, 0.2])
    w = ssp.interpolation_weights(z)
    assert_allclose(w @ ssp.speed_mps, ssp.speed(z), rtol=1e-15)
    assert_allclose(w.sum(axis=1), 1.0)


def test_outside_the_profile_is_refused():
    ssp = SoundSpeedProfile(depth_m=[5.0, 100.0], speed_mps=[1500.0, 1490.0])
    with pytest.raises(ValueError, match="outside the sound speed profile"):
        ssp.speed(2.0)


def test_derived_profiles_keep_c_of_z():
    ssp = SoundSpeedProfile(depth_m=[0.0, 50.0, 200.0], speed_mps=[1530.0, 1510.0, 1500.0])
    more = ssp.with_nodes([25.0, 120.0])
    assert more.n_nodes == 5
    assert_allclose(more.speed([10.0, 130.0]), ssp.speed([10.0, 130.0]), rtol=1e-15)
    cut = ssp.truncated(120.0)
    assert cut.bottom_m == 120.0
    assert_allclose(cut.speed(120.0), ssp.speed(120.0))
    longer = ssp.extended_to(400.0)
    assert_allclose(longer.speed(400.0), 1500.0)
    assert ssp.extended_to(100.0) is ssp


def test_teos10_construction_matches_gsw_directly():
    import gsw

    z = np.array([0.0, 50.0, 200.0])
    t = np.array([28.8, 21.0, 15.0])
    s = np.array([36.1, 36.3, 35.9])
    ssp = SoundSpeedProfile.from_temperature_salinity(z, t, s, latitude_deg=32.8,
                                                      longitude_deg=-78.9)
    p = gsw.p_from_z(-z, 32.8)
    sa = gsw.SA_from_SP(s, p, -78.9, 32.8)
    expected = gsw.sound_speed(sa, gsw.CT_from_t(sa, t, p), p)
    assert_allclose(ssp.speed_mps, expected, rtol=0, atol=1e-9)
