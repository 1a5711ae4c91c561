"""Projection of 3D Gaussians to screen-space splats, plain numpy float64 (the reference's first half).

Conventions (graphdeco-inria diff-gaussian-rasterization, ``preprocessCUDA``):

- ``x_cam = R @ mean + t``; a Gaussian with ``z <= 0.2`` is culled (``Z_NEAR``).
- Projected mean: ``u = fx * x / z + ppx``, ``v = fy * y / z + ppy``; pixel ``(i, j)`` is sampled at
  ``(i + 0.5, j + 0.5)`` (the Inria ``ndc2Pix`` with integer pixel coordinates, shifted by half a pixel).
- 3D covariance ``R_q diag(exp(s))^2 R_q^T`` from the normalised wxyz quaternion.
- EWA 2D covariance ``J W Sigma W^T J^T`` with ``W = R`` and the Jacobian evaluated at x/z, y/z clamped to
  ``1.3 * tan(fov/2)`` (``limx = 1.3 * W / (2 fx)``), then ``+0.3`` on the diagonal (``DILATION``).
- Conic = inverse of the dilated covariance (culled when its determinant is 0);
  ``radius = ceil(3 * sqrt(lambda_max))`` with ``lambda_max = mid + sqrt(max(0.1, mid^2 - det))``.
- Opacity = sigmoid(logit); colour = SH (see :mod:`qg_dist.render.sh`).

Support of a splat (the one place we define the tile cut-off ourselves): pixel ``(i, j)`` can receive the
splat only when ``|i + 0.5 - u| <= radius`` and ``|j + 0.5 - v| <= radius`` (the 3-sigma box), besides the
per-pixel ``alpha >= 1/255`` test. The Inria rasterizer instead evaluates every pixel of the 16x16 tiles the
box touches; the extra pixels lie outside the 3-sigma circle, where ``alpha < 0.99 * exp(-4.5) = 0.011``.
Our box is tile-independent, so every backend (and a tiled, distributed render) gets the same answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.sh import sh_to_rgb
from qg_dist.scene.model import GaussianScene

Z_NEAR = 0.2
DILATION = 0.3
FOV_CLAMP = 1.3
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4


def quat_to_rotmat(quats: np.ndarray) -> np.ndarray:  # [N, 4] wxyz (any norm) -> [N, 3, 3] float64
    q = np.asarray(quats, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def covariance_3d(log_scales: np.ndarray, quats: np.ndarray) -> np.ndarray:  # -> [N, 3, 3] float64
    rot = quat_to_rotmat(quats)
    s2 = np.exp(2.0 * np.asarray(log_scales, np.float64))  # variances along the local axes
    return np.einsum("nij,nj,nkj->nik", rot, s2, rot)


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, np.float64)))


@dataclass
class Splats:
    """Screen-space splats, one row per input Gaussian (float64; invalid rows have ``valid`` False)."""

    valid: np.ndarray  # [N] bool: in front of the near plane, finite, box touches the image
    depth: np.ndarray  # [N] view-space z of the centre
    means2d: np.ndarray  # [N, 2] (u, v) in pixels; pixel i is sampled at i + 0.5
    cov2d: np.ndarray  # [N, 3] dilated (a, b, c) = (xx, xy, yy)
    conic: np.ndarray  # [N, 3] inverse of cov2d (xx, xy, yy)
    radius: np.ndarray  # [N] int64, 3-sigma box half-width in pixels
    opacity: np.ndarray  # [N]
    rgb: np.ndarray  # [N, 3]


def project(scene: GaussianScene, cam: Camera) -> Splats:
    R = np.asarray(cam.R, np.float64)
    t = np.asarray(cam.t, np.float64)
    mean = scene.positions.astype(np.float64)
    p = mean @ R.T + t  # [N, 3]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = z > Z_NEAR
    zs = np.where(front, z, 1.0)  # keeps the arithmetic finite on culled rows
    u = cam.fx * x / zs + cam.ppx
    v = cam.fy * y / zs + cam.ppy

    limx, limy = FOV_CLAMP * cam.tan_fovx, FOV_CLAMP * cam.tan_fovy
    tx = np.clip(x / zs, -limx, limx) * zs
    ty = np.clip(y / zs, -limy, limy) * zs
    n = len(scene)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = cam.fx / zs
    J[:, 0, 2] = -cam.fx * tx / (zs * zs)
    J[:, 1, 1] = cam.fy / zs
    J[:, 1, 2] = -cam.fy * ty / (zs * zs)
    M = J @ R  # [N, 2, 3]
    sigma = covariance_3d(scene.scales, scene.quats)
    cov = M @ sigma @ np.transpose(M, (0, 2, 1))  # [N, 2, 2]
    a = cov[:, 0, 0] + DILATION
    b = cov[:, 0, 1]
    c = cov[:, 1, 1] + DILATION
    det = a * c - b * b
    ok_det = det != 0
    dets = np.where(ok_det, det, 1.0)
    conic = np.stack([c / dets, -b / dets, a / dets], axis=1)
    mid = 0.5 * (a + c)
    lam1 = mid + np.sqrt(np.maximum(0.1, mid * mid - det))
    with np.errstate(invalid="ignore"):
        radius_f = np.ceil(3.0 * np.sqrt(lam1))
    finite = np.isfinite(u) & np.isfinite(v) & np.isfinite(conic).all(axis=1) & np.isfinite(radius_f)
    radius = np.where(finite, radius_f, 0).astype(np.int64)
    # box [u - r, u + r] must contain some pixel centre i + 0.5, 0 <= i < W
    touches = (u + radius >= 0.5) & (u - radius <= cam.width - 0.5) & (v + radius >= 0.5) & (v - radius <= cam.height - 0.5)
    valid = front & ok_det & finite & touches
    opacity = sigmoid(scene.opacity)
    rgb = sh_to_rgb(scene.sh, mean, cam.center)
    return Splats(
        valid=valid,
        depth=z,
        means2d=np.stack([u, v], axis=1),
        cov2d=np.stack([a, b, c], axis=1),
        conic=conic,
        radius=radius,
        opacity=opacity,
        rgb=rgb,
    )
