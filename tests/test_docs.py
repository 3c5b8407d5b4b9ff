"""The documentation: the site builds strictly, and the commands it gives run as written.

The site (``mkdocs.yml``, ``docs/``, ``mkdocs_hooks.py``) is built once per
session with ``mkdocs build --strict`` into a temporary folder: a broken
link or anchor, a page left out of the navigation, or a docstring the API
reference cannot parse fails it. The README's and the getting-started
guide's shell commands must write only under ``out/`` (the repository root
stays clean), and every ``graphslam eigenray`` example in the README and
docs/ must succeed on the cast it names.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
TOURS = [README, ROOT / "docs" / "getting-started.md"]
MKDOCS = Path(sys.executable).with_name("mkdocs")

# Options of the commands in the README and the guides whose value is a path written to.
OUTPUT_OPTIONS = {
    "--out",
    "--figure",
    "--template",
    "--journal",
    "--output-dir",
    "--bag",
    "--geotiff",
    "--soundings",
    "--contacts",
}


def _shell_blocks(path: Path) -> list[str]:
    """The lines of a Markdown file's fenced ``sh``/``bash``/``console`` blocks."""
    text = path.read_text(encoding="utf-8")
    blocks = re.findall(r"^```(?:sh|bash|shell|console)\n(.*?)^```", text, flags=re.M | re.S)
    lines = []
    for block in blocks:
        for line in block.splitlines():
            line = line.strip().removeprefix("$ ")
            if line and not line.startswith("#"):
                lines.append(line)
    return lines


def _written_paths(line: str) -> list[str]:
    """Paths a shell line writes: output options, ``mkdir`` arguments, redirections."""
    tokens = shlex.split(line, comments=True)
    paths = []
    for i, token in enumerate(tokens):
        name, eq, value = token.partition("=")
        if name in OUTPUT_OPTIONS:
            paths.append(value if eq else tokens[i + 1])
        elif token in (">", ">>", "2>", "&>") and i + 1 < len(tokens):
            paths.append(tokens[i + 1])
        elif re.fullmatch(r"\d?>>?\S+", token):
            paths.append(token.lstrip("0123456789>"))
    if tokens[:1] == ["mkdir"]:
        paths += [t for t in tokens[1:] if not t.startswith("-")]
    return paths


def _tour_lines() -> list[tuple[str, str]]:
    return [(p.name, line) for p in TOURS for line in _shell_blocks(p)]


@pytest.mark.parametrize(("page", "line"), _tour_lines(), ids=lambda v: str(v)[:60])
def test_tour_commands_write_only_under_out(page, line):
    for path in _written_paths(line):
        assert Path(path).parts[0] == "out", f"{page}: {line!r} writes {path!r} outside out/"


def test_the_readme_gives_the_two_commands_and_a_tour_under_out():
    lines = _shell_blocks(README)
    assert "make run" in lines[0]
    assert "make test" in lines[1]
    writes = [p for line in lines for p in _written_paths(line)]
    assert len(writes) >= 4, writes  # simulate, smooth, the notebook: all under out/
    assert all(Path(p).parts[0] == "out" for p in writes), writes


def test_readme_links_resolve():
    """The README is not part of the site (its links are not checked by the build)."""
    text = README.read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)#\s]+)", text)
    assert links
    for link in links:
        if "://" not in link:
            assert (ROOT / link).exists(), link


def test_written_paths_parser():
    assert _written_paths("graphslam simulate x --out out/a.nc --figure=out/b.png") == [
        "out/a.nc",
        "out/b.png",
    ]
    assert _written_paths("graphslam scenarios > list.txt") == ["list.txt"]
    assert _written_paths("mkdir -p out/tour") == ["out/tour"]


def _eigenray_examples() -> list[tuple[str, str]]:
    pages = [README, *sorted((ROOT / "docs").glob("*.md"))]
    return [
        (p.name, line)
        for p in pages
        for line in _shell_blocks(p)
        if line.startswith(("graphslam eigenray", ".venv/bin/graphslam eigenray"))
    ]


@pytest.mark.parametrize(("page", "line"), _eigenray_examples(), ids=lambda v: str(v)[:40])
def test_eigenray_examples_run_on_the_cast_they_name(page, line, monkeypatch, capsys):
    from graphslam.cli import main

    monkeypatch.chdir(ROOT)
    argv = shlex.split(line, comments=True)[1:]
    status = main(argv)
    captured = capsys.readouterr()
    assert status == 0, f"{page}: {line!r}: {captured.err}"
    assert re.search(r"^(up|down)-\d", captured.out, flags=re.M), captured.out


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run(
        [str(MKDOCS), "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    log = done.stdout + done.stderr
    assert done.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    return out


def test_site_builds_strictly_with_every_page(site):
    for page in ("index.html", "getting-started/index.html", "cli/index.html"):
        assert (site / page).is_file(), page
    for api in ("acoustics", "missionlog", "backend", "baselines", "studies", "factors"):
        assert (site / "api" / api / "index.html").is_file(), api
    assert not (ROOT / "site").exists()  # the site goes to out/site, never the root


def test_cli_reference_lists_every_command(site):
    from graphslam.cli import _parser

    page = (site / "cli" / "index.html").read_text(encoding="utf-8")
    sub = next(a for a in _parser()._actions if hasattr(a, "choices") and a.choices)
    for name in sub.choices:
        assert f"graphslam {name}" in page, name


def test_rendered_notebooks_show_their_stored_figures(site):
    notebooks = sorted((ROOT / "notebooks").glob("*.ipynb"))
    assert len(notebooks) == 6
    for nb in notebooks:
        page = site / "notebooks" / nb.stem / "index.html"
        assert page.is_file(), nb.name
        cells = json.loads(nb.read_text(encoding="utf-8"))["cells"]
        figures = sum(
            "image/png" in out.get("data", {}) for c in cells for out in c.get("outputs", [])
        )
        shown = page.read_text(encoding="utf-8").count("data:image/png")
        assert shown >= figures, f"{nb.name}: {figures} stored figures, {shown} on the page"
