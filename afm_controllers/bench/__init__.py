"""Benchmarks of the closed loop: ``afm-loop-bench``."""
