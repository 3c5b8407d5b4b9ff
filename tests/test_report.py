"""report.html: parsed back, every figure and table is there and says what the run wrote."""

from __future__ import annotations

import base64
import json
import math
from html.parser import HTMLParser
from pathlib import Path

import pytest

from graphslam.backend.graph import SmootherConfig
from graphslam.backend.metrics import anees_outside
from graphslam.scenarios.config import scenario_with_overrides
from graphslam.studies.report import FIGURES, METRIC_COLUMNS, metrics_rows

PNG = b"\x89PNG\r\n\x1a\n"


class Page(HTMLParser):
    """Tables (by id: heads and rows of (text, class)), images, links and foreign tags."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, dict] = {}
        self.images: list[dict] = []
        self.links: list[str] = []
        self.foreign: list[str] = []
        self._table = None
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag in ("script", "link", "iframe", "object"):
            self.foreign.append(tag)
        if tag == "table":
            self._table = self.tables.setdefault(a.get("id", ""), {"heads": [], "rows": []})
        elif tag == "tr" and self._table is not None:
            self._table["rows"].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = [tag, "", a.get("class", "")]  # kind, text, class
        elif tag == "img":
            self.images.append(a)
        elif tag == "a":
            self.links.append(a.get("href", ""))

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1] += data

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            _, text, cls = self._cell
            self._table["rows"][-1].append((text, cls))
            self._cell = None
        elif tag == "table":
            self._table = None


def _parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    for table in page.tables.values():
        if table["rows"]:
            table["heads"] = [text for text, _ in table["rows"][0]]
            table["body"] = table["rows"][1:]
    return page


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from graphslam.studies.run import run_methods

    log = scenario_with_overrides(
        "seed-4.1-nav-correction", {"trajectory": {"duration_s": 12.0}}
    ).simulate(seed=1)
    out = tmp_path_factory.mktemp("report")
    config = SmootherConfig().with_options(seabed=False)
    result = run_methods(log, ["dead-reckoning", "isam2"], out, config=config,
                         context={"command": "graphslam run (test)"})
    return result, _parse(out / "report.html")


def test_every_figure_is_embedded_as_the_png_written(run):
    result, page = run
    figures = [key for key, _ in FIGURES if key in result.files]
    assert len(figures) == 5  # track, errors, ssp, eigenrays and chart
    assert len(page.images) == len(figures)
    for key, image in zip(figures, page.images, strict=True):
        head, data = image["src"].split(",", 1)
        assert head == "data:image/png;base64"
        png = base64.b64decode(data, validate=True)
        assert png[:8] == PNG
        assert png == Path(result.files[key]).read_bytes()
        assert image["alt"] == Path(result.files[key]).name
    assert page.foreign == []  # self-contained: no scripts, style sheets or frames


def test_metrics_table_holds_the_numbers_and_marks_inconsistent_anees(run):
    result, page = run
    table = page.tables["metrics"]
    assert table["heads"][0] == "method"
    assert "position ANEES [95 %]" in table["heads"]
    rows = {cells[0][0]: dict(zip(table["heads"], cells, strict=True)) for cells in table["body"]}
    assert list(rows) == ["dead-reckoning", "isam2"]
    for method, cells in rows.items():
        m = result.metrics[method]
        assert cells["pos RMSE (m)"][0] == f"{m['position_rmse_m']:.2f}"
        assert cells["run time (s)"][0] == f"{m['run_time_s']:.2f}"
        text, cls = cells["position ANEES [95 %]"]
        assert text.startswith(f"{m['position_anees']:.3g}")
        assert text.endswith(f"[{m['position_anees_lower']:.2f}, {m['position_anees_upper']:.2f}]")
        assert ("*" in text) == (cls == "out") == anees_outside(m)
    p99 = rows["isam2"]["p99 latency (ms)"][0]
    assert p99 == f"{1e3 * result.metrics['isam2']['latency_p99_s']:.1f}"


def test_anees_marks_follow_the_interval():
    inside = {"position_anees": 1.0, "position_anees_lower": 0.8, "position_anees_upper": 1.2}
    low = dict(inside, position_anees=0.17)
    high = dict(inside, position_anees=1250.0)
    heads, rows = metrics_rows({"a": inside, "b": low, "c": high, "d": {}})
    col = heads.index("position ANEES [95 %]")
    assert [r[col] for r in rows] == [
        ("1 [0.80, 1.20]", ""),
        ("0.17* [0.80, 1.20]", "out"),
        ("1.25e+03* [0.80, 1.20]", "out"),
        ("–", ""),
    ]
    assert len(heads) == 1 + len(METRIC_COLUMNS) + 3


def test_faults_timings_configuration_and_files(run):
    result, page = run
    faults = page.tables["faults"]["body"]
    assert [row[0][0] for row in faults][:1] == ["mission log"]
    assert {row[0][0] for row in faults} == {"mission log", "dead-reckoning", "isam2"}
    timings = {row[0][0]: float(row[1][0]) for row in page.tables["timings"]["body"]}
    assert list(timings) == list(result.timings)
    for stage, seconds in result.timings.items():
        assert math.isclose(timings[stage], seconds, abs_tol=0.006)
    assert "numba kernels" in timings
    config = {row[0][0]: row[1][0] for row in page.tables["configuration"]["body"]}
    assert config["seabed.enabled"] == "False"
    assert config["huber_k"] == "3.0"
    head = {row[0][0]: row[1][0] for row in page.tables["run"]["rows"]}
    assert head["command"] == "graphslam run (test)"
    assert head["methods"] == "dead-reckoning, isam2"
    linked = set(page.links)
    assert {Path(p).name for k, p in result.files.items() if k != "report"} <= linked
    # The manifest lists the same files by name, the report among them.
    manifest = json.loads((result.out_dir / "run.json").read_text())
    assert manifest["files"]["report"] == "report.html"
    assert manifest["kernels"] == json.loads((result.out_dir / "metrics.json").read_text())[
        "kernels"
    ]
