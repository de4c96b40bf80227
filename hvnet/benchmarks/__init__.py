"""Benchmarks: library functions that scripts/ and `hvnet bench` call."""
