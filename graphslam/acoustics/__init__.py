"""Underwater acoustics: sound speed profiles, casts, EOFs and exact layered ray tracing.

numpy, scipy and gsw only: no gtsam and no plotting at this layer.
"""

from graphslam.acoustics.casts import Cast, read_cast
from graphslam.acoustics.eigenray import Eigenray, EigenrayTable, eigenrays, eigenrays_many
from graphslam.acoustics.eof import EOFBasis, build_eof_basis
from graphslam.acoustics.raytrace import (
    RayPath,
    RayPoint,
    invert,
    ray_path,
    trace_to_depth,
    trace_to_range,
    trace_to_time,
)
from graphslam.acoustics.ssp import SoundSpeedProfile, sound_speed_teos10

__all__ = [
    "Cast",
    "EOFBasis",
    "Eigenray",
    "EigenrayTable",
    "RayPath",
    "RayPoint",
    "SoundSpeedProfile",
    "build_eof_basis",
    "eigenrays",
    "eigenrays_many",
    "invert",
    "ray_path",
    "read_cast",
    "sound_speed_teos10",
    "trace_to_depth",
    "trace_to_range",
    "trace_to_time",
]
