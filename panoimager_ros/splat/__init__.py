"""Depth-constrained 3D Gaussian optimisation (Ω4): rasterizers, losses, densification, export."""
