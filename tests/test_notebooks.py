"""The notebooks: each .ipynb is the jupytext pair of its .py, stores a default-size run, and runs.

Sizes (``GRAPHSLAM_NOTEBOOK_SIZE``): unset or ``default`` is what a user
gets, the size that shows the seed's effect (a few minutes a notebook on
two cores); ``tiny`` is what ``make test`` runs here (seconds; it exercises
the code and shows nothing). The slow tests run each notebook at its
default size and check the numbers its printed conclusions rely on:

    .venv/bin/python -m pytest -m slow tests/test_notebooks.py

The stored outputs (what the docs render) come from a default-size run of
each notebook, e.g. ``cd notebooks && ../.venv/bin/jupyter execute --inplace
NN_name.ipynb`` after ``../.venv/bin/jupytext --sync NN_name.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import jupytext
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SCRIPTS = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))


def _sources(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def _printed(nb) -> str:
    return "".join(
        out.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.get("output_type") == "stream" and out.get("name") == "stdout"
    )


def _figures(nb) -> int:
    return sum(
        "image/png" in out.get("data", {})
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
    )


def _execute(script: Path, extra_source: str = ""):
    from nbclient import NotebookClient

    nb = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    if extra_source:
        nb.cells.append(nbformat.v4.new_code_cell(extra_source))
    client = NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()
    return nb


def test_every_notebook_has_a_script():
    assert len(SCRIPTS) >= 4
    pairs = {p.stem for p in NOTEBOOKS.glob("*.ipynb")}
    assert pairs == {p.stem for p in SCRIPTS}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_ipynb_in_sync_with_py_and_stores_a_default_size_run(script):
    paired = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    assert _sources(paired) == _sources(jupytext.read(script)), (
        f"{script.name} and its .ipynb differ: run `.venv/bin/jupytext --sync {script}`"
    )
    params = [c for c in paired.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1
    assert "GRAPHSLAM_NOTEBOOK_SIZE" in params[0].source
    code = [c for c in paired.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code), f"{script.stem}.ipynb: cells not run"
    errors = [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    assert not errors, f"{script.stem}.ipynb stores an error: {errors[0].get('evalue')}"
    assert "size 'default'" in _printed(paired), f"{script.stem}.ipynb: not a default-size run"
    assert _figures(paired) >= 1


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_runs_at_the_tiny_size(script, tmp_path, monkeypatch):
    monkeypatch.setenv("GRAPHSLAM_NOTEBOOK_SIZE", "tiny")
    monkeypatch.setenv("GRAPHSLAM_NOTEBOOK_OUT", str(tmp_path / "study"))
    nb = _execute(script)
    assert _figures(nb) >= 1, f"{script.stem} drew no figure"
    assert "size 'tiny'" in _printed(nb), f"{script.stem} printed no numbers under its figures"


# -- the default size shows what each notebook is about ---------------------------------

PRINT_CHECKS = "import json as _json\nprint('CHECKS=' + _json.dumps(checks))"


def _check_01(c):
    # Fig. 8: an outdated profile misplaces part of the fan by tens of metres or more.
    assert c["worst_fan_error_m"] > 50.0
    assert c["speed_span_at_probe_mps"] > 3.0


def _check_02(c):
    # seed 4.1: 40 pings; along track (towards the contact) the graph's drift since the fix
    # is well inside dead reckoning's own 1 sigma of drift, most of the profile's error is
    # gone, and the contact sits closer in depth than the old cast's chart of it. (Across
    # track and beta are not checked: one contact dead ahead sees them only through its
    # bearing, and on some seeds dead reckoning is as close.)
    assert c["n_pings"] == 40
    assert abs(c["along_final_isam2_m"]) < 0.5 * c["dr_drift_sigma_along_m"]
    assert c["ssp_rms_isam2_mps"] < 0.4 * c["ssp_rms_dr_mps"]
    assert abs(c["isam2_contact_depth_error_m"]) < abs(c["cast_depth_error_last_m"])


def _check_03(c):
    # seed 4.2: the coefficients converge — the EKF's closes on the truth's projection, and
    # for both the best-determined mode's sigma falls well below its prior — and the
    # profile they describe ends closer to the truth in the insonified column than it
    # started and than the cast mean; every estimated profile beats the historical cast.
    # (Not checked: that one set's or the epochs' coefficients end within 2 sigma — on
    # other seeds they do not, and the notebook says so when it happens.)
    assert c["n_pings"] == 401
    assert c["mode1_error_last_mps"]["abe-ekf"] < c["mode1_error_first_mps"]["abe-ekf"]
    for m in ("abe-ekf", "batch"):
        assert min(c["sigma_over_prior"][m]) < 0.4
    ekf_first, ekf_last = c["column_rms_first_mps"]["abe-ekf"], c["column_rms_last_mps"]["abe-ekf"]
    assert ekf_last < 0.6 * ekf_first
    assert ekf_last < c["prior_column_rms_last_mps"]
    rms = c["ssp_rms_mps"]
    assert max(rms["batch-epochs"], rms["batch"], rms["abe-ekf"]) < 0.7 * rms["dead-reckoning"]


def _check_04(c):
    # seed 5.1: real turns; the IMM's most probable model is the true one at most pings
    # and it switches: each true mode gets most of the probability while it holds.
    assert c["n_pings"] > 300
    assert c["correct_mode_fraction"] >= 0.9
    assert len(c["mean_mu_of_true_mode"]) == 3
    assert min(c["mean_mu_of_true_mode"].values()) >= 0.8
    rmse = c["position_rmse_m"]
    assert max(rmse["abe-ekf"], rmse["imm"], rmse["batch"]) < 0.3 * rmse["dead-reckoning"]


def _check_05(c):
    # seed 5.2: the loop revisits its contacts, the EKF's drift since the fix drops by half
    # at the revisit, and FastSLAM's too where it had drifted (on some seeds its error
    # since the fix is under 2 m before the revisit: nothing to correct), FastSLAM
    # resamples, and every method beats dead reckoning.
    assert c["n_pings"] == 1081
    assert c["n_revisited"] >= 1
    assert c["revisit_found"]
    assert c["fastslam_resamplings"] >= 1
    pre, post = c["correction"]["abe-ekf"]
    assert post < 0.5 * pre
    pre, post = c["correction"]["fastslam"]
    assert post < pre or pre < 2.0
    rmse = c["position_rmse_m"]
    assert max(rmse["abe-ekf"], rmse["fastslam"], rmse["batch"]) < 0.5 * rmse["dead-reckoning"]


def _check_06(c):
    # enough seeds to separate: on the revisit loop every method beats dead reckoning
    # beyond two standard errors, and at least one method is separated from the best.
    assert c["n_seeds"] >= 10
    loop = "seed-5.2-revisit"
    assert set(c["dead_reckoning_beaten_by"][loop]) == {"batch", "abe-ekf", "imm", "fastslam"}
    apart = [k for k, v in c["separated"].items()
             if k.startswith(f"{loop} / position_rmse_m") and v]
    assert any(not k.endswith("dead-reckoning") for k in apart)


CHECKS = {f"0{i}": f for i, f in enumerate(
    (_check_01, _check_02, _check_03, _check_04, _check_05, _check_06), start=1)}


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_shows_its_effect_at_the_default_size(script, monkeypatch):
    monkeypatch.delenv("GRAPHSLAM_NOTEBOOK_SIZE", raising=False)
    monkeypatch.delenv("GRAPHSLAM_NOTEBOOK_OUT", raising=False)
    nb = _execute(script, PRINT_CHECKS)
    printed = _printed(nb)
    assert "size 'default'" in printed
    line = next(x for x in printed.splitlines() if x.startswith("CHECKS="))
    CHECKS[script.stem[:2]](json.loads(line[len("CHECKS="):]))
