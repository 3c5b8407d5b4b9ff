"""Figures: matplotlib functions that draw results computed elsewhere.

Layer 6: every function takes ``ax=None`` (or ``axes=None``), draws on it or
on a new figure, and returns the axes; nothing here computes physics or
estimates beyond calling the lower layers, and nothing calls ``plt.show``.
"""

from graphslam.plots.rays import plot_mismatch, plot_profiles, plot_rays

__all__ = ["plot_mismatch", "plot_profiles", "plot_rays"]
