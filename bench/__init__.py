"""Experiments and benchmarks; the `impedance` console script."""
