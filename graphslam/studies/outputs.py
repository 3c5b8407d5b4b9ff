"""Output folders of ``run``, ``smooth`` and ``study``: one writer at a time, no silent overwrite.

:func:`claim_out_dir` is called before any work. It refuses, with one
line naming the folder (the CLI's exit status 2):

- a path that is a file, or a folder that cannot be created or written;
- a folder another graphslam process is writing: it holds an exclusive
  ``flock`` on ``DIR/.graphslam.lock`` for its whole life. The kernel
  drops the lock when that process ends, however it ends (``kill -9``
  included), so a dead holder never blocks anyone;
- for ``run`` and ``smooth``: a folder that already holds a run's outputs
  (``run.json``, ``metrics.json``, ``report.html``, ``*_estimate.npz``, for
  ``run`` also ``mission.nc``) or a study, unless ``force``;
- for ``study``: a folder that holds a run, or a *different* study
  (another study name in ``study.json`` or ``study.nc``), unless ``force``.
  The same study is a resume: its finished runs are kept
  (:func:`graphslam.studies.study.run_study`).

``force`` never shares a folder with a live process: two writers would
still overwrite each other. With ``force``, the files listed in the
earlier run's ``run.json`` are removed first, so that the folder holds one
run, not two mixed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from pathlib import Path

log_ = logging.getLogger(__name__)

LOCK_FILE = ".graphslam.lock"
RUN_MANIFEST = "run.json"
STUDY_MANIFEST = "study.json"


class OutputError(ValueError):
    """An ``--out`` folder that cannot be used (the message names it and says why)."""


def _run_outputs(path: Path, *, with_log: bool) -> list[str]:
    held = [n for n in (RUN_MANIFEST, "metrics.json", "report.html") if (path / n).is_file()]
    if with_log and (path / "mission.nc").is_file():
        held.append("mission.nc")
    estimates = sorted(p.name for p in path.glob("*_estimate.npz"))
    if len(estimates) == 1:
        held.append(estimates[0])
    elif estimates:
        held.append(f"{len(estimates)} estimate files")
    return held


def study_name(path) -> str | None:
    """The name of the study a folder holds (``study.json``, else ``study.nc``), or None."""
    path = Path(path)
    manifest = path / STUDY_MANIFEST
    if manifest.is_file():
        try:
            return str(json.loads(manifest.read_text(encoding="utf-8"))["study"])
        except (OSError, ValueError, KeyError, TypeError):
            return "<unreadable study.json>"
    if (path / "study.nc").is_file():
        import xarray as xr

        try:
            with xr.open_dataset(path / "study.nc", engine="h5netcdf") as ds:
                return str(ds.attrs.get("study", "<unnamed>"))
        except (OSError, ValueError):
            return "<unreadable study.nc>"
    if any((path / "runs").glob("*.nc")):
        return ""  # runs of an unknown study: its fingerprints decide what is reused
    return None


def _holder(lock_path: Path) -> str:
    with contextlib.suppress(OSError, ValueError):
        info = json.loads(lock_path.read_text(encoding="utf-8"))
        since = time.strftime("%H:%M:%S", time.localtime(float(info["started"])))
        return f" (pid {int(info['pid'])}, '{info['command']}', since {since})"
    return ""


class OutDir:
    """A claimed output folder; :meth:`release` (or the end of the process) frees it."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> OutDir:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _remove_previous_run(path: Path) -> None:
    """Remove the files an earlier run listed in its ``run.json`` (names inside ``path`` only)."""
    manifest = path / RUN_MANIFEST
    try:
        files = json.loads(manifest.read_text(encoding="utf-8")).get("files", {})
        names = [Path(str(n)).name for n in files.values()]
    except (OSError, ValueError, AttributeError):
        return
    for name in [*names, RUN_MANIFEST]:
        target = path / name
        if target.is_file() and name != LOCK_FILE:
            target.unlink()


def check_out_path(path) -> Path:
    """``path`` as a Path; raises :class:`OutputError` at once if it (or a parent) is a file."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                what = "is a file" if p == path else f"lies under {p}, a file"
                raise OutputError(
                    f"--out {path}: {what}, not a folder; give a folder to write into"
                )
            break
    return path


def claim_out_dir(
    path,
    *,
    kind: str,
    command: str,
    study: str | None = None,
    force: bool = False,
    resume: bool = False,
) -> OutDir:
    """Check ``path`` as an ``--out`` folder, create it, and lock it for this process.

    Parameters
    ----------
    path : path
    kind : "run", "smooth" or "study"
        What will be written there.
    command : str
        Shown to a second process refused by the lock (e.g. ``"graphslam run"``).
    study : str, optional
        For ``kind="study"``: the study's name (a folder holding it is a resume).
    force : bool, default False
        Overwrite a finished run or use a different study's folder.
    resume : bool, default False
        For ``smooth --online --resume``: the folder holds the run being resumed.

    Returns
    -------
    OutDir
        Holding the lock; release it (or use it as a context manager) when done.

    Raises
    ------
    OutputError
        One line naming the folder and what to do.
    """
    if kind not in ("run", "smooth", "study"):
        raise ValueError(f"claim_out_dir: kind {kind!r} must be 'run', 'smooth' or 'study'")
    from graphslam.backend.journal import lock_exclusive

    path = check_out_path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd = lock_exclusive(path / LOCK_FILE)
    except OSError as exc:
        raise OutputError(
            f"--out {path}: cannot create or write the folder: {exc.strerror or exc}"
        ) from exc
    lock_path = path / LOCK_FILE
    if fd is None:
        raise OutputError(
            f"--out {path}: in use by another graphslam process{_holder(lock_path)}; wait for it "
            "to finish or give another --out"
        )
    try:
        _check_contents(path, kind=kind, study=study, force=force, resume=resume)
        if force and kind != "study":
            _remove_previous_run(path)
        os.ftruncate(fd, 0)
        info = {"pid": os.getpid(), "command": command, "started": time.time()}
        os.pwrite(fd, json.dumps(info).encode(), 0)
    except BaseException:
        os.close(fd)
        raise
    return OutDir(path, fd)


def _check_contents(path: Path, *, kind: str, study: str | None, force: bool, resume: bool) -> None:
    if force or resume:
        return
    held_study = study_name(path)
    if kind == "study":
        held = _run_outputs(path, with_log=False)
        if held:
            raise OutputError(
                f"--out {path}: holds a run ({', '.join(held)}), not a study; pass --force to "
                "write the study there anyway, or give another --out"
            )
        if held_study and held_study != study:
            raise OutputError(
                f"--out {path}: holds study '{held_study}', not '{study}'; its runs would mix "
                "with this one's: pass --force to use it anyway, or give another --out"
            )
        return
    held = _run_outputs(path, with_log=kind == "run")
    if held_study is not None:
        held.append(f"study '{held_study}'" if held_study else "study runs")
    if held:
        raise OutputError(
            f"--out {path}: already holds a run ({', '.join(held)}); pass --force to "
            "overwrite it, or give another --out"
        )
