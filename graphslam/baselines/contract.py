"""The estimator contract: read a mission log, step through it, return the products.

Four implementations — the factor-graph smoother (online iSAM2), the ABE
EKF, the IMM and FastSLAM — answer the same call on the same log,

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
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Protocol, runtime_checkable

from graphslam.backend.estimate import Estimate
from graphslam.backend.graph import RELINEARIZE_THRESHOLDS, SmootherConfig, smooth_online
from graphslam.baselines.common import check_config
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


def check_smoother_config(config: SmootherConfig) -> None:
    """Value checks that :class:`SmootherConfig` does not make itself.

    Raises ``ValueError`` naming the field.
    """
    check_config(
        config,
        positive=(
            "eof_walk_sigma_mps",
            "initial_bias_sigma_mps",
            "fix_window_s",
            "contact_prior_sigma_m",
            "association_sigma_m",
            "tentative_radius_m",
            "huber_k",
            "fixed_lag_s",
        ),
        integer_min={
            "n_eof_modes": 1,
            "confirm_hits": 1,
            "confirm_window_pings": 1,
            "eof_epoch_pings": 1,
        },
    )
    name = type(config).__name__
    _check_thresholds(name, config.relinearize_threshold)
    if config.factorization not in ("QR", "CHOLESKY"):
        raise ValueError(f"{name}.factorization = {config.factorization!r}: 'QR' or 'CHOLESKY'")
    if config.optimizer not in ("dogleg", "gauss-newton"):
        raise ValueError(f"{name}.optimizer = {config.optimizer!r}: 'dogleg' or 'gauss-newton'")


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


class Smoother:
    """The online factor-graph smoother (:func:`~graphslam.backend.graph.smooth_online`)."""

    name = "isam2"

    def __init__(self, config: SmootherConfig | None = None):
        config = config or SmootherConfig()
        check_smoother_config(config)
        self.config = config
        if config.fixed_lag_s is not None:
            self.name = "fixed-lag"

    def estimate(self, log: MissionLog, progress=None) -> Estimate:
        return smooth_online(log, self.config, progress=progress)


CONFIGS: Mapping[str, type] = MappingProxyType(
    {"isam2": SmootherConfig, "abe-ekf": EkfConfig, "imm": ImmConfig, "fastslam": FastSlamConfig}
)
ESTIMATORS: Mapping[str, type] = MappingProxyType(
    {"isam2": Smoother, "abe-ekf": AbeEkf, "imm": Imm, "fastslam": FastSlam}
)


def make_estimator(name: str, **options) -> Estimator:
    """An estimator by method name, its config built from keyword options.

    >>> make_estimator("fastslam", n_particles=50).config.n_particles
    50
    """
    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator '{name}' (known: {', '.join(ESTIMATORS)})")
    config_type = CONFIGS[name]
    known = {f.name for f in dataclasses.fields(config_type)}
    bad = sorted(set(options) - known)
    if bad:
        raise ValueError(f"{config_type.__name__} has no option '{bad[0]}'")
    return ESTIMATORS[name](config_type(**options))


SHARED_FIELDS = (
    "eof_group",
    "n_eof_modes",
    "fixed_profile",
    "representation_error",
    "fix_resets_bias",
    "fix_window_s",
)


def baseline_config(name: str, smoother_config: SmootherConfig | None = None, **options):
    """A baseline's config sharing the smoother's SSP model and fix handling.

    The fields in :data:`SHARED_FIELDS` (the EOF group and modes, a fixed
    profile, the EOF representation error, whether a fix resets β, the fix
    window) are taken from
    ``smoother_config`` so that a comparison runs on identical models;
    ``options`` set the rest. The IMM takes them into its EKF config.
    """
    smoother_config = smoother_config or SmootherConfig()
    shared = {f: getattr(smoother_config, f) for f in SHARED_FIELDS}
    if name == "imm":
        ekf = options.pop("ekf", ImmConfig().ekf)
        return ImmConfig(ekf=dataclasses.replace(ekf, **shared), **options)
    if name not in ("abe-ekf", "fastslam"):
        raise ValueError(f"'{name}' is not a baseline (abe-ekf, imm, fastslam)")
    return CONFIGS[name](**{**shared, **options})


def run_baseline(
    name: str, log: MissionLog, smoother_config: SmootherConfig | None = None, progress=None
) -> Estimate:
    """Run a baseline with defaults and the smoother's shared settings (the run/study hook)."""
    return ESTIMATORS[name](baseline_config(name, smoother_config)).estimate(log, progress)
