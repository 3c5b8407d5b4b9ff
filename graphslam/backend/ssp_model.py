"""The SSP model of a log: the EOF basis of a historical-cast group, and the epochs.

:func:`build_ssp_model` makes the basis (or a fixed profile) of the group of
the cast nearest the start (:func:`choose_eof_group`, "watch" casts
excluded); :func:`plan_epochs` cuts the log into SSP epochs (where the
velocimeter says the water changed, :func:`water_change_mps`; every
``eof_epoch_pings`` pings; and where the dead-reckoned track enters another
group's area: docs/eof_crossing.md); :func:`eof_transfer` carries a profile
from one basis to another. Shared by the smoother and the filters.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from graphslam.acoustics import EOFBasis, build_eof_basis
from graphslam.acoustics.model import (
    SspModel,
)
from graphslam.backend.config import SmootherConfig
from graphslam.missionlog import MissionLog


def choose_eof_group(log: MissionLog, start_east_m: float, start_north_m: float) -> str:
    """The group of the historical cast nearest to the start ("watch" casts excluded)."""
    groups = log.casts.group
    usable = np.flatnonzero(groups != "watch")
    if usable.size == 0:
        usable = np.arange(len(log.casts))
    if usable.size == 0:
        raise ValueError("the mission log has no historical casts to build an SSP model from")
    d = np.hypot(log.casts.east_m[usable] - start_east_m, log.casts.north_m[usable] - start_north_m)
    return str(groups[usable[int(np.argmin(d))]])


def build_ssp_model(
    log: MissionLog, config, start_east_m: float, start_north_m: float
) -> tuple[SspModel, str]:
    """The SSP model (EOF basis or fixed profile) and its group, as every estimator builds it.

    ``config`` is an :class:`~graphslam.backend.config.SspModelConfig` or any
    estimator config holding one as ``ssp``. The group is the config's, or
    that of the cast nearest the start position.
    """
    ssp = getattr(config, "ssp", config)
    group = ssp.eof_group or choose_eof_group(log, start_east_m, start_north_m)
    profiles = [p for p, g in zip(log.cast_profiles(), log.casts.group, strict=True) if g == group]
    if not profiles:
        raise ValueError(f"no historical cast in group '{group}'")
    if len(profiles) < 2:
        return SspModel.fixed(profiles[0]), group
    n_modes = len(profiles) - 1
    if ssp.n_eof_modes is not None:
        n_modes = min(ssp.n_eof_modes, n_modes)
    basis = build_eof_basis(profiles, n_modes=n_modes, group=group)
    if ssp.eof_prior == "loo":
        # A new profile is as far from the casts' span, in any direction, as a
        # left-out cast is from the others' (SspModelConfig.eof_prior).
        floor = float(np.trace(basis.residual_cov_m2s2))
        basis = dataclasses.replace(basis, prior_floor_m2s2=floor)
    if ssp.fixed_profile:
        return SspModel.fixed(basis.profile(np.zeros(basis.n_modes))), group
    return SspModel.eof(basis), group


def eof_transfer(old: EOFBasis, new: EOFBasis) -> tuple[np.ndarray, np.ndarray]:
    """(T, b) with a_new = T a_old + b: a profile of the old basis projected onto the new one.

    The old profile is evaluated on the new grid (linearly between its
    nodes, at constant speed beyond them).
    """
    z = np.clip(new.depth_m, old.depth_m[0], old.depth_m[-1])
    w = old.profile(np.zeros(old.n_modes)).interpolation_weights(z)  # (m_new, m_old)
    transfer = new.modes @ w @ old.modes.T
    offset = new.modes @ (w @ old.mean_mps - new.mean_mps)
    return transfer, offset


def water_change_mps(log: MissionLog, model: SspModel, track, window_s: float) -> np.ndarray:
    """Per ping, the velocimeter less the basis' mean profile at the array depth (m/s).

    Averaged over the readings of the ``window_s`` before each ping (NaN
    where there is none): what the water at the array does, the change of
    sound speed that the vehicle's change of depth explains on the
    climatology removed. The depth is the depth sensor's (``track.at``'s,
    the dead-reckoned track, without one).
    """
    t_ping = log.pings.time_s
    vel = log.velocimeter
    out = np.full(t_ping.size, np.nan)
    if model.basis is None or len(vel) == 0:
        return out
    t = vel.time_s
    if len(log.depth):
        z = np.interp(t, log.depth.time_s, log.depth.depth_m)
    else:
        z = np.array([float(track.at(ti)[2]) for ti in t])
    basis = model.basis
    anomaly = vel.speed_mps - np.interp(z, basis.depth_m, basis.mean_mps)
    ok = np.isfinite(anomaly)
    t, anomaly = t[ok], anomaly[ok]
    total = np.concatenate([[0.0], np.cumsum(anomaly)])
    hi = np.searchsorted(t, t_ping, side="right")
    lo = np.searchsorted(t, t_ping - window_s, side="left")
    n = hi - lo
    has = n > 0
    out[has] = (total[hi[has]] - total[lo[has]]) / n[has]
    return out


def plan_epochs(
    log: MissionLog, config: SmootherConfig, group: str, model: SspModel, track
) -> tuple[list[str], np.ndarray]:
    """The EOF group of every SSP epoch and the epoch of every ping.

    Epoch 0 is ``group``'s. A new epoch starts every ``eof_epoch_pings``
    pings; where the velocimeter says the water changed
    (``epochs.water_change_mps``: :func:`water_change_mps` has moved that
    much from its value one window into the epoch, after at least
    ``epochs.min_epoch_s``); and,
    with ``eof_crossing`` (and no group or fixed profile set), where the
    dead-reckoned ``track`` (``track.at(t)`` → east, north, depth) enters the
    area of another historical-cast group (the group of the nearest cast
    changes): docs/eof_crossing.md.
    """
    n_ping = len(log.pings)
    t_ping = log.pings.time_s
    estimated = not config.ssp.fixed_profile and model.n_coefficients > 0
    crossing = config.epochs.crossing and config.ssp.eof_group is None and estimated
    threshold = config.epochs.water_change_mps if estimated else None
    water = (
        water_change_mps(log, model, track, config.epochs.water_window_s)
        if threshold is not None
        else np.full(n_ping, np.nan)
    )
    groups, epochs = [group], np.zeros(n_ping, dtype=int)
    start = 0
    reference = water[0] if n_ping else np.nan
    for k in range(1, n_ping):
        current = groups[-1]
        if crossing:
            e, n, _ = track.at(t_ping[k])
            current = choose_eof_group(log, float(e), float(n))
        if not np.isfinite(reference) or t_ping[k] - t_ping[start] <= config.epochs.water_window_s:
            # The epoch's water: its first full window (the average still moving
            # through a change that started the epoch is no reference).
            reference = water[k]
        every = config.epochs.every_pings
        changed = (
            threshold is not None
            and np.isfinite(reference)
            and abs(water[k] - reference) > threshold
            and t_ping[k] - t_ping[start] >= config.epochs.min_epoch_s
        )
        if current != groups[-1] or (every and k - start >= int(every)) or changed:
            groups.append(current)
            start = k
            reference = water[k]
        epochs[k] = len(groups) - 1
    return groups, epochs
