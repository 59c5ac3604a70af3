"""Validation campaigns: Monte Carlo trials of the real pipelines against the closed-form covariances (issue 5)."""
