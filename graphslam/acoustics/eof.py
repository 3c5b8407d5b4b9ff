"""Empirical Orthogonal Functions (EOFs) of a group of sound speed profiles.

A group of historical casts (one geographic area, seed §4.2) is resampled to
a common depth grid; the mean profile c̄(z) is removed and the singular value
decomposition of the anomaly matrix gives the EOFs φ_k(z), so that any
profile of the group is c(z) = c̄(z) + Σ_k a_k φ_k(z) with a handful of
coefficients a_k (m/s). The basis also carries the historical prior on the
coefficients, zero mean with variance s_k² / (n − 1). This module only
builds and evaluates a basis: reading casts is left to
:mod:`graphslam.acoustics.casts`, grouping casts by region to the caller
(the scenarios or a study), and estimating the coefficients to the factors
and estimators that use :meth:`EOFBasis.speed_jacobian`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphslam.acoustics.ssp import SoundSpeedProfile

# Rows of ``modes`` must be orthonormal to this tolerance when a basis is
# built by hand (e.g. read back from a file); the SVD gives ~1e-15.
_ORTHONORMAL_TOL = 1e-8

# Cumulative explained-variance ratios are sums of floats in [0, 1]; without
# this slack a threshold of exactly 1.0 could fail to be reached by round-off.
_THRESHOLD_SLACK = 1e-12

# Casts whose anomalies from the mean are all below this (m/s) are the same
# profile up to round-off of the mean; their "modes" would be pure noise.
_IDENTICAL_MPS = 1e-9

# Among entries within this relative margin of the largest |value|, the first
# one fixes the sign of a mode, so that near-ties cannot flip it by round-off.
_SIGN_TIE_RTOL = 1e-9


@dataclass(frozen=True, kw_only=True, eq=False)
class EOFBasis:
    """Mean profile and k EOFs on a common depth grid.

    A profile of the group is ``c = mean_mps + a @ modes`` with coefficients
    ``a`` (m/s), shape (k,). The modes are orthonormal in the plain
    Euclidean sense on the grid nodes, ``modes @ modes.T = I`` (no depth
    weighting by layer thickness), so they are dimensionless and the
    least-squares coefficients of a profile are ``modes @ (c - mean_mps)``.

    Parameters
    ----------
    depth_m : array_like, shape (m,)
        Common depth grid, metres, positive down, strictly increasing, m >= 2.
    mean_mps : array_like, shape (m,)
        Mean sound speed c̄(z) of the casts at the grid nodes, m/s.
    modes : array_like, shape (k, m)
        EOFs φ_k(z) at the grid nodes, orthonormal rows, dimensionless.
        The sign of each is fixed: its largest-magnitude entry is positive.
    singular_values : array_like, shape (k,)
        Singular values s_k of the anomaly matrix for the kept modes, m/s.
    explained_variance_ratio : array_like, shape (k,)
        Fraction of the total anomaly variance explained by each kept mode.
    n_casts : int
        Number n of casts the basis was built from, n >= 2.
    group : str
        Name of the cast group (e.g. the region); not used in numerics.
    residual_cov_m2s2 : array_like, shape (m, m), optional
        Covariance of what the basis cannot represent in a new profile of
        the group (its representation error), (m/s)²; default zero. From
        :func:`build_eof_basis` it is the leave-one-out estimate: each cast's
        misfit by the basis of the others.
    prior_floor_m2s2 : float, optional
        Variance (m/s)² added to every coefficient's prior
        (:attr:`prior_variance`) [0]. :func:`build_eof_basis` leaves it zero;
        the estimators' SSP model sets it to the leave-one-out misfit's total
        variance (``SspModelConfig.eof_prior``).

    Raises
    ------
    ValueError
        On inconsistent shapes, non-finite values, a depth grid that does
        not increase, ``n_casts < 2`` or rows of ``modes`` that are not
        orthonormal; the message names the field and value.

    Examples
    --------
    >>> basis = EOFBasis(depth_m=[0.0, 100.0], mean_mps=[1500.0, 1490.0],
    ...                  modes=[[1.0, 0.0]], singular_values=[2.0],
    ...                  explained_variance_ratio=[1.0], n_casts=5)
    >>> basis.speed([3.0]).tolist()
    [1503.0, 1490.0]
    >>> basis.prior_variance.tolist()
    [1.0]
    """

    depth_m: np.ndarray
    mean_mps: np.ndarray
    modes: np.ndarray
    singular_values: np.ndarray
    explained_variance_ratio: np.ndarray
    n_casts: int
    group: str = ""
    residual_cov_m2s2: np.ndarray | None = None
    prior_floor_m2s2: float = 0.0

    def __post_init__(self) -> None:
        where = f" ({self.group})" if self.group else ""
        floor = self.prior_floor_m2s2
        if isinstance(floor, bool) or not (np.isfinite(floor) and floor >= 0.0):
            raise ValueError(
                f"EOFBasis{where}: prior_floor_m2s2 = {floor!r} must be a finite number >= 0"
            )
        z = np.array(self.depth_m, dtype=float)
        mean = np.array(self.mean_mps, dtype=float)
        modes = np.array(self.modes, dtype=float)
        s = np.array(self.singular_values, dtype=float)
        ratio = np.array(self.explained_variance_ratio, dtype=float)
        if z.ndim != 1 or z.size < 2:
            raise ValueError(f"EOFBasis{where}: depth_m must be 1-D with >= 2 nodes, got {z.shape}")
        if mean.shape != z.shape:
            raise ValueError(f"EOFBasis{where}: mean_mps has shape {mean.shape}, depth_m {z.shape}")
        if modes.ndim != 2 or modes.shape[1] != z.size or modes.shape[0] < 1:
            raise ValueError(
                f"EOFBasis{where}: modes must have shape (k >= 1, {z.size}), got {modes.shape}"
            )
        k = modes.shape[0]
        for name, values in (("singular_values", s), ("explained_variance_ratio", ratio)):
            if values.shape != (k,):
                raise ValueError(
                    f"EOFBasis{where}: {name} has shape {values.shape}, expected ({k},)"
                )
        for name, values in (
            ("depth_m", z),
            ("mean_mps", mean),
            ("modes", modes),
            ("singular_values", s),
            ("explained_variance_ratio", ratio),
        ):
            if not np.all(np.isfinite(values)):
                raise ValueError(f"EOFBasis{where}: {name} has non-finite values")
        steps = np.diff(z)
        bad = np.flatnonzero(steps <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(
                f"EOFBasis{where}: depth_m[{i}] = {z[i]} does not increase "
                f"from depth_m[{i - 1}] = {z[i - 1]}"
            )
        gram_error = float(np.max(np.abs(modes @ modes.T - np.eye(k))))
        if gram_error > _ORTHONORMAL_TOL:
            raise ValueError(
                f"EOFBasis{where}: rows of modes are not orthonormal "
                f"(max |modes @ modes.T - I| = {gram_error:.3g})"
            )
        if isinstance(self.n_casts, bool) or int(self.n_casts) != self.n_casts or self.n_casts < 2:
            raise ValueError(f"EOFBasis{where}: n_casts = {self.n_casts!r} must be an integer >= 2")
        for name, values in (
            ("depth_m", z),
            ("mean_mps", mean),
            ("modes", modes),
            ("singular_values", s),
            ("explained_variance_ratio", ratio),
        ):
            values.setflags(write=False)
            object.__setattr__(self, name, values)
        object.__setattr__(self, "n_casts", int(self.n_casts))
        if self.residual_cov_m2s2 is None:
            cov = np.zeros((z.size, z.size))
        else:
            cov = np.array(self.residual_cov_m2s2, dtype=float)
            if cov.shape != (z.size, z.size):
                raise ValueError(
                    f"EOFBasis{where}: residual_cov_m2s2 has shape {cov.shape}, "
                    f"expected ({z.size}, {z.size})"
                )
            if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0.0):
                raise ValueError(
                    f"EOFBasis{where}: residual_cov_m2s2 must be finite with a "
                    "non-negative diagonal"
                )
        cov.setflags(write=False)
        object.__setattr__(self, "residual_cov_m2s2", cov)

    @property
    def n_modes(self) -> int:
        """Number k of kept EOFs."""
        return int(self.modes.shape[0])

    @property
    def prior_variance(self) -> np.ndarray:
        """Prior variance σ_k² = s_k² / (n − 1) + floor of each coefficient, (m/s)², shape (k,).

        s_k² / (n − 1) is the sample variance (ddof = 1) of the historical
        casts' own coefficients, whose sample mean is zero; the floor is
        :attr:`prior_floor_m2s2` (zero unless set).
        """
        return self.singular_values**2 / (self.n_casts - 1) + self.prior_floor_m2s2

    @property
    def residual_sigma_mps(self) -> np.ndarray:
        """1σ representation error at each node, m/s, shape (m,)."""
        return np.sqrt(np.diag(self.residual_cov_m2s2))

    def _coefficients(self, coefficients, *, allow_batch: bool) -> np.ndarray:
        a = np.asarray(coefficients, dtype=float)
        shapes = f"({self.n_modes},)" + (f" or (N, {self.n_modes})" if allow_batch else "")
        if a.ndim not in ((1, 2) if allow_batch else (1,)) or a.shape[-1] != self.n_modes:
            raise ValueError(f"coefficients has shape {a.shape}, expected {shapes}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"coefficients {a.tolist()} are not all finite")
        return a

    def speed(self, coefficients) -> np.ndarray:
        """Sound speed c̄ + a @ modes at the grid nodes, m/s.

        Parameters
        ----------
        coefficients : array_like, shape (k,) or (N, k)
            EOF coefficients a, m/s; N sets at once for a 2-D input.

        Returns
        -------
        numpy.ndarray, shape (m,) or (N, m)
            Sound speed at ``depth_m``.
        """
        a = self._coefficients(coefficients, allow_batch=True)
        return self.mean_mps + a @ self.modes

    def profile(self, coefficients) -> SoundSpeedProfile:
        """The :class:`SoundSpeedProfile` on ``depth_m`` for coefficients a, shape (k,), m/s."""
        a = self._coefficients(coefficients, allow_batch=False)
        source = f"EOF basis {self.group}".rstrip()
        return SoundSpeedProfile(depth_m=self.depth_m, speed_mps=self.speed(a), source=source)

    def project(self, profile: SoundSpeedProfile) -> np.ndarray:
        """Least-squares EOF coefficients of a profile, m/s, shape (k,).

        The profile is evaluated at ``depth_m`` (linearly between its nodes)
        and its anomaly from the mean is projected onto the modes; with
        orthonormal rows this is the least-squares solution of
        ``modes.T @ a = c - mean_mps`` on the grid nodes.

        Raises
        ------
        ValueError
            If the profile does not cover the whole grid.
        """
        profile.check_covers(self.depth_m, what="EOF grid depth")
        return self.modes @ (profile.speed(self.depth_m) - self.mean_mps)

    def speed_jacobian(self) -> np.ndarray:
        """d speed / d a at the grid nodes, shape (m, k), dimensionless (= ``modes.T``)."""
        return np.array(self.modes.T)


def build_eof_basis(
    profiles: Sequence[SoundSpeedProfile],
    *,
    depth_m=None,
    n_modes: int | None = None,
    variance_threshold: float = 0.99,
    group: str = "",
) -> EOFBasis:
    """EOF basis of a group of casts by SVD of their anomalies from the mean.

    The casts are evaluated on a common grid (linearly between their nodes)
    into an (n, m) matrix C; with c̄ the column mean, the SVD
    ``C - c̄ = U S Vᵀ`` gives the EOFs as the leading rows of ``Vᵀ`` and the
    explained-variance ratio of mode k as s_k² / Σ s_j². As the n anomalies
    sum to zero, at most n − 1 modes carry variance.

    Parameters
    ----------
    profiles : sequence of SoundSpeedProfile
        The historical casts of one group, n >= 2.
    depth_m : array_like, shape (m,), optional
        Common grid, metres, strictly increasing, which every cast must
        cover. Default: the union of all casts' node depths within the depth
        range common to all casts (deepest top to shallowest bottom).
    n_modes : int, optional
        Number of EOFs to keep, 1 <= n_modes <= n − 1 (and <= m). Default:
        chosen by ``variance_threshold``.
    variance_threshold : float
        In (0, 1]; used when ``n_modes`` is None: the smallest k whose
        cumulative explained variance reaches it (capped at n − 1). Default 0.99.
    group : str
        Name of the group (e.g. the region), stored in the basis.

    Returns
    -------
    EOFBasis
        The basis; each mode's largest-magnitude entry is positive, so the
        result does not depend on the order of the casts or the platform.

    Raises
    ------
    ValueError
        On fewer than 2 casts, casts with no common depth range, a cast
        that does not cover an explicit grid, casts identical on the grid
        (no anomaly variance), ``n_modes`` out of range or a threshold
        outside (0, 1].

    Examples
    --------
    >>> casts = [SoundSpeedProfile(depth_m=[0.0, 50.0, 100.0], speed_mps=c)
    ...          for c in ([1500.0, 1495.0, 1490.0], [1504.0, 1497.0, 1490.0],
    ...                    [1502.0, 1496.0, 1490.0])]
    >>> basis = build_eof_basis(casts, group="demo")
    >>> basis.n_modes, basis.mean_mps.tolist()
    (1, [1502.0, 1496.0, 1490.0])
    >>> a = basis.project(casts[1])
    >>> np.allclose(basis.speed(a), casts[1].speed_mps)
    True
    """
    casts = list(profiles)
    n = len(casts)
    if n < 2:
        raise ValueError(f"profiles: an EOF basis needs at least 2 casts, got {n}")
    threshold = float(variance_threshold)
    if not (0.0 < threshold <= 1.0):
        raise ValueError(f"variance_threshold = {variance_threshold!r} must lie in (0, 1]")
    if n_modes is not None:
        if isinstance(n_modes, bool) or int(n_modes) != n_modes or n_modes < 1:
            raise ValueError(f"n_modes = {n_modes!r} must be a positive integer")
        if n_modes > n - 1:
            raise ValueError(
                f"n_modes = {n_modes} exceeds n_casts - 1 = {n - 1}: "
                f"{n} casts give at most {n - 1} meaningful modes"
            )

    grid = _common_grid(casts) if depth_m is None else _explicit_grid(casts, depth_m)
    if n_modes is not None and n_modes > grid.size:
        raise ValueError(f"n_modes = {n_modes} exceeds the {grid.size} nodes of the depth grid")

    speeds = np.vstack([cast.speed(grid) for cast in casts])
    mean = speeds.mean(axis=0)
    anomalies = speeds - mean
    _, s, vt = np.linalg.svd(anomalies, full_matrices=False)
    total = float(np.sum(s**2))
    if float(np.max(np.abs(anomalies))) <= _IDENTICAL_MPS:
        raise ValueError(
            f"profiles: the {n} casts are identical on the depth grid; "
            "there is no anomaly variance to model"
        )
    ratio = s**2 / total

    if n_modes is None:
        cumulative = np.cumsum(ratio)
        k = int(np.argmax(cumulative >= threshold - _THRESHOLD_SLACK)) + 1
        if cumulative[-1] < threshold - _THRESHOLD_SLACK:
            k = ratio.size
        k = min(k, n - 1)
    else:
        k = int(n_modes)

    modes = _fix_signs(vt[:k])
    return EOFBasis(
        depth_m=grid,
        mean_mps=mean,
        modes=modes,
        singular_values=s[:k],
        explained_variance_ratio=ratio[:k],
        n_casts=n,
        group=group,
        residual_cov_m2s2=_leave_one_out_residual_cov(speeds, k),
    )


def _leave_one_out_residual_cov(speeds: np.ndarray, k: int) -> np.ndarray:
    """Representation error of a new profile: each cast misfit by the others' basis.

    For cast i, the mean and the first min(k, n − 2) modes of the other
    n − 1 casts are fitted to it by least squares; the misfits r_i give
    ``Σ r_i r_iᵀ / n``. It covers both the modes left out and the
    variability no historical cast showed, which the kept modes' own
    residual (zero for k = n − 1) would miss. Zero with two casts.
    """
    n, m = speeds.shape
    if n < 3:
        return np.zeros((m, m))
    misfit = np.empty_like(speeds)
    for i in range(n):
        others = np.delete(speeds, i, axis=0)
        mean = others.mean(axis=0)
        _, _, vt = np.linalg.svd(others - mean, full_matrices=False)
        modes = vt[: min(k, n - 2)]
        anomaly = speeds[i] - mean
        misfit[i] = anomaly - (anomaly @ modes.T) @ modes
    return misfit.T @ misfit / n


def _common_grid(casts: Sequence[SoundSpeedProfile]) -> np.ndarray:
    top_m = max(cast.top_m for cast in casts)
    bottom_m = min(cast.bottom_m for cast in casts)
    if not top_m < bottom_m:
        raise ValueError(
            f"profiles: the casts share no common depth range "
            f"(deepest top {top_m} m, shallowest bottom {bottom_m} m)"
        )
    nodes = np.unique(np.concatenate([cast.depth_m for cast in casts]))
    return nodes[(nodes >= top_m) & (nodes <= bottom_m)]


def _explicit_grid(casts: Sequence[SoundSpeedProfile], depth_m) -> np.ndarray:
    grid = np.array(depth_m, dtype=float)
    if grid.ndim != 1 or grid.size < 2:
        raise ValueError(f"depth_m must be 1-D with at least 2 nodes, got shape {grid.shape}")
    if not np.all(np.isfinite(grid)):
        raise ValueError(f"depth_m {grid.tolist()} has non-finite values")
    bad = np.flatnonzero(np.diff(grid) <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(f"depth_m[{i}] = {grid[i]} does not increase from {grid[i - 1]}")
    for i, cast in enumerate(casts):
        if cast.top_m > grid[0] or cast.bottom_m < grid[-1]:
            raise ValueError(
                f"profiles[{i}] ({cast.source or 'no source'}) spans "
                f"[{cast.top_m}, {cast.bottom_m}] m and does not cover depth_m "
                f"[{grid[0]}, {grid[-1]}] m"
            )
    return grid


def _fix_signs(modes: np.ndarray) -> np.ndarray:
    """Flip each row so that its first near-largest-magnitude entry is positive."""
    out = np.array(modes, dtype=float)
    for row in out:
        magnitude = np.abs(row)
        pivot = int(np.argmax(magnitude >= magnitude.max() * (1.0 - _SIGN_TIE_RTOL)))
        if row[pivot] < 0.0:
            row *= -1.0
    return out
