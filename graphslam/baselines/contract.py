"""The estimator contract: read a mission log, step through it, return the products.

Seven implementations, one registry (:data:`METHODS`) — dead reckoning,
the factor-graph smoother online (iSAM2, fixed lag) and offline (batch),
the ABE EKF, the IMM and FastSLAM — answer the same call on the same log,

    estimator.estimate(log, progress=None) -> Estimate

and return the same :class:`~graphslam.backend.estimate.Estimate` (track with
covariance, INS bias, contacts with covariance, SSP and EOF coefficients
with covariance, latency per ping), so that every claim about the
smoother is a side-by-side measurement on identical inputs. Each
estimator takes ``log.without_truth()``; each is configured by a frozen
dataclass whose bad values raise ``ValueError`` naming the field; those
with randomness draw it from a ``numpy.random.Generator`` seeded by their
config. One parametrized test suite runs every implementation
(``tests/test_baselines_contract.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Protocol, runtime_checkable

from graphslam.backend.config import with_options
from graphslam.backend.dead_reckoning import dead_reckoning_estimate
from graphslam.backend.estimate import Estimate
from graphslam.backend.graph import SmootherConfig, smooth_batch, smooth_online
from graphslam.baselines.ekf import AbeEkf, EkfConfig
from graphslam.baselines.fastslam import FastSlam, FastSlamConfig
from graphslam.baselines.imm import Imm, ImmConfig
from graphslam.missionlog import MissionLog


@runtime_checkable
class Estimator(Protocol):
    """What every estimator offers.

    Attributes
    ----------
    name : str
        The method name, also ``Estimate.method``.
    config : frozen dataclass
        Its options.
    """

    name: str
    config: object

    def estimate(self, log: MissionLog, progress: Callable | None = None) -> Estimate:
        """Products at every ping of ``log`` (read without its truth).

        ``progress``, if given, is called with 1 after each ping.
        """
        ...


class Smoother:
    """The online factor-graph smoother, plain iSAM2.

    :func:`~graphslam.backend.graph.smooth_online`, one update per ping.

    With ``config.fixed_lag_s`` set it is the fixed-lag smoother (name "fixed-lag").
    """

    name = "isam2"

    def __init__(self, config: SmootherConfig | None = None):
        config = config or SmootherConfig()
        self.config = config
        if config.fixed_lag_s is not None:
            self.name = "fixed-lag"

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        return smooth_online(log, self.config, progress=progress)


#: Default window of the "fixed-lag" method (s). 240 s, longer than most SSP epochs from the
#: velocimeter: with 60 s the window marginalized an epoch's poses before its profile had
#: converged, and the 2-hour transit's estimate left the truth (4.6 km off at the end; 94 m
#: with 240 s); on seed-5.2-revisit seeds 1, 5, 6, 7 the profile and contact depths came to
#: plain iSAM2's (docs/performance.md), p99 37 ms.
FIXED_LAG_S = 240.0


class FixedLagSmoother(Smoother):
    """iSAM2 over a sliding window (``fixed_lag_s``, default :data:`FIXED_LAG_S` = 240 s).

    Poses and biases older than the window are marginalized; the map
    (contacts, seabed patches, SSP epochs) stays for ``fixed_lag_map_s``
    after its last factor, so a revisit within that time closes the loop; a
    contact seen again after its variable left starts again as a new
    variable. Its reported covariances are consistent for what stays in the
    window; a pose's are those it had when it left.
    """

    name = "fixed-lag"

    def __init__(self, config: SmootherConfig | None = None):
        config = config or SmootherConfig()
        if config.fixed_lag_s is None:
            config = dataclasses.replace(config, fixed_lag_s=FIXED_LAG_S)
        super().__init__(config)


class BatchSmoother:
    """The offline smoother: Levenberg-Marquardt over the whole log
    (:func:`~graphslam.backend.graph.smooth_batch`).

    Offline: ``progress`` is called once per ping when the solution is done.
    """

    name = "batch"

    def __init__(self, config: SmootherConfig | None = None):
        self.config = config or SmootherConfig()

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        est = smooth_batch(log, self.config)
        _report_all(progress, len(est.time_s))
        return est


@dataclasses.dataclass(frozen=True, kw_only=True)
class DeadReckoningConfig:
    """Options of unaided dead reckoning (defaults in brackets).

    Parameters
    ----------
    cast_index : int
        The historical cast of the log taken as the SSP [0].
    """

    cast_index: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.cast_index, bool) or not isinstance(self.cast_index, int):
            raise ValueError(f"DeadReckoningConfig.cast_index = {self.cast_index!r}: an integer")


class DeadReckoning:
    """Unaided dead reckoning: the baseline every estimator must beat.

    :func:`~graphslam.backend.dead_reckoning.dead_reckoning_estimate`.

    Its covariance is the INS error model from the first fix; it ignores the
    β resets at later fixes, so it overstates the uncertainty after one (its
    ANEES then falls below the interval: conservative by construction). No
    contacts. Offline: ``progress`` is called once per ping at the end.
    """

    name = "dead-reckoning"

    def __init__(self, config: DeadReckoningConfig | None = None):
        self.config = config or DeadReckoningConfig()

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        est = dead_reckoning_estimate(log.without_truth(), cast_index=self.config.cast_index)
        _report_all(progress, len(est.time_s))
        return est


def _report_all(progress, n: int) -> None:
    if progress is not None:
        for _ in range(n):
            progress(1)


@dataclasses.dataclass(frozen=True)
class Method:
    """One entry of the estimator registry :data:`METHODS`."""

    name: str
    estimator: type
    config_type: type
    summary: str
    online: bool
    #: The compiled kernel groups it calls (graphslam.acoustics._fastray.KERNEL_GROUPS),
    #: compiled before any of its clocks start (graphslam.studies.kernels).
    kernels: tuple[str, ...] = ()


METHODS: Mapping[str, Method] = MappingProxyType(
    {
        m.name: m
        for m in (
            Method(
                "dead-reckoning",
                DeadReckoning,
                DeadReckoningConfig,
                "unaided INS from the first fix (the baseline to beat)",
                False,
                (),
            ),
            Method(
                "isam2",
                Smoother,
                SmootherConfig,
                "online factor graph, iSAM2 per ping",
                True,
                ("fls", "invert"),
            ),
            Method(
                "fixed-lag",
                FixedLagSmoother,
                SmootherConfig,
                f"online factor graph over a sliding window ({FIXED_LAG_S:g} s)",
                True,
                ("fls", "invert"),
            ),
            Method(
                "batch",
                BatchSmoother,
                SmootherConfig,
                "offline factor graph, whole log",
                False,
                ("fls", "fls_many", "invert"),
            ),
            Method(
                "abe-ekf",
                AbeEkf,
                EkfConfig,
                "the seed's Adaptive Bathymetric Estimator",
                True,
                ("fls",),
            ),
            Method(
                "imm",
                Imm,
                ImmConfig,
                "the seed's IMM (straight, left and right turns)",
                True,
                ("fls",),
            ),
            Method(
                "fastslam",
                FastSlam,
                FastSlamConfig,
                "the seed's FastSLAM particle filter",
                True,
                ("fls",),
            ),
        )
    }
)
# Derived views of the registry.
CONFIGS: Mapping[str, type] = MappingProxyType({n: m.config_type for n, m in METHODS.items()})
ESTIMATORS: Mapping[str, type] = MappingProxyType({n: m.estimator for n, m in METHODS.items()})
BASELINES = ("abe-ekf", "imm", "fastslam")


def methods_help() -> str:
    """One line per method (the CLI's help and study errors are made from it)."""
    return "; ".join(f"{n}: {m.summary}" for n, m in METHODS.items())


def make_estimator(name: str, **options) -> Estimator:
    """An estimator by method name, its config built from keyword options.

    >>> make_estimator("fastslam", n_particles=50).config.n_particles
    50
    >>> sorted(METHODS) == sorted(ESTIMATORS) and len(METHODS)
    7
    """
    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator '{name}' (known: {', '.join(ESTIMATORS)})")
    return ESTIMATORS[name](with_options(CONFIGS[name](), options))


# The parts every baseline's config shares with the smoother's, by composition.
SHARED_PARTS = ("ssp", "fixes", "association")


def baseline_config(name: str, smoother_config: SmootherConfig | None = None, **options):
    """A baseline's config sharing the smoother's SSP model, fixes and association.

    The parts in :data:`SHARED_PARTS` (the SSP model: EOF group and modes,
    representation error, a fixed profile, the velocimeter; the NAV fixes:
    window and β reset; association and contact confirmation) are the very
    objects of ``smoother_config``, so a comparison runs on identical models
    and rules; ``options`` set the rest by name
    (:func:`~graphslam.backend.config.with_options`). The IMM takes them into
    its EKF config.

    >>> cfg = baseline_config("imm", SmootherConfig().with_options(n_eof_modes=2))
    >>> cfg.ekf.ssp.n_eof_modes, cfg.ekf.association.hits
    (2, 3)
    """
    smoother_config = smoother_config or SmootherConfig()
    shared = {p: getattr(smoother_config, p) for p in SHARED_PARTS}
    if name == "imm":
        ekf = options.pop("ekf", ImmConfig().ekf)
        return with_options(ImmConfig(ekf=dataclasses.replace(ekf, **shared)), options)
    if name not in ("abe-ekf", "fastslam"):
        raise ValueError(f"'{name}' is not a baseline (abe-ekf, imm, fastslam)")
    return with_options(CONFIGS[name](**shared), options)


def estimator_for(name: str, smoother_config: SmootherConfig | None = None) -> Estimator:
    """The estimator of a method configured from the smoother's config (the run/study hook).

    The smoother methods take ``smoother_config`` itself (the fixed lag its
    window, 60 s where the config has none); the baselines their defaults
    with the smoother's shared settings (:func:`baseline_config`); dead
    reckoning its defaults.
    """
    if name not in METHODS:
        raise ValueError(f"unknown method '{name}' (methods: {', '.join(METHODS)})")
    smoother_config = smoother_config or SmootherConfig()
    if name in BASELINES:
        return ESTIMATORS[name](baseline_config(name, smoother_config))
    if METHODS[name].config_type is SmootherConfig:
        config = smoother_config
        if name == "isam2" and config.fixed_lag_s is not None:
            config = dataclasses.replace(config, fixed_lag_s=None)
        return ESTIMATORS[name](config)
    return ESTIMATORS[name]()


def run_method(
    name: str, log: MissionLog, smoother_config: SmootherConfig | None = None, progress=None
) -> Estimate:
    """Run one method by name on ``log`` (:func:`estimator_for`)."""
    return estimator_for(name, smoother_config).estimate(log, progress)
