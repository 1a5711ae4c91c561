"""Scene model (columnar Gaussians) and the 3DGS file formats."""

from qg_dist.scene.model import GaussianScene

__all__ = ["GaussianScene"]
