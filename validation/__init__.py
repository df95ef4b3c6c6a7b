"""Validation scripts producing the statistical evidence quoted in the issues.

Many trials each; not tests."""
