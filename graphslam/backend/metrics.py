"""How good an estimate is against the truth of a simulated log, in stable, named numbers.

:func:`metrics` compares any estimator's :class:`~graphslam.backend.estimate.Estimate`
with the truth part of the log — track, INS bias, contacts, SSP — and
checks its consistency by the NEES against two-sided 95 % χ² bounds (the
seed's "real-time measures of consistency and accuracy"; Bar-Shalom, Li and
Kirubarajan 2001, §5.4). Names are stable so that studies can tabulate
them across methods (:func:`metrics_table`). A reference estimate lives
here too: :func:`truth_estimate`, the truth dressed as an estimate (the
ceiling, and a fixture for tests); dead reckoning, the baseline every
method must beat, is an estimator of its own
(:func:`graphslam.backend.dead_reckoning.dead_reckoning_estimate`). Chart errors are
:mod:`graphslam.backend.chart`'s and only summarised here on request;
estimating anything is the estimators' business.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy.stats import chi2

from graphslam.backend.estimate import Estimate
from graphslam.missionlog.records import MissionLog

logger = logging.getLogger(__name__)

NAN = float("nan")


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


def anees_bounds(n_samples: int, dof: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² interval of the ANEES of ``n_samples`` errors of dimension ``dof``.

    For consistent estimates, K·dof·ANEES ~ χ²(K·dof), so the interval is
    [χ²⁻¹((1−q)/2, K·dof), χ²⁻¹((1+q)/2, K·dof)] / (K·dof).

    >>> lo, hi = anees_bounds(40, 3)
    >>> round(lo, 3), round(hi, 3)
    (0.763, 1.268)
    """
    if n_samples < 1 or dof < 1:
        return NAN, NAN
    n = n_samples * dof
    tail = 0.5 * (1.0 - confidence)
    return float(chi2.ppf(tail, n) / n), float(chi2.ppf(1.0 - tail, n) / n)


def nees(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared eᵀ P⁻¹ e of each row.

    Parameters
    ----------
    error : ndarray, shape (K, d)
    cov : ndarray, shape (K, d, d)

    Returns
    -------
    ndarray, shape (K,)
        NaN where the covariance is not finite or not positive definite.
    """
    e = np.asarray(error, dtype=float)
    p = np.asarray(cov, dtype=float)
    out = np.full(e.shape[0], np.nan)
    ok = np.all(np.isfinite(p), axis=(1, 2)) & np.all(np.isfinite(e), axis=1)
    for i in np.flatnonzero(ok):
        try:
            chol = np.linalg.cholesky(p[i])
        except np.linalg.LinAlgError:
            continue
        y = np.linalg.solve(chol, e[i])
        out[i] = float(y @ y)
    return out


def _consistency(prefix: str, d2: np.ndarray, dof: int) -> dict:
    finite = d2[np.isfinite(d2)]
    k = finite.size
    lo, hi = anees_bounds(k, dof)
    anees = float(np.mean(finite) / dof) if k else NAN
    return {
        f"{prefix}_anees": anees,
        f"{prefix}_anees_lower": lo,
        f"{prefix}_anees_upper": hi,
        f"{prefix}_anees_consistent": bool(k and lo <= anees <= hi),
        f"{prefix}_nees_count": k,
    }


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if x.size else NAN


# ---------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------


def metrics(log_with_truth: MissionLog, estimate: Estimate, *, chart: bool = False) -> dict:
    """Accuracy and consistency of an estimate against the log's truth.

    The truth track and bias are interpolated linearly at the estimate's
    ping times. Errors are estimated minus true.

    Parameters
    ----------
    log_with_truth : MissionLog
        A log with ``truth``.
    estimate : Estimate
        One row per ping.
    chart : bool, default False
        Also re-invert the fan with the estimate and add
        :func:`graphslam.backend.chart.chart_error_summary`'s ``chart_*``
        entries (costs a few ray traces per fan cell).

    Returns
    -------
    dict
        Track (m), over the K pings:

        - ``n_pings``: K.
        - ``position_rmse_m``: RMS of the 3-D position error.
        - ``position_horizontal_rmse_m``, ``position_depth_rmse_m``: RMS of
          the horizontal error magnitude and of the depth error.
        - ``position_final_error_m``, ``position_final_horizontal_error_m``:
          3-D and horizontal error at the last ping.
        - ``position_anees`` (mean NEES / 3 over pings with a usable
          covariance), ``position_anees_lower``, ``position_anees_upper``
          (two-sided 95 % χ² bounds for K pings, dof 3),
          ``position_anees_consistent`` (bool), ``position_nees_count``.

        INS velocity bias β (m/s):

        - ``bias_rmse_mps``: RMS of the 2-D bias error magnitude;
          ``bias_final_error_mps`` at the last ping.
        - ``bias_anees`` and its bounds, as for the position (dof 2).

        Contacts (m), matched by ``estimate.contact_id`` == truth
        ``contact_id`` (the detection id is the truth id in simulated logs
        with track ids):

        - ``contact_n_matched``, ``contact_n_unmatched`` (estimated contacts
          matched to none), ``contact_n_missed`` (true contacts not
          estimated). Contacts are matched by id; those whose id is not a
          truth id (started by data association) to the nearest unmatched
          true contact within ``CONTACT_MATCH_RADIUS_M`` (50 m), counted in
          ``contact_n_matched_by_position``.
        - ``contact_horizontal_rmse_m``, ``contact_depth_rmse_m``,
          ``contact_horizontal_max_m`` over the matched contacts.
        - ``contact_anees`` and its bounds (dof 3, J matched contacts).

        Sound speed (m/s), over the insonified column — from the true
        sonar depth at each ping down to the deepest true contact or fan
        cell of the log — at the estimate's grid nodes in that column,
        against the true profile of each ping interpolated there (nodes
        where the truth is NaN skipped):

        - ``ssp_rms_mps``: RMS over all pings and nodes;
          ``ssp_final_rms_mps`` at the last ping; ``ssp_max_abs_mps``.
        - ``ssp_column_bottom_m``: the bottom of that column (m).

        Cost (s):

        - ``run_time_s``: the estimate's total wall-clock time.
        - ``latency_p50_s``, ``latency_p90_s``, ``latency_p99_s``,
          ``latency_max_s``: percentiles of the finite per-ping latencies
          (NaN when none is finite).

    Raises
    ------
    ValueError
        Without truth, or when the estimate's times do not match the pings.
    """
    log = log_with_truth
    truth = log.truth
    if truth is None:
        raise ValueError("metrics: the log has no truth (log_with_truth.truth is None)")
    k = estimate.time_s.size
    if k != len(log.pings):
        raise ValueError(f"metrics: estimate has {k} pings, the log {len(log.pings)}")
    out: dict = {"method": estimate.method, "n_pings": k}
    t = estimate.time_s
    tr = truth.track
    true_pos = np.stack(
        [
            np.interp(t, tr.time_s, tr.east_m),
            np.interp(t, tr.time_s, tr.north_m),
            np.interp(t, tr.time_s, tr.depth_m),
        ],
        axis=-1,
    )
    err = estimate.position_m - true_pos
    horizontal = np.hypot(err[:, 0], err[:, 1])
    out["position_rmse_m"] = _rms(np.linalg.norm(err, axis=1))
    out["position_horizontal_rmse_m"] = _rms(horizontal)
    out["position_depth_rmse_m"] = _rms(err[:, 2])
    out["position_final_error_m"] = float(np.linalg.norm(err[-1])) if k else NAN
    out["position_final_horizontal_error_m"] = float(horizontal[-1]) if k else NAN
    out.update(_consistency("position", nees(err, estimate.position_cov_m2), 3))

    true_bias = np.stack(
        [np.interp(t, tr.time_s, tr.bias_east_mps), np.interp(t, tr.time_s, tr.bias_north_mps)],
        axis=-1,
    )
    b_err = estimate.bias_mps - true_bias
    b_mag = np.linalg.norm(b_err, axis=1)
    out["bias_rmse_mps"] = _rms(b_mag)
    out["bias_final_error_mps"] = float(b_mag[-1]) if k else NAN
    out.update(_consistency("bias", nees(b_err, estimate.bias_cov), 2))

    out.update(_contact_metrics(log, estimate))
    out.update(_ssp_metrics(log, estimate, true_pos[:, 2]))

    out["run_time_s"] = float(estimate.run_time_s)
    lat = estimate.latency_s[np.isfinite(estimate.latency_s)]
    for name, q in (("p50", 50.0), ("p90", 90.0), ("p99", 99.0), ("max", 100.0)):
        out[f"latency_{name}_s"] = float(np.percentile(lat, q)) if lat.size else NAN
    if chart:
        from graphslam.backend.chart import chart_error_summary, soundings

        out.update(chart_error_summary(log, soundings(log.without_truth(), estimate)))
    return out


CONTACT_MATCH_RADIUS_M = 50.0  # match radius (m) for contacts without a truth id


def _contact_metrics(log: MissionLog, estimate: Estimate) -> dict:
    tc = log.truth.contacts
    true_ids = tc.contact_id
    lookup = {int(c): i for i, c in enumerate(true_ids)}
    est_rows = [j for j, c in enumerate(estimate.contact_id) if int(c) in lookup]
    truth_rows = [lookup[int(estimate.contact_id[j])] for j in est_rows]
    # Contacts the estimator labelled itself (data association) are matched to
    # the nearest still-unmatched true contact, greedily, within the radius.
    free_est = [j for j in range(estimate.contact_id.size) if j not in est_rows]
    free_true = [i for i in range(true_ids.size) if i not in truth_rows]
    pairs = sorted(
        (
            float(
                np.hypot(
                    estimate.contact_m[j, 0] - tc.east_m[i],
                    estimate.contact_m[j, 1] - tc.north_m[i],
                )
            ),
            j,
            i,
        )
        for j in free_est
        for i in free_true
    )
    by_position = 0
    for dist, j, i in pairs:
        if dist > CONTACT_MATCH_RADIUS_M:
            break
        if j in est_rows or i in truth_rows:
            continue
        est_rows.append(j)
        truth_rows.append(i)
        by_position += 1
    out = {
        "contact_n_matched_by_position": by_position,
        "contact_n_matched": len(est_rows),
        "contact_n_unmatched": int(estimate.contact_id.size - len(est_rows)),
        "contact_n_missed": int(len(set(lookup.values()) - set(truth_rows))),
    }
    if est_rows:
        true_xyz = np.stack(
            [tc.east_m[truth_rows], tc.north_m[truth_rows], tc.depth_m[truth_rows]], axis=-1
        )
        e = estimate.contact_m[est_rows] - true_xyz
        h = np.hypot(e[:, 0], e[:, 1])
        out["contact_horizontal_rmse_m"] = _rms(h)
        out["contact_depth_rmse_m"] = _rms(e[:, 2])
        out["contact_horizontal_max_m"] = float(h.max())
        d2 = nees(e, estimate.contact_cov_m2[est_rows])
    else:
        out["contact_horizontal_rmse_m"] = NAN
        out["contact_depth_rmse_m"] = NAN
        out["contact_horizontal_max_m"] = NAN
        d2 = np.zeros(0)
    out.update(_consistency("contact", d2, 3))
    return out


def _ssp_metrics(log: MissionLog, estimate: Estimate, sonar_depth_m: np.ndarray) -> dict:
    truth = log.truth
    deepest = [truth.contacts.depth_m, truth.fan_depth_m]
    candidates = np.concatenate([np.asarray(d, dtype=float).ravel() for d in deepest])
    candidates = candidates[np.isfinite(candidates)]
    bottom = float(candidates.max()) if candidates.size else float(np.nanmax(sonar_depth_m))
    z = estimate.ssp_depth_m
    sq, final = [], NAN
    for k in range(estimate.time_s.size):
        in_col = (z >= sonar_depth_m[k]) & (z <= bottom)
        c_est = estimate.ssp_speed_mps[estimate.ssp_epoch_of_ping[k], in_col]
        c_true = np.interp(
            z[in_col], truth.ssp_depth_m, truth.ssp_speed_mps[k], left=np.nan, right=np.nan
        )
        d = c_est - c_true
        d = d[np.isfinite(d)]
        sq.append(d)
        if k == estimate.time_s.size - 1:
            final = _rms(d)
    all_d = np.concatenate(sq) if sq else np.zeros(0)
    return {
        "ssp_rms_mps": _rms(all_d),
        "ssp_final_rms_mps": final,
        "ssp_max_abs_mps": float(np.max(np.abs(all_d))) if all_d.size else NAN,
        "ssp_column_bottom_m": bottom,
    }


# ---------------------------------------------------------------------------
# reference estimates
# ---------------------------------------------------------------------------


def truth_estimate(
    log_with_truth: MissionLog,
    *,
    position_sigma_m: float = 0.01,
    contact_sigma_m: float = 0.01,
    bias_sigma_mps: float = 1e-4,
) -> Estimate:
    """The truth as an :class:`Estimate`: true track, bias, contacts and per-ping SSP.

    Covariances are isotropic with the given σ; the SSP has one epoch per
    ping (the true local profile on the truth's grid, σ 0; nodes where the
    truth is NaN are filled with the deepest finite speed). The ceiling of
    every metric, and a fixture for tests of charts and metrics.
    """
    truth = log_with_truth.truth
    if truth is None:
        raise ValueError("truth_estimate: the log has no truth")
    t = log_with_truth.pings.time_s
    tr = truth.track
    k = t.size
    pos = np.stack(
        [
            np.interp(t, tr.time_s, tr.east_m),
            np.interp(t, tr.time_s, tr.north_m),
            np.interp(t, tr.time_s, tr.depth_m),
        ],
        axis=-1,
    )
    bias = np.stack(
        [np.interp(t, tr.time_s, tr.bias_east_mps), np.interp(t, tr.time_s, tr.bias_north_mps)],
        axis=-1,
    )
    speed = np.array(truth.ssp_speed_mps, dtype=float)
    for row in speed:
        finite = np.flatnonzero(np.isfinite(row))
        if finite.size:
            row[finite[-1] + 1 :] = row[finite[-1]]
    tc = truth.contacts
    j = len(tc)
    return Estimate(
        method="truth",
        time_s=t,
        position_m=pos,
        position_cov_m2=np.broadcast_to(np.eye(3) * position_sigma_m**2, (k, 3, 3)),
        bias_mps=bias,
        bias_cov=np.broadcast_to(np.eye(2) * bias_sigma_mps**2, (k, 2, 2)),
        contact_id=tc.contact_id,
        contact_m=np.stack([tc.east_m, tc.north_m, tc.depth_m], axis=-1).reshape(j, 3),
        contact_cov_m2=np.broadcast_to(np.eye(3) * contact_sigma_m**2, (j, 3, 3)),
        ssp_depth_m=truth.ssp_depth_m,
        ssp_speed_mps=speed,
        ssp_sigma_mps=np.zeros_like(speed),
        ssp_epoch_of_ping=np.arange(k),
        eof_coefficients=np.zeros((k, 0)),
        eof_cov=np.zeros((k, 0, 0)),
        latency_s=np.full(k, np.nan),
        run_time_s=0.0,
    )


# ---------------------------------------------------------------------------
# table
# ---------------------------------------------------------------------------

# (heading, metric name, format, scale to the printed unit)
_COLUMNS = (
    ("pos RMSE m", "position_rmse_m", "{:.2f}", 1.0),
    ("final m", "position_final_error_m", "{:.2f}", 1.0),
    ("contact h m", "contact_horizontal_rmse_m", "{:.2f}", 1.0),
    ("contact z m", "contact_depth_rmse_m", "{:.2f}", 1.0),
    ("SSP RMS m/s", "ssp_rms_mps", "{:.2f}", 1.0),
    ("p99 lat ms", "latency_p99_s", "{:.1f}", 1e3),
)


def _fmt(value, spec: str = "{:.2f}", scale: float = 1.0) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "-"
    if not math.isfinite(v):
        return "-"
    return spec.format(v * scale)


def anees_outside(m: dict, prefix: str = "position") -> bool:
    """Whether ``<prefix>_anees`` lies outside its two-sided 95 % interval (False if unknown).

    >>> anees_outside({"position_anees": 0.17, "position_anees_lower": 0.76,
    ...                "position_anees_upper": 1.27})
    True
    """
    try:
        value, lo, hi = (float(m[f"{prefix}_anees{s}"]) for s in ("", "_lower", "_upper"))
    except (KeyError, TypeError, ValueError):
        return False
    if not (math.isfinite(value) and math.isfinite(lo) and math.isfinite(hi)):
        return False
    return not lo <= value <= hi


#: Legend line of :func:`metrics_table` when an ANEES is marked.
ANEES_LEGEND = (
    "* ANEES outside its 95 % interval: the estimator's covariance is not consistent with "
    "its errors (below: too pessimistic; above: overconfident)"
)


def metrics_table(rows: dict[str, dict]) -> str:
    """A fixed-width text table of the main metrics, one line per method.

    Columns: position RMSE (m), final position error (m), contact
    horizontal and depth RMSE (m), SSP RMS (m/s), position ANEES with its
    95 % bounds, p99 per-ping latency (ms). Missing or NaN entries print
    as "-". An ANEES outside its interval is marked ``*`` and a legend line
    (:data:`ANEES_LEGEND`) follows the table.

    Examples
    --------
    >>> row = {"position_rmse_m": 1.234, "position_anees": 1.0,
    ...        "position_anees_lower": 0.8, "position_anees_upper": 1.2}
    >>> print(metrics_table({"isam2": row}))  # doctest: +NORMALIZE_WHITESPACE
    method pos RMSE m final m contact h m contact z m SSP RMS m/s ANEES [95 %] p99 lat ms
    isam2        1.23       -           -           -           - 1.00 [0.80, 1.20]      -
    >>> low = dict(row, position_anees=0.17)
    >>> print(metrics_table({"imm": low}).splitlines()[1])  # doctest: +NORMALIZE_WHITESPACE
    imm          1.23       -           -           -           - 0.17* [0.80, 1.20]     -
    """
    name_w = max([6, *(len(str(n)) for n in rows)])
    heads = [c[0] for c in _COLUMNS[:5]] + ["ANEES [95 %]", _COLUMNS[5][0]]
    widths = [max(len(h), 8) for h in heads]
    widths[5] = max(widths[5], 22)  # "1.25e+03* [0.80, 1.20]"

    def line(first: str, cells: list[str]) -> str:
        return " ".join(
            [f"{first:<{name_w}}", *(f"{c:>{w}}" for c, w in zip(cells, widths, strict=True))]
        )

    lines = [line("method", heads)]
    marked = False
    for name, m in rows.items():
        cells = [_fmt(m.get(key), spec, scale) for _, key, spec, scale in _COLUMNS]
        value = m.get("position_anees")
        anees = _fmt(value, "{:.3g}" if _fmt(value) != "-" and float(value) >= 100.0 else "{:.2f}")
        if anees != "-":
            lo = _fmt(m.get("position_anees_lower"))
            hi = _fmt(m.get("position_anees_upper"))
            star = "*" if anees_outside(m) else ""
            marked = marked or bool(star)
            anees = f"{anees}{star} [{lo}, {hi}]"
        cells.insert(5, anees)
        lines.append(line(str(name), cells))
    if marked:
        lines.append(ANEES_LEGEND)
    return "\n".join(lines)
