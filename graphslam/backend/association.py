"""Data association shared by every estimator: the gate, tentative contacts, their confirmation.

Detections without the sonar's track id (``detection_id`` −1, false alarms
among them) are associated the same way by the smoother
(:class:`graphslam.backend.graph.GraphBuilder`), the ABE EKF, the IMM and
FastSLAM:

- **Gate.** A detection joins the known contact of smallest innovation
  distance d² = νᵀ S⁻¹ ν when d² < :data:`GATE_CHI2` (the 99 % quantile of
  χ² with 3 degrees of freedom: τ, θ, φ). S is each estimator's own (the
  smoother's contact spread ``association_sigma_m``, a filter's state
  covariance).
- **Tentative contacts.** An unassociated detection is inverted to a point;
  a point within ``radius_m`` (horizontally) of a tentative contact extends
  it (the tentative point becomes the mean of the two), otherwise it starts
  one. A tentative contact with ``hits`` detections, none more than
  ``window_pings`` after the one before, is confirmed: it becomes a contact
  with an id from :data:`NEW_CONTACT_ID` up. Tentatives with no hit for
  more than ``window_pings`` pings are forgotten: false alarms rarely repeat
  at one place, so they die here.
- **Re-acquisition.** A contact no detection has joined for more than
  ``reacquire_after_pings`` pings is *stale*: a detection that gates to it
  is held (:class:`Reacquisitions`), and the contact takes it back only
  when detections of ``hits`` distinct pings, none more than
  ``window_pings`` after the one before, have gated to it. A lone false
  alarm inside the gate of a contact last seen long before (its gate
  evaluated at a track that has drifted since) would otherwise close a
  false loop and bend the track to it.

How each estimator starts and updates a confirmed contact is its own
business; which detections make one is decided here, once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from graphslam.acoustics.model import predict_arrival
from graphslam.units import wrap_pi
from graphslam.validation import check_config, check_flags

# chi2(3) 99 % quantile: the innovation gate of every estimator.
GATE_PROBABILITY = 0.99
GATE_CHI2 = float(chi2.ppf(GATE_PROBABILITY, 3))
# Ids of contacts started by association (the sonar's own ids lie below).
NEW_CONTACT_ID = 1_000_000


def predict_known(ssp, sonar_m, arrival, contacts_m):
    """The arrival predicted from each known contact, on the arrival's branch.

    Parameters
    ----------
    ssp : SoundSpeedProfile
        The estimator's current profile.
    sonar_m : array_like, shape (3,)
        Vehicle reference position (east, north, depth); the arrival's
        offsets place the sonar at transmit and receive.
    arrival : FlsArrival
        The detection (its elevation and time pick the eigenray branch).
    contacts_m : ndarray, shape (n, 3)
        Known contacts' estimates.

    Returns
    -------
    prediction : FlsPrediction
        :func:`graphslam.acoustics.model.predict_arrival` (its Jacobians
        give each estimator its innovation covariance).
    innovation : ndarray, shape (n, 3)
        Measured minus predicted (τ, θ, φ), the bearing wrapped; NaN rows
        where the contact has no eigenray.
    """
    # The model's prediction (both legs for a moving sonar), depths clipped to the profile.
    pred = predict_arrival(ssp, arrival, sonar_m, contacts_m)
    meas = np.array([arrival.two_way_time_s, arrival.elevation_rad, arrival.bearing_rad])
    nu = meas[None, :] - pred.measurement()
    nu[:, 2] = wrap_pi(nu[:, 2])
    nu[~np.all(np.isfinite(nu), axis=1)] = np.nan
    return pred, nu


def in_reach(ssp, sonar_m, arrival, contacts_m, spread_m: float) -> np.ndarray:
    """Which contacts could pass the gate at all: a cheap test before any ray tracing.

    Every leg of an eigenray is at least as long as the horizontal distance
    d from the sonar (less the transmit-to-receive motion and lever arms,
    10 m allowed) and no faster than the profile's fastest speed c_max, so a
    contact with d > c_max (τ + 5 σ_τ) / 2 + 5 ``spread_m`` + 10 m has a
    predicted two-way time more than the gate's 3.4 σ too long (σ of the
    time and of the contact spread, as :func:`nearest_in_gate`'s S has
    them; c_min/c_max > 0.67). Returns a boolean mask over ``contacts_m``.
    """
    c_max = float(np.max(ssp.speed_mps))
    reach = 0.5 * c_max * (arrival.two_way_time_s + 5.0 * arrival.sigma_time_s)
    reach += 5.0 * float(spread_m) + 10.0
    d = np.hypot(contacts_m[:, 0] - sonar_m[0], contacts_m[:, 1] - sonar_m[1])
    return d <= reach


def nearest_in_gate(ids, innovation, covariance):
    """The id of smallest innovation distance d² = νᵀ S⁻¹ ν inside the gate, or None.

    ``innovation`` (n, 3) from :func:`predict_known` (NaN rows skipped),
    ``covariance`` (n, 3, 3) the estimator's S of each.
    """
    best, best_d2 = None, GATE_CHI2
    for cid, nu, cov in zip(ids, innovation, covariance, strict=True):
        if not np.all(np.isfinite(nu)):
            continue
        d2 = float(nu @ np.linalg.solve(cov, nu))
        if d2 < best_d2:
            best, best_d2 = cid, d2
    return best


@dataclass(frozen=True, kw_only=True)
class AssociationConfig:
    """How detections without a track id are associated, shared by every estimator.

    Parameters (defaults in brackets)
    ----------
    enabled : bool
        Associate detections without a track id to contacts (gating) and
        start new contacts from repeated unassociated detections [True];
        False: leave them out.
    radius_m : float
        How close (m, horizontally) two inversions must fall to be one
        tentative contact [40].
    hits : int
        Detections that confirm it [3]. With 2, pairs of false alarms (0.5
        per ping in the seed's scenarios) started spurious contacts whose
        later false-alarm associations dragged the track (one
        seed-5.2-revisit log: the bias estimate jumped 0.7 m/s and the final
        error reached 137 m; 1.6 m RMSE and 9.4 m final with 3).
    window_pings : int
        Most pings between consecutive hits of one tentative contact, or of
        one re-acquisition [3].
    reacquire_after_pings : int or None
        A contact no detection has joined for more than this many pings is
        re-acquired by the confirmation rule (``hits`` within
        ``window_pings``; :class:`Reacquisitions`) instead of by one
        detection in its gate [10]; None: any detection in the gate joins.
        One false alarm joining a false-alarm contact from 990 pings before
        ended a seed-5.2-revisit batch 245 m off (seed 17; 9 m with the rule).
    """

    enabled: bool = True
    radius_m: float = 40.0
    hits: int = 3
    window_pings: int = 3
    reacquire_after_pings: int | None = 10

    def __post_init__(self) -> None:
        check_config(self, positive=("radius_m",), integer_min={"hits": 1, "window_pings": 1})
        if self.reacquire_after_pings is not None:
            check_config(self, integer_min={"reacquire_after_pings": 1})
        check_flags(self, "enabled")


@dataclass(eq=False)
class Tentative:
    """A tentative contact: its point and the detections (``(ping, payload)``) that made it."""

    point_m: np.ndarray
    hits: list = field(default_factory=list)
    last_ping: int = 0


@dataclass
class TentativeContacts:
    """Unassociated detections waiting for confirmation (:class:`AssociationConfig`).

    >>> t = TentativeContacts(AssociationConfig(hits=2))
    >>> t.hit(0, np.array([0.0, 0.0, 50.0]), "a") is None
    True
    >>> confirmed = t.hit(1, np.array([10.0, 0.0, 52.0]), "b")
    >>> confirmed.point_m.tolist(), [p for _, p in confirmed.hits], len(t.items)
    ([5.0, 0.0, 51.0], ['a', 'b'], 0)
    """

    rule: AssociationConfig = field(default_factory=AssociationConfig)
    items: list[Tentative] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.items)

    def forget_before(self, k: int) -> None:
        """Drop the hits of pings before ``k`` (and tentatives left with none)."""
        for t in self.items:
            t.hits = [hit for hit in t.hits if hit[0] >= k]
        self.items = [t for t in self.items if t.hits]

    def hit(self, k: int, point_m, payload=None) -> Tentative | None:
        """Record the inversion of a detection at ping ``k``; the tentative it confirms, if any.

        ``point_m`` is absolute (east, north, depth); ``payload`` is kept with
        the hit (the smoother stores the detection itself).
        """
        rule = self.rule
        point_m = np.asarray(point_m, dtype=float)
        self.items = [t for t in self.items if k - t.last_ping <= rule.window_pings]
        for t in self.items:
            if np.linalg.norm(t.point_m[:2] - point_m[:2]) < rule.radius_m:
                t.hits.append((k, payload))
                t.point_m = 0.5 * (t.point_m + point_m)
                t.last_ping = k
                if len(t.hits) >= rule.hits:
                    self.items = [u for u in self.items if u is not t]
                    return t
                return None
        self.items.append(Tentative(point_m=point_m, hits=[(k, payload)], last_ping=k))
        return None


@dataclass
class Reacquisitions:
    """When each contact was last joined, and the detections held for stale ones.

    Each estimator calls :meth:`seen` whenever a detection joins a contact
    and asks :meth:`stale` before it lets a gated detection join; a stale
    contact's detections go to :meth:`hold`, which returns them all once
    they confirm it (``hits`` distinct pings, none more than
    ``window_pings`` after the one before; :class:`AssociationConfig`).

    >>> r = Reacquisitions(AssociationConfig(hits=2, reacquire_after_pings=5))
    >>> r.seen(7, 0)
    >>> r.stale(7, 5), r.stale(7, 6)
    (False, True)
    >>> r.hold(7, 20, "a") is None, r.hold(7, 21, "b")
    (True, [(20, 'a'), (21, 'b')])
    >>> r.stale(7, 22)
    False
    """

    rule: AssociationConfig = field(default_factory=AssociationConfig)
    last_seen: dict = field(default_factory=dict)
    held: dict = field(default_factory=dict)

    def seen(self, cid: int, k: int) -> None:
        """A detection of ping ``k`` joined contact ``cid``."""
        self.last_seen[cid] = max(k, self.last_seen.get(cid, k))

    def stale(self, cid: int, k: int) -> bool:
        """Whether contact ``cid`` must be re-acquired at ping ``k``."""
        after = self.rule.reacquire_after_pings
        return after is not None and cid in self.last_seen and k - self.last_seen[cid] > after

    def hold(self, cid: int, k: int, payload=None) -> list | None:
        """Hold a detection of ping ``k`` gated to stale contact ``cid``; all the held
        ``(ping, payload)`` once they re-acquire it (the contact is then seen at ``k``),
        else None."""
        hits = self.held.get(cid, [])
        if hits and k - hits[-1][0] > self.rule.window_pings:
            hits = []  # the chain broke: start it again
        hits = [*hits, (k, payload)]
        if len({ping for ping, _ in hits}) < self.rule.hits:
            self.held[cid] = hits
            return None
        self.held.pop(cid, None)
        self.seen(cid, k)
        return hits

    def forget_before(self, k: int) -> None:
        """Drop the held detections of pings before ``k``."""
        for cid in list(self.held):
            self.held[cid] = [hit for hit in self.held[cid] if hit[0] >= k]
            if not self.held[cid]:
                del self.held[cid]
