"""IHO S-44 limits and the order a sounding meets, against hand-computed values."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graphslam.backend import s44


@pytest.mark.parametrize(
    ("order", "depth_m", "tvu", "thu"),
    [
        # TVU = sqrt(a^2 + (b d)^2), THU = c + f d, worked by hand.
        ("special", 0.0, 0.25, 2.0),
        ("special", 40.0, np.sqrt(0.0625 + 0.09), 2.0),  # b d = 0.3
        ("1a", 100.0, np.sqrt(0.25 + 1.69), 10.0),  # b d = 1.3, 5 + 5
        ("1b", 100.0, np.sqrt(0.25 + 1.69), 10.0),
        ("2", 200.0, np.sqrt(1.0 + 21.16), 40.0),  # b d = 4.6, 20 + 20
        ("2-ed4", 200.0, np.sqrt(1.0 + 21.16), 30.0),  # 4th edition: 20 + 10
        ("exclusive", 20.0, np.sqrt(0.0225 + 0.0225), 1.0),  # b d = 0.15
    ],
    ids=["special-0", "special-40", "1a-100", "1b-100", "2-200", "2ed4-200", "exclusive-20"],
)
def test_limits_match_hand_computed_values(order, depth_m, tvu, thu):
    assert_allclose(s44.tvu_m(order, depth_m), tvu, rtol=1e-12)
    assert_allclose(s44.thu_m(order, depth_m), thu, rtol=1e-12)


def test_limits_are_vectorized():
    d = np.array([0.0, 100.0, 1000.0])
    assert_allclose(s44.tvu_m("2", d), np.sqrt(1.0 + (0.023 * d) ** 2), rtol=1e-12)
    assert_allclose(s44.thu_m("1a", d), [5.0, 10.0, 55.0], rtol=1e-12)


def test_unknown_order_is_refused_by_name():
    with pytest.raises(ValueError, match="'3'.*special"):
        s44.tvu_m("3", 10.0)


def test_95_percent_factors():
    assert_allclose(s44.vertical_95_m(0.5), 0.98, rtol=1e-12)
    # Ellipse with semi-axes 2 m and 1 m, rotated 30 deg: radius from the major axis.
    rot = np.array([[np.cos(0.5236), -np.sin(0.5236)], [np.sin(0.5236), np.cos(0.5236)]])
    cov = rot @ np.diag([4.0, 1.0]) @ rot.T
    assert_allclose(s44.horizontal_95_m(cov), 2.45 * 2.0, rtol=1e-12)
    assert_allclose(s44.horizontal_95_m(np.stack([cov, np.eye(2)])), [4.9, 2.45], rtol=1e-12)
    assert np.isnan(s44.horizontal_95_m(np.full((2, 2), np.nan)))
    # A circular 2-D Gaussian's 95 % radius is sqrt(-2 ln 0.05) sigma: 2.45 rounds it.
    assert s44.HORIZONTAL_95_FACTOR == pytest.approx(np.sqrt(-2.0 * np.log(0.05)), abs=3e-3)


def test_order_met_picks_the_strictest_order_met():
    depth = np.array([30.0, 30.0, 30.0, 30.0, 100.0, 100.0, 100.0, np.nan])
    # 1.96 sigma against TVU(30) = 0.336 (special), 0.634 (1a), 1.215 (2).
    sigma = np.array([0.1, 0.3, 0.6, 0.7, 0.1, 0.1, 0.1, 0.1])
    # 2.45 sqrt(lambda_max) against THU(30) = 2 / 6.5 / 23; THU(100) = 2 / 10 / 30.
    h_sigma = np.array([0.5, 0.5, 0.5, 0.5, 1.0, 5.0, 13.0, 0.5])
    cov = h_sigma[:, None, None] ** 2 * np.eye(2)
    got = s44.order_met(depth, sigma, cov)
    assert got.tolist() == ["special", "1a", "2", "none", "1a", "2", "none", "none"]


def test_order_met_4th_edition_variant_differs_only_in_order_2_thu():
    # 100 m deep, 95 % horizontal 2.45 * 11 = 26.95 m: within 20 + 10 % d = 30 m
    # (6th edition) but not within 20 + 5 % d = 25 m (4th edition, the seed's figure).
    cov = np.eye(2) * 11.0**2
    assert s44.order_met(100.0, 0.5, cov).tolist() == ["2"]
    assert s44.order_met(100.0, 0.5, cov, orders=("special", "1a", "2-ed4")).tolist() == ["none"]


def test_order_met_exact_boundary_is_met():
    # 1.96 sigma == TVU exactly (special at d = 0 is 0.25 m).
    sigma = 0.25 / 1.96
    cov = np.eye(2) * (2.0 / 2.45) ** 2
    assert s44.order_met(0.0, sigma, cov).tolist() == ["special"]
