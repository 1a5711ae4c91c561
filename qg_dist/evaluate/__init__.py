"""Metrics of DESIGN.md: occlusion-aware 2D IoU on held-out views, 3D IoU plain and visibility-weighted."""
