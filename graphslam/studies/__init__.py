"""Studies: scripted experiments that call the lower layers and return plain result records.

Layer 6 (orchestration only): a study sets up a scenario, calls the
acoustics, scenarios or estimators and collects numbers; the physics and
estimation live below, figures in :mod:`graphslam.plots`.
"""

from graphslam.studies.mismatch import MismatchConfig, MismatchResult, run_mismatch

__all__ = ["MismatchConfig", "MismatchResult", "run_mismatch"]
