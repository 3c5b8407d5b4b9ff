"""Simulated worlds, trajectories and sensor models (layer 3)."""
