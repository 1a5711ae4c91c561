"""Bad scene files: every problem is one QGInputError(path, problem), never a traceback-worthy exception."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.errors import QGInputError
from qg_dist.scene.io import SCENE_FORMATS, iter_scene_blocks, load_scene, save_scene, sniff_format
from qg_dist.scene.model import GaussianScene
from qg_dist.scene.ply_write import write_ply
from qg_dist.scene.validate import validate_scene

from real_data import REAL  # noqa: E402


def scene(n=20, degree=0, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: rng.standard_normal(s).astype(np.float32)  # noqa: E731
    return GaussianScene(positions=f(n, 3), scales=f(n, 3) - 3, quats=f(n, 4) + 2, opacity=f(n),
                         sh=f(n, (degree + 1) ** 2, 3))


def problem(path, **kw) -> str:
    with pytest.raises(QGInputError) as info:
        load_scene(path, **kw)
    err = info.value
    assert err.path == str(path) and str(err).startswith(str(path)) and "\n" not in str(err)
    return err.problem


def header(props, n=3, fmt="binary_little_endian"):
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {n}"] + [f"property float {p}" for p in props]
    return ("\n".join(lines + ["end_header"]) + "\n").encode()


INRIA = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
         "rot_0", "rot_1", "rot_2", "rot_3"]


def test_file_not_found(tmp_path):
    assert problem(tmp_path / "nope.ply") == "file not found"


def test_directory(tmp_path):
    assert "directory" in problem(tmp_path)


@pytest.mark.parametrize("name", ["e.ply", "e.splat", "e.spz", "e.compressed.ply", "e.xyz", "e"])
def test_empty_file(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    assert problem(tmp_path / name) == "empty file"


def test_unknown_format(tmp_path):
    p = tmp_path / "scene.xyz"
    p.write_bytes(b"\x00\x01garbage" * 10)
    msg = problem(p)
    assert "unknown scene format" in msg and all(f.suffix in msg for f in SCENE_FORMATS)
    p = tmp_path / "scene.ply"
    p.write_bytes(b"solid cube\nfacet normal 0 0 1\n")
    assert "not a PLY file" in problem(p)
    p = tmp_path / "scene.spz"
    p.write_bytes(b"PK\x03\x04 zip, not spz")
    assert "not an SPZ file" in problem(p)


def test_ply_content_wins_over_extension(tmp_path):
    p = tmp_path / "scene.bin"
    write_ply(p, scene())
    assert sniff_format(p) == "ply" and len(load_scene(p)) == 20


def test_truncated_ply(tmp_path):
    p = tmp_path / "t.ply"
    write_ply(p, scene(20))
    raw = p.read_bytes()
    p.write_bytes(raw[:-30])
    msg = problem(p)
    assert msg.startswith("truncated") and "20 vertices" in msg and "19 vertices" in msg
    p.write_bytes(raw[:len(header(INRIA, 20)) - 5])  # cut inside the header
    assert "end_header" in problem(p)


@pytest.mark.parametrize("head, expect", [
    (b"ply\nformat binary_little_endian 1.0\nelement vertex abc\nproperty float x\nend_header\n", "not an integer"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty flot x\nend_header\n", "unknown property type"),
    (b"ply\nformat binary_middle_endian 1.0\nelement vertex 1\nend_header\n", "format"),
    (b"ply\nelement vertex 1\nproperty float x\nend_header\n", "no 'format' line"),
    (b"ply\nformat ascii 1.0\nproperty float x\nelement vertex 1\nend_header\n", "property before any element"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n", "duplicate"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nbogus line\nend_header\n", "unknown keyword"),
    (b"ply\nformat ascii 1.0\nelement vertex -4\nend_header\n", "negative"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n" + b"\x00" * 64, "end_header"),
    (b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n",
     "no 'vertex' element"),
])
def test_malformed_header(tmp_path, head, expect):
    p = tmp_path / "m.ply"
    p.write_bytes(head)
    msg = problem(p)
    assert expect in msg


def test_missing_required_properties(tmp_path):
    p = tmp_path / "m.ply"
    props = [q for q in INRIA if q != "opacity"]
    p.write_bytes(header(props) + np.zeros((3, len(props)), "<f4").tobytes())
    msg = problem(p)
    assert msg.endswith("opacity") and "lacks required" in msg
    props = ["x", "y", "z", "red", "green", "blue"]  # a coloured point cloud, not a 3DGS scene
    p.write_bytes(header(props) + np.zeros((3, 6), "<f4").tobytes())
    msg = problem(p)
    assert all(q in msg for q in ("f_dc_0", "opacity", "scale_0", "rot_3"))
    props = INRIA + [f"f_rest_{i}" for i in range(7)]
    p.write_bytes(header(props) + np.zeros((3, len(props)), "<f4").tobytes())
    assert "7 f_rest_" in problem(p)
    props = INRIA[:3] + ["nx"] + INRIA[3:]
    p.write_bytes(header(props) + np.zeros((3, len(props)), "<f4").tobytes())
    assert "nx, ny, nz" in problem(p)


def test_nan_and_inf_are_named_and_counted(tmp_path):
    s = scene(30)
    s.scales[3, 1] = np.nan
    s.scales[[4, 9], 1] = np.nan
    s.scales[5, 2] = np.inf
    s.opacity[7] = -np.inf
    s.sh[2, 0, 1] = np.nan
    p = tmp_path / "nan.ply"
    write_ply(p, s)
    msg = problem(p)
    assert "scale_1 has 3 NaN" in msg and "scale_2 has 1 inf" in msg and "opacity has 1 inf" in msg
    assert "f_dc_1 has 1 NaN" in msg and "scale_0" not in msg
    assert len(load_scene(p, validate=False)) == 30


def test_nan_in_higher_sh_band_names_the_f_rest_property(tmp_path):
    s = scene(5, degree=2)
    s.sh[1, 1 + 4, 2] = np.nan  # sh[:, 1 + k, c] = f_rest[c * K + k], K = 8
    with pytest.raises(QGInputError, match=r"f_rest_20 has 1 NaN"):
        validate_scene(s, "x.ply")


def test_zero_quaternion(tmp_path):
    s = scene(10)
    s.quats[[2, 6]] = 0.0
    s.quats[8] = [-0.0, 0.0, 1e-45, 0.0]  # a subnormal is not zero
    p = tmp_path / "q.ply"
    write_ply(p, s)
    msg = problem(p)
    assert "2 of 10 Gaussians have a zero quaternion" in msg and "vertex 2" in msg
    s.quats[2] = 1.0
    write_ply(p, s)
    with pytest.raises(QGInputError, match="first at vertex 6"):
        list(iter_scene_blocks(p, 4))  # block-local index offset by the block start


def test_wrong_dtypes():
    s = scene(4)
    s.positions = s.positions.astype(np.float64)
    with pytest.raises(QGInputError, match="positions is float64"):
        validate_scene(s, "a.ply")


def test_validation_is_chunked_consistently():
    s = scene(1000)
    s.positions[::7, 0] = np.nan
    s.quats[::11] = 0
    for chunk in (1, 13, 1 << 18):
        with pytest.raises(QGInputError, match=f"x has {len(range(0, 1000, 7))} NaN"):
            validate_scene(s, "a.ply", chunk=chunk)
    s.positions[::7, 0] = 0
    for chunk in (1, 13, 1 << 18):
        with pytest.raises(QGInputError, match=f"{len(range(0, 1000, 11))} of 1000 .* first at vertex 0"):
            validate_scene(s, "a.ply", chunk=chunk)


def test_bad_splat(tmp_path):
    p = tmp_path / "a.splat"
    p.write_bytes(b"\x00" * 33)
    assert "not a whole number of 32-byte records" in problem(p)
    rec = np.zeros(2, [("pos", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)])
    rec["scale"] = 0.1
    rec["rot"] = 128  # all components decode to 0
    p.write_bytes(rec.tobytes())
    assert "zero quaternion" in problem(p)


def test_truncated_compressed_ply(tmp_path):
    raw = (REAL / "guitar.compressed.ply").read_bytes()
    p = tmp_path / "g.compressed.ply"
    p.write_bytes(raw[:len(raw) // 2])
    assert problem(p).startswith("truncated")
    head = raw.split(b"end_header\n", 1)[0]
    p.write_bytes(head.replace(b"property uint packed_color\n", b"") + b"end_header\n" + raw[len(head) + 11:])
    assert "packed_color" in problem(p)


def test_truncated_spz(tmp_path):
    raw = (REAL / "biker.spz").read_bytes()
    p = tmp_path / "b.spz"
    for cut in (10, 40, len(raw) // 2, len(raw) - 1):
        p.write_bytes(raw[:cut])
        assert "truncated" in problem(p)
    bad = bytearray(raw)
    bad[4] = 9  # version
    p.write_bytes(bytes(bad))
    assert "version 9" in problem(p)
    save_scene(tmp_path / "g.spz", scene(300))  # gzip container
    graw = (tmp_path / "g.spz").read_bytes()
    p.write_bytes(graw[: len(graw) // 2])
    assert "SPZ" in problem(p)


def test_save_unknown_extension(tmp_path):
    with pytest.raises(QGInputError, match="cannot write"):
        save_scene(tmp_path / "a.obj", scene())
    with pytest.raises(QGInputError, match="cannot write"):
        save_scene(tmp_path / "a.compressed", scene())


# -- fuzz: truncations and byte flips of valid files only ever give QGInputError --------------------------
def _small_compressed_ply(path: Path, s: GaussianScene) -> None:
    import gsply

    data = gsply.GSData.from_arrays(means=s.positions, scales=s.scales, quats=s.quats, opacities=s.opacity,
                                    sh0=np.ascontiguousarray(s.sh[:, 0]), format="ply")
    path.write_bytes(gsply.compress_to_bytes(data))


FUZZ_SOURCES = ["s.ply", "s.splat", "s.spz", "s4.spz", "g.compressed.ply"]


def _make_fuzz_sources(d: Path) -> None:
    from qg_dist.scene.spz import write_spz

    write_ply(d / "s.ply", scene(12, degree=1))
    save_scene(d / "s.splat", scene(12))
    save_scene(d / "s.spz", scene(12))
    write_spz(d / "s4.spz", scene(12), version=4)
    _small_compressed_ply(d / "g.compressed.ply", scene(600))


@settings(max_examples=150, deadline=None)
@given(which=st.integers(0, len(FUZZ_SOURCES) - 1), cut=st.floats(0, 1),
       flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=3))
def test_fuzzed_files_raise_only_input_errors(tmp_path_factory, which, cut, flips):
    d = tmp_path_factory.getbasetemp() / "fuzz"
    if not d.exists():
        d.mkdir()
        _make_fuzz_sources(d)
    src = d / FUZZ_SOURCES[which]
    raw = bytearray(src.read_bytes())
    raw = raw[: int(len(raw) * cut) if cut < 1 else len(raw)]
    for pos, val in flips:
        if raw:
            raw[min(int(pos * len(raw)), len(raw) - 1)] = val
    p = d / ("fuzzed" + "".join(src.suffixes))
    p.write_bytes(bytes(raw))
    try:
        s = load_scene(p)
    except QGInputError:
        return
    assert s.positions.dtype == np.float32 and np.isfinite(s.positions).all()


def test_struct_header_fields_checked(tmp_path):
    raw = bytearray((REAL / "biker.spz").read_bytes())
    struct.pack_into("<B", raw, 12, 7)  # SH degree 7
    p = tmp_path / "d.spz"
    p.write_bytes(bytes(raw))
    assert "SH degree 7" in problem(p)


def test_ascii_header_declaring_too_many_vertices(tmp_path):
    p = tmp_path / "a.ply"
    p.write_bytes(header(INRIA, n=10**12, fmt="ascii") + b"0 " * 14 + b"\n")
    assert problem(p).startswith("truncated")
    p.write_bytes(header(INRIA, n=2, fmt="ascii") + (b"0.5 " * 14 + b"\n") + b"1 2 3\n" + b"0 " * 30)
    assert "do not hold 14 values" in problem(p)
    p.write_bytes(header(INRIA, n=1, fmt="ascii") + b"0.5 " * 13 + b"abc\n")
    assert "non-numeric" in problem(p)
