"""The benchmarks: scripts run as `python benchmarks/<name>.py` (see docs/benchmarks.md)."""
