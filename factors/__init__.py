"""GTSAM factors whose predictions come from graphslam.acoustics (layer 2)."""
