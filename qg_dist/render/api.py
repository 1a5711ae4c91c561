"""Rasterization entry points: one render pass gives the image and the maximum-weight map.

``render_partial`` returns what a pass over a set of Gaussians leaves per pixel before any background
(premultiplied colour, transmittance, weight-accumulated depth and features, and the max-weight id map);
``render`` finishes it over a background; ``gaussian_weight_sums`` gives each Gaussian's total blend
weight in a view. Conventions: :mod:`qg_dist.render.project` and
:mod:`qg_dist.render.reference`; every backend gives the reference's answer up to float32 rounding
(max-weight ids may differ only where two weights are nearly tied).

Backends:

- ``"cpu"`` (default): numba, parallel over tiles (:mod:`qg_dist.render.cpu`). Pass
  ``qg_dist.render.cpu.prepare(scene)`` instead of the scene to reuse activations across views.
- ``"torch"``: vectorised torch, ``device`` "cpu" or "cuda" (:mod:`qg_dist.render.torch_backend`).
- ``"reference"``: float64 numpy, slow; for tests and small scenes.

Notes: time O(N + pairs + evaluated pixels); memory O(N + pairs + H*W*(6 + F)) numbers, never N x pixels.
"""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.types import RenderPartial, RenderResult
from qg_dist.scene.model import GaussianScene

BACKENDS = ("cpu", "torch", "reference")


def _check_backend(backend: str, device: str | None) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown render backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend != "torch" and device not in (None, "cpu"):
        raise ValueError(f"device={device!r} needs backend='torch' (the {backend!r} backend runs on the CPU)")


def _check(n: int, features, ids):
    if features is not None:
        features = np.asarray(features)
        if features.ndim != 2 or features.shape[0] != n:
            raise ValueError(f"features must have shape [N, F] = [{n}, F], got {list(features.shape)}")
        features = np.ascontiguousarray(features, np.float32)
    if ids is not None:
        ids = np.asarray(ids)
        if ids.shape != (n,):
            raise ValueError(f"ids must have shape [N] = [{n}], got {list(ids.shape)}")
        if not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"ids must be integers, got {ids.dtype}")
        ids = np.ascontiguousarray(ids, np.int64)
    return features, ids


def render_partial(
    scene: GaussianScene,
    cam: Camera,
    *,
    backend: str = "cpu",
    features: np.ndarray | None = None,  # [N, F] float32, blended like colour
    ids: np.ndarray | None = None,  # [N] int64, reported in max_id (default arange(N))
    device: str | None = None,  # torch backend only: "cpu" or "cuda"
) -> RenderPartial:
    _check_backend(backend, device)
    features, ids = _check(len(scene), features, ids)
    if backend == "cpu":
        from qg_dist.render.cpu import render_partial_cpu

        return render_partial_cpu(scene, cam, features=features, ids=ids)
    plain = getattr(scene, "scene", scene)  # a cpu PreparedScene keeps its GaussianScene
    if backend == "torch":
        from qg_dist.render.torch_backend import render_partial_torch

        return render_partial_torch(plain, cam, features=features, ids=ids, device=device)
    from qg_dist.render.reference import render_partial_reference

    return render_partial_reference(plain, cam, features=features, ids=ids)


def gaussian_weight_sums(
    scene: GaussianScene,
    cam: Camera,
    *,
    backend: str = "cpu",
    device: str | None = None,
) -> np.ndarray:
    """[N] float64: each Gaussian's blend weight w_i = alpha_i T_i summed over all pixels of the view
    (0 for Gaussians culled or hidden); the visibility weight of the 3D IoU metric."""
    _check_backend(backend, device)
    if backend == "cpu":
        from qg_dist.render.cpu import gaussian_weight_sums_cpu

        return gaussian_weight_sums_cpu(scene, cam)
    plain = getattr(scene, "scene", scene)
    if backend == "torch":
        from qg_dist.render.torch_backend import gaussian_weight_sums_torch

        return gaussian_weight_sums_torch(plain, cam, device=device)
    from qg_dist.render.reference import gaussian_weight_sums_reference

    return gaussian_weight_sums_reference(plain, cam)


def render(
    scene: GaussianScene,
    cam: Camera,
    *,
    backend: str = "cpu",
    features: np.ndarray | None = None,
    ids: np.ndarray | None = None,
    background=(0.0, 0.0, 0.0),
    device: str | None = None,
) -> RenderResult:
    part = render_partial(scene, cam, backend=backend, features=features, ids=ids, device=device)
    return RenderResult.from_partial(part, background)
