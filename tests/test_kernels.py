"""Compiled kernels: all cached on disk, all ready before a method's clock starts.

The check that matters runs in a fresh interpreter (an earlier test in this
process may already have compiled what the warm-up forgets): after
:func:`graphslam.studies.kernels.prepare_kernels`, running every method on
a mission with contacts, the seabed factor and a batch solve compiles or
loads no further kernel version, so no latency holds compile time.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

import graphslam
from graphslam.acoustics import _fastray
from graphslam.baselines.contract import METHODS
from graphslam.studies.kernels import KERNELS_BY_METHOD, describe, kernel_groups

ROOT = Path(__file__).resolve().parents[1]

CHECK = """
import json
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.kernels import CompileWatch, prepare_kernels
from graphslam.studies.run import METHODS

log = scenario_with_overrides(
    "seed-4.1-nav-correction", {"trajectory": {"duration_s": 30.0}}
).simulate(seed=7)
first = prepare_kernels(list(METHODS))
again = prepare_kernels(list(METHODS))
out = {"first": first, "again": again, "during": {}}
watch = CompileWatch()
for name in METHODS:
    watch.start()
    est = METHODS[name](log, None, None)
    out["during"][name] = watch.changes()
print(json.dumps(out))
"""


def test_every_kernel_caches_to_disk():
    found = []
    for module in pkgutil.walk_packages(graphslam.__path__, "graphslam."):
        if module.name.endswith("__main__"):
            continue
        mod = importlib.import_module(module.name)
        found += [(module.name, n, d) for n, d in vars(mod).items()
                  if isinstance(d, CPUDispatcher) and d.__module__ == module.name]
    assert len(found) >= 30
    assert {m for m, _, _ in found} == {"graphslam.acoustics._fastray"}
    not_cached = [n for _, n, d in found if type(d._cache).__name__ != "FunctionCache"]
    assert not_cached == []


def test_registry_and_kernel_map_agree():
    assert set(KERNELS_BY_METHOD) == set(METHODS)
    assert kernel_groups(METHODS) == _fastray.ESTIMATOR_KERNELS
    assert kernel_groups(["dead-reckoning"]) == ()
    assert kernel_groups(["a-method-of-a-test"]) == _fastray.ESTIMATOR_KERNELS
    with pytest.raises(ValueError, match="unknown kernel group 'tabel'"):
        _fastray.warm_up_kernels(["tabel"])


def test_no_method_compiles_a_kernel_after_the_warm_up():
    done = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True,
                          cwd=ROOT, timeout=900, check=False)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["during"] == {name: [] for name in METHODS}
    first, again = out["first"], out["again"]
    assert first["groups"] == list(_fastray.ESTIMATOR_KERNELS)
    assert first["compiled"] + first["loaded"] >= 3  # from the cache, or compiled now
    assert first["from_cache"] == (first["compiled"] == 0)
    assert (again["compiled"], again["loaded"]) == (0, 0)
    assert again["compile_s"] < 0.5
    assert describe(again) == f"compile {again['compile_s']:.1f} s (already loaded)"
