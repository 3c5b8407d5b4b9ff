"""The seabed's roughness as a correlated field on a grid, with a Matérn prior.

A patch plane (:mod:`graphslam.factors.seabed`) carries the seabed's trend
over kilometres; what it leaves — the roughness, metres RMS correlated over
hundreds of metres — a white noise per return cannot model honestly: the
same bump seen by a hundred pings is counted a hundred times as independent
(the reason ``seabed.roughness_m`` is inflated to 10 m). Here that roughness
is a variable: ``G(i)``, the seabed's departure from its patch plane at node
i of a square grid of spacing h (anchored at the patch grid's anchor),
piecewise linear on the grid's triangles (each cell split along its
north-west to south-east diagonal), so that every return and contact sees
the local plane of its triangle, and the returns' white noise is only the
sonar's and what the grid cannot resolve.

The field's prior is the Matérn field of smoothness ν = 1 in the plane as
the stochastic PDE (κ² − Δ) f = W / τ makes it (Lindgren, Rue & Lindström
2011, JRSS-B 73(4)): κ = √8 / ρ for a correlation range ρ (where the
correlation has fallen to about 0.13), with the five-point Laplacian Δ_h.
Its precision, c² (κ²h² − h²Δ)² in the continuum, is written as a sum of
squares of small stencils, each a native linear factor on the nodes it
touches (GTSAM's Python JacobianFactor takes at most three keys):

    c² [ κ⁴h⁴ f_i²                                   per node
       + 2κ²h² (f_i − f_j)²                          per edge
       + (2/3) (f_{−1} − 2 f_0 + f_{+1})²            per three in a row, east and north
       + (1/6) (f_{−1} − 2 f_0 + f_{+1})²            per three on a diagonal, both ways ],

whose Fourier symbol tends to (κ²h² + θ_e² + θ_n²)² at low frequency (the
axis and diagonal curvatures make the biharmonic's θ_e⁴ + 2θ_e²θ_n² + θ_n⁴)
and is positive at every other. A grid that grows as the survey does (a
stencil's factor is made once, when its last node exists) never changes a
factor already made, and its edge is free (a larger variance there, as the
data's edge has). The scale c makes an interior node's marginal variance σ²
(:func:`row_scale`, the lattice integral of the symbol).

Grid nodes are keyed ``G(field_key(i, j))`` (signed integer grid indices,
zig-zag encoded into the symbol's index).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.sparse as sp

from graphslam.factors.keys import G

_OFFSET = 1 << 26


def _zigzag(n: int) -> int:
    return 2 * n if n >= 0 else -2 * n - 1


def _unzigzag(z: int) -> int:
    return z // 2 if z % 2 == 0 else -(z + 1) // 2


def field_key(i: int, j: int) -> int:
    """The key of grid node (i, j) (east, north indices from the anchor)."""
    return G(_zigzag(int(i)) * _OFFSET + _zigzag(int(j)))


def field_node(key) -> tuple[int, int]:
    """The grid indices (i, j) of a field key: the inverse of :func:`field_key`."""
    index = int(gtsam.Symbol(int(key)).index())
    return _unzigzag(index // _OFFSET), _unzigzag(index % _OFFSET)


@dataclass(frozen=True, eq=False)
class FieldSupport:
    """Where each of m points sits in the field: the local plane of its triangle.

    ``vertices`` (m, 3, 2) grid indices of its triangle's corners, vertex 0
    first; ``origins_m`` (m, 2) vertex 0's position; ``to_plane`` (m, 3, 3):
    the field's plane there, (depth at vertex 0, slope east, slope north) =
    ``to_plane[i] @ f[vertices[i]]``.
    """

    vertices: np.ndarray
    origins_m: np.ndarray
    to_plane: np.ndarray

    def subset(self, keep) -> FieldSupport:
        return FieldSupport(self.vertices[keep], self.origins_m[keep], self.to_plane[keep])

    def weights(self, i: int, east: float, north: float) -> np.ndarray:
        """The field at (east, north) as weights of point i's three vertices (3,): its
        triangle's plane there (barycentric inside the triangle, linear beyond)."""
        de, dn = east - self.origins_m[i, 0], north - self.origins_m[i, 1]
        return np.array([1.0, de, dn]) @ self.to_plane[i]

    def keys(self) -> list[int]:
        """The distinct node keys, in a fixed order."""
        seen = dict.fromkeys(
            field_key(int(i), int(j)) for i, j in self.vertices.reshape(-1, 2).tolist()
        )
        return list(seen)

    def __len__(self) -> int:
        return self.vertices.shape[0]


@dataclass(frozen=True)
class SeabedField:
    """The grid of the roughness field and its prior.

    Parameters
    ----------
    spacing_m : float
        Grid spacing h (m).
    sigma_m : float
        Marginal 1σ of the field away from the grid's edge (m).
    range_m : float
        Correlation range ρ of the Matérn ν = 1 prior (m): κ = √8/ρ.
    anchor_m : (float, float)
        Position of node (0, 0) (east, north, m).
    """

    spacing_m: float
    sigma_m: float
    range_m: float
    anchor_m: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("spacing_m", "sigma_m", "range_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SeabedField.{name} = {value!r}: must be a positive number")

    def node_position(self, i, j) -> tuple[np.ndarray, np.ndarray]:
        h = self.spacing_m
        return self.anchor_m[0] + h * np.asarray(i), self.anchor_m[1] + h * np.asarray(j)

    def support(self, east, north) -> FieldSupport:
        """The triangles of points (east, north arrays; finite)."""
        h = self.spacing_m
        x = (np.asarray(east, dtype=float) - self.anchor_m[0]) / h
        y = (np.asarray(north, dtype=float) - self.anchor_m[1]) / h
        i, j = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        upper = (x - i) + (y - j) >= 1.0
        m = x.size
        # Lower triangle: (i, j), (i+1, j), (i, j+1); upper: (i+1, j+1), (i, j+1), (i+1, j).
        v0 = np.stack([i + upper, j + upper], axis=1)
        v1 = np.stack([i + 1 - upper, j + upper], axis=1)
        v2 = np.stack([i + upper, j + 1 - upper], axis=1)
        vertices = np.stack([v0, v1, v2], axis=1)
        s = np.where(upper, -1.0, 1.0) / h
        to_plane = np.zeros((m, 3, 3))
        to_plane[:, 0, 0] = 1.0
        to_plane[:, 1, 0], to_plane[:, 1, 1] = -s, s
        to_plane[:, 2, 0], to_plane[:, 2, 2] = -s, s
        oe, on = self.node_position(v0[:, 0], v0[:, 1])
        return FieldSupport(vertices, np.stack([oe, on], axis=1), to_plane)

    @property
    def kappa_h2(self) -> float:
        """κ²h² (grid units)."""
        return 8.0 * (self.spacing_m / self.range_m) ** 2

    def row_scale(self) -> float:
        """c of the stencils: an interior node has marginal σ (:func:`row_scale`)."""
        return row_scale(self.kappa_h2, self.sigma_m)

    def stencils_with(self, i: int, j: int, exists) -> list[tuple[tuple, list, list]]:
        """The prior's stencils that contain node (i, j) and whose nodes all pass
        ``exists((i, j))``: ``(name, nodes, coefficients)``, ``name`` identifying
        the stencil (kind and first node) so that a caller makes each once."""
        out = []
        for kind, offsets, coefficients in self._stencil_table:
            for di, dj in offsets:  # every placement of the stencil covering (i, j)
                base = (i - di, j - dj)
                nodes = [(base[0] + a, base[1] + b) for a, b in offsets]
                if all(exists(n) for n in nodes):
                    out.append(((kind, base), nodes, coefficients))
        return out

    @functools.cached_property
    def _stencil_table(self):
        return _stencils(self.kappa_h2, self.row_scale())

    @staticmethod
    def stencil_factor(nodes, coefficients) -> gtsam.LinearContainerFactor:
        """One stencil as a linear factor: Σ a_n f_n ~ N(0, 1)."""
        args: list = []
        zero = gtsam.Values()
        for (i, j), a in zip(nodes, coefficients, strict=True):
            key = field_key(i, j)
            args += [key, np.array([[float(a)]])]
            zero.insert(key, np.zeros(1))
        factor = gtsam.JacobianFactor(*args, np.zeros(1), gtsam.noiseModel.Unit.Create(1))
        return gtsam.LinearContainerFactor(factor, zero)


def _stencils(kappa_h2: float, c: float):
    """(kind, node offsets, coefficients) of the prior's stencils (module docstring)."""
    edge = c * np.sqrt(2.0 * kappa_h2)
    axis = c * np.sqrt(2.0 / 3.0) * np.array([1.0, -2.0, 1.0])
    diagonal = c * np.sqrt(1.0 / 6.0) * np.array([1.0, -2.0, 1.0])
    return (
        ("node", ((0, 0),), (c * kappa_h2,)),
        ("edge_e", ((0, 0), (1, 0)), (edge, -edge)),
        ("edge_n", ((0, 0), (0, 1)), (edge, -edge)),
        ("curve_e", ((0, 0), (1, 0), (2, 0)), tuple(axis)),
        ("curve_n", ((0, 0), (0, 1), (0, 2)), tuple(axis)),
        ("curve_ne", ((0, 0), (1, 1), (2, 2)), tuple(diagonal)),
        ("curve_se", ((0, 2), (1, 1), (2, 0)), tuple(diagonal)),
    )


def symbol(kappa_h2: float, theta_e, theta_n):
    """The stencils' Fourier symbol per c² on the complete lattice."""

    def two(t):
        return 2.0 - 2.0 * np.cos(t)

    lam = two(theta_e) + two(theta_n)
    return (
        kappa_h2**2
        + 2.0 * kappa_h2 * lam
        + (2.0 / 3.0) * (two(theta_e) ** 2 + two(theta_n) ** 2)
        + (1.0 / 6.0) * (two(theta_e + theta_n) ** 2 + two(theta_e - theta_n) ** 2)
    )


def stencil_precision(nodes, kappa_h2: float, c: float) -> tuple[sp.csc_matrix, dict]:
    """The prior's precision on a set of nodes ((i, j) pairs) as the factors make it,
    and the index of each node: every stencil whose nodes are all in the set, once."""
    index = {tuple(n): k for k, n in enumerate(nodes)}
    rows, cols, vals = [], [], []
    r = 0
    for _kind, offsets, coefficients in _stencils(kappa_h2, c):
        # Every placement (a diagonal's first position is not one of its nodes).
        bases = sorted({(i - a, j - b) for i, j in index for a, b in offsets})
        for base in bases:
            members = [(base[0] + a, base[1] + b) for a, b in offsets]
            if all(n in index for n in members):
                rows += [r] * len(members)
                cols += [index[n] for n in members]
                vals += list(coefficients)
                r += 1
    k = sp.csr_matrix((vals, (rows, cols)), shape=(r, len(index)))
    return (k.T @ k).tocsc(), index


@functools.lru_cache(maxsize=32)
def row_scale(kappa_h2: float, sigma_m: float) -> float:
    """The stencils' scale c such that an interior node has marginal variance σ².

    On the complete lattice the precision is c² P(θ) in Fourier terms
    (:func:`symbol`), so the variance is (1/c²) (2π)⁻² ∫∫ P⁻¹ dθ: the
    integral by the midpoint rule (periodic and smooth: fast), fine enough to
    resolve the peak at θ = 0, whose width is κh.
    """
    n = int(min(4096, max(256, 64 / np.sqrt(kappa_h2))))
    theta = (np.arange(n) + 0.5) * (2.0 * np.pi / n) - np.pi
    integral = np.mean(1.0 / symbol(kappa_h2, theta[:, None], theta[None, :]))
    return float(np.sqrt(integral) / sigma_m)
