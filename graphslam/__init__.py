"""graphslam: factor-graph smoothing for underwater navigation with forward-looking sonar.

Layers (imports point down only; see DESIGN.md):

1. :mod:`graphslam.acoustics` - sound speed, casts, EOFs, ray tracing (no gtsam).
2. :mod:`graphslam.factors` - GTSAM factors built on layer 1.
3. :mod:`graphslam.scenarios` - simulated worlds and sensors.
4.-5. backend and baselines in :mod:`graphslam`.
6. studies, plots and the command line.
"""

__version__ = "0.1.0"
