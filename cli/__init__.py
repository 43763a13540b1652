"""The `flatport` command line: calibration, triangulation and the demo."""
