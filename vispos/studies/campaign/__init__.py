"""Validation campaigns: Monte Carlo trials of the real pipelines against the closed-form covariances
(docs/error-model.md, docs/consistency.md)."""
