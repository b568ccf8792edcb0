"""Evaluation: trajectory error (evo), depth metrics, photometric checks, plots."""
