"""Assemble a complete simulated mission log from a world, a trajectory and sensor models.

:func:`simulate_mission` runs every sensor model of :mod:`graphslam.scenarios.sensors`
over one true trajectory, each on its own random stream spawned from the
given generator (so changing one sensor's settings never changes another's
noise, and the same inputs and seed give the same log bit for bit), and
packs the tables, the sensor metadata, the world's historical casts and the
truth (track with INS drift, contacts, association of every detection, the
true profile at each ping, the true seabed point of every fan cell) into a
:class:`graphslam.missionlog.MissionLog`. Writing it to disk is
:mod:`graphslam.missionlog.io`'s business; scenario files and worlds are
built elsewhere.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from graphslam.missionlog.records import (
    CastNodeTable,
    CastTable,
    ContactTruth,
    MissionLog,
    TrackTruth,
    Truth,
)
from graphslam.scenarios.sensors import (
    DepthSensorModel,
    FlsModel,
    InsModel,
    NavFixModel,
    VelocimeterModel,
)
from graphslam.scenarios.trajectory import Trajectory
from graphslam.scenarios.world import World

logger = logging.getLogger(__name__)

DEFAULT_START_TIME_UTC = "2000-08-15T00:00:00Z"  # an August day, as in the seed (§3.3)

# Order of the streams spawned from the caller's generator: fixed, so that
# each sensor always receives the same child stream.
_STREAMS = ("ins", "depth", "velocimeter", "navfix", "fls")


def simulate_mission(
    world: World,
    trajectory: Trajectory,
    *,
    ins: InsModel | None = None,
    depth_sensor: DepthSensorModel | None = None,
    velocimeter: VelocimeterModel | None = None,
    navfix: NavFixModel | None = None,
    fls: FlsModel | None = None,
    rng: np.random.Generator,
    scenario_name: str = "",
    meta: Mapping | None = None,
) -> MissionLog:
    """Simulate every sensor over one trajectory and return the mission log with its truth.

    Parameters
    ----------
    world : World
        The truth: water column, seabed, contacts, historical casts.
    trajectory : Trajectory
        The true motion (its samples are the INS samples and the truth track).
    ins, depth_sensor, velocimeter, navfix, fls : sensor models, optional
        Default: each model with its documented defaults. The INS drift is
        reset at the NAV fix times that fall within the trajectory.
    rng : numpy.random.Generator
        Source of all randomness; five independent child streams are
        spawned from it in a fixed order (INS, depth, velocimeter, NAV, FLS).
        Spawning advances the generator's spawn counter, so pass a fresh
        generator for a reproducible log.
    scenario_name : str, default ""
        Stored as ``meta["scenario"]`` (default: the world's name).
    meta : mapping, optional
        Extra or overriding metadata, e.g. ``{"seed": 7, "description": ...,
        "start_time_utc": ...}``; the defaults are the world's origin, an
        August start time and the scenario name.

    Returns
    -------
    MissionLog
        With ``truth`` set: ``ssp_speed_mps[k]`` is the true local profile
        at ping k on ``world.truth_depth_grid_m()`` (NaN below the profile's
        last node), ``fan_*`` the true seabed point of every fan row.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    ins = InsModel() if ins is None else ins
    depth_sensor = DepthSensorModel() if depth_sensor is None else depth_sensor
    velocimeter = VelocimeterModel() if velocimeter is None else velocimeter
    navfix = NavFixModel() if navfix is None else navfix
    fls = FlsModel() if fls is None else fls
    streams = dict(zip(_STREAMS, rng.spawn(len(_STREAMS)), strict=True))

    nav = navfix.simulate(trajectory, streams["navfix"])
    ins_out = ins.simulate(trajectory, streams["ins"], reset_times_s=nav.time_s)
    depth = depth_sensor.simulate(trajectory, streams["depth"])
    vel = velocimeter.simulate(world, trajectory, streams["velocimeter"])
    sonar = fls.simulate(world, trajectory, streams["fls"])

    grid = np.asarray(world.truth_depth_grid_m(), dtype=float)
    ssp_truth = np.full((len(sonar.pings), grid.size), np.nan)
    for k, ssp in enumerate(sonar.profiles):
        ssp_truth[k] = np.interp(grid, ssp.depth_m, ssp.speed_mps, left=np.nan, right=np.nan)

    contacts = world.contacts()
    truth = Truth(
        track=TrackTruth(
            time_s=trajectory.time_s,
            east_m=trajectory.east_m,
            north_m=trajectory.north_m,
            depth_m=trajectory.depth_m,
            heading_rad=trajectory.heading_rad,
            bias_east_mps=ins_out.bias_east_mps,
            bias_north_mps=ins_out.bias_north_mps,
        ),
        contacts=ContactTruth(
            contact_id=contacts.contact_id,
            east_m=contacts.east_m,
            north_m=contacts.north_m,
            depth_m=contacts.depth_m,
        ),
        association=sonar.association,
        ssp_depth_m=grid,
        ssp_speed_mps=ssp_truth,
        fan_east_m=sonar.fan_east_m,
        fan_north_m=sonar.fan_north_m,
        fan_depth_m=sonar.fan_depth_m,
    )
    casts, cast_nodes = _cast_tables(world)
    meta_out = {
        "origin_latitude_deg": float(world.origin_latitude_deg),
        "origin_longitude_deg": float(world.origin_longitude_deg),
        "start_time_utc": DEFAULT_START_TIME_UTC,
        "scenario": scenario_name or world.name,
        "world": world.name,
        "description": "",
    }
    meta_out.update(dict(meta or {}))
    sensors = {
        "ins": ins.metadata(),
        "depth": depth_sensor.metadata(),
        "velocimeter": velocimeter.metadata(),
        "navfix": navfix.metadata(),
        "fls": fls.metadata(),
    }
    logger.info(
        "simulated %s: %d INS samples, %d pings, %d detections, %d fan cells, %d fixes",
        meta_out["scenario"],
        len(ins_out.table),
        len(sonar.pings),
        len(sonar.detections),
        len(sonar.fan),
        len(nav),
    )
    return MissionLog(
        meta=meta_out,
        sensors=sensors,
        ins=ins_out.table,
        depth=depth,
        velocimeter=vel,
        navfix=nav,
        pings=sonar.pings,
        detections=sonar.detections,
        fan=sonar.fan,
        casts=casts,
        cast_nodes=cast_nodes,
        truth=truth,
    )


def _cast_tables(world: World) -> tuple[CastTable, CastNodeTable]:
    """The world's historical casts as the log's cast and cast-node tables."""
    casts = world.historical_casts()
    if not casts:
        return CastTable.empty(), CastNodeTable.empty()
    table = CastTable(
        time_s=[c.time_s for c in casts],
        east_m=[c.east_m for c in casts],
        north_m=[c.north_m for c in casts],
        group=[c.group for c in casts],
    )
    nodes = CastNodeTable(
        cast_index=np.concatenate([np.full(c.profile.n_nodes, i) for i, c in enumerate(casts)]),
        depth_m=np.concatenate([c.profile.depth_m for c in casts]),
        speed_mps=np.concatenate([c.profile.speed_mps for c in casts]),
    )
    return table, nodes
