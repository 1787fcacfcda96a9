"""Evaluation: metrics and experiments."""
