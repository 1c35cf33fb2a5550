"""Experiments: flying runs (as programs or in one process), sweeps, the benchmark and the paper's
figures."""
