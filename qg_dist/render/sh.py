"""Real spherical harmonics up to degree 3, in the basis and signs of the Inria 3DGS rasterizer.

``colour = max(0, sum_k C_k * Y_k(dir) * sh[k] + 0.5)`` with ``dir = normalize(mean - camera_center)``;
coefficients are stored ``sh[N, (d+1)^2, 3]`` (``sh[:, 0]`` is f_dc). The constants and the order of the
basis functions are those of ``computeColorFromSH`` in graphdeco-inria/diff-gaussian-rasterization.
"""

from __future__ import annotations

import numpy as np

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:  # dirs [N, 3] unit -> [N, (degree+1)^2]
    """The Inria SH basis (constants included) evaluated at unit directions, float64."""
    d = np.asarray(dirs, np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    out = [np.full_like(x, SH_C0)]
    if degree > 0:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree > 1:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [
            SH_C2[0] * xy,
            SH_C2[1] * yz,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * xz,
            SH_C2[4] * (xx - yy),
        ]
    if degree > 2:
        out += [
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * xy * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]
    return np.stack(out, axis=1)


def sh_to_rgb(sh: np.ndarray, means: np.ndarray, camera_center: np.ndarray) -> np.ndarray:
    """View-dependent colour, float64 [N, 3]: ``max(0, SH(dir) + 0.5)``, dir from the camera to each mean.

    sh: [N, (d+1)^2, 3]; means: [N, 3]; camera_center: [3].
    """
    n_coeffs = sh.shape[1]
    degree = int(round(np.sqrt(n_coeffs))) - 1
    dirs = np.asarray(means, np.float64) - np.asarray(camera_center, np.float64)[None, :]
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    basis = sh_basis(dirs, degree)  # [N, K]
    rgb = np.einsum("nk,nkc->nc", basis, np.asarray(sh, np.float64))
    return np.maximum(rgb + 0.5, 0.0)
