"""The smoother's configuration: small frozen parts that check themselves, composed.

:class:`SmootherConfig` holds one part per concern. Three parts are shared
by composition with the baselines (``graphslam.baselines``), so that a
comparison runs on the same models and rules and any difference between
methods is deliberate and visible where a config is made:

- :class:`SspModelConfig` — the EOF group, modes, representation error,
  a fixed profile, the velocimeter;
- :class:`FixConfig` — which NAV fix belongs to which ping, and the β reset;
- :class:`~graphslam.backend.association.AssociationConfig` — association and
  contact confirmation.

Smoother-only parts: :class:`EpochConfig` (SSP epochs along the track),
:class:`Isam2Config`, :class:`BatchConfig`, :class:`SeabedConfig`. Every
part raises ``ValueError`` naming its field and value in ``__post_init__``.

Options given by name — a study file's ``[methods.isam2]`` table, a
benchmark's ``--config``, a notebook — go through
:meth:`SmootherConfig.with_options`, which takes a part's field as
``"part.field"`` (or a nested table) and the flat names of earlier versions
(``seabed_roughness_m``, ``fix_window_s``, …: :data:`FLAT_NAMES`).

>>> cfg = SmootherConfig().with_options({"isam2.factorization": "CHOLESKY"}, seabed_roughness_m=6.0)
>>> cfg.seabed.roughness_m, cfg.isam2.factorization, cfg.fixes.window_s
(6.0, 'CHOLESKY', 600.0)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from graphslam.backend.association import AssociationConfig
from graphslam.validation import check_choice, check_config, check_flags

# iSAM2 relinearizes a variable when a component of its update exceeds these
# (Isam2Config.relinearize_threshold): positions, contacts and seabed depth in m
# (seabed slopes: that depth over half a patch), EOF coefficients in m/s, and the
# INS bias, which only linear factors touch, effectively never. An acoustic factor
# linearized δ away from the estimate errs by about δ²/2r in range (5 mm for 1 m
# at 100 m, 0.03 σ of the two-way time); every update moves the whole track a
# little, so a tighter pose threshold relinearizes more poses each ping the longer
# the mission (0.2 m: 40 variables per update at ping 50, 180 at ping 350).
# The EOF coefficients touch every acoustic, velocimeter and seabed factor of
# their epoch, so each of their relinearizations re-evaluates all of them (the
# seabed factors re-invert their returns by ray tracing): at 0.05 m/s plain
# iSAM2 relinearized them nearly every update, the update time grew with the
# mission and the seed-5.2-revisit run took 47x the batch smoother. These
# factors are close to linear in the coefficients (the eigenray's path, and so
# its Jacobian, moves little for a 2 m/s change), so 2 m/s: on the first 120
# pings of seed-5.2-revisit (seed 1) 133 -> 31 s, 5.4 -> 1.2x batch, with the
# same position, contact depth and SSP errors (benchmarks/bench_online.py).
# The EOF threshold is a sound speed: coefficient k relinearizes when its update
# could move the profile by 2 m/s somewhere on the grid, 2 / max|phi_k(z)|
# (online.relinearization_thresholds; unit-norm modes peak at 0.2-0.35, so 6-10
# in the coefficients).
RELINEARIZE_THRESHOLDS = (("x", 1.0), ("l", 0.5), ("s", 0.2), ("a", 2.0), ("b", 1.0))


@dataclass(frozen=True, kw_only=True)
class SspModelConfig:
    """The sound speed model, shared by every estimator (defaults in brackets).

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
    fixed_profile : bool
        Do not estimate the SSP: use the basis mean as a known profile [False].
    use_velocimeter : bool
        Use the sound velocimeter [True].
    eof_prior : str
        The prior of the EOF coefficients of a new profile, every
        estimator's: "sample", each mode's sample variance over the casts
        (s_k² / (n − 1)); or "loo", that plus the total variance of the
        basis' leave-one-out misfit, trace Σ_r, in every mode ["sample"]. A
        new profile departs from the casts' span by about what a cast left
        out departs from the others', in any direction; n casts' sample
        variance of their weakest modes is far smaller (coefficient σ
        0.03-1.4 on seed-4.1's six casts, whose truth lies 2-9 out there:
        z-scores of 22 RMS in the weakest mode over 12 seeds, about 1 with
        "loo"). Yet the tight prior's shrinkage gave the smaller errors on
        20 seeds of seed-4.1 (docs/accuracy.md, "The EOF prior"), so it
        stays the default until other scenarios say otherwise.
    """

    eof_group: str | None = None
    n_eof_modes: int | None = None
    representation_error: bool = True
    fixed_profile: bool = False
    use_velocimeter: bool = True
    eof_prior: str = "sample"

    def __post_init__(self) -> None:
        check_config(self, integer_min={"n_eof_modes": 1})
        check_flags(self, "representation_error", "fixed_profile", "use_velocimeter")
        check_choice(self, "eof_prior", ("sample", "loo"))
        if self.eof_group is not None and not isinstance(self.eof_group, str):
            raise ValueError(
                f"SspModelConfig.eof_group = {self.eof_group!r}: a group name or None"
            )


@dataclass(frozen=True, kw_only=True)
class FixConfig:
    """NAV fixes, shared by every estimator (defaults in brackets).

    Parameters
    ----------
    window_s : float
        A fix belongs to its nearest ping when within this time (s) [600];
        it is carried to the ping through the INS, its σ grown by the INS
        noise over the interval (graphslam.missionlog.pings), so a surface
        fix taken before the dive still anchors the track. The earliest fix
        always anchors the first ping.
    resets_bias : bool
        A NAV fix resets the INS (the seed's "fix resets β"): β = 0 at that
        ping [True].
    """

    window_s: float = 600.0
    resets_bias: bool = True

    def __post_init__(self) -> None:
        check_config(self, positive=("window_s",))
        check_flags(self, "resets_bias")


@dataclass(frozen=True, kw_only=True)
class EpochConfig:
    """SSP epochs along the track (the smoother's; defaults in brackets).

    Parameters
    ----------
    every_pings : int or None
        Also start a new SSP epoch every this many pings, tied to the
        previous one by a random walk [None: only where ``water_change_mps``
        or a crossing says].
    walk_sigma_mps : float
        1σ change of each coefficient from one epoch to the next (m/s per
        epoch) [0.5]. (The filters' process noise on the coefficients is a
        rate, per √s: ``EkfConfig.eof_walk_mps_per_sqrt_s``.)
    crossing : bool
        With no ``eof_group`` set: start a new epoch with the local group's
        EOF basis where the dead-reckoned track enters another
        historical-cast group's area (the nearest cast's group changes)
        [True]; docs/eof_crossing.md.
    crossing_sigma_mps : float
        1σ of each new-basis coefficient about the old profile carried over
        at a crossing (m/s) [2.0]; the new group's own prior applies too.
    water_change_mps : float or None
        Start a new epoch where the velocimeter says the water changed: its
        reading less the EOF basis' mean profile at the array depth (so a
        change of depth alone does not count), averaged over
        ``water_window_s``, has moved by more than this (m/s) since the
        epoch began (one window into it), and the epoch is at least
        ``min_epoch_s`` long [0.5; None: never]. The velocimeter's own noise
        (about 0.05 m/s) averages to well under it. Where the water changes
        along the track one profile cannot follow it: on seed-4.2-eof (the
        true c(55 m) moves 2 m/s in 10 min) one epoch leaves EOF mode 1 4.5σ
        off, these epochs (3) bring every mode within 2σ
        (``tests/test_acceptance.py``), and over 10 other seeds the SSP RMS
        1.15 → 0.74 m/s; seed-5.2-revisit, 4 seeds: 7-8 epochs, SSP 1.55 →
        1.23 m/s (docs/accuracy.md); seed-4.1 and sab-transit-segment: one
        epoch (0.3 m/s).
    water_window_s : float
        Averaging window of the velocimeter for ``water_change_mps`` (s) [30].
    min_epoch_s : float
        Shortest epoch that ``water_change_mps`` starts (s) [60].
    """

    every_pings: int | None = None
    walk_sigma_mps: float = 0.5
    crossing: bool = True
    crossing_sigma_mps: float = 2.0
    water_change_mps: float | None = 0.5
    water_window_s: float = 30.0
    min_epoch_s: float = 60.0

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "walk_sigma_mps",
                "crossing_sigma_mps",
                "water_change_mps",
                "water_window_s",
                "min_epoch_s",
            ),
            integer_min={"every_pings": 1},
        )
        check_flags(self, "crossing")


@dataclass(frozen=True, kw_only=True)
class Isam2Config:
    """The online solver (defaults in brackets).

    Parameters
    ----------
    relinearize_threshold : float or tuple of (str, float)
        iSAM2 relinearizes a variable when a component of its update exceeds
        this: one number for every component of every variable (GTSAM's own
        form), or per variable kind, ``(("x", 0.2), ...)`` by the key letters
        of :mod:`graphslam.factors.keys` in their units (seabed slopes: the
        depth threshold over half a patch; the EOF coefficients' is the
        sound speed change, m/s, that a coefficient's update may make
        anywhere on its grid) [:data:`RELINEARIZE_THRESHOLDS`: 1 m for
        positions, 0.5 m for contacts, 0.2 m for seabed patches, 2 m/s of
        sound speed for EOF coefficients]. A uniform 0.01 relinearized
        nearly every acoustic factor at every ping; 0.2 m for positions and
        contacts still let the count grow with the mission.
    factorization : str
        "CHOLESKY" or "QR" (slower, more robust to ill-conditioning)
        ["CHOLESKY": on seed-5.2-revisit the whole online run and its p99
        a third shorter than with QR, the same estimate to the printed
        digits; an update Cholesky cannot factor is recovered by a fresh QR
        solver from the same factors, frozen ones as frozen, QR from then
        on (docs/journal.md)].
    optimizer : str
        "gauss-newton" or "dogleg" (iSAM2 with a trust region, which
        evaluates the error of the whole graph at every update, so its
        latency grows with the mission) ["gauss-newton"].
    freeze_after_s : float or None
        The ray-traced factors (acoustic, seabed, velocimeter) of a ping
        older than this (s) are frozen: replaced by the linearization iSAM2
        holds of them then (a LinearContainerFactor), so that relinearizing
        a variable they touch no longer traces their rays again — without
        it every relinearization of the EOF coefficients re-traced every
        factor of the mission. A variable left with only linear factors
        (poses, biases, contacts, seabed patches, a closed epoch's EOF
        coefficients) is then no longer relinearized (noRelinKeys): the
        same solution without re-eliminating every clique that has it in
        its separator. None keeps every factor nonlinear; the fixed lag
        marginalizes instead [60.0].
    refresh_per_update : int
        A frozen factor whose EOF coefficients have moved past their
        relinearization threshold since it was frozen is linearized again
        at the new point, at most this many per update, the farthest
        first: a large change of the profile is spread over the next pings
        instead of one update re-tracing every ray of the mission (0: never)
        [20].
    seabed_freeze_after_s : float or None
        The seabed factors (a ping's bottom returns on a patch) are frozen
        once older than this (s), at most ``freeze_after_s``; 0 freezes each
        at the update after the one that added it, at the linearization it
        was added with. They are linear in the patch plane and nearly so in
        the pose (the plane's slope times a horizontal move), and their
        dependence on the EOF coefficients is kept up to date by the
        refresh, but each evaluation inverts its ~32 returns by ray
        tracing (2-5 ms): live for 60 s, every relinearization of the
        coefficients or of a patch re-inverted the last minute's fans (20-40
        factors, 50-80 ms of the p99 updates on seed-5.2-revisit). The fixed
        lag freezes them too (its window would hold them all live); a frozen
        factor is marginalized with its variables when they leave. None: as
        ``freeze_after_s`` (the fixed lag: never frozen) [0.0: the same
        position, contact depth and SSP errors there to 2 %,
        docs/performance.md].
    refresh_seabed_per_update : int
        At most this many of an update's ``refresh_per_update`` refreshed
        factors are seabed factors, the next stale ones waiting for the
        next update: one costs 2-20 ms (it inverts its returns again),
        an acoustic factor 0.1 ms [2; 1 left the seed-5.2-revisit profile
        1.40 m/s off against 1.25].
    refresh_waits_for_eof : bool
        No refresh in an update that relinearizes the EOF coefficients
        (their step past the threshold, iSAM2's own test before the update):
        that update relinearizes every live factor and re-eliminates most of
        the tree already, the slowest of the run; the stale factors are
        refreshed from the next one on [True].
    ping_keys_last : bool
        Plain iSAM2: the re-eliminated part of the tree is ordered with the
        variables of the ping's own factors last (at the root), the others
        by COLAMD. False: GTSAM's rule, every variable of the update's
        factors last, among them the old poses, contacts and EOF epochs of
        the frozen and refreshed factors swapped in with the ping, which
        then sit at the root and are re-eliminated by later updates [True;
        the same accuracy over 20 seeds of seed-5.2-revisit; the 2-hour
        transit's latency the same on two seeds of three, docs/performance.md].
    """

    relinearize_threshold: float | tuple[tuple[str, float], ...] = RELINEARIZE_THRESHOLDS
    factorization: str = "CHOLESKY"
    optimizer: str = "gauss-newton"
    freeze_after_s: float | None = 60.0
    refresh_per_update: int = 20
    seabed_freeze_after_s: float | None = 0.0
    refresh_seabed_per_update: int = 2
    refresh_waits_for_eof: bool = True
    ping_keys_last: bool = True

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=("freeze_after_s",),
            integer_min={"refresh_per_update": 0, "refresh_seabed_per_update": 0},
        )
        if self.seabed_freeze_after_s is not None:
            check_config(self, non_negative=("seabed_freeze_after_s",))
            if (
                self.freeze_after_s is not None
                and self.seabed_freeze_after_s > self.freeze_after_s
            ):
                raise ValueError(
                    f"Isam2Config.seabed_freeze_after_s = {self.seabed_freeze_after_s!r} "
                    f"must be at most freeze_after_s = {self.freeze_after_s!r}"
                )
        _check_thresholds(type(self).__name__, self.relinearize_threshold)
        check_choice(self, "factorization", ("QR", "CHOLESKY"))
        check_choice(self, "optimizer", ("gauss-newton", "dogleg"))
        check_flags(self, "refresh_waits_for_eof", "ping_keys_last")


@dataclass(frozen=True, kw_only=True)
class BatchConfig:
    """The offline solver (defaults in brackets).

    Parameters
    ----------
    iterations : int
        Most linearizations of the batch smoother's Levenberg-Marquardt [10].
    """

    iterations: int = 10

    def __post_init__(self) -> None:
        check_config(self, integer_min={"iterations": 1})


@dataclass(frozen=True, kw_only=True)
class SeabedConfig:
    """The seabed factors (defaults in brackets).

    Parameters
    ----------
    enabled : bool
        Add the seabed factors (:mod:`graphslam.factors.seabed`): each ping's
        FLS bottom returns must lie on the local seabed plane, estimated per
        patch [True]. They make the SSP observable from the bottom itself (a
        wrong profile bends the inverted seabed).
    patch_m : float
        Side of the square seabed patches, each its own plane (m) [3000];
        the grid of patches is centred on the first ping's fan.
    roughness_m : float
        1σ of the seabed about its patch plane (m) [10.0]: five times the
        simulated worlds' 2 m RMS, because that roughness is correlated over
        hundreds of metres and consecutive fans see it again (counted as
        white, it makes the SSP and the contacts' σ optimistic). Contact
        ANEES over 20 seeds of sab-transit-segment, interval [0.82, 1.20]:
        1.01 with 10 m, 1.42 with 6 m (position ANEES 0.70 with either);
        over seeds 41, 1-5 of seed-4.1: 1.15 with 10 m, 1.98 with 6 m,
        interval [0.46, 1.75] (``benchmarks/consistency_mc.py [--scenario
        ...] --config '{"seabed.roughness_m": 6}'``).
    returns_per_ping : int
        Bottom returns used per ping, spread evenly over the fan [32].
    every_pings : int
        Use the fan of every n-th ping [2]: consecutive fans see nearly the
        same seabed, whose roughness is correlated over hundreds of metres.
    contact_sigma_m : float or None
        Contacts are bottom objects: a factor ties each to the seabed plane
        of its patch with this 1σ (m; object height, roughness, and the
        plane's misfit at the contact) and a new contact starts on the
        seabed estimate [10.0]. None: contacts anywhere in the water column,
        placed by inversion alone.
    field_spacing_m : float or None
        Model the roughness about the patch planes as a correlated field
        (:mod:`graphslam.factors.seabed_field`): its grid spacing (m), nodes
        ``G`` made around every return and contact, a Matérn prior of
        ``field_sigma_m`` and ``field_range_m``; the returns' white part is
        then ``field_residual_m`` (not ``roughness_m``) and a contact's
        on-seabed σ ``field_contact_sigma_m`` [None: no field, the roughness
        white]. Batch and plain iSAM2; the fixed lag refuses it. A grid of
        about an eighth of the range resolves the prior (50 m for 400 m).
    field_sigma_m : float
        The field's marginal 1σ (m) [2.0: the simulated worlds' RMS].
    field_range_m : float
        The field's correlation range (m; correlation ≈ 0.13 there) [400:
        the Matérn ν = 1 nearest the simulated worlds' roughness, waves of
        300-3000 m: correlation 0.80/0.44/0.26 at 100/200/300 m against
        the Matérn's 0.80/0.42/0.20].
    field_residual_m : float
        With the field: 1σ of a return about the field's surface (m; what
        the grid does not resolve) [0.5].
    field_contact_sigma_m : float
        With the field: 1σ of a contact's depth about the seabed under it
        (m; the object's height) [1.0].
    """

    enabled: bool = True
    patch_m: float = 3000.0
    roughness_m: float = 10.0
    returns_per_ping: int = 32
    every_pings: int = 2
    contact_sigma_m: float | None = 10.0
    field_spacing_m: float | None = None
    field_sigma_m: float = 2.0
    field_range_m: float = 400.0
    field_residual_m: float = 0.5
    field_contact_sigma_m: float = 1.0

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "patch_m",
                "roughness_m",
                "contact_sigma_m",
                "field_spacing_m",
                "field_sigma_m",
                "field_range_m",
                "field_residual_m",
                "field_contact_sigma_m",
            ),
            integer_min={"returns_per_ping": 3, "every_pings": 1},
        )
        check_flags(self, "enabled")


PARTS = {
    "ssp": SspModelConfig,
    "fixes": FixConfig,
    "association": AssociationConfig,
    "epochs": EpochConfig,
    "isam2": Isam2Config,
    "batch": BatchConfig,
    "seabed": SeabedConfig,
}


@dataclass(frozen=True, kw_only=True)
class SmootherConfig:
    """Options of the factor-graph smoother: its parts, and its own (defaults in brackets).

    Parameters
    ----------
    ssp : SspModelConfig
        The sound speed model (shared with the baselines).
    fixes : FixConfig
        NAV fixes (shared with the baselines).
    association : AssociationConfig
        Association and contact confirmation (shared with the baselines).
    epochs : EpochConfig
        SSP epochs along the track.
    isam2 : Isam2Config
        The online solver.
    batch : BatchConfig
        The offline solver.
    seabed : SeabedConfig
        The seabed factors.
    huber_k : float or None
        Huber threshold of the acoustic factors in σ [3.0]; None: Gaussian.
    initial_bias_sigma_mps : float
        Prior 1σ of β at the first ping (m/s) [0.05].
    association_sigma_m : float
        Gate spread of a contact's position (m) [15]: the smoother's S of the
        innovation gate (a filter uses its own state covariance).
    contact_prior_sigma_m : float
        A weak prior (1σ, m) on each new contact around its first inversion,
        relative to the sonar pose of that detection (L - X, not an absolute
        position: the inversion was placed from the pose estimate of then)
        [300]: it keeps the system determinate while a contact's factors are
        inactive (no eigenray at the current estimate).
    contact_init_delay_pings : int
        A new contact waits this many pings before it is placed by inverting
        its latest detection with the SSP estimate of then [2]: the seabed
        factors of the first pings have corrected the historical profile by
        then, and a contact placed with the wrong profile can sit on the
        wrong ray family (a near-surface point for a refracted arrival) from
        which the solver does not return. 0: place it at once.
    fixed_lag_s : float or None
        Online only: keep poses and biases of the last ``fixed_lag_s``
        seconds in the smoother and marginalize older ones
        (``IncrementalFixedLagSmoother``) for bounded latency on long
        missions; the map (contacts, seabed patches, SSP epochs) for
        ``fixed_lag_map_s`` after its last factor, the current SSP epoch
        always [None: full iSAM2].
    fixed_lag_map_s : float or None
        Fixed lag only: a contact, seabed patch or SSP epoch stays in the
        window this long after the last factor on it (s; at least
        ``fixed_lag_s``), held by the marginal of the poses that saw it, so
        that a revisit within that time closes the loop through the same
        variables and a past epoch's profile is still refined by what the
        contacts it saw tell later; the window then holds the map of the
        last ``fixed_lag_map_s`` (a dense marginal block, re-eliminated
        when one of it is seen). A contact detected again after its
        variable left starts again as a new variable, a seabed cell whose
        patch left gets a new patch (``GraphBuilder.retire``): that revisit
        does not close the loop. None: the map never leaves [1800: half an
        hour; on seed-5.2-revisit, whose loop comes back to its first
        contacts after 20 minutes, docs/performance.md].
    marginals : bool
        Compute marginal covariances of every variable [True].
    """

    ssp: SspModelConfig = field(default_factory=SspModelConfig)
    fixes: FixConfig = field(default_factory=FixConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    epochs: EpochConfig = field(default_factory=EpochConfig)
    isam2: Isam2Config = field(default_factory=Isam2Config)
    batch: BatchConfig = field(default_factory=BatchConfig)
    seabed: SeabedConfig = field(default_factory=SeabedConfig)
    huber_k: float | None = 3.0
    initial_bias_sigma_mps: float = 0.05
    association_sigma_m: float = 15.0
    contact_prior_sigma_m: float = 300.0
    contact_init_delay_pings: int = 2
    fixed_lag_s: float | None = None
    fixed_lag_map_s: float | None = 1800.0
    marginals: bool = True

    def __post_init__(self) -> None:
        check_parts(self)
        check_config(
            self,
            positive=(
                "huber_k",
                "initial_bias_sigma_mps",
                "association_sigma_m",
                "contact_prior_sigma_m",
                "fixed_lag_s",
                "fixed_lag_map_s",
            ),
            integer_min={"contact_init_delay_pings": 0},
        )
        check_flags(self, "marginals")
        if self.fixed_lag_s is not None and self.seabed.field_spacing_m is not None:
            raise ValueError(
                f"SmootherConfig.seabed.field_spacing_m = {self.seabed.field_spacing_m!r} "
                f"with fixed_lag_s = {self.fixed_lag_s!r}: the seabed field is not "
                "supported by the fixed lag yet (its nodes would leave the window); "
                "use plain iSAM2 or the batch smoother"
            )

    def with_options(self, options: Mapping | None = None, /, **more) -> SmootherConfig:
        """A copy with options set by name (:func:`with_options`)."""
        return with_options(self, options, **more)

    def flat(self) -> dict:
        """Every option as ``{"part.field" or "field": value}`` (the inverse of
        :meth:`with_options`)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in PARTS:
                for g in dataclasses.fields(value):
                    out[f"{f.name}.{g.name}"] = getattr(value, g.name)
            else:
                out[f.name] = value
        return out


# Flat option names of earlier versions (study files, --config) -> (part, field).
FLAT_NAMES = {
    "eof_group": ("ssp", "eof_group"),
    "n_eof_modes": ("ssp", "n_eof_modes"),
    "representation_error": ("ssp", "representation_error"),
    "fixed_profile": ("ssp", "fixed_profile"),
    "use_velocimeter": ("ssp", "use_velocimeter"),
    "fix_window_s": ("fixes", "window_s"),
    "fix_resets_bias": ("fixes", "resets_bias"),
    "associate": ("association", "enabled"),
    "tentative_radius_m": ("association", "radius_m"),
    "confirm_hits": ("association", "hits"),
    "confirm_window_pings": ("association", "window_pings"),
    "eof_epoch_pings": ("epochs", "every_pings"),
    "eof_walk_sigma_mps": ("epochs", "walk_sigma_mps"),
    "eof_crossing": ("epochs", "crossing"),
    "eof_crossing_sigma_mps": ("epochs", "crossing_sigma_mps"),
    "relinearize_threshold": ("isam2", "relinearize_threshold"),
    "factorization": ("isam2", "factorization"),
    "optimizer": ("isam2", "optimizer"),
    "batch_iterations": ("batch", "iterations"),
    "seabed_patch_m": ("seabed", "patch_m"),
    "seabed_roughness_m": ("seabed", "roughness_m"),
    "seabed_returns_per_ping": ("seabed", "returns_per_ping"),
    "seabed_every_pings": ("seabed", "every_pings"),
    "contact_on_seabed_sigma_m": ("seabed", "contact_sigma_m"),
}


def check_parts(config) -> None:
    """Raise ``ValueError`` naming the field where a config's part is not of its type."""
    for f in dataclasses.fields(config):
        part = PARTS.get(f.name)
        value = getattr(config, f.name)
        if part is not None and not isinstance(value, part):
            raise ValueError(
                f"{type(config).__name__}.{f.name} = {value!r}: a {part.__name__} "
                "(or set options by name with with_options)"
            )


def with_options(config, options: Mapping | None = None, /, **more):
    """A copy of an estimator's config with options set by name.

    Works for every config made of the parts of :data:`PARTS` (the
    smoother's, the filters'). Names: a top-level field; ``"part.field"``; a
    part's name with a mapping of its fields (``seabed={"roughness_m": 6}``)
    or with a part object; or a flat name of :data:`FLAT_NAMES` (earlier
    versions). Unknown names and bad values raise ``ValueError`` naming them.
    """
    items = {**(options or {}), **more}
    top: dict = {}
    parts: dict[str, dict] = {}
    for key, value in items.items():
        path = _resolve(type(config), key, value)
        if len(path) == 1:
            top[path[0]] = value
        elif path[1] is None:
            parts.setdefault(path[0], {}).update(value)
        else:
            parts.setdefault(path[0], {})[path[1]] = value
    for name, changes in parts.items():
        if name in top:
            raise ValueError(f"{type(config).__name__} option '{name}' given twice")
        top[name] = dataclasses.replace(getattr(config, name), **changes)
    return dataclasses.replace(config, **top)


def _resolve(config_type, key: str, value) -> tuple:
    """(field,), (part, field) or (part, None) for an option name of ``config_type``."""
    name_ = config_type.__name__
    top = {f.name for f in dataclasses.fields(config_type)}
    parts = {p: t for p, t in PARTS.items() if p in top}
    if key == "seabed" and isinstance(value, bool) and "seabed" in parts:
        return ("seabed", "enabled")  # the flag of earlier versions
    if key in parts:
        if isinstance(value, parts[key]):
            return (key,)
        if isinstance(value, Mapping):
            known = {f.name for f in dataclasses.fields(parts[key])}
            bad = sorted(set(value) - known)
            if bad:
                raise ValueError(
                    f"{name_} option '{key}.{bad[0]}' is unknown "
                    f"({key} fields: {', '.join(sorted(known))})"
                )
            return (key, None)
        raise ValueError(f"{name_} option '{key}' = {value!r}: a table of its fields")
    if key in top:
        return (key,)
    if key in FLAT_NAMES and FLAT_NAMES[key][0] in parts:
        return FLAT_NAMES[key]
    part, _, field_name = key.partition(".")
    if part in parts and field_name in {f.name for f in dataclasses.fields(parts[part])}:
        return (part, field_name)
    names = sorted(top - set(parts)) + sorted(
        f"{p}.{f.name}" for p, t in parts.items() for f in dataclasses.fields(t)
    )
    raise ValueError(f"{name_} has no option '{key}' (options: {', '.join(names)})")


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
