"""Units and angle conventions, defined once for the whole project (``scenarios`` included).

Frames (DESIGN.md): x east, y north, z down (m); heading from north,
clockwise; elevation positive up; bearing relative to the heading. Angle
differences (bearings, residuals) wrap to (-π, π]; headings to [0, 2π).

>>> round(float(wrap_pi(3 * math.pi / 2)), 12), wrap_pi_float(-math.pi) == math.pi
(-1.570796326795, True)
>>> float(wrap_heading(-0.5 * math.pi)) == 1.5 * math.pi
True
"""

from __future__ import annotations

import math

import numpy as np

NAUTICAL_MILE_M = 1852.0
TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad) -> np.ndarray:
    """Angle(s) wrapped to (-π, π] rad (bearings and angle differences)."""
    a = np.asarray(angle_rad, dtype=float)
    return np.pi - np.mod(np.pi - a, TWO_PI)


def wrap_pi_float(angle_rad: float) -> float:
    """:func:`wrap_pi` of one float in plain arithmetic (a factor's hot path: no numpy)."""
    return math.pi - (math.pi - angle_rad) % TWO_PI


def wrap_heading(angle_rad) -> np.ndarray:
    """Angle(s) wrapped to [0, 2π) rad (headings)."""
    a = np.mod(np.asarray(angle_rad, dtype=float), TWO_PI)
    # mod of a tiny negative number rounds up to exactly 2π.
    return np.where(a >= TWO_PI, 0.0, a)
