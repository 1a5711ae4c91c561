"""Inria PLY: bit-exact round trips, other encodings, header, streaming, atomic writes."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import plyfile
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.scene.io import load_scene, save_scene
from qg_dist.scene.model import GaussianScene
from qg_dist.scene.ply_read import iter_ply_blocks, read_ply, read_ply_header
from qg_dist.scene.ply_write import PlyWriter, write_ply

from real_data import REAL  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def random_scene(rng, n, degree=0, normals=False, extra=()):
    f = lambda *s: rng.standard_normal(s).astype(np.float32)  # noqa: E731
    return GaussianScene(positions=f(n, 3), scales=f(n, 3) - 3, quats=f(n, 4) + 2, opacity=f(n),
                         sh=f(n, (degree + 1) ** 2, 3), normals=f(n, 3) if normals else None,
                         extra={e: f(n) for e in extra})


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint32)


def assert_bit_equal(a: GaussianScene, b: GaussianScene) -> None:
    for name in ("positions", "scales", "quats", "opacity", "sh"):
        np.testing.assert_array_equal(bits(getattr(a, name)), bits(getattr(b, name)), err_msg=name)
    assert (a.normals is None) == (b.normals is None)
    if a.normals is not None:
        np.testing.assert_array_equal(bits(a.normals), bits(b.normals))
    assert list(a.extra) == list(b.extra)
    for k in a.extra:
        np.testing.assert_array_equal(bits(a.extra[k]), bits(b.extra[k]), err_msg=k)


# -- bit-exact round trip: any float32 bit pattern (NaN payloads, subnormals, -0, inf) ----------------------
@st.composite
def raw_scenes(draw):
    n = draw(st.integers(0, 40))
    degree = draw(st.integers(0, 3))
    normals = draw(st.booleans())
    extra = tuple(draw(st.lists(st.sampled_from(["red", "semantic", "filter_3D"]), max_size=2, unique=True)))
    width = 3 + 3 + 4 + 1 + 3 * (degree + 1) ** 2 + (3 if normals else 0) + len(extra)
    special = st.sampled_from([0, 0x80000000, 1, 0x807FFFFF, 0x7F800000, 0xFF800000, 0x7FC00000,
                               0x7F800001, 0xFFFFFFFF, 0x3F800000])
    words = draw(st.lists(st.one_of(st.integers(0, 2**32 - 1), special), min_size=n * width, max_size=n * width))
    flat = np.array(words, np.uint32).view(np.float32).reshape(n, width)
    widths = [3, 3, 4, 1, 3 * (degree + 1) ** 2, 3 if normals else 0, len(extra)]
    edges = np.cumsum([0] + widths)
    pos, sc, q, op, sh, nrm, ex = (flat[:, edges[i]:edges[i + 1]] for i in range(len(widths)))
    return GaussianScene(
        positions=pos.copy(), scales=sc.copy(), quats=q.copy(), opacity=op[:, 0].copy(),
        sh=sh.reshape(n, (degree + 1) ** 2, 3).copy(), normals=nrm.copy() if normals else None,
        extra={e: ex[:, i].copy() for i, e in enumerate(extra)})


@settings(max_examples=60, deadline=None)
@given(raw_scenes())
def test_ply_round_trip_is_bit_exact(scene):
    with tempfile.TemporaryDirectory() as d:
        a, b = Path(d, "a.ply"), Path(d, "b.ply")
        write_ply(a, scene)
        back = read_ply(a)
        assert_bit_equal(scene, back)
        write_ply(b, back)
        assert a.read_bytes() == b.read_bytes()
        hdr = read_ply_header(a)
        assert hdr.n_vertices == len(scene) and hdr.sh_degree == scene.sh_degree
        assert hdr.has_normals == (scene.normals is not None) and hdr.extra == tuple(scene.extra)
        assert hdr.data_offset + hdr.n_vertices * hdr.stride == a.stat().st_size


def test_donut_round_trip_bit_exact(tmp_path):
    src = REAL / "donut.ply"
    scene = load_scene(src)
    out = tmp_path / "donut.ply"
    save_scene(out, scene)
    ref = plyfile.PlyData.read(str(src))["vertex"].data
    got = plyfile.PlyData.read(str(out))["vertex"].data
    assert ref.dtype.names == got.dtype.names
    for name in ref.dtype.names:
        np.testing.assert_array_equal(ref[name].view(np.uint32), got[name].view(np.uint32), err_msg=name)
    assert out.read_bytes() == src.read_bytes()  # same property order, so even the bytes agree


def test_large_block_write_is_chunked(tmp_path, monkeypatch):
    import qg_dist.scene.ply_write as pw

    monkeypatch.setattr(pw, "WRITE_CHUNK_BYTES", 5 * 62 * 4)  # 5 rows per record buffer
    scene = random_scene(np.random.default_rng(1), 23, degree=3, normals=True)
    with PlyWriter(tmp_path / "a.ply", 23, 3, with_normals=True) as w:
        w.write(scene.subset(slice(0, 11)))
        w.write(scene.subset(slice(11, 23)))
    assert_bit_equal(scene, read_ply(tmp_path / "a.ply"))


# -- other encodings of the same values ---------------------------------------------------------------------
def _plyfile_write(path, scene, *, text=False, byte_order="<", double=False, order=None, comments=()):
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    k = scene.sh.shape[1] - 1
    names += [f"f_rest_{i}" for i in range(3 * k)] + ["opacity"] + [f"scale_{i}" for i in range(3)]
    names += [f"rot_{i}" for i in range(4)]
    if scene.normals is None:
        names = [n for n in names if n not in ("nx", "ny", "nz")]
    names = order(names) if order else names
    from qg_dist.scene.ply_write import scene_to_records

    rec = scene_to_records(scene, names)
    if double:
        rec = rec.astype([(n, "f8") for n in names])
    el = plyfile.PlyElement.describe(rec, "vertex")
    plyfile.PlyData([el], text=text, byte_order=byte_order, comments=list(comments)).write(str(path))


@pytest.mark.parametrize("variant", ["ascii", "big_endian", "double", "shuffled", "crlf"])
def test_other_ply_encodings(tmp_path, variant):
    scene = random_scene(np.random.default_rng(2), 50, degree=1, normals=variant == "shuffled")
    p = tmp_path / "v.ply"
    if variant == "ascii":
        _plyfile_write(p, scene, text=True, comments=["made by a test"])
    elif variant == "big_endian":
        _plyfile_write(p, scene, byte_order=">")
    elif variant == "double":
        _plyfile_write(p, scene, double=True)
    elif variant == "shuffled":
        _plyfile_write(p, scene, order=lambda n: list(reversed(n)))
    else:
        write_ply(p, scene)
        raw = p.read_bytes()
        head, body = raw.split(b"end_header\n", 1)
        p.write_bytes(head.replace(b"\n", b"\r\n") + b"end_header\r\n" + body)
    back = load_scene(p)
    if variant == "ascii":  # plyfile prints floats with enough digits to round trip float32
        for name in ("positions", "scales", "quats", "opacity", "sh"):
            np.testing.assert_allclose(getattr(back, name), getattr(scene, name), rtol=1e-6, atol=0)
    else:
        assert_bit_equal(scene, back)


def test_elements_before_vertex_and_faces_after(tmp_path):
    scene = random_scene(np.random.default_rng(3), 9)
    from qg_dist.scene.ply_write import inria_property_names, scene_to_records

    rec = scene_to_records(scene, inria_property_names(0, False))
    cam = np.array([(1.0, 2.0)], dtype=[("a", "f8"), ("b", "f8")])
    face = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "O")])
    for text in (False, True):
        p = tmp_path / f"e{text}.ply"
        plyfile.PlyData([plyfile.PlyElement.describe(cam, "camera"), plyfile.PlyElement.describe(rec, "vertex"),
                         plyfile.PlyElement.describe(face, "face")], text=text).write(str(p))
        back = read_ply(p)
        np.testing.assert_allclose(back.positions, scene.positions, rtol=1e-6)
        if not text:
            assert_bit_equal(scene, back)


# -- streaming ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("block", [1, 7, 64, 100, 1000])
def test_iter_ply_blocks_covers_all_in_order(tmp_path, block):
    scene = random_scene(np.random.default_rng(4), 100, degree=2, normals=True, extra=("semantic",))
    p = tmp_path / "s.ply"
    write_ply(p, scene)
    starts, parts = [], []
    for lo, b in iter_ply_blocks(p, block):
        starts.append(lo)
        parts.append(b)
        assert len(b) <= block
    assert starts == list(range(0, 100, block))
    assert_bit_equal(scene, GaussianScene(
        positions=np.concatenate([b.positions for b in parts]), scales=np.concatenate([b.scales for b in parts]),
        quats=np.concatenate([b.quats for b in parts]), opacity=np.concatenate([b.opacity for b in parts]),
        sh=np.concatenate([b.sh for b in parts]), normals=np.concatenate([b.normals for b in parts]),
        extra={"semantic": np.concatenate([b.extra["semantic"] for b in parts])}))


def test_iter_ply_blocks_ascii(tmp_path):
    scene = random_scene(np.random.default_rng(5), 30)
    p = tmp_path / "a.ply"
    _plyfile_write(p, scene, text=True)
    got = np.concatenate([b.positions for _, b in iter_ply_blocks(p, 8)])
    np.testing.assert_allclose(got, scene.positions, rtol=1e-6)


def test_read_ply_header_real_file():
    h = read_ply_header(REAL / "donut.ply")
    assert (h.n_vertices, h.sh_degree, h.has_normals) == (45_624, 0, False)
    assert h.property_names[:3] == ("x", "y", "z") and "opacity" in h.property_names
    assert h.data_offset + h.n_vertices * h.stride == (REAL / "donut.ply").stat().st_size


# -- atomic writes ------------------------------------------------------------------------------------------
def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def test_short_stream_leaves_no_file(tmp_path):
    scene = random_scene(np.random.default_rng(6), 10)
    with pytest.raises(ValueError, match="declares 20"):
        with PlyWriter(tmp_path / "a.ply", 20, 0) as w:
            w.write(scene)
    assert _leftovers(tmp_path) == []


def test_failing_write_leaves_no_file_and_keeps_old(tmp_path, monkeypatch):
    scene = random_scene(np.random.default_rng(7), 10)
    with pytest.raises(RuntimeError):
        with PlyWriter(tmp_path / "a.ply", 10, 0) as w:
            w.write(scene.subset(slice(0, 5)))
            raise RuntimeError("disk on fire")
    assert _leftovers(tmp_path) == []

    save_scene(tmp_path / "b.splat", scene)
    old = (tmp_path / "b.splat").read_bytes()
    import qg_dist.scene.splat as sp

    def boom(*a, **k):
        raise OSError("no space left")
    monkeypatch.setattr(sp, "encode_records", boom)
    with pytest.raises(OSError):
        save_scene(tmp_path / "b.splat", scene)
    assert _leftovers(tmp_path) == ["b.splat"] and (tmp_path / "b.splat").read_bytes() == old


# -- memory: a streamed load does not double the file (the 10^7 figure is in bench/results/formats.md) -----
def test_load_peak_memory_close_to_file_size(tmp_path):
    n = 2_000_000
    p = tmp_path / "big.ply"
    rng = np.random.default_rng(8)
    with PlyWriter(p, n, 0) as w:
        for lo in range(0, n, 500_000):
            w.write(random_scene(rng, 500_000))
    code = (
        "import sys\n"
        "from qg_dist.scene.io import load_scene\n"
        "def hwm():\n"
        "    return int([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]) * 1024\n"
        "before = hwm()\n"
        f"s = load_scene({str(p)!r})\n"
        "print(before, hwm())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    before, peak = map(int, out.stdout.split())
    size = p.stat().st_size
    assert peak - before < 1.15 * size, (peak - before) / size
