"""The `flatport` command line: calibration, triangulation, benchmarks and the demo."""
