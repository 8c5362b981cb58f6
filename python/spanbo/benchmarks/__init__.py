"""Benchmarks: run with `python -m spanbo.benchmarks.<name>`; each prints its figures."""
