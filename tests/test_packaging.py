"""The installed distribution keeps its own namespace.

``factors/`` and ``scenarios/`` are top-level folders of the repository but
install as ``graphslam.factors`` and ``graphslam.scenarios``: an unrelated
distribution that installs a top-level ``factors`` or ``scenarios`` package
(both names exist on the package index) can neither shadow nor be shadowed by
them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_import_beside_distributions_named_factors_and_scenarios(tmp_path):
    # Two impostors on sys.path ahead of everything, as another distribution's
    # site-packages folders would be; run away from the repository root so that
    # the checkout's own top-level folders are not importable as such.
    for name in ("factors", "scenarios"):
        pkg = tmp_path / "site" / name
        pkg.mkdir(parents=True)
        (pkg / "__init__.py").write_text(f"raise ImportError('the impostor {name} was imported')\n")
    code = (
        "import graphslam.factors.acoustic as a, graphslam.scenarios.config as c\n"
        "from graphslam.scenarios.config import load_scenario\n"
        "s = load_scenario('seed-4.1-nav-correction')\n"
        "import sys\n"
        "assert 'factors' not in sys.modules and 'scenarios' not in sys.modules\n"
        "print(a.__file__); print(c.__file__); print(s.name)\n"
    )
    env = {"PYTHONPATH": str(tmp_path / "site"), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    factors_file, scenarios_file, name = out.stdout.split()
    assert Path(factors_file).resolve() == REPO / "factors" / "acoustic.py"
    assert Path(scenarios_file).resolve() == REPO / "scenarios" / "config.py"
    assert name == "seed-4.1-nav-correction"


def test_license_is_an_spdx_string():
    import tomllib

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "MIT"
