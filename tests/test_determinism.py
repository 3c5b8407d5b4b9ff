"""Determinism: the same log and configuration give bit-identical products, for every method.

Parametrized over :data:`graphslam.studies.run.METHODS` at import time, so a
method added to the registry is covered without touching this file. Each
method runs twice through :func:`run_methods` (the path of ``graphslam run``)
and the written products are compared: every estimate array exactly, and
the chart's every variable and attribute (its ``history`` stamp, the write
time, aside). That the same scenario and seed simulate the same log byte
for byte is tested in ``test_config.py`` and ``test_simulate.py``.
"""

import numpy as np
import pytest
import xarray as xr
from test_journal import mission

from graphslam.backend.graph import SmootherConfig
from graphslam.studies.run import METHODS, run_methods

# Wall-clock time per ping: measured, not computed.
NOT_COMPARED = {"latency_s"}  # and the metrics run_time_s, latency_*


@pytest.fixture(scope="module")
def log():
    """9 s, 7 pings, two contacts and a 3 x 3 fan: every product is made."""
    return mission(9.0, contacts=[(0.0, 400.0), (-150.0, 700.0)], fan=True)


def _run(log, method, out):
    # Fewer batch passes than the default: determinism does not need convergence.
    return run_methods(
        log, [method], out, config=SmootherConfig().with_options(batch_iterations=3), figures=False
    )


@pytest.mark.parametrize("method", sorted(METHODS))
def test_same_inputs_give_bit_identical_products(tmp_path, log, method):
    first = _run(log, method, tmp_path / "a")
    second = _run(log, method, tmp_path / "b")
    assert first.files.keys() == second.files.keys()
    with (
        np.load(first.files[f"{method}_estimate"]) as a,
        np.load(second.files[f"{method}_estimate"]) as b,
    ):
        assert a.files == b.files
        assert "position_m" in a.files
        for name in a.files:
            if name in NOT_COMPARED:
                continue
            assert a[name].dtype == b[name].dtype, name
            assert np.array_equal(a[name], b[name], equal_nan=True), name
    if log.truth is not None:
        ma, mb = first.metrics[method], second.metrics[method]
        assert ma.keys() == mb.keys()
        timing = {k for k in ma if k == "run_time_s" or k.startswith("latency_")}
        for key in ma.keys() - timing:
            assert _same(ma[key], mb[key]), key
    chart = f"{method}_chart"
    assert chart in first.files, "the log has a fan: every method must chart it"
    with xr.open_dataset(first.files[chart]) as ca, xr.open_dataset(second.files[chart]) as cb:
        assert set(ca.variables) == set(cb.variables)
        for name in ca.variables:
            assert np.array_equal(ca[name].values, cb[name].values, equal_nan=True), name
            assert _same_attrs(ca[name].attrs, cb[name].attrs), name
        strip = {"history"}
        attrs_a = {k: v for k, v in ca.attrs.items() if k not in strip}
        attrs_b = {k: v for k, v in cb.attrs.items() if k not in strip}
        assert _same_attrs(attrs_a, attrs_b)


def _same(a, b) -> bool:
    """Equal values where NaN equals NaN (metrics hold floats, ints, strings)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (np.isnan(a) and np.isnan(b))
    return a == b


def _same_attrs(a: dict, b: dict) -> bool:
    """NetCDF attributes may be arrays (flag values): compare them element-wise."""
    return a.keys() == b.keys() and all(
        np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a
    )
