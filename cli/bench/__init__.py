"""Benchmarks behind `flatport bench` / `make bench` (error against run time, peers, scaling)."""
