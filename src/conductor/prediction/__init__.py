"""Trajectory prediction: an MTR-style learned predictor, linear and stationary ones."""
