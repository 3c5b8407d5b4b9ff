"""GTSAM factors whose predictions come from graphslam.acoustics (layer 2).

``factors.keys`` defines the variables once; ``factors.linear`` builds the
native linear factors (INS odometry with bias, bias random walk, fixes,
depth, EOF priors and random walk); ``factors.acoustic`` the ray-traced FLS
and velocimeter factors; ``factors.seabed`` the bottom fan's seabed factors
and ``factors.seabed_field`` the optional correlated seabed field.
"""
