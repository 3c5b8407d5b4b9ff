"""Product figures: what each panel holds, bands equal to 2σ, no truth, missing products, files."""

import dataclasses

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PathCollection, QuadMesh  # noqa: E402
from numpy.testing import assert_allclose, assert_array_equal  # noqa: E402

from graphslam.backend import chart  # noqa: E402
from graphslam.backend.dead_reckoning import dead_reckoning_estimate  # noqa: E402
from graphslam.backend.metrics import truth_estimate  # noqa: E402
from graphslam.plots import products  # noqa: E402
from graphslam.scenarios.config import load_scenario  # noqa: E402

PANELS = [("east", "position", 0), ("north", "position", 1), ("depth", "position", 2)]
PANELS += [("bias-east", "bias", 0), ("bias-north", "bias", 1)]


@pytest.fixture(scope="module")
def log():
    return load_scenario("seed-4.1-nav-correction").simulate(seed=41)


@pytest.fixture(scope="module")
def dr(log):
    return dead_reckoning_estimate(log.without_truth())


@pytest.fixture(scope="module")
def truth(log):
    return truth_estimate(log)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _band_limits(band, x):
    """(lower, upper) edge of a fill_between band at each of ``x`` (x-direction fill)."""
    verts = np.concatenate([p.vertices for p in band.get_paths()])
    lo, hi = [], []
    for xi in x:
        y = verts[np.isclose(verts[:, 0], xi, rtol=0, atol=1e-9), 1]
        lo.append(y.min())
        hi.append(y.max())
    return np.array(lo), np.array(hi)


# -- errors ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("panel", "what", "i"),
    [(n, w, i) for n, (_, w, i) in enumerate(PANELS)],
    ids=[p[0] for p in PANELS],
)
def test_error_panel_band_is_two_sigma_and_line_is_the_error(log, dr, truth, panel, what, i):
    axes = products.plot_errors(log, {"dead-reckoning": dr, "truth": truth})
    assert len(axes) == 5
    ax = axes[panel]
    # One band and one error line per method, plus the zero line.
    assert len(ax.collections) == 2
    assert len(ax.lines) == 3
    cov = dr.position_cov_m2 if what == "position" else dr.bias_cov
    t = dr.time_s - log.pings.time_s[0]
    lo, hi = _band_limits(ax.collections[0], t)
    assert_allclose(hi, 2.0 * np.sqrt(cov[:, i, i]), rtol=1e-12, atol=1e-12)
    assert_allclose(lo, -2.0 * np.sqrt(cov[:, i, i]), rtol=1e-12, atol=1e-12)
    est = dr.position_m if what == "position" else dr.bias_mps
    ref = truth.position_m if what == "position" else truth.bias_mps
    x, y = ax.lines[0].get_data()
    assert_allclose(x, t)
    assert_allclose(y, est[:, i] - ref[:, i], atol=1e-12)
    assert_allclose(ax.lines[1].get_ydata(), 0.0, atol=1e-9)  # the truth against itself


def test_errors_without_truth_draw_only_the_bands(log, dr):
    axes = products.plot_errors(log.without_truth(), {"dead-reckoning": dr})
    for ax in axes:
        assert len(ax.collections) == 1
        assert len(ax.lines) == 1  # the zero line
    assert "no truth" in axes[0].get_title()


def test_nan_covariance_leaves_out_the_band_not_the_error(log, dr):
    unknown = dataclasses.replace(
        dr, position_cov_m2=np.full(dr.position_cov_m2.shape, np.nan), bias_cov=dr.bias_cov
    )
    axes = products.plot_errors(log, {"dead-reckoning": unknown})
    for ax in axes[:3]:
        assert len(ax.collections) == 0
        assert len(ax.lines) == 2
    assert len(axes[3].collections) == 1


# -- SSP ------------------------------------------------------------------------


def _with_sigma(dr):
    m = dr.ssp_depth_m.size
    return dataclasses.replace(dr, ssp_sigma_mps=np.linspace(0.2, 3.0, m)[None, :])


def test_ssp_band_truth_mean_and_insonified_column(log, dr):
    est = _with_sigma(dr)
    ax = products.plot_ssp(log, {"dead-reckoning": est})
    labels = [line.get_label() for line in ax.lines]
    group = "R3-shelf-break"  # the casts nearest the start (graphslam.backend.graph)
    assert labels == ["truth, last ping", f"mean of {group} casts", "dead-reckoning, last epoch"]
    assert_allclose(ax.lines[0].get_xdata(), log.truth.ssp_speed_mps[-1])
    casts = [p for p, g in zip(log.cast_profiles(), log.casts.group, strict=True) if g == group]
    z_mean = ax.lines[1].get_ydata()
    expected = np.mean([np.interp(z_mean, p.depth_m, p.speed_mps) for p in casts], axis=0)
    assert_allclose(ax.lines[1].get_xdata(), expected, rtol=1e-12)
    # The ±2σ band, read back along depth.
    assert len(ax.collections) == 1
    verts = np.concatenate([p.vertices for p in ax.collections[0].get_paths()])
    for z, c, s in zip(est.ssp_depth_m, est.ssp_speed_mps[0], est.ssp_sigma_mps[0], strict=True):
        x = verts[np.isclose(verts[:, 1], z, rtol=0, atol=1e-9), 0]
        assert_allclose([x.min(), x.max()], [c - 2 * s, c + 2 * s], rtol=1e-12)
    # Column: deepest true fan cell (deeper than the contact at 207.6 m) + 20 m.
    assert_allclose(max(ax.get_ylim()), np.nanmax(log.truth.fan_depth_m) + 20.0)
    assert min(ax.get_ylim()) == 0.0


def test_ssp_without_truth_and_the_group_of_the_last_epoch(log, dr, truth):
    est = dataclasses.replace(dr, info={"eof_group_of_epoch": ["R1-offshore", "R2-gulf-stream"]})
    ax = products.plot_ssp(log.without_truth(), {"dead-reckoning": est, "truth": truth})
    labels = [line.get_label() for line in ax.lines]
    assert labels[0] == "mean of R2-gulf-stream casts"
    assert "truth, last ping" not in labels
    assert len(ax.collections) == 1  # the truth estimate's σ = 0 band; dead reckoning's σ is NaN
    # Without truth the column ends at the deepest estimated contact.
    assert_allclose(max(ax.get_ylim()), truth.contact_m[:, 2].max() + 20.0)
    ax2 = products.plot_ssp(log.without_truth(), {"dead-reckoning": dr}, max_depth_m=150.0)
    assert_allclose(ax2.get_ylim(), (150.0, 0.0))


# -- eigenrays ------------------------------------------------------------------


def test_eigenrays_end_on_the_contact_at_first_and_last_ping(log, dr, truth):
    axes = products.plot_eigenrays(log, {"dead-reckoning": dr, "truth": truth})
    assert len(axes) == 2
    contact = truth.contact_m[0]
    for ax, k in zip(axes, (0, len(log.pings) - 1), strict=True):
        # Truth and the truth estimate; dead reckoning has no contact and gets nothing.
        assert [line.get_label() for line in ax.lines] == ["truth", "truth"]
        assert sum(isinstance(c, PathCollection) for c in ax.collections) == 2
        r = np.hypot(*(contact[:2] - truth.position_m[k, :2]))
        x, z = ax.lines[0].get_data()
        assert_allclose([x[0], z[0]], [0.0, truth.position_m[k, 2]], atol=1e-9)
        assert_allclose([x[-1], z[-1]], [r, contact[2]], atol=0.05)
        assert_allclose(ax.lines[1].get_xydata(), ax.lines[0].get_xydata(), atol=1e-6)
        assert max(ax.get_ylim()) > contact[2]  # depth down


def test_eigenrays_without_truth_or_contacts(log, dr, truth):
    axes = products.plot_eigenrays(log.without_truth(), {"truth": truth})
    assert [len(ax.lines) for ax in axes] == [1, 1]
    axes = products.plot_eigenrays(log.without_truth(), {"dead-reckoning": dr})
    assert [len(ax.lines) for ax in axes] == [0, 0]
    assert axes[0].texts[0].get_text() == "no contact"


# -- chart ----------------------------------------------------------------------


def _hand_chart(depth_offset_m=0.0):
    n = 4
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = 1.0
    cov[:, 2, 2] = np.array([0.1, 0.2, 0.2, 0.1]) ** 2
    s = chart.Soundings(
        fan_index=np.arange(n),
        ping_index=np.zeros(n, dtype=int),
        east_m=[5.0, 10.0, 20.0, 30.0],
        north_m=[5.0, 5.0, 20.0, 5.0],
        depth_m=np.array([100.0, 101.0, 102.0, 50.0]) + depth_offset_m,
        range_m=np.full(n, 100.0),
        cov_m2=cov,
        cov_position_m2=np.zeros((n, 3, 3)),
        cov_measurement_m2=cov,
        cov_ssp_m2=np.zeros((n, 3, 3)),
        method="hand",
    )
    return chart.grid_chart(s, cell_m=25.0, bounds=(0.0, 75.0, 0.0, 25.0))


def test_chart_panels_hold_the_depth_and_the_s44_flags():
    ds = _hand_chart()
    ax_d, ax_o = products.plot_chart(ds, title="hand")
    (mesh_d,) = [c for c in ax_d.collections if isinstance(c, QuadMesh)]
    (mesh_o,) = [c for c in ax_o.collections if isinstance(c, QuadMesh)]
    depth = np.ma.getdata(mesh_d.get_array()).reshape(ds.depth.shape)
    mask = np.ma.getmaskarray(mesh_d.get_array()).reshape(ds.depth.shape)
    assert_array_equal(mask, np.isnan(ds.depth.values))  # the empty cell is blank
    assert_allclose(depth[~mask], ds.depth.values[~mask])
    assert_array_equal(np.asarray(mesh_o.get_array()).reshape(ds.s44_order.shape), ds.s44_order)
    bar = mesh_o.colorbar
    meanings = ds.s44_order.attrs["flag_meanings"].split()
    assert [t.get_text() for t in bar.ax.get_yticklabels()] == [
        m.replace("_", " ") for m in meanings
    ]
    assert ax_o.get_title() == "hand: S-44 order met"


def test_charts_of_several_methods_share_the_depth_scale():
    charts = {"a": _hand_chart(), "b": _hand_chart(depth_offset_m=30.0)}
    axes = products.plot_charts(charts)
    assert axes.shape == (2, 2)
    shallowest = float(np.nanmin(charts["a"].depth.values))
    deepest = float(np.nanmax(charts["b"].depth.values))
    for row in axes:
        (mesh,) = [c for c in row[0].collections if isinstance(c, QuadMesh)]
        assert_allclose(mesh.get_clim(), (shallowest, deepest), rtol=1e-12)


# -- run_methods ----------------------------------------------------------------


def test_run_methods_writes_every_figure(log, tmp_path):
    from graphslam.studies.run import run_methods

    result = run_methods(log, ["dead-reckoning"], tmp_path, figures=True)
    for key, name in (
        ("track_figure", "track.png"),
        ("errors_figure", "errors.png"),
        ("ssp_figure", "ssp.png"),
        ("eigenrays_figure", "eigenrays.png"),
        ("chart_figure", "chart.png"),
    ):
        assert result.files[key] == str(tmp_path / name)
        assert (tmp_path / name).stat().st_size > 5000
    assert plt.get_fignums() == []  # every figure closed


def test_figures_of_a_log_without_truth(log, dr, tmp_path):
    from graphslam.studies.run import _write_figures

    files = _write_figures(log.without_truth(), {"dead-reckoning": dr}, {}, tmp_path)
    assert sorted(files) == ["eigenrays_figure", "errors_figure", "ssp_figure", "track_figure"]
    files = _write_figures(
        log.without_truth(), {"dead-reckoning": dr}, {"a": _hand_chart()}, tmp_path
    )
    assert (tmp_path / "chart.png").stat().st_size > 5000
    assert "chart_figure" in files
