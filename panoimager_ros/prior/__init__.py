"""Geometry-prior stage: per-chart poses and depth with no SfM."""
