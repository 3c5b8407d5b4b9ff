"""The estimation backend (layer 4): graph building, solvers, products and metrics.

It reads mission logs only (never ``scenarios``) and never sees the truth.
"""
