"""experiments: batched Monte Carlo noise-sensitivity sweeps and the uncertainty report."""
