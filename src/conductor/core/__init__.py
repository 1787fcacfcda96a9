"""Contracts between stages, geometry, clocks and config loading."""
