"""Timing-budget benchmarks (`vpigeon bench`); not part of `make test`."""
