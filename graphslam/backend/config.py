"""The smoother's configuration: one frozen dataclass that checks itself.

:class:`SmootherConfig` documents every option with its default and raises
``ValueError`` naming the field and value where it is made (a study file,
``--config``, a notebook). The graph builder (:mod:`graphslam.backend.builder`),
the online and batch solvers read it; the baselines share its SSP model,
fix and association settings (``graphslam.baselines.contract.SHARED_FIELDS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from graphslam.backend.association import (
    ConfirmationRule,
)
from graphslam.validation import check_config

# iSAM2 relinearizes a variable when a component of its update exceeds these
# (SmootherConfig.relinearize_threshold): positions, contacts and seabed depth in m
# (seabed slopes: that depth over half a patch), EOF coefficients in m/s, and the
# INS bias, which only linear factors touch, effectively never. An acoustic factor
# linearized δ away from the estimate errs by about δ²/2r in range (5 mm for 1 m
# at 100 m, 0.03 σ of the two-way time); every update moves the whole track a
# little, so a tighter pose threshold relinearizes more poses each ping the longer
# the mission (0.2 m: 40 variables per update at ping 50, 180 at ping 350).
RELINEARIZE_THRESHOLDS = (("x", 1.0), ("l", 0.5), ("s", 0.2), ("a", 0.05), ("b", 1.0))


@dataclass(frozen=True, kw_only=True)
class SmootherConfig:
    """Options of the factor-graph smoother (defaults in brackets).

    Parameters
    ----------
    eof_group : str or None
        Historical-cast group to build the EOF basis from [None: the group
        of the cast nearest to the start position, "watch" casts excluded].
    n_eof_modes : int or None
        EOF modes kept, at most n_casts - 1 [None: all n_casts - 1; the
        prior from each mode's singular value keeps weak ones small].
    representation_error : bool
        Add the EOF basis' representation error (its leave-one-out misfit
        of the historical casts, :attr:`EOFBasis.residual_cov_m2s2`) to the
        velocimeter's noise at the array depth and, propagated through the
        eigenray, to each acoustic factor's noise [True]. Without it a
        velocimeter of 0.02 m/s forces the truncated model through c(z_k)
        and distorts the rest of the column.
    eof_epoch_pings : int or None
        Start a new SSP epoch every this many pings, tied to the previous
        one by a random walk [None: one epoch for the whole log]. Where the
        water changes along the track one profile cannot follow it: on
        seed-4.2-eof (the true c(55 m) moves 1.9 m/s in 10 min) a single
        epoch leaves EOF mode 1 3.8σ off, 100-ping epochs bring every mode
        within 2σ (``tests/test_acceptance.py``). Not the default: on the
        seed-5.2 loop 100-ping epochs made the SSP worse on two of three
        seeds (1.2 → 4.3 and 1.2 → 1.7 m/s; 4.3 → 3.5 on the third).
    eof_walk_sigma_mps : float
        1σ change of each coefficient between epochs (m/s) [0.5].
    eof_crossing : bool
        With ``eof_group`` None: start a new epoch with the local group's EOF
        basis where the dead-reckoned track enters another historical-cast
        group's area (the nearest cast's group changes) [True];
        docs/eof_crossing.md.
    eof_crossing_sigma_mps : float
        1σ of each new-basis coefficient about the old profile carried over
        at a crossing (m/s) [2.0]; the new group's own prior applies too.
    fixed_profile : bool
        Do not estimate the SSP: use the basis mean as a known profile [False].
    use_velocimeter : bool
        Add the sound velocimeter factors [True].
    huber_k : float or None
        Huber threshold of the acoustic factors in σ [3.0]; None: Gaussian.
    initial_bias_sigma_mps : float
        Prior 1σ of β at the first ping (m/s) [0.05].
    fix_resets_bias : bool
        A NAV fix resets the INS: tight prior β = 0 at that ping [True].
    fix_window_s : float
        A fix belongs to a ping within this time (s) [1.0].
    relinearize_threshold : float or tuple of (str, float)
        iSAM2 relinearizes a variable when a component of its update exceeds
        this: one number for every component of every variable (GTSAM's own
        form), or per variable kind, ``(("x", 0.2), ...)`` by the key letters
        of :mod:`graphslam.factors.keys` in their units (seabed slopes: the depth
        threshold over half a patch) [:data:`RELINEARIZE_THRESHOLDS`: 1 m
        for positions, 0.5 m for contacts]. The uniform 0.01 of earlier
        versions relinearized nearly every acoustic factor at every ping;
        0.2 m for positions and contacts still let the count grow with the
        mission.
    factorization : str
        iSAM2 factorization, "QR" (robust to ill-conditioning) or "CHOLESKY" ["QR"].
    batch_iterations : int
        Most linearizations of the batch smoother's Levenberg-Marquardt [10].
    optimizer : str
        "gauss-newton" or "dogleg" (iSAM2 with a trust region, which
        evaluates the error of the whole graph at every update, so its
        latency grows with the mission) ["gauss-newton"].
    contact_prior_sigma_m : float
        A weak prior (1σ, m) on each new contact around its first inversion
        [300]: it keeps the system determinate while a contact's factors are
        inactive (no eigenray at the current estimate).
    fixed_lag_s : float or None
        Online only: keep poses and biases of the last ``fixed_lag_s``
        seconds in the smoother and marginalize older ones
        (``IncrementalFixedLagSmoother``) for bounded latency on long
        missions; contacts and seabed patches stay while they are observed
        within the lag, the current SSP epoch always [None: full iSAM2]. A
        contact detected again after its variable left starts again as a
        new variable (``GraphBuilder.retire``): the revisit does not close
        the loop, which takes the full smoother.
    associate : bool
        Associate detections without a track id to contacts (gating) and
        start new contacts from repeated unassociated detections [True];
        False: skip them.
    association_sigma_m, tentative_radius_m, confirm_hits, confirm_window_pings
        Gate spread of a contact's position (m) [15]; how close (m) two
        inversions must fall to be one tentative contact [40]; detections that
        confirm it [3] within this many pings [3]. With 2, pairs of false
        alarms (0.5 per ping in the seed's scenarios) started spurious
        contacts whose later false-alarm associations dragged the track: on
        one seed-5.2-revisit log the bias estimate jumped 0.7 m/s and the
        final error reached 137 m (1.6 m RMSE and 9.4 m final with 3).
    marginals : bool
        Compute marginal covariances of every variable [True].
    contact_init_delay_pings : int
        A new contact waits this many pings before it is placed by inverting
        its latest detection with the SSP estimate of then [2]: the seabed
        factors of the first pings have corrected the historical profile by
        then, and a contact placed with the wrong profile can sit on the
        wrong ray family (a near-surface point for a refracted arrival) from
        which the solver does not return. 0: place it at once.
    contact_on_seabed_sigma_m : float or None
        Contacts are bottom objects: a factor ties each to the seabed plane
        of its patch with this 1σ (m; object height, roughness, and the
        plane's misfit at the contact) and a new contact starts on the
        seabed estimate [10.0]. None: contacts anywhere
        in the water column, placed by inversion alone.
    seabed : bool
        Add the seabed factors (:mod:`graphslam.factors.seabed`): each ping's FLS
        bottom returns must lie on the local seabed plane, estimated per
        patch [True]. They make the SSP observable from the bottom itself
        (a wrong profile bends the inverted seabed).
    seabed_patch_m : float
        Side of the square seabed patches, each its own plane (m) [3000];
        the grid of patches is centred on the first ping's fan.
    seabed_roughness_m : float
        1σ of the seabed about its patch plane (m) [10.0]: five times the
        simulated worlds' 2 m RMS, because that roughness is correlated over
        hundreds of metres and consecutive fans see it again (counted as
        white, it makes the SSP and the contacts' σ optimistic). Contact
        ANEES over 20 seeds of sab-transit-segment, interval [0.82, 1.20]:
        1.01 with 10 m, 1.42 with 6 m (position ANEES 0.70 with either);
        over seeds 41, 1-5 of seed-4.1: 1.15 with 10 m, 1.98 with 6 m,
        interval [0.46, 1.75] (``benchmarks/consistency_mc.py [--scenario
        ...] --config '{"seabed_roughness_m": 6}'``).
    seabed_returns_per_ping : int
        Bottom returns used per ping, spread evenly over the fan [32].
    seabed_every_pings : int
        Use the fan of every n-th ping [2]: consecutive fans see nearly the
        same seabed, whose roughness is correlated over hundreds of metres.
    """

    eof_group: str | None = None
    n_eof_modes: int | None = None
    representation_error: bool = True
    eof_epoch_pings: int | None = None
    eof_walk_sigma_mps: float = 0.5
    eof_crossing: bool = True
    eof_crossing_sigma_mps: float = 2.0
    fixed_profile: bool = False
    use_velocimeter: bool = True
    huber_k: float | None = 3.0
    initial_bias_sigma_mps: float = 0.05
    fix_resets_bias: bool = True
    fix_window_s: float = 1.0
    relinearize_threshold: float | tuple[tuple[str, float], ...] = RELINEARIZE_THRESHOLDS
    factorization: str = "QR"
    batch_iterations: int = 10
    marginals: bool = True
    optimizer: str = "gauss-newton"
    contact_prior_sigma_m: float = 300.0
    fixed_lag_s: float | None = None
    associate: bool = True
    association_sigma_m: float = 15.0
    tentative_radius_m: float = ConfirmationRule.radius_m
    confirm_hits: int = ConfirmationRule.hits
    confirm_window_pings: int = ConfirmationRule.window_pings
    contact_init_delay_pings: int = 2
    contact_on_seabed_sigma_m: float | None = 10.0
    seabed: bool = True
    seabed_patch_m: float = 3000.0
    seabed_roughness_m: float = 10.0
    seabed_returns_per_ping: int = 32
    seabed_every_pings: int = 2

    def __post_init__(self) -> None:
        # Checked where it is made (a study file, --config, a notebook): ValueError
        # naming the field and value.
        check_config(
            self,
            positive=(
                "eof_walk_sigma_mps",
                "eof_crossing_sigma_mps",
                "initial_bias_sigma_mps",
                "fix_window_s",
                "contact_prior_sigma_m",
                "association_sigma_m",
                "tentative_radius_m",
                "huber_k",
                "fixed_lag_s",
                "contact_on_seabed_sigma_m",
                "seabed_patch_m",
                "seabed_roughness_m",
            ),
            integer_min={
                "n_eof_modes": 1,
                "confirm_hits": 1,
                "confirm_window_pings": 1,
                "eof_epoch_pings": 1,
                "batch_iterations": 1,
                "contact_init_delay_pings": 0,
                "seabed_returns_per_ping": 3,
                "seabed_every_pings": 1,
            },
        )
        name = type(self).__name__
        _check_thresholds(name, self.relinearize_threshold)
        if self.factorization not in ("QR", "CHOLESKY"):
            raise ValueError(f"{name}.factorization = {self.factorization!r}: 'QR' or 'CHOLESKY'")
        if self.optimizer not in ("dogleg", "gauss-newton"):
            raise ValueError(f"{name}.optimizer = {self.optimizer!r}: 'dogleg' or 'gauss-newton'")
        if self.eof_group is not None and not isinstance(self.eof_group, str):
            raise ValueError(f"{name}.eof_group = {self.eof_group!r}: a group name or None")


def _check_thresholds(name: str, spec) -> None:
    where = f"{name}.relinearize_threshold = {spec!r}"
    if isinstance(spec, int | float) and not isinstance(spec, bool):
        if not (math.isfinite(spec) and spec > 0):
            raise ValueError(f"{where} must be a finite number > 0")
        return
    kinds = tuple(dict(RELINEARIZE_THRESHOLDS))
    try:
        by_kind = dict(spec)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where}: a number, or (key letter, threshold) pairs for {', '.join(kinds)}"
        ) from None
    if sorted(by_kind) != sorted(kinds):
        raise ValueError(f"{where}: needs exactly the key letters {', '.join(kinds)}")
    for kind, value in by_kind.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{where}: '{kind}' must be a finite number > 0, got {value!r}")
