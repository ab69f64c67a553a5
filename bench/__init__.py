"""Benchmarks of lsts-jax: `python -m bench.run <name> [args]` (see bench/run.py and bench/RESULTS.md)."""
