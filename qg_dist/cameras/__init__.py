"""Pinhole cameras (OpenCV axes, world-to-camera), Inria cameras.json, and generated views."""

from qg_dist.cameras.model import Camera

__all__ = ["Camera"]
