"""Rasterization with maximum-weight maps (reference, numba CPU and torch backends)."""
