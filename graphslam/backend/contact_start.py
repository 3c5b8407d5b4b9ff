"""Where a new contact starts: candidate points from its detections' inversions, chosen by fit.

One rule for every estimator — the factor-graph builder
(:class:`graphslam.backend.builder.GraphBuilder`) and the ABE EKF, the IMM
and FastSLAM (:mod:`graphslam.baselines`) — so that a comparison never
turns on where each started a contact. The candidates are the contact's
stored detections inverted with the current SSP estimate (the sonar's own
ray tracing, :func:`graphslam.acoustics.raytrace.invert`), without and,
where the profile reaches the surface, with a surface reflection, and each
of those moved vertically onto a seabed estimate when the caller has one
(a bottom contact lies on the bottom; near a shadow boundary a fraction of
a degree of elevation noise sends the inverted ray to the wrong family,
tens of metres up in the water). The winner is the candidate whose
predicted arrivals fit all the stored detections best, with an eigenray
for each, in the acoustic factor's own model
(:func:`graphslam.acoustics.model.acoustic_error`: the eigenray on the
branch nearest the measurement). When to start (how many pings to wait for
the SSP estimate), what prior to give the new contact and any seabed model
stay with the estimator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from graphslam.acoustics._fastray import invert
from graphslam.acoustics.model import FlsArrival, SspModel, acoustic_error

#: One stored detection: (sonar position (east, north, depth) m at its ping, the arrival).
Hit = tuple[np.ndarray, FlsArrival]


def inversion_candidates(
    model: SspModel,
    coefficients,
    sonar,
    arrival: FlsArrival,
    *,
    seabed_depth: Callable[[np.ndarray], float | None] | None = None,
) -> list[np.ndarray]:
    """Candidate contact positions (east, north, depth; m) from one detection.

    Parameters
    ----------
    model : SspModel
    coefficients : ndarray, shape (k,), or None
        The current EOF coefficient estimate (ignored for a fixed profile).
    sonar : array_like, shape (3,)
        Sonar position (east, north, depth; m) at the detection.
    arrival : FlsArrival
    seabed_depth : callable, optional
        ``seabed_depth(point)``: the current seabed estimate's depth (m)
        under a point, or None where there is none.

    Returns
    -------
    list of ndarray, shape (3,)
        In order: the inversion without reflection, then (if the seabed
        estimate covers it) that point on the seabed, then the same two with
        a surface reflection (only when the profile starts at the surface).
        Inversions that leave the profile are left out; the list may be empty.
    """
    ssp = model.profile(coefficients if model.n_coefficients else None)
    az = arrival.heading_rad + arrival.bearing_rad
    z_s = float(np.clip(sonar[2], ssp.top_m, ssp.bottom_m))
    candidates = []
    for reflect in (False, True) if ssp.top_m == 0.0 else (False,):
        r, z = invert(
            ssp,
            source_depth_m=z_s,
            two_way_time_s=arrival.two_way_time_s,
            elevation_rad=arrival.elevation_rad,
            reflect_surface=reflect,
        )
        if not (np.isfinite(r) and np.isfinite(z)):
            continue
        point = np.array(
            [
                float(sonar[0]) + float(r) * math.sin(az),
                float(sonar[1]) + float(r) * math.cos(az),
                float(z),
            ]
        )
        candidates.append(point)
        bottom = None if seabed_depth is None else seabed_depth(point)
        if bottom is not None:
            candidates.append(np.array([point[0], point[1], float(bottom)]))
    return candidates


def fit_cost(point, hits: Sequence[Hit], model: SspModel, coefficients) -> float:
    """Σ of the squared whitened residuals of ``hits`` at ``point``; inf if one has no eigenray.

    The residual of each hit is :func:`~graphslam.acoustics.model.acoustic_error`
    from its own sonar position, whitened by the arrival's sonar σ.
    """
    cost = 0.0
    for sonar, arrival in hits:
        err, *_, ok = acoustic_error(arrival, model, sonar, point, coefficients)
        if not ok:
            return math.inf
        cost += float(np.sum((err / arrival.noise_sigmas()) ** 2))
    return cost


def start_point(
    model: SspModel,
    coefficients,
    hits: Sequence[Hit],
    *,
    seabed_depth: Callable[[np.ndarray], float | None] | None = None,
    on_seabed: bool = False,
) -> np.ndarray | None:
    """Where a new contact starts, or None when no candidate explains its detections.

    Parameters
    ----------
    model : SspModel
    coefficients : ndarray, shape (k,), or None
        The current EOF coefficient estimate.
    hits : sequence of (sonar (3,), FlsArrival)
        The contact's stored detections, each with the sonar position at its
        ping, oldest first (at least one).
    seabed_depth : callable, optional
        As :func:`inversion_candidates`.
    on_seabed : bool
        Contacts are bottom objects with a seabed model: where the seabed
        estimate covers the latest detection's inversion, start on the
        seabed under it, whatever the fit (a factor will hold it there) [False].

    Returns
    -------
    ndarray, shape (3,), or None
        Of the :func:`inversion_candidates` of every hit (the latest hit's
        first), the one of least :func:`fit_cost` over all hits (the first of
        equals), if one has a finite cost. Inverting only the latest
        detection is not enough where the ray grazes its turning depth: half
        a degree of elevation noise moves that inversion by a hundred metres
        in depth, and an earlier detection's may land near the contact.

    Examples
    --------
    >>> from graphslam.acoustics import SoundSpeedProfile
    >>> model = SspModel.fixed(SoundSpeedProfile(depth_m=[0, 500], speed_mps=[1500, 1500]))
    >>> arrival = FlsArrival(two_way_time_s=2.0, elevation_rad=-math.asin(0.1),
    ...                      bearing_rad=0.0, sigma_time_s=1e-4, sigma_elevation_rad=1e-3,
    ...                      sigma_bearing_rad=1e-3, heading_rad=0.0)
    >>> start_point(model, None, [(np.array([0.0, 0.0, 50.0]), arrival)]).round(3).tolist()
    [0.0, 1492.481, 200.0]
    """
    hits = [(np.asarray(sonar, dtype=float), arrival) for sonar, arrival in hits]
    if not hits:
        raise ValueError("start_point: no detections to start a contact from")
    latest = inversion_candidates(model, coefficients, *hits[-1], seabed_depth=seabed_depth)
    if on_seabed and seabed_depth is not None and len(latest) > 1:
        if seabed_depth(latest[0]) is not None:
            return latest[1]
    candidates = list(latest)
    for sonar, arrival in reversed(hits[:-1]):
        candidates += inversion_candidates(
            model, coefficients, sonar, arrival, seabed_depth=seabed_depth
        )
    best, best_cost = None, math.inf
    for point in candidates:
        cost = fit_cost(point, hits, model, coefficients)
        if cost < best_cost:
            best, best_cost = point, cost
    return best
