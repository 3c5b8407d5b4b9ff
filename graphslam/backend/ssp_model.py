"""The SSP model of a log: the EOF basis of a historical-cast group, and the epochs.

:func:`build_ssp_model` makes the basis (or a fixed profile) of the group of
the cast nearest the start (:func:`choose_eof_group`, "watch" casts
excluded); :func:`plan_epochs` cuts the log into SSP epochs (every
``eof_epoch_pings`` pings, and where the dead-reckoned track enters another
group's area: docs/eof_crossing.md); :func:`eof_transfer` carries a profile
from one basis to another. Shared by the smoother and the filters.
"""

from __future__ import annotations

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


def plan_epochs(
    log: MissionLog, config: SmootherConfig, group: str, model: SspModel, track
) -> tuple[list[str], np.ndarray]:
    """The EOF group of every SSP epoch and the epoch of every ping.

    Epoch 0 is ``group``'s. A new epoch starts every ``eof_epoch_pings``
    pings and, with ``eof_crossing`` (and no group or fixed profile set),
    where the dead-reckoned ``track`` (``track.at(t)`` → east, north, depth)
    enters the area of another historical-cast group (the group of the
    nearest cast changes): docs/eof_crossing.md.
    """
    n_ping = len(log.pings)
    crossing = (
        config.epochs.crossing
        and config.ssp.eof_group is None
        and not config.ssp.fixed_profile
        and model.n_coefficients > 0
    )
    groups, epochs = [group], np.zeros(n_ping, dtype=int)
    start = 0
    for k in range(1, n_ping):
        current = groups[-1]
        if crossing:
            e, n, _ = track.at(log.pings.time_s[k])
            current = choose_eof_group(log, float(e), float(n))
        every = config.epochs.every_pings
        if current != groups[-1] or (every and k - start >= int(every)):
            groups.append(current)
            start = k
        epochs[k] = len(groups) - 1
    return groups, epochs
