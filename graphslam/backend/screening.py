"""Screening of a mission log before graph building: find, count and drop faulty measurements.

A backend that runs for hours unattended must keep going through bad data,
never lose what it accepted, and say clearly what it rejected.
:func:`screen` checks every measurement table of a
:class:`~graphslam.missionlog.MissionLog` before any factor is built and
returns a clean log plus a :class:`FaultReport`: per fault type the number of
rows, the action taken and the first few examples (table, row of the input
log, field, value). Rows that cannot be measurements (non-finite values,
angles out of range, impossible travel times, time going backwards, ...)
are dropped, and rows that hang on a dropped row (the detections and fan
cells of a dropped ping, the nodes of a dropped cast) go with it and are
counted too; nothing else is touched, and the truth part of a simulated
log, when present, is realigned row for row so metrics still apply. Faults
that are data rather than errors (gaps in the INS stream) are kept and
reported. The fault types, how each is detected and what is done are listed
in ``docs/faults.md``. :func:`runtime_faults` adds what only the run can see
(detections with no eigenray through the SSP estimate, residuals the Huber
kernel down-weighted, unlabelled detections that no gate accepted) to the
same report. The module leaves the estimation itself to the smoothers and
baselines, and the strict file rules to :mod:`graphslam.missionlog.io`
(a file that breaks them does not read; a log built in memory, from a
converter or a simulation, is screened here).

Examples
--------
>>> import numpy as np
>>> from dataclasses import replace
>>> from graphslam.missionlog import MEASUREMENT_TABLES, MissionLog, records
>>> tables = {name: table.empty() for name, table in MEASUREMENT_TABLES.items()}
>>> tables["depth"] = records.DepthTable(time_s=[0.0, 1.0, 1.0, 2.0], depth_m=[5, 5, 5, np.nan])
>>> clean, report = screen(MissionLog(meta={}, sensors={}, **tables))
>>> len(clean.depth), report.counts
(2, {'non_finite': 1, 'duplicate_timestamp': 1})
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from graphslam.acoustics.ssp import MAX_SPEED_MPS, MIN_SPEED_MPS
from graphslam.missionlog.pings import COVERAGE_TOLERANCE_INTERVALS, VelocityIntegral, covered
from graphslam.missionlog.records import (
    AssociationTruth,
    MissionLog,
    Truth,
)

__all__ = ["FAULT_TYPES", "FaultReport", "ScreeningConfig", "runtime_faults", "screen"]

log_ = logging.getLogger(__name__)

#: Every fault type :func:`screen` and :func:`runtime_faults` report, with what is done.
FAULT_TYPES: Mapping[str, str] = {
    "non_finite": "row dropped",
    "sigma_not_positive": "row dropped",
    "elevation_out_of_range": "row dropped",
    "bearing_outside_sector": "row dropped",
    "travel_time_not_positive": "row dropped",
    "travel_time_beyond_range": "row dropped",
    "speed_out_of_range": "row dropped",
    "depth_out_of_range": "row dropped",
    "speed_over_ground_out_of_range": "row dropped",
    "position_out_of_range": "row dropped",
    "fix_contradicts_dead_reckoning": "row dropped (farther from dead reckoning than any drift)",
    "ping_outside_ins": "row dropped (no INS record to dead-reckon it)",
    "ping_outside_depth": "kept, without a depth measurement",
    "ping_outside_velocimeter": "kept, without a velocimeter measurement",
    "index_out_of_range": "row dropped",
    "duplicate_timestamp": "row dropped (the first row with that time is kept)",
    "backwards_timestamp": "row dropped (fewest rows dropped to restore time order)",
    "ping_index_unsorted": "rows reordered by ping (stable)",
    "parent_dropped": "row dropped with its ping or cast",
    "cast_node_not_deepening": "node dropped",
    "cast_too_few_nodes": "cast dropped",
    "track_outlier": "row dropped (inconsistent with the same track on nearby pings)",
    "ins_gap": "kept (odometry over the gap is reported)",
    "cast_contradicts_velocimeter": "cast excluded from the EOF basis",
    "cast_contradicts_velocimeter_kept": "kept with a warning (no other cast in its group)",
    "no_eigenray": "detection unused or its factor inactive at the estimate",
    "huber_downweighted": "kept, down-weighted by the Huber kernel",
    "outlier_rejected": "detection not used by a filter (its update's NIS beyond outlier_nis)",
    "unassociated_detection": "unlabelled detection in no factor (false alarm or not confirmed)",
}

#: Tables whose rows are a time series (``time_s`` strictly increasing after screening).
_TIME_SERIES = ("ins", "depth", "velocimeter", "navfix", "pings")
#: Tables of sonar returns (detections and single-ping bathymetry cells).
_RETURNS = ("detections", "fan")
#: Parent table, child tables and the child's index column into the parent.
_CHILDREN = (("pings", _RETURNS, "ping_index"), ("casts", ("cast_nodes",), "cast_index"))


@dataclass(frozen=True, kw_only=True)
class ScreeningConfig:
    """Thresholds of :func:`screen` (defaults in brackets).

    Parameters
    ----------
    ins_gap_factor : float
        An INS interval longer than this many times the median interval is a
        gap [5].
    range_margin : float
        A return is beyond range when its two-way time exceeds
        ``2 range_margin hypot(max_range_m, deepest cast node) / MIN_SPEED_MPS``:
        the slant path to the farthest point the sonar can see, lengthened by
        this factor for ray curvature, at the slowest physical sound speed [1.25].
    bearing_margin_sigmas : float
        Bearings may exceed the half sector by this many bearing σ [3].
    min_depth_m : float
        Depth-sensor readings above this (m, negative: above the surface) are
        out of range [-1].
    track_gate_sigmas : float or None
        Gate of the track consistency check, in units of max(σ, robust local
        scatter) [6]; None disables it. See :func:`screen`.
    track_window_pings : int
        Half window (pings) of the track consistency check [4].
    cast_velocimeter_tolerance_mps : float
        A cast whose speed at the vehicle's median depth differs from the
        median velocimeter reading by more than this contradicts it [15]:
        casts of one region spread by up to about 8 m/s at 50 m in the SAB
        scenario (and the seed's own outdated cast by 7 m/s), so only a
        difference well beyond ocean variability is called a contradiction.
    max_depth_m : float
        Depth-sensor and cast depths below this (m) are out of range
        [11,000: the deepest ocean].
    max_speed_mps : float
        INS velocities (each axis and horizontally) above this (m/s) are
        out of range [30: 58 knots, beyond any submarine or UUV].
    max_offset_m : float
        NAV fix positions farther than this from the log's origin (m) are
        out of range [5e6].
    max_drift_mps : float
        A NAV fix contradicts dead reckoning when it is farther from the
        previous kept fix carried forward by the INS than ``max_drift_mps``
        times the time between them plus ``fix_gate_sigmas`` times the two
        fixes' combined σ [0.5: 1 knot of uncorrected INS drift, far beyond
        a navigation-grade INS's ≈ 1 nmi/h].
    fix_gate_sigmas : float
        See ``max_drift_mps`` [6].
    coverage_tolerance_intervals : float
        A ping more than this many of a table's sample intervals before its
        first or after its last sample is outside it [2].
    max_examples : int
        Examples kept per fault type [5].
    """

    ins_gap_factor: float = 5.0
    range_margin: float = 1.25
    bearing_margin_sigmas: float = 3.0
    min_depth_m: float = -1.0
    track_gate_sigmas: float | None = 6.0
    track_window_pings: int = 4
    cast_velocimeter_tolerance_mps: float = 15.0
    max_depth_m: float = 11_000.0
    max_speed_mps: float = 30.0
    max_offset_m: float = 5.0e6
    max_drift_mps: float = 0.5
    fix_gate_sigmas: float = 6.0
    coverage_tolerance_intervals: float = COVERAGE_TOLERANCE_INTERVALS
    max_examples: int = 5


@dataclass
class FaultReport:
    """Counts of each fault type with the action taken and the first examples.

    ``as_dict()`` is the plain (JSON-ready) form stored in
    ``Estimate.info["faults"]``::

        {"total": 3,
         "faults": {"non_finite": {"count": 2, "action": "row dropped",
                                   "tables": {"ins": 1, "detections": 1},
                                   "examples": [{"table": "ins", "row": 7,
                                                 "field": "heading_rad", "value": nan}, ...]},
                    ...}}

    Rows are 0-based rows of the log given to :func:`screen`.
    """

    max_examples: int = 5
    entries: dict = field(default_factory=dict)
    #: Input row of each output row, per table (set by :func:`screen`; not in ``as_dict``).
    source_rows: dict = field(default_factory=dict, repr=False)

    def add(self, fault: str, table: str, rows, field_name: str, values, *, action=None) -> None:
        """Record ``len(rows)`` rows of ``table`` with fault ``fault`` (no-op when empty)."""
        rows = np.asarray(rows, dtype=int).reshape(-1)
        if rows.size == 0:
            return
        values = np.broadcast_to(np.asarray(values), rows.shape)
        entry = self.entries.setdefault(
            fault,
            {"count": 0, "action": action or FAULT_TYPES[fault], "tables": {}, "examples": []},
        )
        entry["count"] += int(rows.size)
        entry["tables"][table] = entry["tables"].get(table, 0) + int(rows.size)
        room = self.max_examples - len(entry["examples"])
        for row, value in zip(rows[:room], values[:room], strict=True):
            entry["examples"].append(
                {"table": table, "row": int(row), "field": field_name, "value": _plain(value)}
            )
        log_.warning(
            "%s: %d row(s) of table '%s' (field '%s', first row %d, value %r): %s",
            fault,
            rows.size,
            table,
            field_name,
            int(rows[0]),
            _plain(values[0]),
            entry["action"],
        )

    def add_count(self, fault: str, table: str, n: int, **extra) -> None:
        """Record ``n`` rows of ``table`` with fault ``fault`` whose rows are not known."""
        if n <= 0:
            return
        entry = self.entries.setdefault(
            fault, {"count": 0, "action": FAULT_TYPES[fault], "tables": {}, "examples": []}
        )
        entry["count"] += int(n)
        entry["tables"][table] = entry["tables"].get(table, 0) + int(n)
        entry.update(extra)
        log_.warning("%s: %d row(s) of table '%s': %s", fault, n, table, entry["action"])

    @property
    def counts(self) -> dict[str, int]:
        """Rows per fault type, in the order first seen."""
        return {fault: entry["count"] for fault, entry in self.entries.items()}

    def count(self, fault: str, table: str | None = None) -> int:
        entry = self.entries.get(fault)
        if entry is None:
            return 0
        return entry["count"] if table is None else entry["tables"].get(table, 0)

    def as_dict(self) -> dict:
        """The report as plain dicts, lists, ints, floats and strings (a deep copy)."""
        return {
            "total": int(sum(self.counts.values())),
            "faults": copy.deepcopy(self.entries),
        }


def _plain(value):
    """A numpy scalar as a Python number or string; NaN and infinities as "nan", "inf", "-inf".

    Strings keep the report strict JSON (metrics.json is written with
    ``allow_nan=False``) and still say what the value was.
    """
    value = np.asarray(value).reshape(-1)[0] if np.ndim(value) else value
    value = value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    return value


def _sensor_float(log: MissionLog, sensor: str, key: str) -> float | None:
    try:
        value = float(log.sensors.get(sensor, {}).get(key))
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) and value > 0.0 else None


def _monotone_rows(t: np.ndarray) -> np.ndarray:
    """Indices of the longest strictly increasing subsequence of ``t`` (earliest on ties).

    The fewest rows to drop so that the rest is in time order: one clock
    glitch forward or backward costs one row, not every row after it.
    """
    import bisect

    n = t.size
    if n == 0 or np.all(np.diff(t) > 0.0):
        return np.arange(n)
    tails: list[float] = []
    tail_index: list[int] = []
    parent = np.full(n, -1)
    for i, value in enumerate(t.tolist()):
        pos = bisect.bisect_left(tails, value)
        if pos == len(tails):
            tails.append(value)
            tail_index.append(i)
        elif value < tails[pos]:
            tails[pos] = value
            tail_index[pos] = i
        else:
            continue  # equal to the tail there: keep the earlier row
        parent[i] = tail_index[pos - 1] if pos else -1
    out = []
    i = tail_index[-1]
    while i >= 0:
        out.append(i)
        i = parent[i]
    return np.array(out[::-1], dtype=int)


class _Screen:
    """Working state: columns and keep-masks of every table, by the input's rows."""

    def __init__(self, log: MissionLog, config: ScreeningConfig) -> None:
        self.log = log
        self.config = config
        self.report = FaultReport(max_examples=config.max_examples)
        self.columns = {name: table.columns() for name, table in log.tables().items()}
        self.keep = {name: np.ones(len(table), dtype=bool) for name, table in log.tables().items()}
        self.order = {name: np.arange(len(table)) for name, table in log.tables().items()}

    def drop(self, fault: str, table: str, bad: np.ndarray, field_name: str, values=None) -> None:
        """Drop kept rows where ``bad`` holds, recording them as ``fault``."""
        hit = self.keep[table] & bad
        rows = np.flatnonzero(hit)
        if values is None:
            values = self.columns[table][field_name]
        self.report.add(fault, table, rows, field_name, np.asarray(values)[rows])
        self.keep[table] &= ~hit

    # -- row rules ---------------------------------------------------------------

    def non_finite(self) -> None:
        for table, cols in self.columns.items():
            for name, values in cols.items():
                if values.dtype.kind == "f":
                    self.drop("non_finite", table, ~np.isfinite(values), name)

    def value_ranges(self) -> None:
        c, log, cfg = self.columns, self.log, self.config
        for name in ("sigma_time_s", "sigma_elevation_rad", "sigma_bearing_rad"):
            self.drop("sigma_not_positive", "detections", c["detections"][name] <= 0.0, name)
        self.drop("sigma_not_positive", "navfix", c["navfix"]["sigma_m"] <= 0.0, "sigma_m")
        sector = _sensor_float(log, "fls", "sector_rad")
        max_range = _sensor_float(log, "fls", "max_range_m")
        sigma_bearing = _sensor_float(log, "fls", "sigma_bearing_rad") or 0.0
        half = np.pi if sector is None else 0.5 * sector + cfg.bearing_margin_sigmas * sigma_bearing
        deepest = float(np.max(c["cast_nodes"]["depth_m"], initial=0.0, where=self.keep_finite()))
        for table in _RETURNS:
            cols = c[table]
            self.drop(
                "elevation_out_of_range",
                table,
                np.abs(cols["elevation_rad"]) > 0.5 * np.pi,
                "elevation_rad",
            )
            self.drop(
                "bearing_outside_sector", table, np.abs(cols["bearing_rad"]) > half, "bearing_rad"
            )
            tau = cols["two_way_time_s"]
            self.drop("travel_time_not_positive", table, tau <= 0.0, "two_way_time_s")
            if max_range is not None:
                tau_max = 2.0 * cfg.range_margin * np.hypot(max_range, deepest) / MIN_SPEED_MPS
                self.drop("travel_time_beyond_range", table, tau > tau_max, "two_way_time_s")
        for table in ("velocimeter", "cast_nodes"):
            speed = c[table]["speed_mps"]
            bad = (speed < MIN_SPEED_MPS) | (speed > MAX_SPEED_MPS)
            self.drop("speed_out_of_range", table, bad, "speed_mps")
        depth = c["depth"]["depth_m"]
        bad = (depth < cfg.min_depth_m) | (depth > cfg.max_depth_m)
        self.drop("depth_out_of_range", "depth", bad, "depth_m")
        depth = c["cast_nodes"]["depth_m"]
        bad = (depth < 0.0) | (depth > cfg.max_depth_m)
        self.drop("depth_out_of_range", "cast_nodes", bad, "depth_m")
        ins = c["ins"]
        horizontal = np.hypot(ins["velocity_east_mps"], ins["velocity_north_mps"])
        for name in ("velocity_east_mps", "velocity_north_mps", "velocity_down_mps"):
            with np.errstate(invalid="ignore"):
                bad = (np.abs(ins[name]) > cfg.max_speed_mps) | (horizontal > cfg.max_speed_mps)
            self.drop("speed_over_ground_out_of_range", "ins", bad, name)
        for name in ("east_m", "north_m"):
            bad = np.abs(c["navfix"][name]) > cfg.max_offset_m
            self.drop("position_out_of_range", "navfix", bad, name)
        n_pings, n_casts = len(log.pings), len(log.casts)
        for table in _RETURNS:
            index = c[table]["ping_index"]
            self.drop("index_out_of_range", table, (index < 0) | (index >= n_pings), "ping_index")
        index = c["cast_nodes"]["cast_index"]
        self.drop(
            "index_out_of_range", "cast_nodes", (index < 0) | (index >= n_casts), "cast_index"
        )

    def keep_finite(self) -> np.ndarray:
        return self.keep["cast_nodes"] & np.isfinite(self.columns["cast_nodes"]["depth_m"])

    def time_order(self) -> None:
        for table in _TIME_SERIES:
            t = self.columns[table]["time_s"]
            rows = np.flatnonzero(self.keep[table])
            kept = rows[_monotone_rows(t[rows])]
            out = np.setdiff1d(rows, kept)
            if out.size == 0:
                continue
            duplicate = np.isin(t[out], t[kept])
            for fault, sel in (
                ("duplicate_timestamp", duplicate),
                ("backwards_timestamp", ~duplicate),
            ):
                bad = np.zeros(t.size, dtype=bool)
                bad[out[sel]] = True
                self.drop(fault, table, bad, "time_s")

    def orphans(self) -> None:
        """Drop the returns of dropped pings and the nodes of dropped casts."""
        for parent, children, index_name in _CHILDREN:
            alive = self.keep[parent]
            for child in children:
                index = self.columns[child][index_name]
                valid = (index >= 0) & (index < alive.size)
                orphan = np.zeros(index.size, dtype=bool)
                orphan[valid] = ~alive[index[valid]]
                self.drop("parent_dropped", child, orphan, index_name)

    def cast_nodes(self) -> None:
        """Nodes must deepen within each cast; a cast needs two nodes."""
        c = self.columns["cast_nodes"]
        rows = np.flatnonzero(self.keep["cast_nodes"])
        bad = np.zeros(self.keep["cast_nodes"].size, dtype=bool)
        for cast in np.unique(c["cast_index"][rows]):
            mine = rows[c["cast_index"][rows] == cast]
            depth = c["depth_m"][mine]
            deeper = depth > np.concatenate(([-np.inf], np.maximum.accumulate(depth)[:-1]))
            bad[mine[~deeper]] = True
        self.drop("cast_node_not_deepening", "cast_nodes", bad, "depth_m")
        counts = np.bincount(
            c["cast_index"][self.keep["cast_nodes"]], minlength=self.keep["casts"].size
        )
        self.drop("cast_too_few_nodes", "casts", counts < 2, "time_s", values=counts)

    def ping_order(self) -> None:
        """Returns must be grouped by ping in order (the builder splits them by ping)."""
        for table in _RETURNS:
            index = self.columns[table]["ping_index"]
            rows = np.flatnonzero(self.keep[table])
            if np.all(np.diff(index[rows]) >= 0):
                continue
            late = np.zeros(index.size, dtype=bool)
            late[rows[1:]] = np.diff(index[rows]) < 0
            self.report.add(
                "ping_index_unsorted", table, np.flatnonzero(late), "ping_index", index[late]
            )
            self.order[table] = np.argsort(index, kind="stable")

    def track_outliers(self) -> None:
        """Detections of one sonar track that jump away from the same track on nearby pings.

        A fixed contact seen from a vehicle moving at a few m/s gives
        smooth series of τ, θ and φ over pings. For each row, a Theil-Sen
        line through the other rows of its track within ±``track_window_pings``
        predicts the row; a residual beyond ``track_gate_sigmas`` times
        max(σ, 1.4826 MAD of the window's residuals) is an outlier. Tracks
        with more than one arrival on a ping (multipath) are left to the
        robust kernel, as are tracks with fewer than five rows.
        """
        gate = self.config.track_gate_sigmas
        if gate is None:
            return
        c = self.columns["detections"]
        keep = self.keep["detections"]
        window = self.config.track_window_pings
        bad = np.zeros(keep.size, dtype=bool)
        culprit = np.full(keep.size, "", dtype=object)
        ids = c["detection_id"]
        for track in np.unique(ids[keep & (ids >= 0)]):
            rows = np.flatnonzero(keep & (ids == track))
            ping = c["ping_index"][rows]
            if rows.size < 5 or np.unique(ping).size != rows.size:
                continue
            order = np.argsort(ping, kind="stable")
            rows, ping = rows[order], ping[order]
            # Neighbours of each row: the other rows of the track within the window.
            lo = np.searchsorted(ping, ping - window, side="left")
            hi = np.searchsorted(ping, ping + window, side="right")
            slot = lo[:, None] + np.arange(2 * window + 1)[None, :]
            valid = (slot < hi[:, None]) & (slot != np.arange(rows.size)[:, None])
            slot = np.minimum(slot, rows.size - 1)
            enough = valid.sum(axis=1) >= 4
            for name, sigma_name in (
                ("two_way_time_s", "sigma_time_s"),
                ("elevation_rad", "sigma_elevation_rad"),
                ("bearing_rad", "sigma_bearing_rad"),
            ):
                x = c[name][rows]
                resid, mad = _theil_sen_residuals(
                    ping[slot].astype(float), x[slot], valid, ping.astype(float), x
                )
                scale = np.maximum(c[sigma_name][rows], 1.4826 * mad)
                with np.errstate(invalid="ignore"):
                    out = enough & (np.abs(resid) > gate * scale) & ~bad[rows]
                bad[rows[out]] = True
                culprit[rows[out]] = name
        for name in ("two_way_time_s", "elevation_rad", "bearing_rad"):
            self.drop("track_outlier", "detections", bad & (culprit == name), name)

    def fixes_vs_dead_reckoning(self) -> None:
        """Drop fixes farther from the INS-carried previous fix than any drift explains.

        Fixes are taken in time order; each is compared with the previous
        kept one carried forward by the logged INS velocity (trapezoid rule).
        The first fix is the anchor and is never dropped here.
        """
        cfg = self.config
        ins, nav = self.columns["ins"], self.columns["navfix"]
        keep_ins = self.keep["ins"]
        t_ins = ins["time_s"][keep_ins]
        if t_ins.size < 2:
            return
        ve = VelocityIntegral.of(t_ins, ins["velocity_east_mps"][keep_ins])
        vn = VelocityIntegral.of(t_ins, ins["velocity_north_mps"][keep_ins])
        rows = np.flatnonzero(self.keep["navfix"])
        rows = rows[np.argsort(nav["time_s"][rows], kind="stable")]
        bad = np.zeros(self.keep["navfix"].size, dtype=bool)
        distance = np.zeros(bad.size)
        last = None
        for row in rows:
            if last is None:
                last = row
                continue
            t0, t1 = nav["time_s"][last], nav["time_s"][row]
            e = nav["east_m"][last] + ve.between(t0, t1)
            n = nav["north_m"][last] + vn.between(t0, t1)
            miss = float(np.hypot(nav["east_m"][row] - e, nav["north_m"][row] - n))
            sigma = float(np.hypot(nav["sigma_m"][row], nav["sigma_m"][last]))
            if miss > cfg.max_drift_mps * abs(t1 - t0) + cfg.fix_gate_sigmas * sigma:
                bad[row] = True
                distance[row] = miss
                continue
            last = row
        self.drop(
            "fix_contradicts_dead_reckoning",
            "navfix",
            bad,
            "distance_from_dead_reckoning_m",
            values=distance,
        )

    def ping_coverage(self) -> None:
        """Pings outside the INS record are dropped; outside depth or velocimeter, reported."""
        tol = self.config.coverage_tolerance_intervals
        t_ping = self.columns["pings"]["time_s"]
        for table, fault in (
            ("ins", "ping_outside_ins"),
            ("depth", "ping_outside_depth"),
            ("velocimeter", "ping_outside_velocimeter"),
        ):
            t = self.columns[table]["time_s"][self.keep[table]]
            if t.size == 0:
                continue  # a missing table is not a coverage fault (depth/velocimeter optional)
            outside = ~covered(t_ping, t, tol)
            if table == "ins":
                self.drop(fault, "pings", outside, "time_s")
            else:
                rows = np.flatnonzero(self.keep["pings"] & outside)
                self.report.add(fault, "pings", rows, "time_s", t_ping[rows])

    def ins_gaps(self) -> None:
        t = self.columns["ins"]["time_s"][self.keep["ins"]]
        rows = np.flatnonzero(self.keep["ins"])
        if t.size < 3:
            return
        dt = np.diff(t)
        gap = dt > self.config.ins_gap_factor * float(np.median(dt))
        self.report.add("ins_gap", "ins", rows[1:][gap], "time_s", dt[gap])

    def casts_vs_velocimeter(self) -> None:
        """Casts whose speed at the vehicle depth contradicts the velocimeter."""
        c = self.columns
        speed = c["velocimeter"]["speed_mps"][self.keep["velocimeter"]]
        depth = c["depth"]["depth_m"][self.keep["depth"]]
        if speed.size == 0 or depth.size == 0:
            return
        c_vel, z = float(np.median(speed)), float(np.median(depth))
        nodes = c["cast_nodes"]
        node_keep = self.keep["cast_nodes"]
        diff = np.full(self.keep["casts"].size, np.nan)
        for cast in np.flatnonzero(self.keep["casts"]):
            mine = node_keep & (nodes["cast_index"] == cast)
            zc, cc = nodes["depth_m"][mine], nodes["speed_mps"][mine]
            if zc.size >= 2 and zc[0] <= z <= zc[-1]:
                diff[cast] = float(np.interp(z, zc, cc)) - c_vel
        with np.errstate(invalid="ignore"):
            contra = self.keep["casts"] & (
                np.abs(diff) > self.config.cast_velocimeter_tolerance_mps
            )
        if not contra.any():
            return
        groups = c["casts"]["group"]
        kept_alone = np.zeros_like(contra)
        for group in np.unique(groups[contra]):
            mine = self.keep["casts"] & (groups == group)
            if not np.any(mine & ~contra):
                kept_alone |= mine & contra
        self.report.add(
            "cast_contradicts_velocimeter_kept",
            "casts",
            np.flatnonzero(kept_alone),
            "speed_mps",
            diff[kept_alone],
        )
        self.drop("cast_contradicts_velocimeter", "casts", contra & ~kept_alone, "speed_mps", diff)

    # -- result ------------------------------------------------------------------

    def rows(self, table: str) -> np.ndarray:
        """Input rows of ``table`` kept, in output order."""
        order = self.order[table]
        return order[self.keep[table][order]]

    def clean_log(self) -> MissionLog:
        log = self.log
        columns = {name: dict(cols) for name, cols in self.columns.items()}
        for parent, children, index_name in _CHILDREN:
            new_index = np.cumsum(self.keep[parent]) - 1
            for child in children:
                index = columns[child][index_name]
                rows = self.keep[child]  # kept rows point at kept parents
                renumbered = index.copy()
                renumbered[rows] = new_index[index[rows]]
                columns[child][index_name] = renumbered
        tables = {}
        for name, table in log.tables().items():
            rows = self.rows(name)
            tables[name] = type(table)(**{k: v[rows] for k, v in columns[name].items()})
        truth = log.truth
        if truth is not None:
            truth = _realigned_truth(
                log, self.rows("detections"), self.rows("pings"), self.rows("fan")
            )
        return MissionLog(
            meta=log.meta,
            sensors=log.sensors,
            truth=truth,
            format_version=log.format_version,
            **tables,
        )


def _row_nanmedian(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=1)`` of a 2-D array with a finite value in every row.

    The same numbers, by one sort (NaN last) instead of numpy's masked-array
    path for short rows, which is slow over thousands of rows.
    """
    ordered = np.sort(a, axis=1)
    n = np.count_nonzero(~np.isnan(a), axis=1)
    lo = np.take_along_axis(ordered, ((n - 1) // 2)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(ordered, (n // 2)[:, None], axis=1)[:, 0]
    return (lo + hi) / 2.0


def _theil_sen_residuals(t, x, valid, t0, x0) -> tuple[np.ndarray, np.ndarray]:
    """Residual of each (t0, x0) from the Theil-Sen line through its row of (t, x).

    ``t``, ``x``, ``valid``: (n, m) neighbours of each of the n points
    (``valid`` masks the padding). Returns the residuals (n,) and the MAD of
    the neighbours' residuals from the line (n,); NaN where too few.
    """
    i, j = np.triu_indices(t.shape[1], 1)
    dt = t[:, j] - t[:, i]
    ok = valid[:, i] & valid[:, j] & (dt != 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        slopes = np.where(ok, (x[:, j] - x[:, i]) / np.where(ok, dt, 1.0), np.nan)
    usable = ok.any(axis=1)
    slope = np.zeros(t.shape[0])
    slope[usable] = _row_nanmedian(slopes[usable])
    level = np.where(valid, x - slope[:, None] * t, np.nan)
    any_valid = valid.any(axis=1)
    intercept = np.full(t.shape[0], np.nan)
    intercept[any_valid] = _row_nanmedian(level[any_valid])
    resid = level - intercept[:, None]
    mad = np.full(t.shape[0], np.nan)
    mad[any_valid] = _row_nanmedian(np.abs(resid[any_valid]))
    return x0 - (intercept + slope * t0), mad


def _realigned_truth(log: MissionLog, det_rows, ping_rows, fan_rows) -> Truth:
    """The truth with its per-detection, per-ping and per-fan-cell rows kept like the log's."""
    truth = log.truth
    changes: dict = {}
    assoc = truth.association
    if len(assoc) == len(log.detections):
        changes["association"] = AssociationTruth(
            contact_id=assoc.contact_id[det_rows], branch=assoc.branch[det_rows]
        )
    if truth.ssp_speed_mps.shape[0] == len(log.pings):
        changes["ssp_speed_mps"] = truth.ssp_speed_mps[ping_rows]
    for name in ("fan_east_m", "fan_north_m", "fan_depth_m"):
        values = getattr(truth, name)
        if values.size == len(log.fan):
            changes[name] = values[fan_rows]
    return replace(truth, **changes)


def screen(
    log: MissionLog, config: ScreeningConfig | None = None
) -> tuple[MissionLog, FaultReport]:
    """Check every measurement table; return the clean log and what was found.

    The checks, in order (a row is counted under the first it fails):
    non-finite values in any float column; non-positive sigmas (detections,
    fixes); elevations outside [-π/2, π/2]; bearings outside the sonar
    sector (``sensors["fls"]["sector_rad"]`` plus
    ``bearing_margin_sigmas`` σ; ±π without it); two-way times <= 0 or
    beyond range (``sensors["fls"]["max_range_m"]``, see
    :class:`ScreeningConfig`); sound speeds outside [MIN_SPEED_MPS,
    MAX_SPEED_MPS]; depths above ``min_depth_m`` (negative cast depths);
    ping and cast indices that point nowhere; duplicate and backwards
    timestamps in the INS, depth, velocimeter, NAV fix and ping series (the
    longest strictly increasing run is kept); returns of dropped pings and
    nodes of dropped casts; cast nodes that do not deepen and casts left
    with fewer than two nodes; detections inconsistent with their own
    sonar track (``track_gate_sigmas``); returns not grouped by ping
    (reordered). Then, kept but reported: INS gaps; casts contradicting the
    velocimeter are excluded from the EOF basis (dropped from the casts
    table) unless no other cast of their group is left, in which case they
    are kept with a warning.

    Parameters
    ----------
    log : MissionLog
        Any log, with or without truth (the truth is realigned, never read).
    config : ScreeningConfig, optional

    Returns
    -------
    clean : MissionLog
        The kept rows, indices renumbered; the same meta and sensors.
    report : FaultReport
        ``report.as_dict()`` for ``Estimate.info["faults"]`` and metrics.json.
    """
    config = config or ScreeningConfig()
    state = _Screen(log, config)
    state.non_finite()
    state.value_ranges()
    state.time_order()
    state.orphans()
    state.cast_nodes()
    state.ping_order()
    state.track_outliers()
    state.ins_gaps()
    state.fixes_vs_dead_reckoning()
    state.ping_coverage()
    state.casts_vs_velocimeter()
    state.orphans()
    clean = state.clean_log()
    state.report.source_rows = {name: state.rows(name) for name in log.tables()}
    return clean, state.report


@dataclass(frozen=True, kw_only=True)
class RunCounts:
    """What a run saw, for :func:`runtime_faults` (made by the estimator that ran).

    Attributes
    ----------
    no_eigenray_rows : ndarray of int
        Detection rows (of the screened log) with a track id that never
        entered the graph or whose factor is inactive at the final estimate.
    huber_rows : ndarray of int
        Detection rows whose whitened residual exceeds the Huber threshold.
    huber_values : ndarray
        Their whitened residuals (σ).
    n_unlabelled_used : int
        Unlabelled detections that entered a factor (associated, or a hit
        of a confirmed new contact).
    skipped, associated, contacts_started, tentative_left : int
        The association's counters.
    acoustic_evaluations, acoustic_inactive_evaluations : int
        How often an acoustic factor was evaluated, and inactive.
    """

    no_eigenray_rows: np.ndarray
    huber_rows: np.ndarray
    huber_values: np.ndarray
    n_unlabelled_used: int
    skipped: int
    associated: int
    contacts_started: int
    tentative_left: int
    acoustic_evaluations: int
    acoustic_inactive_evaluations: int


def runtime_faults(faults: FaultReport, log: MissionLog, counts: RunCounts) -> dict:
    """The screening report plus what the run saw, as ``Estimate.info["faults"]``.

    ``no_eigenray`` counts the detections with a track id that never entered
    the graph (their return does not invert through the SSP estimate, so no
    contact could start from it) or whose factor is inactive at the final
    estimate (no eigenray from the estimated sonar to the estimated contact;
    ``acoustic_inactive_evaluations`` adds how often a factor was inactive
    during the whole run); ``huber_downweighted`` those with a whitened
    residual beyond the Huber threshold. ``unassociated_detection`` counts
    the unlabelled detections in no factor: skipped (no inversion, or
    association off), rejected by every gate and never confirmed as a new
    contact (false alarms die this way).

    Parameters
    ----------
    faults : FaultReport
        The screening report of the run's log (not changed).
    log : MissionLog
        The screened log the run read.
    counts : RunCounts
        What the run saw (``GraphBuilder.run_counts``).

    Returns
    -------
    dict
        :meth:`FaultReport.as_dict` of the combined report.
    """
    report = copy.deepcopy(faults)
    det = log.detections
    source = report.source_rows.get("detections", np.arange(len(det)))
    rows = np.asarray(counts.no_eigenray_rows, dtype=int)
    report.add(
        "no_eigenray", "detections", source[rows], "two_way_time_s", det.two_way_time_s[rows]
    )
    rows = np.asarray(counts.huber_rows, dtype=int)
    report.add(
        "huber_downweighted",
        "detections",
        source[rows],
        "whitened_residual",
        np.asarray(counts.huber_values, dtype=float),
    )
    n_unlabelled = int(np.sum(det.detection_id < 0))
    report.add_count(
        "unassociated_detection",
        "detections",
        n_unlabelled - counts.n_unlabelled_used,
        skipped=int(counts.skipped),
        associated=int(counts.associated),
        contacts_started=int(counts.contacts_started),
        tentative_left=int(counts.tentative_left),
    )
    out = report.as_dict()
    out["acoustic_evaluations"] = int(counts.acoustic_evaluations)
    out["acoustic_inactive_evaluations"] = int(counts.acoustic_inactive_evaluations)
    return out
