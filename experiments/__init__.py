"""Experiment presets, table scripts and benchmarks (not part of the library API)."""
