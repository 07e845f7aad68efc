"""Synthetic data made by our own code: scrub-nurse captures (predictions, point clouds, ground
truth) and calibration-board views, for demos, tests and benchmarks."""
