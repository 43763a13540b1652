"""Benchmarks behind `make bench` (`python -m benchmarks`) (error against run time, peers, scaling)."""
