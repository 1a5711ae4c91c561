"""Lossy formats (.splat, compressed PLY, SPZ) and the real sample files of ../shared/data/real."""

from __future__ import annotations


import numpy as np
import pytest

from qg_dist.cameras.model import Camera
from qg_dist.scene.compressed_ply import iter_compressed_ply_blocks, read_compressed_ply, unpack_rotation
from qg_dist.scene.io import iter_scene_blocks, load_scene, save_scene, sniff_format
from qg_dist.scene.model import SH_C0, GaussianScene
from qg_dist.scene.spz import SH_RUB_TO_RDF, flip_frame, write_spz

from real_data import REAL  # noqa: E402
COUNTS = {"donut.ply": 45_624, "guitar.compressed.ply": 90_854, "biker.compressed.ply": 152_746,
          "biker.spz": 152_746}


def scene(n=500, degree=0, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: rng.standard_normal(s).astype(np.float32)  # noqa: E731
    return GaussianScene(positions=f(n, 3) * 3, scales=f(n, 3) * 0.5 - 4, quats=f(n, 4), opacity=f(n) * 2,
                         sh=f(n, (degree + 1) ** 2, 3) * 0.5)


def quat_dist(a, b):  # max abs component difference of unit quaternions, up to sign
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.minimum(np.abs(a - b).max(1), np.abs(a + b).max(1))


def sigmoid(x):
    return 1 / (1 + np.exp(-x.astype(np.float64)))


@pytest.fixture(scope="module")
def biker():
    return load_scene(REAL / "biker.compressed.ply"), load_scene(REAL / "biker.spz")


# -- real files ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(COUNTS))
def test_real_files_load_with_sensible_values(name):
    s = load_scene(REAL / name)  # validates: finite, no zero quaternions
    assert len(s) == COUNTS[name] and s.sh_degree == 0
    expect = "compressed_ply" if "compressed" in name else name.rsplit(".", 1)[1]
    assert sniff_format(REAL / name) == expect
    lo, hi = s.bounds()
    assert np.all(hi - lo > 0.05) and np.all(np.abs([lo, hi]) < 50)  # object-sized scenes, metres-ish
    assert -25 < s.scales.min() and s.scales.max() < 2  # log scales: sub-metre splats
    a = sigmoid(s.opacity)
    assert 0 <= a.min() and a.max() <= 1 and 0.05 < a.mean() < 0.95
    rgb = s.base_rgb()
    assert 0.02 < rgb.mean() < 0.98 and np.percentile(rgb, 99) < 1.5
    qn = np.linalg.norm(s.quats, axis=1)
    assert qn.min() > 0
    if "compressed" in name or name.endswith(".spz"):
        np.testing.assert_allclose(qn, 1, atol=2e-3)  # stored as unit quaternions


@pytest.mark.parametrize("name", ["guitar.compressed.ply", "biker.compressed.ply"])
def test_compressed_decoder_matches_gsply(name):
    import gsply

    ours = read_compressed_ply(REAL / name)
    ref = gsply.plyread(str(REAL / name))  # float32 fastmath decoder: same formulas, different rounding
    np.testing.assert_allclose(ours.positions, ref.means, atol=1e-6)
    np.testing.assert_allclose(ours.scales, ref.scales, atol=1e-5)
    np.testing.assert_allclose(ours.quats, ref.quats, atol=1e-6)
    np.testing.assert_allclose(ours.sh[:, 0], ref.sh0, atol=1e-6)
    mid = (ref.opacities > -5.5) & (ref.opacities < 5.5)  # gsply maps alpha 0 / 1 to -10 / 10, we clamp
    np.testing.assert_allclose(ours.opacity[mid], ref.opacities[mid], atol=1e-5)


def test_compressed_blocks_cover_all_in_order():
    whole = read_compressed_ply(REAL / "guitar.compressed.ply")
    starts, pos = [], []
    for lo, b in iter_compressed_ply_blocks(REAL / "guitar.compressed.ply", 10_000):
        starts.append(lo)
        pos.append(b.positions)
    assert starts == list(range(0, len(whole), 10_000))
    np.testing.assert_array_equal(np.concatenate(pos), whole.positions)


def test_rotation_unpack_places_largest_component():
    # which = 2, a = b = c = 0.5 (unorm 511.5 ~ 512) -> (0, 0, 1, 0) up to quantisation
    v = np.array([(2 << 30) | (512 << 20) | (512 << 10) | 512], np.uint32)
    q = unpack_rotation(v)[0]
    assert np.argmax(np.abs(q)) == 2 and abs(q[2] - 1) < 1e-5


def test_gsply_encoder_round_trips_through_our_decoder(tmp_path):
    import gsply

    s = scene(1000, degree=1)
    data = gsply.GSData.from_arrays(means=s.positions, scales=s.scales, quats=s.quats, opacities=s.opacity,
                                    sh0=np.ascontiguousarray(s.sh[:, 0]), shN=np.ascontiguousarray(s.sh[:, 1:]),
                                    format="ply")
    p = tmp_path / "r.compressed.ply"
    p.write_bytes(gsply.compress_to_bytes(data))
    back = load_scene(p)
    ext = s.positions.max(0) - s.positions.min(0)
    assert np.abs(back.positions - s.positions).max() < ext.max() / 1023 + 1e-6  # per-chunk 10/11-bit
    assert quat_dist(back.quats, s.quats).max() < 3e-3
    assert np.abs(sigmoid(back.opacity) - sigmoid(s.opacity)).max() < 1 / 255 + 1e-6
    assert np.abs(back.sh[:, 1:] - np.clip(s.sh[:, 1:], -4, 4)).max() < 1 / 32 + 1e-6
    assert back.sh_degree == 1


# -- .splat ---------------------------------------------------------------------------------------------------
def test_splat_round_trip_within_quantisation(tmp_path):
    s = scene(3000, degree=2)
    s.sh[:, 0] = np.clip(s.sh[:, 0], -0.5 / SH_C0, 0.5 / SH_C0)  # .splat colours live in [0, 1]
    p = tmp_path / "s.splat"
    save_scene(p, s)
    assert p.stat().st_size == 32 * len(s)
    back = load_scene(p)
    assert back.sh_degree == 0
    np.testing.assert_array_equal(back.positions, s.positions)  # float32, exact
    np.testing.assert_allclose(np.exp(back.scales.astype(np.float64)), np.exp(s.scales.astype(np.float64)),
                               rtol=2e-7)  # the linear scale is stored exactly; log/exp cost ~1 ulp
    rgb = lambda x: 0.5 + SH_C0 * x.sh[:, 0].astype(np.float64)  # noqa: E731
    assert np.abs(rgb(back) - rgb(s)).max() <= 0.5 / 255 + 1e-6
    a, b = sigmoid(back.opacity), sigmoid(s.opacity)
    inner = (b > 0.5 / 255) & (b < 1 - 0.5 / 255)
    assert np.abs(a - b)[inner].max() <= 0.5 / 255 + 1e-6
    assert np.abs(a - b).max() <= 1 / 255
    assert quat_dist(back.quats, s.quats).max() < 1.5 / 128
    again = tmp_path / "again.splat"
    save_scene(again, back)  # decode -> encode: a fixed point except rotations (renormalised, +-1 step)
    from qg_dist.scene.splat import RECORD

    r1, r2 = (np.fromfile(f, RECORD) for f in (p, again))
    for field in ("pos", "scale", "rgba"):
        np.testing.assert_array_equal(r1[field], r2[field])
    assert np.abs(r1["rot"].astype(int) - r2["rot"]).max() <= 1


def test_splat_blocks(tmp_path):
    s = scene(100)
    save_scene(tmp_path / "s.splat", s)
    got = list(iter_scene_blocks(tmp_path / "s.splat", 30))
    assert [lo for lo, _ in got] == [0, 30, 60, 90]
    np.testing.assert_array_equal(np.concatenate([b.positions for _, b in got]), s.positions)


# -- SPZ ------------------------------------------------------------------------------------------------------
def test_sh_flip_table_matches_the_basis():
    from qg_dist.render.sh import sh_basis

    d = np.random.default_rng(0).standard_normal((50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = d * [1, -1, -1]
    np.testing.assert_allclose(sh_basis(f, 3)[:, 1:], sh_basis(d, 3)[:, 1:] * SH_RUB_TO_RDF, atol=1e-12)


@pytest.mark.parametrize("version", [3, 4])
def test_spz_round_trip(tmp_path, version):
    s = scene(2000, degree=3)
    s.sh = np.clip(s.sh, -0.9, 0.9)
    p = tmp_path / "s.spz"
    write_spz(p, s, version=version)
    back = load_scene(p)
    assert back.sh_degree == 3
    assert np.abs(back.positions - s.positions).max() <= 0.5 / 4096 + 1e-6  # 12 fractional bits
    assert np.abs(back.scales - s.scales).max() <= 1 / 32 + 1e-6
    assert quat_dist(back.quats, s.quats).max() < 3e-3
    assert np.abs(back.sh[:, 1:] - s.sh[:, 1:]).max() <= 1 / 128 + 1e-6  # also checks the SH sign flips
    assert np.abs(sigmoid(back.opacity) - sigmoid(s.opacity)).max() <= 1 / 255


def test_flip_frame_is_an_involution():
    s = scene(10, degree=3)
    t = flip_frame(flip_frame(s))
    for name in ("positions", "quats", "sh"):
        np.testing.assert_array_equal(getattr(t, name), getattr(s, name))


def test_biker_spz_and_compressed_ply_agree(biker):
    a, b = biker  # the same splats in the same order; SPZ is RUB on disk, converted on load
    assert len(a) == len(b)
    assert np.abs(a.positions - b.positions).max() <= 1.3e-4
    assert quat_dist(a.quats, b.quats).max() < 2e-3
    np.testing.assert_allclose(sigmoid(a.opacity), sigmoid(b.opacity), atol=1e-6)
    assert np.abs(a.sh[:, 0] - b.sh[:, 0]).max() < 0.5 / (255 * 0.15) + 1e-4  # SPZ colour step
    inside = (a.scales > -10) & (a.scales < 5.9)  # SPZ log-scale range [-10, 5.94]
    assert np.abs(a.scales - b.scales)[inside].max() <= 1 / 32 + 1e-4


def test_biker_spz_and_compressed_ply_render_alike(biker):
    try:
        from qg_dist.render.api import render
    except ImportError:
        pytest.skip("renderer not available yet")
    a, b = biker
    lo, hi = a.bounds()
    centre, ext = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    for k, off in enumerate([(0.0, 0.0, -1.0), (1.0, 0.0, 0.0)]):
        cam = Camera.look_at(f"v{k}", centre + np.array(off) * ext, centre, width=160, height=200, fov_x_deg=50,
                             up=(0.0, -1.0, 0.0))  # the PLY frame is y-down
        ra, rb = np.clip(render(a, cam).rgb, 0, 1), np.clip(render(b, cam).rgb, 0, 1)
        assert ra.mean() > 0.02  # the biker is in view
        psnr = 10 * np.log10(1.0 / np.mean((ra - rb) ** 2))
        assert psnr > 58, psnr  # 60.7-61.1 dB measured with the numba CPU backend
