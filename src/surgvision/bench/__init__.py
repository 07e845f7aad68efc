"""Benchmarks: medians over repeats, printed as ratios against a baseline run in the same process."""
