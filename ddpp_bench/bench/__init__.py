"""Benchmarks: ``python -m ddpp_bench.bench env|learner`` (see each module)."""
