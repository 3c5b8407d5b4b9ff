"""Configs made of small parts that check themselves, set by name the same way everywhere."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphslam.backend.association import AssociationConfig
from graphslam.backend.config import (
    FLAT_NAMES,
    PARTS,
    BatchConfig,
    EpochConfig,
    FixConfig,
    Isam2Config,
    SeabedConfig,
    SmootherConfig,
    SspModelConfig,
    with_options,
)
from graphslam.baselines.ekf import EkfConfig
from graphslam.baselines.fastslam import FastSlamConfig

BAD = [
    (SspModelConfig, "n_eof_modes", 0),
    (SspModelConfig, "representation_error", "yes"),
    (FixConfig, "window_s", -1.0),
    (FixConfig, "resets_bias", 1),
    (AssociationConfig, "hits", 0),
    (AssociationConfig, "radius_m", float("nan")),
    (EpochConfig, "every_pings", 0),
    (EpochConfig, "walk_sigma_mps", 0.0),
    (Isam2Config, "factorization", "bogus"),
    (Isam2Config, "optimizer", "newton"),
    (Isam2Config, "relinearize_threshold", (("x", 1.0),)),
    (Isam2Config, "freeze_after_s", 0.0),
    (Isam2Config, "seabed_freeze_after_s", -1.0),
    (Isam2Config, "seabed_freeze_after_s", float("inf")),
    (Isam2Config, "refresh_seabed_per_update", -1),
    (Isam2Config, "refresh_waits_for_eof", 1),
    (BatchConfig, "iterations", 0),
    (SeabedConfig, "roughness_m", -2.0),
    (SeabedConfig, "returns_per_ping", 2),
    (SeabedConfig, "field_spacing_m", 0.0),
    (SeabedConfig, "field_range_m", -400.0),
    (SspModelConfig, "eof_prior", "flat"),
    (SmootherConfig, "huber_k", -1.0),
    (SmootherConfig, "contact_init_delay_pings", -1),
    (SmootherConfig, "seabed", True),
]


@pytest.mark.parametrize(
    ("config_type", "name", "value"), BAD, ids=[f"{t.__name__}.{n}" for t, n, _ in BAD]
)
def test_every_part_refuses_a_bad_value_naming_it(config_type, name, value):
    with pytest.raises(ValueError, match=rf"{config_type.__name__}\.{name} = "):
        config_type(**{name: value})


def test_seabed_freeze_horizon_is_at_most_the_others():
    assert Isam2Config(seabed_freeze_after_s=0.0).seabed_freeze_after_s == 0.0
    assert Isam2Config(freeze_after_s=30.0, seabed_freeze_after_s=30.0)
    assert Isam2Config(freeze_after_s=None, seabed_freeze_after_s=90.0)  # nothing frozen
    with pytest.raises(ValueError, match=r"Isam2Config\.seabed_freeze_after_s = 40\.0 must be"):
        Isam2Config(freeze_after_s=30.0, seabed_freeze_after_s=40.0)


def test_options_by_flat_dotted_nested_or_part_name():
    base = SmootherConfig()
    cfg = base.with_options(
        {"isam2.factorization": "CHOLESKY", "seabed": {"roughness_m": 6.0}},
        fix_window_s=2.5,
        confirm_hits=4,
        huber_k=None,
        epochs=EpochConfig(every_pings=100),
    )
    assert cfg.isam2.factorization == "CHOLESKY"
    assert cfg.seabed.roughness_m == 6.0
    assert cfg.seabed.enabled is True  # the rest of the part kept
    assert cfg.fixes.window_s == 2.5
    assert cfg.association.hits == 4
    assert cfg.huber_k is None
    assert cfg.epochs.every_pings == 100
    assert base.seabed.roughness_m == 10.0  # frozen: a copy
    assert base.with_options(seabed=False).seabed.enabled is False  # the old flag


def test_every_flat_name_reaches_its_part():
    for flat, (part, name) in FLAT_NAMES.items():
        default = getattr(getattr(SmootherConfig(), part), name)
        assert getattr(getattr(SmootherConfig().with_options({flat: default}), part), name) == (
            default
        ), flat
    assert set(part for part, _ in FLAT_NAMES.values()) <= set(PARTS)


def test_flat_round_trip():
    cfg = SmootherConfig().with_options(seabed_roughness_m=7.0, n_eof_modes=2, fixed_lag_s=30.0)
    assert SmootherConfig().with_options(cfg.flat()) == cfg


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"bogus": 1}, "has no option 'bogus'"),
        ({"seabed.bogus": 1}, "has no option 'seabed.bogus'"),
        ({"seabed": {"bogus": 1}}, "option 'seabed.bogus' is unknown"),
        ({"confirm_hits": 0}, r"AssociationConfig\.hits = 0"),
        ({"factorization": "bogus"}, r"Isam2Config\.factorization = 'bogus'"),
    ],
)
def test_bad_options_name_what_is_wrong(options, message):
    with pytest.raises(ValueError, match=message):
        SmootherConfig().with_options(options)


def test_the_issue_example_no_longer_constructs():
    with pytest.raises((TypeError, ValueError)):
        SmootherConfig(factorization="bogus", confirm_hits=0, huber_k=-1)
    with pytest.raises(ValueError, match="huber_k"):
        SmootherConfig(huber_k=-1)


def test_the_filters_hold_the_same_parts():
    shared = {"ssp", "fixes", "association"}
    for config_type in (EkfConfig, FastSlamConfig):
        names = {f.name for f in dataclasses.fields(config_type)}
        assert shared <= names, config_type
        cfg = with_options(config_type(), n_eof_modes=2, confirm_hits=5, fix_window_s=3.0)
        assert (cfg.ssp.n_eof_modes, cfg.association.hits, cfg.fixes.window_s) == (2, 5, 3.0)
    # A smoother-only part is not an option of a filter.
    with pytest.raises(ValueError, match="has no option 'seabed_roughness_m'"):
        with_options(EkfConfig(), seabed_roughness_m=6.0)


def test_the_eof_threshold_is_a_sound_speed_change_per_mode():
    """2 m/s of sound speed: coefficient k relinearizes at 2 / max|φ_k| (the largest peak
    of mode k over the epochs); a uniform threshold and mixed epoch sizes stay floats."""
    import numpy as np

    from graphslam.backend.online import threshold_vectors

    cfg = SmootherConfig()
    peaks = [np.array([0.2, 0.25, 0.5]), np.array([0.1, 0.4, 0.5])]
    out = threshold_vectors(cfg, [3, 3], peaks)
    np.testing.assert_allclose(out["a"], [2.0 / 0.2, 2.0 / 0.4, 2.0 / 0.5])
    np.testing.assert_allclose(out["x"], [1.0, 1.0, 1.0])
    half = 0.5 * cfg.seabed.patch_m
    np.testing.assert_allclose(out["s"], [0.2, 0.2 / half, 0.2 / half])
    np.testing.assert_allclose(threshold_vectors(cfg, [3])["a"], [2.0, 2.0, 2.0])
    assert threshold_vectors(cfg, [3, 4], peaks) == 0.2
    assert threshold_vectors(cfg.with_options(**{"isam2.relinearize_threshold": 0.1})) == 0.1


def test_the_fixed_lag_refuses_the_seabed_field():
    with pytest.raises(ValueError, match=r"seabed.field_spacing_m = 50.0 with fixed_lag_s"):
        SmootherConfig(fixed_lag_s=240.0).with_options({"seabed.field_spacing_m": 50.0})


def test_the_loo_eof_prior_adds_the_leave_one_out_misfit_to_every_mode():
    from graphslam.backend.ssp_model import build_ssp_model
    from graphslam.scenarios.config import load_scenario

    log = load_scenario("seed-4.1-nav-correction").simulate()
    sample, _ = build_ssp_model(log, SmootherConfig(), 0.0, 0.0)
    loo, _ = build_ssp_model(log, SmootherConfig().with_options({"ssp.eof_prior": "loo"}), 0.0, 0.0)
    assert sample.basis.prior_floor_m2s2 == 0.0
    floor = float(np.trace(sample.basis.residual_cov_m2s2))
    assert floor > 0.0
    np.testing.assert_allclose(loo.basis.prior_variance, sample.basis.prior_variance + floor)
