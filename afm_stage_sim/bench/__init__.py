"""Benchmarks of the plant: figures and ratios measured side by side in one run."""
