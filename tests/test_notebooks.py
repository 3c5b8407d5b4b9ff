"""The notebooks: each .ipynb is the jupytext pair of its .py, stored without outputs, and runs.

They run at the small size (``GRAPHSLAM_NOTEBOOK_SIZE=small``, what CI
uses); ``GRAPHSLAM_NOTEBOOK_SIZE=full`` gives the seed-sized runs.
"""

from __future__ import annotations

from pathlib import Path

import jupytext
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SCRIPTS = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))


def _sources(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def test_every_notebook_has_a_script():
    assert len(SCRIPTS) >= 4
    pairs = {p.stem for p in NOTEBOOKS.glob("*.ipynb")}
    assert pairs == {p.stem for p in SCRIPTS}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_ipynb_in_sync_with_py_and_without_outputs(script):
    paired = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    assert _sources(paired) == _sources(jupytext.read(script)), (
        f"{script.name} and its .ipynb differ: run `.venv/bin/jupytext --sync {script}`"
    )
    for cell in paired.cells:
        if cell.cell_type == "code":
            assert not cell.outputs, f"{script.stem}.ipynb stores outputs"
    params = [c for c in paired.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1
    assert "GRAPHSLAM_NOTEBOOK_SIZE" in params[0].source


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_notebook_runs_at_the_small_size(script, tmp_path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("GRAPHSLAM_NOTEBOOK_SIZE", "small")
    monkeypatch.setenv("GRAPHSLAM_NOTEBOOK_OUT", str(tmp_path / "study"))
    nb = nbformat.read(script.with_suffix(".ipynb"), as_version=4)
    client = NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()
    figures = sum(
        "image/png" in out.get("data", {})
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
    )
    printed = "".join(
        out.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.get("output_type") == "stream" and out.get("name") == "stdout"
    )
    assert figures >= 1, f"{script.stem} drew no figure"
    assert printed.strip(), f"{script.stem} printed no numbers under its figures"
