"""Benchmarks: our code and the peer in the same process, printing the ratio (never timed tests)."""
