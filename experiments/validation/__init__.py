"""Validation scripts producing the statistical evidence quoted in the issues (many trials; not tests)."""
