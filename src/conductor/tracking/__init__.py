"""Locale-level multi-object tracking: a batched, vectorized AB3DMOT."""
