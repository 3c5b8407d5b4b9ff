"""The seabed field: its grid's triangles, its Matérn prior, and the factors on its nodes."""

import dataclasses

import gtsam
import numpy as np
import pytest
import scipy.sparse.linalg as spla
from numpy.testing import assert_allclose
from scipy.special import k1
from test_factors import MODEL, _check_jacobians, _values
from test_seabed import COEFF, ORIGIN, PLANE, SONAR, _fan

from graphslam.factors.keys import A, L, S, X
from graphslam.factors.seabed import (
    on_seabed_factor,
    seabed_error,
    seabed_factor,
    seabed_points,
    seabed_sigmas,
)
from graphslam.factors.seabed_field import (
    SeabedField,
    field_key,
    field_node,
    row_scale,
    stencil_precision,
    symbol,
)

FIELD = SeabedField(spacing_m=50.0, sigma_m=2.0, range_m=400.0, anchor_m=(-480.0, -590.0))


def _field_values(support, rng, scale=1.5):
    """Random node values for every node of ``support``, keyed."""
    return {str(k): rng.normal(0.0, scale, 1) for k in support.keys()}


def test_keys_round_trip_over_signed_indices():
    for i, j in [(0, 0), (1, -1), (-7, 12), (-(2**20), 2**20 - 1)]:
        assert field_node(field_key(i, j)) == (i, j)
    assert field_key(1, 0) != field_key(0, 1)


def test_triangles_interpolate_the_nodes_linearly():
    """A field linear in (east, north) is reproduced exactly by every triangle's plane,
    and each point's plane passes through its three vertices' values."""
    rng = np.random.default_rng(3)
    east = rng.uniform(-1000, 1000, 200)
    north = rng.uniform(-1000, 1000, 200)
    sup = FIELD.support(east, north)

    def linear(e, n):
        return 1.5 + 0.01 * e - 0.004 * n

    ve, vn = FIELD.node_position(sup.vertices[..., 0], sup.vertices[..., 1])
    planes = np.einsum("qij,qj->qi", sup.to_plane, linear(ve, vn))
    assert_allclose(planes[:, 1], 0.01, atol=1e-12)
    assert_allclose(planes[:, 2], -0.004, atol=1e-12)
    de, dn = east - sup.origins_m[:, 0], north - sup.origins_m[:, 1]
    assert_allclose(planes[:, 0] + planes[:, 1] * de + planes[:, 2] * dn, linear(east, north))
    # The point lies in its triangle: barycentric weights in [0, 1].
    h = FIELD.spacing_m
    assert np.all(np.abs(de) <= h + 1e-9)
    assert np.all(np.abs(dn) <= h + 1e-9)
    assert np.all(np.abs(de) + np.abs(dn) <= h + 1e-9)
    # A random field: each plane takes the vertex values at the vertices.
    f = rng.normal(size=(200, 3))
    planes = np.einsum("qij,qj->qi", sup.to_plane, f)
    for v in range(3):
        de_v, dn_v = ve[:, v] - ve[:, 0], vn[:, v] - vn[:, 0]
        at = planes[:, 0] + planes[:, 1] * de_v + planes[:, 2] * dn_v
        assert_allclose(at, f[:, v], atol=1e-12)


@pytest.mark.parametrize("spacing", [50.0, 100.0])
def test_prior_is_the_matern_field_it_is_calibrated_to(spacing):
    """The stencils' precision on a complete grid: an interior node has variance σ²
    (the lattice integral), and its correlation follows the Matérn ν = 1 of range ρ,
    κ d K1(κ d), to within the discretization (the lattice is rougher at its own
    scale: 0.07 below it at one node with h = ρ/8, 0.13 with h = ρ/4)."""
    field = SeabedField(spacing, 2.0, 400.0, (0.0, 0.0))
    n = int(4000 / spacing) + 1
    nodes = [(i, j) for i in range(n) for j in range(n)]
    q, index = stencil_precision(nodes, field.kappa_h2, field.row_scale())
    centre = n // 2
    e = np.zeros(n * n)
    e[index[(centre, centre)]] = 1.0
    column = spla.spsolve(q, e)
    var = column[index[(centre, centre)]]
    assert var == pytest.approx(4.0, rel=1e-3)
    kappa = np.sqrt(8.0) / 400.0
    for lag in (1, 2, 4, 6):
        d = lag * spacing
        corr = column[index[(centre + lag, centre)]] / var
        matern = kappa * d * k1(kappa * d)
        assert corr == pytest.approx(matern, abs=0.07 if spacing == 50 else 0.13)
    # Free edges: a variance larger than the interior's, bounded.
    edge = spla.spsolve(q, np.eye(n * n)[index[(0, centre)]])[index[(0, centre)]]
    assert 4.0 < edge < 16.0


def test_row_scale_continuum_limit():
    """Fine grids tend to the continuum's τh = 1/(√(4π) κh σ)."""
    kh2 = 8.0 * (10.0 / 400.0) ** 2
    assert row_scale(kh2, 2.0) == pytest.approx(1.0 / (np.sqrt(4 * np.pi * kh2) * 2.0), rel=0.05)


def test_stencils_are_made_once_as_the_grid_grows():
    """Growing a grid node by node, each stencil's factor made once when its last node
    exists: the factors' information is the precision of the whole grid."""
    rng = np.random.default_rng(0)
    nodes = [(i, j) for i in range(6) for j in range(5)]
    order = [nodes[k] for k in rng.permutation(len(nodes))]
    have, made = set(), set()
    graph = gtsam.NonlinearFactorGraph()
    for node in order:
        have.add(node)
        for name, members, coefficients in FIELD.stencils_with(*node, have.__contains__):
            if name not in made:
                made.add(name)
                graph.add(FIELD.stencil_factor(members, coefficients))
    q_ref, index = stencil_precision(nodes, FIELD.kappa_h2, FIELD.row_scale())
    values = _values(**{str(field_key(*n)): np.zeros(1) for n in nodes})
    ordering = gtsam.Ordering()
    for n in nodes:
        ordering.push_back(field_key(*n))
    a_mat, _ = graph.linearize(values).jacobian(ordering)
    assert_allclose(a_mat.T @ a_mat, q_ref.toarray(), atol=1e-12)
    # 7 kinds of stencil; on a 6 x 5 grid: 30 nodes, 49 edges, 2 x (4x5 + 6x3) axis
    # and 2 x 4 x 3 diagonal curvatures.
    assert len(made) == 30 + 49 + (20 + 18) + 2 * 12


def test_prior_symbol_is_the_materns_at_low_frequency():
    """The stencils' symbol: (κ²h² + |θ|²)² to fourth order, isotropic there."""
    kh2 = 0.125
    for t in (1e-2, 3e-2):
        for angle in (0.0, 0.4, np.pi / 4):
            te, tn = t * np.cos(angle), t * np.sin(angle)
            assert symbol(kh2, te, tn) == pytest.approx((kh2 + t * t) ** 2, rel=2e-4)


def _field_case():
    truth = MODEL.profile(COEFF)
    ret = _fan(truth)
    guess_plane = PLANE + np.array([3.0, 0.002, -0.001])
    sonar = SONAR + [2.0, -1.0, 0.4]
    # The returns' triangles where they invert with the guess.
    east, north, _, ok = seabed_points(ret, MODEL, sonar, COEFF)
    assert ok.all()
    sup = FIELD.support(east, north)
    return ret, guess_plane, sonar, sup


def test_field_factor_with_a_zero_field_is_the_plane_factor():
    ret, plane, sonar, sup = _field_case()
    sig = seabed_sigmas(ret, MODEL, sonar, plane, COEFF, roughness_m=0.5)
    plain = seabed_factor(4, 2, ret, MODEL, sig, epoch=1, huber_k=None)
    with_field = seabed_factor(4, 2, ret, MODEL, sig, epoch=1, huber_k=None, field=sup)
    common = {str(X(4)): sonar, str(S(2)): plane, str(A(1)): COEFF + [0.3, 0.2, -0.1]}
    zeros = {str(k): np.zeros(1) for k in sup.keys()}
    v1, v2 = _values(**common), _values(**common, **zeros)
    assert with_field.error(v2) == pytest.approx(plain.error(v1), rel=1e-12)
    # The field shifts the seabed: a uniform +1 m on every node is the plane 1 m deeper.
    ones = {str(k): np.ones(1) for k in sup.keys()}
    deeper = dict(common, **{str(S(2)): plane + [1.0, 0.0, 0.0]})
    assert with_field.error(_values(**common, **ones)) == pytest.approx(
        plain.error(_values(**deeper)), rel=1e-9
    )


def test_field_factor_jacobians_against_numerical_derivatives():
    rng = np.random.default_rng(2)
    ret, plane, sonar, sup = _field_case()
    sig = seabed_sigmas(ret, MODEL, sonar, plane, COEFF, roughness_m=0.5)
    factor = seabed_factor(4, 2, ret, MODEL, sig, epoch=1, huber_k=None, field=sup)
    nodes = _field_values(sup, rng)
    values = _values(
        **{str(X(4)): sonar, str(S(2)): plane, str(A(1)): COEFF + [0.3, 0.2, -0.1]}, **nodes
    )
    keys = [X(4), S(2), A(1), *sup.keys()]
    assert list(factor.keys()) == keys
    _check_jacobians(factor, values, keys, delta=1e-4, rtol=1e-4, atol=1e-6)


def test_per_return_planes_equal_one_plane_each():
    """seabed_error with each return's plane is, row by row, the one-plane evaluation."""
    rng = np.random.default_rng(4)
    ret, plane, sonar, sup = _field_case()
    planes = plane + rng.normal(0, [1.0, 0.003, 0.003], (len(ret), 3))
    origins = sup.origins_m
    err, h_s, h_p, h_a, ok = seabed_error(ret, MODEL, sonar, planes, COEFF, origins_m=origins)
    for i in (0, 7, len(ret) - 1):
        one = dataclasses.replace(ret.subset([i]), origin_m=tuple(origins[i]))
        e1, s1, p1, a1, ok1 = seabed_error(one, MODEL, sonar, planes[i], COEFF)
        assert ok1[0] == ok[i]
        assert_allclose(e1[0], err[i], rtol=1e-9, atol=1e-12)
        assert_allclose(p1[0], h_p[i], rtol=1e-9, atol=1e-12)


def test_on_seabed_factor_with_the_field_jacobians():
    rng = np.random.default_rng(5)
    contact = np.array([300.0, -200.0, 215.0])
    sup = FIELD.support([contact[0]], [contact[1]])
    factor = on_seabed_factor(3, 2, ORIGIN, 1.0, field=sup)
    nodes = _field_values(sup, rng)
    values = _values(**{str(L(3)): contact, str(S(2)): PLANE}, **nodes)
    keys = [L(3), S(2), *sup.keys()]
    _check_jacobians(factor, values, keys)
    # The residual: contact depth less plane less the field interpolated there.
    ve, vn = FIELD.node_position(sup.vertices[0, :, 0], sup.vertices[0, :, 1])
    f = np.array([nodes[str(k)][0] for k in sup.keys()])
    # Barycentric interpolation, independently.
    mat = np.array([[ve[1] - ve[0], ve[2] - ve[0]], [vn[1] - vn[0], vn[2] - vn[0]]])
    lam12 = np.linalg.solve(mat, contact[:2] - [ve[0], vn[0]])
    interp = f[0] + lam12[0] * (f[1] - f[0]) + lam12[1] * (f[2] - f[0])
    de, dn = contact[0] - ORIGIN[0], contact[1] - ORIGIN[1]
    plane_depth = PLANE[0] + PLANE[1] * de + PLANE[2] * dn
    lin = factor.linearize(values)
    assert -lin.jacobian()[1][0] == pytest.approx(contact[2] - plane_depth - interp)


# -- the field in the smoothers ------------------------------------------------------

FIELD_OPTIONS = {"seabed.field_spacing_m": 100.0}


@pytest.fixture(scope="module")
def flat_world():
    """test_graph's uniform world: a flat seabed, no roughness, two contacts."""
    from test_graph import CONFIG, TOML

    from graphslam.scenarios.config import parse_scenario

    return parse_scenario(TOML, source="uniform.toml").simulate(), CONFIG


def test_the_smoothers_with_the_field_on_a_flat_seabed(flat_world):
    """On a flat seabed the field has nothing to take: batch and iSAM2 with it track and
    map as well as the field-less batch (their returns are 20 times tighter, so not
    the same numbers), iSAM2 far inside its σ of the batch."""
    from test_graph import _true_positions

    from graphslam.backend.graph import smooth_batch, smooth_online
    from graphslam.backend.metrics import metrics

    log, config = flat_world
    plain = smooth_batch(log, config)
    cfg = config.with_options(FIELD_OPTIONS)
    batch = smooth_batch(log, cfg)
    online = smooth_online(log, cfg)
    assert batch.info["seabed_field_nodes"] > 0
    assert online.info["seabed_field_nodes"] == batch.info["seabed_field_nodes"]

    def rmse(est):
        return np.sqrt(np.mean(np.sum((est.position_m - _true_positions(log, est)) ** 2, axis=1)))

    for est in (batch, online):
        assert rmse(est) <= 1.1 * rmse(plain) + 0.05
        m, m0 = metrics(log, est), metrics(log, plain)
        assert m["contact_depth_rmse_m"] <= 1.1 * m0["contact_depth_rmse_m"] + 0.05
    # Online and batch: far inside their σ (test_graph's 0.1 σ per component).
    sigma = np.sqrt(np.einsum("kii->ki", online.position_cov_m2))
    diff = np.abs(online.position_m - batch.position_m)
    assert np.all(diff <= 0.1 * sigma), float(np.max(diff / sigma))


def test_the_builder_makes_each_node_and_stencil_once(flat_world):
    from graphslam.backend.batch import build_batch
    from graphslam.backend.builder import GraphBuilder

    log, config = flat_world
    builder = GraphBuilder(log, config.with_options(FIELD_OPTIONS))
    graph, values, _ = build_batch(builder)
    node_keys = [k for k in values.keys() if gtsam.Symbol(k).chr() == ord("g")]
    assert len(node_keys) == len(builder.field_nodes) > 0
    assert {field_node(k) for k in node_keys} == builder.field_nodes
    letters = [
        {chr(gtsam.Symbol(k).chr()) for k in graph.at(i).keys()} for i in range(graph.size())
    ]
    stencils = sum(1 for kinds in letters if kinds == {"g"})
    assert stencils == len(builder.field_stencils)
    # The prior's stencils of the grid the builder made, as a whole: the same count.
    from graphslam.factors.seabed_field import _stencils

    n_rows = 0
    have = builder.field_nodes
    for _kind, offsets, _c in _stencils(1.0, 1.0):
        # Every placement with all its nodes made (a diagonal's first node is not one).
        bases = {(i - a, j - b) for i, j in have for a, b in offsets}
        n_rows += sum(all((i + a, j + b) in have for a, b in offsets) for i, j in bases)
    assert stencils == n_rows
    # Seabed factors (on x, s, g) and the contacts' on-seabed factors (l, s, g).
    assert any({"x", "s", "g"} <= kinds for kinds in letters)
    assert sum(1 for kinds in letters if kinds == {"l", "s", "g"}) == 2
