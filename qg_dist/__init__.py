"""qg-dist: QueryGaussian text-to-3D-instance retrieval for 3D Gaussian Splatting scenes, tiled and on Ray."""

__version__ = "0.1.0"
