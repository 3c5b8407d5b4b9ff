"""IHO S-44 survey orders: the uncertainty limits a bathymetric chart is checked against.

The International Hydrographic Organization's *Standards for Hydrographic
Surveys* (S-44, 6th edition, 2020) give, at 95 % confidence, a total
vertical uncertainty TVU(d) = √(a² + (b·d)²) and a total horizontal
uncertainty THU(d) = c + f·d for each survey order (d: depth in m). This
module holds those numbers, turns 1σ uncertainties into 95 % ones (1.96σ
for the 1-D vertical error; 2.45·√λ_max of the 2×2 horizontal covariance,
a conservative radius, see :func:`horizontal_95_m`) and says which order a
sounding or a chart cell meets. The seed paper quotes the 4th edition's
Order 2 THU (20 m + 5 % of depth); it is kept as the named variant
``"2-ed4"``. Computing the uncertainties themselves is
:mod:`graphslam.backend.chart`'s business.

Examples
--------
>>> round(float(tvu_m("1a", 100.0)), 4)
1.3928
>>> float(thu_m("2", 100.0)), float(thu_m("2-ed4", 100.0))
(30.0, 25.0)
>>> order_met(100.0, 0.5, [[4.0, 0.0], [0.0, 1.0]]).tolist()
['1a']
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

#: 95 % two-sided quantile of a 1-D Gaussian (TVU = 1.96 σ_vertical).
VERTICAL_95_FACTOR = 1.96
#: 95 % radius of a circular 2-D Gaussian, √(−2 ln 0.05) = 2.4477 (S-44 rounds to 2.45).
HORIZONTAL_95_FACTOR = 2.45

#: Label of a sounding or cell that meets none of the orders asked about.
NOT_MET = "none"


@dataclass(frozen=True, kw_only=True)
class SurveyOrder:
    """One S-44 order's limits at 95 % confidence.

    Attributes
    ----------
    name : str
        Label ("special", "1a", ...).
    tvu_a_m : float
        Depth-independent part a of TVU (m).
    tvu_b : float
        Depth-dependent factor b of TVU (dimensionless).
    thu_constant_m : float
        Constant part of THU (m).
    thu_fraction_of_depth : float
        Depth-proportional part of THU (fraction of d).
    edition : int
        S-44 edition the figures come from.
    """

    name: str
    tvu_a_m: float
    tvu_b: float
    thu_constant_m: float
    thu_fraction_of_depth: float
    edition: int = 6

    def tvu_m(self, depth_m) -> np.ndarray:
        """Maximum allowable TVU (m, 95 %) at depth d: √(a² + (b d)²)."""
        d = np.asarray(depth_m, dtype=float)
        return np.sqrt(self.tvu_a_m**2 + (self.tvu_b * d) ** 2)

    def thu_m(self, depth_m) -> np.ndarray:
        """Maximum allowable THU (m, 95 %) at depth d: c + f d."""
        d = np.asarray(depth_m, dtype=float)
        return self.thu_constant_m + self.thu_fraction_of_depth * d


#: The orders by name. 6th edition (2020) unless the name says otherwise; 1a
#: and 1b share their numbers (they differ in the feature-detection
#: requirement, which a chart of soundings cannot check). "exclusive" is the
#: 6th edition's new strictest order; "2-ed4" the 4th edition's Order 2 that
#: the seed quotes.
ORDERS: dict[str, SurveyOrder] = {
    o.name: o
    for o in (
        SurveyOrder(
            name="exclusive",
            tvu_a_m=0.15,
            tvu_b=0.0075,
            thu_constant_m=1.0,
            thu_fraction_of_depth=0.0,
        ),
        SurveyOrder(
            name="special",
            tvu_a_m=0.25,
            tvu_b=0.0075,
            thu_constant_m=2.0,
            thu_fraction_of_depth=0.0,
        ),
        SurveyOrder(
            name="1a", tvu_a_m=0.5, tvu_b=0.013, thu_constant_m=5.0, thu_fraction_of_depth=0.05
        ),
        SurveyOrder(
            name="1b", tvu_a_m=0.5, tvu_b=0.013, thu_constant_m=5.0, thu_fraction_of_depth=0.05
        ),
        SurveyOrder(
            name="2", tvu_a_m=1.0, tvu_b=0.023, thu_constant_m=20.0, thu_fraction_of_depth=0.10
        ),
        SurveyOrder(
            name="2-ed4",
            tvu_a_m=1.0,
            tvu_b=0.023,
            thu_constant_m=20.0,
            thu_fraction_of_depth=0.05,
            edition=4,
        ),
    )
}

#: What :func:`order_met` checks by default, strictest first (6th edition).
DEFAULT_ORDERS: tuple[str, ...] = ("special", "1a", "2")


def survey_order(order: str | SurveyOrder) -> SurveyOrder:
    """The :class:`SurveyOrder` of a name (or the order itself).

    Raises
    ------
    ValueError
        For an unknown name; the message lists the known ones.
    """
    if isinstance(order, SurveyOrder):
        return order
    try:
        return ORDERS[str(order)]
    except KeyError:
        raise ValueError(
            f"order = {order!r} is not an S-44 order; known: {', '.join(ORDERS)}"
        ) from None


def tvu_m(order: str | SurveyOrder, depth_m) -> np.ndarray:
    """Maximum allowable total vertical uncertainty (m, 95 %) of an order at depth (m).

    >>> round(float(tvu_m("special", 40.0)), 4)
    0.3905
    """
    return survey_order(order).tvu_m(depth_m)


def thu_m(order: str | SurveyOrder, depth_m) -> np.ndarray:
    """Maximum allowable total horizontal uncertainty (m, 95 %) of an order at depth (m).

    >>> float(thu_m("1a", 200.0))
    15.0
    """
    return survey_order(order).thu_m(depth_m)


def vertical_95_m(sigma_vertical_m) -> np.ndarray:
    """95 % vertical uncertainty (m) from a 1σ: 1.96 σ."""
    return VERTICAL_95_FACTOR * np.asarray(sigma_vertical_m, dtype=float)


def horizontal_95_m(horizontal_cov_m2) -> np.ndarray:
    """Conservative 95 % horizontal uncertainty radius (m) from a 2×2 covariance.

    2.45 √λ_max, λ_max the largest eigenvalue of the (east, north)
    covariance: the 95 % radius of a circular Gaussian whose σ is the
    error ellipse's semi-major axis. That circle contains the true error
    ellipse, so the probability inside it is at least 95 % (exactly 95 %
    for a circular error); S-44 asks for the 95 % radius without
    prescribing how to reduce an ellipse to it.

    Parameters
    ----------
    horizontal_cov_m2 : array_like, shape (..., 2, 2)
        Symmetric covariances (m²); NaN entries give NaN.

    Returns
    -------
    ndarray, shape (...)
    """
    cov = np.asarray(horizontal_cov_m2, dtype=float)
    if cov.shape[-2:] != (2, 2):
        raise ValueError(f"horizontal_cov_m2 has shape {cov.shape}, expected (..., 2, 2)")
    a, b, c = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    # Closed-form largest eigenvalue of a symmetric 2x2 (NaN-transparent, unlike eigvalsh).
    lam_max = 0.5 * (a + c) + np.sqrt((0.5 * (a - c)) ** 2 + b * b)
    return HORIZONTAL_95_FACTOR * np.sqrt(np.maximum(lam_max, 0.0))


def order_met(
    depth_m,
    sigma_vertical_m,
    horizontal_cov_m2,
    *,
    orders: tuple[str, ...] = DEFAULT_ORDERS,
) -> np.ndarray:
    """The strictest S-44 order each sounding or cell meets, at 95 % confidence.

    An order is met when 1.96 σ_vertical <= TVU(d) and
    2.45 √λ_max(horizontal cov) <= THU(d) (:func:`horizontal_95_m`).
    Non-finite inputs meet nothing.

    Parameters
    ----------
    depth_m : array_like, shape (n,) or scalar
        Depth d (m, positive down).
    sigma_vertical_m : array_like, broadcast with depth_m
        1σ vertical uncertainty (m).
    horizontal_cov_m2 : array_like, shape (n, 2, 2) or (2, 2)
        Horizontal (east, north) covariance (m²).
    orders : tuple of str, default ("special", "1a", "2")
        Orders to check, strictest first; the first met is reported. Pass
        e.g. ``("special", "1a", "2-ed4")`` for the seed's 4th-edition Order 2.

    Returns
    -------
    ndarray of str, shape (n,)
        The order's name, or ``"none"``. Order 1a/1b is labelled "1a".

    Examples
    --------
    >>> order_met([30.0, 30.0, 30.0], [0.1, 0.3, 2.0], [[0.25, 0.0], [0.0, 0.25]]).tolist()
    ['special', '1a', 'none']
    """
    checked = [survey_order(o) for o in orders]
    depth = np.atleast_1d(np.asarray(depth_m, dtype=float))
    sigma_v = np.atleast_1d(np.asarray(sigma_vertical_m, dtype=float))
    h95 = np.atleast_1d(horizontal_95_m(horizontal_cov_m2))
    depth, sigma_v, h95 = np.broadcast_arrays(depth, sigma_v, h95)
    v95 = vertical_95_m(sigma_v)
    width = max([len(NOT_MET), *(len(o.name) for o in checked)])
    out = np.full(depth.shape, NOT_MET, dtype=f"<U{width}")
    open_ = np.isfinite(depth) & np.isfinite(v95) & np.isfinite(h95)
    for o in checked:
        with np.errstate(invalid="ignore"):
            meets = open_ & (v95 <= o.tvu_m(depth)) & (h95 <= o.thu_m(depth))
        out[meets] = o.name
        open_ &= ~meets
    return out


#: Fraction of soundings whose error must lie within an order's limits (S-44: 95 %).
CONFIDENCE = 0.95


def orders_met_by_errors(scores, orders: tuple[str, ...] = DEFAULT_ORDERS) -> dict:
    """Which orders a chart's soundings actually meet, from their errors against truth.

    ``scores`` holds, per order, the fraction of soundings whose vertical
    and horizontal errors lie within its TVU and THU
    (``chart_fraction_within_tvu_<order>``, ``chart_fraction_within_thu_<order>``,
    as :func:`graphslam.backend.chart.chart_error_summary` reports them). An
    order is met when both fractions reach :data:`CONFIDENCE`. Returns
    ``s44_met_<order>`` (1.0, 0.0, or NaN without the fractions) and
    ``s44_order_met``, the strictest order met (or ``"none"``).

    >>> f = "chart_fraction_within_"
    >>> orders_met_by_errors({f + "tvu_2": 0.97, f + "thu_2": 1.0, f + "tvu_1a": 0.9,
    ...                       f + "thu_1a": 1.0})
    {'s44_met_2': 1.0, 's44_met_1a': 0.0, 's44_met_special': nan, 's44_order_met': '2'}
    """
    out: dict = {}
    strictest = NOT_MET
    for order in reversed(orders):
        tvu = scores.get(f"chart_fraction_within_tvu_{order}", math.nan)
        thu = scores.get(f"chart_fraction_within_thu_{order}", math.nan)
        if not (math.isfinite(tvu) and math.isfinite(thu)):
            out[f"s44_met_{order}"] = math.nan
            continue
        met = tvu >= CONFIDENCE and thu >= CONFIDENCE
        out[f"s44_met_{order}"] = float(met)
        if met:
            strictest = order
    out["s44_order_met"] = strictest
    return out
