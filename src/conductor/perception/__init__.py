"""Cooperative perception: pillars, PointPillars backbone, PSM head, codec, fusion, detection."""
