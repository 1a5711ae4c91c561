"""The rasterization conventions (DESIGN.md), checked analytically on hand-built scenes, for every backend."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qg_dist.cameras.model import Camera
from qg_dist.render import reference, sh
from qg_dist.render.api import render_partial
from qg_dist.scene.model import GaussianScene

try:
    import torch

    HAS_CUDA = torch.cuda.is_available()
except ImportError:  # pragma: no cover
    torch = None
    HAS_CUDA = False

BACKENDS = [
    "reference",
    "cpu",
    pytest.param("torch", marks=pytest.mark.skipif(torch is None, reason="needs torch")),
    pytest.param("torch-cuda", marks=[pytest.mark.gpu, pytest.mark.skipif(not HAS_CUDA, reason="needs CUDA")]),
]


def run(backend, scene, cam, **kw):
    if backend.startswith("torch"):
        return render_partial(scene, cam, backend="torch", device="cuda" if backend == "torch-cuda" else "cpu", **kw)
    return render_partial(scene, cam, backend=backend, **kw)


def gaussians(pos, log_scale, logit, rgb=None, sh_coeffs=None) -> GaussianScene:
    pos = np.atleast_2d(np.asarray(pos, np.float64))
    n = len(pos)
    ls = np.broadcast_to(np.asarray(log_scale, np.float64).reshape(-1, 1) if np.ndim(log_scale) == 1
                         else np.asarray(log_scale, np.float64), (n, 3))
    if sh_coeffs is None:
        rgb = np.broadcast_to(np.asarray([1.0, 0.5, 0.25] if rgb is None else rgb, np.float64), (n, 3))
        sh_coeffs = ((rgb - 0.5) / sh.SH_C0)[:, None, :]
    f = np.float32
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return GaussianScene(pos.astype(f), ls.astype(f), quats.astype(f),
                         np.broadcast_to(np.asarray(logit, f), (n,)).copy(), np.asarray(sh_coeffs, f))


def camera(width=32, height=24, fx=30.0, fy=30.0, cx=None, cy=None) -> Camera:
    """At the origin looking down +z, world axes = camera axes (x right, y down)."""
    return Camera("c", width, height, fx, fy, np.eye(3), np.zeros(3), cx, cy)


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@pytest.mark.parametrize("backend", BACKENDS)
def test_isotropic_gaussian_projects_to_the_expected_pixel(backend):
    # u = fx x / z + cx = 30 * 1 / 5 + 10.5 = 16.5: the centre of pixel column 16; v = 30 * .5 / 5 + 7.5 = 10.5
    cam = camera(cx=10.5, cy=7.5)
    s = 0.05
    scene = gaussians([1.0, 0.5, 5.0], math.log(s), 0.0)  # opacity 0.5
    out = run(backend, scene, cam)
    np.testing.assert_allclose(out.color[10, 16], 0.5 * np.array([1.0, 0.5, 0.25]), atol=1e-6)
    assert out.transmittance[10, 16] == pytest.approx(0.5, abs=1e-6)
    assert out.depth[10, 16] == pytest.approx(2.5, abs=1e-5)
    assert out.max_id[10, 16] == 0 and out.max_weight[10, 16] == pytest.approx(0.5, abs=1e-6)
    assert np.unravel_index(np.argmax(out.max_weight), out.max_weight.shape) == (10, 16)
    # EWA: cov2d = s^2 J J^T + 0.3 I with J at (x/z, y/z) = (0.2, 0.1); conic = its inverse
    x, y, z = 1.0, 0.5, 5.0
    J = np.array([[30 / z, 0, -30 * x / z**2], [0, 30 / z, -30 * y / z**2]])
    conic = np.linalg.inv(s * s * J @ J.T + 0.3 * np.eye(2))
    for (di, dj) in [(1, 0), (0, 1), (1, 1), (-1, 1), (2, -1)]:
        d = np.array([di, dj], float)
        alpha = 0.5 * math.exp(-0.5 * d @ conic @ d)
        expect = 1.0 - alpha if alpha >= 1 / 255 else 1.0
        assert out.transmittance[10 + dj, 16 + di] == pytest.approx(expect, abs=1e-6), (di, dj)


@pytest.mark.parametrize("backend", BACKENDS)
def test_default_principal_point_is_the_image_centre(backend):
    cam = camera(32, 24)  # centre (16, 12): between pixels 15 and 16, rows 11 and 12
    out = run(backend, gaussians([0.0, 0.0, 4.0], math.log(0.08), 1.0), cam)
    T = out.transmittance
    np.testing.assert_allclose(T[:, :16], T[:, 16:][:, ::-1], atol=1e-6)
    np.testing.assert_allclose(T[:12], T[12:][::-1], atol=1e-6)
    assert T[11, 15] < 1.0 and T[11, 15] == pytest.approx(T[12, 16], abs=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_opacity_one_clamps_alpha_to_099(backend):
    cam = camera(cx=16.5, cy=12.5)
    out = run(backend, gaussians([0.0, 0.0, 3.0], math.log(0.05), 30.0), cam)
    assert out.transmittance[12, 16] == pytest.approx(0.01, abs=1e-6)
    assert out.max_weight[12, 16] == pytest.approx(0.99, abs=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_pixel_stops_before_the_gaussian_that_would_take_T_below_1e4(backend):
    # three centred, nearly opaque Gaussians (alpha 0.98): T goes 1 -> 0.02 -> 4e-4; the third would
    # take it to 8e-6 < 1e-4, so it is not blended and the pixel stops.
    cam = camera(cx=16.5, cy=12.5)
    rgb = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    scene = gaussians([[0, 0, 2.0], [0, 0, 3.0], [0, 0, 4.0]], math.log(0.05), logit(0.98), rgb=rgb)
    out = run(backend, scene, cam)
    np.testing.assert_allclose(out.color[12, 16], [0.98, 0.98 * 0.02, 0.0], atol=1e-6)
    assert out.transmittance[12, 16] == pytest.approx(0.02 * 0.02, rel=1e-4)
    assert out.depth[12, 16] == pytest.approx(0.98 * 2 + 0.0196 * 3, rel=1e-5)
    assert out.max_id[12, 16] == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_alpha_below_1_over_255_is_skipped(backend):
    cam = camera(cx=16.5, cy=12.5)
    scene = gaussians([0.0, 0.0, 3.0], math.log(0.1), logit(0.005))  # alpha 0.005 at the centre only
    out = run(backend, scene, cam)
    assert out.transmittance[12, 16] == pytest.approx(0.995, abs=1e-6)
    sigma2 = (30 * 0.1 / 3.0) ** 2 + 0.3
    r = math.sqrt(2 * sigma2 * math.log(0.005 * 255))  # radius where alpha = 1/255
    jj, ii = np.mgrid[0:24, 0:32]
    dist = np.hypot(ii + 0.5 - 16.5, jj + 0.5 - 12.5)
    assert (out.transmittance[dist > r + 1e-3] == 1.0).all()
    assert (out.transmittance[dist < r - 1e-3] < 1.0).all()
    assert (out.max_id[dist > r + 1e-3] == -1).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_max_weight_is_the_largest_blend_weight(backend):
    cam = camera(cx=16.5, cy=12.5)
    rgb = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    for front, winner in [(0.2, 1), (0.6, 0)]:  # w_back = 0.9 * (1 - front): 0.72 vs 0.2, 0.36 vs 0.6
        scene = gaussians([[0, 0, 2.0], [0, 0, 3.0]], math.log(0.05), [logit(front), logit(0.9)], rgb=rgb)
        out = run(backend, scene, cam, ids=np.array([100, 200]))
        assert out.max_id[12, 16] == [100, 200][winner]
        expect = max(front, 0.9 * (1 - front))
        assert out.max_weight[12, 16] == pytest.approx(expect, abs=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_depth_order_is_view_z_not_distance(backend):
    # A is nearer in z (3.0 vs 3.2) but farther from the camera centre (3.6 vs 3.2). Between their centres
    # both have alpha ~0.8: whichever comes first takes ~0.8 and leaves the other ~0.16.
    cam = camera(64, 48, fx=40.0)
    scene = gaussians([[2.0, 0.0, 3.0], [0.0, 0.0, 3.2]], math.log(1.5), 12.0)
    out = run(backend, scene, cam)
    assert out.max_id[24, 45] == 0
    assert out.max_weight[24, 45] > 0.7
    assert out.depth[24, 45] / (1 - out.transmittance[24, 45]) < 3.1  # mostly A's depth


@pytest.mark.parametrize("backend", BACKENDS)
def test_view_dependent_colour(backend):
    # degree 1, only the y-coefficient set: colour = max(0, C0 f_dc - C1 dir_y sh_1 + 0.5), dir from the
    # camera centre to the mean
    cam = camera(cx=16.5, cy=4.0)  # mean (0, 1, 4): u = 16.5, v = 30 / 4 + 4 = 11.5
    coeffs = np.zeros((1, 4, 3))
    coeffs[0, 1] = [2.0, -1.0, 8.0]
    out = run(backend, gaussians([0.0, 1.0, 4.0], math.log(0.05), 0.0, sh_coeffs=coeffs), cam)
    dir_y = 1.0 / math.sqrt(17.0)
    expect = np.maximum(0.0, -sh.SH_C1 * dir_y * coeffs[0, 1] + 0.5)
    assert expect[2] == 0.0  # the clamp is exercised
    np.testing.assert_allclose(out.color[11, 16], 0.5 * expect, atol=1e-6)


def test_sh_basis_constants_and_signs():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = sh.sh_basis(d, 3)
    assert b.shape == (50, 16)
    for lvl, (lo, hi) in enumerate([(0, 1), (1, 4), (4, 9), (9, 16)]):  # addition theorem
        np.testing.assert_allclose((b[:, lo:hi] ** 2).sum(axis=1), (2 * lvl + 1) / (4 * np.pi), rtol=1e-12)
    x, y, z = d.T
    np.testing.assert_allclose(b[:, 1:4], np.stack([-y, z, -x], 1) * sh.SH_C1)
    np.testing.assert_allclose(b[:, 4], sh.SH_C2[0] * x * y)
    np.testing.assert_allclose(b[:, 15], sh.SH_C3[6] * x * (x * x - 3 * y * y))


def test_reference_pixel_walk_agrees_with_its_image():
    rng = np.random.default_rng(5)
    n = 120
    cam = camera(12, 10, fx=12.0, cx=5.3, cy=5.1)
    pos = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 4, n)], 1)
    scene = GaussianScene(pos.astype(np.float32), rng.uniform(-3, -1, (n, 3)).astype(np.float32),
                          rng.normal(size=(n, 4)).astype(np.float32), rng.uniform(-2, 8, n).astype(np.float32),
                          rng.normal(size=(n, 1, 3)).astype(np.float32))
    img = reference.render_partial_reference(scene, cam)
    for j in range(10):
        for i in range(12):
            walk = reference.pixel_contributions(scene, cam, i, j)
            w = np.array([c[1] for c in walk])
            assert 1.0 - img.transmittance[j, i] == pytest.approx(w.sum(), abs=1e-6)
            if len(walk):
                assert img.max_id[j, i] == walk[int(np.argmax(w))][0]
            else:
                assert img.max_id[j, i] == -1
