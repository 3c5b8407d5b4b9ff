"""Underwater acoustics: sound speed profiles, casts, EOFs and exact layered ray tracing.

numpy, scipy and gsw only: no gtsam and no plotting at this layer.
"""

from graphslam.acoustics.ssp import SoundSpeedProfile, sound_speed_teos10

__all__ = ["SoundSpeedProfile", "sound_speed_teos10"]
