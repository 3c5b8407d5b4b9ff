"""Monte-Carlo comparison studies: methods × scenarios × seeds, into one NetCDF Dataset.

A study file (TOML, see :func:`parse_study`) names the estimators, the
scenarios (presets or files, optionally with a few keys overridden, e.g. a
shorter duration), the number of Monte-Carlo seeds and a root seed.
:func:`study_records` expands it into plain frozen :class:`RunRecord`\\ s —
one per (scenario, method, run) — whose seeds come from
``numpy.random.SeedSequence(root_seed).spawn(n_seeds)``: run ``i`` of every
scenario and method uses the same seed, so the methods are compared on the
same simulated missions (common random numbers), and raising ``n_seeds``
keeps the runs already drawn.

:func:`execute_record` is the whole job of one worker: it rebuilds the
scenario from the TOML text in the record, simulates, runs the estimator
and scores it (:func:`graphslam.backend.metrics.metrics`, with the chart
errors and the IHO S-44 orders the soundings actually meet), returning a
small :class:`xarray.Dataset`. Nothing GTSAM crosses a process boundary —
solvers and Python factors do not pickle; the record and the result do.
:func:`run_study` maps it over the records with joblib on this machine or,
given a scheduler address, over a Dask distributed cluster (the same
function on the same records, so the same numbers), writes each finished
run to ``DIR/runs/`` (a restarted study skips the runs already there),
merges them into ``DIR/study.nc`` (dimensions run × method × time) and
writes the summary table (:func:`summary_table`) as Markdown and CSV.
Estimation and scoring live in the layers below; this module only
orchestrates.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
import os
import time
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from graphslam.backend import s44
from graphslam.backend.graph import SmootherConfig
from graphslam.scenarios.config import scenario_text

logger = logging.getLogger(__name__)

#: Metrics that measure the machine, not the estimate: excluded from
#: reproducibility comparisons (attribute ``timing = 1`` in the Dataset).
TIMING_VARIABLES = (
    "run_time_s",
    "run_time_per_ping_s",
    "latency_p50_s",
    "latency_p90_s",
    "latency_p99_s",
    "latency_max_s",
    "compile_s",
)
#: Per-ping variables (dimension ``time``: the ping index).
TIME_VARIABLES = (
    "position_error_m",
    "position_horizontal_error_m",
    "position_depth_error_m",
    "position_sigma_m",
)


# ---------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class StudyConfig:
    """A validated study: what to run (see :func:`parse_study` for the file).

    Attributes
    ----------
    name : str
    description : str
    source : str
        Where it was read from (for messages).
    methods : tuple of str
        Names in :data:`graphslam.studies.run.METHODS`.
    scenarios : tuple of str
        Scenario labels (preset names or file stems), in order.
    scenario_toml : tuple of str
        The TOML text of each scenario with the study's overrides applied.
    n_seeds : int
        Monte-Carlo runs per scenario and method.
    root_seed : int
        Root of the seed tree (``SeedSequence(root_seed).spawn(n_seeds)``).
    method_options : tuple of (str, tuple of (str, value))
        Per method, :class:`~graphslam.backend.graph.SmootherConfig` fields to set.
    chart : bool
        Re-invert the fan for the chart errors and S-44 orders (costs a few
        ray traces per fan cell).
    """

    name: str
    description: str = ""
    source: str = "<string>"
    methods: tuple[str, ...]
    scenarios: tuple[str, ...]
    scenario_toml: tuple[str, ...]
    n_seeds: int
    root_seed: int = 0
    method_options: tuple[tuple[str, tuple[tuple[str, object], ...]], ...] = ()
    chart: bool = True


_STUDY_KEYS = ("name", "description", "methods", "scenarios", "n_seeds", "root_seed", "chart")
_TABLES = ("study", "method_options", "scenario_overrides")


def _method_options(where: str, table) -> tuple[tuple[str, object], ...]:
    """A method's options as sorted (name, value) pairs, checked by SmootherConfig.

    Names as :meth:`SmootherConfig.with_options` takes them: top-level
    fields, ``"part.field"``, a nested table per part, or the flat names of
    earlier versions; nested tables are flattened to ``"part.field"``.
    """
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: must be a table of SmootherConfig options, got {table!r}")
    out = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            out.extend((f"{key}.{k}", v) for k, v in value.items())
        else:
            out.append((key, value))
    out = [(k, tuple(v) if isinstance(v, list) else v) for k, v in out]
    try:
        SmootherConfig().with_options(dict(out))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from exc
    return tuple(sorted(out))


def _int(where: str, key: str, value, *, minimum: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{where}: key '{key}' must be an integer >= {minimum}, got {value!r}")
    return value


def _names(where: str, key: str, value) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, str) and v for v in value)
    ):
        raise ValueError(f"{where}: key '{key}' must be a non-empty list of names, got {value!r}")
    if len(set(value)) != len(value):
        raise ValueError(f"{where}: key '{key}' lists a name twice: {value!r}")
    return tuple(value)


def parse_study(text: str, *, source: str = "<string>", base_dir=None) -> StudyConfig:
    """Validate a study file written in TOML.

    The file has a ``[study]`` table::

        [study]
        name = "smoke"                          # default: the file stem
        description = "..."
        methods = ["dead-reckoning", "isam2"]   # names in METHODS
        scenarios = ["seed-4.1-nav-correction"] # presets or .toml files (relative to the file)
        n_seeds = 2                             # Monte-Carlo runs per scenario and method
        root_seed = 2026                        # SeedSequence root (default 0)
        chart = true                            # chart errors and S-44 orders (default true)

    optional per-method :class:`~graphslam.backend.graph.SmootherConfig`
    fields::

        [method_options.fixed-lag]
        fixed_lag_s = 30.0

    and optional scenario overrides, merged key by key into the scenario
    file (the study's "size": a shorter mission, fewer contacts) and then
    validated as any scenario is::

        [scenario_overrides."seed-4.1-nav-correction".trajectory]
        duration_s = 9.0

    Raises
    ------
    ValueError
        Naming the file, the table and the key: unknown tables or keys,
        wrong types, unknown methods or scenarios, bad option values, and
        scenario overrides the scenario schema rejects.
    """
    from graphslam.studies.run import METHODS

    base = Path(base_dir) if base_dir is not None else Path.cwd()
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from exc
    unknown = sorted(set(doc) - set(_TABLES))
    if unknown:
        raise ValueError(
            f"{source}: unknown table [{unknown[0]}] (known: {', '.join(_TABLES)})"
        )
    head = doc.get("study")
    where = f"{source}: [study]"
    if not isinstance(head, Mapping):
        raise ValueError(f"{where} table is required (keys: {', '.join(_STUDY_KEYS)})")
    extra = sorted(set(head) - set(_STUDY_KEYS))
    if extra:
        raise ValueError(f"{where} unknown key '{extra[0]}' (known: {', '.join(_STUDY_KEYS)})")
    for key in ("methods", "scenarios", "n_seeds"):
        if key not in head:
            raise ValueError(f"{where} key '{key}' is required")
    methods = _names(where, "methods", head["methods"])
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(
            f"{where} key 'methods': unknown method '{bad[0]}' (methods: {', '.join(METHODS)})"
        )
    scenario_names = _names(where, "scenarios", head["scenarios"])
    n_seeds = _int(where, "n_seeds", head["n_seeds"], minimum=1)
    root_seed = _int(where, "root_seed", head.get("root_seed", 0), minimum=0)
    chart = head.get("chart", True)
    if not isinstance(chart, bool):
        raise ValueError(f"{where} key 'chart' must be true or false, got {chart!r}")
    for key in ("name", "description"):
        if key in head and not isinstance(head[key], str):
            raise ValueError(f"{where} key '{key}' must be a string, got {head[key]!r}")

    options_doc = doc.get("method_options", {})
    if not isinstance(options_doc, Mapping):
        raise ValueError(f"{source}: [method_options] must be a table of tables")
    options = []
    for method, table in options_doc.items():
        w = f"{source}: [method_options.{method}]"
        if method not in methods:
            raise ValueError(f"{w} '{method}' is not one of the study's methods {list(methods)}")
        options.append((method, _method_options(w, table)))

    overrides = doc.get("scenario_overrides", {})
    if not isinstance(overrides, Mapping):
        raise ValueError(f"{source}: [scenario_overrides] must be a table of tables")
    for name in overrides:
        if name not in scenario_names:
            raise ValueError(
                f"{source}: [scenario_overrides.{name}] '{name}' is not one of the study's "
                f"scenarios {list(scenario_names)}"
            )
    labels, texts = [], []
    from graphslam.scenarios.config import parse_scenario

    for name in scenario_names:
        w = f"{source}: [scenario_overrides.{name}]"
        override = overrides.get(name, {})
        if not isinstance(override, Mapping):
            raise ValueError(f"{w} must be a table of scenario tables")
        label, text = scenario_text(name, override, base, f"{source}: [study] scenarios")
        try:
            parse_scenario(text, source=f"{label}.toml with {source} overrides")
        except ValueError as exc:
            raise ValueError(f"{w}: {exc}") from exc
        if label in labels:
            raise ValueError(f"{where} key 'scenarios': two scenarios are named '{label}'")
        labels.append(label)
        texts.append(text)
    return StudyConfig(
        name=head.get("name", Path(source).stem),
        description=head.get("description", ""),
        source=source,
        methods=methods,
        scenarios=tuple(labels),
        scenario_toml=tuple(texts),
        n_seeds=n_seeds,
        root_seed=root_seed,
        method_options=tuple(options),
        chart=chart,
    )


def load_study(path) -> StudyConfig:
    """Read and validate a study file (:func:`parse_study`); scenario paths are relative to it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read study file: {exc.strerror}") from exc
    return parse_study(text, source=str(path), base_dir=path.parent)


# ---------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class RunRecord:
    """One unit of work: a method on one simulated mission. Plain values only: it pickles.

    Attributes
    ----------
    scenario : str
        Scenario label.
    scenario_toml : str
        The scenario file's text (overrides applied): a worker needs nothing else.
    method : str
    method_options : tuple of (str, value)
        SmootherConfig fields to set.
    run : int
        Monte-Carlo index (0 … n_seeds − 1).
    seed : int
        The simulation seed of run ``run`` (the same for every scenario and method).
    chart : bool
        Score the chart (errors, S-44 orders) too.
    """

    scenario: str
    scenario_toml: str
    method: str
    method_options: tuple[tuple[str, object], ...] = ()
    run: int
    seed: int
    chart: bool = True

    @property
    def key(self) -> str:
        """File-name key: ``<scenario>__<method>__run<NNNN>``."""
        return f"{self.scenario}__{self.method}__run{self.run:04d}"

    def fingerprint(self) -> str:
        """Everything that decides the result, as JSON (a stored run is reused only if equal)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True, default=list)


def run_seeds(root_seed: int, n_seeds: int) -> list[int]:
    """The simulation seed of each run: one 32-bit word of each ``SeedSequence.spawn`` child.

    Child ``i`` depends only on the root and ``i``, so run ``i``'s seed does
    not change when more runs are added.

    >>> run_seeds(2026, 3) == run_seeds(2026, 5)[:3]
    True
    """
    children = np.random.SeedSequence(root_seed).spawn(n_seeds)
    return [int(c.generate_state(1, dtype=np.uint32)[0]) for c in children]


def study_records(config: StudyConfig) -> list[RunRecord]:
    """Every (scenario, method, run) of the study, in scenario, run, method order."""
    seeds = run_seeds(config.root_seed, config.n_seeds)
    options = dict(config.method_options)
    return [
        RunRecord(
            scenario=label,
            scenario_toml=text,
            method=method,
            method_options=options.get(method, ()),
            run=run,
            seed=seeds[run],
            chart=config.chart,
        )
        for label, text in zip(config.scenarios, config.scenario_toml, strict=True)
        for run in range(config.n_seeds)
        for method in config.methods
    ]


# ---------------------------------------------------------------------------
# one run (the worker's job)
# ---------------------------------------------------------------------------


def execute_record(record: RunRecord) -> xr.Dataset:
    """Simulate, estimate and score one record; everything is rebuilt from the record.

    Returns
    -------
    xarray.Dataset
        Dimension ``time`` (ping index): ``time_s`` and the per-ping
        :data:`TIME_VARIABLES` — the 3-D, horizontal and depth position
        error (m, estimated minus true; the 3-D one as a magnitude) and
        ``position_sigma_m`` = √trace of the position covariance (m, the
        estimator's own 1σ of the 3-D error). Scalars: every numeric entry
        of :func:`graphslam.backend.metrics.metrics` (booleans as 0/1),
        ``run_time_per_ping_s``, ``s44_met_<order>`` (1 when at least 95 %
        of the re-inverted soundings lie within the order's TVU and THU at
        their true depth, NaN without a chart) and ``s44_order_met`` (the
        strictest such order, or "none"), ``compile_s`` (the numba kernels this
        process compiled or loaded for the method before its clock started: the
        first run of a worker pays it, later ones find them ready). Warnings
        logged during the run are prefixed with its key. Attributes: the record, and
        ``error`` — empty, or the exception that stopped the estimator or its
        scoring (then the Dataset has no metrics and no pings; the run counts
        as failed and is run again on restart). A scenario that cannot be
        simulated raises: that is a bad study, not a bad run.
    """
    from graphslam.backend.metrics import metrics, truth_estimate
    from graphslam.scenarios.config import parse_scenario
    from graphslam.studies.kernels import prepare_kernels
    from graphslam.studies.progress import method_warnings
    from graphslam.studies.run import METHODS

    attrs = {
        "scenario": record.scenario,
        "method": record.method,
        "run": record.run,
        "seed": record.seed,
        "record": record.fingerprint(),
        "error": "",
    }
    scenario = parse_scenario(record.scenario_toml, source=f"{record.scenario}.toml")
    log = scenario.simulate(seed=record.seed)
    config = SmootherConfig().with_options(dict(record.method_options))
    kernels = prepare_kernels([record.method])  # before the estimator's clock starts
    try:
        with method_warnings(record.key):
            est = METHODS[record.method](log, config, None)
            chart = record.chart and len(log.fan) > 0 and bool(np.isfinite(est.ssp_speed_mps).all())
            scores = metrics(log, est, chart=chart)
    except Exception as exc:  # one failed run must not sink a study
        # The failure is the result of this run: recorded, counted in the
        # summary, and tried again when the study is restarted.
        logger.warning("%s (seed %d) failed: %s: %s", record.key, record.seed,
                       type(exc).__name__, exc)
        attrs["error"] = f"{type(exc).__name__}: {exc}"
        empty = np.zeros(0)
        return xr.Dataset({name: ("time", empty) for name in ("time_s", *TIME_VARIABLES)},
                          attrs=attrs)
    k = max(int(scores["n_pings"]), 1)
    scores["run_time_per_ping_s"] = scores["run_time_s"] / k
    scores["compile_s"] = kernels["compile_s"]
    scores.update(s44.orders_met_by_errors(scores))

    err = est.position_m - truth_estimate(log).position_m
    cov = np.asarray(est.position_cov_m2, dtype=float)
    data = {
        "time_s": ("time", np.asarray(est.time_s, dtype=float)),
        "position_error_m": ("time", np.linalg.norm(err, axis=1)),
        "position_horizontal_error_m": ("time", np.hypot(err[:, 0], err[:, 1])),
        "position_depth_error_m": ("time", err[:, 2]),
        "position_sigma_m": ("time", np.sqrt(np.trace(cov, axis1=1, axis2=2))),
    }
    for name, value in scores.items():
        if name == "method":
            continue
        if isinstance(value, str):
            data[name] = ((), value)
        elif isinstance(value, bool | int | float | np.number | np.bool_):
            data[name] = ((), float(value))
    return xr.Dataset(data, attrs=attrs)


# ---------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class StudyResult:
    """What :func:`run_study` did and where it wrote.

    Attributes
    ----------
    dataset : xarray.Dataset
        Every run merged (see :func:`merge_runs`).
    out_dir : Path
    files : dict of str -> str
        ``dataset`` (study.nc), ``summary_md``, ``summary_csv``.
    executed : tuple of str
        Keys of the records run this time.
    skipped : tuple of str
        Keys of the records found done in ``out_dir/runs`` and reused.
    """

    dataset: xr.Dataset
    out_dir: Path
    files: dict
    executed: tuple[str, ...]
    skipped: tuple[str, ...]


def _run_path(out: Path, record: RunRecord) -> Path:
    return out / "runs" / f"{record.key}.nc"


def _is_done(path: Path, record: RunRecord) -> bool:
    if not path.exists():
        return False
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return ds.attrs.get("record") == record.fingerprint() and not ds.attrs.get("error")
    except (OSError, ValueError) as exc:
        logger.warning("%s: unreadable, running it again (%s)", path, exc)
        return False


def _save_run(ds: xr.Dataset, path: Path) -> None:
    # Write then rename: a study killed mid-write leaves no half file to "skip".
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def _results(
    records: Sequence[RunRecord], *, n_jobs: int, scheduler: str | None
) -> Iterator[tuple[int, xr.Dataset]]:
    """(index, result) of each record as it finishes: joblib here, or a Dask cluster."""
    if not records:
        return
    if scheduler is not None:
        from dask.distributed import Client, as_completed

        with Client(scheduler) as client:
            futures = client.map(execute_record, list(records), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                yield index[future.key], future.result()
                future.release()
        return
    from graphslam.studies.workers import local_results

    def job(i: int, record: RunRecord) -> tuple[int, xr.Dataset]:
        return i, execute_record(record)

    if n_jobs == 1:  # in process: no worker start-up, and easy to debug
        for i, record in enumerate(records):
            yield job(i, record)
        return
    # Workers that end with this process, even after kill -9 (graphslam.studies.workers).
    yield from local_results(job, records, n_jobs)


def run_study(
    config: StudyConfig,
    out_dir,
    *,
    n_jobs: int = -1,
    scheduler: str | None = None,
    progress=True,
) -> StudyResult:
    """Run every record not already done, then merge and summarize.

    Parameters
    ----------
    config : StudyConfig
    out_dir : path
        Created if needed. ``runs/<key>.nc`` per record, ``study.nc`` (the
        merged Dataset), ``summary.md`` and ``summary.csv``.
    n_jobs : int, default -1
        joblib workers on this machine (-1: one per core; 1: in this process).
    scheduler : str, optional
        A Dask distributed scheduler address (``tcp://host:8786``): run the
        records on that cluster instead (``n_jobs`` is then ignored).
        Workers need the package installed; results come back to this
        process, which alone writes files.
    progress : bool or callable, default True
        True: a tqdm bar when stderr is a terminal, else a line a minute
        (:func:`graphslam.studies.progress.progress_factory`); or such a factory.

    Returns
    -------
    StudyResult

    Notes
    -----
    ``out_dir/study.json`` names the study (``graphslam study`` refuses a
    folder holding another one, :mod:`graphslam.studies.outputs`). SIGTERM
    and SIGHUP end the study like Ctrl-C; on either, or any error, the local
    workers are killed before the exception propagates
    (:mod:`graphslam.studies.workers`).
    """
    from graphslam.studies.outputs import STUDY_MANIFEST
    from graphslam.studies.progress import progress_factory, stage
    from graphslam.studies.workers import ending_on_signals

    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    manifest = {"study": config.name, "source": config.source, "methods": list(config.methods),
                "scenarios": list(config.scenarios), "n_seeds": config.n_seeds,
                "root_seed": config.root_seed}
    (out / STUDY_MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    factory = progress if callable(progress) else (progress_factory() if progress else None)
    records = study_records(config)
    todo = [r for r in records if not _is_done(_run_path(out, r), r)]
    skipped = tuple(r.key for r in records if r not in todo)
    if skipped:
        logger.info("%d of %d runs already done in %s", len(skipped), len(records), out)
    executed = []
    t0 = time.perf_counter()
    with (
        ending_on_signals(),
        stage(factory, f"study {config.name}", total=len(todo), unit="run") as bar,
    ):
        for i, ds in _results(todo, n_jobs=n_jobs, scheduler=scheduler):
            _save_run(ds, _run_path(out, todo[i]))
            executed.append(todo[i].key)
            if bar is not None:
                bar.update(1)
    logger.info("%d runs in %.1f s", len(executed), time.perf_counter() - t0)
    runs = [_load_run(_run_path(out, r)) for r in records]
    dataset = merge_runs(runs, config)
    files = {"dataset": str(out / "study.nc")}
    dataset.to_netcdf(out / "study.nc", engine="h5netcdf")
    table = summary_table(dataset)
    files["summary_md"] = str(out / "summary.md")
    (out / "summary.md").write_text(summary_markdown(table, dataset) + "\n", encoding="utf-8")
    files["summary_csv"] = str(out / "summary.csv")
    (out / "summary.csv").write_text(summary_csv(table), encoding="utf-8")
    return StudyResult(
        dataset=dataset,
        out_dir=out,
        files=files,
        executed=tuple(executed),
        skipped=skipped,
    )


def _load_run(path: Path) -> xr.Dataset:
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def merge_runs(runs: Iterable[xr.Dataset], config: StudyConfig) -> xr.Dataset:
    """One Dataset of all runs: dimensions ``run`` × ``method`` × ``time``.

    ``run`` enumerates (scenario, Monte-Carlo run) pairs, with coordinates
    ``scenario``, ``mc_run`` and ``seed``; ``method`` the study's methods;
    ``time`` the ping index (0 … the longest scenario's pings − 1; shorter
    ones NaN-padded). Scalar metrics are (run, method) variables,
    :data:`TIME_VARIABLES` (run, method, time), ``time_s`` (run, time).
    ``failed`` (1 for a run whose estimator raised) and ``error`` (its
    message) are (run, method). Timing variables carry the attribute
    ``timing = 1``.
    """
    runs = list(runs)
    pairs = [(s, r) for s in config.scenarios for r in range(config.n_seeds)]
    row = {p: i for i, p in enumerate(pairs)}
    col = {m: j for j, m in enumerate(config.methods)}
    n_time = max((ds.sizes.get("time", 0) for ds in runs), default=0)
    shape2 = (len(pairs), len(config.methods))
    scalars: dict[str, np.ndarray] = {}
    series = {name: np.full((*shape2, n_time), np.nan) for name in TIME_VARIABLES}
    time_s = np.full((len(pairs), n_time), np.nan)
    seeds = np.zeros(len(pairs), dtype=np.int64)
    failed = np.full(shape2, np.nan)
    errors = np.full(shape2, "", dtype=object)
    for ds in runs:
        i = row[(ds.attrs["scenario"], int(ds.attrs["run"]))]
        j = col[ds.attrs["method"]]
        seeds[i] = int(ds.attrs["seed"])
        failed[i, j] = 1.0 if ds.attrs.get("error") else 0.0
        errors[i, j] = str(ds.attrs.get("error", ""))
        k = ds.sizes.get("time", 0)
        time_s[i, :k] = ds["time_s"].values
        for name in TIME_VARIABLES:
            series[name][i, j, :k] = ds[name].values
        for name, var in ds.data_vars.items():
            if var.ndim:
                continue
            value = var.values.item()
            if name not in scalars:
                scalars[name] = (
                    np.full(shape2, "", dtype=object)
                    if isinstance(value, str)
                    else np.full(shape2, np.nan)
                )
            scalars[name][i, j] = value
    data = {name: (("run", "method"), v) for name, v in sorted(scalars.items())}
    data.update({name: (("run", "method", "time"), v) for name, v in series.items()})
    data["time_s"] = (("run", "time"), time_s)
    data["failed"] = (("run", "method"), failed)
    data["error"] = (("run", "method"), errors)
    coords = {
        "run": np.arange(len(pairs)),
        "method": list(config.methods),
        "time": np.arange(n_time),
        "scenario": ("run", [s for s, _ in pairs]),
        "mc_run": ("run", np.array([r for _, r in pairs], dtype=np.int64)),
        "seed": ("run", seeds),
    }
    ds = xr.Dataset(data, coords=coords)
    for name in TIMING_VARIABLES:
        if name in ds:
            ds[name].attrs["timing"] = 1
    units = {"_m": "m", "_mps": "m s-1", "_s": "s"}
    for name in ds.data_vars:
        for suffix, unit in units.items():
            if name.endswith(suffix):
                ds[name].attrs["units"] = unit
    ds.attrs.update(
        study=config.name,
        description=config.description,
        root_seed=config.root_seed,
        n_seeds=config.n_seeds,
        source=config.source,
    )
    return ds


# ---------------------------------------------------------------------------
# summary
# ---------------------------------------------------------------------------

#: (column heading, Dataset variable, format, scale to the printed unit)
SUMMARY_COLUMNS = (
    ("pos RMSE m", "position_rmse_m", "{:.2f}", 1.0),
    ("final err m", "position_final_error_m", "{:.2f}", 1.0),
    ("contact h m", "contact_horizontal_rmse_m", "{:.2f}", 1.0),
    ("contact z m", "contact_depth_rmse_m", "{:.2f}", 1.0),
    ("SSP RMS m/s", "ssp_rms_mps", "{:.2f}", 1.0),
    ("pos ANEES", "position_anees", "{:.3g}", 1.0),
    ("ms/ping", "run_time_per_ping_s", "{:.1f}", 1e3),
    # Calibration of the chart (graphslam.backend.chart.chart_calibration): % of soundings
    # and of cells whose error against truth lies within their claimed 95 % TVU / THU.
    ("sndg TVU %", "chart_sounding_tvu_coverage", "{:.1f}", 100.0),
    ("sndg THU %", "chart_sounding_thu_coverage", "{:.1f}", 100.0),
    ("cell TVU %", "chart_cell_tvu_coverage", "{:.1f}", 100.0),
    ("cell THU %", "chart_cell_thu_coverage", "{:.1f}", 100.0),
)


def _mean_std(values: np.ndarray) -> tuple[float, float, int]:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, 0
    std = float(np.std(v, ddof=1)) if v.size > 1 else math.nan
    return float(np.mean(v)), std, int(v.size)


def summary_table(ds: xr.Dataset) -> list[dict]:
    """Per scenario and method: mean, sample std (ddof 1) and count of each summary metric.

    Over the Monte-Carlo runs, ignoring NaN (a metric a method does not
    produce, e.g. contacts for dead reckoning). Columns: those of
    :data:`SUMMARY_COLUMNS` as ``<variable>_mean``, ``_std``, ``_n``, and per
    S-44 order ``s44_met_<order>_fraction``: the fraction of runs whose chart
    meets it (NaN without charts), and ``s44_met_<order>_n`` the runs with a chart.

    Returns
    -------
    list of dict
        One row per (scenario, method), keys ``scenario``, ``method``,
        ``n_runs``, ``n_failed`` (runs whose estimator raised; their metrics
        are NaN and so left out) and the columns above.
    """
    rows = []
    scenarios = list(dict.fromkeys(ds["scenario"].values.tolist()))
    for scenario in scenarios:
        sel = ds.isel(run=np.flatnonzero(ds["scenario"].values == scenario))
        for method in ds["method"].values.tolist():
            one = sel.sel({"method": method})  # not sel(method=...): a keyword of sel
            row = {
                "scenario": scenario,
                "method": method,
                "n_runs": int(one.sizes["run"]),
                "n_failed": int(np.nansum(one["failed"].values)) if "failed" in one else 0,
            }
            for _, name, _, _ in SUMMARY_COLUMNS:
                values = one[name].values if name in one else np.full(one.sizes["run"], np.nan)
                row[f"{name}_mean"], row[f"{name}_std"], row[f"{name}_n"] = _mean_std(values)
            for order in s44.DEFAULT_ORDERS:
                name = f"s44_met_{order}"
                values = one[name].values if name in one else np.full(one.sizes["run"], np.nan)
                row[f"{name}_fraction"], _, row[f"{name}_n"] = _mean_std(values)
            rows.append(row)
    return rows


def _cell(mean: float, std: float, spec: str, scale: float) -> str:
    if not math.isfinite(mean):
        return "–"
    text = spec.format(mean * scale)
    if math.isfinite(std):
        text += " ± " + spec.format(std * scale)
    return text


def summary_markdown(rows: list[dict], ds: xr.Dataset | None = None) -> str:
    """The summary as a Markdown table: mean ± std per cell, S-44 as runs meeting each order."""
    heads = ["scenario", "method", "runs", "failed", *(c[0] for c in SUMMARY_COLUMNS)]
    heads += [f"S-44 {o}" for o in s44.DEFAULT_ORDERS]
    lines = []
    if ds is not None:
        lines.append(
            f"Study `{ds.attrs.get('study', '')}`: {ds.attrs.get('n_seeds', '?')} Monte-Carlo "
            f"runs per scenario and method (root seed {ds.attrs.get('root_seed', '?')}); "
            "mean ± sample std over the runs; sndg / cell TVU, THU %: soundings / cells "
            "whose error lies within their own claimed 95 % uncertainty (calibrated: 95); "
            "S-44: runs whose soundings meet the order (≥ 95 % within TVU and THU)."
        )
        lines.append("")
    lines.append("| " + " | ".join(heads) + " |")
    lines.append("|" + "|".join(["---"] * 2 + ["---:"] * (len(heads) - 2)) + "|")
    for row in rows:
        cells = [row["scenario"], row["method"], str(row["n_runs"]), str(row["n_failed"])]
        for _, name, spec, scale in SUMMARY_COLUMNS:
            cells.append(_cell(row[f"{name}_mean"], row[f"{name}_std"], spec, scale))
        for order in s44.DEFAULT_ORDERS:
            f, n = row[f"s44_met_{order}_fraction"], row[f"s44_met_{order}_n"]
            cells.append(f"{round(f * n)}/{n}" if n else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_csv(rows: list[dict]) -> str:
    """The summary rows as CSV (full precision; empty cells for NaN)."""
    buf = io.StringIO()
    if not rows:
        return ""
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(
            {
                k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in row.items()
            }
        )
    return buf.getvalue()
