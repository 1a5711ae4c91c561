"""Every render backend against the float64 reference, on random scenes and edge cases (one contract suite)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qg_dist.cameras.model import Camera
from qg_dist.render import api, reference
from qg_dist.render.api import BACKENDS, render, render_partial
from qg_dist.render.types import RenderPartial
from qg_dist.scene.model import GaussianScene

try:
    import torch

    HAS_CUDA = torch.cuda.is_available()
except ImportError:  # pragma: no cover
    torch = None
    HAS_CUDA = False

FAST = [
    "cpu",
    pytest.param("torch", marks=pytest.mark.skipif(torch is None, reason="needs torch")),
    pytest.param("torch-cuda", marks=[pytest.mark.gpu, pytest.mark.skipif(not HAS_CUDA, reason="needs CUDA")]),
]


def run(backend: str, scene, cam, **kw) -> RenderPartial:
    if backend.startswith("torch"):
        return render_partial(scene, cam, backend="torch", device="cuda" if backend == "torch-cuda" else "cpu", **kw)
    return render_partial(scene, cam, backend=backend, **kw)


# -- random scenes --------------------------------------------------------------------------------------------


def random_camera(rng, width: int, height: int, *, principal: bool) -> Camera:
    eye = rng.normal(0, 1, 3) + np.array([0.0, -6.0, 1.5])
    base = Camera.look_at("rand", eye, rng.normal(0, 0.3, 3), width=width, height=height,
                          fov_x_deg=float(rng.uniform(40, 75)))
    fy = base.fx * float(rng.uniform(0.85, 1.15))  # non-square pixels
    cx = width / 2 + float(rng.uniform(-0.2, 0.2)) * width if principal else None
    cy = height / 2 + float(rng.uniform(-0.2, 0.2)) * height if principal else None
    return Camera("rand", width, height, base.fx, fy, base.R, base.t, cx, cy)


def random_scene(rng, n: int, cam: Camera, degree: int, *, opaque: float = 0.3) -> GaussianScene:
    """Gaussians spread over the view frustum (some behind the camera, near the near plane, or outside
    the image), random anisotropic scales and rotations, a share of them nearly opaque."""
    z = rng.uniform(0.3, 9.0, n)
    z[: n // 20] = rng.uniform(-1.0, 0.25, n // 20)  # behind or at the near plane
    tx, ty = cam.tan_fovx * 1.6, cam.tan_fovy * 1.6  # beyond the Jacobian clamp (1.3): splats on the border
    pc = np.stack([rng.uniform(-tx, tx, n) * np.abs(z), rng.uniform(-ty, ty, n) * np.abs(z), z], axis=1)
    pos = (pc - cam.t) @ cam.R  # camera -> world
    scales = rng.uniform(-4.0, -0.8, (n, 3)) + np.log(np.abs(z) + 0.5)[:, None] * 0.5
    logit = rng.uniform(-4.0, 3.0, n)
    hi = rng.uniform(size=n) < opaque
    logit[hi] = rng.uniform(4.0, 12.0, hi.sum())  # alpha clamps at 0.99, pixels terminate early
    sh = rng.normal(0, 0.6, (n, (degree + 1) ** 2, 3))
    f = np.float32
    return GaussianScene(pos.astype(f), scales.astype(f), rng.normal(size=(n, 4)).astype(f), logit.astype(f), sh.astype(f))


# -- comparison -----------------------------------------------------------------------------------------------


def assert_close_band(actual, expected, atol: float, what: str, *, share: float = 0.005, loose: float = 0.05):
    """Tight everywhere except a tiny share of pixels (a float32 alpha landing on the other side of 1/255
    or of the 1e-4 stop), where the difference is still bounded."""
    diff = np.abs(np.asarray(actual, np.float64) - np.asarray(expected, np.float64))
    per_px = diff.reshape(diff.shape[0], diff.shape[1], -1).max(axis=2)
    bad = per_px > atol
    assert bad.mean() <= share, f"{what}: {bad.sum()} of {bad.size} pixels differ by > {atol} (max {diff.max():.3g})"
    assert diff.max() <= loose, f"{what}: max difference {diff.max():.3g} > {loose}"


def assert_ids_match(scene, cam, out: RenderPartial, ref: RenderPartial, ids=None, *, share: float = 0.005):
    """max_id equal except at near-ties: there the reference weight of the backend's pick must be within
    a hair of the reference's maximum."""
    mism = np.argwhere(out.max_id != ref.max_id)
    assert len(mism) <= share * out.max_id.size + 1, f"{len(mism)} max_id mismatches of {out.max_id.size}"
    id_of = np.arange(len(scene)) if ids is None else np.asarray(ids)
    for j, i in mism[:20]:
        contrib = {int(id_of[g]): w for g, w in reference.pixel_contributions(scene, cam, int(i), int(j))}
        w_ref = max(contrib.values(), default=0.0)
        w_pick = contrib.get(int(out.max_id[j, i]), 0.0)
        assert w_ref - w_pick <= 1e-4 + 1e-3 * w_ref, (
            f"pixel ({i}, {j}): picked {out.max_id[j, i]} (w={w_pick:.6g}) but {ref.max_id[j, i]} has w={w_ref:.6g}")


def assert_matches_reference(scene, cam, out: RenderPartial, ref: RenderPartial, ids=None, atol: float = 1e-4):
    assert out.color.shape == ref.color.shape and out.color.dtype == np.float32
    assert out.max_id.dtype == np.int64
    assert_close_band(out.color, ref.color, atol, "color")
    assert_close_band(out.transmittance, ref.transmittance, atol, "transmittance")
    assert_close_band(out.depth, ref.depth, atol * 10, "depth", loose=0.5)
    assert_close_band(out.max_weight, ref.max_weight, atol, "max_weight", loose=0.5)
    if ref.feature is not None:
        assert_close_band(out.feature, ref.feature, atol * 5, "feature")
    assert_ids_match(scene, cam, out, ref, ids)


CASES = [  # (seed, n, width, height, degree, principal point off-centre)
    (0, 400, 48, 32, 0, False),
    (1, 800, 40, 56, 1, True),
    (2, 1200, 64, 48, 2, True),
    (3, 1500, 37, 29, 3, True),
    (4, 2000, 64, 64, 3, False),
]


@pytest.mark.parametrize("backend", FAST)
@pytest.mark.parametrize("seed,n,width,height,degree,principal", CASES)
def test_random_scene_matches_reference(backend, seed, n, width, height, degree, principal):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, width, height, principal=principal)
    scene = random_scene(rng, n, cam, degree)
    feats = rng.normal(size=(n, 3)).astype(np.float32)
    ids = (rng.permutation(n) * 3 + 10).astype(np.int64)
    ref = reference.render_partial_reference(scene, cam, features=feats, ids=ids)
    assert (ref.transmittance < 1e-3).mean() > 0.05, "scene too thin to exercise early termination"
    out = run(backend, scene, cam, features=feats, ids=ids)
    assert_matches_reference(scene, cam, out, ref, ids)


@pytest.mark.parametrize("backend", FAST)
@pytest.mark.parametrize("nf", [1, 2, 24])
def test_feature_channel_counts_match_reference(backend, nf):
    """One channel (a single query's label render) and many (a batch's) take different loops in the cpu
    blend; both must blend exactly like the reference, saturated pixels included."""
    rng = np.random.default_rng(11 + nf)
    cam = random_camera(rng, 48, 40, principal=True)
    scene = random_scene(rng, 1200, cam, 2)
    feats = (rng.uniform(size=(1200, nf)) < 0.3).astype(np.float32)
    ref = reference.render_partial_reference(scene, cam, features=feats)
    assert (ref.transmittance < 1e-3).mean() > 0.05, "scene too thin to exercise early termination"
    out = run(backend, scene, cam, features=feats)
    assert out.feature.shape == (40, 48, nf)
    assert_matches_reference(scene, cam, out, ref)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 150), degree=st.integers(0, 3),
       width=st.integers(1, 40), height=st.integers(1, 40), principal=st.booleans())
def test_cpu_matches_reference_property(seed, n, degree, width, height, principal):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, width, height, principal=principal)
    scene = random_scene(rng, n, cam, degree, opaque=0.5)
    ref = reference.render_partial_reference(scene, cam)
    out = render_partial(scene, cam, backend="cpu")
    assert_matches_reference(scene, cam, out, ref)


# -- edge cases -----------------------------------------------------------------------------------------------


def empty_scene(n: int = 0, degree: int = 0) -> GaussianScene:
    f = np.float32
    return GaussianScene(np.zeros((n, 3), f), np.zeros((n, 3), f), np.tile(np.array([1, 0, 0, 0], f), (n, 1)),
                         np.zeros(n, f), np.zeros((n, (degree + 1) ** 2, 3), f))


def one_gaussian(pos, log_scale=-1.0, logit=0.0, rgb=(1.0, 0.5, 0.25), quat=(1.0, 0.0, 0.0, 0.0)) -> GaussianScene:
    f = np.float32
    sh = ((np.asarray(rgb) - 0.5) / 0.28209479177387814).reshape(1, 1, 3)
    ls = np.broadcast_to(np.asarray(log_scale, f), (3,)).reshape(1, 3)
    return GaussianScene(np.asarray([pos], f), ls.astype(f), np.asarray([quat], f), np.asarray([logit], f), sh.astype(f))


def front_camera(width=32, height=24, fx=30.0, cx=None, cy=None) -> Camera:
    """At the origin looking down +z (world = camera axes)."""
    return Camera("front", width, height, fx, fx, np.eye(3), np.zeros(3), cx, cy)


def assert_blank(p: RenderPartial, H: int, W: int, nf: int | None = None):
    assert p.color.shape == (H, W, 3) and not p.color.any()
    assert p.transmittance.shape == (H, W) and (p.transmittance == 1).all()
    assert not p.depth.any() and not p.max_weight.any()
    assert p.max_id.shape == (H, W) and (p.max_id == -1).all()
    if nf is not None:
        assert p.feature.shape == (H, W, nf) and not p.feature.any()


ALL = FAST + ["reference"]


@pytest.mark.parametrize("backend", ALL)
def test_empty_scene(backend):
    cam = front_camera()
    assert_blank(run(backend, empty_scene(), cam, features=np.zeros((0, 2), np.float32)), 24, 32, nf=2)


@pytest.mark.parametrize("backend", ALL)
def test_all_culled(backend):
    # behind the camera, exactly at the near plane, and far off to the side
    f = np.float32
    scene = GaussianScene.concatenate([
        one_gaussian([0, 0, -2.0], logit=8), one_gaussian([0, 0, 0.1999], log_scale=0.5, logit=8),
        one_gaussian([0.1, 0, 0.1], logit=8), one_gaussian([500.0, 0, 5.0], logit=8),
        one_gaussian([0, 0, 3.0], logit=-9.0),  # opacity < 1/255
    ])
    assert scene.positions.dtype == f
    assert_blank(run(backend, scene, front_camera()), 24, 32)


@pytest.mark.parametrize("backend", ALL)
def test_near_plane_is_exclusive(backend):
    cam = front_camera()
    out = run(backend, one_gaussian([0, 0, 0.21], log_scale=-4.0, logit=8), cam)
    assert (out.max_id == 0).any()


@pytest.mark.parametrize("backend", FAST)
def test_ids_mapping_and_features(backend):
    rng = np.random.default_rng(7)
    cam = random_camera(rng, 40, 30, principal=True)
    scene = random_scene(rng, 600, cam, 1)
    ids = rng.choice(10**9, size=600, replace=False).astype(np.int64) + 10**10
    feats = np.eye(600, 5, dtype=np.float32) + rng.uniform(size=(600, 5)).astype(np.float32)
    out = run(backend, scene, cam, ids=ids, features=feats)
    ref = reference.render_partial_reference(scene, cam, ids=ids, features=feats)
    hit = out.max_id[out.max_id >= 0]
    assert hit.size and np.isin(hit, ids).all()
    assert_matches_reference(scene, cam, out, ref, ids)


@pytest.mark.parametrize("backend", ALL)
def test_background(backend):
    cam = front_camera()
    scene = one_gaussian([0, 0, 4.0], log_scale=-1.5, logit=1.0)
    bg = (0.2, 0.4, 0.6)
    res = render(scene, cam, backend="torch" if backend.startswith("torch") else backend, background=bg,
                 **({"device": "cuda"} if backend == "torch-cuda" else {}))
    part = run(backend, scene, cam)
    np.testing.assert_allclose(res.rgb, part.color + part.transmittance[..., None] * np.float32(bg), atol=1e-6)
    np.testing.assert_allclose(res.rgb[0, 0], bg, atol=1e-6)  # corner: background only
    np.testing.assert_allclose(res.alpha, 1 - part.transmittance, atol=1e-7)
    inside = res.alpha > 0
    np.testing.assert_allclose(res.depth[inside], 4.0, rtol=1e-5)


@pytest.mark.parametrize("backend", FAST)
def test_one_big_gaussian(backend):
    # one flat, rotated Gaussian much larger than the image, and a small opaque one in front
    cam = front_camera(48, 36, fx=40.0, cx=20.3, cy=15.7)
    q = np.array([np.cos(0.4), 0.3, 0.2, np.sin(0.4)])
    big = one_gaussian([0.3, -0.2, 3.0], log_scale=[1.0, 0.2, -3.0], logit=2.0, quat=q / np.linalg.norm(q))
    small = one_gaussian([0.05, 0.0, 2.0], log_scale=-2.0, logit=9.0, rgb=(0.1, 0.9, 0.1))
    scene = GaussianScene.concatenate([big, small])
    ref = reference.render_partial_reference(scene, cam)
    assert (ref.max_id == 0).mean() > 0.9
    assert_matches_reference(scene, cam, run(backend, scene, cam), ref)


@pytest.mark.parametrize("backend", FAST)
def test_gaussians_straddling_the_image_edge(backend):
    cam = front_camera(33, 21, fx=25.0)
    z = 3.0
    xs = [-(cam.ppx + 1.5) / cam.fx * z, (33 - cam.ppx + 1.0) / cam.fx * z, 0.0, 0.0]
    ys = [0.0, 0.3, -(cam.ppy + 2.0) / cam.fy * z, (21 - cam.ppy + 0.7) / cam.fy * z]
    scene = GaussianScene.concatenate([
        one_gaussian([x, y, z], log_scale=-1.2, logit=6.0) for x, y in zip(xs, ys)
    ])
    ref = reference.render_partial_reference(scene, cam)
    assert set(np.unique(ref.max_id)) == {-1, 0, 1, 2, 3}  # each centre is outside, each splat reaches in
    assert_matches_reference(scene, cam, run(backend, scene, cam), ref)


def test_prepared_scene_gives_the_same_render():
    from qg_dist.render.cpu import prepare

    rng = np.random.default_rng(3)
    cam = random_camera(rng, 40, 32, principal=False)
    scene = random_scene(rng, 700, cam, 3)
    ps = prepare(scene)
    a = render_partial(scene, cam)
    for _ in range(2):
        b = render_partial(ps, cam)
        for f in ("color", "transmittance", "depth", "max_weight", "max_id"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    ref = render_partial(ps, cam, backend="reference")
    assert_matches_reference(scene, cam, a, ref)


def test_unknown_backend_lists_choices():
    with pytest.raises(ValueError, match="cpu, torch, reference"):
        render_partial(empty_scene(), front_camera(), backend="vulkan")
    assert BACKENDS == ("cpu", "torch", "reference")


def test_bad_features_and_ids():
    scene = empty_scene(3)
    with pytest.raises(ValueError, match=r"\[N, F\]"):
        render_partial(scene, front_camera(), features=np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"ids must have shape"):
        render_partial(scene, front_camera(), ids=np.arange(4))
    with pytest.raises(ValueError, match="backend='torch'"):
        render_partial(scene, front_camera(), device="cuda")


def test_torch_missing_gives_install_hint(monkeypatch):
    from qg_dist.render import torch_backend

    monkeypatch.setattr(torch_backend, "torch", None)
    with pytest.raises(ImportError, match=r"pip install qg-dist\[torch\]"):
        api.render_partial(empty_scene(), front_camera(), backend="torch")


@pytest.mark.parametrize("backend", FAST)
def test_gaussian_weight_sums(backend):
    from qg_dist.render.api import gaussian_weight_sums

    rng = np.random.default_rng(11)
    cam = random_camera(rng, 40, 30, principal=True)
    scene = random_scene(rng, 500, cam, 2)
    kw = {"device": "cuda" if backend == "torch-cuda" else "cpu"} if backend.startswith("torch") else {}
    got = gaussian_weight_sums(scene, cam, backend="torch" if backend.startswith("torch") else backend, **kw)
    ref = gaussian_weight_sums(scene, cam, backend="reference")
    assert got.shape == (500,) and got.dtype == np.float64
    np.testing.assert_allclose(got, ref, atol=2e-3, rtol=1e-3)
    # the weights of a view sum to its alpha
    alpha = 1.0 - reference.render_partial_reference(scene, cam).transmittance
    assert ref.sum() == pytest.approx(alpha.sum(), rel=1e-6)  # (transmittance is stored as float32)
    assert (ref > 0).sum() > 50 and (ref == 0).sum() > 10  # some hidden or culled


from real_data import REAL as _REAL_DIR  # noqa: E402

REAL = _REAL_DIR / "donut.ply"


@pytest.mark.skipif(not REAL.exists(), reason="needs ../shared/data/real/donut.ply")
def test_real_scene_cpu_torch_and_reference_agree():
    from qg_dist.scene.io import load_scene

    scene = load_scene(REAL)
    lo, hi = scene.bounds()
    centre, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    cam = Camera.look_at("real", centre + np.array([0.4, -1.0, 0.5]) * 0.6 * size, centre, width=80, height=64)
    cpu = render_partial(scene, cam, backend="cpu")
    assert (cpu.transmittance < 0.5).mean() > 0.2, "camera does not see the object"
    if torch is not None:
        assert_close_band(run("torch", scene, cam).color, cpu.color, 1e-4, "torch vs cpu colour")
    sub = scene.subset(np.random.default_rng(0).choice(len(scene), 1500, replace=False))
    assert_matches_reference(sub, cam, render_partial(sub, cam), reference.render_partial_reference(sub, cam))


@pytest.mark.parametrize("backend", FAST)
def test_long_thin_splats(backend):
    # needles 30-200 px long and ~0.5 px wide, at angles: the quadratic form cancels badly in float32
    cam = front_camera(96, 80, fx=200.0)
    parts = []
    for k, ls in enumerate([1.0, 0.0, -1.0]):
        th = 0.5 + k
        q = [np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)]
        parts.append(one_gaussian([0.1 * k, 0.05, 5.0 + k], log_scale=[ls, -7.0, -7.0], logit=3.0, quat=q))
    scene = GaussianScene.concatenate(parts)
    ref = reference.render_partial_reference(scene, cam)
    out = run(backend, scene, cam)
    np.testing.assert_allclose(out.transmittance, ref.transmittance, atol=1e-5)
    assert_matches_reference(scene, cam, out, ref)
