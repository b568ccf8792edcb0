"""Trajectory error (evo), depth and pose metrics, photometric checks, plots."""
