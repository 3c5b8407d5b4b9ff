"""MkDocs hooks: the pages the site builds from the code instead of from docs/.

Two kinds of page are not stored under docs/:

- ``cli.md``, the command-line reference, written at every build from the
  parser the ``graphslam`` command itself uses (``graphslam.cli._parser``),
  so the reference cannot drift from the code;
- the six notebooks, taken from ``notebooks/*.ipynb`` where they live (the
  jupytext pairs are edited there) and rendered by mkdocs-jupyter from the
  outputs stored in them; the build never executes a notebook.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent
NOTEBOOKS = ROOT / "notebooks"
HELP_COLUMNS = "100"  # argparse wraps to $COLUMNS: fixed, so the page is the same everywhere


def cli_reference() -> str:
    """The command-line reference page (Markdown) from ``graphslam.cli._parser()``."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_COLUMNS
    try:
        from graphslam.cli import _parser

        parser = _parser()
        lines = [
            "# Command-line reference",
            "",
            "Generated from the `graphslam` command's own argument parser at every build of",
            "this site (`graphslam COMMAND --help` prints the same text). Every command",
            "reports bad input as one line `graphslam: error: ...` and exits with status 2.",
            "",
            "```text",
            parser.format_help().rstrip(),
            "```",
            "",
        ]
        for name, sub in _subcommands(parser):
            lines += _command_section(name, sub, level=2)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(lines)


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices.items())
    return []


def _command_section(name: str, parser: argparse.ArgumentParser, level: int) -> list[str]:
    lines = [
        f"{'#' * level} `{parser.prog}`",
        "",
        "```text",
        parser.format_help().rstrip(),
        "```",
        "",
    ]
    for sub_name, sub in _subcommands(parser):
        lines += _command_section(sub_name, sub, level + 1)
    return lines


@event_priority(100)  # before mkdocs-jupyter's on_files wraps the notebooks as pages
def on_files(files: Files, config) -> Files:
    files.append(File.generated(config, "cli.md", content=cli_reference()))
    for notebook in sorted(NOTEBOOKS.glob("*.ipynb")):
        files.append(
            File(
                f"notebooks/{notebook.name}",
                src_dir=str(ROOT),
                dest_dir=config["site_dir"],
                use_directory_urls=config["use_directory_urls"],
            )
        )
    return files
