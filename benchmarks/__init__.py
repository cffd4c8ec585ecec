"""Benchmark suites, the runner and the report (see benchmarks/suites.py, run.py, report.py)."""
