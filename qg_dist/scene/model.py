"""The columnar Gaussian scene.

Values are stored exactly as an Inria 3DGS PLY stores them (so a read/write round trip is bit-exact):

- ``positions``  float32 [N, 3]  centres in world space
- ``scales``     float32 [N, 3]  *log* standard deviations (activate with ``exp``)
- ``quats``      float32 [N, 4]  rotation, w x y z, not necessarily normalised
- ``opacity``    float32 [N]     *logit* opacity (activate with ``sigmoid``)
- ``sh``         float32 [N, (d+1)^2, 3]  SH coefficients, ``sh[:, 0]`` = f_dc, ``sh[:, 1 + k, c]`` = f_rest[c*K + k]
- ``normals``    float32 [N, 3] or None (many files have none)

Row i is vertex i of the input file: every Gaussian id the product outputs indexes this order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qg_dist.util.narrow import col_bounds

SH_C0 = 0.28209479177387814


def sh_degree_from_coeffs(n_coeffs: int) -> int:
    d = int(round(np.sqrt(n_coeffs))) - 1
    if (d + 1) ** 2 != n_coeffs or not 0 <= d <= 3:
        raise ValueError(f"{n_coeffs} SH coefficients per channel is not (d+1)^2 for d in 0..3")
    return d


@dataclass
class GaussianScene:
    positions: np.ndarray  # [N, 3] float32
    scales: np.ndarray  # [N, 3] float32, log
    quats: np.ndarray  # [N, 4] float32, wxyz
    opacity: np.ndarray  # [N] float32, logit
    sh: np.ndarray  # [N, (d+1)^2, 3] float32
    normals: np.ndarray | None = None  # [N, 3] float32
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # other per-vertex float properties, kept in order

    def __post_init__(self) -> None:
        n = self.positions.shape[0]
        checks = {
            "positions": (self.positions, (n, 3)),
            "scales": (self.scales, (n, 3)),
            "quats": (self.quats, (n, 4)),
            "opacity": (self.opacity, (n,)),
        }
        for name, (arr, shape) in checks.items():
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3:
            raise ValueError(f"sh has shape {self.sh.shape}, expected [N, (d+1)^2, 3]")
        sh_degree_from_coeffs(self.sh.shape[1])
        if self.normals is not None and self.normals.shape != (n, 3):
            raise ValueError(f"normals has shape {self.normals.shape}, expected {(n, 3)}")

    # -- sizes -------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.positions.shape[0])

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_coeffs(self.sh.shape[1])

    # -- activated values --------------------------------------------------------------------------------
    def linear_scales(self) -> np.ndarray:  # [N, 3]
        return np.exp(self.scales)

    def alpha(self) -> np.ndarray:  # [N] opacity in (0, 1)
        return 1.0 / (1.0 + np.exp(-self.opacity))

    def unit_quats(self) -> np.ndarray:  # [N, 4]
        q = self.quats.astype(np.float64)
        return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)

    def base_rgb(self) -> np.ndarray:  # [N, 3] view-independent (DC) colour in [0, inf)
        return np.maximum(self.sh[:, 0, :] * SH_C0 + 0.5, 0.0)

    # -- selection ---------------------------------------------------------------------------------------
    def subset(self, index: np.ndarray) -> "GaussianScene":
        """Rows ``index`` (int array or bool mask), in the given order."""
        return GaussianScene(
            positions=self.positions[index],
            scales=self.scales[index],
            quats=self.quats[index],
            opacity=self.opacity[index],
            sh=self.sh[index],
            normals=None if self.normals is None else self.normals[index],
            extra={k: v[index] for k, v in self.extra.items()},
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the centres, float64 [3] each."""
        lo, hi = col_bounds(self.positions)
        return lo.astype(np.float64), hi.astype(np.float64)

    @staticmethod
    def concatenate(parts: list["GaussianScene"]) -> "GaussianScene":
        if not parts:
            raise ValueError("nothing to concatenate")
        d = max(p.sh.shape[1] for p in parts)
        sh = []
        for p in parts:
            s = p.sh
            if s.shape[1] < d:
                s = np.concatenate([s, np.zeros((len(p), d - s.shape[1], 3), np.float32)], axis=1)
            sh.append(s)
        with_normals = all(p.normals is not None for p in parts)
        return GaussianScene(
            positions=np.concatenate([p.positions for p in parts]),
            scales=np.concatenate([p.scales for p in parts]),
            quats=np.concatenate([p.quats for p in parts]),
            opacity=np.concatenate([p.opacity for p in parts]),
            sh=np.concatenate(sh),
            normals=np.concatenate([p.normals for p in parts]) if with_normals else None,
        )
